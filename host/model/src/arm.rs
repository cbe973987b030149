//! The synthesized arm: immutable [`Model`] and the preallocated [`Workspace`] the algorithms use.
//!
//! Frames (`synthesis.md` §3): W is the world frame the first module is mounted on (gravity −9.81 m/s²
//! along its z); D-H frame 0 is the base transform B = J⁻ of joint 1 in W; D-H frame i (1 ≤ i < N)
//! sits on joint axis i+1 at the joint point J⁻_{i+1}; D-H frame N ends the last row and the tool
//! frame is given in it.

use nalgebra::{Matrix3, Matrix4, Vector3};
use protocol::record::JointType;

use crate::control::JointParams;

/// One row of the extended D-H table: `A_{i−1,i}(q) = Tz(−p) Rz(γ + q) Tx(a) Rx(α) Tz(n)`
/// (prismatic: `Tz(−p + q) Rz(γ) Tx(a) Rx(α) Tz(n)`). Lengths in m, angles in rad.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DhRow {
    pub joint: JointType,
    pub a: f64,
    pub alpha: f64,
    pub gamma: f64,
    pub p: f64,
    pub n: f64,
    /// Standard D-H offset `d_i = n_{i−1} − p_i` (`d_1 = −p_1`), m, at q = 0.
    pub d: f64,
}

/// Mass properties of body i (1 ≤ i ≤ N) in D-H frame i.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Body {
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass relative to the origin of D-H frame i, m.
    pub com: Vector3<f64>,
    /// Barycentric inertia (about the CoM, axes of D-H frame i), kg·m².
    pub inertia_com: Matrix3<f64>,
}

/// Per-joint data that is not rigid-body geometry, widened from the joint module's record.
#[derive(Clone, Debug, PartialEq)]
pub struct JointInfo {
    /// Module name, e.g. "PB1.1".
    pub name: String,
    /// Module serial number.
    pub serial: u32,
    pub joint_type: JointType,
    /// Reflected rotor inertia `k_r² I_m`, kg·m² (kg for prismatic).
    pub rotor: f64,
    /// Viscous friction β_v, N·m·s/rad (N·s/m).
    pub viscous: f64,
    /// Coulomb friction β_c, N·m (N).
    pub coulomb: f64,
    /// Position limits, rad (m).
    pub lower: f64,
    pub upper: f64,
    /// Velocity limit magnitude, rad/s (m/s).
    pub velocity_limit: f64,
    /// Torque limit magnitude, N·m (N).
    pub torque_limit: f64,
}

/// Precomputed constants of one joint for the real-time algorithms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Link {
    pub revolute: bool,
    pub gamma: f64,
    pub cos_gamma: f64,
    pub sin_gamma: f64,
    pub cos_alpha: f64,
    pub sin_alpha: f64,
    pub a: f64,
    pub p: f64,
    pub n: f64,
    pub mass: f64,
    pub com: Vector3<f64>,
    /// m · com, kg·m.
    pub first_moment: Vector3<f64>,
    pub inertia_com: Matrix3<f64>,
}

/// The synthesized model of one assembly. Immutable; build it once with [`Model::from_records`].
#[derive(Clone, Debug)]
pub struct Model {
    pub(crate) base: Matrix4<f64>,
    pub(crate) base_rot: Matrix3<f64>,
    pub(crate) base_pos: Vector3<f64>,
    pub(crate) rows: Vec<DhRow>,
    pub(crate) bodies: Vec<Body>,
    pub(crate) base_body: Body,
    pub(crate) tool: Matrix4<f64>,
    pub(crate) joints: Vec<JointInfo>,
    pub(crate) links: Vec<Link>,
    /// Gravity "acceleration" of the base in D-H frame 0: `R_Bᵀ (0, 0, 9.81)`, m/s².
    pub(crate) gravity0: Vector3<f64>,
    pub(crate) warnings: Vec<String>,
    /// Module names per body, body 0 first ([`Model::body_modules`]).
    pub(crate) body_modules: Vec<Vec<String>>,
}

