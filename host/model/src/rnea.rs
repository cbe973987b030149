//! Newton-Euler, standard and modified (`synthesis.md` §5; De Luca & Ferrajoli, ICRA 2009), in
//! D-H frames. Rigid body only: no rotor inertia, no friction (see [`super::ModelDynamics`]).
//!
//! Units: q in rad (m for prismatic), q̇ in rad/s, q̈ in rad/s², τ in N·m (N). No call allocates.

use nalgebra::Vector3;

use super::arm::{Link, Model, Workspace};

/// `R_i v` with `R_i = Rz(θ) Rx(α)`: rotation of frame i in frame i−1.
#[inline(always)]
pub(crate) fn rot_mul(l: &Link, c: f64, s: f64, v: &Vector3<f64>) -> Vector3<f64> {
    let (ca, sa) = (l.cos_alpha, l.sin_alpha);
    let y = ca * v.y - sa * v.z;
    let z = sa * v.y + ca * v.z;
    Vector3::new(c * v.x - s * y, s * v.x + c * y, z)
}

/// `R_iᵀ v`.
#[inline(always)]
pub(crate) fn rot_tmul(l: &Link, c: f64, s: f64, v: &Vector3<f64>) -> Vector3<f64> {
    let (ca, sa) = (l.cos_alpha, l.sin_alpha);
    let x = c * v.x + s * v.y;
    let y = -s * v.x + c * v.y;
    Vector3::new(x, ca * y + sa * v.z, -sa * y + ca * v.z)
}

/// Fill `ws.c`, `ws.s` (cos/sin θ_i) and `ws.r` (origin i−1 → i in frame i) for configuration q.
#[inline]
pub(crate) fn update_joints(model: &Model, ws: &mut Workspace, q: &[f64]) {
    assert_eq!(q.len(), model.dof(), "q has the wrong length");
    for (i, l) in model.links.iter().enumerate() {
        let p = if l.revolute {
            let (s, c) = (l.gamma + q[i]).sin_cos();
            ws.c[i] = c;
            ws.s[i] = s;
            l.p
        } else {
            ws.c[i] = l.cos_gamma;
            ws.s[i] = l.sin_gamma;
            l.p - q[i]
        };
        ws.r[i] = Vector3::new(l.a, -l.sin_alpha * p, l.n - l.cos_alpha * p);
    }
}

/// The recursion proper, on the joint data already in `ws` (from [`update_joints`]).
/// `with_gravity` selects the base acceleration `R_Bᵀ (0,0,9.81)` or 0.
#[inline]
pub(crate) fn rnea_core(
    model: &Model,
    ws: &mut Workspace,
    dq: &[f64],
    dq_ref: &[f64],
    ddq: &[f64],
    with_gravity: bool,
    tau: &mut [f64],
) {
    let n = model.dof();
    assert!(dq.len() == n && dq_ref.len() == n && ddq.len() == n && tau.len() == n);
    let mut w = Vector3::zeros();
    let mut wa = Vector3::zeros();
    let mut dw = Vector3::zeros();
    let mut ddp = if with_gravity {
        model.gravity0
    } else {
        Vector3::zeros()
    };
    for i in 0..n {
        let l = &model.links[i];
        let (c, s) = (ws.c[i], ws.s[i]);
        let r = ws.r[i];
        let (wi, wai, dwi, ddpi);
        if l.revolute {
            let wz = Vector3::new(w.x, w.y, w.z + dq[i]);
            let waz = Vector3::new(wa.x, wa.y, wa.z + dq_ref[i]);
            // ω_{i−1} × z_0 = (ω_y, −ω_x, 0)
            let dwz = Vector3::new(
                dw.x + dq_ref[i] * w.y,
                dw.y - dq_ref[i] * w.x,
                dw.z + ddq[i],
            );
            wi = rot_tmul(l, c, s, &wz);
            wai = rot_tmul(l, c, s, &waz);
            dwi = rot_tmul(l, c, s, &dwz);
            ddpi = rot_tmul(l, c, s, &ddp) + dwi.cross(&r) + wai.cross(&wi.cross(&r));
        } else {
            wi = rot_tmul(l, c, s, &w);
            wai = rot_tmul(l, c, s, &wa);
            dwi = rot_tmul(l, c, s, &dw);
            let z = Vector3::new(0.0, l.sin_alpha, l.cos_alpha); // R_iᵀ z_0
            let acc = Vector3::new(ddp.x, ddp.y, ddp.z + ddq[i]);
            ddpi = rot_tmul(l, c, s, &acc)
                + wai.cross(&z) * dq[i]
                + wi.cross(&z) * dq_ref[i]
                + dwi.cross(&r)
                + wai.cross(&wi.cross(&r));
        }
        ws.w[i] = wi;
        ws.wa[i] = wai;
        ws.dw[i] = dwi;
        ws.ddpc[i] = ddpi + dwi.cross(&l.com) + wai.cross(&wi.cross(&l.com));
        w = wi;
        wa = wai;
        dw = dwi;
        ddp = ddpi;
    }
    let mut f_next = Vector3::zeros();
    let mut mu_next = Vector3::zeros();
    for i in (0..n).rev() {
        let l = &model.links[i];
        let (rf, rmu) = if i + 1 < n {
            let ln = &model.links[i + 1];
            let (cn, sn) = (ws.c[i + 1], ws.s[i + 1]);
            (rot_mul(ln, cn, sn, &f_next), rot_mul(ln, cn, sn, &mu_next))
        } else {
            (Vector3::zeros(), Vector3::zeros())
        };
        let f = rf + ws.ddpc[i] * l.mass;
        let rc = ws.r[i] + l.com;
        let mu = -f.cross(&rc)
            + rmu
            + rf.cross(&l.com)
            + l.inertia_com * ws.dw[i]
            + ws.w[i].cross(&(l.inertia_com * ws.wa[i]));
        let z = Vector3::new(0.0, l.sin_alpha, l.cos_alpha); // R_iᵀ z_0
        tau[i] = if l.revolute { mu.dot(&z) } else { f.dot(&z) };
        f_next = f;
        mu_next = mu;
    }
}

