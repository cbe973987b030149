//! Kinematic (§3) and dynamic (§4) synthesis of `synthesis.md`: module records in chain order →
//! [`Model`]. Follows the note's conventions exactly (guard ε = 1e-3, sign rule of the common
//! normal, last-row rules, body composition, FK consistency check at 1e-6·L).

use nalgebra::{Matrix3, Matrix4, Vector3};
use protocol::record::{
    self as record, INERTIA_REL_TOL, JointModule, JointType, LinkModule, ModuleBody, ModuleRecord,
    Plausibility, ValidatedRecord, ValidationError, printable,
};

use super::arm::{Body, DhRow, JointInfo, Link, Model};
use super::transform::{self as tf, MassAcc, rot, rz, trans};

/// Guard of the axis-case selection and of the `|O_z|` test (§3).
pub const EPS: f64 = 1e-3;
/// Relative bound of the FK consistency check (§4), times L.
pub const CONSISTENCY_REL: f64 = 1e-6;

/// Options of [`Model::from_validated`] and [`Model::from_records`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SynthesisOptions {
    /// Warn (log + [`Model::warnings`]) instead of refusing the assembly when the D-H table
    /// does not reproduce the module chain within 1e-6·L.
    pub warn_on_inconsistency: bool,
    /// Plausible ranges every record and every synthesized body must satisfy (default: the hard
    /// bounds the modules' firmware enforces, [`Plausibility::HARD`]; tighter from a
    /// characterization file's `[plausibility]` table).
    pub plausibility: Plausibility,
}

/// Relative tolerance of the synthesized bodies' inertia checks: ten times the per-record
/// [`INERTIA_REL_TOL`], as a body sums several parts each checked to that tolerance.
pub const BODY_INERTIA_REL_TOL: f64 = 10.0 * INERTIA_REL_TOL;

/// Bound on the distance of a synthesized body's centre of mass from its D-H frame origin, in
/// units of the plausible length per part of the body: a part moves the frame by at most
/// |a| + |p| + |n| ≤ 3 L and has its CoM within √3 L of its own frame.
pub const BODY_REACH_PER_PART: f64 = 5.0;

/// Why an assembly cannot be synthesized.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SynthesisError {
    #[error("assembly has no modules")]
    Empty,
    #[error("assembly has no joint module")]
    NoJoint,
    #[error(
        "module {name} (serial {serial}) at chain position {position}: an end-effector must be the last module"
    )]
    EndEffectorNotLast {
        name: String,
        serial: u32,
        position: usize,
    },
    #[error("kinematic consistency check failed: {0}")]
    Inconsistent(String),
    /// A record breaks a validation rule or its plausible range ([`record::validate_within`], the
    /// one record validation; message: module name, serial, field).
    #[error("{0}")]
    Record(ValidationError),
    /// A synthesized body is not physical or not plausible; torque must not be enabled from it.
    #[error(
        "synthesized body {body} (from {modules}): {field}: {what}; the model is refused (no torque is enabled from it)"
    )]
    ImplausibleBody {
        /// 0 = the fixed base body, i = body of joint i.
        body: usize,
        /// The modules whose parts the body is made of, with serials and parts.
        modules: String,
        /// `mass`, `com` or `inertia_com`.
        field: &'static str,
        what: String,
    },
}

struct JointEntry<'a> {
    rec: &'a ModuleRecord,
    jm: &'a JointModule,
    after: Vec<&'a LinkModule>,
}

/// The rotation φ that turns the x axis of `f` (= F'_i) onto the D-H common normal (§3 cases).
fn choose_phi(f: &Matrix4<f64>) -> f64 {
    let r = rot(f);
    let a = r.column(2).into_owned();
    let p = trans(f);
    let cross = (a.x * a.x + a.y * a.y).sqrt(); // |z × A|
    if cross < EPS {
        if (p.x * p.x + p.y * p.y).sqrt() < EPS {
            0.0
        } else {
            let pp = r.transpose() * p;
            pp.y.atan2(pp.x)
        }
    } else {
        let mut v = Vector3::new(a.y, -a.x, 0.0);
        let key = a.y * a.y.abs() - a.x * a.x.abs();
        if key < 0.0 {
            v = -v;
        }
        let vp = r.transpose() * v;
        vp.y.atan2(vp.x)
    }
}

