//! The daemon's configuration file (`/etc/clampd/clampd.toml`): serde structs with documented
//! defaults and start-up validation whose errors name the key and the bad value.
//!
//! Loading is two steps: [`Config::from_toml_str`] parses (unknown keys are rejected with the key's
//! name and line, thanks to `deny_unknown_fields`), then [`Config::validate`] checks every value and
//! returns *all* the problems, each naming its key (`joint[3].gear_ratio`) and the bad value.
//! [`Config::load`] does both; nothing that fails either step reaches the real-time loop.
//!
//! Every field has a default (`#[serde(default)]`): an empty file is the default topology of
//! `docs/CONVENTIONS.md` (8 buses at 1 Mbit/s, 14 drives, 2 F/T sensors, 1 kHz).

mod controller;
mod topology;

pub use controller::{ControllerConfig, LiveGains, restart_only_changes};
pub use topology::{
    Arm, BUS_LOAD_BUDGET, BusConfig, DEFAULT_IDENTITY_TIMEOUT_MS, IdentityCheck, JOINT_NAMES,
    JointConfig, NodeRef, SensorConfig, SensorKeyError, SensorProfile, default_buses,
    default_joints, default_sensors, topology,
};

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// The default location of the configuration file.
pub const DEFAULT_CONFIG_PATH: &str = "/etc/clampd/clampd.toml";

/// One problem found by [`Config::validate`]: the key, the value it had and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigIssue {
    /// The key, in TOML path notation with array indices: `joint[3].gear_ratio`.
    pub key: String,
    /// The offending value as written (or as parsed).
    pub value: String,
    /// What is wrong and what is allowed.
    pub reason: String,
}

impl fmt::Display for ConfigIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {}: {}", self.key, self.value, self.reason)
    }
}

/// Why a configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read configuration file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML for this schema (syntax error, wrong type, unknown key). The
    /// message from the TOML parser names the key and the line and column.
    #[error("cannot parse configuration file {path}: {message}")]
    Parse {
        /// The file (or `<string>` when parsed from memory).
        path: PathBuf,
        /// The parser's message, with line, column and key.
        message: String,
    },
    /// The file parsed but some values are invalid; every issue is listed.
    #[error("invalid configuration {path}: {}", join_issues(issues))]
    Invalid {
        /// The file (or `<string>`).
        path: PathBuf,
        /// Every problem found, in file order.
        issues: Vec<ConfigIssue>,
    },
}

fn join_issues(issues: &[ConfigIssue]) -> String {
    issues
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

impl ConfigError {
    /// The issues of an [`ConfigError::Invalid`] error (empty for the other kinds).
    pub fn issues(&self) -> &[ConfigIssue] {
        match self {
            ConfigError::Invalid { issues, .. } => issues,
            _ => &[],
        }
    }
}

/// Collects validation issues.
#[derive(Debug, Default)]
pub(crate) struct Issues(pub(crate) Vec<ConfigIssue>);

impl Issues {
    pub(crate) fn push(
        &mut self,
        key: impl Into<String>,
        value: impl fmt::Display,
        reason: impl Into<String>,
    ) {
        self.0.push(ConfigIssue {
            key: truncate(&key.into(), MAX_QUOTED_BYTES),
            value: truncate(&value.to_string(), MAX_QUOTED_BYTES),
            reason: truncate(&reason.into(), MAX_MESSAGE_BYTES),
        });
    }

    /// A finite number `lo < v <= hi` (`unit` for the message).
    pub(crate) fn range(&mut self, key: impl Into<String>, v: f64, lo: f64, hi: f64, unit: &str) {
        if !(v.is_finite() && v > lo && v <= hi) {
            let shown = control::error::short_number(v);
            self.push(
                key,
                shown,
                format!("must be a finite number > {lo} and <= {hi} {unit}")
                    .trim_end()
                    .to_owned(),
            );
        }
    }

    /// A finite number strictly greater than zero.
    pub(crate) fn positive(&mut self, key: impl Into<String>, v: f64) {
        if !(v.is_finite() && v > 0.0) {
            self.push(key, v, "must be a finite number > 0");
        }
    }
}

/// Largest configuration file read, bytes (the commented example is 14 KB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Longest value (or key) an error quotes, bytes; longer ones are cut with a marker that says
/// how long they were, so a 50 MB junk line yields a short message.
pub const MAX_QUOTED_BYTES: usize = 200;

/// Longest parser message kept, bytes (it quotes the offending line).
pub const MAX_MESSAGE_BYTES: usize = 1000;

/// `text`, cut at a character boundary to at most `max` bytes plus a marker naming the full
/// length.
pub fn truncate(text: &str, max: usize) -> String {
    if text.len() <= max {
        return text.to_owned();
    }
    let mut end = max;
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}… [truncated, {} bytes in all]", &text[..end], text.len())
}

