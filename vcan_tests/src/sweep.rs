//! The capacity map (`clampd-sim sweep`): a grid of box mass × true friction μ × loading, each cell a
//! closed-loop run of the daemon's engine against the emulator, classified by the emulator's ground
//! truth as held, slipped or lost, and compared with what friction can hold.
//!
//! Each cell is a [`Scenario`] generated as scenario TOML ([`CellSpec::scenario_toml`]) and parsed
//! and validated by [`Scenario::from_toml`], then run by [`Simulation`] exactly as `clampd-sim
//! SCENARIO.toml` runs a file (the TOML is written next to the results, so any cell can be re-run
//! with its telemetry). Loadings:
//!
//! - **lifted**: the box is clamped on the table and the table is removed at once
//!   (`remove_support`); the operator tares the weight 1 s later; 2 s hold.
//! - **gradual**: the box is clamped on the table and the object moved 5 cm up off it
//!   (`move_object`, at the configuration's `object_admittance.max_pose_speed`), the table stays;
//!   tare 0.5 s after the move; 2 s hold.
//! - **stacked**: a 0.4 kg box (the cell's mass if lighter) is lifted as in *lifted*, then loads of
//!   at most 1 kg each are stacked on it every 2 s (each placed over 1 s) up to the cell's total mass;
//!   2 s hold after the last one is placed.
//!
//! A cell is *holdable* if m g ≤ 0.9 · 2 μ_true f_max (`contact.f_max` of the configuration used):
//! two contacts, each carrying at most μ_true f_max of tangential force. The outcome: *lost* when
//! the box left the grip (no pad touches it at the end, or the clamp never closed), else *slipped*
//! when it slid more than 5 mm relative to a pad, else *not lifted* when the table still carries
//! it, else *held*. Grid, options, wall time and the map on main: `docs/capacity.md`.

use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use clampd::config::Config;
use serde::{Deserialize, Serialize};

use crate::scenario::Scenario;
use crate::sim::{HELD_MAX_SLIP_M, LOAD_PLACING_S, Report, SimError, SimOptions, Simulation};

/// Gravity used for the capacity lines (m/s²), the emulator's.
pub const G: f64 = 9.81;
/// A cell is holdable if m g ≤ this × 2 μ_true f_max.
pub const HOLDABLE_FACTOR: f64 = 0.9;
/// Mass of the box the stacked loads are put on (kg).
pub const STACK_BASE_KG: f64 = 0.4;
/// Largest single stacked load (kg).
pub const STACK_STEP_MAX_KG: f64 = 1.0;
/// Time from the clamp command to the removal of the table or the start of the lift (s).
pub const SETTLE_S: f64 = 1.5;
/// Height of the gradual lift (m).
pub const LIFT_M: f64 = 0.05;
/// Time between two stacked loads (s); each is placed over [`LOAD_PLACING_S`].
pub const LOAD_INTERVAL_S: f64 = 2.0;
/// Hold after the last event (s).
pub const HOLD_S: f64 = 2.0;

/// How the box comes to be held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Loading {
    /// Clamped on the table, the table removed at once.
    Lifted,
    /// Clamped on the table, the object moved up off it.
    Gradual,
    /// A 0.4 kg box lifted, then loads of up to 1 kg stacked on it.
    Stacked,
}

impl Loading {
    /// Every loading, in map order.
    pub const ALL: [Loading; 3] = [Loading::Lifted, Loading::Gradual, Loading::Stacked];

    /// The name used on the command line, in the JSON and in cell names.
    pub fn name(self) -> &'static str {
        match self {
            Loading::Lifted => "lifted",
            Loading::Gradual => "gradual",
            Loading::Stacked => "stacked",
        }
    }

    /// Parses a name of [`Loading::name`].
    pub fn parse(s: &str) -> Option<Loading> {
        Loading::ALL.into_iter().find(|l| l.name() == s)
    }
}

/// A sweep option could not be used; the message names the option and the value.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A bad option value.
    #[error("{option}: `{value}`: {reason}")]
    Option {
        /// The option (e.g. `--masses`).
        option: &'static str,
        /// The value as given.
        value: String,
        /// Why it is rejected.
        reason: String,
    },
    /// A cell could not be built or run.
    #[error("cell {cell}: {source}")]
    Cell {
        /// The cell's name.
        cell: String,
        /// The simulation error.
        source: Box<SimError>,
    },
    /// A file could not be written.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: String,
        /// The OS or encoder error.
        reason: String,
    },
}

/// The grid: every mass × every μ × every loading.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// Total box masses (kg).
    pub masses: Vec<f64>,
    /// True pad–box friction coefficients.
    pub mus: Vec<f64>,
    /// Loadings.
    pub loadings: Vec<Loading>,
    /// The weight prior the operator gives before the clamp (`expect_load`), as a fraction of the
    /// box's mass (the base box's for `stacked`; its loads arrive unannounced); `None`: none.
    pub prior: Option<f64>,
    /// Delays of the first stacked load beyond its usual time (s; `stacked` cells only, one cell
    /// per delay; `[0.0]`: the usual time). The timing axis: a load that arrives while the floor
    /// of the slip guard probes the friction edge is the hardest moment of a stack.
    pub load_delays: Vec<f64>,
}

