//! Scenario files: the object, the model mismatch and a timeline of events for a closed-loop run.
//!
//! A scenario is a TOML file (key reference: `docs/emulator.md`, "Scenario files"; the shipped ones
//! are in `config/scenarios/`):
//!
//! ```toml
//! name = "stacked_loads_optimized"
//! duration = 14.0                     # simulated seconds
//!
//! [object]                            # the clamped box (emulator truth)
//! size = [0.12, 0.16, 0.12]           # m, x × y × z; y lies between the pads
//! mass = 0.4                          # kg
//! mu = 0.2                            # true Coulomb friction coefficient pad–box
//! position = [0.40, 0.0, 0.20]        # m, box centre in the base frame
//!
//! [controller]                        # controller modes for this run
//! squeeze = "optimized"               # or "constant"
//! constant_squeeze = 12.0             # N, used when squeeze = "constant"
//! strategy = "hqp"                    # "hqp", "null_space" or "weighted_qp"
//! position_margin = 0.0               # rad; optional, overrides the configuration's hqp.position_margin
//!
//! [initial_posture]                   # optional IK seeds of the start posture, j1..j7 (rad)
//! left = [-1.95, 0.43, -2.26, -1.89, -1.87, 0.65, -2.73]
//! right = [-0.6, 0.3, 0.9, -1.6, 0.0, 0.0, 0.0]
//!
//! [[event]]
//! at = 0.2
//! kind = "clamp"
//!
//! [[event]]
//! at = 4.0
//! kind = "add_load"
//! mass = 0.8
//! ```
//!
//! Every error names the key (`event[3].until`) and the bad value.

use std::path::Path;

use serde::Deserialize;

/// Largest box edge, m.
pub const MAX_BOX_SIZE_M: f64 = 1.0;
/// Largest box mass and largest single added load, kg.
pub const MAX_MASS_KG: f64 = 50.0;
/// Largest friction coefficient.
pub const MAX_MU: f64 = 2.0;
/// Largest force of a push, a pull or a squeeze, N.
pub const MAX_FORCE_N: f64 = 1000.0;
/// Largest moment of a wrench on the box, N·m.
pub const MAX_MOMENT_NM: f64 = 100.0;
/// Errors of one scenario file reported by name; more are counted (a bounded message).
pub const MAX_REPORTED_ERRORS: usize = 20;
/// Largest scenario file read, bytes.
pub const MAX_SCENARIO_BYTES: u64 = 1 << 20;

/// A scenario file could not be used. Each variant names the key and the value.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("scenario {path}: cannot read: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The TOML did not parse or had an unknown or mistyped key.
    #[error("scenario {path}: {message}")]
    Parse {
        /// The file (or `<string>`).
        path: String,
        /// The parser's message, naming the key and line.
        message: String,
    },
    /// A value is out of range.
    #[error("scenario {path}: key `{key}` = {value}: {reason}")]
    Invalid {
        /// The file (or `<string>`).
        path: String,
        /// The dotted key, e.g. `event[2].mass`.
        key: String,
        /// The value as written.
        value: String,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// Several values are out of range: every one, in the order of the file's keys.
    #[error("scenario {path}: {} errors: {}{}", errors.len() + more, join_errors(errors), if *more > 0 { format!("; and {more} more") } else { String::new() })]
    Several {
        /// The file (or `<string>`).
        path: String,
        /// The errors ([`ScenarioError::Invalid`]), at most [`MAX_REPORTED_ERRORS`].
        errors: Vec<ScenarioError>,
        /// Errors beyond those (counted, so the message stays bounded).
        more: usize,
    },
}