/// Reads a text file of at most `limit` bytes; refuses anything but a regular file (a device
/// such as `/dev/zero`, a FIFO, a directory) before opening it. `what` names the file's role in
/// the message.
pub fn read_bounded(path: &Path, limit: u64, what: &str) -> std::io::Result<String> {
    use std::io::Read;
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(std::io::Error::other(format!(
            "not a regular file (a {what} must be one)"
        )));
    }
    let too_big =
        || std::io::Error::other(format!("larger than the {limit} bytes a {what} may have"));
    if meta.len() > limit {
        return Err(too_big());
    }
    let mut text = String::new();
    std::fs::File::open(path)?
        .take(limit + 1)
        .read_to_string(&mut text)?;
    if text.len() as u64 > limit {
        return Err(too_big());
    }
    Ok(text)
}

/// A parser message, each line and the whole bounded (the TOML parser quotes the bad line).
fn bounded_message(message: &str) -> String {
    let lines: Vec<String> = message
        .trim_end()
        .lines()
        .map(|l| truncate(l, MAX_QUOTED_BYTES))
        .collect();
    truncate(&lines.join("\n"), MAX_MESSAGE_BYTES)
}

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Robot description. Default `/etc/clampd/robot/dual_arm.urdf`.
    pub urdf: PathBuf,
    /// Control cycle rate in Hz (SYNC rate). Default 1000. Allowed 1..=4000.
    pub cycle_rate_hz: f64,
    /// Real-time thread settings.
    pub rt: RtConfig,
    /// The CAN buses (`[[bus]]`). Default `can0`..`can7` at 1 Mbit/s.
    pub bus: Vec<BusConfig>,
    /// The 14 joint drives (`[[joint]]`), each a CiA 402 node on a bus.
    pub joint: Vec<JointConfig>,
    /// The two wrist F/T sensors (`[[sensor]]`).
    pub sensor: Vec<SensorConfig>,
    /// Fault thresholds.
    pub faults: FaultConfig,
    /// Operator socket.
    pub ctl: CtlConfig,
    /// Telemetry recording.
    pub telemetry: TelemetryConfig,
    /// Logging.
    pub logging: LoggingConfig,
    /// The controller: `control::ControllerConfig` (gains, limits, friction, pad sizes, solver
    /// settings; see `docs/controller.md`). `[controller.internal_force]`,
    /// `[controller.object_admittance]` and `[controller.internal_admittance]` gains reload live.
    pub controller: ControllerConfig,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            urdf: PathBuf::from("/etc/clampd/robot/dual_arm.urdf"),
            cycle_rate_hz: 1000.0,
            rt: RtConfig::default(),
            bus: default_buses(),
            joint: default_joints(),
            sensor: default_sensors(),
            faults: FaultConfig::default(),
            ctl: CtlConfig::default(),
            telemetry: TelemetryConfig::default(),
            logging: LoggingConfig::default(),
            controller: ControllerConfig::default(),
        }
    }
}

/// Real-time thread settings (`[rt]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtConfig {
    /// SCHED_FIFO priority of the cyclic thread, 1..=99. Default 80. If the process may not use
    /// SCHED_FIFO the daemon warns once and runs with normal scheduling.
    pub priority: i32,
    /// CPU the cyclic thread is pinned to. Default none (no pinning). Ideally an isolated core.
    pub cpu: Option<usize>,
    /// Lock all memory (`mlockall(MCL_CURRENT | MCL_FUTURE)`) before the loop starts. Default true.
    pub mlockall: bool,
    /// When, as a fraction of the period after the cycle start, the targets must have been sent
    /// (the `deadline` passed to the engine). Default 0.8. Allowed (0, 1].
    pub deadline_fraction: f64,
    /// Capacity of the event queue from the real-time thread (events; a full queue drops and
    /// counts). Default 1024.
    pub event_queue: usize,
    /// Capacity of the operator command queue. Default 64.
    pub command_queue: usize,
    /// How long shutdown may take (hold, safe stop, flush) before the daemon gives up and exits
    /// with an error, in seconds. Default 5.
    pub shutdown_timeout_s: f64,
}

impl Default for RtConfig {
    fn default() -> Self {
        RtConfig {
            priority: 80,
            cpu: None,
            mlockall: true,
            deadline_fraction: 0.8,
            event_queue: 1024,
            command_queue: 64,
            shutdown_timeout_s: 5.0,
        }
    }
}

