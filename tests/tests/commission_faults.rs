//! Faults during commissioning on the simulated bus, each with its documented outcome:
//!
//! | fault | outcome |
//! |---|---|
//! | missing module (unpowered), `expected_modules` set | refused: `Missing`, names the last node/serial before the gap |
//! | module stalls mid-transfer, shorter than the SDO retries | SDO retry, commissioned, a note names node + serial |
//! | module stalls mid-transfer for good | refused: `Sdo` timeout, names node, serial, object 0x2000 |
//! | record CRC error | refused: `Record` (CRC mismatch, offset), names node + serial |
//! | record fails validation | refused: `Invalid`, names node, serial, field |
//! | duplicate serial | refused: `DuplicateSerial`, names both nodes |
//! | chain line stuck high (behind the base, or further out) | refused: `SeveralEnabled`, names the position |
//! | a second module taking the same node-ID, answering the serial read late (150 µs, 3 ms: during the record upload), also with an EMCY at every block end | refused: `SeveralEnabled`, names the position and both serials |
//! | chain line stuck low, `expected_modules` set | refused: `Missing` (chain ends at the last node before the line) |
//! | node power-cycles during the upload | restart of the whole sequence (the modules behind it kept their node-IDs: un-configure rounds), commissioned on attempt 2 |
//! | host bus-off | refused: `Bus { BusOff }` in the phase it happened |
//!
//! In every refusal there is no model (the function returns only the error).

mod sim_common;

use embedded_can::nb::Can as _;
use modrob_canopen::bus::{BusError, CanBus};
use modrob_canopen::commission::{CommissionError, CommissionOptions, Phase, commission};
use modrob_lab::sim_bus::SimBus;
use protocol::cob::{self, NodeId};
use protocol::record::{DecodeError, ModuleBody};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::assembly::{AssemblyOptions, FlashImage, SimAssembly};
use sim::bus::NodeConfig;
use sim::gpio::Stuck;
use sim::port::SimCanPort;
use sim::world::{Device, DeviceCtx};
use sim_common::{encoded, lwa4p};

/// The assembly with a hook run on every frame the host sends, plus timed actions.
struct Hooked<F: FnMut(&mut SimBus<SimAssembly>, &CanFrame) -> Vec<(Instant, usize, bool)>> {
    asm: SimBus<SimAssembly>,
    hook: F,
    timed: Vec<(Instant, usize, bool)>,
}

impl<F: FnMut(&mut SimBus<SimAssembly>, &CanFrame) -> Vec<(Instant, usize, bool)>> Hooked<F> {
    fn due(&mut self) {
        let now = self.asm.now();
        let (due, rest): (Vec<_>, Vec<_>) = self.timed.drain(..).partition(|(t, _, _)| *t <= now);
        self.timed = rest;
        for (_, k, on) in due {
            self.asm.set_power(k, on);
        }
    }
}

impl<F: FnMut(&mut SimBus<SimAssembly>, &CanFrame) -> Vec<(Instant, usize, bool)>> CanBus
    for Hooked<F>
{
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        let more = (self.hook)(&mut self.asm, f);
        self.timed.extend(more);
        self.due();
        CanBus::send(&mut self.asm, f)
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        loop {
            self.due();
            match self.timed.iter().map(|t| t.0).min() {
                Some(t) if t < deadline => {
                    if let Some(f) = CanBus::recv(&mut self.asm, t)? {
                        return Ok(Some(f));
                    }
                }
                _ => return CanBus::recv(&mut self.asm, deadline),
            }
        }
    }
    fn now(&self) -> Instant {
        self.asm.now()
    }
}

fn is_record_request(f: &CanFrame, node: u8) -> bool {
    let n = NodeId::new(node).unwrap();
    f.cob_id() == Some(cob::sdo_rx(n))
        && f.payload()[0] & 0xE0 == 0xA0
        && f.payload()[1..3] == [0x00, 0x20]
}

fn opts() -> CommissionOptions {
    CommissionOptions::virtual_time()
}

