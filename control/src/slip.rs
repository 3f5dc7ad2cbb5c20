//! The slip guard: a squeeze that rises fast on a new load and decays slowly, slip onsets found
//! from the carried load, the online friction estimate μ̂, and slip as a named condition (beyond
//! the paper; issue 14).
//!
//! **Why eq. (9) alone loses boxes.** Eq. (9) is fed the *measured* object wrench W_a. While a
//! contact sticks its tangential force is its share of the load; while it slides it is capped at
//! μ_true f_n. A sliding box therefore shows eq. (9) a load of at most 2 μ_true f, and with a
//! modelled μ ≥ μ_true the optimum only asks for the squeeze it already has.
//!
//! **What the guard does** (per Clamped cycle, after eq. (9)):
//! * *Load rise → fast rise.* When the carried load L = |f_a| (the force part of W_a) rises above
//!   the last verified load L_v by more than max(`load_rise`, 10 % L_v), the squeeze floor jumps to
//!   F_up = min(f_max, max(2 f, max_i |f_t,i| / μ_low + margin)) and keeps rising with it while the
//!   load rises: f_t,i are the pads' tangential forces and μ_low (`slip.mu_low`) the lowest
//!   friction the pads may meet. A sticking load needs at most max_i |f_t,i| / μ_low; a sliding
//!   one shows |f_t,i| = μ_true f_n,i, so F_up ≥ (μ_true / μ_low) f grows until it sticks.
//! * *Verified.* When L stayed within ±max(`load_rise`, 5 %) for `settle_time` the load is
//!   verified: L_v = L, and (`auto_tare`) the object weight feed-forward of eq. (8) is latched —
//!   the weight prior from the lift. The floor then decays with `decay_tau` towards eq. (9)'s
//!   target.
//! * *Onset.* A verified load does not change when only the squeeze falls; if L falls below
//!   L_v − max(0.15 N, `onset_drop` L_v) while the floor decays, friction stopped carrying it: the
//!   contacts began to slide at the ratios ρ_i = |f_t,i| / f_n,i of the cycle before. μ̂_i = ρ_i
//!   (the larger ratio of the two pads, i.e. the one that slid), the floor goes back to the squeeze
//!   of the onset divided by the safety factor s (`mu_safety`) and the decay stops there: eq. (9)
//!   from now on uses μ_used,i = min(μ_cfg,i, s μ̂_i), which asks the same.
//! * *μ̂ recovery.* A μ̂ that was too low only costs squeeze. While the contacts stick with margin
//!   (ρ < 0.8 μ_used) μ̂ relaxes towards the configured prior μ_cfg / s with `mu_relax_tau`; the
//!   next onset measures it again. A contact seen sticking at a ratio above μ̂ raises μ̂ to that
//!   ratio at once.
//! * *Slip estimate and event.* The robot does not see the box. From the first rise of an episode
//!   the guard integrates a = g − L / m̂ (m̂ = the largest L / g seen: a lower bound of the mass, so
//!   a lower bound of the slide) to a slip speed and distance; the episode ends when the load is
//!   verified. Distance above `event_distance` → [`SlipStatus::event`] once per episode. Sliding
//!   with the squeeze at f_max for `lost_time` is [`SlipStatus::lost`].
//!
//! Allocation-free: fixed-size state updated once per cycle.

use nalgebra::Vector6;
use serde::{Deserialize, Serialize};

use crate::internal_force::FX;
use crate::lowpass_gain;
use crate::types::SampleTiming;

/// Standard gravity (m/s²) of the slip estimate.
pub const G: f64 = 9.81;
/// Normal force (N) below which a pad's ratio is not evaluated.
const MIN_NORMAL: f64 = 1.0;
/// How long the carried load must stay below the verified one to be a slip onset, s.
const ONSET_TIME: f64 = 0.01;
/// Window (time constant, s) of the kinetic-friction signature ([`Kinetic`]).
const KINETIC_WINDOW: f64 = 0.03;
/// How long the signature must persist to call a pad sliding, s.
const KINETIC_TIME: f64 = 0.02;
/// Dwell (s) between two steps of the floor's decay ([`SlipGuard::update`]).
const DECAY_DWELL: f64 = 0.05;
/// How long a told load must be held short at the limit to name the slide, s
/// ([`SlipGuard::observe_lift`]).
const SHORT_TIME: f64 = 0.02;
/// Time constant (s) of the slow carried load a sudden transfer is measured against, and the
/// longest time (s) from that transfer to the start of the plateau ([`SlipGuard::observe_lift`]).
const SHORT_RISE_TAU: f64 = 0.05;
const SHORT_AFTER_RISE: f64 = 0.1;
/// Means of the carried load over successive `DECAY_DWELL` windows while the floor decays. A box
/// that starts to slide at the friction edge carries a few hundredths of a newton less than its
/// weight, and the squeeze it slides at holds itself up (the friction drags the pads inwards):
/// the filtered load cannot tell that from noise for hundreds of ms, a 50 ms mean can (the
/// difference of two successive means has σ ≈ 0.012 N in the emulator; a slide takes 0.05–0.1 N
/// within one window). Each mean is compared with the one before only: a sticking box's
/// measured load also drifts with the squeeze as it decays (≈ 0.015 N per N of squeeze measured
/// in an adopted clamp, 0.046 N over four windows), which a longer reference would take for a
/// slide.
#[derive(Debug, Clone, Copy, Default)]
struct LoadWindows {
    sum: f64,
    time: f64,
    n: u32,
    prev: Option<f64>,
}

impl LoadWindows {
    /// Adds one sample; at the end of a window returns (its mean, the previous window's mean)
    /// once there is a previous one.
    fn push(&mut self, load: f64, dt: f64) -> Option<(f64, f64)> {
        self.sum += load;
        self.n += 1;
        self.time += dt;
        if self.time < DECAY_DWELL - 1e-9 {
            return None;
        }
        let mean = self.sum / f64::from(self.n);
        let prev = self.prev.replace(mean);
        self.sum = 0.0;
        self.n = 0;
        self.time = 0.0;
        prev.map(|p| (mean, p))
    }
}

/// Band (fraction of the plateau ratio) within which a pad's ratio counts as level
/// ([`PadPlateaus`]).
const PLATEAU_BAND: f64 = 0.04;
/// Fall of a pad's normal force (fraction) along a level ratio that makes it a slide: a sticking
/// pad's ratio would have risen by as much ([`PadPlateaus`]).
const PLATEAU_FALL: f64 = 0.10;

/// A pad that slides while the decay lowers the squeeze, told from the pad's own forces in the
/// `DECAY_DWELL` means. A sticking pad keeps its tangential force while its normal force falls,
/// so its ratio ρ_i = |f_t,i| / f_n,i rises as 1 / f_n,i; a pad at its friction edge sheds load to
/// the other pad instead, and its ratio stays level at μ while f_n,i falls. Measured (0.4 kg at true
/// μ 0.1, the decay from 47 N): from 3.0 s the left pad's ratio stayed at 0.098–0.099 while the
/// squeeze fell 23.8 → 20.2 N, its |f_t| 2.33 → 1.96 N and the right pad's 1.57 → 1.94 N, the
/// carried load unchanged (3.79–3.81 N) — invisible to the load tests — and the box crept 0.25 mm;
/// a load stacked at 3.5 s then slid 50 mm. A level ratio (within ±`PLATEAU_BAND`) over a fall of
/// f_n,i by `PLATEAU_FALL` at a ratio ≥ 0.9 μ_low is such an onset; the elasticity of a sticking
/// pad whose share drifts with the arms (measured: the right pad's |f_t| fell 17 % over a 35 %
/// squeeze fall) is ≈ 0.5, which this does not reach.
#[derive(Debug, Clone, Copy, Default)]
struct PadPlateaus {
    f_n: [f64; 2],
    f_t: [f64; 2],
    time: f64,
    n: u32,
    /// Per pad: the plateau's ratio and the normal force where it began (0: none).
    ratio: [f64; 2],
    start_f_n: [f64; 2],
}