/// Standard RNEA: `τ = M(q) q̈ + C(q, q̇) q̇ + g(q)` (rigid body).
pub fn rnea(
    model: &Model,
    ws: &mut Workspace,
    q: &[f64],
    dq: &[f64],
    ddq: &[f64],
    tau: &mut [f64],
) {
    update_joints(model, ws, q);
    rnea_core(model, ws, dq, dq, ddq, true, tau);
}

/// Modified RNEA (§5): `τ = M(q) q̈ + C(q, q̇) q̇_ref + g(q)` with the C that makes `Ṁ − 2C`
/// skew-symmetric (rigid body).
pub fn rnea_modified(
    model: &Model,
    ws: &mut Workspace,
    q: &[f64],
    dq: &[f64],
    dq_ref: &[f64],
    ddq: &[f64],
    tau: &mut [f64],
) {
    update_joints(model, ws, q);
    rnea_core(model, ws, dq, dq_ref, ddq, true, tau);
}

/// Gravity torques `g(q)`, N·m.
pub fn gravity(model: &Model, ws: &mut Workspace, q: &[f64], out: &mut [f64]) {
    update_joints(model, ws, q);
    let zero = std::mem::take(&mut ws.zero);
    rnea_core(model, ws, &zero, &zero, &zero, true, out);
    ws.zero = zero;
}

/// Coriolis and centrifugal torques `C(q, q̇) q̇`, N·m.
pub fn coriolis(model: &Model, ws: &mut Workspace, q: &[f64], dq: &[f64], out: &mut [f64]) {
    update_joints(model, ws, q);
    let zero = std::mem::take(&mut ws.zero);
    rnea_core(model, ws, dq, dq, &zero, false, out);
    ws.zero = zero;
}

/// `C(q, q̇) v` of the modified algorithm's factorization, N·m.
pub fn coriolis_times(
    model: &Model,
    ws: &mut Workspace,
    q: &[f64],
    dq: &[f64],
    v: &[f64],
    out: &mut [f64],
) {
    update_joints(model, ws, q);
    let zero = std::mem::take(&mut ws.zero);
    rnea_core(model, ws, dq, v, &zero, false, out);
    ws.zero = zero;
}

/// Inertia matrix by N column-wise RNEA passes (q̇ = 0, no gravity, q̈ = e_j), rigid + rotor
/// `k_r² I_m` on the diagonal. `out` is N×N.
pub fn mass_matrix_rnea(
    model: &Model,
    ws: &mut Workspace,
    q: &[f64],
    out: &mut nalgebra::DMatrix<f64>,
) {
    let n = model.dof();
    assert_eq!(out.shape(), (n, n), "mass matrix has the wrong shape");
    update_joints(model, ws, q);
    let mut e = std::mem::take(&mut ws.tmp);
    let mut col = std::mem::take(&mut ws.tmp2);
    e[..n].fill(0.0);
    let zero = std::mem::take(&mut ws.zero);
    for j in 0..n {
        e[j] = 1.0;
        rnea_core(model, ws, &zero, &zero, &e, false, &mut col);
        e[j] = 0.0;
        for i in 0..n {
            out[(i, j)] = col[i];
        }
        out[(j, j)] += model.joints[j].rotor;
    }
    ws.tmp = e;
    ws.tmp2 = col;
    ws.zero = zero;
}
