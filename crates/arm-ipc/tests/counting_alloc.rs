//! The counting allocator as the service binaries install it.

#![allow(clippy::unwrap_used)]

arm_ipc::counting_allocator!();

use arm_ipc::LoopMeter;

/// The allocation counter is process-wide, so one test function runs every part in turn
/// (parallel tests would count into each other). Even so the harness's main thread
/// allocates when it first blocks waiting for this test's result (its channel's waker
/// entry), and on a host that delays that thread this lands inside a measured window: a
/// "nothing allocated" check counts the test thread's own allocations (the loop-thread
/// count), never the process-wide one.
#[test]
fn allocation_counting() {
    counts_every_allocation_in_the_loop_and_none_outside();
    a_helper_threads_allocations_are_not_the_loop_threads();
    iceoryx2_send_allocates_once_per_sample_and_nothing_else_does();
}

/// A helper thread (like the CSV writer) allocating during the loop counts in the
/// process-wide total but not in the loop thread's own figure.
fn a_helper_threads_allocations_are_not_the_loop_threads() {
    let m = LoopMeter::start();
    let helper = std::thread::spawn(|| {
        let v: Vec<Box<u64>> = (0..500).map(Box::new).collect();
        v.len()
    });
    assert_eq!(helper.join().unwrap(), 500);
    let spawned_etc = m.allocs_so_far();
    let own: Vec<Box<u64>> = (0..7).map(Box::new).collect();
    let cost = m.finish(7, 0);
    assert!(cost.allocs_in_loop >= 500 + 7, "{cost:?}");
    // The loop thread made the 7 boxes, the Vec, and whatever `spawn` needed on its side
    // (the thread's name, packet and stack bookkeeping: a handful, not the helper's 500).
    assert!(
        (8..8 + 20).contains(&cost.loop_thread_allocs),
        "{cost:?} (process-wide before own boxes: {spawned_etc})"
    );
    assert_eq!(own.len(), 7);
    let cycles = 7.0;
    assert!((cost.own_allocs_per_cycle - cost.loop_thread_allocs as f64 / cycles).abs() < 1e-12);
}

fn counts_every_allocation_in_the_loop_and_none_outside() {
    let before: Vec<u8> = Vec::with_capacity(64); // before start: not counted
    let m = LoopMeter::start();
    let mut kept = Vec::new();
    for i in 0..10u64 {
        kept.push(Box::new(i)); // 10 boxes + the Vec's own growth
    }
    let n = m.allocs_so_far();
    assert!(n >= 10, "{n}");
    let cost = m.finish(10, 0);
    assert!(cost.alloc_counting);
    assert!(cost.allocs_per_cycle >= 1.0);
    drop((before, kept));

    // Work on pre-allocated memory only: nothing counted on this thread.
    let mut buf = vec![0.0f64; 256];
    let m = LoopMeter::start();
    for k in 0..1000 {
        for (i, v) in buf.iter_mut().enumerate() {
            *v += (i * k) as f64;
        }
    }
    std::hint::black_box(&buf);
    assert_eq!(m.finish(1000, 0).loop_thread_allocs, 0);
}

/// Where the heap is touched on the sample path. iceoryx2 0.10 allocates one `Arc` per
/// loaned sample (`ChunkMutSharedState::new` in `loan_uninit`); receiving, notifying and
/// waiting allocate nothing. The services measure what a loan allocates on their own
/// publisher before their loop (`SampleTx::measure_loan_allocations`) and subtract that from
/// their loop's count; this test pins that a send allocates no more than its loan, so that
/// the measured figure covers the send. If an iceoryx2 upgrade changes it, this test says so.
fn iceoryx2_send_allocates_once_per_sample_and_nothing_else_does() {
    use arm_ipc::{create_node, LatencyRecorder, SampleRx, SampleTx, WaitConfig};
    use shared_types::SensorSample;
    use std::time::Duration;

    let (node, _) = create_node("alloc-probe", "probe").unwrap();
    let mut tx = SampleTx::<SensorSample>::open(&node).unwrap();
    let mut rx = SampleRx::<SensorSample>::open(&node, WaitConfig::default()).unwrap();
    let mut lat = LatencyRecorder::new().unwrap();
    for _ in 0..10 {
        tx.send_with(|_| {}).unwrap();
        rx.recv(Duration::from_millis(10)).unwrap();
    }
    // As in the loop: each sample is received before the next one is sent.
    let (mut in_send, mut in_rest) = (0, 0);
    for k in 0..100u64 {
        let m = LoopMeter::start();
        tx.send_with(|s| s.header.seq = k).unwrap();
        in_send += m.finish(1, 1).loop_thread_allocs;
        let m = LoopMeter::start();
        let s = rx.recv(Duration::from_millis(10)).unwrap().expect("sample");
        lat.record(s.header.seq + 1);
        assert!(rx.recv(Duration::from_micros(100)).unwrap().is_none());
        assert_eq!(rx.publisher_count(), 1);
        in_rest += m.finish(1, 0).loop_thread_allocs;
    }
    assert_eq!(in_send, 100, "send_with: one allocation per sample");
    assert_eq!(in_rest, 0, "receive, wait, record: no allocation");
    // The services' measurement, on the same publisher: a loan alone allocates what a send
    // does.
    assert_eq!(tx.measure_loan_allocations(4, 50), Some(1.0));
}
