//! `protocol::master::Master` (the sans-IO commissioning master): arbitrary frames (LSS answers,
//! SDO responses, serial answers, any frame) and time steps; the body and its input format are
//! `protocol::master::fuzz` (also run as the property test `protocol/tests/master_fuzz.rs`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    protocol::master::fuzz::drive(data);
});
