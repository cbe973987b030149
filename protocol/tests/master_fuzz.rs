//! The `master` fuzz target's body (`protocol::master::fuzz`) as a property test, for machines
//! without cargo-fuzz: arbitrary frames and time steps into the commissioning master.

use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_frames_and_timeouts_never_break_the_master(data in proptest::collection::vec(any::<u8>(), 0..600)) {
        protocol::master::fuzz::drive(&data);
    }

    #[test]
    fn plausible_answers_never_break_the_master(ops in proptest::collection::vec((0u8..5, any::<[u8; 9]>()), 0..200)) {
        // Ops whose first byte selects the kind evenly (more progress than raw bytes).
        let mut data = Vec::new();
        for (op, b) in ops {
            data.push(op);
            data.extend_from_slice(&b);
        }
        protocol::master::fuzz::drive(&data);
    }
}
