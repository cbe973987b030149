//! The controller side: one control cycle per received [`JointState`] ([`ControlCycle`]), and
//! the process loop around it ([`run_controller`]) for `modrob control`.
//!
//! Reference: a [`Motion`] started where the arm is when it starts running — by default the
//! paper's test trajectory (§V) `q_d(t) = q₀ + ρ sin(πt/10) sin(πt/5)`, `t` = arm time since
//! the first running state (from a standstill at q₀ = 0 exactly the paper's trajectory); or hold,
//! a minimum-jerk move to a target, or a table of positions ([`MotionRequest`]). The motion is
//! resolved and checked against the records' limits at the first state, before the enable is
//! requested: a motion beyond a limit never reaches the arm.

use std::sync::Arc;

use anyhow::{Context, anyhow, bail};
use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::update_connections::UpdateConnections;
use protocol::record::ModuleRecord;
use serde::Serialize;

use modrob_model::control::{
    AdaptationGains, ControlError, Controller, DecentralizedPid, FrictionConfig, IdGains,
    InverseDynamics, Motion, MotionError, PaperTrajectory, PassivityBased, PbGains, PidTuning,
    Reference, SplineTable, motion,
};
use modrob_model::{Model, ModelDynamics, SynthesisOptions};

use super::clock::{self, Pacing};
use super::payload::{
    ArmEvent, ArmState, ArmStatus, JointState, MAX_JOINTS, MODE_IDLE, MODE_TORQUE, OwnerRequest,
    REQUEST_CLAIM, REQUEST_ENABLE, TRAJECTORY_DISABLE, TRAJECTORY_ENABLE, TRAJECTORY_TABLE,
    TorqueCommand, TrajectoryRequest, controller_name, split_id,
};
use super::services::{self, ControlPorts};

/// Which control law (`--controller`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// Inverse dynamics (computed torque), paper gains.
    Id,
    /// Passivity-based (paper Eq. 4).
    Pb,
    /// Passivity-based with adaptive friction compensation.
    Pbafc,
    /// Decentralized PID (paper §V).
    Pid,
}

impl ControllerKind {
    /// Code on the wire (`OwnerRequest::controller`, `ArmStatus::owner_controller`; names in
    /// [`super::payload::CONTROLLER_NAMES`]).
    pub fn code(self) -> u32 {
        match self {
            ControllerKind::Id => 1,
            ControllerKind::Pb => 2,
            ControllerKind::Pbafc => 3,
            ControllerKind::Pid => 4,
        }
    }
}

/// The gains of the control laws, uniform over the joints. [`Tuning::default`] is the paper's
/// (§V: ω_n = 55 rad/s, ζ = 0.65 for ID and PID; `K_V = K = 30 I` for PB and PBAFC), designed
/// for its 1 kHz loop on a real-time kernel. A slower loop, or one whose period jitters (a
/// loaded machine, a TCP hub between bus and host), needs a lower bandwidth: the error
/// dynamics see every late or held command as extra dead time, and `ω_n · dead time` must stay
/// well below 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tuning {
    /// Natural frequency of the ID and PID error dynamics, rad/s (`K_P = ω_n² I`,
    /// `K_D = 2ζω_n I`).
    pub omega_n: f64,
    /// Damping ratio of the ID and PID error dynamics.
    pub zeta: f64,
    /// The PB and PBAFC gains `K_V = kv I` (1/s) and `K = kv I` (N·m·s/rad).
    pub pb_gain: f64,
}

impl Default for Tuning {
    fn default() -> Self {
        Tuning {
            omega_n: modrob_model::control::PAPER_OMEGA_N,
            zeta: modrob_model::control::PAPER_ZETA,
            pb_gain: modrob_model::control::PAPER_PB_GAIN,
        }
    }
}

/// What `modrob control` is asked to do (`--trajectory paper`, `--hold`, `--goto`,
/// `--trajectory FILE.csv`), resolved against the arm's position at start.
#[derive(Clone, Debug, PartialEq)]
pub enum MotionRequest {
    /// The paper's test trajectory from the start position (the default).
    Paper,
    /// Hold the position at enable.
    Hold,
    /// Minimum-jerk move to `target` (rad, m); `duration_s` or, if `None`,
    /// [`motion::goto_duration`] (peak velocity at half of each limit, at least 1 s).
    Goto {
        target: Vec<f64>,
        duration_s: Option<f64>,
    },
    /// A table of absolute positions; the arm must be at its first row.
    Table(SplineTable),
}

