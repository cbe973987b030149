//! Shared helpers of the plant tests: the bundled LWA-4P file parsed into records (with the
//! `toml` crate's generic `Value`, independent of the host's characterization code), hand-built
//! records, and random assemblies.
#![allow(dead_code)]

use protocol::record::{
    Identity, Inertia, JointData, JointModule, JointType, LinkModule, MassProperties, ModuleBody,
    ModuleName, ModuleRecord, Part, PartKinematics,
};
use sim::rng::SimRng;
use toml::Value;

pub fn name(s: &str) -> ModuleName {
    let mut n = ModuleName::new();
    n.push_str(s).unwrap();
    n
}

fn f(v: &Value, key: &str) -> f32 {
    let x = &v[key];
    x.as_float()
        .or_else(|| x.as_integer().map(|i| i as f64))
        .unwrap_or_else(|| panic!("{key}")) as f32
}

fn mass(v: &Value) -> MassProperties {
    let com: Vec<f32> = v["com"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_float().unwrap() as f32)
        .collect();
    let i: Vec<Vec<f32>> = v["inertia"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|c| c.as_float().unwrap() as f32)
                .collect()
        })
        .collect();
    MassProperties {
        mass: f(v, "mass"),
        com: [com[0], com[1], com[2]],
        inertia: Inertia {
            xx: i[0][0],
            yy: i[1][1],
            zz: i[2][2],
            xy: i[0][1],
            xz: i[0][2],
            yz: i[1][2],
        },
    }
}

fn part(v: &Value) -> Part {
    Part {
        kinematics: PartKinematics {
            a: f(v, "a"),
            alpha: f(v, "alpha"),
            p: f(v, "p"),
            n: f(v, "n"),
            delta: f(v, "delta"),
        },
        mass: mass(v),
    }
}

fn link(v: &Value) -> LinkModule {
    LinkModule {
        a: f(v, "a"),
        alpha: f(v, "alpha"),
        p: f(v, "p"),
        n: f(v, "n"),
        delta_in: f(v, "delta_in"),
        delta_out: f(v, "delta_out"),
        mass: mass(v),
    }
}

/// The LWA-4P module records of assembly `assembly` ("I", "II", "III"), base first. The file
/// has no `torque_limit`; it is left 0 so the plant uses `k_τ k_r I_max`.
pub fn lwa4p(assembly: &str) -> Vec<ModuleRecord> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/modules/schunk-lwa4p.toml"
    );
    let doc: Value = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let modules = doc["module"].as_array().unwrap();
    let asm = doc["assembly"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["name"].as_str() == Some(assembly))
        .unwrap();
    asm["modules"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            let m = m.as_str().unwrap();
            let v = modules
                .iter()
                .find(|x| x["name"].as_str() == Some(m))
                .unwrap();
            let body = match v["kind"].as_str().unwrap() {
                "joint" => {
                    let j = &v["joint"];
                    ModuleBody::Joint(JointModule {
                        proximal: part(&v["proximal"]),
                        distal: part(&v["distal"]),
                        joint: JointData {
                            joint_type: match j["type"].as_str().unwrap() {
                                "revolute" => JointType::Revolute,
                                _ => JointType::Prismatic,
                            },
                            delta: f(j, "delta"),
                            lower_limit: f(j, "lower_limit"),
                            upper_limit: f(j, "upper_limit"),
                            // The characterization loader's defaults (a valid record: the host
                            // validates every record it synthesizes from).
                            velocity_limit: core::f32::consts::FRAC_PI_2,
                            torque_limit: f(j, "torque_constant")
                                * f(j, "gear_ratio")
                                * f(j, "current_limit"),
                            current_limit: f(j, "current_limit"),
                            rotor_inertia: f(j, "rotor_inertia"),
                            gear_ratio: f(j, "gear_ratio"),
                            viscous_friction: f(j, "viscous_friction"),
                            coulomb_friction: f(j, "coulomb_friction"),
                            torque_constant: f(j, "torque_constant"),
                            rated_torque: f(j, "torque_constant")
                                * f(j, "gear_ratio")
                                * f(j, "current_limit"),
                        },
                    })
                }
                "link" => ModuleBody::Link(link(&v["link"])),
                _ => ModuleBody::EndEffector(link(&v["link"])),
            };
            ModuleRecord {
                identity: Identity {
                    vendor_id: 1,
                    product_code: 1,
                    revision: 1,
                    serial: v["serial"].as_integer().unwrap() as u32,
                },
                name: name(m),
                body,
            }
        })
        .collect()
}

