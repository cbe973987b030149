//! Record codec and validation (`protocol::record`) on the target: known-good bytes, corruption,
//! errors naming serial and field, and NaN/∞ handling on the hard-float FPU.

use core::fmt::Write as _;

use protocol::record::{
    DecodeError, Identity, Inertia, JointData, JointModule, JointType, LinkModule, MAX_ENCODED_LEN,
    MassProperties, ModuleBody, ModuleName, ModuleRecord, Part, PartKinematics, Reason, decode,
    encode, validate, validate_each,
};

/// Link module L1 (serial 1007: a = 0.35 m, α = π, massless), encoded. Assembled by hand, not by
/// the codec: version 1; postcard varints 0x0A1D, 2, 1, 1007; name "L1"; variant 1 (Link);
/// 16 f32 little-endian (0.35 = 0x3EB33333, π = 0x40490FDB, zeros); CRC-32/ISO-HDLC of all
/// before it (Python's `zlib.crc32`) = 0x2E489237.
pub const L1: [u8; 79] = [
    0x01, 0x9D, 0x14, 0x02, 0x01, 0xEF, 0x07, 0x02, 0x4C, 0x31, 0x01, 0x33, 0x33, 0xB3, 0x3E, 0xDB,
    0x0F, 0x49, 0x40, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x37, 0x92, 0x48, 0x2E,
];

/// LWA-4P joint module PB1.1 (serial 1001) of `data/modules/schunk-lwa4p.toml`, encoded the same
/// way by hand (Python `struct.pack('<f')` per field, `zlib.crc32`): variant 0 (Joint), proximal
/// part zero, joint revolute ±π, 1.5 rad/s, 48.048 N·m, 7 A, …, distal part α = −π/2, 3.9 kg.
pub const PB11: [u8; 187] = [
    0x01, 0x9D, 0x14, 0x01, 0x01, 0xE9, 0x07, 0x05, 0x50, 0x42, 0x31, 0x2E, 0x31, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xDB,
    0x0F, 0x49, 0xC0, 0xDB, 0x0F, 0x49, 0x40, 0x00, 0x00, 0xC0, 0x3F, 0x27, 0x31, 0x40, 0x42, 0x00,
    0x00, 0xE0, 0x40, 0x0F, 0x7E, 0xE2, 0x37, 0x00, 0x00, 0x20, 0x43, 0xD7, 0xA3, 0x6C, 0x41, 0x66,
    0x66, 0xFE, 0x40, 0xE9, 0xB7, 0x2F, 0x3D, 0x27, 0x31, 0x40, 0x42, 0x00, 0x00, 0x00, 0x00, 0xDB,
    0x0F, 0xC9, 0xBF, 0x60, 0x76, 0xCF, 0xBD, 0x60, 0x76, 0xCF, 0x3D, 0x00, 0x00, 0x00, 0x00, 0x9A,
    0x99, 0x79, 0x40, 0x00, 0x00, 0x00, 0x00, 0xBC, 0x74, 0x93, 0x3C, 0x9E, 0xEF, 0xA7, 0xBD, 0x01,
    0x4E, 0x2F, 0x3D, 0x39, 0xD5, 0x1A, 0x3D, 0xC3, 0x2C, 0x34, 0x3C, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xDC, 0x9B, 0x90, 0x7F,
];

fn name(s: &str) -> ModuleName {
    let mut n = ModuleName::new();
    n.push_str(s).expect("test names fit 16 bytes");
    n
}

/// L1 as a value (what [`L1`] encodes).
pub fn l1() -> ModuleRecord {
    ModuleRecord {
        identity: Identity {
            vendor_id: 0x0A1D,
            product_code: 2,
            revision: 1,
            serial: 1007,
        },
        name: name("L1"),
        body: ModuleBody::Link(LinkModule {
            a: 0.35,
            alpha: core::f32::consts::PI,
            ..Default::default()
        }),
    }
}

