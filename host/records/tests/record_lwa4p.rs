//! The bundled LWA-4P characterization: TOML → record → bytes → record, compared with the TOML values
//! read independently (generic `toml::Value`), and every corruption of every record is caught.

use std::path::PathBuf;

use modrob_records::characterization::{CharacterizationFile, DEFAULT_VELOCITY_LIMIT, round_trip};
use protocol::record::{self, JointType, MAX_ENCODED_LEN, ModuleBody, ModuleRecord, Part};

fn data_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data/modules/schunk-lwa4p.toml")
}

fn generic() -> toml::Table {
    std::fs::read_to_string(data_path())
        .unwrap()
        .parse()
        .unwrap()
}

fn num(t: &toml::Table, key: &str) -> f64 {
    match &t[key] {
        toml::Value::Float(f) => *f,
        toml::Value::Integer(i) => *i as f64,
        other => panic!("{key}: {other:?}"),
    }
}

/// `got` is the f32 nearest to `want` (relative error ≤ half an f32 ulp, 2⁻²⁴).
fn close(what: &str, got: f32, want: f64) {
    let err = (f64::from(got) - want).abs();
    assert!(
        err <= want.abs() * 2f64.powi(-24) + 1e-45,
        "{what}: record {got}, TOML {want}, error {err:e}"
    );
}

fn check_mass(sec: &str, t: &toml::Table, mass: &protocol::record::MassProperties) {
    close(&format!("{sec}.mass"), mass.mass, num(t, "mass"));
    let com = t["com"].as_array().unwrap();
    for (k, v) in com.iter().enumerate() {
        close(
            &format!("{sec}.com[{k}]"),
            mass.com[k],
            v.as_float().unwrap(),
        );
    }
    let m = mass.inertia.to_matrix();
    for (r, row) in t["inertia"].as_array().unwrap().iter().enumerate() {
        for (c, v) in row.as_array().unwrap().iter().enumerate() {
            close(
                &format!("{sec}.inertia[{r}][{c}]"),
                m[r][c],
                v.as_float().unwrap(),
            );
        }
    }
}

fn check_part(sec: &str, t: &toml::Table, p: &Part) {
    let k = &p.kinematics;
    for (key, got) in [
        ("a", k.a),
        ("alpha", k.alpha),
        ("p", k.p),
        ("n", k.n),
        ("delta", k.delta),
    ] {
        close(&format!("{sec}.{key}"), got, num(t, key));
    }
    check_mass(sec, t, &p.mass);
}

fn check_record(m: &toml::Table, rec: &ModuleRecord) {
    assert_eq!(rec.name.as_str(), m["name"].as_str().unwrap());
    assert_eq!(
        i64::from(rec.identity.serial),
        m["serial"].as_integer().unwrap()
    );
    match (&rec.body, m["kind"].as_str().unwrap()) {
        (ModuleBody::Joint(j), "joint") => {
            check_part("proximal", m["proximal"].as_table().unwrap(), &j.proximal);
            check_part("distal", m["distal"].as_table().unwrap(), &j.distal);
            let t = m["joint"].as_table().unwrap();
            let d = &j.joint;
            assert_eq!(t["type"].as_str().unwrap(), "revolute");
            assert_eq!(d.joint_type, JointType::Revolute);
            for (key, got) in [
                ("delta", d.delta),
                ("lower_limit", d.lower_limit),
                ("upper_limit", d.upper_limit),
                ("rotor_inertia", d.rotor_inertia),
                ("gear_ratio", d.gear_ratio),
                ("viscous_friction", d.viscous_friction),
                ("coulomb_friction", d.coulomb_friction),
                ("torque_constant", d.torque_constant),
                ("current_limit", d.current_limit),
            ] {
                close(&format!("joint.{key}"), got, num(t, key));
            }
            // Documented defaults: torque limit k_τ k_r c_max, rated torque = torque limit.
            let tau = num(t, "torque_constant") * num(t, "gear_ratio") * num(t, "current_limit");
            close("joint.torque_limit", d.torque_limit, tau);
            close("joint.rated_torque", d.rated_torque, tau);
            close(
                "joint.velocity_limit",
                d.velocity_limit,
                DEFAULT_VELOCITY_LIMIT,
            );
        }
        (ModuleBody::Link(l), "link") | (ModuleBody::EndEffector(l), "end_effector") => {
            let t = m["link"].as_table().unwrap();
            for (key, got) in [
                ("a", l.a),
                ("alpha", l.alpha),
                ("p", l.p),
                ("n", l.n),
                ("delta_in", l.delta_in),
                ("delta_out", l.delta_out),
            ] {
                close(&format!("link.{key}"), got, num(t, key));
            }
            check_mass("link", t, &l.mass);
        }
        (body, kind) => panic!("{}: kind {kind} but body {body:?}", rec.name),
    }
}

