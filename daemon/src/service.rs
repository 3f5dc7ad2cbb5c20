//! The service around the engine: start-up, signals, supervisor thread, sd_notify, shutdown.
//!
//! [`run`] is the whole life of the daemon for any engine implementing [`Cyclic`]:
//! 1. signal handlers (SIGTERM, SIGINT, SIGHUP) are installed first, so a stop request during
//!    start-up is not lost;
//! 2. the optional candump writer starts, then the engine's non-real-time start-up (the `start`
//!    closure: NMT, SDO set-up, CiA 402 enable, sensor bias) builds the engine;
//! 3. the real-time loop starts; the engine is told to `hold` before the first cycle and holds
//!    position until an operator says `clamp`;
//! 4. the ctl socket opens, and systemd is told `READY=1`;
//! 5. the supervisor (the calling thread) logs the loop's events, keeps the latest status, pets
//!    the systemd watchdog **only while the loop's cycle counter advances**, writes a periodic
//!    health line and `STATUS=`, and handles signals:
//!    - SIGHUP: re-reads the configuration file, which must be a complete configuration (an
//!      empty file or one without `[controller]` is refused: [`IncompleteReload`]) passing every
//!      start-up check, compares its live gains ([`LiveGains`]) with the applied ones (start-up
//!      gains, then those of the last applied reload) and sends changed gains to the engine as
//!      [`Command::ReloadGains`] (the engine applies them without a jump); a refused file changes
//!      nothing; keys that need a restart are named in a warning;
//!    - SIGTERM / SIGINT: `STOPPING=1`, the ctl socket stops taking commands, the loop holds (a
//!      clamped object stays clamped) and calls the engine's `safe_stop`, then events, the candump
//!      log and telemetry are flushed, within `rt.shutdown_timeout_s`.
//!
//! `sd_notify` allocates and opens a socket per call: it is only called here, never on the
//! real-time thread.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use sd_notify::NotifyState;
use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
use signal_hook::iterator::Signals;

use crate::config::{Config, ConfigError, CtlConfig, LiveGains, NodeRef, restart_only_changes};
use crate::ctl::{
    CtlError, CtlHandler, CtlServer, ErrorKind, RecordAction, Reply, Request, StatusView,
};
use crate::logging::{
    CandumpOptions, CandumpWriter, DumpTrigger, FrameTap, candump_channel, log_event,
};
use crate::rt::{
    self, Command, CommandError, CommandPort, CycleStats, Cyclic, LoopMonitor, LoopReport,
    LoopSettings, ObjectPose, RtError, RtSetup,
};

/// How long a ctl request waits for the real-time loop's answer.
pub const COMMAND_TIMEOUT: Duration = Duration::from_millis(500);

/// The supervisor's tick.
const SUPERVISOR_TICK: Duration = Duration::from_millis(10);

/// What the engine's start-up gets from the service.
#[derive(Debug)]
pub struct EngineContext<'a> {
    /// The validated configuration.
    pub config: &'a Config,
    /// Where it was read from.
    pub config_path: &'a Path,
    /// Where to push bus frames for the candump log and ring (`logging.candump`,
    /// `logging.candump_ring_s`), if configured.
    pub frame_tap: Option<FrameTap>,
    /// The pace factor (the loop runs at `cycle_rate_hz × pace`).
    pub pace: f64,
}

/// The non-real-time side of telemetry recording (files, rotation), started and stopped by the
/// operator's `record start|stop` and closed at shutdown. The engine's start-up provides it
/// (e.g. over `telemetry::Recorder`); the real-time side is the engine's own row producer.
pub trait RecordingControl: Send + Sync {
    /// Opens a new recording; returns its file path.
    fn start(&self) -> Result<PathBuf, String>;
    /// Closes the current recording; returns a summary for the log.
    fn stop(&self) -> Result<String, String>;
    /// Flushes and closes everything (shutdown); returns a summary for the log.
    fn shutdown(&self) -> Result<String, String>;
}

/// [`RecordingControl`] over the telemetry [`Recorder`](crate::telemetry::Recorder): each
/// `record start` opens a new recording (source `robot`, scenario `operator`) in
/// `telemetry.dir`, rotated at `telemetry.max_file_bytes`, at most `telemetry.max_files` kept.
pub struct TelemetryRecording {
    recorder: Mutex<Option<crate::telemetry::Recorder>>,
    cycle_rate_hz: f64,
}

impl std::fmt::Debug for TelemetryRecording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetryRecording")
            .field("cycle_rate_hz", &self.cycle_rate_hz)
            .finish_non_exhaustive()
    }
}

impl TelemetryRecording {
    /// Spawns the telemetry writer for `config.telemetry` with `schema`; returns the control (for
    /// [`Started::recorder`]) and the producer the engine pushes its rows into on the real-time
    /// thread.
    pub fn spawn(
        config: &Config,
        schema: crate::telemetry::Schema,
    ) -> crate::telemetry::Result<(TelemetryRecording, crate::telemetry::TelemetryProducer)> {
        let t = &config.telemetry;
        let rc = crate::telemetry::RecorderConfig {
            dir: t.dir.clone(),
            max_bytes_per_file: t.max_file_bytes,
            max_files: t.max_files as usize,
            queue_rows: t.queue_rows,
            format: t.format,
            ..crate::telemetry::RecorderConfig::default()
        };
        let (recorder, producer) = crate::telemetry::Recorder::spawn(rc, schema)?;
        Ok((
            TelemetryRecording {
                recorder: Mutex::new(Some(recorder)),
                cycle_rate_hz: config.cycle_rate_hz,
            },
            producer,
        ))
    }
}

