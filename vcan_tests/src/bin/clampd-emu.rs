//! `clampd-emu`: the emulated robot (14 CiA 402 drives, 2 F/T sensors and the physics of the arms
//! and the box) on real CAN interfaces, one `SocketCanBus` per bus of the daemon's configuration, for
//! hardware-in-the-loop runs of the real `clampd` binary on vcan.
//!
//! ```text
//! clampd-emu [--config FILE] [--vcan] [--urdf FILE] [--scenario FILE] [--truth FILE]
//!            [--fault SPEC]... [--start-on-signal] [--watch-from S]
//! clampd-emu --completions SHELL | --man DIR
//! ```
//!
//! The command line is `vcan_tests::cli::EmuCli` (clap; usage errors exit 2).
//!
//! `--config`: the daemon configuration (default `config/clampd.toml` of the repository): buses,
//! nodes and CAN-level joint units. `--vcan`: map every bus interface `canN` to `vcanN`.
//! `--scenario`: a scenario file (`vcan_tests::scenario`): the box, the model mismatch and the
//! timeline. `--truth`: JSON ground truth, rewritten every 2 s and on exit (box pose, slip, contact
//! forces, cycles, box displacement in disturbance windows, the events and faults applied).
//! `--fault SPEC` (repeatable): a fault of the emulator's list, `kind=heartbeat_stop,node=4,at=1,until=3`
//! (see [`FaultSpec`]); the scenario file may hold the same as `[[fault]]` tables.
//! Runs until SIGTERM or SIGINT, then writes the truth and exits 0 (1 on a runtime error, 2 on bad
//! arguments, configuration, scenario or fault).
//!
//! **Timeline.** Scenario times and fault times are seconds of simulated time from the *timeline
//! start*: the first physics cycle, or with `--start-on-signal` the first physics cycle after
//! SIGUSR1 (so a test can let the daemon start up first). Physical events (`add_load`,
//! `box_wrench`, `link_force`, `remove_support`) are applied to the physics at their time, with the
//! same profiles as `clampd-sim` (`vcan_tests::sim`: loads placed in three pieces over 1 s, pushes
//! ramped over 0.25 s). Controller commands (`clamp`, `release`, `hold`, `tare_object`,
//! `set_squeeze`, `move_object`) are not the robot's: at their time `clampd-emu` prints
//! `clampd-emu: command at=<s> t=<s> <kind> [args]` on stdout, and whoever drives the daemon (the
//! HIL test) sends them with `clampd ctl`; they reach the daemon a few cycles later.
//!
//! **Lockstep**: the physics advances one cycle per complete SYNC round (a SYNC on every active
//! bus), so the speed of the machine does not matter; the device timers (heartbeats) run on a
//! monotonic clock. An interface that goes down (`ip link set vcanN down`) is noticed by its send
//! or receive error (ENETDOWN); until a frame arrives on it again its devices get a SYNC of their
//! own whenever the other buses deliver one (they run on, unheard, as drives on a cut bus do), so
//! the other buses keep their lockstep. Prints `clampd-emu: ready on …` on stdout once every bus is
//! open.

use std::cell::Cell;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::process::ExitCode;
use std::rc::Rc;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use can_protocol::node::SYNC_ID;
use can_protocol::{
    CanBus, Frame, Instant, Received, SocketCanBus,
    bus::{SocketCanConfig, SocketSet},
};
use clampd::cli::Seconds;
use clampd::config::Config;
use clap::Parser;
use nalgebra::{Vector3, Vector6};
use serde::Serialize;
use vcan_tests::cli::EmuCli;
use vcan_tests::emulator::{Emulator, Fault};
use vcan_tests::physics::{BoxWrench, LinkForce, Load};
use vcan_tests::scenario::{Event, EventKind, Scenario};
use vcan_tests::sim;

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
/// Longest wait on the sockets when a poll found nothing to do: the devices' timers
/// (heartbeats every 500 ms of wall time in the HIL rig) and the progress line run at least
/// this often; frames and signals end the wait at once.
const IDLE: Duration = Duration::from_millis(10);
/// Interval of the progress line on stderr and of the truth file's rewrite.
const STATUS_EVERY: Duration = Duration::from_secs(2);
/// Linux `ENETDOWN`: the interface is down.
const ENETDOWN: i32 = 100;

/// Shared between the buses of one emulator: real SYNCs delivered so far (any bus).
#[derive(Debug, Default)]
struct SyncShare {
    real_syncs: Cell<u64>,
    synthetic_syncs: Cell<u64>,
    outages: Cell<u64>,
    /// Bit b: bus b's interface is down (since its last ENETDOWN, until a frame arrives again).
    down: Cell<u64>,
    /// Bit b: bus b has frames read from its socket and not handed out yet (its socket may
    /// look idle, so the main loop must not wait).
    buffered: Cell<u64>,
}

/// A bus that delivers frames up to and including one SYNC per poll of the emulator, then reports
/// "nothing pending" until the next poll (`generation` moves on). Without it a machine slower than
/// the master's SYNC rate (a TCG guest during the daemon's start-up at the full cycle rate) keeps
/// the emulator in `poll` forever: every finished physics round finds the next SYNC queued, and the
/// device timers (heartbeats) and the loop's stop flag are never served. With it each poll runs at
/// most one round; backlog stays queued in the socket (in order), so the lockstep is unchanged.
///
/// While its interface is down (a send or receive failed with ENETDOWN, and no frame arrived
/// since) it delivers a SYNC of its own once another bus delivered a real one, so one cut bus does
/// not stop the physics of all.
struct OneSyncPerPoll {
    inner: SocketCanBus,
    generation: Rc<Cell<u64>>,
    closed_at: Option<u64>,
    share: Rc<SyncShare>,
    /// `share.real_syncs` when this bus last delivered a SYNC.
    synced_at: u64,
    down: bool,
    /// This bus's bit in `share.buffered`.
    bit: u64,
}