/// Extended D-H parameters (a, α, β, p, n) of `F = F' Rz(φ)`; β = atan2(N_y, N_x).
fn extract(f: &Matrix4<f64>) -> (f64, f64, f64, f64, f64) {
    let (nx, ny) = (f[(0, 0)], f[(1, 0)]);
    let (oz, az) = (f[(2, 1)], f[(2, 2)]);
    let (px, py, pz) = (f[(0, 3)], f[(1, 3)], f[(2, 3)]);
    let alpha = oz.atan2(az);
    let beta = ny.atan2(nx);
    let a = px * nx + py * ny;
    let (p, n) = if oz.abs() < EPS {
        (-pz, 0.0)
    } else {
        let n = (px * ny - py * nx) / oz;
        (az * n - pz, n)
    };
    (a, alpha, beta, p, n)
}

/// One D-H row as a homogeneous transform at joint value `q`.
pub fn dh_transform(row: &DhRow, q: f64) -> Matrix4<f64> {
    match row.joint {
        JointType::Revolute => {
            tf::tz(-row.p) * rz(row.gamma + q) * tf::tx(row.a) * tf::rx(row.alpha) * tf::tz(row.n)
        }
        JointType::Prismatic => {
            tf::tz(-row.p + q) * rz(row.gamma) * tf::tx(row.a) * tf::rx(row.alpha) * tf::tz(row.n)
        }
    }
}

fn joint_motion(jm: &JointModule, q: f64) -> Matrix4<f64> {
    let d = f64::from(jm.joint.delta);
    match jm.joint.joint_type {
        JointType::Revolute => rz(d + q),
        JointType::Prismatic => rz(d) * tf::tz(q),
    }
}

impl Model {
    /// Synthesize the model of the assembly whose validated module records are `records`, base
    /// first. A record validated within wider plausible ranges than
    /// [`SynthesisOptions::plausibility`] is checked against those too
    /// ([`ValidatedRecord::check_within`]); synthesis itself only checks the *assembly* (an
    /// end-effector last, at least one joint, physical bodies, the FK consistency).
    ///
    /// Errors name the offending module (name, serial, field) or, for the FK consistency check,
    /// the two joints of the first deviating D-H row. Nothing is half-built: on error no model.
    pub fn from_validated(
        records: &[ValidatedRecord],
        opts: &SynthesisOptions,
    ) -> Result<Model, SynthesisError> {
        if records.is_empty() {
            return Err(SynthesisError::Empty);
        }
        for r in records {
            r.check_within(&opts.plausibility)
                .map_err(SynthesisError::Record)?;
        }
        let refs: Vec<&ModuleRecord> = records.iter().map(ValidatedRecord::record).collect();
        Self::synthesize(&refs, opts)
    }

    /// [`Model::from_validated`] of records not validated yet: each is validated first
    /// ([`record::validate_within`] with [`SynthesisOptions::plausibility`]), the first invalid
    /// one refuses the assembly with [`SynthesisError::Record`].
    pub fn from_records(
        records: &[ModuleRecord],
        opts: &SynthesisOptions,
    ) -> Result<Model, SynthesisError> {
        if records.is_empty() {
            return Err(SynthesisError::Empty);
        }
        for r in records {
            record::validate_within(r, &opts.plausibility).map_err(SynthesisError::Record)?;
        }
        let refs: Vec<&ModuleRecord> = records.iter().collect();
        Self::synthesize(&refs, opts)
    }