impl Grid {
    /// The CI grid: 12 cells; μ below and above the modelled 0.15, at f_max = 80 N three holdable
    /// cells per loading (0.8 kg at both μ, 2.4 kg at μ 0.3) and one beyond capacity (2.4 kg at
    /// μ 0.1, capacity 1.63 kg).
    pub fn small() -> Grid {
        Grid {
            masses: vec![0.8, 2.4],
            mus: vec![0.1, 0.3],
            loadings: Loading::ALL.to_vec(),
            prior: Some(1.0),
            load_delays: vec![0.0],
        }
    }

    /// The full map: 6 μ × 13 masses × 3 loadings = 234 cells, masses up to beyond the capacity at
    /// μ = 0.4 and f_max = 80 N (6.5 kg).
    pub fn full() -> Grid {
        Grid {
            masses: vec![
                0.2, 0.4, 0.8, 1.2, 1.6, 2.0, 2.4, 3.2, 4.0, 4.8, 5.6, 6.4, 7.2,
            ],
            mus: vec![0.1, 0.15, 0.2, 0.25, 0.3, 0.4],
            loadings: Loading::ALL.to_vec(),
            prior: Some(1.0),
            load_delays: vec![0.0],
        }
    }

    /// A preset by name (`small`, `full`).
    pub fn preset(name: &str) -> Result<Grid, SweepError> {
        match name {
            "small" => Ok(Grid::small()),
            "full" => Ok(Grid::full()),
            other => Err(SweepError::Option {
                option: "--grid",
                value: other.to_string(),
                reason: "unknown preset (small, full)".into(),
            }),
        }
    }

    /// The cells, loading-major, then μ, then mass, then load delay (the order of the JSON rows).
    pub fn cells(&self) -> Vec<CellSpec> {
        let mut v = Vec::with_capacity(self.masses.len() * self.mus.len() * self.loadings.len());
        let no_delay = [0.0];
        for &loading in &self.loadings {
            // Only a stack has loads to delay.
            let delays: &[f64] = if loading == Loading::Stacked && !self.load_delays.is_empty() {
                &self.load_delays
            } else {
                &no_delay
            };
            for &mu in &self.mus {
                for &mass in &self.masses {
                    for &load_delay in delays {
                        v.push(CellSpec {
                            loading,
                            mass,
                            mu,
                            prior: self.prior,
                            load_delay,
                        });
                    }
                }
            }
        }
        v
    }
}

/// Parses a list of numbers: `a,b,c` or a range `start:stop:step` (stop included within half a
/// step), each within `[lo, hi]`.
pub fn parse_values(
    option: &'static str,
    text: &str,
    lo: f64,
    hi: f64,
) -> Result<Vec<f64>, SweepError> {
    let bad = |reason: String| SweepError::Option {
        option,
        value: text.to_string(),
        reason,
    };
    let num = |s: &str| -> Result<f64, SweepError> {
        let x: f64 = s
            .trim()
            .parse()
            .map_err(|_| bad(format!("`{}` is not a number", s.trim())))?;
        if x.is_finite() && (lo..=hi).contains(&x) {
            Ok(x)
        } else {
            Err(bad(format!("{x} is outside [{lo}, {hi}]")))
        }
    };
    let values = if text.contains(':') {
        let parts: Vec<&str> = text.split(':').collect();
        let [a, b, step] = parts[..] else {
            return Err(bad("a range is start:stop:step".into()));
        };
        let (a, b) = (num(a)?, num(b)?);
        let step: f64 = step
            .trim()
            .parse()
            .map_err(|_| bad(format!("step `{}` is not a number", step.trim())))?;
        if !(step.is_finite() && step > 0.0) || b < a {
            return Err(bad("needs start ≤ stop and a positive step".into()));
        }
        let n = ((b - a) / step + 0.5).floor() as usize + 1;
        if n > 1000 {
            return Err(bad(format!("{n} values, at most 1000")));
        }
        // Rounded to 1e-9 so that 0.1 + 2 × 0.1 prints as 0.3.
        (0..n)
            .map(|i| ((a + step * i as f64) * 1e9).round() / 1e9)
            .collect()
    } else {
        text.split(',').map(num).collect::<Result<Vec<_>, _>>()?
    };
    if values.is_empty() {
        return Err(bad("no values".into()));
    }
    Ok(values)
}

/// Parses `lifted,gradual,stacked` (any non-empty subset).
pub fn parse_loadings(text: &str) -> Result<Vec<Loading>, SweepError> {
    let mut v = Vec::new();
    for s in text.split(',') {
        let l = Loading::parse(s.trim()).ok_or_else(|| SweepError::Option {
            option: "--loadings",
            value: text.to_string(),
            reason: format!("unknown loading `{}` (lifted, gradual, stacked)", s.trim()),
        })?;
        if !v.contains(&l) {
            v.push(l);
        }
    }
    Ok(v)
}

