//! The message types, field for field as their `.msg` definitions (CDR encodes fields in
//! order; serde names do not reach the wire).

use serde::{Deserialize, Serialize};

use crate::schema::ros_message;

/// `builtin_interfaces/Time`: seconds and nanoseconds (0..1e9) since the epoch of the clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// s.
    pub sec: i32,
    /// ns, `< 1_000_000_000`.
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds (saturating at `i32::MAX` s).
    pub fn from_ns(ns: u64) -> Time {
        Time {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// The current `CLOCK_REALTIME` (the stamp a ROS 2 node without sim time uses).
    pub fn now() -> Time {
        let ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        Time::from_ns(ns)
    }

    /// Nanoseconds (negative seconds read as 0).
    pub fn as_ns(&self) -> u64 {
        u64::try_from(self.sec).unwrap_or(0) * 1_000_000_000 + u64::from(self.nanosec)
    }
}
ros_message!(
    Time,
    "builtin_interfaces",
    "Time",
    "int32 sec\nuint32 nanosec\n",
    []
);

/// `builtin_interfaces/Duration`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Duration {
    /// s (may be negative).
    pub sec: i32,
    /// ns, `< 1_000_000_000`.
    pub nanosec: u32,
}

impl Duration {
    /// Seconds as `f64`.
    pub fn as_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }

    /// From seconds (non-finite or negative read as 0).
    pub fn from_secs_f64(s: f64) -> Duration {
        if !(s.is_finite() && s > 0.0) {
            return Duration::default();
        }
        let sec = s.floor();
        Duration {
            sec: sec.min(f64::from(i32::MAX)) as i32,
            nanosec: (((s - sec) * 1e9).round() as u32).min(999_999_999),
        }
    }
}
ros_message!(
    Duration,
    "builtin_interfaces",
    "Duration",
    "int32 sec\nuint32 nanosec\n",
    []
);

/// `std_msgs/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// When the data was taken.
    pub stamp: Time,
    /// Frame the data is in (empty for joint space).
    pub frame_id: String,
}
ros_message!(
    Header,
    "std_msgs",
    "Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
    [Time]
);

/// `std_msgs/String`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}
ros_message!(StringMsg, "std_msgs", "String", "string data\n", []);

/// `std_msgs/Bool`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Bool {
    /// The value.
    pub data: bool,
}
ros_message!(Bool, "std_msgs", "Bool", "bool data\n", []);

/// `sensor_msgs/JointState`: per joint (same order in every array) position rad (m for a
/// prismatic joint), velocity rad/s (m/s), effort N·m (N).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp: when the state was sampled.
    pub header: Header,
    /// Joint names (the URDF's).
    pub name: Vec<String>,
    /// rad (m).
    pub position: Vec<f64>,
    /// rad/s (m/s).
    pub velocity: Vec<f64>,
    /// N·m (N).
    pub effort: Vec<f64>,
}
ros_message!(
    JointState,
    "sensor_msgs",
    "JointState",
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
    [Header]
);

/// `diagnostic_msgs/KeyValue`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    /// What the value is.
    pub key: String,
    /// The value, as text.
    pub value: String,
}
ros_message!(
    KeyValue,
    "diagnostic_msgs",
    "KeyValue",
    "string key\nstring value\n",
    []
);

/// `diagnostic_msgs/DiagnosticStatus`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// [`DiagnosticStatus::OK`], `WARN`, `ERROR` or `STALE`.
    pub level: u8,
    /// What is described (`modrob/lab1/module 2`).
    pub name: String,
    /// Human-readable summary.
    pub message: String,
    /// The hardware (module serial).
    pub hardware_id: String,
    /// Details.
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    /// Level: fine.
    pub const OK: u8 = 0;
    /// Level: warning.
    pub const WARN: u8 = 1;
    /// Level: error.
    pub const ERROR: u8 = 2;
    /// Level: no recent data.
    pub const STALE: u8 = 3;
}
ros_message!(
    DiagnosticStatus,
    "diagnostic_msgs",
    "DiagnosticStatus",
    "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\nstring message\nstring hardware_id\nKeyValue[] values\n",
    [KeyValue]
);

/// `diagnostic_msgs/DiagnosticArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    /// Stamp.
    pub header: Header,
    /// One status per described part.
    pub status: Vec<DiagnosticStatus>,
}
ros_message!(
    DiagnosticArray,
    "diagnostic_msgs",
    "DiagnosticArray",
    "std_msgs/Header header\nDiagnosticStatus[] status\n",
    [Header, DiagnosticStatus]
);

/// `trajectory_msgs/JointTrajectoryPoint`: positions rad (m), velocities rad/s, accelerations
/// rad/s², effort N·m, each empty or one per joint; reached `time_from_start` after the
/// trajectory's start.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectoryPoint {
    /// rad (m).
    pub positions: Vec<f64>,
    /// rad/s (m/s).
    pub velocities: Vec<f64>,
    /// rad/s² (m/s²).
    pub accelerations: Vec<f64>,
    /// N·m (N).
    pub effort: Vec<f64>,
    /// Since the trajectory's start.
    pub time_from_start: Duration,
}
ros_message!(
    JointTrajectoryPoint,
    "trajectory_msgs",
    "JointTrajectoryPoint",
    "float64[] positions\nfloat64[] velocities\nfloat64[] accelerations\nfloat64[] effort\nbuiltin_interfaces/Duration time_from_start\n",
    [Duration]
);

/// `trajectory_msgs/JointTrajectory`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectory {
    /// Stamp (a zero stamp: start now).
    pub header: Header,
    /// The joints the points' arrays are for, in their order.
    pub joint_names: Vec<String>,
    /// Waypoints, `time_from_start` increasing.
    pub points: Vec<JointTrajectoryPoint>,
}
ros_message!(
    JointTrajectory,
    "trajectory_msgs",
    "JointTrajectory",
    "std_msgs/Header header\nstring[] joint_names\nJointTrajectoryPoint[] points\n",
    [Header, JointTrajectoryPoint]
);
