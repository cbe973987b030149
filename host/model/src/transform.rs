//! Elementary homogeneous transforms and the part transforms of `synthesis.md` §1 (f64, SI units).
//!
//! All matrices are 4×4 homogeneous transforms "from → to": a point expressed in the `to` frame
//! maps to the `from` frame by multiplication.

use nalgebra::{Matrix3, Matrix4, Vector3};
use protocol::record::{LinkModule, Part};

/// Translation along x by `l` metres.
pub fn tx(l: f64) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m[(0, 3)] = l;
    m
}

/// Translation along z by `l` metres.
pub fn tz(l: f64) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m[(2, 3)] = l;
    m
}

/// Rotation about x by `t` radians.
pub fn rx(t: f64) -> Matrix4<f64> {
    let (s, c) = t.sin_cos();
    let mut m = Matrix4::identity();
    m[(1, 1)] = c;
    m[(1, 2)] = -s;
    m[(2, 1)] = s;
    m[(2, 2)] = c;
    m
}

/// Rotation about z by `t` radians.
pub fn rz(t: f64) -> Matrix4<f64> {
    let (s, c) = t.sin_cos();
    let mut m = Matrix4::identity();
    m[(0, 0)] = c;
    m[(0, 1)] = -s;
    m[(1, 0)] = s;
    m[(1, 1)] = c;
    m
}

/// Proximal part, input → J⁻: `Rz(-δ) Tz(-p) Tx(a) Rx(α) Tz(n)`.
pub fn proximal(part: &Part) -> Matrix4<f64> {
    let k = &part.kinematics;
    rz(-f64::from(k.delta))
        * tz(-f64::from(k.p))
        * tx(f64::from(k.a))
        * rx(f64::from(k.alpha))
        * tz(f64::from(k.n))
}

/// Distal part, J⁺ → output: `Tz(-p) Tx(a) Rx(α) Tz(n) Rz(δ)`.
pub fn distal(part: &Part) -> Matrix4<f64> {
    distal_without_delta(part) * rz(f64::from(part.kinematics.delta))
}

/// Distal part without its final rotation: `Tz(-p) Tx(a) Rx(α) Tz(n)`.
pub fn distal_without_delta(part: &Part) -> Matrix4<f64> {
    let k = &part.kinematics;
    tz(-f64::from(k.p)) * tx(f64::from(k.a)) * rx(f64::from(k.alpha)) * tz(f64::from(k.n))
}

/// Link module, input → output: `Rz(-δ_in) Tz(-p) Tx(a) Rx(α) Tz(n) Rz(δ_out)`.
pub fn link(l: &LinkModule) -> Matrix4<f64> {
    link_without_out(l) * rz(f64::from(l.delta_out))
}

/// Link module without the final `Rz(δ_out)`.
pub fn link_without_out(l: &LinkModule) -> Matrix4<f64> {
    rz(-f64::from(l.delta_in))
        * tz(-f64::from(l.p))
        * tx(f64::from(l.a))
        * rx(f64::from(l.alpha))
        * tz(f64::from(l.n))
}

/// Rotation part of a homogeneous transform.
pub fn rot(m: &Matrix4<f64>) -> Matrix3<f64> {
    m.fixed_view::<3, 3>(0, 0).into_owned()
}

/// Translation part of a homogeneous transform.
pub fn trans(m: &Matrix4<f64>) -> Vector3<f64> {
    m.fixed_view::<3, 1>(0, 3).into_owned()
}

/// `S(r)ᵀ S(r) = |r|² I − r rᵀ` (S the skew matrix): the Steiner term per unit mass.
pub fn steiner(r: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::identity() * r.norm_squared() - r * r.transpose()
}

/// Mass properties of a rigid body being composed (§4): mass (kg), CoM (m) and inertia about the
/// origin (kg·m²), all in the current reference frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MassAcc {
    pub mass: f64,
    pub com: Vector3<f64>,
    pub inertia: Matrix3<f64>,
}

impl MassAcc {
    /// Widen a record's mass properties.
    pub fn from_record(mp: &protocol::record::MassProperties) -> Self {
        let m = mp.inertia.to_matrix();
        MassAcc {
            mass: f64::from(mp.mass),
            com: Vector3::new(
                f64::from(mp.com[0]),
                f64::from(mp.com[1]),
                f64::from(mp.com[2]),
            ),
            inertia: Matrix3::from_fn(|i, j| f64::from(m[i][j])),
        }
    }

    /// Add another part expressed in the same frame (§4: `m_a = m + m^l`, `I = I + I^l`,
    /// `r = (m r + m^l r^l) / m_a`; a massless sum has CoM 0).
    pub fn add(&mut self, other: &MassAcc) {
        let m = self.mass + other.mass;
        self.com = if m > 0.0 {
            (self.com * self.mass + other.com * other.mass) / m
        } else {
            Vector3::zeros()
        };
        self.mass = m;
        self.inertia += other.inertia;
    }

    /// Re-express in the frame `Y = X · a` (a = rotation R, translation U):
    /// `r' = Rᵀ (r − U)`, `I' = Rᵀ (I − m S(r)ᵀS(r)) R + m S(r')ᵀS(r')`.
    pub fn move_to(&mut self, a: &Matrix4<f64>) {
        let r = rot(a);
        let u = trans(a);
        let com = r.transpose() * (self.com - u);
        let bary = self.inertia - steiner(&self.com) * self.mass;
        self.inertia = r.transpose() * bary * r + steiner(&com) * self.mass;
        self.com = com;
    }

    /// Inertia about the centre of mass: `I − m S(r)ᵀS(r)`.
    pub fn inertia_com(&self) -> Matrix3<f64> {
        self.inertia - steiner(&self.com) * self.mass
    }
}
