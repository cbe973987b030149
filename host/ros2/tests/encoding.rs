//! The CDR bytes and schemas against a foreign implementation: every expected byte string below
//! was produced by Cyclone DDS's Python binding (`cyclonedds` 11.0.1, `IdlStruct.serialize()`,
//! types of `tests/py/ros2_types.py`), not by this crate.

use modrob_ros2::msg::*;
use modrob_ros2::{CdrError, RosMessage, decode, encode};

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn joint_state() -> JointState {
    JointState {
        header: Header {
            stamp: Time {
                sec: 7,
                nanosec: 500,
            },
            frame_id: "base".into(),
        },
        name: vec!["j1".into(), "joint_2".into()],
        position: vec![0.5, -1.25],
        velocity: vec![2.0, 0.0],
        effort: vec![],
    }
}

// JointState(Header(Time(7, 500), "base"), ["j1", "joint_2"], [0.5, -1.25], [2.0, 0.0], [])
const JOINT_STATE_CYCLONE: &str = "0001000007000000f401000005000000626173650000000002000000030000006a310000080000006a6f696e745f320002000000000000000000e03f000000000000f4bf02000000000000000000000000000040000000000000000000000000";

// JointTrajectory(Header(Time(1,2),''), ['a','b'], [P([0.1,0.2],[],[],[],Duration(1,5e8)),
// P([0.3,-0.4],[0.0,1.0],[],[],Duration(2,0))])
const TRAJECTORY_CYCLONE: &str = "000100000100000002000000010000000000000002000000020000006100000002000000620000000200000002000000000000009a9999999999b93f9a9999999999c93f000000000000000000000000010000000065cd1d02000000333333333333d33f9a9999999999d9bf02000000000000000000000000000000000000000000f03f00000000000000000200000000000000";

// DiagnosticArray(Header(Time(3,4),'x'), [DiagnosticStatus(2,'modrob/a','late','17',[KeyValue('k','v')])])
const DIAGNOSTICS_CYCLONE: &str = "00010000030000000400000002000000780000000100000002000000090000006d6f64726f622f6100000000050000006c61746500000000030000003137000001000000020000006b000000020000007600";

fn trajectory() -> JointTrajectory {
    JointTrajectory {
        header: Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: String::new(),
        },
        joint_names: vec!["a".into(), "b".into()],
        points: vec![
            JointTrajectoryPoint {
                positions: vec![0.1, 0.2],
                time_from_start: Duration {
                    sec: 1,
                    nanosec: 500_000_000,
                },
                ..Default::default()
            },
            JointTrajectoryPoint {
                positions: vec![0.3, -0.4],
                velocities: vec![0.0, 1.0],
                time_from_start: Duration { sec: 2, nanosec: 0 },
                ..Default::default()
            },
        ],
    }
}

#[test]
fn joint_state_encodes_like_cyclone_dds() {
    assert_eq!(encode(&joint_state()).unwrap(), hex(JOINT_STATE_CYCLONE));
    assert_eq!(
        decode::<JointState>(&hex(JOINT_STATE_CYCLONE)).unwrap(),
        joint_state()
    );
}

#[test]
fn trajectory_decodes_what_cyclone_dds_sends() {
    assert_eq!(
        decode::<JointTrajectory>(&hex(TRAJECTORY_CYCLONE)).unwrap(),
        trajectory()
    );
    assert_eq!(encode(&trajectory()).unwrap(), hex(TRAJECTORY_CYCLONE));
}

#[test]
fn diagnostics_encode_like_cyclone_dds() {
    let d = DiagnosticArray {
        header: Header {
            stamp: Time { sec: 3, nanosec: 4 },
            frame_id: "x".into(),
        },
        status: vec![DiagnosticStatus {
            level: DiagnosticStatus::ERROR,
            name: "modrob/a".into(),
            message: "late".into(),
            hardware_id: "17".into(),
            values: vec![KeyValue {
                key: "k".into(),
                value: "v".into(),
            }],
        }],
    };
    // Cyclone leaves no trailing padding after the last string; compare the encoded body.
    assert_eq!(encode(&d).unwrap(), hex(DIAGNOSTICS_CYCLONE));
    assert_eq!(
        decode::<DiagnosticArray>(&hex(DIAGNOSTICS_CYCLONE)).unwrap(),
        d
    );
}

#[test]
fn bad_bytes_name_the_type_and_the_place() {
    let e = decode::<JointState>(&[0, 1]).unwrap_err();
    assert!(matches!(e, CdrError::Short { len: 2, .. }), "{e}");
    assert!(e.to_string().contains("sensor_msgs/msg/JointState"), "{e}");
    let mut b = hex(JOINT_STATE_CYCLONE);
    b[1] = 0x00; // CDR_BE
    let e = decode::<JointState>(&b).unwrap_err();
    assert!(e.to_string().contains("at byte 0"), "{e}");
    let b = hex(JOINT_STATE_CYCLONE);
    let e = decode::<JointState>(&b[..30]).unwrap_err();
    assert!(matches!(e, CdrError::Body { .. }), "{e}");
}

#[test]
fn names_are_the_dds_and_ros_names() {
    assert_eq!(JointState::DDS_NAME, "sensor_msgs::msg::dds_::JointState_");
    assert_eq!(JointState::ROS_NAME, "sensor_msgs/msg/JointState");
    assert_eq!(
        JointTrajectoryPoint::DDS_NAME,
        "trajectory_msgs::msg::dds_::JointTrajectoryPoint_"
    );
    assert_eq!(StringMsg::DDS_NAME, "std_msgs::msg::dds_::String_");
    assert_eq!(
        DiagnosticArray::DDS_NAME,
        "diagnostic_msgs::msg::dds_::DiagnosticArray_"
    );
}

/// The layout rosbag2 writes (`MSG: pkg/Type` after a line of 80 `=`), each dependency once.
#[test]
fn schema_lists_every_dependency_once() {
    let sep = "=".repeat(80);
    let expected = format!(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n\
         {sep}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
         {sep}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    );
    assert_eq!(JointState::schema(), expected);
    let t = JointTrajectory::schema();
    assert_eq!(
        t.matches("MSG: builtin_interfaces/Time\n").count(),
        1,
        "{t}"
    );
    assert_eq!(
        t.matches("MSG: builtin_interfaces/Duration\n").count(),
        1,
        "{t}"
    );
    assert_eq!(
        t.matches("MSG: trajectory_msgs/JointTrajectoryPoint\n")
            .count(),
        1,
        "{t}"
    );
}
