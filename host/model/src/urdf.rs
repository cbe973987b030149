//! URDF export of a synthesized [`Model`]: loads in Pinocchio, yourdfpy and urdfdom
//! (`check_urdf`), shows the arm in RViz and meshcat, and declares it to ros2_control.
//!
//! Link tree (names from the modules; a name is sanitized to `[A-Za-z0-9_]`, e.g. `PB1.1` →
//! `PB1_1`):
//!
//! ```text
//! base_link (world W) —fixed B→ body0_<modules> (D-H frame 0, body 0)
//!   —joint<k>_<MODULE> (Tz(−p) Rz(γ), then Rz(q) / Tz(q))→ body<k>_<modules>
//!   —fixed Tx(a) Rx(α) Tz(n)→ dh<k> (D-H frame k, no mass) → joint<k+1>_… | tool
//! ```
//!
//! `body<k>_<modules>` is rigid body k of the model, named by the modules it is made of
//! ([`Model::body_modules`]: body 0 = leading links + joint 1; body k = joint k, the links after
//! it, joint k+1), e.g. `body2_PB1_2_L1_PB2_1`. Its frame is joint k's moving frame (on joint k's
//! axis); its inertial is body k's mass, centre of mass and inertia about the centre of mass,
//! given in D-H frame k axes and placed by the inertial origin `Tx(a) Rx(α) Tz(n)`.
//!
//! Geometry (`<visual>` and the same `<collision>`), primitives sized from the kinematic
//! parameters: a cylinder on each joint axis (a box for a prismatic joint) and link tubes
//! (cylinders) along the D-H path of each body — from joint k along the common normal `a`, then
//! along z_k by `n − p_{k+1}` to joint k+1 (the last body: to the tool frame). A tube's radius is
//! a tenth of its body's path length, within 15–50 mm; a joint cylinder's is 1.3 × the thicker
//! adjacent tube, its length twice its radius.
//!
//! Limits: `<limit lower upper velocity effort>` are the record's position limits (raw joint
//! coordinate q, without δ^J), velocity limit and torque limit (URDF requires all four for
//! revolute and prismatic joints). A velocity limit equal to
//! [`UrdfOptions::placeholder_velocity_limit`] (the characterization file's default, not a
//! data-sheet value) is flagged in an XML comment next to it. Joint
//! `<dynamics damping=β_v friction=β_c/>`.
//!
//! URDF has no rotor inertia: the reflected `k_r² I_m` of each joint is written as an XML comment
//! only (Pinocchio: set `model.armature`).
//!
//! `<ros2_control name=… type="system">`: one `<joint>` per joint with command interface
//! `effort` (min/max = ∓ the record's torque limit) and state interfaces `position` and
//! `velocity`; the hardware plugin is ros2_control's `mock_components/GenericSystem`, to be
//! replaced by the CANopen system of the deployment (e.g. ros2_canopen's).

use std::fmt::Write;

use nalgebra::{Matrix3, Matrix4, Rotation3, Unit, Vector3};
use protocol::record::JointType;

use super::arm::{Body, Model};
use super::transform::{rot, rx, trans, tx, tz};

/// One moving joint of the URDF [`to_urdf`] writes: its name (`joint<k>_<MODULE>`, the module
/// name sanitized to `[A-Za-z0-9_]`), parent link (`body0_…` for joint 1, else `dh<k−1>`) and
/// child link (`body<k>_…`). The child's pose in the parent at joint value q is
/// `Tz(−p) Rz(γ + q)` (revolute) or `Tz(−p + q) Rz(γ)` (prismatic), with p, γ of D-H row k.
#[derive(Clone, Debug, PartialEq)]
pub struct UrdfJoint {
    pub name: String,
    pub parent: String,
    pub child: String,
}

/// The moving joints of the model's URDF, base first (names as [`to_urdf`] writes them).
pub fn urdf_joints(model: &Model) -> Vec<UrdfJoint> {
    (1..=model.dof())
        .map(|k| UrdfJoint {
            name: joint_name(model, k),
            parent: if k == 1 {
                body_name(model, 0)
            } else {
                format!("dh{}", k - 1)
            },
            child: body_name(model, k),
        })
        .collect()
}

/// `body<k>_<modules>` (`body<k>` for a body of no module).
fn body_name(model: &Model, k: usize) -> String {
    let mods: Vec<String> = model
        .body_modules()
        .get(k)
        .map(|m| m.iter().map(|s| sanitize(s)).collect())
        .unwrap_or_default();
    if mods.is_empty() {
        format!("body{k}")
    } else {
        format!("body{k}_{}", mods.join("_"))
    }
}

