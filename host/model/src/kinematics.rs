//! Forward kinematics of every D-H frame and the tool frame, and the tool Jacobian, in the world
//! frame W (m, rad). No call allocates.

use nalgebra::{DMatrix, Matrix3, Matrix4, Vector3};

use super::arm::{Model, Workspace, homogeneous};
use super::rnea::update_joints;

/// Rotation `R_i = Rz(θ_i) Rx(α_i)` of D-H frame i in frame i−1.
#[inline(always)]
pub(crate) fn joint_rotation(ca: f64, sa: f64, c: f64, s: f64) -> Matrix3<f64> {
    Matrix3::new(c, -s * ca, s * sa, s, c * ca, -c * sa, 0.0, sa, ca)
}

/// The poses from the joint data already in `ws` (after `update_joints`).
pub(crate) fn fk_core(model: &Model, ws: &mut Workspace) {
    ws.rot[0] = model.base_rot;
    ws.pos[0] = model.base_pos;
    for (i, l) in model.links.iter().enumerate() {
        let r = ws.rot[i] * joint_rotation(l.cos_alpha, l.sin_alpha, ws.c[i], ws.s[i]);
        ws.pos[i + 1] = ws.pos[i] + r * ws.r[i];
        ws.rot[i + 1] = r;
    }
    let n = model.dof();
    let tr = model.tool.fixed_view::<3, 3>(0, 0);
    let tp = model.tool.fixed_view::<3, 1>(0, 3);
    ws.tool_rot = ws.rot[n] * tr;
    ws.tool_pos = ws.pos[n] + ws.rot[n] * tp;
}

/// World poses of D-H frames 0..=N and of the tool frame at `q`; read them with
/// [`Workspace::frame`] and [`Workspace::tool_frame`].
pub fn forward_kinematics(model: &Model, ws: &mut Workspace, q: &[f64]) {
    update_joints(model, ws, q);
    fk_core(model, ws);
}

/// Tool (flange) pose in the world frame at `q`.
pub fn tool_pose(model: &Model, ws: &mut Workspace, q: &[f64]) -> Matrix4<f64> {
    forward_kinematics(model, ws, q);
    homogeneous(&ws.tool_rot, &ws.tool_pos)
}

/// Geometric Jacobian of the tool frame origin at `q`, 6×N in the world frame: rows 0..3 linear
/// velocity (m/s per unit q̇), rows 3..6 angular velocity (rad/s per unit q̇).
pub fn tool_jacobian(model: &Model, ws: &mut Workspace, q: &[f64], out: &mut DMatrix<f64>) {
    let n = model.dof();
    assert_eq!(out.shape(), (6, n), "Jacobian has the wrong shape");
    forward_kinematics(model, ws, q);
    for j in 0..n {
        let z: Vector3<f64> = ws.rot[j].column(2).into_owned();
        let (lin, ang) = if model.links[j].revolute {
            (z.cross(&(ws.tool_pos - ws.pos[j])), z)
        } else {
            (z, Vector3::zeros())
        };
        for k in 0..3 {
            out[(k, j)] = lin[k];
            out[(3 + k, j)] = ang[k];
        }
    }
}