/// "key `a` = 1: reason; key `b` = 2: reason" (each error without the repeated path).
fn join_errors(errors: &[ScenarioError]) -> String {
    errors
        .iter()
        .map(|e| match e {
            ScenarioError::Invalid {
                key, value, reason, ..
            } => format!("key `{key}` = {value}: {reason}"),
            other => other.to_string(),
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// Which internal-force target the controller tracks (the paper's Fig. 5a vs 5b).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SqueezeMode {
    /// The optimized squeeze of eq. (9).
    #[default]
    Optimized,
    /// A constant squeeze (`constant_squeeze`, 12 N in the paper).
    Constant,
}

/// How joint compliance is combined with the clamping task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// The paper's two-level HQP, eq. (14)–(15).
    #[default]
    Hqp,
    /// Baseline: classic null-space projection, no inequality handling.
    NullSpace,
    /// Baseline: one weighted QP without strict priority.
    WeightedQp,
}

/// The clamped box, as the emulator simulates it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Edge lengths x × y × z (m); y lies between the pads.
    #[serde(default = "default_size")]
    pub size: [f64; 3],
    /// Mass (kg).
    #[serde(default = "default_mass")]
    pub mass: f64,
    /// True Coulomb friction coefficient between pad and box.
    #[serde(default = "default_mu")]
    pub mu: f64,
    /// Box centre in the base frame (m).
    #[serde(default = "default_position")]
    pub position: [f64; 3],
}

impl Default for ObjectSpec {
    fn default() -> Self {
        Self {
            size: default_size(),
            mass: default_mass(),
            mu: default_mu(),
            position: default_position(),
        }
    }
}

fn default_size() -> [f64; 3] {
    [0.12, 0.16, 0.12]
}
fn default_mass() -> f64 {
    0.4
}
fn default_mu() -> f64 {
    0.2
}
fn default_position() -> [f64; 3] {
    [0.40, 0.0, 0.20]
}
fn default_constant_squeeze() -> f64 {
    12.0
}
fn default_duration() -> f64 {
    10.0
}
fn one() -> f64 {
    1.0
}

/// Controller modes for the run.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSpec {
    /// Optimized (eq. 9) or constant squeeze.
    #[serde(default)]
    pub squeeze: SqueezeMode,
    /// The constant squeeze (N) when `squeeze = "constant"`.
    #[serde(default = "default_constant_squeeze")]
    pub constant_squeeze: f64,
    /// HQP or one of the baselines.
    #[serde(default)]
    pub strategy: Strategy,
    /// Margin inside the URDF position limits for the joint targets (rad), overriding the daemon
    /// configuration's `hqp.position_margin` for this run (None: the configuration's value). The
    /// paper's bounds of eq. (14)/(15) are the limits themselves, i.e. 0.
    #[serde(default)]
    pub position_margin: Option<f64>,
}

impl Default for ControllerSpec {
    fn default() -> Self {
        Self {
            squeeze: SqueezeMode::default(),
            constant_squeeze: default_constant_squeeze(),
            strategy: Strategy::default(),
            position_margin: None,
        }
    }
}

/// Seeds of the inverse kinematics that computes the start posture (`[initial_posture]`).
///
/// Each arm has seven joints for the six-dimensional pad pose: the pads' pose fixes a
/// one-parameter family of postures (the self-motion) in each of the two wrist branches, and the
/// IK converges to the posture nearest its seed. The seed therefore chooses where on that family
/// the arm starts (e.g. how far joint 6 is from its limit). Missing arms use
/// [`crate::physics::setup::IK_SEED_ARM`].
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialPostureSpec {
    /// Left arm seed, j1..j7 (rad).
    #[serde(default)]
    pub left: Option<[f64; 7]>,
    /// Right arm seed, j1..j7 (rad).
    #[serde(default)]
    pub right: Option<[f64; 7]>,
}

impl InitialPostureSpec {
    /// The 14-joint IK seed (joint order of `docs/CONVENTIONS.md`).
    pub fn ik_seed(&self) -> crate::physics::JVec {
        let default = crate::physics::setup::IK_SEED_ARM;
        crate::physics::setup::ik_seed_arms(
            self.left.as_ref().unwrap_or(&default),
            self.right.as_ref().unwrap_or(&default),
        )
    }
}

