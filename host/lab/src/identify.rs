//! # `modrob identify`: friction identified on the commissioned arm, written back
//!
//! [`identify`] runs on any [`CanBus`] (the simulated bus in virtual time, socketcand, SocketCAN):
//!
//! 1. commission the arm ([`commission`]) and configure the cyclic exchange ([`configure`]);
//! 2. hold the arm where it is (ID law, [`Motion::Hold`]) for [`IdentifyOptions::hold_s`] while
//!    the excitation is designed from the position of the first sample
//!    ([`modrob_model::identify::design`], on a worker thread so that the cycle never stops —
//!    in virtual time it is waited for after the hold, which keeps runs reproducible);
//! 3. track the excitation with inverse dynamics using the records' friction (the paper's
//!    gains ω_n = 55 rad/s, ζ = 0.65), logging per SYNC the encoder positions and the torque in
//!    force over the period — the ‰ command the drives received, converted back to N·m (what the
//!    firmware applies), marked unusable when clamped at the torque limit or when a joint's TPDO
//!    was stale; a tracking error above [`IdentifyOptions::max_error`] stops the run;
//! 4. stop the cyclic exchange (the arm at rest, brakes as the firmware does it) and estimate
//!    ([`modrob_model::identify::estimate`]).
//!
//! [`write_back`] stores the estimates into the joint modules' records: every new record is
//! built (the commissioned record with `joint.viscous_friction` and `joint.coulomb_friction`
//! replaced, nothing else touched) and validated before the first write; the writes go module by
//! module through [`write_record`] (staged download, save, byte-for-byte read-back, lock). What
//! is guaranteed: an invalid new record writes nothing; each module holds either its complete
//! old or its complete new record (the record store is power-loss safe); when a write fails,
//! the modules written before it are written back to their old records (each result reported),
//! the modules after it are not touched, and the error names the module, its serial and the
//! fields.

use std::sync::Arc;

use protocol::cob::NodeId;
use protocol::record::{self, ModuleBody, ModuleRecord, printable};

use crate::experiment::{ControlStep, ControllerChoice, ExperimentError, ExperimentSpec};
use modrob_canopen::bus::CanBus;
use modrob_canopen::commission::{CommissionError, CommissionOptions, Commissioned, commission};
use modrob_canopen::cyclic::{CyclicError, CyclicOptions, configure};
use modrob_canopen::records::{RecordBusError, RecordOptions, WriteReport, write_record};
use modrob_model::control::ControlError;
use modrob_model::control::motion::Motion;
use modrob_model::identify::{
    EstimateOptions, Excitation, ExcitationError, ExcitationOptions, Identification, IdentifyError,
    JointLog, design, estimate,
};

/// What [`identify`] does.
#[derive(Clone, Debug)]
pub struct IdentifyOptions {
    /// Joints to identify, 0-based (`None`: all).
    pub joints: Option<Vec<usize>>,
    /// Duration of the excitation, s.
    pub duration_s: f64,
    /// Also estimate a point payload mass at the tool.
    pub payload: bool,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Commissioning options.
    pub commission: CommissionOptions,
    /// Cyclic exchange options (its `rate_hz` is replaced by [`Self::rate_hz`]).
    pub cyclic: CyclicOptions,
    /// The bus runs in virtual time (the simulated bus): wait for the excitation design after
    /// the hold instead of cycling on until it is done.
    pub virtual_time: bool,
    /// Hold before the excitation, s.
    pub hold_s: f64,
    /// Hold after the excitation (the filter's tail), s.
    pub tail_s: f64,
    /// Largest tolerated |q_d − q| during the run, rad.
    pub max_error: f64,
}

impl IdentifyOptions {
    /// For the simulated bus in virtual time: 500 Hz, 0.5 s hold, 0.3 s tail, 0.2 rad bound.
    pub fn virtual_time(duration_s: f64) -> Self {
        IdentifyOptions {
            joints: None,
            duration_s,
            payload: false,
            rate_hz: 500.0,
            commission: CommissionOptions::virtual_time(),
            cyclic: CyclicOptions::virtual_time(500.0),
            virtual_time: true,
            hold_s: 0.5,
            tail_s: 0.3,
            max_error: 0.2,
        }
    }

    /// For a real bus or socketcand (timeouts of `real_bus`), otherwise as
    /// [`Self::virtual_time`].
    pub fn real_bus(duration_s: f64) -> Self {
        IdentifyOptions {
            commission: CommissionOptions::real_bus(),
            cyclic: CyclicOptions::real_bus(500.0),
            virtual_time: false,
            ..Self::virtual_time(duration_s)
        }
    }
}