/// `joint<k>_<MODULE>` of joint k (1-based).
fn joint_name(model: &Model, k: usize) -> String {
    format!("joint{k}_{}", sanitize(&model.joints()[k - 1].name))
}

/// Export options.
#[derive(Clone, Debug, PartialEq)]
pub struct UrdfOptions {
    /// Robot name.
    pub name: String,
    /// The velocity limit a characterization file writes when it gives none (rad/s, or m/s), if
    /// known: a joint whose limit equals it (within f32 rounding) gets a comment saying so.
    pub placeholder_velocity_limit: Option<f64>,
}

/// Thinnest and thickest link tube, m.
const TUBE_RADIUS_M: (f64, f64) = (0.015, 0.05);

fn xyz(v: &Vector3<f64>) -> String {
    format!("{} {} {}", v.x, v.y, v.z)
}

fn rpy(r: &Matrix3<f64>) -> String {
    let (r, p, y) = Rotation3::from_matrix_unchecked(*r).euler_angles();
    format!("{r} {p} {y}")
}

fn origin(m: &Matrix4<f64>) -> String {
    format!(
        "<origin xyz=\"{}\" rpy=\"{}\"/>",
        xyz(&trans(m)),
        rpy(&rot(m))
    )
}

/// `<inertial>` of body `b` (CoM and inertia in the axes of the frame `f` places, `f` relative to
/// the link frame).
fn inertial(out: &mut String, b: &Body, f: &Matrix4<f64>) {
    let i: &Matrix3<f64> = &b.inertia_com;
    let c = trans(f) + rot(f) * b.com;
    let _ = writeln!(
        out,
        "    <inertial>\n      <origin xyz=\"{}\" rpy=\"{}\"/>\n      <mass value=\"{}\"/>\n      <inertia ixx=\"{}\" ixy=\"{}\" ixz=\"{}\" iyy=\"{}\" iyz=\"{}\" izz=\"{}\"/>\n    </inertial>",
        xyz(&c),
        rpy(&rot(f)),
        b.mass,
        i[(0, 0)],
        i[(0, 1)],
        i[(0, 2)],
        i[(1, 1)],
        i[(1, 2)],
        i[(2, 2)]
    );
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// `s` with every character outside `[A-Za-z0-9_]` replaced by `_` (ROS frame names).
fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// One primitive of a link's geometry, in the link frame.
enum Shape {
    /// Cylinder along its local z.
    Cylinder { radius: f64, length: f64 },
    /// Box with these edge lengths.
    Box { size: Vector3<f64> },
}

struct Geometry {
    shape: Shape,
    placement: Matrix4<f64>,
    material: &'static str,
}

/// The transform placing a primitive's local z along `p0 → p1`, centred between them.
fn along(p0: &Vector3<f64>, p1: &Vector3<f64>) -> Option<(Matrix4<f64>, f64)> {
    let d = p1 - p0;
    let len = d.norm();
    if len < 1e-6 {
        return None;
    }
    let z = Vector3::z();
    let dir = d / len;
    let r = Rotation3::rotation_between(&z, &dir).unwrap_or_else(|| {
        // Antiparallel: a half turn about x.
        Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::x()), std::f64::consts::PI)
    });
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&((p0 + p1) / 2.0));
    Some((m, len))
}

/// Tube radius of a body whose D-H path is `len` long, m.
fn tube_radius(len: f64) -> f64 {
    (0.1 * len).clamp(TUBE_RADIUS_M.0, TUBE_RADIUS_M.1)
}

