//! The real `clampd` binary (`clampd run`, SocketCAN) and `clampd-emu` (the emulated robot on
//! SocketCAN) as child processes on vcan0..vcan7, for the HIL tests of the daemon
//! (`hil_daemon.rs`, `hil_scenarios.rs`).
//!
//! Speed independence: the emulator is lockstep (one physics cycle per SYNC round); the daemon runs
//! at `--pace 0.02` by default (see [`pace`]); every wait is an upper bound after which the test fails, never
//! a delay the test needs. Run with `scripts/hil.sh`, which also builds `clampd`
//! (`target/<profile>/clampd`, found next to the test's `deps/` directory).
//!
//! **Timeline alignment.** With a scenario, `clampd-emu` runs with `--start-on-signal`: the
//! timeline (scenario events and faults, in simulated seconds) starts at the first physics cycle
//! after SIGUSR1, which [`Rig::start_timeline`] sends once the daemon is in `hold`. `clampd-emu`
//! announces each controller command at its time on stdout (`clampd-emu: command at=… t=… clamp`);
//! a reader thread here sends it at once with `clampd ctl`, so it reaches the daemon a few cycles
//! after its time (the ctl round trip; at pace 0.02 one cycle is 50 ms of wall time).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
/// Start-up (NMT, SDO set-up, CiA 402 enable, F/T tare) to state `hold`: bound for a TCG guest.
pub const STARTUP_DEADLINE: Duration = Duration::from_secs(180);
/// `clamp` to state `clamped` (approach, squeeze ramp): bound for a TCG guest at pace 0.02.
pub const CLAMP_DEADLINE: Duration = Duration::from_secs(240);
/// SIGTERM to exit (hold, safe stop, telemetry flush; the config's shutdown_timeout_s is 5 s).
pub const EXIT_DEADLINE: Duration = Duration::from_secs(60);
/// `clampd run --pace` when `CLAMPD_HIL_PACE` is not set: 50 ms of wall time per 1 ms control
/// cycle. Measured in the QEMU TCG guest: one emulator physics round takes ~14 ms (the host:
/// ~0.14 ms) and the controller step up to ~31 ms, so pace 0.1 (10 ms) starves the lockstep.
pub const DEFAULT_PACE: f64 = 0.02;

/// The rig's pace: `CLAMPD_HIL_PACE` (0 < pace ≤ 1; `scripts/hil.sh` sets it per guest), else
/// [`DEFAULT_PACE`]. An invalid value fails the test with its name.
pub fn pace() -> f64 {
    static PACE: std::sync::OnceLock<f64> = std::sync::OnceLock::new();
    *PACE.get_or_init(|| match std::env::var("CLAMPD_HIL_PACE") {
        Err(_) => DEFAULT_PACE,
        Ok(v) => match v.trim().parse::<f64>() {
            Ok(p) if p > 0.0 && p <= 1.0 => p,
            _ => panic!("CLAMPD_HIL_PACE={v:?}: expected a number in (0, 1]"),
        },
    })
}

/// Wall-clock seconds per simulated second at [`pace`].
pub fn wall_per_sim_s() -> f64 {
    1.0 / pace()
}
/// Normal force of each pad on the box above which the pad is pressing on it (N).
pub const CONTACT_N: f64 = 1.0;
/// Slip of the box relative to the pads up to which it counts as held (m), as in
/// `vcan_tests::sim::HELD_MAX_SLIP_M` and `paper_experiments.rs`.
pub const HELD_MAX_SLIP_M: f64 = 0.005;

/// A child process killed (SIGKILL) and reaped if the test ends before it was waited for.
pub struct Proc {
    pub name: &'static str,
    pub child: Option<Child>,
    pub log: PathBuf,
}

/// Sends `signal` (e.g. `-TERM`) to `pid` with kill(1) (the workspace forbids unsafe code).
pub fn signal(pid: u32, signal: &str) {
    let sent = Command::new("kill")
        .args([signal, &pid.to_string()])
        .status()
        .expect("run kill");
    assert!(sent.success(), "kill {signal} {pid}: {sent}");
}