fn summary_text(s: &crate::telemetry::RecordingSummary) -> String {
    format!(
        "{} rows written, {} dropped, {} bytes in {} file(s){}",
        s.rows_written,
        s.rows_dropped,
        s.bytes_written,
        s.files.len(),
        s.failure
            .as_ref()
            .map(|e| format!(", ended early: {e}"))
            .unwrap_or_default()
    )
}

impl RecordingControl for TelemetryRecording {
    fn start(&self) -> Result<PathBuf, String> {
        let guard = lock(&self.recorder);
        let rec = guard.as_ref().ok_or("telemetry is shut down")?;
        if rec.is_recording() {
            return Err("a recording is already running".to_owned());
        }
        rec.start(crate::telemetry::Metadata {
            source: crate::telemetry::Source::Robot,
            scenario: "operator".to_owned(),
            cycle_rate_hz: self.cycle_rate_hz,
            start_time: std::time::SystemTime::now(),
            events: Vec::new(),
            extra: Vec::new(),
        })
        .map_err(|e| e.to_string())
    }

    fn stop(&self) -> Result<String, String> {
        let guard = lock(&self.recorder);
        let rec = guard.as_ref().ok_or("telemetry is shut down")?;
        if !rec.is_recording() {
            return Err("no recording is running".to_owned());
        }
        rec.stop()
            .map(|s| summary_text(&s))
            .map_err(|e| e.to_string())
    }

    fn shutdown(&self) -> Result<String, String> {
        match lock(&self.recorder).take() {
            None => Ok("already shut down".to_owned()),
            Some(rec) => match rec.shutdown() {
                Ok(Some(s)) => Ok(summary_text(&s)),
                Ok(None) => Ok("no recording was running".to_owned()),
                Err(e) => Err(e.to_string()),
            },
        }
    }
}

/// What the engine's start-up returns.
pub struct Started<E> {
    /// The engine, ready for its first cycle.
    pub engine: E,
    /// Telemetry recording, if the engine records.
    pub recorder: Option<Box<dyn RecordingControl>>,
}

impl<E: std::fmt::Debug> std::fmt::Debug for Started<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Started")
            .field("engine", &self.engine)
            .field("recorder", &self.recorder.is_some())
            .finish()
    }
}

/// The engine start-up failed.
pub type StartupError = Box<dyn std::error::Error + Send + Sync>;

