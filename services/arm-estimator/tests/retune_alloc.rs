//! A live change swapped in on the loop allocates nothing (the counting allocator as the
//! binaries install it): what is swapped in was built by the parameter thread.

#![allow(clippy::unwrap_used)]
arm_ipc::counting_allocator!();

use arm_control::{config::Scenario, design::Design};
use arm_estimator::EstimatorTask;
use arm_ipc::LoopMeter;
use arm_stage::params::ParamSet;
use arm_stage::Stage;
use shared_types::{SampleHeader, SensorSample, StateEstimate};

#[test]
fn retune_and_the_next_step_allocate_nothing() {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).unwrap();
    let mut task = EstimatorTask::new(&d, &s);
    let mut tunings: Vec<_> = [("ndo.c", "30"), ("lqr.setpoint_rad", "0.2,0.3")]
        .iter()
        .map(|(n, v)| task.params().prepare(n, v).unwrap().tuning)
        .collect();
    let mut smp = SensorSample {
        header: SampleHeader::new(2, 0),
        ..SensorSample::default()
    };
    let mut o = StateEstimate::default();
    task.step(&smp, &mut o);
    let m = LoopMeter::start();
    for t in &mut tunings {
        smp.header.seq += 1;
        task.retune(t);
        task.step(&smp, &mut o);
    }
    let cost = m.finish(2, 0);
    assert!(cost.alloc_counting);
    // This thread's own count: another thread of the test process (the harness's main
    // thread) may allocate inside the window on a host that delays it.
    assert_eq!(cost.loop_thread_allocs, 0, "{cost:?}");
    drop(tunings);
}