fn identity(serial: u32) -> Identity {
    Identity {
        vendor_id: 1,
        product_code: 2,
        revision: 1,
        serial,
    }
}

/// Joint data with the given rotor, friction and a 100 N·m torque limit.
pub fn joint_data(joint_type: JointType, delta: f32, rotor: f32, kr: f32) -> JointData {
    JointData {
        joint_type,
        delta,
        lower_limit: -3.0,
        upper_limit: 3.0,
        velocity_limit: 2.0,
        torque_limit: 100.0,
        // A valid record needs a motor stage; k_τ k_r I_max = 1000 k_r N·m stays above the
        // 100 N·m torque limit for every gear ratio the tests use (≥ 0.1), so that limit rules.
        current_limit: 1000.0,
        rotor_inertia: rotor,
        gear_ratio: kr,
        viscous_friction: 0.0,
        coulomb_friction: 0.0,
        torque_constant: 1.0,
        rated_torque: 100.0,
    }
}

pub fn joint_record(serial: u32, proximal: PartKinematics, joint: JointData) -> ModuleRecord {
    ModuleRecord {
        identity: identity(serial),
        name: name(&format!("J{serial}")),
        body: ModuleBody::Joint(JointModule {
            proximal: Part {
                kinematics: proximal,
                mass: MassProperties::default(),
            },
            joint,
            distal: Part::default(),
        }),
    }
}

pub fn link_record(serial: u32, link: LinkModule) -> ModuleRecord {
    ModuleRecord {
        identity: identity(serial),
        name: name(&format!("L{serial}")),
        body: ModuleBody::Link(link),
    }
}

/// A point mass `m` at `com` (in the part's frame), as a record's mass properties (inertia
/// about the frame origin), plus a barycentric diagonal `ic`.
pub fn point_mass(m: f32, com: [f32; 3], ic: [f32; 3]) -> MassProperties {
    let [x, y, z] = com;
    MassProperties {
        mass: m,
        com,
        inertia: Inertia {
            xx: ic[0] + m * (y * y + z * z),
            yy: ic[1] + m * (x * x + z * z),
            zz: ic[2] + m * (x * x + y * y),
            xy: -m * x * y,
            xz: -m * x * z,
            yz: -m * y * z,
        },
    }
}

fn random_mass(rng: &mut SimRng, scale: f64) -> MassProperties {
    let m = rng.uniform(0.2, 3.0) as f32;
    let com = [
        rng.uniform(-scale, scale) as f32,
        rng.uniform(-scale, scale) as f32,
        rng.uniform(-scale, scale) as f32,
    ];
    // A diagonal barycentric tensor of a real body: from the second moments s_x, s_y, s_z
    // (∫x² dm, …) the principal moments are I_xx = s_y + s_z, … — so each is at most the sum of
    // the other two, with a margin of 2·min(s). The products of inertia added below move the
    // principal moments by at most √2 · 0.2 · min(s) each, inside that margin.
    let sm = [
        rng.uniform(0.001, 0.025) as f32,
        rng.uniform(0.001, 0.025) as f32,
        rng.uniform(0.001, 0.025) as f32,
    ];
    let ic = [sm[1] + sm[2], sm[0] + sm[2], sm[0] + sm[1]];
    let mut mp = point_mass(m, com, ic);
    let e = 0.2 * sm.iter().copied().fold(f32::INFINITY, f32::min);
    mp.inertia.xy += rng.uniform(-1.0, 1.0) as f32 * e;
    mp.inertia.yz += rng.uniform(-1.0, 1.0) as f32 * e;
    mp
}