/// Why [`identify`] failed.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyRunError {
    /// Commissioning failed.
    #[error("commissioning: {0}")]
    Commission(#[from] CommissionError),
    /// Configuring or cycling failed.
    #[error("cyclic exchange: {0}")]
    Cyclic(#[from] CyclicError),
    /// No excitation fits the limits (or the options are invalid).
    #[error("excitation: {0}")]
    Excitation(#[from] ExcitationError),
    /// The controller could not be built.
    #[error("controller: {0}")]
    Setup(#[from] ExperimentError),
    /// The controller refused its input during the run.
    #[error("controller: {0}")]
    Control(#[from] ControlError),
    /// The thread designing the excitation panicked (a bug).
    #[error("the excitation design panicked")]
    DesignPanicked,
    /// The arm left the trajectory.
    #[error(
        "joint {joint} (module {module}, serial {serial}): tracking error {error:.4} rad at t = {t:.3} s exceeds {bound} rad; stopped"
    )]
    Tracking {
        /// 1-based.
        joint: usize,
        /// Module.
        module: String,
        /// Serial.
        serial: u32,
        /// |q_d − q|, rad.
        error: f64,
        /// Time into the excitation, s.
        t: f64,
        /// The bound, rad.
        bound: f64,
    },
    /// The estimate failed.
    #[error("estimate: {0}")]
    Estimate(#[from] IdentifyError),
}

/// The outcome of [`identify`].
#[derive(Debug)]
pub struct IdentifyRun {
    /// The commissioned arm (records as served before any write-back).
    pub commissioned: Commissioned,
    /// The excitation tracked.
    pub excitation: Excitation,
    /// The estimates.
    pub identification: Identification,
    /// Samples logged.
    pub samples: usize,
    /// Logged joint-samples whose torque was clamped or whose TPDO was stale (excluded).
    pub excluded: usize,
    /// RMS and max of the measured |q_d − q| over the excitation and joints, rad.
    pub tracking_rms: f64,
    /// Max of the measured |q_d − q|, rad.
    pub tracking_max: f64,
}

/// Runs the identification (module docs) on `bus`.
pub fn identify<B: CanBus + ?Sized>(
    bus: &mut B,
    o: &IdentifyOptions,
) -> Result<IdentifyRun, IdentifyRunError> {
    // Refuse bad options before anything moves.
    let ex_opts = ExcitationOptions::new(o.duration_s);
    if !(o.duration_s.is_finite()
        && o.duration_s >= ex_opts.min_duration_s()
        && o.duration_s <= 3600.0)
    {
        return Err(ExcitationError::Duration {
            duration_s: o.duration_s,
            min_s: ex_opts.min_duration_s(),
            ramp_s: ex_opts.ramp_s,
            period_s: 1.0 / ex_opts.base_hz,
        }
        .into());
    }
    let c = commission(bus, &o.commission)?;
    let n = c.model.dof();
    let joints: Vec<usize> = match &o.joints {
        Some(j) => j.clone(),
        None => (0..n).collect(),
    };
    if let Some(&j) = joints.iter().find(|&&j| j >= n) {
        return Err(ExcitationError::Joint {
            joint: j + 1,
            dof: n,
        }
        .into());
    }
    let cyclic = CyclicOptions {
        rate_hz: o.rate_hz,
        ..o.cyclic.clone()
    };
    let mut master = configure(bus, &c, &cyclic)?;
    let res: Vec<f64> = (0..n).map(|j| master.resolution(j)).collect();
    let permille_nm: Vec<f64> = (0..n)
        .map(|j| protocol::profile::nm_from_permille(1, master.rated_torque(j)))
        .collect();
    let model = Arc::new(c.model.clone());
    let mut sample = master.sample_buffer();
    let mut tau = vec![0.0; n];
    let mut sent = vec![0.0; n];

    let result = (|| -> Result<(Excitation, JointLog, usize, f64, f64), IdentifyRunError> {
        master.cycle(bus, &sent, &mut sample)?;
        let q0 = sample.q.clone();
        let mut spec = ExperimentSpec::new(c.records.clone(), "identify", ControllerChoice::Id);
        spec.rate_hz = o.rate_hz;
        spec.initial_q = Some(q0.clone());
        spec.motion = Some(Motion::Hold);
        let mut hold = ControlStep::new(&spec, model.clone(), &res, 0.0)?;
        let worker = {
            let (m, q, j, e) = (model.clone(), q0.clone(), joints.clone(), ex_opts.clone());
            std::thread::spawn(move || design(&m, &q, &j, &e))
        };
        let hold_cycles = (o.hold_s * o.rate_hz).round() as u64;
        let mut k = 0u64;
        loop {
            let done = k >= hold_cycles && (o.virtual_time || worker.is_finished());
            if done {
                break;
            }
            sent.copy_from_slice(&tau);
            master.cycle(bus, &sent, &mut sample)?;
            let dq = sample.has_velocity.then_some(&sample.dq[..]);
            hold.step(k as f64 / o.rate_hz, &sample.q, dq, &mut tau)?;
            k += 1;
        }
        let excitation = worker
            .join()
            .map_err(|_| IdentifyRunError::DesignPanicked)??;
        spec.motion = Some(Motion::Table(excitation.table.clone()));
        let mut step = ControlStep::new(&spec, model.clone(), &res, 0.0)?;
        let cycles = ((o.duration_s + o.tail_s) * o.rate_hz).round() as usize;
        let mut log = JointLog::with_capacity(1.0 / o.rate_hz, n, cycles);
        let mut applied = vec![0.0; n];
        let mut usable = vec![true; n];
        let (mut sq, mut max, mut cnt, mut excluded) = (0.0, 0.0f64, 0usize, 0usize);
        let info = c.model.joints();
        for k in 0..cycles {
            let t = k as f64 / o.rate_hz;
            sent.copy_from_slice(&tau);
            master.cycle(bus, &sent, &mut sample)?;
            for j in 0..n {
                let p = master.permille(j, sent[j]);
                applied[j] = f64::from(p) * permille_nm[j];
                usable[j] = p.abs() < master.max_permille(j) && !sample.stale[j];
                excluded += usize::from(!usable[j]);
            }
            log.push(&sample.q, &applied, &usable);
            let dq = sample.has_velocity.then_some(&sample.dq[..]);
            step.step(t, &sample.q, dq, &mut tau)?;
            let (qd, _, _) = step.reference();
            for j in 0..n {
                let e = (qd[j] - sample.q[j]).abs();
                if e.is_nan() || e > o.max_error {
                    return Err(IdentifyRunError::Tracking {
                        joint: j + 1,
                        module: info[j].name.clone(),
                        serial: info[j].serial,
                        error: e,
                        t,
                        bound: o.max_error,
                    });
                }
                sq += e * e;
                max = max.max(e);
                cnt += 1;
            }
        }
        Ok((
            excitation,
            log,
            excluded,
            (sq / cnt.max(1) as f64).sqrt(),
            max,
        ))
    })();
    // The arm comes to rest whatever happened.
    let stopped = master.stop(bus);
    let (excitation, log, excluded, tracking_rms, tracking_max) = result?;
    stopped?;
    let mut eo = EstimateOptions::new(excitation.joints.clone());
    eo.payload = o.payload;
    let identification = estimate(&c.model, &log, &eo)?;
    Ok(IdentifyRun {
        samples: log.len(),
        commissioned: c,
        excitation,
        identification,
        excluded,
        tracking_rms,
        tracking_max,
    })
}

/// One module rewritten by [`write_back`].
#[derive(Clone, Debug)]
pub struct WrittenModule {
    /// Joint, 0-based.
    pub joint: usize,
    /// Node-ID.
    pub node: u8,
    /// Serial.
    pub serial: u32,
    /// Module name.
    pub name: String,
    /// `[β_v, β_c]` before, as stored (f32).
    pub old: [f32; 2],
    /// `[β_v, β_c]` written.
    pub new: [f32; 2],
    /// The write.
    pub report: WriteReport,
}

/// Why [`write_back`] failed.
#[derive(Debug, thiserror::Error)]
pub enum WriteBackError {
    /// A new record does not validate or encode: nothing was written.
    #[error(
        "module {module} (serial {serial}), joint {joint}: {field} = {value}: {reason}; nothing was written"
    )]
    Invalid {
        /// Module name.
        module: String,
        /// Serial.
        serial: u32,
        /// 1-based joint.
        joint: usize,
        /// The field (`joint.viscous_friction`, `joint.coulomb_friction`).
        field: &'static str,
        /// Its new value.
        value: f64,
        /// Why.
        reason: String,
    },
    /// The joint has no module (inconsistent commissioning result).
    #[error("joint {0}: no joint module in the commissioned records")]
    NoModule(usize),
    /// A write failed.
    #[error(
        "module {module} (serial {serial}, node {node}): writing joint.viscous_friction and joint.coulomb_friction failed: {cause}\n  rolled back: {}\n  not touched: {}",
        list(rolled_back),
        list(untouched)
    )]
    Write {
        /// Module name.
        module: String,
        /// Serial.
        serial: u32,
        /// Node.
        node: u8,
        /// The write error (names the step and what the module serves now).
        cause: Box<RecordBusError>,
        /// Modules written before the failure and written back to their old record:
        /// "serial S: ok" or "serial S: FAILED (…)".
        rolled_back: Vec<String>,
        /// Modules after the failure, untouched: "serial S".
        untouched: Vec<String>,
    },
}

