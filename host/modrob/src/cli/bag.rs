//! `--record FILE.mcap` of `modrob experiment` and `modrob demo`: the run as a ROS 2 bag in
//! MCAP (`modrob_ros2::bag`, CDR and `ros2msg` schemas: the topics and types of `modrob ros2`),
//! written from the run's trace after the simulated run — nothing of it is in the control loop.
//!
//! | topic | type | per row of `run.csv` |
//! |---|---|---|
//! | `/joint_states` | `sensor_msgs/JointState` | position `q`, velocity `dq`, effort `tau` (applied torque) |
//! | `/modrob/reference` | `sensor_msgs/JointState` | position `q_d`, velocity `dq_d`, effort `tau_model` (the model's torque along the reference) |
//! | `/modrob/commanded_torque` | `sensor_msgs/JointState` | effort `tau` only |
//! | `/robot_description` | `std_msgs/String` | once: the URDF |
//! | `/modrob/modules` | `std_msgs/String` | once: the module table (JSON, as `modrob ros2`) |
//! | `/modrob/events` | `std_msgs/String` | JSON events: `start`, `commissioned`, `end` (with the stop reason) |
//!
//! Stamps: the wall clock at the start of the recording plus the row's `t_s` (so a row's
//! stamp minus the first stamp is its `t_s`, to the nanosecond).

use std::path::Path;

use anyhow::Context;
use modrob_lab::experiment::ExperimentResult;
use modrob_lab::experiment::trace::Column;
use modrob_model::{Model, SynthesisOptions};
use modrob_ros2::bag::Bag;
use modrob_ros2::msg::{Header, JointState, StringMsg, Time};
use protocol::record::ModuleRecord;

/// Messages written per topic.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct BagStats {
    /// `/joint_states` messages (one per trace row).
    pub joint_states: u64,
    /// Every message.
    pub messages: u64,
    /// File size, bytes.
    pub bytes: u64,
}

/// Writes the bag of run `r` on the assembly of `records` to `path`.
pub fn write_run(
    path: &Path,
    records: &[ModuleRecord],
    r: &ExperimentResult,
) -> anyhow::Result<BagStats> {
    let Some(tr) = r.trace.as_ref() else {
        anyhow::bail!("the run has no trace to record");
    };
    let model = Model::from_records(records, &SynthesisOptions::default())
        .context("synthesizing the model for the bag's URDF")?;
    let names = modrob_model::urdf::joint_names(&model);
    let n = tr.dof().min(names.len());
    let t0 = Time::now().as_ns();
    let mut bag = Bag::create(path)?;
    bag.add_topic::<JointState>("/joint_states")?;
    bag.add_topic::<JointState>("/modrob/reference")?;
    bag.add_topic::<JointState>("/modrob/commanded_torque")?;
    bag.add_topic::<StringMsg>("/robot_description")?;
    bag.add_topic::<StringMsg>("/modrob/modules")?;
    bag.add_topic::<StringMsg>("/modrob/events")?;
    let mut stats = BagStats::default();
    let event = |v: serde_json::Value| StringMsg {
        data: v.to_string(),
    };
    bag.write(
        "/robot_description",
        &StringMsg {
            data: modrob_model::urdf::to_urdf(&model, &r.assembly),
        },
        t0,
    )?;
    bag.write(
        "/modrob/modules",
        &crate::cli::ros2::modules_message(records, &names),
        t0,
    )?;
    bag.write(
        "/modrob/events",
        &event(serde_json::json!({
            "event": "start", "assembly": r.assembly, "controller": r.controller,
            "rate_hz": r.rate_hz, "duration_s": r.duration_s,
        })),
        t0,
    )?;
    stats.messages += 3;
    if let Some(c) = &r.commissioning {
        bag.write(
            "/modrob/events",
            &event(serde_json::json!({
                "event": "commissioned", "modules": c.modules.len(), "frames": c.frames,
                "bus_ms": c.bus_ms,
            })),
            t0,
        )?;
        stats.messages += 1;
    }
    let col = |k: usize, c: Column| (0..n).map(|j| tr.value(k, c, j)).collect::<Vec<f64>>();
    let mut last_ns = t0;
    for k in 0..tr.len() {
        let t_ns = t0 + (tr.time(k) * 1e9).round() as u64;
        last_ns = t_ns;
        let header = Header {
            stamp: Time::from_ns(t_ns),
            frame_id: String::new(),
        };
        let js = |position, velocity, effort| JointState {
            header: header.clone(),
            name: names[..n].to_vec(),
            position,
            velocity,
            effort,
        };
        bag.write(
            "/joint_states",
            &js(
                col(k, Column::Q),
                col(k, Column::Dq),
                col(k, Column::Torque),
            ),
            t_ns,
        )?;
        bag.write(
            "/modrob/reference",
            &js(
                col(k, Column::DesiredQ),
                col(k, Column::DesiredDq),
                col(k, Column::ModelTorque),
            ),
            t_ns,
        )?;
        bag.write(
            "/modrob/commanded_torque",
            &js(Vec::new(), Vec::new(), col(k, Column::Torque)),
            t_ns,
        )?;
        stats.joint_states += 1;
        stats.messages += 3;
    }
    bag.write(
        "/modrob/events",
        &event(serde_json::json!({
            "event": "end", "stable": r.stable, "stop_reason": r.stop_reason,
        })),
        last_ns,
    )?;
    stats.messages += 1;
    bag.finish()?;
    stats.bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    Ok(stats)
}
