//! What `arm-top` shows, computed from the samples alone (no terminal): per channel the
//! sample rate, per hop p50 / p99 / max over the last second, the deadline misses and absent
//! samples since attaching, and the driver's state. The hop latencies come from the stamps
//! each sample carries (`shared-types`), so the monitor measures nothing itself and adds no
//! clock of its own to the loop. The controller → driver hop ends in the driver, which
//! publishes no stamp of it; the longest span the samples show is sensor → command.

use arm_record::events::{self, Gaps, SensorEvents};
use arm_record::messages::EventMsg;
use arm_schema::Topology;
use hdrhistogram::Histogram;
use shared_types::motion::{MotionEvent, MotionEventKind, NONE};
use shared_types::params::text;
use shared_types::{SensorSample, StateEstimate, TorqueCommand};

/// What the screen calls the three channels and the five spans, from the loop's topology.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Labels {
    /// The services watched: the driver's output, the estimate the commanding stage reads,
    /// the command the driver applies ([`Topology::watched_services`]).
    pub channels: [String; 3],
    /// The spans, in order: driver → the estimate's publisher, its compute, it → the
    /// commanding stage, that stage's compute, sensor → command.
    pub hops: [String; 5],
}

impl Labels {
    /// The labels of loop `t`.
    pub fn of(t: &Topology) -> Self {
        let channels = t.watched_services().map(str::to_owned);
        let publisher = |service: &str| {
            t.roles()
                .iter()
                .find(|r| r.output.service == service)
                .map_or_else(|| service.to_owned(), |r| r.name.clone())
        };
        let (est, cmd) = (publisher(&channels[1]), publisher(&channels[2]));
        let driver = &t.driver().name;
        Self {
            hops: [
                format!("{driver} → {est}"),
                format!("{est} compute"),
                format!("{est} → {cmd}"),
                format!("{cmd} compute"),
                "sensor → command".to_owned(),
            ],
            channels,
        }
    }
}

impl Default for Labels {
    /// The default loop's.
    fn default() -> Self {
        Self::of(&Topology::default_loop())
    }
}

/// The driver as the sensor samples show it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum DriverState {
    /// No sample seen yet.
    Waiting,
    /// Applying commands.
    Running,
    /// In its safe state.
    Safe,
    /// Applying commands again after a safe state.
    Rearmed,
    /// It sent its final sample.
    Stopped,
}

impl DriverState {
    /// The word on screen.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Waiting => "waiting for the driver",
            Self::Running => "running",
            Self::Safe => "SAFE STATE",
            Self::Rearmed => "running (re-armed)",
            Self::Stopped => "stopped (final sample)",
        }
    }
}

/// p50 / p99 / max of one span [µs] (`None`: no sample in the window).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Span {
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
}

/// What one channel's rate is computed from: the samples of the window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct Window {
    /// Samples received.
    pub samples: u64,
    /// The `seq`s the window covers, `a..=b` (`None`: no sample): from the one after the
    /// previous window's last (the first sample's in the first window) to its last sample's.
    /// `samples + absent` is their number.
    pub seqs: Option<(u64, u64)>,
    /// Samples absent in `seqs` (gaps in `seq`).
    pub absent: u64,
}

/// One refresh of the screen.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Snapshot {
    /// Samples per second on sensor, estimate and command over the last window: each
    /// channel's `windows[i].samples / window_s`.
    pub rates_hz: [f64; 3],
    /// The window's length as measured [s].
    pub window_s: f64,
    /// Sensor, estimate and command: what the window received.
    pub windows: [Window; 3],
    /// The spans of [`Labels::hops`] over the last window.
    pub spans: [Option<Span>; 5],
    /// Deadline misses since attaching.
    pub deadline_misses: u64,
    /// Samples absent between received ones since attaching (sensor, estimate, command).
    pub missing: [u64; 3],
    /// The driver's state.
    pub driver: DriverState,
    /// The newest tick seen.
    pub last_seq: Option<u64>,
    /// The channels' and spans' names.
    pub labels: Labels,
    /// The active goal and its progress, then the last goal event (`None`: no goal events
    /// seen, e.g. a run without `[motion]`).
    pub motion: Option<String>,
}

/// The goal the monitor last saw start, and what happened since.
#[derive(Debug, Clone, PartialEq)]
struct ActiveGoal {
    goal: u32,
    start_s: f64,
    end_s: f64,
    /// `running`, or how it ended.
    state: String,
}