    /// Synthesis proper, after the per-record validation; ends with the whole-model check.
    fn synthesize(
        records: &[&ModuleRecord],
        opts: &SynthesisOptions,
    ) -> Result<Model, SynthesisError> {
        // Split the chain: leading links, then joints each with the links that follow them.
        let mut leading: Vec<&LinkModule> = Vec::new();
        let mut joints: Vec<JointEntry> = Vec::new();
        for (pos, &rec) in records.iter().enumerate() {
            match &rec.body {
                ModuleBody::Joint(jm) => joints.push(JointEntry {
                    rec,
                    jm,
                    after: Vec::new(),
                }),
                ModuleBody::Link(l) | ModuleBody::EndEffector(l) => {
                    if matches!(rec.body, ModuleBody::EndEffector(_)) && pos + 1 != records.len() {
                        return Err(SynthesisError::EndEffectorNotLast {
                            name: rec.name.to_string(),
                            serial: rec.identity.serial,
                            position: pos,
                        });
                    }
                    match joints.last_mut() {
                        Some(j) => j.after.push(l),
                        None => leading.push(l),
                    }
                }
            }
        }
        let nj = joints.len();
        if nj == 0 {
            return Err(SynthesisError::NoJoint);
        }

        // §3: base transform and body 0.
        let mut base = Matrix4::identity();
        let mut body0 = MassAcc {
            mass: 0.0,
            com: Vector3::zeros(),
            inertia: Matrix3::zeros(),
        };
        for l in &leading {
            body0.add(&MassAcc::from_record(&l.mass));
            let a = tf::link(l);
            body0.move_to(&a);
            base *= a;
        }
        body0.add(&MassAcc::from_record(&joints[0].jm.proximal.mass));
        let a_pl1 = tf::proximal(&joints[0].jm.proximal);
        body0.move_to(&a_pl1);
        base *= a_pl1;

        // §3: rows; §4: bodies.
        let mut rows = Vec::with_capacity(nj);
        let mut bodies = Vec::with_capacity(nj);
        let mut phi_prev = 0.0;
        let mut tool = Matrix4::identity();
        for i in 0..nj {
            let e = &joints[i];
            let jm = e.jm;
            let delta_j = f64::from(jm.joint.delta);
            let mut body = MassAcc::from_record(&jm.distal.mass);
            let last = i + 1 == nj;
            let (a, alpha, gamma, p, n, phi);
            if !last || !e.after.is_empty() {
                // F'_i = A^dl · Π A^l · (A^pl_{i+1} | last trailing link without Rz(δ_out)).
                let mut fp = tf::distal(&jm.distal);
                let (middle, closing): (&[&LinkModule], Matrix4<f64>) = if !last {
                    (&e.after[..], tf::proximal(&joints[i + 1].jm.proximal))
                } else {
                    let k = e.after.len();
                    (&e.after[..k - 1], tf::link_without_out(e.after[k - 1]))
                };
                for l in middle {
                    let al = tf::link(l);
                    fp *= al;
                    body.add(&MassAcc::from_record(&l.mass));
                    body.move_to(&al);
                }
                fp *= closing;
                phi = choose_phi(&fp);
                let f = fp * rz(phi);
                let (a_, alpha_, beta, p_, n_) = extract(&f);
                (a, alpha, p, n) = (a_, alpha_, p_, n_);
                gamma = beta + delta_j - phi_prev;
                let closing_mass = if !last {
                    &joints[i + 1].jm.proximal.mass
                } else {
                    &e.after[e.after.len() - 1].mass
                };
                body.add(&MassAcc::from_record(closing_mass));
                body.move_to(&(closing * rz(phi)));
                if last {
                    let out = f64::from(e.after[e.after.len() - 1].delta_out);
                    tool = rz(-phi) * rz(out);
                }
            } else {
                let k = &jm.distal.kinematics;
                a = f64::from(k.a);
                alpha = f64::from(k.alpha);
                p = f64::from(k.p);
                n = f64::from(k.n);
                gamma = delta_j - phi_prev;
                let ddl = f64::from(k.delta);
                phi = -ddl;
                body.move_to(&rz(-ddl));
                tool = rz(ddl);
            }
            let n_prev = rows.last().map(|r: &DhRow| r.n).unwrap_or(0.0);
            rows.push(DhRow {
                joint: jm.joint.joint_type,
                a,
                alpha,
                gamma,
                p,
                n,
                d: n_prev - p,
            });
            bodies.push(Body {
                mass: body.mass,
                com: body.com,
                inertia_com: body.inertia_com(),
            });
            phi_prev = phi;
        }

        let joint_infos: Vec<JointInfo> = joints
            .iter()
            .map(|e| {
                let d = &e.jm.joint;
                let kr = f64::from(d.gear_ratio);
                JointInfo {
                    name: e.rec.name.to_string(),
                    serial: e.rec.identity.serial,
                    joint_type: d.joint_type,
                    rotor: kr * kr * f64::from(d.rotor_inertia),
                    viscous: f64::from(d.viscous_friction),
                    coulomb: f64::from(d.coulomb_friction),
                    lower: f64::from(d.lower_limit),
                    upper: f64::from(d.upper_limit),
                    velocity_limit: f64::from(d.velocity_limit),
                    torque_limit: f64::from(d.torque_limit),
                }
            })
            .collect();

        let links = rows
            .iter()
            .zip(&bodies)
            .map(|(r, b)| Link {
                revolute: r.joint == JointType::Revolute,
                gamma: r.gamma,
                cos_gamma: r.gamma.cos(),
                sin_gamma: r.gamma.sin(),
                cos_alpha: r.alpha.cos(),
                sin_alpha: r.alpha.sin(),
                a: r.a,
                p: r.p,
                n: r.n,
                mass: b.mass,
                com: b.com,
                first_moment: b.com * b.mass,
                inertia_com: b.inertia_com,
            })
            .collect();

        let base_rot = rot(&base);
        let mut model = Model {
            base,
            base_rot,
            base_pos: trans(&base),
            rows,
            bodies,
            base_body: Body {
                mass: body0.mass,
                com: body0.com,
                inertia_com: body0.inertia_com(),
            },
            tool,
            joints: joint_infos,
            links,
            gravity0: base_rot.transpose() * Vector3::new(0.0, 0.0, 9.81),
            warnings: Vec::new(),
            body_modules: body_modules(records),
        };

        check_bodies(&model, &leading, &joints, &opts.plausibility)?;
        if let Some(msg) = consistency(&model, &leading, &joints) {
            if opts.warn_on_inconsistency {
                log::warn!("{msg}");
                model.warnings.push(msg);
            } else {
                return Err(SynthesisError::Inconsistent(msg));
            }
        }
        Ok(model)
    }
}

