//! Logging of every subcommand: the library crates emit [`tracing`] events (commissioning
//! phases, SDO retries, heartbeat loss, EMCY, safe stops, limit refusals, bus connects and
//! disconnects; the `log` records of `sim` and the model come through the same subscriber), and
//! [`init`] installs one subscriber that writes them to **stderr** — stdout stays the command's
//! output, so tables and JSON parse the same with logging on.
//!
//! | flags | `RUST_LOG` unset | shown |
//! |---|---|---|
//! | (none) | off | nothing: the output of every command is unchanged |
//! | `-v` | `info` | phases, connects, state changes (safe stop, heartbeat loss, EMCY) |
//! | `-vv` | `debug` | + per-module steps and timings, SDO retries, every refusal |
//! | `-vvv` | `trace` | everything |
//! | `-q` | off | nothing, and no progress bars either |
//!
//! `RUST_LOG` (env-filter syntax: `debug`, `modrob_canopen=debug,warn`, …) wins over `-v`.
//! Events are emitted on state changes only: no subscriber call sits in a real-time path's
//! per-cycle code.

use std::io::IsTerminal;

use tracing_subscriber::EnvFilter;

/// The level `-v` given `verbose` times asks for (`None`: logging off).
pub fn level(verbose: u8, quiet: bool) -> Option<&'static str> {
    if quiet {
        return None;
    }
    match verbose {
        0 => None,
        1 => Some("info"),
        2 => Some("debug"),
        _ => Some("trace"),
    }
}

/// Installs the stderr subscriber for `-v` × `verbose` / `-q` / `RUST_LOG` (module doc). A
/// second call (tests that run `main` twice in one process) keeps the first subscriber.
pub fn init(verbose: u8, quiet: bool) {
    let from_env = std::env::var("RUST_LOG")
        .ok()
        .filter(|s| !s.trim().is_empty());
    let filter = match (from_env, level(verbose, quiet)) {
        (Some(spec), _) if !quiet => match EnvFilter::try_new(&spec) {
            Ok(f) => f,
            Err(e) => {
                crate::errln!(
                    "warning: RUST_LOG={spec:?} is not a valid filter ({e}); logging off"
                );
                return;
            }
        },
        (_, Some(level)) => EnvFilter::new(level),
        _ => return,
    };
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_timer(tracing_subscriber::fmt::time::uptime())
        // A closed stderr must not turn into a panic of the subscriber's own error report.
        .log_internal_errors(false)
        .try_init();
}

#[cfg(test)]
mod tests {
    use super::level;

    #[test]
    fn verbosity_maps_to_levels() {
        assert_eq!(level(0, false), None);
        assert_eq!(level(1, false), Some("info"));
        assert_eq!(level(2, false), Some("debug"));
        assert_eq!(level(5, false), Some("trace"));
        assert_eq!(level(3, true), None);
    }
}
