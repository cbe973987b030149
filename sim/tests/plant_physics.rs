//! Physics of the plant against hand-derived answers: pendulum, statics, M, round trip,
//! gravity = ∇V, power balance, friction, saturation, determinism, input errors.

mod plant_support;

use core::f64::consts::{FRAC_PI_2, PI};
use core::time::Duration;

use plant_support::*;
use protocol::record::{JointType, LinkModule, ModuleBody, PartKinematics};
use sim::plant::{Chain, JointSet, Payload, Plant, PlantConfig, PlantError};

const G: f64 = 9.81;

/// One revolute joint with a horizontal axis (proximal α = π/2 turns z onto −y of W) and
/// δ^J = −π/2 so that q = 0 hangs straight down, carrying one link module with mass `m` at
/// distance `l` from the axis.
fn pendulum(m: f32, l: f32, rotor: f32, kr: f32) -> Vec<protocol::record::ModuleRecord> {
    let prox = PartKinematics {
        alpha: FRAC_PI_2 as f32,
        ..Default::default()
    };
    vec![
        joint_record(
            1,
            prox,
            joint_data(JointType::Revolute, -FRAC_PI_2 as f32, rotor, kr),
        ),
        link_record(
            2,
            LinkModule {
                a: 0.5,
                mass: point_mass(m, [l, 0.0, 0.05], [0.01, 0.02, 0.01]),
                ..Default::default()
            },
        ),
    ]
}

/// (m, l, I about the axis, angle offset) from the pendulum's stored f32 values: the axis runs
/// through the link's input frame origin along its z, so I = the record's `zz` (about that
/// origin) + k_r² I_m; l = the CoM's x; and the hanging angle is q + δ^J + π/2 (δ^J = −π/2 in
/// f32 is off by ~4e-8 rad).
fn pendulum_constants(records: &[protocol::record::ModuleRecord]) -> (f64, f64, f64, f64) {
    let j = records[0].joint().unwrap().joint;
    let ModuleBody::Link(link) = records[1].body else {
        panic!()
    };
    let kr = f64::from(j.gear_ratio);
    let inertia = f64::from(link.mass.inertia.zz) + kr * kr * f64::from(j.rotor_inertia);
    let offset = f64::from(j.delta) + FRAC_PI_2;
    (
        f64::from(link.mass.mass),
        f64::from(link.mass.com[0]),
        inertia,
        offset,
    )
}

/// Complete elliptic integral of the first kind by the arithmetic-geometric mean.
fn ellip_k(k: f64) -> f64 {
    let (mut a, mut b) = (1.0, (1.0 - k * k).sqrt());
    for _ in 0..30 {
        (a, b) = (0.5 * (a + b), (a * b).sqrt());
    }
    PI / (2.0 * a)
}

#[test]
fn pendulum_acceleration_is_closed_form() {
    let records = pendulum(2.0, 0.3, 2e-5, 50.0);
    let chain = Chain::from_records(&records).unwrap();
    let (m, l, inertia, offset) = pendulum_constants(&records);
    for q in [-2.5, -1.0, -0.3, 0.0, 0.2, 1.2, 3.0] {
        let ddq = chain.forward_dynamics(&[q], &[0.7], &[0.0]).unwrap()[0];
        let expect = -(m * G * l / inertia) * (q + offset).sin();
        assert!(
            (ddq - expect).abs() <= 1e-9 * (1.0 + expect.abs()),
            "q {q}: {ddq} vs {expect}"
        );
        let mm = chain.mass_matrix(&[q])[(0, 0)];
        assert!((mm - inertia).abs() < 1e-9 * inertia, "{mm} vs {inertia}");
    }
}

