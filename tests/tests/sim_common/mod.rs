//! Shared helpers of the `sim_*` tests: the host side (LSS chain master, SDO client) driven
//! directly over the assembly's in-process endpoint in virtual time.
#![allow(dead_code)]

use protocol::cob::{self, NodeId};
use protocol::emcy::Emcy;
use protocol::lss::{ChainEvent, ChainMaster};
use protocol::record::{self, MAX_ENCODED_LEN, ModuleRecord};
use protocol::sdo::client::{ClientConfig, ClientError, ClientEvent, Mode, SdoClient};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use protocol::wire::lss::LssAddress;
use sim::assembly::{AssemblyOptions, SimAssembly};

/// Records of an assembly of the bundled LWA-4P file, chain order.
pub fn lwa4p(assembly: &str) -> Vec<ModuleRecord> {
    modrob_records::characterization::load_assembly(&tests::lwa4p_path(), assembly).unwrap()
}

/// `protocol::record::encode` of `rec`.
pub fn encoded(rec: &ModuleRecord) -> Vec<u8> {
    let mut b = [0u8; MAX_ENCODED_LEN];
    let n = record::encode(rec, &mut b).unwrap();
    b[..n].to_vec()
}

/// Prints the seed if the test panics (so a failure reproduces from it).
pub struct SeedGuard(pub u64, pub &'static str);

impl Drop for SeedGuard {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!(
                "{} failed with seed {} (re-run with MODROB_SEED={})",
                self.1, self.0, self.0
            );
        }
    }
}

/// The seed: `MODROB_SEED` if set, else `default`.
/// The simulated assembly of `records` with default options and the given seed.
#[allow(dead_code)]
pub fn seeded_assembly(records: &[ModuleRecord], seed: u64) -> SimAssembly {
    SimAssembly::new(
        records,
        AssemblyOptions {
            seed,
            ..AssemblyOptions::default()
        },
    )
    .unwrap()
}

