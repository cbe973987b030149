//! The loop's iceoryx2 samples as ROS 2 messages: joint states, diagnostics, the module table.

use modrob_ros2::msg::{
    DiagnosticArray, DiagnosticStatus, Header, JointState, KeyValue, StringMsg, Time,
};
use modrob_rt::payload::{
    ArmEvent, ArmHealth, ArmState, ArmStatus, JOINT_BEYOND_LIMITS, JOINT_BRAKED, JOINT_FAULT,
    JOINT_SATURATED, JointState as LoopState, ModuleHealth, TorqueCommand, controller_name,
};
use protocol::record::{ModuleKind, ModuleRecord};

/// Converts `CLOCK_MONOTONIC` stamps of the loop into `CLOCK_REALTIME` ROS stamps: the offset
/// between the two clocks, taken once.
#[derive(Clone, Copy, Debug)]
pub struct Stamps {
    realtime_minus_mono_ns: i128,
}

impl Stamps {
    /// Reads both clocks now.
    pub fn now() -> Stamps {
        let mono = modrob_rt::clock::now_ns() as i128;
        let real = Time::now().as_ns() as i128;
        Stamps {
            realtime_minus_mono_ns: real - mono,
        }
    }

    /// The ROS stamp (wall clock) of a `CLOCK_MONOTONIC` instant.
    pub fn stamp(&self, mono_ns: u64) -> Time {
        Time::from_ns(u64::try_from(mono_ns as i128 + self.realtime_minus_mono_ns).unwrap_or(0))
    }
}

/// `sensor_msgs/JointState` of one loop state: stamp = when the bus-cycle process published
/// it; effort = the torque last commanded (N·m, N), or empty before the first command.
pub fn joint_state(
    names: &[String],
    st: &LoopState,
    cmd: Option<&TorqueCommand>,
    stamps: &Stamps,
) -> JointState {
    let n = (st.n as usize).min(names.len());
    JointState {
        header: Header {
            stamp: stamps.stamp(st.stamp_mono_ns),
            frame_id: String::new(),
        },
        name: names[..n].to_vec(),
        position: st.q[..n].to_vec(),
        velocity: st.dq[..n].to_vec(),
        effort: match cmd {
            Some(c) if c.n as usize == n => c.tau[..n].to_vec(),
            _ => Vec::new(),
        },
    }
}

fn kv(key: &str, value: impl ToString) -> KeyValue {
    KeyValue {
        key: key.into(),
        value: value.to_string(),
    }
}

/// What the bridge adds to the diagnostics of its own.
#[derive(Clone, Debug, Default)]
pub struct BridgeNotes {
    /// The last trajectory refused, and why.
    pub refused: Option<String>,
    /// The last trajectory forwarded.
    pub forwarded: Option<String>,
    /// joint_states samples the DDS writer could not take (send window full).
    pub dropped: u64,
}

/// What [`diagnostics`] reads of the loop: the status, the latest state and module health.
#[derive(Clone, Copy, Debug)]
pub struct LoopView<'a> {
    /// The bus's status.
    pub status: &'a ArmStatus,
    /// The latest joint state (per-joint status bits).
    pub state: Option<&'a LoopState>,
    /// The latest module health (NMT state, heartbeat, EMCY), if the bus published one.
    pub health: Option<&'a ArmHealth>,
}