impl OneSyncPerPoll {
    fn went_down(&mut self, why: &str) {
        if !self.down {
            self.down = true;
            self.share.down.set(self.share.down.get() | self.bit);
            self.share.outages.set(self.share.outages.get() + 1);
            eprintln!(
                "clampd-emu: {} is down ({why}): its devices run on with SYNCs of their own",
                self.inner.name()
            );
        }
    }
}

impl CanBus for OneSyncPerPoll {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn send(&mut self, frame: &Frame) -> can_protocol::Result<()> {
        let r = self.inner.send(frame);
        if let Err(can_protocol::Error::BusOff { .. }) = &r {
            self.went_down("send: ENETDOWN");
        }
        r
    }

    fn send_batch(&mut self, frames: &[Frame]) -> (usize, can_protocol::Result<()>) {
        let (sent, r) = self.inner.send_batch(frames);
        if let Err(can_protocol::Error::BusOff { .. }) = &r {
            self.went_down("send: ENETDOWN");
        }
        (sent, r)
    }

    fn io_counters(&self) -> Option<can_protocol::bus::IoCounters> {
        CanBus::io_counters(&self.inner)
    }

    fn recv(&mut self, timeout: Duration) -> can_protocol::Result<Option<Received>> {
        if self.closed_at == Some(self.generation.get()) {
            return Ok(None);
        }
        let rx = self.inner.recv(timeout);
        let buffered = self.share.buffered.get();
        self.share.buffered.set(if self.inner.buffered() > 0 {
            buffered | self.bit
        } else {
            buffered & !self.bit
        });
        let rx = match rx {
            Ok(rx) => rx,
            Err(e) => {
                if matches!(
                    e,
                    can_protocol::Error::Io {
                        errno: Some(ENETDOWN),
                        ..
                    }
                ) {
                    self.went_down("receive: ENETDOWN");
                }
                return Err(e);
            }
        };
        match &rx {
            Some(Received::Frame(f)) => {
                if self.down {
                    self.down = false;
                    self.share.down.set(self.share.down.get() & !self.bit);
                    eprintln!("clampd-emu: {} is back", self.inner.name());
                }
                if f.id() == SYNC_ID {
                    self.closed_at = Some(self.generation.get());
                    let n = self.share.real_syncs.get() + 1;
                    self.share.real_syncs.set(n);
                    self.synced_at = n;
                }
            }
            None if self.down && self.share.real_syncs.get() > self.synced_at => {
                self.closed_at = Some(self.generation.get());
                self.synced_at = self.share.real_syncs.get();
                self.share
                    .synthetic_syncs
                    .set(self.share.synthetic_syncs.get() + 1);
                return Ok(Some(Received::Frame(Frame::empty(SYNC_ID))));
            }
            _ => {}
        }
        Ok(rx)
    }
}

/// `canN` → `vcanN`; any other name is kept.
fn vcan_name(interface: &str) -> String {
    match interface.strip_prefix("can") {
        Some(n) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => format!("vcan{n}"),
        _ => interface.to_string(),
    }
}

/// One fault of the emulator's list, its times relative to the timeline start.
///
/// Written `key=value,...` on the command line, or as a `[[fault]]` table in the scenario file,
/// with the keys: `kind` (`heartbeat_stop`, `drive_fault`, `ft_stale`, `ft_saturate`,
/// `drop_frames`, `corrupt_frames`), `at` (s), `until` (s; the end of the window, for
/// `drive_fault` when its cause clears; optional for `heartbeat_stop` and `drive_fault`: for
/// ever), `node` (heartbeat_stop, drive_fault), `code` (drive_fault: EMCY error code, default
/// 0x2310 over-current), `sensor` (0 left, 1 right), `force` (ft_saturate, N on Fz), `bus` (a
/// `[[bus]]` name, its interface, or its index) and `probability` (drop/corrupt, 0..=1).
#[derive(Debug, Clone, Copy, PartialEq)]
struct FaultSpec {
    kind: SpecKind,
    /// Start (s from the timeline start).
    at: f64,
    /// End (s from the timeline start; infinite: for ever).
    until: f64,
}

/// The kinds of [`FaultSpec`], with their parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
enum SpecKind {
    HeartbeatStop { node: u8 },
    DriveFault { node: u8, code: u16 },
    FtStale { sensor: usize },
    FtSaturate { sensor: usize, force: f64 },
    DropFrames { bus: usize, probability: f64 },
    CorruptFrames { bus: usize, probability: f64 },
}

