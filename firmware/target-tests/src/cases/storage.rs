//! The record store (`firmware::storage`) with a power cut at every flash operation, over the
//! board's geometry: a 16 KiB region of two 8 KiB slots on 2 KiB pages with 8-byte words.

use firmware::boot::{CommitError, commit_record};
use firmware::storage::{RecordStore, StorageError};

use super::fakes::{Cut, RamFlash};
use super::record::{L1, PB11};

pub type Flash = RamFlash<16384>;
pub const SLOT: u32 = 8192;

fn store_of(flash: Flash) -> RecordStore<Flash> {
    RecordStore::new(flash, 0, SLOT).expect("board geometry is valid")
}

/// The record the store loads from `flash` (a fresh store: as after a reboot).
fn load(flash: &Flash, buf: &mut [u8; 256]) -> Result<usize, StorageError> {
    store_of(flash.clone()).load(buf)
}

/// Flash holding an older record (seq 1, slot 0) and L1 (seq 2, slot 1): the next store erases
/// the slot with a valid, older record.
fn with_two_records() -> Flash {
    let mut st = store_of(Flash::new());
    st.store(&PB11[..100]).expect("store");
    st.store(&L1).expect("store");
    st.into_flash()
}

pub fn empty_store_and_round_trip() {
    let mut buf = [0u8; 256];
    assert_eq!(load(&Flash::new(), &mut buf), Err(StorageError::Empty));
    let mut st = store_of(Flash::new());
    st.store(&L1).expect("store");
    assert_eq!(st.load(&mut buf), Ok(L1.len()));
    assert_eq!(&buf[..L1.len()], &L1[..]);
    // A buffer too small is an error naming both sizes, not a panic.
    let mut small = [0u8; 10];
    assert_eq!(
        st.load(&mut small),
        Err(StorageError::BufferTooSmall {
            needed: 79,
            available: 10
        })
    );
    // Geometry: a slot that is not a multiple of the 2 KiB page is refused.
    assert!(matches!(
        RecordStore::new(Flash::new(), 0, 3000),
        Err(StorageError::Geometry(_))
    ));
}

pub fn a_power_cut_at_every_operation_leaves_the_old_or_the_new_record() {
    let base = with_two_records();
    // An uninterrupted store of PB1.1 (187 bytes): 4 page erases (8 KiB slot), the data in
    // 3 chunks of 64 bytes = 24 words, the 20-byte header padded to 3 words: 31 operations.
    let mut st = store_of(base.clone());
    let before = st.flash().ops();
    st.store(&PB11).expect("store");
    let n = st.flash().ops() - before;
    assert_eq!(n, 4 + 24 + 3);
    let mut buf = [0u8; 256];
    for cut in [Cut::Clean, Cut::Garbage(0)] {
        for k in 0..=n {
            let mut flash = base.clone();
            let cut = match cut {
                Cut::Garbage(_) => Cut::Garbage(0x9E37_79B9 ^ k),
                c => c,
            };
            flash.cut_after(k, cut);
            let mut st = store_of(flash);
            let res = st.store(&PB11);
            assert_eq!(res.is_ok(), k == n, "cut {cut:?} after {k} of {n}: {res:?}");
            let mut flash = st.into_flash();
            flash.power_on();
            let len = load(&flash, &mut buf)
                .unwrap_or_else(|e| panic!("cut {cut:?} after {k} of {n}: load failed: {e}"));
            let got = &buf[..len];
            if k == n {
                assert_eq!(got, &PB11[..], "acknowledged store must be the new record");
            } else {
                // The header's CRC word is the last operation: before it, the old record.
                assert_eq!(
                    got,
                    &L1[..],
                    "cut {cut:?} after {k} of {n}: not the old record"
                );
            }
            // After the reboot the store works again.
            let mut st = store_of(flash);
            st.store(&PB11).expect("store after the reboot");
            assert_eq!(st.load(&mut buf), Ok(PB11.len()));
            assert_eq!(&buf[..PB11.len()], &PB11[..]);
        }
    }
}

pub fn commit_refuses_undecodable_or_invalid_records_and_writes_nothing() {
    let mut st = store_of(with_two_records());
    let ops = st.flash().ops();
    let mut bad = PB11;
    bad[100] ^= 0x01;
    assert!(matches!(
        commit_record(&mut st, &bad),
        Err(CommitError::Decode(_))
    ));
    assert_eq!(st.flash().ops(), ops, "nothing written");
    let mut buf = [0u8; 256];
    assert_eq!(st.load(&mut buf), Ok(L1.len()));
    let rec = commit_record(&mut st, &PB11).expect("a valid record commits");
    assert_eq!(rec.identity.serial, 1001);
    // A bit flip in the stored data is found at load: the other slot's record is loaded.
    let mut flash = st.into_flash();
    flash.bytes_mut()[40] ^= 0x10; // slot 0 now holds PB1.1 (seq 3): its data starts at 32.
    let len = load(&flash, &mut buf).expect("the other slot");
    assert_eq!(&buf[..len], &L1[..]);
}