/// `diagnostic_msgs/DiagnosticArray`: one status for the arm (name `modrob/<arm>`: state, last
/// event, deadline misses, safe stops, owner), one per module in chain order (name = the
/// module's name, hardware_id = its serial: NMT state, heartbeat, EMCY, and for a joint its
/// state bits; see [`module_status`]), one for the bridge.
pub fn diagnostics(
    arm: &str,
    records: &[ModuleRecord],
    names: &[String],
    view: LoopView<'_>,
    notes: &BridgeNotes,
    stamps: &Stamps,
    stamp: Time,
) -> DiagnosticArray {
    let status = view.status;
    let state = status.state();
    let level = match state {
        ArmState::Ready | ArmState::Running | ArmState::Commissioning => DiagnosticStatus::OK,
        ArmState::SafeStop => DiagnosticStatus::WARN,
        ArmState::Fault => DiagnosticStatus::ERROR,
    };
    let event = status.event();
    let mut values = vec![
        kv("state", state.name()),
        kv("last_event", event.name()),
        kv("event_cycle", status.event_cycle),
        kv("cycles", status.cycles),
        kv("deadline_misses", status.missed_total),
        kv("safe_stops", status.safe_stops),
        kv("period_ns", status.period_ns),
        kv("model_hash", format!("{:016x}", status.model_hash)),
        kv("owner_pid", status.owner_pid),
        kv("owner_controller", controller_name(status.owner_controller)),
        kv("foreign_commands", status.foreign_commands),
        kv("refused_requests", status.refused_requests),
    ];
    if let Some(r) = event.reason() {
        values.push(kv("safe_stop_reason", r));
    }
    if event == ArmEvent::SafeStopLimit
        && let Some((j, l, lv, m)) = status.limit()
    {
        values.push(kv(
            "safe_stop_limit",
            format!("joint {j} {} {lv}, measured {m}", l.name()),
        ));
    }
    let mut out = vec![DiagnosticStatus {
        level,
        name: format!("modrob/{arm}"),
        message: format!(
            "{} ({}), {} deadline misses, {} safe stops",
            state.name(),
            event.name(),
            status.missed_total,
            status.safe_stops
        ),
        hardware_id: status.assembly().to_string(),
        values,
    }];
    let mut j = 0usize;
    for (position, r) in records.iter().enumerate() {
        let joint = (r.kind() == ModuleKind::Joint).then(|| {
            let bits = view
                .state
                .map(|s| s.status.get(j).copied().unwrap_or(0))
                .unwrap_or(0);
            let name = names.get(j).map_or("?", |s| s.as_str());
            j += 1;
            (name, bits)
        });
        let health = view
            .health
            .and_then(|h| h.modules().iter().find(|m| m.serial == r.identity.serial));
        out.push(module_status(position, r, joint, health, stamps));
    }
    let mut values = vec![kv("joint_states_dropped", notes.dropped)];
    if let Some(f) = &notes.forwarded {
        values.push(kv("trajectory_forwarded", f));
    }
    if let Some(r) = &notes.refused {
        values.push(kv("trajectory_refused", r));
    }
    out.push(DiagnosticStatus {
        level: if notes.refused.is_some() {
            DiagnosticStatus::WARN
        } else {
            DiagnosticStatus::OK
        },
        name: format!("modrob/{arm}/ros2_bridge"),
        message: match &notes.refused {
            Some(r) => format!("trajectory refused: {r}"),
            None => "ok".into(),
        },
        hardware_id: String::new(),
        values,
    });
    DiagnosticArray {
        header: Header {
            stamp,
            frame_id: String::new(),
        },
        status: out,
    }
}

