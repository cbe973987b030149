//! The module firmware enforces its own record's joint limits, seen from the CAN bus (issue 13
//! item 1) — a buggy host that keeps commanding torque outward: on the simulated LWA-4P assembly
//! III with the plant, joint 1 (vertical axis, no gravity torque) limited to ±0.05 rad is
//! enabled in cyclic synchronous torque and commanded outward. Beyond the limit its torque is
//! refused (zero current); beyond limit + margin the drive faults (CiA 402 *Fault*, brake,
//! stage off) with EMCY 0x8612 whose manufacturer bytes name the upper limit and the measured
//! q, status 0x2004 bit 13; re-enabling needs the fault reset, and after it only torque back
//! inside passes.

mod sim_common;

use protocol::cob::NodeId;
use protocol::emcy::{Emcy, JointLimit};
use protocol::pdo::TorqueGroup;
use protocol::record::ModuleBody;
use protocol::sdo::client::Mode;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::assembly::{AssemblyOptions, NodeIds, SimAssembly};
use sim::plant::PlantConfig;
use sim_common::*;

const HOST: u8 = 0x7F;
const UPPER: f32 = 0.05;

struct Bus {
    asm: SimAssembly,
    seen: Seen,
    hb_due: Instant,
}

impl Bus {
    fn controlword(&mut self, cw: u16) {
        download(
            &mut self.asm,
            1,
            0x6040,
            0,
            &cw.to_le_bytes(),
            Mode::Segmented,
            &mut self.seen,
        )
        .unwrap();
    }

    fn statusword(&mut self) -> u32 {
        read_u32(&mut self.asm, 1, 0x6041, 0, &mut self.seen).unwrap()
    }

    /// One 1 ms cycle: host heartbeat, torque `permille` for node 1 (0 for the others), SYNC.
    /// Returns node 1's EMCYs of the cycle.
    fn cycle(&mut self, permille: i16) -> Vec<Emcy> {
        let t0 = self.asm.now();
        if t0 >= self.hb_due {
            self.asm
                .client()
                .send(&CanFrame::new_standard(0x700 + u16::from(HOST), &[0x05]).unwrap())
                .unwrap();
            self.hb_due = t0 + Duration::from_millis(10);
        }
        let first = NodeId::new(1).unwrap();
        let f = TorqueGroup::encode(TorqueGroup::of(first).cob_id, &[permille, 0, 0, 0]).unwrap();
        self.asm.client().send(&f).unwrap();
        self.asm
            .client()
            .send(&CanFrame::new_standard(0x080, &[]).unwrap())
            .unwrap();
        let before = self.seen.frames.len();
        run_for(&mut self.asm, Duration::from_millis(1), &mut self.seen);
        self.seen.frames[before..]
            .iter()
            .filter_map(|(_, f)| Emcy::parse(f))
            .filter(|(n, _)| n.get() == 1)
            .map(|(_, e)| e)
            .collect()
    }

    fn current(&self) -> f32 {
        self.asm.module(0).joint.as_ref().unwrap().get().current
    }

    fn q(&self) -> f64 {
        self.asm.plant().unwrap().borrow().q()[0]
    }
}

