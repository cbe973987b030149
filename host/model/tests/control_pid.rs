//! Decentralized PID: gains from ω_n, ζ place the closed-loop poles of a single inertia where
//! designed; the simulated loop follows that linear system; the integrator does not wind up.

mod control_common;
use control_common::*;
use modrob_model::control::{
    Controller, DecentralizedPid, FrictionConfig, FrictionInit, Measured, PidAxisGains, PidTuning,
    Reference,
};
use nalgebra::{Complex, DMatrix, DVector};

fn no_friction() -> FrictionConfig {
    FrictionConfig {
        init: FrictionInit::Zero,
        ..FrictionConfig::default()
    }
}

/// Designed poles, straight from ω_n, ζ, p: −ζω_n ± jω_n√(1−ζ²) (or two reals) and −p ω_n.
fn designed_poles(t: &PidTuning) -> Vec<Complex<f64>> {
    let (w, z) = (t.omega_n, t.zeta);
    let d = Complex::new(z * z - 1.0, 0.0).sqrt() * w;
    vec![
        Complex::new(-z * w, 0.0) + d,
        Complex::new(-z * w, 0.0) - d,
        Complex::new(-t.integral_pole * w, 0.0),
    ]
}

/// Monic cubic coefficients `[a2, a1, a0]` of `∏(s − p_k)`, by multiplying out the roots.
fn poly_from_roots(roots: &[Complex<f64>]) -> [f64; 3] {
    let mut c = vec![Complex::new(1.0, 0.0)];
    for r in roots {
        let mut next = vec![Complex::new(0.0, 0.0); c.len() + 1];
        for (k, ck) in c.iter().enumerate() {
            next[k] += ck;
            next[k + 1] -= ck * r;
        }
        c = next;
    }
    [c[1].re, c[2].re, c[3].re]
}

/// Roots of `J s³ + kd s² + kp s + ki` via the companion matrix's eigenvalues.
fn closed_loop_roots(g: &PidAxisGains) -> Vec<Complex<f64>> {
    let (a2, a1, a0) = (g.kd / g.inertia, g.kp / g.inertia, g.ki / g.inertia);
    let companion = DMatrix::from_row_slice(3, 3, &[0.0, 1.0, 0.0, 0.0, 0.0, 1.0, -a0, -a1, -a2]);
    companion.complex_eigenvalues().iter().copied().collect()
}

fn matched(mut a: Vec<Complex<f64>>, b: &[Complex<f64>], tol: f64) -> bool {
    b.iter().all(|p| {
        match a
            .iter()
            .position(|x| (x - p).norm() < tol * p.norm().max(1.0))
        {
            Some(k) => {
                a.remove(k);
                true
            }
            None => false,
        }
    })
}

#[test]
fn gains_place_designed_poles() {
    let cases = [
        (0.35, PidTuning::default()),
        (
            0.05,
            PidTuning {
                omega_n: 50.0,
                zeta: 0.65,
                integral_pole: 1.0,
            },
        ),
        (
            1.2,
            PidTuning {
                omega_n: 20.0,
                zeta: 0.3,
                integral_pole: 0.25,
            },
        ),
        (
            0.8,
            PidTuning {
                omega_n: 40.0,
                zeta: 1.4,
                integral_pole: 3.0,
            },
        ),
    ];
    let params: Vec<_> = cases
        .iter()
        .map(|(j, _)| joints(&[*j], &[[0.0, 0.0]], 100.0)[0])
        .collect();
    for ((_, tuning), p) in cases.iter().zip(&params) {
        let pid = DecentralizedPid::new(std::slice::from_ref(p), *tuning, no_friction()).unwrap();
        let g = pid.gains()[0];
        assert_eq!(g.inertia, p.reflected_inertia);
        let roots = closed_loop_roots(&g);
        let want = designed_poles(tuning);
        assert!(
            matched(roots.clone(), &want, 1e-6),
            "roots {roots:?} vs designed {want:?}"
        );
    }
}

