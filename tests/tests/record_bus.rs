//! Records over the bus (`modrob_canopen::records`) against the unchanged firmware on the
//! simulated LWA-4P (assembly I, node-IDs 1..=9 stored):
//! * every module's record reads back byte-identical to `protocol::record::encode` of the file,
//!   and through the characterization-file TOML to the same bytes;
//! * a write commits, survives a power cycle and leaves the module locked;
//! * a record for another module (identity) is refused unless forced; an invalid record is
//!   refused before a frame is sent;
//! * power cuts at seeded points of the write — before any SDO request (during the download
//!   too), after the download before the save, during the flash commit: after power-up the
//!   module serves the complete old or the complete new record, never a mix, a reported failure
//!   names node, serial and step, and what it says the module serves is what it serves.

use modrob_canopen::bus::{BusError, CanBus};
use modrob_canopen::records::{
    After, RecordBusError, RecordOptions, Step, read_record, scan, write_record,
};
use modrob_lab::power_cut::{Cut, PowerCutBus};
use modrob_lab::sim_bus::SimBus;
use modrob_records::characterization::{CharacterizationFile, records_to_toml};
use protocol::cob::NodeId;
use protocol::record::{self, ModuleBody, ModuleRecord};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::assembly::{AssemblyOptions, NodeIds, SimAssembly};
use sim::rng::SimRng;

mod sim_common;
use sim_common::{SeedGuard, seed};

/// Chain index and node of the module the writes go to: PB2.1, serial 1003.
const K: usize = 3;
const NODE: u8 = 4;

fn records() -> Vec<ModuleRecord> {
    modrob_records::characterization::load_assembly(&modrob_records::default_modules(), "I")
        .unwrap()
}

fn assembly(seed: u64) -> SimAssembly {
    let mut asm = SimAssembly::new(
        &records(),
        AssemblyOptions {
            seed,
            node_ids: NodeIds::Stored,
            ..AssemblyOptions::default()
        },
    )
    .unwrap();
    let t = asm.now() + Duration::from_millis(20);
    asm.client().advance_until(t);
    asm
}

fn encoded(r: &ModuleRecord) -> Vec<u8> {
    let mut b = [0u8; record::MAX_ENCODED_LEN];
    let n = record::encode(r, &mut b).unwrap();
    b[..n].to_vec()
}

fn node() -> NodeId {
    NodeId::new(NODE).unwrap()
}

/// PB2.1 with other friction values (what an identification would write).
fn new_record() -> ModuleRecord {
    let mut r = records()[K].clone();
    let ModuleBody::Joint(j) = &mut r.body else {
        panic!("PB2.1 is a joint")
    };
    j.joint.viscous_friction = 11.25;
    j.joint.coulomb_friction = 5.5;
    r
}

fn opts() -> RecordOptions {
    RecordOptions::virtual_time()
}

/// The bytes the module serves at 0x2000 once it has had time to boot.
fn served(asm: &mut SimAssembly) -> Vec<u8> {
    let t = asm.now() + Duration::from_millis(20);
    asm.client().advance_until(t);
    read_record(&mut SimBus(&mut *asm), node(), &opts())
        .unwrap_or_else(|e| panic!("after power-up: {e}"))
        .bytes
}

/// Counts the frames sent through it.
struct Counting<'a> {
    bus: SimBus<&'a mut SimAssembly>,
    sent: Vec<CanFrame>,
}

impl CanBus for Counting<'_> {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        self.sent.push(*f);
        self.bus.send(f)
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        self.bus.recv(deadline)
    }
    fn now(&self) -> Instant {
        self.bus.now()
    }
}

#[test]
fn every_record_reads_back_as_encoded_and_through_toml() {
    let recs = records();
    let mut asm = assembly(1);
    let found = scan(&mut SimBus(&mut asm), &opts()).unwrap();
    let serials: Vec<(u8, u32)> = found.iter().map(|a| (a.node, a.serial)).collect();
    let want: Vec<(u8, u32)> = recs
        .iter()
        .enumerate()
        .map(|(k, r)| (k as u8 + 1, r.identity.serial))
        .collect();
    assert_eq!(serials, want);
    let mut read = Vec::new();
    for (k, r) in recs.iter().enumerate() {
        let n = NodeId::new(k as u8 + 1).unwrap();
        let got = read_record(&mut SimBus(&mut asm), n, &opts()).unwrap();
        assert_eq!(got.bytes, encoded(r), "node {}", k + 1);
        assert_eq!(got.identity, r.identity);
        read.push(got.record);
    }
    let text = records_to_toml(&read, "test").unwrap();
    let back = CharacterizationFile::parse(&text, "read").unwrap();
    for (r, m) in recs.iter().zip(back.modules()) {
        assert_eq!(encoded(&m.record), encoded(r));
    }
}

#[test]
fn a_write_commits_survives_a_power_cycle_and_locks() {
    let mut asm = assembly(2);
    let old = encoded(&records()[K]);
    let new = new_record();
    assert_ne!(encoded(&new), old);
    let r = write_record(&mut SimBus(&mut asm), node(), &new, &opts()).unwrap();
    assert_eq!(
        (r.node, r.serial, r.bytes),
        (NODE, 1003, encoded(&new).len())
    );
    assert!(!r.identity_forced);
    assert_eq!(served(&mut asm), encoded(&new));
    // Locked again: a plain download to 0x2000 is refused.
    let mut sb = SimBus(&mut asm);
    let mut link = modrob_canopen::commission::blocking::BlockingBus::new(&mut sb);
    let e =
        modrob_canopen::commission::sdo::download(&mut link, node(), opts().sdo, 0x2000, 0, &old)
            .unwrap_err();
    assert!(e.to_string().contains("0x08000022"), "{e}");
    drop(link);
    asm.set_power(K, false);
    let t = asm.now() + Duration::from_millis(2);
    asm.client().advance_until(t);
    asm.set_power(K, true);
    assert_eq!(served(&mut asm), encoded(&new));
    // The neighbours are untouched.
    let n5 = read_record(&mut SimBus(&mut asm), NodeId::new(5).unwrap(), &opts()).unwrap();
    assert_eq!(n5.bytes, encoded(&records()[4]));
}

