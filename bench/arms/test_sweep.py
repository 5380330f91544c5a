"""Tests of the several-arms benchmark's miss classification (sweep.py) on run folders
written here: which misses the driver, the witness or the late ticks of the drivers on the
arm's core put on the host, and the verdict built on what is left. Run by scripts/test.sh."""
import json
import sys
import tempfile
import unittest
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sweep  # noqa: E402

PERIOD = 1_000_000
ticks = sweep.tick_instants
MISS, HOST_LATE = 1, 8


def write_run(folder, epoch, flags_by_seq, cycles=20):
    """A run folder as a driver on the shared grid leaves it: its grid and timing.csv."""
    folder.mkdir(parents=True)
    (folder / "driver_summary.json").write_text(json.dumps(
        {"tick_grid": {"epoch_ns": epoch, "period_ns": PERIOD, "late_start_periods": 0}}))
    rows = ["seq,lat_pe_ns,lat_ec_ns,lat_cp_ns,loop_ns,est_compute_ns,ctl_compute_ns,flags"]
    rows += [f"{k},1,1,1,3,1,1,{flags_by_seq.get(k, 0)}" for k in range(cycles)]
    (folder / "timing.csv").write_text("\n".join(rows) + "\n")
    return folder


class Classification(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.dir = Path(self.tmp.name)
        self.epoch = 10 * PERIOD

    def tearDown(self):
        self.tmp.cleanup()

    def at(self, k, phase=0):
        return self.epoch + phase + k * PERIOD

    def test_late_starts_are_the_host_late_rows(self):
        run = write_run(self.dir / "a", self.epoch, {3: HOST_LATE, 5: MISS, 7: MISS | HOST_LATE})
        self.assertEqual(sweep.late_starts(ticks(run)), [self.at(3), self.at(7)])

    def test_a_miss_during_a_witnessed_pause_is_the_hosts(self):
        run = write_run(self.dir / "a", self.epoch, {5: MISS})
        gap = (self.at(5) + 300_000, self.at(5) + 900_000)
        self.assertEqual(sweep.witnessed(ticks(run), [gap], []), (1, 0))

    def test_a_miss_next_to_a_neighbours_late_start_is_the_hosts(self):
        run = write_run(self.dir / "a", self.epoch, {5: MISS})
        # Another arm on the core, 250 µs after this one, started its tick 5 late.
        neighbour = write_run(self.dir / "b", self.epoch + 250_000, {5: HOST_LATE})
        late = sweep.late_starts(ticks(neighbour))
        self.assertEqual(sweep.witnessed(ticks(run), [], late), (0, 1))

    def test_a_miss_next_to_its_own_drivers_late_tick_is_the_hosts(self):
        # Tick 4 started late and missed; tick 5 started on time and missed as well.
        run = write_run(self.dir / "a", self.epoch, {4: MISS | HOST_LATE, 5: MISS})
        self.assertEqual(sweep.witnessed(ticks(run), [], sweep.late_starts(ticks(run))), (0, 1))

    def test_a_miss_far_from_every_pause_is_the_loops_own(self):
        run = write_run(self.dir / "a", self.epoch, {5: MISS, 12: MISS})
        far_gap = (self.at(9), self.at(9) + 500_000)
        far_late = [self.at(2) - 1, self.at(15)]
        self.assertEqual(sweep.witnessed(ticks(run), [far_gap], far_late), (0, 0))

    def test_the_window_is_one_period_either_side(self):
        run = write_run(self.dir / "a", self.epoch, {5: MISS})
        inside = [self.at(6) - 1]
        outside = [self.at(6) + 1]
        self.assertEqual(sweep.witnessed(ticks(run), [], inside), (0, 1))
        self.assertEqual(sweep.witnessed(ticks(run), [], outside), (0, 0))

    def test_misses_the_driver_put_on_the_host_are_not_counted_again(self):
        run = write_run(self.dir / "a", self.epoch, {5: MISS | HOST_LATE})
        gap = (self.at(5), self.at(5) + 500_000)
        self.assertEqual(sweep.witnessed(ticks(run), [gap], [self.at(5)]), (0, 0))

    def test_a_run_off_the_grid_has_no_instants(self):
        run = self.dir / "a"
        run.mkdir()
        (run / "driver_summary.json").write_text(json.dumps({"tick_grid": None}))
        (run / "timing.csv").write_text("seq,flags\n0,1\n")
        self.assertEqual(ticks(run), [])
        self.assertEqual(sweep.witnessed(ticks(run), [(0, 10**18)], []), (0, 0))


class Verdict(unittest.TestCase):
    def arm(self, **kw):
        a = {"name": "arm0", "completed": True, "safe_stop": None, "cycles": 20_000,
             "misses": 10, "misses_host": 6, "misses_witnessed": 1, "misses_core_late": 1,
             "p9999_us": 500.0}
        a.update(kw)
        return a

    def test_own_misses_are_what_nobody_put_on_the_host(self):
        self.assertEqual(sweep.own_misses(self.arm()), 2)
        self.assertEqual(sweep.own_misses(self.arm(misses_host=10)), 0)
        old = self.arm()
        del old["misses_core_late"]
        self.assertEqual(sweep.own_misses(old), 3)

    def test_two_own_misses_in_20000_cycles_fail_the_goal(self):
        r = {"k": 1, "arms": [self.arm()]}
        v = sweep.verdict(r)
        self.assertFalse(v["ok"])
        self.assertIn("arm0: 2 misses not caused by the host", v["why"])

    def test_one_own_miss_in_20000_cycles_passes(self):
        r = {"k": 1, "arms": [self.arm(misses_core_late=2)]}
        self.assertEqual(sweep.verdict(r), {"ok": True, "why": []})

    def test_a_p9999_over_a_millisecond_fails(self):
        r = {"k": 1, "arms": [self.arm(misses_host=8, p9999_us=1000.0)]}
        self.assertEqual(sweep.verdict(r)["why"], ["arm0: p99.99 1000 us"])


if __name__ == "__main__":
    unittest.main()
