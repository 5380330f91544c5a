//! The two loops every baseline ring runs, whatever carries its messages (iceoryx2 samples
//! in `ring`, Unix sockets in `uds`, shm slots and futex words in `floor`, which build on
//! this module): the head's publish / wait-for-the-answer / hold-the-tick cycle
//! ([`run_head`]) and a forwarding stage ([`run_forward`]). A transport only says how to
//! send and receive ([`Head`], [`Forward`]); counting, pacing, stop reasons and the
//! [`RoleResult`] are the same code for all of them, so the baselines differ only in the
//! part they are meant to compare.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use arm_ipc::LatencyRecorder;

use crate::meter::Meter;
use crate::pace::Pacer;
use crate::role::{pin, RoleResult};

/// How long the head waits for one answer without a deadline (cycle 0, unpaced) before
/// calling it a stall.
pub const STALL: Duration = Duration::from_secs(5);

/// Longest single wait of a forwarding stage before it looks at its clocks again.
const FORWARD_SLICE: Duration = Duration::from_millis(100);

/// A forwarding stage ends when its upstream has been silent this long after the first
/// message...
const UPSTREAM_SILENT: Duration = Duration::from_secs(3);

/// ... and fails when no first message came within this.
const FIRST_WITHIN: Duration = Duration::from_secs(60);

/// How long the head waits for its partners to connect.
const CONNECT_WITHIN: Duration = Duration::from_secs(30);

/// The hops of a three-stage ring, as the loop names them: index into [`Answer::lat`].
pub const RING_HOPS: &[(&str, usize)] = &[
    ("driver_to_estimator", 0),
    ("estimator_to_controller", 1),
    ("controller_to_driver", 2),
];

/// What one wait produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Got<T> {
    /// A message.
    Msg(T),
    /// Nothing arrived in time.
    Timeout,
    /// The loop has to end, for this reason (`signal`, `ring closed`, ...).
    End(&'static str),
}

/// An answer as the head received it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Answer {
    /// The cycle it answers.
    pub seq: u64,
    /// Hop latencies (A → B, B → C, C → A) and the round trip \[ns\], from its stamps and
    /// the time it was received.
    pub lat: [u64; 4],
    /// Whether its payload came back as it was sent (transports that do not check: true).
    pub intact: bool,
}

/// The head's side of a transport.
pub trait Head {
    /// Called when the pacer's sleep before a tick ends and its spin begins (a ring that
    /// wakes ahead, like the launcher's plant, rings its receiver here).
    fn wake_ahead(&mut self) {}
    /// Publishes message `k`, stamped now.
    fn publish(&mut self, k: u64) -> Result<()>;
    /// The next answer, waiting until `until` at most (blocking transports wait as long as
    /// it takes).
    fn answer(&mut self, until: Instant) -> Result<Got<Answer>>;
    /// Passes the stop down the ring after `done` cycles (best effort: the stages also end
    /// on a silent upstream).
    fn stop(&mut self, done: u64);
    /// Whether the head goes on reading after a deadline passed without its answer (what
    /// is already queued, and for blocking waits the answer itself, which then counts as
    /// taken after its deadline instead of missed).
    fn reads_past_deadline(&self) -> bool {
        false
    }
}

/// Where a stage runs (`--cpu`, `--rt-priority`), the same for every ring.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct SeatArgs {
    /// Pin to this core.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority of the loop (0 = ordinary scheduling), as the services take it.
    #[arg(long, default_value_t = 0)]
    pub rt_priority: u8,
}

impl SeatArgs {
    /// Pins this process and sets its scheduling.
    pub fn take(&self) -> Result<()> {
        pin(self.cpu)?;
        arm_ipc::set_realtime_priority(Some(self.rt_priority));
        Ok(())
    }
}