/// PB1.1 as a value (what [`PB11`] encodes).
pub fn pb11() -> ModuleRecord {
    ModuleRecord {
        identity: Identity {
            vendor_id: 0x0A1D,
            product_code: 1,
            revision: 1,
            serial: 1001,
        },
        name: name("PB1.1"),
        body: ModuleBody::Joint(JointModule {
            proximal: Part::default(),
            joint: JointData {
                joint_type: JointType::Revolute,
                delta: 0.0,
                lower_limit: -core::f32::consts::PI,
                upper_limit: core::f32::consts::PI,
                velocity_limit: 1.5,
                torque_limit: 48.048,
                current_limit: 7.0,
                rotor_inertia: 2.7e-5,
                gear_ratio: 160.0,
                viscous_friction: 14.79,
                coulomb_friction: 7.95,
                torque_constant: 0.0429,
                rated_torque: 48.048,
            },
            distal: Part {
                kinematics: PartKinematics {
                    a: 0.0,
                    alpha: -core::f32::consts::FRAC_PI_2,
                    p: -0.1013,
                    n: 0.1013,
                    delta: 0.0,
                },
                mass: MassProperties {
                    mass: 3.9,
                    com: [0.0, 0.018, -0.082],
                    inertia: Inertia {
                        xx: 0.042799,
                        yy: 0.037801,
                        zz: 0.010997,
                        xy: 0.0,
                        xz: 0.0,
                        yz: 0.0,
                    },
                },
            },
        }),
    }
}

fn joint_mut(rec: &mut ModuleRecord) -> &mut JointModule {
    match &mut rec.body {
        ModuleBody::Joint(j) => j,
        _ => panic!("not a joint record"),
    }
}

pub fn records_encode_to_the_known_bytes() {
    let mut buf = [0u8; MAX_ENCODED_LEN];
    for (rec, bytes) in [(l1(), &L1[..]), (pb11(), &PB11[..])] {
        let n = encode(&rec, &mut buf).expect("encode");
        assert_eq!(&buf[..n], bytes, "{}", rec.name);
    }
}

pub fn known_bytes_decode_to_the_records() {
    assert_eq!(decode(&L1), Ok(l1()));
    assert_eq!(decode(&PB11), Ok(pb11()));
}

pub fn every_bit_flip_and_truncation_is_refused() {
    for bytes in [&L1[..], &PB11[..]] {
        let mut b = [0u8; MAX_ENCODED_LEN];
        let b = &mut b[..bytes.len()];
        for bit in 0..bytes.len() * 8 {
            b.copy_from_slice(bytes);
            b[bit / 8] ^= 1 << (bit % 8);
            assert!(decode(b).is_err(), "flip of bit {bit} decoded");
        }
        for len in 0..bytes.len() {
            assert!(
                decode(&bytes[..len]).is_err(),
                "truncation to {len} decoded"
            );
        }
    }
    // A flipped payload byte fails the CRC: the error says so, with both CRCs.
    let mut b = L1;
    b[20] ^= 0x40;
    assert!(
        matches!(decode(&b), Err(DecodeError::CrcMismatch { .. })),
        "{:?}",
        decode(&b)
    );
}

pub fn wrong_version_is_refused_naming_it() {
    let mut b = L1;
    b[0] = 2;
    // CRC of the changed bytes, worked out with Python's zlib.crc32.
    b[75..].copy_from_slice(&[0xD1, 0xDC, 0xDA, 0xF1]);
    assert_eq!(
        decode(&b),
        Err(DecodeError::UnsupportedVersion {
            version: 2,
            crc_ok: true
        })
    );
}

/// The error text, formatted on the target (core::fmt, no allocation).
fn text(e: &impl core::fmt::Display) -> heapless::String<256> {
    let mut s = heapless::String::new();
    write!(s, "{e}").expect("message fits 256 bytes");
    s
}

