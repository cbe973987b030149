//! Bench: `protocol::master::Master` commissioning LWA-4P assemblies I/II/III on the simulated
//! 1 Mbit/s bus (the unchanged firmware, host knowing nothing, modules unconfigured at power-up)
//! against the lower bound of `protocol::master::bound` (issue 15).
//!
//! `cargo run --release -p tests --example master_commission`
//!
//! Printed per assembly and upload concurrency: virtual time from the NMT reset (handed to the
//! bus at t0 on an idle bus) to the end of the last record's last frame (the block upload's end
//! response, from the bus trace), frames on the bus in that time, the bound and the ratio; and
//! the time until `Commissioned` (which adds the end-of-chain window).

use protocol::master::bound::commission_bound;
use protocol::master::{Config, Event, Master};
use protocol::record::{self, MAX_ENCODED_LEN};
use protocol::time::{Duration, Instant};
use sim::assembly::{AssemblyOptions, SimAssembly};
use tests::master_pump::commission;

fn main() {
    let path = tests::lwa4p_path();
    println!(
        "{:<4} {:>10} {:>8} {:>14} {:>7} {:>11} {:>12} {:>6} {:>15}",
        "asm",
        "concurrent",
        "modules",
        "reset→last ms",
        "frames",
        "bound ms",
        "bound frames",
        "ratio",
        "→Commissioned"
    );
    for name in ["I", "II", "III"] {
        let recs =
            modrob_records::characterization::load_assembly(&path, name).expect("bundled assembly");
        let lens: Vec<usize> = recs
            .iter()
            .map(|r| {
                let mut b = [0u8; MAX_ENCODED_LEN];
                record::encode(r, &mut b).expect("bundled record encodes")
            })
            .collect();
        let bound = commission_bound(&lens);
        for concurrent in [1u8, 2, 127] {
            let mut asm = SimAssembly::new(&recs, AssemblyOptions::default()).expect("assembly");
            // Let the modules boot (power-up is not part of commissioning).
            let t = asm.now() + Duration::from_millis(5);
            asm.client().advance_until(t);
            asm.client().world().bus().borrow_mut().enable_trace();
            let mut m = Master::<127>::new();
            let cfg = Config {
                concurrent_uploads: concurrent,
                ..Config::default()
            };
            let run = commission(&mut asm, &mut m, cfg, Duration::from_secs(20));
            let trace = asm.client().world().bus().borrow_mut().take_trace();
            let ok = matches!(run.outcome(), Some(Event::Commissioned { count }) if usize::from(*count) == recs.len());
            if !ok {
                println!("{name}: {:?}", run.outcome());
                continue;
            }
            // End of the last record: the last block-upload end response (0xA1 on 0x600 + n).
            let last = trace
                .iter()
                .filter(|t| {
                    let id = t.frame.cob_id().unwrap_or(0);
                    (0x601..=0x67F).contains(&id) && t.frame.payload().first() == Some(&0xA1)
                })
                .map(|t| t.time)
                .max()
                .unwrap_or(Instant::ZERO);
            let frames = trace.iter().filter(|t| t.time <= last).count();
            let took = last - run.start;
            let bound_us = bound.micros_at(1_000_000);
            println!(
                "{:<4} {:>10} {:>8} {:>14.3} {:>7} {:>11.3} {:>12} {:>6.3} {:>12.3} ms",
                name,
                concurrent,
                recs.len(),
                took.as_secs_f64() * 1e3,
                frames,
                bound_us as f64 / 1e3,
                bound.frames,
                took.as_micros() as f64 / bound_us as f64,
                (run.end - run.start).as_secs_f64() * 1e3,
            );
        }
    }
}
