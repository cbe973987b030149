//! `modrob sim --trace` writes a candump log that the trace parser reads back, and `modrob eds`
//! prints the EDS of the firmware's object dictionary with the module's identity.

use std::process::Command;

fn modrob() -> Command {
    Command::new(env!("CARGO_BIN_EXE_modrob_for_tests"))
}

#[test]
fn sim_trace_is_a_candump_log_of_the_boot_ups() {
    let path = std::env::temp_dir().join(format!("modrob-sim-trace-{}.log", std::process::id()));
    let out = modrob()
        .args(["sim", "--modules"])
        .arg(tests::lwa4p_path())
        .args([
            "--assembly",
            "I",
            "--node-ids",
            "stored",
            "--duration",
            "0.05",
            "--no-plant",
            "--trace",
        ])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&path).unwrap();
    let log = sim::trace::parse_log(&text).unwrap();
    let ids: Vec<u32> = log.iter().map(|e| e.frame.raw_id()).collect();
    assert_eq!(ids, (0x701..=0x709).collect::<Vec<u32>>(), "{text}");
    assert!(
        log.iter()
            .all(|e| e.channel == "can0" && e.frame.payload() == [0])
    );
    assert!(
        text.lines().next().unwrap().ends_with(" can0 701#00"),
        "{text}"
    );
    let _ = std::fs::remove_file(&path);
}

#[test]
fn eds_names_the_module_and_describes_the_record_domain() {
    let out = modrob()
        .args(["eds", "--modules"])
        .arg(tests::lwa4p_path())
        .args(["--module", "PB2.1"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let eds = String::from_utf8(out.stdout).unwrap();
    let section = |name: &str| -> Vec<String> {
        let head = format!("[{name}]");
        eds.split("\r\n\r\n")
            .find(|s| s.starts_with(&head))
            .unwrap_or_else(|| panic!("no {head}"))
            .lines()
            .map(str::to_string)
            .collect()
    };
    assert!(section("2000").contains(&"DataType=0x000F".to_string()));
    assert!(section("2000").contains(&"AccessType=rw".to_string()));
    assert!(section("1018").contains(&"ParameterName=Identity".to_string()));
    assert!(section("DeviceInfo").contains(&"VendorNumber=0xA1D".to_string()));
    assert!(
        section("FileInfo")
            .iter()
            .any(|l| l.contains("serial 1003"))
    );
    // Every object of the firmware's table is in the EDS (PB2.1 is a joint: the drive table).
    for o in firmware::od::OBJECTS {
        let name = if o.sub == 0
            && !firmware::od::OBJECTS
                .iter()
                .any(|p| p.index == o.index && p.sub > 0)
        {
            format!("{:04X}", o.index)
        } else {
            format!("{:04X}sub{:X}", o.index, o.sub)
        };
        assert!(
            section(&name).contains(&format!("ParameterName={}", o.name)),
            "{name}"
        );
    }
    let bad = modrob()
        .args(["eds", "--modules"])
        .arg(tests::lwa4p_path())
        .args(["--module", "NOPE"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no module named \"NOPE\""));
    // A link module is no CiA 402 drive: device type 0 (no profile), no object 0x6000..0x9FFF,
    // no PDOs; a joint has supported drive modes 0x6502 = bit 9 (cyclic synchronous torque).
    let link = modrob()
        .args(["eds", "--modules"])
        .arg(tests::lwa4p_path())
        .args(["--module", "L1"])
        .output()
        .unwrap();
    assert!(link.status.success());
    let link = String::from_utf8(link.stdout).unwrap();
    let device_type = link
        .split("\r\n\r\n")
        .find(|s| s.starts_with("[1000]"))
        .unwrap();
    assert!(
        device_type.contains("DefaultValue=0x0\r\n"),
        "{device_type}"
    );
    for l in link.lines() {
        if let Some(index) = l.strip_prefix('[').and_then(|r| r.get(..4)) {
            let i = u16::from_str_radix(index, 16).unwrap_or(0);
            assert!(!(0x6000..=0x9FFF).contains(&i), "link EDS lists {l}");
            assert!(!(0x1400..=0x1BFF).contains(&i), "link EDS lists {l}");
        }
    }
    assert!(link.contains("NrOfRXPDO=0\r\n") && link.contains("NrOfTXPDO=0\r\n"));
    assert!(section("6502").contains(&"DefaultValue=0x200".to_string()));
    assert!(section("1000").contains(&"DefaultValue=0x20192".to_string()));
    assert!(section("1014").contains(&"DefaultValue=$NODEID+0x80".to_string()));
}

/// `modrob commission --known FILE#ASSEMBLY`: a different arm is commissioned and the difference
/// is a note (on stderr with `--json`, whose object stays `{"modules","model","timing"}`); an
/// unknown assembly name is refused naming the ones there are.
#[test]
fn commission_known_assembly_reports_differences_and_refuses_unknown_names() {
    let file = tests::lwa4p_path().display().to_string();
    let bus = format!("sim:{file}#II");
    let out = modrob()
        .args(["commission", "--bus", &bus, "--known", &format!("{file}#I")])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains(
            "note: differs from --known: position 9: assembly I has EE (serial 1009), nothing found"
        ),
        "{stdout}"
    );
    let out = modrob()
        .args([
            "commission",
            "--json",
            "--bus",
            &bus,
            "--known",
            &format!("{file}#I"),
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j.as_object().unwrap().len(), 3, "{j}");
    assert_eq!(j["modules"].as_array().unwrap().len(), 8);
    assert!(String::from_utf8_lossy(&out.stderr).contains("differs from --known: position 9"));
    let out = modrob()
        .args([
            "commission",
            "--bus",
            &bus,
            "--known",
            &format!("{file}#IV"),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("no assembly 'IV'") && stderr.contains("assemblies: I, II, III"),
        "{stderr}"
    );
}
