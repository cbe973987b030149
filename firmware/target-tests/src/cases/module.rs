//! The module application (`firmware::app::Module`) over frames, as on the bus: LSS slave
//! (chain gating, Fastscan, configure node-ID, inquire), NMT, the SDO server against the object
//! dictionary (expedited, segmented and block transfers, aborts, a record download and save), and
//! a CiA 402 drive cycle with RPDO/SYNC/TPDO exchange, torque clamp and command deadline.
//!
//! Expected frames are literal bytes from CiA 301/305/402 (not produced by `protocol`'s encoders);
//! the record bytes are the hand-assembled [`L1`] / [`PB11`]. Every loop is bounded.

use core::cell::{Cell, RefCell};

use firmware::app::{FlashLayout, Module, ModuleConfig, NoJoint};
use firmware::hal::{Actuator, Encoder};
use protocol::cob::NodeId;
use protocol::lss::{FastscanMaster, FastscanResult};
use protocol::nmt::NmtState;
use protocol::record::Identity;
use protocol::sdo::AbortCode;
use protocol::sdo::client::{ClientConfig, ClientError, ClientEvent, Mode, SdoClient};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use protocol::wire::lss::LssAddress;

use super::Path;
use super::fakes::{Bus, FakeActuator, FakeEncoder, FlashRef, Hw, Pin, Port, Shaft};
use super::record::{L1, PB11};
use super::storage::{Flash, SLOT};

/// The wires between the case (the master) and one module, and the module's flash.
pub struct Rig {
    pub flash: RefCell<Flash>,
    pub bus: RefCell<Bus>,
    pub chain_in: Cell<bool>,
    pub chain_out: Cell<bool>,
    pub now: Cell<Instant>,
}

type M<'a, A, E> = Module<Port<'a>, Pin<'a>, Pin<'a>, FlashRef<'a, 16384>, A, E>;
/// A link module on these fakes (what the board image runs today).
pub type LinkModule<'a> = M<'a, NoJoint, NoJoint>;
/// A joint module on these fakes.
pub type JointModule<'a> = M<'a, FakeActuator<'a>, FakeEncoder<'a>>;

/// The board's record layout: the record region is two 8 KiB slots, no node-configuration
/// region; the update slots do not fit this 16 KiB model (the `handoff` cases and the simulator's
/// `update_slots` tests cover them).
const LAYOUT: FlashLayout = FlashLayout {
    record_base: 0,
    record_slot: SLOT,
    config: None,
    update: None,
};

const FACTORY: Identity = Identity {
    vendor_id: 0xA1D,
    product_code: 0,
    revision: 0,
    serial: 0xDEAD_BEEF,
};

impl Rig {
    /// Wires to a module whose flash holds `flash`.
    pub fn new(flash: Flash) -> Self {
        Rig {
            flash: RefCell::new(flash),
            bus: RefCell::new(Bus::new()),
            chain_in: Cell::new(false),
            chain_out: Cell::new(false),
            now: Cell::new(Instant::from_millis(0)),
        }
    }