/// Talks to the service manager. [`SdNotifier`] is systemd; tests record the messages.
pub trait Notifier: Send {
    /// Sends state changes (`READY=1`, `WATCHDOG=1`, `STATUS=…`).
    fn notify(&mut self, state: &[NotifyState<'_>]);
    /// The watchdog interval systemd expects pets within, if the watchdog is on.
    fn watchdog(&self) -> Option<Duration>;
}

/// systemd's notification socket (`NOTIFY_SOCKET`); does nothing outside systemd.
#[derive(Debug, Default)]
pub struct SdNotifier {
    failed_once: bool,
}

impl Notifier for SdNotifier {
    fn notify(&mut self, state: &[NotifyState<'_>]) {
        if let Err(e) = sd_notify::notify(state)
            && !self.failed_once
        {
            self.failed_once = true;
            tracing::warn!(error = %e, "sd_notify failed (further failures are not logged)");
        }
    }

    fn watchdog(&self) -> Option<Duration> {
        sd_notify::watchdog_enabled()
    }
}

/// Options of [`run`].
pub struct ServiceOptions {
    /// The configuration file (re-read on SIGHUP).
    pub config_path: PathBuf,
    /// Pace factor in (0, 1].
    pub pace: f64,
    /// Where READY/STATUS/WATCHDOG go.
    pub notifier: Box<dyn Notifier>,
}

impl std::fmt::Debug for ServiceOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServiceOptions")
            .field("config_path", &self.config_path)
            .field("pace", &self.pace)
            .finish_non_exhaustive()
    }
}

/// Why the service failed.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// Signal handlers could not be installed.
    #[error("cannot install signal handlers: {0}")]
    Signals(#[source] std::io::Error),
    /// The candump log could not be opened, or the ring's dump directory is missing.
    #[error("{key} = {path}: {source}")]
    Candump {
        /// The key (`logging.candump` or `logging.candump_ring_dir`).
        key: &'static str,
        /// The path.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The engine's start-up failed.
    #[error("engine start-up failed: {0}")]
    Startup(#[source] StartupError),
    /// The real-time loop failed.
    #[error(transparent)]
    Rt(#[from] RtError),
    /// The ctl socket could not be opened.
    #[error(transparent)]
    Ctl(#[from] CtlError),
    /// The real-time thread ended on its own (it panicked).
    #[error("the real-time loop ended unexpectedly after {cycles} cycles")]
    LoopDied {
        /// Cycles it ran.
        cycles: u64,
    },
}

/// What a clean shutdown returns.
#[derive(Debug)]
pub struct ServiceExit<E> {
    /// The engine after `safe_stop`.
    pub engine: E,
    /// The loop's statistics.
    pub stats: Box<CycleStats>,
    /// SIGHUP reloads applied.
    pub reloads_applied: u32,
    /// SIGHUP reloads refused (invalid file or refused by the engine).
    pub reloads_refused: u32,
    /// How long the shutdown took (signal to loop stopped and flushed).
    pub shutdown_time: Duration,
}

struct Shared {
    port: Mutex<CommandPort>,
    latest: Mutex<Option<LoopReport>>,
    setup: RtSetup,
    nodes: Vec<NodeRef>,
    buses: Vec<String>,
    ctl: CtlConfig,
    recorder: Option<Box<dyn RecordingControl>>,
    accepting: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic in another ctl thread must not take the service down: the data is plain values.
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn command_reply(r: Result<(), CommandError>) -> Reply {
    match r {
        Ok(()) => Reply::ok(),
        Err(e @ (CommandError::Timeout { .. } | CommandError::NotRunning)) => {
            Reply::error(ErrorKind::Unavailable, e.to_string())
        }
        Err(e @ CommandError::QueueFull) => Reply::error(ErrorKind::Busy, e.to_string()),
        Err(e @ CommandError::OutOfRange { .. }) => {
            Reply::error(ErrorKind::OutOfRange, e.to_string())
        }
        Err(e) => Reply::error(ErrorKind::Refused, e.to_string()),
    }
}

/// Smallest absolute difference of two angles, rad.
fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

impl Shared {
    fn send(&self, cmd: Command) -> Result<(), CommandError> {
        lock(&self.port).send(cmd, COMMAND_TIMEOUT)
    }

    fn move_object(&self, position: [f64; 3], rpy: Option<[f64; 3]>) -> Reply {
        let Some(report) = *lock(&self.latest) else {
            return Reply::error(ErrorKind::Unavailable, "no status from the loop yet");
        };
        let current = report.snapshot.object_pose_desired;
        let target = ObjectPose {
            position,
            rpy: rpy.unwrap_or(current.rpy),
        };
        let step = current
            .position
            .iter()
            .zip(target.position)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt();
        if step > self.ctl.max_move_m {
            return Reply::error(
                ErrorKind::OutOfRange,
                format!(
                    "move of {step:.4} m from the desired pose exceeds ctl.max_move_m = {} m",
                    self.ctl.max_move_m
                ),
            );
        }
        for (i, name) in ["roll", "pitch", "yaw"].iter().enumerate() {
            let d = angle_diff(current.rpy[i], target.rpy[i]);
            if d > self.ctl.max_move_rad {
                return Reply::error(
                    ErrorKind::OutOfRange,
                    format!(
                        "{name} change of {d:.4} rad exceeds ctl.max_move_rad = {} rad",
                        self.ctl.max_move_rad
                    ),
                );
            }
        }
        command_reply(self.send(Command::MoveObject(target)))
    }

    fn record(&self, action: RecordAction) -> Reply {
        let Some(rec) = &self.recorder else {
            return Reply::error(ErrorKind::Refused, "this engine records no telemetry");
        };
        match action {
            RecordAction::Start => {
                let path = match rec.start() {
                    Ok(p) => p,
                    Err(e) => return Reply::error(ErrorKind::Refused, e),
                };
                match self.send(Command::RecordStart) {
                    Ok(()) => {
                        tracing::info!(path = %path.display(), "telemetry recording started");
                        Reply::ok()
                    }
                    Err(e) => {
                        let _ = rec.stop();
                        command_reply(Err(e))
                    }
                }
            }
            RecordAction::Stop => {
                let sent = self.send(Command::RecordStop);
                match rec.stop() {
                    Ok(summary) => {
                        tracing::info!(summary = %summary, "telemetry recording stopped");
                        command_reply(sent)
                    }
                    Err(e) => Reply::error(ErrorKind::Refused, e),
                }
            }
        }
    }
}

impl CtlHandler for Shared {
    fn handle(&self, request: Request) -> Reply {
        if !self.accepting.load(Ordering::Acquire) {
            return Reply::error(ErrorKind::Unavailable, "clampd is shutting down");
        }
        match request {
            Request::Status => match *lock(&self.latest) {
                Some(r) => Reply::status(StatusView::from_report(
                    &r,
                    &self.nodes,
                    &self.buses,
                    &self.setup,
                )),
                None => Reply::error(ErrorKind::Unavailable, "no status from the loop yet"),
            },
            Request::Clamp => command_reply(self.send(Command::Clamp)),
            Request::Release => command_reply(self.send(Command::Release)),
            Request::Hold => command_reply(self.send(Command::Hold)),
            Request::ResetFault => command_reply(self.send(Command::ResetFault)),
            Request::TareObject => command_reply(self.send(Command::TareObject)),
            Request::ExpectLoad { mass_kg } => {
                command_reply(self.send(Command::ExpectLoad(mass_kg)))
            }
            Request::SetSqueeze { mode } => command_reply(self.send(Command::SetSqueeze(mode))),
            Request::MoveObject { position, rpy } => self.move_object(position, rpy),
            Request::Record { action } => self.record(action),
        }
    }
}

/// The result of re-reading the configuration on SIGHUP.
#[derive(Debug)]
pub enum Reload {
    /// Valid; these live gains are to be sent, and these keys changed but need a restart.
    Apply {
        /// The new gains (boxed: the other variants are small).
        gains: Box<LiveGains>,
        /// Changed keys that are not live.
        restart_needed: Vec<String>,
    },
    /// Valid but the live gains did not change.
    Unchanged {
        /// Changed keys that are not live.
        restart_needed: Vec<String>,
    },
    /// The file is invalid: nothing changes.
    Invalid(ConfigError),
    /// The file is not a whole configuration: nothing changes.
    Incomplete(IncompleteReload),
}

/// Why a reload file that may parse is still not taken: a reload replaces the live gains with
/// the file's, so a file that does not spell out a configuration (empty, truncated, or without
/// `[controller]`) would silently put the defaults in place of tuned gains.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IncompleteReload {
    /// Nothing but whitespace and comments.
    #[error("{path}: the file is empty; a reload needs the complete configuration")]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// No `[controller]` table, where the live gains are.
    #[error(
        "{path}: no [controller] table; a reload needs the complete configuration (the live gains are in [controller])"
    )]
    NoController {
        /// The file.
        path: PathBuf,
    },
    /// Live gains the file does not spell out: their defaults would replace the tuned values.
    #[error(
        "{path}: missing {}; a reload needs the complete configuration (a missing live gain would be replaced by its default)",
        keys.join(", ")
    )]
    MissingLiveKeys {
        /// The file.
        path: PathBuf,
        /// The dotted keys, e.g. `controller.internal_force.ki`.
        keys: Vec<String>,
    },
}

/// The live gains' keys under `[controller]` ([`LiveGains`]): a reload file must spell out each.
pub const LIVE_KEYS: [(&str, &str); 10] = [
    ("internal_force", "kp"),
    ("internal_force", "ki"),
    ("internal_force", "kd"),
    ("internal_force", "constant_force"),
    ("internal_force", "optimal_margin"),
    ("internal_force", "min_target"),
    ("object_admittance", "stiffness"),
    ("object_admittance", "damping"),
    ("internal_admittance", "stiffness"),
    ("internal_admittance", "damping"),
];

/// Checks that `path` holds a whole configuration: not empty, with a `[controller]` table that
/// spells out every live gain ([`LIVE_KEYS`]; the other keys need a restart anyway and are only
/// reported as changed).
/// Unreadable or unparsable files pass here and are reported by [`Config::load`].
fn check_complete(path: &Path) -> Result<(), IncompleteReload> {
    use std::io::Read;
    let mut text = String::new();
    let read =
        std::fs::File::open(path).and_then(|f| f.take(MAX_RELOAD_PEEK).read_to_string(&mut text));
    if read.is_err() {
        return Ok(());
    }
    let Ok(table) = text.parse::<toml::Table>() else {
        return Ok(());
    };
    if table.is_empty() {
        return Err(IncompleteReload::Empty {
            path: path.to_owned(),
        });
    }
    let Some(controller) = table.get("controller").and_then(toml::Value::as_table) else {
        return Err(IncompleteReload::NoController {
            path: path.to_owned(),
        });
    };
    let keys: Vec<String> = LIVE_KEYS
        .iter()
        .filter(|(section, key)| {
            !controller
                .get(*section)
                .and_then(toml::Value::as_table)
                .is_some_and(|t| t.contains_key(*key))
        })
        .map(|(section, key)| format!("controller.{section}.{key}"))
        .collect();
    if !keys.is_empty() {
        return Err(IncompleteReload::MissingLiveKeys {
            path: path.to_owned(),
            keys,
        });
    }
    Ok(())
}

/// How much of a reload file the completeness check reads (a larger file is left to the loader).
const MAX_RELOAD_PEEK: u64 = 1 << 20;

/// Re-reads and validates the configuration at `path` against the applied one (the start-up
/// configuration with the live gains of the last applied reload). The file must be a complete
/// configuration ([`IncompleteReload`]) and pass every start-up check; then its live gains are
/// compared with the applied ones, and its other changed keys are named as needing a restart.
pub fn prepare_reload(running: &Config, path: &Path) -> Reload {
    if let Err(e) = check_complete(path) {
        return Reload::Incomplete(e);
    }
    let new = match Config::load(path) {
        Ok(c) => c,
        Err(e) => return Reload::Invalid(e),
    };
    let mut restart_needed = restart_only_changes(&running.controller, &new.controller);
    // Every other section is start-up only.
    let mut a = running.clone();
    let mut b = new.clone();
    a.controller = Default::default();
    b.controller = Default::default();
    if a != b {
        for (key, differs) in [
            ("urdf", a.urdf != b.urdf),
            ("cycle_rate_hz", a.cycle_rate_hz != b.cycle_rate_hz),
            ("rt", a.rt != b.rt),
            ("bus", a.bus != b.bus),
            ("joint", a.joint != b.joint),
            ("sensor", a.sensor != b.sensor),
            ("faults", a.faults != b.faults),
            ("ctl", a.ctl != b.ctl),
            ("telemetry", a.telemetry != b.telemetry),
            ("logging", a.logging != b.logging),
        ] {
            if differs {
                restart_needed.push(key.to_owned());
            }
        }
    }
    let (old_gains, new_gains) = (
        LiveGains::of(&running.controller),
        LiveGains::of(&new.controller),
    );
    if new_gains == old_gains {
        Reload::Unchanged { restart_needed }
    } else {
        Reload::Apply {
            gains: Box::new(new_gains),
            restart_needed,
        }
    }
}

struct Supervisor {
    notifier: Box<dyn Notifier>,
    monitor: LoopMonitor,
    shared: Arc<Shared>,
    /// The configuration in force: `config` with the live gains of the last applied reload.
    applied: Config,
    config_path: PathBuf,
    health_every: Duration,
    watchdog: Option<Duration>,
    last_pet: Instant,
    cycles_at_pet: u64,
    stall_reported: bool,
    last_health: Instant,
    reloads_applied: u32,
    reloads_refused: u32,
    overruns_logged: Instant,
    overruns_suppressed: u64,
    /// Dumps the CAN ring when a fault is logged (`logging.candump_ring_s`).
    dump: Option<DumpTrigger>,
}

impl Supervisor {
    fn drain(
        &mut self,
        events: &mut rtrb::Consumer<rt::EventRecord>,
        reports: &mut rtrb::Consumer<LoopReport>,
    ) {
        while let Ok(r) = events.pop() {
            // Overruns can come every cycle on a loaded machine: log at most one a second.
            if matches!(r.event, rt::Event::Overrun { .. }) {
                if self.overruns_logged.elapsed() < Duration::from_secs(1) {
                    self.overruns_suppressed += 1;
                    continue;
                }
                if self.overruns_suppressed > 0 {
                    tracing::warn!(
                        suppressed = self.overruns_suppressed,
                        "more overruns in the last second"
                    );
                }
                self.overruns_logged = Instant::now();
                self.overruns_suppressed = 0;
            }
            log_event(&r, &self.shared.nodes, &self.shared.buses);
            if r.event.severity() == rt::Severity::Fault
                && let Some(d) = &self.dump
            {
                d.fault(r.event.name());
            }
        }
        let mut newest = None;
        while let Ok(r) = reports.pop() {
            newest = Some(r);
        }
        if let Some(r) = newest {
            *lock(&self.shared.latest) = Some(r);
        }
    }