/// The monitor's state between refreshes.
pub struct Model {
    hists: [Histogram<u64>; 5],
    counts: [u64; 3],
    /// The seqs each channel's window covers.
    spans: [Option<(u64, u64)>; 3],
    /// Each channel's last seq seen.
    last: [Option<u64>; 3],
    /// Each channel's absent count when the window started.
    missing0: [u64; 3],
    events: SensorEvents,
    gaps: [Gaps; 3],
    scratch: Vec<EventMsg>,
    misses: u64,
    driver: DriverState,
    last_seq: Option<u64>,
    labels: Labels,
    active: Option<ActiveGoal>,
    last_event: Option<String>,
    /// The newest sensor sample's arm time [s].
    time_s: f64,
}

impl Default for Model {
    fn default() -> Self {
        Self::new()
    }
}

impl Model {
    /// Nothing seen yet, of the default loop.
    pub fn new() -> Self {
        Self::with_labels(Labels::default())
    }

    /// Nothing seen yet, of the loop `labels` name.
    pub fn with_labels(labels: Labels) -> Self {
        // 1 ns .. 10 s at 3 significant digits; the bounds are valid constants.
        let hist =
            || Histogram::new_with_bounds(1, 10_000_000_000, 3).unwrap_or_else(|_| unreachable!());
        Self {
            hists: [hist(), hist(), hist(), hist(), hist()],
            counts: [0; 3],
            spans: [None; 3],
            last: [None; 3],
            missing0: [0; 3],
            events: SensorEvents::default(),
            gaps: [0, 1, 2].map(|i| Gaps::new(&labels.channels[i])),
            scratch: Vec::new(),
            misses: 0,
            driver: DriverState::Waiting,
            last_seq: None,
            labels,
            active: None,
            last_event: None,
            time_s: 0.0,
        }
    }

    /// A goal event of `arm/motion`.
    pub fn motion_event(&mut self, e: &MotionEvent) {
        let Some(kind) = MotionEventKind::from_u32(e.kind) else {
            return;
        };
        let detail = text(&e.text);
        let mut line = if e.goal == NONE {
            format!("{} {detail}", kind.as_str())
        } else {
            format!("goal {} {} {detail}", e.goal, kind.as_str())
        };
        line.truncate(line.trim_end().len());
        self.last_event = Some(format!("cycle {}: {line}", e.header.seq));
        match kind {
            MotionEventKind::Started => {
                self.active = Some(ActiveGoal {
                    goal: e.goal,
                    start_s: e.start_s,
                    end_s: e.end_s,
                    state: "running".into(),
                });
            }
            MotionEventKind::Preempted
            | MotionEventKind::Succeeded
            | MotionEventKind::GoalToleranceMissed
            | MotionEventKind::Aborted => {
                if let Some(a) = self.active.as_mut().filter(|a| a.goal == e.goal) {
                    a.state = kind.as_str().into();
                }
            }
            MotionEventKind::Accepted | MotionEventKind::Refused | MotionEventKind::Declined => {}
        }
    }

    /// The motion line of the screen.
    fn motion_line(&self) -> Option<String> {
        let last = self.last_event.as_ref()?;
        let Some(a) = &self.active else {
            return Some(format!("motion: no goal running · last: {last}"));
        };
        let span = a.end_s - a.start_s;
        let progress = if span > 0.0 {
            ((self.time_s - a.start_s) / span).clamp(0.0, 1.0)
        } else {
            1.0
        };
        Some(format!(
            "motion: goal {} {} · {:.0} % of its reference (t {:.2} .. {:.2} s) · last: {last}",
            a.goal,
            a.state,
            100.0 * progress,
            a.start_s,
            a.end_s
        ))
    }

    /// A sensor sample.
    pub fn sensor(&mut self, s: &SensorSample) {
        self.events.on_sample(s, &mut self.scratch);
        for e in self.scratch.drain(..) {
            match e.kind.as_str() {
                events::DEADLINE_MISS => self.misses += 1,
                events::SAFE_STATE => self.driver = DriverState::Safe,
                events::REARMED => self.driver = DriverState::Rearmed,
                events::FINAL_SAMPLE => self.driver = DriverState::Stopped,
                _ => {}
            }
        }
        if s.header.has(SensorSample::FLAG_STOPPING) {
            return;
        }
        if self.driver == DriverState::Waiting {
            self.driver = if s.header.has(SensorSample::FLAG_SAFE_STATE) {
                DriverState::Safe
            } else {
                DriverState::Running
            };
        }
        self.count(0, s.header.seq);
        self.last_seq = Some(s.header.seq);
        self.time_s = s.sim_time_s;
    }

    /// A state estimate.
    pub fn estimate(&mut self, e: &StateEstimate) {
        self.count(1, e.header.seq);
        self.record(0, e.t_receive_ns.saturating_sub(e.t_sensor_publish_ns));
        self.record(1, e.compute_ns);
    }

