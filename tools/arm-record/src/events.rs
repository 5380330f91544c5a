//! The loop's events as the recorder sees them in the samples: the driver's safe state and
//! re-arm (the sensor sample's `FLAG_SAFE_STATE` switching), deadline misses (a tick whose
//! applied command is not the one answering the tick before), samples absent from a channel
//! (a sequence gap), and the driver's final sample. Derived from the wire, so the recording
//! says the same for a hardware driver as for the simulator.

use shared_types::{SensorSample, NO_COMMAND_SEQ};

use crate::messages::EventMsg;

/// [`EventMsg::kind`]: the driver entered its safe state.
pub const SAFE_STATE: &str = "safe_state";
/// The driver applies commands again after its safe state.
pub const REARMED: &str = "rearmed";
/// A tick's command was not applied over the tick.
pub const DEADLINE_MISS: &str = "deadline_miss";
/// Samples absent between received ones on a channel.
pub const MISSING_SAMPLES: &str = "missing_samples";
/// The driver's last sample.
pub const FINAL_SAMPLE: &str = "final_sample";
/// A live parameter change took effect (announced by the estimator on
/// `arm/params/changes`).
pub const PARAM_CHANGE: &str = "param_change";

/// The sensor stream's state between samples.
#[derive(Debug, Default, Clone)]
pub struct SensorEvents {
    /// (seq, safe state) of the previous sample.
    last: Option<(u64, bool)>,
}

impl SensorEvents {
    /// The events sample `s` reveals, appended to `out`. The driver's final sample
    /// (`FLAG_STOPPING`) carries no measurement: it only ends the stream.
    pub fn on_sample(&mut self, s: &SensorSample, out: &mut Vec<EventMsg>) {
        let k = s.header.seq;
        let safe = s.header.has(SensorSample::FLAG_SAFE_STATE);
        if s.header.has(SensorSample::FLAG_STOPPING) {
            let how = if safe { " (in the safe state)" } else { "" };
            out.push(event(
                k,
                FINAL_SAMPLE,
                format!("the driver stopped after {k} ticks{how}"),
            ));
            return;
        }
        if let Some((prev, was_safe)) = self.last {
            if k == prev + 1 && !was_safe && !safe && s.applied_cmd_seq != prev {
                let applied = if s.applied_cmd_seq == NO_COMMAND_SEQ {
                    "no command".to_owned()
                } else {
                    format!("command {}", s.applied_cmd_seq)
                };
                out.push(event(
                    prev,
                    DEADLINE_MISS,
                    format!("command {prev} was not applied over tick {prev}; {applied} was"),
                ));
            }
            if safe && !was_safe {
                out.push(event(
                    k,
                    SAFE_STATE,
                    "the driver is in its safe state".into(),
                ));
            }
            if !safe && was_safe {
                out.push(event(
                    k,
                    REARMED,
                    "the driver applies commands again".into(),
                ));
            }
        } else if safe {
            out.push(event(
                k,
                SAFE_STATE,
                "the driver starts in its safe state".into(),
            ));
        }
        self.last = Some((k, safe));
    }
}

/// Sequence gaps of one channel.
#[derive(Debug, Clone)]
pub struct Gaps {
    topic: String,
    last: Option<u64>,
    /// Samples absent between received ones, in all.
    pub missing: u64,
}

impl Gaps {
    /// Gaps of channel `topic`.
    pub fn new(topic: &str) -> Self {
        Self {
            topic: topic.to_owned(),
            last: None,
            missing: 0,
        }
    }

    /// The last sample's `seq`, if any came.
    pub fn last(&self) -> Option<u64> {
        self.last
    }

    /// Notes sample `seq`; a gap before it is appended to `out`. A sequence that starts again
    /// (a restarted driver counts from 0) is no gap.
    pub fn on_seq(&mut self, seq: u64, out: &mut Vec<EventMsg>) {
        if let Some(last) = self.last {
            if seq > last + 1 {
                let n = seq - last - 1;
                self.missing += n;
                out.push(event(
                    last + 1,
                    MISSING_SAMPLES,
                    format!(
                        "{n} sample(s) {}..={} absent on {}: never published, or lost in \
                         the recorder's queue",
                        last + 1,
                        seq - 1,
                        self.topic
                    ),
                ));
            }
        }
        self.last = Some(seq);
    }
}

/// The `param_change` event of a live parameter change, at the cycle it took effect.
pub fn param_change(c: &shared_types::params::ParamChange) -> EventMsg {
    use shared_types::params::text;
    let (name, value, previous) = (text(&c.name), text(&c.value), text(&c.previous));
    event(
        c.header.seq,
        PARAM_CHANGE,
        format!(
            "{name} = {value} (was {previous}) from cycle {}, parameter epoch {}",
            c.header.seq, c.header.param_epoch
        ),
    )
}

fn event(cycle: u64, kind: &str, detail: String) -> EventMsg {
    EventMsg {
        cycle,
        kind: kind.to_owned(),
        detail,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::SampleHeader;

    fn sample(k: u64, safe: bool, applied: u64) -> SensorSample {
        let mut s = SensorSample {
            header: SampleHeader::new(2, k),
            applied_cmd_seq: applied,
            ..SensorSample::default()
        };
        s.header.set(SensorSample::FLAG_SAFE_STATE, safe);
        s
    }

    fn kinds(ev: &[EventMsg]) -> Vec<(u64, &str)> {
        ev.iter().map(|e| (e.cycle, e.kind.as_str())).collect()
    }

    #[test]
    fn a_miss_then_the_safe_state_then_the_rearm_are_told_at_their_ticks() {
        let mut t = SensorEvents::default();
        let mut ev = Vec::new();
        let stream = [
            sample(0, false, NO_COMMAND_SEQ),
            sample(1, false, 0),
            sample(2, false, 1),
            sample(3, false, 1), // command 2 missed, command 1 held
            sample(4, false, 3),
            sample(5, true, NO_COMMAND_SEQ),
            sample(6, true, NO_COMMAND_SEQ),
            sample(7, false, 6),
            sample(8, false, 7),
        ];
        for s in &stream {
            t.on_sample(s, &mut ev);
        }
        // The final sample is a bare header: no miss for its zero applied_cmd_seq.
        let mut last = sample(9, false, 0);
        last.header.set(SensorSample::FLAG_STOPPING, true);
        t.on_sample(&last, &mut ev);
        assert_eq!(
            kinds(&ev),
            [
                (2, "deadline_miss"),
                (5, "safe_state"),
                (7, "rearmed"),
                (9, "final_sample")
            ]
        );
        assert!(ev[0].detail.contains("command 1 was"), "{}", ev[0].detail);
    }

    #[test]
    fn gaps_count_the_absent_samples_and_a_restart_is_none() {
        let mut g = Gaps::new("/arm/command");
        let mut ev = Vec::new();
        for seq in [0, 1, 2, 5, 6, 0, 1] {
            g.on_seq(seq, &mut ev);
        }
        assert_eq!(g.missing, 2);
        assert_eq!(kinds(&ev), [(3, "missing_samples")]);
        assert!(ev[0].detail.contains("3..=4"), "{}", ev[0].detail);
    }
}