    fn watchdog_and_health(&mut self) {
        let now = Instant::now();
        let cycles = self.monitor.cycles();
        // Liveness is checked at half the watchdog interval (every 500 ms without a watchdog); the
        // watchdog is petted only if the cycle counter advanced since the last pet. While it does
        // not, the check repeats every tick, so a pet follows within a tick of the loop resuming.
        let check_every = self
            .watchdog
            .map_or(Duration::from_millis(500), |wd| wd / 2);
        if now.duration_since(self.last_pet) >= check_every {
            if cycles > self.cycles_at_pet {
                self.last_pet = now;
                self.cycles_at_pet = cycles;
                if self.watchdog.is_some() {
                    self.notifier.notify(&[NotifyState::Watchdog]);
                }
                if self.stall_reported {
                    tracing::info!(
                        cycle = cycles,
                        fault = "loop_resumed",
                        message_id = crate::logging::message_id("loop_resumed"),
                        "real-time loop advancing again"
                    );
                    self.stall_reported = false;
                }
            } else if !self.stall_reported {
                tracing::error!(
                    cycle = cycles,
                    fault = "loop_stalled",
                    message_id = crate::logging::message_id("loop_stalled"),
                    "real-time loop stalled: cycle counter not advancing; not petting the watchdog"
                );
                if let Some(d) = &self.dump {
                    d.fault("loop_stalled");
                }
                self.stall_reported = true;
            }
        }
        if now.duration_since(self.last_health) >= self.health_every {
            self.last_health = now;
            if let Some(r) = *lock(&self.shared.latest) {
                let state = r.snapshot.state.name();
                tracing::info!(
                    cycle = r.snapshot.cycle,
                    state,
                    internal_force_n = r.snapshot.internal_force_n,
                    stats = %r.stats,
                    "health"
                );
                let status = format!(
                    "{state}; {} cycles, jitter p99 {:.0} µs, {} overruns",
                    r.stats.cycles,
                    r.stats.jitter_p99_ns as f64 / 1e3,
                    r.stats.overruns
                );
                self.notifier.notify(&[NotifyState::Status(&status)]);
            }
        }
    }

