//! A `trajectory_msgs/JointTrajectory` from ROS 2 as a table the controller can follow,
//! checked exactly like `modrob control --trajectory FILE.csv` (clamped cubic spline through
//! the positions, start where the arm is, every 1 ms against the records' position, velocity
//! and torque limits: [`MotionRequest::resolve`]).
//!
//! ROS semantics: `joint_names` in any order (or empty: the arm's order); a first point at
//! `time_from_start > 0` means "from where the arm is now", so the current position is put in
//! front at `t = 0`. Velocities, accelerations and efforts of the points are ignored (the
//! spline has zero velocity at both ends and is C² in between).

use modrob_model::Model;
use modrob_model::control::SplineTable;
use modrob_ros2::msg::JointTrajectory;
use modrob_rt::control_loop::MotionRequest;
use modrob_rt::payload::{MAX_TRAJECTORY_POINTS, TRAJECTORY_TABLE, TrajectoryRequest};

/// The checked request for the controller, or why the trajectory is refused (names the point
/// and joint).
pub fn to_request(
    msg: &JointTrajectory,
    joint_names: &[String],
    model: &Model,
    model_hash: u64,
    q_now: &[f64],
) -> Result<TrajectoryRequest, String> {
    let n = joint_names.len();
    // Column of each message joint in the arm's order.
    let order: Vec<usize> = if msg.joint_names.is_empty() {
        (0..n).collect()
    } else {
        if msg.joint_names.len() != n {
            return Err(format!(
                "joint_names has {} names, the arm has {n} joints ({})",
                msg.joint_names.len(),
                joint_names.join(", ")
            ));
        }
        let mut order = Vec::with_capacity(n);
        for (i, name) in msg.joint_names.iter().enumerate() {
            let Some(j) = joint_names.iter().position(|a| a == name) else {
                return Err(format!(
                    "joint_names[{i}] {name:?} is not a joint of this arm ({})",
                    joint_names.join(", ")
                ));
            };
            if order.contains(&j) {
                return Err(format!("joint_names[{i}] {name:?} appears twice"));
            }
            order.push(j);
        }
        order
    };
    if msg.points.is_empty() {
        return Err("no points".into());
    }
    let mut rows: Vec<Vec<f64>> = Vec::with_capacity(msg.points.len() + 1);
    let first_t = msg.points[0].time_from_start.as_secs_f64();
    if first_t > 0.0 {
        let mut r = Vec::with_capacity(n + 1);
        r.push(0.0);
        r.extend_from_slice(&q_now[..n]);
        rows.push(r);
    }
    for (p, point) in msg.points.iter().enumerate() {
        if point.positions.len() != n {
            return Err(format!(
                "point {p}: {} positions, the arm has {n} joints",
                point.positions.len()
            ));
        }
        if point.time_from_start.nanosec >= 1_000_000_000 || point.time_from_start.sec < 0 {
            return Err(format!(
                "point {p}: time_from_start {} s {} ns is not a valid non-negative duration",
                point.time_from_start.sec, point.time_from_start.nanosec
            ));
        }
        let mut r = vec![0.0; n + 1];
        r[0] = point.time_from_start.as_secs_f64();
        for (i, &j) in order.iter().enumerate() {
            r[1 + j] = point.positions[i];
        }
        rows.push(r);
    }
    if rows.len() > MAX_TRAJECTORY_POINTS {
        return Err(format!(
            "{} points (with the start), the trajectory service carries at most {MAX_TRAJECTORY_POINTS}",
            rows.len()
        ));
    }
    let table = SplineTable::new("joint_trajectory", &rows).map_err(|e| e.to_string())?;
    MotionRequest::Table(table)
        .resolve(model, &q_now[..n], None)
        .map_err(|e| e.to_string())?;
    let mut req = TrajectoryRequest::ZERO;
    req.kind = TRAJECTORY_TABLE;
    req.model_hash = model_hash;
    req.n = n as u32;
    req.points = rows.len() as u32;
    req.pid = std::process::id();
    for (i, r) in rows.iter().enumerate() {
        req.t_s[i] = r[0];
        req.q[i][..n].copy_from_slice(&r[1..]);
    }
    Ok(req)
}
