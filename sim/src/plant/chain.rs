//! The assembled arm as rigid bodies composed directly from the module transforms
//! (synthesis.md §1–2). No D-H table anywhere: each moving body lives in its joint's frame J⁺.

use nalgebra::{Isometry3, Vector3};
use protocol::record::{JointType, MassProperties, ModuleBody, ModuleRecord};

use super::PlantError;
use super::inertial::{Inertial, distal_transform, link_transform, proximal_transform};

/// Gravitational acceleration magnitude, m/s²; gravity points along −z of the world frame W.
pub const GRAVITY: f64 = 9.81;

/// One joint of the chain, widened from its record.
#[derive(Clone, Debug, PartialEq)]
pub struct JointInfo {
    /// Serial number of the joint's module.
    pub serial: u32,
    /// Name of the joint's module.
    pub name: String,
    /// Revolute (q in rad) or prismatic (q in m).
    pub joint_type: JointType,
    /// δ^J, rad: offset of the joint variable about the joint axis.
    pub delta: f64,
    /// Reflected rotor inertia `k_r² I_m`, kg·m² (kg), added to the inertia matrix diagonal.
    pub reflected_inertia: f64,
    /// Lower / upper position limit, rad (m).
    pub lower_limit: f64,
    /// Upper position limit, rad (m).
    pub upper_limit: f64,
    /// Effective torque (force) limit, N·m (N): the smaller of the record's `torque_limit` and
    /// the actuator map at the current limit, `k_τ k_r I_max`, over those that are given (> 0).
    pub torque_limit: f64,
    /// Nominal viscous friction β_v from the record (paper Eq. 2), N·m·s/rad.
    pub viscous_friction: f64,
    /// Nominal Coulomb friction β_c from the record (paper Eq. 2), N·m.
    pub coulomb_friction: f64,
}

/// The composed kinematic chain with its moving bodies.
///
/// Frames: W is the frame the first module is mounted on (gravity −9.81 m/s² along its z).
/// J⁻_j / J⁺_j are joint j's frames before / after the joint motion (z = joint axis); body j is
/// everything rigidly attached to J⁺_j: the distal part of joint j, the link modules after it and
/// the proximal part of joint j+1 (for the last joint: every trailing module), synthesis.md §2.
#[derive(Clone, Debug)]
pub struct Chain {
    pub(crate) joints: Vec<JointInfo>,
    /// Body j, expressed in J⁺_j.
    pub(crate) bodies: Vec<Inertial>,
    /// Pose of J⁻_0 in W (leading link modules and the first proximal part).
    pub(crate) base: Isometry3<f64>,
    /// Pose of J⁻_{j+1} in J⁺_j, for j = 0..N−1.
    pub(crate) next: Vec<Isometry3<f64>>,
    /// Pose of the tool frame (last module's output frame) in J⁺_{N−1}.
    pub(crate) tool: Isometry3<f64>,
}

struct Ctx<'a> {
    index: usize,
    record: &'a ModuleRecord,
}