    fn reload(&mut self) {
        self.notifier.notify(&[NotifyState::Reloading]);
        let path = self.config_path.display().to_string();
        match prepare_reload(&self.applied, &self.config_path) {
            Reload::Invalid(e) => {
                self.reloads_refused += 1;
                tracing::error!(config = %path, error = %e, "SIGHUP: configuration invalid, nothing changed");
            }
            Reload::Incomplete(e) => {
                self.reloads_refused += 1;
                tracing::error!(config = %path, error = %e, "SIGHUP: not a complete configuration, nothing changed");
            }
            Reload::Unchanged { restart_needed } => {
                tracing::info!(config = %path, "SIGHUP: live gains unchanged");
                warn_restart(&restart_needed);
            }
            Reload::Apply {
                gains,
                restart_needed,
            } => {
                match self.shared.send(Command::ReloadGains(*gains)) {
                    Ok(()) => {
                        self.reloads_applied += 1;
                        gains.apply_to(&mut self.applied.controller);
                        tracing::info!(config = %path, gains = ?gains, "SIGHUP: live gains reloaded");
                    }
                    Err(e) => {
                        self.reloads_refused += 1;
                        tracing::error!(config = %path, error = %e, "SIGHUP: the engine refused the new gains");
                    }
                }
                warn_restart(&restart_needed);
            }
        }
        self.notifier.notify(&[NotifyState::Ready]);
    }
}

/// Flushes and closes the candump log (and a pending ring dump), logging the outcome.
fn close_candump(w: Option<CandumpWriter>) {
    if let Some(w) = w {
        let path = w
            .path()
            .map_or_else(|| "(ring only)".to_owned(), |p| p.display().to_string());
        match w.finish() {
            Ok(s) => tracing::info!(
                path = %path,
                frames = s.frames_written,
                dropped = s.dropped,
                rotations = s.rotations,
                dumps = s.dumps,
                "candump log closed"
            ),
            Err(e) => tracing::error!(path = %path, error = %e, "candump log failed"),
        }
    }
}

fn warn_restart(keys: &[String]) {
    if !keys.is_empty() {
        tracing::warn!(
            keys = %keys.join(", "),
            "SIGHUP: these changed keys are not safe to change live and were not applied; they take effect after a restart"
        );
    }
}

/// Runs the service until SIGTERM or SIGINT (see the module docs). `start` is the engine's
/// non-real-time start-up.
pub fn run<E, F>(
    config: Config,
    mut opts: ServiceOptions,
    start: F,
) -> Result<ServiceExit<E>, ServiceError>
where
    E: Cyclic + 'static,
    F: FnOnce(EngineContext<'_>) -> Result<Started<E>, StartupError>,
{
    // Only the cyclic thread runs real-time; everything spawned from here inherits SCHED_OTHER.
    if let Err(e) = rt::use_normal_scheduling() {
        tracing::warn!(error = %e, "cannot move the service threads to normal scheduling");
    }
    let mut signals = Signals::new([SIGTERM, SIGINT, SIGHUP]).map_err(ServiceError::Signals)?;
    let settings = LoopSettings::from_config(&config, opts.pace)?;
    tracing::info!(
        config = %opts.config_path.display(),
        cycle_rate_hz = config.cycle_rate_hz,
        pace = opts.pace,
        period_us = settings.period.as_micros() as u64,
        "clampd starting"
    );

    // Candump log and ring.
    let interfaces: Vec<String> = config.bus.iter().map(|b| b.interface.clone()).collect();
    let (frame_tap, candump) = match CandumpOptions::from_config(&config.logging) {
        Some(opts) => {
            let (tap, source) = candump_channel(config.logging.candump_queue);
            let (key, path) = match (&opts.path, &opts.ring) {
                (Some(p), _) => ("logging.candump", p.clone()),
                (None, Some(r)) => ("logging.candump_ring_dir", r.dir.clone()),
                (None, None) => ("logging.candump", PathBuf::new()),
            };
            let w = CandumpWriter::spawn(opts.clone(), interfaces.clone(), source)
                .map_err(|source| ServiceError::Candump { key, path, source })?;
            if let Some(p) = &opts.path {
                tracing::info!(
                    path = %p.display(),
                    max_file_bytes = opts.max_file_bytes,
                    max_files = opts.max_files,
                    "candump bus log enabled (appended, rotated)"
                );
            }
            if let Some(r) = &opts.ring {
                tracing::info!(
                    dir = %r.dir.display(),
                    seconds = r.window.as_secs_f64(),
                    max_dumps = r.max_dumps,
                    "CAN ring enabled: dumped on a fault"
                );
            }
            (Some(tap), Some(w))
        }
        None => (None, None),
    };

    // Engine start-up (NMT, SDO, CiA 402 enable, sensor bias): not real-time.
    tracing::info!("engine start-up");
    let t0 = Instant::now();
    let started = match start(EngineContext {
        config: &config,
        config_path: &opts.config_path,
        frame_tap,
        pace: opts.pace,
    }) {
        Ok(s) => s,
        Err(e) => {
            close_candump(candump);
            return Err(ServiceError::Startup(e));
        }
    };
    tracing::info!(
        took_ms = t0.elapsed().as_millis() as u64,
        "engine start-up done"
    );

    // The loop.
    let rt::RtLoop {
        commands,
        mut events,
        mut reports,
        monitor,
        setup,
        stopper,
    } = match rt::spawn(started.engine, settings) {
        Ok(l) => l,
        Err(e) => {
            close_candump(candump);
            return Err(e.into());
        }
    };
    if setup.is_degraded() {
        tracing::warn!(
            problems = %setup.problems.join("; "),
            "real-time set-up incomplete: running in degraded mode"
        );
    } else {
        tracing::info!(
            fifo_priority = setup.fifo_priority,
            cpu = setup.cpu,
            memory_locked = setup.memory_locked,
            "real-time loop running"
        );
    }
    match setup.initial_hold {
        Some(Err(e)) => tracing::warn!(error = %e, "the engine refused the initial hold"),
        Some(Ok(())) => tracing::info!("holding position until told to clamp"),
        None => tracing::info!("start-up adopted a clamped object: clamped"),
    }

    let shared = Arc::new(Shared {
        port: Mutex::new(commands),
        latest: Mutex::new(None),
        setup,
        nodes: config.node_table(),
        buses: config.bus.iter().map(|b| b.name.clone()).collect(),
        ctl: config.ctl.clone(),
        recorder: started.recorder,
        accepting: AtomicBool::new(true),
    });

    // The operator socket.
    let ctl_stop = Arc::new(AtomicBool::new(false));
    let ctl_thread = match CtlServer::bind(&config.ctl) {
        Ok(server) => {
            let handler: Arc<dyn CtlHandler> = shared.clone();
            let path = server.path().display().to_string();
            match server.spawn(handler, Arc::clone(&ctl_stop)) {
                Ok(j) => {
                    tracing::info!(socket = %path, group = %config.ctl.group, "ctl socket open");
                    Some(j)
                }
                Err(e) => {
                    tracing::error!(error = %e, "cannot start the ctl thread");
                    None
                }
            }
        }
        Err(e) => {
            // Without the socket nobody can command the robot; stop cleanly.
            tracing::error!(error = %e, "cannot open the ctl socket; stopping");
            let _ = stopper.stop(Duration::from_secs_f64(config.rt.shutdown_timeout_s));
            close_candump(candump);
            return Err(e.into());
        }
    };

    if config.telemetry.record_on_start
        && let Some(rec) = &shared.recorder
    {
        match rec.start() {
            Ok(p) => {
                let _ = shared.send(Command::RecordStart);
                tracing::info!(path = %p.display(), "telemetry recording started");
            }
            Err(e) => tracing::error!(error = %e, "cannot start telemetry recording"),
        }
    }

    let watchdog = opts.notifier.watchdog();
    opts.notifier
        .notify(&[NotifyState::Ready, NotifyState::Status("holding")]);
    tracing::info!(
        watchdog_ms = watchdog.map(|d| d.as_millis() as u64),
        "ready"
    );

    let mut sup = Supervisor {
        notifier: opts.notifier,
        monitor: monitor.clone(),
        shared: Arc::clone(&shared),
        applied: config.clone(),
        config_path: opts.config_path.clone(),
        health_every: Duration::from_secs_f64(config.logging.health_interval_s),
        watchdog,
        last_pet: Instant::now(),
        cycles_at_pet: 0,
        stall_reported: false,
        last_health: Instant::now(),
        reloads_applied: 0,
        reloads_refused: 0,
        overruns_logged: Instant::now() - Duration::from_secs(2),
        overruns_suppressed: 0,
        dump: candump.as_ref().and_then(CandumpWriter::dump_trigger),
    };

    let stop_signal = 'supervise: loop {
        std::thread::sleep(SUPERVISOR_TICK);
        sup.drain(&mut events, &mut reports);
        for sig in signals.pending() {
            match sig {
                SIGHUP => sup.reload(),
                s => break 'supervise s,
            }
        }
        if stopper.is_finished() {
            sup.drain(&mut events, &mut reports);
            let cycles = monitor.cycles();
            tracing::error!(
                cycle = cycles,
                fault = "loop_died",
                message_id = crate::logging::message_id("loop_died"),
                "the real-time loop ended unexpectedly"
            );
            if let Some(d) = &sup.dump {
                d.fault("loop_died");
            }
            ctl_stop.store(true, Ordering::Release);
            close_candump(candump);
            return Err(ServiceError::LoopDied { cycles });
        }
        sup.watchdog_and_health();
    };

    // Shutdown.
    let t_stop = Instant::now();
    let signame = if stop_signal == SIGINT {
        "SIGINT"
    } else {
        "SIGTERM"
    };
    tracing::info!(signal = signame, "stopping: holding, then safe stop");
    sup.notifier
        .notify(&[NotifyState::Stopping, NotifyState::Status("stopping")]);
    shared.accepting.store(false, Ordering::Release);
    ctl_stop.store(true, Ordering::Release);
    let timeout = Duration::from_secs_f64(config.rt.shutdown_timeout_s);
    let exit = stopper.stop(timeout);
    sup.drain(&mut events, &mut reports);
    let exit = exit?;
    if let Some(j) = ctl_thread {
        let _ = j.join();
    }
    if let Some(rec) = &shared.recorder {
        match rec.shutdown() {
            Ok(s) => tracing::info!(summary = %s, "telemetry closed"),
            Err(e) => tracing::error!(error = %e, "telemetry shutdown failed"),
        }
    }
    close_candump(candump);
    let summary = exit.stats.summary();
    tracing::info!(stats = %summary, "stopped");
    Ok(ServiceExit {
        engine: exit.engine,
        stats: exit.stats,
        reloads_applied: sup.reloads_applied,
        reloads_refused: sup.reloads_refused,
        shutdown_time: t_stop.elapsed(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operator_recordings_write_the_rows_pushed_between_start_and_stop() {
        let dir = std::env::temp_dir().join(format!("clampd-rec-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut config = Config::default();
        config.telemetry.dir = dir.clone();
        let schema =
            crate::telemetry::Schema::from_pairs([("t", "s"), ("squeeze", "N")]).expect("schema");
        let (rec, mut producer) = TelemetryRecording::spawn(&config, schema).expect("spawn");
        assert!(rec.stop().is_err(), "stop without a recording is refused");
        let path = rec.start().expect("start");
        assert!(rec.start().is_err(), "one recording at a time");
        for i in 0..10 {
            producer
                .push_row(&[f64::from(i) * 1e-3, 12.0])
                .expect("row");
        }
        let summary = rec.stop().expect("stop");
        assert!(
            summary.starts_with("10 rows written, 0 dropped"),
            "{summary}"
        );
        let t = crate::telemetry::read_path(&path).expect("readable");
        assert_eq!(t.column("squeeze[N]").map(<[f64]>::len), Some(10));
        assert!(rec.shutdown().is_ok());
        assert!(rec.start().is_err(), "no recording after shutdown");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_reload_sends_changed_live_gains_and_names_what_needs_a_restart() {
        let dir = std::env::temp_dir().join(format!("clampd-reload-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("clampd.toml");
        let running = Config::default();

        let mut new = running.clone();
        new.controller.internal_force.ki = 20.0;
        new.controller.hqp.max_iter = 80;
        new.ctl.max_move_m = 0.02;
        std::fs::write(&path, new.to_toml_string()).expect("write");
        match prepare_reload(&running, &path) {
            Reload::Apply {
                gains,
                restart_needed,
            } => {
                assert_eq!(gains.force_ki, 20.0);
                assert_eq!(restart_needed, vec!["controller.hqp", "ctl"]);
            }
            other => panic!("expected Apply, got {other:?}"),
        }

        std::fs::write(&path, running.to_toml_string()).expect("write");
        assert!(matches!(
            prepare_reload(&running, &path),
            Reload::Unchanged { restart_needed } if restart_needed.is_empty()
        ));

        let mut bad = running.clone();
        bad.controller.internal_force.kd = -5.0;
        std::fs::write(&path, bad.to_toml_string()).expect("write");
        match prepare_reload(&running, &path) {
            Reload::Invalid(e) => {
                assert_eq!(e.issues()[0].key, "controller.internal_force.kd");
            }
            other => panic!("expected Invalid, got {other:?}"),
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_empty_or_controllerless_reload_file_is_refused_by_name_and_changes_nothing() {
        // Issue 21: an empty file on SIGHUP was applied as "the defaults" over tuned gains.
        let dir = std::env::temp_dir().join(format!("clampd-reload-empty-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("clampd.toml");
        let mut running = Config::default();
        running.controller.internal_force.ki = 20.0;
        for (text, empty) in [
            ("", true),
            ("\n# only a comment\n  \n", true),
            ("urdf = \"/x.urdf\"\n", false),
        ] {
            std::fs::write(&path, text).expect("write");
            match prepare_reload(&running, &path) {
                Reload::Incomplete(e) => {
                    assert_eq!(
                        matches!(e, IncompleteReload::Empty { .. }),
                        empty,
                        "{text:?}: {e}"
                    );
                    assert!(e.to_string().contains("complete configuration"), "{e}");
                }
                other => panic!("{text:?}: expected Incomplete, got {other:?}"),
            }
        }
        let mut t: toml::Table = toml::from_str(&running.to_toml_string()).expect("toml");
        t.remove("controller");
        std::fs::write(&path, toml::to_string(&t).expect("toml")).expect("write");
        assert!(matches!(
            prepare_reload(&running, &path),
            Reload::Incomplete(IncompleteReload::NoController { .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_reload_file_missing_live_gains_is_refused_naming_every_missing_key() {
        // A file without `internal_force.ki` and `object_admittance.damping` loads (defaults fill
        // them in) and, before the check, was applied: ki 20 -> the default 10, D_a -> default.
        let dir =
            std::env::temp_dir().join(format!("clampd-reload-missing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("clampd.toml");
        let mut running = Config::default();
        running.controller.internal_force.ki = 20.0;
        running.controller.object_admittance.damping = [30.0; 6];
        let mut t: toml::Table = toml::from_str(&running.to_toml_string()).expect("toml");
        let c = t["controller"].as_table_mut().expect("controller");
        c["internal_force"].as_table_mut().expect("if").remove("ki");
        c["object_admittance"]
            .as_table_mut()
            .expect("oa")
            .remove("damping");
        std::fs::write(&path, toml::to_string(&t).expect("toml")).expect("write");
        match prepare_reload(&running, &path) {
            Reload::Incomplete(IncompleteReload::MissingLiveKeys { keys, .. }) => assert_eq!(
                keys,
                [
                    "controller.internal_force.ki",
                    "controller.object_admittance.damping"
                ]
            ),
            other => panic!("expected MissingLiveKeys, got {other:?}"),
        }
        // The complete file (every key written) is accepted and changes nothing.
        std::fs::write(&path, running.to_toml_string()).expect("write");
        assert!(
            matches!(prepare_reload(&running, &path), Reload::Unchanged { .. }),
            "a complete, unchanged file"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn angle_difference_wraps_around_pi() {
        assert!((angle_diff(3.1, -3.1) - (std::f64::consts::TAU - 6.2)).abs() < 1e-12);
        assert!((angle_diff(0.1, 0.3) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn engine_errors_map_to_reply_kinds() {
        let kind = |e| command_reply(Err(e)).error.map(|v| v.kind);
        assert_eq!(kind(CommandError::QueueFull), Some(ErrorKind::Busy));
        assert_eq!(kind(CommandError::NotRunning), Some(ErrorKind::Unavailable));
        assert_eq!(
            kind(CommandError::Faulted { command: "clamp" }),
            Some(ErrorKind::Refused)
        );
        assert!(command_reply(Ok(())).ok);
    }
}