/// The squeeze the cells run with: the configuration's mode or the paper's constant squeeze.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "mode", content = "force_n")]
pub enum Squeeze {
    /// The optimized squeeze of eq. (9).
    Optimized,
    /// A constant squeeze (N).
    Constant(f64),
}

/// One cell of the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellSpec {
    /// How the box is loaded.
    pub loading: Loading,
    /// Total mass held at the end (kg).
    pub mass: f64,
    /// True friction coefficient pad–box.
    pub mu: f64,
    /// Weight prior told before the clamp, as a fraction of the (base) box's mass; `None`: none.
    pub prior: Option<f64>,
    /// Delay of the first stacked load beyond its usual time (s; 0 for the other loadings).
    pub load_delay: f64,
}

/// `1.2` → `1p20` (scenario names allow letters, digits, `_`, `-`).
fn tag(x: f64) -> String {
    format!("{x:.2}").replace('.', "p")
}

impl CellSpec {
    /// The cell's name, e.g. `lifted_mu0p20_m1p20`.
    pub fn name(&self) -> String {
        let name = format!(
            "{}_mu{}_m{}",
            self.loading.name(),
            tag(self.mu),
            tag(self.mass)
        );
        if self.load_delay > 0.0 {
            format!("{name}_d{}", tag(self.load_delay))
        } else {
            name
        }
    }

    /// The stacked loads (kg each, equal steps of at most [`STACK_STEP_MAX_KG`]) and the base box.
    fn stack(&self) -> (f64, Vec<f64>) {
        let base = STACK_BASE_KG.min(self.mass);
        let rest = self.mass - base;
        if rest <= 1e-9 {
            return (self.mass, Vec::new());
        }
        let n = (rest / STACK_STEP_MAX_KG - 1e-9).ceil().max(1.0) as usize;
        (base, vec![rest / n as f64; n])
    }

    /// The cell as scenario TOML (`lift_speed`: the object's pose speed, m/s, for the gradual lift).
    pub fn scenario_toml(&self, squeeze: Squeeze, lift_speed: f64) -> String {
        let (mode, force) = match squeeze {
            Squeeze::Optimized => ("optimized", 12.0),
            Squeeze::Constant(f) => ("constant", f),
        };
        let object = |mass: f64| {
            format!(
                "[object]\nmass = {mass}\nmu = {}\n[controller]\nsqueeze = \"{mode}\"\nconstant_squeeze = {force}\n",
                self.mu
            )
        };
        let event = |at: f64, body: &str| format!("[[event]]\nat = {at:.3}\n{body}\n");
        // The operator's weight prior, told before the clamp (`expect_load`).
        let told = |mass: f64| match self.prior {
            Some(s) if s > 0.0 => event(
                0.0,
                &format!("kind = \"expect_load\"\nmass = {:.4}", s * mass),
            ),
            _ => String::new(),
        };
        let name = self.name();
        match self.loading {
            Loading::Lifted => {
                let tare = SETTLE_S + 1.0;
                format!(
                    "name = \"{name}\"\ndescription = \"{:.2} kg box, true mu {:.2}, clamped on the table, table removed\"\nduration = {:.3}\n{}{}{}{}",
                    self.mass,
                    self.mu,
                    tare + HOLD_S,
                    object(self.mass),
                    told(self.mass) + &event(0.0, "kind = \"clamp\""),
                    event(SETTLE_S, "kind = \"remove_support\""),
                    event(tare, "kind = \"tare_object\""),
                )
            }
            Loading::Gradual => {
                let tare = SETTLE_S + LIFT_M / lift_speed.max(1e-3) + 0.5;
                format!(
                    "name = \"{name}\"\ndescription = \"{:.2} kg box, true mu {:.2}, clamped on the table, lifted {} m off it\"\nduration = {:.3}\n{}{}{}{}",
                    self.mass,
                    self.mu,
                    LIFT_M,
                    tare + HOLD_S,
                    object(self.mass),
                    told(self.mass) + &event(0.0, "kind = \"clamp\""),
                    event(
                        SETTLE_S,
                        &format!("kind = \"move_object\"\noffset = [0.0, 0.0, {LIFT_M}]")
                    ),
                    event(tare, "kind = \"tare_object\""),
                )
            }
            Loading::Stacked => {
                let (base, loads) = self.stack();
                let tare = SETTLE_S + 1.0;
                let first = tare + 1.0 + self.load_delay.max(0.0);
                let mut events = told(base)
                    + &event(0.0, "kind = \"clamp\"")
                    + &event(SETTLE_S, "kind = \"remove_support\"")
                    + &event(tare, "kind = \"tare_object\"");
                for (i, m) in loads.iter().enumerate() {
                    let at = first + LOAD_INTERVAL_S * i as f64;
                    events += &event(at, &format!("kind = \"add_load\"\nmass = {m}"));
                }
                let end = match loads.len() {
                    0 => tare + HOLD_S,
                    n => first + LOAD_INTERVAL_S * (n - 1) as f64 + LOAD_PLACING_S + HOLD_S,
                };
                format!(
                    "name = \"{name}\"\ndescription = \"{base:.2} kg box, true mu {:.2}, lifted, {} loads stacked up to {:.2} kg\"\nduration = {end:.3}\n{}{events}",
                    self.mu,
                    loads.len(),
                    self.mass,
                    object(base),
                )
            }
        }
    }

