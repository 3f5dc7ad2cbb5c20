//! Closed-loop simulation: the daemon's own cyclic engine and CANopen master — the code that runs on
//! the robot — against the emulated robot over the in-memory bus, in simulated time.
//!
//! The engine's [`Pump`] is the emulator: whenever the engine waits for the bus, the emulator
//! processes the frames sent so far (SYNC → one physics cycle → TPDOs), so the loop is lockstep and
//! deterministic and runs as fast as the machine allows. By default the physics of the next cycle
//! runs ahead on a second thread while the engine computes the current one (pipelining, see
//! [`Simulation::set_pipelined`]); results are bit-for-bit those of the sequential loop. A run follows a [`Scenario`]: operator
//! commands and physical events at their times; the result is a [`Report`] (the paper's outcome
//! measures, JSON) and optionally a telemetry file (CSV with its sidecar, or MCAP for a `.mcap`
//! path) with every controller quantity and the ground truth.

use std::path::Path;
use std::time::Duration;

use crate::physics::NJ;
use can_protocol::{Instant, MemoryBus, MemoryPort};
use clampd::config::Config;
use clampd::engine::{Engine, EngineError, Pump};
use clampd::rt::{Command, CycleOutcome, EngineState, Severity};
use clampd::telemetry::{Event as TelemetryEvent, FileWriter, Metadata, Schema, Source};
use control::config::{ForceMode, Redundancy};
use control::model::DualArmModel;
use control::{ControllerConfig, Phase};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::Serialize;

use crate::emulator::{
    DeviceKind, Emulator, EmulatorConfig, EmulatorTiming, FtProtocol, Placement, Topology,
};
use crate::physics::{BoxWrench, FtParams, LinkForce, LinkOffset, Load, World, WorldParams, setup};
use crate::scenario::{Event, EventKind, Scenario, SqueezeMode, Strategy};