fn asm_with(o: AssemblyOptions) -> SimBus<SimAssembly> {
    SimBus(SimAssembly::new(&lwa4p("I"), o).unwrap())
}

#[test]
fn missing_module_is_named_by_the_gap() {
    let mut asm = asm_with(AssemblyOptions::default());
    asm.set_power(4, false);
    let o = CommissionOptions {
        expected_modules: Some(9),
        ..opts()
    };
    let e = commission(&mut asm, &o).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(
            e,
            CommissionError::Missing {
                found: 4,
                expected: 9,
                last: Some((4, 1003))
            }
        ),
        "{msg}"
    );
    assert!(
        msg.contains("node 4 (serial 1003)") && msg.contains("module 5 is missing"),
        "{msg}"
    );
}

#[test]
fn short_stall_mid_transfer_is_retried() {
    let mut stalled = false;
    let mut bus = Hooked {
        asm: asm_with(AssemblyOptions::default()),
        hook: |asm: &mut SimBus<SimAssembly>, f: &CanFrame| {
            if !stalled && is_record_request(f, 2) {
                stalled = true;
                // Longer than one SDO timeout (5 ms), shorter than the three attempts.
                asm.module(1)
                    .stall_until(asm.now() + Duration::from_millis(7));
            }
            Vec::new()
        },
        timed: Vec::new(),
    };
    let c = commission(&mut bus, &opts()).unwrap();
    assert_eq!(c.modules.len(), 9);
    assert_eq!(c.timing.attempts, 1);
    assert!(
        c.notes
            .iter()
            .any(|n| n.contains("node 2 (serial 1002): record upload retried")),
        "{:?}",
        c.notes
    );
}

#[test]
fn module_that_stops_answering_mid_transfer_is_named() {
    let mut bus = Hooked {
        asm: asm_with(AssemblyOptions::default()),
        hook: |asm: &mut SimBus<SimAssembly>, f: &CanFrame| {
            // Stall module 2 once its block upload has started (the host's "start" request).
            let n = NodeId::new(2).unwrap();
            if f.cob_id() == Some(cob::sdo_rx(n)) && f.payload()[0] == 0xA3 {
                asm.module(1)
                    .stall_until(asm.now() + Duration::from_secs(10));
            }
            Vec::new()
        },
        timed: Vec::new(),
    };
    let o = CommissionOptions {
        attempts: 1,
        ..opts()
    };
    let e = commission(&mut bus, &o).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(
            e,
            CommissionError::Sdo {
                phase: Phase::Upload,
                node: 2,
                serial: 1002,
                index: 0x2000,
                ..
            }
        ),
        "{msg}"
    );
    assert!(msg.contains("0x05040000"), "{msg}");
}

#[test]
fn record_crc_error_is_refused_naming_node_and_serial() {
    let recs = lwa4p("I");
    let mut bytes = encoded(&recs[2]);
    bytes[10] ^= 0x40;
    let mut asm = SimBus(
        SimAssembly::new(
            &recs,
            AssemblyOptions {
                images: vec![(2, FlashImage::Bytes(bytes))],
                ..AssemblyOptions::default()
            },
        )
        .unwrap(),
    );
    let e = commission(&mut asm, &opts()).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(
            e,
            CommissionError::Record {
                node: 3,
                serial: 1007,
                reason: DecodeError::CrcMismatch { .. },
                ..
            }
        ),
        "{msg}"
    );
}

#[test]
fn invalid_record_is_refused_naming_the_field() {
    let recs = lwa4p("I");
    let mut bad = recs[5].clone();
    match &mut bad.body {
        ModuleBody::Link(l) => l.mass.mass = -2.0,
        _ => panic!("module 6 of assembly I is a link"),
    }
    let mut asm = SimBus(
        SimAssembly::new(
            &recs,
            AssemblyOptions {
                images: vec![(5, FlashImage::Bytes(encoded(&bad)))],
                ..AssemblyOptions::default()
            },
        )
        .unwrap(),
    );
    let e = commission(&mut asm, &opts()).unwrap_err();
    let msg = e.to_string();
    match &e {
        CommissionError::Invalid {
            node: 6,
            serial: 1008,
            error,
        } => assert!(error.field.contains("mass"), "{msg}"),
        _ => panic!("{msg}"),
    }
    assert!(
        msg.contains("node 6") && msg.contains("serial 1008"),
        "{msg}"
    );
}