impl FaultSpec {
    /// Parses the key/value pairs of one fault; `origin` names it in errors (`--fault 2`,
    /// `fault[0]`). Node ids and buses are checked against `cfg`.
    fn parse(kv: &BTreeMap<String, String>, origin: &str, cfg: &Config) -> Result<Self, String> {
        let bad = |key: &str, value: &str, why: &str| format!("{origin}: {key} = {value}: {why}");
        let get = |key: &str| kv.get(key).map(String::as_str);
        let need = |key: &str| get(key).ok_or_else(|| bad(key, "missing", "required"));
        let num = |key: &str| -> Result<f64, String> {
            let v = need(key)?;
            match v.parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(x),
                _ => Err(bad(key, v, "must be a finite number")),
            }
        };
        let at = num("at")?;
        if at < 0.0 {
            return Err(bad("at", &at.to_string(), "must be >= 0"));
        }
        let until = |required: bool| -> Result<f64, String> {
            match get("until") {
                None if !required => Ok(f64::INFINITY),
                _ => {
                    let u = num("until")?;
                    if u > at {
                        Ok(u)
                    } else {
                        Err(bad("until", &u.to_string(), "must be after `at`"))
                    }
                }
            }
        };
        let node = || -> Result<u8, String> {
            let v = need("node")?;
            let n: u8 = v
                .parse()
                .map_err(|_| bad("node", v, "must be a node id 1..=127"))?;
            let known =
                cfg.joint.iter().any(|j| j.node == n) || cfg.sensor.iter().any(|s| s.node == n);
            if known {
                Ok(n)
            } else {
                Err(bad(
                    "node",
                    v,
                    "no [[joint]] or [[sensor]] has this node id",
                ))
            }
        };
        let sensor = || -> Result<usize, String> {
            let v = need("sensor")?;
            match v {
                "0" | "left" => Ok(0),
                "1" | "right" => Ok(1),
                _ => Err(bad("sensor", v, "must be 0 (left) or 1 (right)")),
            }
        };
        let bus = || -> Result<usize, String> {
            let v = need("bus")?;
            if let Some(i) = cfg
                .bus
                .iter()
                .position(|b| b.name == v || b.interface == v || vcan_name(&b.interface) == v)
            {
                return Ok(i);
            }
            match v.parse::<usize>() {
                Ok(i) if i < cfg.bus.len() => Ok(i),
                _ => Err(bad("bus", v, "not a [[bus]] name, interface or index")),
            }
        };
        let probability = || -> Result<f64, String> {
            let p = num("probability")?;
            if (0.0..=1.0).contains(&p) {
                Ok(p)
            } else {
                Err(bad("probability", &p.to_string(), "must lie in [0, 1]"))
            }
        };
        let kind = need("kind")?;
        let allowed: &[&str] = match kind {
            "heartbeat_stop" => &["kind", "at", "until", "node"],
            "drive_fault" => &["kind", "at", "until", "node", "code"],
            "ft_stale" => &["kind", "at", "until", "sensor"],
            "ft_saturate" => &["kind", "at", "until", "sensor", "force"],
            "drop_frames" | "corrupt_frames" => &["kind", "at", "until", "bus", "probability"],
            other => {
                return Err(bad(
                    "kind",
                    other,
                    "unknown (heartbeat_stop, drive_fault, ft_stale, ft_saturate, drop_frames, corrupt_frames)",
                ));
            }
        };
        if let Some(k) = kv.keys().find(|k| !allowed.contains(&k.as_str())) {
            return Err(bad(k, &kv[k], "not a key of this kind of fault"));
        }
        let (kind, until) = match kind {
            "heartbeat_stop" => (SpecKind::HeartbeatStop { node: node()? }, until(false)?),
            "drive_fault" => {
                let n = node()?;
                if !cfg.joint.iter().any(|j| j.node == n) {
                    return Err(bad("node", &n.to_string(), "not the node of a drive"));
                }
                let code = match get("code") {
                    None => 0x2310,
                    Some(v) => {
                        let parsed = match v.strip_prefix("0x").or_else(|| v.strip_prefix("0X")) {
                            Some(h) => u16::from_str_radix(h, 16).ok(),
                            None => v.parse().ok(),
                        };
                        parsed.ok_or_else(|| bad("code", v, "must be a 16-bit EMCY code"))?
                    }
                };
                (SpecKind::DriveFault { node: n, code }, until(false)?)
            }
            "ft_stale" => (SpecKind::FtStale { sensor: sensor()? }, until(true)?),
            "ft_saturate" => (
                SpecKind::FtSaturate {
                    sensor: sensor()?,
                    force: num("force")?,
                },
                until(true)?,
            ),
            "drop_frames" => (
                SpecKind::DropFrames {
                    bus: bus()?,
                    probability: probability()?,
                },
                until(true)?,
            ),
            _ => (
                SpecKind::CorruptFrames {
                    bus: bus()?,
                    probability: probability()?,
                },
                until(true)?,
            ),
        };
        Ok(FaultSpec { kind, at, until })
    }

    /// The emulator's fault, its times moved by `t0` (the world time of the timeline start).
    fn to_fault(self, t0: f64) -> Fault {
        let (at, until) = (self.at + t0, self.until + t0);
        match self.kind {
            SpecKind::HeartbeatStop { node } => Fault::HeartbeatStop { node, at, until },
            SpecKind::DriveFault { node, code } => Fault::DriveFault {
                node,
                code,
                at,
                clears: until,
            },
            SpecKind::FtStale { sensor } => Fault::FtStale { sensor, at, until },
            SpecKind::FtSaturate { sensor, force } => Fault::FtSaturate {
                sensor,
                force,
                at,
                until,
            },
            SpecKind::DropFrames { bus, probability } => Fault::DropFrames {
                bus,
                probability,
                at,
                until,
            },
            SpecKind::CorruptFrames { bus, probability } => Fault::CorruptFrames {
                bus,
                probability,
                at,
                until,
            },
        }
    }

    /// E.g. `heartbeat_stop node 4 from 1 s to 3 s`.
    fn label(&self) -> String {
        let win = if self.until.is_finite() {
            format!("from {} s to {} s", self.at, self.until)
        } else {
            format!("from {} s", self.at)
        };
        let what = match self.kind {
            SpecKind::HeartbeatStop { node } => format!("heartbeat_stop node {node}"),
            SpecKind::DriveFault { node, code } => {
                format!("drive_fault node {node} code {code:#06x}")
            }
            SpecKind::FtStale { sensor } => format!("ft_stale sensor {sensor}"),
            SpecKind::FtSaturate { sensor, force } => {
                format!("ft_saturate sensor {sensor} +{force} N")
            }
            SpecKind::DropFrames { bus, probability } => {
                format!("drop_frames bus {bus} p={probability}")
            }
            SpecKind::CorruptFrames { bus, probability } => {
                format!("corrupt_frames bus {bus} p={probability}")
            }
        };
        format!("{what} {win}")
    }
}

