//! Injected faults: reception drops, corruption + retransmission, bus-off, disconnection.

use protocol::time::Instant;
use protocol::wire::CanFrame;
use sim::bus::{BusConfig, LinkState, NodeConfig, NodeHandle, SimBus, TxError, frame_bits};
use sim::fault::IdFilter;

fn f(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new_standard(id, data).unwrap()
}

fn bus3() -> (SimBus, Vec<NodeHandle>) {
    let mut bus = SimBus::new(BusConfig::default(), 11);
    let n = (0..3).map(|_| bus.attach(NodeConfig::default())).collect();
    (bus, n)
}

#[test]
fn drop_at_one_node_only() {
    let (mut bus, n) = bus3();
    bus.faults_mut().node(n[1]).rx_drop_next = 1;
    let x = f(0x181, &[1, 2]);
    bus.try_transmit(n[0], &x).unwrap();
    bus.try_transmit(n[0], &x).unwrap();
    bus.run_until(Instant::from_millis(1));
    assert_eq!(bus.rx_len(n[1]), 1, "first copy lost at node 1");
    assert_eq!(bus.rx_len(n[2]), 2);
    assert_eq!(bus.node_stats(n[1]).rx_fault_drops, 1);
    assert_eq!(bus.stats().error_frames, 0);
}

#[test]
fn corrupted_frame_costs_an_error_frame_and_is_retransmitted() {
    let (mut bus, n) = bus3();
    bus.enable_trace();
    bus.faults_mut().node(n[0]).tx_corrupt_next = 1;
    let x = f(0x605, &[0x40, 0, 0x20, 0, 0, 0, 0, 0]);
    bus.try_transmit(n[0], &x).unwrap();
    bus.run_until(Instant::from_millis(1));
    let bits = frame_bits(&x);
    // Destroyed attempt: SOF..CRC stuffed + CRC del + ACK + ACK del, then 6 + 8 + 3 error frame.
    let first = u64::from(bits.stuffed_through_crc + 3 + 17);
    let t = bus.take_trace();
    assert_eq!(t.len(), 1, "exactly one good copy");
    assert_eq!(t[0].time.as_micros(), first + u64::from(bits.total));
    assert_eq!(bus.rx_len(n[1]), 1);
    assert_eq!(bus.stats().error_frames, 1);
    // TEC: +8 for the error, −1 for the success; receivers REC +1 −1.
    assert_eq!(bus.error_counters(n[0]), (7, 0));
    assert_eq!(bus.error_counters(n[1]), (0, 0));
}

#[test]
fn thirty_two_errors_make_a_node_bus_off() {
    let (mut bus, n) = bus3();
    bus.faults_mut().node(n[0]).tx_corrupt_next = 1000;
    bus.try_transmit(n[0], &f(0x100, &[])).unwrap();
    bus.run_until(Instant::from_millis(100));
    assert_eq!(bus.link_state(n[0]), LinkState::BusOff);
    assert_eq!(bus.error_counters(n[0]).0, 256);
    assert_eq!(bus.stats().error_frames, 32);
    assert_eq!(bus.stats().frames, 0);
    assert_eq!(bus.rx_len(n[1]), 0);
    assert_eq!(bus.try_transmit(n[0], &f(0x100, &[])), Err(TxError::BusOff));
    // The others keep talking.
    bus.try_transmit(n[1], &f(0x200, &[])).unwrap();
    bus.run_until(Instant::from_millis(101));
    assert_eq!(bus.rx_len(n[2]), 1);
    assert_eq!(bus.rx_len(n[0]), 0, "a bus-off node receives nothing");
    // Recovery: counters cleared, the pending frame goes out (faults cleared first).
    bus.faults_mut().clear();
    bus.recover(n[0]);
    bus.run_until(Instant::from_millis(102));
    assert_eq!(bus.link_state(n[0]), LinkState::Active);
    assert_eq!(bus.rx_len(n[2]), 2);
}

