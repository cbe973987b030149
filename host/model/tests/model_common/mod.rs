//! Shared helpers of the `model_*` tests: LWA-4P records straight from the TOML file, random
//! assemblies, and the ground truth of `synthesis.md` §1–2 composed module by module (no D-H table).
#![allow(dead_code)]

use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, Vector3};
use protocol::record::*;

// ---------------------------------------------------------------- records from the TOML file

fn f(v: &toml::Value, key: &str) -> f32 {
    match v.get(key) {
        Some(toml::Value::Float(x)) => *x as f32,
        Some(toml::Value::Integer(x)) => *x as f32,
        _ => 0.0,
    }
}

fn mass(v: &toml::Value) -> MassProperties {
    let com = v["com"].as_array().unwrap();
    let c = |i: usize| com[i].as_float().unwrap() as f32;
    let ine = v["inertia"].as_array().unwrap();
    let e = |i: usize, j: usize| ine[i].as_array().unwrap()[j].as_float().unwrap() as f32;
    MassProperties {
        mass: f(v, "mass"),
        com: [c(0), c(1), c(2)],
        inertia: Inertia {
            xx: e(0, 0),
            yy: e(1, 1),
            zz: e(2, 2),
            xy: e(0, 1),
            xz: e(0, 2),
            yz: e(1, 2),
        },
    }
}

fn part(v: &toml::Value) -> Part {
    Part {
        kinematics: PartKinematics {
            a: f(v, "a"),
            alpha: f(v, "alpha"),
            p: f(v, "p"),
            n: f(v, "n"),
            delta: f(v, "delta"),
        },
        mass: mass(v),
    }
}

fn link(v: &toml::Value) -> LinkModule {
    LinkModule {
        a: f(v, "a"),
        alpha: f(v, "alpha"),
        p: f(v, "p"),
        n: f(v, "n"),
        delta_in: f(v, "delta_in"),
        delta_out: f(v, "delta_out"),
        mass: mass(v),
    }
}

pub fn lwa4p_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/modules/schunk-lwa4p.toml")
}

/// The records of one LWA-4P assembly ("I", "II", "III"), read with the generic TOML value.
pub fn lwa4p(assembly: &str) -> Vec<ModuleRecord> {
    let text = std::fs::read_to_string(lwa4p_path()).unwrap();
    let doc: toml::Value = text.parse::<toml::Table>().unwrap().into();
    let modules = doc["module"].as_array().unwrap();
    let asm = doc["assembly"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["name"].as_str() == Some(assembly))
        .unwrap();
    asm["modules"]
        .as_array()
        .unwrap()
        .iter()
        .map(|name| {
            let m = modules
                .iter()
                .find(|m| m["name"].as_str() == name.as_str())
                .unwrap();
            let body = match m["kind"].as_str().unwrap() {
                "joint" => {
                    let j = &m["joint"];
                    let kr = f(j, "gear_ratio");
                    let kt = f(j, "torque_constant");
                    let il = f(j, "current_limit");
                    ModuleBody::Joint(JointModule {
                        proximal: part(&m["proximal"]),
                        distal: part(&m["distal"]),
                        joint: JointData {
                            joint_type: JointType::Revolute,
                            delta: f(j, "delta"),
                            lower_limit: f(j, "lower_limit"),
                            upper_limit: f(j, "upper_limit"),
                            velocity_limit: 1.0,
                            torque_limit: kt * kr * il,
                            current_limit: il,
                            rotor_inertia: f(j, "rotor_inertia"),
                            gear_ratio: kr,
                            viscous_friction: f(j, "viscous_friction"),
                            coulomb_friction: f(j, "coulomb_friction"),
                            torque_constant: kt,
                            rated_torque: kt * kr * il,
                        },
                    })
                }
                "link" => ModuleBody::Link(link(&m["link"])),
                _ => ModuleBody::EndEffector(link(&m["link"])),
            };
            ModuleRecord {
                identity: Identity {
                    vendor_id: 0,
                    product_code: 0,
                    revision: 0,
                    serial: m["serial"].as_integer().unwrap() as u32,
                },
                name: heapless::String::try_from(m["name"].as_str().unwrap()).unwrap(),
                body,
            }
        })
        .collect()
}

// ---------------------------------------------------------------- random assemblies

/// Small deterministic generator (splitmix64) so that a proptest seed is one assembly.
pub struct Gen(u64);