#[test]
fn pendulum_period_matches_elliptic_integral() {
    let records = pendulum(2.0, 0.3, 2e-5, 50.0);
    let mut plant = Plant::new(&records, PlantConfig::frictionless(&records), 1).unwrap();
    let (m, l, inertia, offset) = pendulum_constants(&records);
    let theta0 = 1.2;
    plant.set_state(&[theta0 - offset], &[0.0]).unwrap();
    // The velocity changes sign from + to − at each maximum: period = time between two.
    let mut crossings = Vec::new();
    let mut prev = (0.0, plant.dq()[0]);
    while crossings.len() < 3 {
        plant.step().unwrap();
        let now = (plant.time().as_secs_f64(), plant.dq()[0]);
        if prev.1 > 0.0 && now.1 <= 0.0 {
            // Linear interpolation of the zero crossing.
            crossings.push(prev.0 + (now.0 - prev.0) * prev.1 / (prev.1 - now.1));
        }
        prev = now;
        assert!(plant.time() < Duration::from_secs(20));
    }
    let measured = (crossings[2] - crossings[0]) / 2.0;
    let expect = 4.0 * (inertia / (m * G * l)).sqrt() * ellip_k((theta0 / 2.0).sin());
    let rel = (measured - expect).abs() / expect;
    // Interpolating dq linearly within a 0.2 ms step is good to ~1e-7 of a ~1.3 s period.
    assert!(
        rel < 1e-6,
        "period {measured} s vs {expect} s (rel {rel:e})"
    );
}

/// A planar 2-link arm: two parallel horizontal axes (−y of W), links along x at q = 0.
fn two_link(
    m1: f32,
    l1: f32,
    c1: f32,
    m2: f32,
    l2: f32,
    c2: f32,
) -> Vec<protocol::record::ModuleRecord> {
    let prox = PartKinematics {
        alpha: FRAC_PI_2 as f32,
        ..Default::default()
    };
    let lk = |a: f32, m: f32, c: f32| LinkModule {
        a,
        mass: point_mass(m, [c, 0.0, 0.0], [0.001, 0.003, 0.003]),
        ..Default::default()
    };
    vec![
        joint_record(1, prox, joint_data(JointType::Revolute, 0.0, 1e-5, 100.0)),
        link_record(2, lk(l1, m1, c1)),
        joint_record(
            3,
            PartKinematics::default(),
            joint_data(JointType::Revolute, 0.0, 1e-5, 100.0),
        ),
        link_record(4, lk(l2, m2, c2)),
    ]
}

#[test]
fn holding_torque_of_horizontal_two_link_arm() {
    let (m1, l1, c1, m2, l2, c2) = (3.0f32, 0.4f32, 0.2f32, 1.5f32, 0.3f32, 0.1f32);
    let records = two_link(m1, l1, c1, m2, l2, c2);
    let [m1, l1, c1, m2, l2, c2] = [m1, l1, c1, m2, l2, c2].map(f64::from);
    let chain = Chain::from_records(&records).unwrap();
    // Positive q about −y lifts the arm; the holding torque is the weight times the lever.
    let g = chain.gravity(&[0.0, 0.0]);
    let t1 = G * (m1 * c1 + m2 * (l1 + c2));
    let t2 = G * m2 * c2;
    assert!(
        (g[0] - t1).abs() < 1e-9 * t1 && (g[1] - t2).abs() < 1e-9 * t2,
        "{g} vs {t1} {t2}"
    );
    // Link 1 raised by 0.5 rad, link 2 back to horizontal.
    let g = chain.gravity(&[0.5, -0.5]);
    let t1 = G * (m1 * c1 * 0.5f64.cos() + m2 * (l1 * 0.5f64.cos() + c2));
    assert!(
        (g[0] - t1).abs() < 1e-9 * t1 && (g[1] - t2).abs() < 1e-9 * t2,
        "{g} vs {t1} {t2}"
    );
    // Pointing straight up: no torque.
    let g = chain.gravity(&[FRAC_PI_2, 0.0]);
    assert!(g.amax() < 1e-12, "{g}");
    // A 2 kg payload 0.1 m beyond the tool (tool = end of link 2) on the horizontal arm.
    let config =
        PlantConfig::frictionless(&records).with_payload(Payload::point(2.0, [0.1, 0.0, 0.0]));
    let plant = Plant::new(&records, config, 0).unwrap();
    let g = plant.chain().gravity(&[0.0, 0.0]);
    let t1 = G * (m1 * c1 + m2 * (l1 + c2) + 2.0 * (l1 + l2 + 0.1));
    let t2 = G * (m2 * c2 + 2.0 * (l2 + 0.1));
    assert!(
        (g[0] - t1).abs() < 1e-9 * t1 && (g[1] - t2).abs() < 1e-9 * t2,
        "{g} vs {t1} {t2}"
    );
}