#[test]
fn another_modules_record_is_refused_unless_forced() {
    let mut asm = assembly(3);
    let other = records()[4].clone(); // PB2.2, serial 1004
    let e = write_record(&mut SimBus(&mut asm), node(), &other, &opts()).unwrap_err();
    assert!(
        matches!(e, RecordBusError::Identity { node: NODE, .. }),
        "{e}"
    );
    let msg = e.to_string();
    assert!(msg.contains("node 4 (serial 1003)"), "{msg}");
    assert!(msg.contains("(serial differs)"), "{msg}");
    assert_eq!(e.after(), After::Unchanged);
    assert_eq!(served(&mut asm), encoded(&records()[K]));
    let forced = RecordOptions {
        force_identity: true,
        ..opts()
    };
    let r = write_record(&mut SimBus(&mut asm), node(), &other, &forced).unwrap();
    assert!(r.identity_forced);
    assert_eq!(served(&mut asm), encoded(&other));
}

#[test]
fn an_invalid_record_is_refused_before_a_frame_is_sent() {
    let mut asm = assembly(4);
    let mut bad = new_record();
    let ModuleBody::Joint(j) = &mut bad.body else {
        unreachable!()
    };
    j.distal.mass.mass = -1.0;
    let mut bus = Counting {
        bus: SimBus(&mut asm),
        sent: Vec::new(),
    };
    let e = write_record(&mut bus, node(), &bad, &opts()).unwrap_err();
    assert!(bus.sent.is_empty(), "{} frames sent", bus.sent.len());
    let msg = e.to_string();
    assert!(
        matches!(e, RecordBusError::Refused { serial: 1003, .. }),
        "{msg}"
    );
    assert!(
        msg.contains("distal.mass") && msg.contains("nothing was sent"),
        "{msg}"
    );
}

/// SDO requests a clean write sends to the node, and flash operations its commit takes.
fn clean_write_counts() -> (u32, u64) {
    let mut asm = assembly(5);
    let h = asm.module_handle(K);
    let ops0 = h.flash.0.borrow().ops();
    let mut bus = Counting {
        bus: SimBus(&mut asm),
        sent: Vec::new(),
    };
    write_record(&mut bus, node(), &new_record(), &opts()).unwrap();
    let requests = bus
        .sent
        .iter()
        .filter(|f| f.cob_id() == Some(0x600 + u16::from(NODE)))
        .count() as u32;
    let ops = h.flash.0.borrow().ops() - ops0;
    (requests, ops)
}

#[test]
fn power_cuts_during_a_write_leave_the_old_or_the_new_record() {
    let base = seed(0x02EC_04D5);
    let _g = SeedGuard(base, "power_cuts_during_a_write");
    let old = encoded(&records()[K]);
    let new = encoded(&new_record());
    let (requests, ops) = clean_write_counts();
    assert!(requests > 30 && ops > 10, "{requests} requests, {ops} ops");
    let mut rng = SimRng::new(base);
    // (class, failures seen, successes seen)
    let mut tally = [("request", 0, 0), ("save", 0, 0), ("commit", 0, 0)];
    for i in 0..36u64 {
        let cut = match i % 3 {
            0 => Cut::BeforeRequest(rng.below(u64::from(requests)) as u32),
            1 => Cut::BeforeSave,
            _ => Cut::DuringCommit {
                ops: rng.below(ops),
                seed: rng.next_u64(),
            },
        };
        let mut asm = assembly(base.wrapping_add(i));
        let r = {
            let mut bus = PowerCutBus::new(&mut asm, K, NODE, cut);
            let r = write_record(&mut bus, node(), &new_record(), &opts());
            assert!(bus.cut_at.is_some(), "{cut:?}: the cut never happened");
            r
        };
        let now = served(&mut asm);
        let verdict = if now == new {
            "new"
        } else if now == old {
            "old"
        } else {
            panic!("{cut:?}: the module serves neither the old nor the new record: {now:?}")
        };
        let t = &mut tally[(i % 3) as usize];
        match r {
            Ok(rep) => {
                t.2 += 1;
                assert_eq!(verdict, "new", "{cut:?}: reported written, serves the old");
                assert_eq!(rep.serial, 1003);
            }
            Err(e) => {
                t.1 += 1;
                let msg = e.to_string();
                assert!(msg.contains("node 4 (serial 1003)"), "{cut:?}: {msg}");
                assert!(e.step().is_some(), "{cut:?}: {msg}");
                match e.after() {
                    After::Read | After::Unchanged | After::OldActive => {
                        assert_eq!(verdict, "old", "{cut:?}: says old, serves new: {msg}")
                    }
                    After::NewActive => {
                        assert_eq!(verdict, "new", "{cut:?}: says new, serves old: {msg}")
                    }
                    After::OldOrNew => {}
                }
                if matches!(cut, Cut::BeforeSave) {
                    assert_eq!(e.step(), Some(Step::ReadBack), "{msg}");
                }
            }
        }
    }
    eprintln!("power cuts (class, failed, written): {tally:?}");
    for (class, failed, _) in tally {
        assert!(failed > 0, "no {class} cut made the write fail: {tally:?}");
    }
}