fn encoded(rec: &ModuleRecord) -> Vec<u8> {
    let mut buf = [0u8; MAX_ENCODED_LEN];
    let n = record::encode(rec, &mut buf).unwrap();
    buf[..n].to_vec()
}

#[test]
fn every_module_round_trips_to_the_toml_values() {
    let file = CharacterizationFile::load(&data_path()).unwrap();
    let table = generic();
    let modules = table["module"].as_array().unwrap();
    assert_eq!(modules.len(), 9);
    assert_eq!(file.modules().len(), 9);
    for m in modules {
        let m = m.as_table().unwrap();
        let name = m["name"].as_str().unwrap();
        let rec = file.module(name).unwrap();
        let back = record::decode(&encoded(rec)).unwrap();
        assert_eq!(&back, rec);
        check_record(m, &back);
    }
}

#[test]
fn assemblies_are_the_toml_lists_in_order() {
    let file = CharacterizationFile::load(&data_path()).unwrap();
    let table = generic();
    let names: Vec<&str> = file.assembly_names().collect();
    assert_eq!(names, ["I", "II", "III"]);
    for a in table["assembly"].as_array().unwrap() {
        let a = a.as_table().unwrap();
        let recs = file.assembly(a["name"].as_str().unwrap()).unwrap();
        let want: Vec<&str> = a["modules"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        let got: Vec<&str> = recs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(got, want);
        for r in &recs {
            assert_eq!(record::validate(r), Ok(()));
        }
    }
    let recs = modrob_records::characterization::load_assembly(&data_path(), "III").unwrap();
    assert_eq!(recs.len(), 5);
    let err = file.assembly("IV").unwrap_err().to_string();
    assert!(
        err.contains("\"IV\"") && err.contains("I, II, III"),
        "{err}"
    );
}

#[test]
fn every_bit_flip_and_truncation_of_every_record_is_caught() {
    let file = CharacterizationFile::load(&data_path()).unwrap();
    for m in file.modules() {
        let bytes = encoded(&m.record);
        assert_eq!(round_trip(&m.record).unwrap(), m.record);
        for bit in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            assert!(
                record::decode(&b).is_err(),
                "{}: flip of bit {bit} not caught",
                m.name
            );
        }
        for len in 0..bytes.len() {
            assert!(
                record::decode(&bytes[..len]).is_err(),
                "{}: truncation to {len} not caught",
                m.name
            );
        }
    }
}