fn chains() -> Vec<Chain> {
    let mut v: Vec<Chain> = ["I", "II", "III"]
        .iter()
        .map(|a| Chain::from_records(&lwa4p(a)).unwrap())
        .collect();
    for seed in 0..12 {
        let records = random_assembly(seed, 1 + (seed as usize % 7), seed % 2 == 1);
        v.push(Chain::from_records(&records).unwrap());
    }
    v
}

fn config(seed: u64, n: usize, scale: f64) -> Vec<f64> {
    let mut r = sim::rng::SimRng::new(seed);
    (0..n).map(|_| r.uniform(-scale, scale)).collect()
}

#[test]
fn mass_matrix_symmetric_positive_definite_and_round_trip() {
    for (c, chain) in chains().iter().enumerate() {
        let n = chain.dof();
        for s in 0..5 {
            let q = config(100 * c as u64 + s, n, 3.0);
            let dq = config(200 * c as u64 + s, n, 2.0);
            let tau = config(300 * c as u64 + s, n, 20.0);
            let m = chain.mass_matrix(&q);
            assert_eq!(m, m.transpose(), "chain {c}");
            let min = m.clone().symmetric_eigenvalues().min();
            assert!(min > 0.0, "chain {c}: min eigenvalue {min}");
            // FD uses M (Jacobians) + the recursion at q̈ = 0; ID is the recursion with q̈.
            let ddq = chain.forward_dynamics(&q, &dq, &tau).unwrap();
            let back = chain.inverse_dynamics(&q, &dq, ddq.as_slice());
            let scale = tau.iter().fold(1.0f64, |a, t| a.max(t.abs()));
            let err = (back - nalgebra::DVector::from_vec(tau.clone())).amax();
            assert!(err < 1e-10 * scale, "chain {c}: round trip error {err}");
            // And ID is linear in q̈ with slope M: ID(e_k) − ID(0) = M e_k.
            let h = chain.inverse_dynamics(&q, &dq, &vec![0.0; n]);
            assert!((h.clone() - chain.bias(&q, &dq)).amax() < 1e-12 * (1.0 + h.amax()));
            for k in 0..n {
                let mut e = vec![0.0; n];
                e[k] = 1.0;
                let col = chain.inverse_dynamics(&q, &dq, &e) - &h;
                let err = (col - m.column(k)).amax();
                assert!(err < 1e-9 * (1.0 + m.amax()), "chain {c} column {k}: {err}");
            }
        }
    }
}

