//! LSS slave / Fastscan / chain-order addressing on a shared in-memory bus with virtual time.

use embedded_can::Frame;
use protocol::cob::NodeId;
use protocol::lss::{
    ChainEvent, ChainMaster, FastscanMaster, FastscanResult, LssEvent, LssMode, LssSlave,
};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use protocol::wire::lss::{LssAddress, LssRequest, LssResponse};

struct XorShift(u64);
impl XorShift {
    fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
}

fn addr(rng: &mut XorShift) -> LssAddress {
    LssAddress::from_parts([
        0x0000_0A5E,
        rng.next() as u32,
        (rng.next() % 4) as u32,
        rng.next() as u32,
    ])
}

/// Wire the chain: module 0's input is tied active; module i's input is module i-1's output.
fn wire_chain(slaves: &mut [LssSlave]) {
    let mut input = true;
    for s in slaves.iter_mut() {
        s.set_chain_input(input);
        input = s.chain_output();
    }
}

/// Run the chain master against `slaves` until it is idle; returns its events and the probe count.
fn run_chain(
    slaves: &mut [LssSlave],
    timeout: Duration,
) -> (Vec<ChainEvent>, usize, Vec<Vec<LssEvent>>, Instant) {
    let mut m = ChainMaster::new(timeout);
    let mut now = Instant::ZERO;
    m.start(now, NodeId::new(1).unwrap());
    let mut events = Vec::new();
    let mut slave_events = vec![Vec::new(); slaves.len()];
    let mut frames = 0;
    for _ in 0..100_000 {
        wire_chain(slaves);
        let mut progressed = false;
        while let Some(f) = m.poll_transmit() {
            progressed = true;
            frames += 1;
            now += Duration::from_micros(130);
            for s in slaves.iter_mut() {
                s.handle_frame(&f);
            }
        }
        for (i, s) in slaves.iter_mut().enumerate() {
            while let Some(f) = s.poll_transmit() {
                progressed = true;
                frames += 1;
                assert_eq!(f.cob_id(), Some(0x7E4));
                m.handle_frame(now, &f);
            }
            slave_events[i].extend(s.poll_event());
        }
        events.extend(std::iter::from_fn(|| m.poll_event()));
        if progressed {
            continue;
        }
        if !m.is_busy() {
            return (events, frames, slave_events, now);
        }
        now = now.max(m.poll_timeout().expect("busy master has a deadline"));
        m.handle_timeout(now);
        events.extend(std::iter::from_fn(|| m.poll_event()));
    }
    panic!("chain scan did not end");
}

#[test]
fn chain_order_addressing_assigns_physical_order() {
    let mut rng = XorShift(0x1234_5678);
    for n in [0usize, 1, 2, 6, 9] {
        let addrs: Vec<LssAddress> = (0..n).map(|_| addr(&mut rng)).collect();
        let mut slaves: Vec<LssSlave> = addrs
            .iter()
            .map(|a| LssSlave::new(*a, None, true))
            .collect();
        let (events, frames, slave_events, end) = run_chain(&mut slaves, Duration::from_millis(2));
        let want: Vec<ChainEvent> = addrs
            .iter()
            .enumerate()
            .map(|(i, a)| ChainEvent::Assigned {
                node: NodeId::new(i as u8 + 1).unwrap(),
                address: *a,
            })
            .chain([ChainEvent::Finished { count: n as u8 }])
            .collect();
        assert_eq!(events, want, "{n} modules");
        for (i, s) in slaves.iter().enumerate() {
            let id = NodeId::new(i as u8 + 1).unwrap();
            assert_eq!(s.node_id(), Some(id));
            assert!(s.chain_output());
            assert_eq!(s.mode(), LssMode::Waiting);
            assert_eq!(slave_events[i], vec![LssEvent::NodeIdActivated(id)]);
        }
        println!(
            "chain of {n}: {frames} LSS frames, {} ms virtual time with 2 ms timeouts",
            end.as_micros() / 1000
        );
    }
}