impl MotionRequest {
    /// The motion from `q0` on `model`, checked against the records' position, velocity and
    /// torque limits over the first `horizon_s` (the controller's run time, if it has one; else
    /// the whole motion; only the endless paper trajectory is cut there) — and, for a table,
    /// that it starts at `q0`.
    ///
    /// The paper's trajectory (the default, the experiment as the paper runs it) is not refused:
    /// a limit it would pass comes back as [`Resolved::warning`], and the firmware's and the bus
    /// process's limit reactions stay its net, as before these checks existed.
    pub fn resolve(
        &self,
        model: &Model,
        q0: &[f64],
        horizon_s: Option<f64>,
    ) -> Result<Resolved, MotionError> {
        let m = match self {
            MotionRequest::Paper => Motion::Paper(PaperTrajectory::new(model.dof())),
            MotionRequest::Hold => Motion::Hold,
            MotionRequest::Goto { target, duration_s } => {
                if target.len() != model.dof() {
                    return Err(MotionError::Joints {
                        what: "--goto".into(),
                        got: target.len(),
                        expected: model.dof(),
                    });
                }
                Motion::Goto {
                    target: target.clone(),
                    duration_s: duration_s
                        .unwrap_or_else(|| motion::goto_duration(model, q0, target)),
                }
            }
            MotionRequest::Table(t) => {
                if t.dof() != model.dof() {
                    return Err(MotionError::Joints {
                        what: "the trajectory".into(),
                        got: t.dof(),
                        expected: model.dof(),
                    });
                }
                motion::check_start(t, q0)?;
                Motion::Table(t.clone())
            }
        };
        match motion::check_limits(model, &m, q0, horizon_s) {
            Ok(()) => Ok(Resolved {
                motion: m,
                warning: None,
            }),
            Err(e) if *self == MotionRequest::Paper => Ok(Resolved {
                motion: m,
                warning: Some(e),
            }),
            Err(e) => Err(e),
        }
    }
}

/// A motion ready to command, and what the limit check said of the paper's trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct Resolved {
    /// The motion.
    pub motion: Motion,
    /// The limit the paper's trajectory would pass (only for [`MotionRequest::Paper`]).
    pub warning: Option<MotionError>,
}

/// Builds the control law for joints `joints` with the gains of `tuning`.
pub fn build_controller(
    kind: ControllerKind,
    tuning: Tuning,
    joints: &[modrob_model::control::JointParams],
) -> Result<Box<dyn Controller>, ControlError> {
    let n = joints.len();
    let f = FrictionConfig::default();
    let id = IdGains::from_natural_frequency(n, tuning.omega_n, tuning.zeta);
    let pb = PbGains::uniform(n, tuning.pb_gain, tuning.pb_gain);
    let pid = PidTuning {
        omega_n: tuning.omega_n,
        zeta: tuning.zeta,
        ..PidTuning::default()
    };
    Ok(match kind {
        ControllerKind::Id => Box::new(InverseDynamics::new(joints, id, f)?),
        ControllerKind::Pb => Box::new(PassivityBased::new(joints, pb, f)?),
        ControllerKind::Pbafc => Box::new(PassivityBased::adaptive(
            joints,
            pb,
            AdaptationGains::paper(n),
            f,
        )?),
        ControllerKind::Pid => Box::new(DecentralizedPid::new(joints, pid, f)?),
    })
}

/// Why a control cycle could not produce a command.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CycleError {
    /// The state has another joint count than the model.
    #[error("state {seq} has {got} joints, the model has {expected}")]
    Dof {
        /// Model dof.
        expected: usize,
        /// `JointState::n`.
        got: usize,
        /// State sequence number.
        seq: u64,
    },
    /// The state's period is zero.
    #[error("state {seq} has period 0 ns")]
    Period {
        /// State sequence number.
        seq: u64,
    },
    /// The control law refused the inputs.
    #[error("state {seq}: {source}")]
    Control {
        /// State sequence number.
        seq: u64,
        /// The controller's error.
        source: ControlError,
    },
}