#[test]
fn gravity_is_gradient_of_potential_and_power_balance_holds() {
    for (c, chain) in chains().iter().enumerate() {
        let n = chain.dof();
        let q = config(7 + c as u64, n, 3.0);
        let dq = config(11 + c as u64, n, 1.5);
        let zero = vec![0.0; n];
        let g = chain.gravity(&q);
        let eps = 1e-6;
        for k in 0..n {
            let (mut qp, mut qm) = (q.clone(), q.clone());
            qp[k] += eps;
            qm[k] -= eps;
            let dv = (chain.energy(&qp, &zero).potential - chain.energy(&qm, &zero).potential)
                / (2.0 * eps);
            assert!(
                (dv - g[k]).abs() < 1e-6 * (1.0 + g.amax()),
                "chain {c} joint {k}: dV/dq {dv} vs g {}",
                g[k]
            );
        }
        // q̇ᵀ C q̇ = ½ q̇ᵀ Ṁ q̇ (Ṁ − 2C skew-symmetric along q̇), Ṁ by central differences.
        let (mut qp, mut qm) = (q.clone(), q.clone());
        for k in 0..n {
            qp[k] += eps * dq[k];
            qm[k] -= eps * dq[k];
        }
        let mdot = (chain.mass_matrix(&qp) - chain.mass_matrix(&qm)) / (2.0 * eps);
        let v = nalgebra::DVector::from_vec(dq.clone());
        let lhs = v.dot(&(chain.bias(&q, &dq) - &g));
        let rhs = 0.5 * v.dot(&(&mdot * &v));
        assert!(
            (lhs - rhs).abs() < 1e-6 * (1.0 + rhs.abs()),
            "chain {c}: {lhs} vs {rhs}"
        );
        // Kinetic energy from body velocities equals ½ q̇ᵀ M q̇.
        let t = chain.energy(&q, &dq).kinetic;
        let tm = 0.5 * v.dot(&(chain.mass_matrix(&q) * &v));
        assert!(
            (t - tm).abs() < 1e-12 * (1.0 + tm),
            "chain {c}: {t} vs {tm}"
        );
    }
}

/// A single joint with a vertical axis (no gravity torque) and friction β_v, β_c.
fn vertical_joint(bv: f32, bc: f32) -> Vec<protocol::record::ModuleRecord> {
    let mut jd = joint_data(JointType::Revolute, 0.0, 2e-5, 100.0);
    jd.viscous_friction = bv;
    jd.coulomb_friction = bc;
    vec![
        joint_record(1, PartKinematics::default(), jd),
        link_record(
            2,
            LinkModule {
                a: 0.3,
                mass: point_mass(1.0, [0.15, 0.0, 0.0], [0.001, 0.01, 0.01]),
                ..Default::default()
            },
        ),
    ]
}

#[test]
fn torque_below_coulomb_level_only_creeps_within_the_smoothing() {
    let (bv, bc) = (2.0f32, 3.0f32);
    let records = vertical_joint(bv, bc);
    let config = PlantConfig::nominal(&records);
    let vs = config.coulomb_velocity_scale;
    let mut plant = Plant::new(&records, config.clone(), 0).unwrap();
    let tau = 0.5 * f64::from(bc);
    plant.set_torque(&[tau]).unwrap();
    plant.advance(Duration::from_secs(2)).unwrap();
    // Steady creep solves β_v v + β_c tanh(v/v_s) = τ, so v < v_s atanh(τ/β_c).
    let bound = vs * (tau / f64::from(bc)).atanh();
    assert!(
        plant.dq()[0] > 0.0 && plant.dq()[0] <= bound,
        "creep {} vs bound {bound}",
        plant.dq()[0]
    );
    assert!(plant.q()[0] <= 2.0 * bound, "q {} after 2 s", plant.q()[0]);
    // Above the Coulomb level it breaks away: steady speed (τ − β_c)/β_v ≈ 0.75 rad/s.
    let mut plant = Plant::new(&records, config, 0).unwrap();
    plant.set_torque(&[1.5 * f64::from(bc)]).unwrap();
    plant.advance(Duration::from_secs(2)).unwrap();
    let v_free = (1.5 * f64::from(bc) - f64::from(bc)) / f64::from(bv);
    assert!(
        (plant.dq()[0] - v_free).abs() < 0.01 * v_free,
        "breakaway speed {}",
        plant.dq()[0]
    );
}