pub fn validation_names_serial_and_field() {
    assert_eq!(validate(&pb11()), Ok(()));
    assert_eq!(validate(&l1()), Ok(()));
    let mut rec = pb11();
    joint_mut(&mut rec).distal.mass.mass = -1.0;
    let e = validate(&rec).expect_err("negative mass refused");
    assert_eq!((e.serial, e.field), (1001, "distal.mass"));
    assert_eq!(e.reason, Reason::Negative { value: -1.0 });
    let msg = text(&e);
    assert_eq!(
        msg.as_str(),
        "module PB1.1 (serial 1001): distal.mass: must be >= 0, is -1"
    );
    // Limits out of order (reported on the upper limit); on L1 a length beyond the plausible 10 m.
    let mut rec = pb11();
    joint_mut(&mut rec).joint.lower_limit = 4.0;
    let e = validate(&rec).expect_err("unordered limits refused");
    assert_eq!(e.field, "joint.upper_limit");
    assert_eq!(
        e.reason,
        Reason::LimitsNotOrdered {
            lower: 4.0,
            upper: core::f32::consts::PI
        }
    );
    let mut rec = l1();
    if let ModuleBody::Link(l) = &mut rec.body {
        l.a = 3e38;
    }
    let e = validate(&rec).expect_err("a = 3e38 refused");
    assert_eq!((e.serial, e.field), (1007, "link.a"));
    assert!(
        matches!(e.reason, Reason::Implausible { .. }),
        "{:?}",
        e.reason
    );
}

pub fn non_finite_fields_are_refused_on_the_fpu() {
    type Setter = fn(&mut JointModule, f32);
    let cases: [(&str, Setter); 6] = [
        ("distal.mass", |j, v| j.distal.mass.mass = v),
        ("distal.inertia", |j, v| j.distal.mass.inertia.yz = v),
        ("joint.lower_limit", |j, v| j.joint.lower_limit = v),
        ("joint.velocity_limit", |j, v| j.joint.velocity_limit = v),
        ("joint.torque_constant", |j, v| j.joint.torque_constant = v),
        ("joint.rated_torque", |j, v| j.joint.rated_torque = v),
    ];
    // NaN, ±∞, and a NaN made by the FPU itself (0/0 at run time, not a constant).
    let (zero, also_zero) = (core::hint::black_box(0.0f32), core::hint::black_box(0.0f32));
    let fpu_nan = zero / also_zero;
    assert!(fpu_nan.is_nan());
    for (field, set) in cases {
        for bad in [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            fpu_nan,
            -fpu_nan,
        ] {
            let mut rec = pb11();
            set(joint_mut(&mut rec), bad);
            let mut errs = 0;
            validate_each(&rec, |e| {
                errs += 1;
                assert_eq!(e.field, field);
                assert!(
                    matches!(e.reason, Reason::NotFinite { .. }),
                    "{field}: {:?}",
                    e.reason
                );
            });
            assert_eq!(errs, 1, "{field} = {bad}");
        }
    }
}

pub fn float_semantics_match_the_host() {
    // IEEE 754 single precision on the FPU, as on the host: comparisons with NaN are false,
    // min/max/clamp ignore or propagate NaN as `core` documents, overflow goes to ∞, and the
    // bits of results are exact.
    let b = core::hint::black_box;
    let nan = b(f32::NAN);
    assert_eq!(nan.partial_cmp(&1.0), None);
    assert!(!nan.lt(&1.0) && !nan.gt(&1.0) && !nan.eq(&b(f32::NAN)));
    assert_eq!(b(1.0f32).max(nan), 1.0);
    assert_eq!(nan.min(b(2.0f32)), 2.0);
    assert!(nan.clamp(-1.0, 1.0).is_nan());
    assert_eq!(b(3.0e38f32) * b(10.0f32), f32::INFINITY);
    assert_eq!((b(1.0f32) / b(3.0f32)).to_bits(), 0x3EAA_AAAB);
    assert_eq!((b(0.1f32) + b(0.2f32)).to_bits(), 0x3E99_999A);
    // Subnormals are kept (no flush-to-zero): the Cortex-M4F's FPSCR.FZ is 0 after reset.
    let tiny = b(f32::MIN_POSITIVE) / b(4.0f32);
    assert_eq!(tiny.to_bits(), 0x0020_0000);
    // Float → int casts saturate and map NaN to 0 (Rust semantics, the VCVT instruction).
    assert_eq!(b(1e10f32) as i16, i16::MAX);
    assert_eq!(nan as i32, 0);
    assert_eq!(b(-2.5f32) as i32, -2);
    // f64 is software on this FPU (single precision only) and must agree too.
    let bd = core::hint::black_box::<f64>;
    assert_eq!((bd(1.0) / bd(3.0)).to_bits(), 0x3FD5_5555_5555_5555);
    assert_eq!(f64::from(b(0.1f32)).to_bits(), 0x3FB9_9999_A000_0000);
}