    /// Powers a module up on these wires (measured as the boot path).
    pub fn boot<A: Actuator, E: Encoder>(&self, joint: Option<(A, E)>) -> M<'_, A, E> {
        let now = self.now.get();
        crate::probe::measure(Path::Boot, || {
            Module::new(
                Port(&self.bus),
                Pin(&self.chain_in),
                Pin(&self.chain_out),
                FlashRef(&self.flash),
                joint,
                ModuleConfig::new(LAYOUT, FACTORY),
                now,
            )
        })
    }

    /// One main-loop iteration of the module (measured as the poll path).
    pub fn poll<A: Actuator, E: Encoder>(&self, m: &mut M<'_, A, E>) {
        let now = self.now.get();
        let _ = crate::probe::measure(Path::Poll, || m.poll(now));
    }

    pub fn advance(&self, d: Duration) {
        self.now.set(self.now.get() + d);
    }

    pub fn send(&self, id: u16, data: &[u8]) {
        let f = CanFrame::new_standard(id, data).expect("test frames are valid");
        self.bus
            .borrow_mut()
            .to_module
            .push_back(f)
            .expect("the module reads its queue every poll");
    }

    pub fn recv(&self) -> Option<CanFrame> {
        self.bus.borrow_mut().from_module.pop_front()
    }

    /// Sends `data` on `id`, polls once, and expects exactly the answer `want` (or none).
    pub fn ask<A: Actuator, E: Encoder>(
        &self,
        m: &mut M<'_, A, E>,
        id: u16,
        data: &[u8],
        want: Option<(u16, &[u8])>,
    ) {
        self.send(id, data);
        self.poll(m);
        let got = self.recv();
        match (want, got) {
            (None, None) => {}
            (Some((wid, wdata)), Some(f)) => {
                assert_eq!(
                    f.cob_id(),
                    Some(wid),
                    "answer to {id:#x} {data:02x?}: {f:?}"
                );
                assert_eq!(f.payload(), wdata, "answer to {id:#x} {data:02x?}");
            }
            (w, g) => panic!("to {id:#x} {data:02x?}: expected {w:02x?}, got {g:?}"),
        }
        assert!(
            self.recv().is_none(),
            "one answer only to {id:#x} {data:02x?}"
        );
    }

    /// Runs one SDO client transfer against the module to its end (bounded), 1 ms per round.
    pub fn sdo<A: Actuator, E: Encoder>(
        &self,
        m: &mut M<'_, A, E>,
        c: &mut SdoClient,
        tx: &[u8],
        rx: &mut [u8],
    ) -> ClientEvent {
        for _ in 0..2000 {
            while let Some(f) = c.poll_transmit(tx) {
                let id = f.cob_id().expect("standard id");
                self.send(id, f.payload());
            }
            self.poll(m);
            while let Some(f) = self.recv() {
                c.handle_frame(self.now.get(), &f, rx);
            }
            match c.poll_event() {
                None => {}
                Some(ev @ ClientEvent::Retrying { .. }) => {
                    panic!("SDO retry, lossless bus: {ev:?}")
                }
                Some(ev @ ClientEvent::FellBackToSegmented { .. }) => {
                    panic!("block refused: {ev:?}")
                }
                Some(ev) => return ev,
            }
            self.advance(Duration::from_millis(1));
            c.handle_timeout(self.now.get());
        }
        panic!("SDO transfer did not end within 2000 rounds");
    }

    /// LSS: switch global configuration, configure node-ID `n`, switch global waiting: the module
    /// boots with node-ID `n` (boot-up 0x700 + n) and asserts its chain output.
    pub fn address<A: Actuator, E: Encoder>(&self, m: &mut M<'_, A, E>, n: u8) {
        self.chain_in.set(true);
        self.ask(m, 0x7E5, &[0x04, 0x01, 0, 0, 0, 0, 0, 0], None);
        self.ask(
            m,
            0x7E5,
            &[0x11, n, 0, 0, 0, 0, 0, 0],
            Some((0x7E4, &[0x11, 0, 0, 0, 0, 0, 0, 0])),
        );
        assert!(
            !self.chain_out.get(),
            "output waits for the switch to waiting"
        );
        self.ask(
            m,
            0x7E5,
            &[0x04, 0x00, 0, 0, 0, 0, 0, 0],
            Some((0x700 + u16::from(n), &[0x00])),
        );
        assert_eq!(m.node_id(), NodeId::new(n));
        assert_eq!(m.nmt_state(), NmtState::PreOperational);
        assert!(self.chain_out.get(), "chain output asserted once addressed");
    }
}

fn flash_with(rec: &[u8]) -> Flash {
    let mut st = firmware::storage::RecordStore::new(Flash::new(), 0, SLOT).expect("geometry");
    st.store(rec).expect("store");
    st.into_flash()
}

