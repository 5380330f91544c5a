//! Step 9 of `arm-bench run`: the futex floor ([`crate::floor`]), three `floor-stage`
//! processes on core 0 at the loop's default rate, SCHED_FIFO stepped like the loop's.

use std::path::Path;
use std::time::Duration;

use anyhow::Result;
use serde_json::json;

use super::procs::{log_error, WaitLimits};
use super::roles::{collect_roles, floor_stage_args, head_args};
use super::state::Harness;
use crate::floor::{remove_shm, PAYLOAD_BYTES};
use crate::run::{names, Run};
use crate::topology::{stage_rt, stage_rt_json, DEFAULT_RATE_HZ};

/// How long B and C may outlive their head before they are stopped.
const HEAD_GRACE: Duration = Duration::from_secs(5);

impl Harness {
    /// The futex floor at the loop's default rate for `cycles` cycles.
    pub(super) fn futex_floor(&mut self, cycles: u64) -> Result<()> {
        let dir = self.next_dir("floor")?;
        let id = format!("armfloor-{}-{:03}", std::process::id(), self.idx);
        remove_shm(&id);
        let base = self.default.rt_priority;
        let mut children = Vec::new();
        for role in ["a", "b", "c"] {
            let mut args = floor_stage_args(role, &id, 0, stage_rt(base, role), &dir);
            if role == "a" {
                args.extend(head_args(DEFAULT_RATE_HZ, cycles));
            }
            children.push(self.spawn_self(&args, &dir.join(format!("{role}.log")))?);
        }
        let mut run = Run::new(names::FUTEX_FLOOR, "futex", "same-core", "realtime");
        run.rate_hz = Some(DEFAULT_RATE_HZ);
        run.extra
            .insert("cores".into(), json!({"a": 0, "b": 0, "c": 0}));
        run.extra.insert("rt_priority".into(), stage_rt_json(base));
        run.extra
            .insert("payload_bytes".into(), json!(PAYLOAD_BYTES));
        let limits = WaitLimits {
            timeout: Duration::from_secs_f64(1.5 * cycles as f64 / DEFAULT_RATE_HZ + 30.0),
            after_head: Some(HEAD_GRACE),
            kill_after: Duration::from_secs(5),
        };
        let mut ok = collect_roles(&mut run, &dir, children, &["a", "b", "c"], limits)?;
        remove_shm(&id);
        first_error(&mut run, &dir);
        ok &= run.cycles > 0;
        self.push(run, &dir, ok)
    }
}

/// What a failed role said goes first in the warnings: the log tails there are noisy.
fn first_error(run: &mut Run, dir: &Path) {
    let said: Vec<String> = ["a", "b", "c"]
        .iter()
        .filter_map(|r| log_error(&dir.join(format!("{r}.log"))).map(|e| format!("{r}: {e}")))
        .collect();
    if !said.is_empty() {
        run.warnings.insert(0, said.join("; "));
    }
}
