//! Arbitrary bytes into the module-record decoder: it must return a record or an error, never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = protocol::record::decode(data);
});
