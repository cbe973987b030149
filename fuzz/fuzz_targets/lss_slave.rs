//! Feeds arbitrary frames to the LSS slave. Input: repeated `[flags, bytes…]`: `flags % 9` data bytes
//! follow, bit 4 is the chain input, bit 5 picks a random COB-ID instead of 0x7E5.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::lss::LssSlave;
use protocol::wire::CanFrame;
use protocol::wire::lss::{LssAddress, LssResponse};

fuzz_target!(|data: &[u8]| {
    let mut s = LssSlave::new(LssAddress::from_parts([1, 2, 3, 4]), None, true);
    let mut rest = data;
    while let [flags, tail @ ..] = rest {
        let n = usize::from(*flags % 9).min(tail.len());
        let (bytes, next) = tail.split_at(n);
        rest = next;
        s.set_chain_input(flags & 0x10 != 0);
        let id = if flags & 0x20 != 0 {
            u16::from(*flags) << 3
        } else {
            0x7E5
        };
        let Some(frame) = CanFrame::new_standard(id, bytes) else {
            continue;
        };
        s.handle_frame(&frame);
        if let Some(out) = s.poll_transmit() {
            assert_eq!(out.cob_id(), Some(0x7E4));
            assert!(!matches!(
                LssResponse::parse(out.payload()),
                LssResponse::Unknown(_)
            ));
        }
        assert!(s.poll_transmit().is_none());
        let _ = s.poll_event();
        assert!(!s.chain_output() || (flags & 0x10 != 0 && s.node_id().is_some()));
    }
});