fn module_label(rec: &ModuleRecord, part: &str) -> String {
    format!(
        "{} (serial {}) {part}",
        printable(&rec.name),
        rec.identity.serial
    )
}

/// Names of the modules each body is made of, body 0 first: body 0 = the leading links and joint
/// 1 (its proximal part); body i = joint i (distal part), the links after it and joint i+1
/// (proximal part) if any.
fn body_modules(records: &[&ModuleRecord]) -> Vec<Vec<String>> {
    let mut bodies = vec![Vec::new()];
    for rec in records {
        let name = record::printable(&rec.name).to_string();
        if let Some(b) = bodies.last_mut() {
            b.push(name.clone());
        }
        if matches!(rec.body, ModuleBody::Joint(_)) {
            bodies.push(vec![name]);
        }
    }
    bodies
}

/// The whole-model check: every body (base body 0 and bodies 1..N) has a finite, non-negative mass
/// within the plausible mass per part, a finite CoM within [`BODY_REACH_PER_PART`] plausible lengths
/// per part of its frame origin, and a finite inertia about its CoM that is zero for a massless body
/// and otherwise positive semidefinite, satisfies the triangle inequality (tolerance
/// [`BODY_INERTIA_REL_TOL`] of `|tr I_c| + 2 m |c|²`) and is at most `m r²` for the reach r.
/// Errors name the body and the modules (serial, part) it is made of.
fn check_bodies(
    model: &Model,
    leading: &[&LinkModule],
    joints: &[JointEntry],
    bounds: &Plausibility,
) -> Result<(), SynthesisError> {
    for i in 0..=joints.len() {
        // Modules of body i: body 0 = leading links + proximal part of joint 1; body i = distal part
        // of joint i + the links after it + the proximal part of joint i+1.
        let (body, parts, modules) = if i == 0 {
            let mut names: Vec<String> = Vec::new();
            if !leading.is_empty() {
                names.push(format!("{} leading link module(s)", leading.len()));
            }
            names.push(module_label(joints[0].rec, "proximal"));
            (model.base_body(), leading.len() + 1, names.join(", "))
        } else {
            let e = &joints[i - 1];
            let mut names = vec![module_label(e.rec, "distal")];
            if !e.after.is_empty() {
                names.push(format!("{} link module(s) after it", e.after.len()));
            }
            let mut parts = 1 + e.after.len();
            if let Some(next) = joints.get(i) {
                names.push(module_label(next.rec, "proximal"));
                parts += 1;
            }
            (&model.bodies()[i - 1], parts, names.join(", "))
        };
        check_body(body, parts as f64, bounds).map_err(|(field, what)| {
            SynthesisError::ImplausibleBody {
                body: i,
                modules,
                field,
                what,
            }
        })?;
    }
    Ok(())
}