impl PadPlateaus {
    /// Adds one sample of each pad's f_n, |f_t|; at the end of a window returns the pad whose
    /// ratio stayed level over a `PLATEAU_FALL` fall of its normal force at a ratio ≥ `min_ratio`,
    /// with that ratio.
    fn push(
        &mut self,
        f_n: [f64; 2],
        f_t: [f64; 2],
        min_ratio: f64,
        dt: f64,
    ) -> Option<(usize, f64)> {
        for i in 0..2 {
            self.f_n[i] += f_n[i];
            self.f_t[i] += f_t[i];
        }
        self.n += 1;
        self.time += dt;
        if self.time < DECAY_DWELL - 1e-9 {
            return None;
        }
        let n = f64::from(self.n);
        let mut found: Option<(usize, f64)> = None;
        for i in 0..2 {
            let f_n = self.f_n[i] / n;
            let f_t = self.f_t[i] / n;
            self.f_n[i] = 0.0;
            self.f_t[i] = 0.0;
            if f_n <= MIN_NORMAL {
                self.ratio[i] = 0.0;
                continue;
            }
            let rho = f_t / f_n;
            if self.ratio[i] <= 0.0 || (rho - self.ratio[i]).abs() > PLATEAU_BAND * self.ratio[i] {
                self.ratio[i] = rho;
                self.start_f_n[i] = f_n;
            } else if f_n <= (1.0 - PLATEAU_FALL) * self.start_f_n[i]
                && self.ratio[i] >= min_ratio
                && found.is_none_or(|(_, r)| self.ratio[i] > r)
            {
                found = Some((i, self.ratio[i]));
            }
        }
        self.n = 0;
        self.time = 0.0;
        found
    }
}

/// Block length (s) and capacity of the episode's load log ([`EpisodeLoads`]): 5 ms blocks,
/// 5.12 s.
const LOG_BLOCK: f64 = 0.005;
const LOG_LEN: usize = 1024;
/// A block whose mean load is below this fraction of the verified load was carried mostly by
/// something else (a support) or by nothing: the slide estimate starts after the last one.
const SUPPORTED_FRACTION: f64 = 0.25;
/// The smallest upward load (N) that counts as the object carried (`SlipGuard::on_support`).
const SUPPORT_MIN_LOAD: f64 = 1.0;

/// The carried load of an episode in 5 ms block means (a fixed ring, no allocation), so that a
/// new load's slide estimate, made when the load is verified (m̂ = L_v / g known), can start where
/// the box stopped resting on something else. a = g − L / m̂ holds only for a box nothing but the
/// pads carries: integrated over the time the box stood on its support (L ≈ 0 there, the support
/// carrying m g), it reads a fall that never happened (measured: 725 mm "slid" by a 0.8 kg box
/// that slid 0.04 mm, its episode opened on the table by a 1 N load rise).
#[derive(Debug, Clone, Copy)]
struct EpisodeLoads {
    blocks: [f64; LOG_LEN],
    head: usize,
    len: usize,
    sum: f64,
    time: f64,
}

impl Default for EpisodeLoads {
    fn default() -> Self {
        Self {
            blocks: [0.0; LOG_LEN],
            head: 0,
            len: 0,
            sum: 0.0,
            time: 0.0,
        }
    }
}

impl EpisodeLoads {
    fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
        self.sum = 0.0;
        self.time = 0.0;
    }

    fn push(&mut self, load: f64, dt: f64) {
        self.sum += load * dt;
        self.time += dt;
        if self.time >= LOG_BLOCK - 1e-9 {
            self.blocks[self.head] = self.sum / self.time;
            self.head = (self.head + 1) % LOG_LEN;
            self.len = (self.len + 1).min(LOG_LEN);
            self.sum = 0.0;
            self.time = 0.0;
        }
    }

    /// (T, ∫L dt, ∬L dt²) over the blocks after the last one below `SUPPORTED_FRACTION` of
    /// `verified` (all logged blocks if none is).
    fn since_support(&self, verified: f64) -> (f64, f64, f64) {
        let at = |k: usize| self.blocks[(self.head + LOG_LEN - self.len + k) % LOG_LEN];
        let start = (0..self.len)
            .rev()
            .find(|&k| at(k) < SUPPORTED_FRACTION * verified)
            .map_or(0, |k| k + 1);
        let (mut t, mut i1, mut i2) = (0.0, 0.0, 0.0);
        for k in start..self.len {
            t += LOG_BLOCK;
            i1 += at(k) * LOG_BLOCK;
            i2 += i1 * LOG_BLOCK;
        }
        (t, i1, i2)
    }
}

/// The pad (0 left, 1 right) with the larger ratio |f_t| / f_n; the left one on a tie.
fn larger_ratio_pad(ratio: &[f64; 2]) -> u8 {
    if ratio[0] >= ratio[1] { 0 } else { 1 }
}

/// The kinetic-friction signature of one pad, over an exponentially weighted window: a sliding
/// contact's tangential force follows μ_k f_n, so while f_n varies (a squeeze that rises, rings
/// or dips) f_t varies in proportion — strongly correlated with f_n, with a slope equal to the
/// ratio f_t / f_n itself. A sticking contact's f_t is set by the load it carries, not by f_n
/// (a squeeze rise leaves it; a load shock raises it while f_n dips). Needs no mass and no
/// support state: it reads a slide from the pad's own forces (beyond the paper).
#[derive(Debug, Clone, Copy, Default)]
struct Kinetic {
    n: f64,
    t: f64,
    nn: f64,
    nt: f64,
    tt: f64,
    primed: bool,
}

impl Kinetic {
    fn update(&mut self, f_n: f64, f_t: f64, a: f64) {
        if !self.primed {
            *self = Kinetic {
                n: f_n,
                t: f_t,
                primed: true,
                ..Kinetic::default()
            };
            return;
        }
        self.n += a * (f_n - self.n);
        self.t += a * (f_t - self.t);
        let (dn, dt) = (f_n - self.n, f_t - self.t);
        self.nn += a * (dn * dn - self.nn);
        self.nt += a * (dn * dt - self.nt);
        self.tt += a * (dt * dt - self.tt);
    }

    /// f_n varies by ≥ 2 % (rms), f_t follows it with correlation ≥ 0.9 and a slope within 35 %
    /// of the mean ratio (proportional through the origin), at a ratio a slide can have (≥ 0.9
    /// μ_low: below it a pad tilted against the grasp axis shows ε f_n in f_t, proportional too).
    fn sliding(&self, mu_low: f64) -> bool {
        if !self.primed || self.n <= MIN_NORMAL || self.nn < (0.02 * self.n).powi(2) {
            return false;
        }
        let ratio = self.t / self.n;
        let slope = self.nt / self.nn;
        ratio >= 0.9 * mu_low
            && self.nt > 0.0
            && self.nt * self.nt >= 0.81 * self.nn * self.tt
            && (slope - ratio).abs() <= 0.35 * ratio
    }
}

/// Configuration of the slip guard (`[controller.slip]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlipConfig {
    /// Run the guard (default true). Off, the squeeze is eq. (9) on the measured W_a with the
    /// configured μ (the paper), and no slip is detected.
    pub enabled: bool,
    /// μ_low: the lowest pad–object friction coefficient the robot may meet (default 0.09). The
    /// fast rise squeezes for it; below it a box can be lost.
    pub mu_low: f64,
    /// s: eq. (9) uses μ_used = min(μ_cfg, s μ̂) (default 0.8).
    pub mu_safety: f64,
    /// Time constant of the floor's decay towards eq. (9)'s target once a load is verified, s
    /// (near the friction edge in 50 ms steps whose average is this exponential)
    /// (default 1.0).
    pub decay_tau: f64,
    /// A load steady this long is verified, s (default 0.15).
    pub settle_time: f64,
    /// Load rise (N) above the verified load that starts a fast rise (default 0.5).
    pub load_rise: f64,
    /// Fraction of the verified load whose loss while the squeeze decays is a slip onset
    /// (default 0.02; at least 0.15 N).
    pub onset_drop: f64,
    /// Estimated slip (m) of an episode that raises the slip event (default 0.001).
    pub event_distance: f64,
    /// Sliding this long (s) with the squeeze at f_max: the object cannot be held (default 0.3).
    pub lost_time: f64,
    /// Latch the object weight of eq. (8) when a new load is verified (default true).
    pub auto_tare: bool,
    /// Time constant (s) of μ̂'s relaxation towards the prior while sticking with margin
    /// (default 30).
    pub mu_relax_tau: f64,
    /// Low-pass time constant of the load and the pad forces, s (default 0.005).
    pub filter_tau: f64,
    /// Weight prior applied at every clamp, kg (default 0: none): the mass the robot expects to
    /// carry, e.g. a cell that always handles the same part. The ctl `expect_load` command sets
    /// it for one clamp. Until a load of at least 80 % of it is verified, the squeeze is at least
    /// m g / (2 μ_low) + margin (≤ f_max).
    pub expected_mass: f64,
}

impl Default for SlipConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            mu_low: 0.09,
            mu_safety: 0.8,
            decay_tau: 1.0,
            settle_time: 0.15,
            load_rise: 0.5,
            onset_drop: 0.02,
            event_distance: 0.001,
            lost_time: 0.3,
            auto_tare: true,
            mu_relax_tau: 30.0,
            filter_tau: 0.005,
            expected_mass: 0.0,
        }
    }
}

