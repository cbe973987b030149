//! `records_to_toml` (what `modrob record read` writes): the file it writes parses back to the
//! same records, byte for byte once encoded — for every module of the bundled file, and for
//! records whose values are awkward decimals (f32 values next to rounding boundaries).

use modrob_records::characterization::{CharacterizationFile, records_to_toml};
use protocol::record::{self, ModuleBody, ModuleRecord};

fn encoded(r: &ModuleRecord) -> Vec<u8> {
    let mut b = [0u8; record::MAX_ENCODED_LEN];
    let n = record::encode(r, &mut b).unwrap();
    b[..n].to_vec()
}

fn bundled() -> Vec<ModuleRecord> {
    let f = CharacterizationFile::parse(modrob_records::BUNDLED_LWA4P_TOML, "bundled").unwrap();
    f.modules().iter().map(|m| m.record.clone()).collect()
}

fn round_trip(recs: &[ModuleRecord]) {
    let text = records_to_toml(recs, "read from the bus\nline two").unwrap();
    assert!(
        text.starts_with("# read from the bus\n# line two\n"),
        "{text}"
    );
    let back = CharacterizationFile::parse(&text, "written").unwrap_or_else(|e| {
        panic!("{}\n{text}", e.problems().join("\n"));
    });
    assert_eq!(back.modules().len(), recs.len());
    for (a, b) in recs.iter().zip(back.modules()) {
        assert_eq!(encoded(a), encoded(&b.record), "module {}\n{text}", a.name);
    }
}

#[test]
fn every_bundled_module_round_trips_byte_for_byte() {
    round_trip(&bundled());
}

#[test]
fn awkward_f32_values_round_trip() {
    // Values one ulp beside short decimals: their shortest f32 text is long, and parsing it as
    // f64 first must still land on the same f32.
    let mut recs = bundled();
    let mut k = 1u32;
    for r in &mut recs {
        if let ModuleBody::Joint(j) = &mut r.body {
            for v in [
                &mut j.joint.viscous_friction,
                &mut j.joint.coulomb_friction,
                &mut j.distal.mass.mass,
                &mut j.distal.kinematics.p,
            ] {
                *v = f32::from_bits(v.to_bits().wrapping_add(k));
                k += 1;
            }
        }
    }
    round_trip(&recs);
}
