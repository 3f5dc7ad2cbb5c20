//! HIL: the real `clampd` binary (`clampd run`, SocketCAN) against `clampd-emu` (the emulated robot
//! on SocketCAN) over vcan0..vcan7, both as child processes: start-up to cyclic operation, a clamp
//! commanded through `clampd ctl`, and a SIGTERM that stops the daemon cleanly with the box still
//! held between the pads (the emulator's ground truth).
//!
//! Speed independence: the emulator is lockstep (one physics cycle per SYNC round); the daemon runs
//! at `--pace 0.02` (see `PACE`); every wait is an upper bound after which the test
//! fails, never a delay the test needs. Run with `scripts/hil.sh`, which also builds `clampd`
//! (`target/<profile>/clampd`, found next to this test's `deps/` directory).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
/// Start-up (NMT, SDO set-up, CiA 402 enable, F/T tare) to state `hold`: bound for a TCG guest.
const STARTUP_DEADLINE: Duration = Duration::from_secs(180);
/// `clamp` to state `clamped` (approach, squeeze ramp): bound for a TCG guest at pace 0.02.
const CLAMP_DEADLINE: Duration = Duration::from_secs(240);
/// SIGTERM to exit (hold, safe stop, telemetry flush; the config's shutdown_timeout_s is 5 s).
const EXIT_DEADLINE: Duration = Duration::from_secs(60);
/// `clampd run --pace`: 20 ms per 1 ms control cycle. Measured in the TCG guest: one emulator
/// physics round takes ~14 ms (the host: ~0.14 ms), so pace 0.1 (10 ms) starves the lockstep.
const PACE: &str = "0.02";
/// Normal force of each pad on the box above which the pad is pressing on it (N).
const CONTACT_N: f64 = 1.0;

/// A child process killed (SIGKILL) and reaped if the test ends before it was waited for.
struct Proc {
    name: &'static str,
    child: Option<Child>,
    log: PathBuf,
}

impl Proc {
    fn pid(&self) -> i32 {
        self.child.as_ref().map_or(0, |c| c.id() as i32)
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log)
            .unwrap_or_else(|e| format!("({}: {e})", self.log.display()))
    }

    /// Panics with the process's log if it has exited.
    fn assert_running(&mut self) {
        if let Some(c) = self.child.as_mut()
            && let Ok(Some(status)) = c.try_wait()
        {
            panic!(
                "{} exited early ({status}); its log:\n{}",
                self.name,
                self.log_text()
            );
        }
    }

    fn terminate_and_wait(&mut self, bound: Duration) -> ExitStatus {
        let pid = self.pid();
        // kill(1): the workspace forbids unsafe code; the pid is our own unreaped child.
        let sent = Command::new("kill")
            .args(["-TERM", &pid.to_string()])
            .status()
            .expect("run kill");
        assert!(
            sent.success(),
            "kill -TERM {} (pid {pid}): {sent}",
            self.name
        );
        let t0 = Instant::now();
        let child = self.child.as_mut().expect("child present");
        loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                self.child = None;
                eprintln!(
                    "{} exited {status} {:.1} s after SIGTERM",
                    self.name,
                    t0.elapsed().as_secs_f64()
                );
                return status;
            }
            assert!(
                t0.elapsed() < bound,
                "{} did not exit within {bound:?} of SIGTERM; its log:\n{}",
                self.name,
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            // SIGTERM first (clampd-emu then writes its final line), SIGKILL after 5 s.
            let _ = Command::new("kill")
                .args(["-TERM", &c.id().to_string()])
                .status();
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(5) && matches!(c.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = c.kill();
            let _ = c.wait();
            eprintln!("{} killed; its log:\n{}", self.name, self.log_text());
        }
    }
}

/// `target/<profile>/clampd`: this test executable is `target/<profile>/deps/hil_daemon-<hash>`.
fn clampd_exe() -> PathBuf {
    let me = std::env::current_exe().expect("current_exe");
    let exe = me
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("clampd"))
        .expect("target directory");
    assert!(
        exe.is_file(),
        "{} is missing: build it with `cargo build -p clampd --bin clampd` (scripts/hil.sh does)",
        exe.display()
    );
    exe
}