/// What the guard knows this cycle (in [`crate::Diagnostics`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SlipStatus {
    /// The squeeze floor (N; 0 when inactive).
    pub floor: f64,
    /// μ̂ per pad (the prior μ_cfg / s until an onset is measured).
    pub mu_hat: [f64; 2],
    /// μ eq. (9) uses per pad: min(μ_cfg, s μ̂).
    pub mu_used: [f64; 2],
    /// |f_t| / f_n per pad (filtered).
    pub ratio: [f64; 2],
    /// Carried load L = |f_a| (N, filtered).
    pub load: f64,
    /// The last verified load L_v (N).
    pub verified_load: f64,
    /// An episode (a load not yet verified, or a slide after an onset) is open.
    pub episode: bool,
    /// Estimated slip distance of the current (or last) episode, m (a lower bound).
    pub distance: f64,
    /// Estimated slip speed now, m/s.
    pub speed: f64,
    /// This cycle the episode's estimate passed `event_distance` (once per episode).
    pub event: bool,
    /// The pad with the larger ratio in the episode (0 left, 1 right).
    pub arm: u8,
    /// The squeeze (N) when the event was raised.
    pub event_squeeze: f64,
    /// Sliding with the squeeze at f_max for `lost_time` (latched until the next clamp).
    pub lost: bool,
    /// The weight prior still in force (N; 0: none, or already seen carried).
    pub expected_load: f64,
    /// Slip onsets measured since the clamp.
    pub onsets: u32,
    /// The object has not yet been seen carried since the clamp ([`SlipGuard::on_support`]).
    pub on_support: bool,
}

/// The per-clamp slip guard. [`SlipGuard::reset`] at each new clamp, [`SlipGuard::update`] every
/// Clamped cycle.
#[derive(Debug, Clone)]
pub struct SlipGuard {
    cfg: SlipConfig,
    mu_cfg: [f64; 2],
    f_max: f64,
    fresh: bool,
    f_n: [f64; 2],
    f_t: [f64; 2],
    load: f64,
    // The filtered vertical force the pads carry (N, up positive): what a weight prior is
    // checked against (a press onto the support is load, not the object's weight).
    carried_up: f64,
    steady_ref: f64,
    steady_time: f64,
    verified: f64,
    rising: bool,
    floor: f64,
    held_floor: bool,
    rise_squeeze: f64,
    rise_ratio: f64,
    ratio_verified: f64,
    adopted: bool,
    onset_time: f64,
    /// How long the load has stood above the verified one by the fine margin near the edge, s.
    fine_rise_time: f64,
    decay_dwell: f64,
    windows: LoadWindows,
    plateaus: PadPlateaus,
    mu_hat: [f64; 2],
    ratio_prev: [f64; 2],
    // Episode and its slide estimate.
    episode: bool,
    mass: f64,
    ep_time: f64,
    ep_i1: f64,
    ep_i2: f64,
    ep_loads: EpisodeLoads,
    slide_seen: bool,
    plateau_ratio: f64,
    plateau_squeeze: f64,
    speed: f64,
    distance: f64,
    event_raised: bool,
    lost_time: f64,
    // Kinetic signature per pad, and how long it has held.
    kinetic: [Kinetic; 2],
    kinetic_time: f64,
    // Time since the load's last filter step and since the last window entry, s.
    load_pending: f64,
    window_pending: f64,
    // Weight prior (N): in force, and set for the next clamp.
    expected: f64,
    pending: Option<f64>,
    // Lowest pad height (m, base z) since the clamp while a weight prior is in force and not
    // carried ([`SlipGuard::observe_lift`]); None: not tracking.
    lift_ref: Option<f64>,
    // The told load (N) the lift is checked against until the pads carry 90 % of it.
    lift_told: f64,
    lift_height: f64,
    lift_raised: bool,
    // The told load held short at the limit ([`SlipGuard::observe_lift`]): the plateau's
    // carried load (N) and how long it has lasted (s).
    short_ref: f64,
    short_time: f64,
    // A 50 ms low-pass of the carried upward load and the time since it was last outrun by
    // 10 % of the told load (a sudden transfer of the weight onto the pads), s.
    short_slow: f64,
    short_since_rise: f64,
    // The object has not yet been seen carried upwards since the clamp (on its support).
    supported: bool,
    status: SlipStatus,
}

/// What [`SlipGuard::update`] tells the controller to do this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlipAction {
    /// The squeeze floor (N; 0: none).
    pub floor: f64,
    /// Latch the object weight (a load was verified, `auto_tare`).
    pub latch_weight: bool,
}

impl SlipGuard {
    /// A guard for the configured μ per pad and the squeeze limit.
    pub fn new(cfg: &SlipConfig, mu_cfg: [f64; 2], f_max: f64) -> Self {
        let mut g = Self {
            cfg: *cfg,
            mu_cfg,
            f_max,
            fresh: true,
            f_n: [0.0; 2],
            f_t: [0.0; 2],
            load: 0.0,
            carried_up: 0.0,
            steady_ref: 0.0,
            steady_time: 0.0,
            verified: 0.0,
            rising: false,
            floor: 0.0,
            held_floor: false,
            rise_squeeze: 0.0,
            rise_ratio: 0.0,
            ratio_verified: 0.0,
            adopted: false,
            onset_time: 0.0,
            fine_rise_time: 0.0,
            decay_dwell: 0.0,
            windows: LoadWindows::default(),
            plateaus: PadPlateaus::default(),
            mu_hat: [0.0; 2],
            ratio_prev: [0.0; 2],
            episode: false,
            mass: 0.0,
            ep_time: 0.0,
            ep_i1: 0.0,
            ep_i2: 0.0,
            ep_loads: EpisodeLoads::default(),
            slide_seen: false,
            plateau_ratio: 0.0,
            plateau_squeeze: 0.0,
            speed: 0.0,
            distance: 0.0,
            event_raised: false,
            lost_time: 0.0,
            kinetic: [Kinetic::default(); 2],
            kinetic_time: 0.0,
            load_pending: 0.0,
            window_pending: 0.0,
            expected: 0.0,
            pending: None,
            lift_ref: None,
            lift_told: 0.0,
            lift_height: 0.0,
            lift_raised: false,
            short_ref: 0.0,
            short_time: 0.0,
            short_slow: 0.0,
            short_since_rise: f64::INFINITY,
            supported: true,
            status: SlipStatus::default(),
        };
        g.reset();
        g
    }

    /// The prior μ̂ of pad `i`: μ_cfg / s (so that μ_used = μ_cfg until an onset says otherwise).
    fn prior(&self, i: usize) -> f64 {
        self.mu_cfg[i] / self.cfg.mu_safety
    }

    /// Forgets the previous object (a new clamp): μ̂ back to the prior, no floor.
    pub fn reset(&mut self) {
        self.fresh = true;
        self.adopted = false;
        self.steady_time = 0.0;
        self.rising = false;
        self.floor = 0.0;
        self.held_floor = false;
        self.decay_dwell = 0.0;
        self.fine_rise_time = 0.0;
        self.windows = LoadWindows::default();
        self.plateaus = PadPlateaus::default();
        self.mu_hat = [self.prior(0), self.prior(1)];
        self.episode = false;
        self.mass = 0.0;
        self.speed = 0.0;
        self.distance = 0.0;
        self.event_raised = false;
        self.lost_time = 0.0;
        self.kinetic = [Kinetic::default(); 2];
        self.kinetic_time = 0.0;
        self.load_pending = 0.0;
        self.window_pending = 0.0;
        self.lift_ref = None;
        self.lift_raised = false;
        self.short_ref = 0.0;
        self.short_time = 0.0;
        self.short_slow = 0.0;
        self.short_since_rise = f64::INFINITY;
        self.supported = true;
        self.expected = self
            .pending
            .take()
            .unwrap_or(G * self.cfg.expected_mass.max(0.0));
        self.lift_told = self.expected;
        self.status = SlipStatus {
            mu_hat: self.mu_hat,
            mu_used: self.mu_cfg,
            expected_load: self.expected,
            ..SlipStatus::default()
        };
    }

    /// A weight prior (the operator's `expect_load`): the object to be carried weighs about
    /// `mass_kg`. `now`: for the clamp in progress (Squeeze, Clamped); otherwise for the next one.
    /// 0 clears it. A box that is lifted off its support at once needs its squeeze before the
    /// lift: no reflex can raise a position-controlled grip's squeeze fast enough to catch a box
    /// near the friction capacity (`docs/controller.md`, the slip guard).
    pub fn expect_load(&mut self, mass_kg: f64, now: bool) {
        let w = G * mass_kg.max(0.0);
        if now {
            self.expected = w;
            self.lift_told = w;
            self.pending = None;
        } else {
            self.pending = Some(w);
        }
    }

