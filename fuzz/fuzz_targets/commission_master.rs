//! The host's commissioning master (`modrob_canopen::commission::commission`) over a scripted bus whose
//! received frames come from the fuzzer; virtual time advances per frame.
//!
//! Input: `[cfg, ops…]`. `cfg` bit 0: ordered (Fastscan with serials 1001..=1003) instead of chain
//! addressing; bits 1–3: expected module count (0 = not given).
//! Every `recv(deadline)` consumes one op `[op, dt, …]`: after `dt × 10 µs` (never past the
//! deadline) it returns, by `op % 8`:
//! 0. nothing (the deadline passes);
//! 1. an LSS answer on 0x7E4: `[op2, b…]` 8 bytes;
//! 2. an SDO response on 0x580 + n: `[n, b…]` 8 bytes;
//! 3. an SDO response for the last request sent to that node: command byte from the input, index
//!    and sub-index copied from the request, then 4 bytes;
//! 4. a boot-up (0x700 + n, `[0x00]`) or heartbeat (`[n, state]`);
//! 5. an EMCY (0x080 + n) of 8 bytes;
//! 6. any standard frame: `[id_lo, id_hi, len, b…]`;
//! 7. a bus error (`BusError::Overrun`).
//!
//! Once the input is used up the bus is silent: every `recv` waits until its deadline.
//! Asserts: no panic; the run ends (`Ok` or an error whose message is not empty) within 60 s of
//! virtual time and 200 000 `recv` calls after the bus fell silent; an `Ok` has one record per
//! module, node-IDs 1, 2, … in order and a model with as many joints as joint modules.
#![no_main]

use modrob_canopen::bus::{BusError, CanBus};
use modrob_canopen::commission::{Addressing, CommissionOptions, commission};
use libfuzzer_sys::fuzz_target;
use protocol::record::ModuleKind;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

struct ScriptedBus<'a> {
    ops: &'a [u8],
    now: Instant,
    /// Last SDO request per node (bytes), for op 3.
    last_req: [[u8; 8]; 128],
    silent_since: Option<Instant>,
    silent_calls: u64,
}

const SILENT_TIME: Duration = Duration::from_secs(60);
const SILENT_CALLS: u64 = 200_000;

impl ScriptedBus<'_> {
    fn take(&mut self) -> Option<u8> {
        let (b, rest) = self.ops.split_first()?;
        self.ops = rest;
        Some(*b)
    }

    fn take8(&mut self) -> [u8; 8] {
        let mut b = [0u8; 8];
        for x in &mut b {
            *x = self.take().unwrap_or(0);
        }
        b
    }

    fn silent(&mut self, deadline: Instant) {
        self.now = self.now.max(deadline);
        let since = *self.silent_since.get_or_insert(self.now);
        self.silent_calls += 1;
        assert!(
            self.now - since <= SILENT_TIME,
            "commissioning still running {:?} after the bus fell silent",
            self.now - since
        );
        assert!(
            self.silent_calls <= SILENT_CALLS,
            "{} recv calls after the bus fell silent",
            self.silent_calls
        );
    }
}

impl CanBus for ScriptedBus<'_> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        if let Some(id) = frame.cob_id()
            && (0x601..=0x67F).contains(&id)
        {
            let mut b = [0u8; 8];
            let p = frame.payload();
            b[..p.len()].copy_from_slice(p);
            self.last_req[usize::from(id - 0x600)] = b;
        }
        Ok(())
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        let (Some(op), Some(dt)) = (self.take(), self.take()) else {
            self.silent(deadline);
            return Ok(None);
        };
        let at = (self.now + Duration::from_micros(u64::from(dt) * 10)).min(deadline);
        self.now = self.now.max(at);
        let node = |b: u8| u16::from(b % 127) + 1;
        let frame = match op % 8 {
            0 => {
                self.now = self.now.max(deadline);
                return Ok(None);
            }
            1 => CanFrame::new_standard(0x7E4, &self.take8()),
            2 => {
                let n = node(self.take().unwrap_or(0));
                CanFrame::new_standard(0x580 + n, &self.take8())
            }
            3 => {
                let n = node(self.take().unwrap_or(0));
                let req = self.last_req[usize::from(n)];
                let mut b = self.take8();
                b[1..4].copy_from_slice(&req[1..4]);
                CanFrame::new_standard(0x580 + n, &b)
            }
            4 => {
                let n = node(self.take().unwrap_or(0));
                let s = self.take().unwrap_or(0);
                if s & 1 == 0 {
                    CanFrame::new_standard(0x700 + n, &[0x00])
                } else {
                    CanFrame::new_standard(0x700 + n, &[s >> 1])
                }
            }
            5 => {
                let n = node(self.take().unwrap_or(0));
                CanFrame::new_standard(0x080 + n, &self.take8())
            }
            6 => {
                let lo = self.take().unwrap_or(0);
                let hi = self.take().unwrap_or(0);
                let len = usize::from(self.take().unwrap_or(0) % 9);
                let b = self.take8();
                CanFrame::new_standard(u16::from_le_bytes([lo, hi & 0x07]), &b[..len])
            }
            _ => return Err(BusError::Overrun),
        };
        Ok(frame)
    }

    fn now(&self) -> Instant {
        self.now
    }
}

fuzz_target!(|data: &[u8]| {
    let [cfg, ops @ ..] = data else { return };
    let mut opts = CommissionOptions::virtual_time();
    if cfg & 1 != 0 {
        opts.addressing = Addressing::Ordered(vec![1001, 1002, 1003]);
    }
    let expected = usize::from((cfg >> 1) & 7);
    opts.expected_modules = (expected > 0).then_some(expected);
    let mut bus = ScriptedBus {
        ops,
        now: Instant::ZERO,
        last_req: [[0; 8]; 128],
        silent_since: None,
        silent_calls: 0,
    };
    match commission(&mut bus, &opts) {
        Ok(c) => {
            assert!(!c.modules.is_empty(), "Ok with no module");
            assert_eq!(c.modules.len(), c.records.len(), "one record per module");
            for (i, m) in c.modules.iter().enumerate() {
                assert_eq!(usize::from(m.node_id), i + 1, "node-IDs in chain order");
            }
            let joints = c
                .records
                .iter()
                .filter(|r| r.kind() == ModuleKind::Joint)
                .count();
            assert_eq!(
                c.model.dof(),
                joints,
                "one joint of the model per joint module"
            );
        }
        Err(e) => assert!(!e.to_string().is_empty(), "an error without a message"),
    }
});