#[test]
fn encoded_sizes_and_upload_time() {
    // Printed for the report (`cargo test -- --nocapture`); the sizes follow from the layout:
    // joint = 1 version + 6 identity varints + 6 name + 1 variant + 1 joint type + 42 f32 + 4 CRC.
    let file = CharacterizationFile::load(&data_path()).unwrap();
    for m in file.modules() {
        let len = encoded(&m.record).len();
        let frames = 2 + 2 * len.div_ceil(7);
        println!(
            "{:6} {:3} bytes, {} CAN frames, {:.2}..{:.2} ms at 1 Mbit/s",
            m.name,
            len,
            frames,
            frames as f64 * 111e-3,
            frames as f64 * 135e-3
        );
        let name_len = m.name.len();
        let expected = match m.record.body {
            ModuleBody::Joint(_) => 1 + 6 + 1 + name_len + 1 + 1 + 42 * 4 + 4,
            _ => 1 + 6 + 1 + name_len + 1 + 16 * 4 + 4,
        };
        assert_eq!(len, expected, "{}", m.name);
    }
    println!("MAX_ENCODED_LEN = {MAX_ENCODED_LEN}");
}

/// The bundled copy is the repository's file byte for byte, and the bundled name loads it
/// without touching the disk (from a directory where no such file exists).
#[test]
fn bundled_file_is_the_repository_file() {
    let on_disk = std::fs::read_to_string(data_path()).unwrap();
    assert_eq!(modrob_records::BUNDLED_LWA4P_TOML, on_disk);
    let bundled = modrob_records::default_modules();
    assert_eq!(bundled.display().to_string(), "<bundled schunk-lwa4p.toml>");
    assert!(!bundled.exists());
    let from_disk = CharacterizationFile::load(&data_path()).unwrap();
    let from_binary = CharacterizationFile::load(&bundled).unwrap();
    assert_eq!(from_binary.origin(), "<bundled schunk-lwa4p.toml>");
    let names = |f: &CharacterizationFile| -> Vec<String> {
        f.modules().iter().map(|m| m.name.clone()).collect()
    };
    assert_eq!(names(&from_binary), names(&from_disk));
    for asm in ["I", "II", "III"] {
        assert_eq!(
            from_binary.assembly(asm).unwrap(),
            from_disk.assembly(asm).unwrap(),
            "assembly {asm}"
        );
    }
}

/// An inertia given about the centre of mass where the file wants it about the frame origin is
/// refused with a hint saying so; a matrix that is not physical either way gets no such hint.
/// EE: m = 1.4 kg, c = (0, 0, 0.04) m, so m (|c|² E − c cᵀ) = diag(0.00224, 0.00224, 0) and the
/// file's I_o = diag(0.004, 0.0039, 0.0006) is I_c = diag(0.00176, 0.00166, 0.0006) about the CoM.
#[test]
fn inertia_about_the_centre_of_mass_gets_a_hint() {
    let text = std::fs::read_to_string(data_path()).unwrap();
    let file_i = "inertia = [[0.004, 0.0, 0.0], [0.0, 0.0039, 0.0], [0.0, 0.0, 0.0006]]";
    assert_eq!(text.matches(file_i).count(), 1, "the EE line is unique");
    let problems = |replacement: &str| -> Vec<String> {
        match CharacterizationFile::parse(&text.replace(file_i, replacement), "test.toml") {
            Ok(_) => panic!("{replacement}: accepted"),
            Err(e) => e.problems(),
        }
    };
    let about_com =
        problems("inertia = [[0.00176, 0.0, 0.0], [0.0, 0.00166, 0.0], [0.0, 0.0, 0.0006]]");
    assert_eq!(about_com.len(), 1, "{about_com:?}");
    assert!(
        about_com[0].contains("module EE (serial 1009): link.inertia"),
        "{about_com:?}"
    );
    assert!(
        about_com[0].contains("about the centre of mass: if that is"),
        "{about_com:?}"
    );
    let neither = problems("inertia = [[0.004, 0.0, 0.0], [0.0, 0.0039, 0.0], [0.0, 0.0, 0.009]]");
    assert_eq!(neither.len(), 1, "{neither:?}");
    assert!(
        neither[0].contains("link.inertia: not physically consistent"),
        "{neither:?}"
    );
    assert!(!neither[0].contains("Steiner"), "{neither:?}");
}
