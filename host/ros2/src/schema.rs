//! What a foreign tool needs to know of a message type: its ROS and DDS names and its
//! `ros2msg` definition (the text rosbag2 writes into an MCAP schema record).

/// A ROS 2 message type.
pub trait RosMessage {
    /// Package, `sensor_msgs`.
    const PACKAGE: &'static str;
    /// Type, `JointState`.
    const TYPE: &'static str;
    /// `sensor_msgs/JointState` (how a `ros2msg` schema names a dependency).
    const MSG_NAME: &'static str;
    /// `sensor_msgs/msg/JointState` (an MCAP schema name, what `ros2 topic info` prints).
    const ROS_NAME: &'static str;
    /// `sensor_msgs::msg::dds_::JointState_` (the DDS type name on the wire).
    const DDS_NAME: &'static str;
    /// The `.msg` text of this type alone (comments dropped).
    const DEFINITION: &'static str;
    /// Every type the definition uses, transitively, each once, as `(pkg/Type, .msg text)`.
    fn dependencies() -> Vec<(&'static str, &'static str)>;

    /// The `ros2msg` schema: the definition, then per dependency a line of 80 `=`, a line
    /// `MSG: pkg/Type` and its definition (the layout rosbag2 writes and `rosbags`, Foxglove and
    /// PlotJuggler parse).
    fn schema() -> String {
        let mut s = String::from(Self::DEFINITION);
        for (name, def) in Self::dependencies() {
            s.push_str(&"=".repeat(80));
            s.push('\n');
            s.push_str("MSG: ");
            s.push_str(name);
            s.push('\n');
            s.push_str(def);
        }
        s
    }
}

/// Implements [`RosMessage`] for `$t` = `$pkg/$name` with definition `$def` and the
/// dependency types `$dep`, whose own dependencies follow them.
macro_rules! ros_message {
    ($t:ty, $pkg:literal, $name:literal, $def:expr, [$($dep:ty),*]) => {
        impl $crate::schema::RosMessage for $t {
            const PACKAGE: &'static str = $pkg;
            const TYPE: &'static str = $name;
            const MSG_NAME: &'static str = concat!($pkg, "/", $name);
            const ROS_NAME: &'static str = concat!($pkg, "/msg/", $name);
            const DDS_NAME: &'static str = concat!($pkg, "::msg::dds_::", $name, "_");
            const DEFINITION: &'static str = $def;
            #[allow(unused_mut)]
            fn dependencies() -> Vec<(&'static str, &'static str)> {
                let mut out: Vec<(&'static str, &'static str)> = Vec::new();
                $(
                    let name = <$dep as $crate::schema::RosMessage>::MSG_NAME;
                    if !out.iter().any(|(n, _)| *n == name) {
                        out.push((name, <$dep as $crate::schema::RosMessage>::DEFINITION));
                    }
                    for d in <$dep as $crate::schema::RosMessage>::dependencies() {
                        if !out.iter().any(|(n, _)| *n == d.0) {
                            out.push(d);
                        }
                    }
                )*
                out
            }
        }
    };
}
pub(crate) use ros_message;
