//! The CANopen node: NMT (boot-up, state changes, reset node / communication), LSS chain
//! addressing and the node-ID it stores in the config region of [`FlashLayout`], the heartbeat
//! producer 0x1017 and the host's heartbeat as consumer 0x1016.

use protocol::cob::{self, NodeId};
use protocol::emcy;
use protocol::heartbeat::HeartbeatConsumer;
use protocol::lss::LssEvent;
use protocol::nmt::{NmtEvent, NmtState};
use protocol::pdo::{self as ppdo, TorqueGroup};
use protocol::time::{Duration, Instant};

use super::{FlashLayout, Module};
use crate::drive::{Cia402, DriveFault};
use crate::hal::{Actuator, CanPort, Encoder, InputPin, NorFlash, OutputPin};
use crate::od::{self, status};
use crate::storage::RecordStore;

impl<C, I, O, F, A, E> Module<C, I, O, F, A, E>
where
    C: CanPort,
    I: InputPin,
    O: OutputPin,
    F: NorFlash,
    A: Actuator,
    E: Encoder,
{
    /// Reset communication with node-ID `n`: PDO defaults, heartbeat off, SDO idle, boot-up.
    pub(super) fn start_node(&mut self, n: NodeId, now: Instant) {
        self.node = Some(n);
        self.sdo.set_node(n, &mut self.dict);
        // Reset communication: the COB-ID objects return to their defaults (CiA 301).
        self.dict.node = Some(n);
        self.dict.sync_cob = od::SYNC_COB_ID_VALUE;
        self.dict.emcy_valid = true;
        self.dict.producer_ms = 0;
        self.dict.consumer = 0;
        self.host_hb = HeartbeatConsumer::new();
        self.host_node = None;
        self.dict.host_lost = false;
        self.hb.configure(n, None, now);
        let joint = self.drive.is_some() && self.dict.profile.has_pdos();
        let g = TorqueGroup::of(n);
        let rmap = ppdo::torque_rpdo_mapping(g.slot);
        self.dict.rpdo_map = [0; 4];
        for (d, e) in self.dict.rpdo_map.iter_mut().zip(rmap.entries()) {
            *d = e.to_u32();
        }
        self.dict.rpdo_count = rmap.entries().len() as u8;
        self.dict.rpdo_type = 1;
        self.dict.tpdo_map = [od::MAP_POSITION, od::MAP_VELOCITY, 0, 0];
        self.dict.tpdo_count = 2;
        self.dict.tpdo_type = 1;
        let disabled = if joint { 0 } else { od::PDO_DISABLED };
        self.dict.rpdo_cob = u32::from(g.cob_id) | disabled;
        self.dict.tpdo_cob = u32::from(cob::tpdo(1, n).unwrap_or(0x180)) | disabled;
        self.rebuild_pdos();
        self.dict.unlocked = false;
        self.dict.staged_ok = false;
        self.dict.status &= !(status::UNLOCKED | status::STAGED);
        self.nmt.boot(n);
        let f = self.nmt.poll_transmit();
        self.queue(f);
        let _ = self.nmt.poll_event();
        self.dict.nmt = self.nmt.state();
        if let Some(e) = self.boot_emcy.take() {
            self.send_emcy(e);
        }
        info!("node {} boot-up", n.get());
    }

    /// Drive the daisy-chain output as LSS wants it (asserted once this module has a node-ID).
    pub(super) fn update_chain_output(&mut self) {
        let want = self.lss.chain_output();
        if self.chain_out_level != Some(want) {
            let r = if want {
                self.chain_out.set_high()
            } else {
                self.chain_out.set_low()
            };
            self.chain_out_level = r.ok().map(|_| want);
        }
    }

    /// An LSS event: a node-ID activated, the node un-configured, a store request.
    pub(super) fn lss_event(&mut self, ev: LssEvent, now: Instant) {
        match ev {
            LssEvent::NodeIdActivated(n) => self.start_node(n, now),
            LssEvent::Unconfigured => {
                self.stop_drive();
                self.node = None;
                self.dict.nmt = NmtState::Initialising;
            }
            LssEvent::Store { node_id } => {
                let ok = match (self.dict.store.as_mut(), self.cfg.layout.config) {
                    (Some(s), Some((base, slot))) => {
                        store_node_id(s.flash_mut(), base, slot, node_id)
                    }
                    _ => false,
                };
                if !ok {
                    warn!("LSS store of node-ID {} failed", node_id);
                }
            }
            LssEvent::BitTimingConfigured(_) | LssEvent::ActivateBitTiming(_) => {
                // The bit rate is fixed at 1 Mbit/s on this hardware.
            }
        }
    }

    /// An NMT event: a state change (leaving operational while enabled faults the drive), or a
    /// reset of the node or of communication.
    pub(super) fn nmt_event(&mut self, ev: NmtEvent, now: Instant) {
        match ev {
            NmtEvent::StateChanged { from, to } => {
                self.dict.nmt = to;
                if to != NmtState::PreOperational {
                    self.dict.unlocked = false;
                    self.dict.staged_ok = false;
                    self.dict.status &= !(status::UNLOCKED | status::STAGED);
                }
                if from == NmtState::Operational && self.drive_enabled() {
                    self.fault(
                        DriveFault::External,
                        od::emcy_code::STATE,
                        emcy::register::COMMUNICATION,
                    );
                }
                if to == NmtState::Operational && self.drive.is_some() {
                    self.sample();
                }
            }
            NmtEvent::ResetNode | NmtEvent::ResetCommunication => {
                self.stop_drive();
                if ev == NmtEvent::ResetNode {
                    self.dict.cia = Cia402::new();
                    self.dict.target_torque = 0;
                    self.dict.status &= !(status::HEARTBEAT_LOST | status::COMMAND_TIMEOUT);
                    self.dict.error_register &=
                        emcy::register::MANUFACTURER | emcy::register::GENERIC;
                    if self.dict.error_register == emcy::register::GENERIC {
                        self.dict.error_register = 0;
                    }
                }
                self.sdo.reset(&mut self.dict);
                // CiA 305: reset communication (part of reset node too) makes the pending
                // LSS node-ID the active one; pending 0xFF un-configures the node (silent, enable
                // output low). Reset node does *not* reload a stored node-ID (CiA 305 would):
                // a module addressed by its chain position keeps that node-ID, boots up with it,
                // and the host, seeing the boot-up, re-commissions.
                if let Some(ev @ LssEvent::Unconfigured) = self.lss.apply_pending() {
                    self.lss_event(ev, now);
                }
                if let Some(n) = self.lss.node_id() {
                    self.start_node(n, now);
                }
                self.update_chain_output();
            }
        }
    }

    /// 0x1017 written: the producer heartbeat period (0: off).
    pub(super) fn configure_producer(&mut self, node: NodeId, now: Instant) {
        let p = self.dict.producer_ms;
        let period = (p != 0).then(|| Duration::from_millis(u64::from(p)));
        self.hb.configure(node, period, now);
    }

    /// 0x1016:1 written: watch the host's heartbeat (`node << 16 | ms`; ms = 0: none).
    pub(super) fn configure_consumer(&mut self) {
        self.host_hb = HeartbeatConsumer::new();
        let v = self.dict.consumer;
        let ms = v & 0xFFFF;
        self.host_node = NodeId::new((v >> 16) as u8).filter(|_| ms != 0);
        self.dict.host_lost = false;
        if let Some(h) = self.host_node {
            let _ = self.host_hb.watch(h, Duration::from_millis(u64::from(ms)));
        }
    }
}