    /// A clamp taken over from a previous instance (start-up adoption): it held, so the pads
    /// were seen sticking at any ratio up to the modelled cone; only a new load or a slip onset
    /// starts a rise.
    pub fn adopt(&mut self) {
        self.reset();
        // The pads show the load carried: no prior.
        self.expected = 0.0;
        self.lift_told = 0.0;
        self.supported = false;
        self.ratio_verified = self.mu_cfg[0].max(self.mu_cfg[1]);
        self.adopted = true;
    }

    /// The floor lies above eq. (9)'s target and is being lowered towards it (no rise, no held
    /// floor after an onset): the decay that probes the friction.
    fn decaying(&self, target: f64) -> bool {
        !self.rising && !self.held_floor && self.expected <= 0.0 && self.floor > target
    }

    /// μ eq. (9) uses for pad `i`: min(μ_cfg, s μ̂).
    pub fn mu_used(&self, i: usize) -> f64 {
        let i = i.min(1);
        if self.cfg.enabled {
            self.mu_cfg[i].min(self.cfg.mu_safety * self.mu_hat[i])
        } else {
            self.mu_cfg[i]
        }
    }

    /// Whether the object has not yet been seen carried since the clamp: neither the first Clamped
    /// cycle's load nor a load verified later (steady for `settle_time`) had the pads carrying
    /// upwards at least 80 % of it and
    /// `SUPPORT_MIN_LOAD` (the load they feel on a support is its friction and drag, or a
    /// transient of eq. (8) relieving a press, not the object's weight). False after an adoption.
    pub fn on_support(&self) -> bool {
        self.supported
    }

    /// The pads carry `load` upwards: at least 80 % of it and `SUPPORT_MIN_LOAD` (not a support's
    /// drag or a press onto it).
    fn carries(&self, load: f64) -> bool {
        self.carried_up >= SUPPORT_MIN_LOAD && self.carried_up >= 0.8 * load
    }

    /// The last status.
    pub fn status(&self) -> &SlipStatus {
        &self.status
    }