impl Gen {
    pub fn new(seed: u64) -> Self {
        Gen(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }
    /// A length: often exactly 0 (overlapping / intersecting axes), else random.
    fn length(&mut self) -> f32 {
        if self.below(3) == 0 {
            0.0
        } else {
            self.uniform(-0.3, 0.3) as f32
        }
    }
    /// An angle: often a multiple of π/2 (parallel / perpendicular axes), else random.
    fn angle(&mut self) -> f32 {
        use std::f64::consts::FRAC_PI_2;
        match self.below(4) {
            0 => 0.0,
            1 => (FRAC_PI_2 * (self.below(4) as f64 - 1.0)) as f32,
            _ => self.uniform(-3.1, 3.1) as f32,
        }
    }
    fn mass(&mut self, massless_ok: bool) -> MassProperties {
        if massless_ok && self.below(4) == 0 {
            return MassProperties::default();
        }
        let m = self.uniform(0.1, 4.0);
        let r = Vector3::new(
            self.uniform(-0.2, 0.2),
            self.uniform(-0.2, 0.2),
            self.uniform(-0.2, 0.2),
        );
        // Random SPD barycentric inertia: principal moments satisfying the triangle inequality.
        let a = self.uniform(0.001, 0.05);
        let b = self.uniform(0.001, 0.05);
        let c = self.uniform((a - b).abs() + 1e-4, a + b);
        let rot = nalgebra::Rotation3::from_euler_angles(
            self.uniform(-3.0, 3.0),
            self.uniform(-3.0, 3.0),
            self.uniform(-3.0, 3.0),
        );
        let ic = rot.matrix()
            * Matrix3::from_diagonal(&Vector3::new(a, b, c))
            * rot.matrix().transpose();
        let io = ic + (Matrix3::identity() * r.norm_squared() - r * r.transpose()) * m;
        MassProperties {
            mass: m as f32,
            com: [r.x as f32, r.y as f32, r.z as f32],
            inertia: Inertia {
                xx: io[(0, 0)] as f32,
                yy: io[(1, 1)] as f32,
                zz: io[(2, 2)] as f32,
                xy: io[(0, 1)] as f32,
                xz: io[(0, 2)] as f32,
                yz: io[(1, 2)] as f32,
            },
        }
    }
    fn link(&mut self) -> LinkModule {
        LinkModule {
            a: self.length(),
            alpha: self.angle(),
            p: self.length(),
            n: self.length(),
            delta_in: self.angle(),
            delta_out: self.angle(),
            mass: self.mass(true),
        }
    }
    fn part(&mut self) -> Part {
        Part {
            kinematics: PartKinematics {
                a: self.length(),
                alpha: self.angle(),
                p: self.length(),
                n: self.length(),
                delta: self.angle(),
            },
            mass: self.mass(true),
        }
    }
}

fn record(serial: u32, name: &str, body: ModuleBody) -> ModuleRecord {
    ModuleRecord {
        identity: Identity {
            vendor_id: 1,
            product_code: 2,
            revision: 3,
            serial,
        },
        name: heapless::String::try_from(name).unwrap(),
        body,
    }
}

/// A random assembly: 0–2 leading links, 1–`max_joints` joints (revolute or prismatic), 0–3
/// links between joints, 0–3 trailing modules (the last possibly an end-effector).
pub fn random_assembly(seed: u64, max_joints: u64) -> Vec<ModuleRecord> {
    let mut g = Gen::new(seed);
    let mut out = Vec::new();
    let mut serial = 100;
    let mut push = |out: &mut Vec<ModuleRecord>, body: ModuleBody| {
        serial += 1;
        let name = format!("M{serial}");
        out.push(record(serial, &name, body));
    };
    for _ in 0..g.below(3) {
        let l = g.link();
        push(&mut out, ModuleBody::Link(l));
    }
    let nj = 1 + g.below(max_joints);
    for j in 0..nj {
        let joint_type = if g.below(4) == 0 {
            JointType::Prismatic
        } else {
            JointType::Revolute
        };
        let jm = JointModule {
            proximal: g.part(),
            distal: g.part(),
            joint: JointData {
                joint_type,
                delta: g.angle(),
                lower_limit: -3.0,
                upper_limit: 3.0,
                velocity_limit: 2.0,
                torque_limit: 100.0,
                current_limit: 5.0,
                rotor_inertia: g.uniform(0.0, 1e-4) as f32,
                gear_ratio: g.uniform(1.0, 150.0) as f32,
                viscous_friction: g.uniform(0.0, 10.0) as f32,
                coulomb_friction: g.uniform(0.0, 5.0) as f32,
                torque_constant: 0.05,
                rated_torque: 50.0,
            },
        };
        push(&mut out, ModuleBody::Joint(jm));
        let k = g.below(4);
        for m in 0..k {
            let l = g.link();
            let ee = j + 1 == nj && m + 1 == k && g.below(2) == 0;
            push(
                &mut out,
                if ee {
                    ModuleBody::EndEffector(l)
                } else {
                    ModuleBody::Link(l)
                },
            );
        }
    }
    out
}

/// Random joint values: revolute in (−π, π), prismatic in (−0.2, 0.2) m.
pub fn random_q(records: &[ModuleRecord], g: &mut Gen, scale: f64) -> Vec<f64> {
    records
        .iter()
        .filter_map(|r| r.joint())
        .map(|j| match j.joint.joint_type {
            JointType::Revolute => g.uniform(-3.1, 3.1) * scale,
            JointType::Prismatic => g.uniform(-0.2, 0.2) * scale,
        })
        .collect()
}

// ---------------------------------------------------------------- ground truth (§1–2)

fn tx(l: f64) -> Matrix4<f64> {
    Matrix4::new_translation(&Vector3::new(l, 0.0, 0.0))
}
fn tz(l: f64) -> Matrix4<f64> {
    Matrix4::new_translation(&Vector3::new(0.0, 0.0, l))
}
fn rx(t: f64) -> Matrix4<f64> {
    nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), t).to_homogeneous()
}
fn rz(t: f64) -> Matrix4<f64> {
    nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), t).to_homogeneous()
}
fn w(x: f32) -> f64 {
    f64::from(x)
}