/// One body of [`check_bodies`]: `Err((field, why))`.
pub(crate) fn check_body(
    b: &super::arm::Body,
    parts: f64,
    bounds: &Plausibility,
) -> Result<(), (&'static str, String)> {
    let max_mass = bounds.max_mass_kg * parts;
    let reach = BODY_REACH_PER_PART * bounds.max_length_m * parts;
    if !b.mass.is_finite() || b.mass < 0.0 || b.mass > max_mass {
        return Err((
            "mass",
            format!(
                "{:e} kg is not a finite mass in [0, {max_mass}] kg ({parts} part(s) of at most {} kg)",
                b.mass, bounds.max_mass_kg
            ),
        ));
    }
    let c = b.com.norm();
    if !c.is_finite() || c > reach {
        return Err((
            "com",
            format!(
                "|com| = {c:e} m is not finite or beyond the plausible reach {reach} m of {parts} part(s)"
            ),
        ));
    }
    let ic = &b.inertia_com;
    if ic.iter().any(|v| !v.is_finite()) {
        return Err((
            "inertia_com",
            format!(
                "inertia about the centre of mass is not finite: {:?}",
                ic.as_slice()
            ),
        ));
    }
    if b.mass == 0.0 {
        let max = ic.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        if max > 1e-12 {
            return Err((
                "inertia_com",
                format!("massless body with inertia {max:e} kg*m^2 about its centre of mass"),
            ));
        }
        return Ok(());
    }
    let sym = (ic + ic.transpose()) * 0.5;
    let mut l: Vec<f64> = sym.symmetric_eigenvalues().iter().copied().collect();
    l.sort_by(f64::total_cmp);
    let scale = ic.trace().abs() + 2.0 * b.mass * c * c;
    let tol = BODY_INERTIA_REL_TOL * scale;
    let max_moment = b.mass * reach * reach;
    if l[2] > max_moment + tol {
        return Err((
            "inertia_com",
            format!(
                "principal moment {:e} kg*m^2 about the centre of mass exceeds m r^2 = {max_moment:e} kg*m^2 (mass {} kg, reach {reach} m)",
                l[2], b.mass
            ),
        ));
    }
    if l[0] < -tol {
        return Err((
            "inertia_com",
            format!(
                "principal moments about the centre of mass {:e}, {:e}, {:e} kg*m^2: one is negative (not positive semidefinite)",
                l[0], l[1], l[2]
            ),
        ));
    }
    if l[2] > l[0] + l[1] + tol {
        return Err((
            "inertia_com",
            format!(
                "principal moments about the centre of mass {:e}, {:e}, {:e} kg*m^2 violate the triangle inequality",
                l[0], l[1], l[2]
            ),
        ));
    }
    Ok(())
}