#[test]
fn torque_is_saturated_and_reported() {
    let records = lwa4p("I");
    let mut plant = Plant::new(&records, PlantConfig::nominal(&records), 0).unwrap();
    // k_τ k_r I_max: 0.0429·160·7 = 48.048 N·m for PB1/PB2, 0.1·100·2 = 20 N·m for PB3.
    let lim = [48.048, 48.048, 48.048, 48.048, 20.0, 20.0];
    for (j, l) in lim.iter().enumerate() {
        assert!(
            (plant.chain().joints()[j].torque_limit - l).abs() < 1e-4,
            "joint {j}"
        );
    }
    let sat = plant
        .set_torque(&[100.0, -10.0, 0.0, -60.0, 19.0, -25.0])
        .unwrap();
    assert_eq!(sat.iter().collect::<Vec<_>>(), vec![0, 3, 5]);
    let a = plant.applied_torque().to_vec();
    assert!(
        (a[0] - lim[0]).abs() < 1e-4 && (a[3] + lim[3]).abs() < 1e-4 && (a[5] + 20.0).abs() < 1e-4
    );
    assert_eq!((a[1], a[4]), (-10.0, 19.0));
    plant.advance(Duration::from_millis(10)).unwrap();
    assert!((plant.saturation_time()[0] - 0.01).abs() < 1e-9 && plant.saturation_time()[1] == 0.0);
    // Refused input changes nothing.
    let before = plant.applied_torque().to_vec();
    let e = plant
        .set_torque(&[1.0, f64::NAN, 0.0, 0.0, 0.0, 0.0])
        .unwrap_err();
    assert!(
        matches!(e, PlantError::NonFiniteInput { what: "tau", index: 1, value } if value.is_nan()),
        "{e}"
    );
    assert!(matches!(
        plant.set_torque(&[1.0]),
        Err(PlantError::InputLength {
            expected: 6,
            got: 1,
            ..
        })
    ));
    assert_eq!(plant.applied_torque(), &before[..]);
}

#[test]
fn limits_are_flagged_not_enforced() {
    let records = vertical_joint(0.0, 0.0);
    let mut plant = Plant::new(&records, PlantConfig::frictionless(&records), 0).unwrap();
    plant.set_state(&[2.9], &[1.0]).unwrap();
    assert!(plant.beyond_limits().is_empty());
    plant.advance(Duration::from_millis(200)).unwrap();
    assert!(plant.q()[0] > 3.0, "the plant does not stop at the limit");
    assert!(plant.beyond_limits().contains(0) && plant.ever_beyond_limits().contains(0));
    assert_eq!(plant.ever_beyond_limits(), JointSet(1));
}

fn run(seed: u64) -> (Vec<u64>, Vec<u64>) {
    let records = lwa4p("I");
    let config = PlantConfig::assembly_dependent(&records, 99).with_encoder_noise(1e-4);
    let mut plant = Plant::new(&records, config, seed).unwrap();
    let (mut qs, mut ms) = (Vec::new(), Vec::new());
    let target = [0.3, -0.4, 0.5, 0.2, -0.6, 0.8];
    for _ in 0..500 {
        // PD + gravity on the measured position at 1 kHz.
        let y = plant.measured_q();
        let g = plant.chain().gravity(&y);
        let tau: Vec<f64> = (0..6)
            .map(|j| g[j] + 200.0 * (target[j] - y[j]) - 20.0 * plant.dq()[j])
            .collect();
        plant.set_torque(&tau).unwrap();
        plant.advance(Duration::from_millis(1)).unwrap();
        qs.extend(plant.q().iter().chain(plant.dq()).map(|x| x.to_bits()));
        ms.extend(y.iter().map(|x| x.to_bits()));
    }
    (qs, ms)
}

#[test]
fn same_seed_gives_bit_identical_trajectories() {
    let a = run(5);
    let b = run(5);
    assert!(a == b, "same seed, different trajectory");
    let c = run(6);
    assert_ne!(
        a.1, c.1,
        "a different noise seed must change the encoder readings"
    );
}

