//! The target-ISA test cases (`firmware/target-tests/src/cases/`), run on the host: the same
//! `no_std` code that `firmware/target-tests` runs on thumbv7em-none-eabihf under QEMU, so a case
//! that fails on one side only points at the ISA (float, word size, codegen), not at the test.

#[path = "../target-tests/src/cases/mod.rs"]
#[allow(dead_code)]
mod cases;

/// On the host the paths are only run, not measured (stack painting is the target's).
mod probe {
    pub fn measure<R>(_path: crate::cases::Path, f: impl FnOnce() -> R) -> R {
        f()
    }
}

macro_rules! host_cases {
    ($($m:ident :: $f:ident),* $(,)?) => {
        $( #[test] fn $f() { cases::$m::$f() } )*
        /// Every case in `cases::ALL` has a host test above (and no more).
        #[test]
        fn every_target_case_runs_on_the_host() {
            let here: &[&str] = &[$(concat!(stringify!($m), "::", stringify!($f))),*];
            let all: Vec<&str> = cases::ALL.iter().map(|(n, _)| *n).collect();
            assert_eq!(all, here);
        }
    };
}

host_cases!(
    record::records_encode_to_the_known_bytes,
    record::known_bytes_decode_to_the_records,
    record::every_bit_flip_and_truncation_is_refused,
    record::wrong_version_is_refused_naming_it,
    record::validation_names_serial_and_field,
    record::non_finite_fields_are_refused_on_the_fpu,
    record::float_semantics_match_the_host,
    drive::torque_maps_to_current_and_clamps,
    drive::non_finite_commands_and_limits_are_refused,
    drive::watchdog_trips_after_the_deadline_and_latches,
    drive::position_and_velocity_limits_refuse_outward_torque_then_fault,
    storage::empty_store_and_round_trip,
    storage::a_power_cut_at_every_operation_leaves_the_old_or_the_new_record,
    storage::commit_refuses_undecodable_or_invalid_records_and_writes_nothing,
    module::lss_slave_follows_the_chain_fastscan_and_configuration,
    module::nmt_states_and_heartbeat,
    module::sdo_server_expedited_segmented_block_and_aborts,
    module::record_download_is_validated_then_saved,
    module::drive_cycle_over_pdo_clamps_and_stops_on_the_deadline,
    handoff::a_verified_image_starts_at_its_vector_table,
    handoff::a_damaged_or_half_written_image_is_not_started,
    handoff::a_vector_table_that_cannot_start_is_refused,
);
