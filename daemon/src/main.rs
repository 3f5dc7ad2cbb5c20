//! `clampd`: the dual-arm clamping daemon.
//!
//! ```text
//! clampd [run] [--config F] [--pace X]   run the service (systemd: Type=notify)
//! clampd check-config [--config F] [--skip-files]
//!                                        validate, print the resolved configuration and bus load
//! clampd ctl [--config F | --socket S] <status | clamp | release | hold |
//!            move-object X Y Z [ROLL PITCH YAW] | tare-object | expect-load KG |
//!            squeeze optimized|constant | reset-fault | record start|stop>
//! clampd --completions SHELL | --man DIR  completion script, man pages
//! ```
//! The command line is `clampd::cli::clampd::Cli` (clap). Exit codes: 0 success, 1 runtime
//! failure, 2 usage or configuration error, 3 clamped without torque.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use can_protocol::{
    CanBus, Received, SocketCanBus,
    bus::{SocketCanConfig, SocketSet},
};
use clampd::cli::Pace;
use clampd::cli::clampd::{Cli, Command, CtlArgs};
use clampd::config::{Config, DEFAULT_CONFIG_PATH};
use clampd::ctl::{self, Request};
use clampd::engine::{Engine, SocketPump};
use clampd::logging::FrameTap;
use clampd::rt::BusIndex;
use clampd::service::{
    self, EngineContext, SdNotifier, ServiceOptions, Started, StartupError, TelemetryRecording,
};
use clampd::telemetry::Schema;
use clap::{CommandFactory, Parser};
use control::model::DualArmModel;

/// The robot's engine: SocketCAN on every configured interface, waiting on the sockets.
type RobotEngine = Engine<TappedBus, SocketPump>;

/// A SocketCAN bus whose frames, sent and received (error frames and extended ids included),
/// also go to the candump log's tap (`logging.candump`, `logging.candump_ring_s`), when one is
/// configured. The engine runs on one thread at a time (start-up,
/// then the cyclic thread), so the mutex is never contended; recording does not allocate.
struct TappedBus {
    inner: SocketCanBus,
    bus: BusIndex,
    tap: Option<Arc<Mutex<FrameTap>>>,
}

impl TappedBus {
    fn record(&self, frame: &can_protocol::Frame) {
        if let Some(tap) = &self.tap
            && let Ok(mut t) = tap.lock()
        {
            t.record_frame(self.bus, frame);
        }
    }
}

impl CanBus for TappedBus {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn send(&mut self, frame: &can_protocol::Frame) -> can_protocol::Result<()> {
        self.inner.send(frame)?;
        self.record(frame);
        Ok(())
    }

    fn send_batch(&mut self, frames: &[can_protocol::Frame]) -> (usize, can_protocol::Result<()>) {
        let (sent, r) = self.inner.send_batch(frames);
        for f in &frames[..sent] {
            self.record(f);
        }
        (sent, r)
    }

    fn io_counters(&self) -> Option<can_protocol::bus::IoCounters> {
        CanBus::io_counters(&self.inner)
    }

    fn recv(&mut self, timeout: Duration) -> can_protocol::Result<Option<Received>> {
        // Every frame read, as it was on the wire (error frames, extended ids) and with the
        // kernel's receive time, goes to the tap before conversion.
        let TappedBus { inner, bus, tap } = self;
        let bus = *bus;
        match tap {
            Some(tap) => inner.recv_observed(timeout, &mut |w, at| {
                if let Ok(mut t) = tap.lock() {
                    t.record_wire(bus, w, at);
                }
            }),
            None => inner.recv(timeout),
        }
    }
}