/// Tracking error figures over the running cycles, rad (m).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrackingSummary {
    /// Control law.
    pub controller: ControllerKind,
    /// Cycles computed while running.
    pub cycles: u64,
    /// Arm time covered, s.
    pub duration_s: f64,
    /// RMS of `q_d − q` per joint.
    pub rms_error: Vec<f64>,
    /// Max |q_d − q| per joint.
    pub max_error: Vec<f64>,
    /// RMS over all joints and cycles.
    pub rms_all: f64,
    /// Max over all joints and cycles.
    pub max_all: f64,
}

/// One controller, its model and reference, all buffers preallocated: [`ControlCycle::step`]
/// allocates nothing.
pub struct ControlCycle {
    kind: ControllerKind,
    controller: Box<dyn Controller>,
    dynamics: ModelDynamics,
    motion: Motion,
    n: usize,
    qd: [f64; MAX_JOINTS],
    dqd: [f64; MAX_JOINTS],
    ddqd: [f64; MAX_JOINTS],
    tau: [f64; MAX_JOINTS],
    q0: [f64; MAX_JOINTS],
    t0_ns: u64,
    running: bool,
    // Tracking statistics.
    sum_sq: [f64; MAX_JOINTS],
    max_abs: [f64; MAX_JOINTS],
    cycles: u64,
    last_t_ns: u64,
}

impl ControlCycle {
    /// Synthesizes the model of `records` and builds the `kind` controller on it with the gains
    /// of `tuning`.
    pub fn new(
        kind: ControllerKind,
        tuning: Tuning,
        records: &[ModuleRecord],
    ) -> anyhow::Result<ControlCycle> {
        let model = Model::from_records(records, &SynthesisOptions::default())
            .context("synthesizing the model")?;
        let n = model.dof();
        if n > MAX_JOINTS {
            bail!("the assembly has {n} joints, the real-time services carry at most {MAX_JOINTS}");
        }
        let joints = model.joint_params();
        let controller = build_controller(kind, tuning, &joints)
            .map_err(|e| anyhow!("building the {kind:?} controller: {e}"))?;
        Ok(ControlCycle {
            kind,
            controller,
            dynamics: ModelDynamics::new(Arc::new(model)),
            motion: Motion::Paper(PaperTrajectory::new(n)),
            n,
            qd: [0.0; MAX_JOINTS],
            dqd: [0.0; MAX_JOINTS],
            ddqd: [0.0; MAX_JOINTS],
            tau: [0.0; MAX_JOINTS],
            q0: [0.0; MAX_JOINTS],
            t0_ns: 0,
            running: false,
            sum_sq: [0.0; MAX_JOINTS],
            max_abs: [0.0; MAX_JOINTS],
            cycles: 0,
            last_t_ns: 0,
        })
    }

    /// Degrees of freedom of the model.
    pub fn dof(&self) -> usize {
        self.n
    }

    /// The model the law runs on.
    pub fn model(&self) -> &Model {
        self.dynamics.model()
    }

    /// Commands `motion` from the next start (a running state after a non-running one). Check
    /// it first ([`MotionRequest::resolve`]).
    pub fn set_motion(&mut self, motion: Motion) {
        self.motion = motion;
    }

    /// Commands `motion` from the next running state on, restarting the reference there (the
    /// new motion's `t = 0` is that state's time): a new trajectory while running. Check it
    /// first ([`MotionRequest::resolve`], or [`motion::check_limits`] by the sender).
    pub fn start_motion(&mut self, motion: Motion) {
        self.motion = motion;
        self.running = false;
    }

    /// Whether the last state was a running one.
    pub fn running(&self) -> bool {
        self.running
    }

    /// Arm time since the reference started, s (0 before running).
    pub fn elapsed_s(&self) -> f64 {
        if self.cycles == 0 {
            0.0
        } else {
            (self.last_t_ns - self.t0_ns) as f64 * 1e-9
        }
    }