/// A simulation could not be set up or run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The emulator rejected a parameter.
    #[error("emulator: {0}")]
    Emulator(#[from] crate::EmulatorError),
    /// The engine failed (start-up or configuration).
    #[error("engine: {0}")]
    Engine(#[from] EngineError),
    /// The robot model could not be loaded.
    #[error("robot model: {0}")]
    Model(#[from] control::model::ModelError),
    /// The telemetry file could not be written.
    #[error("telemetry: {0}")]
    Telemetry(#[from] clampd::telemetry::TelemetryError),
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The scenario file is invalid.
    #[error("{0}")]
    ScenarioFile(#[from] crate::scenario::ScenarioError),
    /// A measure of the run is not a finite number (the physics diverged): the report is not
    /// written with `null` in its place.
    #[error("report: `{field}` is not a finite number (the simulation diverged)")]
    NonFinite {
        /// The report field, e.g. `max_box_displacement_box_push_m`.
        field: String,
    },
    /// The scenario does not fit the robot (e.g. an unknown link).
    #[error("scenario: key `{key}` = {value}: {reason}")]
    Scenario {
        /// The key.
        key: String,
        /// The value.
        value: String,
        /// Why.
        reason: &'static str,
    },
}

/// The engine's pump in simulation: the emulated robot, in simulated time, and the physical side of
/// the scenario (applied to the world cycle by cycle, before the physics of that cycle runs).
#[derive(Debug)]
pub struct SimPump {
    emulator: Emulator<MemoryPort>,
    now: Instant,
    script: WorldScript,
    /// The last scenario cycle whose physical events are applied to the world.
    prepared: Option<u64>,
    /// The scenario cycle whose SYNC round comes next (set per cycle by the simulation).
    cycle_k: Option<u64>,
    /// The physics of cycles below this one may run ahead (the end of the current run).
    ahead_before: u64,
    /// A scenario error met while preparing a cycle ahead; returned with that cycle.
    error: Option<SimError>,
    /// Wall time spent inside the pump (the emulator's side of the loop).
    busy: Duration,
}

impl SimPump {
    /// The emulator.
    pub fn emulator(&self) -> &Emulator<MemoryPort> {
        &self.emulator
    }
    /// The emulator, mutable (scenario events).
    pub fn emulator_mut(&mut self) -> &mut Emulator<MemoryPort> {
        &mut self.emulator
    }
    /// Moves simulated time forward to `t` (never backwards).
    pub fn advance_to(&mut self, t: Instant) {
        if t > self.now {
            self.now = t;
        }
    }

    /// Wall time spent inside the pump so far: the emulator's CANopen side, and its physics where
    /// that ran on this thread or was waited for.
    pub fn busy(&self) -> Duration {
        self.busy
    }

    /// Applies the physical events of scenario cycle `k` to the world unless already done.
    fn prepare(&mut self, k: u64) -> Result<(), SimError> {
        if self.prepared == Some(k) {
            return Ok(());
        }
        self.prepared = Some(k);
        self.script.prepare(&mut self.emulator.world_mut(), k)
    }

    /// After the SYNC round of cycle k: apply the physical events of cycle k+1 and start its physics
    /// on the worker, so it runs while the engine computes cycle k.
    fn run_ahead(&mut self) {
        let Some(k) = self.cycle_k.take() else {
            return;
        };
        let next = k + 1;
        if !self.emulator.pipelined() || next >= self.ahead_before {
            return;
        }
        match self.prepare(next) {
            Ok(()) => {
                self.emulator.start_next_step();
            }
            Err(e) => self.error = Some(e),
        }
    }
}

impl Pump for SimPump {
    fn now(&mut self) -> Instant {
        self.now
    }

    fn wait_until(&mut self, until: Instant) -> Instant {
        let started = std::time::Instant::now();
        // Frames may be pending: let the emulator answer at the current time first.
        let before = self.emulator.counters();
        let mut rounds = self.emulator.poll(self.now);
        if self.emulator.counters() == before {
            self.advance_to(until);
            rounds += self.emulator.poll(self.now);
        }
        if rounds > 0 {
            self.run_ahead();
        }
        self.busy += started.elapsed();
        self.now
    }
}

/// The emulated robot in lockstep with the engine, without a scenario script: frames are answered
/// at the current time, else time moves on to the engine's deadline. For engine tests that drive
/// the start-up and the cycles themselves (`pace_heartbeat`, `daemon_ft_calibration`,
/// `startup_missing_nodes`).
#[derive(Debug)]
pub struct Lockstep {
    /// The emulated robot.
    pub emulator: Emulator<MemoryPort>,
    /// The current (simulated) time.
    pub now: Instant,
}

impl Pump for Lockstep {
    fn now(&mut self) -> Instant {
        self.now
    }

    fn wait_until(&mut self, until: Instant) -> Instant {
        let before = self.emulator.counters();
        self.emulator.poll(self.now);
        if self.emulator.counters() == before {
            if until > self.now {
                self.now = until;
            }
            self.emulator.poll(self.now);
        }
        self.now
    }
}

/// The physical side of a scenario: support removal, loads placed by hand, pushes on the box and
/// forces on the arms, applied to the world for one cycle at a time.
#[derive(Debug)]
struct WorldScript {
    events: Vec<Event>,
    next: usize,
    pending_loads: Vec<(f64, f64)>,
    box_size: [f64; 3],
    cycle: Duration,
}

impl WorldScript {
    fn new(scenario: &Scenario, cycle: Duration) -> Self {
        WorldScript {
            events: scenario.events.clone(),
            next: 0,
            pending_loads: Vec::with_capacity(LOAD_STEPS * scenario.events.len()),
            box_size: scenario.object.size,
            cycle,
        }
    }

    /// Scenario cycle `k`: the physical events due (from the cursor on), the loads being placed and
    /// the disturbance profiles, for the physics step that ends at the cycle's SYNC.
    fn prepare(&mut self, world: &mut World, k: u64) -> Result<(), SimError> {
        let t = k as f64 * self.cycle.as_secs_f64();
        while self.next < self.events.len() && self.events[self.next].at <= t + 1e-9 {
            match self.events[self.next].kind {
                EventKind::RemoveSupport => world.set_support(false),
                EventKind::AddLoad { mass } => {
                    // Placed by hand: the weight arrives in LOAD_STEPS increments over LOAD_PLACING_S.
                    let now = (self.cycle.as_micros() as u64 * k) as f64 * 1e-6;
                    for j in 0..LOAD_STEPS {
                        let at = now + LOAD_PLACING_S * j as f64 / (LOAD_STEPS - 1) as f64;
                        self.pending_loads.push((at, mass / LOAD_STEPS as f64));
                    }
                }
                _ => {}
            }
            self.next += 1;
        }
        self.place_due_loads(world, t)?;
        self.apply_disturbances(world, t)
    }

    fn place_due_loads(&mut self, world: &mut World, t: f64) -> Result<(), SimError> {
        while let Some(i) = self
            .pending_loads
            .iter()
            .position(|&(at, _)| at <= t + 1e-9)
        {
            let (_, m) = self.pending_loads.swap_remove(i);
            // A 8 × 8 × 4 cm block standing on the top face.
            let i = m * (0.08f64.powi(2) + 0.04f64.powi(2)) / 12.0;
            let load = Load {
                mass: m,
                offset: [0.0, 0.0, self.box_size[2] / 2.0 + 0.02],
                inertia: [i, i, m * 2.0 * 0.08f64.powi(2) / 12.0],
            };
            world.add_load(&load)?;
        }
        Ok(())
    }

    /// Box wrenches and link forces active at `t`, each with a trapezoidal profile (a person's push
    /// rises and falls over [`PUSH_RAMP_S`]), applied for the coming cycle.
    fn apply_disturbances(&self, world: &mut World, t: f64) -> Result<(), SimError> {
        let now_world = world.time();
        let dt = self.cycle.as_secs_f64();
        let mut result = Ok(());
        world.clear_box_wrenches();
        world.clear_link_forces();
        for e in &self.events {
            let Some(until) = e.until else { continue };
            if !(t >= e.at && t < until) {
                continue;
            }
            let k = push_profile(t, e.at, until);
            let r = match &e.kind {
                EventKind::BoxWrench { wrench } => {
                    let w = Vector6::from_column_slice(wrench) * k;
                    world.add_box_wrench(BoxWrench {
                        wrench: w,
                        start: now_world,
                        end: now_world + dt,
                    })
                }
                EventKind::LinkForce { link, point, force } => match world.model().frame(link) {
                    Ok(frame) => world.add_link_force(LinkForce {
                        frame,
                        point: Vector3::from_column_slice(point),
                        force: Vector3::from_column_slice(force) * k,
                        start: now_world,
                        end: now_world + dt,
                    }),
                    Err(_) => {
                        result = Err(SimError::Scenario {
                            key: "event.link".into(),
                            value: link.clone(),
                            reason: "no such link in the URDF",
                        });
                        Ok(())
                    }
                },
                _ => Ok(()),
            };
            if let Err(e) = r {
                result = Err(e.into());
            }
        }
        result
    }
}

/// Where the wall time of the closed loop went (accumulated since the simulation was built).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SimProfile {
    /// Scenario cycles run.
    pub cycles: u64,
    /// Wall time of those cycles (scenario bookkeeping, engine and emulator).
    pub total: Duration,
    /// Of it, inside the pump: the emulator's CANopen side, plus the physics where it ran on this
    /// thread or had to be waited for.
    pub emulator: Duration,
    /// The engine's step (measurement decoding, fault checks, controller, RPDO encoding and
    /// sending), as the engine measures it.
    pub engine_step: Duration,
    /// The emulator's physics and hand-off counters.
    pub timing: EmulatorTiming,
}

impl SimProfile {
    /// What accumulated since `earlier` (a profile taken before from the same simulation).
    pub fn since(&self, earlier: &SimProfile) -> SimProfile {
        SimProfile {
            cycles: self.cycles.saturating_sub(earlier.cycles),
            total: self.total.saturating_sub(earlier.total),
            emulator: self.emulator.saturating_sub(earlier.emulator),
            engine_step: self.engine_step.saturating_sub(earlier.engine_step),
            timing: self.timing.since(&earlier.timing),
        }
    }

    /// Simulated seconds per wall second, for `cycle` seconds per cycle.
    pub fn speed(&self, cycle: f64) -> f64 {
        let wall = self.total.as_secs_f64();
        if wall > 0.0 {
            self.cycles as f64 * cycle / wall
        } else {
            0.0
        }
    }

    /// Per-cycle means in µs: total, emulator side, engine step, the rest of the engine (SYNC, PDO
    /// reception and decoding) and scenario bookkeeping, physics (either thread), waiting for the
    /// physics worker.
    pub fn per_cycle_us(&self) -> [f64; 6] {
        let n = self.cycles.max(1) as f64;
        let us = |d: Duration| d.as_secs_f64() * 1e6 / n;
        let rest = self
            .total
            .saturating_sub(self.emulator)
            .saturating_sub(self.engine_step);
        [
            us(self.total),
            us(self.emulator),
            us(self.engine_step),
            us(rest),
            us(self.timing.physics),
            us(self.timing.physics_wait),
        ]
    }
}

/// Options of a run.
#[derive(Debug, Clone, Default)]
pub struct SimOptions {
    /// Write the telemetry CSV here.
    pub telemetry: Option<std::path::PathBuf>,
    /// Record every n-th cycle in the telemetry (1 = every cycle; default 1).
    pub telemetry_decimation: Option<u32>,
    /// Pace the simulation to `pace` × real time (None: as fast as possible).
    pub pace: Option<f64>,
    /// End the run early once the box has left the grip: clamped before, and neither pad has
    /// touched it for [`LOST_AFTER_S`] (it is falling; the report is that of the shorter run).
    pub stop_when_lost: bool,
}

/// Time without contact at either pad after which [`SimOptions::stop_when_lost`] ends a run (s):
/// a box falling freely has dropped 20 cm by then.
pub const LOST_AFTER_S: f64 = 0.2;
/// True slip (m) that must be named (`slip` warning or a lost-object fault), issue 14.
pub const SLIP_NAMED_M: f64 = 0.001;

/// Outcome measures of one run (the JSON `--report`).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Scenario name.
    pub scenario: String,
    /// Redundancy resolution (`hqp`, `null_space`, `weighted_qp`).
    pub strategy: String,
    /// Squeeze mode (`optimized`, `constant`).
    pub squeeze_mode: String,
    /// Simulated seconds after start-up.
    pub simulated_s: f64,
    /// Control cycles run.
    pub cycles: u64,
    /// Wall-clock seconds of the cyclic part.
    pub wall_s: f64,
    /// Simulated time / wall time.
    pub speed_vs_real_time: f64,
    /// The object is held: clamped, both pads in contact at the end, and it slipped less than
    /// [`HELD_MAX_SLIP_M`] relative to the pads.
    pub held: bool,
    /// The controller reached the clamped phase at some point of the run.
    pub clamped: bool,
    /// Both pads touch the box at the end (emulator truth: normal force above 0.5 N on each); a
    /// clamped box without it has left the grip.
    pub contact_final: bool,
    /// Largest slip of the box relative to either pad after the clamp was established (m).
    pub max_slip_m: f64,
    /// Largest fall of the box below its height at the clamp (m), capped at 1 m (the emulator has
    /// no floor: a box that falls out keeps falling).
    pub box_drop_m: f64,
    /// Largest box displacement during windows with forces on the arms only (m).
    pub max_box_displacement_arm_only_m: f64,
    /// Largest box displacement during windows with a wrench on the box (m).
    pub max_box_displacement_box_push_m: f64,
    /// Largest excursion of any joint beyond its URDF position limit (rad; 0 if none).
    pub max_joint_limit_violation_rad: f64,
    /// Largest left joint 6 position (rad) — the paper's Fig. 9.
    pub max_left_j6_rad: f64,
    /// Internal (squeeze) force measured by the controller while clamped: min, max, final (N).
    pub internal_force_min_n: f64,
    /// See `internal_force_min_n`.
    pub internal_force_max_n: f64,
    /// See `internal_force_min_n`.
    pub internal_force_final_n: f64,
    /// The slip guard's friction estimate μ̂ per pad at the end (`control::slip`; the prior
    /// μ_cfg / s when no slip onset was measured).
    pub mu_hat_final: [f64; 2],
    /// True normal force (emulator), final, mean of the pads (N).
    pub true_normal_force_final_n: f64,
    /// True normal force of the table on the box at the end (N; 0 once it is lifted off or removed).
    pub support_force_final_n: f64,
    /// RMSE of τ̂_ext against the ground truth, left and right arm (N·m), while clamped.
    pub tau_ext_rmse_nm: [f64; 2],
    /// Controller step time p50, p99, max (µs).
    pub step_us_p50: f64,
    /// See `step_us_p50`.
    pub step_us_p99: f64,
    /// See `step_us_p50`.
    pub step_us_max: f64,
    /// Faults raised (names, in order).
    pub faults: Vec<String>,
    /// Warnings raised (names, in order; e.g. `joint_near_limit`, `squeeze_limited`).
    pub warnings: Vec<String>,
    /// Simulated time (s) at which the true slip of a pad first exceeded 1 mm after the clamp
    /// (emulator ground truth); absent if it never did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slip_over_1mm_s: Option<f64>,
    /// Simulated time (s) of the first `slip` warning or `contact_lost` / `object_lost` fault;
    /// absent if none was raised.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slip_named_s: Option<f64>,
    /// Final engine state.
    pub final_state: String,
}

impl Report {
    /// A readable multi-line summary.
    pub fn summary(&self) -> String {
        let names = |v: &[String]| {
            if v.is_empty() {
                "none".to_string()
            } else {
                v.join(", ")
            }
        };
        format!(
            "scenario {} ({}, {} squeeze): {:.1} s simulated in {:.1} s ({:.0}× real time), {} cycles\n  \
             held: {}   max slip {:.2} mm   drop {:.2} mm   box displacement: arm-only {:.2} mm, box push {:.1} mm\n  \
             internal force while clamped: min {:.1} N, max {:.1} N, final {:.1} N (true {:.1} N)\n  \
             joint-limit violation {:.4} rad (left j6 max {:.3} rad)   τ̂_ext RMSE left {:.2} / right {:.2} N·m\n  \
             step time p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs   faults: {}   warnings: {}   final state: {}",
            self.scenario,
            self.strategy,
            self.squeeze_mode,
            self.simulated_s,
            self.wall_s,
            self.speed_vs_real_time,
            self.cycles,
            if self.held { "yes" } else { "NO" },
            self.max_slip_m * 1e3,
            self.box_drop_m * 1e3,
            self.max_box_displacement_arm_only_m * 1e3,
            self.max_box_displacement_box_push_m * 1e3,
            self.internal_force_min_n,
            self.internal_force_max_n,
            self.internal_force_final_n,
            self.true_normal_force_final_n,
            self.max_joint_limit_violation_rad,
            self.max_left_j6_rad,
            self.tau_ext_rmse_nm[0],
            self.tau_ext_rmse_nm[1],
            self.step_us_p50,
            self.step_us_p99,
            self.step_us_max,
            names(&self.faults),
            names(&self.warnings),
            self.final_state,
        )
    }
}

/// The simulated system: engine (with the emulator as its pump) and the run's bookkeeping.
pub struct Simulation {
    engine: Engine<MemoryPort, SimPump>,
    scenario: Scenario,
    cycle: Duration,
    t0: Instant,
    current: Instant,
    /// The next scenario cycle of [`Simulation::run_cycles`] and its engine-event cursor.
    next_k: u64,
    next_event: usize,
    profile: SimProfile,
}

/// True normal force of a pad above which it touches the box (N).
pub const CONTACT_N: f64 = 0.5;

/// How the daemon died before [`Simulation::restart`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kill {
    /// SIGKILL between two cycles: the engine simply stops sending; the drives keep their state
    /// and their last target until their consumer of the master heartbeat (0x1016) times out,
    /// then quick-stop and hold in Quick stop active (0x6007 / 0x605A as the engine set them up).
    Sigkill,
    /// SIGTERM: the engine's safe stop ([`Engine::stop`]: quick stop with hold, applied by a
    /// SYNC), then the process exits.
    Sigterm,
    /// The watchdog's kill in the middle of a cycle: that cycle's SYNC went out (the drives
    /// sampled and answered), its RPDOs never did.
    WatchdogMidCycle,
    /// The PC lost power: nothing more is sent, and the drives (on their own supply) hold with
    /// no SYNC for the seconds the PC takes to boot (their last target, then, once the master
    /// heartbeat's consumer time has passed, in Quick stop active).
    PowerCut,
}

/// Pieces a load is placed in (a hand sets a load down over a moment, not in one instant).
pub const LOAD_STEPS: usize = 3;
/// Slip of the box relative to the pads up to which it counts as held (m).
pub const HELD_MAX_SLIP_M: f64 = 0.005;
/// Rise and fall time of a push or pull (s).
pub const PUSH_RAMP_S: f64 = 0.25;
/// Time over which a load is placed (s).
pub const LOAD_PLACING_S: f64 = 1.0;

/// The trapezoidal profile of a push or pull active over [`at`, `until`): the fraction of its full
/// amplitude at time `t`, rising and falling over [`PUSH_RAMP_S`] (or half the window if shorter).
/// `clampd-sim` and `clampd-emu` apply disturbances with it.
pub fn push_profile(t: f64, at: f64, until: f64) -> f64 {
    let ramp = PUSH_RAMP_S.min(0.5 * (until - at));
    ((t - at) / ramp).min((until - t) / ramp).clamp(0.0, 1.0)
}

impl std::fmt::Debug for Simulation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulation")
            .field("scenario", &self.scenario.name)
            .finish_non_exhaustive()
    }
}