/// One module's `DiagnosticStatus`: name = the module's name, hardware_id = its serial.
/// Level ERROR when its heartbeat is lost, its last EMCY carries an error (code ≠ 0) or (a
/// joint) its drive reports a fault; WARN when (a joint) its heartbeat reports an NMT state
/// other than operational or it is beyond its record's limits; else OK (links stay
/// pre-operational: they have no PDOs). Values: `position` (0 =
/// base), `node`, `serial`, `kind`, `nmt_state`, `heartbeat` (`ok`, `lost`, `never heard`,
/// `unknown` without health data), `heartbeat_age_ms`, `boot_ups`, `emcy_count`,
/// `last_emcy_code` (`0x8250`), `last_emcy_register`, `last_emcy_time` (ROS time,
/// `sec.nanosec`); a joint adds `joint` (its URDF name) and its state bits.
pub fn module_status(
    position: usize,
    r: &ModuleRecord,
    joint: Option<(&str, u16)>,
    health: Option<&ModuleHealth>,
    stamps: &Stamps,
) -> DiagnosticStatus {
    let kind = match r.kind() {
        ModuleKind::Joint => "joint",
        ModuleKind::Link => "link",
        ModuleKind::EndEffector => "end-effector",
    };
    let mut values = vec![
        kv("position", position),
        kv("serial", r.identity.serial),
        kv("kind", kind),
    ];
    let mut problems: Vec<String> = Vec::new();
    let mut level = DiagnosticStatus::OK;
    let mut raise = |l: u8, what: String, problems: &mut Vec<String>| {
        level = level.max(l);
        problems.push(what);
    };
    match health {
        Some(h) => {
            let heartbeat = if h.heartbeat_lost != 0 {
                "lost"
            } else if h.heartbeat_age_us == u64::MAX {
                "never heard"
            } else {
                "ok"
            };
            values.push(kv("node", h.node));
            values.push(kv("nmt_state", h.nmt_name()));
            values.push(kv("heartbeat", heartbeat));
            if h.heartbeat_age_us != u64::MAX {
                values.push(kv(
                    "heartbeat_age_ms",
                    format!("{:.1}", h.heartbeat_age_us as f64 / 1000.0),
                ));
            }
            values.push(kv("boot_ups", h.boot_ups));
            values.push(kv("emcy_count", h.emcy_count));
            if h.heartbeat_lost != 0 {
                raise(
                    DiagnosticStatus::ERROR,
                    "heartbeat lost".into(),
                    &mut problems,
                );
            } else if joint.is_some()
                && h.nmt_state != modrob_rt::payload::NMT_UNKNOWN
                && h.nmt_state != 0x05
            {
                raise(
                    DiagnosticStatus::WARN,
                    format!("NMT {}", h.nmt_name()),
                    &mut problems,
                );
            }
            if h.emcy_count > 0 {
                let t = stamps.stamp(h.emcy_mono_ns);
                values.push(kv("last_emcy_code", format!("0x{:04X}", h.emcy_code)));
                values.push(kv(
                    "last_emcy_register",
                    format!("0x{:02X}", h.emcy_register),
                ));
                values.push(kv("last_emcy_time", format!("{}.{:09}", t.sec, t.nanosec)));
                if h.emcy_code != 0 {
                    raise(
                        DiagnosticStatus::ERROR,
                        format!("EMCY 0x{:04X}", h.emcy_code),
                        &mut problems,
                    );
                }
            }
        }
        None => values.push(kv("heartbeat", "unknown")),
    }
    if let Some((name, bits)) = joint {
        let flag = |b: u16| (bits & b != 0).to_string();
        values.push(kv("joint", name));
        values.push(kv("saturated", flag(JOINT_SATURATED)));
        values.push(kv("beyond_limits", flag(JOINT_BEYOND_LIMITS)));
        values.push(kv("braked", flag(JOINT_BRAKED)));
        values.push(kv("fault", flag(JOINT_FAULT)));
        if bits & JOINT_FAULT != 0 {
            raise(DiagnosticStatus::ERROR, "drive fault".into(), &mut problems);
        }
        if bits & JOINT_BEYOND_LIMITS != 0 {
            raise(
                DiagnosticStatus::WARN,
                "beyond its record's limits".into(),
                &mut problems,
            );
        }
    }
    DiagnosticStatus {
        level,
        name: r.name.as_str().to_string(),
        message: if problems.is_empty() {
            "ok".into()
        } else {
            problems.join(", ")
        },
        hardware_id: r.identity.serial.to_string(),
        values,
    }
}

/// `modrob/modules`: a `std_msgs/String` holding a JSON array, one object per module in chain
/// order (`position` from 0 = base, `name`, `serial`, `vendor_id`, `product_code`,
/// `revision`, `kind` = `joint`/`link`/`end-effector`, and for a joint its URDF `joint` name).
/// Chosen over a custom message so any ROS 2 tool shows it.
pub fn modules(records: &[ModuleRecord], names: &[String]) -> StringMsg {
    let mut j = 0usize;
    let list: Vec<serde_json::Value> = records
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let kind = match r.kind() {
                ModuleKind::Joint => "joint",
                ModuleKind::Link => "link",
                ModuleKind::EndEffector => "end-effector",
            };
            let mut o = serde_json::json!({
                "position": i,
                "name": r.name.as_str(),
                "serial": r.identity.serial,
                "vendor_id": r.identity.vendor_id,
                "product_code": r.identity.product_code,
                "revision": r.identity.revision,
                "kind": kind,
            });
            if r.kind() == ModuleKind::Joint {
                o["joint"] = serde_json::Value::from(names.get(j).cloned().unwrap_or_default());
                j += 1;
            }
            o
        })
        .collect();
    StringMsg {
        data: serde_json::Value::from(list).to_string(),
    }
}