    /// One cycle: the command answering `state` into `cmd` (`seq`, `sent_mono_ns` and
    /// `compute_ns` are the caller's). Not running → an idle command (zero torque). On the
    /// first running state the reference restarts at the arm's position and the controller is
    /// reset. On error `cmd` is untouched.
    pub fn step(&mut self, state: &JointState, cmd: &mut TorqueCommand) -> Result<(), CycleError> {
        let n = self.n;
        if state.n as usize != n {
            return Err(CycleError::Dof {
                expected: n,
                got: state.n as usize,
                seq: state.seq,
            });
        }
        if state.state() != ArmState::Running {
            self.running = false;
            cmd.answers_seq = state.seq;
            cmd.deadline_mono_ns = state.reply_by_mono_ns;
            cmd.mode = MODE_IDLE;
            cmd.n = n as u32;
            cmd.tau = [0.0; MAX_JOINTS];
            return Ok(());
        }
        if state.period_ns == 0 {
            return Err(CycleError::Period { seq: state.seq });
        }
        let restart = !self.running;
        let t0 = if restart { state.t_ns } else { self.t0_ns };
        let t = state.t_ns.saturating_sub(t0) as f64 * 1e-9;
        let q0 = if restart { &state.q } else { &self.q0 };
        self.motion.sample(
            t,
            &q0[..n],
            &mut self.qd[..n],
            &mut self.dqd[..n],
            &mut self.ddqd[..n],
        );
        if restart {
            self.controller.reset();
        }
        let js = modrob_model::control::Measured {
            q: &state.q[..n],
            dq: &state.dq[..n],
        };
        let r = Reference {
            q: &self.qd[..n],
            dq: &self.dqd[..n],
            ddq: &self.ddqd[..n],
        };
        let dt = state.period_ns as f64 * 1e-9;
        self.controller
            .update(&mut self.dynamics, &js, &r, dt, &mut self.tau[..n])
            .map_err(|source| CycleError::Control {
                seq: state.seq,
                source,
            })?;
        if restart {
            self.running = true;
            self.t0_ns = state.t_ns;
            self.q0 = state.q;
            self.sum_sq = [0.0; MAX_JOINTS];
            self.max_abs = [0.0; MAX_JOINTS];
            self.cycles = 0;
        }
        for j in 0..n {
            let e = self.qd[j] - state.q[j];
            self.sum_sq[j] += e * e;
            self.max_abs[j] = self.max_abs[j].max(e.abs());
        }
        self.cycles += 1;
        self.last_t_ns = state.t_ns;
        cmd.answers_seq = state.seq;
        cmd.deadline_mono_ns = state.reply_by_mono_ns;
        cmd.mode = MODE_TORQUE;
        cmd.n = n as u32;
        cmd.tau = self.tau;
        Ok(())
    }

    /// Tracking figures since the reference last started.
    pub fn summary(&self) -> TrackingSummary {
        let n = self.n;
        let c = self.cycles.max(1) as f64;
        let rms: Vec<f64> = self.sum_sq[..n].iter().map(|s| (s / c).sqrt()).collect();
        let all = (self.sum_sq[..n].iter().sum::<f64>() / (c * n as f64)).sqrt();
        TrackingSummary {
            controller: self.kind,
            cycles: self.cycles,
            duration_s: self.elapsed_s(),
            rms_error: rms,
            max_error: self.max_abs[..n].to_vec(),
            rms_all: all,
            max_all: self.max_abs[..n].iter().copied().fold(0.0, f64::max),
        }
    }
}

/// Options of [`run_controller`].
#[derive(Clone, Debug)]
pub struct ControlOptions {
    /// Arm name (service names).
    pub arm: String,
    /// Assembly name (must match the bus's); `None` with the bus's records: accept the bus's.
    pub assembly: Option<String>,
    /// Send an enable request when the arm is ready or safe-stopped at start.
    pub enable: bool,
    /// Stop after this much arm time running, s.
    pub duration_s: Option<f64>,
    /// Spin on the state subscriber instead of sleeping on the wake event.
    pub busy_wait: bool,
    /// No state for this long → the bus is gone: report and stop, ms.
    pub stall_timeout_ms: u64,
    /// How long to wait for the bus at start, ms.
    pub connect_timeout_ms: u64,
    /// The control law's gains.
    pub tuning: Tuning,
    /// What to command.
    pub motion: MotionRequest,
}