/// The controller configuration for a scenario's modes.
pub fn controller_config(base: &ControllerConfig, scenario: &Scenario) -> ControllerConfig {
    let mut c = base.clone();
    c.internal_force.mode = match scenario.controller.squeeze {
        SqueezeMode::Optimized => ForceMode::Optimized,
        SqueezeMode::Constant => ForceMode::Constant,
    };
    c.internal_force.constant_force = scenario.controller.constant_squeeze;
    c.hqp.redundancy = match scenario.controller.strategy {
        Strategy::Hqp => Redundancy::Hqp,
        Strategy::NullSpace => Redundancy::NullSpace,
        Strategy::WeightedQp => Redundancy::WeightedQp,
    };
    if let Some(m) = scenario.controller.position_margin {
        c.hqp.position_margin = m;
    }
    c
}

/// Builds the emulated robot of `scenario` on `buses` (one per configured bus, in the order of
/// `cfg.bus`): the box at the scenario's position with the pads 4 mm from its faces and the table
/// under it, the model mismatch, drives with the configuration's CAN-level units (counts per rev,
/// direction, offset, gear ratio, rated current) and torque constants and friction scaled by the
/// mismatch factors, the heartbeat period of `cfg.faults.heartbeat_producer_ms`, and the device
/// placement of the configuration ([`topology_from_config`]). Used by [`Simulation::new`] (in-memory
/// bus) and by `clampd-emu` (SocketCAN).
pub fn build_emulator<B: can_protocol::CanBus>(
    cfg: &Config,
    scenario: &Scenario,
    buses: Vec<B>,
) -> Result<Emulator<B>, SimError> {
    build_emulator_with(cfg, scenario, buses, [false; NJ])
}

/// The index in the robot model's joint order of the configured joint `name`, if the model has it.
pub fn joint_index(cfg: &Config, name: &str) -> Option<usize> {
    let robot = setup::load_robot(&cfg.urdf.to_string_lossy()).ok()?;
    let model = DualArmModel::dual_arm_from_robot(&robot).ok()?;
    model.joint_names().iter().position(|n| n == name)
}