    /// A torque command.
    pub fn command(&mut self, c: &TorqueCommand) {
        self.count(2, c.header.seq);
        self.record(2, c.t_receive_ns.saturating_sub(c.t_est_publish_ns));
        self.record(3, c.compute_ns);
        self.record(4, c.t_publish_ns.saturating_sub(c.t_sensor_publish_ns));
    }

    /// Sample `seq` of channel `i`.
    fn count(&mut self, i: usize, seq: u64) {
        self.gaps[i].on_seq(seq, &mut self.scratch);
        self.scratch.clear();
        self.counts[i] += 1;
        let first = match self.spans[i] {
            Some((a, _)) => a,
            None => self.last[i].map_or(seq, |l| (l + 1).min(seq)),
        };
        self.spans[i] = Some((first.min(seq), seq));
        self.last[i] = Some(seq);
    }

    fn record(&mut self, i: usize, ns: u64) {
        // Values past the histogram's range are clamped to it.
        self.hists[i].saturating_record(ns.max(1));
    }

    /// The window that lasted `window_s` seconds, and a fresh one started.
    pub fn roll(&mut self, window_s: f64) -> Snapshot {
        let rate = |n: u64| {
            if window_s > 0.0 {
                n as f64 / window_s
            } else {
                0.0
            }
        };
        let spans = [0, 1, 2, 3, 4].map(|i| {
            let h = &self.hists[i];
            (!h.is_empty()).then(|| Span {
                p50_us: h.value_at_quantile(0.5) as f64 / 1e3,
                p99_us: h.value_at_quantile(0.99) as f64 / 1e3,
                max_us: h.max() as f64 / 1e3,
            })
        });
        let windows = [0, 1, 2].map(|i| Window {
            samples: self.counts[i],
            seqs: self.spans[i],
            absent: self.gaps[i].missing - self.missing0[i],
        });
        let snap = Snapshot {
            rates_hz: self.counts.map(rate),
            window_s,
            windows,
            spans,
            deadline_misses: self.misses,
            missing: [0, 1, 2].map(|i| self.gaps[i].missing),
            driver: self.driver,
            last_seq: self.last_seq,
            labels: self.labels.clone(),
            motion: self.motion_line(),
        };
        for h in &mut self.hists {
            h.reset();
        }
        self.counts = [0; 3];
        self.spans = [None; 3];
        self.missing0 = [0, 1, 2].map(|i| self.gaps[i].missing);
        snap
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use shared_types::{SampleHeader, NO_COMMAND_SEQ};

    #[test]
    fn the_labels_follow_the_topology() {
        let d = Labels::default();
        assert_eq!(d.channels, ["arm/sensor", "arm/estimate", "arm/command"]);
        assert_eq!(d.hops[0], "driver → estimator");
        assert_eq!(d.hops[2], "estimator → controller");
        // A filter between estimator and controller: the controller reads the filter's
        // estimates, so those are the ones watched.
        let t = Topology::from_toml(include_str!("../../../config/topology-filter.toml")).unwrap();
        let f = Labels::of(&t);
        assert_eq!(
            f.channels,
            ["arm/sensor", "arm/estimate/filtered", "arm/command"]
        );
        assert_eq!(
            f.hops[..4],
            [
                "driver → filter",
                "filter compute",
                "filter → controller",
                "controller compute"
            ]
        );
    }

    fn cycle(m: &mut Model, k: u64, safe: bool, applied: u64, est_ns: u64) {
        let mut s = SensorSample {
            header: SampleHeader::new(2, k),
            applied_cmd_seq: applied,
            t_publish_ns: k * 1_000_000,
            ..SensorSample::default()
        };
        s.header.set(SensorSample::FLAG_SAFE_STATE, safe);
        m.sensor(&s);
        let t0 = s.t_publish_ns;
        m.estimate(&StateEstimate {
            header: SampleHeader::new(2, k),
            t_sensor_publish_ns: t0,
            t_receive_ns: t0 + est_ns,
            compute_ns: 2_000,
            ..StateEstimate::default()
        });
        m.command(&TorqueCommand {
            header: SampleHeader::new(2, k),
            t_sensor_publish_ns: t0,
            t_est_publish_ns: t0 + est_ns + 2_000,
            t_receive_ns: t0 + est_ns + 10_000,
            t_publish_ns: t0 + est_ns + 11_000,
            compute_ns: 600,
            ..TorqueCommand::default()
        });
    }

    #[test]
    fn a_window_gives_rates_and_percentiles_of_each_span_then_starts_afresh() {
        let mut m = Model::new();
        assert_eq!(m.roll(1.0).driver, DriverState::Waiting);
        // 100 cycles: the driver → estimator hop is 15 µs, one of them 80 µs.
        for k in 0..100 {
            let hop = if k == 50 { 80_000 } else { 15_000 };
            cycle(&mut m, k, false, k.wrapping_sub(1), hop);
        }
        let s = m.roll(0.5);
        assert_eq!(s.rates_hz, [200.0, 200.0, 200.0]);
        let w = Window {
            samples: 100,
            seqs: Some((0, 99)),
            absent: 0,
        };
        assert_eq!((s.window_s, s.windows), (0.5, [w; 3]));
        let pe = s.spans[0].unwrap();
        assert!((pe.p50_us - 15.0).abs() < 0.02, "{pe:?}");
        assert!((pe.max_us - 80.0).abs() < 0.1, "{pe:?}");
        let ec = s.spans[2].unwrap();
        assert!((ec.p50_us - 8.0).abs() < 0.01, "{ec:?}");
        let loop_ = s.spans[4].unwrap();
        assert!((loop_.p50_us - 26.0).abs() < 0.03, "{loop_:?}");
        assert_eq!((s.deadline_misses, s.missing), (0, [0, 0, 0]));
        assert_eq!((s.driver, s.last_seq), (DriverState::Running, Some(99)));
        let empty = m.roll(1.0);
        assert_eq!(empty.rates_hz, [0.0; 3]);
        assert!(empty.spans.iter().all(Option::is_none));
    }

    #[test]
    fn misses_absent_samples_and_the_driver_state_follow_the_stream() {
        let mut m = Model::new();
        cycle(&mut m, 0, false, NO_COMMAND_SEQ, 15_000);
        cycle(&mut m, 1, false, 0, 15_000);
        cycle(&mut m, 2, false, 0, 15_000); // command 1 missed
        cycle(&mut m, 4, false, 3, 15_000); // sample 3 absent
        cycle(&mut m, 5, true, NO_COMMAND_SEQ, 15_000);
        assert_eq!(m.roll(1.0).driver, DriverState::Safe);
        cycle(&mut m, 6, false, 5, 15_000);
        let s = m.roll(1.0);
        // This window: seq 6 alone, nothing absent between; the gap was the last window's.
        assert_eq!(s.windows[0].seqs, Some((6, 6)));
        assert_eq!(s.windows[0].absent, 0);
        assert_eq!(s.driver, DriverState::Rearmed);
        assert_eq!(s.deadline_misses, 1);
        assert_eq!(s.missing, [1, 1, 1]);
        let mut last = SensorSample {
            header: SampleHeader::new(2, 7),
            ..SensorSample::default()
        };
        last.header.set(SensorSample::FLAG_STOPPING, true);
        m.sensor(&last);
        assert_eq!(m.roll(1.0).driver, DriverState::Stopped);
    }

    #[test]
    fn the_motion_line_shows_the_running_goal_its_progress_and_the_last_event() {
        let mut m = Model::new();
        assert_eq!(m.roll(1.0).motion, None, "no goal events: no line");
        let ev = |kind: MotionEventKind, goal: u32, seq: u64, detail: &str| {
            let mut e = MotionEvent {
                header: SampleHeader::new(2, seq),
                kind: kind as u32,
                goal,
                start_s: 4.0,
                end_s: 8.0,
                ..MotionEvent::default()
            };
            shared_types::params::put_text(&mut e.text, detail);
            e
        };
        m.motion_event(&ev(
            MotionEventKind::Accepted,
            NONE,
            4000,
            "1,1.2 (epoch 1)",
        ));
        m.motion_event(&ev(MotionEventKind::Started, 1, 4000, ""));
        let mut s = SensorSample {
            header: SampleHeader::new(2, 5000),
            sim_time_s: 5.0,
            ..SensorSample::default()
        };
        m.sensor(&s);
        let line = m.roll(1.0).motion.unwrap();
        assert_eq!(
            line,
            "motion: goal 1 running · 25 % of its reference (t 4.00 .. 8.00 s) · last: cycle \
             4000: goal 1 started"
        );
        m.motion_event(&ev(MotionEventKind::Refused, NONE, 5100, "3.5,0: outside"));
        m.motion_event(&ev(MotionEventKind::Succeeded, 1, 8200, ""));
        s.header.seq = 8300;
        s.sim_time_s = 8.3;
        m.sensor(&s);
        let line = m.roll(1.0).motion.unwrap();
        assert!(
            line.starts_with("motion: goal 1 succeeded · 100 %")
                && line.ends_with("goal 1 succeeded"),
            "{line}"
        );
    }
}
