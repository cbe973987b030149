//! The JSON shapes of `modrob model` and `modrob dynamics` (a contract: keep field names).
//! Matrices are lists of rows; SI units, radians.

use nalgebra::{DMatrix, Matrix3, Matrix4};
use protocol::record::JointType;
use serde::{Deserialize, Serialize};

use super::arm::Model;

/// Rows of a 4×4 matrix.
pub fn rows4(m: &Matrix4<f64>) -> [[f64; 4]; 4] {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// Rows of a 3×3 matrix.
pub fn rows3(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// Rows of a dynamic matrix.
pub fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
        .collect()
}

/// One D-H row of `modrob model --json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct DhJson {
    /// "revolute" | "prismatic".
    pub joint: String,
    pub a: f64,
    pub alpha: f64,
    pub d: f64,
    pub gamma: f64,
    pub p: f64,
    pub n: f64,
}

/// One body of `modrob model --json`: body i in D-H frame i.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct BodyJson {
    pub mass: f64,
    pub com: [f64; 3],
    pub inertia_com: [[f64; 3]; 3],
}

/// `modrob model --json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ModelJson {
    pub assembly: String,
    pub joints: usize,
    pub base: [[f64; 4]; 4],
    pub dh: Vec<DhJson>,
    pub bodies: Vec<BodyJson>,
    pub tool: [[f64; 4]; 4],
}

impl ModelJson {
    pub fn new(assembly: &str, model: &Model) -> Self {
        ModelJson {
            assembly: assembly.to_string(),
            joints: model.dof(),
            base: rows4(model.base()),
            dh: model
                .dh()
                .iter()
                .map(|r| DhJson {
                    joint: match r.joint {
                        JointType::Revolute => "revolute".into(),
                        JointType::Prismatic => "prismatic".into(),
                    },
                    a: r.a,
                    alpha: r.alpha,
                    d: r.d,
                    gamma: r.gamma,
                    p: r.p,
                    n: r.n,
                })
                .collect(),
            bodies: model
                .bodies()
                .iter()
                .map(|b| BodyJson {
                    mass: b.mass,
                    com: [b.com.x, b.com.y, b.com.z],
                    inertia_com: rows3(&b.inertia_com),
                })
                .collect(),
            tool: rows4(model.tool()),
        }
    }
}

/// One input state of `modrob dynamics --states`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StateJson {
    pub q: Vec<f64>,
    pub dq: Vec<f64>,
    pub dq_ref: Vec<f64>,
    pub ddq: Vec<f64>,
}

/// One output object of `modrob dynamics`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct DynamicsJson {
    /// Modified RNEA, rigid body: `M q̈ + C(q, q̇) q̇_ref + g`.
    pub tau: Vec<f64>,
    /// `k_r² I_m q̈`.
    pub rotor: Vec<f64>,
    /// `β_v q̇ + β_c sign(q̇)` (sign(0) = 0).
    pub friction: Vec<f64>,
    pub gravity: Vec<f64>,
    /// Rigid + rotor.
    pub mass_matrix: Vec<Vec<f64>>,
    /// Tool frame in the world frame.
    pub tool_pose: [[f64; 4]; 4],
}
