//! Power loss at every point of a record store: the store recovers the complete old or the
//! complete new record, byte-exact — exhaustively over cut points, clean and with seeded garbage.

use firmware::storage::{RecordStore, StorageError};
use sim::flash::{CutMode, SimFlash};
use sim::rng::SimRng;

type Flash = SimFlash<8, 2048>;
const SLOT: u32 = 4096;

fn blob(seed: u64, len: usize) -> Vec<u8> {
    let mut r = SimRng::new(seed);
    (0..len).map(|_| r.next_u64() as u8).collect()
}

fn load(flash: Flash) -> (Result<Vec<u8>, StorageError>, Flash) {
    let mut st = RecordStore::new(flash, 0, SLOT).unwrap();
    let mut buf = vec![0u8; 8192];
    let r = st.load(&mut buf).map(|n| buf[..n].to_vec());
    (r, st.into_flash())
}

/// Flash with `older` (seq 1, slot 0) and `old` (seq 2, slot 1): the next store erases the slot
/// that holds a valid, older record — the hardest case for a torn erase.
fn two_records(older: &[u8], old: &[u8]) -> Flash {
    let mut st = RecordStore::new(Flash::new(4), 0, SLOT).unwrap();
    st.store(older).unwrap();
    st.store(old).unwrap();
    st.into_flash()
}

/// Number of flash operations of an uninterrupted store of `data` on `flash`.
fn ops_of_store(flash: &Flash, data: &[u8]) -> u64 {
    let mut st = RecordStore::new(flash.clone(), 0, SLOT).unwrap();
    let before = st.flash().ops();
    st.store(data).unwrap();
    st.flash().ops() - before
}

/// Cuts a store of `new` after every possible operation count with `mode(k)`; returns, per cut
/// point, whether the recovered record is the new one. Panics on anything else.
fn sweep(base: &Flash, old: &[u8], new: &[u8], mode: impl Fn(u64) -> CutMode) -> Vec<bool> {
    let n = ops_of_store(base, new);
    let mut outcome = Vec::new();
    for k in 0..=n {
        let mut flash = base.clone();
        flash.cut_power_after(k, mode(k));
        let mut st = RecordStore::new(flash, 0, SLOT).unwrap();
        let res = st.store(new);
        assert_eq!(
            res.is_ok(),
            k == n,
            "cut after {k} of {n} ops: store returned {res:?}"
        );
        let mut flash = st.into_flash();
        flash.power_on();
        let (got, flash) = load(flash);
        let got = got.unwrap_or_else(|e| panic!("cut after {k} of {n} ops: load failed: {e}"));
        let is_new = got == new;
        assert!(
            is_new || got == old,
            "cut after {k} of {n}: neither old nor new record"
        );
        outcome.push(is_new);
        // After the reboot the store works again and commits the new record.
        let mut st = RecordStore::new(flash, 0, SLOT).unwrap();
        st.store(new).unwrap();
        let (again, _) = load(st.into_flash());
        assert_eq!(again.unwrap(), new, "store after recovery from cut {k}");
    }
    outcome
}

#[test]
fn every_clean_cut_point_recovers_old_or_new() {
    let (older, old, new) = (blob(1, 700), blob(2, 1000), blob(3, 1100));
    let base = two_records(&older, &old);
    let outcome = sweep(&base, &old, &new, |_| CutMode::Clean);
    let n = outcome.len() - 1;
    // 2 sector erases + 1100/8 data words + 3 header words.
    assert_eq!(n, 2 + 1100usize.div_ceil(8) + 3);
    // Old until the header's last word (its CRC) is programmed, new from then on.
    let first_new = outcome.iter().position(|&b| b).unwrap();
    assert_eq!(first_new, n, "new record visible before its commit word");
    assert!(outcome[first_new..].iter().all(|&b| b));
}

#[test]
fn every_garbage_cut_point_recovers_old_or_new_for_many_seeds() {
    let (older, old, new) = (blob(11, 900), blob(12, 1024), blob(13, 1024));
    let base = two_records(&older, &old);
    for seed in 0..16u64 {
        let outcome = sweep(&base, &old, &new, |k| CutMode::Garbage {
            seed: seed * 1_000_003 + k,
        });
        let n = outcome.len() - 1;
        // A torn commit word can never pass the header CRC: only completed stores read as new.
        assert!(
            outcome[..n].iter().all(|&b| !b),
            "seed {seed}: torn store read as new"
        );
        assert!(outcome[n]);
    }
}

#[test]
fn interrupted_first_store_leaves_empty_or_new_never_garbage() {
    let new = blob(21, 1500);
    let fresh = Flash::new(4);
    let n = ops_of_store(&fresh, &new);
    for k in 0..=n {
        for mode in [CutMode::Clean, CutMode::Garbage { seed: k }] {
            let mut flash = fresh.clone();
            flash.cut_power_after(k, mode);
            let mut st = RecordStore::new(flash, 0, SLOT).unwrap();
            let _ = st.store(&new);
            let mut flash = st.into_flash();
            flash.power_on();
            match load(flash).0 {
                Ok(got) => assert_eq!(got, new, "cut {k} {mode:?}"),
                Err(StorageError::Empty | StorageError::Corrupt { .. }) => assert!(k < n),
                Err(e) => panic!("cut {k} {mode:?}: unexpected {e}"),
            }
        }
    }
}

#[test]
fn random_garbage_in_a_slot_never_decodes() {
    // Overwrite the inactive slot with seeded random bytes (a torn write the model cannot
    // produce, e.g. retention loss): the active record still loads.
    let (older, old) = (blob(31, 800), blob(32, 800));
    let base = two_records(&older, &old);
    let mut r = SimRng::new(99);
    for _ in 0..200 {
        let mut flash = base.clone();
        let n = r.below(SLOT as u64) as usize + 1;
        for b in &mut flash.bytes_mut()[..n] {
            *b = r.next_u64() as u8;
        }
        assert_eq!(load(flash).0.unwrap(), old);
    }
}