    /// Physical capacity 2 μ_true f_max / g (kg).
    pub fn capacity_kg(&self, f_max: f64) -> f64 {
        2.0 * self.mu * f_max / G
    }

    /// m g ≤ [`HOLDABLE_FACTOR`] · 2 μ_true f_max.
    pub fn holdable(&self, f_max: f64) -> bool {
        self.mass * G <= HOLDABLE_FACTOR * 2.0 * self.mu * f_max + 1e-9
    }
}

/// What happened to the box (emulator ground truth).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Slipped at most 5 mm relative to the pads and still in the grip at the end.
    Held,
    /// Slipped more than 5 mm but still in the grip.
    Slipped,
    /// Slipped at most 5 mm but still resting on the table at the end: the grip never lifted it
    /// (gradual lift; e.g. the object admittance's sag m g / K_a exceeding the lift).
    NotLifted,
    /// Left the grip (or was never clamped).
    Lost,
}

impl Outcome {
    /// From a run's report.
    pub fn of(r: &Report) -> Outcome {
        if !r.clamped || !r.contact_final {
            Outcome::Lost
        } else if r.max_slip_m > HELD_MAX_SLIP_M {
            Outcome::Slipped
        } else if r.support_force_final_n > crate::sim::CONTACT_N {
            Outcome::NotLifted
        } else {
            Outcome::Held
        }
    }

    /// `held`, `slipped`, `lost`.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Held => "held",
            Outcome::Slipped => "slipped",
            Outcome::NotLifted => "not_lifted",
            Outcome::Lost => "lost",
        }
    }
}

/// One row of `sweep.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CellResult {
    /// Scenario name of the cell.
    pub name: String,
    /// Loading.
    pub loading: Loading,
    /// Total mass at the end (kg).
    pub mass_kg: f64,
    /// True friction coefficient.
    pub mu_true: f64,
    /// Delay of the first stacked load beyond its usual time (s).
    #[serde(default)]
    pub load_delay_s: f64,
    /// 2 μ_true f_max / g (kg).
    pub capacity_kg: f64,
    /// m g ≤ 0.9 · 2 μ_true f_max.
    pub holdable: bool,
    /// Held, slipped or lost.
    pub outcome: Outcome,
    /// Largest slip of the box relative to either pad (mm).
    pub max_slip_mm: f64,
    /// Largest fall of the box below its height at the clamp (mm, capped at 1000).
    pub box_drop_mm: f64,
    /// Measured squeeze at the end (N).
    pub squeeze_final_n: f64,
    /// Largest measured squeeze while clamped (N).
    pub squeeze_peak_n: f64,
    /// True normal force at the end, mean of the pads (N).
    pub true_normal_final_n: f64,
    /// True normal force of the table on the box at the end (N).
    pub support_force_final_n: f64,
    /// Warnings the daemon raised, each name once, in order of first occurrence.
    pub warnings: Vec<String>,
    /// Faults the daemon raised, each name once, in order of first occurrence.
    pub faults: Vec<String>,
    /// Engine state at the end.
    pub final_state: String,
    /// Simulated duration of the cell (s).
    pub simulated_s: f64,
    /// Time from the true slip passing 1 mm to the first `slip` warning or lost-object fault
    /// (ms; negative: named before the 1 mm); absent when the slip never passed 1 mm or was
    /// never named.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slip_named_after_ms: Option<f64>,
}

impl CellResult {
    /// The cell's slide or loss was named: a `slip` warning, or a loss fault (`contact_lost`,
    /// `object_lost`).
    pub fn slip_named(&self) -> bool {
        self.warnings.iter().any(|w| w == "slip")
            || self
                .faults
                .iter()
                .any(|f| f == "contact_lost" || f == "object_lost")
    }

    /// A holdable cell that was not held.
    pub fn failed(&self) -> bool {
        self.holdable && self.outcome != Outcome::Held
    }

    /// A line naming the failure.
    pub fn failure(&self) -> String {
        format!(
            "{}: {:.2} kg at mu {:.2} is holdable (capacity {:.2} kg) but was {} (max slip {:.1} mm, warnings: [{}], faults: [{}])",
            self.name,
            self.mass_kg,
            self.mu_true,
            self.capacity_kg,
            self.outcome.name(),
            self.max_slip_mm,
            self.warnings.join(", "),
            self.faults.join(", ")
        )
    }
}

