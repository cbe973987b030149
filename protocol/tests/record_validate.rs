//! Validation rules of module records: each rule has a failing case; physical-consistency cases
//! are worked out by hand in the comments.

use protocol::record::{
    Identity, Inertia, JointData, JointModule, JointType, LinkModule, MassProperties, ModuleBody,
    ModuleName, ModuleRecord, Part, PartKinematics, Reason, ValidationError, validate,
    validate_each,
};

fn joint_record() -> ModuleRecord {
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
                lower_limit: -3.0,
                upper_limit: 3.0,
                velocity_limit: 1.5,
                torque_limit: 48.0,
                current_limit: 7.0,
                rotor_inertia: 2.7e-5,
                gear_ratio: 160.0,
                viscous_friction: 14.79,
                coulomb_friction: 7.95,
                torque_constant: 0.0429,
                rated_torque: 48.0,
            },
            distal: Part {
                kinematics: PartKinematics {
                    a: 0.0,
                    alpha: -1.5,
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

fn link_record(mass: MassProperties) -> ModuleRecord {
    ModuleRecord {
        identity: Identity {
            vendor_id: 0x0A1D,
            product_code: 2,
            revision: 1,
            serial: 1007,
        },
        name: ModuleName::try_from("L1").unwrap(),
        body: ModuleBody::Link(LinkModule {
            a: 0.35,
            mass,
            ..Default::default()
        }),
    }
}

fn joint_mut(rec: &mut ModuleRecord) -> &mut JointModule {
    match &mut rec.body {
        ModuleBody::Joint(j) => j,
        _ => unreachable!(),
    }
}

fn diag(xx: f32, yy: f32, zz: f32) -> Inertia {
    Inertia {
        xx,
        yy,
        zz,
        ..Default::default()
    }
}

fn all_errors(rec: &ModuleRecord) -> Vec<ValidationError> {
    let mut v = Vec::new();
    validate_each(rec, |e| v.push(e));
    v
}

/// Exactly one error, on `field`; returns its reason.
fn single(rec: &ModuleRecord, field: &str) -> Reason {
    let errs = all_errors(rec);
    assert_eq!(errs.len(), 1, "{errs:?}");
    assert_eq!(errs[0].field, field, "{errs:?}");
    // `validate` returns the first of them (compared as text: NaN ≠ NaN under `PartialEq`).
    assert_eq!(validate(rec).unwrap_err().to_string(), errs[0].to_string());
    errs[0].reason
}

#[test]
fn the_base_records_are_valid() {
    assert_eq!(validate(&joint_record()), Ok(()));
    assert_eq!(validate(&link_record(MassProperties::default())), Ok(()));
}

#[test]
fn message_names_module_serial_and_field() {
    let mut rec = joint_record();
    joint_mut(&mut rec).distal.mass.mass = -1.0;
    let msg = validate(&rec).unwrap_err().to_string();
    assert!(
        msg.starts_with("module PB1.1 (serial 1001): distal.mass: "),
        "{msg}"
    );
    assert!(msg.contains("-1"), "{msg}");
}

#[test]
fn non_finite_numbers_are_refused() {
    type Setter = fn(&mut JointModule, f32);
    let cases: &[(&str, Setter)] = &[
        ("proximal.a", |j, v| j.proximal.kinematics.a = v),
        ("proximal.alpha", |j, v| j.proximal.kinematics.alpha = v),
        ("distal.p", |j, v| j.distal.kinematics.p = v),
        ("distal.n", |j, v| j.distal.kinematics.n = v),
        ("distal.delta", |j, v| j.distal.kinematics.delta = v),
        ("distal.mass", |j, v| j.distal.mass.mass = v),
        ("distal.com", |j, v| j.distal.mass.com[2] = v),
        ("distal.inertia", |j, v| j.distal.mass.inertia.yz = v),
        ("joint.delta", |j, v| j.joint.delta = v),
        ("joint.lower_limit", |j, v| j.joint.lower_limit = v),
        ("joint.upper_limit", |j, v| j.joint.upper_limit = v),
        ("joint.velocity_limit", |j, v| j.joint.velocity_limit = v),
        ("joint.rotor_inertia", |j, v| j.joint.rotor_inertia = v),
        ("joint.gear_ratio", |j, v| j.joint.gear_ratio = v),
        ("joint.viscous_friction", |j, v| {
            j.joint.viscous_friction = v
        }),
        ("joint.torque_constant", |j, v| j.joint.torque_constant = v),
        ("joint.rated_torque", |j, v| j.joint.rated_torque = v),
    ];
    for (field, set) in cases {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut rec = joint_record();
            set(joint_mut(&mut rec), bad);
            let reason = single(&rec, field);
            assert!(
                matches!(reason, Reason::NotFinite { .. }),
                "{field}: {reason:?}"
            );
        }
    }
    let mut rec = link_record(MassProperties::default());
    if let ModuleBody::Link(l) = &mut rec.body {
        l.delta_out = f32::NAN;
    }
    assert!(matches!(
        single(&rec, "link.delta_out"),
        Reason::NotFinite { .. }
    ));
}

#[test]
fn negative_values_are_refused() {
    type Setter = fn(&mut JointModule);
    let cases: &[(&str, Setter)] = &[
        ("distal.mass", |j| j.distal.mass.mass = -3.9),
        ("joint.rotor_inertia", |j| j.joint.rotor_inertia = -1e-6),
        ("joint.viscous_friction", |j| {
            j.joint.viscous_friction = -0.1
        }),
        ("joint.coulomb_friction", |j| {
            j.joint.coulomb_friction = -0.1
        }),
    ];
    for (field, set) in cases {
        let mut rec = joint_record();
        set(joint_mut(&mut rec));
        assert!(
            matches!(single(&rec, field), Reason::Negative { .. }),
            "{field}"
        );
    }
    // Zero is allowed for these.
    let mut rec = joint_record();
    let j = joint_mut(&mut rec);
    j.joint.rotor_inertia = 0.0;
    j.joint.viscous_friction = 0.0;
    j.joint.coulomb_friction = 0.0;
    assert_eq!(validate(&rec), Ok(()));
}

#[test]
fn non_positive_values_are_refused() {
    type Setter = fn(&mut JointModule, f32);
    let cases: &[(&str, Setter)] = &[
        ("joint.velocity_limit", |j, v| j.joint.velocity_limit = v),
        ("joint.torque_limit", |j, v| j.joint.torque_limit = v),
        ("joint.current_limit", |j, v| j.joint.current_limit = v),
        ("joint.gear_ratio", |j, v| j.joint.gear_ratio = v),
        ("joint.torque_constant", |j, v| j.joint.torque_constant = v),
        ("joint.rated_torque", |j, v| j.joint.rated_torque = v),
    ];
    for (field, set) in cases {
        for bad in [0.0, -1.0] {
            let mut rec = joint_record();
            set(joint_mut(&mut rec), bad);
            assert!(
                matches!(single(&rec, field), Reason::NotPositive { .. }),
                "{field} = {bad}"
            );
        }
    }
}

#[test]
fn limits_must_be_ordered() {
    for (lo, hi) in [(1.0, 1.0), (2.0, -2.0)] {
        let mut rec = joint_record();
        let j = joint_mut(&mut rec);
        j.joint.lower_limit = lo;
        j.joint.upper_limit = hi;
        assert_eq!(
            single(&rec, "joint.upper_limit"),
            Reason::LimitsNotOrdered {
                lower: lo,
                upper: hi
            }
        );
    }
}

#[test]
fn empty_name_is_refused() {
    let mut rec = joint_record();
    rec.name = ModuleName::new();
    assert_eq!(single(&rec, "name"), Reason::EmptyName);
}

#[test]
fn massless_part_must_have_zero_inertia_any_com() {
    let rec = link_record(MassProperties {
        mass: 0.0,
        com: [5.0, -3.0, 1.0],
        inertia: Inertia::default(),
    });
    assert_eq!(validate(&rec), Ok(()));
    let rec = link_record(MassProperties {
        mass: 0.0,
        com: [0.0; 3],
        inertia: diag(0.0, 1e-6, 0.0),
    });
    assert_eq!(single(&rec, "link.inertia"), Reason::InertiaWithoutMass);
}

#[test]
fn point_mass_off_origin_is_valid_and_steiner_is_applied() {
    // m = 2 kg at c = (0.1, 0, 0): about the origin I_o = m(|c|²E − c cᵀ) = diag(0, 0.02, 0.02);
    // about the CoM it is zero — the boundary of consistency, accepted.
    let rec = link_record(MassProperties {
        mass: 2.0,
        com: [0.1, 0.0, 0.0],
        inertia: diag(0.0, 0.02, 0.02),
    });
    assert_eq!(validate(&rec), Ok(()));
    // The same tensor with the mass at the origin: I_c = diag(0, 0.02, 0.02) is still consistent
    // (a thin rod along x, 0.02 ≤ 0 + 0.02).
    let rec = link_record(MassProperties {
        mass: 2.0,
        com: [0.0; 3],
        inertia: diag(0.0, 0.02, 0.02),
    });
    assert_eq!(validate(&rec), Ok(()));
}

#[test]
fn point_mass_in_f32_with_rounding_is_accepted() {
    // Generic CoM, I_o = m(|c|²E − c cᵀ) rounded to f32: I_c is zero up to f32 rounding.
    let (m, c) = (3.9f32, [0.018f32, -0.082, 0.05]);
    let c2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
    let inertia = Inertia {
        xx: m * (c2 - c[0] * c[0]),
        yy: m * (c2 - c[1] * c[1]),
        zz: m * (c2 - c[2] * c[2]),
        xy: -m * c[0] * c[1],
        xz: -m * c[0] * c[2],
        yz: -m * c[1] * c[2],
    };
    assert_eq!(
        validate(&link_record(MassProperties {
            mass: m,
            com: c,
            inertia
        })),
        Ok(())
    );
}

#[test]
fn inertia_valid_about_origin_but_not_about_com_is_refused() {
    // I_o = diag(0.02, 0.02, 0.02) is a fine tensor by itself, but with m = 3 kg at c = (0, 0, 0.1):
    // I_c = I_o − 3·(0.01·E − diag(0, 0, 0.01)) = diag(−0.01, −0.01, 0.02): not positive semidefinite.
    let rec = link_record(MassProperties {
        mass: 3.0,
        com: [0.0, 0.0, 0.1],
        inertia: diag(0.02, 0.02, 0.02),
    });
    match single(&rec, "link.inertia") {
        Reason::NotPositiveSemidefinite {
            principal_moments: l,
        } => {
            for (got, want) in l.iter().zip([-0.01, -0.01, 0.02]) {
                assert!((got - want).abs() < 1e-7, "{l:?}");
            }
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn indefinite_products_of_inertia_are_refused() {
    // [[1, 2, 0], [2, 1, 0], [0, 0, 1]] has eigenvalues −1, 1, 3.
    let inertia = Inertia {
        xx: 1.0,
        yy: 1.0,
        zz: 1.0,
        xy: 2.0,
        xz: 0.0,
        yz: 0.0,
    };
    let rec = link_record(MassProperties {
        mass: 1.0,
        com: [0.0; 3],
        inertia,
    });
    match single(&rec, "link.inertia") {
        Reason::NotPositiveSemidefinite {
            principal_moments: l,
        } => {
            for (got, want) in l.iter().zip([-1.0, 1.0, 3.0]) {
                assert!((got - want).abs() < 1e-9, "{l:?}");
            }
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn triangle_inequality_is_enforced() {
    // diag(1, 1, 3): positive definite, but 3 > 1 + 1 — no mass distribution has these moments.
    let rec = link_record(MassProperties {
        mass: 1.0,
        com: [0.0; 3],
        inertia: diag(1.0, 1.0, 3.0),
    });
    assert!(matches!(
        single(&rec, "link.inertia"),
        Reason::TriangleInequality { .. }
    ));
    // diag(1, 1, 2) is a thin disc: the boundary, accepted.
    let rec = link_record(MassProperties {
        mass: 1.0,
        com: [0.0; 3],
        inertia: diag(1.0, 1.0, 2.0),
    });
    assert_eq!(validate(&rec), Ok(()));
    // Just beyond the tolerance (1e-5 of the scale tr = 4): refused.
    let rec = link_record(MassProperties {
        mass: 1.0,
        com: [0.0; 3],
        inertia: diag(1.0, 1.0, 2.001),
    });
    assert!(matches!(
        single(&rec, "link.inertia"),
        Reason::TriangleInequality { .. }
    ));
}

#[test]
fn validate_each_reports_every_problem_in_field_order() {
    let mut rec = joint_record();
    rec.name = ModuleName::new();
    let j = joint_mut(&mut rec);
    j.proximal.mass.mass = -1.0;
    j.joint.gear_ratio = 0.0;
    j.distal.mass.inertia.xx = 0.001; // I_c xx = 0.001 − 3.9·0.007048 < 0
    let fields: Vec<&str> = all_errors(&rec).iter().map(|e| e.field).collect();
    assert_eq!(
        fields,
        [
            "name",
            "proximal.mass",
            "joint.gear_ratio",
            "distal.inertia"
        ]
    );
}

// ---------------------------------------------------------------------------------------------
// Issue 13 item 5: plausible ranges; item 9: printable names.

use protocol::record::{Plausibility, printable, validate_within};

fn link_mut(rec: &mut ModuleRecord) -> &mut LinkModule {
    match &mut rec.body {
        ModuleBody::Link(l) => l,
        _ => panic!("not a link record"),
    }
}

/// A link of 2 kg with its CoM on the origin and a valid inertia.
fn plain_link() -> ModuleRecord {
    link_record(MassProperties {
        mass: 2.0,
        com: [0.0; 3],
        inertia: diag(0.01, 0.01, 0.01),
    })
}

#[test]
fn finite_but_absurd_lengths_are_refused_naming_serial_and_field() {
    // The case: a = 3e38 is finite, so it passed before.
    for (field, set) in [
        ("link.a", (|l, v| l.a = v) as fn(&mut LinkModule, f32)),
        ("link.p", |l, v| l.p = v),
        ("link.n", |l, v| l.n = v),
    ] {
        for bad in [3e38f32, -3e38, 20.0, -10.5] {
            let mut rec = plain_link();
            set(link_mut(&mut rec), bad);
            let e = validate(&rec).unwrap_err();
            assert_eq!(e.field, field, "{bad}");
            assert_eq!(e.serial, rec.identity.serial);
            assert!(
                matches!(e.reason, Reason::Implausible { max, .. } if max == 10.0),
                "{field} = {bad}: {e}"
            );
            let msg = e.to_string();
            assert!(
                msg.contains(field) && msg.contains("plausible range"),
                "{msg}"
            );
        }
    }
    // 10 m exactly is still plausible.
    let mut rec = plain_link();
    link_mut(&mut rec).a = 10.0;
    assert_eq!(validate(&rec), Ok(()));
}

#[test]
fn absurd_masses_coms_and_inertias_are_refused() {
    let mut rec = plain_link();
    link_mut(&mut rec).mass.mass = 5000.0;
    link_mut(&mut rec).mass.inertia = diag(25.0, 25.0, 25.0);
    let e = validate(&rec).unwrap_err();
    assert_eq!(e.field, "link.mass", "{e}");
    assert!(
        matches!(e.reason, Reason::Implausible { max, .. } if max == 1000.0),
        "{e}"
    );

    let mut rec = plain_link();
    link_mut(&mut rec).mass.com = [0.0, 3e38, 0.0];
    assert_eq!(validate(&rec).unwrap_err().field, "link.com");

    // 1e30 kg*m^2 about the origin of a 2 kg part: beyond 4 m_max L_max^2 = 4e5.
    let mut rec = plain_link();
    link_mut(&mut rec).mass.inertia = diag(1e30, 1e30, 1e30);
    let e = validate(&rec).unwrap_err();
    assert_eq!(e.field, "link.inertia", "{e}");
    assert!(matches!(e.reason, Reason::Implausible { .. }), "{e}");

    // A joint's distal part of 5000 kg.
    let mut rec = joint_record();
    joint_mut(&mut rec).distal.mass.mass = 5000.0;
    assert_eq!(validate(&rec).unwrap_err().field, "distal.mass");
}

#[test]
fn absurd_joint_data_is_refused() {
    type Setter = fn(&mut JointModule);
    let cases: [(&str, Setter); 8] = [
        ("joint.gear_ratio", |j| j.joint.gear_ratio = 1e6),
        ("joint.rotor_inertia", |j| j.joint.rotor_inertia = 1e3),
        ("joint.viscous_friction", |j| j.joint.viscous_friction = 1e9),
        ("joint.coulomb_friction", |j| j.joint.coulomb_friction = 1e9),
        ("joint.torque_constant", |j| j.joint.torque_constant = 1e4),
        ("joint.velocity_limit", |j| j.joint.velocity_limit = 1e6),
        ("joint.upper_limit", |j| j.joint.upper_limit = 1e30),
        ("distal.alpha", |j| j.distal.kinematics.alpha = 1e30),
    ];
    for (field, set) in cases {
        let mut rec = joint_record();
        set(joint_mut(&mut rec));
        let e = validate(&rec).unwrap_err();
        assert_eq!(e.field, field, "{e}");
        assert!(matches!(e.reason, Reason::Implausible { .. }), "{e}");
    }
    // A prismatic joint's limits are lengths: 20 m of travel is refused.
    let mut rec = joint_record();
    joint_mut(&mut rec).joint.joint_type = JointType::Prismatic;
    joint_mut(&mut rec).joint.lower_limit = -0.5;
    joint_mut(&mut rec).joint.upper_limit = 20.0;
    assert_eq!(validate(&rec).unwrap_err().field, "joint.upper_limit");
}

#[test]
fn tighter_bounds_refuse_more_wider_bounds_are_clamped_to_the_hard_ones() {
    let mut rec = plain_link();
    link_mut(&mut rec).a = 5.0;
    assert_eq!(validate(&rec), Ok(()));
    let tight = Plausibility {
        max_length_m: 2.0,
        max_mass_kg: 1.0,
    };
    let all: Vec<&'static str> = {
        let mut v = Vec::new();
        protocol::record::validate_each_within(&rec, &tight, |e| v.push(e.field));
        v
    };
    assert_eq!(all, ["link.a", "link.mass"]);
    // A wider bound than the hard one has no effect: 20 m stays refused.
    let wide = Plausibility {
        max_length_m: 1e9,
        max_mass_kg: 1e9,
    };
    link_mut(&mut rec).a = 20.0;
    assert_eq!(validate_within(&rec, &wide).unwrap_err().field, "link.a");
}

#[test]
fn names_with_control_characters_are_refused_with_the_byte_offset() {
    for (name, offset) in [
        ("PB\u{1b}[31m", 2),
        ("PB1\n.1", 3),
        ("\rX", 0),
        ("A\u{7f}", 1),
        ("é\u{9b}x", 2),
        ("ab\u{202e}cd", 2),
    ] {
        let mut rec = joint_record();
        rec.name = ModuleName::try_from(name).unwrap();
        let e = validate(&rec).unwrap_err();
        assert_eq!(e.field, "name", "{name:?}");
        match e.reason {
            Reason::NameNotPrintable { offset: o, .. } => assert_eq!(o, offset, "{name:?}"),
            other => panic!("{name:?}: {other:?}"),
        }
        // The message itself never carries the raw character.
        let msg = e.to_string();
        assert!(
            !msg.chars().any(|c| c.is_control() || c == '\u{202e}'),
            "{msg:?}"
        );
        assert!(msg.contains(&format!("byte offset {offset}")), "{msg}");
    }
    let mut rec = joint_record();
    rec.name = ModuleName::try_from("Gelenk-ä 1.1").unwrap();
    assert_eq!(validate(&rec), Ok(()));
}

#[test]
fn printable_escapes_control_characters() {
    assert_eq!(printable("PB1.1").to_string(), "PB1.1");
    assert_eq!(printable("a\u{1b}[2Jb").to_string(), "a\\u{1b}[2Jb");
    assert_eq!(printable("x\ny").to_string(), "x\\u{a}y");
    assert_eq!(printable("a\\b").to_string(), "a\\\\b");
}

#[test]
fn a_validated_record_is_built_only_from_a_valid_one() {
    use protocol::record::{Plausibility, ValidatedRecord};
    let v = ValidatedRecord::new(joint_record()).unwrap();
    assert_eq!(v.record(), &joint_record());
    assert_eq!(v.identity.serial, 1001);
    assert_eq!(v.bounds(), Plausibility::HARD);

    let mut bad = joint_record();
    joint_mut(&mut bad).joint.gear_ratio = f32::NAN;
    let e = ValidatedRecord::new(bad).unwrap_err();
    assert_eq!((e.serial, e.field), (1001, "joint.gear_ratio"));

    // PB1.1's distal part is 3.9 kg: fine within the hard 1000 kg, refused within 3 kg.
    let light = Plausibility {
        max_length_m: 10.0,
        max_mass_kg: 3.0,
    };
    let e = ValidatedRecord::within(joint_record(), &light).unwrap_err();
    assert_eq!((e.serial, e.field), (1001, "distal.mass"));
}

#[test]
fn a_validated_record_is_checked_again_only_against_tighter_bounds() {
    use protocol::record::{Plausibility, ValidatedRecord};
    let light = Plausibility {
        max_length_m: 10.0,
        max_mass_kg: 3.0,
    };
    let heavy = Plausibility {
        max_length_m: 10.0,
        max_mass_kg: 5.0,
    };
    // Validated within the hard bounds: a 3 kg bound is tighter, the 3.9 kg part fails it.
    let v = ValidatedRecord::new(joint_record()).unwrap();
    let e = v.check_within(&light).unwrap_err();
    assert_eq!((e.serial, e.field), (1001, "distal.mass"));
    assert!(v.check_within(&heavy).is_ok());
    // Validated within 5 kg: the hard bounds (wider) need no new check.
    let v = ValidatedRecord::within(joint_record(), &heavy).unwrap();
    assert_eq!(v.bounds(), heavy);
    assert!(v.check_within(&Plausibility::HARD).is_ok());
    // A bound wider than the hard one is the hard one.
    let wide = Plausibility {
        max_length_m: 1e9,
        max_mass_kg: 1e9,
    };
    assert!(Plausibility::HARD.implies(&wide) && wide.implies(&Plausibility::HARD));
    assert!(light.implies(&heavy) && !heavy.implies(&light));
}
