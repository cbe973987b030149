//! `--config FILE`: one TOML file per arm, read by `bus`, `control`, `ros2` and `serve`, and
//! `modrob config check FILE` / `modrob config example`.
//!
//! Every key of the file stands for one command-line flag (or the same flag of several
//! subcommands: `arm.name` is `--arm` of `bus`, `control` and `ros2`), listed once in
//! [`BINDINGS`]. Precedence, defined here and nowhere else ([`with_file`]):
//!
//! **flag on the command line > key in the file > the flag's default.**
//!
//! A key in the file is turned into its flag and appended to the command line unless that flag
//! is already there; the flag's own clap parser checks it first, so a file value is held to the
//! same range as the flag (`bus.rate_hz = 0` is refused like `--rate 0`), and the error names
//! the file, the line and column, the key and the range. A switch set to `true` in the file
//! cannot be switched off on the command line (there is no `--no-…` flag): edit the file.
//! Unknown keys and sections, and values of the wrong type, are refused by the TOML reader
//! (`#[serde(deny_unknown_fields)]`) with the same file:line:column prefix. Defaults are the
//! flags' defaults (one source: the clap definitions), which `config example` prints.
//!
//! **Paths in the file are relative to the file's directory**, not to the working directory
//! ([`resolve_path`]): `bus.known`'s FILE, `recording.file`, and the FILE of a `sim:FILE#A` /
//! `sim-plant:FILE#A` `bus.address` — so `/etc/modrob/lab1.toml` with `known =
//! "modules.toml#I"` means `/etc/modrob/modules.toml` whatever the service's working directory.
//! Absolute paths stay as they are; a file read from standard input (`-`) resolves from the
//! working directory. `config check` prints the resolved paths.

use std::ffi::OsString;
use std::fmt::Write as _;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, anyhow, bail};
use clap::CommandFactory as _;
use serde::Deserialize;
use toml::Spanned;

/// The largest configuration file read, bytes.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// `modrob config …`.
#[derive(Debug, clap::Subcommand)]
pub enum ConfigCmd {
    /// Check FILE (`-`: standard input) and print the effective configuration: every key with
    /// its value, from the file or the default (`# default`).
    Check {
        /// The arm's TOML file, or `-` for standard input.
        file: PathBuf,
    },
    /// Print a commented example file with every key and its default (keys without a default
    /// are commented out with an example value).
    Example,
}

/// The type of a key's value in the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ty {
    /// A string.
    Str,
    /// A whole number (≥ 0).
    Int,
    /// A real number.
    Real,
    /// `true` / `false`: a switch flag.
    Bool,
    /// `true` / `false` for the *absence* of a switch flag (`limits.check = false` is
    /// `--no-limit-check`).
    NotBool,
    /// A list of strings (one flag with comma-separated values).
    List,
}

/// One key of the file and the flags it stands for.
#[derive(Clone, Copy, Debug)]
pub struct Binding {
    /// `section.key`.
    pub key: &'static str,
    /// Its type.
    pub ty: Ty,
    /// (subcommand, clap argument id) pairs; empty for a key only `serve` reads.
    pub flags: &'static [(&'static str, &'static str)],
    /// An example value (TOML) for a key without default, printed commented out.
    pub example: &'static str,
    /// What it means (one line for `config example`).
    pub doc: &'static str,
}

const B: &str = "bus";
const C: &str = "control";
const R: &str = "ros2";