/// The q-independent pieces of the module chain of §1: the leading links' product, and per joint
/// its proximal transform and its distal part times the links that follow it.
struct Chain {
    lead: Matrix4<f64>,
    joints: Vec<(Matrix4<f64>, Matrix4<f64>)>,
}

impl Chain {
    fn new(leading: &[&LinkModule], joints: &[JointEntry]) -> Self {
        let lead = leading
            .iter()
            .fold(Matrix4::identity(), |t, l| t * tf::link(l));
        let joints = joints
            .iter()
            .map(|e| {
                let after = e
                    .after
                    .iter()
                    .fold(tf::distal(&e.jm.distal), |t, l| t * tf::link(l));
                (tf::proximal(&e.jm.proximal), after)
            })
            .collect();
        Chain { lead, joints }
    }

    /// J⁻ of every joint in W at `q`, and the last output frame.
    fn frames(&self, entries: &[JointEntry], q: &[f64]) -> (Vec<Matrix4<f64>>, Matrix4<f64>) {
        let mut t = self.lead;
        let mut jminus = Vec::with_capacity(self.joints.len());
        for (((prox, after), e), qi) in self.joints.iter().zip(entries).zip(q) {
            t *= prox;
            jminus.push(t);
            t = t * joint_motion(e.jm, *qi) * after;
        }
        (jminus, t)
    }
}

/// §4 FK consistency check: D-H frames vs. the module chain of §1 at q = 0 and two further
/// configurations. Origins are compared in m; z axes (and the tool's axes) are compared as the
/// displacement of a point at lever arm L, so both are bounded by `1e-6·L`. Returns the message
/// for the first deviating row (in chain order, first configuration first).
fn consistency(model: &Model, leading: &[&LinkModule], joints: &[JointEntry]) -> Option<String> {
    let nj = joints.len();
    let configs: [Vec<f64>; 3] = [
        vec![0.0; nj],
        (0..nj)
            .map(|i| match joints[i].jm.joint.joint_type {
                JointType::Revolute => 0.7 + 0.45 * i as f64,
                JointType::Prismatic => 0.05 + 0.01 * i as f64,
            })
            .collect(),
        (0..nj)
            .map(|i| match joints[i].jm.joint.joint_type {
                JointType::Revolute => -1.3 + 0.8 * i as f64,
                JointType::Prismatic => -0.03 * (i as f64 + 1.0),
            })
            .collect(),
    ];
    let chain = Chain::new(leading, joints);
    let (j0, out0) = chain.frames(joints, &configs[0]);
    let length = j0
        .iter()
        .map(|j| trans(j).norm())
        .chain(core::iter::once(trans(&out0).norm()))
        .fold(0.1_f64, f64::max);
    let bound = CONSISTENCY_REL * length;
    let joint_name = |i: usize| {
        format!(
            "joint {} ({}, serial {})",
            i + 1,
            joints[i].rec.name,
            joints[i].rec.identity.serial
        )
    };
    // `Tx(a) Rx(α) Tz(n)` of every row, independent of q.
    let posts: Vec<Matrix4<f64>> = model
        .rows
        .iter()
        .map(|r| tf::tx(r.a) * tf::rx(r.alpha) * tf::tz(r.n))
        .collect();
    for q in &configs {
        let (jminus, out) = chain.frames(joints, q);
        let mut d = model.base;
        for (i, ((row, qi), post)) in model.rows.iter().zip(q).zip(&posts).enumerate() {
            let (z, theta) = match row.joint {
                JointType::Revolute => (-row.p, row.gamma + qi),
                JointType::Prismatic => (-row.p + qi, row.gamma),
            };
            let mut head = rz(theta);
            head[(2, 3)] = z; // Tz(z) Rz(θ)
            d = d * head * post;
            let (dev, what) = if i + 1 < nj {
                let want = &jminus[i + 1];
                let dev_o = (trans(&d) - trans(want)).norm();
                let dev_z = (d.fixed_view::<3, 1>(0, 2) - want.fixed_view::<3, 1>(0, 2)).norm();
                (
                    dev_o.max(dev_z * length),
                    format!(
                        "D-H row {} between {} and {}",
                        i + 1,
                        joint_name(i),
                        joint_name(i + 1)
                    ),
                )
            } else {
                let tool = d * model.tool;
                let dev_o = (trans(&tool) - trans(&out)).norm();
                let dev_r = (rot(&tool) - rot(&out)).abs().max();
                (
                    dev_o.max(dev_r * length),
                    format!(
                        "D-H row {} between {} and the tool axis",
                        i + 1,
                        joint_name(i)
                    ),
                )
            };
            if dev > bound || !dev.is_finite() {
                return Some(format!(
                    "{what}: D-H forward kinematics deviates from the module chain by {dev:.3e} m at q = {q:?} (bound 1e-6·L = {bound:.3e} m, L = {length:.4} m); axes within the guard ε = 1e-3 of parallel without being parallel cannot be represented"
                ));
            }
        }
    }
    None
}