pub fn seed(default: u64) -> u64 {
    std::env::var("MODROB_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// Every frame the host received while a helper waited (EMCY, heartbeats, boot-ups …).
#[derive(Default)]
pub struct Seen {
    pub frames: Vec<(Instant, CanFrame)>,
    /// Block uploads the server refused (the client fell back to segmented).
    pub fallbacks: usize,
    /// SDO client restarts after timeouts.
    pub retries: usize,
}

impl Seen {
    pub fn emcys(&self) -> Vec<(NodeId, Emcy)> {
        self.frames
            .iter()
            .filter_map(|(_, f)| Emcy::parse(f))
            .collect()
    }
    pub fn bootups(&self) -> Vec<u8> {
        self.frames
            .iter()
            .filter(|(_, f)| {
                f.payload() == [0] && (0x701..=0x77F).contains(&f.cob_id().unwrap_or(0))
            })
            .map(|(_, f)| (f.cob_id().unwrap() - 0x700) as u8)
            .collect()
    }
}

/// Runs until `t`, collecting every frame.
pub fn run_until(asm: &mut SimAssembly, t: Instant, seen: &mut Seen) {
    let c = asm.client();
    loop {
        match c.recv_timed(t).unwrap() {
            Some((at, f)) => seen.frames.push((at, f)),
            None => return,
        }
    }
}

/// Runs for `d`.
pub fn run_for(asm: &mut SimAssembly, d: Duration, seen: &mut Seen) {
    let t = asm.now() + d;
    run_until(asm, t, seen);
}

/// Chain-order LSS addressing from node-ID 1 with the protocol's [`ChainMaster`]; returns the
/// assignments in order and the final event.
pub fn assign_chain(
    asm: &mut SimAssembly,
    seen: &mut Seen,
) -> (Vec<(NodeId, LssAddress)>, ChainEvent) {
    let mut m = ChainMaster::new(Duration::from_millis(20));
    let now = asm.now();
    m.start(now, NodeId::new(1).unwrap());
    let mut out = Vec::new();
    let limit = now + Duration::from_secs(30);
    loop {
        while let Some(f) = m.poll_transmit() {
            asm.client().send(&f).unwrap();
        }
        while let Some(ev) = m.poll_event() {
            match ev {
                ChainEvent::Assigned { node, address } => out.push((node, address)),
                e => return (out, e),
            }
        }
        let deadline = m
            .poll_timeout()
            .unwrap_or(asm.now() + Duration::from_millis(100));
        assert!(asm.now() < limit, "chain addressing did not finish");
        match asm.client().recv_timed(deadline).unwrap() {
            Some((t, f)) => {
                seen.frames.push((t, f));
                m.handle_frame(t, &f);
            }
            None => m.handle_timeout(asm.now()),
        }
    }
}

/// One SDO upload from `node`; frames not for the client go to `seen`.
pub fn upload(
    asm: &mut SimAssembly,
    node: u8,
    index: u16,
    sub: u8,
    mode: Mode,
    seen: &mut Seen,
) -> Result<Vec<u8>, ClientError> {
    let mut c = SdoClient::new(NodeId::new(node).unwrap(), ClientConfig::default());
    let mut buf = vec![0u8; 4096];
    c.upload(asm.now(), index, sub, mode).unwrap();
    match run_client(asm, &mut c, &[], &mut buf, seen) {
        ClientEvent::Uploaded { len, .. } => Ok(buf[..len].to_vec()),
        ClientEvent::Failed { error, .. } => Err(error),
        e => panic!("unexpected {e:?}"),
    }
}

/// One SDO download to `node`.
pub fn download(
    asm: &mut SimAssembly,
    node: u8,
    index: u16,
    sub: u8,
    data: &[u8],
    mode: Mode,
    seen: &mut Seen,
) -> Result<(), ClientError> {
    let mut c = SdoClient::new(NodeId::new(node).unwrap(), ClientConfig::default());
    let mut buf = vec![0u8; 8];
    c.download(asm.now(), index, sub, data, mode).unwrap();
    match run_client(asm, &mut c, data, &mut buf, seen) {
        ClientEvent::Downloaded { .. } => Ok(()),
        ClientEvent::Failed { error, .. } => Err(error),
        e => panic!("unexpected {e:?}"),
    }
}

/// U32 upload helper.
pub fn read_u32(
    asm: &mut SimAssembly,
    node: u8,
    index: u16,
    sub: u8,
    seen: &mut Seen,
) -> Result<u32, ClientError> {
    let b = upload(asm, node, index, sub, Mode::Segmented, seen)?;
    let mut w = [0u8; 4];
    w[..b.len().min(4)].copy_from_slice(&b[..b.len().min(4)]);
    Ok(u32::from_le_bytes(w))
}

fn run_client(
    asm: &mut SimAssembly,
    c: &mut SdoClient,
    tx: &[u8],
    rx: &mut [u8],
    seen: &mut Seen,
) -> ClientEvent {
    run_client_with(asm, c, tx, rx, seen, |_, _| {})
}

/// Runs a started client to its end; `hook` sees every frame of the transfer from the server.
pub fn run_client_with(
    asm: &mut SimAssembly,
    c: &mut SdoClient,
    tx: &[u8],
    rx: &mut [u8],
    seen: &mut Seen,
    mut hook: impl FnMut(&mut SimAssembly, &CanFrame),
) -> ClientEvent {
    let limit = asm.now() + Duration::from_secs(10);
    let sdo_tx = cob::sdo_tx(c.node());
    loop {
        while let Some(f) = c.poll_transmit(tx) {
            asm.client().send(&f).unwrap();
        }
        while let Some(ev) = c.poll_event() {
            match ev {
                ClientEvent::Retrying { .. } => seen.retries += 1,
                ClientEvent::FellBackToSegmented { .. } => seen.fallbacks += 1,
                e => return e,
            }
        }
        assert!(asm.now() < limit, "SDO transfer did not end");
        let deadline = c
            .poll_timeout()
            .unwrap_or(asm.now() + Duration::from_millis(100));
        match asm.client().recv_timed(deadline).unwrap() {
            Some((t, f)) => {
                if f.cob_id() == Some(sdo_tx) {
                    c.handle_frame(t, &f, rx);
                    hook(asm, &f);
                } else {
                    seen.frames.push((t, f));
                }
            }
            None => c.handle_timeout(asm.now()),
        }
    }
}
