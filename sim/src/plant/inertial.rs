//! Elementary transforms (synthesis.md §1) and rigid-body mass properties (Steiner's theorem).

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use protocol::record::{LinkModule, MassProperties, PartKinematics};

/// `Tx(l)`: translation by `l` metres along x.
pub fn tx(l: f64) -> Isometry3<f64> {
    Isometry3::translation(l, 0.0, 0.0)
}

/// `Tz(l)`: translation by `l` metres along z.
pub fn tz(l: f64) -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, l)
}

/// `Rx(t)`: rotation by `t` rad about x.
pub fn rx(t: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), t),
    )
}

/// `Rz(t)`: rotation by `t` rad about z.
pub fn rz(t: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), t),
    )
}

/// Proximal part, input → J⁻: `Rz(-δ) Tz(-p) Tx(a) Rx(α) Tz(n)` (synthesis.md §1).
pub fn proximal_transform(k: &PartKinematics) -> Isometry3<f64> {
    rz(-f64::from(k.delta))
        * tz(-f64::from(k.p))
        * tx(f64::from(k.a))
        * rx(f64::from(k.alpha))
        * tz(f64::from(k.n))
}

/// Distal part, J⁺ → output: `Tz(-p) Tx(a) Rx(α) Tz(n) Rz(δ)` (synthesis.md §1).
pub fn distal_transform(k: &PartKinematics) -> Isometry3<f64> {
    tz(-f64::from(k.p))
        * tx(f64::from(k.a))
        * rx(f64::from(k.alpha))
        * tz(f64::from(k.n))
        * rz(f64::from(k.delta))
}

/// Link / end-effector module, input → output: `Rz(-δ_in) Tz(-p) Tx(a) Rx(α) Tz(n) Rz(δ_out)`.
pub fn link_transform(l: &LinkModule) -> Isometry3<f64> {
    rz(-f64::from(l.delta_in))
        * tz(-f64::from(l.p))
        * tx(f64::from(l.a))
        * rx(f64::from(l.alpha))
        * tz(f64::from(l.n))
        * rz(f64::from(l.delta_out))
}

/// `S(r)ᵀ S(r) = |r|² E − r rᵀ`: the inertia of a unit point mass at `r` about the origin.
pub fn point_inertia(r: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::identity() * r.norm_squared() - r * r.transpose()
}

/// Mass properties of one rigid body in some frame F: mass (kg), centre of mass (m, in F) and the
/// inertia tensor about the centre of mass with F's axes (kg·m², the barycentric tensor).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inertial {
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass, m, in the body's frame.
    pub com: Vector3<f64>,
    /// Inertia about the centre of mass, kg·m², axes of the body's frame.
    pub inertia_com: Matrix3<f64>,
}

impl Default for Inertial {
    fn default() -> Self {
        Inertial::ZERO
    }
}

impl Inertial {
    /// No mass.
    pub const ZERO: Inertial = Inertial {
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
        inertia_com: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// From a record part: the record's tensor is about the origin of the part's frame, so
    /// `I_C = I_O − m S(r)ᵀ S(r)` (synthesis.md §1, Table II).
    pub fn from_record(mp: &MassProperties) -> Inertial {
        let mass = f64::from(mp.mass);
        let com = Vector3::new(
            f64::from(mp.com[0]),
            f64::from(mp.com[1]),
            f64::from(mp.com[2]),
        );
        let m = mp.inertia.to_matrix();
        let io = Matrix3::from_fn(|r, c| f64::from(m[r][c]));
        Inertial {
            mass,
            com,
            inertia_com: io - point_inertia(&com) * mass,
        }
    }

    /// The inertia tensor about the frame origin, kg·m².
    pub fn inertia_origin(&self) -> Matrix3<f64> {
        self.inertia_com + point_inertia(&self.com) * self.mass
    }

    /// The same body expressed in frame G, where `g_from_f` is the pose of this body's frame F in G.
    pub fn transformed(&self, g_from_f: &Isometry3<f64>) -> Inertial {
        let r = g_from_f.rotation.to_rotation_matrix();
        let r = r.matrix();
        Inertial {
            mass: self.mass,
            com: g_from_f.transform_vector(&self.com) + g_from_f.translation.vector,
            inertia_com: r * self.inertia_com * r.transpose(),
        }
    }

    /// Rigid union of two bodies expressed in the same frame (Steiner's theorem). Zero total
    /// mass gives CoM 0 and the plain sum of the tensors, never 0/0.
    pub fn combined(&self, other: &Inertial) -> Inertial {
        let mass = self.mass + other.mass;
        if mass <= 0.0 {
            return Inertial {
                mass: 0.0,
                com: Vector3::zeros(),
                inertia_com: self.inertia_com + other.inertia_com,
            };
        }
        let com = (self.com * self.mass + other.com * other.mass) / mass;
        let inertia_com = self.inertia_com
            + point_inertia(&(self.com - com)) * self.mass
            + other.inertia_com
            + point_inertia(&(other.com - com)) * other.mass;
        Inertial {
            mass,
            com,
            inertia_com,
        }
    }
}