fn no_joint() -> Option<(NoJoint, NoJoint)> {
    None
}

fn client(n: u8) -> SdoClient {
    SdoClient::new(
        NodeId::new(n).expect("node-ID"),
        ClientConfig {
            timeout: Duration::from_millis(50),
            ..ClientConfig::default()
        },
    )
}

pub fn lss_slave_follows_the_chain_fastscan_and_configuration() {
    let rig = Rig::new(flash_with(&L1));
    let mut m = rig.boot(no_joint());
    assert_eq!(m.node_id(), None);
    assert_eq!(m.record_bytes(), &L1[..]);
    // Chain input low: LSS is ignored altogether.
    rig.ask(&mut m, 0x7E5, &[0x04, 0x01, 0, 0, 0, 0, 0, 0], None);
    rig.ask(&mut m, 0x7E5, &[0x11, 0x05, 0, 0, 0, 0, 0, 0], None);
    rig.ask(&mut m, 0x7E5, &[0x5D, 0, 0, 0, 0, 0, 0, 0], None);
    assert_eq!(m.node_id(), None);
    rig.ask(&mut m, 0x7E5, &[0x04, 0x00, 0, 0, 0, 0, 0, 0], None);
    assert_eq!(m.node_id(), None);
    assert!(!rig.chain_out.get());

    // Chain input high: Fastscan finds the record's address (identity of L1, serial 1007).
    rig.chain_in.set(true);
    let mut fs = FastscanMaster::new(Duration::from_millis(5));
    fs.start(rig.now.get());
    let mut found = None;
    for _ in 0..1000 {
        while let Some(f) = fs.poll_transmit() {
            rig.send(f.cob_id().expect("id"), f.payload());
        }
        rig.poll(&mut m);
        let mut answered = false;
        while let Some(f) = rig.recv() {
            fs.handle_frame(rig.now.get(), &f);
            answered = true;
        }
        if let Some(r) = fs.poll_result() {
            found = Some(r);
            break;
        }
        if !answered && let Some(t) = fs.poll_timeout() {
            rig.now.set(t);
            fs.handle_timeout(t);
        }
    }
    assert_eq!(
        found,
        Some(FastscanResult::Found(LssAddress {
            vendor: 0xA1D,
            product: 2,
            revision: 1,
            serial: 1007
        }))
    );
    // The slave is in configuration state now: inquire serial (0x5D) and vendor (0x5A).
    rig.ask(
        &mut m,
        0x7E5,
        &[0x5D, 0, 0, 0, 0, 0, 0, 0],
        Some((0x7E4, &[0x5D, 0xEF, 0x03, 0, 0, 0, 0, 0])),
    );
    rig.ask(
        &mut m,
        0x7E5,
        &[0x5A, 0, 0, 0, 0, 0, 0, 0],
        Some((0x7E4, &[0x5A, 0x1D, 0x0A, 0, 0, 0, 0, 0])),
    );
    // Node-ID 0 and 128 are out of range: error code 1 (CiA 305), nothing changes.
    for bad in [0u8, 128] {
        rig.ask(
            &mut m,
            0x7E5,
            &[0x11, bad, 0, 0, 0, 0, 0, 0],
            Some((0x7E4, &[0x11, 1, 0, 0, 0, 0, 0, 0])),
        );
    }
    // Store configuration: this board has no configuration region, refused (error 1).
    rig.ask(
        &mut m,
        0x7E5,
        &[0x17, 0, 0, 0, 0, 0, 0, 0],
        Some((0x7E4, &[0x17, 1, 0, 0, 0, 0, 0, 0])),
    );
    rig.address(&mut m, 3);
}

