//! Encoding of module records: round trip, framing errors, robustness against arbitrary bytes.

use proptest::prelude::*;
use protocol::record::{
    DecodeError, EncodeError, Identity, Inertia, JointData, JointModule, JointType, LinkModule,
    MAX_ENCODED_LEN, MassProperties, ModuleBody, ModuleName, ModuleRecord, Part, PartKinematics,
    RECORD_CRC, RECORD_VERSION, decode, encode,
};

/// The LWA-4P module PB1.1 as written in data/modules/schunk-lwa4p.toml (values typed in by hand).
fn pb11() -> ModuleRecord {
    ModuleRecord {
        identity: Identity {
            vendor_id: 0x0A1D,
            product_code: 1,
            revision: 1,
            serial: 1001,
        },
        name: ModuleName::try_from("PB1.1").unwrap(),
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

fn encoded(rec: &ModuleRecord) -> Vec<u8> {
    let mut buf = [0u8; MAX_ENCODED_LEN];
    let n = encode(rec, &mut buf).unwrap();
    buf[..n].to_vec()
}

/// Replace the CRC so that only the content under test is wrong.
fn reseal(bytes: &mut [u8]) {
    let n = bytes.len() - 4;
    let crc = RECORD_CRC.checksum(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
}

#[test]
fn layout_is_version_payload_crc() {
    let rec = pb11();
    let bytes = encoded(&rec);
    assert_eq!(bytes[0], 1, "version byte");
    let n = bytes.len() - 4;
    // Independent CRC-32/ISO-HDLC (reflected, poly 0xEDB88320, init and xorout 0xFFFFFFFF).
    let mut crc = 0xFFFF_FFFFu32;
    for &b in &bytes[..n] {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    assert_eq!(u32::from_le_bytes(bytes[n..].try_into().unwrap()), !crc);
    // The payload is plain postcard of the record.
    assert_eq!(
        postcard::from_bytes::<ModuleRecord>(&bytes[1..n]).unwrap(),
        rec
    );
    assert_eq!(decode(&bytes).unwrap(), rec);
}

#[test]
fn crc_parameters_match_the_check_value() {
    // CRC-32/ISO-HDLC check value of "123456789" (reveng catalogue).
    assert_eq!(RECORD_CRC.checksum(b"123456789"), 0xCBF4_3926);
}

#[test]
fn widest_record_fits_max_encoded_len() {
    let mut rec = pb11();
    rec.identity = Identity {
        vendor_id: u32::MAX,
        product_code: u32::MAX,
        revision: u32::MAX,
        serial: u32::MAX,
    };
    rec.name = ModuleName::try_from("ABCDEFGHIJKLMNOP").unwrap();
    let bytes = encoded(&rec);
    // 1 version + 4×5 varint + 1+16 name + 1 variant + 42×4 f32 + 1 joint type + 4 CRC.
    assert_eq!(bytes.len(), 1 + 20 + 17 + 1 + 42 * 4 + 1 + 4);
    assert!(
        bytes.len() <= MAX_ENCODED_LEN,
        "{} > {MAX_ENCODED_LEN}",
        bytes.len()
    );
    assert_eq!(decode(&bytes).unwrap(), rec);
}

#[test]
fn small_buffer_is_an_error_not_a_panic() {
    let rec = pb11();
    let need = encoded(&rec).len();
    for len in 0..need {
        let mut buf = vec![0u8; len];
        assert_eq!(
            encode(&rec, &mut buf),
            Err(EncodeError::BufferTooSmall { available: len }),
            "len {len}"
        );
    }
    let mut buf = vec![0u8; need];
    assert_eq!(encode(&rec, &mut buf), Ok(need));
}

#[test]
fn wrong_version_is_refused_with_the_version() {
    for version in [0u8, 2, 7, 255] {
        let mut bytes = encoded(&pb11());
        bytes[0] = version;
        reseal(&mut bytes);
        let err = decode(&bytes).unwrap_err();
        assert_eq!(
            err,
            DecodeError::UnsupportedVersion {
                version,
                crc_ok: true
            }
        );
        let msg = err.to_string();
        assert!(
            msg.contains(&format!("unsupported record version {version}")),
            "{msg}"
        );
        assert!(!msg.contains("corrupted"), "{msg}");
    }
    assert_eq!(RECORD_VERSION, 1);
}

#[test]
fn every_truncation_is_caught() {
    let bytes = encoded(&pb11());
    for len in 0..bytes.len() {
        assert!(
            decode(&bytes[..len]).is_err(),
            "truncated to {len} bytes decoded"
        );
    }
}

#[test]
fn trailing_payload_bytes_are_refused_with_offset() {
    let mut bytes = encoded(&pb11());
    let n = bytes.len() - 4;
    bytes.insert(n, 0xAA);
    reseal(&mut bytes);
    let err = decode(&bytes).unwrap_err();
    assert_eq!(
        err,
        DecodeError::TrailingBytes {
            offset: n,
            count: 1
        }
    );
    assert!(err.to_string().contains(&format!("byte {n}")), "{err}");
}

#[test]
fn malformed_payload_names_an_offset() {
    let mut bytes = encoded(&pb11());
    // Byte 1.. are the identity varints; the name length follows them (here at 1 + 6 = 7).
    assert_eq!(bytes[7], 5);
    bytes[7] = 17; // longer than NAME_LEN
    reseal(&mut bytes);
    match decode(&bytes).unwrap_err() {
        DecodeError::Malformed { offset, .. } => {
            assert!((7..=25).contains(&offset), "offset {offset}")
        }
        other => panic!("{other:?}"),
    }
    let mut bytes = encoded(&pb11());
    bytes[13] = 9; // ModuleBody discriminant: only 0..=2 exist
    reseal(&mut bytes);
    let err = decode(&bytes).unwrap_err();
    assert!(
        matches!(err, DecodeError::Malformed { offset: 14, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("at byte 14"), "{err}");
}

#[test]
fn every_single_bit_flip_is_caught() {
    let link = ModuleRecord {
        identity: Identity {
            vendor_id: 0x0A1D,
            product_code: 2,
            revision: 1,
            serial: 1007,
        },
        name: ModuleName::try_from("L1").unwrap(),
        body: ModuleBody::Link(LinkModule {
            a: 0.35,
            alpha: core::f32::consts::PI,
            ..Default::default()
        }),
    };
    for rec in [pb11(), link] {
        let bytes = encoded(&rec);
        for bit in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            assert!(
                decode(&b).is_err(),
                "flip of bit {bit} of {} not caught",
                rec.name
            );
        }
    }
}

fn arb_f32() -> impl Strategy<Value = f32> {
    prop_oneof![any::<f32>(), -10.0f32..10.0]
}

fn arb_mass() -> impl Strategy<Value = MassProperties> {
    (
        arb_f32(),
        [arb_f32(), arb_f32(), arb_f32()],
        [
            arb_f32(),
            arb_f32(),
            arb_f32(),
            arb_f32(),
            arb_f32(),
            arb_f32(),
        ],
    )
        .prop_map(|(mass, com, i)| MassProperties {
            mass,
            com,
            inertia: Inertia {
                xx: i[0],
                yy: i[1],
                zz: i[2],
                xy: i[3],
                xz: i[4],
                yz: i[5],
            },
        })
}

fn arb_link() -> impl Strategy<Value = LinkModule> {
    (
        arb_f32(),
        arb_f32(),
        arb_f32(),
        arb_f32(),
        arb_f32(),
        arb_f32(),
        arb_mass(),
    )
        .prop_map(|(a, alpha, p, n, delta_in, delta_out, mass)| LinkModule {
            a,
            alpha,
            p,
            n,
            delta_in,
            delta_out,
            mass,
        })
}

fn arb_record() -> impl Strategy<Value = ModuleRecord> {
    (
        any::<[u32; 4]>(),
        "[ -~]{0,16}",
        arb_link(),
        any::<bool>(),
        proptest::collection::vec(arb_f32(), 12),
    )
        .prop_map(|(id, name, link, ee, j)| {
            let joint = JointData {
                joint_type: if ee {
                    JointType::Prismatic
                } else {
                    JointType::Revolute
                },
                delta: j[0],
                lower_limit: j[1],
                upper_limit: j[2],
                velocity_limit: j[3],
                torque_limit: j[4],
                current_limit: j[5],
                rotor_inertia: j[6],
                gear_ratio: j[7],
                viscous_friction: j[8],
                coulomb_friction: j[9],
                torque_constant: j[10],
                rated_torque: j[11],
            };
            let part = Part {
                kinematics: PartKinematics {
                    a: link.a,
                    alpha: link.alpha,
                    p: link.p,
                    n: link.n,
                    delta: link.delta_in,
                },
                mass: link.mass,
            };
            let body = match id[0] % 3 {
                0 => ModuleBody::Joint(JointModule {
                    proximal: part,
                    joint,
                    distal: part,
                }),
                1 => ModuleBody::Link(link),
                _ => ModuleBody::EndEffector(link),
            };
            ModuleRecord {
                identity: Identity {
                    vendor_id: id[0],
                    product_code: id[1],
                    revision: id[2],
                    serial: id[3],
                },
                name: ModuleName::try_from(name.as_str()).unwrap(),
                body,
            }
        })
}

/// Bit-exact comparison (NaN payloads included), since `PartialEq` on f32 says NaN ≠ NaN.
fn same_bits(a: &ModuleRecord, b: &ModuleRecord) -> bool {
    postcard::to_allocvec(a).unwrap() == postcard::to_allocvec(b).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let _ = decode(&bytes);
    }

    #[test]
    fn decoding_resealed_garbage_never_panics(mut bytes in proptest::collection::vec(any::<u8>(), 5..260)) {
        // Valid version and CRC, arbitrary payload: exercises the postcard layer, not just the CRC.
        bytes[0] = RECORD_VERSION;
        reseal(&mut bytes);
        if let Ok(rec) = decode(&bytes) {
            // Whatever decodes must re-encode to the same bytes.
            prop_assert_eq!(encoded(&rec), bytes);
        }
    }

    #[test]
    fn any_record_round_trips(rec in arb_record()) {
        let bytes = encoded(&rec);
        prop_assert!(bytes.len() <= MAX_ENCODED_LEN);
        let back = decode(&bytes).unwrap();
        prop_assert!(same_bits(&rec, &back));
    }

    #[test]
    fn random_bit_flips_of_any_record_are_caught(rec in arb_record(), bit in any::<usize>()) {
        let mut bytes = encoded(&rec);
        let bit = bit % (bytes.len() * 8);
        bytes[bit / 8] ^= 1 << (bit % 8);
        prop_assert!(decode(&bytes).is_err());
    }
}
