//! `protocol::master::cyclic::Cyclic` (the sans-IO cyclic master): arbitrary frames (SDO
//! responses, TPDOs, heartbeats, EMCY, any frame), commands and time steps; the body and its
//! input format are `protocol::master::cyclic::fuzz` (also run as the property test
//! `protocol/tests/cyclic_master_fuzz.rs`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    protocol::master::cyclic::fuzz::drive(data);
});