/// `clampd run` builds the real engine here (robot: SocketCAN buses, NMT bring-up and SDO set-up,
/// CiA 402 enable with target = actual, F/T tare with the arms at rest; see `clampd::engine`). It runs
/// on the main thread before the real-time loop starts; every failure names the bus, node or joint.
fn start_engine(ctx: EngineContext<'_>) -> Result<Started<RobotEngine>, StartupError> {
    let cfg = ctx.config;
    let model = DualArmModel::dual_arm_from_urdf_file(&cfg.urdf)
        .map_err(|e| format!("robot model {}: {e}", cfg.urdf.display()))?;
    let tap = ctx.frame_tap.map(|t| Arc::new(Mutex::new(t)));
    let mut buses = Vec::with_capacity(cfg.bus.len());
    // One ppoll on every bus's socket replaces a receive call per bus in each wait.
    let mut set = SocketSet::new();
    for (i, b) in cfg.bus.iter().enumerate() {
        let mut bus = SocketCanBus::open(&SocketCanConfig::new(&b.interface))
            .map_err(|e| format!("bus {} (interface {}): {e}", b.name, b.interface))?;
        set.join(&mut bus)
            .ok_or_else(|| format!("bus {}: more than 64 buses", b.name))?;
        buses.push(TappedBus {
            inner: bus,
            bus: BusIndex(u8::try_from(i).unwrap_or(u8::MAX)),
            tap: tap.clone(),
        });
    }
    let epoch = std::time::Instant::now();
    let mut engine = Engine::new(
        cfg,
        cfg.controller.clone(),
        model,
        buses,
        SocketPump::new(epoch, set),
    )?;
    engine.set_epoch(epoch);
    engine.set_pace(ctx.pace);
    let (recording, producer) = TelemetryRecording::spawn(cfg, Schema::clampd(false))
        .map_err(|e| format!("telemetry: {e}"))?;
    engine.set_telemetry(producer);
    // The F/T biases of the last tare: used only if start-up adopts a clamped object.
    let state_dir = clampd::state::state_dir();
    if let Some(dir) = &state_dir {
        match clampd::state::load_ft_biases(dir) {
            Ok(Some(b)) => {
                if let Err(e) = engine.restore_ft_biases(&b) {
                    tracing::warn!(error = %e, "kept F/T biases unusable; ignored");
                }
            }
            Ok(None) => {}
            Err(e) => tracing::warn!(error = %e, "kept F/T biases unreadable; ignored"),
        }
    }
    engine.start_up()?;
    if let Some(dir) = &state_dir
        && engine.adopted_clamp().is_none()
        && let Err(e) = clampd::state::save_ft_biases(dir, &engine.ft_biases())
    {
        tracing::warn!(error = %e, "cannot keep the F/T biases for a restart");
    }
    Ok(Started {
        engine,
        recorder: Some(Box::new(recording)),
    })
}

fn main() -> ExitCode {
    // Usage errors exit 2 (clap), --help and --version 0.
    let cli = Cli::parse();
    if let Some(code) = cli.generate.run::<Cli>() {
        return code;
    }
    let command = cli.resolve().unwrap_or_else(|e| e.exit());
    match command {
        Command::Run(run) => cmd_run(&cli, run.pace.unwrap_or(Pace::REAL_TIME)),
        Command::CheckConfig(check) => cmd_check(&cli, check.skip_files),
        Command::Ctl(ctl) => cmd_ctl(&cli, &ctl),
    }
}

fn config_path(cli: &Cli) -> PathBuf {
    cli.config
        .clone()
        .unwrap_or_else(|| PathBuf::from(DEFAULT_CONFIG_PATH))
}

/// Prints a configuration error and each of its issues on its own line.
fn print_config_error(e: &clampd::config::ConfigError) {
    eprintln!("clampd: {e}");
    for issue in e.issues() {
        eprintln!("  {issue}");
    }
}

