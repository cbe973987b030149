//! # The paper's experiments in simulation (paper §V, Fig. 6–8)
//!
//! [`run`] is the *direct plant* mode: the arm's model is synthesized on the fly through the
//! record path (TOML → [`ModuleRecord`] → encode/decode as a module serves it → synthesis), the
//! chosen law runs at the control rate (default 500 Hz) on the independent plant
//! ([`sim::plant::Plant`], fixed RK4 step ≥ 5× faster), with a zero-order hold of the torque
//! over each period, encoder quantization (and optional noise), joint velocity from the paper's
//! kinematic Kalman filter (or the true velocity, a switch), friction feed-forward from the
//! desired velocity (paper §V), and true friction that differs from the records' nominal values
//! (assembly-dependent, seeded). The tracked reference is the paper's test trajectory
//! ([`modrob_model::control::PaperTrajectory`]) or [`ExperimentSpec::motion`] (`modrob experiment
//! --hold | --goto | --trajectory FILE.csv`, checked against the limits by the caller).
//!
//! Timing of cycle k (t_k = k·T): read the encoders at t_k → [`ControlStep::step`] → torque held
//! by the plant over [t_k, t_k + T). The tracking error in every figure is the *true* error
//! `q_d(t_k) − q(t_k)`, not the measured one.
//!
//! Stability: a run stops early with `stable: false` when any |q_d − q| exceeds
//! [`StabilityLimits::max_error`], a value is not finite, the plant diverges, the law refuses its
//! input, or some joint is clamped for longer than [`StabilityLimits::max_saturation_s`] without
//! interruption.
//!
//! Model source: the records through encode → decode (default), or — with
//! [`ExperimentSpec::commission_over_sim_bus`] — commissioning over the simulated CAN bus
//! ([`commission_model`]: the firmware of every module in `sim::assembly::SimAssembly`, the
//! master `modrob_canopen::commission`), the uploaded records checked equal to the served ones.
//!
//! Full stack ([`full::run_full`]): commissioning over the simulated bus, then control over
//! SYNC/PDO with the firmware in the loop, calling the same [`ControlStep::step`] once per SYNC
//! with the positions decoded from the modules' TPDOs; same result type and metrics (Fig. 6's
//! torque comparison included). [`ExperimentSpec::actuation_delay_cycles`] = 1 reproduces that
//! loop's one-period latency in the direct mode (measured: the two agree within 0.4 % RMS).
//!
//! Modules: [`spec`] (what runs), [`step`] (the reusable control cycle), [`trace`] (per-cycle
//! record, CSV), [`plot`] (SVG figures), [`figures`] (Fig. 6–8 as functions), [`tracking`] (the
//! full stack's closed loop over the simulated bus), [`full`] (the full-stack mode of a spec).

pub mod figures;
pub mod full;
pub mod plot;
pub mod progress;
pub mod spec;
pub mod step;
pub mod trace;
pub mod tracking;

use std::sync::Arc;
use std::time::Duration;

use crate::sim_bus::SimBus;
use protocol::record::ModuleRecord;
use serde::Serialize;
use sim::plant::{Plant, PlantConfig, PlantError};

use modrob_model::control::ControlError;
use modrob_model::{Model, SynthesisError, SynthesisOptions};

pub use progress::Progress;
pub use spec::{
    ControllerChoice, ElasticKnobs, ExperimentSpec, Gains, PlantFriction, PlantModel, Sensing,
    StabilityLimits, VelocitySource,
};
pub use step::ControlStep;
pub use trace::{Column, Trace};

/// Why the simulated-bus part of an experiment ([`ExperimentError::Commission`]) failed.
#[derive(Debug, thiserror::Error)]
pub enum FullStackError {
    /// The full stack was asked for a direct-mode-only option.
    #[error(
        "the full stack starts at rest at q = 0 with its own latency: \
         initial_q and actuation_delay_cycles are for the direct mode only"
    )]
    DirectModeOnly,
    /// The simulated assembly could not be built.
    #[error("{0}")]
    Assembly(sim::assembly::AssemblyError),
    /// Commissioning failed.
    #[error("{0}")]
    Commission(modrob_canopen::commission::CommissionError),
    /// The tracking run over the bus failed.
    #[error("{0}")]
    Tracking(Box<tracking::TrackingError>),
    /// Commissioning found another number of modules than the assembly has.
    #[error("found {found} modules, the assembly has {expected}")]
    ModuleCount {
        /// Modules found.
        found: usize,
        /// Modules of the assembly.
        expected: usize,
    },
    /// A module served another record than the file's.
    #[error("module {name} (serial {serial}): the uploaded record differs from the file's")]
    RecordDiffers {
        /// Module name.
        name: String,
        /// Module serial.
        serial: u32,
    },
}