#[cfg(test)]
mod plausibility_tests {
    use super::*;
    use crate::arm::Body;

    fn lwa4p_i() -> Vec<ModuleRecord> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../data/modules/schunk-lwa4p.toml");
        modrob_records::characterization::load_assembly(&path, "I").unwrap()
    }

    fn set_l1_a(recs: &mut [ModuleRecord], a: f32) {
        match &mut recs[2].body {
            ModuleBody::Link(l) => l.a = a,
            _ => panic!("module 3 of assembly I is the link L1"),
        }
    }

    #[test]
    fn bodies_are_named_by_their_modules() {
        let m = Model::from_records(&lwa4p_i(), &SynthesisOptions::default()).unwrap();
        let want: [&[&str]; 7] = [
            &["PB1.1"],
            &["PB1.1", "PB1.2"],
            &["PB1.2", "L1", "PB2.1"],
            &["PB2.1", "PB2.2"],
            &["PB2.2", "L2", "PB3.1"],
            &["PB3.1", "PB3.2"],
            &["PB3.2", "EE"],
        ];
        assert_eq!(
            m.body_modules(),
            want.map(|b| b.iter().map(|s| s.to_string()).collect::<Vec<_>>())
        );
    }

    #[test]
    fn a_huge_link_length_is_refused_per_record_naming_serial_and_field() {
        let mut recs = lwa4p_i();
        set_l1_a(&mut recs, 3e38);
        match Model::from_records(&recs, &SynthesisOptions::default()) {
            Err(SynthesisError::Record(e)) => {
                assert_eq!((e.serial, e.field), (1007, "link.a"), "{e}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn the_whole_model_check_refuses_the_body_the_huge_link_makes() {
        // Past the per-record checks (as a caller skipping them would be), synthesis of the
        // issue's record gives body 2 a CoM ~1e38 m away and a negative inertia about it.
        let mut recs = lwa4p_i();
        set_l1_a(&mut recs, 3e38);
        let refs: Vec<&ModuleRecord> = recs.iter().collect();
        match Model::synthesize(&refs, &SynthesisOptions::default()) {
            Err(e @ SynthesisError::ImplausibleBody { .. }) => {
                let msg = e.to_string();
                let SynthesisError::ImplausibleBody { body, modules, .. } = &e else {
                    unreachable!()
                };
                assert_eq!(*body, 2, "{msg}");
                assert!(
                    modules.contains("serial 1002") && modules.contains("serial 1003"),
                    "{msg}"
                );
                assert!(msg.contains("no torque is enabled"), "{msg}");
            }
            other => panic!("{other:?}"),
        }
        // The unmodified assembly passes the same check.
        let recs = lwa4p_i();
        let refs: Vec<&ModuleRecord> = recs.iter().collect();
        assert!(Model::synthesize(&refs, &SynthesisOptions::default()).is_ok());
    }

    #[test]
    fn a_file_bound_tighter_than_the_hard_one_refuses_a_heavy_body() {
        // A 3 kg bound (tighter than the hard 1000 kg) refuses PB1.1's 3.9 kg distal part, the
        // first part over it in chain order, naming it.
        let opts = SynthesisOptions {
            plausibility: Plausibility {
                max_length_m: 10.0,
                max_mass_kg: 3.0,
            },
            ..SynthesisOptions::default()
        };
        match Model::from_records(&lwa4p_i(), &opts) {
            Err(SynthesisError::Record(e)) => {
                assert_eq!((e.serial, e.field), (1001, "distal.mass"), "{e}")
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn validated_records_are_checked_against_tighter_synthesis_bounds() {
        // Validated within the hard bounds; the options' 3 kg bound refuses PB1.1's 3.9 kg
        // distal part as `from_records` does. The same records synthesize with the defaults.
        let validated: Vec<ValidatedRecord> = lwa4p_i()
            .into_iter()
            .map(|r| ValidatedRecord::new(r).unwrap())
            .collect();
        let opts = SynthesisOptions {
            plausibility: Plausibility {
                max_length_m: 10.0,
                max_mass_kg: 3.0,
            },
            ..SynthesisOptions::default()
        };
        match Model::from_validated(&validated, &opts) {
            Err(SynthesisError::Record(e)) => {
                assert_eq!((e.serial, e.field), (1001, "distal.mass"), "{e}")
            }
            other => panic!("{other:?}"),
        }
        let direct = Model::from_records(&lwa4p_i(), &SynthesisOptions::default()).unwrap();
        let model = Model::from_validated(&validated, &SynthesisOptions::default()).unwrap();
        assert_eq!(model.dof(), direct.dof());
        assert!(Model::from_validated(&[], &SynthesisOptions::default()).is_err());
    }

    fn body(mass: f64, com: [f64; 3], ic: [f64; 3]) -> Body {
        Body {
            mass,
            com: Vector3::from(com),
            inertia_com: Matrix3::from_diagonal(&Vector3::from(ic)),
        }
    }

    #[test]
    fn check_body_refuses_each_kind_of_unphysical_body() {
        let b = Plausibility::HARD;
        assert_eq!(
            check_body(&body(3.0, [0.1, 0.0, 0.0], [0.02, 0.03, 0.04]), 2.0, &b),
            Ok(())
        );
        assert_eq!(check_body(&body(0.0, [0.0; 3], [0.0; 3]), 1.0, &b), Ok(()));
        let cases = [
            (body(f64::NAN, [0.0; 3], [1.0; 3]), "mass"),
            (body(-1.0, [0.0; 3], [1.0; 3]), "mass"),
            (body(3000.0, [0.0; 3], [1.0; 3]), "mass"),
            (body(1.0, [f64::NAN, 0.0, 0.0], [1.0; 3]), "com"),
            (body(1.0, [1e38, 0.0, 0.0], [1.0; 3]), "com"),
            (body(1.0, [0.0; 3], [f64::NAN, 1.0, 1.0]), "inertia_com"),
            (body(1.0, [0.0; 3], [-6.7e46, 1.0, 1.0]), "inertia_com"),
            (body(1.0, [0.0; 3], [-0.01, 0.02, 0.02]), "inertia_com"),
            (body(1.0, [0.0; 3], [0.01, 0.01, 0.05]), "inertia_com"),
            (body(1.0, [0.0; 3], [1e9, 1e9, 1e9]), "inertia_com"),
            (body(0.0, [0.0; 3], [0.01, 0.01, 0.01]), "inertia_com"),
        ];
        for (k, (bd, field)) in cases.iter().enumerate() {
            match check_body(bd, 2.0, &b) {
                Err((f, why)) => assert_eq!(f, *field, "case {k}: {why}"),
                Ok(()) => panic!("case {k} accepted: {bd:?}"),
            }
        }
    }
}