/// Reads a scenario file: its `[[fault]]` tables (this program's) and the rest (the scenario
/// parser's, `vcan_tests::scenario`).
fn read_scenario(path: &Path, cfg: &Config) -> Result<(Scenario, Vec<FaultSpec>), String> {
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| format!("scenario {origin}: {e}"))?;
    let mut table: toml::Table =
        toml::from_str(&text).map_err(|e| format!("scenario {origin}: {e}"))?;
    let mut faults = Vec::new();
    if let Some(list) = table.remove("fault") {
        let list = list.as_array().ok_or_else(|| {
            format!("scenario {origin}: `fault` must be an array of tables ([[fault]])")
        })?;
        for (i, entry) in list.iter().enumerate() {
            let t = entry
                .as_table()
                .ok_or_else(|| format!("scenario {origin}: fault[{i}] is not a table"))?;
            let kv = t
                .iter()
                .map(|(k, v)| {
                    let s = match v {
                        toml::Value::String(s) => s.clone(),
                        other => other.to_string(),
                    };
                    (k.clone(), s)
                })
                .collect();
            faults.push(FaultSpec::parse(
                &kv,
                &format!("scenario {origin}: fault[{i}]"),
                cfg,
            )?);
        }
    }
    let rest = if faults.is_empty() {
        text
    } else {
        toml::to_string(&table).map_err(|e| format!("scenario {origin}: {e}"))?
    };
    let scenario = Scenario::from_toml(&rest, &origin).map_err(|e| e.to_string())?;
    Ok((scenario, faults))
}

/// An event as applied, for the truth file.
#[derive(Debug, Clone, Serialize)]
struct Applied {
    /// Its time on the timeline (s).
    at: f64,
    /// Timeline time of the cycle it was applied in (s).
    applied_s: f64,
    /// What (the scenario's label, or `command <kind>`).
    what: String,
}

/// The scenario's timeline on the emulated world: physical events, controller command
/// announcements, disturbance profiles, and the box displacement in disturbance windows.
struct Timeline {
    events: Vec<Event>,
    faults: Vec<FaultSpec>,
    next: usize,
    /// World time of the timeline start.
    t0: Option<f64>,
    /// World time the disturbances were last applied for.
    applied_for: f64,
    pending_loads: Vec<(f64, f64)>,
    box_top: f64,
    /// Link frames of the `link_force` events (index into `events`).
    link_frames: Vec<Option<control::model::FrameId>>,
    windows: sim::WindowDisplacement,
    applied: Vec<Applied>,
}

impl Timeline {
    fn new(
        scenario: &Scenario,
        faults: Vec<FaultSpec>,
        world: &vcan_tests::physics::World,
    ) -> Result<Self, String> {
        let mut link_frames = Vec::with_capacity(scenario.events.len());
        for (i, e) in scenario.events.iter().enumerate() {
            link_frames.push(match &e.kind {
                EventKind::LinkForce { link, .. } => {
                    Some(world.model().frame(link).map_err(|_| {
                        format!(
                            "scenario {}: event[{i}].link = {link:?}: no such link in the URDF",
                            scenario.name
                        )
                    })?)
                }
                _ => None,
            });
        }
        Ok(Timeline {
            events: scenario.events.clone(),
            faults,
            next: 0,
            t0: None,
            applied_for: f64::NEG_INFINITY,
            pending_loads: Vec::new(),
            box_top: scenario.object.size[2] / 2.0,
            link_frames,
            windows: sim::WindowDisplacement::new(scenario),
            applied: Vec::new(),
        })
    }

    /// Starts the timeline at the current world time: the faults go into the emulator's list.
    fn start<B: CanBus>(&mut self, e: &mut Emulator<B>) {
        let t0 = e.world().time();
        self.t0 = Some(t0);
        for f in &self.faults {
            e.add_fault(f.to_fault(t0));
            println!("clampd-emu: fault scheduled: {}", f.label());
        }
        println!(
            "clampd-emu: timeline started at cycle {} (world time {t0:.3} s)",
            e.truth().cycle
        );
        let _ = std::io::stdout().flush();
    }

    /// Timeline time now (s), if started.
    fn time<B: CanBus>(&self, e: &Emulator<B>) -> Option<f64> {
        self.t0.map(|t0| e.world().time() - t0)
    }