/// [`build_emulator`] with some joints' drives left to other devices on the bus
/// ([`EmulatorConfig::external`], in the model's joint order).
pub fn build_emulator_with<B: can_protocol::CanBus>(
    cfg: &Config,
    scenario: &Scenario,
    buses: Vec<B>,
    external: [bool; NJ],
) -> Result<Emulator<B>, SimError> {
    let urdf_path = cfg.urdf.to_string_lossy().to_string();
    let robot = setup::load_robot(&urdf_path)?;
    let model = DualArmModel::dual_arm_from_robot(&robot)?;
    let ctl_cfg = controller_config(&cfg.controller, scenario);
    // The emulated world.
    let mut params = WorldParams {
        cycle: cfg.period().as_secs_f64(),
        ..WorldParams::default()
    };
    params.object.size = scenario.object.size;
    params.object.mass = scenario.object.mass;
    params.contact.mu = scenario.object.mu;
    let m = &scenario.mismatch;
    if m.link_mass_scale != 1.0 {
        params.mismatch.mass_scale = Some(m.link_mass_scale);
    }
    if m.com_offset != [0.0; 3] {
        params.mismatch.com_offset = robot
            .links
            .iter()
            .filter(|l| l.name.contains("_link"))
            .map(|l| LinkOffset {
                link: l.name.clone(),
                offset: m.com_offset,
            })
            .collect();
    }
    let drift = m.ft_bias_drift;
    params.ft = [FtParams {
        bias_drift: [
            drift * 0.01,
            drift * 0.01,
            drift * 0.01,
            drift,
            -drift,
            drift,
        ],
        ..FtParams::default()
    }; 2];
    let box_pose = Isometry3::from_parts(
        Translation3::new(
            scenario.object.position[0],
            scenario.object.position[1],
            scenario.object.position[2],
        ),
        UnitQuaternion::identity(),
    );
    // The start posture: the IK from the scenario's seeds (`[initial_posture]`).
    let seed = scenario.initial_posture.ik_seed();
    let mut world = setup::world_at_box_from_seed(&robot, params, &box_pose, 0.004, &seed)?;
    // Drives: the CAN-level units of the configuration; true torque constants and friction
    // differ from the controller's values by the scenario's mismatch factors.
    for (j, name) in model.joint_names().iter().enumerate() {
        let Some(jc) = cfg.joint.iter().find(|c| &c.name == name) else {
            continue;
        };
        let mut d = *world.drive(j)?;
        d.gear_ratio = jc.gear_ratio;
        d.efficiency = jc.efficiency;
        d.rated_current = f64::from(jc.rated_current_ma) / 1000.0;
        d.torque_constant = jc.torque_constant_nm_per_a * m.torque_constant_scale;
        let per_amp = d.torque_constant * d.gear_ratio * d.efficiency;
        d.peak_current = (d.torque_limit / per_amp).max(d.rated_current) * 1.05;
        d.stiffness *= m.servo_stiffness_scale;
        d.damping *= m.servo_stiffness_scale.sqrt();
        d.coulomb_friction = ctl_cfg.observer.coulomb[j] * m.friction_scale;
        d.viscous_friction = ctl_cfg.observer.viscous[j] * m.friction_scale;
        world.set_drive(j, d)?;
    }

    let mut ecfg = EmulatorConfig {
        topology: topology_from_config(cfg, &model)?,
        external,
        ..EmulatorConfig::default()
    };
    // The drive model each joint's description names (issue 15 item 5); a description of a
    // drive the emulator has no model of leaves clampd's, whose identity the bring-up then
    // refuses by name, as a real mismatch.
    for (j, name) in model.joint_names().iter().enumerate() {
        let Some(path) = cfg
            .joint
            .iter()
            .find(|c| &c.name == name)
            .and_then(|c| c.device.as_ref())
        else {
            continue;
        };
        if let Ok(d) = can_protocol::eds::DeviceDescription::from_file(path) {
            let id = d.identity();
            if let Some(v) = crate::emulator::DriveVariant::from_identity(id.vendor, id.product) {
                ecfg.variants[j] = v;
            }
        }
    }
    for (j, name) in model.joint_names().iter().enumerate() {
        if let Some(jc) = cfg.joint.iter().find(|c| &c.name == name) {
            ecfg.counts_per_rev = jc.counts_per_rev;
            ecfg.direction[j] = jc.direction;
            ecfg.offset_rad[j] = jc.offset_rad;
        }
    }
    ecfg.heartbeat_ms = u16::try_from(cfg.faults.heartbeat_producer_ms).unwrap_or(u16::MAX);
    ecfg.ft_protocols = ft_protocols_from_config(cfg)?;
    Ok(Emulator::new(buses, world, ecfg)?)
}

/// The protocol each emulated F/T sensor speaks (left, right): the `[[sensor]] profile` of
/// `cfg` with its keys, so the emulated sensor and the daemon's adapter agree by construction.
pub fn ft_protocols_from_config(cfg: &Config) -> Result<[FtProtocol; 2], SimError> {
    let mut out = [FtProtocol::Canopen; 2];
    for (i, s) in cfg.sensor.iter().enumerate() {
        let side = match s.arm {
            clampd::config::Arm::Left => 0,
            clampd::config::Arm::Right => 1,
        };
        let p = s
            .protocol(i, cfg.cycle_rate_hz)
            .map_err(|e| SimError::Scenario {
                key: e.key,
                value: e.value,
                reason: "not a valid F/T sensor profile",
            })?;
        out[side] = match p {
            ft_sensor::Protocol::Canopen(_) => FtProtocol::Canopen,
            ft_sensor::Protocol::Ati(a) => FtProtocol::Ati(*a.config()),
            ft_sensor::Protocol::Robotous(r) => FtProtocol::Robotous(*r.config()),
        };
    }
    Ok(out)
}

/// The device placement (bus index, node id) of the 14 drives and 2 F/T sensors of `cfg`, with
/// joints in the model's order; an unknown bus or a missing joint is a typed error naming it.
pub fn topology_from_config(cfg: &Config, model: &DualArmModel) -> Result<Topology, SimError> {
    let bus_of = |name: &str| cfg.bus.iter().position(|b| b.name == name);
    let mut devices = Vec::with_capacity(16);
    for (j, name) in model.joint_names().iter().enumerate() {
        let jc = cfg
            .joint
            .iter()
            .find(|c| &c.name == name)
            .ok_or_else(|| SimError::Scenario {
                key: "joint".into(),
                value: name.clone(),
                reason: "no [[joint]] in the configuration",
            })?;
        let bus = bus_of(&jc.bus).ok_or_else(|| SimError::Scenario {
            key: format!("joint {name}.bus"),
            value: jc.bus.clone(),
            reason: "unknown bus",
        })?;
        devices.push(Placement {
            kind: DeviceKind::Joint(j),
            bus,
            node: jc.node,
        });
    }
    for s in &cfg.sensor {
        let side = match s.arm {
            clampd::config::Arm::Left => 0,
            clampd::config::Arm::Right => 1,
        };
        let bus = bus_of(&s.bus).ok_or_else(|| SimError::Scenario {
            key: format!("sensor {}.bus", s.name),
            value: s.bus.clone(),
            reason: "unknown bus",
        })?;
        devices.push(Placement {
            kind: DeviceKind::ForceTorque(side),
            bus,
            node: s.node,
        });
    }
    Ok(Topology {
        bus_count: cfg.bus.len(),
        devices,
    })
}

impl Simulation {
    /// Builds the emulated robot for `scenario` (box, mismatch, drives consistent with the daemon
    /// configuration's units), the buses, and the engine; runs the engine's start-up.
    pub fn new(cfg: &Config, scenario: &Scenario) -> Result<Self, SimError> {
        Self::new_with(cfg, scenario, |_| {})
    }