/// What the head runs (`--rate-hz`, `--cycles`, `--max-s`; the other stages ignore them).
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct HeadArgs {
    /// Head: tick rate [Hz]; 0 = back to back (next message as soon as the answer is in).
    #[arg(long, default_value_t = 1000.0)]
    pub rate_hz: f64,
    /// Head: cycles to run.
    #[arg(long, default_value_t = 1000)]
    pub cycles: u64,
    /// Head: stop after this many seconds even if not all cycles ran (0 = no limit).
    #[arg(long, default_value_t = 0.0)]
    pub max_s: f64,
}

/// Counts of the head's loop.
#[derive(Debug, Default)]
struct HeadCounts {
    misses: u64,
    late: u64,
    after: u64,
    corrupt: u64,
}

/// Waits until `ready` says the ring is connected (at most 30 s, or until a stop request).
pub fn wait_connected(mut ready: impl FnMut() -> bool) -> Result<()> {
    let t0 = Instant::now();
    while !ready() {
        if t0.elapsed() > CONNECT_WITHIN {
            bail!(
                "ring partners did not connect within {} s",
                CONNECT_WITHIN.as_secs()
            );
        }
        if arm_ipc::stop_requested() {
            bail!("stopped before the ring started");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// The head: for each cycle, publish, wait for the answer until the tick (without a
/// deadline in cycle 0 and unpaced: until [`STALL`]), record it, hold the tick like the
/// plant ([`Pacer`]). Then the stop goes down the ring. `hops` names the hops to report
/// (index into [`Answer::lat`]).
pub fn run_head(
    head: &mut impl Head,
    plan: &HeadArgs,
    hops: &[(&str, usize)],
) -> Result<RoleResult> {
    let mut lat: Vec<LatencyRecorder> = (0..4)
        .map(|_| LatencyRecorder::new())
        .collect::<Result<_, _>>()?;
    let mut pacer = Pacer::new(plan.rate_hz);
    let mut n = HeadCounts::default();
    let mut done = 0u64;
    let mut stop_reason = "all cycles ran".to_owned();
    let meter = Meter::start();
    let t0 = Instant::now();
    for k in 0..plan.cycles {
        if plan.max_s > 0.0 && t0.elapsed().as_secs_f64() > plan.max_s {
            stop_reason = format!("time limit {} s", plan.max_s);
            break;
        }
        pacer.arm(k);
        head.publish(k)?;
        let deadline = pacer.deadline(k);
        let until = deadline.unwrap_or_else(|| Instant::now() + STALL);
        let answered = match wait_answer(head, k, until, &mut n)? {
            Ok(a) => {
                if !a.intact {
                    n.corrupt += 1;
                }
                for (r, v) in lat.iter_mut().zip(a.lat) {
                    r.record(v);
                }
                if deadline.is_some_and(|d| Instant::now() > d) {
                    n.after += 1;
                }
                true
            }
            Err(Some(reason)) => {
                stop_reason = reason.to_owned();
                break;
            }
            Err(None) => false,
        };
        if !answered {
            if deadline.is_some() {
                n.misses += 1;
            } else {
                stop_reason = format!("no answer to message {k} within {STALL:?}");
                break;
            }
        }
        done = k + 1;
        pacer.end_cycle(k, || head.wake_ahead());
    }
    let cost = meter.finish(done);
    head.stop(done);
    let hops: BTreeMap<String, _> = hops
        .iter()
        .map(|&(name, i)| (name.to_owned(), lat[i].summary()))
        .collect();
    Ok(RoleResult {
        role: "a".into(),
        cycles: done,
        loop_ns: Some(lat[3].summary()),
        hops,
        deadline_misses: n.misses,
        overruns: pacer.overruns,
        late: n.late,
        after_deadline: n.after,
        corrupt: n.corrupt,
        cost,
        stop_reason,
    })
}

/// Waits for the answer to `k` until `until`: `Ok(answer)`, `Err(None)` when the time
/// passed first, `Err(Some(reason))` when the loop has to end. Answers to earlier cycles
/// are counted late and dropped.
fn wait_answer(
    head: &mut impl Head,
    k: u64,
    until: Instant,
    n: &mut HeadCounts,
) -> Result<Result<Answer, Option<&'static str>>> {
    loop {
        if !head.reads_past_deadline() && Instant::now() >= until {
            return Ok(Err(None));
        }
        match head.answer(until)? {
            Got::Msg(a) if a.seq == k => return Ok(Ok(a)),
            Got::Msg(a) => {
                if a.seq < k {
                    n.late += 1;
                }
            }
            Got::Timeout => {
                if Instant::now() >= until {
                    return Ok(Err(None));
                }
            }
            Got::End(reason) => return Ok(Err(Some(reason))),
        }
    }
}

/// What a forwarding stage received.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inbound {
    /// A message to forward, received at this time (monotonic ns); the transport keeps it
    /// for [`Forward::forward`].
    Data(u64),
    /// The start-up hello (to be passed on).
    Hello,
    /// The head's stop (to be passed on; then the stage ends).
    Stop,
}

/// A forwarding stage's side of a transport.
pub trait Forward {
    /// The next message from upstream, waiting `timeout` at most.
    fn recv(&mut self, timeout: Duration) -> Result<Got<Inbound>>;
    /// Passes the hello or stop just received on downstream.
    fn pass_on(&mut self) -> Result<()>;
    /// Stamps the data message just received (`t_rx`: when) and sends it downstream.
    fn forward(&mut self, t_rx: u64) -> Result<()>;
}

/// A forwarding stage: every message received is passed on until the head's stop; its cost
/// is metered from the first data message.
pub fn run_forward(stage: &mut impl Forward, role: &str) -> Result<RoleResult> {
    let t_start = Instant::now();
    let mut last = Instant::now();
    let mut meter: Option<Meter> = None;
    let mut cycles = 0u64;
    let stop_reason = loop {
        match stage.recv(FORWARD_SLICE)? {
            Got::Msg(Inbound::Data(t_rx)) => {
                last = Instant::now();
                if meter.is_none() {
                    meter = Some(Meter::start());
                }
                stage.forward(t_rx)?;
                cycles += 1;
            }
            Got::Msg(control) => {
                last = Instant::now();
                stage.pass_on()?;
                if control == Inbound::Stop {
                    break "head finished".to_owned();
                }
            }
            Got::Timeout => {
                if meter.is_some() && last.elapsed() > UPSTREAM_SILENT {
                    break format!("upstream silent for {} s", UPSTREAM_SILENT.as_secs());
                }
                if meter.is_none() && t_start.elapsed() > FIRST_WITHIN {
                    bail!("no message within {} s", FIRST_WITHIN.as_secs());
                }
            }
            Got::End(reason) => break reason.to_owned(),
        }
    };
    let cost = meter.unwrap_or_else(Meter::start).finish(cycles);
    Ok(RoleResult {
        role: role.to_owned(),
        cycles,
        cost,
        stop_reason,
        ..RoleResult::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An in-memory ring: the head's message k comes back as answer k, except the ones
    /// listed (never answered) and those answered twice (a stale duplicate).
    struct Echo {
        queue: std::collections::VecDeque<Answer>,
        drop: Vec<u64>,
        twice: Vec<u64>,
        stopped: Option<u64>,
        past_deadline: bool,
    }

    impl Head for Echo {
        fn publish(&mut self, k: u64) -> Result<()> {
            if !self.drop.contains(&k) {
                let a = Answer {
                    seq: k,
                    lat: [1, 2, 3, 6],
                    intact: k != 2,
                };
                self.queue.push_back(a);
                if self.twice.contains(&k) {
                    self.queue.push_back(a);
                }
            }
            Ok(())
        }
        fn answer(&mut self, until: Instant) -> Result<Got<Answer>> {
            match self.queue.pop_front() {
                Some(a) => Ok(Got::Msg(a)),
                None => {
                    std::thread::sleep(until.saturating_duration_since(Instant::now()));
                    Ok(Got::Timeout)
                }
            }
        }
        fn stop(&mut self, done: u64) {
            self.stopped = Some(done);
        }
        fn reads_past_deadline(&self) -> bool {
            self.past_deadline
        }
    }

    fn echo(drop: Vec<u64>, twice: Vec<u64>, past_deadline: bool) -> Echo {
        Echo {
            queue: Default::default(),
            drop,
            twice,
            stopped: None,
            past_deadline,
        }
    }

    #[test]
    fn the_head_counts_misses_stale_and_corrupt_answers_and_passes_the_stop() {
        // Reading past the deadline, a queued answer is never missed however late the
        // test thread runs: only the dropped message is.
        let mut e = echo(vec![3], vec![4], true);
        let plan = HeadArgs {
            rate_hz: 1000.0,
            cycles: 8,
            max_s: 0.0,
        };
        let r = run_head(&mut e, &plan, RING_HOPS).expect("head");
        assert_eq!(r.cycles, 8);
        assert_eq!(r.deadline_misses, 1, "message 3 never came back");
        assert_eq!(r.late, 1, "the second answer to 4 came during cycle 5");
        assert_eq!(r.corrupt, 1, "answer 2 was not intact");
        assert_eq!(r.loop_ns.map(|s| s.count), Some(7));
        assert_eq!(r.hops.len(), 3);
        assert_eq!(r.hops["estimator_to_controller"].max_ns, 2);
        assert_eq!(e.stopped, Some(8));
        assert_eq!(r.stop_reason, "all cycles ran");
    }

    #[test]
    fn after_its_deadline_a_queued_answer_is_missed_unless_the_transport_reads_on() {
        let mut n = HeadCounts::default();
        let past = Instant::now();
        let mut strict = echo(vec![], vec![], false);
        strict.publish(0).expect("publish");
        let got = wait_answer(&mut strict, 0, past, &mut n).expect("wait");
        assert_eq!(got, Err(None), "the deadline passed: a miss");
        let mut reading = echo(vec![], vec![], true);
        reading.publish(0).expect("publish");
        let got = wait_answer(&mut reading, 0, past, &mut n).expect("wait");
        assert_eq!(got.map(|a| a.seq), Ok(0), "taken, after its deadline");
    }

    /// A stage fed from a list.
    struct Feed {
        input: std::collections::VecDeque<Got<Inbound>>,
        passed: Vec<&'static str>,
        forwarded: Vec<u64>,
    }

    impl Forward for Feed {
        fn recv(&mut self, _timeout: Duration) -> Result<Got<Inbound>> {
            Ok(self
                .input
                .pop_front()
                .unwrap_or(Got::End("input exhausted")))
        }
        fn pass_on(&mut self) -> Result<()> {
            self.passed.push("control");
            Ok(())
        }
        fn forward(&mut self, t_rx: u64) -> Result<()> {
            self.forwarded.push(t_rx);
            Ok(())
        }
    }

    #[test]
    fn a_stage_forwards_data_passes_hello_and_stop_and_ends_on_the_stop() {
        use Inbound::*;
        let mut f = Feed {
            input: [
                Got::Msg(Hello),
                Got::Msg(Data(10)),
                Got::Timeout,
                Got::Msg(Data(11)),
                Got::Msg(Stop),
                Got::Msg(Data(12)),
            ]
            .into(),
            passed: vec![],
            forwarded: vec![],
        };
        let r = run_forward(&mut f, "b").expect("stage");
        assert_eq!((r.role.as_str(), r.cycles), ("b", 2));
        assert_eq!(f.forwarded, [10, 11]);
        assert_eq!(f.passed.len(), 2, "hello and stop");
        assert_eq!(r.stop_reason, "head finished");
        let mut g = Feed {
            input: [Got::Msg(Data(1)), Got::End("signal")].into(),
            passed: vec![],
            forwarded: vec![],
        };
        assert_eq!(
            run_forward(&mut g, "c").expect("stage").stop_reason,
            "signal"
        );
    }
}