fn cmd_run(cli: &Cli, pace: Pace) -> ExitCode {
    let path = config_path(cli);
    // Every check of check-config, before the first CAN frame (before NMT, enable and tare).
    let config = match clampd::preflight::check_file(&path) {
        Ok(c) => c.config,
        Err(e) => {
            print_config_error(&e);
            return ExitCode::from(2);
        }
    };
    // The pace against the configured rate (a period over 10 s is refused): a usage error,
    // before any bus is touched.
    if let Err(e) = clampd::rt::LoopSettings::from_config(&config, pace.get()) {
        Cli::command()
            .error(clap::error::ErrorKind::ValueValidation, e)
            .exit();
    }
    if let Err(e) = clampd::logging::init(&config.logging.level) {
        eprintln!("clampd: {e}");
        return ExitCode::from(2);
    }
    let opts = ServiceOptions {
        config_path: path,
        pace: pace.get(),
        notifier: Box::new(SdNotifier::default()),
    };
    match service::run(config, opts, start_engine) {
        Ok(exit) => {
            if let Some(io) = exit.engine.bus_io() {
                tracing::info!(bus_io = %io, "bus I/O");
            }
            tracing::info!(
                shutdown_ms = exit.shutdown_time.as_millis() as u64,
                "clampd stopped cleanly"
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            tracing::error!(error = %e, "clampd failed");
            eprintln!("clampd: {e}");
            // A clamped object with drives that cannot be enabled: a restart would find the
            // same; exit 3 (RestartPreventExitStatus) instead of a restart loop.
            if let service::ServiceError::Startup(s) = &e
                && let Some(clampd::engine::EngineError::ClampedWithoutTorque { .. }) =
                    s.downcast_ref::<clampd::engine::EngineError>()
            {
                return ExitCode::from(clampd::engine::EXIT_CLAMPED_WITHOUT_TORQUE);
            }
            ExitCode::FAILURE
        }
    }
}

fn cmd_check(cli: &Cli, skip_files: bool) -> ExitCode {
    let path = config_path(cli);
    let checked = if skip_files {
        Config::load(&path)
    } else {
        clampd::preflight::check_file(&path).map(|c| c.config)
    };
    let config = match checked {
        Ok(c) => c,
        Err(e) => {
            print_config_error(&e);
            return ExitCode::from(2);
        }
    };
    println!("# {}: valid. Resolved configuration:\n", path.display());
    print!("{}", config.to_toml_string());
    // Valid, but worth saying: `clampd run` logs the same warning at start-up.
    for j in config.joint.iter().filter(|j| j.device.is_none()) {
        eprintln!(
            "clampd: warning: joint {} names no device description ([[joint]] device): the built-in CiA 402 profile is used and the drive's identity is not checked",
            j.name
        );
    }
    match config.bus_load_table() {
        Ok(table) => {
            println!(
                "\n# Worst-case bus load at {} Hz (budget {:.0} %):",
                config.cycle_rate_hz,
                clampd::config::BUS_LOAD_BUDGET * 100.0
            );
            for line in table.lines() {
                println!("# {line}");
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("clampd: {}: bus load: {e}", path.display());
            ExitCode::from(2)
        }
    }
}

fn cmd_ctl(cli: &Cli, args: &CtlArgs) -> ExitCode {
    let request = args.command.request();
    let socket = match (&args.socket, &cli.config) {
        (Some(s), _) => s.clone(),
        (None, Some(c)) => match Config::load(c) {
            Ok(cfg) => cfg.ctl.socket,
            Err(e) => {
                eprintln!("clampd ctl: {e}");
                return ExitCode::from(2);
            }
        },
        (None, None) => Config::load(&PathBuf::from(DEFAULT_CONFIG_PATH))
            .map(|c| c.ctl.socket)
            .unwrap_or_else(|_| Config::default().ctl.socket),
    };
    match ctl::request(&socket, &request, Duration::from_secs(5)) {
        Ok(reply) if reply.ok => {
            match (&request, &reply.status) {
                (Request::Status, Some(s)) => match serde_json::to_string_pretty(s) {
                    Ok(text) => println!("{text}"),
                    Err(e) => println!("{s:?} ({e})"),
                },
                _ => println!("ok"),
            }
            ExitCode::SUCCESS
        }
        Ok(reply) => {
            let (kind, msg) = reply
                .error
                .map(|e| (format!("{:?}", e.kind), e.message))
                .unwrap_or_else(|| ("Unknown".to_owned(), "no error detail".to_owned()));
            eprintln!("clampd ctl: {kind}: {msg}");
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("clampd ctl: {e}");
            ExitCode::FAILURE
        }
    }
}
