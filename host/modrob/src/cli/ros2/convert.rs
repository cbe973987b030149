//! The loop's iceoryx2 samples as ROS 2 messages: joint states, diagnostics, the module table.

use modrob_ros2::msg::{
    DiagnosticArray, DiagnosticStatus, Header, JointState, KeyValue, StringMsg, Time,
};
use modrob_rt::payload::{
    ArmEvent, ArmState, ArmStatus, JOINT_BEYOND_LIMITS, JOINT_BRAKED, JOINT_FAULT, JOINT_SATURATED,
    JointState as LoopState, TorqueCommand, controller_name,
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

/// `diagnostic_msgs/DiagnosticArray`: one status for the arm (state, last event, deadline
/// misses, safe stops, owner), one per joint module (its state bits), one for the bridge.
pub fn diagnostics(
    arm: &str,
    records: &[ModuleRecord],
    names: &[String],
    status: &ArmStatus,
    st: Option<&LoopState>,
    notes: &BridgeNotes,
    stamp: Time,
) -> DiagnosticArray {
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
    for r in records {
        if r.kind() != ModuleKind::Joint {
            continue;
        }
        let bits = st
            .map(|s| s.status.get(j).copied().unwrap_or(0))
            .unwrap_or(0);
        let flag = |b: u16| (bits & b != 0).to_string();
        let fault = bits & JOINT_FAULT != 0;
        let beyond = bits & JOINT_BEYOND_LIMITS != 0;
        out.push(DiagnosticStatus {
            level: if fault {
                DiagnosticStatus::ERROR
            } else if beyond {
                DiagnosticStatus::WARN
            } else {
                DiagnosticStatus::OK
            },
            name: format!("modrob/{arm}/{}", names.get(j).map_or("?", |s| s.as_str())),
            message: if fault {
                "drive fault".into()
            } else if beyond {
                "beyond its record's limits".into()
            } else {
                "ok".into()
            },
            hardware_id: format!("serial {}", r.identity.serial),
            values: vec![
                kv("module", r.name.as_str()),
                kv("serial", r.identity.serial),
                kv("saturated", flag(JOINT_SATURATED)),
                kv("beyond_limits", flag(JOINT_BEYOND_LIMITS)),
                kv("braked", flag(JOINT_BRAKED)),
                kv("fault", flag(JOINT_FAULT)),
            ],
        });
        j += 1;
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
