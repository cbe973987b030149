//! The `cyclic_master` fuzz target's body (`protocol::master::cyclic::fuzz`) as a property test,
//! for machines without cargo-fuzz: arbitrary frames, commands and time steps into the cyclic
//! master.

use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 1000, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_frames_and_timeouts_never_break_the_cyclic_master(data in proptest::collection::vec(any::<u8>(), 0..600)) {
        protocol::master::cyclic::fuzz::drive(&data);
    }

    #[test]
    fn helpful_slaves_commands_and_tpdos_never_break_the_cyclic_master(
        ops in proptest::collection::vec((0u8..8, any::<[u8; 10]>()), 0..300)
    ) {
        // Start with helpful slaves (op 7) so that configuration gets through, then ops whose
        // first byte selects the kind evenly; TPDOs (2), commands (6) and time (0) dominate.
        let mut data = vec![7u8];
        for (op, b) in ops {
            let op = [0, 2, 2, 6, 0, 1, 3, 4][usize::from(op)] ;
            data.push(op);
            data.extend_from_slice(&b);
        }
        protocol::master::cyclic::fuzz::drive(&data);
    }
}
