//! `request_stop` is process-wide, so these tests live in their own test binary.

// Integration tests: clippy's allow-unwrap-in-tests only covers `#[test]` fns, not the
// helpers (child processes, fixtures) around them.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use arm_ipc::{
    create_node, request_stop, sleep_or_stop, stop_requested, RecvError, SampleRx, WaitConfig,
    WaitStrategy,
};
use shared_types::SensorSample;

mod common;
use common::TestDomain;

#[test]
fn request_stop_ends_every_wait_strategy_and_sleep() {
    let domain = TestDomain::new("stop");
    let (node, _) = create_node(domain.name(), "stopper").unwrap();
    let mut rxs: Vec<_> = [
        WaitStrategy::Busy,
        WaitStrategy::Yield,
        WaitStrategy::Event,
        WaitStrategy::SpinBlock,
    ]
    .into_iter()
    .map(|w| SampleRx::<SensorSample>::open(&node, WaitConfig::new(w)).unwrap())
    .collect();

    assert!(!stop_requested());
    assert!(sleep_or_stop(&node, Duration::from_millis(1)));
    request_stop();
    assert!(stop_requested());
    for rx in &mut rxs {
        let start = Instant::now();
        assert_eq!(
            rx.recv(Duration::from_secs(30)).map(|_| ()),
            Err(RecvError::Stop)
        );
        assert!(start.elapsed() < Duration::from_secs(1));
    }
    assert!(!sleep_or_stop(&node, Duration::from_secs(30)));
}