impl Proc {
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log)
            .unwrap_or_else(|e| format!("({}: {e})", self.log.display()))
    }

    /// Panics with the process's log if it has exited.
    pub fn assert_running(&mut self) {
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

    pub fn terminate_and_wait(&mut self, bound: Duration) -> ExitStatus {
        self.signal_and_wait("-TERM", bound)
    }

    /// Sends `sig` (`-TERM`, `-KILL`, ...) and waits for the exit.
    pub fn signal_and_wait(&mut self, sig: &str, bound: Duration) -> ExitStatus {
        signal(self.pid(), sig);
        let t0 = Instant::now();
        let child = self.child.as_mut().expect("child present");
        loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                self.child = None;
                eprintln!(
                    "{} exited {status} {:.1} s after {sig}",
                    self.name,
                    t0.elapsed().as_secs_f64()
                );
                return status;
            }
            assert!(
                t0.elapsed() < bound,
                "{} did not exit within {bound:?} of {sig}; its log:\n{}",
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

/// `target/<profile>/clampd`: the test executable is `target/<profile>/deps/<test>-<hash>`.
pub fn clampd_exe() -> PathBuf {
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
/// socket, its group (the caller's) and the telemetry directory under `dir`; with `candump`, the
/// daemon's candump log at that path.
pub fn write_config(dir: &Path, candump: Option<&Path>, plain_sensors: bool) -> PathBuf {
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
    // The joints' device descriptions are relative to the shipped file: make them the
    // repository's, as this file is written elsewhere.
    if let Some(joints) = v.get_mut("joint").and_then(toml::Value::as_array_mut) {
        for j in joints.iter_mut().filter_map(toml::Value::as_table_mut) {
            if let Some(d) = j.get("device").and_then(toml::Value::as_str) {
                let abs = format!("{REPO}/config/{d}");
                j.insert("device".into(), toml::Value::String(abs));
            }
        }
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
    let table = |v: &mut toml::Table, name: &str| -> toml::Table {
        v.get(name)
            .and_then(toml::Value::as_table)
            .cloned()
            .unwrap_or_default()
    };
    let mut ctl = table(&mut v, "ctl");
    ctl.insert(
        "socket".into(),
        toml::Value::String(dir.join("ctl.sock").display().to_string()),
    );
    ctl.insert("group".into(), toml::Value::String(group));
    v.insert("ctl".into(), toml::Value::Table(ctl));
    let mut tel = table(&mut v, "telemetry");
    tel.insert(
        "dir".into(),
        toml::Value::String(dir.join("telemetry").display().to_string()),
    );
    v.insert("telemetry".into(), toml::Value::Table(tel));
    let mut rt = table(&mut v, "rt");
    // The guest has 1 GB; locking every future page of two processes is not what is under test.
    rt.insert("mlockall".into(), toml::Value::Boolean(false));
    v.insert("rt".into(), toml::Value::Table(rt));
    // Wall-clock fault bounds sized for the TCG guest, where one emulator round takes ~14 ms and
    // a process may not run for 100 ms (the shipped 100 ms heartbeat timeout is for the robot PC).
    // A lost heartbeat or PDO is still detected, just later. With the host loaded (other builds),
    // the guest's emulator misses the daemon's gather deadline for several cycles in a row (seen:
    // 210 late TPDO sets in 400 cycles): the controller's blind-cycle bound (3 on the robot)
    // would drop a squeeze to Hold, so it and the PDO bounds get 25 cycles (1.25 s of wall time).
    // The heartbeat times are robot time, divided by `--pace` like every time of the
    // configuration: 60 and 10 ms at pace 0.02 (150 and 25 ms at 0.05) are 3 s and 0.5 s of
    // wall time.
    let mut faults = table(&mut v, "faults");
    faults.insert(
        "heartbeat_timeout_ms".into(),
        toml::Value::Integer((HEARTBEAT_TIMEOUT_WALL_MS as f64 * pace()).round() as i64),
    );
    // The nodes' heartbeat period and the master's own: the same 0.5 s of wall time.
    let producer_ms = (HEARTBEAT_PRODUCER_WALL_MS as f64 * pace())
        .round()
        .max(1.0) as i64;
    faults.insert(
        "heartbeat_producer_ms".into(),
        toml::Value::Integer(producer_ms),
    );
    // The master heartbeat and the drives' consumer of it (0x1016): 0.5 s and 10 s of wall time;
    // the consumer is the shipped 200 ms of robot time at pace 0.02. (At 3 s of wall time the 4 s
    // interface down of hil_daemon outlasted it and the drives on that bus quick-stopped during
    // the outage, as they should for a longer one; losing_the_pc covers that in closed loop.)
    faults.insert(
        "master_heartbeat_ms".into(),
        toml::Value::Integer(producer_ms),
    );
    faults.insert(
        "drive_heartbeat_consumer_ms".into(),
        toml::Value::Integer((DRIVE_CONSUMER_WALL_MS as f64 * pace()).round() as i64),
    );
    faults.insert("pdo_missing_cycles".into(), toml::Value::Integer(25));
    faults.insert("ft_stale_cycles".into(), toml::Value::Integer(25));
    v.insert("faults".into(), toml::Value::Table(faults));
    let controller = v
        .get_mut("controller")
        .and_then(toml::Value::as_table_mut)
        .expect("[controller]");
    let mut safety = controller
        .get("safety")
        .and_then(toml::Value::as_table)
        .cloned()
        .unwrap_or_default();
    safety.insert("fault_cycles".into(), toml::Value::Integer(25));
    controller.insert("safety".into(), toml::Value::Table(safety));
    if plain_sensors {
        set_plain_sensors(&mut v);
    }
    if let Some(path) = candump {
        let mut logging = table(&mut v, "logging");
        logging.insert(
            "candump".into(),
            toml::Value::String(path.display().to_string()),
        );
        v.insert("logging".into(), toml::Value::Table(logging));
    }
    let path = dir.join("clampd.toml");
    std::fs::write(&path, toml::to_string(&v).expect("serialize")).expect("write config");
    // clampd-emu runs on the wall clock and boots its devices with the configured producer time
    // (until the daemon writes 0x1017): the wall-clock value, not 10 ms (16 nodes at 100 Hz
    // would flood the guest before the daemon starts).
    if let Some(f) = v.get_mut("faults").and_then(toml::Value::as_table_mut) {
        f.insert(
            "heartbeat_timeout_ms".into(),
            toml::Value::Integer(HEARTBEAT_TIMEOUT_WALL_MS),
        );
        f.insert(
            "heartbeat_producer_ms".into(),
            toml::Value::Integer(HEARTBEAT_PRODUCER_WALL_MS),
        );
    }
    std::fs::write(emu_config(dir), toml::to_string(&v).expect("serialize"))
        .expect("write the emulator's config");
    path
}

/// The left sensor ATI-style (base id [`PLAIN_ATI_BASE_ID`] on can3, 50 counts/N, 2000
/// counts/N·m), the right one Robotous-style at its defaults (200 Hz, command 0x64, replies
/// 0x01/0x02 on can7) with the emulated RFT's model name expected: the daemon and `clampd-emu`
/// read the same file, so the emulator speaks what the daemon expects.
fn set_plain_sensors(v: &mut toml::Table) {
    let sensors = v
        .get_mut("sensor")
        .and_then(toml::Value::as_array_mut)
        .expect("[[sensor]]");
    for s in sensors.iter_mut() {
        let t = s.as_table_mut().expect("[[sensor]] table");
        match t["arm"].as_str() {
            Some("left") => {
                t.insert("profile".into(), toml::Value::String("ati".into()));
                t.insert(
                    "base_id".into(),
                    toml::Value::Integer(i64::from(PLAIN_ATI_BASE_ID)),
                );
                t.insert("counts_per_force".into(), toml::Value::Float(50.0));
                t.insert("counts_per_torque".into(), toml::Value::Float(2000.0));
            }
            Some("right") => {
                t.insert("profile".into(), toml::Value::String("robotous".into()));
                t.insert(
                    "expected_model".into(),
                    toml::Value::String(ft_sensor::robotous::EMULATED_IDENTITY[0].into()),
                );
            }
            other => panic!("[[sensor]] arm {other:?}"),
        }
    }
}

/// The ATI-style sensor's base id with [`RigOptions::plain_sensors`].
pub const PLAIN_ATI_BASE_ID: u16 = 0x020;

/// The configuration [`write_config`] wrote for `clampd-emu` in `dir`: the daemon's, with the
/// heartbeat times in wall-clock ms.
pub fn emu_config(dir: &Path) -> PathBuf {
    dir.join("emu.toml")
}

/// The guest's heartbeat consumer timeout, wall clock (ms): a process of the TCG guest may not run
/// for 100 ms.
const HEARTBEAT_TIMEOUT_WALL_MS: i64 = 3000;
/// The guest's heartbeat producer time, wall clock (ms).
pub const HEARTBEAT_PRODUCER_WALL_MS: i64 = 500;
/// The drives' consumer time of the master heartbeat in the guest, wall clock (ms): the shipped
/// 200 ms of robot time at pace 0.02.
pub const DRIVE_CONSUMER_WALL_MS: i64 = 10_000;

/// `clampd ctl --socket S <args>`: (exit success, stdout, stderr).
pub fn ctl(clampd: &Path, socket: &Path, args: &[&str]) -> (bool, String, String) {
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

/// What the rig runs.
#[derive(Debug, Default, Clone)]
pub struct RigOptions {
    /// Scenario file for `clampd-emu` (its timeline starts at [`Rig::start_timeline`]).
    pub scenario: Option<PathBuf>,
    /// `--fault` specifications for `clampd-emu`.
    pub faults: Vec<String>,
    /// Enable the daemon's candump log (`<dir>/bus.log`).
    pub candump: bool,
    /// More `clampd-emu` arguments (e.g. `--watch-from 1.1`).
    pub emu_args: Vec<String>,
    /// Node ids of drives that are third-party devices: `vcan_tests/hil/cia402_drive.py`, a
    /// python-canopen LocalNode built from the joint's EDS (`[[joint]] device`), on the joint's
    /// bus, starting at the joint's true angle; the emulator's drive of that joint is silent
    /// (`clampd-emu --external-node`).
    pub python_drives: Vec<u8>,
    /// The F/T sensors on plain CAN: the left one ATI-style, the right one Robotous-style
    /// (`set_plain_sensors`), in both configurations.
    pub plain_sensors: bool,
    /// `controller.hqp.position_margin` of the daemon (rad), as a scenario's `[controller]
    /// position_margin` sets it in `clampd-sim`; `None`: the shipped value.
    pub hqp_position_margin: Option<f64>,
    /// Joints whose `[[joint]] device` is another description (joint name, file relative to the
    /// repository), in both configurations: the emulator then builds the drive model the file
    /// names (e.g. `config/devices/elmo-like-drive.eds`).
    pub devices: Vec<(String, String)>,
}

/// Reads the configuration file `path`, lets `edit` change it, writes it back.
fn patch_config(path: &Path, edit: impl FnOnce(&mut toml::Table)) {
    let text = std::fs::read_to_string(path).expect("the rig's configuration");
    let mut v: toml::Table = toml::from_str(&text).expect("it parses");
    edit(&mut v);
    std::fs::write(path, toml::to_string(&v).expect("serialize")).expect("write");
}

/// Sets the `device` of the joints in `devices` in the configuration file `path`.
fn set_devices(path: &Path, devices: &[(String, String)]) {
    patch_config(path, |v| {
        let joints = v
            .get_mut("joint")
            .and_then(toml::Value::as_array_mut)
            .expect("[[joint]]");
        for (name, file) in devices {
            let j = joints
                .iter_mut()
                .filter_map(toml::Value::as_table_mut)
                .find(|j| j.get("name").and_then(toml::Value::as_str) == Some(name))
                .unwrap_or_else(|| panic!("no joint {name}"));
            let abs = Path::new(REPO).join(file).display().to_string();
            j.insert("device".into(), toml::Value::String(abs));
        }
    });
}

/// A third-party drive process (`cia402_drive.py`): its stdout lines, killed on drop.
pub struct PyDrive {
    pub node: u8,
    pub joint: String,
    /// Its position at start (counts).
    pub start_counts: i32,
    pub lines: Arc<Mutex<Vec<String>>>,
    child: Child,
}

impl PyDrive {
    /// Its output lines so far.
    pub fn lines(&self) -> Vec<String> {
        self.lines.lock().map(|l| l.clone()).unwrap_or_default()
    }

    /// Waits until a line equals `want` (or starts with it, `prefix`); fails after `bound`.
    pub fn wait_line(&self, want: &str, prefix: bool, bound: Duration) -> String {
        let t0 = Instant::now();
        loop {
            if let Some(l) = self.lines().into_iter().find(|l| {
                if prefix {
                    l.starts_with(want)
                } else {
                    l == want
                }
            }) {
                return l;
            }
            assert!(
                t0.elapsed() < bound,
                "python drive {} (node {}) printed no `{want}` within {bound:?}: {:?}",
                self.joint,
                self.node,
                self.lines()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Drop for PyDrive {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts the third-party drives of `nodes` (see [`RigOptions::python_drives`]) at the joints'
/// true angles from the emulator's truth, and waits until each printed `ready`.
fn start_python_drives(config: &Path, truth: &Path, nodes: &[u8]) -> Vec<PyDrive> {
    if nodes.is_empty() {
        return Vec::new();
    }
    let cfg = clampd::config::Config::load(config).expect("the rig's configuration loads");
    // The truth file appears within 2 s of the emulator's start.
    let t0 = Instant::now();
    let q: Vec<f64> = loop {
        let v: Option<serde_json::Value> = std::fs::read_to_string(truth)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        if let Some(q) = v.as_ref().and_then(|v| v["joint_positions_rad"].as_array()) {
            break q.iter().filter_map(serde_json::Value::as_f64).collect();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no joint_positions_rad in the emulator's truth within 60 s"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let python = std::env::var("CLAMPD_HIL_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let script = format!("{}/hil/cia402_drive.py", env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    for &node in nodes {
        let jc = cfg
            .joint
            .iter()
            .find(|j| j.node == node)
            .unwrap_or_else(|| panic!("no joint has node id {node}"));
        let k = vcan_tests::sim::joint_index(&cfg, &jc.name)
            .unwrap_or_else(|| panic!("{} is not in the robot model", jc.name));
        let counts = jc
            .units()
            .rad_to_counts(&jc.name, q[k])
            .expect("the true angle in counts");
        let bus = cfg
            .bus
            .iter()
            .find(|b| b.name == jc.bus)
            .expect("the joint's bus");
        // The rig's configuration names vcanN already; a canN is mapped as clampd-emu --vcan does.
        let iface = if bus.interface.starts_with("vcan") {
            bus.interface.clone()
        } else {
            bus.interface.replacen("can", "vcan", 1)
        };
        let eds = jc.device.clone().expect("the joint names its EDS");
        let mut child = Command::new(&python)
            .arg(&script)
            .arg(&iface)
            .arg(node.to_string())
            .arg(&eds)
            .arg(counts.to_string())
            // Its commissioning, as a vendor's tool leaves it: the motor's rated current (the
            // daemon reads 0x6075 back and refuses a drive whose value differs: it did, with
            // the EDS default 3000 mA, before this was set).
            .arg(format!("6075:0={}", jc.rated_current_ma))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn cia402_drive.py");
        let stdout = child.stdout.take().expect("python stdout");
        let lines = Arc::new(Mutex::new(Vec::new()));
        {
            let lines = Arc::clone(&lines);
            let tag = format!("[py {}]", jc.name);
            std::thread::spawn(move || {
                for line in BufReader::new(stdout).lines() {
                    let Ok(line) = line else { break };
                    eprintln!("{tag} {line}");
                    if let Ok(mut l) = lines.lock() {
                        l.push(line);
                    }
                }
            });
        }
        let d = PyDrive {
            node,
            joint: jc.name.clone(),
            start_counts: counts,
            lines,
            child,
        };
        // Python's start-up (imports, the EDS) takes seconds in the guest.
        d.wait_line("ready", false, Duration::from_secs(180));
        out.push(d);
    }
    out
}

/// A controller command announced by `clampd-emu` and what `clampd ctl` answered.
#[derive(Debug, Clone)]
pub struct SentCommand {
    /// The announcement line.
    pub line: String,
    /// The ctl arguments sent (empty: no ctl command exists for it).
    pub args: Vec<String>,
    /// ctl succeeded.
    pub ok: bool,
    /// ctl's output.
    pub reply: String,
}

/// The running pair: `clampd-emu` and `clampd run` on vcan0..vcan7, in a temporary directory.
pub struct Rig {
    pub config: PathBuf,
    pub dir: PathBuf,
    pub socket: PathBuf,
    pub truth: PathBuf,
    pub candump: Option<PathBuf>,
    pub clampd: PathBuf,
    pub commands: Arc<Mutex<Vec<SentCommand>>>,
    pub emu_lines: Arc<Mutex<Vec<String>>>,
    pub started: Instant,
    // Field order: the daemon is stopped (dropped) before the emulator and the python drives.
    pub daemon: Proc,
    pub emu: Proc,
    pub python: Vec<PyDrive>,
}

/// Turns an announced controller command into `clampd ctl` arguments.
fn ctl_args(clampd: &Path, socket: &Path, words: &[&str]) -> Result<Vec<String>, String> {
    match words {
        ["clamp"] | ["release"] | ["hold"] => Ok(vec![words[0].to_string()]),
        ["tare_object"] => Ok(vec!["tare-object".to_string()]),
        ["expect_load", kg] => Ok(vec!["expect-load".to_string(), kg.to_string()]),
        ["set_squeeze", mode] => Ok(vec!["squeeze".to_string(), mode.to_string()]),
        ["move_object", dx, dy, dz] => {
            // The offset is relative to the desired pose: read it from the status.
            let (ok, out, err) = ctl(clampd, socket, &["status"]);
            if !ok {
                return Err(format!("status for move_object: {out} {err}"));
            }
            let s: serde_json::Value =
                serde_json::from_str(&out).map_err(|e| format!("status JSON: {e}"))?;
            let p = &s["object_pose_desired"]["position"];
            let mut args = vec!["move-object".to_string()];
            for (k, d) in [dx, dy, dz].iter().enumerate() {
                let base = p[k].as_f64().ok_or("object_pose_desired.position")?;
                let d: f64 = d.parse().map_err(|_| format!("offset {d}"))?;
                args.push(format!("{}", base + d));
            }
            Ok(args)
        }
        other => Err(format!(
            "`{}` has no clampd ctl command (ctl: clamp, release, hold, tare-object, squeeze, move-object)",
            other.join(" ")
        )),
    }
}

/// `clampd run` on the rig's configuration, at the HIL pace, with the rig's directory as its
/// state directory (as systemd's `StateDirectory=`), output to `log` (appended: a restarted
/// daemon's lines follow the old one's).
fn spawn_daemon(clampd: &Path, config: &Path, dir: &Path, log: &Path) -> Child {
    let log_file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .expect("clampd log");
    Command::new(clampd)
        .arg("run")
        .arg("--config")
        .arg(config)
        .arg("--pace")
        .arg(pace().to_string())
        .env("STATE_DIRECTORY", dir)
        .stdout(log_file.try_clone().expect("log fd"))
        .stderr(log_file)
        .spawn()
        .expect("spawn clampd")
}

impl Rig {
    /// Kills the daemon with `sig` (`-KILL`, `-TERM`) and starts a new one on the same buses and
    /// configuration, as systemd's `Restart=` does; returns the old one's exit status.
    pub fn restart_daemon(&mut self, sig: &str) -> ExitStatus {
        self.restart_daemon_after(sig, Duration::ZERO, |_| {})
    }

    /// As [`restart_daemon`](Self::restart_daemon), with `gap` of wall time between the exit and
    /// the new start, and `in_gap` called with the rig's directory (the daemon's state
    /// directory) before the new start: e.g. a power cut of the PC, which loses `/run` (the ctl
    /// socket) and maybe the state directory's `ft_bias.json`.
    pub fn restart_daemon_after(
        &mut self,
        sig: &str,
        gap: Duration,
        in_gap: impl FnOnce(&Path),
    ) -> ExitStatus {
        let status = self.daemon.signal_and_wait(sig, EXIT_DEADLINE);
        std::thread::sleep(gap);
        in_gap(&self.dir);
        eprintln!("clampd {sig}: {status}; starting a new clampd after {gap:?}");
        let child = spawn_daemon(&self.clampd, &self.config, &self.dir, &self.daemon.log);
        self.daemon.child = Some(child);
        status
    }

    /// Starts the emulator, waits for its `ready` line, starts the daemon and waits for `hold`
    /// with all 16 nodes operational.
    pub fn start(tag: &str, opts: &RigOptions) -> Rig {
        let started = Instant::now();
        let dir = std::env::temp_dir().join(format!("clampd-hil-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        let candump = opts.candump.then(|| dir.join("bus.log"));
        let config = write_config(&dir, candump.as_deref(), opts.plain_sensors);
        if !opts.devices.is_empty() {
            set_devices(&config, &opts.devices);
            set_devices(&emu_config(&dir), &opts.devices);
        }
        if let Some(m) = opts.hqp_position_margin {
            patch_config(&config, |v| {
                let hqp = v
                    .get_mut("controller")
                    .and_then(toml::Value::as_table_mut)
                    .and_then(|c| c.get_mut("hqp"))
                    .and_then(toml::Value::as_table_mut)
                    .expect("[controller.hqp]");
                hqp.insert("position_margin".into(), toml::Value::Float(m));
            });
        }
        let socket = dir.join("ctl.sock");
        let truth = dir.join("truth.json");
        let clampd = clampd_exe();

        // The emulated robot first: its devices boot and wait for the master.
        let emu_log = dir.join("emu.log");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_clampd-emu"));
        cmd.arg("--config")
            .arg(emu_config(&dir))
            .arg("--truth")
            .arg(&truth);
        if let Some(s) = &opts.scenario {
            cmd.arg("--scenario").arg(s).arg("--start-on-signal");
        }
        for f in &opts.faults {
            cmd.arg("--fault").arg(f);
        }
        for n in &opts.python_drives {
            cmd.arg("--external-node").arg(n.to_string());
        }
        if opts.scenario.is_none() && !opts.faults.is_empty() {
            cmd.arg("--start-on-signal");
        }
        cmd.args(&opts.emu_args);
        let mut emu_child = cmd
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
        let mut reader = BufReader::new(stdout);
        let mut line = String::new();
        reader.read_line(&mut line).expect("read clampd-emu stdout");
        assert!(
            line.starts_with(
                "clampd-emu: ready on vcan0 vcan1 vcan2 vcan3 vcan4 vcan5 vcan6 vcan7"
            ),
            "clampd-emu did not get ready: {line:?}; its log:\n{}",
            emu.log_text()
        );
        // The rest of stdout: timeline lines; controller commands go to the daemon at once.
        let commands = Arc::new(Mutex::new(Vec::new()));
        let emu_lines = Arc::new(Mutex::new(Vec::new()));
        {
            let (commands, emu_lines) = (Arc::clone(&commands), Arc::clone(&emu_lines));
            let (clampd, socket) = (clampd.clone(), socket.clone());
            std::thread::spawn(move || {
                for line in reader.lines() {
                    let Ok(line) = line else { break };
                    eprintln!("[emu] {line}");
                    if let Some(rest) = line.strip_prefix("clampd-emu: command ") {
                        // `at=<s> t=<s> <kind> [args]`
                        let words: Vec<&str> = rest.split_whitespace().skip(2).collect();
                        let sent = match ctl_args(&clampd, &socket, &words) {
                            Ok(args) => {
                                let a: Vec<&str> = args.iter().map(String::as_str).collect();
                                let (ok, out, err) = ctl(&clampd, &socket, &a);
                                SentCommand {
                                    line: line.clone(),
                                    args,
                                    ok: ok && out.trim() == "ok",
                                    reply: format!("{out}{err}"),
                                }
                            }
                            Err(e) => SentCommand {
                                line: line.clone(),
                                args: Vec::new(),
                                ok: false,
                                reply: e,
                            },
                        };
                        eprintln!(
                            "[ctl] {:?} -> ok {} {}",
                            sent.args,
                            sent.ok,
                            sent.reply.trim()
                        );
                        if let Ok(mut c) = commands.lock() {
                            c.push(sent);
                        }
                    }
                    if let Ok(mut l) = emu_lines.lock() {
                        l.push(line);
                    }
                }
            });
        }

        let python = start_python_drives(&config, &truth, &opts.python_drives);
        let daemon_log = dir.join("clampd.log");
        let daemon_child = spawn_daemon(&clampd, &config, &dir, &daemon_log);
        let mut rig = Rig {
            config,
            dir,
            socket,
            truth,
            candump,
            clampd,
            commands,
            emu_lines,
            started,
            daemon: Proc {
                name: "clampd",
                child: Some(daemon_child),
                log: daemon_log,
            },
            emu,
            python,
        };
        let s = rig.wait_state("hold", STARTUP_DEADLINE);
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
        eprintln!(
            "rig {tag}: hold {:.1} s after the start",
            rig.started.elapsed().as_secs_f64()
        );
        rig
    }

    /// `clampd ctl <args>` against this rig's daemon.
    pub fn ctl(&self, args: &[&str]) -> (bool, String, String) {
        ctl(&self.clampd, &self.socket, args)
    }

    /// `clampd ctl status`, parsed.
    pub fn status(&mut self) -> serde_json::Value {
        self.daemon.assert_running();
        let (ok, out, err) = self.ctl(&["status"]);
        assert!(ok, "clampd ctl status failed: {out} {err}");
        serde_json::from_str(&out).unwrap_or_else(|e| panic!("ctl status is not JSON ({e}): {out}"))
    }

    /// Polls `clampd ctl status` until its state is `want`; fails on `fault` (unless wanted), on
    /// the daemon's exit or at the deadline. Returns the last status.
    pub fn wait_state(&mut self, want: &str, deadline: Duration) -> serde_json::Value {
        self.wait_status(want, deadline, |s| s["state"] == want)
    }

    /// Polls the status until `done(status)`; fails on an unexpected `fault` state (one not
    /// named by `what`), on the daemon's exit or at the deadline.
    pub fn wait_status(
        &mut self,
        what: &str,
        deadline: Duration,
        done: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let t0 = Instant::now();
        loop {
            self.daemon.assert_running();
            let (ok, out, err) = self.ctl(&["status"]);
            let last = if ok {
                let s: serde_json::Value = serde_json::from_str(&out)
                    .unwrap_or_else(|e| panic!("ctl status is not JSON ({e}): {out}"));
                if done(&s) {
                    eprintln!(
                        "{what} after {:.1} s (cycle {}, state {})",
                        t0.elapsed().as_secs_f64(),
                        s["cycle"],
                        s["state"]
                    );
                    return s;
                }
                assert!(
                    s["state"] != "fault" || what.contains("fault"),
                    "the daemon latched a fault while waiting for {what}: {out}\nclampd log:\n{}",
                    self.daemon.log_text()
                );
                format!("state {}", s["state"])
            } else {
                err
            };
            assert!(
                t0.elapsed() < deadline,
                "no {what} within {deadline:?} (last: {last}); clampd log:\n{}",
                self.daemon.log_text()
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    /// Starts `clampd-emu`'s timeline (SIGUSR1) and waits for its acknowledgement.
    pub fn start_timeline(&mut self) {
        signal(self.emu.pid(), "-USR1");
        let t0 = Instant::now();
        while !self
            .emu_lines
            .lock()
            .expect("lines")
            .iter()
            .any(|l| l.starts_with("clampd-emu: timeline started"))
        {
            self.emu.assert_running();
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "clampd-emu did not start its timeline; its log:\n{}",
                self.emu.log_text()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// The latest truth file (rewritten by `clampd-emu` every 2 s of wall time).
    pub fn truth_now(&self) -> serde_json::Value {
        let t0 = Instant::now();
        loop {
            if let Ok(text) = std::fs::read_to_string(&self.truth)
                && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text)
            {
                return v;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "no truth file {} from clampd-emu",
                self.truth.display()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Waits until the emulator's timeline has reached `t` simulated seconds (truth file); fails
    /// on the daemon's exit or after `bound`.
    pub fn wait_timeline(&mut self, t: f64, bound: Duration) -> serde_json::Value {
        let t0 = Instant::now();
        loop {
            self.daemon.assert_running();
            self.emu.assert_running();
            let truth = self.truth_now();
            if truth["timeline_s"].as_f64().is_some_and(|x| x >= t) {
                eprintln!(
                    "timeline {t} s reached after {:.1} s",
                    t0.elapsed().as_secs_f64()
                );
                return truth;
            }
            assert!(
                t0.elapsed() < bound,
                "the timeline did not reach {t} s within {bound:?} (truth: {truth})"
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    /// Every announced controller command went through `clampd ctl` with `ok`.
    pub fn assert_commands_accepted(&self, expected: usize) {
        let c = self.commands.lock().expect("commands");
        assert_eq!(
            c.len(),
            expected,
            "controller commands announced by clampd-emu: {c:?}"
        );
        for s in c.iter() {
            assert!(s.ok, "controller command not accepted: {s:?}");
        }
    }

    /// SIGTERM to the daemon (must exit 0 within the bound), then to the emulator; its truth.
    pub fn stop(&mut self) -> serde_json::Value {
        // For the record: how the wall clock treated the loop in this run.
        let (ok, out, _) = self.ctl(&["status"]);
        if ok && let Ok(s) = serde_json::from_str::<serde_json::Value>(&out) {
            let missing: u64 = s["nodes"]
                .as_array()
                .map(|n| n.iter().filter_map(|x| x["pdo_missing"].as_u64()).sum())
                .unwrap_or(0);
            eprintln!(
                "loop at the end: {}; TPDOs missing in their cycle (all nodes): {missing}; frames_rejected {}, bus_events {}",
                s["loop"], s["frames_rejected"], s["bus_events"]
            );
        }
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
        eprintln!(
            "rig: stopped {:.1} s after the start",
            self.started.elapsed().as_secs_f64()
        );
        truth
    }

    /// Both pads press on the box (truth): normal force above [`CONTACT_N`], contact points.
    pub fn assert_pads_press(truth: &serde_json::Value, when: &str) {
        for side in 0..2 {
            let n = truth["normal_force_n"][side]
                .as_f64()
                .expect("normal force");
            assert!(
                n > CONTACT_N,
                "{when}: pad {side} does not press on the box: normal force {n} N; truth {truth}"
            );
            let pts = truth["active_points"][side]
                .as_u64()
                .expect("active points");
            assert!(pts > 0, "{when}: pad {side} has no contact points: {truth}");
        }
    }

    /// Slip of the box relative to each pad accumulated since `reference` (truth), the larger (m).
    pub fn slip_since(truth: &serde_json::Value, reference: &serde_json::Value) -> f64 {
        (0..2)
            .map(|i| {
                truth["slip_distance_m"][i].as_f64().expect("slip")
                    - reference["slip_distance_m"][i].as_f64().expect("slip")
            })
            .fold(0.0, f64::max)
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        if self.daemon.child.is_none() && self.emu.child.is_none() && !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}