    /// Applies everything due for the coming physics cycle (once per cycle).
    fn before_cycle<B: CanBus>(&mut self, e: &mut Emulator<B>, dt: f64) -> Result<(), String> {
        let Some(t0) = self.t0 else { return Ok(()) };
        let now_world = e.world().time();
        if now_world <= self.applied_for {
            return Ok(());
        }
        self.applied_for = now_world;
        let t = now_world - t0;
        while self.next < self.events.len() && self.events[self.next].at <= t + 1e-9 {
            let ev = self.events[self.next].clone();
            self.next += 1;
            let what = match &ev.kind {
                EventKind::RemoveSupport => {
                    e.world_mut().set_support(false);
                    Some(ev.label())
                }
                EventKind::AddLoad { mass } => {
                    for k in 0..sim::LOAD_STEPS {
                        let at = t + sim::LOAD_PLACING_S * k as f64 / (sim::LOAD_STEPS - 1) as f64;
                        self.pending_loads.push((at, mass / sim::LOAD_STEPS as f64));
                    }
                    Some(ev.label())
                }
                EventKind::BoxWrench { .. } | EventKind::LinkForce { .. } => None,
                cmd => {
                    let args = match cmd {
                        EventKind::Clamp => "clamp".to_string(),
                        EventKind::Release => "release".to_string(),
                        EventKind::Hold => "hold".to_string(),
                        EventKind::TareObject => "tare_object".to_string(),
                        EventKind::ExpectLoad { mass } => format!("expect_load {mass}"),
                        EventKind::SetSqueeze { mode } => {
                            format!("set_squeeze {}", format!("{mode:?}").to_lowercase())
                        }
                        EventKind::MoveObject { offset } => {
                            format!("move_object {} {} {}", offset[0], offset[1], offset[2])
                        }
                        _ => unreachable!("physical events are matched above"),
                    };
                    println!("clampd-emu: command at={} t={t:.3} {args}", ev.at);
                    let _ = std::io::stdout().flush();
                    Some(format!("command {args}"))
                }
            };
            if let Some(what) = what {
                self.applied.push(Applied {
                    at: ev.at,
                    applied_s: t,
                    what,
                });
            }
        }
        while let Some(i) = self
            .pending_loads
            .iter()
            .position(|&(at, _)| at <= t + 1e-9)
        {
            let (_, m) = self.pending_loads.swap_remove(i);
            // An 8 × 8 × 4 cm block standing on the top face (as clampd-sim places it).
            let inertia = m * (0.08f64.powi(2) + 0.04f64.powi(2)) / 12.0;
            let load = Load {
                mass: m,
                offset: [0.0, 0.0, self.box_top + 0.02],
                inertia: [inertia, inertia, m * 2.0 * 0.08f64.powi(2) / 12.0],
            };
            e.world_mut()
                .add_load(&load)
                .map_err(|err| format!("load of {m} kg: {err}"))?;
        }
        // Windowed disturbances with a trapezoidal profile, for the coming cycle.
        e.world_mut().clear_box_wrenches();
        e.world_mut().clear_link_forces();
        for (i, ev) in self.events.iter().enumerate() {
            let Some(until) = ev.until else { continue };
            if !(t >= ev.at && t < until) {
                continue;
            }
            let k = sim::push_profile(t, ev.at, until);
            let r = match (&ev.kind, self.link_frames[i]) {
                (EventKind::BoxWrench { wrench }, _) => e.world_mut().add_box_wrench(BoxWrench {
                    wrench: Vector6::from_column_slice(wrench) * k,
                    start: now_world,
                    end: now_world + dt,
                }),
                (EventKind::LinkForce { point, force, .. }, Some(frame)) => {
                    e.world_mut().add_link_force(LinkForce {
                        frame,
                        point: Vector3::from_column_slice(point),
                        force: Vector3::from_column_slice(force) * k,
                        start: now_world,
                        end: now_world + dt,
                    })
                }
                _ => Ok(()),
            };
            r.map_err(|err| format!("event {}: {err}", ev.label()))?;
        }
        Ok(())
    }

    /// Box displacement within the disturbance windows (relative to each window's start), after
    /// a physics cycle: the measures of `clampd-sim`'s report.
    fn after_cycle<B: CanBus>(&mut self, e: &Emulator<B>) {
        let Some(t) = self.time(e) else { return };
        self.windows
            .observe(t, &e.truth().box_pose.translation.vector);
    }
}

/// The ground truth written by `--truth` (SI units, base frame).
#[derive(Debug, Serialize)]
struct Truth {
    /// Physics cycles run (= complete SYNC rounds).
    cycles: u64,
    /// Simulated time (s).
    time_s: f64,
    /// Timeline time (s; null before the timeline started).
    timeline_s: Option<f64>,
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
    /// Largest box displacement during windows of forces on the arms only (m).
    box_displacement_arm_only_m: f64,
    /// Largest box displacement during windows of a wrench on the box (m).
    box_displacement_box_push_m: f64,
    /// Timeline events applied (physical) or announced (controller commands).
    events: Vec<Applied>,
    /// Faults scheduled (times from the timeline start).
    faults: Vec<String>,
    /// Emulator counters.
    send_errors: u64,
    /// See `send_errors`.
    recv_errors: u64,
    /// See `send_errors`.
    bus_events: u64,
    /// Frames dropped by fault injection.
    frames_dropped: u64,
    /// Frames corrupted by fault injection.
    frames_corrupted: u64,
    /// Heartbeats suppressed by fault injection.
    heartbeats_suppressed: u64,
    /// Interface outages seen (ENETDOWN).
    bus_outages: u64,
    /// SYNCs a down bus's devices got from the emulator itself.
    synthetic_syncs: u64,
    /// Controlwords that drop torque (disable voltage, shutdown, switch on, fault reset) the
    /// drives applied while they held (Operation enabled or Quick stop active), all drives.
    holding_torque_off_commands: u64,
    /// Quick stops the drives applied while holding, all drives.
    holding_quick_stops: u64,
    /// What `--watch-from` tracks (null without it, or before its time).
    watch: Option<Watch>,
    /// Each drive (model order): its CiA 402 state and its reactions to losing the master.
    drives: Vec<DriveTruth>,
    /// The true joint angles (rad, model order).
    joint_positions_rad: Vec<f64>,
}

