//! Back-pressure from the recorder in lockstep ([`RecorderWait`], `--await-recorder`).
//!
//! A lockstep loop has no deadline and runs as fast as its stages answer, tens of thousands
//! of cycles a second; the recorder's queues hold a thousand samples. When the recorder's
//! core pauses (the host, a busier process), the loop would fill them and the recording
//! would lose samples. So the driver publishes cycle k only while the recorder has taken
//! every channel's samples up to `RECORDER_LEAD` cycles before it (`arm/record/progress`).
//! A recorder that does not move for the stall timeout is dead or stuck: the driver goes on
//! without it, says so, and the recording reports the samples it lacks. In real time the
//! driver never waits on an onlooker.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use arm_ipc::stop_requested;
use iceoryx2::node::Node;
use iceoryx2::port::subscriber::Subscriber;
use shared_types::record::{open_record_progress_service, RecordProgress, RECORDER_LEAD};
use shared_types::{Ipc, CONTRACT_VERSION};
use tracing::warn;

/// How often a waiting driver looks at the recorder's progress: far below the time the
/// recorder takes to drain half a queue, and a lockstep run has no tick to keep.
const POLL: Duration = Duration::from_micros(100);

/// The recorder's progress, as a lockstep driver waits for it.
pub struct RecorderWait {
    sub: Subscriber<Ipc, RecordProgress, ()>,
    /// The last cycle the recorder has of every channel.
    through: Option<u64>,
    left_behind: bool,
    waits: u64,
    waited: Duration,
    foreign: u64,
}

/// Whether the tick may go on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Go {
    /// Publish the tick's sample.
    On,
    /// A stop was requested while waiting.
    Stop,
}

impl RecorderWait {
    /// Reads `arm/record/progress` of `node`'s domain.
    pub fn open(node: &Node<Ipc>) -> Result<Self> {
        let sub = open_record_progress_service(node)
            .context("opening arm/record/progress")?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("subscribing to arm/record/progress: {e:?}"))?;
        Ok(Self {
            sub,
            through: None,
            left_behind: false,
            waits: 0,
            waited: Duration::ZERO,
            foreign: 0,
        })
    }

    /// Whether publishing cycle `k` would put the recorder more than [`RECORDER_LEAD`]
    /// cycles behind.
    fn ahead(&self, k: u64) -> bool {
        k >= self.through.map_or(0, |t| t.saturating_add(1)) + RECORDER_LEAD
    }

    /// Takes the latest progress. A sample of another contract version is ignored (its
    /// recorder could not have opened the service; a writer that bypasses the contract gets
    /// no say over the loop), and a receive error leaves the recorder behind.
    fn refresh(&mut self) {
        loop {
            match self.sub.receive() {
                Ok(Some(s)) if s.header.contract_version == CONTRACT_VERSION => {
                    self.through = Some(s.header.seq);
                }
                Ok(Some(s)) => {
                    self.foreign += 1;
                    if self.foreign == 1 {
                        warn!(
                            version = s.header.contract_version,
                            "arm/record/progress: a sample of another contract version; ignored"
                        );
                    }
                }
                Ok(None) => return,
                Err(e) => {
                    warn!("arm/record/progress: {e:?}; going on without waiting for the recorder");
                    self.left_behind = true;
                    return;
                }
            }
        }
    }

    /// Before cycle `k`'s sample: returns once the recorder is within [`RECORDER_LEAD`]
    /// cycles, or has not moved for `stall` (then it is left behind for the rest of the run),
    /// or a stop is requested.
    pub fn before(&mut self, k: u64, stall: Duration) -> Go {
        if self.left_behind || !self.ahead(k) {
            return Go::On;
        }
        self.refresh();
        if self.left_behind || !self.ahead(k) {
            return Go::On;
        }
        let start = Instant::now();
        let mut moved = start;
        self.waits += 1;
        let go = loop {
            if stop_requested() {
                break Go::Stop;
            }
            std::thread::sleep(POLL);
            let was = self.through;
            self.refresh();
            if self.left_behind || !self.ahead(k) {
                break Go::On;
            }
            if self.through != was {
                moved = Instant::now();
            } else if moved.elapsed() > stall {
                warn!(
                    cycle = k,
                    recorded_through = ?self.through,
                    "the recorder has not moved for {stall:?}; going on without it (the \
                     recording will miss samples)"
                );
                self.left_behind = true;
                break Go::On;
            }
        };
        self.waited += start.elapsed();
        go
    }

    /// The summary's account of the waits.
    pub fn summary(&self) -> arm_schema::RecorderWait {
        arm_schema::RecorderWait {
            waits: self.waits,
            waited_ms: self.waited.as_secs_f64() * 1e3,
            left_behind: self.left_behind,
        }
    }
}