impl Ctx<'_> {
    fn err(&self, field: &'static str, value: f64, reason: &'static str) -> PlantError {
        PlantError::InvalidField {
            index: self.index,
            serial: self.record.identity.serial,
            name: self.record.name.as_str().to_owned(),
            field,
            value,
            reason,
        }
    }

    fn finite(&self, field: &'static str, v: f32) -> Result<f64, PlantError> {
        if v.is_finite() {
            Ok(f64::from(v))
        } else {
            Err(self.err(field, f64::from(v), "not a finite number"))
        }
    }

    fn non_negative(&self, field: &'static str, v: f32) -> Result<f64, PlantError> {
        let x = self.finite(field, v)?;
        if x < 0.0 {
            return Err(self.err(field, x, "must be >= 0"));
        }
        Ok(x)
    }

    /// Checks a part's mass properties: finite, m ≥ 0, barycentric tensor positive
    /// semi-definite (within f32 rounding).
    fn mass(&self, prefix: [&'static str; 3], mp: &MassProperties) -> Result<Inertial, PlantError> {
        let [mass_f, com_f, inertia_f] = prefix;
        self.non_negative(mass_f, mp.mass)?;
        for c in mp.com {
            self.finite(com_f, c)?;
        }
        let i = mp.inertia;
        for v in [i.xx, i.yy, i.zz, i.xy, i.xz, i.yz] {
            self.finite(inertia_f, v)?;
        }
        let inertial = Inertial::from_record(mp);
        let scale = inertial.inertia_origin().abs().max() + 1e-12;
        let min_eig = inertial
            .inertia_com
            .symmetric_eigenvalues()
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        if min_eig < -1e-5 * scale {
            return Err(self.err(
                inertia_f,
                min_eig,
                "inertia about the centre of mass (tensor − m S(r)ᵀS(r)) is not positive semi-definite",
            ));
        }
        Ok(inertial)
    }

    fn link_fields(&self, l: &protocol::record::LinkModule) -> Result<(), PlantError> {
        for (f, v) in [
            ("link.a", l.a),
            ("link.alpha", l.alpha),
            ("link.p", l.p),
            ("link.n", l.n),
            ("link.delta_in", l.delta_in),
            ("link.delta_out", l.delta_out),
        ] {
            self.finite(f, v)?;
        }
        Ok(())
    }

    fn part_fields(
        &self,
        names: [&'static str; 5],
        k: &protocol::record::PartKinematics,
    ) -> Result<(), PlantError> {
        for (f, v) in names.into_iter().zip([k.a, k.alpha, k.p, k.n, k.delta]) {
            self.finite(f, v)?;
        }
        Ok(())
    }
}

const LINK_MASS: [&str; 3] = ["link.mass", "link.com", "link.inertia"];
const PROX_MASS: [&str; 3] = ["proximal.mass", "proximal.com", "proximal.inertia"];
const DIST_MASS: [&str; 3] = ["distal.mass", "distal.com", "distal.inertia"];
const PROX_KIN: [&str; 5] = [
    "proximal.a",
    "proximal.alpha",
    "proximal.p",
    "proximal.n",
    "proximal.delta",
];
const DIST_KIN: [&str; 5] = [
    "distal.a",
    "distal.alpha",
    "distal.p",
    "distal.n",
    "distal.delta",
];

impl Chain {
    /// Composes the chain from module records in chain order (base first).
    ///
    /// Every value is checked before anything is built: finite, masses, rotor inertias and
    /// friction ≥ 0, gear ratio > 0, lower ≤ upper limit, a positive torque limit (record
    /// `torque_limit` or `k_τ k_r I_max`), barycentric inertias positive semi-definite, an
    /// end-effector only as the last module, at least one joint.
    pub fn from_records(records: &[ModuleRecord]) -> Result<Chain, PlantError> {
        if !records.iter().any(|r| r.joint().is_some()) {
            return Err(PlantError::NoJoints {
                modules: records.len(),
            });
        }
        let mut joints = Vec::new();
        let mut bodies = Vec::new();
        let mut next = Vec::new();
        let mut base = Isometry3::identity();
        // Pose of the current module's input frame in the current body's frame (J⁺ of the last
        // joint, or W before the first joint), and the current body's mass so far.
        let mut t = Isometry3::identity();
        let mut body = Inertial::ZERO;
        let mut have_joint = false;
        for (index, record) in records.iter().enumerate() {
            let ctx = Ctx { index, record };
            match &record.body {
                ModuleBody::Link(l) | ModuleBody::EndEffector(l) => {
                    if matches!(record.body, ModuleBody::EndEffector(_))
                        && index + 1 < records.len()
                    {
                        return Err(PlantError::EndEffectorNotLast {
                            index,
                            serial: record.identity.serial,
                            name: record.name.as_str().to_owned(),
                            after: records.len() - index - 1,
                        });
                    }
                    ctx.link_fields(l)?;
                    let m = ctx.mass(LINK_MASS, &l.mass)?;
                    body = body.combined(&m.transformed(&t));
                    t *= link_transform(l);
                }
                ModuleBody::Joint(jm) => {
                    ctx.part_fields(PROX_KIN, &jm.proximal.kinematics)?;
                    ctx.part_fields(DIST_KIN, &jm.distal.kinematics)?;
                    let prox = ctx.mass(PROX_MASS, &jm.proximal.mass)?;
                    let dist = ctx.mass(DIST_MASS, &jm.distal.mass)?;
                    let info = joint_info(&ctx)?;
                    // Close the current body with the proximal part, then start the next one.
                    body = body.combined(&prox.transformed(&t));
                    t *= proximal_transform(&jm.proximal.kinematics);
                    if have_joint {
                        bodies.push(body);
                        next.push(t);
                    } else {
                        base = t; // body 0 is fixed: its mass does not enter the dynamics
                    }
                    have_joint = true;
                    let a_dl = distal_transform(&jm.distal.kinematics);
                    body = dist.transformed(&a_dl);
                    t = a_dl;
                    joints.push(info);
                }
            }
        }
        bodies.push(body);
        Ok(Chain {
            joints,
            bodies,
            base,
            next,
            tool: t,
        })
    }

    /// Number of joints N.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The joints, base first.
    pub fn joints(&self) -> &[JointInfo] {
        &self.joints
    }

    /// Moving body j expressed in its joint's frame J⁺_j (mass kg, CoM m, inertia about the CoM).
    pub fn bodies(&self) -> &[Inertial] {
        &self.bodies
    }

    /// Adds a rigid payload to the last body. `payload` is expressed in the tool frame (the
    /// last module's output frame): mass kg, CoM m, inertia about its CoM kg·m².
    pub fn add_payload(&mut self, payload: &Inertial) {
        let p = payload.transformed(&self.tool);
        if let Some(last) = self.bodies.last_mut() {
            *last = last.combined(&p);
        }
    }

    /// Pose of the tool frame (the last module's output frame) in J⁺ of the last joint.
    pub fn tool_offset(&self) -> Isometry3<f64> {
        self.tool
    }

    /// Largest distance of a joint point or the tool origin from W at q = 0, m (at least 0.1):
    /// the length scale for relative tolerances.
    pub fn reach(&self) -> f64 {
        let q = vec![0.0; self.dof()];
        let mut l: f64 = 0.1;
        for f in self.joint_frames(&q) {
            l = l.max(f.translation.vector.norm());
        }
        l.max(self.tool_pose(&q).translation.vector.norm())
    }
}

fn joint_info(ctx: &Ctx<'_>) -> Result<JointInfo, PlantError> {
    let Some(jm) = ctx.record.joint() else {
        unreachable!("joint_info is called for joint modules only")
    };
    let j = &jm.joint;
    let delta = ctx.finite("joint.delta", j.delta)?;
    let lower = ctx.finite("joint.lower_limit", j.lower_limit)?;
    let upper = ctx.finite("joint.upper_limit", j.upper_limit)?;
    if lower > upper {
        return Err(ctx.err("joint.lower_limit", lower, "greater than joint.upper_limit"));
    }
    let rotor = ctx.non_negative("joint.rotor_inertia", j.rotor_inertia)?;
    let kr = ctx.finite("joint.gear_ratio", j.gear_ratio)?;
    if kr <= 0.0 {
        return Err(ctx.err("joint.gear_ratio", kr, "must be > 0"));
    }
    let bv = ctx.non_negative("joint.viscous_friction", j.viscous_friction)?;
    let bc = ctx.non_negative("joint.coulomb_friction", j.coulomb_friction)?;
    let tl = ctx.non_negative("joint.torque_limit", j.torque_limit)?;
    let kt = ctx.non_negative("joint.torque_constant", j.torque_constant)?;
    let il = ctx.non_negative("joint.current_limit", j.current_limit)?;
    let by_current = kt * kr * il;
    let limit = match (tl > 0.0, by_current > 0.0) {
        (true, true) => tl.min(by_current),
        (true, false) => tl,
        (false, true) => by_current,
        (false, false) => {
            return Err(ctx.err(
                "joint.torque_limit",
                tl,
                "no torque limit: torque_limit and torque_constant × gear_ratio × current_limit are both 0",
            ));
        }
    };
    Ok(JointInfo {
        serial: ctx.record.identity.serial,
        name: ctx.record.name.as_str().to_owned(),
        joint_type: j.joint_type,
        delta,
        reflected_inertia: kr * kr * rotor,
        lower_limit: lower,
        upper_limit: upper,
        torque_limit: limit,
        viscous_friction: bv,
        coulomb_friction: bc,
    })
}

/// Joint motion J⁻ → J⁺: revolute `Rz(δ^J + q)`, prismatic `Rz(δ^J) Tz(q)` (synthesis.md §1).
pub(crate) fn joint_motion(j: &JointInfo, q: f64) -> Isometry3<f64> {
    use super::inertial::{rz, tz};
    match j.joint_type {
        JointType::Revolute => rz(j.delta + q),
        JointType::Prismatic => rz(j.delta) * tz(q),
    }
}

/// The unit z axis.
pub(crate) const Z: Vector3<f64> = Vector3::new(0.0, 0.0, 1.0);