/// One drive's state and its heartbeat consumer's record (0x1016 / 0x6007, issue 15 item 4).
#[derive(Debug, Clone, Serialize)]
struct DriveTruth {
    /// The drive model (`Clampd`, `ElmoLike`), as its joint's description named it.
    variant: String,
    /// CiA 402 state (`OperationEnabled`, `QuickStopActive`, ...).
    state: String,
    /// Heartbeat consumer timeouts so far (each one a reaction per 0x6007).
    heartbeat_losses: u64,
    /// Reactions to an aborted connection (0x6007) so far.
    connection_aborts: u64,
    /// Wall time of the last heartbeat consumer timeout, seconds since the Unix epoch (null:
    /// none yet): a test compares it with the time it killed the master.
    last_heartbeat_loss_unix_s: Option<f64>,
}

/// Notes when each drive's heartbeat consumer times out (the loop looks every pass: at least
/// every `IDLE`).
#[derive(Debug, Default)]
struct LossClock {
    seen: Vec<u64>,
    at: Vec<Option<f64>>,
}

impl LossClock {
    /// Whether a drive timed out since the last look.
    fn observe<B: CanBus>(&mut self, e: &Emulator<B>) -> bool {
        let n = vcan_tests::physics::NJ;
        if self.seen.len() != n {
            self.seen = vec![0; n];
            self.at = vec![None; n];
        }
        let mut changed = false;
        for j in 0..n {
            let losses = e.drive(j).map_or(0, |d| d.heartbeat_losses());
            if losses != self.seen[j] {
                self.seen[j] = losses;
                self.at[j] = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .ok()
                    .map(|d| d.as_secs_f64());
                changed = true;
            }
        }
        changed
    }
}

/// Extremes from the `--watch-from` time on, every physics cycle.
#[derive(Debug, Clone, Copy, Serialize)]
struct Watch {
    /// Timeline time the watch started (s).
    from_s: f64,
    /// Physics cycles watched.
    cycles: u64,
    /// Smallest normal force of each pad (N).
    min_normal_force_n: [f64; 2],
    /// Largest change of one joint's target between two cycles (rad).
    max_target_step_rad: f64,
    /// The joint of that step (model order).
    max_target_step_joint: usize,
    /// Largest true angle of each joint (rad, model order).
    max_joint_positions_rad: [f64; vcan_tests::physics::NJ],
    #[serde(skip)]
    last_targets: Option<vcan_tests::physics::JVec>,
}

impl Watch {
    fn observe<B: CanBus>(&mut self, e: &Emulator<B>) {
        let t = e.truth();
        for i in 0..2 {
            self.min_normal_force_n[i] = self.min_normal_force_n[i].min(t.normal_force[i]);
        }
        for (m, q) in self.max_joint_positions_rad.iter_mut().zip(t.q.iter()) {
            *m = m.max(*q);
        }
        let targets = *e.world().targets();
        if let Some(last) = self.last_targets {
            for j in 0..targets.len() {
                let d = (targets[j] - last[j]).abs();
                if d > self.max_target_step_rad {
                    self.max_target_step_rad = d;
                    self.max_target_step_joint = j;
                }
            }
        }
        self.last_targets = Some(targets);
        self.cycles += 1;
    }
}

fn truth_of(
    e: &Emulator<OneSyncPerPoll>,
    tl: &Timeline,
    share: &SyncShare,
    watch: Option<Watch>,
    losses: &LossClock,
) -> Truth {
    let t = e.truth();
    let c = e.counters();
    let mut held = can_protocol::cia402::HoldingCommands::default();
    for j in 0..vcan_tests::physics::NJ {
        if let Some(h) = e.drive(j).map(|d| d.drive().holding_commands()) {
            held.disable_voltage += h.disable_voltage;
            held.shutdown += h.shutdown;
            held.switch_on += h.switch_on;
            held.fault_reset += h.fault_reset;
            held.quick_stop += h.quick_stop;
        }
    }
    let p = t.box_pose.translation.vector;
    let q = t.box_pose.rotation.into_inner();
    let w6 = |w: &nalgebra::Vector6<f64>| [w[0], w[1], w[2], w[3], w[4], w[5]];
    Truth {
        cycles: t.cycle,
        time_s: t.time,
        timeline_s: tl.time(e),
        box_position: [p.x, p.y, p.z],
        box_quaternion: [q.w, q.i, q.j, q.k],
        normal_force_n: t.normal_force,
        contact_wrench: [w6(&t.contact_wrench[0]), w6(&t.contact_wrench[1])],
        active_points: t.active_points,
        slip_distance_m: t.slip_distance,
        support_force_n: t.support_force,
        box_displacement_arm_only_m: tl.windows.arm_only_max(),
        box_displacement_box_push_m: tl.windows.box_push_max(),
        events: tl.applied.clone(),
        faults: tl.faults.iter().map(FaultSpec::label).collect(),
        send_errors: c.send_errors,
        recv_errors: c.recv_errors,
        bus_events: c.bus_events,
        frames_dropped: c.dropped,
        frames_corrupted: c.corrupted,
        heartbeats_suppressed: c.heartbeats_suppressed,
        bus_outages: share.outages.get(),
        synthetic_syncs: share.synthetic_syncs.get(),
        holding_torque_off_commands: held.torque_off(),
        holding_quick_stops: held.quick_stop,
        watch,
        drives: (0..vcan_tests::physics::NJ)
            .filter_map(|j| e.drive(j).map(|d| (j, d)))
            .map(|(j, d)| DriveTruth {
                variant: format!("{:?}", e.config().variants[j]),
                state: format!("{:?}", d.state()),
                heartbeat_losses: d.heartbeat_losses(),
                connection_aborts: d.connection_aborts(),
                last_heartbeat_loss_unix_s: losses.at.get(j).copied().flatten(),
            })
            .collect(),
        joint_positions_rad: t.q.iter().copied().collect(),
    }
}