/// Fault thresholds (`[faults]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultConfig {
    /// The master's heartbeat consumer timeout per node in ms: a node whose heartbeat is missing
    /// this long is reported lost (the master's own bookkeeping; nothing is written to the
    /// nodes). Default 100 (3 × a 30 ms producer time plus margin). Allowed 1..=65535. Divided
    /// by `clampd run --pace`.
    pub heartbeat_timeout_ms: u32,
    /// Heartbeat producer time the drives are set to, in ms (0x1017). Default 30. Must be less than
    /// the timeout. Divided by `clampd run --pace` (the written 0x1017 saturates at 65 535 ms).
    pub heartbeat_producer_ms: u32,
    /// Consecutive cycles without a node's TPDO before it counts as missing (a fault), "k".
    /// Default 3. Allowed 1..=1000.
    pub pdo_missing_cycles: u32,
    /// Consecutive cycles without a fresh F/T sample before the sensor counts as stale. Default 5.
    pub ft_stale_cycles: u32,
    /// Margin inside a joint's position limits where a near-limit event is raised, in rad.
    /// Default 0.05. Allowed [0, 0.5].
    pub joint_limit_margin_rad: f64,
    /// SDO response timeout at start-up (probe and set-up of each node), in ms. Default 100.
    /// Allowed 10..=10000. Divided by `clampd run --pace`.
    pub sdo_timeout_ms: u32,
    /// Time a node may take to send its boot-up after NMT reset communication, or to report
    /// Operational after NMT start, in ms. Default 2000. Allowed 100..=120000. Divided by
    /// `clampd run --pace`.
    pub boot_timeout_ms: u32,
    /// Bring-up attempts per node (default 3, allowed 1..=10): a node that does not boot up,
    /// does not report Operational, or does not answer its SDO set-up within the timeouts gets
    /// NMT reset communication and its set-up again, up to this many times in all. Never a drive
    /// found holding an object (it is adopted, not reset); never after an SDO abort.
    pub boot_attempts: u32,
    /// The master's own CANopen node id: its heartbeat is COB-ID 0x700 + this id on every bus.
    /// Default 127. Allowed 1..=127, used by no joint or sensor on any bus.
    pub master_node_id: u8,
    /// Period of the master's heartbeat (state Operational), in ms. Default 20. Allowed
    /// 0..=10000; 0 sends none (then `drive_heartbeat_consumer_ms` must be 0). Divided by
    /// `clampd run --pace`.
    pub master_heartbeat_ms: u32,
    /// Heartbeat consumer time written to every drive (0x1016:01 = `master_node_id` << 16 | this),
    /// in ms: a drive in Operation enabled that hears no master heartbeat this long (the daemon
    /// died, the PC lost power) performs `abort_connection_option`. Default 200. Allowed
    /// 0..=65535 and above `master_heartbeat_ms`; 0 writes none of 0x1016, 0x6007, 0x605A.
    /// Divided by `clampd run --pace`.
    pub drive_heartbeat_consumer_ms: u32,
    /// Abort connection option code written to every drive (0x6007, CiA 402-2): 3 (default) =
    /// quick stop, 0 = no action (the drive tracks its last target unwatched). 1 (fault) and 2
    /// (disable voltage) are refused: both take the torque off and open the grip.
    pub abort_connection_option: i16,
    /// Quick stop option code written to every drive (0x605A, CiA 402-2), used by the reaction
    /// above and by the safe stop: 5..=8 slow down (slow-down ramp, quick-stop ramp, current
    /// limit, voltage limit) and stay in Quick stop active, holding position with the power
    /// stage on. Default 6. 0..=4 (those end in Switch on disabled, power off) are refused.
    pub quick_stop_option: i16,
}

impl Default for FaultConfig {
    fn default() -> Self {
        FaultConfig {
            heartbeat_timeout_ms: 100,
            heartbeat_producer_ms: 30,
            pdo_missing_cycles: 3,
            ft_stale_cycles: 5,
            joint_limit_margin_rad: 0.05,
            sdo_timeout_ms: 100,
            boot_timeout_ms: 2000,
            boot_attempts: 3,
            master_node_id: 127,
            master_heartbeat_ms: 20,
            drive_heartbeat_consumer_ms: 200,
            abort_connection_option: 3,
            quick_stop_option: 6,
        }
    }
}

/// The operator socket (`[ctl]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CtlConfig {
    /// Path of the Unix domain socket. Default `/run/clampd/ctl.sock`.
    pub socket: PathBuf,
    /// Group that may use the socket (owner group of the socket file, and checked against the
    /// peer's credentials). Default `clampd`.
    pub group: String,
    /// File mode of the socket, octal in TOML (`0o660`). Default `0o660`. Must not grant anything
    /// to "other" (the group check is the access control).
    pub mode: u32,
    /// Largest object translation one `move-object` request may ask for, relative to the current
    /// desired pose, in m. Default 0.05.
    pub max_move_m: f64,
    /// Largest object rotation one `move-object` request may ask for, per axis, in rad.
    /// Default 0.2.
    pub max_move_rad: f64,
    /// Largest request line in bytes; longer requests are refused. Default 4096.
    pub max_request_bytes: usize,
    /// Connections served at once, the slot kept for a local admin included; more get `busy`.
    /// Default 16. Allowed 2..=256.
    pub max_connections: usize,
    /// Connections of one user (uid) in the shared slots. Default 8. Allowed
    /// 1..=`max_connections` − 1.
    pub max_per_uid: usize,
    /// Connections of one process (pid) in the shared slots. Default 4. Allowed
    /// 1..=`max_per_uid`.
    pub max_per_pid: usize,
    /// A connection with no request under way is closed after this, s. Default 5. Allowed
    /// [0.1, 3600].
    pub idle_timeout_s: f64,
    /// A started request line must end within this, s, else `timeout` and the connection is
    /// closed. Default 1. Allowed [0.05, 60], at most `idle_timeout_s`.
    pub request_timeout_s: f64,
    /// How long a refused or closing connection's input is drained so its `busy` reply arrives,
    /// ms. Default 500. Allowed 10..=10000.
    pub linger_ms: u32,
}