/// Why an experiment could not be set up (an unstable run is a result, not an error).
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A spec field is out of range.
    #[error("experiment spec: `{field}` = {value} is invalid: {requirement}")]
    Spec {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must satisfy.
        requirement: &'static str,
    },
    /// A record does not survive encode → decode.
    #[error("module {name} (serial {serial}): record does not encode/decode: {reason}")]
    Record {
        /// Module name.
        name: String,
        /// Module serial.
        serial: u32,
        /// The codec's refusal.
        reason: modrob_records::characterization::RoundTripError,
    },
    /// The model could not be synthesized.
    #[error("synthesis: {0}")]
    Synthesis(#[from] SynthesisError),
    /// The plant could not be built or refused its initial state.
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
    /// The controller or the Kalman filter could not be built.
    #[error("controller: {0}")]
    Control(ControlError),
    /// Commissioning over the simulated bus failed.
    #[error("commissioning over the simulated bus: {0}")]
    Commission(FullStackError),
    /// Plant and model disagree on the joint count.
    #[error("the plant has {plant} joints, the synthesized model {model}")]
    Dof {
        /// Plant joints.
        plant: usize,
        /// Model joints.
        model: usize,
    },
}

/// How the model was obtained when commissioned over the simulated bus.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CommissionSummary {
    /// Modules found, base first: (node-ID, serial, name).
    pub modules: Vec<(u8, u32, String)>,
    /// Bus time of the commissioning (virtual), ms.
    pub bus_ms: f64,
    /// CAN frames exchanged.
    pub frames: u64,
    /// Wall-clock time, ms.
    pub wall_ms: f64,
}

/// Statistics of one time window of a run (for the "error decreasing, β̂ converging" views).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Window {
    /// Window end, s.
    pub t_end: f64,
    /// RMS of q_d − q over all joints and cycles of the window, rad.
    pub rms_error: f64,
    /// PBAFC's β̂ `[β̂_v, β̂_c]` per joint at the window's end (else `None`).
    pub friction_estimate: Option<Vec<[f64; 2]>>,
}

