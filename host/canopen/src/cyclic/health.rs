//! What the cyclic master knows of each watched module's health: the NMT state its heartbeat
//! reports, when it was last heard, whether its heartbeat was lost, boot-ups, and its EMCYs —
//! for diagnostics (`modrob ros2`'s `diagnostics`, the bus's health service). Times are on the
//! bus clock. The table is sized by [`super::CyclicMaster::watch_heartbeats`]; updating it
//! allocates nothing.

use protocol::cob::{Cob, NodeId};
use protocol::emcy::Emcy;
use protocol::nmt::NmtState;
use protocol::time::Instant;
use protocol::wire::CanFrame;

/// One watched module (links included), as heard on the bus.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModuleHealth {
    /// Node-ID.
    pub node: u8,
    /// Serial number (identity 0x1018:4).
    pub serial: u32,
    /// The NMT state of its last heartbeat (`None`: none heard since the watch started or
    /// since it was lost).
    pub nmt_state: Option<NmtState>,
    /// When its last heartbeat arrived (bus clock).
    pub last_heartbeat: Option<Instant>,
    /// Its heartbeat stopped for longer than the consumer time (cleared when heard again).
    pub lost: bool,
    /// Boot-up messages seen (the module was reset or re-plugged).
    pub boot_ups: u32,
    /// EMCY messages seen, error resets (code 0) included.
    pub emcy_count: u32,
    /// The last EMCY and when it arrived (bus clock).
    pub last_emcy: Option<(Instant, Emcy)>,
}

impl ModuleHealth {
    /// Nothing heard yet of module `node`, `serial`.
    pub fn new(node: u8, serial: u32) -> ModuleHealth {
        ModuleHealth {
            node,
            serial,
            nmt_state: None,
            last_heartbeat: None,
            lost: false,
            boot_ups: 0,
            emcy_count: 0,
            last_emcy: None,
        }
    }
}

/// Notes a received frame: a heartbeat (0x700 + node, 1 byte) or an EMCY (0x080 + node) of a
/// module in `table`. Other frames are ignored.
pub(super) fn note_frame(table: &mut [ModuleHealth], now: Instant, frame: &CanFrame) {
    let Some(cob) = frame.cob_id().map(Cob::classify) else {
        return;
    };
    match cob {
        Cob::Heartbeat(node) => {
            let [b] = frame.payload() else { return };
            let Some(m) = find(table, node) else { return };
            let state = NmtState::from_code(*b);
            if state == Some(NmtState::Initialising) {
                m.boot_ups = m.boot_ups.saturating_add(1);
            }
            m.nmt_state = state;
            m.last_heartbeat = Some(now);
            m.lost = false;
        }
        Cob::Emcy(_) => {
            let Some((node, emcy)) = Emcy::parse(frame) else {
                return;
            };
            let Some(m) = find(table, node) else { return };
            m.emcy_count = m.emcy_count.saturating_add(1);
            m.last_emcy = Some((now, emcy));
        }
        _ => {}
    }
}

/// Notes that module `node`'s heartbeat was lost.
pub(super) fn note_lost(table: &mut [ModuleHealth], node: NodeId) {
    if let Some(m) = find(table, node) {
        m.lost = true;
        m.nmt_state = None;
    }
}

fn find(table: &mut [ModuleHealth], node: NodeId) -> Option<&mut ModuleHealth> {
    table.iter_mut().find(|m| m.node == node.get())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new_standard(id, data).unwrap()
    }

    #[test]
    fn heartbeats_emcys_and_losses_land_on_their_module() {
        let mut t = [ModuleHealth::new(3, 1003), ModuleHealth::new(5, 1005)];
        let at = |ms: u64| Instant::from_micros(ms * 1000);
        note_frame(&mut t, at(10), &frame(0x705, &[0x05]));
        note_frame(&mut t, at(11), &frame(0x703, &[0x7F]));
        note_frame(&mut t, at(12), &frame(0x709, &[0x05])); // not watched
        note_frame(
            &mut t,
            at(13),
            &frame(0x085, &[0x50, 0x82, 0x11, 1, 2, 3, 4, 5]),
        );
        note_frame(
            &mut t,
            at(14),
            &frame(0x085, &[0x00, 0x00, 0x00, 0, 0, 0, 0, 0]),
        );
        assert_eq!(t[1].nmt_state, Some(NmtState::Operational));
        assert_eq!(t[1].last_heartbeat, Some(at(10)));
        assert_eq!(t[0].nmt_state, Some(NmtState::PreOperational));
        assert_eq!(t[1].emcy_count, 2);
        let (when, e) = t[1].last_emcy.unwrap();
        assert_eq!((when, e.error_code, e.error_register), (at(14), 0, 0));
        assert_eq!(t[0].emcy_count, 0);

        note_lost(&mut t, NodeId::new(3).unwrap());
        assert!(t[0].lost && t[0].nmt_state.is_none() && !t[1].lost);
        note_frame(&mut t, at(20), &frame(0x703, &[0x00]));
        assert!(!t[0].lost);
        assert_eq!(t[0].boot_ups, 1);
        assert_eq!(t[0].nmt_state, Some(NmtState::Initialising));
        assert_eq!(t[0].last_heartbeat, Some(at(20)));
    }
}