pub fn nmt_states_and_heartbeat() {
    let rig = Rig::new(flash_with(&L1));
    let mut m = rig.boot(no_joint());
    rig.address(&mut m, 4);
    // Start (0x01), stop (0x02), pre-operational (0x80) for node 4 and for all (0).
    rig.ask(&mut m, 0x000, &[0x01, 4], None);
    assert_eq!(m.nmt_state(), NmtState::Operational);
    rig.ask(&mut m, 0x000, &[0x02, 0], None);
    assert_eq!(m.nmt_state(), NmtState::Stopped);
    // Stopped: SDO is not served.
    rig.ask(&mut m, 0x604, &[0x40, 0x18, 0x10, 0x04, 0, 0, 0, 0], None);
    rig.ask(&mut m, 0x000, &[0x80, 4], None);
    assert_eq!(m.nmt_state(), NmtState::PreOperational);
    // Another node's command is not for us.
    rig.ask(&mut m, 0x000, &[0x01, 5], None);
    assert_eq!(m.nmt_state(), NmtState::PreOperational);
    // Heartbeat producer 0x1017 = 100 ms (expedited download of 2 bytes).
    rig.ask(
        &mut m,
        0x604,
        &[0x2B, 0x17, 0x10, 0x00, 100, 0, 0, 0],
        Some((0x584, &[0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0])),
    );
    let mut beats = 0;
    for _ in 0..250 {
        rig.advance(Duration::from_millis(1));
        rig.poll(&mut m);
        while let Some(f) = rig.recv() {
            assert_eq!((f.cob_id(), f.payload()), (Some(0x704), &[0x7F][..]));
            beats += 1;
        }
    }
    assert_eq!(beats, 2, "100 ms heartbeats in 250 ms");
    // Reset communication (0x82): boot-up again, heartbeat back to off.
    rig.ask(&mut m, 0x000, &[0x82, 4], Some((0x704, &[0x00])));
    for _ in 0..150 {
        rig.advance(Duration::from_millis(1));
        rig.poll(&mut m);
        assert!(rig.recv().is_none(), "no heartbeat after the reset");
    }
}

pub fn sdo_server_expedited_segmented_block_and_aborts() {
    let rig = Rig::new(flash_with(&L1));
    let mut m = rig.boot(no_joint());
    rig.address(&mut m, 2);
    // Expedited upload of 0x1018:4 (serial 1007 = 0x3EF) and 0x1000 (device type 0: L1 is a
    // link module, no CiA 402 drive), and 0x1014 (COB-ID EMCY 0x80 + 2).
    rig.ask(
        &mut m,
        0x602,
        &[0x40, 0x18, 0x10, 0x04, 0, 0, 0, 0],
        Some((0x582, &[0x43, 0x18, 0x10, 0x04, 0xEF, 0x03, 0, 0])),
    );
    rig.ask(
        &mut m,
        0x602,
        &[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0],
        Some((0x582, &[0x43, 0x00, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00])),
    );
    rig.ask(
        &mut m,
        0x602,
        &[0x40, 0x14, 0x10, 0x00, 0, 0, 0, 0],
        Some((0x582, &[0x43, 0x14, 0x10, 0x00, 0x82, 0x00, 0x00, 0x00])),
    );
    // A link has no CiA 402 objects: 0x6041 does not exist.
    rig.ask(
        &mut m,
        0x602,
        &[0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0],
        Some((0x582, &[0x80, 0x41, 0x60, 0x00, 0x00, 0x00, 0x02, 0x06])),
    );
    // Abort codes: object does not exist (0x06020000), read-only (0x06010002).
    rig.ask(
        &mut m,
        0x602,
        &[0x40, 0xFF, 0x2F, 0x00, 0, 0, 0, 0],
        Some((0x582, &[0x80, 0xFF, 0x2F, 0x00, 0x00, 0x00, 0x02, 0x06])),
    );
    rig.ask(
        &mut m,
        0x602,
        &[0x23, 0x18, 0x10, 0x04, 1, 2, 3, 4],
        Some((0x582, &[0x80, 0x18, 0x10, 0x04, 0x02, 0x00, 0x01, 0x06])),
    );
    // The record 0x2000, segmented then block: byte-identical to the stored bytes.
    let mut c = client(2);
    let mut rx = [0u8; 256];
    for mode in [Mode::Segmented, Mode::Block] {
        rx.fill(0);
        c.upload(rig.now.get(), 0x2000, 0, mode)
            .expect("client idle");
        let ev = rig.sdo(&mut m, &mut c, &[], &mut rx);
        assert_eq!(
            ev,
            ClientEvent::Uploaded {
                index: 0x2000,
                sub: 0,
                len: 79
            },
            "{mode:?}"
        );
        assert_eq!(&rx[..79], &L1[..], "{mode:?}");
    }
    // The record CRC 0x2001 (the last 4 bytes of L1) and version 0x2002.
    rig.ask(
        &mut m,
        0x602,
        &[0x40, 0x01, 0x20, 0x00, 0, 0, 0, 0],
        Some((0x582, &[0x43, 0x01, 0x20, 0x00, 0x37, 0x92, 0x48, 0x2E])),
    );
}

