//! The EtherCAT driver with real processes on a real (virtual) wire: `arm-driver-ethercat` in
//! the loop of `arm-launch`, `arm-ecat-emu`'s emulated CiA 402 drives on the other end of a
//! veth pair in their own network namespace (`scripts/ecat-net.sh`, torn down by each test).
//!
//! - lockstep through the bus equals the simulated driver (steady-state errors within 1 %);
//! - the wire taken down, the drives' process killed, a drive fault, the master killed: each
//!   ends as the docs promise (a named `fieldbus_*` safe stop; the drives' own watchdog
//!   removing their torque 100 ms after the last process data).
//!
//! Needs root (network namespaces), as CI has.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use arm_testkit::{wait_rows, wait_text, Kid};
use common::{bin_dir, driver_summary, launcher_in, scenario_with, serial, tmp};

/// The repository's root (for `scripts/ecat-net.sh`).
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A network made by `scripts/ecat-net.sh up --name NAME`, removed on drop.
struct Net {
    name: String,
}

impl Net {
    fn up(name: &str) -> Net {
        let out = Command::new("bash")
            .arg(root().join("scripts/ecat-net.sh"))
            .args(["up", "--name", name])
            .output()
            .expect("running scripts/ecat-net.sh");
        assert!(
            out.status.success(),
            "scripts/ecat-net.sh up failed (these tests need root): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Net {
            name: name.to_owned(),
        }
    }

    fn master(&self) -> String {
        format!("ecm-{}", self.name)
    }

    /// The emulated drives (realtime, on the driver's CPU above the loop's priority) with
    /// `extra` arguments; their counters go to `dir/emu.json` at exit.
    fn drives(&self, cfg: &Path, dir: &Path, extra: &[&str]) -> Kid {
        let emu = bin_dir().join("arm-ecat-emu");
        let stats = dir.join("emu.json");
        let ns = format!("arm-ecat-{}", self.name);
        let iface = format!("ece-{}", self.name);
        let mut args: Vec<&str> = vec!["netns", "exec", &ns];
        let emu_s = emu.to_str().expect("utf-8 path");
        let cfg_s = cfg.to_str().expect("utf-8 path");
        let stats_s = stats.to_str().expect("utf-8 path");
        args.extend([
            emu_s,
            "--interface",
            &iface,
            "--config",
            cfg_s,
            "--cpu",
            "0",
            "--rt-priority",
            "30",
            "--stats",
            stats_s,
        ]);
        args.extend(extra);
        let kid = Kid::spawn(Path::new("/usr/sbin/ip"), &args, dir, "emu.log");
        wait_text(
            &dir.join("emu.log.err"),
            "drives answering",
            Duration::from_secs(10),
        );
        kid
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        let _ = Command::new("bash")
            .arg(root().join("scripts/ecat-net.sh"))
            .args(["down", "--name", &self.name])
            .status();
    }
}

fn require_bins() {
    for b in ["arm-driver-ethercat", "arm-ecat-emu"] {
        assert!(
            bin_dir().join(b).is_file(),
            "{b} not built: run `cargo build --workspace --bins` first (scripts/test.sh does)"
        );
    }
}

/// `arm-launch --driver ethercat` on `net`, NDO on, realtime unless `extra` says otherwise.
fn launch(net: &Net, cfg: &Path, out: &Path, domain: &str, extra: &[&str]) -> Command {
    let master = net.master();
    let mut c = launcher_in(
        &bin_dir(),
        cfg,
        out,
        &[
            "--driver",
            "ethercat",
            "--driver-addr",
            &master,
            "--domain",
            domain,
            "--ndo",
            "on",
            "--no-plots",
            "--no-record",
        ],
    );
    c.args(extra);
    c
}