#[test]
fn the_firmware_refuses_outward_torque_faults_beyond_the_margin_and_recovers_only_inward() {
    let seed = seed(0x11A1);
    let _g = SeedGuard(seed, "firmware_limits");
    let mut records = lwa4p("III");
    let ModuleBody::Joint(j) = &mut records[0].body else {
        panic!("module 1 of III is a joint")
    };
    j.joint.lower_limit = -UPPER;
    j.joint.upper_limit = UPPER;
    // Margin: 5 % of the 0.1 rad range.
    let margin = 0.05 * 2.0 * UPPER;
    let asm = SimAssembly::new(
        &records,
        AssemblyOptions {
            seed,
            node_ids: NodeIds::Stored,
            plant: Some(PlantConfig::nominal(&records)),
            command_deadline: Duration::from_millis(100),
            ..AssemblyOptions::default()
        },
    )
    .unwrap();
    let mut b = Bus {
        asm,
        seen: Seen::default(),
        hb_due: Instant::ZERO,
    };
    run_for(&mut b.asm, Duration::from_millis(5), &mut b.seen);
    let hb = (u32::from(HOST) << 16) | 50;
    download(
        &mut b.asm,
        1,
        0x1016,
        1,
        &hb.to_le_bytes(),
        Mode::Segmented,
        &mut b.seen,
    )
    .unwrap();
    b.cycle(0);
    b.asm
        .client()
        .send(&CanFrame::new_standard(0x000, &[0x01, 0x01]).unwrap())
        .unwrap(); // NMT start node 1
    run_for(&mut b.asm, Duration::from_millis(1), &mut b.seen);
    download(
        &mut b.asm,
        1,
        0x6060,
        0,
        &[10],
        Mode::Segmented,
        &mut b.seen,
    )
    .unwrap();
    for cw in [0x06, 0x07, 0x0F] {
        b.controlword(cw);
    }
    assert_eq!(b.statusword() & 0x6F, 0x27, "operation enabled");
    // The limits are readable as the CiA 402 objects, in encoder counts (0x2006 per 2π rad).
    let cpr = f64::from(sim::plant::DEFAULT_COUNTS_PER_REV);
    let counts = |x: f64| (x / std::f64::consts::TAU * cpr).round() as i64;
    let min = read_u32(&mut b.asm, 1, 0x607D, 1, &mut b.seen).unwrap() as i32;
    let max = read_u32(&mut b.asm, 1, 0x607D, 2, &mut b.seen).unwrap() as i32;
    assert_eq!(
        (i64::from(min), i64::from(max)),
        (counts(-0.05), counts(0.05))
    );
    let vmax = read_u32(&mut b.asm, 1, 0x607F, 0, &mut b.seen).unwrap();
    let v_rec = f64::from(records[0].joint().unwrap().joint.velocity_limit);
    assert!((f64::from(vmax) - v_rec / std::f64::consts::TAU * cpr).abs() <= 1.0);

    // Outward (+) torque: the joint moves up to the limit; beyond it the current is zero; past
    // limit + margin the drive faults with the limit EMCY.
    let rated = records[0].joint().unwrap().joint.rated_torque;
    let permille: i16 = 300;
    let mut refused_beyond = 0;
    let mut emcy = None;
    for i in 0..3000 {
        let q_before = b.q();
        let e = b.cycle(permille);
        if let Some(e) = e.first() {
            emcy = Some(*e);
            break;
        }
        // The command of this cycle was applied at its SYNC, with the joint at about q_before.
        if q_before > f64::from(UPPER) + 1e-4 {
            assert_eq!(
                b.current(),
                0.0,
                "outward torque beyond the limit at q {q_before}"
            );
            refused_beyond += 1;
        } else if i >= 2 && q_before < f64::from(UPPER) - 1e-3 {
            // (The first command is latched and applied one SYNC later.)
            assert!(
                b.current() > 0.0,
                "torque inside the limits at q {q_before}"
            );
        }
    }
    let e = emcy.expect("no limit EMCY within 3 s of outward torque");
    assert!(
        refused_beyond > 0,
        "the joint never coasted beyond the limit before faulting"
    );
    assert_eq!(e.error_code, 0x8612, "{e:?}");
    let (limit, q_fault) = JointLimit::from_emcy(&e).unwrap();
    assert_eq!(limit, JointLimit::PositionUpper);
    assert!(
        q_fault > UPPER + margin && q_fault < UPPER + margin + 0.01,
        "EMCY q {q_fault}"
    );
    let io = b.asm.module(0).joint.as_ref().unwrap().get();
    assert!(!io.enabled && io.brake && io.current == 0.0, "{io:?}");
    assert_eq!(b.statusword() & 0x4F, 0x08, "CiA 402 fault");
    let st = read_u32(&mut b.asm, 1, 0x2004, 0, &mut b.seen).unwrap();
    assert_ne!(st & (1 << 13), 0, "0x2004 joint-limit bit: {st:#x}");
    // The joint stays braked beyond the limit.
    for _ in 0..20 {
        b.cycle(permille);
    }
    assert!(b.q() > f64::from(UPPER + margin));

    // Enable without the fault reset: still in fault, no current.
    for cw in [0x06, 0x07, 0x0F] {
        b.controlword(cw);
    }
    assert_eq!(
        b.statusword() & 0x4F,
        0x08,
        "no enable without a fault reset"
    );
    b.cycle(-permille);
    assert_eq!(b.current(), 0.0);

    // Fault reset, enable: in recovery — outward refused, inward passes and brings it back.
    for cw in [0x80, 0x06, 0x07, 0x0F] {
        b.controlword(cw);
    }
    assert_eq!(
        b.statusword() & 0x6F,
        0x27,
        "re-enabled after the fault reset"
    );
    let st = read_u32(&mut b.asm, 1, 0x2004, 0, &mut b.seen).unwrap();
    assert_eq!(
        st & (1 << 13),
        0,
        "fault reset clears the limit bit: {st:#x}"
    );
    // (Each command is applied at the SYNC after it was latched: two cycles.)
    assert!(b.cycle(permille).is_empty());
    assert!(b.cycle(permille).is_empty());
    assert_eq!(b.current(), 0.0, "outward torque in recovery");
    let q_enable = b.q();
    let mut back = false;
    for i in 0..2000 {
        let e = b.cycle(-permille);
        assert!(e.is_empty(), "inward torque faulted: {e:?}");
        assert!(i == 0 || b.current() < 0.0, "inward torque refused");
        if b.q() < f64::from(UPPER) {
            back = true;
            break;
        }
    }
    assert!(
        back,
        "inward torque did not bring the joint back from {q_enable}"
    );
    let want = -f32::from(permille) / 1000.0 * rated;
    let j = records[0].joint().unwrap().joint;
    let want_i = (want / (j.torque_constant * j.gear_ratio)).max(-j.current_limit);
    assert!(
        (b.current() - want_i).abs() < 1e-4,
        "{} vs {want_i}",
        b.current()
    );
}
