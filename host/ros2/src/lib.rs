//! ROS 2 messages for modrob, defined once: the serde types, their DDS type names, their
//! `ros2msg` schema text, and their CDR encoding.
//!
//! The DDS node (`modrob ros2`, through `ros2-client`/RustDDS) and the MCAP recorder both
//! serialize these types with the same encoder, `cdr-encoding` (the crate RustDDS uses):
//! OMG CDR version 1 (XCDR1), little-endian, behind the 4-byte RTPS encapsulation header
//! `00 01 00 00` (`CDR_LE`) — the bytes a ROS 2 subscriber and `ros2 bag` expect.
//!
//! | type | ROS name | DDS type name |
//! |---|---|---|
//! | [`msg::Time`] | `builtin_interfaces/msg/Time` | `builtin_interfaces::msg::dds_::Time_` |
//! | [`msg::Duration`] | `builtin_interfaces/msg/Duration` | `builtin_interfaces::msg::dds_::Duration_` |
//! | [`msg::Header`] | `std_msgs/msg/Header` | `std_msgs::msg::dds_::Header_` |
//! | [`msg::StringMsg`] | `std_msgs/msg/String` | `std_msgs::msg::dds_::String_` |
//! | [`msg::Bool`] | `std_msgs/msg/Bool` | `std_msgs::msg::dds_::Bool_` |
//! | [`msg::JointState`] | `sensor_msgs/msg/JointState` | `sensor_msgs::msg::dds_::JointState_` |
//! | [`msg::KeyValue`] | `diagnostic_msgs/msg/KeyValue` | `diagnostic_msgs::msg::dds_::KeyValue_` |
//! | [`msg::DiagnosticStatus`] | `diagnostic_msgs/msg/DiagnosticStatus` | `diagnostic_msgs::msg::dds_::DiagnosticStatus_` |
//! | [`msg::DiagnosticArray`] | `diagnostic_msgs/msg/DiagnosticArray` | `diagnostic_msgs::msg::dds_::DiagnosticArray_` |
//! | [`msg::JointTrajectoryPoint`] | `trajectory_msgs/msg/JointTrajectoryPoint` | `trajectory_msgs::msg::dds_::JointTrajectoryPoint_` |
//! | [`msg::JointTrajectory`] | `trajectory_msgs/msg/JointTrajectory` | `trajectory_msgs::msg::dds_::JointTrajectory_` |
//!
//! Nothing here is real-time: encoding allocates.

pub mod bag;
pub mod cdr;
pub mod msg;
pub mod schema;

pub use cdr::{CdrError, decode, encode};
pub use schema::RosMessage;