#[test]
fn lockstep_through_the_bus_equals_the_simulated_driver() {
    require_bins();
    let _s = serial();
    let dir = tmp("ecat-lockstep");
    let cfg = scenario_with(&dir, 20.0, &[]);
    let net = Net::up("tls");
    let mut drives = net.drives(&cfg, &dir, &["--mode", "lockstep"]);
    let ecat = dir.join("ecat");
    let st = launch(&net, &cfg, &ecat, "ecatls", &["--mode", "lockstep"])
        .status()
        .expect("arm-launch runs");
    assert!(st.success(), "the EtherCAT run failed");
    drives.signal("INT");
    drives.wait_for(Duration::from_secs(5));
    let sim = dir.join("sim");
    let st = launcher_in(
        &bin_dir(),
        &cfg,
        &sim,
        &[
            "--domain",
            "ecatsim",
            "--ndo",
            "on",
            "--no-plots",
            "--no-record",
            "--mode",
            "lockstep",
        ],
    )
    .status()
    .expect("arm-launch runs");
    assert!(st.success(), "the simulated run failed");
    let read = |d: &Path| -> Vec<f64> {
        let v = arm_testkit::json(&d.join("ndo_on/summary.json"));
        v["steady_state_error_rad"]
            .as_array()
            .expect("steady-state errors")
            .iter()
            .map(|e| e.as_f64().expect("a completed run's error is a number"))
            .collect()
    };
    let (e, s) = (read(&ecat), read(&sim));
    assert_eq!(e.len(), 2);
    for i in 0..2 {
        let rel = (e[i] - s[i]).abs() / s[i];
        assert!(
            rel <= 0.01,
            "link {i}: steady-state error {} through EtherCAT, {} simulated ({:.3} %)",
            e[i],
            s[i],
            rel * 100.0
        );
    }
    let d = driver_summary(&ecat.join("ndo_on"));
    assert!(d.safe_stop.is_none(), "{:?}", d.safe_stop);
    assert_eq!(d.driver, "ethercat");
    assert!(d.driver_counters["pd_exchanges"] >= d.cycles);
}

/// Runs a 4 s realtime loop on the bus, does `fault` once 500 ticks were logged, and returns
/// the run's folder and the drives' counters (null if the drives were killed).
fn fault_run(
    name: &str,
    drive_args: &[&str],
    fault: impl FnOnce(&Net, &mut Kid, &Path),
) -> (PathBuf, serde_json::Value, arm_testkit::TmpDir) {
    require_bins();
    let dir = tmp(&format!("ecat-{name}"));
    let cfg = scenario_with(&dir, 4.0, &[]);
    let net = Net::up(name);
    let mut drives = net.drives(&cfg, &dir, drive_args);
    let out = dir.join("run");
    let mut cmd = launch(&net, &cfg, &out, &format!("ecat{name}"), &[]);
    let log = std::fs::File::create(dir.join("launcher.log")).expect("log");
    let mut child = cmd
        .stdout(log.try_clone().expect("log"))
        .stderr(log)
        .spawn()
        .expect("arm-launch starts");
    wait_rows(
        &out.join("ndo_on/driver.csv"),
        500,
        Duration::from_secs(30),
        || std::fs::read_to_string(dir.join("launcher.log")).unwrap_or_default(),
    );
    fault(&net, &mut drives, &out);
    let _ = arm_testkit::poll_until(Duration::from_secs(30), || {
        child.try_wait().ok().flatten().is_some()
    });
    let _ = child.kill();
    let _ = child.wait();
    // The drives keep running after the master: their watchdog acts on their own clock.
    std::thread::sleep(Duration::from_millis(300));
    drives.signal("INT");
    drives.wait_for(Duration::from_secs(5));
    // A killed emulator leaves no counters.
    let path = dir.join("emu.json");
    let stats = if path.is_file() {
        arm_testkit::json(&path)
    } else {
        serde_json::Value::Null
    };
    (out, stats, dir)
}