/// Every key of the file, in the order `config example` prints them.
pub const BINDINGS: &[Binding] = &[
    Binding {
        key: "arm.name",
        ty: Ty::Str,
        flags: &[(B, "arm"), (C, "arm"), (R, "arm")],
        example: "\"lab1\"",
        doc: "arm name: the iceoryx2 services are modrob/<name>/… ([A-Za-z0-9_-]); required by serve",
    },
    Binding {
        key: "arm.assembly",
        ty: Ty::Str,
        flags: &[(B, "assembly")],
        example: "\"I\"",
        doc: "assembly name the status service reports (default: a sim: address's assembly, else \"commissioned\")",
    },
    Binding {
        key: "bus.address",
        ty: Ty::Str,
        flags: &[(B, "bus")],
        example: "\"socketcand:127.0.0.1:29536/can0\"",
        doc: "sim-plant:FILE#A, sim:FILE#A, socketcan:IFACE or socketcand:HOST:PORT/CHANNEL; required by serve",
    },
    Binding {
        key: "bus.bitrate",
        ty: Ty::Int,
        flags: &[(B, "bitrate")],
        example: "",
        doc: "bit rate of the CAN bus, bit/s (the cyclic exchange's bus-load budget is checked against it)",
    },
    Binding {
        key: "bus.rate_hz",
        ty: Ty::Int,
        flags: &[(B, "rate")],
        example: "",
        doc: "control (SYNC) rate, Hz",
    },
    Binding {
        key: "bus.max_missed",
        ty: Ty::Int,
        flags: &[(B, "max_missed")],
        example: "",
        doc: "consecutive late, stale or absent commands that put the arm into safe stop",
    },
    Binding {
        key: "bus.watchdog_ms",
        ty: Ty::Int,
        flags: &[(B, "watchdog_ms")],
        example: "",
        doc: "period of the dead-controller and owner check, ms",
    },
    Binding {
        key: "bus.busy_wait",
        ty: Ty::Bool,
        flags: &[(B, "busy_wait")],
        example: "",
        doc: "spin until each cycle's deadline instead of sleeping",
    },
    Binding {
        key: "bus.auto_enable",
        ty: Ty::Bool,
        flags: &[(B, "auto_enable")],
        example: "",
        doc: "enable the arm at start without an enable request (commands still only from the owner)",
    },
    Binding {
        key: "bus.expect",
        ty: Ty::Int,
        flags: &[(B, "expect")],
        example: "9",
        doc: "modules expected on the bus (commissioning refuses another count)",
    },
    Binding {
        key: "bus.known",
        ty: Ty::Str,
        flags: &[(B, "known")],
        example: "\"modules.toml#I\"",
        doc: "FILE.toml[#ASSEMBLY]: modules that may be on the bus, tried first while addressing",
    },
    Binding {
        key: "bus.collect_us",
        ty: Ty::Int,
        flags: &[(B, "collect_us")],
        example: "750",
        doc: "TPDO collection window after SYNC on a wall-clock bus, µs (default: ¾ of the period)",
    },
    Binding {
        key: "bus.max_tpdo_misses",
        ty: Ty::Int,
        flags: &[(B, "max_tpdo_misses")],
        example: "",
        doc: "TPDOs a joint may miss in a row; one more stops the arm",
    },
    Binding {
        key: "bus.lss_probe_ms",
        ty: Ty::Int,
        flags: &[(B, "lss_probe_ms")],
        example: "",
        doc: "LSS probe for modules plugged in while the arm runs (identify non-configured), every N ms; 0: off",
    },
    Binding {
        key: "bus.seed",
        ty: Ty::Int,
        flags: &[(B, "seed")],
        example: "",
        doc: "seed of the in-process simulated bus (sim: only)",
    },
    Binding {
        key: "bus.rt",
        ty: Ty::Bool,
        flags: &[(B, "rt")],
        example: "",
        doc: "bus process: SCHED_FIFO, mlockall and (with bus.cpu) CPU pinning; each one not permitted is reported and skipped",
    },
    Binding {
        key: "bus.rt_priority",
        ty: Ty::Int,
        flags: &[(B, "rt_priority")],
        example: "",
        doc: "bus process: SCHED_FIFO priority with bus.rt (1..=99)",
    },
    Binding {
        key: "bus.cpu",
        ty: Ty::Int,
        flags: &[(B, "cpu")],
        example: "2",
        doc: "bus process: pin the real-time thread to this CPU (with bus.rt)",
    },
    Binding {
        key: "bus.recommission",
        ty: Ty::Bool,
        flags: &[(B, "recommission")],
        example: "",
        doc: "re-commission when a module is reset, pulled or added instead of exiting (serve: always)",
    },
    Binding {
        key: "timeouts.phase_ms",
        ty: Ty::Int,
        flags: &[(B, "phase_timeout_ms")],
        example: "2000",
        doc: "bound of every commissioning phase, ms (default: the README's \"Every wait ends\" table)",
    },
    Binding {
        key: "timeouts.sdo_ms",
        ty: Ty::Int,
        flags: &[(B, "sdo_timeout_ms")],
        example: "100",
        doc: "SDO client's wait for the module's next frame, ms (default 100 real bus, 5 simulated)",
    },
    Binding {
        key: "timeouts.lss_window_ms",
        ty: Ty::Int,
        flags: &[(B, "lss_window_ms")],
        example: "10",
        doc: "LSS answer window after each probe, ms (default 10 on a real bus)",
    },
    Binding {
        key: "timeouts.host_heartbeat_ms",
        ty: Ty::Int,
        flags: &[(B, "consumer_timeout_ms")],
        example: "",
        doc: "host heartbeat consumer time written to every joint (0x1016:1), ms",
    },
    Binding {
        key: "timeouts.heartbeat_ms",
        ty: Ty::Int,
        flags: &[(B, "heartbeat_timeout_ms")],
        example: "300",
        doc: "a module's heartbeat silent this long stops the arm, ms (default: 3 producer periods)",
    },
    Binding {
        key: "timeouts.command_deadline_ms",
        ty: Ty::Int,
        flags: &[(B, "command_deadline_ms")],
        example: "",
        doc: "torque command deadline of the simulated modules' firmware (sim: only), ms",
    },
    Binding {
        key: "timeouts.stall_ms",
        ty: Ty::Int,
        flags: &[(C, "stall_timeout_ms")],
        example: "",
        doc: "controller: no state for this long means the bus is dead or stalled, ms",
    },
    Binding {
        key: "timeouts.connect_ms",
        ty: Ty::Int,
        flags: &[(C, "connect_timeout_ms"), (R, "connect_timeout_ms")],
        example: "",
        doc: "controller and ROS 2 bridge: wait for the bus process at start, ms",
    },
    Binding {
        key: "limits.check",
        ty: Ty::NotBool,
        flags: &[(B, "no_limit_check")],
        example: "",
        doc: "check the joints against the records' position and velocity limits (false only for showing the firmware's own stop)",
    },
    Binding {
        key: "controller.kind",
        ty: Ty::Str,
        flags: &[(C, "controller")],
        example: "",
        doc: "control law of `modrob control` (id, pid, pb, pbafc, …)",
    },
    Binding {
        key: "controller.omega_n",
        ty: Ty::Real,
        flags: &[(C, "omega_n")],
        example: "",
        doc: "natural frequency of the ID and PID error dynamics, rad/s",
    },
    Binding {
        key: "controller.zeta",
        ty: Ty::Real,
        flags: &[(C, "zeta")],
        example: "",
        doc: "damping ratio of the ID and PID error dynamics",
    },
    Binding {
        key: "controller.pb_gain",
        ty: Ty::Real,
        flags: &[(C, "pb_gain")],
        example: "",
        doc: "PB / PBAFC gains K_V = K (1/s, N·m·s/rad)",
    },
    Binding {
        key: "recording.file",
        ty: Ty::Str,
        flags: &[(B, "record")],
        example: "\"/var/lib/modrob/lab1.mcap\"",
        doc: "record the run as a ROS 2 bag in MCAP (serve: live, SIGHUP starts a new file)",
    },
    Binding {
        key: "foxglove.listen",
        ty: Ty::Str,
        flags: &[(B, "foxglove")],
        example: "\"127.0.0.1:8765\"",
        doc: "serve a live Foxglove view on ADDR:PORT (serve: live)",
    },
    Binding {
        key: "ros2.enabled",
        ty: Ty::Bool,
        flags: &[],
        example: "false",
        doc: "serve: run the ROS 2 bridge (`modrob ros2`) as a supervised child (live)",
    },
    Binding {
        key: "ros2.namespace",
        ty: Ty::Str,
        flags: &[(R, "namespace")],
        example: "",
        doc: "ROS namespace of the node and its topics",
    },
    Binding {
        key: "ros2.domain_id",
        ty: Ty::Int,
        flags: &[(R, "domain_id")],
        example: "",
        doc: "DDS domain (ROS_DOMAIN_ID), 0..=232",
    },
    Binding {
        key: "ros2.rate_hz",
        ty: Ty::Real,
        flags: &[(R, "rate")],
        example: "100.0",
        doc: "publish joint_states at this rate, Hz (default: every state of the loop)",
    },
    Binding {
        key: "ros2.sensor_qos",
        ty: Ty::Bool,
        flags: &[(R, "sensor_qos")],
        example: "",
        doc: "joint_states with the sensor-data QoS (best effort, keep-last 5)",
    },
    Binding {
        key: "ros2.dds_interface",
        ty: Ty::List,
        flags: &[(R, "dds_interface")],
        example: "[\"127.0.0.1\"]",
        doc: "use only the network interfaces with these local addresses for DDS",
    },
];

