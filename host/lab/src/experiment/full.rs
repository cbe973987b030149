//! The full-stack mode of an experiment: the spec's plant behind a [`sim::assembly::SimAssembly`]
//! (every module's firmware on the simulated CAN bus), commissioned on the fly
//! ([`modrob_canopen::commission`]), then controlled over SYNC/PDO at `spec.rate_hz` by
//! [`crate::experiment::tracking::run_tracking`] with the same [`super::ControlStep`] as the direct
//! mode ([`super::run`]). The result has the same fields as the direct mode's, Fig. 6's
//! `model_torque_rms_diff` / `torque_rms` and the eight error windows included; there the
//! applied torque is the plant's, i.e. what the firmware's drives applied after the ‰
//! quantization, paired with the model's torque at the time it acts (cycles 1.., see
//! [`crate::experiment::tracking::TrackingResult::model_torque_rms_diff`]).
//!
//! Measured difference to the direct mode: the full stack behaves as the direct mode with one
//! period of actuation delay (`tests/tests/cyclic_vs_direct.rs`: error RMS within 0.4 %, Fig. 6's
//! torque mismatch within 0.4 %). That latency is also why Fig. 8's PBAFC (K = K_V = 50 I)
//! saturates the wrist here and not in the direct mode without delay: a ≈ 60 Hz limit cycle of
//! joint 6's velocity loop, clamped at the record's torque limit.

use sim::assembly::{AssemblyOptions, SimAssembly};

use super::tracking::run_tracking;
use super::{
    CommissionSummary, ExperimentError, ExperimentResult, ExperimentSpec, FullStackError,
    build_plant,
};
use modrob_canopen::cyclic::CyclicOptions;

/// Runs `spec` through the full stack (module doc). The plant is configured exactly as in the
/// direct mode ([`build_plant`]: friction, integration step, encoder noise); `spec.initial_q`
/// and `spec.actuation_delay_cycles` are not supported here (the delay is the stack's own).
/// Errors for a spec, assembly, commissioning or bus set-up that fails; an unstable run returns
/// `stable: false`.
pub fn run_full(spec: &ExperimentSpec) -> Result<ExperimentResult, ExperimentError> {
    if spec.initial_q.is_some() || spec.actuation_delay_cycles != 0 {
        return Err(ExperimentError::Commission(FullStackError::DirectModeOnly));
    }
    let plant_cfg = build_plant(spec)?.config().clone();
    let plant_step_ns = plant_cfg.step.as_nanos().max(1);
    let asm = SimAssembly::new(
        &spec.records,
        AssemblyOptions {
            seed: spec.seed,
            plant: Some(plant_cfg),
            ..AssemblyOptions::default()
        },
    )
    .map_err(|e| ExperimentError::Commission(FullStackError::Assembly(e)))?;
    let r = run_tracking(asm, spec, &CyclicOptions::virtual_time(spec.rate_hz))
        .map_err(|e| ExperimentError::Commission(FullStackError::Tracking(Box::new(e))))?;
    Ok(ExperimentResult {
        assembly: spec.assembly.clone(),
        controller: r.controller,
        rate_hz: r.rate_hz,
        duration_s: r.duration_s,
        stable: r.stable,
        rms_error: r.rms_error,
        rms_error_final: r.rms_error_final,
        max_error: r.max_error,
        max_torque: r.max_torque,
        saturation_s: r.saturation_s,
        friction_estimate: r.friction_estimate,
        friction_true: r.friction_true,
        commissioning: Some(CommissionSummary {
            modules: r.modules,
            bus_ms: r.commission_bus_ms,
            frames: r.commission_frames,
            wall_ms: r.commission_wall_ms,
        }),
        stop_reason: r.stop_reason,
        friction_nominal: r.friction_nominal,
        model_torque_rms_diff: r.model_torque_rms_diff,
        torque_rms: r.torque_rms,
        windows: r.windows,
        cycles: r.cycles,
        plant_steps: (r.duration_s * 1e9 / plant_step_ns as f64).round() as u64,
        wall_s: r.wall_s,
        trace: r.trace,
    })
}