impl Default for CtlConfig {
    fn default() -> Self {
        CtlConfig {
            socket: PathBuf::from("/run/clampd/ctl.sock"),
            group: "clampd".to_owned(),
            mode: 0o660,
            max_move_m: 0.05,
            max_move_rad: 0.2,
            max_request_bytes: 4096,
            max_connections: 16,
            max_per_uid: 8,
            max_per_pid: 4,
            idle_timeout_s: 5.0,
            request_timeout_s: 1.0,
            linger_ms: 500,
        }
    }
}

/// Telemetry recording (`[telemetry]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TelemetryConfig {
    /// Directory of the telemetry files. Default `/var/lib/clampd/telemetry`.
    pub dir: PathBuf,
    /// Size bound of one file in bytes before it rotates. Default 256 MiB.
    pub max_file_bytes: u64,
    /// Number of files kept; the oldest is removed. Default 8.
    pub max_files: u32,
    /// Capacity of the row queue from the real-time thread. Default 4096 (4 s at 1 kHz).
    pub queue_rows: usize,
    /// Start recording when the daemon starts. Default false.
    pub record_on_start: bool,
    /// File format of the recordings: `"mcap"` (Foxglove Studio, PlotJuggler; JSON-schema
    /// channels, LZ4 chunks) or `"csv"` (a text export with a `.meta.json` sidecar). Default
    /// `"mcap"`.
    pub format: crate::telemetry::FileFormat,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        TelemetryConfig {
            dir: PathBuf::from("/var/lib/clampd/telemetry"),
            max_file_bytes: 256 * 1024 * 1024,
            max_files: 8,
            queue_rows: 4096,
            record_on_start: false,
            format: crate::telemetry::FileFormat::Mcap,
        }
    }
}

/// Logging (`[logging]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoggingConfig {
    /// `tracing` filter: a level (`error`, `warn`, `info`, `debug`, `trace`) or an `EnvFilter`
    /// directive list (`info,clampd=debug`). Default `info`. `RUST_LOG` overrides it.
    pub level: String,
    /// Optional candump-format log of all bus traffic (`(sec.usec) iface ID#DATA`). Default none.
    pub candump: Option<PathBuf>,
    /// Capacity of the frame queue to the candump writer. Default 65536 (frames; a full queue
    /// drops and counts).
    pub candump_queue: usize,
    /// The candump log is rotated when it would grow past this size: `bus.log` → `bus.log.1` → …
    /// Default 104857600 (100 MiB), 4096..=2^40 bytes.
    pub candump_max_file_bytes: u64,
    /// Files kept by the rotation, the current one included (`bus.log`, `bus.log.1` …
    /// `bus.log.<n-1>`); the oldest is deleted. Default 10, 1..=1000.
    pub candump_max_files: u32,
    /// Seconds of bus traffic kept in memory (on the candump thread) and written to a file in
    /// `candump_ring_dir` when a fault is logged. 0 (default): off. 0..=60.
    pub candump_ring_s: f64,
    /// Where fault dumps of the ring go (`candump-<UTC date>_<time>-<fault>.log`). Required when
    /// `candump_ring_s` > 0. Default none.
    pub candump_ring_dir: Option<PathBuf>,
    /// Fault dumps kept in `candump_ring_dir`; the oldest are deleted. Default 20, 1..=1000.
    pub candump_ring_dumps: u32,
    /// Interval of the periodic health line in seconds. Default 10.
    pub health_interval_s: f64,
}

impl Default for LoggingConfig {
    fn default() -> Self {
        LoggingConfig {
            level: "info".to_owned(),
            candump: None,
            candump_queue: 65536,
            candump_max_file_bytes: 100 * 1024 * 1024,
            candump_max_files: 10,
            candump_ring_s: 0.0,
            candump_ring_dir: None,
            candump_ring_dumps: 20,
            health_interval_s: 10.0,
        }
    }
}

/// The log levels accepted on their own in `logging.level`.
const LEVELS: [&str; 6] = ["off", "error", "warn", "info", "debug", "trace"];

