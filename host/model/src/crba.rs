//! Composite-rigid-body inertia matrix in the world frame: for joint j, the momentum of the
//! composite body j..N moved by a unit q̇_j, paired with the twist of every joint i ≤ j.
//! Rigid + rotor `k_r² I_m` on the diagonal. No call allocates.

use nalgebra::{DMatrix, Matrix3, Vector3};

use super::arm::{Model, Workspace};
use super::kinematics::fk_core;
use super::rnea::update_joints;
use super::transform::steiner;

/// Inertia matrix M(q) (kg·m², kg for prismatic rows) by the composite-rigid-body algorithm.
pub fn mass_matrix_crba(model: &Model, ws: &mut Workspace, q: &[f64], out: &mut DMatrix<f64>) {
    let n = model.dof();
    assert_eq!(out.shape(), (n, n), "mass matrix has the wrong shape");
    update_joints(model, ws, q);
    fk_core(model, ws);
    // Composite mass, first moment and inertia about the world origin, outermost first.
    let mut m_acc = 0.0;
    let mut h_acc = Vector3::zeros();
    let mut i_acc = Matrix3::zeros();
    for i in (0..n).rev() {
        let l = &model.links[i];
        let r = &ws.rot[i + 1];
        let c = ws.pos[i + 1] + r * l.com;
        m_acc += l.mass;
        h_acc += c * l.mass;
        i_acc += r * l.inertia_com * r.transpose() + steiner(&c) * l.mass;
        ws.cm[i] = m_acc;
        ws.ch[i] = h_acc;
        ws.ci[i] = i_acc;
    }
    for j in 0..n {
        let z = ws.rot[j].column(2).into_owned();
        let o = ws.pos[j];
        let (m, h, io) = (ws.cm[j], ws.ch[j], &ws.ci[j]);
        // Twist of joint j about the world origin, and the composite's momentum (L, H).
        let (w, v) = if model.links[j].revolute {
            (z, o.cross(&z))
        } else {
            (Vector3::zeros(), z)
        };
        let lin = v * m + w.cross(&h);
        let ang = io * w + h.cross(&v);
        for i in 0..=j {
            let zi = ws.rot[i].column(2).into_owned();
            let val = if model.links[i].revolute {
                zi.dot(&ang) + ws.pos[i].cross(&zi).dot(&lin)
            } else {
                zi.dot(&lin)
            };
            out[(i, j)] = val;
            out[(j, i)] = val;
        }
        out[(j, j)] += model.joints[j].rotor;
    }
}