#[test]
fn duplicate_serial_is_refused() {
    let mut recs = lwa4p("I");
    recs[4].identity.serial = recs[3].identity.serial;
    let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
    let e = commission(&mut asm, &opts()).unwrap_err();
    assert!(
        matches!(
            e,
            CommissionError::DuplicateSerial {
                serial: 1003,
                nodes: (4, 5)
            }
        ),
        "{e}"
    );
}

#[test]
fn chain_line_stuck_high_is_refused() {
    let mut asm = asm_with(AssemblyOptions::default());
    asm.chain_lines()[5].set_stuck(Some(Stuck::High));
    let e = commission(&mut asm, &opts()).unwrap_err();
    assert!(
        matches!(e, CommissionError::SeveralEnabled { position: 1, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("stuck high"), "{e}");
}

#[test]
fn chain_line_stuck_high_behind_the_base_is_refused() {
    // Line 1 feeds module 2: modules 1 and 2 are both enabled while the base module's address is
    // read with the inquire services (both answer); the selective switch then isolates one of
    // them and the stuck-high probe finds the other.
    let mut asm = asm_with(AssemblyOptions::default());
    asm.chain_lines()[1].set_stuck(Some(Stuck::High));
    let e = commission(&mut asm, &opts()).unwrap_err();
    assert!(
        matches!(e, CommissionError::SeveralEnabled { position: 1, .. }),
        "{e}"
    );
}

#[test]
fn chain_line_stuck_low_ends_the_chain_and_is_named_with_expected_count() {
    let mut asm = asm_with(AssemblyOptions::default());
    asm.chain_lines()[3].set_stuck(Some(Stuck::Low));
    let o = CommissionOptions {
        expected_modules: Some(9),
        ..opts()
    };
    let e = commission(&mut asm, &o).unwrap_err();
    assert!(
        matches!(
            e,
            CommissionError::Missing {
                found: 3,
                last: Some((3, 1007)),
                ..
            }
        ),
        "{e}"
    );
    // Without an expected count the three modules are what is on the chain: the arm found is
    // that (a chain line stuck low is indistinguishable from an arm that ends there), with a note.
    let mut asm = asm_with(AssemblyOptions::default());
    asm.chain_lines()[3].set_stuck(Some(Stuck::Low));
    let c = commission(&mut asm, &opts()).unwrap();
    assert_eq!(c.modules.len(), 3);
    assert!(
        c.notes.iter().any(|n| n.contains("not an end-effector")),
        "{:?}",
        c.notes
    );
}

#[test]
fn node_reset_during_upload_restarts_and_succeeds() {
    let mut done = false;
    let mut bus = Hooked {
        asm: asm_with(AssemblyOptions::default()),
        hook: |asm: &mut SimBus<SimAssembly>, f: &CanFrame| {
            if !done && is_record_request(f, 3) {
                done = true;
                asm.set_power(2, false);
                return vec![(asm.now() + Duration::from_millis(1), 2, true)];
            }
            Vec::new()
        },
        timed: Vec::new(),
    };
    let c = commission(&mut bus, &opts()).unwrap();
    assert_eq!(c.timing.attempts, 2);
    let serials: Vec<u32> = c.modules.iter().map(|m| m.serial).collect();
    assert_eq!(
        serials,
        lwa4p("I")
            .iter()
            .map(|r| r.identity.serial)
            .collect::<Vec<_>>()
    );
    assert!(
        c.notes
            .iter()
            .any(|n| n.contains("attempt 1 restarted") && n.contains("node 3")),
        "{:?}",
        c.notes
    );
}

#[test]
fn host_bus_off_is_reported_with_the_phase() {
    let mut bus = Hooked {
        asm: asm_with(AssemblyOptions::default()),
        hook: |asm: &mut SimBus<SimAssembly>, f: &CanFrame| {
            if is_record_request(f, 1) {
                let node = asm.client().node();
                asm.client().world().bus().borrow_mut().force_bus_off(node);
            }
            Vec::new()
        },
        timed: Vec::new(),
    };
    let e = commission(&mut bus, &opts()).unwrap_err();
    assert!(
        matches!(
            e,
            CommissionError::Bus {
                phase: Phase::Upload,
                source: BusError::BusOff
            }
        ),
        "{e}"
    );
}

/// A second module enabled with module `arm_on` (its chain input shorted high the moment
/// node-ID `arm_on` is configured): it takes node-ID `arm_on` too and answers the serial read
/// of that node (0x1018:4) with its own serial, `delay` after the request — a slow slave,
/// whose answer arrives after the real module's, while node `arm_on`'s record upload runs.
/// With `emcy_at_end` it also sends a high-priority frame (an EMCY, COB-ID 0x08F) the moment a
/// module ends a block upload, so that the master's end response loses arbitration to it.
struct LateAnswerer {
    port: SimCanPort,
    arm_on: u8,
    serial: u32,
    delay: Duration,
    emcy_at_end: bool,
    armed: bool,
    due: Vec<Instant>,
}

impl Device for LateAnswerer {
    fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        let rx = 0x600 + u16::from(self.arm_on);
        while let Ok(f) = self.port.receive() {
            let block_end = f.cob_id().is_some_and(|id| (0x581..=0x5FF).contains(&id))
                && f.payload()[0] & 0xE3 == 0xC1;
            if self.armed && self.emcy_at_end && block_end {
                let e = CanFrame::new_standard(0x08F, &[0x00, 0x50, 0x01, 0, 0, 0, 0, 0]).unwrap();
                let _ = self.port.transmit(&e);
            }
            let p = f.payload();
            if f.cob_id() == Some(cob::LSS_MASTER_TO_SLAVE)
                && p.len() == 8
                && p[0] == 0x11
                && p[1] == self.arm_on
            {
                self.armed = true;
            } else if self.armed && f.cob_id() == Some(rx) && p[..4] == [0x40, 0x18, 0x10, 0x04] {
                self.due.push(now + self.delay);
            }
        }
        while self.due.first().is_some_and(|t| *t <= now) {
            let s = self.serial.to_le_bytes();
            let f = CanFrame::new_standard(
                0x580 + u16::from(self.arm_on),
                &[0x43, 0x18, 0x10, 0x04, s[0], s[1], s[2], s[3]],
            )
            .unwrap();
            if self.port.transmit(&f).is_err() {
                break;
            }
            self.due.remove(0);
        }
        self.due.first().copied()
    }
}

#[test]
fn a_late_second_module_at_one_position_is_found() {
    for (delay_us, emcy_at_end) in [(150, false), (3000, false), (150, true)] {
        let mut asm = asm_with(AssemblyOptions::default());
        {
            let world = asm.client().world_mut();
            let port = world.attach_port(NodeConfig::named("late"));
            let node = port.node();
            world.add_device(
                Box::new(LateAnswerer {
                    port: port.clone(),
                    arm_on: 3,
                    serial: 4242,
                    delay: Duration::from_micros(delay_us),
                    emcy_at_end,
                    armed: false,
                    due: Vec::new(),
                }),
                Some(node),
            );
        }
        let e = commission(&mut asm, &opts()).unwrap_err();
        match &e {
            CommissionError::SeveralEnabled {
                position: 3,
                serials,
            } => {
                let mut s = *serials;
                s.sort_unstable();
                assert_eq!(
                    s,
                    [1007, 4242],
                    "delay {delay_us} µs, EMCY {emcy_at_end}: {e}"
                );
            }
            _ => panic!("delay {delay_us} µs, EMCY {emcy_at_end}: {e}"),
        }
        assert!(e.to_string().contains("stuck high"), "{e}");
    }
}
