//! `clampd-emu`: the emulated robot (14 CiA 402 drives, 2 F/T sensors and the physics of the arms
//! and the box) on real CAN interfaces, one `SocketCanBus` per bus of the daemon's configuration, for
//! hardware-in-the-loop runs of the real `clampd` binary on vcan.
//!
//! ```text
//! clampd-emu [--config FILE] [--vcan] [--urdf FILE] [--scenario FILE] [--truth FILE]
//! ```
//!
//! `--config`: the daemon configuration (default `config/clampd.toml` of the repository): buses,
//! nodes and CAN-level joint units. `--vcan`: map every bus interface `canN` to `vcanN`.
//! `--scenario`: the box and the model mismatch of a scenario file (timeline events are not applied
//! here: a scenario with events is refused). `--truth`: JSON ground truth written on exit (box pose,
//! slip, contact forces, cycles). Runs until SIGTERM or SIGINT, then writes the truth and exits 0.
//!
//! Lockstep: the physics advances one cycle per complete SYNC round (a SYNC on every active bus),
//! so the speed of the machine does not matter; the device timers (heartbeats) run on a monotonic
//! clock. Prints `clampd-emu: ready` on stdout once every bus is open.

use std::cell::Cell;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::rc::Rc;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use can_protocol::node::SYNC_ID;
use can_protocol::{CanBus, Instant, Received, SocketCanBus, bus::SocketCanConfig};
use clampd::config::Config;
use serde::Serialize;
use vcan_tests::emulator::Emulator;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim;

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
/// Sleep when a poll found nothing to do.
const IDLE: Duration = Duration::from_micros(100);
/// Interval of the progress line on stderr.
const STATUS_EVERY: Duration = Duration::from_secs(2);

/// A bus that delivers frames up to and including one SYNC per poll of the emulator, then reports
/// "nothing pending" until the next poll (`generation` moves on). Without it a machine slower than
/// the master's SYNC rate (a TCG guest during the daemon's start-up at the full cycle rate) keeps
/// the emulator in `poll` forever: every finished physics round finds the next SYNC queued, and the
/// device timers (heartbeats) and the loop's stop flag are never served. With it each poll runs at
/// most one round; backlog stays queued in the socket (in order), so the lockstep is unchanged.
struct OneSyncPerPoll {
    inner: SocketCanBus,
    generation: Rc<Cell<u64>>,
    closed_at: Option<u64>,
}

impl CanBus for OneSyncPerPoll {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn send(&mut self, frame: &can_protocol::Frame) -> can_protocol::Result<()> {
        self.inner.send(frame)
    }

    fn recv(&mut self, timeout: Duration) -> can_protocol::Result<Option<Received>> {
        if self.closed_at == Some(self.generation.get()) {
            return Ok(None);
        }
        let rx = self.inner.recv(timeout)?;
        if let Some(Received::Frame(f)) = &rx
            && f.id() == SYNC_ID
        {
            self.closed_at = Some(self.generation.get());
        }
        Ok(rx)
    }
}

fn usage() -> &'static str {
    "usage: clampd-emu [--config FILE] [--vcan] [--urdf FILE] [--scenario FILE] [--truth FILE]\n\
     Runs the emulated robot on the configuration's CAN interfaces until SIGTERM/SIGINT."
}

struct Args {
    config: PathBuf,
    vcan: bool,
    urdf: Option<PathBuf>,
    scenario: Option<PathBuf>,
    truth: Option<PathBuf>,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        config: Path::new(REPO).join("config/clampd.toml"),
        vcan: false,
        urdf: None,
        scenario: None,
        truth: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = |name: &str| {
            it.next()
                .map(PathBuf::from)
                .ok_or_else(|| format!("{name} needs a value\n{}", usage()))
        };
        match arg.as_str() {
            "--config" => a.config = value("--config")?,
            "--urdf" => a.urdf = Some(value("--urdf")?),
            "--scenario" => a.scenario = Some(value("--scenario")?),
            "--truth" => a.truth = Some(value("--truth")?),
            "--vcan" => a.vcan = true,
            "-h" | "--help" => return Err(usage().to_string()),
            s => return Err(format!("unknown argument `{s}`\n{}", usage())),
        }
    }
    Ok(a)
}

/// `canN` → `vcanN`; any other name is kept.
fn vcan_name(interface: &str) -> String {
    match interface.strip_prefix("can") {
        Some(n) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => format!("vcan{n}"),
        _ => interface.to_string(),
    }
}