pub fn record_download_is_validated_then_saved() {
    let rig = Rig::new(flash_with(&L1));
    let mut m = rig.boot(no_joint());
    rig.address(&mut m, 2);
    let mut c = client(2);
    let mut rx = [0u8; 8];
    // Locked: the download is refused (0x08000022, device state).
    c.download(rig.now.get(), 0x2000, 0, &PB11, Mode::Segmented)
        .expect("idle");
    let ev = rig.sdo(&mut m, &mut c, &PB11, &mut rx);
    assert_eq!(
        ev,
        ClientEvent::Failed {
            index: 0x2000,
            sub: 0,
            error: ClientError::ServerAbort(AbortCode::CannotStoreDeviceState)
        }
    );
    // Unlock with "char" = 0x72616863.
    rig.ask(
        &mut m,
        0x602,
        &[0x23, 0x03, 0x20, 0x00, 0x63, 0x68, 0x61, 0x72],
        Some((0x582, &[0x60, 0x03, 0x20, 0x00, 0, 0, 0, 0])),
    );
    // A corrupted record is refused at its last segment (0x06090030, value range).
    let mut bad = PB11;
    bad[120] ^= 0x04;
    for mode in [Mode::Segmented, Mode::Block] {
        c.download(rig.now.get(), 0x2000, 0, &bad, mode)
            .expect("idle");
        let ev = rig.sdo(&mut m, &mut c, &bad, &mut rx);
        assert_eq!(
            ev,
            ClientEvent::Failed {
                index: 0x2000,
                sub: 0,
                error: ClientError::ServerAbort(AbortCode::InvalidValue)
            },
            "{mode:?}"
        );
    }
    // The good one, by block download, then "save" = 0x65766173 to 0x1010:1.
    c.download(rig.now.get(), 0x2000, 0, &PB11, Mode::Block)
        .expect("idle");
    let ev = rig.sdo(&mut m, &mut c, &PB11, &mut rx);
    assert_eq!(
        ev,
        ClientEvent::Downloaded {
            index: 0x2000,
            sub: 0
        }
    );
    assert_eq!(m.record_bytes(), &L1[..], "staged, not yet in force");
    rig.ask(
        &mut m,
        0x602,
        &[0x23, 0x10, 0x10, 0x01, 0x73, 0x61, 0x76, 0x65],
        Some((0x582, &[0x60, 0x10, 0x10, 0x01, 0, 0, 0, 0])),
    );
    assert_eq!(m.record_bytes(), &PB11[..]);
    // After a power cycle the module boots with the new record.
    drop(m);
    let m = rig.boot(no_joint());
    assert_eq!(m.record_bytes(), &PB11[..]);
}

