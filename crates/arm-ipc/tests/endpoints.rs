//! Endpoint behaviour within one process (the cross-process tests are in `ipc.rs`).

// Integration tests: clippy's allow-unwrap-in-tests only covers `#[test]` fns, not the
// helpers (child processes, fixtures) around them.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use arm_ipc::{create_node, SampleRx, SampleTx, WaitConfig, WaitStrategy};
use shared_types::{SensorSample, StateEstimate};

const ALL: [WaitStrategy; 5] = [
    WaitStrategy::Busy,
    WaitStrategy::Yield,
    WaitStrategy::Futex,
    WaitStrategy::Event,
    WaitStrategy::SpinBlock,
];

mod common;
use common::TestDomain;

#[test]
fn recv_without_publisher_times_out_with_none_for_every_strategy() {
    let domain = TestDomain::new("ep-timeout");
    let (node, _) = create_node(domain.name(), "lonely").unwrap();
    for w in ALL {
        let mut rx = SampleRx::<SensorSample>::open(&node, WaitConfig::new(w)).unwrap();
        let start = Instant::now();
        assert_eq!(rx.recv(Duration::from_millis(50)).unwrap(), None, "{w:?}");
        let took = start.elapsed();
        assert!(
            took >= Duration::from_millis(50),
            "{w:?} returned early: {took:?}"
        );
        assert!(took < Duration::from_secs(2), "{w:?} overslept: {took:?}");
        assert_eq!(rx.recv(Duration::ZERO).unwrap(), None, "{w:?}");
    }
}

#[test]
fn samples_arrive_in_send_order_to_every_subscriber() {
    let domain = TestDomain::new("ep-order");
    let (node, _) = create_node(domain.name(), "both").unwrap();
    let mut tx = SampleTx::<StateEstimate>::open(&node).unwrap();
    // The contract allows 4 subscribers: the strategies in two rounds.
    for round in ALL.chunks(4) {
        let mut rxs: Vec<_> = round
            .iter()
            .map(|&w| SampleRx::<StateEstimate>::open(&node, WaitConfig::new(w)).unwrap())
            .collect();
        assert_eq!(tx.subscriber_count(), round.len());
        // 16 = the queue depth: a burst that long must not lose anything.
        for seq in 0..16u64 {
            tx.send_with(|e| e.header.seq = seq).unwrap();
        }
        for rx in &mut rxs {
            let got: Vec<u64> = (0..16)
                .map(|_| rx.recv(Duration::from_secs(1)).unwrap().unwrap().header.seq)
                .collect();
            assert_eq!(got, (0..16).collect::<Vec<_>>());
            assert_eq!(rx.try_recv().unwrap(), None);
            assert_eq!(rx.received(), 16);
        }
    }
    assert_eq!(tx.sent(), 32);
}

#[test]
fn try_recv_latest_returns_newest_and_counts_skipped() {
    let domain = TestDomain::new("ep-latest");
    let (node, _) = create_node(domain.name(), "latest").unwrap();
    let mut tx = SampleTx::<SensorSample>::open(&node).unwrap();
    let mut rx = SampleRx::<SensorSample>::open(&node, WaitConfig::default()).unwrap();
    assert_eq!(rx.try_recv_latest().unwrap(), None);
    for seq in 0..5u64 {
        tx.send_with(|s| s.header.seq = seq).unwrap();
    }
    let (s, skipped) = rx.try_recv_latest().unwrap().unwrap();
    assert_eq!((s.header.seq, skipped), (4, 4));
}

#[test]
fn a_second_publisher_on_the_same_service_is_refused() {
    let domain = TestDomain::new("ep-twopub");
    let (node, _) = create_node(domain.name(), "pubs").unwrap();
    let _first = SampleTx::<SensorSample>::open(&node).unwrap();
    let err = SampleTx::<SensorSample>::open(&node).unwrap_err();
    assert!(err.to_string().contains("publisher"), "{err}");
}

#[test]
fn create_node_rejects_domains_that_are_not_file_names() {
    assert!(create_node("a/b", "x").is_err());
    assert!(create_node("", "x").is_err());
}