thread_local! {
    static RIGHT_ANGLES: core::cell::Cell<bool> = const { core::cell::Cell::new(true) };
}

fn random_angle(rng: &mut SimRng) -> f32 {
    // Mix of "designed" right angles and arbitrary ones.
    if rng.chance(0.5) && RIGHT_ANGLES.with(|c| c.get()) {
        (rng.below(4) as f64 * core::f64::consts::FRAC_PI_2 - core::f64::consts::PI) as f32
    } else {
        rng.uniform(-3.0, 3.0) as f32
    }
}

fn random_part(rng: &mut SimRng, massive: bool) -> Part {
    Part {
        kinematics: PartKinematics {
            a: rng.uniform(-0.2, 0.2) as f32,
            alpha: random_angle(rng),
            p: rng.uniform(-0.2, 0.2) as f32,
            n: rng.uniform(-0.2, 0.2) as f32,
            delta: random_angle(rng),
        },
        mass: if massive {
            random_mass(rng, 0.1)
        } else {
            MassProperties::default()
        },
    }
}

/// A random assembly of `joints` joint modules (some prismatic when `prismatic`), with random
/// link modules between them and, sometimes, an end-effector. Every joint has rotor inertia,
/// so M is positive definite everywhere.
pub fn random_assembly(seed: u64, joints: usize, prismatic: bool) -> Vec<ModuleRecord> {
    random_assembly_with(seed, joints, prismatic, true)
}

/// [`random_assembly`]; with `right_angles = false` every angle is arbitrary, so no two axes
/// are parallel "by design" (f32 storage tilts designed-parallel axes by ~1e-7 rad, which a
/// D-H table can only approximate to ~1e-7 m).
pub fn random_assembly_with(
    seed: u64,
    joints: usize,
    prismatic: bool,
    right_angles: bool,
) -> Vec<ModuleRecord> {
    RIGHT_ANGLES.with(|c| c.set(right_angles));
    let mut rng = SimRng::new(seed);
    let mut out = Vec::new();
    let mut serial = 5000;
    for j in 0..joints + 1 {
        let links = rng.below(3);
        for _ in 0..links {
            serial += 1;
            out.push(link_record(
                serial,
                LinkModule {
                    a: rng.uniform(-0.4, 0.4) as f32,
                    alpha: random_angle(&mut rng),
                    p: rng.uniform(-0.3, 0.3) as f32,
                    n: rng.uniform(-0.3, 0.3) as f32,
                    delta_in: random_angle(&mut rng),
                    delta_out: random_angle(&mut rng),
                    mass: random_mass(&mut rng, 0.2),
                },
            ));
        }
        if j == joints {
            break;
        }
        serial += 1;
        let jt = if prismatic && rng.chance(0.3) {
            JointType::Prismatic
        } else {
            JointType::Revolute
        };
        let mut jd = joint_data(
            jt,
            random_angle(&mut rng),
            rng.uniform(1e-5, 5e-5) as f32,
            rng.uniform(50.0, 160.0) as f32,
        );
        jd.viscous_friction = rng.uniform(1.0, 20.0) as f32;
        jd.coulomb_friction = rng.uniform(0.5, 8.0) as f32;
        let massive_proximal = rng.chance(0.5);
        out.push(ModuleRecord {
            identity: identity(serial),
            name: name(&format!("J{serial}")),
            body: ModuleBody::Joint(JointModule {
                proximal: random_part(&mut rng, massive_proximal),
                joint: jd,
                distal: random_part(&mut rng, true),
            }),
        });
    }
    if rng.chance(0.5) {
        serial += 1;
        out.push(ModuleRecord {
            identity: identity(serial),
            name: name(&format!("EE{serial}")),
            body: ModuleBody::EndEffector(LinkModule {
                a: 0.0,
                alpha: 0.0,
                p: rng.uniform(-0.15, 0.0) as f32,
                n: 0.0,
                delta_in: 0.0,
                delta_out: random_angle(&mut rng),
                mass: random_mass(&mut rng, 0.05),
            }),
        });
    }
    out
}