    /// [`Simulation::new`], with `adjust` applied to the emulated robot before the engine's
    /// start-up (e.g. a sensor that answers its identity query differently, or not at all).
    pub fn new_with(
        cfg: &Config,
        scenario: &Scenario,
        adjust: impl FnOnce(&mut Emulator<MemoryPort>),
    ) -> Result<Self, SimError> {
        let urdf_path = cfg.urdf.to_string_lossy().to_string();
        let robot = setup::load_robot(&urdf_path)?;
        let model = DualArmModel::dual_arm_from_robot(&robot)?;
        let ctl_cfg = controller_config(&cfg.controller, scenario);

        let (master_ports, robot_ports) = memory_buses(cfg);
        let mut emulator = build_emulator(cfg, scenario, robot_ports)?;
        adjust(&mut emulator);
        // Pipelined by default; without a second thread the loop is sequential (same results).
        let _ = emulator.set_pipelined(true);
        let pump = SimPump {
            emulator,
            now: Instant::from_millis(1),
            script: WorldScript::new(scenario, cfg.period()),
            prepared: None,
            cycle_k: None,
            ahead_before: 0,
            error: None,
            busy: Duration::ZERO,
        };
        let mut engine = Engine::new(cfg, ctl_cfg, model, master_ports, pump)?;
        engine.start_up()?;
        let cycle = cfg.period();
        let now = engine.pump_mut().now();
        // Start the cyclic part on the next whole cycle.
        let us = cycle.as_micros() as u64;
        let t0 = Instant::from_micros(now.as_micros().div_ceil(us) * us);
        Ok(Simulation {
            engine,
            scenario: scenario.clone(),
            cycle,
            t0,
            current: t0,
            next_k: 0,
            next_event: 0,
            profile: SimProfile::default(),
        })
    }

    /// The daemon dies as `kill` says, `gap` passes with no master (the physics runs on: the box
    /// hangs in the grip of drives holding their last targets), then a new engine starts on the
    /// same buses with `cfg` — as a restarted `clampd` opens new sockets — and runs its start-up
    /// (adopting the drives that hold). With `keep_ft_bias` the new engine gets the old one's
    /// F/T biases, as the daemon keeps them in its state directory. The physics worker is turned
    /// off. Scenario cycles continue where they stopped.
    pub fn restart(
        self,
        kill: Kill,
        gap: Duration,
        cfg: &Config,
        keep_ft_bias: bool,
    ) -> Result<Simulation, SimError> {
        self.restart_with(kill, gap, cfg, keep_ft_bias, |_| {})
    }

    /// [`restart`](Self::restart) with `in_gap` applied to the emulator after the gap, before
    /// the new engine starts (e.g. a drive that braked on its own while no master ran).
    pub fn restart_with(
        self,
        kill: Kill,
        gap: Duration,
        cfg: &Config,
        keep_ft_bias: bool,
        in_gap: impl FnOnce(&mut Emulator<MemoryPort>),
    ) -> Result<Simulation, SimError> {
        self.restart_impl(kill, gap, cfg, keep_ft_bias, in_gap)?
            .map_err(|(e, _)| SimError::Engine(e))
    }

    /// [`restart_with`](Self::restart_with) for a start-up expected to refuse: its error and the
    /// emulator after it (the devices as the refused start-up left them, to run on without a
    /// master), or `None` if the start-up succeeded.
    pub fn restart_refused(
        self,
        kill: Kill,
        gap: Duration,
        cfg: &Config,
        keep_ft_bias: bool,
        in_gap: impl FnOnce(&mut Emulator<MemoryPort>),
    ) -> Result<Option<(EngineError, Emulator<MemoryPort>)>, SimError> {
        Ok(self
            .restart_impl(kill, gap, cfg, keep_ft_bias, in_gap)?
            .err())
    }

    #[allow(clippy::type_complexity)]
    fn restart_impl(
        self,
        kill: Kill,
        gap: Duration,
        cfg: &Config,
        keep_ft_bias: bool,
        in_gap: impl FnOnce(&mut Emulator<MemoryPort>),
    ) -> Result<Result<Simulation, (EngineError, Emulator<MemoryPort>)>, SimError> {
        let Simulation {
            mut engine,
            scenario,
            cycle,
            current,
            next_k,
            next_event,
            profile,
            ..
        } = self;
        let biases = engine.ft_biases();
        if kill == Kill::Sigterm {
            engine.stop();
        }
        let (mut buses, mut pump) = engine.into_parts();
        let _ = pump.emulator.set_pipelined(false);
        if kill == Kill::WatchdogMidCycle {
            for b in buses.iter_mut() {
                let _ = can_protocol::CanBus::send(b, &can_protocol::sync::sync_frame());
            }
        }
        // The devices process what the dying master sent (the safe stop's RPDO and SYNC, the
        // killed cycle's SYNC).
        let t = current + cycle;
        pump.advance_to(t);
        pump.emulator.poll(t);
        let gap_cycles = (gap.as_secs_f64() / cycle.as_secs_f64()).round() as u64;
        pump.emulator.run_without_master(gap_cycles);
        in_gap(&mut pump.emulator);
        // A new process: new sockets, nothing of the old receive queues.
        for b in buses.iter_mut() {
            while let Ok(Some(_)) = can_protocol::CanBus::try_recv(b) {}
        }
        pump.advance_to(t + gap);
        pump.cycle_k = None;
        pump.ahead_before = 0;
        let urdf_path = cfg.urdf.to_string_lossy().to_string();
        let robot = setup::load_robot(&urdf_path)?;
        let model = DualArmModel::dual_arm_from_robot(&robot)?;
        let ctl_cfg = controller_config(&cfg.controller, &scenario);
        let mut engine = Engine::new(cfg, ctl_cfg, model, buses, pump)?;
        if keep_ft_bias {
            engine.restore_ft_biases(&biases)?;
        }
        if let Err(e) = engine.start_up() {
            let (_, pump) = engine.into_parts();
            return Ok(Err((e, pump.emulator)));
        }
        let now = engine.pump_mut().now();
        let us = cycle.as_micros() as u64;
        let next = Instant::from_micros(now.as_micros().div_ceil(us) * us);
        let t0 = Instant::from_micros(next.as_micros() - us * next_k);
        Ok(Ok(Simulation {
            engine,
            scenario,
            cycle,
            t0,
            current: next,
            next_k,
            next_event,
            profile,
        }))
    }

    /// Runs the physics of the next cycle on a second thread while the engine computes the current
    /// one (on, the default) or everything on this thread (off). Results are bit-for-bit the same;
    /// the error is the OS refusing a thread (the loop then stays sequential).
    pub fn set_pipelined(&mut self, on: bool) -> std::io::Result<()> {
        self.engine.pump_mut().emulator_mut().set_pipelined(on)
    }

    /// The pump (emulator, scenario script, pump time).
    pub fn pump(&self) -> &SimPump {
        self.engine.pump()
    }

    /// The emulator, mutable (e.g. [`Emulator::set_always_wait_for_worker`]).
    pub fn emulator_mut(&mut self) -> &mut Emulator<MemoryPort> {
        self.engine.pump_mut().emulator_mut()
    }

    /// Whether the physics runs ahead on a second thread.
    pub fn pipelined(&self) -> bool {
        self.emulator().pipelined()
    }

    /// Where the wall time of the cycles run so far went.
    pub fn profile(&self) -> SimProfile {
        SimProfile {
            timing: self.emulator().timing(),
            ..self.profile
        }
    }

    /// Runs the next `n` scenario cycles (events and disturbances applied; no metrics), continuing
    /// where the previous call stopped — past the scenario's duration the last state simply goes on
    /// (for benchmarks of a fixed stretch of the closed loop).
    pub fn run_cycles(&mut self, n: u64) -> Result<(), SimError> {
        self.run_cycles_with(n, |_| {})
    }

    /// [`run_cycles`](Self::run_cycles), calling `each` after every cycle (the physics of the next
    /// cycle may already be running on the worker; [`Emulator::truth`] is the state of this one).
    pub fn run_cycles_with(
        &mut self,
        n: u64,
        mut each: impl FnMut(&Simulation),
    ) -> Result<(), SimError> {
        let end = self.next_k + n;
        self.engine.pump_mut().ahead_before = end;
        let mut next_event = self.next_event;
        let mut result = Ok(());
        for k in self.next_k..end {
            self.next_k = k + 1;
            if let Err(e) = self.scenario_cycle(k, &mut next_event) {
                result = Err(e);
                break;
            }
            each(self);
        }
        self.next_event = next_event;
        result
    }

    /// The engine.
    pub fn engine(&self) -> &Engine<MemoryPort, SimPump> {
        &self.engine
    }

    /// The engine, mutable.
    pub fn engine_mut(&mut self) -> &mut Engine<MemoryPort, SimPump> {
        &mut self.engine
    }