/// A value of the file, rendered as its flag's argument, with its byte span in the file.
type Entry = (&'static str, String, Range<usize>);

/// A value as the text of its flag's argument.
trait Render {
    fn render(&self) -> String;
}
impl Render for String {
    fn render(&self) -> String {
        self.clone()
    }
}
impl Render for u64 {
    fn render(&self) -> String {
        self.to_string()
    }
}
impl Render for f64 {
    fn render(&self) -> String {
        self.to_string()
    }
}
impl Render for bool {
    fn render(&self) -> String {
        self.to_string()
    }
}
impl Render for Vec<String> {
    fn render(&self) -> String {
        self.join(",")
    }
}

/// A section of the file: every key optional (absent = the flag's default), unknown keys
/// refused; `KEYS` lists what the reader accepts.
macro_rules! section {
    ($(#[$doc:meta])* $name:ident, $sec:literal { $($field:ident : $ty:ty),* $(,)? }) => {
        $(#[$doc])*
        #[derive(Debug, Default, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct $name {
            $(#[serde(default)] pub $field: Option<Spanned<$ty>>,)*
        }
        impl $name {
            /// The keys this section accepts, `section.key`.
            pub const KEYS: &'static [&'static str] = &[$(concat!($sec, ".", stringify!($field))),*];
            fn collect(&self, out: &mut Vec<Entry>) {
                $(if let Some(v) = &self.$field {
                    out.push((concat!($sec, ".", stringify!($field)), Render::render(v.get_ref()), v.span()));
                })*
            }
        }
    };
}

section!(
    /// `[arm]`.
    ArmSection, "arm" { name: String, assembly: String });
section!(
    /// `[bus]`.
    BusSection, "bus" {
    address: String, bitrate: u64, rate_hz: u64, max_missed: u64, watchdog_ms: u64,
    busy_wait: bool, auto_enable: bool, expect: u64, known: String, collect_us: u64,
    max_tpdo_misses: u64, lss_probe_ms: u64, seed: u64, rt: bool, rt_priority: u64, cpu: u64,
    recommission: bool,
});
section!(
    /// `[timeouts]`, ms.
    TimeoutSection, "timeouts" {
    phase_ms: u64, sdo_ms: u64, lss_window_ms: u64, host_heartbeat_ms: u64, heartbeat_ms: u64,
    command_deadline_ms: u64, stall_ms: u64, connect_ms: u64,
});
section!(
    /// `[limits]`.
    LimitSection, "limits" { check: bool });
section!(
    /// `[controller]`.
    ControllerSection, "controller" { kind: String, omega_n: f64, zeta: f64, pb_gain: f64 });
section!(
    /// `[recording]`.
    RecordingSection, "recording" { file: String });
section!(
    /// `[foxglove]`.
    FoxgloveSection, "foxglove" { listen: String });
section!(
    /// `[ros2]`.
    Ros2Section, "ros2" {
    enabled: bool, namespace: String, domain_id: u64, rate_hz: f64, sensor_qos: bool,
    dds_interface: Vec<String>,
});

/// The file as read.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmFile {
    #[serde(default)]
    pub arm: ArmSection,
    #[serde(default)]
    pub bus: BusSection,
    #[serde(default)]
    pub timeouts: TimeoutSection,
    #[serde(default)]
    pub limits: LimitSection,
    #[serde(default)]
    pub controller: ControllerSection,
    #[serde(default)]
    pub recording: RecordingSection,
    #[serde(default)]
    pub foxglove: FoxgloveSection,
    #[serde(default)]
    pub ros2: Ros2Section,
}

/// Every key the reader accepts.
pub fn parser_keys() -> Vec<&'static str> {
    [
        ArmSection::KEYS,
        BusSection::KEYS,
        TimeoutSection::KEYS,
        LimitSection::KEYS,
        ControllerSection::KEYS,
        RecordingSection::KEYS,
        FoxgloveSection::KEYS,
        Ros2Section::KEYS,
    ]
    .concat()
}