pub fn drive_cycle_over_pdo_clamps_and_stops_on_the_deadline() {
    let rig = Rig::new(flash_with(&PB11));
    let (hw, shaft) = (Hw::default(), Shaft::new());
    let joint = Some((
        FakeActuator(&hw),
        FakeEncoder {
            shaft: &shaft,
            cpr: 4096,
        },
    ));
    let mut m = rig.boot(joint);
    assert_eq!((hw.enabled.get(), hw.brake.get()), (false, true));
    rig.address(&mut m, 1);
    let sdo = |m: &mut M<'_, _, _>, req: [u8; 8]| {
        let mut ack = [0x60, req[1], req[2], req[3], 0, 0, 0, 0];
        if req[0] & 0xF0 == 0x40 {
            ack = [0; 8];
        }
        rig.ask(m, 0x601, &req, Some((0x581, &ack)));
    };
    // Cyclic synchronous torque (0x6060 = 10), then NMT start.
    sdo(&mut m, [0x2F, 0x60, 0x60, 0x00, 10, 0, 0, 0]);
    rig.ask(&mut m, 0x000, &[0x01, 1], None);
    assert_eq!(m.nmt_state(), NmtState::Operational);
    // CiA 402: shutdown (6), switch on (7), enable operation (0x0F).
    for cw in [0x06u8, 0x07, 0x0F] {
        sdo(&mut m, [0x2B, 0x40, 0x60, 0x00, cw, 0, 0, 0]);
    }
    assert_eq!((hw.enabled.get(), hw.brake.get()), (true, false));

    // One cycle: the joint at 1234 counts, −56 counts/s; torque 500 ‰ of 48.048 N·m = 24.024 N·m
    // in the shared torque RPDO 0x201 (slot 0), then SYNC.
    shaft.counts.set(1234);
    shaft.velocity.set(Some(-56.0));
    rig.send(0x201, &500i16.to_le_bytes());
    rig.send(0x080, &[]);
    rig.poll(&mut m);
    // TPDO1 0x181: 0x6064 position, 0x606C velocity (INTEGER32 each), sampled at SYNC.
    let f = rig.recv().expect("TPDO at SYNC");
    assert_eq!(f.cob_id(), Some(0x181));
    assert_eq!(f.payload(), &[0xD2, 0x04, 0, 0, 0xC8, 0xFF, 0xFF, 0xFF]);
    assert!(rig.recv().is_none());
    // 24.024 N·m / (0.0429 N·m/A · 160) = 3.5 A.
    assert!(
        (hw.current.get() - 3.5).abs() < 1e-4,
        "{}",
        hw.current.get()
    );

    // 2000 ‰ = 96 N·m: clamped to the record's 48.048 N·m = 7 A, the current limit.
    for k in 0..5 {
        rig.advance(Duration::from_millis(2));
        rig.send(0x201, &2000i16.to_le_bytes());
        rig.send(0x080, &[]);
        rig.poll(&mut m);
        assert_eq!(
            rig.recv().map(|f| f.cob_id()),
            Some(Some(0x181)),
            "cycle {k}"
        );
        assert!(
            (hw.current.get() - 7.0).abs() < 1e-4,
            "{}",
            hw.current.get()
        );
    }
    // Negative, and the most negative value: −7 A.
    rig.advance(Duration::from_millis(2));
    rig.send(0x201, &i16::MIN.to_le_bytes());
    rig.send(0x080, &[]);
    rig.poll(&mut m);
    let _ = rig.recv();
    assert!(
        (hw.current.get() + 7.0).abs() < 1e-4,
        "{}",
        hw.current.get()
    );

    // No more torque commands: after the 10 ms deadline the drive stops, EMCY 0x8250.
    let mut emcy = None;
    for _ in 0..20 {
        rig.advance(Duration::from_millis(1));
        rig.poll(&mut m);
        while let Some(f) = rig.recv() {
            if f.cob_id() == Some(0x081) {
                emcy = Some(f);
            }
        }
    }
    let e = emcy.expect("EMCY after the command deadline");
    assert_eq!(&e.payload()[..2], &[0x50, 0x82]);
    assert_eq!(
        (hw.current.get(), hw.enabled.get(), hw.brake.get()),
        (0.0, false, true)
    );
}