impl Model {
    /// Number of joints N.
    pub fn dof(&self) -> usize {
        self.rows.len()
    }
    /// Base transform B: D-H frame 0 (= J⁻ of joint 1) in the world frame.
    pub fn base(&self) -> &Matrix4<f64> {
        &self.base
    }
    /// The extended D-H table, one row per joint.
    pub fn dh(&self) -> &[DhRow] {
        &self.rows
    }
    /// Bodies 1..N (index 0 is body 1), each in its D-H frame.
    pub fn bodies(&self) -> &[Body] {
        &self.bodies
    }
    /// Body 0 (fixed base: leading links + proximal part of joint 1) in D-H frame 0.
    pub fn base_body(&self) -> &Body {
        &self.base_body
    }
    /// Tool (flange) frame expressed in D-H frame N.
    pub fn tool(&self) -> &Matrix4<f64> {
        &self.tool
    }
    /// Per-joint actuator, friction and limit data.
    pub fn joints(&self) -> &[JointInfo] {
        &self.joints
    }
    /// The modules each body is made of, by name in chain order, body 0 first (N + 1 lists):
    /// body 0 = leading links + joint 1's proximal part; body i = joint i's distal part, the
    /// links after it and joint i+1's proximal part (so a joint module appears in two bodies).
    pub fn body_modules(&self) -> &[Vec<String>] {
        &self.body_modules
    }
    /// Warnings from synthesis (only with `SynthesisOptions::warn_on_inconsistency`).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }
    /// Controller-side per-joint data.
    pub fn joint_params(&self) -> Vec<JointParams> {
        self.joints
            .iter()
            .map(|j| JointParams {
                viscous: j.viscous,
                coulomb: j.coulomb,
                torque_limit: j.torque_limit,
                reflected_inertia: j.rotor,
            })
            .collect()
    }
}

/// Everything the algorithms write, sized once for one model. Reuse it for every call.
#[derive(Clone, Debug)]
pub struct Workspace {
    /// cos θ_i, sin θ_i of the current configuration.
    pub(crate) c: Vec<f64>,
    pub(crate) s: Vec<f64>,
    /// r_i: origin i−1 → origin i, in frame i, m.
    pub(crate) r: Vec<Vector3<f64>>,
    pub(crate) w: Vec<Vector3<f64>>,
    pub(crate) wa: Vec<Vector3<f64>>,
    pub(crate) dw: Vec<Vector3<f64>>,
    pub(crate) ddpc: Vec<Vector3<f64>>,
    /// World rotation / origin of D-H frames 0..=N (after `forward_kinematics`).
    pub(crate) rot: Vec<Matrix3<f64>>,
    pub(crate) pos: Vec<Vector3<f64>>,
    pub(crate) tool_rot: Matrix3<f64>,
    pub(crate) tool_pos: Vector3<f64>,
    /// CRBA scratch: composite mass, first moment (world, about W origin), inertia about W origin.
    pub(crate) cm: Vec<f64>,
    pub(crate) ch: Vec<Vector3<f64>>,
    pub(crate) ci: Vec<Matrix3<f64>>,
    /// Joint-space scratch (length N).
    pub(crate) tmp: Vec<f64>,
    pub(crate) tmp2: Vec<f64>,
    /// Always all zeros (length N).
    pub(crate) zero: Vec<f64>,
}

impl Workspace {
    /// Preallocate for `model`.
    pub fn new(model: &Model) -> Self {
        let n = model.dof();
        let z = Vector3::zeros();
        Workspace {
            c: vec![1.0; n],
            s: vec![0.0; n],
            r: vec![z; n],
            w: vec![z; n],
            wa: vec![z; n],
            dw: vec![z; n],
            ddpc: vec![z; n],
            rot: vec![Matrix3::identity(); n + 1],
            pos: vec![z; n + 1],
            tool_rot: Matrix3::identity(),
            tool_pos: z,
            cm: vec![0.0; n],
            ch: vec![z; n],
            ci: vec![Matrix3::zeros(); n],
            tmp: vec![0.0; n],
            tmp2: vec![0.0; n],
            zero: vec![0.0; n],
        }
    }

    /// World pose of D-H frame `i` (0 = base … N) from the last `forward_kinematics` call.
    pub fn frame(&self, i: usize) -> Matrix4<f64> {
        homogeneous(&self.rot[i], &self.pos[i])
    }

    /// World pose of the tool frame from the last `forward_kinematics` call.
    pub fn tool_frame(&self) -> Matrix4<f64> {
        homogeneous(&self.tool_rot, &self.tool_pos)
    }
}

/// Build a homogeneous transform from rotation and translation.
pub fn homogeneous(r: &Matrix3<f64>, p: &Vector3<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(p);
    m
}