/// A checked configuration file: every value given, as its flags' argument text.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmConfig {
    /// Where it was read from (for messages).
    pub path: PathBuf,
    /// (key, value) for every key the file sets, in [`BINDINGS`] order.
    pub values: Vec<(&'static str, String)>,
}

impl ArmConfig {
    /// The value the file gives `key`.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.values
            .iter()
            .find(|(k, _)| *k == key)
            .map(|(_, v)| v.as_str())
    }

    /// `key` is `true` in the file.
    pub fn is_true(&self, key: &str) -> bool {
        self.get(key) == Some("true")
    }

    /// The flags of subcommand `sub` this file stands for (`--rate 500`, `--busy-wait`, …),
    /// leaving out those of `skip_keys` and those in `given` (the command line's own).
    pub fn flags_for(&self, sub: &str, skip_keys: &[&str], given: &[OsString]) -> Vec<OsString> {
        let cmd = crate::cli::Cli::command();
        let Some(sc) = cmd.find_subcommand(sub) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for (key, value) in &self.values {
            if skip_keys.contains(key) {
                continue;
            }
            let Some(b) = BINDINGS.iter().find(|b| b.key == *key) else {
                continue;
            };
            for (_, id) in b.flags.iter().filter(|(s, _)| *s == sub) {
                let Some(arg) = sc.get_arguments().find(|a| a.get_id() == id) else {
                    continue;
                };
                let Some(long) = arg.get_long() else { continue };
                let flag = format!("--{long}");
                let on_line = given.iter().any(|g| {
                    g.to_str()
                        .is_some_and(|g| g == flag || g.starts_with(&format!("{flag}=")))
                });
                if on_line {
                    continue;
                }
                match b.ty {
                    Ty::Bool if value == "true" => out.push(flag.into()),
                    Ty::NotBool if value == "false" => out.push(flag.into()),
                    Ty::Bool | Ty::NotBool => {}
                    _ => {
                        out.push(flag.into());
                        out.push(value.into());
                    }
                }
            }
        }
        out
    }
}