/// Deliberate differences between the emulated robot and the controller's model, as a real robot has.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MismatchSpec {
    /// Factor on every link mass of the emulated arms.
    #[serde(default = "one")]
    pub link_mass_scale: f64,
    /// Shift of every link's centre of mass (m, in the link frame).
    #[serde(default)]
    pub com_offset: [f64; 3],
    /// Factor on the emulated joints' Coulomb and viscous friction relative to the controller's model.
    #[serde(default = "one")]
    pub friction_scale: f64,
    /// Factor on the true torque constants relative to the configured ones.
    #[serde(default = "one")]
    pub torque_constant_scale: f64,
    /// Factor on the emulated servos' stiffness relative to the drives' defaults (which the shipped
    /// configuration's `servo.stiffness` describes): < 1 makes the true servos softer than the
    /// controller believes.
    #[serde(default = "one")]
    pub servo_stiffness_scale: f64,
    /// Drift of the F/T sensors' bias after taring (N/s on forces, N·m/s on moments).
    #[serde(default)]
    pub ft_bias_drift: f64,
}

impl Default for MismatchSpec {
    fn default() -> Self {
        Self {
            link_mass_scale: 1.0,
            com_offset: [0.0; 3],
            friction_scale: 1.0,
            torque_constant_scale: 1.0,
            servo_stiffness_scale: 1.0,
            ft_bias_drift: 0.0,
        }
    }
}

/// One timed event.
#[derive(Debug, Clone, PartialEq)]
pub enum EventKind {
    /// Operator command: clamp the object.
    Clamp,
    /// Operator command: release the object.
    Release,
    /// Operator command: hold (freeze) the current pose.
    Hold,
    /// Remove the support the box rests on before it is clamped.
    RemoveSupport,
    /// Put a load on top of the box (kg); it stays.
    AddLoad {
        /// Mass added (kg).
        mass: f64,
    },
    /// A wrench on the box during [at, until], base frame, [m; f] (N·m, N), about the box centre.
    BoxWrench {
        /// The wrench.
        wrench: [f64; 6],
    },
    /// A force on an arm link during [at, until].
    LinkForce {
        /// URDF link name.
        link: String,
        /// Point of application in the link frame (m).
        point: [f64; 3],
        /// Force in the base frame (N).
        force: [f64; 3],
    },
    /// Switch the squeeze mode.
    SetSqueeze {
        /// The new mode.
        mode: SqueezeMode,
    },
    /// Operator command: re-latch the object-weight feed-forward (e.g. once the object is lifted
    /// off its support).
    TareObject,
    /// Operator command: a weight prior for the slip guard (`expect_load`): the object weighs
    /// about `mass` kg (0 clears it).
    ExpectLoad {
        /// kg, within [0, 50].
        mass: f64,
    },
    /// Move the object's desired pose by an offset (m), rate-limited by the controller.
    MoveObject {
        /// Offset in the base frame (m).
        offset: [f64; 3],
    },
}

/// An event on the timeline.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Start time (s).
    pub at: f64,
    /// End time (s) for windowed events (wrenches, forces).
    pub until: Option<f64>,
    /// What happens.
    pub kind: EventKind,
}

impl Event {
    /// Whether the event is a disturbance on an arm link (used for the arm-only displacement metric).
    pub fn is_arm_disturbance(&self) -> bool {
        matches!(self.kind, EventKind::LinkForce { .. })
    }
    /// Whether the event is a disturbance on the box.
    pub fn is_box_disturbance(&self) -> bool {
        matches!(self.kind, EventKind::BoxWrench { .. })
    }
    /// Whether `t` lies in the event's window (windowed events only).
    pub fn active_at(&self, t: f64) -> bool {
        match self.until {
            Some(u) => t >= self.at && t < u,
            None => false,
        }
    }
    /// A short human-readable label (for summaries and plots).
    pub fn label(&self) -> String {
        match &self.kind {
            EventKind::Clamp => "clamp".into(),
            EventKind::Release => "release".into(),
            EventKind::Hold => "hold".into(),
            EventKind::RemoveSupport => "support removed".into(),
            EventKind::AddLoad { mass } => format!("load +{mass} kg"),
            EventKind::BoxWrench { wrench } => {
                let f = [wrench[3], wrench[4], wrench[5]];
                format!("push box [{:.0}, {:.0}, {:.0}] N", f[0], f[1], f[2])
            }
            EventKind::LinkForce { link, force, .. } => {
                format!(
                    "force on {link} [{:.0}, {:.0}, {:.0}] N",
                    force[0], force[1], force[2]
                )
            }
            EventKind::SetSqueeze { mode } => format!("squeeze {mode:?}"),
            EventKind::MoveObject { offset } => format!("move object {offset:?} m"),
            EventKind::TareObject => "tare object weight".into(),
            EventKind::ExpectLoad { mass } => format!("expect a load of {mass:.2} kg"),
        }
    }
}