    /// The emulator.
    pub fn emulator(&self) -> &Emulator<MemoryPort> {
        self.engine.pump().emulator()
    }

    fn apply_event(&mut self, kind: &EventKind) -> Result<(), SimError> {
        match kind {
            EventKind::Clamp => {
                let _ = self.engine.apply_command(&Command::Clamp);
            }
            EventKind::Release => {
                let _ = self.engine.apply_command(&Command::Release);
            }
            EventKind::Hold => {
                let _ = self.engine.apply_command(&Command::Hold);
            }
            // The physical events (support, loads, pushes and pulls) are the pump's `WorldScript`.
            EventKind::RemoveSupport
            | EventKind::AddLoad { .. }
            | EventKind::BoxWrench { .. }
            | EventKind::LinkForce { .. } => {}
            EventKind::TareObject => {
                let _ = self.engine.controller_command(control::Command::TareObject);
            }
            EventKind::ExpectLoad { mass } => {
                let _ = self.engine.apply_command(&Command::ExpectLoad(*mass));
            }
            EventKind::SetSqueeze { mode } => {
                let m = match mode {
                    SqueezeMode::Optimized => ForceMode::Optimized,
                    SqueezeMode::Constant => ForceMode::Constant,
                };
                let _ = self
                    .engine
                    .controller_command(control::Command::SetForceMode(m));
            }
            EventKind::MoveObject { offset } => {
                let d = self.engine.output().diag.x_a_d;
                let p = d.translation.vector + Vector3::from_column_slice(offset);
                let (r, pi, y) = d.rotation.euler_angles();
                let _ = self
                    .engine
                    .apply_command(&Command::MoveObject(clampd::rt::ObjectPose {
                        position: [p.x, p.y, p.z],
                        rpy: [r, pi, y],
                    }));
            }
        }
        Ok(())
    }

    /// Scenario cycle `k`: applies the events due (from `next_event` on), the loads being placed and
    /// the disturbance profiles, then runs one engine cycle in lockstep with the emulator. Returns
    /// the scenario time of the cycle and its outcome.
    fn scenario_cycle(
        &mut self,
        k: u64,
        next_event: &mut usize,
    ) -> Result<(f64, CycleOutcome), SimError> {
        let started = std::time::Instant::now();
        let busy = self.engine.pump().busy();
        let now = self.t0 + self.cycle * (k as u32);
        self.current = now;
        let t = k as f64 * self.cycle.as_secs_f64();
        while *next_event < self.scenario.events.len()
            && self.scenario.events[*next_event].at <= t + 1e-9
        {
            let e = self.scenario.events[*next_event].clone();
            self.apply_event(&e.kind)?;
            *next_event += 1;
        }
        let pump = self.engine.pump_mut();
        if let Some(e) = pump.error.take() {
            return Err(e);
        }
        // The physical events of this cycle, unless the pump applied them when it started this
        // cycle's physics ahead.
        pump.prepare(k)?;
        pump.cycle_k = Some(k);
        pump.advance_to(now);
        let outcome = *self.engine.run_cycle(now, now + self.cycle);
        self.profile.cycles += 1;
        self.profile.engine_step += outcome.step_time;
        self.profile.emulator += self.engine.pump().busy().saturating_sub(busy);
        self.profile.total += started.elapsed();
        Ok((t, outcome))
    }

    /// Debugging aid: runs the scenario and prints controller internals between `from` and `to` (s).
    #[doc(hidden)]
    pub fn step_debug(&mut self, from: f64, to: f64, every: usize) {
        let cycles = (to / self.cycle.as_secs_f64()).round() as u64;
        self.engine.pump_mut().ahead_before = cycles;
        let mut next_event = 0;
        for k in 0..cycles {
            let (t, oc) = match self.scenario_cycle(k, &mut next_event) {
                Ok(r) => r,
                Err(e) => {
                    println!("stopped at cycle {k}: {e}");
                    return;
                }
            };
            if t >= from && (k as usize).is_multiple_of(every.max(1)) {
                let o = self.engine.output();
                let d = &o.diag;
                let tr = self.emulator().truth();
                println!(
                    "t={t:.3} ph={:?} st={:?} fl={:#x} sq={:.2} tgt={:.2} cmd={:.2} wa=[{:.2} {:.2} {:.2} | {:.2} {:.2} {:.2}] wr=[{:.2} {:.2} {:.2} | {:.2} {:.2} {:.2}] wropt=[{:.2} {:.2} {:.2} | {:.2} {:.2} {:.2}] w1f=[{:.2} {:.2} {:.2}] gtN=[{:.2} {:.2}] xdr3={:.4} box_z={:.4} ev={}",
                    o.phase,
                    self.engine.state(),
                    o.flags.0,
                    d.squeeze_force,
                    d.squeeze_target,
                    d.w_r_target[3],
                    d.w_a[0],
                    d.w_a[1],
                    d.w_a[2],
                    d.w_a[3],
                    d.w_a[4],
                    d.w_a[5],
                    d.w_r[0],
                    d.w_r[1],
                    d.w_r[2],
                    d.w_r[3],
                    d.w_r[4],
                    d.w_r[5],
                    d.w_r_opt[0],
                    d.w_r_opt[1],
                    d.w_r_opt[2],
                    d.w_r_opt[3],
                    d.w_r_opt[4],
                    d.w_r_opt[5],
                    self.engine.measurements().wrench[0][3],
                    self.engine.measurements().wrench[0][4],
                    self.engine.measurements().wrench[0][5],
                    tr.normal_force[0],
                    tr.normal_force[1],
                    d.xd_r_c[3],
                    tr.box_pose.translation.z,
                    oc.events
                        .iter()
                        .map(|e| e.name())
                        .collect::<Vec<_>>()
                        .join(","),
                );
                println!(
                    "   xd_a_c={:.4?} xd_r_c={:.4?} weight={:.2?} x_a_err={:.4?} |qd1|={:.4} |qd|={:.4}",
                    d.xd_a_c.as_slice(),
                    d.xd_r_c.as_slice(),
                    d.weight.as_slice(),
                    d.x_a_err.as_slice(),
                    d.qd_1.norm(),
                    d.qd_cmd.norm()
                );
                println!(
                    "   gt_contact0={:.2?} gt_contact1={:.2?} gt_sensor0={:.2?} support={:.2?}",
                    tr.contact_wrench[0].as_slice(),
                    tr.contact_wrench[1].as_slice(),
                    tr.sensor_wrench[0].as_slice(),
                    tr.support_force,
                );
                let n0 = tr.pad_pose[0].rotation * Vector3::x();
                let n1 = tr.pad_pose[1].rotation * Vector3::x();
                let p0 = tr.pad_pose[0].translation.vector;
                let p1 = tr.pad_pose[1].translation.vector;
                let b = tr.box_pose.translation.vector;
                println!(
                    "   n_left={n0:.3?} n_right={n1:.3?} p_left={p0:.4?} p_right={p1:.4?} box={b:.4?}"
                );
            }
        }
    }

    /// Runs `n` bare cycles (scenario events and metrics aside): the daemon's cyclic path — SYNC,
    /// PDO gathering, fault checks, controller step, RPDOs — with the emulator answering in lockstep.
    /// For the allocation test of the cyclic path.
    pub fn run_bare_cycles(&mut self, n: u32) {
        for _ in 0..n {
            let now = self.current + self.cycle;
            self.current = now;
            self.engine.pump_mut().advance_to(now);
            self.engine.run_cycle(now, now + self.cycle);
        }
    }