fn list(v: &[String]) -> String {
    if v.is_empty() {
        "none".into()
    } else {
        v.join(", ")
    }
}

/// The new records of [`write_back`]: (joint, module index, old record, new record), each
/// validated and encodable.
pub fn new_records(
    c: &Commissioned,
    id: &Identification,
) -> Result<Vec<(usize, usize, ModuleRecord, ModuleRecord)>, WriteBackError> {
    let joint_modules: Vec<usize> = c
        .records
        .iter()
        .enumerate()
        .filter(|(_, r)| r.joint().is_some())
        .map(|(i, _)| i)
        .collect();
    let mut out = Vec::new();
    for e in &id.joints {
        let &mi = joint_modules
            .get(e.joint)
            .ok_or(WriteBackError::NoModule(e.joint + 1))?;
        let old = c.records[mi].clone();
        let mut new = old.clone();
        let name = printable(&old.name).to_string();
        let serial = old.identity.serial;
        let bad = |field, value, reason: String| WriteBackError::Invalid {
            module: name.clone(),
            serial,
            joint: e.joint + 1,
            field,
            value,
            reason,
        };
        for (field, v) in [
            ("joint.viscous_friction", e.viscous),
            ("joint.coulomb_friction", e.coulomb),
        ] {
            if !(v.is_finite() && v >= 0.0 && v <= f64::from(f32::MAX)) {
                return Err(bad(field, v, "must be a finite value ≥ 0".into()));
            }
        }
        if let ModuleBody::Joint(j) = &mut new.body {
            j.joint.viscous_friction = e.viscous as f32;
            j.joint.coulomb_friction = e.coulomb as f32;
        }
        record::validate(&new)
            .map_err(|r| bad("joint.viscous_friction", e.viscous, r.to_string()))?;
        let mut buf = [0u8; record::MAX_ENCODED_LEN];
        record::encode(&new, &mut buf).map_err(|r| {
            bad(
                "joint.viscous_friction",
                e.viscous,
                format!("encoding: {r:?}"),
            )
        })?;
        out.push((e.joint, mi, old, new));
    }
    Ok(out)
}