/// 1-based line and column of byte `at` in `text`.
fn line_col(text: &str, at: usize) -> (usize, usize) {
    let at = at.min(text.len());
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

/// Reads and checks `path` (`-`: standard input): TOML syntax, known keys and types, and every
/// value against its flags' parsers.
pub fn load(path: &Path) -> anyhow::Result<ArmConfig> {
    let text = if path == Path::new("-") {
        let mut s = String::new();
        std::io::Read::read_to_string(
            &mut std::io::Read::take(std::io::stdin(), MAX_CONFIG_BYTES),
            &mut s,
        )
        .context("reading the configuration from standard input")?;
        s
    } else {
        modrob_records::input::read_text_limited(path, MAX_CONFIG_BYTES, "configuration file")
            .with_context(|| format!("reading configuration {}", path.display()))?
    };
    parse(path, &text)
}

/// Keys whose value holds a path, and how: `Path` the whole value, `FileHash` the part before
/// the last `#` (`FILE.toml#ASSEMBLY`), `Address` the FILE of `sim:` / `sim-plant:` addresses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PathIn {
    Path,
    FileHash,
    Address,
}

/// The keys whose values hold paths ([`resolve_path`]).
const PATH_KEYS: &[(&str, PathIn)] = &[
    ("bus.known", PathIn::FileHash),
    ("bus.address", PathIn::Address),
    ("recording.file", PathIn::Path),
];

/// `value` of `key` with a relative path in it made relative to `base` (the configuration
/// file's directory); other keys, absolute paths, an empty FILE (`sim:#I`: the bundled file),
/// the bundled file's name and non-`sim` addresses unchanged.
pub fn resolve_path(key: &str, value: &str, base: &Path) -> String {
    let Some((_, how)) = PATH_KEYS.iter().find(|(k, _)| *k == key) else {
        return value.to_string();
    };
    let join = |file: &str| -> String {
        if file.is_empty()
            || Path::new(file).is_absolute()
            || modrob_records::is_bundled(Path::new(file))
        {
            file.to_string()
        } else {
            base.join(file).to_string_lossy().into_owned()
        }
    };
    match how {
        PathIn::Path => join(value),
        PathIn::FileHash => match value.rsplit_once('#') {
            Some((file, asm)) => format!("{}#{asm}", join(file)),
            None => join(value),
        },
        PathIn::Address => {
            for scheme in ["sim-plant:", "sim:"] {
                if let Some(rest) = value.strip_prefix(scheme)
                    && let Some((file, asm)) = rest.rsplit_once('#')
                {
                    return format!("{scheme}{}#{asm}", join(file));
                }
            }
            value.to_string()
        }
    }
}