    /// Runs the scenario to its end; writes telemetry if asked. Returns the report.
    pub fn run(&mut self, opts: &SimOptions) -> Result<Report, SimError> {
        let cycles = (self.scenario.duration / self.cycle.as_secs_f64()).round() as u64;
        let schema = Schema::clampd(true);
        let mut writer = match &opts.telemetry {
            Some(path) => {
                let mut meta = Metadata::new(
                    Source::Sim,
                    self.scenario.name.clone(),
                    1.0 / self.cycle.as_secs_f64(),
                    std::time::SystemTime::now(),
                );
                for e in &self.scenario.events {
                    let label = e.label();
                    let ev = match e.until {
                        Some(u) => TelemetryEvent::window(e.at, u, &label),
                        None => TelemetryEvent::at(e.at, &label),
                    };
                    if let Ok(ev) = ev {
                        meta = meta.with_event(ev);
                    }
                }
                meta.extra.push((
                    "strategy".into(),
                    format!("{:?}", self.scenario.controller.strategy).to_lowercase(),
                ));
                // CSV, or MCAP for a `.mcap` path.
                Some(FileWriter::create(path, &schema, &meta)?)
            }
            None => None,
        };
        self.engine.pump_mut().ahead_before = cycles;
        let decimate = u64::from(opts.telemetry_decimation.unwrap_or(1).max(1));
        let mut row = vec![0.0; schema.len()];
        let mut metrics = Metrics::new(&self.scenario, self.engine.controller().model());
        let mut next_event = 0;
        let wall = std::time::Instant::now();
        let lost_cycles = (LOST_AFTER_S / self.cycle.as_secs_f64()).round() as u64;
        let mut out_of_grip = 0u64;
        let mut run = cycles;
        for k in 0..cycles {
            let (t, outcome) = self.scenario_cycle(k, &mut next_event)?;
            let out = self.engine.output();
            let truth = self.emulator().truth();
            let step_us = outcome.step_time.as_secs_f64() * 1e6;
            metrics.observe(t, out, truth, self.engine.state(), step_us, &outcome);
            if opts.stop_when_lost && metrics.clamped_at.is_some() {
                let touching = truth.normal_force.iter().any(|&f| f > CONTACT_N);
                out_of_grip = if touching { 0 } else { out_of_grip + 1 };
                if out_of_grip >= lost_cycles {
                    run = k + 1;
                    break;
                }
            }
            if let Some(w) = writer.as_mut()
                && k % decimate == 0
            {
                let n = self.engine.telemetry_row(&mut row, t, step_us);
                fill_truth(&mut row[n..], truth);
                w.write_row(&row)?;
            }
            if let Some(p) = opts.pace {
                let target = Duration::from_secs_f64(t / p.max(1e-6));
                if let Some(sleep) = target.checked_sub(wall.elapsed()) {
                    std::thread::sleep(sleep);
                }
            }
        }
        if let Some(w) = writer {
            w.finish()?;
        }
        let wall_s = wall.elapsed().as_secs_f64();
        let simulated_s = run as f64 * self.cycle.as_secs_f64();
        Ok(metrics.report(
            &self.scenario,
            run,
            simulated_s,
            wall_s,
            self.engine.state(),
        ))
    }
}

/// Ground-truth columns of the telemetry (after the controller's): the blocks of
/// `GROUND_TRUTH_ROW`, the table `Schema::clampd(true)` builds its columns from.
fn fill_truth(row: &mut [f64], truth: &crate::physics::GroundTruth) {
    use clampd::telemetry::Quantity as Q;
    let p = truth.box_pose.translation.vector;
    let mut i = 0;
    for block in &clampd::telemetry::GROUND_TRUTH_ROW {
        for k in 0..block.width() {
            let v = match block.quantity {
                Q::GtBoxPosition => p.get(k).copied().unwrap_or(f64::NAN),
                Q::GtSlipLeft => truth.slip_distance[0],
                Q::GtSlipRight => truth.slip_distance[1],
                Q::GtTauExt => truth.tau_ext.get(k).copied().unwrap_or(f64::NAN),
                Q::GtSqueeze => 0.5 * (truth.normal_force[0] + truth.normal_force[1]),
                // The controller's quantities are the engine's (`Engine::telemetry_row`).
                _ => f64::NAN,
            };
            if let Some(c) = row.get_mut(i) {
                *c = v;
            }
            i += 1;
        }
    }
}

/// The shipped configuration (`config/clampd.toml` of the repository) with the repository's URDF
/// (the file names the installed path): what the closed-loop tests and benches run.
pub fn shipped_config() -> Result<Config, clampd::config::ConfigError> {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut cfg = Config::load(&repo.join("config/clampd.toml"))?;
    cfg.urdf = repo.join("config/robot/dual_arm.urdf");
    Ok(cfg)
}

/// One in-memory bus per configured interface: the master's ports and the robot's, in bus order.
pub fn memory_buses(cfg: &Config) -> (Vec<MemoryPort>, Vec<MemoryPort>) {
    let mut master = Vec::with_capacity(cfg.bus.len());
    let mut robot = Vec::with_capacity(cfg.bus.len());
    for b in &cfg.bus {
        let bus = MemoryBus::new(&b.name);
        master.push(bus.attach());
        robot.push(bus.attach());
    }
    (master, robot)
}

/// The largest box displacement within a scenario's disturbance windows, each relative to the box
/// position at its window's start: arm-only windows (an arm disturbance that overlaps no box
/// disturbance) and box-push windows. Shared by `clampd-sim`'s report and `clampd-emu`'s truth.
#[derive(Debug, Clone)]
pub struct WindowDisplacement {
    arm: Windows,
    push: Windows,
}

#[derive(Debug, Clone)]
struct Windows {
    spans: Vec<(f64, f64)>,
    start: Option<(usize, Vector3<f64>)>,
    max: f64,
}

impl Windows {
    fn new(spans: Vec<(f64, f64)>) -> Self {
        Windows {
            spans,
            start: None,
            max: 0.0,
        }
    }

    fn observe(&mut self, t: f64, p: &Vector3<f64>) {
        match self.spans.iter().position(|&(a, b)| t >= a && t < b) {
            Some(i) => {
                if self.start.map(|(w, _)| w) != Some(i) {
                    self.start = Some((i, *p));
                }
                if let Some((_, p0)) = self.start {
                    self.max = self.max.max((p - p0).norm());
                }
            }
            None => self.start = None,
        }
    }
}

impl WindowDisplacement {
    /// The windows of `s`'s events (times on the scenario's timeline).
    pub fn new(s: &Scenario) -> Self {
        let spans = |pred: fn(&Event) -> bool| -> Vec<(f64, f64)> {
            s.events
                .iter()
                .filter(|e| pred(e))
                .filter_map(|e| e.until.map(|u| (e.at, u)))
                .collect()
        };
        let overlaps_push = |(a, b): (f64, f64)| {
            s.events
                .iter()
                .any(|e| e.is_box_disturbance() && e.at < b && e.until.unwrap_or(e.at) > a)
        };
        let arm = spans(Event::is_arm_disturbance)
            .into_iter()
            .filter(|&w| !overlaps_push(w))
            .collect();
        WindowDisplacement {
            arm: Windows::new(arm),
            push: Windows::new(spans(Event::is_box_disturbance)),
        }
    }

    /// The box position `p` at timeline time `t`.
    pub fn observe(&mut self, t: f64, p: &Vector3<f64>) {
        self.arm.observe(t, p);
        self.push.observe(t, p);
    }

    /// Largest displacement within an arm-only window so far (m).
    pub fn arm_only_max(&self) -> f64 {
        self.arm.max
    }

    /// Largest displacement within a box-push window so far (m).
    pub fn box_push_max(&self) -> f64 {
        self.push.max
    }
}

/// Outcome measures accumulated over a run.
struct Metrics {
    clamped_at: Option<f64>,
    slip0: [f64; 2],
    z0: f64,
    min_z: f64,
    max_slip: f64,
    windows: WindowDisplacement,
    lower: [f64; 14],
    upper: [f64; 14],
    max_violation: f64,
    max_left_j6: f64,
    force_min: f64,
    force_max: f64,
    force_final: f64,
    mu_hat_final: [f64; 2],
    true_force_final: f64,
    support_final: f64,
    contact_final: bool,
    sq_err: [f64; 2],
    n_err: u64,
    steps: Vec<f64>,
    faults: Vec<String>,
    warnings: Vec<String>,
    slip_1mm_at: Option<f64>,
    named_at: Option<f64>,
}

