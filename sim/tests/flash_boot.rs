//! Boot-time record handling (`firmware::boot`) on the simulated flash: load + decode + validate,
//! and commit only after validation — including a power loss during the commit.

use firmware::boot::{CommitError, RecordStatus, commit_record, load_record};
use firmware::storage::{RecordStore, StorageError};
use protocol::record::{
    self, Identity, Inertia, JointData, JointModule, JointType, MAX_ENCODED_LEN, MassProperties,
    ModuleBody, ModuleRecord, Part, PartKinematics,
};
use sim::flash::{CutMode, SimFlash};

type Flash = SimFlash<8, 2048>;

fn part(a: f32) -> Part {
    Part {
        kinematics: PartKinematics {
            a,
            alpha: 0.0,
            p: 0.05,
            n: 0.1,
            delta: 0.0,
        },
        mass: MassProperties {
            mass: 1.2,
            com: [0.0, 0.0, 0.0],
            inertia: Inertia {
                xx: 0.01,
                yy: 0.01,
                zz: 0.01,
                ..Inertia::default()
            },
        },
    }
}

fn joint_record(serial: u32, torque_limit: f32) -> ModuleRecord {
    ModuleRecord {
        identity: Identity {
            vendor_id: 0x1234,
            product_code: 7,
            revision: 1,
            serial,
        },
        name: "PB1.1".try_into().unwrap(),
        body: ModuleBody::Joint(JointModule {
            proximal: part(0.0),
            joint: JointData {
                joint_type: JointType::Revolute,
                delta: 0.0,
                lower_limit: -3.0,
                upper_limit: 3.0,
                velocity_limit: 1.2,
                torque_limit,
                current_limit: 10.0,
                rotor_inertia: 1e-5,
                gear_ratio: 100.0,
                viscous_friction: 0.1,
                coulomb_friction: 0.2,
                torque_constant: 0.02,
                rated_torque: 10.0,
            },
            distal: part(0.1),
        }),
    }
}

fn encoded(rec: &ModuleRecord) -> Vec<u8> {
    let mut buf = [0u8; MAX_ENCODED_LEN];
    let n = record::encode(rec, &mut buf).unwrap();
    buf[..n].to_vec()
}

fn store() -> RecordStore<Flash> {
    RecordStore::new(Flash::new(4), 0, 4096).unwrap()
}

#[test]
fn valid_joint_record_loads_with_drive_limits() {
    let mut st = store();
    let rec = joint_record(42, 20.0);
    let bytes = encoded(&rec);
    assert_eq!(commit_record(&mut st, &bytes).unwrap(), rec);
    let mut buf = [0u8; MAX_ENCODED_LEN];
    let (status, len) = load_record(&mut st, &mut buf);
    assert_eq!(status, RecordStatus::Valid(rec));
    assert_eq!(&buf[..len], &bytes[..]);
    let lim = status.drive_limits().unwrap();
    assert_eq!((lim.torque_limit, lim.current_limit), (20.0, 10.0));
    assert!((lim.torque_per_amp - 2.0).abs() < 1e-6);
}

#[test]
fn missing_record_boots_without_torque() {
    let mut st = store();
    let (status, len) = load_record(&mut st, &mut [0u8; MAX_ENCODED_LEN]);
    assert_eq!((status.clone(), len), (RecordStatus::Missing, 0));
    assert_eq!(status.drive_limits(), None);
}

#[test]
fn invalid_or_undecodable_bytes_are_never_committed() {
    let mut st = store();
    let good = encoded(&joint_record(1, 20.0));
    commit_record(&mut st, &good).unwrap();
    let ops = st.flash().ops();

    let bad = encoded(&joint_record(2, -5.0));
    match commit_record(&mut st, &bad) {
        Err(CommitError::Invalid(e)) => {
            assert_eq!(e.serial, 2);
            assert_eq!(e.field, "joint.torque_limit");
        }
        other => panic!("expected Invalid, got {other:?}"),
    }
    let mut flipped = good.clone();
    flipped[10] ^= 0x40;
    assert!(matches!(
        commit_record(&mut st, &flipped),
        Err(CommitError::Decode(_))
    ));
    assert_eq!(st.flash().ops(), ops, "refused commits touched the flash");
    let (status, _) = load_record(&mut st, &mut [0u8; MAX_ENCODED_LEN]);
    assert_eq!(status.record().unwrap().identity.serial, 1);
}

#[test]
fn stored_bytes_that_do_not_decode_are_reported_as_such() {
    // Bypass commit_record: raw storage of a corrupted record (e.g. written by an old tool).
    let mut st = store();
    let mut bytes = encoded(&joint_record(3, 20.0));
    let last = bytes.len() - 1;
    bytes[last] ^= 0xFF; // record CRC
    st.store(&bytes).unwrap();
    let (status, len) = load_record(&mut st, &mut [0u8; MAX_ENCODED_LEN]);
    assert!(matches!(status, RecordStatus::Undecodable(_)), "{status:?}");
    assert_eq!(len, bytes.len());
    assert_eq!(status.drive_limits(), None);
}

#[test]
fn short_buffer_is_unreadable_not_a_panic() {
    let mut st = store();
    let bytes = encoded(&joint_record(4, 20.0));
    commit_record(&mut st, &bytes).unwrap();
    let (status, _) = load_record(&mut st, &mut [0u8; 8]);
    assert!(matches!(
        status,
        RecordStatus::Unreadable(StorageError::BufferTooSmall { .. })
    ));
}

#[test]
fn power_loss_during_commit_boots_the_old_or_new_valid_record() {
    let old = joint_record(10, 20.0);
    let new = joint_record(11, 15.0);
    let mut st = store();
    commit_record(&mut st, &encoded(&old)).unwrap();
    let base = st.into_flash();
    let mut probe = RecordStore::new(base.clone(), 0, 4096).unwrap();
    let before = probe.flash().ops();
    commit_record(&mut probe, &encoded(&new)).unwrap();
    let n = probe.flash().ops() - before;
    for k in 0..=n {
        let mut flash = base.clone();
        flash.cut_power_after(k, CutMode::Garbage { seed: k ^ 0x5EED });
        let mut st = RecordStore::new(flash, 0, 4096).unwrap();
        let _ = commit_record(&mut st, &encoded(&new));
        let mut flash = st.into_flash();
        flash.power_on();
        let mut st = RecordStore::new(flash, 0, 4096).unwrap();
        let (status, _) = load_record(&mut st, &mut [0u8; MAX_ENCODED_LEN]);
        let got = status
            .record()
            .cloned()
            .unwrap_or_else(|| panic!("cut {k}: {status:?}"));
        assert!(got == old || got == new, "cut {k}");
        assert_eq!(got == new, k == n, "cut {k} of {n}");
    }
}