/// Checks `text` as read from `path` (see [`load`]); relative paths in it are resolved from
/// `path`'s directory (module docs).
pub fn parse(path: &Path, text: &str) -> anyhow::Result<ArmConfig> {
    let shown = path.display();
    let file: ArmFile = toml::from_str(text).map_err(|e| {
        let (line, col) = e.span().map_or((0, 0), |s| line_col(text, s.start));
        anyhow!("{shown}:{line}:{col}: {}", e.message().trim_end())
    })?;
    let mut entries: Vec<Entry> = Vec::new();
    file.arm.collect(&mut entries);
    file.bus.collect(&mut entries);
    file.timeouts.collect(&mut entries);
    file.limits.collect(&mut entries);
    file.controller.collect(&mut entries);
    file.recording.collect(&mut entries);
    file.foxglove.collect(&mut entries);
    file.ros2.collect(&mut entries);
    let cmd = crate::cli::Cli::command();
    // The file's directory (`-`, or a bare file name: the working directory, as given).
    let base = match path.parent() {
        Some(d) if path != Path::new("-") => d.to_path_buf(),
        _ => PathBuf::new(),
    };
    let mut values = Vec::new();
    for b in BINDINGS {
        let Some((key, value, span)) = entries.iter().find(|(k, _, _)| *k == b.key) else {
            continue;
        };
        let (line, col) = line_col(text, span.start);
        let at = || format!("{shown}:{line}:{col}: {key} = {}", toml_value(b.ty, value));
        if b.ty == Ty::Str && value.trim().is_empty() {
            bail!("{}: must not be empty", at());
        }
        for (sub, id) in b.flags {
            let sc = cmd
                .find_subcommand(sub)
                .ok_or_else(|| anyhow!("internal: no subcommand {sub} for {key}"))?;
            let arg = sc
                .get_arguments()
                .find(|a| a.get_id() == id)
                .ok_or_else(|| anyhow!("internal: no flag {id} of {sub} for {key}"))?;
            if matches!(b.ty, Ty::Bool | Ty::NotBool) {
                continue; // typed by the TOML reader
            }
            let Some(long) = arg.get_long() else {
                bail!("internal: flag {id} of {sub} for {key} has no long name");
            };
            if let Err(first) = check_flag(sub, &format!("--{long}"), value) {
                bail!("{}: {first}", at());
            }
        }
        values.push((b.key, resolve_path(b.key, value, &base)));
    }
    Ok(ArmConfig {
        path: path.to_path_buf(),
        values,
    })
}

/// Parses `modrob SUB FLAG VALUE` (with stand-ins for the other required flags) to hold `value`
/// to `flag`'s own parser; the first line of clap's message when it is refused.
fn check_flag(sub: &str, flag: &str, value: &str) -> Result<(), String> {
    let mut argv: Vec<OsString> = vec!["modrob".into(), sub.into()];
    if flag != "--arm" {
        argv.extend(["--arm".into(), "x".into()]);
    }
    if sub == "bus" && flag != "--bus" {
        argv.extend(["--bus".into(), "sim:#I".into()]);
    }
    argv.extend([OsString::from(flag), OsString::from(value)]);
    match crate::cli::Cli::command().try_get_matches_from(argv) {
        Ok(_) => Ok(()),
        Err(e) => {
            let msg = e.to_string();
            let first = msg.lines().next().unwrap_or("").trim();
            Err(first.strip_prefix("error: ").unwrap_or(first).to_string())
        }
    }
}

/// The default of `b`: its first flag's clap default (`None`: no default).
pub fn default_of(b: &Binding) -> Option<String> {
    let cmd = crate::cli::Cli::command();
    let Some((sub, id)) = b.flags.first() else {
        // Keys only `serve` reads: their example is their default.
        return (!b.example.is_empty()).then(|| b.example.to_string());
    };
    let sc = cmd.find_subcommand(sub)?;
    let arg = sc.get_arguments().find(|a| a.get_id() == id)?;
    let d = match arg.get_default_values().first() {
        Some(d) => d.to_str()?.to_string(),
        // A switch: off unless given.
        None if matches!(b.ty, Ty::Bool | Ty::NotBool) => "false".to_string(),
        None => return None,
    };
    Some(match b.ty {
        Ty::NotBool => (d != "true").to_string(),
        _ => d,
    })
}

/// `value` (flag text) as a TOML value of type `ty`.
fn toml_value(ty: Ty, value: &str) -> String {
    match ty {
        Ty::Str => toml::Value::String(value.to_string()).to_string(),
        Ty::List => {
            let items: Vec<String> = value
                .split(',')
                .map(|s| toml::Value::String(s.to_string()).to_string())
                .collect();
            format!("[{}]", items.join(", "))
        }
        Ty::Real if !value.contains(['.', 'e', 'E', 'n', 'i']) => format!("{value}.0"),
        _ => value.to_string(),
    }
}