/// Node-ID used by the protocol objects before LSS assigns one (never on the wire: nothing is
/// sent or served without an active node-ID).
pub(super) const PLACEHOLDER_NODE: NodeId = match NodeId::new(1) {
    Some(n) => n,
    None => panic!("1 is a valid node-ID"),
};

/// Config blob version stored in the config region: `[CONFIG_VERSION, node_id]`.
const CONFIG_VERSION: u8 = 1;

/// Node-ID stored by LSS in the config region, if any and valid.
pub(super) fn load_node_id<F: NorFlash>(flash: &mut F, base: u32, slot: u32) -> Option<NodeId> {
    let mut s = RecordStore::new(flash, base, slot).ok()?;
    let mut b = [0u8; 2];
    let n = s.load(&mut b).ok()?;
    (n == 2 && b[0] == CONFIG_VERSION)
        .then(|| NodeId::new(b[1]))
        .flatten()
}

/// Store the node-ID (0xFF = unconfigured) in the config region.
fn store_node_id<F: NorFlash>(flash: &mut F, base: u32, slot: u32, node_id: u8) -> bool {
    match RecordStore::new(flash, base, slot) {
        Ok(mut s) => s.store(&[CONFIG_VERSION, node_id]).is_ok(),
        Err(_) => false,
    }
}

/// Write the LSS node configuration into a flash image (what an earlier LSS "store
/// configuration" leaves behind), e.g. for a simulated assembly booting with stored node-IDs.
pub fn write_stored_node_id<F: NorFlash>(
    flash: &mut F,
    layout: &FlashLayout,
    node_id: NodeId,
) -> bool {
    match layout.config {
        Some((base, slot)) => store_node_id(flash, base, slot, node_id.get()),
        None => false,
    }
}