/// `recv_since`: a sample sent after the mark wakes the receiver; one already queued at the
/// mark is still delivered (at the end of a wait slice, counted as found without a wake-up).
#[test]
fn recv_since_delivers_what_came_after_the_mark_and_what_was_already_queued() {
    let domain = TestDomain::new("ep-since");
    let (node, _) = create_node(domain.name(), "since").unwrap();
    let mut tx = SampleTx::<SensorSample>::open(&node).unwrap();
    let mut rx =
        SampleRx::<SensorSample>::open(&node, WaitConfig::new(WaitStrategy::Futex)).unwrap();
    let mark = rx.mark();
    tx.send_with(|s| s.header.seq = 7).unwrap();
    let got = rx.recv_since(mark, Duration::from_secs(10)).unwrap();
    assert_eq!(got.map(|s| s.header.seq), Some(7));
    assert_eq!(rx.unwoken(), 0);

    tx.send_with(|s| s.header.seq = 8).unwrap();
    let late_mark = rx.mark();
    let got = rx.recv_since(late_mark, Duration::from_secs(10)).unwrap();
    assert_eq!(got.map(|s| s.header.seq), Some(8));
    assert_eq!(rx.unwoken(), 1, "found after a slice, without a ring");
    assert_eq!(rx.received(), 2);
}

/// `prepare` loans the next sample ahead: the send that takes it delivers what its closure
/// wrote over `T::default()` (nothing of an earlier sample, although iceoryx2 recycles the
/// memory), preparing twice is harmless, and a send without a prepared sample loans its own.
#[test]
fn a_prepared_sample_is_sent_from_defaults_and_only_one_is_held() {
    let domain = TestDomain::new("ep-prepare");
    let (node, _) = create_node(domain.name(), "prep").unwrap();
    let mut tx = SampleTx::<SensorSample>::open(&node).unwrap();
    let mut rx = SampleRx::<SensorSample>::open(&node, WaitConfig::default()).unwrap();
    tx.send_with(|s| {
        s.header.seq = 1;
        s.link_pos_rad[0] = 0.5;
    })
    .unwrap();
    tx.prepare();
    tx.prepare();
    tx.send_with(|s| s.header.seq = 2).unwrap();
    tx.prepare();
    tx.send_with(|s| s.header.seq = 3).unwrap();
    tx.send_with(|s| s.header.seq = 4).unwrap();
    let got: Vec<SensorSample> = (0..4)
        .map(|_| rx.recv(Duration::from_secs(1)).unwrap().unwrap())
        .collect();
    let seqs: Vec<u64> = got.iter().map(|s| s.header.seq).collect();
    assert_eq!(seqs, [1, 2, 3, 4]);
    assert_eq!(got[0].link_pos_rad[0], 0.5);
    for s in &got[1..] {
        assert_eq!(s.link_pos_rad[0], 0.0, "seq {}", s.header.seq);
    }
    assert_eq!(tx.sent(), 4);
}

#[test]
fn onlookers_are_not_counted_as_the_loops_subscribers_and_get_their_long_queue() {
    let domain = TestDomain::new("ep-onlooker");
    let (node, _) = create_node(domain.name(), "mixed").unwrap();
    let mut tx = SampleTx::<SensorSample>::open(&node).unwrap();
    let onlooker = arm_ipc::onlooker_subscriber::<SensorSample>(&node).unwrap();
    assert_eq!((tx.subscriber_count(), tx.loop_subscriber_count()), (1, 0));
    let mut rx =
        SampleRx::<SensorSample>::open(&node, WaitConfig::new(WaitStrategy::Futex)).unwrap();
    assert_eq!((tx.subscriber_count(), tx.loop_subscriber_count()), (2, 1));
    // A burst longer than the loop's queue: the stage keeps the newest 16, the onlooker all.
    let burst = 3 * shared_types::STAGE_BUFFER_SIZE as u64;
    for seq in 0..burst {
        tx.send_with(|s| s.header.seq = seq).unwrap();
    }
    let mut stage = Vec::new();
    while let Some(s) = rx.try_recv().unwrap() {
        stage.push(s.header.seq);
    }
    let first = burst - shared_types::STAGE_BUFFER_SIZE as u64;
    assert_eq!(stage, (first..burst).collect::<Vec<_>>());
    let mut all = Vec::new();
    while let Some(s) = onlooker.receive().unwrap() {
        all.push(s.header.seq);
    }
    assert_eq!(all, (0..burst).collect::<Vec<_>>());
}