/// A closed-loop scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Short name (used in reports and file names).
    pub name: String,
    /// Free text.
    pub description: String,
    /// Simulated duration (s).
    pub duration: f64,
    /// The box.
    pub object: ObjectSpec,
    /// Controller modes.
    pub controller: ControllerSpec,
    /// Model mismatch between emulator and controller.
    pub mismatch: MismatchSpec,
    /// IK seeds of the start posture.
    pub initial_posture: InitialPostureSpec,
    /// Timeline, sorted by start time.
    pub events: Vec<Event>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: String,
    #[serde(default)]
    description: String,
    #[serde(default = "default_duration")]
    duration: f64,
    #[serde(default)]
    object: ObjectSpec,
    #[serde(default)]
    controller: ControllerSpec,
    #[serde(default)]
    mismatch: MismatchSpec,
    #[serde(default)]
    initial_posture: InitialPostureSpec,
    #[serde(default, rename = "event")]
    events: Vec<RawEvent>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEvent {
    at: f64,
    until: Option<f64>,
    kind: String,
    mass: Option<f64>,
    wrench: Option<[f64; 6]>,
    link: Option<String>,
    point: Option<[f64; 3]>,
    force: Option<[f64; 3]>,
    mode: Option<SqueezeMode>,
    offset: Option<[f64; 3]>,
}

/// The TOML of the timeline closed-loop tests start from: clamp at 0 s, the support removed at
/// 1.5 s (the box hangs in the grip), its weight tared at 2.5 s; `extra` (tables or further
/// `[[event]]`s) is appended.
pub fn clamped_timeline_toml(name: &str, duration: f64, extra: &str) -> String {
    format!(
        "name = \"{name}\"\nduration = {duration}\n\
         [[event]]\nat = 0.0\nkind = \"clamp\"\n\
         [[event]]\nat = 1.5\nkind = \"remove_support\"\n\
         [[event]]\nat = 2.5\nkind = \"tare_object\"\n{extra}"
    )
}