/// Writes the truth atomically (a reader never sees half a file).
fn write_truth(path: &Path, truth: &Truth) -> Result<(), String> {
    let text = serde_json::to_string_pretty(truth).map_err(|e| e.to_string())?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))
}

/// What the files and arguments describe, validated.
struct Prepared {
    cfg: Config,
    scenario: Scenario,
    faults: Vec<FaultSpec>,
    /// `--external-node`: joints (model order) whose drive is another device.
    external: [bool; vcan_tests::physics::NJ],
}

/// Reads and validates the configuration, the scenario and the faults (errors: exit 2).
fn prepare(a: &EmuCli) -> Result<Prepared, String> {
    let mut cfg = Config::load(&a.setup.config).map_err(|e| e.to_string())?;
    cfg.urdf = match &a.setup.urdf {
        Some(u) => u.clone(),
        // The shipped configuration names the installed path; in the repository use the repo's URDF.
        None if !cfg.urdf.exists() => Path::new(REPO).join("config/robot/dual_arm.urdf"),
        None => cfg.urdf.clone(),
    };
    let (scenario, mut faults) = match &a.scenario {
        Some(p) => read_scenario(p, &cfg)?,
        None => (
            Scenario::from_toml("name = \"clampd-emu\"\n", "(default scenario)")
                .map_err(|e| e.to_string())?,
            Vec::new(),
        ),
    };
    for (i, spec) in a.faults.iter().enumerate() {
        faults.push(FaultSpec::parse(
            &spec.0,
            &format!("--fault {}", i + 1),
            &cfg,
        )?);
    }
    let mut external = [false; vcan_tests::physics::NJ];
    for &node in &a.external_nodes {
        let Some(j) = cfg.joint.iter().position(|j| j.node == node) else {
            return Err(format!(
                "--external-node {node}: no [[joint]] has this node id"
            ));
        };
        let name = &cfg.joint[j].name;
        let Some(k) = sim::joint_index(&cfg, name) else {
            return Err(format!(
                "--external-node {node}: joint {name} is not in the robot model"
            ));
        };
        external[k] = true;
    }
    Ok(Prepared {
        cfg,
        scenario,
        faults,
        external,
    })
}

