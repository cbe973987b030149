//! Test cases of the protocol and firmware logic, `no_std` and allocation-free: the target
//! harness (`firmware/target-tests/src/main.rs`) runs them on `thumbv7em-none-eabihf` under QEMU,
//! and `firmware/tests/target_cases.rs` runs the same code on the host under `cargo test`.
//!
//! A case is a `fn()` that panics on failure. The including crate provides
//! `crate::probe::measure(path, f)`, which runs `f` (one call of the module's boot or poll path)
//! and on the target measures its stack use.

pub mod drive;
pub mod fakes;
pub mod handoff;
pub mod module;
pub mod record;
pub mod storage;

/// The module's main-loop paths whose stack use the harness measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Path {
    /// `Module::new`: load, decode and validate the stored record.
    Boot = 0,
    /// `Module::poll`: one main-loop iteration (frames in, timers, frames out).
    Poll = 1,
}

impl Path {
    pub const COUNT: usize = 2;
    pub const ALL: &'static [Path] = &[Path::Boot, Path::Poll];
    pub fn name(self) -> &'static str {
        match self {
            Path::Boot => "Module::new (boot: load, decode, validate the record)",
            Path::Poll => "Module::poll (main loop: LSS, NMT, SDO incl. block transfers, PDO)",
        }
    }
}

/// Every case, in the order the harness runs them.
pub const ALL: &[(&str, fn())] = &[
    (
        "record::records_encode_to_the_known_bytes",
        record::records_encode_to_the_known_bytes,
    ),
    (
        "record::known_bytes_decode_to_the_records",
        record::known_bytes_decode_to_the_records,
    ),
    (
        "record::every_bit_flip_and_truncation_is_refused",
        record::every_bit_flip_and_truncation_is_refused,
    ),
    (
        "record::wrong_version_is_refused_naming_it",
        record::wrong_version_is_refused_naming_it,
    ),
    (
        "record::validation_names_serial_and_field",
        record::validation_names_serial_and_field,
    ),
    (
        "record::non_finite_fields_are_refused_on_the_fpu",
        record::non_finite_fields_are_refused_on_the_fpu,
    ),
    (
        "record::float_semantics_match_the_host",
        record::float_semantics_match_the_host,
    ),
    (
        "drive::torque_maps_to_current_and_clamps",
        drive::torque_maps_to_current_and_clamps,
    ),
    (
        "drive::non_finite_commands_and_limits_are_refused",
        drive::non_finite_commands_and_limits_are_refused,
    ),
    (
        "drive::watchdog_trips_after_the_deadline_and_latches",
        drive::watchdog_trips_after_the_deadline_and_latches,
    ),
    (
        "drive::position_and_velocity_limits_refuse_outward_torque_then_fault",
        drive::position_and_velocity_limits_refuse_outward_torque_then_fault,
    ),
    (
        "storage::empty_store_and_round_trip",
        storage::empty_store_and_round_trip,
    ),
    (
        "storage::a_power_cut_at_every_operation_leaves_the_old_or_the_new_record",
        storage::a_power_cut_at_every_operation_leaves_the_old_or_the_new_record,
    ),
    (
        "storage::commit_refuses_undecodable_or_invalid_records_and_writes_nothing",
        storage::commit_refuses_undecodable_or_invalid_records_and_writes_nothing,
    ),
    (
        "module::lss_slave_follows_the_chain_fastscan_and_configuration",
        module::lss_slave_follows_the_chain_fastscan_and_configuration,
    ),
    (
        "module::nmt_states_and_heartbeat",
        module::nmt_states_and_heartbeat,
    ),
    (
        "module::sdo_server_expedited_segmented_block_and_aborts",
        module::sdo_server_expedited_segmented_block_and_aborts,
    ),
    (
        "module::record_download_is_validated_then_saved",
        module::record_download_is_validated_then_saved,
    ),
    (
        "module::drive_cycle_over_pdo_clamps_and_stops_on_the_deadline",
        module::drive_cycle_over_pdo_clamps_and_stops_on_the_deadline,
    ),
    (
        "handoff::a_verified_image_starts_at_its_vector_table",
        handoff::a_verified_image_starts_at_its_vector_table,
    ),
    (
        "handoff::a_damaged_or_half_written_image_is_not_started",
        handoff::a_damaged_or_half_written_image_is_not_started,
    ),
    (
        "handoff::a_vector_table_that_cannot_start_is_refused",
        handoff::a_vector_table_that_cannot_start_is_refused,
    ),
];