/// Outcome of one run. Serializes to exactly the JSON of `modrob experiment --json`; the
/// remaining fields are extras for figures and benchmarks.
#[derive(Clone, Debug, Serialize)]
pub struct ExperimentResult {
    /// Assembly name.
    pub assembly: String,
    /// Law: `"id"`, `"pb"`, `"pbafc"` or `"pid"`.
    pub controller: String,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Simulated time actually run, s (shorter than requested when the run went unstable).
    pub duration_s: f64,
    /// Whether the run completed without tripping a stability limit.
    pub stable: bool,
    /// RMS of the true tracking error per joint over the run, rad (JSON: `rms_error_mrad`).
    #[serde(rename = "rms_error_mrad", serialize_with = "json_units::mrad")]
    pub rms_error: Vec<f64>,
    /// RMS per joint over the last quarter of the cycles run, rad (JSON:
    /// `rms_error_final_mrad`).
    #[serde(rename = "rms_error_final_mrad", serialize_with = "json_units::mrad")]
    pub rms_error_final: Vec<f64>,
    /// Max |q_d − q| per joint, rad (JSON: `max_error_mrad`).
    #[serde(rename = "max_error_mrad", serialize_with = "json_units::mrad")]
    pub max_error: Vec<f64>,
    /// Max |applied torque| per joint, N·m (JSON: `max_torque_nm`).
    #[serde(rename = "max_torque_nm")]
    pub max_torque: Vec<f64>,
    /// Simulated time each joint's command was clamped (by the law's torque limit or the
    /// plant's actuator limit, whichever is lower), s.
    pub saturation_s: Vec<f64>,
    /// PBAFC's final `[β̂_v, β̂_c]` per joint (N·m·s/rad, N·m); `null` for other laws. JSON:
    /// per joint `{"beta_v_nms_per_rad", "beta_c_nm"}`.
    #[serde(serialize_with = "json_units::friction_opt")]
    pub friction_estimate: Option<Vec<[f64; 2]>>,
    /// The plant's true `[β_v, β_c]` per joint (JSON as [`Self::friction_estimate`]).
    #[serde(serialize_with = "json_units::friction")]
    pub friction_true: Vec<[f64; 2]>,
    /// Commissioning over the simulated bus, when [`ExperimentSpec::commission_over_sim_bus`].
    #[serde(skip)]
    pub commissioning: Option<CommissionSummary>,
    /// Why the run stopped early (`None` when stable).
    #[serde(skip)]
    pub stop_reason: Option<String>,
    /// The records' nominal `[β_v, β_c]` per joint.
    #[serde(skip)]
    pub friction_nominal: Vec<[f64; 2]>,
    /// Fig. 6: RMS over the run of (model-predicted torque along the reference − applied
    /// torque) per joint, N·m (JSON: `model_torque_rms_diff_nm`; empty unless the run
    /// computed it, as Fig. 6 does).
    #[serde(rename = "model_torque_rms_diff_nm")]
    pub model_torque_rms_diff: Vec<f64>,
    /// RMS of the applied torque per joint, N·m (scale for [`Self::model_torque_rms_diff`];
    /// JSON: `torque_rms_nm`).
    #[serde(rename = "torque_rms_nm")]
    pub torque_rms: Vec<f64>,
    /// Eight equal windows of the requested duration (those reached).
    #[serde(skip)]
    pub windows: Vec<Window>,
    /// Control cycles run.
    #[serde(skip)]
    pub cycles: u64,
    /// Plant RK4 steps taken.
    #[serde(skip)]
    pub plant_steps: u64,
    /// Wall-clock time of the loop (setup excluded), s.
    #[serde(skip)]
    pub wall_s: f64,
    /// The per-cycle trace when [`ExperimentSpec::record_trace`].
    #[serde(skip)]
    pub trace: Option<Trace>,
}

/// Serializers of [`ExperimentResult`]'s JSON: the units of the tables (mrad), friction
/// coefficients as named fields.
mod json_units {
    use serde::Serializer;
    use serde::ser::{SerializeMap, SerializeSeq};

    /// rad → mrad, per joint.
    pub fn mrad<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| x * 1e3))
    }

    struct Coefficients<'a>(&'a [f64; 2]);

    impl serde::Serialize for Coefficients<'_> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            let mut m = s.serialize_map(Some(2))?;
            m.serialize_entry("beta_v_nms_per_rad", &self.0[0])?;
            m.serialize_entry("beta_c_nm", &self.0[1])?;
            m.end()
        }
    }

    /// `[β_v, β_c]` per joint → `{"beta_v_nms_per_rad", "beta_c_nm"}` per joint.
    pub fn friction<S: Serializer>(v: &[[f64; 2]], s: S) -> Result<S::Ok, S::Error> {
        let mut seq = s.serialize_seq(Some(v.len()))?;
        for c in v {
            seq.serialize_element(&Coefficients(c))?;
        }
        seq.end()
    }

    /// [`friction`], or `null`.
    pub fn friction_opt<S: Serializer>(v: &Option<Vec<[f64; 2]>>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(v) => friction(v, s),
            None => s.serialize_none(),
        }
    }
}

const WINDOWS: usize = 8;

fn check_spec(spec: &ExperimentSpec) -> Result<(), ExperimentError> {
    let bad = |field, value, requirement| {
        Err(ExperimentError::Spec {
            field,
            value,
            requirement,
        })
    };
    if !(spec.rate_hz.is_finite() && spec.rate_hz > 0.0 && spec.rate_hz <= 1.0e5) {
        return bad("rate_hz", spec.rate_hz, "must be in (0, 100000] Hz");
    }
    if !(spec.duration_s.is_finite() && spec.duration_s > 0.0 && spec.duration_s <= 3600.0) {
        return bad("duration_s", spec.duration_s, "must be in (0, 3600] s");
    }
    if spec.actuation_delay_cycles > 1000 {
        return bad(
            "actuation_delay_cycles",
            f64::from(spec.actuation_delay_cycles),
            "must be at most 1000 periods",
        );
    }
    if spec.plant_steps_per_cycle < 5 {
        return bad(
            "plant_steps_per_cycle",
            f64::from(spec.plant_steps_per_cycle),
            "the plant must step at least 5 times per control period",
        );
    }
    if let Sensing::Encoder { noise_std } = spec.sensing
        && !(noise_std.is_finite() && noise_std >= 0.0)
    {
        return bad("encoder noise_std", noise_std, "must be finite and ≥ 0 rad");
    }
    if !(spec.limits.max_error > 0.0 && spec.limits.max_saturation_s > 0.0) {
        return bad(
            "limits",
            spec.limits.max_error.min(spec.limits.max_saturation_s),
            "stability limits must be positive",
        );
    }
    Ok(())
}

