//! Controller inputs, errors, saturation counting and the gravity-hold mode.

mod control_common;
use control_common::*;
use modrob_model::control::{
    ControlError, Controller, FrictionConfig, GravityHold, IdGains, InverseDynamics, Measured,
    PassivityBased, PbGains, Reference,
};

const BETA: [[f64; 2]; 2] = [[2.0, 1.0], [1.5, 0.8]];

#[test]
fn wrong_lengths_and_non_finite_inputs_write_nothing() {
    let mut arm = TwoLink::default();
    let j = joints(&arm.rotor, &BETA, 100.0);
    let mut ctrl = InverseDynamics::new(&j, IdGains::paper(2), FrictionConfig::default()).unwrap();
    let mut tau = [7.0, 7.0];
    let ok_state = Measured {
        q: &[0.0, 0.0],
        dq: &[0.0, 0.0],
    };
    let r = Reference {
        q: &[0.0, 0.0],
        dq: &[0.0, 0.0],
        ddq: &[0.0, 0.0],
    };

    let bad = Measured {
        q: &[0.0],
        dq: &[0.0, 0.0],
    };
    let e = ctrl.update(&mut arm, &bad, &r, 1e-3, &mut tau).unwrap_err();
    assert_eq!(
        e,
        ControlError::Dimension {
            what: "state.q",
            expected: 2,
            got: 1
        }
    );

    let nan = Measured {
        q: &[0.0, 0.0],
        dq: &[0.0, f64::NAN],
    };
    let e = ctrl.update(&mut arm, &nan, &r, 1e-3, &mut tau).unwrap_err();
    assert!(
        e.to_string().starts_with("state.dq[1] is not finite"),
        "{e}"
    );

    let e = ctrl
        .update(&mut arm, &ok_state, &r, 0.0, &mut tau)
        .unwrap_err();
    assert_eq!(e, ControlError::TimeStep(0.0));

    let mut pendulum = Pendulum::default();
    let e = ctrl
        .update(&mut pendulum, &ok_state, &r, 1e-3, &mut tau)
        .unwrap_err();
    assert_eq!(
        e,
        ControlError::ModelDof {
            expected: 2,
            got: 1
        }
    );

    assert_eq!(tau, [7.0, 7.0], "an erroring cycle wrote torques");
    assert_eq!(ctrl.saturation().cycles(), 0);
    ctrl.update(&mut arm, &ok_state, &r, 1e-3, &mut tau)
        .unwrap();
    assert_eq!(ctrl.saturation().cycles(), 1);
    // At rest with zero error the command is g(q).
    let g = arm.g_arr(&[0.0, 0.0]);
    assert!((tau[0] - g[0]).abs() < 1e-12 && (tau[1] - g[1]).abs() < 1e-12);
}

#[test]
fn bad_gains_and_limits_are_named() {
    let arm = TwoLink::default();
    let j = joints(&arm.rotor, &BETA, 100.0);
    let mut g = IdGains::paper(2);
    g.kd[1] = -1.0;
    let e = InverseDynamics::new(&j, g, FrictionConfig::default()).unwrap_err();
    assert_eq!(
        e.to_string(),
        "kd of joint 1 is -1, must be positive and finite"
    );
    let e = PassivityBased::new(&j, PbGains::paper(3), FrictionConfig::default()).unwrap_err();
    assert_eq!(
        e,
        ControlError::Dimension {
            what: "kv",
            expected: 2,
            got: 3
        }
    );
    let mut j0 = j.clone();
    j0[0].torque_limit = 0.0;
    let e = InverseDynamics::new(&j0, IdGains::paper(2), FrictionConfig::default()).unwrap_err();
    assert!(
        e.to_string().starts_with("torque_limit of joint 0 is 0"),
        "{e}"
    );
}

#[test]
fn saturation_clamps_and_counts() {
    let mut arm = TwoLink::default();
    let mut j = joints(&arm.rotor, &BETA, 3.0);
    j[1].torque_limit = 1e4;
    let mut ctrl = InverseDynamics::new(&j, IdGains::paper(2), FrictionConfig::default()).unwrap();
    let mut tau = [0.0; 2];
    let s = Measured {
        q: &[0.0, 0.0],
        dq: &[0.0, 0.0],
    };
    // A large error on joint 0 only; joint 1 (coupled through M₂₁) has a wide limit.
    let r = Reference {
        q: &[1.0, 0.0],
        dq: &[0.0, 0.0],
        ddq: &[0.0, 0.0],
    };
    for _ in 0..4 {
        ctrl.update(&mut arm, &s, &r, 1e-3, &mut tau).unwrap();
    }
    assert_eq!(tau[0], 3.0);
    assert!(tau[1].abs() > 3.0 && tau[1].abs() < 1e4);
    let sat = ctrl.saturation();
    assert_eq!(sat.saturated_cycles(), 4);
    assert_eq!(sat.saturated_cycles_per_joint(), &[4, 0]);
    assert_eq!(sat.last_saturated_joints(), 1);
    ctrl.reset();
    assert_eq!(ctrl.saturation().saturated_cycles(), 0);
}

#[test]
fn gravity_hold_keeps_a_pendulum_in_place() {
    let pendulum = Pendulum::default();
    let j = joints(&[pendulum.rotor], &[[0.0, 0.0]], 100.0);
    let mut hold = GravityHold::new(&j).unwrap();
    let mut model = pendulum.clone();
    let mut plant = Plant::new(pendulum, vec![[0.05, 0.0]], 0.0, vec![0.4]);
    // The reference is ignored: give it something far away.
    let far = |_t: f64| (vec![2.0], vec![1.0], vec![0.0]);
    let mut drift = 0.0f64;
    run(
        &mut plant,
        &mut hold,
        &mut model,
        &far,
        2e-3,
        4,
        3.0,
        &mut |_, p, _, _| {
            drift = drift.max((p.q[0] - 0.4).abs());
        },
    );
    assert_eq!(hold.held_position(), Some(&[0.4][..]));
    assert!(drift < 1e-9, "drifted by {drift:e}");
    // Push it: the weak spring brings it back, and gravity is compensated throughout.
    plant.dq[0] = 1.0;
    run(
        &mut plant,
        &mut hold,
        &mut model,
        &far,
        2e-3,
        4,
        3.0,
        &mut |_, _, _, _| {},
    );
    assert!((plant.q[0] - 0.4).abs() < 1e-3, "at {}", plant.q[0]);
}