#[test]
fn friction_factors_are_assembly_dependent_and_in_range() {
    let records = lwa4p("I");
    let nominal = PlantConfig::nominal(&records);
    let a = PlantConfig::assembly_dependent(&records, 1);
    let b = PlantConfig::assembly_dependent(&records, 1);
    let c = PlantConfig::assembly_dependent(&records, 2);
    assert_eq!(a, b);
    assert_ne!(a.friction, c.friction);
    for (t, n) in a.friction.iter().zip(&nominal.friction) {
        for r in [t.viscous / n.viscous, t.coulomb / n.coulomb] {
            assert!((0.7..1.4).contains(&r), "factor {r}");
        }
    }
}

#[test]
fn bad_records_are_refused_with_serial_and_field() {
    let mut records = lwa4p("I");
    if let ModuleBody::Link(l) = &mut records[2].body {
        l.mass.mass = f32::NAN;
    }
    let e = Chain::from_records(&records).unwrap_err().to_string();
    assert!(e.contains("serial 1007") && e.contains("link.mass"), "{e}");

    let mut records = lwa4p("I");
    if let ModuleBody::Joint(j) = &mut records[3].body {
        // Inertia about the origin smaller than the CoM's own m|r|²: not physical.
        j.distal.mass.inertia.xx = 0.001;
    }
    let e = Chain::from_records(&records).unwrap_err().to_string();
    assert!(
        e.contains("serial 1003") && e.contains("distal.inertia"),
        "{e}"
    );

    let mut records = lwa4p("I");
    records.swap(7, 8);
    let e = Chain::from_records(&records).unwrap_err();
    assert!(
        matches!(
            e,
            PlantError::EndEffectorNotLast {
                serial: 1009,
                after: 1,
                ..
            }
        ),
        "{e}"
    );

    let records = lwa4p("I");
    let e = Chain::from_records(&records[2..3]).unwrap_err();
    assert!(matches!(e, PlantError::NoJoints { modules: 1 }));

    // Friction too stiff for the step: refused with the joint named.
    let records = vertical_joint(2.0, 3.0);
    let mut config = PlantConfig::nominal(&records);
    config.coulomb_velocity_scale = 1e-5;
    let e = Plant::new(&records, config, 0).unwrap_err();
    assert!(
        matches!(
            e,
            PlantError::StiffFriction {
                joint: 0,
                serial: 1,
                ..
            }
        ),
        "{e}"
    );
    let mut config = PlantConfig::nominal(&records);
    config.friction.pop();
    assert!(matches!(
        Plant::new(&records, config, 0),
        Err(PlantError::ConfigLength {
            field: "friction",
            ..
        })
    ));
}

#[test]
fn encoder_quantizes_to_counts() {
    let records = vertical_joint(0.0, 0.0);
    let mut plant = Plant::new(&records, PlantConfig::frictionless(&records), 0).unwrap();
    let res = 2.0 * PI / f64::from(1u32 << 19);
    assert_eq!(plant.encoder_resolution(0), res);
    plant.set_state(&[1000.4 * res], &[0.0]).unwrap();
    assert_eq!(plant.measured_q(), vec![1000.0 * res]);
    let mut counts = [0i64];
    plant.measure_counts(&mut counts);
    assert_eq!(counts, [1000]);
    plant.set_state(&[-2.6 * res], &[0.0]).unwrap();
    assert_eq!(plant.measured_q(), vec![-3.0 * res]);
    // Noise: σ = 10 counts gives readings spread around the truth with about that σ.
    let records = vertical_joint(0.0, 0.0);
    let config = PlantConfig::frictionless(&records).with_encoder_noise(10.0 * res);
    let mut plant = Plant::new(&records, config, 3).unwrap();
    let xs: Vec<f64> = (0..4000).map(|_| plant.measured_q()[0] / res).collect();
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
    assert!(
        mean.abs() < 0.6 && (sd - 10.0).abs() < 0.6,
        "mean {mean} sd {sd}"
    );
}