#[test]
fn simulated_single_inertia_follows_designed_linear_system() {
    let j_act = 0.35;
    let tuning = PidTuning::default();
    // Plant: the actuator inertia alone (pendulum with no link mass).
    let inertia = Pendulum {
        m: 0.0,
        l: 0.0,
        inertia: 0.0,
        rotor: j_act,
    };
    let params = joints(&[j_act], &[[0.0, 0.0]], 1e6);
    let mut pid = DecentralizedPid::new(&params, tuning, no_friction()).unwrap();
    let e0 = 0.05;
    let mut plant = Plant::new(inertia.clone(), vec![[0.0, 0.0]], 0.0, vec![-e0]);
    let mut model = inertia;
    // Expected: z = [∫e, e, ė], ż = A z with A the companion matrix of the designed polynomial.
    let [a2, a1, a0] = poly_from_roots(&designed_poles(&tuning));
    let a = DMatrix::from_row_slice(3, 3, &[0.0, 1.0, 0.0, 0.0, 0.0, 1.0, -a0, -a1, -a2]);
    let z0 = DVector::from_row_slice(&[0.0, e0, 0.0]);
    let reference = paper(1);
    let mut worst = 0.0f64;
    run(
        &mut plant,
        &mut pid,
        &mut model,
        &reference,
        1e-4,
        1,
        0.5,
        &mut |t, p, _, _| {
            let (qd, _, _) = reference(t);
            let expected = ((&a * t).exp() * &z0)[1];
            worst = worst.max(((qd[0] - p.q[0]) - expected).abs());
        },
    );
    eprintln!("PID single inertia: max |e − e_designed| = {worst:e} rad (e0 = {e0})");
    assert!(worst < 5e-3 * e0, "max |e − e_designed| = {worst:e}");
}

#[test]
fn integrator_does_not_wind_up_while_saturated() {
    let j_act = 0.35;
    let limit = 5.0;
    let params = joints(&[j_act], &[[0.0, 0.0]], limit);
    // A modest bandwidth: at ω_n = 55 the saturated loop rings like a relay for seconds.
    let tuning = PidTuning {
        omega_n: 10.0,
        ..PidTuning::default()
    };
    let mut pid = DecentralizedPid::new(&params, tuning, no_friction()).unwrap();
    let inertia = Pendulum {
        m: 0.0,
        l: 0.0,
        inertia: 0.0,
        rotor: j_act,
    };
    let mut model = inertia.clone();
    let mut plant = Plant::new(inertia, vec![[0.0, 0.0]], 0.0, vec![0.0]);
    let (dt, target) = (1e-3, 1.0);
    let mut tau = [0.0];
    let (mut naive_integral, mut naive_max) = (0.0f64, 0.0f64);
    let (mut max_q, mut max_integral) = (0.0f64, 0.0f64);
    for _ in 0..6000 {
        let state = Measured {
            q: &plant.q.clone(),
            dq: &plant.dq.clone(),
        };
        let r = Reference {
            q: &[target],
            dq: &[0.0],
            ddq: &[0.0],
        };
        pid.update(&mut model, &state, &r, dt, &mut tau).unwrap();
        assert!(tau[0].abs() <= limit);
        naive_integral += (target - plant.q[0]) * dt;
        naive_max = naive_max.max(naive_integral);
        max_integral = max_integral.max(pid.integral()[0]);
        plant.step(&tau, dt);
        max_q = max_q.max(plant.q[0]);
    }
    let sat = pid.saturation();
    assert!(
        sat.saturated_cycles() > 100,
        "step never saturated: {}",
        sat.saturated_cycles()
    );
    assert_eq!(sat.saturated_cycles_per_joint()[0], sat.saturated_cycles());
    // An integrator running through saturation would have reached `naive_max`.
    assert!(
        max_integral < 0.2 * naive_max,
        "integral {max_integral} vs unconditional {naive_max}"
    );
    // Saturated, the loop overshoots anyway (deceleration is torque-limited too); windup adds to
    // that. Reference: the same gains and limit with an integrator that always integrates.
    let g = pid.gains()[0];
    let (mut q, mut v, mut x, mut max_windup) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let naive = Pendulum {
        m: 0.0,
        l: 0.0,
        inertia: 0.0,
        rotor: j_act,
    };
    let mut naive_plant = Plant::new(naive, vec![[0.0, 0.0]], 0.0, vec![0.0]);
    for _ in 0..6000 {
        let e = target - q;
        let u = (g.kp * e - g.kd * v + g.ki * x).clamp(-limit, limit);
        x += e * dt;
        naive_plant.step(&[u], dt);
        (q, v) = (naive_plant.q[0], naive_plant.dq[0]);
        max_windup = max_windup.max(q);
    }
    eprintln!("overshoot: conditional integration {max_q:.4}, always integrating {max_windup:.4}");
    assert!(
        max_q - target < 0.5 * (max_windup - target),
        "overshoot {max_q} vs {max_windup} with windup"
    );
    assert!(
        (plant.q[0] - target).abs() < 1e-3,
        "settled at {}",
        plant.q[0]
    );
}