/// The shipped configuration with bus `canN` on `vcanN`, the repository's URDF, and the ctl
/// socket, its group (the caller's) and the telemetry directory under `dir`.
fn write_config(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(Path::new(REPO).join("config/clampd.toml"))
        .expect("config/clampd.toml");
    let mut v: toml::Table = toml::from_str(&text).expect("config/clampd.toml parses");
    v.insert(
        "urdf".into(),
        toml::Value::String(format!("{REPO}/config/robot/dual_arm.urdf")),
    );
    let buses = v
        .get_mut("bus")
        .and_then(toml::Value::as_array_mut)
        .expect("[[bus]]");
    assert_eq!(buses.len(), 8, "the default topology has 8 buses");
    for b in buses.iter_mut() {
        let t = b.as_table_mut().expect("[[bus]] table");
        let iface = t["interface"].as_str().expect("interface").to_string();
        let n = iface.strip_prefix("can").expect("interface canN");
        t.insert("interface".into(), toml::Value::String(format!("vcan{n}")));
    }
    let group = String::from_utf8(
        Command::new("id")
            .arg("-gn")
            .output()
            .expect("id -gn")
            .stdout,
    )
    .expect("group name")
    .trim()
    .to_string();
    let ctl = v
        .get_mut("ctl")
        .and_then(toml::Value::as_table_mut)
        .expect("[ctl]");
    ctl.insert(
        "socket".into(),
        toml::Value::String(dir.join("ctl.sock").display().to_string()),
    );
    ctl.insert("group".into(), toml::Value::String(group));
    let tel = v
        .get_mut("telemetry")
        .and_then(toml::Value::as_table_mut)
        .expect("[telemetry]");
    tel.insert(
        "dir".into(),
        toml::Value::String(dir.join("telemetry").display().to_string()),
    );
    let rt = v
        .get_mut("rt")
        .and_then(toml::Value::as_table_mut)
        .expect("[rt]");
    // The guest has 1 GB; locking every future page of two processes is not what is under test.
    rt.insert("mlockall".into(), toml::Value::Boolean(false));
    // Wall-clock fault bounds sized for the TCG guest, where one emulator round takes ~14 ms and
    // a process may not run for 100 ms (the shipped 100 ms heartbeat timeout is for the robot PC).
    // A lost heartbeat or PDO is still detected, just later; the test fails on any fault.
    let faults = v
        .get_mut("faults")
        .and_then(toml::Value::as_table_mut)
        .expect("[faults]");
    faults.insert("heartbeat_timeout_ms".into(), toml::Value::Integer(3000));
    faults.insert("heartbeat_producer_ms".into(), toml::Value::Integer(500));
    faults.insert("pdo_missing_cycles".into(), toml::Value::Integer(10));
    faults.insert("ft_stale_cycles".into(), toml::Value::Integer(20));
    let path = dir.join("clampd.toml");
    std::fs::write(&path, toml::to_string(&v).expect("serialize")).expect("write config");
    path
}