/// The path of a body as points in its link frame.
fn path_length(points: &[Vector3<f64>]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

fn tubes(points: &[Vector3<f64>], radius: f64, material: &'static str) -> Vec<Geometry> {
    points
        .windows(2)
        .filter_map(|w| along(&w[0], &w[1]))
        .map(|(placement, length)| Geometry {
            shape: Shape::Cylinder { radius, length },
            placement,
            material,
        })
        .collect()
}

fn write_geometry(out: &mut String, geometry: &[Geometry]) {
    for g in geometry {
        let shape = match &g.shape {
            Shape::Cylinder { radius, length } => {
                format!("<cylinder radius=\"{radius}\" length=\"{length}\"/>")
            }
            Shape::Box { size } => format!("<box size=\"{}\"/>", xyz(size)),
        };
        let o = origin(&g.placement);
        let _ = writeln!(
            out,
            "    <visual>\n      {o}\n      <geometry>{shape}</geometry>\n      <material name=\"{}\"/>\n    </visual>\n    <collision>\n      {o}\n      <geometry>{shape}</geometry>\n    </collision>",
            g.material
        );
    }
}

/// The URDF's joint names of `model`'s joints, in chain order: `joint<k>_<module name>` (k from
/// 1, the name's characters outside `[A-Za-z0-9_]` as `_`) — the names `sensor_msgs/JointState`
/// carries for this arm.
pub fn joint_names(model: &Model) -> Vec<String> {
    (1..=model.dof()).map(|k| joint_name(model, k)).collect()
}

/// The URDF document of `model`, robot name `name`, without placeholder knowledge.
pub fn to_urdf(model: &Model, name: &str) -> String {
    to_urdf_with(
        model,
        &UrdfOptions {
            name: name.to_string(),
            placeholder_velocity_limit: None,
        },
    )
}

/// The URDF document of `model` (see the module documentation).
pub fn to_urdf_with(model: &Model, opts: &UrdfOptions) -> String {
    let n = model.dof();
    let rows = model.dh();
    let joints = model.joints();
    let body_name = |k: usize| body_name(model, k);
    let joint_name = |k: usize| joint_name(model, k);
    // F_k = Tx(a) Rx(α) Tz(n): D-H frame k in joint k's moving frame.
    let f = |k: usize| {
        let r = &rows[k - 1];
        tx(r.a) * rx(r.alpha) * tz(r.n)
    };

    // Paths of the bodies in their link frames, body 0 in D-H frame 0: to the next joint's axis
    // point (Tz(−p_{k+1}) of D-H frame k), the last body to the tool frame.
    let mut paths: Vec<Vec<Vector3<f64>>> = Vec::with_capacity(n + 1);
    let world_in_0 = model
        .base()
        .try_inverse()
        .map(|b| trans(&b))
        .unwrap_or_else(Vector3::zeros);
    paths.push(vec![world_in_0, Vector3::new(0.0, 0.0, -rows[0].p)]);
    for k in 1..=n {
        let r = &rows[k - 1];
        let fk = f(k);
        let mut p = vec![Vector3::zeros(), Vector3::new(r.a, 0.0, 0.0)];
        match rows.get(k) {
            Some(next) => p.push(trans(&(fk * tz(-next.p)))),
            None => {
                p.push(trans(&fk));
                p.push(trans(&(fk * model.tool())));
            }
        }
        paths.push(p);
    }
    let radii: Vec<f64> = paths.iter().map(|p| tube_radius(path_length(p))).collect();

    let mut o = String::new();
    let _ = writeln!(o, "<?xml version=\"1.0\"?>");
    let _ = writeln!(
        o,
        "<!-- Generated by modrob from module records (synthesis.md). Units SI. Links are the model's rigid bodies, named by the modules they are made of; geometry: primitives sized from the D-H parameters. URDF has no rotor inertia: reflected k_r^2 I_m per joint is listed below only. -->"
    );
    let _ = writeln!(o, "<robot name=\"{}\">", xml_escape(&opts.name));
    let _ = writeln!(
        o,
        "  <material name=\"joint\"><color rgba=\"0.25 0.25 0.28 1\"/></material>\n  <material name=\"link\"><color rgba=\"0.55 0.7 0.85 1\"/></material>\n  <material name=\"base\"><color rgba=\"0.6 0.6 0.6 1\"/></material>"
    );
    let _ = writeln!(o, "  <link name=\"base_link\"/>");
    let _ = writeln!(
        o,
        "  <!-- body 0: {} -->",
        xml_escape(
            &model
                .body_modules()
                .first()
                .map(|m| m.join(", "))
                .unwrap_or_default()
        )
    );
    let _ = writeln!(o, "  <link name=\"{}\">", body_name(0));
    inertial(&mut o, model.base_body(), &Matrix4::identity());
    write_geometry(&mut o, &tubes(&paths[0], radii[0], "base"));
    let _ = writeln!(o, "  </link>");
    let _ = writeln!(
        o,
        "  <joint name=\"base_fixed\" type=\"fixed\">\n    <parent link=\"base_link\"/>\n    <child link=\"{}\"/>\n    {}\n  </joint>",
        body_name(0),
        origin(model.base())
    );
    for k in 1..=n {
        let (row, body, j) = (&rows[k - 1], &model.bodies()[k - 1], &joints[k - 1]);
        let kind = match row.joint {
            JointType::Revolute => "revolute",
            JointType::Prismatic => "prismatic",
        };
        let parent = if k == 1 {
            body_name(0)
        } else {
            format!("dh{}", k - 1)
        };
        let _ = writeln!(
            o,
            "  <!-- joint {k}: module {} (serial {}), rotor k_r^2 I_m = {} -->",
            xml_escape(&j.name),
            j.serial,
            j.rotor
        );
        let placeholder = opts
            .placeholder_velocity_limit
            .is_some_and(|v| (f64::from(v as f32) - j.velocity_limit).abs() <= 1e-12 * v.abs());
        if placeholder {
            let _ = writeln!(
                o,
                "  <!-- joint {k}: velocity limit {} is the characterization file's default (not from a data sheet) -->",
                j.velocity_limit
            );
        }
        let _ = writeln!(
            o,
            "  <joint name=\"{}\" type=\"{kind}\">\n    <parent link=\"{parent}\"/>\n    <child link=\"{}\"/>\n    <origin xyz=\"0 0 {}\" rpy=\"0 0 {}\"/>\n    <axis xyz=\"0 0 1\"/>\n    <limit lower=\"{}\" upper=\"{}\" velocity=\"{}\" effort=\"{}\"/>\n    <dynamics damping=\"{}\" friction=\"{}\"/>\n  </joint>",
            joint_name(k),
            body_name(k),
            -row.p,
            row.gamma,
            j.lower,
            j.upper,
            j.velocity_limit,
            j.torque_limit,
            j.viscous,
            j.coulomb
        );
        let _ = writeln!(
            o,
            "  <!-- body {k}: {} -->",
            xml_escape(
                &model
                    .body_modules()
                    .get(k)
                    .map(|m| m.join(", "))
                    .unwrap_or_default()
            )
        );
        let _ = writeln!(o, "  <link name=\"{}\">", body_name(k));
        let fk = f(k);
        inertial(&mut o, body, &fk);
        let r_joint = 1.3 * radii[k - 1].max(radii[k]);
        let joint_shape = match row.joint {
            JointType::Revolute => Shape::Cylinder {
                radius: r_joint,
                length: 2.0 * r_joint,
            },
            JointType::Prismatic => Shape::Box {
                size: Vector3::new(1.6 * r_joint, 1.6 * r_joint, 2.0 * r_joint),
            },
        };
        let mut geometry = vec![Geometry {
            shape: joint_shape,
            placement: Matrix4::identity(),
            material: "joint",
        }];
        geometry.extend(tubes(&paths[k], radii[k], "link"));
        write_geometry(&mut o, &geometry);
        let _ = writeln!(o, "  </link>");
        let _ = writeln!(o, "  <link name=\"dh{k}\"/>");
        let _ = writeln!(
            o,
            "  <joint name=\"dh{k}_fixed\" type=\"fixed\">\n    <parent link=\"{}\"/>\n    <child link=\"dh{k}\"/>\n    {}\n  </joint>",
            body_name(k),
            origin(&fk)
        );
    }
    let _ = writeln!(o, "  <link name=\"tool\"/>");
    let _ = writeln!(
        o,
        "  <joint name=\"tool_fixed\" type=\"fixed\">\n    <parent link=\"dh{n}\"/>\n    <child link=\"tool\"/>\n    {}\n  </joint>",
        origin(model.tool())
    );
    let _ = writeln!(
        o,
        "  <ros2_control name=\"{}\" type=\"system\">\n    <hardware>\n      <!-- replace by the CANopen system of the deployment -->\n      <plugin>mock_components/GenericSystem</plugin>\n    </hardware>",
        xml_escape(&opts.name)
    );
    for k in 1..=n {
        let j = &joints[k - 1];
        let _ = writeln!(
            o,
            "    <joint name=\"{}\">\n      <command_interface name=\"effort\">\n        <param name=\"min\">{}</param>\n        <param name=\"max\">{}</param>\n      </command_interface>\n      <state_interface name=\"position\"/>\n      <state_interface name=\"velocity\"/>\n    </joint>",
            joint_name(k),
            -j.torque_limit,
            j.torque_limit
        );
    }
    let _ = writeln!(o, "  </ros2_control>");
    let _ = writeln!(o, "</robot>");
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_ros_frame_safe() {
        assert_eq!(sanitize("PB1.1"), "PB1_1");
        assert_eq!(sanitize("a b/c-d"), "a_b_c_d");
    }

    #[test]
    fn primitives_lie_along_their_segment() {
        let p0 = Vector3::new(0.1, 0.0, 0.0);
        let p1 = Vector3::new(0.1, 0.0, -0.3);
        let (m, len) = along(&p0, &p1).unwrap();
        assert!((len - 0.3).abs() < 1e-12);
        // Local z maps onto the segment's direction; the centre is its midpoint.
        let z = rot(&m) * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12, "{z}");
        assert!((trans(&m) - Vector3::new(0.1, 0.0, -0.15)).norm() < 1e-12);
        assert!(along(&p0, &p0).is_none());
        assert_eq!(tube_radius(0.01), 0.015);
        assert_eq!(tube_radius(10.0), 0.05);
    }
}
