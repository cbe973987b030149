//! python-can (the de-facto Python CAN library) against our socketcand server and our candump
//! logs: runs `tests/py/test_socketcand.py`. Skips with a message only if python-can can neither
//! be imported nor installed with pip.

#[path = "support/echo_node.rs"]
mod echo_node;

use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use protocol::time::Duration;
use sim::bus::NodeConfig;
use sim::socketcand::{RealtimeOptions, SocketcandServer, serve_realtime};
use sim::trace::CandumpWriter;
use sim::world::SimBusClient;

fn script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/py/test_socketcand.py")
}

fn python_can_available() -> bool {
    let import = || {
        Command::new("python3")
            .args(["-c", "import can"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if import() {
        return true;
    }
    let _ = Command::new("python3")
        .args(["-m", "pip", "install", "--quiet", "python-can"])
        .status();
    import()
}

#[test]
fn python_can_talks_through_the_server_and_reads_our_candump_log() {
    if !python_can_available() {
        eprintln!("SKIPPED: python-can is not importable and `pip install python-can` failed");
        return;
    }
    let w = echo_node::world_with_node5(21);
    w.bus().borrow_mut().enable_trace();
    let mut client = SimBusClient::attach(w, NodeConfig::named("socketcand"));
    let server = SocketcandServer::bind("127.0.0.1:0", "can0").unwrap();
    let port = server.local_addr().port();
    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let py = std::thread::spawn(move || {
        let out = Command::new("python3")
            .arg(script())
            .args(["live", "127.0.0.1", &port.to_string()])
            .output();
        st.store(true, Ordering::Relaxed);
        out.unwrap()
    });
    serve_realtime(
        &mut client,
        &server,
        &RealtimeOptions {
            duration: Some(Duration::from_secs(30)),
            stop: Some(stop),
        },
    );
    let out = py.join().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.trim_end().ends_with("OK"),
        "python live test failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The bus trace of that run, as a candump log, read back by python-can.
    let trace = client.world().bus().borrow_mut().take_trace();
    assert!(trace.len() >= 4, "{} frames", trace.len());
    let path = std::env::temp_dir().join(format!("modrob-bus-python-{}.log", std::process::id()));
    let mut wr = CandumpWriter::new(std::fs::File::create(&path).unwrap(), "can0");
    for t in &trace {
        wr.write(t.time, &t.frame).unwrap();
    }
    wr.flush().unwrap();
    drop(wr);
    let out = Command::new("python3")
        .arg(script())
        .args(["log", path.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = stdout.lines().next().unwrap();
    let rows: Vec<serde_like::Row> = serde_like::parse(json);
    assert_eq!(rows.len(), trace.len());
    for (r, t) in rows.iter().zip(&trace) {
        let hex: String = t
            .frame
            .payload()
            .iter()
            .map(|b| format!("{b:02X}"))
            .collect();
        assert_eq!(
            (r.us, r.id, r.ext, r.channel.as_str(), r.data.as_str()),
            (
                t.time.as_micros(),
                t.frame.raw_id(),
                embedded_can::Frame::is_extended(&t.frame),
                "can0",
                hex.as_str()
            )
        );
    }
    let _ = std::fs::remove_file(&path);
}

/// A parser for the script's fixed JSON shape `[[us, id, ext, "chan", "HEX"], …]` (sim has no
/// JSON dependency; the shape is simple and fully checked).
mod serde_like {
    pub struct Row {
        pub us: u64,
        pub id: u32,
        pub ext: bool,
        pub channel: String,
        pub data: String,
    }

    pub fn parse(s: &str) -> Vec<Row> {
        let s = s.trim();
        let inner = &s[1..s.len() - 1];
        if inner.trim().is_empty() {
            return Vec::new();
        }
        inner
            .split("], [")
            .map(|row| {
                let row = row.trim_matches(|c| c == '[' || c == ']');
                let f: Vec<&str> = row.split(", ").collect();
                assert_eq!(f.len(), 5, "row {row}");
                Row {
                    us: f[0].parse().unwrap(),
                    id: f[1].parse().unwrap(),
                    ext: f[2] == "true",
                    channel: f[3].trim_matches('"').to_string(),
                    data: f[4].trim_matches('"').to_string(),
                }
            })
            .collect()
    }
}
