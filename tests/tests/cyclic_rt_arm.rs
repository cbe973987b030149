//! `host::cyclic::rt_arm::CanopenArm` — the cyclic CANopen master as the real-time loop's arm
//! side — on the simulated assembly III: torque, brake (CiA 402 quick stop, sampling goes on),
//! and re-enable on the next `Apply`.

#![allow(clippy::needless_range_loop)] // joint-indexed loops over parallel arrays

mod sim_common;

use host::commission::{CommissionOptions, commission};
use host::cyclic::rt_arm::CanopenArm;
use host::cyclic::{CyclicOptions, configure};
use host::model::Workspace;
use host::rt::JointState;
use host::rt::arm::ArmSide;
use host::rt::gate::Actuation;
use host::rt::payload::{JOINT_BRAKED, JOINT_FAULT};
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim::plant::PlantConfig;
use sim_common::*;

fn state() -> JointState {
    JointState {
        seq: 0,
        t_ns: 0,
        stamp_mono_ns: 0,
        reply_by_mono_ns: 0,
        period_ns: 0,
        n: 0,
        arm_state: 0,
        q: [0.0; 8],
        dq: [0.0; 8],
        status: [0; 8],
    }
}

#[test]
fn canopen_arm_applies_brakes_and_re_enables() {
    let records = lwa4p("III");
    let mut asm = SimAssembly::new(
        &records,
        AssemblyOptions {
            plant: Some(PlantConfig::nominal(&records)),
            ..AssemblyOptions::default()
        },
    )
    .unwrap();
    let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
    let m = configure(&mut asm, &c, &CyclicOptions::virtual_time(1000.0)).unwrap();
    let mut arm = CanopenArm::new("III", asm, m).unwrap();
    assert_eq!(arm.dof(), 4);
    let mut out = state();
    let mut ws = Workspace::new(&c.model);
    let mut g = [0.0; 4];
    let joints = [0usize, 1, 3, 4];
    for _ in 0..50 {
        arm.exchange(Actuation::Apply, &g, &mut out).unwrap();
        host::model::gravity(&c.model, &mut ws, &out.q[..4], &mut g);
    }
    assert_eq!(out.n, 4);
    for j in 0..4 {
        assert_eq!(out.status[j] & (JOINT_BRAKED | JOINT_FAULT), 0);
        assert!(
            out.q[j].abs() < 0.02,
            "gravity hold keeps joint {j} near 0: {}",
            out.q[j]
        );
        let io = arm.bus().module(joints[j]).joint.as_ref().unwrap().get();
        assert!(io.enabled && !io.brake);
    }
    // Brake: quick stop, the drives disable and brake; sampling continues.
    for _ in 0..20 {
        arm.exchange(Actuation::Brake, &g, &mut out).unwrap();
    }
    for j in 0..4 {
        assert_ne!(out.status[j] & JOINT_BRAKED, 0);
        assert_eq!(
            out.status[j] & JOINT_FAULT,
            0,
            "TPDOs keep coming while braked"
        );
        let io = arm.bus().module(joints[j]).joint.as_ref().unwrap().get();
        assert!(
            !io.enabled && io.brake && io.current == 0.0,
            "joint {j}: {io:?}"
        );
    }
    let held: Vec<f64> = out.q[..4].to_vec();
    for _ in 0..10 {
        arm.exchange(Actuation::Brake, &g, &mut out).unwrap();
    }
    assert_eq!(&out.q[..4], &held[..], "brakes hold the arm");
    // Apply again: re-enabled.
    host::model::gravity(&c.model, &mut ws, &out.q[..4], &mut g);
    for _ in 0..5 {
        arm.exchange(Actuation::Apply, &g, &mut out).unwrap();
    }
    for j in 0..4 {
        assert_eq!(out.status[j] & JOINT_BRAKED, 0);
        let io = arm.bus().module(joints[j]).joint.as_ref().unwrap().get();
        assert!(io.enabled && !io.brake, "joint {j} re-enabled: {io:?}");
    }
    let asm = arm.shutdown().unwrap();
    for &k in &joints {
        assert!(!asm.module(k).joint.as_ref().unwrap().get().enabled);
    }
}