#[test]
fn disconnected_node_neither_sends_nor_receives_and_a_lone_sender_gets_no_ack() {
    let (mut bus, n) = bus3();
    bus.set_connected(n[2], false);
    bus.try_transmit(n[0], &f(0x300, &[])).unwrap();
    bus.run_until(Instant::from_millis(1));
    assert_eq!((bus.rx_len(n[1]), bus.rx_len(n[2])), (1, 0));
    assert_eq!(
        bus.try_transmit(n[2], &f(0x300, &[])),
        Err(TxError::Disconnected)
    );
    // Node 0 alone: nobody acknowledges; it retries, TEC stops at 128 (error passive), no bus-off.
    bus.set_connected(n[1], false);
    bus.try_transmit(n[0], &f(0x301, &[])).unwrap();
    bus.run_until(Instant::from_millis(50));
    assert_eq!(bus.error_counters(n[0]).0, 128);
    assert_eq!(bus.link_state(n[0]), LinkState::Active);
    assert!(bus.stats().error_frames > 100);
    // Someone plugs in: the frame finally goes through.
    bus.set_connected(n[1], true);
    bus.run_until(Instant::from_millis(51));
    assert_eq!(bus.rx_len(n[1]), 2);
}

#[test]
fn filtered_probabilistic_faults_affect_only_matching_ids() {
    let (mut bus, n) = bus3();
    let flt = bus.faults_mut().node(n[1]);
    flt.rx_drop_probability = 1.0;
    flt.filter = Some(IdFilter::exact(0x185));
    bus.try_transmit(n[0], &f(0x185, &[])).unwrap();
    bus.try_transmit(n[0], &f(0x186, &[])).unwrap();
    bus.run_until(Instant::from_millis(1));
    assert_eq!(bus.receive(n[1]), Ok(Some(f(0x186, &[]))));
    assert_eq!(bus.receive(n[1]), Ok(None));
    assert_eq!(bus.faults().counts().rx_dropped, 1);
}

#[test]
fn duplicated_frame_is_delivered_twice_to_every_receiver() {
    let (mut bus, n) = bus3();
    bus.enable_trace();
    bus.faults_mut().node(n[0]).tx_duplicate_next = 1;
    let x = f(0x581, &[0x60, 0, 0x20, 0, 0, 0, 0, 0]);
    let y = f(0x582, &[0x43, 0, 0x10, 0, 0, 0, 0, 0]);
    bus.try_transmit(n[0], &x).unwrap();
    bus.try_transmit(n[0], &y).unwrap();
    bus.run_until(Instant::from_millis(1));
    let t = bus.take_trace();
    let ids: Vec<u32> = t.iter().map(|e| e.frame.raw_id()).collect();
    assert_eq!(
        ids,
        [0x581, 0x581, 0x582],
        "the first frame twice, in order"
    );
    assert_eq!(bus.rx_len(n[1]), 3);
    assert_eq!(bus.rx_len(n[2]), 3);
    assert_eq!(bus.faults().counts().tx_duplicated, 1);
    // TEC: +8 for the error seen after the first copy, −1 for each of the two final successes.
    assert_eq!(bus.error_counters(n[0]).0, 6);
}

#[test]
fn duplicate_probability_is_reproducible_from_the_seed() {
    let run = |seed| {
        let mut bus = SimBus::new(BusConfig::default(), seed);
        let a = bus.attach(NodeConfig::default());
        let b = bus.attach(NodeConfig {
            rx_fifo_depth: 1000,
            ..NodeConfig::default()
        });
        // 10 %: the TEC drifts down (+8 per duplicate, −1 per success), no bus-off.
        bus.faults_mut().node(a).tx_duplicate_probability = 0.1;
        let mut t = 0;
        for i in 0..200u16 {
            while bus
                .try_transmit(a, &f(0x100 + (i % 16), &[i as u8]))
                .is_err()
            {
                assert_eq!(bus.link_state(a), LinkState::Active);
                t += 1;
                bus.run_until(Instant::from_micros(t * 100));
            }
        }
        bus.run_until(Instant::from_millis(1000));
        (
            bus.faults().counts().tx_duplicated,
            bus.node_stats(b).rx_frames,
        )
    };
    let (d1, rx1) = run(3);
    assert_eq!(run(3).0, d1, "same seed, same duplicates");
    assert!(
        (8..=45).contains(&d1),
        "about 10 % of 200 frames duplicated: {d1}"
    );
    assert_eq!(rx1, 200 + d1, "every duplicate is received");
}