impl Metrics {
    fn new(s: &Scenario, model: &DualArmModel) -> Self {
        let lim = model.limits();
        let mut lower = [0.0; 14];
        let mut upper = [0.0; 14];
        for j in 0..14 {
            lower[j] = lim.lower[j];
            upper[j] = lim.upper[j];
        }
        Metrics {
            clamped_at: None,
            slip0: [0.0; 2],
            z0: 0.0,
            min_z: f64::INFINITY,
            max_slip: 0.0,
            windows: WindowDisplacement::new(s),
            lower,
            upper,
            max_violation: 0.0,
            max_left_j6: f64::NEG_INFINITY,
            force_min: f64::INFINITY,
            force_max: f64::NEG_INFINITY,
            force_final: 0.0,
            mu_hat_final: [0.0; 2],
            true_force_final: 0.0,
            support_final: 0.0,
            contact_final: false,
            sq_err: [0.0; 2],
            n_err: 0,
            steps: Vec::with_capacity(1 << 16),
            faults: Vec::new(),
            warnings: Vec::new(),
            slip_1mm_at: None,
            named_at: None,
        }
    }

    fn observe(
        &mut self,
        t: f64,
        out: &control::Output,
        truth: &crate::physics::GroundTruth,
        state: EngineState,
        step_us: f64,
        outcome: &clampd::rt::CycleOutcome,
    ) {
        for e in outcome.events.iter() {
            if matches!(e.name(), "slip" | "contact_lost" | "object_lost")
                && self.named_at.is_none()
            {
                self.named_at = Some(t);
            }
            match e.severity() {
                Severity::Fault => self.faults.push(e.name().to_string()),
                Severity::Warning => self.warnings.push(e.name().to_string()),
                Severity::Info => {}
            }
        }
        if state != EngineState::Fault {
            self.steps.push(step_us);
        }
        let p = truth.box_pose.translation.vector;
        for j in 0..14 {
            let v = (truth.q[j] - self.upper[j])
                .max(self.lower[j] - truth.q[j])
                .max(0.0);
            self.max_violation = self.max_violation.max(v);
        }
        self.max_left_j6 = self.max_left_j6.max(truth.q[5]);
        let clamped = out.phase == Phase::Clamped
            || (self.clamped_at.is_some() && state == EngineState::Fault);
        if out.phase == Phase::Clamped && self.clamped_at.is_none() {
            self.clamped_at = Some(t);
            self.slip0 = truth.slip_distance;
            self.z0 = p.z;
        }
        if self.clamped_at.is_some() {
            self.min_z = self.min_z.min(p.z);
            for i in 0..2 {
                self.max_slip = self.max_slip.max(truth.slip_distance[i] - self.slip0[i]);
            }
            if self.max_slip > SLIP_NAMED_M && self.slip_1mm_at.is_none() {
                self.slip_1mm_at = Some(t);
            }
        }
        if clamped {
            let f = out.diag.squeeze_force;
            self.force_min = self.force_min.min(f);
            self.force_max = self.force_max.max(f);
            for arm in 0..2 {
                for k in 0..7 {
                    let j = 7 * arm + k;
                    let e = out.diag.tau_ext[j] - truth.tau_ext[j];
                    self.sq_err[arm] += e * e;
                }
            }
            self.n_err += 1;
        }
        self.force_final = out.diag.squeeze_force;
        self.mu_hat_final = out.diag.slip.mu_hat;
        self.true_force_final = 0.5 * (truth.normal_force[0] + truth.normal_force[1]);
        self.support_final = truth.support_force;
        self.contact_final = truth.normal_force[0] > CONTACT_N && truth.normal_force[1] > CONTACT_N;
        self.windows.observe(t, &p);
    }

    fn report(
        mut self,
        s: &Scenario,
        cycles: u64,
        simulated_s: f64,
        wall_s: f64,
        state: EngineState,
    ) -> Report {
        self.steps.sort_by(f64::total_cmp);
        let pct = |q: f64| -> f64 {
            if self.steps.is_empty() {
                return 0.0;
            }
            let i = ((self.steps.len() - 1) as f64 * q).round() as usize;
            self.steps[i]
        };
        let drop = if self.clamped_at.is_some() {
            (self.z0 - self.min_z).max(0.0)
        } else {
            0.0
        };
        let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
        let rmse = |arm: usize| {
            if self.n_err > 0 {
                (self.sq_err[arm] / (7.0 * self.n_err as f64)).sqrt()
            } else {
                0.0
            }
        };
        Report {
            scenario: s.name.clone(),
            strategy: match s.controller.strategy {
                Strategy::Hqp => "hqp",
                Strategy::NullSpace => "null_space",
                Strategy::WeightedQp => "weighted_qp",
            }
            .into(),
            squeeze_mode: match s.controller.squeeze {
                SqueezeMode::Optimized => "optimized",
                SqueezeMode::Constant => "constant",
            }
            .into(),
            simulated_s,
            cycles,
            wall_s,
            speed_vs_real_time: if wall_s > 0.0 {
                simulated_s / wall_s
            } else {
                0.0
            },
            held: self.clamped_at.is_some()
                && self.contact_final
                && self.max_slip < HELD_MAX_SLIP_M,
            clamped: self.clamped_at.is_some(),
            contact_final: self.contact_final,
            max_slip_m: self.max_slip,
            box_drop_m: drop.min(1.0),
            max_box_displacement_arm_only_m: self.windows.arm_only_max(),
            max_box_displacement_box_push_m: self.windows.box_push_max(),
            max_joint_limit_violation_rad: self.max_violation,
            max_left_j6_rad: finite(self.max_left_j6),
            internal_force_min_n: finite(self.force_min),
            internal_force_max_n: finite(self.force_max),
            internal_force_final_n: self.force_final,
            mu_hat_final: self.mu_hat_final,
            true_normal_force_final_n: self.true_force_final,
            support_force_final_n: self.support_final,
            tau_ext_rmse_nm: [rmse(0), rmse(1)],
            step_us_p50: pct(0.5),
            step_us_p99: pct(0.99),
            step_us_max: pct(1.0),
            faults: self.faults,
            warnings: self.warnings,
            slip_over_1mm_s: self.slip_1mm_at,
            slip_named_s: self.named_at,
            final_state: state.name().to_string(),
        }
    }
}

/// Runs one scenario file end to end: build, start up, run; writes the report JSON and telemetry.
pub fn run_file(
    cfg: &Config,
    scenario: &Path,
    report: Option<&Path>,
    opts: &SimOptions,
) -> Result<Report, SimError> {
    let s = Scenario::from_file(scenario)?;
    let mut sim = Simulation::new(cfg, &s)?;
    let r = sim.run(opts)?;
    if let Some(field) = non_finite_fields(&r).into_iter().next() {
        return Err(SimError::NonFinite { field });
    }
    if let Some(path) = report {
        write_json(path, &r)?;
    }
    Ok(r)
}

/// The fields of a report that are not finite numbers (JSON writes NaN and ±inf as `null`),
/// by their JSON path (`tau_ext_rmse_nm[1]`).
pub fn non_finite_fields(r: &Report) -> Vec<String> {
    fn walk(v: &serde_json::Value, at: &str, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Null => out.push(at.to_owned()),
            serde_json::Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    walk(x, &format!("{at}[{i}]"), out);
                }
            }
            serde_json::Value::Object(o) => {
                for (k, x) in o {
                    let key = if at.is_empty() {
                        k.clone()
                    } else {
                        format!("{at}.{k}")
                    };
                    walk(x, &key, out);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    match serde_json::to_value(r) {
        Ok(v) => walk(&v, "", &mut out),
        Err(e) => out.push(format!("(report: {e})")),
    }
    out
}

/// Writes a report as pretty JSON. A report with a non-finite measure is refused, naming the
/// field, rather than written with `null` in it.
pub fn write_json(path: &Path, r: &Report) -> Result<(), SimError> {
    if let Some(field) = non_finite_fields(r).into_iter().next() {
        return Err(SimError::NonFinite { field });
    }
    let text = serde_json::to_string_pretty(r).map_err(|e| SimError::Io {
        path: path.display().to_string(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(path, text).map_err(|source| SimError::Io {
        path: path.display().to_string(),
        source,
    })
}