/// `clampd ctl --socket S <args>`: (exit success, stdout, stderr).
fn ctl(clampd: &Path, socket: &Path, args: &[&str]) -> (bool, String, String) {
    let out = Command::new(clampd)
        .arg("ctl")
        .arg("--socket")
        .arg(socket)
        .args(args)
        .output()
        .expect("run clampd ctl");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Polls `clampd ctl status` until its state is `want`; fails on `fault`, on the daemon's exit or
/// at the deadline. Returns the last status.
fn wait_state(
    daemon: &mut Proc,
    clampd: &Path,
    socket: &Path,
    want: &str,
    deadline: Duration,
) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        daemon.assert_running();
        let (ok, out, err) = ctl(clampd, socket, &["status"]);
        let last = if ok {
            let s: serde_json::Value = serde_json::from_str(&out)
                .unwrap_or_else(|e| panic!("ctl status is not JSON ({e}): {out}"));
            let state = s["state"].as_str().unwrap_or("").to_string();
            if state == want {
                eprintln!(
                    "state {want} after {:.1} s (cycle {})",
                    t0.elapsed().as_secs_f64(),
                    s["cycle"]
                );
                return s;
            }
            assert_ne!(
                state, "fault",
                "the daemon latched a fault while waiting for {want}: {out}"
            );
            format!("state {state}")
        } else {
            err
        };
        assert!(
            t0.elapsed() < deadline,
            "no state {want} within {deadline:?} (last: {last}); clampd log:\n{}",
            daemon.log_text()
        );
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// The running pair: `clampd-emu` and `clampd run` on vcan0..vcan7, in a temporary directory.
struct Rig {
    dir: PathBuf,
    socket: PathBuf,
    truth: PathBuf,
    clampd: PathBuf,
    // Field order: the daemon is stopped (dropped) before the emulator.
    daemon: Proc,
    emu: Proc,
}

impl Rig {
    /// Starts the emulator, waits for its `ready` line, starts the daemon and waits for `hold`.
    fn start(tag: &str) -> Rig {
        let dir = std::env::temp_dir().join(format!("clampd-hil-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        let config = write_config(&dir);
        let socket = dir.join("ctl.sock");
        let truth = dir.join("truth.json");
        let clampd = clampd_exe();

        // The emulated robot first: its devices boot and wait for the master.
        let emu_log = dir.join("emu.log");
        let mut emu_child = Command::new(env!("CARGO_BIN_EXE_clampd-emu"))
            .arg("--config")
            .arg(&config)
            .arg("--truth")
            .arg(&truth)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&emu_log).expect("emu log"))
            .spawn()
            .expect("spawn clampd-emu");
        let stdout = emu_child.stdout.take().expect("emu stdout");
        let emu = Proc {
            name: "clampd-emu",
            child: Some(emu_child),
            log: emu_log,
        };
        let mut line = String::new();
        BufReader::new(stdout)
            .read_line(&mut line)
            .expect("read clampd-emu stdout");
        assert!(
            line.starts_with(
                "clampd-emu: ready on vcan0 vcan1 vcan2 vcan3 vcan4 vcan5 vcan6 vcan7"
            ),
            "clampd-emu did not get ready: {line:?}; its log:\n{}",
            emu.log_text()
        );

        let daemon_log = dir.join("clampd.log");
        let log_file = std::fs::File::create(&daemon_log).expect("clampd log");
        let daemon_child = Command::new(&clampd)
            .arg("run")
            .arg("--config")
            .arg(&config)
            .arg("--pace")
            .arg(PACE)
            .stdout(log_file.try_clone().expect("log fd"))
            .stderr(log_file)
            .spawn()
            .expect("spawn clampd");
        let mut rig = Rig {
            dir,
            socket,
            truth,
            clampd,
            daemon: Proc {
                name: "clampd",
                child: Some(daemon_child),
                log: daemon_log,
            },
            emu,
        };
        let s = wait_state(
            &mut rig.daemon,
            &rig.clampd,
            &rig.socket,
            "hold",
            STARTUP_DEADLINE,
        );
        let nodes = s["nodes"].as_array().expect("status.nodes");
        assert_eq!(
            nodes.len(),
            16,
            "14 drives and 2 sensors in the status: {s}"
        );
        for n in nodes {
            assert_eq!(n["nmt"], "operational", "node not operational in hold: {n}");
            assert_eq!(n["heartbeat_ok"], true, "heartbeat not ok in hold: {n}");
        }
        rig.emu.assert_running();
        rig
    }

    /// SIGTERM to the daemon (must exit 0 within the bound), then to the emulator; its truth.
    fn stop(&mut self) -> serde_json::Value {
        let status = self.daemon.terminate_and_wait(EXIT_DEADLINE);
        assert!(
            status.success(),
            "clampd exited {status} on SIGTERM; its log:\n{}",
            self.daemon.log_text()
        );
        let estatus = self.emu.terminate_and_wait(EXIT_DEADLINE);
        assert!(
            estatus.success(),
            "clampd-emu exited {estatus}; its log:\n{}",
            self.emu.log_text()
        );
        let truth: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(&self.truth).expect("truth.json written"),
        )
        .expect("truth.json is JSON");
        eprintln!("truth: {truth}");
        let cycles = truth["cycles"].as_u64().expect("cycles");
        assert!(cycles > 0, "the emulator ran no physics cycle: {truth}");
        truth
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        if self.daemon.child.is_none() && self.emu.child.is_none() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

#[test]
fn clampd_on_vcan_reaches_hold_with_all_sixteen_nodes_operational_and_exits_zero_on_sigterm() {
    let mut rig = Rig::start("hold");
    let (ok, out, err) = ctl(&rig.clampd, &rig.socket, &["status"]);
    assert!(ok, "clampd ctl status: {out} {err}");
    let s: serde_json::Value = serde_json::from_str(&out).expect("status JSON");
    assert_eq!(s["state"], "hold", "{s}");
    assert_eq!(s["fault_count"], 0, "faults in hold: {s}");
    let truth = rig.stop();
    // Holding does not squeeze: the pads (placed 4 mm from the box) never touched it, and the
    // table carries the box.
    for side in 0..2 {
        let n = truth["normal_force_n"][side]
            .as_f64()
            .expect("normal force");
        assert!(
            n < CONTACT_N,
            "pad {side} pressed on the box while holding: {n} N; {truth}"
        );
    }
    let support = truth["support_force_n"].as_f64().expect("support force");
    assert!(
        support > 1.0,
        "the table does not carry the box: {support} N; {truth}"
    );
}

#[test]
fn clampd_ctl_clamp_on_vcan_reaches_clamped_and_the_pads_keep_the_box_after_sigterm() {
    let mut rig = Rig::start("clamp");
    let (ok, out, err) = ctl(&rig.clampd, &rig.socket, &["clamp"]);
    assert!(ok && out.trim() == "ok", "clampd ctl clamp: {out} {err}");
    let s = wait_state(
        &mut rig.daemon,
        &rig.clampd,
        &rig.socket,
        "clamped",
        CLAMP_DEADLINE,
    );
    let f = s["internal_force_n"].as_f64().expect("internal_force_n");
    assert!(
        f > CONTACT_N,
        "clamped but the measured internal force is {f} N: {s}"
    );
    assert_eq!(s["fault_count"], 0, "faults before the shutdown: {s}");
    let truth = rig.stop();
    for side in 0..2 {
        let n = truth["normal_force_n"][side]
            .as_f64()
            .expect("normal force");
        assert!(
            n > CONTACT_N,
            "pad {side} lost the box after the daemon stopped: normal force {n} N; truth {truth}"
        );
        let pts = truth["active_points"][side]
            .as_u64()
            .expect("active points");
        assert!(pts > 0, "pad {side} has no contact points: {truth}");
    }
}