#[test]
fn fastscan_finds_one_of_several_and_only_unconfigured() {
    let mut rng = XorShift(99);
    let addrs: Vec<LssAddress> = (0..5).map(|_| addr(&mut rng)).collect();
    let mut slaves: Vec<LssSlave> = addrs
        .iter()
        .map(|a| LssSlave::new(*a, None, false))
        .collect();
    // Module 2 is already configured: it must not take part.
    slaves[2] = LssSlave::new(addrs[2], NodeId::new(9), false);
    for s in &mut slaves {
        s.set_chain_input(true);
    }
    let mut found = Vec::new();
    for _ in 0..6 {
        let mut m = FastscanMaster::new(Duration::from_millis(1));
        let mut now = Instant::ZERO;
        m.start(now);
        let result = loop {
            while let Some(f) = m.poll_transmit() {
                for s in &mut slaves {
                    s.handle_frame(&f);
                    while let Some(r) = s.poll_transmit() {
                        m.handle_frame(now, &r);
                    }
                }
            }
            if let Some(r) = m.poll_result() {
                break r;
            }
            now = m.poll_timeout().unwrap();
            m.handle_timeout(now);
        };
        match result {
            FastscanResult::Found(a) => {
                found.push(a);
                // Give the one in configuration state a node-ID and release it.
                let cfg: Vec<usize> = (0..5)
                    .filter(|&i| slaves[i].mode() == LssMode::Configuration)
                    .collect();
                assert_eq!(cfg.len(), 1);
                assert_eq!(slaves[cfg[0]].address(), a);
                for (req, _) in [
                    (
                        LssRequest::ConfigureNodeId {
                            node_id: 20 + found.len() as u8,
                        },
                        (),
                    ),
                    (
                        LssRequest::SwitchGlobal {
                            configuration: false,
                        },
                        (),
                    ),
                ] {
                    let mut b = [0; 8];
                    req.emit(&mut b);
                    let f = CanFrame::new_standard(0x7E5, &b).unwrap();
                    for s in &mut slaves {
                        s.handle_frame(&f);
                        let _ = s.poll_transmit();
                    }
                }
            }
            FastscanResult::NoSlave => break,
            FastscanResult::Lost => panic!("lost"),
        }
    }
    let mut want: Vec<LssAddress> = [0, 1, 3, 4].iter().map(|&i| addrs[i]).collect();
    want.sort_by_key(|a| (a.vendor, a.product, a.revision, a.serial));
    let mut got = found.clone();
    got.sort_by_key(|a| (a.vendor, a.product, a.revision, a.serial));
    assert_eq!(got, want);
}

fn lss(req: LssRequest) -> CanFrame {
    let mut b = [0; 8];
    req.emit(&mut b);
    CanFrame::new_standard(0x7E5, &b).unwrap()
}

fn answer(s: &mut LssSlave, req: LssRequest) -> Option<LssResponse> {
    s.handle_frame(&lss(req));
    s.poll_transmit().map(|f| LssResponse::parse(f.payload()))
}

