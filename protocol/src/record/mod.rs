//! The module parameter record: what each module stores and serves at object 0x2000.
//!
//! One record describes one module of a modular arm: its identity, its kind, the kinematic
//! parameters of the paper's Table I (extended Denavit-Hartenberg notation per part) and the
//! dynamic parameters of Table II (mass, centre of mass, inertia of every rigid part; friction,
//! actuator map, rotor inertia, gear ratio of the joint), plus the limits the firmware enforces.
//!
//! ## Conventions (see `docs/synthesis.md` §1)
//! * SI units: metres, radians (positive counter-clockwise), kilograms, kg·m², seconds, newton-metres,
//!   amperes. A prismatic joint uses metres and newtons where a revolute one uses radians and N·m.
//! * Part transforms (`Tx`, `Tz` translations, `Rx`, `Rz` rotations):
//!   - proximal part, input → joint frame J⁻: `Rz(-δ) Tz(-p) Tx(a) Rx(α) Tz(n)`
//!   - joint motion J⁻ → J⁺: revolute `Rz(δ^J + q)`, prismatic `Rz(δ^J) Tz(q)`
//!   - distal part, J⁺ → output: `Tz(-p) Tx(a) Rx(α) Tz(n) Rz(δ)`
//!   - link / end-effector, input → output: `Rz(-δ_in) Tz(-p) Tx(a) Rx(α) Tz(n) Rz(δ_out)`
//! * Mass properties of proximal parts and link modules are expressed in the module's **input**
//!   frame, those of distal parts in its **output** frame. The inertia tensor is taken **about the
//!   origin of that frame**, not about the centre of mass.
//!
//! ## Storage precision
//! Every real number is stored as `f32`: the Cortex-M4F FPU is single precision, a joint record
//! stays small enough to upload in a few milliseconds at 1 Mbit/s, and the parameters themselves
//! (CAD masses, identified friction) are known to far fewer than 7 significant digits. The host
//! widens to `f64` before synthesis. Measured with the LWA-4P data: a joint record encodes to 187 bytes
//! (42 reals), a link record to 79; a segmented SDO upload of 187 bytes is 2 + 2·⌈187/7⌉ = 56 frames,
//! 6.2–7.6 ms at 1 Mbit/s. f64 would double the reals (≈ 355 bytes, ≈ 12–14 ms) for no gain in what
//! the parameters are known to.
//!
//! ## Encoding and validation
//! [`encode`]/[`decode`]: `[RECORD_VERSION][postcard payload][CRC-32/ISO-HDLC, LE]`, at most
//! [`MAX_ENCODED_LEN`] bytes (see the `encode` module). [`validate`]/[`validate_each`]: the physical
//! rules shared by firmware and host (see the `validate` module).

use postcard::experimental::max_size::MaxSize;
use serde::{Deserialize, Serialize};

mod encode;
mod validate;

pub use encode::{
    CRC_LEN, DecodeError, EncodeError, HEADER_LEN, MAX_ENCODED_LEN, MAX_PAYLOAD_LEN,
    MIN_ENCODED_LEN, RECORD_CRC, decode, encode,
};
pub use validate::{
    INERTIA_REL_TOL, MAX_ANGLE_RAD, MAX_CURRENT_A, MAX_GEAR_RATIO, MAX_REVOLUTE_TRAVEL_RAD,
    MAX_ROTOR_INERTIA_KG_M2, MAX_TORQUE_CONSTANT, MAX_TORQUE_NM, MAX_VELOCITY_RAD_S,
    MAX_VISCOUS_FRICTION, Plausibility, Printable, Reason, ValidatedRecord, ValidationError,
    is_printable_char, printable, validate, validate_each, validate_each_within, validate_within,
};

/// Format version written as the first byte of every encoded record.
pub const RECORD_VERSION: u8 = 1;

/// Longest human-readable module name, in bytes (UTF-8).
pub const NAME_LEN: usize = 16;

/// A module's human-readable name, e.g. `"PB1.1"`.
pub type ModuleName = heapless::String<NAME_LEN>;

/// CANopen identity (object 0x1018). The serial number identifies the module uniquely.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Identity {
    /// CiA-assigned vendor id (0x1018 sub 1).
    pub vendor_id: u32,
    /// Product code (0x1018 sub 2): one per module type.
    pub product_code: u32,
    /// Revision number (0x1018 sub 3).
    pub revision: u32,
    /// Serial number (0x1018 sub 4), unique per physical module.
    pub serial: u32,
}

/// What a module is, as far as the kinematic chain is concerned.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ModuleKind {
    /// One degree of freedom between a rigid proximal and a rigid distal part.
    Joint,
    /// A rigid link with an input and an output connector.
    Link,
    /// A link module whose output frame is the tool frame.
    EndEffector,
}

/// Type of actuation of a joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum JointType {
    /// Rotation about the joint axis z; q in rad.
    Revolute,
    /// Translation along the joint axis z; q in m.
    Prismatic,
}