/// Checks a `logging.level`: a comma-separated list of directives, each a level (`info`) or
/// `target=level` (`clampd::rt=debug`), every level one of [`LEVELS`]. `tracing`'s own filter
/// syntax also takes a bare word as a *target* enabled at every level, so a misspelt level
/// (`inof`) is a valid filter that silences every log line, faults included: refused here.
fn check_log_filter(filter: &str) -> Result<(), String> {
    let levels = "one of off, error, warn, info, debug, trace";
    if filter.trim().is_empty() {
        return Err(format!(
            "must be a level ({levels}) or target=level directives"
        ));
    }
    for d in filter.split(',') {
        let d = d.trim();
        let (target, level) = match d.split_once('=') {
            Some((t, l)) => (Some(t.trim()), l.trim()),
            None => (None, d),
        };
        if let Some(t) = target
            && (t.is_empty()
                || !t.split("::").all(|part| {
                    !part.is_empty() && part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                }))
        {
            return Err(format!(
                "directive {d:?}: the target must be a module path (clampd::rt)"
            ));
        }
        if !LEVELS.contains(&level.to_ascii_lowercase().as_str()) {
            return Err(format!(
                "directive {d:?}: {level:?} is not a level ({levels})"
            ));
        }
    }
    tracing_subscriber::EnvFilter::try_new(filter)
        .map(|_| ())
        .map_err(|e| format!("not a tracing filter: {e}"))
}

/// The CAN bitrates accepted (the CiA 301 bit timing table).
pub const BITRATES: [u32; 8] = [
    10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
];