fn friction(r: &ModuleRecord) -> [f32; 2] {
    r.joint().map_or([0.0; 2], |j| {
        [j.joint.viscous_friction, j.joint.coulomb_friction]
    })
}

/// Writes the estimates of `id` into the records of `c`'s joint modules (module docs: all
/// validated first; on a failed write the earlier ones are rolled back).
pub fn write_back<B: CanBus + ?Sized>(
    bus: &mut B,
    c: &Commissioned,
    id: &Identification,
    opts: &RecordOptions,
) -> Result<Vec<WrittenModule>, WriteBackError> {
    let plan = new_records(c, id)?;
    let mut done: Vec<WrittenModule> = Vec::new();
    for (k, (joint, mi, old, new)) in plan.iter().enumerate() {
        let m = &c.modules[*mi];
        let node = NodeId::new(m.node_id).ok_or(WriteBackError::NoModule(joint + 1))?;
        match write_record(bus, node, new, opts) {
            Ok(report) => done.push(WrittenModule {
                joint: *joint,
                node: m.node_id,
                serial: m.serial,
                name: m.name.clone(),
                old: friction(old),
                new: friction(new),
                report,
            }),
            Err(cause) => {
                let mut rolled_back = Vec::new();
                // done[i] is plan[i]: write them back, last first.
                for (w, (_, _, wold, _)) in done.iter().zip(&plan).rev() {
                    let r = NodeId::new(w.node).map(|nd| write_record(bus, nd, wold, opts));
                    rolled_back.push(match r {
                        Some(Ok(_)) => format!("serial {}: ok", w.serial),
                        Some(Err(e)) => format!("serial {}: FAILED ({e})", w.serial),
                        None => format!("serial {}: FAILED (node {})", w.serial, w.node),
                    });
                }
                let untouched = plan[k + 1..]
                    .iter()
                    .map(|(_, i, _, _)| format!("serial {}", c.modules[*i].serial))
                    .collect();
                return Err(WriteBackError::Write {
                    module: m.name.clone(),
                    serial: m.serial,
                    node: m.node_id,
                    cause: Box::new(cause),
                    rolled_back,
                    untouched,
                });
            }
        }
    }
    Ok(done)
}