fn unique(names: &[String]) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for n in names {
        if !v.contains(n) {
            v.push(n.clone());
        }
    }
    v
}

/// The configuration values the sweep used (in `sweep.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ConfigUsed {
    /// The configuration file.
    pub file: String,
    /// `contact.f_max` (N).
    pub f_max_n: f64,
    /// `contact.f_min` (N).
    pub f_min_n: f64,
    /// `contact.mu`, modelled friction per contact.
    pub mu_model: [f64; 2],
    /// `internal_force.optimal_margin` (N).
    pub optimal_margin_n: f64,
    /// `object_admittance.max_pose_speed` (m/s), the gradual lift's speed.
    pub max_pose_speed_m_s: f64,
    /// The squeeze the cells ran with.
    pub squeeze: Squeeze,
}

/// Settings of a sweep run.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Cells run at once (each its own engine and emulator).
    pub jobs: usize,
    /// The squeeze of every cell.
    pub squeeze: Squeeze,
}

/// The whole sweep (`sweep.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SweepReport {
    /// The configuration values used.
    pub config: ConfigUsed,
    /// g (m/s²) of the capacity lines.
    pub g: f64,
    /// Holdable if m g ≤ this × 2 μ_true f_max.
    pub holdable_factor: f64,
    /// Slip above which a box counts as slipped (mm).
    pub slip_threshold_mm: f64,
    /// Modelled capacity 2 min(μ_model) f_max / g (kg).
    pub modelled_capacity_kg: f64,
    /// Grid masses (kg).
    pub masses_kg: Vec<f64>,
    /// Grid μ values.
    pub mu_true: Vec<f64>,
    /// Grid loadings.
    pub loadings: Vec<Loading>,
    /// Delays of the first stacked load (s).
    #[serde(default)]
    pub load_delays_s: Vec<f64>,
    /// Cells run in parallel.
    pub jobs: usize,
    /// Wall time of the sweep (s).
    pub wall_s: f64,
    /// Simulated time of all cells (s).
    pub simulated_s: f64,
    /// One row per cell, in [`Grid::cells`] order.
    pub cells: Vec<CellResult>,
    /// Holdable cells that were not held, named.
    pub failures: Vec<String>,
}