/// The ground truth written by `--truth` (SI units, base frame).
#[derive(Debug, Serialize)]
struct Truth {
    /// Physics cycles run (= complete SYNC rounds).
    cycles: u64,
    /// Simulated time (s).
    time_s: f64,
    /// Box centre (m).
    box_position: [f64; 3],
    /// Box orientation, quaternion `[w, x, y, z]`.
    box_quaternion: [f64; 4],
    /// Total normal force of each pad's contact patch, left and right (N).
    normal_force_n: [f64; 2],
    /// Contact wrench of each pad on the box, pad frame, `[m; f]`.
    contact_wrench: [[f64; 6]; 2],
    /// Grid points in contact per pad.
    active_points: [usize; 2],
    /// Accumulated slip of the box relative to each pad (m).
    slip_distance_m: [f64; 2],
    /// Table's normal force on the box (N).
    support_force_n: f64,
    /// Emulator counters.
    send_errors: u64,
    /// See `send_errors`.
    recv_errors: u64,
    /// See `send_errors`.
    bus_events: u64,
}

fn truth_of(e: &Emulator<OneSyncPerPoll>) -> Truth {
    let t = e.truth();
    let c = e.counters();
    let p = t.box_pose.translation.vector;
    let q = t.box_pose.rotation.into_inner();
    let w6 = |w: &nalgebra::Vector6<f64>| [w[0], w[1], w[2], w[3], w[4], w[5]];
    Truth {
        cycles: t.cycle,
        time_s: t.time,
        box_position: [p.x, p.y, p.z],
        box_quaternion: [q.w, q.i, q.j, q.k],
        normal_force_n: t.normal_force,
        contact_wrench: [w6(&t.contact_wrench[0]), w6(&t.contact_wrench[1])],
        active_points: t.active_points,
        slip_distance_m: t.slip_distance,
        support_force_n: t.support_force,
        send_errors: c.send_errors,
        recv_errors: c.recv_errors,
        bus_events: c.bus_events,
    }
}

fn run(a: &Args) -> Result<(), String> {
    let mut cfg = Config::load(&a.config).map_err(|e| e.to_string())?;
    cfg.urdf = match &a.urdf {
        Some(u) => u.clone(),
        // The shipped configuration names the installed path; in the repository use the repo's URDF.
        None if !cfg.urdf.exists() => Path::new(REPO).join("config/robot/dual_arm.urdf"),
        None => cfg.urdf.clone(),
    };
    let scenario = match &a.scenario {
        Some(p) => Scenario::from_file(p).map_err(|e| e.to_string())?,
        None => Scenario::from_toml("name = \"clampd-emu\"\n", "(default scenario)")
            .map_err(|e| e.to_string())?,
    };
    if let Some(e) = scenario.events.first() {
        return Err(format!(
            "scenario {}: event at {} s: clampd-emu does not apply timeline events (remove [[event]])",
            scenario.name, e.at
        ));
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .map_err(|e| format!("signal {sig}: {e}"))?;
    }
    let generation = Rc::new(Cell::new(0u64));
    let mut buses = Vec::with_capacity(cfg.bus.len());
    let mut names = Vec::with_capacity(cfg.bus.len());
    for b in &cfg.bus {
        let iface = if a.vcan {
            vcan_name(&b.interface)
        } else {
            b.interface.clone()
        };
        let bus = SocketCanBus::open(&SocketCanConfig::new(&iface))
            .map_err(|e| format!("bus {} (interface {iface}): {e}", b.name))?;
        buses.push(OneSyncPerPoll {
            inner: bus,
            generation: Rc::clone(&generation),
            closed_at: None,
        });
        names.push(iface);
    }
    let mut emulator = sim::build_emulator(&cfg, &scenario, buses).map_err(|e| e.to_string())?;
    println!("clampd-emu: ready on {}", names.join(" "));
    let _ = std::io::stdout().flush();

    let epoch = std::time::Instant::now();
    let mut next_report = STATUS_EVERY;
    while !stop.load(Ordering::Relaxed) {
        let elapsed = epoch.elapsed();
        let now = Instant::from_micros(elapsed.as_micros() as u64);
        let before = emulator.counters();
        generation.set(generation.get() + 1);
        let rounds = emulator.poll(now);
        if rounds == 0 && emulator.counters() == before {
            std::thread::sleep(IDLE);
        }
        if elapsed >= next_report {
            next_report += STATUS_EVERY;
            let t = emulator.truth();
            let c = emulator.counters();
            eprintln!(
                "clampd-emu: {:.0} s: {} cycles, normal force {:.2} / {:.2} N, send errors {}, recv errors {}, bus events {}",
                elapsed.as_secs_f64(),
                t.cycle,
                t.normal_force[0],
                t.normal_force[1],
                c.send_errors,
                c.recv_errors,
                c.bus_events
            );
        }
    }
    let truth = truth_of(&emulator);
    eprintln!(
        "clampd-emu: stopped after {} cycles; normal force {:.2} / {:.2} N, slip {:.2} / {:.2} mm",
        truth.cycles,
        truth.normal_force_n[0],
        truth.normal_force_n[1],
        truth.slip_distance_m[0] * 1e3,
        truth.slip_distance_m[1] * 1e3
    );
    if let Some(path) = &a.truth {
        let text = serde_json::to_string_pretty(&truth).map_err(|e| e.to_string())?;
        std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("clampd-emu: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("clampd-emu: {e}");
            ExitCode::FAILURE
        }
    }
}