    /// One Clamped cycle. `local`: the two pad wrenches W_i in their pad frames (`[m; f]`, x the
    /// normal); `w_a`: the object wrench (base axes); `squeeze`: the measured W_r,x; `target`:
    /// eq. (9)'s squeeze target this cycle (with μ_used); `margin`: `optimal_margin`; `reflex`:
    /// whether the floor may act (optimized squeeze).
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        local: &[Vector6<f64>; 2],
        w_a: &Vector6<f64>,
        squeeze: f64,
        target: f64,
        margin: f64,
        reflex: bool,
        dt: f64,
        timing: &SampleTiming,
    ) -> SlipAction {
        let mut action = SlipAction {
            floor: 0.0,
            latch_weight: false,
        };
        if !self.cfg.enabled {
            self.status = SlipStatus {
                mu_hat: self.mu_hat,
                mu_used: self.mu_cfg,
                ..SlipStatus::default()
            };
            return action;
        }
        let cfg = self.cfg;
        // The pad forces' low-passes and the kinetic signature step once per new F/T sample,
        // over its real spacing (a held sample of a 200 Hz sensor is one sample, not five); the
        // load, a quantity of both pads, steps when either pad's sample is new.
        self.load_pending += dt;
        let load_sample = timing.any_fresh() || self.fresh;
        let load_span = self.load_pending;
        if load_sample {
            self.load_pending = 0.0;
        }
        let a = lowpass_gain(load_span, cfg.filter_tau);
        let load_now = w_a.fixed_rows::<3>(3).norm();
        let mut ratio = [0.0; 2];
        let mut sliding = false;
        let mut pad_f_n = [0.0; 2];
        let mut pad_f_t = [0.0; 2];
        for i in 0..2 {
            let f_n = local[i][FX].max(0.0);
            let f_t = local[i][4].hypot(local[i][5]);
            pad_f_n[i] = f_n;
            pad_f_t[i] = f_t;
            if timing.fresh[i] || self.fresh {
                let span = timing.interval[i].max(dt);
                self.kinetic[i].update(f_n, f_t, lowpass_gain(span, KINETIC_WINDOW));
                if self.fresh {
                    self.f_n[i] = f_n;
                    self.f_t[i] = f_t;
                } else {
                    let a = lowpass_gain(span, cfg.filter_tau);
                    self.f_n[i] += a * (f_n - self.f_n[i]);
                    self.f_t[i] += a * (f_t - self.f_t[i]);
                }
            }
            sliding |= self.kinetic[i].sliding(self.cfg.mu_low);
            ratio[i] = if self.f_n[i] > MIN_NORMAL {
                self.f_t[i] / self.f_n[i]
            } else {
                0.0
            };
        }
        if self.fresh {
            self.fresh = false;
            self.load = load_now;
            self.carried_up = w_a[5];
            // Clamped in the air: the first cycle's load (verified from here, as below) is
            // carried already.
            if self.carries(load_now) {
                self.supported = false;
            }
            self.steady_ref = load_now;
            self.verified = load_now;
            if !self.adopted {
                // The first Clamped cycle's ratio counts as sticking. It is a single sample of
                // the squeeze's transient (measured: ≈ 0.14 kept a box on the table at ratios
                // up to 0.15 from starting a rise, and its lift slid 53 mm); capping it at μ_low
                // instead starts rises on every table whose pads slide on the box and doubles
                // the squeeze to f_max there (tried: the 24-cell grid's mean final squeeze rose
                // from 36 to 57 N). Open, issue 14.
                self.ratio_verified = ratio[0].max(ratio[1]);
            } else {
                // An adopted clamp holds its load now, at whatever ratio the previous instance
                // left it (its μ̂ is lost with it): that ratio was seen sticking too (measured: a
                // pad at 0.171 against μ_cfg 0.15 started a rise that doubled the squeeze after
                // a restart).
                self.ratio_verified = self.ratio_verified.max(ratio[0].max(ratio[1]));
            }
            self.ratio_prev = ratio;
        } else if load_sample {
            self.load += a * (load_now - self.load);
            self.carried_up += a * (w_a[5] - self.carried_up);
        }
        let load = self.load;
        // The kinetic signature, held for `KINETIC_TIME`: a pad slides.
        if sliding {
            self.kinetic_time += dt;
        } else {
            self.kinetic_time = 0.0;
        }
        let kinetic = self.kinetic_time >= KINETIC_TIME;
        let band = cfg.load_rise.max(0.05 * load.abs());
        let rise = cfg.load_rise.max(0.1 * self.verified);
        let margin = margin.max(0.0);
        // A new load, or a pad ratio that rose into the range where friction may give (≥ μ_low)
        // beyond the ratio last seen sticking: fast rise, the floor follows the load up, and
        // doubles while the ratio does not fall (a sliding contact keeps |f_t| / f_n = μ_true
        // as the squeeze rises; a sticking one's ratio falls).
        let rho = ratio[0].max(ratio[1]);
        let decaying_floor = self.decaying(target);
        let ratio_up = rho >= cfg.mu_low && rho > 1.1 * self.ratio_verified && !decaying_floor;
        // Near the friction edge the decay probes (a pad at ≥ 0.8 μ_low), friction has little
        // headroom: a new load slides at once and the pads can only ever carry the few tenths of
        // a newton of headroom more, never the 10 % of `rise` (measured: 0.4 kg stacked on 0.4 kg
        // at true μ 0.1 while the floor decayed at 22 N, 0.5 N above the edge: the carried load
        // rose 3.86 → 4.24 N and stayed there, and the box slid 84 mm before anything else
        // noticed). There a rise of max(0.15 N, 4 % L_v) held for `ONSET_TIME` is a new load. The
        // ratio test cannot stand in: the decay itself raises the ratio.
        let fine_rise = decaying_floor
            && rho >= 0.8 * cfg.mu_low
            && load > self.verified + 0.15_f64.max(0.04 * self.verified);
        if fine_rise {
            self.fine_rise_time += dt;
        } else {
            self.fine_rise_time = 0.0;
        }
        let fine_rise = fine_rise && self.fine_rise_time >= ONSET_TIME;
        if load > self.verified + rise || fine_rise || (ratio_up && !self.rising) {
            if !self.rising {
                self.rising = true;
                self.held_floor = false;
                // A new load is verified only after a full `settle_time` of its own.
                self.steady_ref = load;
                self.steady_time = 0.0;
                self.rise_squeeze = squeeze.max(0.0);
                self.rise_ratio = rho;
                if !self.episode {
                    self.start_episode(&ratio, false);
                }
            }
            let need = self.f_t[0].max(self.f_t[1]) / cfg.mu_low + margin;
            let f_up = need.max(2.0 * self.rise_squeeze).min(self.f_max);
            self.floor = self.floor.max(f_up);
        }
        if self.rising
            && squeeze >= 0.8 * self.floor
            && rho >= 0.9 * self.rise_ratio
            && rho >= 0.5 * cfg.mu_low
        {
            self.floor = (2.0 * self.floor.max(squeeze)).min(self.f_max);
        }
        // Steadiness of the load.
        if (load - self.steady_ref).abs() > band {
            self.steady_ref = load;
            self.steady_time = 0.0;
        } else {
            self.steady_time += dt;
        }
        let mut verified_now = false;
        let mut new_load_verified = false;
        if self.steady_time >= cfg.settle_time && (self.rising || self.episode) && !kinetic {
            // Verified: the load is carried; the floor decays from here.
            self.rising = false;
            self.held_floor = false;
            self.verified = load;
            if self.episode && self.mass <= 0.0 {
                self.mass = load / G;
                new_load_verified = true;
            }
            self.episode = false;
            self.lost_time = 0.0;
            self.ratio_verified = rho;
            verified_now = true;
            action.latch_weight = cfg.auto_tare;
            if self.carries(load) {
                self.supported = false;
            }
        } else if self.steady_time >= cfg.settle_time
            && load < self.verified - band
            && !decaying_floor
            && !self.held_floor
        {
            // The load fell at a steady squeeze (a support or a hand took part of it): verify it.
            self.verified = load;
        }

        // Onset: the verified load is lost while the floor lowers the squeeze. Until then every
        // ratio the decay passes is a ratio seen sticking.
        let decaying = self.decaying(target);
        if decaying {
            self.ratio_verified = self.ratio_verified.max(rho);
        }
        let drop = 0.15_f64.max(cfg.onset_drop * self.verified);
        // The drop must last `ONSET_TIME`: an acceleration of the pads (a weight latch, a pose
        // command) changes the carried load for a few cycles without any slide.
        if decaying && load < self.verified - drop {
            self.onset_time += dt;
        } else {
            self.onset_time = 0.0;
        }
        // The same loss, smaller and slower, in the 50 ms means: below the previous window's by
        // max(0.045 N, 1.2 % L_v).
        let mut window_onset = false;
        // A pad that sheds its load to the other at a level ratio (`PadPlateaus`).
        let mut pad_onset = None;
        if decaying {
            // One entry per new sample, each carrying its real spacing: the 50 ms means are over
            // samples, not over cycles that repeat one.
            self.window_pending += dt;
            if load_sample {
                let span = self.window_pending;
                self.window_pending = 0.0;
                if let Some((mean, prev)) = self.windows.push(load_now, span) {
                    window_onset = mean < prev - 0.045_f64.max(0.012 * self.verified);
                }
                pad_onset = self.plateaus.push(pad_f_n, pad_f_t, 0.9 * cfg.mu_low, span);
            }
        } else {
            self.window_pending = 0.0;
            self.windows = LoadWindows::default();
            self.plateaus = PadPlateaus::default();
        }
        // Either only with a pad at a ratio friction can give at: below 0.9 μ_low the loss is a
        // transient of the squeeze, not a slide (it would set μ̂ below μ_low and the squeeze to
        // f_max; measured: a false onset at a ratio of 0.03 after a 1.6 N step at 45 N).
        let near_edge = self.ratio_prev[0].max(self.ratio_prev[1]) >= 0.9 * cfg.mu_low;
        if decaying
            && ((near_edge && (self.onset_time >= ONSET_TIME || window_onset))
                || pad_onset.is_some())
        {
            self.onset_time = 0.0;
            self.windows = LoadWindows::default();
            self.plateaus = PadPlateaus::default();
            if let Some((k, rho)) = pad_onset {
                // Pad k is at its edge; the other took its load and sticks at its own ratio. One
                // object on two like pads: the other's μ̂ is bounded by k's as after a load loss
                // (left at the prior, eq. (9) moved the load onto it until it too sat at its
                // edge, measured at 0.098 of 0.1, and a load stacked then slid 6.8 mm).
                self.mu_hat[k] = rho;
                let o = 1 - k;
                self.mu_hat[o] = self.mu_hat[o].min(self.ratio_prev[o].max(rho));
            } else {
                let k = usize::from(larger_ratio_pad(&self.ratio_prev));
                let rho = self.ratio_prev[k];
                if rho > 0.0 {
                    self.mu_hat[k] = rho;
                    // The other pad slides with it (one body): its ratio bounds its μ̂ too.
                    let o = 1 - k;
                    if self.ratio_prev[o] > 0.0 {
                        self.mu_hat[o] = self.mu_hat[o].min(self.ratio_prev[o].max(rho));
                    }
                }
            }
            self.status.onsets = self.status.onsets.saturating_add(1);
            self.floor = (squeeze / cfg.mu_safety + margin).min(self.f_max);
            self.held_floor = true;
            if !self.episode {
                let r = self.ratio_prev;
                self.start_episode(&r, true);
            }
        }

        // Decay towards eq. (9)'s target once verified, in steps: every `DECAY_DWELL` the floor
        // drops by 1 − e^(−DECAY_DWELL / decay_tau) of its distance to the target (on average the
        // exponential of `decay_tau`). A step that crosses the friction edge takes 2 μ Δf of
        // friction from the load at once, which the onset test sees within ≈ 10–20 ms; a
        // continuous decay crosses the edge so gently that the box slides for hundreds of ms on
        // a deficit of a few hundredths of a newton before the load drop can be told from noise
        // (measured: 0.4 kg at true μ 0.1, 8–14 mm slid in 0.4 s before the onset).
        // Far from any edge (every pad below 0.8 μ_low) the decay is continuous: nothing can
        // slide there, and a step of a high squeeze shakes the load.
        if !self.rising && !self.held_floor && self.floor > 0.0 {
            self.decay_dwell += dt;
            if rho < 0.8 * cfg.mu_low {
                self.decay_dwell = 0.0;
                self.floor += lowpass_gain(dt, cfg.decay_tau) * (target - self.floor);
            } else if self.decay_dwell >= DECAY_DWELL - 1e-9 {
                self.decay_dwell = 0.0;
                self.floor += lowpass_gain(DECAY_DWELL, cfg.decay_tau) * (target - self.floor);
            }
            if self.floor <= target + 1e-3 {
                self.floor = 0.0;
            }
        } else {
            self.decay_dwell = 0.0;
        }

        // Weight prior: until a load of 80 % of it was verified and is carried upwards (a press
        // onto the support is not the weight), squeeze for it at μ_low (the
        // floor of a sticking load of that weight); then the guard's own estimate takes over and
        // the floor decays from the prior's level, probing μ on the way.
        if self.expected > 0.0 {
            if self.verified >= 0.8 * self.expected
                && self.carried_up >= 0.8 * self.expected
                && !self.rising
                && !self.episode
            {
                self.expected = 0.0;
            } else {
                let f = (self.expected / (2.0 * cfg.mu_low) + margin).min(self.f_max);
                self.floor = self.floor.max(f);
            }
        }

        // μ̂: sticking at a ratio above μ̂ raises it; sticking with margin relaxes it.
        if !self.episode && !self.rising {
            for i in 0..2 {
                if ratio[i] > self.mu_hat[i] && self.steady_time >= cfg.settle_time {
                    self.mu_hat[i] = ratio[i];
                } else if ratio[i] < 0.8 * self.mu_used(i) && cfg.mu_relax_tau > 0.0 {
                    let r = lowpass_gain(dt, cfg.mu_relax_tau);
                    self.mu_hat[i] += r * (self.prior(i) - self.mu_hat[i]);
                }
            }
        }

        // Slide estimate of the episode: a = g − L / m̂ integrated from its start (the box's
        // equation of motion along the load, m̂ = the verified load / g). With the mass known (an
        // onset after a verified load) it runs in real time; after a new load it is evaluated
        // when the load is verified (m̂ is then known).
        self.status.event = false;
        if kinetic && squeeze >= 0.95 * self.f_max && !self.episode {
            // Sliding at the limit after the load was verified: a new episode.
            let r = ratio;
            self.start_episode(&r, true);
        }
        if self.episode {
            // The kinetic signature: the larger pad ratio stays level (within 7 %) while the
            // squeeze rises by a fifth — a sliding contact's |f_t| follows μ f_n, a sticking
            // one's does not. Only an episode that shows it is a slide.
            if (rho - self.plateau_ratio).abs() <= 0.07 * self.plateau_ratio && rho > 0.0 {
                if squeeze >= 1.2 * self.plateau_squeeze && self.plateau_squeeze > MIN_NORMAL {
                    self.slide_seen = true;
                }
            } else {
                self.plateau_ratio = rho;
                self.plateau_squeeze = squeeze;
            }
            if kinetic {
                self.slide_seen = true;
            }
            self.ep_time += dt;
            self.ep_i1 += load * dt;
            self.ep_i2 += self.ep_i1 * dt;
            self.ep_loads.push(load, dt);
            if self.mass > 0.0 {
                self.slide_estimate(squeeze);
            }
            // A slide the pads' forces show (the kinetic signature) with the squeeze at its limit
            // is named at once, whether or not the mass is known yet for a distance estimate
            // (which is then a lower bound). Below the limit the signature alone is not trusted:
            // pads pressing a box on its support show it too (measured: 16 false events on the
            // full grid), and the rise still has squeeze to give.
            let at_limit = squeeze >= 0.95 * self.f_max;
            if kinetic && at_limit && !self.event_raised {
                self.event_raised = true;
                self.status.event = true;
                self.status.event_squeeze = squeeze;
            }
            let estimated =
                self.slide_seen && self.speed > 0.0 && self.distance > 5.0 * cfg.event_distance;
            if (estimated || kinetic) && at_limit {
                self.lost_time += dt;
            } else {
                self.lost_time = 0.0;
            }
            if self.lost_time >= cfg.lost_time {
                self.status.lost = true;
            }
        } else if verified_now {
            // A new load's episode, closed by its verification: m̂ is known now, and the estimate
            // starts where the pads began to carry the box (not while it stood on a support).
            if new_load_verified {
                (self.ep_time, self.ep_i1, self.ep_i2) = self.ep_loads.since_support(self.verified);
            }
            self.slide_estimate(squeeze);
            self.speed = 0.0;
        }

        self.ratio_prev = ratio;
        // While a new load rises the weight estimate follows it (through eq. (8)'s weight filter):
        // an untared heavy box would sag at K_a,z, and the arms' motion shakes the squeeze so
        // the load never settles to be verified.
        if cfg.auto_tare && self.rising {
            action.latch_weight = true;
        }
        action.floor = if reflex { self.floor } else { 0.0 };
        self.status.floor = action.floor;
        self.status.mu_hat = self.mu_hat;
        self.status.mu_used = [self.mu_used(0), self.mu_used(1)];
        self.status.ratio = ratio;
        self.status.load = load;
        self.status.verified_load = self.verified;
        self.status.episode = self.episode;
        self.status.distance = self.distance;
        self.status.speed = self.speed;
        self.status.expected_load = self.expected;
        self.status.on_support = self.supported;
        action
    }

    /// Opens an episode. The mass is known (m̂ = L_v / g) when a verified load is being lost (an
    /// onset); after a new load it is known only once that load is verified.
    fn start_episode(&mut self, ratio: &[f64; 2], mass_known: bool) {
        self.episode = true;
        // Not from a weight prior: on a support the load is below m g without any slide.
        self.mass = if mass_known { self.verified / G } else { 0.0 };
        self.ep_time = 0.0;
        self.ep_i1 = 0.0;
        self.ep_i2 = 0.0;
        self.ep_loads.clear();
        self.speed = 0.0;
        self.distance = 0.0;
        self.event_raised = false;
        self.lost_time = 0.0;
        self.slide_seen = false;
        self.plateau_ratio = ratio[0].max(ratio[1]);
        self.plateau_squeeze = 0.0;
        self.status.arm = larger_ratio_pad(ratio);
    }

    /// A slide the lift shows, with a weight prior: call after [`SlipGuard::update`] each Clamped
    /// cycle with the pads' height (m, base z up: the object frame from the measured joints).
    ///
    /// Until the told load is carried upwards (the pads hold less than 90 % of it), the
    /// object still rests on its support: it has not risen. The pads rising above the lowest
    /// height they had since the clamp, by h, have then slid along it by h (their contact's own
    /// give is ≈ 0.2 mm at 16 N in the emulator, 1e5 N/m). h > `event_distance` raises the `slip`
    /// event (once per clamp) with d = h and v = the pads' rising speed. This names the slide
    /// the forces cannot show: pads sliding steadily up a box at f_max carry a constant μ f_n at
    /// a constant ratio, as a sticking box would (measured before: gradual lifts beyond capacity
    /// slid 30–150 mm unnamed when told the mass). A told mass above the true one by more than
    /// 1/0.9 raises it too (the lifted box does not load the pads with what was told); either
    /// way the operator learns the told load is not in the pads.
    ///
    /// *Held short at the limit.* A box whose support goes at once does not lift the pads: it
    /// falls. Beyond the capacity the pads then carry a plateau of 2 μ f_max < m g with the
    /// squeeze at f_max, and the box accelerates at g − L/m — named before only when it had
    /// fallen out, 140–410 ms after the 1 mm. Told m: the weight coming onto the pads at once
    /// (the carried upward load outrunning its 50 ms low-pass by 0.1 m g), then within 0.1 s a
    /// steady (±3 % of m g for `SHORT_TIME`) upward load between 0.25 and 0.9 m g with the
    /// squeeze at ≥ 0.95 f_max are a
    /// box the pads cannot hold — it slides, whether or not the pads rise — and raise the event
    /// (d = ½ (g − L/m) T², v = (g − L/m) T over the plateau: lower bounds). A held box's load
    /// passes that band in its ramp without a plateau, and overshoots m g.
    pub fn observe_lift(&mut self, height: f64, dt: f64) {
        if !self.cfg.enabled || !height.is_finite() {
            return;
        }
        if self.lift_told <= 0.0 || self.carried_up >= 0.9 * self.lift_told {
            // Nothing told, or the told load is carried: the object is off its support.
            self.lift_told = 0.0;
            self.lift_ref = None;
            return;
        }
        self.held_short(dt);
        let prev = self.lift_height;
        self.lift_height = height;
        let r = self.lift_ref.get_or_insert(height);
        if height < *r {
            *r = height;
        }
        let rise = height - *r;
        if rise > self.status.distance {
            self.status.distance = rise;
            self.status.speed = if dt > 0.0 {
                ((height - prev) / dt).max(0.0)
            } else {
                0.0
            };
        }
        if rise > self.cfg.event_distance && !self.lift_raised {
            self.lift_raised = true;
            self.status.event = true;
            self.status.event_squeeze = 0.5 * (self.f_n[0] + self.f_n[1]);
            self.status.arm = larger_ratio_pad(&self.status.ratio);
        }
    }

    /// The told load held short at the limit (see [`observe_lift`](Self::observe_lift)).
    fn held_short(&mut self, dt: f64) {
        let told = self.lift_told;
        let load = self.carried_up;
        self.short_slow += lowpass_gain(dt, SHORT_RISE_TAU) * (load - self.short_slow);
        if load - self.short_slow > 0.1 * told {
            self.short_since_rise = 0.0;
        } else {
            self.short_since_rise += dt;
        }
        let at_limit = 0.5 * (self.f_n[0] + self.f_n[1]) >= 0.95 * self.f_max;
        // The weight came onto the pads at once (the support went), not over a lift or a slow
        // hand-over on the support (the weight feed-forward of eq. (8) following a told weight
        // lets the pads take part of it on the table: 1.6 kg at μ 0.25 at f_max carried 4–8 N,
        // steady, before the table went).
        let sudden = self.short_since_rise <= SHORT_AFTER_RISE;
        if !at_limit
            || load < 0.25 * told
            || (load - self.short_ref).abs() > 0.03 * told
            || (!sudden && self.short_time <= 0.0)
        {
            self.short_ref = load;
            self.short_time = 0.0;
            return;
        }
        self.short_time += dt;
        if self.short_time >= SHORT_TIME && !self.lift_raised {
            let t = self.short_time;
            let a = G * (1.0 - load / told).max(0.0);
            self.lift_raised = true;
            self.status.event = true;
            self.status.distance = self.status.distance.max(0.5 * a * t * t);
            self.status.speed = a * t;
            self.status.event_squeeze = 0.5 * (self.f_n[0] + self.f_n[1]);
            self.status.arm = larger_ratio_pad(&self.status.ratio);
        }
    }

    /// v = g T − ∫L dt / m̂, d = ½ g T² − ∬L dt² / m̂ since the episode began (≥ 0); raises the
    /// event once per episode when d passes `event_distance`.
    fn slide_estimate(&mut self, squeeze: f64) {
        if self.mass <= 0.0 || !self.slide_seen {
            return;
        }
        let t = self.ep_time;
        self.speed = (G * t - self.ep_i1 / self.mass).max(0.0);
        self.distance = self.distance.max(0.5 * G * t * t - self.ep_i2 / self.mass);
        if !self.event_raised && self.distance > self.cfg.event_distance {
            self.event_raised = true;
            self.status.event = true;
            self.status.event_squeeze = squeeze;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    /// Both pads at `squeeze` normal force, each carrying half of a vertical `load`.
    fn pads(squeeze: f64, load: f64) -> ([Vector6<f64>; 2], Vector6<f64>) {
        let pad = Vector6::new(0.0, 0.0, 0.0, squeeze, 0.0, load / 2.0);
        ([pad, pad], Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, load))
    }

    fn run(g: &mut SlipGuard, squeeze: f64, load: f64, target: f64, secs: f64) -> SlipAction {
        let (local, w_a) = pads(squeeze, load);
        let mut a = SlipAction {
            floor: 0.0,
            latch_weight: false,
        };
        for _ in 0..(secs / DT).round() as usize {
            a = g.update(
                &local,
                &w_a,
                squeeze,
                target,
                1.0,
                true,
                DT,
                &SampleTiming::every_cycle(DT),
            );
        }
        a
    }

    fn guard() -> SlipGuard {
        SlipGuard::new(&SlipConfig::default(), [0.15, 0.15], 80.0)
    }

    /// A 3.8 N box, the squeeze following the floor down to eq. (9)'s 12 N; below
    /// `edge` N the box slides and the pads carry `deficit` N less than its weight. Returns the
    /// time from the crossing to the first onset (s; None: none) and the guard.
    fn decay_through(edge: f64, deficit: f64) -> (Option<f64>, SlipGuard) {
        let mut g = guard();
        let (w, target) = (3.8, 12.0);
        run(&mut g, 15.0, 0.0, target, 0.05);
        let mut squeeze: f64 = 15.0;
        let (mut crossed, mut t, mut above) = (None, 0.0, false);
        for _ in 0..6000 {
            // The rise lifts the squeeze above the edge first; the decay then crosses it.
            above |= squeeze >= edge;
            let sliding = above && squeeze < edge;
            if sliding && crossed.is_none() {
                crossed = Some(t);
            }
            let (local, w_a) = pads(squeeze, if sliding { w - deficit } else { w });
            let a = g.update(
                &local,
                &w_a,
                squeeze,
                target,
                1.0,
                true,
                DT,
                &SampleTiming::every_cycle(DT),
            );
            if g.status().onsets > 0 {
                return (crossed.map(|c| t - c), g);
            }
            squeeze = a.floor.max(target);
            t += DT;
        }
        (None, g)
    }

    /// Told 2 kg, on the support; the pads go up at 5 cm/s carrying `carried` N. Returns the
    /// cycles until the first `slip` event (None: none in 0.2 s) and the guard.
    fn lift_with(told_kg: Option<f64>, carried: f64) -> (Option<usize>, SlipGuard) {
        let mut g = guard();
        if let Some(m) = told_kg {
            g.expect_load(m, true);
        }
        let mut z = 0.2;
        // On the support at 80 N, nothing carried, the pads still.
        for _ in 0..200 {
            run(&mut g, 80.0, 0.0, 40.0, DT);
            g.observe_lift(z, DT);
        }
        // A small press first: the pads sink 0.5 mm (the lowest height is the reference).
        for _ in 0..50 {
            z -= 1e-5;
            run(&mut g, 80.0, 0.0, 40.0, DT);
            g.observe_lift(z, DT);
        }
        let mut first = None;
        let mut events = 0;
        for k in 0..200 {
            z += 0.05 * DT;
            run(&mut g, 80.0, carried, 40.0, DT);
            g.observe_lift(z, DT);
            if g.status().event {
                events += 1;
                first.get_or_insert(k);
            }
        }
        assert!(events <= 1, "once per clamp: {events} events");
        (first, g)
    }

    #[test]
    fn pads_rising_while_the_told_load_is_not_carried_name_the_slide_after_1_mm() {
        // 2 kg told (19.6 N), the pads carry 16 N (μ_true 0.1 at 80 N): the box stays on its
        // support and the pads slide up along it. 1 mm at 5 cm/s is 20 cycles.
        let (first, g) = lift_with(Some(2.0), 16.0);
        let k = first.expect("a slip event");
        assert!((20..=22).contains(&k), "named after {k} cycles");
        let st = g.status();
        assert!(
            (st.distance - 0.01).abs() < 0.5e-3,
            "distance {}",
            st.distance
        );
        assert!((st.speed - 0.05).abs() < 1e-6, "speed {}", st.speed);
        assert!((st.event_squeeze - 80.0).abs() < 1e-6);
    }

    #[test]
    fn a_lift_that_carries_the_told_load_or_nothing_told_raises_no_slip() {
        // 2 kg told and carried (19.6 N ≥ 90 %): the box rises with the pads.
        assert_eq!(lift_with(Some(2.0), 19.0).0, None);
        // Nothing told: the lift alone proves nothing (the load is whatever the box weighs).
        assert_eq!(lift_with(None, 16.0).0, None);
    }

    #[test]
    fn a_slow_slide_at_the_edge_of_the_decay_is_an_onset_within_a_few_windows() {
        // μ_true 0.1: the edge is at 3.8 / (2 · 0.1) = 19 N; sliding, the pads carry 0.06 N
        // less — below the filtered test's 0.15 N, found by the 50 ms means.
        let (after, g) = decay_through(19.0, 0.06);
        let after = after.expect("an onset");
        assert!(after <= 0.15, "onset {after:.3} s after the crossing");
        let mu = g.status().mu_hat[0];
        assert!((0.095..=0.105).contains(&mu), "μ̂ {mu}");
        assert!(g.status().floor >= 19.0 / 0.8, "floor {}", g.status().floor);
    }

    /// A 3.8 N box carried unequally while the squeeze follows the floor down to eq. (9)'s 12 N:
    /// the left pad's tangential force is `left(f)` of the squeeze f, the right pad's the rest —
    /// the carried load never changes, so only the pads' own ratios can tell. Returns the squeeze
    /// at the first onset (None: none in 6 s) and the guard.
    fn decay_sharing(left: impl Fn(f64) -> f64) -> (Option<f64>, SlipGuard) {
        let mut g = guard();
        let (w, target) = (3.8, 12.0);
        run(&mut g, 15.0, 0.0, target, 0.05);
        let mut squeeze: f64 = 15.0;
        for _ in 0..6000 {
            let f_l = left(squeeze).min(w);
            let local = [
                Vector6::new(0.0, 0.0, 0.0, squeeze, 0.0, f_l),
                Vector6::new(0.0, 0.0, 0.0, squeeze, 0.0, w - f_l),
            ];
            let w_a = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, w);
            let a = g.update(
                &local,
                &w_a,
                squeeze,
                target,
                1.0,
                true,
                DT,
                &SampleTiming::every_cycle(DT),
            );
            if g.status().onsets > 0 {
                return (Some(squeeze), g);
            }
            squeeze = a.floor.max(target);
        }
        (None, g)
    }

    #[test]
    fn a_pad_that_sheds_its_load_at_a_level_ratio_is_an_onset() {
        // The left pad carries 60 % (2.28 N) and reaches its edge μ = 0.1 at 22.8 N; below, it
        // carries 0.1 f and the right pad the rest: the load stays 3.8 N (the emulated 0.4 kg
        // box at μ 0.1, docs/controller.md, slip guard item 12).
        let (at, g) = decay_sharing(|f| 2.28_f64.min(0.1 * f));
        let at = at.expect("an onset");
        // Found within a fall of the squeeze of ≈ PLATEAU_FALL below the edge plus a window.
        assert!(at < 22.8 && at > 0.85 * 22.8, "onset at {at:.2} N");
        let mu = g.status().mu_hat;
        assert!((0.097..=0.103).contains(&mu[0]), "μ̂ left {}", mu[0]);
        // The right pad sticks, at most at the left's ratio: its μ̂ is bounded by it.
        assert!(mu[1] <= mu[0] + 1e-9, "μ̂ right {}", mu[1]);
        // The floor goes back above the edge with the safety factor.
        assert!(g.status().floor >= at / 0.8, "floor {}", g.status().floor);
    }

    #[test]
    fn a_sticking_pad_whose_share_drifts_with_the_squeeze_is_no_onset() {
        // |f_t| ∝ √f: the share drifts as the arms relax (measured elasticity ≈ 0.5) and the
        // ratio still rises as the squeeze falls; nothing slides, no onset down to eq. (9)'s 12 N.
        let (at, g) = decay_sharing(|f| 2.28 * (f / 40.0).sqrt());
        assert_eq!(at, None, "no onset, μ̂ {:?}", g.status().mu_hat);
        assert!(g.status().mu_hat[0] > 0.15);
    }

    /// Told 4 kg (39.2 N) and squeezed at f_max on the support; then the carried load follows
    /// `load(t)` (t from 0 in s) with the pads still. Returns the time of the first `slip` event
    /// (None: none within 0.5 s).
    fn held_short_with(load: impl Fn(f64) -> f64) -> Option<f64> {
        let mut g = guard();
        g.expect_load(4.0, true);
        for _ in 0..500 {
            run(&mut g, 80.0, 0.0, 80.0, DT);
            g.observe_lift(0.2, DT);
        }
        for k in 0..500 {
            let t = k as f64 * DT;
            run(&mut g, 80.0, load(t), 80.0, DT);
            g.observe_lift(0.2, DT);
            if g.status().event {
                return Some(t);
            }
        }
        None
    }

    #[test]
    fn a_told_load_held_short_at_the_limit_after_the_support_goes_is_a_slide() {
        // Beyond the capacity: the table goes, the pads take 16 N (2 μ f_max at μ 0.1) within
        // 10 ms and can take no more — the box falls at g − L/m. Named within 60 ms.
        let t = held_short_with(|t| 16.0 * (t / 0.01).min(1.0)).expect("named");
        assert!(t <= 0.06, "named after {t:.3} s");
        // Held: the load ramps through the band to the told weight and overshoots — no slide.
        assert_eq!(held_short_with(|t| 45.0 * (t / 0.02).min(1.0)), None);
        // Handed over slowly on the support (0.25–0.9 of the told load, steady, but no sudden
        // transfer): not named.
        assert_eq!(held_short_with(|t| 12.0 * (t / 0.4).min(1.0)), None);
    }

    #[test]
    fn a_load_dip_far_below_the_edge_is_no_onset() {
        // The same dip with the pads at a ratio below 0.9 μ_low (3.8 / (2 · 30) = 0.063): a
        // transient of the squeeze, not a slide; the decay goes on to eq. (9)'s target.
        let (after, g) = decay_through(30.0, 0.06);
        assert_eq!(after, None, "no onset");
        assert!(g.status().mu_hat[0] > 0.15, "μ̂ {}", g.status().mu_hat[0]);
    }

    #[test]
    fn a_weight_prior_squeezes_before_the_lift_and_hands_over_once_the_load_is_carried() {
        let mut g = guard();
        // 1.2 kg told for the next clamp: nothing changes before it starts.
        g.expect_load(1.2, false);
        assert_eq!(run(&mut g, 15.0, 0.0, 15.0, 0.05).floor, 0.0);
        g.reset();
        let w = G * 1.2;
        let want = w / (2.0 * 0.09) + 1.0;
        // On the support (no load carried) the floor is the prior's, and stays there.
        let a = run(&mut g, 15.0, 0.0, 15.0, 2.0);
        assert!(
            (a.floor - want).abs() < 1e-9,
            "floor {} want {want}",
            a.floor
        );
        assert!((g.status().expected_load - w).abs() < 1e-9);
        // Lifted: the load is carried and verified; the prior is consumed and the floor decays
        // from its level towards eq. (9)'s target.
        run(&mut g, want, w, 30.0, 0.5);
        assert_eq!(g.status().expected_load, 0.0, "prior consumed");
        let a = run(&mut g, want, w, 30.0, 3.0);
        assert!(a.floor < want - 10.0, "decayed: floor {}", a.floor);
    }

    #[test]
    fn a_heavy_prior_is_capped_at_f_max_and_zero_clears_it() {
        let mut g = guard();
        g.expect_load(20.0, true);
        assert_eq!(run(&mut g, 15.0, 0.0, 15.0, 0.1).floor, 80.0);
        // Cleared, the floor decays from there (never a step down of the squeeze).
        g.expect_load(0.0, true);
        let a = run(&mut g, 15.0, 0.0, 15.0, 0.5);
        assert!(a.floor < 80.0 && a.floor > 40.0, "floor {}", a.floor);
        assert!(run(&mut g, 15.0, 0.0, 15.0, 5.0).floor < 20.0);
    }

    #[test]
    fn an_adopted_clamp_has_no_prior_and_the_configured_one_applies_at_each_clamp() {
        let cfg = SlipConfig {
            expected_mass: 0.5,
            ..SlipConfig::default()
        };
        let mut g = SlipGuard::new(&cfg, [0.15, 0.15], 80.0);
        assert!((g.status().expected_load - 0.5 * G).abs() < 1e-9);
        g.adopt();
        assert_eq!(run(&mut g, 15.0, 0.0, 15.0, 0.1).floor, 0.0);
        g.reset();
        assert!(run(&mut g, 15.0, 0.0, 15.0, 0.1).floor > 20.0);
    }

    /// f_n ringing ±10 N at 110 Hz around 75 N (what a heavy box sliding at f_max does in the
    /// emulator) with f_t from `f_t(f_n, k)`, k the cycle; whether the signature calls it sliding.
    fn signature(f_t: impl Fn(f64, usize) -> f64) -> bool {
        let mut k = Kinetic::default();
        let a = lowpass_gain(DT, KINETIC_WINDOW);
        let mut held = 0.0;
        for i in 0..200 {
            let f_n = 75.0 + 10.0 * (2.0 * std::f64::consts::PI * 110.0 * i as f64 * DT).sin();
            k.update(f_n, f_t(f_n, i), a);
            held = if k.sliding(0.09) { held + DT } else { 0.0 };
        }
        held >= KINETIC_TIME
    }

    #[test]
    fn the_kinetic_signature_tells_a_sliding_pad_from_a_sticking_or_tilted_one() {
        // Sliding at μ_k 0.28: f_t follows f_n.
        assert!(signature(|f_n, _| 0.28 * f_n));
        // Sticking under a 31 N load shared by two pads: f_t stays, f_n rings.
        assert!(!signature(|_, _| 15.7));
        // Sticking with load noise uncorrelated with f_n.
        assert!(!signature(
            |_, i| 15.7 + 0.5 * ((i * 7919) % 13) as f64 / 13.0
        ));
        // A pad tilted 3° against the grasp axis with a light load: f_t = ε f_n + 1 N, ratio
        // 0.065 < 0.9 μ_low.
        assert!(!signature(|f_n, _| 0.05 * f_n + 1.0));
        // A load shock: f_t rises while f_n dips (anti-correlated).
        assert!(!signature(|f_n, _| 15.7 + 0.5 * (75.0 - f_n)));
    }

    #[test]
    fn a_box_lighter_than_told_keeps_the_squeeze_of_the_prior() {
        // Safe side: the operator said 1.2 kg; 0.4 kg carried never consumes it.
        let mut g = guard();
        g.expect_load(1.2, true);
        let want = G * 1.2 / (2.0 * 0.09) + 1.0;
        let a = run(&mut g, want, 0.4 * G, 20.0, 3.0);
        assert!((a.floor - want).abs() < 1e-9, "floor {}", a.floor);
    }

    /// A 200 Hz sensor's samples held for five 1 ms cycles (with their timing) filter exactly as
    /// the same samples fed once each at 5 ms: the load's and the pads' low-passes and the
    /// kinetic window step once per sample over its real spacing. Fed as if every cycle were a
    /// new sample, each sample counts five times and the filtered load lags the samples.
    #[test]
    fn held_samples_filter_as_the_samples_themselves_at_their_own_rate() {
        let (mut held, mut native, mut as_fresh) = (guard(), guard(), guard());
        let (mut worst, mut worst_as_fresh) = (0.0_f64, 0.0_f64);
        for s in 0..200 {
            let t = s as f64 * 0.005;
            let load = 4.0 + 1.5 * (2.0 * std::f64::consts::PI * 6.0 * t).sin();
            let squeeze = 30.0 + 4.0 * (2.0 * std::f64::consts::PI * 3.0 * t).sin();
            let (local, w_a) = pads(squeeze, load);
            native.update(
                &local,
                &w_a,
                squeeze,
                12.0,
                1.0,
                true,
                0.005,
                &SampleTiming::every_cycle(0.005),
            );
            for k in 0..5 {
                let timing = SampleTiming {
                    fresh: [k == 0; 2],
                    interval: [0.005; 2],
                    lag: [k; 2],
                };
                held.update(&local, &w_a, squeeze, 12.0, 1.0, true, DT, &timing);
                as_fresh.update(
                    &local,
                    &w_a,
                    squeeze,
                    12.0,
                    1.0,
                    true,
                    DT,
                    &SampleTiming::every_cycle(DT),
                );
                if k == 0 && s > 0 {
                    worst = worst.max((held.status().load - native.status().load).abs());
                    worst = worst.max((held.status().ratio[0] - native.status().ratio[0]).abs());
                    worst_as_fresh =
                        worst_as_fresh.max((as_fresh.status().load - native.status().load).abs());
                }
            }
        }
        assert!(worst < 1e-12, "held vs native {worst}");
        assert!(
            worst_as_fresh > 0.05,
            "held as fresh vs native {worst_as_fresh}"
        );
    }
}