impl SweepReport {
    /// Reads a `sweep.json` back (e.g. to redraw its figure).
    pub fn read_json(path: &Path) -> Result<SweepReport, SweepError> {
        let io = |reason: String| SweepError::Io {
            path: path.display().to_string(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| io(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| io(format!("not a sweep report: {e}")))
    }

    /// Writes `sweep.json`.
    pub fn write_json(&self, path: &Path) -> Result<(), SweepError> {
        let io = |reason: String| SweepError::Io {
            path: path.display().to_string(),
            reason,
        };
        let text = serde_json::to_string_pretty(self).map_err(|e| io(e.to_string()))?;
        std::fs::write(path, text).map_err(|e| io(e.to_string()))
    }

    /// The worst cell at (loading, mass, μ) — with load delays there is one per delay: a failure
    /// first, then lost, slipped, not lifted, held, then the larger slip.
    fn worst(&self, loading: Loading, mass: f64, mu: f64) -> Option<&CellResult> {
        let rank = |c: &CellResult| {
            let o = match c.outcome {
                Outcome::Lost => 3,
                Outcome::Slipped => 2,
                Outcome::NotLifted => 1,
                Outcome::Held => 0,
            };
            (c.failed(), o)
        };
        self.cells
            .iter()
            .filter(|c| c.loading == loading && c.mass_kg == mass && c.mu_true == mu)
            .max_by(|a, b| {
                rank(a)
                    .cmp(&rank(b))
                    .then(a.max_slip_mm.total_cmp(&b.max_slip_mm))
            })
    }

    /// The summary table: per loading, masses down, μ across; each cell `held`/`slip N`/`LOST`
    /// with the slip in mm, `*` on holdable cells, `!` on holdable cells not held (with load
    /// delays, the worst cell of each).
    pub fn table(&self) -> String {
        let mut s = String::new();
        for &loading in &self.loadings {
            s += &format!("\n{:<14}", loading.name());
            for mu in &self.mu_true {
                s += &format!("{:>14}", format!("mu {mu:.2}"));
            }
            s += &format!("\n{:<14}", "  capacity");
            for mu in &self.mu_true {
                s += &format!(
                    "{:>14}",
                    format!("{:.2} kg", 2.0 * mu * self.config.f_max_n / G)
                );
            }
            s.push('\n');
            for &m in &self.masses_kg {
                s += &format!("{:<14}", format!("  {m:.2} kg"));
                for &mu in &self.mu_true {
                    let c = self.worst(loading, m, mu);
                    let text = match c {
                        None => "-".to_string(),
                        Some(c) => {
                            let mark = if c.failed() {
                                "!"
                            } else if c.holdable {
                                "*"
                            } else {
                                " "
                            };
                            let o = match c.outcome {
                                Outcome::Held => format!("held {:.1}", c.max_slip_mm),
                                Outcome::Slipped => format!("slip {:.0}", c.max_slip_mm),
                                Outcome::Lost => "LOST".to_string(),
                                Outcome::NotLifted => "on table".to_string(),
                            };
                            format!("{o}{mark}")
                        }
                    };
                    s += &format!("{text:>14}");
                }
                s.push('\n');
            }
        }
        let count = |o: Outcome| self.cells.iter().filter(|c| c.outcome == o).count();
        s += &format!(
            "\n{} cells: {} held, {} slipped (> {} mm), {} not lifted off the table, {} lost; {} holdable (* : m g ≤ {} · 2 μ f_max), {} of them not held (!)\n\
             squeeze {:?}, f_max {} N, modelled mu {:?} (modelled capacity {:.2} kg); {} jobs, {:.1} s wall for {:.0} s simulated",
            self.cells.len(),
            count(Outcome::Held),
            count(Outcome::Slipped),
            self.slip_threshold_mm,
            count(Outcome::NotLifted),
            count(Outcome::Lost),
            self.cells.iter().filter(|c| c.holdable).count(),
            self.holdable_factor,
            self.failures.len(),
            self.config.squeeze,
            self.config.f_max_n,
            self.config.mu_model,
            self.modelled_capacity_kg,
            self.jobs,
            self.wall_s,
            self.simulated_s,
        );
        s
    }

    /// The capacity map figure: one panel per loading.
    pub fn plot(&self, path: &Path) -> Result<(), SweepError> {
        use clampd::plot::{CapacityLines, CapacityOutcome, CapacityPanel, CapacityPoint};
        let panels: Vec<CapacityPanel> = self
            .loadings
            .iter()
            .map(|&l| CapacityPanel {
                title: match l {
                    Loading::Lifted => "lifted: table removed at once".to_string(),
                    Loading::Gradual => {
                        format!("gradual: moved {} cm up off the table", LIFT_M * 100.0)
                    }
                    Loading::Stacked => {
                        format!("stacked: {STACK_BASE_KG} kg + loads ≤ {STACK_STEP_MAX_KG} kg")
                    }
                },
                points: self
                    .cells
                    .iter()
                    .filter(|c| c.loading == l)
                    // One point per (μ, mass): the worst of its load delays.
                    .filter(|c| {
                        self.worst(l, c.mass_kg, c.mu_true)
                            .is_some_and(|w| std::ptr::eq(w, *c))
                    })
                    .map(|c| CapacityPoint {
                        mu: c.mu_true,
                        mass_kg: c.mass_kg,
                        outcome: match c.outcome {
                            Outcome::Held => CapacityOutcome::Held,
                            Outcome::Slipped => CapacityOutcome::Slipped,
                            Outcome::Lost => CapacityOutcome::Lost,
                            Outcome::NotLifted => CapacityOutcome::NotLifted,
                        },
                        holdable: c.holdable,
                    })
                    .collect(),
            })
            .collect();
        let lines = CapacityLines {
            f_max_n: self.config.f_max_n,
            mu_model: self.config.mu_model[0].min(self.config.mu_model[1]),
            g: G,
            holdable_factor: HOLDABLE_FACTOR,
        };
        let opts = clampd::plot::PlotOptions {
            width: 640 * panels.len().max(1) as u32,
            height: 700,
        };
        clampd::plot::plot_capacity_map(&panels, &lines, path, &opts).map_err(|e| SweepError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })
    }
}

/// Builds a cell's scenario (the TOML of [`CellSpec::scenario_toml`], validated).
pub fn cell_scenario(
    cfg: &Config,
    spec: &CellSpec,
    squeeze: Squeeze,
) -> Result<Scenario, SweepError> {
    let pieces = spec.stack().1.len() * crate::sim::LOAD_STEPS;
    if spec.loading == Loading::Stacked && pieces > crate::physics::rigid_box::MAX_LOADS {
        return Err(SweepError::Option {
            option: "--masses",
            value: format!("{}", spec.mass),
            reason: format!(
                "{}: a stack of more than {} loads (the emulator holds {} load pieces, {} per load)",
                spec.name(),
                crate::physics::rigid_box::MAX_LOADS / crate::sim::LOAD_STEPS,
                crate::physics::rigid_box::MAX_LOADS,
                crate::sim::LOAD_STEPS,
            ),
        });
    }
    let toml = spec.scenario_toml(squeeze, cfg.controller.object_admittance.max_pose_speed);
    Scenario::from_toml(&toml, &spec.name()).map_err(|e| SweepError::Cell {
        cell: spec.name(),
        source: Box::new(e.into()),
    })
}

/// Runs one cell in closed loop and classifies it.
pub fn run_cell(
    cfg: &Config,
    spec: &CellSpec,
    squeeze: Squeeze,
    pipelined: bool,
) -> Result<CellResult, SweepError> {
    let s = cell_scenario(cfg, spec, squeeze)?;
    let cell_err = |source: SimError| SweepError::Cell {
        cell: spec.name(),
        source: Box::new(source),
    };
    let mut sim = Simulation::new(cfg, &s).map_err(cell_err)?;
    if !pipelined {
        // Another cell runs on the other cores; the physics worker thread would only compete.
        let _ = sim.set_pipelined(false);
    }
    // A box out of the grip is lost for good: stop its cell there.
    let opts = SimOptions {
        stop_when_lost: true,
        ..SimOptions::default()
    };
    let r = sim.run(&opts).map_err(cell_err)?;
    let f_max = cfg.controller.contact.f_max;
    Ok(CellResult {
        name: spec.name(),
        loading: spec.loading,
        mass_kg: spec.mass,
        mu_true: spec.mu,
        load_delay_s: spec.load_delay,
        capacity_kg: spec.capacity_kg(f_max),
        holdable: spec.holdable(f_max),
        outcome: Outcome::of(&r),
        max_slip_mm: r.max_slip_m * 1e3,
        box_drop_mm: r.box_drop_m * 1e3,
        squeeze_final_n: r.internal_force_final_n,
        squeeze_peak_n: r.internal_force_max_n,
        true_normal_final_n: r.true_normal_force_final_n,
        support_force_final_n: r.support_force_final_n,
        warnings: unique(&r.warnings),
        faults: unique(&r.faults),
        final_state: r.final_state.clone(),
        simulated_s: r.simulated_s,
        slip_named_after_ms: r
            .slip_over_1mm_s
            .zip(r.slip_named_s)
            .map(|(slip, named)| (named - slip) * 1e3),
    })
}

/// The number of cores (the default of `--jobs`).
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Runs every cell of `cells`, `settings.jobs` at a time on their own threads (each cell its own
/// engine and emulator; the results do not depend on the job count), and collects the report.
/// `each` is called once per finished cell (in completion order), e.g. for progress.
pub fn run(
    cfg: &Config,
    config_file: &Path,
    grid: &Grid,
    settings: &Settings,
    each: impl Fn(&CellResult) + Sync,
) -> Result<SweepReport, SweepError> {
    let cells = grid.cells();
    // Every cell's scenario is valid before any runs.
    for spec in &cells {
        cell_scenario(cfg, spec, settings.squeeze)?;
    }
    let jobs = settings.jobs.clamp(1, cells.len().max(1));
    // Pipelining uses a second core per cell: worth it only when the cells leave cores free.
    let pipelined = jobs < default_jobs();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<CellResult, SweepError>>>> =
        Mutex::new((0..cells.len()).map(|_| None).collect());
    let wall = std::time::Instant::now();
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(spec) = cells.get(i) else { break };
                    let r = run_cell(cfg, spec, settings.squeeze, pipelined);
                    if let Ok(c) = &r {
                        each(c);
                    }
                    let failed = r.is_err();
                    if let Ok(mut v) = results.lock() {
                        v[i] = Some(r);
                    }
                    if failed {
                        // Stop handing out cells: the sweep reports the first error.
                        next.store(cells.len(), Ordering::Relaxed);
                    }
                }
            });
        }
    });
    let wall_s = wall.elapsed().as_secs_f64();
    let results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    let mut rows = Vec::with_capacity(cells.len());
    for (spec, r) in cells.iter().zip(results) {
        match r {
            Some(Ok(c)) => rows.push(c),
            Some(Err(e)) => return Err(e),
            None => {
                return Err(SweepError::Cell {
                    cell: spec.name(),
                    source: Box::new(SimError::Scenario {
                        key: "cell".into(),
                        value: spec.name(),
                        reason: "not run (an earlier cell failed)",
                    }),
                });
            }
        }
    }
    let c = &cfg.controller;
    let failures = rows
        .iter()
        .filter(|r| r.failed())
        .map(CellResult::failure)
        .collect();
    Ok(SweepReport {
        config: ConfigUsed {
            file: config_file.display().to_string(),
            f_max_n: c.contact.f_max,
            f_min_n: c.contact.f_min,
            mu_model: c.contact.mu,
            optimal_margin_n: c.internal_force.optimal_margin,
            max_pose_speed_m_s: c.object_admittance.max_pose_speed,
            squeeze: settings.squeeze,
        },
        g: G,
        holdable_factor: HOLDABLE_FACTOR,
        slip_threshold_mm: HELD_MAX_SLIP_M * 1e3,
        modelled_capacity_kg: 2.0 * c.contact.mu[0].min(c.contact.mu[1]) * c.contact.f_max / G,
        masses_kg: grid.masses.clone(),
        mu_true: grid.mus.clone(),
        loadings: grid.loadings.clone(),
        load_delays_s: grid.load_delays.clone(),
        jobs,
        wall_s,
        simulated_s: rows.iter().map(|r| r.simulated_s).sum(),
        cells: rows,
        failures,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stacked_loads_are_equal_steps_of_at_most_one_kilogram_up_to_the_total() {
        let c = |mass| CellSpec {
            loading: Loading::Stacked,
            mass,
            mu: 0.2,
            prior: None,
            load_delay: 0.0,
        };
        assert_eq!(c(0.2).stack(), (0.2, vec![]));
        assert_eq!(c(0.4).stack(), (0.4, vec![]));
        let (b, l) = c(1.4).stack();
        assert_eq!((b, l.len()), (0.4, 1));
        assert!((l[0] - 1.0).abs() < 1e-12);
        let (b, l) = c(3.2).stack();
        assert_eq!((b, l.len()), (0.4, 3));
        assert!(l.iter().all(|&m| m <= 1.0) && (b + l.iter().sum::<f64>() - 3.2).abs() < 1e-12);
    }

    #[test]
    fn every_cell_of_the_full_grid_is_a_valid_scenario_with_its_total_mass() {
        let cfg = crate::sim::shipped_config().expect("shipped config");
        let cells = Grid::full().cells();
        assert!(cells.len() >= 100, "{} cells", cells.len());
        for spec in cells {
            let s = cell_scenario(&cfg, &spec, Squeeze::Optimized).expect("valid");
            let total = s.object_mass_at(s.duration);
            assert!((total - spec.mass).abs() < 1e-9, "{}: {total}", spec.name());
            // Every event happens before the final 2 s hold.
            let last = s.events.last().map_or(0.0, |e| e.at);
            assert!(s.duration - last >= HOLD_S - 1e-9, "{}", spec.name());
        }
    }

    #[test]
    fn load_delays_make_one_stacked_cell_each_with_its_first_load_later() {
        let cfg = crate::sim::shipped_config().expect("shipped config");
        let grid = Grid {
            masses: vec![1.2],
            mus: vec![0.1],
            loadings: Loading::ALL.to_vec(),
            prior: Some(1.0),
            load_delays: vec![0.0, 0.6],
        };
        let cells = grid.cells();
        let names: Vec<String> = cells.iter().map(CellSpec::name).collect();
        // Lifted and gradual have no loads to delay: one cell each; stacked one per delay.
        assert_eq!(
            names,
            [
                "lifted_mu0p10_m1p20",
                "gradual_mu0p10_m1p20",
                "stacked_mu0p10_m1p20",
                "stacked_mu0p10_m1p20_d0p60"
            ]
        );
        let first_load = |spec: &CellSpec| {
            let s = cell_scenario(&cfg, spec, Squeeze::Optimized).expect("valid");
            let t = s
                .events
                .iter()
                .find(|e| matches!(e.kind, crate::scenario::EventKind::AddLoad { .. }))
                .map(|e| e.at)
                .expect("a stacked load");
            (t, s.duration)
        };
        let (t0, d0) = first_load(&cells[2]);
        let (t1, d1) = first_load(&cells[3]);
        assert!(
            (t1 - t0 - 0.6).abs() < 1e-9 && (d1 - d0 - 0.6).abs() < 1e-9,
            "{t0} {t1}"
        );
    }

    #[test]
    fn holdable_is_nine_tenths_of_twice_mu_f_max() {
        let c = |mass, mu| CellSpec {
            loading: Loading::Lifted,
            mass,
            mu,
            prior: None,
            load_delay: 0.0,
        };
        // 2 · 0.2 · 80 / 9.81 = 3.262 kg; 0.9 of it = 2.936 kg.
        assert!(c(2.93, 0.2).holdable(80.0));
        assert!(!c(2.94, 0.2).holdable(80.0));
        assert!((c(1.0, 0.2).capacity_kg(80.0) - 3.2620).abs() < 1e-3);
    }

    #[test]
    fn bad_options_name_the_option_and_the_value() {
        let e = parse_values("--masses", "0.2,x", 0.01, 50.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--masses") && e.contains("`x`"), "{e}");
        let e = parse_values("--mu", "0.1,3", 0.01, 2.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--mu") && e.contains("outside"), "{e}");
        let e = parse_values("--mu", "0.4:0.1:0.1", 0.01, 2.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("start ≤ stop"), "{e}");
        let e = parse_loadings("lifted,dropped").unwrap_err().to_string();
        assert!(e.contains("dropped"), "{e}");
        assert!(Grid::preset("huge").is_err());
        let cfg = crate::sim::shipped_config().expect("shipped config");
        let heavy = CellSpec {
            loading: Loading::Stacked,
            mass: 12.0,
            mu: 0.3,
            prior: None,
            load_delay: 0.0,
        };
        let e = cell_scenario(&cfg, &heavy, Squeeze::Optimized)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--masses") && e.contains("stacked_mu0p30_m12p00"),
            "{e}"
        );
        assert_eq!(
            parse_values("--mu", "0.1:0.3:0.1", 0.01, 2.0).unwrap(),
            vec![0.1, 0.2, 0.3]
        );
    }
}