impl Config {
    /// Parses a configuration from TOML text (no validation). `path` is only used in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Config, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            message: bounded_message(&e.to_string()),
        })
    }

    /// Reads, parses and validates the file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text =
            read_bounded(path, MAX_CONFIG_BYTES, "configuration file").map_err(|source| {
                ConfigError::Io {
                    path: path.to_owned(),
                    source,
                }
            })?;
        let mut config = Config::from_toml_str(&text, path)?;
        config.resolve_relative_to(path.parent().unwrap_or(Path::new("")));
        config.validate().map_err(|issues| ConfigError::Invalid {
            path: path.to_owned(),
            issues,
        })?;
        Ok(config)
    }

    /// Makes the paths that are relative to the configuration file (`[[joint]] device`)
    /// relative to `dir`, the file's directory ([`load`](Self::load) does this).
    pub fn resolve_relative_to(&mut self, dir: &Path) {
        for j in &mut self.joint {
            if let Some(d) = j.device.as_mut()
                && d.is_relative()
            {
                *d = dir.join(&*d);
            }
        }
    }

    /// Parses and validates TOML text (`path` is only used in errors).
    pub fn parse_and_validate(text: &str, path: &Path) -> Result<Config, ConfigError> {
        let config = Config::from_toml_str(text, path)?;
        config.validate().map_err(|issues| ConfigError::Invalid {
            path: path.to_owned(),
            issues,
        })?;
        Ok(config)
    }

    /// Checks every value; returns all issues found (empty `Err` never happens).
    pub fn validate(&self) -> Result<(), Vec<ConfigIssue>> {
        let mut is = Issues::default();
        if self.urdf.as_os_str().is_empty() {
            is.push("urdf", "\"\"", "must name the robot's URDF file");
        }
        if !(self.cycle_rate_hz.is_finite() && (1.0..=4000.0).contains(&self.cycle_rate_hz)) {
            is.push(
                "cycle_rate_hz",
                self.cycle_rate_hz,
                "must be in 1..=4000 Hz",
            );
        }
        self.validate_rt(&mut is);
        let before = is.0.len();
        topology::validate(self, &mut is);
        if is.0.len() == before {
            topology::validate_bus_load(self, &mut is);
        }
        self.validate_faults(&mut is);
        self.validate_ctl(&mut is);
        self.validate_telemetry(&mut is);
        self.validate_logging(&mut is);
        controller::validate_into(&self.controller, &mut is);
        if self.controller.rate_hz != self.cycle_rate_hz {
            is.push(
                "controller.rate_hz",
                self.controller.rate_hz,
                format!("must equal cycle_rate_hz = {}", self.cycle_rate_hz),
            );
        }
        if is.0.is_empty() { Ok(()) } else { Err(is.0) }
    }

    fn validate_rt(&self, is: &mut Issues) {
        let rt = &self.rt;
        if !(1..=99).contains(&rt.priority) {
            is.push(
                "rt.priority",
                rt.priority,
                "SCHED_FIFO priority must be in 1..=99",
            );
        }
        if let Some(cpu) = rt.cpu
            && cpu >= libc_cpu_setsize()
        {
            is.push(
                "rt.cpu",
                cpu,
                format!("must be a CPU index below {}", libc_cpu_setsize()),
            );
        }
        if !(rt.deadline_fraction.is_finite()
            && rt.deadline_fraction > 0.0
            && rt.deadline_fraction <= 1.0)
        {
            is.push(
                "rt.deadline_fraction",
                rt.deadline_fraction,
                "must be in (0, 1] (fraction of the period)",
            );
        }
        if !(16..=1 << 20).contains(&rt.event_queue) {
            is.push("rt.event_queue", rt.event_queue, "must be in 16..=1048576");
        }
        if !(1..=4096).contains(&rt.command_queue) {
            is.push("rt.command_queue", rt.command_queue, "must be in 1..=4096");
        }
        if !(rt.shutdown_timeout_s.is_finite() && (0.1..=60.0).contains(&rt.shutdown_timeout_s)) {
            is.push(
                "rt.shutdown_timeout_s",
                rt.shutdown_timeout_s,
                "must be in 0.1..=60 s",
            );
        }
    }

    fn validate_faults(&self, is: &mut Issues) {
        let f = &self.faults;
        if !(1..=65535).contains(&f.heartbeat_timeout_ms) {
            is.push(
                "faults.heartbeat_timeout_ms",
                f.heartbeat_timeout_ms,
                "must be in 1..=65535 ms (0x1016 is 16 bits)",
            );
        }
        if f.heartbeat_producer_ms == 0 || f.heartbeat_producer_ms >= f.heartbeat_timeout_ms {
            is.push(
                "faults.heartbeat_producer_ms",
                f.heartbeat_producer_ms,
                format!(
                    "must be > 0 and below faults.heartbeat_timeout_ms = {}",
                    f.heartbeat_timeout_ms
                ),
            );
        }
        if !(1..=1000).contains(&f.pdo_missing_cycles) {
            is.push(
                "faults.pdo_missing_cycles",
                f.pdo_missing_cycles,
                "must be in 1..=1000 cycles",
            );
        }
        if !(1..=1000).contains(&f.ft_stale_cycles) {
            is.push(
                "faults.ft_stale_cycles",
                f.ft_stale_cycles,
                "must be in 1..=1000 cycles",
            );
        }
        let period_s = 1.0 / self.cycle_rate_hz;
        for (key, cycles) in [
            ("faults.pdo_missing_cycles", f.pdo_missing_cycles),
            ("faults.ft_stale_cycles", f.ft_stale_cycles),
        ] {
            let t = f64::from(cycles) * period_s;
            if t.is_finite() && t > control::config::MAX_FAULT_TOLERANCE_S {
                is.push(
                    key,
                    cycles,
                    format!(
                        "is {t} s at cycle_rate_hz = {}: a fault must be noticed within {} s",
                        self.cycle_rate_hz,
                        control::config::MAX_FAULT_TOLERANCE_S
                    ),
                );
            }
        }
        if !(10..=10_000).contains(&f.sdo_timeout_ms) {
            is.push(
                "faults.sdo_timeout_ms",
                f.sdo_timeout_ms,
                "must be in 10..=10000 ms",
            );
        }
        if !(100..=120_000).contains(&f.boot_timeout_ms) {
            is.push(
                "faults.boot_timeout_ms",
                f.boot_timeout_ms,
                "must be in 100..=120000 ms",
            );
        }
        if !(1..=10).contains(&f.boot_attempts) {
            is.push("faults.boot_attempts", f.boot_attempts, "must be in 1..=10");
        }
        self.validate_losing_the_pc(is);
        if !(f.joint_limit_margin_rad.is_finite()
            && (0.0..=0.5).contains(&f.joint_limit_margin_rad))
        {
            is.push(
                "faults.joint_limit_margin_rad",
                f.joint_limit_margin_rad,
                "must be in [0, 0.5] rad",
            );
        }
    }

    /// The master heartbeat and the drives' reaction to losing it (`faults.master_*`,
    /// `drive_heartbeat_consumer_ms`, `abort_connection_option`, `quick_stop_option`).
    fn validate_losing_the_pc(&self, is: &mut Issues) {
        let f = &self.faults;
        if !(1..=127).contains(&f.master_node_id) {
            is.push(
                "faults.master_node_id",
                f.master_node_id,
                "CANopen node ids are 1..=127",
            );
        } else {
            topology::validate_master_node(self, is);
        }
        if f.master_heartbeat_ms > 10_000 {
            is.push(
                "faults.master_heartbeat_ms",
                f.master_heartbeat_ms,
                "must be in 0..=10000 ms (0: no master heartbeat)",
            );
        }
        let consumer = f.drive_heartbeat_consumer_ms;
        if consumer > 65_535 {
            is.push(
                "faults.drive_heartbeat_consumer_ms",
                consumer,
                "must be in 0..=65535 ms (0x1016:01 holds the time in 16 bits)",
            );
        } else if consumer > 0 && f.master_heartbeat_ms == 0 {
            is.push(
                "faults.drive_heartbeat_consumer_ms",
                consumer,
                "needs a master heartbeat: with faults.master_heartbeat_ms = 0 none is sent, the drives' consumers never start and a lost PC goes unnoticed (set both to 0 to configure no consumer)",
            );
        } else if consumer > 0 && consumer <= f.master_heartbeat_ms {
            is.push(
                "faults.drive_heartbeat_consumer_ms",
                consumer,
                format!(
                    "must be above faults.master_heartbeat_ms = {} (a drive would miss a heartbeat that is on time)",
                    f.master_heartbeat_ms
                ),
            );
        }
        match f.abort_connection_option {
            0 | 3 => {}
            1 | 2 => is.push(
                "faults.abort_connection_option",
                f.abort_connection_option,
                "1 (fault) and 2 (disable voltage) take the drives' torque off when the PC is lost, which opens the grip: use 3 (quick stop, holding) or 0 (no action)",
            ),
            _ => is.push(
                "faults.abort_connection_option",
                f.abort_connection_option,
                "must be a CiA 402-2 abort connection option code: 3 (quick stop) or 0 (no action)",
            ),
        }
        match f.quick_stop_option {
            5..=8 => {}
            0..=4 => is.push(
                "faults.quick_stop_option",
                f.quick_stop_option,
                "0..=4 end the quick stop in Switch on disabled (power stage off), which opens the grip: use 5..=8 (stay in Quick stop active, holding; 6 = quick-stop ramp)",
            ),
            _ => is.push(
                "faults.quick_stop_option",
                f.quick_stop_option,
                "must be a CiA 402-2 quick stop option code in 5..=8 (stay in Quick stop active)",
            ),
        }
    }

    fn validate_ctl(&self, is: &mut Issues) {
        let c = &self.ctl;
        if !c.socket.is_absolute() {
            is.push("ctl.socket", c.socket.display(), "must be an absolute path");
        }
        // sun_path is 108 bytes including the terminating NUL.
        if c.socket.as_os_str().len() > 107 {
            is.push(
                "ctl.socket",
                c.socket.display(),
                "is longer than the 107 bytes a Unix socket path may have",
            );
        }
        if c.group.is_empty() || c.group.contains([':', '/', ' ', '\n']) {
            is.push(
                "ctl.group",
                format!("{:?}", c.group),
                "must be a group name",
            );
        }
        if c.mode > 0o777 {
            is.push(
                "ctl.mode",
                format!("{:#o}", c.mode),
                "must be a file mode <= 0o777",
            );
        } else if c.mode & 0o007 != 0 {
            is.push(
                "ctl.mode",
                format!("{:#o}", c.mode),
                "must not grant access to other users (only the group may connect)",
            );
        } else if c.mode & 0o060 != 0o060 {
            is.push(
                "ctl.mode",
                format!("{:#o}", c.mode),
                "must give the group read and write (0o060) or nobody in it can connect",
            );
        }
        is.positive("ctl.max_move_m", c.max_move_m);
        is.positive("ctl.max_move_rad", c.max_move_rad);
        if !(64..=1 << 20).contains(&c.max_request_bytes) {
            is.push(
                "ctl.max_request_bytes",
                c.max_request_bytes,
                "must be in 64..=1048576",
            );
        }
        if !(2..=256).contains(&c.max_connections) {
            is.push(
                "ctl.max_connections",
                c.max_connections,
                "must be in 2..=256 (one slot is kept for a local admin)",
            );
        }
        // Against max_connections only when that is valid (its own error says the rest).
        let shared = if (2..=256).contains(&c.max_connections) {
            c.max_connections - 1
        } else {
            255
        };
        if c.max_per_uid == 0 || c.max_per_uid > shared {
            is.push(
                "ctl.max_per_uid",
                c.max_per_uid,
                format!(
                    "must be in 1..={shared} (below ctl.max_connections = {}, whose last slot is the admin's)",
                    c.max_connections
                ),
            );
        }
        if c.max_per_pid == 0 || c.max_per_pid > c.max_per_uid {
            is.push(
                "ctl.max_per_pid",
                c.max_per_pid,
                format!("must be in 1..={} (at most ctl.max_per_uid)", c.max_per_uid),
            );
        }
        if !(c.idle_timeout_s.is_finite() && (0.1..=3600.0).contains(&c.idle_timeout_s)) {
            is.push(
                "ctl.idle_timeout_s",
                c.idle_timeout_s,
                "must be in [0.1, 3600] s",
            );
        }
        if !(c.request_timeout_s.is_finite() && (0.05..=60.0).contains(&c.request_timeout_s)) {
            is.push(
                "ctl.request_timeout_s",
                c.request_timeout_s,
                "must be in [0.05, 60] s",
            );
        } else if c.idle_timeout_s.is_finite() && c.request_timeout_s > c.idle_timeout_s {
            is.push(
                "ctl.request_timeout_s",
                c.request_timeout_s,
                format!("must be at most ctl.idle_timeout_s = {}", c.idle_timeout_s),
            );
        }
        if !(10..=10_000).contains(&c.linger_ms) {
            is.push("ctl.linger_ms", c.linger_ms, "must be in 10..=10000 ms");
        }
    }

    fn validate_telemetry(&self, is: &mut Issues) {
        let t = &self.telemetry;
        if t.dir.as_os_str().is_empty() {
            is.push("telemetry.dir", "\"\"", "must name a directory");
        }
        if t.max_file_bytes < 64 * 1024 {
            is.push(
                "telemetry.max_file_bytes",
                t.max_file_bytes,
                "must be at least 65536 bytes",
            );
        }
        if t.max_files == 0 {
            is.push("telemetry.max_files", t.max_files, "must be at least 1");
        }
        if !(16..=1 << 22).contains(&t.queue_rows) {
            is.push(
                "telemetry.queue_rows",
                t.queue_rows,
                "must be in 16..=4194304",
            );
        }
    }

    fn validate_logging(&self, is: &mut Issues) {
        let l = &self.logging;
        if let Err(reason) = check_log_filter(&l.level) {
            is.push("logging.level", format!("{:?}", l.level), reason);
        }
        if let Some(p) = &l.candump
            && p.as_os_str().is_empty()
        {
            is.push("logging.candump", "\"\"", "must be a file path or absent");
        }
        if !(64..=1 << 24).contains(&l.candump_queue) {
            is.push(
                "logging.candump_queue",
                l.candump_queue,
                "must be in 64..=16777216",
            );
        }
        if !(4096..=1 << 40).contains(&l.candump_max_file_bytes) {
            is.push(
                "logging.candump_max_file_bytes",
                l.candump_max_file_bytes,
                "must be in 4096..=1099511627776",
            );
        }
        if !(1..=1000).contains(&l.candump_max_files) {
            is.push(
                "logging.candump_max_files",
                l.candump_max_files,
                "must be in 1..=1000",
            );
        }
        if !(l.candump_ring_s.is_finite() && (0.0..=60.0).contains(&l.candump_ring_s)) {
            is.push(
                "logging.candump_ring_s",
                l.candump_ring_s,
                "must be in 0..=60 s (0: off)",
            );
        } else if l.candump_ring_s > 0.0 && l.candump_ring_dir.is_none() {
            is.push(
                "logging.candump_ring_s",
                l.candump_ring_s,
                "needs logging.candump_ring_dir (where the fault dumps go)",
            );
        }
        if let Some(p) = &l.candump_ring_dir
            && p.as_os_str().is_empty()
        {
            is.push(
                "logging.candump_ring_dir",
                "\"\"",
                "must be a directory path or absent",
            );
        }
        if !(1..=1000).contains(&l.candump_ring_dumps) {
            is.push(
                "logging.candump_ring_dumps",
                l.candump_ring_dumps,
                "must be in 1..=1000",
            );
        }
        if !(l.health_interval_s.is_finite() && (0.1..=3600.0).contains(&l.health_interval_s)) {
            is.push(
                "logging.health_interval_s",
                l.health_interval_s,
                "must be in 0.1..=3600 s",
            );
        }
    }

    /// The nominal cycle period.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.cycle_rate_hz)
    }

    /// The resolved configuration as TOML (defaults filled in), as `check-config` prints it.
    pub fn to_toml_string(&self) -> String {
        // Serializing plain structs of strings, numbers, paths and tables cannot fail, except a
        // path that is not UTF-8; show the error in that case rather than panic.
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot print: {e}\n"))
    }

    /// The bus-load table of the configured topology (`can_protocol`'s calculator: worst-case
    /// bit-stuffed frames plus SYNC at `cycle_rate_hz`), as printed by `check-config`.
    pub fn bus_load_table(&self) -> Result<String, can_protocol::Error> {
        topology(self)?.table()
    }

    /// The node table in slot order: joints (in configuration order) then sensors. The slot index
    /// is what [`crate::rt::NodeSet`] and the per-node counters use.
    pub fn node_table(&self) -> Vec<NodeRef> {
        let mut v = Vec::with_capacity(self.joint.len() + self.sensor.len());
        for j in &self.joint {
            v.push(NodeRef {
                name: j.name.clone(),
                bus: j.bus.clone(),
                node: j.node,
                sensor: false,
            });
        }
        for s in &self.sensor {
            v.push(NodeRef {
                name: s.name.clone(),
                bus: s.bus.clone(),
                node: s.node,
                sensor: true,
            });
        }
        v
    }
}

/// `CPU_SETSIZE`: the number of CPUs a `cpu_set_t` can name.
fn libc_cpu_setsize() -> usize {
    libc::CPU_SETSIZE as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_conventions_topology_and_valid() {
        let c = Config::from_toml_str("", Path::new("<t>")).expect("parses");
        assert_eq!(c, Config::default());
        c.validate().expect("default is valid");
        assert_eq!(c.bus.len(), 8);
        assert_eq!(c.joint.len(), 14);
        assert_eq!(c.sensor.len(), 2);
        assert_eq!(c.period(), Duration::from_millis(1));
    }

    #[test]
    fn resolved_configuration_round_trips_through_toml() {
        let c = Config::default();
        let text = c.to_toml_string();
        let back = Config::from_toml_str(&text, Path::new("<t>")).expect("parses");
        assert_eq!(back, c);
    }
}
