//! Lower bound of the bus time of commissioning: the frames that must cross the bus, at their
//! exact bit length (stuffing included, `protocol::wire::bit_time`), back to back.
//!
//! Frames counted (everything else — windows nobody answers, SDO protocol overhead beyond one
//! request per record, wrong guesses — is what a real run adds):
//! * NMT: *reset communication* (1 frame);
//! * addressing: the un-configure sequence (3), per module the ideal Fastscan of a master that
//!   guesses every address part right — reset probe + answer, 4 confirmations + answers — then
//!   configure node-ID + confirmation, switch to waiting, the boot-up (14 frames), and the final
//!   unanswered reset probe (1);
//! * records: per module one upload request and ⌈len/7⌉ 8-byte data frames carrying the bytes.
//!
//! For the *base* module the master has a second way: switch state global, inquire identity,
//! switch state global (waiting), switch state selective + answer. Reading the whole address
//! that way takes 19 frames with configure, switch and boot-up; with a catalogue of modules
//! (`--known`), when only the serial is inquired and the rest looked up, 13 — one fewer than the
//! ideal Fastscan. The bound counts the cheaper of the two for the base, so it stays a lower
//! bound of everything the master can do.
//! Nor does the bound change with the uploads interleaved with the scan (each record uploaded
//! while the stuck-high probe of its position is outstanding): the frames are the same,
//! only idle bus time is saved.
//! Not counted either, as before: the stuck-high probe per module (a safety check that a
//! perfect master could omit), the confirmation(s) of the un-configure, and the block-upload
//! protocol frames beyond the request (initiate response, start, block acknowledgement, end,
//! end response: 5 per record).

use protocol::cob::{self, NodeId};
use protocol::wire::CanFrame;
use protocol::wire::bit_time::frame_time_ns;
use protocol::wire::lss::{LssAddress, LssRequest, LssResponse};

/// The bound, split as in the issue.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Bound {
    /// Frames.
    pub frames: u64,
    /// NMT, ns.
    pub nmt_ns: u64,
    /// Addressing (incl. boot-ups), ns.
    pub addressing_ns: u64,
    /// Record bytes, ns.
    pub records_ns: u64,
}

impl Bound {
    /// Total, ms.
    pub fn total_ms(&self) -> f64 {
        (self.nmt_ns + self.addressing_ns + self.records_ns) as f64 / 1e6
    }
}

struct Acc {
    bitrate: u32,
    frames: u64,
    ns: u64,
}

impl Acc {
    fn add(&mut self, id: u16, data: &[u8]) {
        if let Some(f) = CanFrame::new_standard(id, data) {
            self.frames += 1;
            self.ns += frame_time_ns(&f, self.bitrate, false);
        }
    }
    fn req(&mut self, r: LssRequest) {
        let mut b = [0u8; 8];
        r.emit(&mut b);
        self.add(cob::LSS_MASTER_TO_SLAVE, &b);
    }
    fn resp(&mut self, r: LssResponse) {
        let mut b = [0u8; 8];
        r.emit(&mut b);
        self.add(cob::LSS_SLAVE_TO_MASTER, &b);
    }
    fn take(&mut self) -> u64 {
        std::mem::take(&mut self.ns)
    }
}

/// The bound for modules with these LSS addresses and encoded records (chain order) at `bitrate`.
pub fn lower_bound(modules: &[(LssAddress, &[u8])], bitrate: u32) -> Bound {
    let mut a = Acc {
        bitrate,
        frames: 0,
        ns: 0,
    };
    a.add(cob::NMT, &[0x82, 0]);
    let nmt_ns = a.take();
    let reset = LssRequest::Fastscan {
        id_number: 0,
        bit_checked: 0x80,
        sub: 0,
        next: 0,
    };
    a.req(LssRequest::SwitchGlobal {
        configuration: true,
    });
    a.req(LssRequest::ConfigureNodeId { node_id: 0xFF });
    a.req(LssRequest::SwitchGlobal {
        configuration: false,
    });
    for (k, (addr, _)) in modules.iter().enumerate() {
        let node = u8::try_from(k + 1).unwrap_or(127);
        let before = (a.frames, a.ns);
        a.req(reset);
        a.resp(LssResponse::IdentifySlave);
        for sub in 0..4u8 {
            a.req(LssRequest::Fastscan {
                id_number: addr.part(sub).unwrap_or(0),
                bit_checked: 0,
                sub,
                next: (sub + 1) % 4,
            });
            a.resp(LssResponse::IdentifySlave);
        }
        if k == 0 {
            // The base module: the serial inquired, the rest known, selected selectively.
            let fastscan = (a.frames, a.ns);
            (a.frames, a.ns) = before;
            a.req(LssRequest::SwitchGlobal {
                configuration: true,
            });
            a.req(LssRequest::Inquire { part: 3 });
            a.resp(LssResponse::Inquire {
                part: 3,
                value: addr.serial,
            });
            a.req(LssRequest::SwitchGlobal {
                configuration: false,
            });
            for part in 0..4u8 {
                a.req(LssRequest::SwitchSelective {
                    part,
                    value: addr.part(part).unwrap_or(0),
                });
            }
            a.resp(LssResponse::SwitchSelective);
            if a.ns > fastscan.1 {
                (a.frames, a.ns) = fastscan;
            }
        }
        a.req(LssRequest::ConfigureNodeId { node_id: node });
        a.resp(LssResponse::Confirm {
            cs: 0x11,
            error: 0,
            spec: 0,
        });
        a.req(LssRequest::SwitchGlobal {
            configuration: false,
        });
        if let Some(n) = NodeId::new(node) {
            a.add(cob::heartbeat(n), &[0]);
        }
    }
    a.req(reset);
    let addressing_ns = a.take();
    for (k, (_, bytes)) in modules.iter().enumerate() {
        let Some(n) = u8::try_from(k + 1).ok().and_then(NodeId::new) else {
            continue;
        };
        a.add(cob::sdo_rx(n), &[0xA4, 0x00, 0x20, 0x00, 0x7F, 0, 0, 0]);
        for (i, chunk) in bytes.chunks(7).enumerate() {
            let mut d = [0u8; 8];
            d[0] = u8::try_from(i + 1).unwrap_or(0x7F);
            d[1..1 + chunk.len()].copy_from_slice(chunk);
            a.add(cob::sdo_tx(n), &d);
        }
    }
    let records_ns = a.take();
    Bound {
        frames: a.frames,
        nmt_ns,
        addressing_ns,
        records_ns,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_count_follows_the_definition() {
        let a = LssAddress::from_parts([1, 2, 3, 4]);
        let r1 = [0u8; 187];
        let r2 = [0u8; 79];
        let b = lower_bound(&[(a, &r1[..]), (a, &r2[..])], 1_000_000);
        // NMT 1, un-configure 3, 14 per module (13 for the base: serial inquired, see the module
        // docs), final probe 1, records 1 + ⌈len/7⌉ each.
        assert_eq!(b.frames, 1 + 3 + 13 + 14 + 1 + (1 + 27) + (1 + 12));
        // An 8-byte standard frame is at least 44 + 64 + 3 (IFS) bits = 111 µs at 1 Mbit/s.
        assert!(b.records_ns >= (28 + 13) * 111_000, "{}", b.records_ns);
        assert!(b.nmt_ns >= 44_000 + 16_000, "{}", b.nmt_ns);
    }
}