/// Every drive's watchdog fired once, 100 ms (and less than a cycle more) of the drive's own
/// time after the last process data, and no torque was applied after it.
fn assert_watchdog(stats: &serde_json::Value) {
    let events = stats["events"].as_array().expect("events");
    let wd: Vec<&serde_json::Value> = events.iter().filter(|e| e["kind"] == "watchdog").collect();
    assert_eq!(wd.len(), 2, "one watchdog per drive: {stats}");
    for e in wd {
        let ms = e["since_outputs_ms"].as_f64().expect("time since outputs");
        assert!((100.0..101.0).contains(&ms), "watchdog after {ms} ms: {e}");
    }
    assert_eq!(stats["torque_after_watchdog_nm"], 0.0, "{stats}");
}

#[test]
fn the_link_taken_down_is_a_named_fault_and_the_drives_remove_their_torque() {
    let _s = serial();
    let (out, stats, _dir) = fault_run("down", &[], |net, _, _| {
        let st = Command::new("ip")
            .args(["link", "set", &net.master(), "down"])
            .status()
            .expect("ip link");
        assert!(st.success());
    });
    let s = driver_summary(&out.join("ndo_on"));
    let stop = s.safe_stop.expect("a safe stop");
    assert!(
        matches!(
            stop.fault.as_str(),
            "fieldbus_link_down" | "fieldbus_frame_lost"
        ),
        "{stop:?}"
    );
    assert!(stop.detail.contains("ecm-down"), "{}", stop.detail);
    assert_watchdog(&stats);
}

#[test]
fn the_drives_killed_is_a_lost_frame_and_a_safe_stop() {
    let _s = serial();
    let (out, _stats, _dir) = fault_run("kill", &[], |_, drives, _| {
        drives.signal("KILL");
    });
    let s = driver_summary(&out.join("ndo_on"));
    let stop = s.safe_stop.expect("a safe stop");
    assert_eq!(stop.fault.as_str(), "fieldbus_frame_lost", "{stop:?}");
    assert!(stop.cycle >= 500, "{stop:?}");
}

#[test]
fn a_drive_fault_is_a_named_safe_stop_with_the_drives_error_code() {
    let _s = serial();
    // The fault comes by itself at 1 s of the drives' arm time.
    let (out, stats, _dir) = fault_run(
        "fault",
        &["--fault-at-s", "1.0", "--fault-joint", "1"],
        |_, _, _| {},
    );
    let s = driver_summary(&out.join("ndo_on"));
    let stop = s.safe_stop.expect("a safe stop");
    assert_eq!(stop.fault.as_str(), "fieldbus_drive_fault", "{stop:?}");
    assert!(
        stop.detail.contains("joint 1") && stop.detail.contains("0x2310"),
        "{}",
        stop.detail
    );
    // The drive faulted at 1 s of its arm time; the driver stopped at the next tick's reading.
    let faults: Vec<&serde_json::Value> = stats["events"]
        .as_array()
        .expect("events")
        .iter()
        .filter(|e| e["kind"] == "drive_fault")
        .collect();
    assert_eq!(faults.len(), 1, "{stats}");
    let at = faults[0]["arm_time_s"].as_f64().expect("arm time");
    assert!((1.0..1.002).contains(&at), "{at}");
    let stop_s = stop.cycle as f64 * 1e-3;
    assert!(
        (stop_s - at).abs() <= 0.003,
        "stop at tick {} vs the fault at {at} s",
        stop.cycle
    );
}

#[test]
fn the_master_killed_leaves_the_drives_watchdog_to_remove_torque_within_100_ms() {
    let _s = serial();
    let (_out, stats, _dir) = fault_run("master", &[], |_, _, _| {
        let st = Command::new("pkill")
            .args(["-KILL", "-f", "arm-driver-ethercat.*ecatmaster"])
            .status()
            .expect("pkill");
        assert!(st.success(), "the driver was running");
    });
    assert_watchdog(&stats);
}