impl Scenario {
    /// Reads and validates a scenario file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, ScenarioError> {
        let path = path.as_ref();
        let text = clampd::config::read_bounded(path, MAX_SCENARIO_BYTES, "scenario").map_err(
            |source| ScenarioError::Io {
                path: path.display().to_string(),
                source,
            },
        )?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Parses and validates scenario TOML; `origin` names the source in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let raw: RawScenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            path: origin.to_string(),
            message: clampd::config::truncate(&e.to_string(), clampd::config::MAX_MESSAGE_BYTES),
        })?;
        let bad = |key: String, value: String, reason: &'static str| ScenarioError::Invalid {
            path: origin.to_string(),
            key,
            value,
            reason,
        };
        let positive = |key: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(
                    key.to_string(),
                    v.to_string(),
                    "must be a positive finite number",
                ))
            }
        };
        let finite = |key: &str, v: &[f64]| -> Result<(), ScenarioError> {
            match v.iter().find(|x| !x.is_finite()) {
                Some(x) => Err(bad(key.to_string(), x.to_string(), "must be finite")),
                None => Ok(()),
            }
        };
        // A physical range: finite values are not enough (a 1e300 N push overflowed the
        // physics to inf and the report to null).
        let within = |key: &str, v: f64, lo: f64, hi: f64, reason: &'static str| {
            if v.is_finite() && v > lo && v <= hi {
                Ok(())
            } else {
                Err(bad(
                    key.to_string(),
                    control::error::short_number(v),
                    reason,
                ))
            }
        };
        let norm_within = |key: &str, v: &[f64], hi: f64, reason: &'static str| {
            finite(key, v)?;
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if n.is_finite() && n <= hi {
                Ok(())
            } else {
                Err(bad(key.to_string(), format!("{v:?}"), reason))
            }
        };
        // Every error is reported, not the first (issue 21): each check adds to `errs`.
        let mut errs: Vec<ScenarioError> = Vec::new();
        macro_rules! check {
            ($e:expr) => {
                if let Err(e) = $e {
                    errs.push(e);
                }
            };
        }
        if raw.name.trim().is_empty()
            || !raw
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            errs.push(bad(
                "name".into(),
                format!("{:?}", raw.name),
                "must be non-empty, letters, digits, '_' or '-'",
            ));
        }
        check!(positive("duration", raw.duration));
        if raw.duration > 3600.0 {
            errs.push(bad(
                "duration".into(),
                raw.duration.to_string(),
                "must be at most 3600 s",
            ));
        }
        for (i, s) in raw.object.size.iter().enumerate() {
            check!(positive(&format!("object.size[{i}]"), *s));
            check!(within(
                &format!("object.size[{i}]"),
                *s,
                0.0,
                MAX_BOX_SIZE_M,
                "must lie within (0, 1] m",
            ));
        }
        check!(positive("object.mass", raw.object.mass));
        check!(within(
            "object.mass",
            raw.object.mass,
            0.0,
            MAX_MASS_KG,
            "must lie within (0, 50] kg",
        ));
        check!(positive("object.mu", raw.object.mu));
        check!(within(
            "object.mu",
            raw.object.mu,
            0.0,
            MAX_MU,
            "must lie within (0, 2]",
        ));
        check!(norm_within(
            "object.position",
            &raw.object.position,
            2.0,
            "must lie within 2 m of the base",
        ));
        check!(positive(
            "controller.constant_squeeze",
            raw.controller.constant_squeeze,
        ));
        check!(within(
            "controller.constant_squeeze",
            raw.controller.constant_squeeze,
            0.0,
            MAX_FORCE_N,
            "must lie within (0, 1000] N",
        ));
        check!(positive(
            "mismatch.link_mass_scale",
            raw.mismatch.link_mass_scale
        ));
        check!(within(
            "mismatch.link_mass_scale",
            raw.mismatch.link_mass_scale,
            0.0,
            10.0,
            "must lie within (0, 10]",
        ));
        check!(positive(
            "mismatch.friction_scale",
            raw.mismatch.friction_scale
        ));
        check!(within(
            "mismatch.friction_scale",
            raw.mismatch.friction_scale,
            0.0,
            100.0,
            "must lie within (0, 100]",
        ));
        check!(positive(
            "mismatch.torque_constant_scale",
            raw.mismatch.torque_constant_scale,
        ));
        check!(within(
            "mismatch.torque_constant_scale",
            raw.mismatch.torque_constant_scale,
            0.0,
            10.0,
            "must lie within (0, 10]",
        ));
        check!(positive(
            "mismatch.servo_stiffness_scale",
            raw.mismatch.servo_stiffness_scale,
        ));
        check!(within(
            "mismatch.servo_stiffness_scale",
            raw.mismatch.servo_stiffness_scale,
            0.0,
            10.0,
            "must lie within (0, 10]",
        ));
        check!(norm_within(
            "mismatch.com_offset",
            &raw.mismatch.com_offset,
            0.5,
            "must be at most 0.5 m long",
        ));
        if let Some(m) = raw.controller.position_margin
            && !(m.is_finite() && (0.0..=0.5).contains(&m))
        {
            errs.push(bad(
                "controller.position_margin".into(),
                m.to_string(),
                "must lie within [0, 0.5] rad",
            ));
        }
        for (arm, seed) in [
            ("left", &raw.initial_posture.left),
            ("right", &raw.initial_posture.right),
        ] {
            if let Some(seed) = seed {
                let key = format!("initial_posture.{arm}");
                check!(finite(&key, seed));
                if let Some(v) = seed.iter().find(|v| v.abs() > std::f64::consts::TAU) {
                    errs.push(bad(key, v.to_string(), "must lie within [-2π, 2π] rad"));
                }
            }
        }
        check!(finite(
            "mismatch.ft_bias_drift",
            &[raw.mismatch.ft_bias_drift]
        ));
        check!(within(
            "mismatch.ft_bias_drift",
            raw.mismatch.ft_bias_drift.abs(),
            -1.0,
            10.0,
            "must lie within [-10, 10] N/s",
        ));

        let mut events = Vec::with_capacity(raw.events.len());
        for (i, e) in raw.events.into_iter().enumerate() {
            let key = |k: &str| format!("event[{i}].{k}");
            if !e.at.is_finite() || e.at < 0.0 || e.at > raw.duration {
                errs.push(bad(
                    key("at"),
                    e.at.to_string(),
                    "must lie within [0, duration]",
                ));
            }
            let windowed = matches!(e.kind.as_str(), "box_wrench" | "link_force");
            match (windowed, e.until) {
                (true, None) => {
                    errs.push(bad(
                        key("until"),
                        "missing".into(),
                        "a wrench or force needs an end time",
                    ));
                }
                (true, Some(u)) if !(u.is_finite() && u > e.at) => {
                    errs.push(bad(
                        key("until"),
                        u.to_string(),
                        "must be finite and after `at`",
                    ));
                }
                (false, Some(u)) => {
                    errs.push(bad(
                        key("until"),
                        u.to_string(),
                        "only box_wrench and link_force have an end time",
                    ));
                }
                _ => {}
            }
            let mut missing = Vec::new();
            let mut need = |name: &str, present: bool| -> bool {
                if !present {
                    missing.push(bad(
                        key(name),
                        "missing".into(),
                        "required for this kind of event",
                    ));
                }
                present
            };
            let kind = match e.kind.as_str() {
                "clamp" => EventKind::Clamp,
                "release" => EventKind::Release,
                "hold" => EventKind::Hold,
                "remove_support" => EventKind::RemoveSupport,
                "tare_object" => EventKind::TareObject,
                "expect_load" => {
                    let mass = e.mass.unwrap_or_default();
                    if need("mass", e.mass.is_some())
                        && !(mass.is_finite() && (0.0..=MAX_MASS_KG).contains(&mass))
                    {
                        errs.push(bad(
                            key("mass"),
                            control::error::short_number(mass),
                            "must lie within [0, 50] kg",
                        ));
                    }
                    EventKind::ExpectLoad { mass }
                }
                "add_load" => {
                    let mass = e.mass.unwrap_or_default();
                    if need("mass", e.mass.is_some()) {
                        check!(positive(&key("mass"), mass));
                        check!(within(
                            &key("mass"),
                            mass,
                            0.0,
                            MAX_MASS_KG,
                            "must lie within (0, 50] kg",
                        ));
                    }
                    EventKind::AddLoad { mass }
                }
                "box_wrench" => {
                    need("wrench", e.wrench.is_some());
                    let wrench = e.wrench.unwrap_or_default();
                    check!(finite(&key("wrench"), &wrench));
                    check!(norm_within(
                        &key("wrench"),
                        &wrench[..3],
                        MAX_MOMENT_NM,
                        "moment must be at most 100 N·m",
                    ));
                    check!(norm_within(
                        &key("wrench"),
                        &wrench[3..],
                        MAX_FORCE_N,
                        "force must be at most 1000 N",
                    ));
                    EventKind::BoxWrench { wrench }
                }
                "link_force" => {
                    need("link", e.link.is_some());
                    need("force", e.force.is_some());
                    let force = e.force.unwrap_or_default();
                    let point = e.point.unwrap_or_default();
                    check!(finite(&key("force"), &force));
                    check!(finite(&key("point"), &point));
                    check!(norm_within(
                        &key("force"),
                        &force,
                        MAX_FORCE_N,
                        "must be at most 1000 N"
                    ));
                    check!(norm_within(
                        &key("point"),
                        &point,
                        1.0,
                        "must lie within 1 m of the link origin",
                    ));
                    EventKind::LinkForce {
                        link: e.link.unwrap_or_default(),
                        point,
                        force,
                    }
                }
                "set_squeeze" => {
                    need("mode", e.mode.is_some());
                    EventKind::SetSqueeze {
                        mode: e.mode.unwrap_or_default(),
                    }
                }
                "move_object" => {
                    need("offset", e.offset.is_some());
                    let offset = e.offset.unwrap_or_default();
                    check!(finite(&key("offset"), &offset));
                    if offset.iter().map(|x| x * x).sum::<f64>().sqrt() > 0.2 {
                        errs.push(bad(
                            key("offset"),
                            format!("{offset:?}"),
                            "must be at most 0.2 m",
                        ));
                    }
                    EventKind::MoveObject { offset }
                }
                other => {
                    errs.push(bad(
                        key("kind"),
                        format!("{other:?}"),
                        "unknown kind (clamp, release, hold, remove_support, tare_object, add_load, box_wrench, link_force, set_squeeze, move_object)",
                    ));
                    continue;
                }
            };
            errs.append(&mut missing);
            events.push(Event {
                at: e.at,
                until: e.until,
                kind,
            });
        }
        // One error a key (a negative mass fails both `positive` and the range after it).
        errs.dedup_by(|a, b| match (a, b) {
            (ScenarioError::Invalid { key: x, .. }, ScenarioError::Invalid { key: y, .. }) => {
                x == y
            }
            _ => false,
        });
        if errs.len() == 1 {
            return Err(errs.remove(0));
        }
        if !errs.is_empty() {
            let more = errs.len().saturating_sub(MAX_REPORTED_ERRORS);
            errs.truncate(MAX_REPORTED_ERRORS);
            return Err(ScenarioError::Several {
                path: origin.to_string(),
                errors: errs,
                more,
            });
        }
        events.sort_by(|a, b| a.at.total_cmp(&b.at));
        Ok(Scenario {
            name: raw.name,
            description: raw.description,
            duration: raw.duration,
            object: raw.object,
            controller: raw.controller,
            mismatch: raw.mismatch,
            initial_posture: raw.initial_posture,
            events,
        })
    }

    /// Total mass of the box with every load added up to time `t` (kg).
    pub fn object_mass_at(&self, t: f64) -> f64 {
        self.object.mass
            + self
                .events
                .iter()
                .filter(|e| e.at <= t)
                .map(|e| {
                    if let EventKind::AddLoad { mass } = e.kind {
                        mass
                    } else {
                        0.0
                    }
                })
                .sum::<f64>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_error_is_reported_not_the_first() {
        // Before: only `object.mass` was named (the first check that failed).
        let text = r#"
name = "s"
duration = 5.0
[object]
mass = -1.0
mu = 1e9
[[event]]
at = 9.0
kind = "clamp"
[[event]]
at = 1.0
kind = "add_load"
[[event]]
at = 1.0
kind = "teleport"
"#;
        let e = Scenario::from_toml(text, "t").expect_err("invalid");
        let msg = e.to_string();
        let ScenarioError::Several { errors, .. } = &e else {
            panic!("several errors expected: {msg}");
        };
        let keys: Vec<&str> = errors
            .iter()
            .map(|e| match e {
                ScenarioError::Invalid { key, .. } => key.as_str(),
                _ => "?",
            })
            .collect();
        assert_eq!(
            keys,
            [
                "object.mass",
                "object.mu",
                "event[0].at",
                "event[1].mass",
                "event[2].kind"
            ],
            "{msg}"
        );
        assert!(
            msg.starts_with("scenario t: 5 errors: key `object.mass` = -1"),
            "{msg}"
        );
        // 5000 bad events: the first 20 named, the rest counted.
        let mut many = String::from("name = \"m\"\nduration = 1.0\n");
        for _ in 0..5000 {
            many.push_str("[[event]]\nat = 2.0\nkind = \"clamp\"\n");
        }
        let msg = Scenario::from_toml(&many, "m")
            .expect_err("bad")
            .to_string();
        assert!(
            msg.starts_with("scenario m: 5000 errors: key `event[0].at`")
                && msg.ends_with("; and 4980 more")
                && msg.len() < 2048,
            "{} bytes: {}",
            msg.len(),
            &msg[..200]
        );
    }

    const GOOD: &str = r#"
name = "s1"
duration = 5.0
[object]
mass = 0.4
[[event]]
at = 0.1
kind = "clamp"
[[event]]
at = 2.0
kind = "add_load"
mass = 0.8
[[event]]
at = 3.0
until = 3.5
kind = "link_force"
link = "left_link4"
force = [0.0, 0.0, 20.0]
"#;

    #[test]
    fn a_valid_scenario_parses_with_sorted_events_and_accumulated_load() {
        let s = Scenario::from_toml(GOOD, "good").expect("valid");
        assert_eq!(s.events.len(), 3);
        assert_eq!(s.events[0].kind, EventKind::Clamp);
        assert!((s.object_mass_at(2.5) - 1.2).abs() < 1e-12);
        assert!((s.object_mass_at(1.0) - 0.4).abs() < 1e-12);
        assert!(s.events[2].active_at(3.2) && !s.events[2].active_at(3.5));
        assert!(s.events[2].is_arm_disturbance());
    }

    fn err(text: &str) -> String {
        Scenario::from_toml(text, "bad")
            .expect_err("must be rejected")
            .to_string()
    }

    #[test]
    fn bad_scenarios_name_the_key_and_the_value() {
        let cases: &[(&str, &str)] = &[
            (
                "name = \"x\"\n[object]\nmass = -1.0\n",
                "`object.mass` = -1",
            ),
            ("name = \"x\"\nduration = 0.0\n", "`duration` = 0"),
            (
                "name = \"x\"\n[[event]]\nat = 1.0\nkind = \"explode\"\n",
                "`event[0].kind` = \"explode\"",
            ),
            (
                "name = \"x\"\n[[event]]\nat = 1.0\nkind = \"add_load\"\n",
                "`event[0].mass` = missing",
            ),
            (
                "name = \"x\"\n[[event]]\nat = 1.0\nkind = \"box_wrench\"\nwrench = [0,0,0,1,0,0]\n",
                "`event[0].until` = missing",
            ),
            (
                "name = \"x\"\n[[event]]\nat = 2.0\nuntil = 1.0\nkind = \"box_wrench\"\nwrench = [0,0,0,1,0,0]\n",
                "`event[0].until` = 1",
            ),
            (
                "name = \"x\"\nduration = 5.0\n[[event]]\nat = 9.0\nkind = \"clamp\"\n",
                "`event[0].at` = 9",
            ),
            ("name = \"x y\"\n", "`name` = \"x y\""),
            (
                "name = \"x\"\n[controller]\nposition_margin = -0.01\n",
                "`controller.position_margin` = -0.01",
            ),
            (
                "name = \"x\"\n[initial_posture]\nleft = [0, 0, 0, 7.0, 0, 0, 0]\n",
                "`initial_posture.left` = 7",
            ),
        ];
        for (text, expected) in cases {
            let msg = err(text);
            assert!(
                msg.contains(expected),
                "{text:?}: got {msg:?}, expected it to contain {expected:?}"
            );
        }
    }

    #[test]
    fn initial_posture_seeds_replace_the_default_seed_per_arm_and_the_margin_is_optional() {
        let s = Scenario::from_toml(
            "name = \"x\"\n[controller]\nposition_margin = 0.0\n\
             [initial_posture]\nleft = [-1.9, 0.4, -2.3, -1.9, -1.8, 0.7, -2.7]\n",
            "posture",
        )
        .expect("valid");
        assert_eq!(s.controller.position_margin, Some(0.0));
        let seed = s.initial_posture.ik_seed();
        assert_eq!(seed[5], 0.7, "left j6 from the scenario");
        for k in 0..7 {
            assert_eq!(
                seed[7 + k],
                crate::physics::setup::IK_SEED_ARM[k],
                "right default"
            );
        }
        let d = Scenario::from_toml("name = \"x\"\n", "default").expect("valid");
        assert_eq!(d.controller.position_margin, None);
        assert_eq!(
            d.initial_posture.ik_seed(),
            crate::physics::setup::ik_seed()
        );
        // A seed needs all seven joints.
        let msg = err("name = \"x\"\n[initial_posture]\nright = [0.0, 0.0]\n");
        assert!(msg.contains("right") && msg.contains("length 7"), "{msg}");
    }

    #[test]
    fn unknown_keys_are_rejected_with_their_name() {
        let msg = err("name = \"x\"\n[object]\nmas = 1.0\n");
        assert!(msg.contains("mas"), "{msg}");
    }
}