fn run(a: &EmuCli, p: Prepared) -> Result<(), String> {
    let Prepared {
        cfg,
        scenario,
        faults,
        external,
    } = p;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .map_err(|e| format!("signal {sig}: {e}"))?;
    }
    let trigger = Arc::new(AtomicBool::new(!a.start_on_signal));
    if a.start_on_signal {
        signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&trigger))
            .map_err(|e| format!("signal SIGUSR1: {e}"))?;
    }
    let generation = Rc::new(Cell::new(0u64));
    let share = Rc::new(SyncShare::default());
    let mut buses = Vec::with_capacity(cfg.bus.len());
    let mut names = Vec::with_capacity(cfg.bus.len());
    // One ppoll on every bus's socket: the loop sleeps until a frame comes (or IDLE passes),
    // and each bus reads its socket only when it is readable.
    let mut set = SocketSet::new();
    for (i, b) in cfg.bus.iter().enumerate() {
        let iface = if a.vcan {
            vcan_name(&b.interface)
        } else {
            b.interface.clone()
        };
        let mut bus = SocketCanBus::open(&SocketCanConfig::new(&iface))
            .map_err(|e| format!("bus {} (interface {iface}): {e}", b.name))?;
        set.join(&mut bus)
            .ok_or_else(|| format!("bus {}: more than 64 buses", b.name))?;
        buses.push(OneSyncPerPoll {
            inner: bus,
            generation: Rc::clone(&generation),
            closed_at: None,
            share: Rc::clone(&share),
            synced_at: 0,
            down: false,
            bit: 1u64 << i,
        });
        names.push(iface);
    }
    let mut emulator =
        sim::build_emulator_with(&cfg, &scenario, buses, external).map_err(|e| e.to_string())?;
    let mut timeline = Timeline::new(&scenario, faults, &emulator.world())?;
    let dt = cfg.period().as_secs_f64();
    println!("clampd-emu: ready on {}", names.join(" "));
    let _ = std::io::stdout().flush();

    let epoch = std::time::Instant::now();
    let mut next_report = STATUS_EVERY;
    // (bus system calls, physics cycles) at the last progress line.
    let mut last_io = (0u64, 0u64);
    let mut watch: Option<Watch> = None;
    let mut losses = LossClock::default();
    let mut result = Ok(());
    while !stop.load(Ordering::Relaxed) {
        let elapsed = epoch.elapsed();
        let now = Instant::from_micros(elapsed.as_micros() as u64);
        if timeline.t0.is_none() && trigger.load(Ordering::Relaxed) {
            timeline.start(&mut emulator);
        }
        if let Err(e) = timeline.before_cycle(&mut emulator, dt) {
            result = Err(e);
            break;
        }
        let before = emulator.counters();
        generation.set(generation.get() + 1);
        let rounds = emulator.poll(now);
        if rounds > 0 {
            timeline.after_cycle(&emulator);
            if let (Some(Seconds(from)), Some(t)) = (a.watch_from, timeline.time(&emulator))
                && t >= from
            {
                watch
                    .get_or_insert(Watch {
                        from_s: t,
                        cycles: 0,
                        min_normal_force_n: [f64::INFINITY; 2],
                        max_target_step_rad: 0.0,
                        max_target_step_joint: 0,
                        max_joint_positions_rad: [f64::NEG_INFINITY; vcan_tests::physics::NJ],
                        last_targets: None,
                    })
                    .observe(&emulator);
            }
        }
        // Wait on the sockets of the buses that can take frames now (not those holding the
        // next cycle's frame until the round completes): at once after a round or while
        // frames are buffered, otherwise until a frame comes or IDLE passes.
        let mut wanted = 0u64;
        for b in 0..names.len() {
            if !emulator.holding(b) {
                wanted |= 1u64 << b;
            }
        }
        // A bus whose interface went down had its readiness cleared by the ENETDOWN error, and
        // the wait below may leave it out (a bus holding a frame): read it on every pass until a
        // frame arrives again, or it never sees its interface come back.
        if share.down.get() != 0 {
            set.mark_all();
        }
        let idle =
            rounds == 0 && emulator.counters() == before && share.buffered.get() & wanted == 0;
        if set
            .wait(if idle { IDLE } else { Duration::ZERO }, wanted)
            .is_err()
        {
            set.mark_all();
            std::thread::sleep(Duration::from_micros(100));
        }
        // A drive that lost the master's heartbeat: the truth at once (a test waits for it).
        if losses.observe(&emulator)
            && let Some(path) = &a.truth
        {
            write_truth(
                path,
                &truth_of(&emulator, &timeline, &share, watch, &losses),
            )?;
        }
        if elapsed >= next_report {
            next_report += STATUS_EVERY;
            let t = emulator.truth();
            let c = emulator.counters();
            // System calls per physics cycle since the last line (bus I/O and waits).
            let calls = emulator.bus_io().map_or(0, |io| io.calls()) + set.polls();
            let per_cycle = match t.cycle.checked_sub(last_io.1) {
                Some(d) if d > 0 => format!("{:.1}", (calls - last_io.0) as f64 / d as f64),
                _ => "-".to_string(),
            };
            last_io = (calls, t.cycle);
            eprintln!(
                "clampd-emu: {:.0} s: {} cycles, {per_cycle} bus system calls per cycle, timeline {}, normal force {:.2} / {:.2} N, send errors {}, recv errors {}, bus events {}",
                elapsed.as_secs_f64(),
                t.cycle,
                timeline
                    .time(&emulator)
                    .map_or("not started".to_string(), |t| format!("{t:.3} s")),
                t.normal_force[0],
                t.normal_force[1],
                c.send_errors,
                c.recv_errors,
                c.bus_events
            );
            if let Some(path) = &a.truth {
                write_truth(
                    path,
                    &truth_of(&emulator, &timeline, &share, watch, &losses),
                )?;
            }
        }
    }
    let truth = truth_of(&emulator, &timeline, &share, watch, &losses);
    if let Some(io) = emulator.bus_io() {
        let n = truth.cycles.max(1) as f64;
        eprintln!(
            "clampd-emu: bus I/O: {:.1} system calls per cycle over {} cycles, start-up included (recvmmsg {:.1}, send {:.1}, ppoll {:.1}; frames in {:.1}, out {:.1})",
            (io.calls() + set.polls()) as f64 / n,
            truth.cycles,
            io.recv_calls as f64 / n,
            io.send_calls as f64 / n,
            set.polls() as f64 / n,
            io.frames_received as f64 / n,
            io.frames_sent as f64 / n,
        );
    }
    eprintln!(
        "clampd-emu: stopped after {} cycles; normal force {:.2} / {:.2} N, slip {:.2} / {:.2} mm",
        truth.cycles,
        truth.normal_force_n[0],
        truth.normal_force_n[1],
        truth.slip_distance_m[0] * 1e3,
        truth.slip_distance_m[1] * 1e3
    );
    if let Some(path) = &a.truth {
        write_truth(path, &truth)?;
    }
    result
}

fn main() -> ExitCode {
    // Usage errors exit 2, --help and --version 0 (clap).
    let args = EmuCli::parse();
    if let Some(code) = args.generate.run::<EmuCli>() {
        return code;
    }
    let prepared = match prepare(&args) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("clampd-emu: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&args, prepared) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("clampd-emu: {e}");
            ExitCode::FAILURE
        }
    }
}