/// A rigid part in the world: owning joint (None = fixed), mass, world CoM, world inertia about CoM.
pub struct WorldPart {
    pub joint: Option<usize>,
    pub mass: f64,
    pub com: Vector3<f64>,
    pub inertia: Matrix3<f64>,
}

/// The assembled geometry of §1 at q: J⁻ of every joint (z = axis), the last output frame, and
/// every rigid part (§2) in the world frame.
pub struct Truth {
    pub jminus: Vec<Matrix4<f64>>,
    pub revolute: Vec<bool>,
    pub tool: Matrix4<f64>,
    pub parts: Vec<WorldPart>,
}

fn world_part(frame: &Matrix4<f64>, mp: &MassProperties, joint: Option<usize>) -> WorldPart {
    let r: Matrix3<f64> = frame.fixed_view::<3, 3>(0, 0).into_owned();
    let t: Vector3<f64> = frame.fixed_view::<3, 1>(0, 3).into_owned();
    let m = w(mp.mass);
    let c = Vector3::new(w(mp.com[0]), w(mp.com[1]), w(mp.com[2]));
    let i = mp.inertia.to_matrix();
    let io = Matrix3::from_fn(|a, b| w(i[a][b]));
    let ic = io - (Matrix3::identity() * c.norm_squared() - c * c.transpose()) * m;
    WorldPart {
        joint,
        mass: m,
        com: t + r * c,
        inertia: r * ic * r.transpose(),
    }
}

pub fn truth(records: &[ModuleRecord], q: &[f64]) -> Truth {
    let mut t = Matrix4::identity();
    let mut jminus = Vec::new();
    let mut revolute = Vec::new();
    let mut parts = Vec::new();
    let mut current: Option<usize> = None;
    for rec in records {
        match &rec.body {
            ModuleBody::Link(l) | ModuleBody::EndEffector(l) => {
                parts.push(world_part(&t, &l.mass, current));
                t = t
                    * rz(-w(l.delta_in))
                    * tz(-w(l.p))
                    * tx(w(l.a))
                    * rx(w(l.alpha))
                    * tz(w(l.n))
                    * rz(w(l.delta_out));
            }
            ModuleBody::Joint(j) => {
                parts.push(world_part(&t, &j.proximal.mass, current));
                let k = &j.proximal.kinematics;
                t = t * rz(-w(k.delta)) * tz(-w(k.p)) * tx(w(k.a)) * rx(w(k.alpha)) * tz(w(k.n));
                jminus.push(t);
                let idx = jminus.len() - 1;
                let qi = q[idx];
                match j.joint.joint_type {
                    JointType::Revolute => {
                        revolute.push(true);
                        t *= rz(w(j.joint.delta) + qi);
                    }
                    JointType::Prismatic => {
                        revolute.push(false);
                        t = t * rz(w(j.joint.delta)) * tz(qi);
                    }
                }
                let k = &j.distal.kinematics;
                t = t * tz(-w(k.p)) * tx(w(k.a)) * rx(w(k.alpha)) * tz(w(k.n)) * rz(w(k.delta));
                current = Some(idx);
                parts.push(world_part(&t, &j.distal.mass, current));
            }
        }
    }
    Truth {
        jminus,
        revolute,
        tool: t,
        parts,
    }
}

impl Truth {
    fn axis(&self, j: usize) -> (Vector3<f64>, Vector3<f64>) {
        let m = &self.jminus[j];
        (
            m.fixed_view::<3, 1>(0, 2).into_owned(),
            m.fixed_view::<3, 1>(0, 3).into_owned(),
        )
    }