/// The records as a module serves them: each one encoded and decoded.
pub fn served_records(records: &[ModuleRecord]) -> Result<Vec<ModuleRecord>, ExperimentError> {
    records
        .iter()
        .map(|r| {
            modrob_records::characterization::round_trip(r).map_err(|reason| {
                ExperimentError::Record {
                    name: r.name.to_string(),
                    serial: r.identity.serial,
                    reason,
                }
            })
        })
        .collect()
}

/// Commissions the simulated modules of `records` over the simulated CAN bus (firmware in
/// `sim::assembly::SimAssembly`, master `modrob_canopen::commission` with virtual-time options) and
/// returns the model synthesized from the uploaded records. The uploaded records must equal the
/// served ones (encode → decode of `records`), otherwise this is an error naming the module.
pub fn commission_model(
    records: &[ModuleRecord],
    seed: u64,
) -> Result<(Model, CommissionSummary), ExperimentError> {
    use modrob_canopen::commission::{CommissionOptions, commission};
    use sim::assembly::{AssemblyOptions, SimAssembly};
    let mut asm = SimAssembly::new(
        records,
        AssemblyOptions {
            seed,
            ..AssemblyOptions::default()
        },
    )
    .map_err(|e| ExperimentError::Commission(FullStackError::Assembly(e)))?;
    let c = commission(&mut SimBus(&mut asm), &CommissionOptions::virtual_time())
        .map_err(|e| ExperimentError::Commission(FullStackError::Commission(e)))?;
    let served = served_records(records)?;
    if c.records.len() != served.len() {
        return Err(ExperimentError::Commission(FullStackError::ModuleCount {
            found: c.records.len(),
            expected: served.len(),
        }));
    }
    for (got, want) in c.records.iter().zip(&served) {
        if got != want {
            return Err(ExperimentError::Commission(FullStackError::RecordDiffers {
                name: want.name.to_string(),
                serial: want.identity.serial,
            }));
        }
    }
    let summary = CommissionSummary {
        modules: c
            .modules
            .iter()
            .map(|m| (m.node_id, m.serial, m.name.clone()))
            .collect(),
        bus_ms: c.timing.bus_ms,
        frames: c.timing.frames,
        wall_ms: c.timing.wall_ms,
    };
    Ok((c.model, summary))
}

/// The plant of `spec` (true friction, encoder noise, RK4 step = period / steps per cycle).
pub fn build_plant(spec: &ExperimentSpec) -> Result<Plant, ExperimentError> {
    check_spec(spec)?;
    let base = match spec.plant_friction {
        PlantFriction::AssemblyDependent => {
            PlantConfig::assembly_dependent(&spec.records, spec.friction_seed())
        }
        PlantFriction::Nominal => PlantConfig::nominal(&spec.records),
        PlantFriction::Zero => PlantConfig::frictionless(&spec.records),
    };
    let period_ns = (1.0e9 / spec.rate_hz).round() as u64;
    let step = Duration::from_nanos(period_ns / u64::from(spec.plant_steps_per_cycle));
    let noise = match spec.sensing {
        Sensing::Encoder { noise_std } => noise_std,
        Sensing::Exact => 0.0,
    };
    let config = base.with_step(step).with_encoder_noise(noise);
    let config =
        spec.plant_model
            .apply(config, &spec.records, spec.friction_seed(), spec.elastic)?;
    Ok(Plant::new(&spec.records, config, spec.seed)?)
}

/// Runs `spec` in the direct plant mode (module doc). Errors only for a spec, record, model or
/// plant that cannot be set up; an unstable run returns `stable: false`.
/// The plant's true `[β_v, β_c]` per joint.
pub(crate) fn plant_friction(cfg: &PlantConfig) -> Vec<[f64; 2]> {
    cfg.friction
        .iter()
        .map(|f| [f.viscous, f.coulomb])
        .collect()
}

