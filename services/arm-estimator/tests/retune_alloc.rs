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
        .map(|(n, v)| task.params().prepare(n, v, 1).unwrap().tuning)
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
        task.retune(t).unwrap();
        task.step(&smp, &mut o);
    }
    let cost = m.finish(2, 0);
    assert!(cost.alloc_counting);
    // This thread's own count: another thread of the test process (the harness's main
    // thread) may allocate inside the window on a host that delays it.
    assert_eq!(cost.loop_thread_allocs, 0, "{cost:?}");
    drop(tunings);
}

#[test]
fn a_live_goal_swapped_in_and_the_steps_along_it_allocate_nothing() {
    let config = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper_tracking.toml"
    );
    let mut task = EstimatorTask::from_config(Some(std::path::Path::new(config))).unwrap();
    let at = 100;
    let mut goal = task
        .params()
        .prepare("motion.goal", "1.2,1.3;1.5,1.5", at)
        .unwrap()
        .tuning;
    let mut smp = SensorSample {
        header: SampleHeader::new(2, 0),
        ..SensorSample::default()
    };
    smp.link_pos_rad[..2].copy_from_slice(&[1.5, 1.5]);
    smp.motor_pos_rad[..2].copy_from_slice(&[1.5, 1.5]);
    let mut o = StateEstimate::default();
    for k in 0..at {
        smp.header.seq = k;
        task.step(&smp, &mut o);
    }
    let m = LoopMeter::start();
    smp.header.seq = at;
    task.retune(&mut goal).unwrap();
    for k in at..at + 200 {
        smp.header.seq = k;
        smp.sim_time_s = k as f64 * 1e-3;
        task.step(&smp, &mut o);
    }
    let cost = m.finish(200, 0);
    assert!(cost.alloc_counting);
    assert_eq!(cost.loop_thread_allocs, 0, "{cost:?}");
    drop(goal);
}
