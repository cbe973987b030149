//! Functional behaviour of `firmware::storage::RecordStore` on the simulated NOR flash.

use firmware::storage::{RecordStore, SlotFault, StorageError};
use sim::flash::SimFlash;

type Flash = SimFlash<8, 2048>;

fn store() -> RecordStore<Flash> {
    RecordStore::new(Flash::new(8), 4096, 4096).unwrap()
}

#[test]
fn empty_flash_reports_empty() {
    let mut st = store();
    assert_eq!(st.load(&mut [0u8; 16]), Err(StorageError::Empty));
}

#[test]
fn store_then_load_round_trips_and_alternates_slots() {
    let mut st = store();
    let mut buf = [0u8; 4096];
    for (i, len) in [1usize, 7, 8, 9, 100, 1024, 4064].into_iter().enumerate() {
        let data: Vec<u8> = (0..len).map(|j| (j * 31 + i) as u8).collect();
        st.store(&data).unwrap();
        let n = st.load(&mut buf).unwrap();
        assert_eq!(&buf[..n], &data[..]);
    }
    // 7 stores alternate slots 0,1,0,…: sectors of slot 0 erased 4×, of slot 1 3×.
    assert_eq!(&st.flash().erase_counts()[2..6], &[4, 4, 3, 3]);
    assert_eq!(st.capacity(), 4064);
}

#[test]
fn zero_length_record_is_distinct_from_empty() {
    let mut st = store();
    st.store(&[]).unwrap();
    assert_eq!(st.load(&mut []), Ok(0));
}

#[test]
fn too_large_is_rejected_before_touching_flash() {
    let mut st = store();
    st.store(b"keep me").unwrap();
    let ops = st.flash().ops();
    assert_eq!(
        st.store(&[0u8; 4065]),
        Err(StorageError::TooLarge {
            len: 4065,
            capacity: 4064
        })
    );
    assert_eq!(st.flash().ops(), ops);
    let mut buf = [0u8; 16];
    let n = st.load(&mut buf).unwrap();
    assert_eq!(&buf[..n], b"keep me");
}

#[test]
fn short_buffer_names_the_needed_length() {
    let mut st = store();
    st.store(&[1u8; 100]).unwrap();
    assert_eq!(
        st.load(&mut [0u8; 99]),
        Err(StorageError::BufferTooSmall {
            needed: 100,
            available: 99
        })
    );
}

#[test]
fn data_corruption_falls_back_to_the_previous_record_then_reports_both_slots() {
    let mut st = store();
    st.store(b"first record").unwrap(); // slot 0 @ 4096
    st.store(b"second record").unwrap(); // slot 1 @ 8192
    st.flash_mut().bytes_mut()[8192 + 32 + 3] ^= 0x10;
    let mut buf = [0u8; 64];
    let n = st.load(&mut buf).unwrap();
    assert_eq!(&buf[..n], b"first record");
    st.flash_mut().bytes_mut()[4096 + 32] ^= 0x01;
    match st.load(&mut buf) {
        Err(StorageError::Corrupt {
            slots: [SlotFault::DataCrc { .. }, SlotFault::DataCrc { .. }],
        }) => {}
        other => panic!("expected both slots DataCrc, got {other:?}"),
    }
    // A new store repairs: it goes to slot 0 and is loadable.
    st.store(b"third").unwrap();
    let n = st.load(&mut buf).unwrap();
    assert_eq!(&buf[..n], b"third");
}

#[test]
fn header_faults_are_named() {
    let mut st = store();
    st.store(b"abc").unwrap(); // slot 0
    st.flash_mut().bytes_mut()[4096] = 0x00; // magic
    match st.load(&mut [0u8; 8]) {
        Err(StorageError::Corrupt {
            slots: [SlotFault::BadMagic { found }, SlotFault::Blank],
        }) => assert_eq!(found & 0xFF, 0),
        other => panic!("{other:?}"),
    }
    let mut st = store();
    st.store(b"abc").unwrap();
    st.flash_mut().bytes_mut()[4096 + 5] ^= 0x01; // sequence number
    assert!(matches!(
        st.load(&mut [0u8; 8]),
        Err(StorageError::Corrupt {
            slots: [SlotFault::HeaderCrc { .. }, SlotFault::Blank]
        })
    ));
}

#[test]
fn bad_geometry_is_rejected() {
    assert!(matches!(
        RecordStore::new(Flash::new(8), 100, 4096),
        Err(StorageError::Geometry(_))
    ));
    assert!(matches!(
        RecordStore::new(Flash::new(8), 0, 3000),
        Err(StorageError::Geometry(_))
    ));
    assert!(matches!(
        RecordStore::new(Flash::new(4), 4096, 4096),
        Err(StorageError::Geometry(_))
    ));
    // Write size 64 does not divide the 32-byte header.
    assert!(matches!(
        RecordStore::new(SimFlash::<64, 2048>::new(4), 0, 2048),
        Err(StorageError::Geometry(_))
    ));
}