#[test]
fn selective_switch_inquire_configure_store_bit_timing() {
    let a = LssAddress::from_parts([1, 2, 3, 4]);
    let mut s = LssSlave::new(a, None, true);
    assert_eq!(
        answer(
            &mut s,
            LssRequest::SwitchGlobal {
                configuration: true
            }
        ),
        None
    );
    assert_eq!(
        s.mode(),
        LssMode::Waiting,
        "chain input deasserted: LSS ignored"
    );
    s.set_chain_input(true);
    assert!(!s.chain_output());
    for (part, value) in [(0, 1), (1, 2), (2, 3)] {
        assert_eq!(
            answer(&mut s, LssRequest::SwitchSelective { part, value }),
            None
        );
    }
    assert_eq!(
        answer(&mut s, LssRequest::SwitchSelective { part: 3, value: 4 }),
        Some(LssResponse::SwitchSelective)
    );
    assert_eq!(s.mode(), LssMode::Configuration);
    for part in 0..4u8 {
        assert_eq!(
            answer(&mut s, LssRequest::Inquire { part }),
            Some(LssResponse::Inquire {
                part,
                value: u32::from(part) + 1
            })
        );
    }
    assert_eq!(
        answer(&mut s, LssRequest::Inquire { part: 4 }),
        Some(LssResponse::Inquire {
            part: 4,
            value: 0xFF
        })
    );
    assert_eq!(
        answer(&mut s, LssRequest::ConfigureNodeId { node_id: 0 }),
        Some(LssResponse::Confirm {
            cs: 0x11,
            error: 1,
            spec: 0
        })
    );
    assert_eq!(
        answer(&mut s, LssRequest::ConfigureNodeId { node_id: 7 }),
        Some(LssResponse::Confirm {
            cs: 0x11,
            error: 0,
            spec: 0
        })
    );
    assert_eq!(
        answer(
            &mut s,
            LssRequest::ConfigureBitTiming { table: 0, index: 5 }
        ),
        Some(LssResponse::Confirm {
            cs: 0x13,
            error: 1,
            spec: 0
        })
    );
    assert_eq!(
        answer(
            &mut s,
            LssRequest::ConfigureBitTiming { table: 0, index: 0 }
        ),
        Some(LssResponse::Confirm {
            cs: 0x13,
            error: 0,
            spec: 0
        })
    );
    assert_eq!(s.poll_event(), Some(LssEvent::BitTimingConfigured(0)));
    assert_eq!(
        answer(&mut s, LssRequest::ActivateBitTiming { delay_ms: 10 }),
        None
    );
    assert_eq!(s.poll_event(), Some(LssEvent::ActivateBitTiming(10)));
    assert_eq!(
        answer(&mut s, LssRequest::StoreConfiguration),
        Some(LssResponse::Confirm {
            cs: 0x17,
            error: 0,
            spec: 0
        })
    );
    assert_eq!(s.poll_event(), Some(LssEvent::Store { node_id: 7 }));
    assert_eq!(
        answer(
            &mut s,
            LssRequest::SwitchGlobal {
                configuration: false
            }
        ),
        None
    );
    assert_eq!(
        s.poll_event(),
        Some(LssEvent::NodeIdActivated(NodeId::new(7).unwrap()))
    );
    assert!(s.chain_output());
    // Configured: no longer answers identify-non-configured or fastscan.
    assert_eq!(answer(&mut s, LssRequest::IdentifyNonConfigured), None);
    assert_eq!(
        answer(
            &mut s,
            LssRequest::Fastscan {
                id_number: 0,
                bit_checked: 0x80,
                sub: 0,
                next: 0
            }
        ),
        None
    );
    // Identify remote slave by ranges.
    let ident = |s: &mut LssSlave, lo: u32, hi: u32| {
        let mut last = None;
        for (step, value) in [(0u8, 1u32), (1, 2), (2, lo), (3, hi), (4, 0), (5, 100)] {
            last = answer(s, LssRequest::IdentifyRemote { step, value });
        }
        last
    };
    assert_eq!(ident(&mut s, 0, 10), Some(LssResponse::IdentifySlave));
    assert_eq!(ident(&mut s, 4, 10), None, "revision 3 outside 4..=10");
    // Un-configure: drops the chain output.
    let _ = answer(
        &mut s,
        LssRequest::SwitchGlobal {
            configuration: true,
        },
    );
    let _ = answer(&mut s, LssRequest::ConfigureNodeId { node_id: 0xFF });
    let _ = answer(
        &mut s,
        LssRequest::SwitchGlobal {
            configuration: false,
        },
    );
    assert_eq!(s.poll_event(), Some(LssEvent::Unconfigured));
    assert!(!s.chain_output());
    let mut no_store = LssSlave::new(a, None, false);
    no_store.set_chain_input(true);
    let _ = answer(
        &mut no_store,
        LssRequest::SwitchGlobal {
            configuration: true,
        },
    );
    assert_eq!(
        answer(&mut no_store, LssRequest::StoreConfiguration),
        Some(LssResponse::Confirm {
            cs: 0x17,
            error: 1,
            spec: 0
        })
    );
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Random frames never panic the slave; every answer is an 8-byte 0x7E4 frame with a known
        /// response code.
        #[test]
        fn slave_survives_random_frames(frames in proptest::collection::vec(
            (prop_oneof![Just(0x7E5u16), Just(0x7E5), 0u16..0x800],
             proptest::collection::vec(any::<u8>(), 0..=8),
             prop_oneof![Just(0x04u8), Just(0x11), Just(0x4C), Just(0x51), Just(0x40), Just(0x5E), any::<u8>()],
             any::<bool>()),
            0..80)) {
            let mut s = LssSlave::new(LssAddress::from_parts([1, 2, 3, 4]), None, true);
            for (id, mut data, cmd, chain) in frames {
                if let Some(b) = data.first_mut() { *b = cmd; }
                s.set_chain_input(chain);
                s.handle_frame(&CanFrame::new_standard(id, &data).unwrap());
                if let Some(out) = s.poll_transmit() {
                    prop_assert_eq!(out.cob_id(), Some(0x7E4));
                    prop_assert_eq!(out.dlc(), 8);
                    prop_assert!(!matches!(LssResponse::parse(out.payload()), LssResponse::Unknown(_)));
                }
                prop_assert!(s.poll_transmit().is_none());
                let _ = s.poll_event();
                prop_assert!(!s.chain_output() || (chain && s.node_id().is_some()));
            }
        }
    }
}