/// Inertia tensor, symmetric by construction (upper triangle stored), kg·m².
///
/// Taken about the origin of the frame the part's mass properties are expressed in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Inertia {
    pub xx: f32,
    pub yy: f32,
    pub zz: f32,
    pub xy: f32,
    pub xz: f32,
    pub yz: f32,
}

impl Inertia {
    /// The full 3×3 matrix, rows first.
    pub fn to_matrix(&self) -> [[f32; 3]; 3] {
        [
            [self.xx, self.xy, self.xz],
            [self.xy, self.yy, self.yz],
            [self.xz, self.yz, self.zz],
        ]
    }
}

/// Mass, centre of mass and inertia of one rigid part (Table II).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MassProperties {
    /// Mass, kg.
    pub mass: f32,
    /// Centre of mass, m, in the part's reference frame (input for proximal/link, output for distal).
    pub com: [f32; 3],
    /// Inertia about the origin of the part's reference frame, kg·m².
    pub inertia: Inertia,
}

/// Extended D-H parameters of one part of a joint module (Table I).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PartKinematics {
    /// a, m.
    pub a: f32,
    /// α, rad.
    pub alpha: f32,
    /// p, m.
    pub p: f32,
    /// n, m.
    pub n: f32,
    /// δ^pl or δ^dl, rad.
    pub delta: f32,
}

/// One rigid part (proximal or distal) of a joint module.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Part {
    pub kinematics: PartKinematics,
    pub mass: MassProperties,
}

/// The joint of a joint module: motion, actuator, friction and limits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct JointData {
    pub joint_type: JointType,
    /// δ^J, rad: offset of the joint variable about the joint axis.
    pub delta: f32,
    /// Lower position limit, rad (m for prismatic).
    pub lower_limit: f32,
    /// Upper position limit, rad (m for prismatic).
    pub upper_limit: f32,
    /// Velocity limit magnitude, rad/s (m/s).
    pub velocity_limit: f32,
    /// Joint-side torque (force) limit magnitude, N·m (N).
    pub torque_limit: f32,
    /// Motor current limit magnitude, A.
    pub current_limit: f32,
    /// Rotor inertia I_m, motor side, kg·m² (kg for prismatic).
    pub rotor_inertia: f32,
    /// Gear ratio k_r (motor turns per joint turn), > 0.
    pub gear_ratio: f32,
    /// Viscous friction β_v of Eq. 2, N·m·s/rad.
    pub viscous_friction: f32,
    /// Coulomb friction β_c of Eq. 2, N·m.
    pub coulomb_friction: f32,
    /// Motor torque constant k_τ, motor side, N·m/A. The actuator map τ(c) = k_τ k_r c.
    pub torque_constant: f32,
    /// Rated torque, joint side, N·m: the unit of CiA 402 torque objects (0x6076; 0x6071 in ‰ of it).
    pub rated_torque: f32,
}

/// A joint module: proximal part, joint, distal part.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct JointModule {
    pub proximal: Part,
    pub joint: JointData,
    pub distal: Part,
}

/// A link module (or end-effector): one rigid body between input and output connectors.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LinkModule {
    /// a^l, m.
    pub a: f32,
    /// α^l, rad.
    pub alpha: f32,
    /// p^l, m.
    pub p: f32,
    /// n^l, m.
    pub n: f32,
    /// δ^{l,in}, rad.
    pub delta_in: f32,
    /// δ^{l,out}, rad.
    pub delta_out: f32,
    /// Mass properties in the input frame.
    pub mass: MassProperties,
}

/// Kind-specific content of a record. Joint data exists exactly for joint modules, by construction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ModuleBody {
    Joint(JointModule),
    Link(LinkModule),
    EndEffector(LinkModule),
}

/// Everything one module knows about itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
pub struct ModuleRecord {
    pub identity: Identity,
    pub name: ModuleName,
    pub body: ModuleBody,
}

impl ModuleRecord {
    /// The module's kind.
    pub fn kind(&self) -> ModuleKind {
        match self.body {
            ModuleBody::Joint(_) => ModuleKind::Joint,
            ModuleBody::Link(_) => ModuleKind::Link,
            ModuleBody::EndEffector(_) => ModuleKind::EndEffector,
        }
    }

    /// Joint data, for joint modules.
    pub fn joint(&self) -> Option<&JointModule> {
        match &self.body {
            ModuleBody::Joint(j) => Some(j),
            _ => None,
        }
    }
}

#[cfg(feature = "defmt")]
impl defmt::Format for ModuleRecord {
    fn format(&self, f: defmt::Formatter) {
        defmt::write!(
            f,
            "ModuleRecord {{ serial: {=u32}, name: {=str}, kind: {} }}",
            self.identity.serial,
            self.name.as_str(),
            self.kind()
        )
    }
}