/// How the controller run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControlExit {
    /// `--duration` reached.
    Duration,
    /// The bus announced a shutdown.
    BusShutdown,
    /// The bus process's node was found dead.
    BusDead,
    /// No state within the stall timeout (bus node alive or gone cleanly).
    Stalled,
    /// The arm went to safe stop while we were running it.
    SafeStop,
    /// SIGINT/SIGTERM.
    Signal,
    /// The bus now runs another model (the arm was re-commissioned after a change): this
    /// controller's model is stale; start a new one.
    ModelChanged,
}

/// Result of [`run_controller`].
#[derive(Clone, Debug, Serialize)]
pub struct ControlReport {
    /// How it ended.
    pub exit: ControlExit,
    /// Human-readable detail.
    pub detail: String,
    /// Commands published.
    pub commands: u64,
    /// Tracking figures of the last running stretch.
    pub tracking: TrackingSummary,
    /// Control law time per cycle, ns: (p50, p99, max).
    #[serde(serialize_with = "super::histogram::named::p50_p99_max")]
    pub control_ns: [u64; 3],
}

/// Where the controller's model comes from.
#[derive(Clone, Copy, Debug)]
pub enum ModelSource<'a> {
    /// Records from a characterization file: the bus must run exactly these (model hash).
    Records(&'a [ModuleRecord]),
    /// The records the bus-cycle process publishes on `modrob/<arm>/model` (the commissioned
    /// arm's own records), decoded and validated here.
    Bus,
}

