//! Arbitration order, no self-echo, mailboxes, RX FIFO overrun — through the firmware-facing port.

use embedded_can::nb::Can;
use protocol::time::Instant;
use protocol::wire::CanFrame;
use sim::bus::{BusConfig, NodeConfig, SimBus, frame_bits};
use sim::port::{PortError, SimCanPort};
use std::cell::RefCell;
use std::rc::Rc;

fn f(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new_standard(id, data).unwrap()
}

fn bus_with(n: usize, depth: usize) -> (Rc<RefCell<SimBus>>, Vec<SimCanPort>) {
    let bus = Rc::new(RefCell::new(SimBus::new(BusConfig::default(), 7)));
    let ports = (0..n)
        .map(|i| {
            let node = bus.borrow_mut().attach(NodeConfig {
                rx_fifo_depth: depth,
                name: format!("n{i}"),
            });
            SimCanPort::new(bus.clone(), node)
        })
        .collect();
    (bus, ports)
}

fn drain(p: &mut SimCanPort) -> Vec<CanFrame> {
    let mut v = Vec::new();
    loop {
        match p.receive() {
            Ok(x) => v.push(x),
            Err(nb::Error::WouldBlock) => return v,
            Err(nb::Error::Other(e)) => panic!("{e}"),
        }
    }
}

#[test]
fn lowest_identifier_wins_and_each_frame_takes_its_bit_time() {
    let (bus, mut p) = bus_with(4, 16);
    bus.borrow_mut().enable_trace();
    let (a, b, c) = (f(0x300, &[1]), f(0x100, &[2, 2]), f(0x200, &[]));
    p[0].transmit(&a).unwrap();
    p[1].transmit(&b).unwrap();
    p[2].transmit(&c).unwrap();
    bus.borrow_mut().run_until(Instant::from_millis(1));
    assert_eq!(drain(&mut p[3]), vec![b, c, a]);
    let t: Vec<u64> = bus
        .borrow_mut()
        .take_trace()
        .iter()
        .map(|t| t.time.as_micros())
        .collect();
    let (lb, lc, la) = (
        frame_bits(&b).total as u64,
        frame_bits(&c).total as u64,
        frame_bits(&a).total as u64,
    );
    assert_eq!(t, vec![lb, lb + lc, lb + lc + la]);
}

#[test]
fn equal_identifiers_tie_break_by_node_order_then_request_order() {
    let (bus, mut p) = bus_with(3, 16);
    // Node 1 queues first, node 0 second: node 0 still wins the tie.
    p[1].transmit(&f(0x181, &[1])).unwrap();
    p[0].transmit(&f(0x181, &[0])).unwrap();
    p[1].transmit(&f(0x181, &[2])).unwrap();
    bus.borrow_mut().run_until(Instant::from_millis(1));
    let got: Vec<u8> = drain(&mut p[2]).iter().map(|x| x.payload()[0]).collect();
    assert_eq!(got, vec![0, 1, 2]);
}

#[test]
fn a_frame_is_delivered_to_every_other_node_but_not_echoed() {
    let (bus, mut p) = bus_with(3, 16);
    let x = f(0x701, &[0x05]);
    p[0].transmit(&x).unwrap();
    bus.borrow_mut().run_until(Instant::from_millis(1));
    assert_eq!(drain(&mut p[0]), vec![]);
    assert_eq!(drain(&mut p[1]), vec![x]);
    assert_eq!(drain(&mut p[2]), vec![x]);
    let s = bus.borrow().node_stats(p[0].node());
    assert_eq!((s.tx_frames, s.rx_frames), (1, 0));
}

#[test]
fn three_mailboxes_then_would_block_until_one_frees() {
    let (bus, mut p) = bus_with(2, 16);
    for i in 0..3 {
        assert_eq!(p[0].transmit(&f(0x100, &[i])), Ok(None));
    }
    assert_eq!(p[0].transmit(&f(0x100, &[3])), Err(nb::Error::WouldBlock));
    // One frame on the wire and done: one mailbox frees.
    let one = frame_bits(&f(0x100, &[0])).total as u64;
    bus.borrow_mut().run_until(Instant::from_micros(one));
    assert_eq!(p[0].tx_pending(), 2);
    assert_eq!(p[0].transmit(&f(0x100, &[3])), Ok(None));
}

#[test]
fn full_rx_fifo_drops_and_reports_overrun_once() {
    let (bus, mut p) = bus_with(2, 2);
    for round in 0..2u8 {
        for i in 0..3 {
            p[0].transmit(&f(0x200, &[round, i])).unwrap();
        }
        bus.borrow_mut()
            .run_until(Instant::from_millis(u64::from(round) + 1));
    }
    // 6 frames arrived at a 2-deep FIFO that was never read: the first 2 kept, 4 lost.
    assert_eq!(p[1].receive(), Err(nb::Error::Other(PortError::Overrun)));
    assert_eq!(p[1].receive(), Ok(f(0x200, &[0, 0])));
    assert_eq!(p[1].receive(), Ok(f(0x200, &[0, 1])));
    assert_eq!(p[1].receive(), Err(nb::Error::WouldBlock));
    let s = bus.borrow().node_stats(p[1].node());
    assert_eq!((s.rx_frames, s.rx_overruns), (2, 4));
    assert_eq!(bus.borrow().stats().frames, 6);
}

#[test]
fn default_fifo_depth_is_16() {
    assert_eq!(NodeConfig::default().rx_fifo_depth, 16);
    let (bus, mut p) = bus_with(2, NodeConfig::default().rx_fifo_depth);
    for i in 0..17u8 {
        while p[0].transmit(&f(0x300, &[i])).is_err() {
            let t = bus.borrow().next_event(Instant::ZERO).unwrap();
            bus.borrow_mut().process(t);
        }
    }
    bus.borrow_mut().run_until(Instant::from_millis(10));
    assert_eq!(bus.borrow().rx_len(p[1].node()), 16);
    assert_eq!(p[1].receive(), Err(nb::Error::Other(PortError::Overrun)));
    assert_eq!(drain(&mut p[1]).len(), 16);
}