/// Writes every key by section: `key = value  # note`, or `#key = example` without a value.
fn render(value_of: impl Fn(&Binding) -> (Option<String>, &'static str), docs: bool) -> String {
    let mut out = String::new();
    let mut section = "";
    for b in BINDINGS {
        let (sec, name) = b.key.split_once('.').unwrap_or(("", b.key));
        if sec != section {
            if !section.is_empty() {
                out.push('\n');
            }
            let _ = writeln!(out, "[{sec}]");
            section = sec;
        }
        if docs {
            let flags: Vec<String> = b
                .flags
                .iter()
                .map(|(s, id)| format!("{s} --{}", id.replace('_', "-")))
                .collect();
            let via = if flags.is_empty() {
                "serve only".to_string()
            } else {
                flags.join(", ")
            };
            let _ = writeln!(out, "# {} ({via})", b.doc);
        }
        match value_of(b) {
            (Some(v), note) => {
                let _ = writeln!(out, "{name} = {}{note}", toml_value(b.ty, &v));
            }
            (None, _) => {
                let _ = writeln!(out, "#{name} = {}", b.example);
            }
        }
    }
    out
}

/// The commented example: every key with its default.
pub fn example() -> String {
    let head = "# modrob arm configuration (`modrob config example`): every key with its default.\n\
                # Read by `modrob bus|control|ros2 --config FILE` and `modrob serve --config FILE`;\n\
                # a flag on the command line wins over the file, the file over the default.\n\
                # Keys without a default are commented out with an example value.\n\n";
    format!("{head}{}", render(|b| (default_of(b), ""), true))
}

/// The effective configuration of `c`: every key with the file's value or the default.
pub fn effective(c: &ArmConfig) -> String {
    render(
        |b| match c.get(b.key) {
            Some(v) => (Some(v.to_string()), ""),
            None => (default_of(b), "  # default"),
        },
        false,
    )
}

pub fn run(c: ConfigCmd) -> anyhow::Result<ExitCode> {
    match c {
        ConfigCmd::Check { file } => {
            let cfg = load(&file)?;
            crate::outln!(
                "# {}: ok ({} of {} keys set)\n{}",
                file.display(),
                cfg.values.len(),
                BINDINGS.len(),
                effective(&cfg)
            );
        }
        ConfigCmd::Example => crate::outln!("{}", example()),
    }
    Ok(ExitCode::SUCCESS)
}

/// The command line with the `--config FILE` of `bus`, `control` or `ros2` applied: the file's
/// keys appended as flags, each unless the command line has that flag (module docs). Other
/// subcommands, and those without `--config`, come back unchanged.
pub fn with_file(argv: Vec<OsString>) -> anyhow::Result<Vec<OsString>> {
    let Some(sub_at) = argv
        .iter()
        .skip(1)
        .position(|a| !a.to_string_lossy().starts_with('-'))
        .map(|p| p + 1)
    else {
        return Ok(argv);
    };
    let sub = argv[sub_at].to_string_lossy().to_string();
    if !matches!(sub.as_str(), "bus" | "control" | "ros2") {
        return Ok(argv);
    }
    let rest = &argv[sub_at + 1..];
    let mut path = None;
    for (i, a) in rest.iter().enumerate() {
        let s = a.to_string_lossy();
        if s == "--config" {
            path = rest.get(i + 1).map(PathBuf::from);
        } else if let Some(p) = s.strip_prefix("--config=") {
            path = Some(PathBuf::from(p));
        }
    }
    let Some(path) = path else {
        return Ok(argv);
    };
    let cfg = load(&path)?;
    let extra = cfg.flags_for(&sub, &[], rest);
    let mut out = argv;
    out.extend(extra);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(text: &str) -> anyhow::Result<ArmConfig> {
        parse(Path::new("arm.toml"), text)
    }

    #[test]
    fn relative_paths_resolve_from_the_files_directory() {
        let base = Path::new("/etc/modrob");
        let r = |k, v| resolve_path(k, v, base);
        assert_eq!(r("bus.known", "m.toml#I"), "/etc/modrob/m.toml#I");
        assert_eq!(r("bus.known", "../m.toml"), "/etc/modrob/../m.toml");
        assert_eq!(r("bus.known", "/srv/m.toml#I"), "/srv/m.toml#I");
        assert_eq!(
            r("recording.file", "runs/a.mcap"),
            "/etc/modrob/runs/a.mcap"
        );
        assert_eq!(
            r("bus.address", "sim:m.toml#II"),
            "sim:/etc/modrob/m.toml#II"
        );
        assert_eq!(
            r("bus.address", "sim-plant:d/m.toml#I"),
            "sim-plant:/etc/modrob/d/m.toml#I"
        );
        // The bundled file, CAN addresses and other keys stay as written.
        assert_eq!(r("bus.address", "sim:#I"), "sim:#I");
        assert_eq!(r("bus.address", "socketcan:can0"), "socketcan:can0");
        assert_eq!(
            r("bus.address", "socketcand:127.0.0.1:29536/can0"),
            "socketcand:127.0.0.1:29536/can0"
        );
        assert_eq!(r("arm.name", "x/y"), "x/y");
        let bundled = format!("{}#I", modrob_records::BUNDLED_LWA4P_NAME);
        assert_eq!(r("bus.known", &bundled), bundled);
        // Through parse: a file in /etc/modrob; standard input resolves from the working
        // directory.
        let text = "[bus]\nknown = \"m.toml#I\"\n";
        let c = parse(Path::new("/etc/modrob/arm.toml"), text).unwrap();
        assert_eq!(c.get("bus.known"), Some("/etc/modrob/m.toml#I"));
        let c = parse(Path::new("-"), text).unwrap();
        assert_eq!(c.get("bus.known"), Some("m.toml#I"));
    }

    #[test]
    fn bindings_and_reader_accept_the_same_keys() {
        let mut a: Vec<&str> = BINDINGS.iter().map(|b| b.key).collect();
        let mut b = parser_keys();
        a.sort_unstable();
        b.sort_unstable();
        assert_eq!(a, b);
    }

    #[test]
    fn every_flag_of_a_binding_exists() {
        let cmd = crate::cli::Cli::command();
        for b in BINDINGS {
            for (sub, id) in b.flags {
                let sc = cmd.find_subcommand(sub).unwrap();
                assert!(
                    sc.get_arguments().any(|a| a.get_id() == id),
                    "{}: no {id} on {sub}",
                    b.key
                );
            }
            assert!(
                default_of(b).is_some() || !b.example.is_empty(),
                "{}: neither default nor example",
                b.key
            );
        }
    }

    #[test]
    fn out_of_range_values_name_file_line_key_and_range() {
        let e = p("[arm]\nname = \"a\"\n\n[bus]\nrate_hz = 0\n")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("arm.toml:5:11: bus.rate_hz = 0: "), "{e}");
        assert!(e.contains("1 <= HZ <= 10000 Hz"), "{e}");
        let e = p("[controller]\nzeta = -1.5\n").unwrap_err().to_string();
        assert!(
            e.starts_with("arm.toml:2:8: controller.zeta = -1.5: "),
            "{e}"
        );
        let e = p("[ros2]\ndds_interface = [\"127.0.0.1\", \"x\"]\n")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("arm.toml:2:17: ros2.dds_interface"), "{e}");
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_the_line() {
        let e = p("[bus]\nrate_hz = 500\nrate = 5\n")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("arm.toml:3:1: unknown field `rate`"), "{e}");
        let e = p("[buss]\n").unwrap_err().to_string();
        assert!(e.starts_with("arm.toml:1:2: unknown field `buss`"), "{e}");
        let e = p("[bus]\nrate_hz = \"fast\"\n").unwrap_err().to_string();
        assert!(e.starts_with("arm.toml:2:11: "), "{e}");
        let e = p("[bus]\nseed = -1\n").unwrap_err().to_string();
        assert!(e.starts_with("arm.toml:2:8: "), "{e}");
    }

    #[test]
    fn the_example_lists_every_key_the_reader_accepts() {
        let ex = example();
        let mut listed = Vec::new();
        let mut section = String::new();
        for l in ex.lines() {
            if let Some(s) = l.strip_prefix('[').and_then(|s| s.strip_suffix(']')) {
                section = s.to_string();
            } else if let Some((k, _)) = l.trim_start_matches('#').split_once(" = ")
                && !k.contains(' ')
            {
                listed.push(format!("{section}.{k}"));
            }
        }
        let mut keys: Vec<String> = parser_keys().iter().map(|k| k.to_string()).collect();
        keys.sort_unstable();
        listed.sort_unstable();
        assert_eq!(listed, keys);
    }

    #[test]
    fn precedence_flag_over_file_over_default() {
        let c = p("[arm]\nname = \"f\"\n[bus]\nrate_hz = 500\nbusy_wait = true\n[limits]\ncheck = false\n")
            .unwrap();
        let given: Vec<OsString> = vec!["--rate".into(), "250".into()];
        let f = c.flags_for("bus", &[], &given);
        let f: Vec<&str> = f.iter().map(|s| s.to_str().unwrap()).collect();
        assert_eq!(f, ["--arm", "f", "--busy-wait", "--no-limit-check"]);
        let f = c.flags_for("bus", &[], &["--rate=250".into()]);
        assert!(!f.iter().any(|s| s == "--rate"), "{f:?}");
        let f = c.flags_for("bus", &[], &[]);
        let f: Vec<&str> = f.iter().map(|s| s.to_str().unwrap()).collect();
        assert_eq!(
            f,
            [
                "--arm",
                "f",
                "--rate",
                "500",
                "--busy-wait",
                "--no-limit-check"
            ]
        );
        assert!(c.flags_for("control", &[], &[]).len() == 2);
    }
}