/// Claims ownership of the arm ([`super::owner`]): publishes a claim naming this process's
/// command publisher (again every 200 ms, in case it was overwritten) until the bus's status
/// names this controller as the owner, or names it as refused — then fails with a message
/// naming the owner — or `timeout_ns` passes since `start`.
fn claim_ownership(
    ports: &ControlPorts,
    arm: &str,
    kind: ControllerKind,
    start: u64,
    timeout_ns: u64,
    request_seq: &mut u64,
) -> anyhow::Result<ArmStatus> {
    let me = ports.command.id().value();
    ports
        .owner
        .update_connections()
        .map_err(|e| anyhow!("owner publisher: {e:?}"))?;
    let mut last_sent: Option<u64> = None;
    loop {
        let now = clock::now_ns();
        if last_sent.is_none_or(|t| now - t > 200_000_000) {
            send_request(ports, REQUEST_CLAIM, kind, request_seq)?;
            last_sent = Some(now);
        }
        if let Some(s) = ports
            .status
            .receive()
            .map_err(|e| anyhow!("status: {e:?}"))?
        {
            let s = *s.payload();
            if s.owner_publisher() == Some(me) {
                return Ok(s);
            }
            if s.refused_publisher() == Some(me) {
                let ago =
                    s.cycles.saturating_sub(s.owner_since_cycle) as f64 * s.period_ns as f64 * 1e-9;
                if s.owner_publisher().is_some() {
                    bail!(
                        "arm {arm:?} is owned by controller {} (pid {}, since bus cycle {}, \
                         {ago:.1} s ago); stop it first",
                        controller_name(s.owner_controller),
                        s.owner_pid,
                        s.owner_since_cycle
                    );
                }
                bail!("arm {arm:?}: the bus refused this controller's claim (not verifiable)");
            }
        }
        if clock::now_ns() - start > timeout_ns {
            bail!(
                "arm {arm:?}: no answer to the ownership claim on {} within {} ms",
                services::service_name(arm, "owner"),
                timeout_ns / 1_000_000
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

fn send_request(
    ports: &ControlPorts,
    kind: u32,
    controller: ControllerKind,
    seq: &mut u64,
) -> anyhow::Result<()> {
    *seq += 1;
    ports
        .owner
        .send_copy(OwnerRequest {
            seq: *seq,
            command_publisher: split_id(ports.command.id().value()),
            kind,
            controller: controller.code(),
            pid: std::process::id(),
            reserved: 0,
        })
        .map(|_| ())
        .map_err(|e| anyhow!("owner request: {e:?}"))
}

/// The controller process: connects to `arm`'s services, takes the model from `source` and
/// checks that the bus runs the same assembly and model (`model_hash`), claims ownership of
/// the arm (refused, with the owner named, while another controller owns it), optionally
/// enables the arm, then answers every state until the duration, a bus shutdown/death/stall, a
/// safe stop or a signal.
pub fn run_controller(
    opts: &ControlOptions,
    source: ModelSource<'_>,
    kind: ControllerKind,
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<ControlReport> {
    use std::sync::atomic::Ordering;
    services::validate_arm_name(&opts.arm)?;
    services::quiet_iceoryx_log();
    let (node, cleaned) = services::create_node(&services::control_node_name(&opts.arm))?;
    if cleaned > 0 {
        crate::errln!("control: removed the resources of {cleaned} dead iceoryx2 node(s)");
    }
    let ports = ControlPorts::open(&node, &opts.arm)?;
    let bus_node = services::bus_node_name(&opts.arm);

    // Wait for the bus's status and check it runs our model.
    let start = clock::now_ns();
    let status = loop {
        if let Some(s) = ports
            .status
            .receive()
            .map_err(|e| anyhow!("status: {e:?}"))?
        {
            break *s.payload();
        }
        if stop.load(Ordering::Relaxed) {
            bail!(
                "interrupted by SIGINT/SIGTERM while waiting for the bus-cycle process of arm {:?}",
                opts.arm
            );
        }
        if clock::now_ns() - start > opts.connect_timeout_ms * 1_000_000 {
            bail!(
                "no bus-cycle process for arm {:?} within {} ms (no status on {})",
                opts.arm,
                opts.connect_timeout_ms,
                services::service_name(&opts.arm, "status")
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    let bus_records;
    // The records and, from the model service, the hash it published with them.
    let (records, published) = match source {
        ModelSource::Records(r) => (r, None),
        ModelSource::Bus => {
            let m = loop {
                if let Some(m) = ports.model.receive().map_err(|e| anyhow!("model: {e:?}"))? {
                    break *m.payload();
                }
                if stop.load(Ordering::Relaxed) {
                    bail!(
                        "interrupted by SIGINT/SIGTERM while waiting for the model of arm {:?}",
                        opts.arm
                    );
                }
                if clock::now_ns() - start > opts.connect_timeout_ms * 1_000_000 {
                    bail!(
                        "arm {:?}: no model on {} within {} ms",
                        opts.arm,
                        services::service_name(&opts.arm, "model"),
                        opts.connect_timeout_ms
                    );
                }
                std::thread::sleep(std::time::Duration::from_millis(5));
            };
            bus_records = m
                .records()
                .with_context(|| format!("arm {:?}: the bus's model", opts.arm))?;
            (&bus_records[..], Some(m.model_hash))
        }
    };
    let mut cycle = ControlCycle::new(kind, opts.tuning, records)?;
    let hash = super::model_hash(records)?;
    if let Some(h) = published
        && h != hash
    {
        bail!(
            "arm {:?}: the model service's records do not match its hash {h:016x}",
            opts.arm
        );
    }
    if opts
        .assembly
        .as_deref()
        .is_some_and(|a| a != status.assembly())
        || status.dof as usize != cycle.dof()
        || status.model_hash != hash
    {
        bail!(
            "arm {:?} runs assembly {:?} ({} joints, model hash {:016x}); this controller has {:?} \
             ({} joints, model hash {:016x}) — refusing to command another arm",
            opts.arm,
            status.assembly(),
            status.dof,
            status.model_hash,
            opts.assembly.as_deref().unwrap_or(status.assembly()),
            cycle.dof(),
            hash
        );
    }
    let mut request_seq = 0u64;
    let status = claim_ownership(
        &ports,
        &opts.arm,
        kind,
        start,
        opts.connect_timeout_ms * 1_000_000,
        &mut request_seq,
    )?;
    crate::errln!(
        "control: arm {:?} assembly {:?}, {} joints, {} Hz, state {}, owned by this controller \
         (pid {}) since bus cycle {}",
        opts.arm,
        status.assembly(),
        status.dof,
        1_000_000_000 / status.period_ns.max(1),
        status.state().name(),
        status.owner_pid,
        status.owner_since_cycle
    );

    let mut control_hist = super::histogram::Histogram::new(10, 100_000);
    let mut cmd = TorqueCommand::ZERO;
    let mut commands = 0u64;
    let mut last_state_ns = clock::now_ns();
    let mut enable_sent_ns = 0u64;
    let mut seen_running = false;
    let mut motion_checked = false;
    // Disabled by a trajectory request: idle commands (the bus brakes), wait for an enable.
    let mut disabled = false;
    let stall_ns = opts.stall_timeout_ms * 1_000_000;
    let pacing = if opts.busy_wait {
        Pacing::BusyWait
    } else {
        Pacing::Sleep
    };
    let (exit, detail) = loop {
        if stop.load(Ordering::Relaxed) {
            break (ControlExit::Signal, "stopped by signal".to_string());
        }
        // Status: shutdown / safe stop of the bus.
        if let Some(s) = ports
            .status
            .receive()
            .map_err(|e| anyhow!("status: {e:?}"))?
        {
            let s = *s.payload();
            if s.model_hash != hash || s.dof as usize != cycle.dof() {
                break (
                    ControlExit::ModelChanged,
                    format!(
                        "the bus now runs model {:016x} ({} joints), this controller {hash:016x}; \
                         stopping",
                        s.model_hash, s.dof
                    ),
                );
            }
            if s.event() == ArmEvent::Shutdown {
                break (
                    ControlExit::BusShutdown,
                    format!("bus shut down at cycle {}", s.event_cycle),
                );
            }
            if seen_running && !disabled && s.state() == ArmState::SafeStop {
                break (
                    ControlExit::SafeStop,
                    format!(
                        "arm went to safe-stop at bus cycle {} ({}{}); stopping",
                        s.event_cycle,
                        s.event().reason().unwrap_or(s.event().name()),
                        match s.limit() {
                            Some((j, l, lv, m)) if s.event() == ArmEvent::SafeStopLimit => {
                                format!(": joint {j} {} {lv}, measured {m}", l.name())
                            }
                            _ => String::new(),
                        }
                    ),
                );
            }
        }
        let sample = ports.state.receive().map_err(|e| anyhow!("state: {e:?}"))?;
        let Some(sample) = sample else {
            let now = clock::now_ns();
            if now - last_state_ns > stall_ns {
                let dead = services::find_dead_nodes(&bus_node)?;
                if let Some(d) = dead.first() {
                    break (
                        ControlExit::BusDead,
                        format!(
                            "bus-cycle process dead (iceoryx2 node {:?}, pid {}, resources removed: {}); \
                             stopped publishing",
                            d.name, d.pid, d.cleaned
                        ),
                    );
                }
                let alive = services::node_alive(&bus_node)?;
                break (
                    ControlExit::Stalled,
                    format!(
                        "no state for {} ms (bus node {}); stopped publishing",
                        opts.stall_timeout_ms,
                        if alive { "alive" } else { "gone" }
                    ),
                );
            }
            match pacing {
                Pacing::BusyWait => core::hint::spin_loop(),
                Pacing::Sleep => {
                    let remaining = stall_ns.saturating_sub(now - last_state_ns).max(1_000_000);
                    let wait = core::time::Duration::from_nanos(remaining.min(20_000_000));
                    match ports.wake.timed_wait(|_| {}, wait) {
                        // A signal interrupted the wait: the stop flag is checked next.
                        Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                        Err(e) => bail!("waiting for state: {e:?}"),
                    }
                }
            }
            continue;
        };
        let st = *sample.payload();
        drop(sample);
        last_state_ns = clock::now_ns();
        if !opts.busy_wait {
            // Drain the wake-ups that belong to this (and older) states.
            match ports.wake.try_wait(|_| {}) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => bail!("wake: {e:?}"),
            }
        }
        if !motion_checked {
            let n = cycle.dof();
            let m = opts
                .motion
                .resolve(cycle.model(), &st.q[..n], opts.duration_s)
                .inspect_err(|e| tracing::warn!(arm = %opts.arm, error = %e, "motion refused"))
                .with_context(|| format!("arm {:?}: refusing the motion", opts.arm))?;
            if let Some(w) = &m.warning {
                crate::errln!(
                    "control: warning: {w}; running it as the paper does, the drives' limits stop the arm there"
                );
            }
            let m = m.motion;
            crate::errln!(
                "control: motion checked against the records' limits ({:.3} s)",
                m.duration_s()
            );
            cycle.set_motion(m);
            motion_checked = true;
        }
        if motion_checked
            && let Some(req) = ports
                .trajectory
                .receive()
                .map_err(|e| anyhow!("trajectory: {e:?}"))?
        {
            let req = *req.payload();
            match take_request(&mut cycle, &req, hash, &st) {
                Ok(Take::Motion(what)) => {
                    disabled = false;
                    crate::errln!("control: {what}");
                }
                Ok(Take::Enable) => {
                    disabled = false;
                    seen_running = false;
                    send_request(&ports, REQUEST_ENABLE, kind, &mut request_seq)?;
                    enable_sent_ns = last_state_ns;
                    crate::errln!(
                        "control: enable requested by trajectory request {} (pid {})",
                        req.seq,
                        req.pid
                    );
                }
                Ok(Take::Disable) => {
                    disabled = true;
                    crate::errln!(
                        "control: disabled by trajectory request {} (pid {}): idle commands, the bus brakes the arm",
                        req.seq,
                        req.pid
                    );
                }
                Err(e) => crate::errln!("control: refusing trajectory request {}: {e}", req.seq),
            }
        }
        if st.state() == ArmState::Running {
            seen_running = true;
        } else if opts.enable && !seen_running && last_state_ns - enable_sent_ns > 50_000_000 {
            send_request(&ports, REQUEST_ENABLE, kind, &mut request_seq)?;
            enable_sent_ns = last_state_ns;
            crate::errln!("control: enable requested (arm {})", st.state().name());
        }
        let t_start = clock::now_ns();
        if disabled {
            let mut idle = st;
            idle.arm_state = ArmState::Ready as u32;
            cycle
                .step(&idle, &mut cmd)
                .map_err(|e| anyhow!("control cycle: {e}"))?;
        } else {
            cycle
                .step(&st, &mut cmd)
                .map_err(|e| anyhow!("control cycle: {e}"))?;
        }
        let t_end = clock::now_ns();
        commands += 1;
        cmd.seq = commands;
        cmd.compute_ns = t_end - t_start;
        cmd.sent_mono_ns = t_end;
        ports
            .command
            .send_copy(cmd)
            .map_err(|e| anyhow!("sending command: {e:?}"))?;
        if cmd.mode == MODE_TORQUE {
            control_hist.record(cmd.compute_ns);
        }
        if let Some(d) = opts.duration_s
            && cycle.running()
            && cycle.elapsed_s() >= d
        {
            break (ControlExit::Duration, format!("ran {d} s"));
        }
    };
    Ok(ControlReport {
        exit,
        detail,
        commands,
        tracking: cycle.summary(),
        control_ns: [
            control_hist.quantile(0.5),
            control_hist.quantile(0.99),
            control_hist.max(),
        ],
    })
}

/// What a [`TrajectoryRequest`] asked of the controller.
enum Take {
    /// A new motion was started (what, for the log).
    Motion(String),
    /// Enable the arm.
    Enable,
    /// Disable it.
    Disable,
}

/// Acts on `req`: for a table, checks it was made for this model (`hash`) and starts where
/// the arm is (`state`), then starts it now. The limit check is the sender's (walking a table
/// at 1 ms would cost cycles here).
fn take_request(
    cycle: &mut ControlCycle,
    req: &TrajectoryRequest,
    hash: u64,
    state: &JointState,
) -> anyhow::Result<Take> {
    match req.kind {
        TRAJECTORY_ENABLE => return Ok(Take::Enable),
        TRAJECTORY_DISABLE => return Ok(Take::Disable),
        TRAJECTORY_TABLE => {}
        k => bail!("unknown kind {k}"),
    }
    if req.model_hash != hash {
        bail!(
            "checked on model {:016x}, this controller runs {hash:016x}",
            req.model_hash
        );
    }
    let n = cycle.dof();
    if req.n as usize != n {
        bail!("{} joints, the arm has {n}", req.n);
    }
    let rows = req.rows().map_err(|e| anyhow!(e))?;
    let table = SplineTable::new(&format!("trajectory request {}", req.seq), &rows)?;
    motion::check_start(&table, &state.q[..n])?;
    let what = format!(
        "trajectory request {} (pid {}): {} points, {:.3} s, started at bus cycle {}",
        req.seq,
        req.pid,
        req.points,
        table.duration_s(),
        state.seq
    );
    cycle.start_motion(Motion::Table(table));
    Ok(Take::Motion(what))
}