    /// Jacobians (linear at `point`, angular) of a part moved by joints 0..=owner.
    fn jacobians(
        &self,
        owner: Option<usize>,
        point: &Vector3<f64>,
    ) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = self.jminus.len();
        let mut jv = DMatrix::zeros(3, n);
        let mut jw = DMatrix::zeros(3, n);
        if let Some(k) = owner {
            for j in 0..=k {
                let (z, o) = self.axis(j);
                if self.revolute[j] {
                    jv.set_column(j, &z.cross(&(point - o)));
                    jw.set_column(j, &z);
                } else {
                    jv.set_column(j, &z);
                }
            }
        }
        (jv, jw)
    }

    /// Rigid-body inertia matrix `M = Σ J_vᵀ m J_v + J_ωᵀ I J_ω` over all parts (no rotor).
    pub fn mass_matrix(&self) -> DMatrix<f64> {
        let n = self.jminus.len();
        let mut m = DMatrix::zeros(n, n);
        for p in &self.parts {
            let (jv, jw) = self.jacobians(p.joint, &p.com);
            let iw = DMatrix::from_fn(3, 3, |a, b| p.inertia[(a, b)]);
            m += jv.transpose() * &jv * p.mass + jw.transpose() * iw * &jw;
        }
        m
    }

    /// Gravity torques: gradient of the potential `Σ m 9.81 z_c`, by Jacobians.
    pub fn gravity(&self) -> DVector<f64> {
        let n = self.jminus.len();
        let mut g = DVector::zeros(n);
        for p in &self.parts {
            let (jv, _) = self.jacobians(p.joint, &p.com);
            for j in 0..n {
                g[j] += p.mass * 9.81 * jv[(2, j)];
            }
        }
        g
    }
}

/// Rigid-body torque `M q̈ + C q̇ + g` from the ground truth, C by the Christoffel symbols of
/// finite-difference derivatives of M (central, step `h`).
pub fn truth_torque(records: &[ModuleRecord], q: &[f64], dq: &[f64], ddq: &[f64]) -> DVector<f64> {
    let n = q.len();
    let t0 = truth(records, q);
    let m = t0.mass_matrix();
    let g = t0.gravity();
    let h = 1e-6;
    let dm: Vec<DMatrix<f64>> = (0..n)
        .map(|i| {
            let mut qp = q.to_vec();
            let mut qm = q.to_vec();
            qp[i] += h;
            qm[i] -= h;
            (truth(records, &qp).mass_matrix() - truth(records, &qm).mass_matrix()) / (2.0 * h)
        })
        .collect();
    let mut c = DVector::zeros(n);
    for k in 0..n {
        let mut s = 0.0;
        for i in 0..n {
            for j in 0..n {
                s += (dm[i][(k, j)] - 0.5 * dm[k][(i, j)]) * dq[i] * dq[j];
            }
        }
        c[k] = s;
    }
    m * DVector::from_column_slice(ddq) + c + g
}

/// Whether two consecutive axes of the assembly (joint axes, and the last joint axis with the
/// tool z axis) are within the guard ε = 1e-3 of parallel or of overlapping without being so
/// exactly: the geometry the D-H table cannot represent (synthesis.md §4), from the ground truth.
pub fn near_degenerate(records: &[ModuleRecord]) -> bool {
    let q = vec![0.0; records.iter().filter(|r| r.joint().is_some()).count()];
    let t = truth(records, &q);
    let mut frames: Vec<Matrix4<f64>> = t.jminus.clone();
    frames.push(t.tool);
    frames.windows(2).any(|w| {
        let (z0, o0) = (
            w[0].fixed_view::<3, 1>(0, 2).into_owned(),
            w[0].fixed_view::<3, 1>(0, 3).into_owned(),
        );
        let (z1, o1) = (
            w[1].fixed_view::<3, 1>(0, 2).into_owned(),
            w[1].fixed_view::<3, 1>(0, 3).into_owned(),
        );
        let cross = z0.cross(&z1).norm();
        let dist = (o1 - o0).cross(&z0).norm();
        (cross > 0.0 && cross < 1e-3) || (cross < 1e-3 && dist > 0.0 && dist < 1e-3)
    })
}

/// Synthesize, or tell proptest to discard the case when synthesis refused it *and* the ground
/// truth confirms a geometry within the guard; any other failure fails the test.
pub fn synthesize_or_discard(
    records: &[ModuleRecord],
    seed: u64,
) -> Result<modrob_model::Model, proptest::test_runner::TestCaseError> {
    use modrob_model::{Model, SynthesisError, SynthesisOptions};
    match Model::from_records(records, &SynthesisOptions::default()) {
        Ok(m) => Ok(m),
        Err(SynthesisError::Inconsistent(msg)) if near_degenerate(records) => {
            Err(proptest::test_runner::TestCaseError::reject(format!(
                "seed {seed}: within the guard: {msg}"
            )))
        }
        Err(e) => Err(proptest::test_runner::TestCaseError::fail(format!(
            "synthesis refused seed {seed}: {e}"
        ))),
    }
}
