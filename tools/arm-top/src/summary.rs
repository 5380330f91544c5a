//! What `arm-top` shows, as one JSON object: the bridge publishes it once per window on
//! `arm/<domain>/summary` (`shared_types::remote`), and `arm-top --connect` draws it as it
//! draws its own window locally.

use serde::{Deserialize, Serialize};

use crate::model::Snapshot;
use crate::procs::ProcCpu;

/// One window of a domain, as seen on the loop's machine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// `shared_types::remote::REMOTE_VERSION` of the publisher.
    pub version: u32,
    /// The domain.
    pub domain: String,
    /// Seconds since the bridge attached.
    pub attached_s: f64,
    /// Rates, spans, misses, the driver's state.
    pub snapshot: Snapshot,
    /// The domain's processes' CPU over the window.
    pub procs: Vec<ProcCpu>,
    /// What the bridge refused since it started.
    pub refused: Refused,
}

/// The bridge's refusals.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Refused {
    /// Messages zenoh's access-control list dropped (a query of a user not allowed to).
    pub denied_messages: u64,
    /// Sessions refused at authentication (no or a wrong password).
    pub sessions: u64,
    /// Parameter requests the bridge refused itself (commands off, wrong version, bad JSON).
    pub requests: u64,
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::model::Model;

    #[test]
    fn a_summary_reads_back_equal() {
        let mut m = Model::new();
        let mut s = shared_types::SensorSample {
            header: shared_types::SampleHeader::new(2, 0),
            ..Default::default()
        };
        for k in 0..10 {
            s.header.seq = k;
            m.sensor(&s);
        }
        let sum = Summary {
            version: 1,
            domain: "arm".into(),
            attached_s: 1.5,
            snapshot: m.roll(1.0),
            procs: vec![ProcCpu {
                name: "arm-driver-sim".into(),
                pid: 7,
                cpu_pct: Some(4.5),
            }],
            refused: Refused::default(),
        };
        let back: Summary = serde_json::from_str(&serde_json::to_string(&sum).unwrap()).unwrap();
        assert_eq!(back, sum);
        assert_eq!(back.snapshot.windows[0].samples, 10);
    }
}
