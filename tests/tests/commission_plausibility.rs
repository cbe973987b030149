//! Issue 13 items 5 and 9 on the simulated bus: a module that serves a record with a finite but
//! absurd value (`link.a = 3e38`, 5000 kg, 20 m) or a name with a control character is refused at
//! upload, naming node, serial and field; commissioning returns no model, so nothing can enable
//! torque from it. (Before the fix `link.a = 3e38` was commissioned and synthesized into a body
//! with inertia −6.7e46 kg·m² about its centre of mass.)

mod sim_common;

use modrob_canopen::commission::{CommissionError, CommissionOptions, commission};
use modrob_lab::sim_bus::SimBus;
use protocol::record::{ModuleBody, ModuleName, ModuleRecord, Reason};
use sim::assembly::{AssemblyOptions, FlashImage, SimAssembly};
use sim_common::{encoded, lwa4p};

/// Assembly I with module `k` serving `bad` (raw bytes in its flash, as a hostile module would).
fn refused(k: usize, bad: &ModuleRecord) -> (u8, u32, &'static str, Reason, String) {
    let recs = lwa4p("I");
    let mut asm = SimBus(
        SimAssembly::new(
            &recs,
            AssemblyOptions {
                images: vec![(k, FlashImage::Bytes(encoded(bad)))],
                ..AssemblyOptions::default()
            },
        )
        .unwrap(),
    );
    let e = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap_err();
    let msg = e.to_string();
    match e {
        CommissionError::Invalid {
            node,
            serial,
            error,
        } => (node, serial, error.field, error.reason, msg),
        other => panic!("expected Invalid, got: {other}"),
    }
}

fn l1(f: impl FnOnce(&mut protocol::record::LinkModule)) -> ModuleRecord {
    let mut rec = lwa4p("I")[2].clone();
    match &mut rec.body {
        ModuleBody::Link(l) => f(l),
        _ => panic!("module 3 of assembly I is the link L1"),
    }
    rec
}

#[test]
fn a_module_serving_absurd_but_finite_values_is_refused_naming_node_serial_and_field() {
    for (what, rec, field) in [
        ("a = 3e38", l1(|l| l.a = 3e38), "link.a"),
        ("p = 20 m", l1(|l| l.p = 20.0), "link.p"),
        (
            "5000 kg",
            l1(|l| {
                l.mass.mass = 5000.0;
                l.mass.com = [0.0; 3];
                l.mass.inertia = Default::default();
            }),
            "link.mass",
        ),
    ] {
        let (node, serial, f, reason, msg) = refused(2, &rec);
        assert_eq!((node, serial, f), (3, 1007, field), "{what}: {msg}");
        assert!(
            matches!(reason, Reason::Implausible { .. }),
            "{what}: {msg}"
        );
        assert!(
            msg.contains("serial 1007") && msg.contains(field),
            "{what}: {msg}"
        );
    }
}

#[test]
fn a_module_serving_a_name_with_escape_is_refused_and_the_message_is_escaped() {
    let mut rec = lwa4p("I")[2].clone();
    rec.name = ModuleName::try_from("L\u{1b}[2J1").unwrap();
    let (node, serial, field, reason, msg) = refused(2, &rec);
    assert_eq!((node, serial, field), (3, 1007, "name"), "{msg}");
    assert!(
        matches!(reason, Reason::NameNotPrintable { offset: 1, .. }),
        "{msg}"
    );
    assert!(!msg.contains('\u{1b}'), "raw ESC in {msg:?}");
    assert!(msg.contains("\\u{1b}"), "{msg}");
}