/// The true `[β_v, β_c]` per joint of a plant configuration (what the plant simulates: the
/// truth an identification is checked against).
pub fn plant_friction_of(cfg: &PlantConfig) -> Vec<[f64; 2]> {
    plant_friction(cfg)
}

/// √(sum / n) per joint: the RMS from per-joint sums of squares over `n` samples.
pub(crate) fn rms(sums: &[f64], n: f64) -> Vec<f64> {
    sums.iter().map(|s| (s / n).sqrt()).collect()
}

pub fn run(spec: &ExperimentSpec) -> Result<ExperimentResult, ExperimentError> {
    check_spec(spec)?;
    let (model, commissioning) = if spec.commission_over_sim_bus {
        let (m, c) = commission_model(&spec.records, spec.seed)?;
        (Arc::new(m), Some(c))
    } else {
        let served = served_records(&spec.records)?;
        (
            Arc::new(Model::from_records(&served, &SynthesisOptions::default())?),
            None,
        )
    };
    let mut plant = build_plant(spec)?;
    let n = plant.dof();
    if n != model.dof() {
        return Err(ExperimentError::Dof {
            plant: n,
            model: model.dof(),
        });
    }
    if let Some(q0) = &spec.initial_q {
        plant.set_state(q0, &vec![0.0; n])?;
    }
    let resolution: Vec<f64> = (0..n).map(|j| plant.encoder_resolution(j)).collect();
    let noise = plant.config().encoder_noise;
    let mut ctl = ControlStep::new(spec, model, &resolution, noise)?;

    let dt = 1.0 / spec.rate_hz;
    let period = Duration::from_nanos((1.0e9 / spec.rate_hz).round() as u64);
    let cycles = (spec.duration_s * spec.rate_hz).round().max(1.0) as usize;
    let adaptive = spec.controller == ControllerChoice::Pbafc;

    // Everything the loop touches, allocated here.
    let mut q_meas = vec![0.0; n];
    let mut dq_meas = vec![0.0; n];
    let mut tau = vec![0.0; n];
    let delay = spec.actuation_delay_cycles as usize;
    let mut pending = vec![vec![0.0; n]; delay + 1];
    let mut tau_model = vec![0.0; n];
    let mut err_sq = Vec::with_capacity(cycles * n);
    let mut max_error = vec![0.0_f64; n];
    let mut max_torque = vec![0.0_f64; n];
    let mut diff_sq = vec![0.0; n];
    let mut tau_sq = vec![0.0; n];
    let mut windows = Vec::with_capacity(WINDOWS);
    let window_len = cycles.div_ceil(WINDOWS).max(1);
    let mut window_sq = 0.0;
    let mut trace = spec.record_trace.then(|| Trace::with_capacity(n, cycles));
    let mut sat_run_s = 0.0;
    let mut sat_cycles = vec![0u64; n];
    let mut law_sat_prev = vec![0u64; n];
    let mut stop_reason: Option<String> = None;
    let mut done = 0usize;

    let wall = std::time::Instant::now();
    for k in 0..cycles {
        let t = k as f64 * dt;
        match spec.sensing {
            Sensing::Encoder { .. } => plant.measure_q_into(&mut q_meas),
            Sensing::Exact => q_meas.copy_from_slice(plant.sensed_q()),
        }
        dq_meas.copy_from_slice(plant.sensed_dq());
        if let Err(e) = ctl.step(t, &q_meas, Some(&dq_meas), &mut tau) {
            stop_reason = Some(format!(
                "t = {t:.4} s: the controller refused its input: {e}"
            ));
            break;
        }
        ctl.predicted_torque(&mut tau_model);
        let (q_d, dq_d, _) = ctl.reference();
        let mut worst: Option<(usize, f64)> = None;
        for j in 0..n {
            let e = q_d[j] - plant.q()[j];
            err_sq.push(e * e);
            window_sq += e * e;
            max_error[j] = max_error[j].max(e.abs());
            if (e.is_nan() || e.abs() > spec.limits.max_error) && worst.is_none() {
                worst = Some((j, e));
            }
        }
        if let Some((j, e)) = worst {
            stop_reason = Some(format!(
                "t = {t:.4} s: joint {j} error {e:.4} rad exceeds the bound {} rad",
                spec.limits.max_error
            ));
            done = k + 1;
            break;
        }
        // Actuation delay: the command of cycle k takes effect at cycle k + d.
        if k == 0 {
            pending.iter_mut().for_each(|p| p.copy_from_slice(&tau));
        } else {
            pending[k % (delay + 1)].copy_from_slice(&tau);
        }
        let command = &pending[(k + 1) % (delay + 1)];
        let plant_clamped = match plant.set_torque(if delay == 0 { &tau } else { command }) {
            Ok(set) => set,
            Err(e) => {
                stop_reason = Some(format!("t = {t:.4} s: the plant refused the torque: {e}"));
                done = k + 1;
                break;
            }
        };
        // Saturation: clamped by the law (its torque limits) or by the plant's actuators
        // (which may be lower: k_τ k_r I_max).
        let law = ctl.controller().saturation().saturated_cycles_per_joint();
        let mut any = false;
        for j in 0..n {
            let clamped = law[j] > law_sat_prev[j] || plant_clamped.contains(j);
            law_sat_prev[j] = law[j];
            if clamped {
                sat_cycles[j] += 1;
                any = true;
            }
        }
        if any {
            sat_run_s += dt;
            if sat_run_s > spec.limits.max_saturation_s {
                stop_reason = Some(format!(
                    "t = {t:.4} s: torque saturated without interruption for {sat_run_s:.3} s"
                ));
                done = k + 1;
                break;
            }
        } else {
            sat_run_s = 0.0;
        }
        let applied = plant.applied_torque();
        for j in 0..n {
            max_torque[j] = max_torque[j].max(applied[j].abs());
            let d = tau_model[j] - applied[j];
            diff_sq[j] += d * d;
            tau_sq[j] += applied[j] * applied[j];
        }
        if let Some(tr) = trace.as_mut() {
            tr.push(&trace::Row {
                t,
                q_d,
                q: plant.q(),
                dq_d,
                dq: plant.dq(),
                dq_used: ctl.velocity(),
                tau: applied,
                tau_model: &tau_model,
                beta: ctl.controller().friction_estimate(),
            });
        }
        if let Err(e) = plant.advance(period) {
            stop_reason = Some(format!("t = {t:.4} s: {e}"));
            done = k + 1;
            break;
        }
        done = k + 1;
        if let Some(p) = &spec.progress {
            p.add_ns(period.as_nanos() as u64);
        }
        if done.is_multiple_of(window_len) || done == cycles {
            let len = done - windows.len() * window_len;
            windows.push(Window {
                t_end: done as f64 * dt,
                rms_error: (window_sq / (len * n) as f64).sqrt(),
                friction_estimate: ctl.controller().friction_estimate().map(<[_]>::to_vec),
            });
            window_sq = 0.0;
        }
    }
    let wall_s = wall.elapsed().as_secs_f64();

    let rows = err_sq.len() / n.max(1);
    let rms_over = |from: usize| -> Vec<f64> {
        (0..n)
            .map(|j| {
                let cnt = rows.saturating_sub(from).max(1);
                let s: f64 = (from..rows).map(|k| err_sq[k * n + j]).sum();
                (s / cnt as f64).sqrt()
            })
            .collect()
    };
    let applied_cycles = done.max(1) as f64;
    let friction_true = plant_friction(plant.config());
    Ok(ExperimentResult {
        assembly: spec.assembly.clone(),
        controller: spec.controller.name().to_string(),
        rate_hz: spec.rate_hz,
        duration_s: done as f64 * dt,
        stable: stop_reason.is_none(),
        rms_error: rms_over(0),
        rms_error_final: rms_over(rows - rows / 4),
        max_error,
        max_torque,
        saturation_s: sat_cycles.iter().map(|&c| c as f64 * dt).collect(),
        friction_estimate: if adaptive {
            ctl.controller().friction_estimate().map(<[_]>::to_vec)
        } else {
            None
        },
        friction_true,
        commissioning,
        stop_reason,
        friction_nominal: ctl.nominal_friction(),
        model_torque_rms_diff: rms(&diff_sq, applied_cycles),
        torque_rms: rms(&tau_sq, applied_cycles),
        windows,
        cycles: done as u64,
        plant_steps: (plant.time().as_nanos() / plant.config().step.as_nanos().max(1)) as u64,
        wall_s,
        trace,
    })
}
