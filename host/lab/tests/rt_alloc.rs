//! The real-time cycles allocate nothing: the controller side's `ControlCycle::step` (every
//! law, through a restart), the command gate, and the simulated arm's exchange. Counted with a
//! global allocator wrapper (this test binary only, this thread only).

use std::time::Duration;

use modrob_lab::plant_arm::SimPlantArm;
use modrob_rt::arm_side::ArmSide;
use modrob_rt::control_loop::{ControlCycle, ControllerKind, Tuning};
use modrob_rt::gate::{Actuation, CommandGate};
use modrob_rt::payload::{ArmState, JointState, MAX_JOINTS, TorqueCommand};

// One copy of the counting allocator for every host crate's tests: `modrob-model` owns it.
#[path = "../../model/tests/support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{Counter, count};

fn records() -> Vec<protocol::record::ModuleRecord> {
    let path = modrob_records::default_modules();
    modrob_records::characterization::load_assembly(&path, "II").unwrap()
}

fn counted(f: impl FnOnce()) -> usize {
    count(f).0
}

#[test]
fn control_cycle_allocates_nothing() {
    let recs = records();
    for kind in [
        ControllerKind::Id,
        ControllerKind::Pb,
        ControllerKind::Pbafc,
        ControllerKind::Pid,
    ] {
        let mut cycle = ControlCycle::new(kind, Tuning::default(), &recs).unwrap();
        let mut st = JointState::ZERO;
        st.n = cycle.dof() as u32;
        st.period_ns = 1_000_000;
        let mut cmd = TorqueCommand::ZERO;
        let n = counted(|| {
            for k in 0..300u64 {
                st.seq = k;
                st.t_ns = k * 1_000_000;
                // Ready for 10 cycles, running, a safe stop at 150, running again at 160.
                st.arm_state = if k < 10 || (150..160).contains(&k) {
                    ArmState::Ready as u32
                } else {
                    ArmState::Running as u32
                };
                for j in 0..6 {
                    st.q[j] = 0.01 * (k as f64 * 0.01 + j as f64).sin();
                    st.dq[j] = 0.01 * (k as f64 * 0.01 + j as f64).cos();
                }
                cycle.step(&st, &mut cmd).unwrap();
            }
        });
        assert_eq!(n, 0, "{kind:?}: {n} allocations in 300 cycles");
        assert!(cycle.running());
        assert!(cmd.tau[..6].iter().all(|t| t.is_finite()));
    }
}

#[test]
fn gate_and_sim_arm_allocate_nothing() {
    let recs = records();
    let mut arm = SimPlantArm::new(
        "II",
        &recs,
        sim::plant::PlantConfig::nominal(&recs),
        1,
        Duration::from_millis(1),
    )
    .unwrap();
    let mut gate = CommandGate::new(3);
    let mut st = JointState::ZERO;
    let mut tau = [0.0f64; MAX_JOINTS];
    let mut c = TorqueCommand::ZERO;
    c.mode = modrob_rt::payload::MODE_TORQUE;
    // Not a closure: rustc 1.95 ICEs on a closure capturing these payloads (broken MIR).
    let counter = Counter::start();
    for k in 0..200u64 {
        c.answers_seq = k.wrapping_sub(1);
        let out = gate.cycle(k.checked_sub(1), u64::MAX, Some(&c), k == 0);
        tau[..6].fill(if k % 2 == 0 { 1.0 } else { -1.0 });
        let act = if k == 100 {
            Actuation::Brake
        } else {
            out.actuation
        };
        arm.exchange(act, &tau, &mut st).unwrap();
    }
    let n = counter.stop();
    assert_eq!(n, 0, "{n} allocations in 200 bus cycles");
    assert_eq!(gate.state(), ArmState::Running);
}

#[test]
fn ownership_decisions_allocate_nothing() {
    use modrob_rt::owner::{Claim, Claimant, MAX_FOREIGN_SOURCES, Ownership, Source};
    let owner = Claimant {
        node: 1,
        pid: 100,
        controller: 1,
        claim_publisher: 11,
        command_publisher: 12,
    };
    let other = Claimant {
        node: 2,
        pid: 200,
        controller: 3,
        claim_publisher: 21,
        command_publisher: 22,
    };
    let mut o = Ownership::new();
    let counter = Counter::start();
    let granted = o.claim(&owner, 0, None);
    let mut owner_samples = 0u64;
    for k in 0..200u64 {
        if o.command_from(12) == Source::Owner {
            owner_samples += 1;
        }
        // Foreign publishers, more than the table remembers.
        let _ = o.command_from(1000 + (k % (2 * MAX_FOREIGN_SOURCES as u64)) as u128);
        let _ = o.may_enable(21);
    }
    let refused = o.claim(&other, 200, Some(true));
    let n = counter.stop();
    assert_eq!(n, 0, "{n} allocations in 200 cycles of ownership decisions");
    assert_eq!(granted, Claim::Granted);
    assert!(matches!(refused, Claim::Refused(_)));
    assert_eq!((owner_samples, o.foreign_commands()), (200, 200));
}
