//! The master-side CiA 402 state machine of one joint: to Operation enabled in cyclic
//! synchronous position mode from any start state, quick stop, disable; allocation-free per cycle.
//!
//! **Holding drives.** A drive in Operation enabled or Quick stop active has torque on and holds
//! a position demand (with the quick-stop option codes 5–8 of 0x605A a drive stays in Quick stop
//! active, holding where its quick-stop ramp ended). The master never sends such a drive a
//! command that drops torque on its own initiative: from Quick stop active, "enable" is the
//! controlword *enable operation* (CiA 402 transition 16), not *disable voltage* and the path
//! through Switch on disabled; a drive that quick-stops by itself is kept in quick stop. The
//! target sent to a holding drive is the one it holds (set when the master enabled it, or
//! [`DriveMaster::adopt`]ed from the drive's 0x607A at start-up), never the actual position:
//! stepping the target to the actual position removes the servo's deflection under load, i.e.
//! the squeeze of a clamped object and the gravity preload of the arm.

use super::units::JointUnits;
use super::{DriveCommand, DriveFeedback, DriveState, cw};
use crate::time::Instant;
use crate::{Error, Result};
use std::time::Duration;

/// What the master drives the joint towards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DriveGoal {
    /// Switch on disabled (power stage off).
    Disabled,
    /// Operation enabled (following the target).
    Enabled,
    /// Quick stop active.
    QuickStop,
}

impl DriveGoal {
    const fn name(self) -> &'static str {
        match self {
            DriveGoal::Disabled => "disable",
            DriveGoal::Enabled => "enable",
            DriveGoal::QuickStop => "quick stop",
        }
    }
}

/// Something that happened this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveEvent {
    /// Reached Operation enabled; the target equals the actual position at this instant.
    Enabled {
        /// The target (= actual position) at enable, counts.
        position: i32,
    },
    /// The drive left Operation enabled by itself, not in Fault (e.g. it rebooted, or was
    /// disabled locally); the goal falls back to Disabled.
    EnableLost {
        /// The statusword seen.
        statusword: u16,
    },
    /// Reached Switch on disabled.
    Disabled,
    /// Reached Quick stop active.
    QuickStopped,
    /// The drive went to Fault (or Fault reaction) while enabled or being enabled; the goal
    /// falls back to Disabled, call [`DriveMaster::enable`] to reset and re-enable.
    Faulted {
        /// The statusword seen.
        statusword: u16,
    },
}

/// The result of one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveCycle {
    /// Send this in RPDO1.
    pub command: DriveCommand,
    /// The drive's state from the TPDO.
    pub state: DriveState,
    /// An event, if one happened.
    pub event: Option<DriveEvent>,
}

/// The CiA 402 master of one joint.
///
/// Each cycle, feed the decoded TPDO1 ([`DriveFeedback`]) and the time to
/// [`cycle`](Self::cycle); it returns the RPDO1 content. While the drive is not in Operation
/// enabled, the target follows the actual position, so enabling never makes the joint jump; once
/// enabled the target is what [`set_target_rad`](Self::set_target_rad) /
/// [`set_target_counts`](Self::set_target_counts) set (initially the position at enable). If the
/// drive stays in one state longer than the timeout without reaching the goal, `cycle` returns
/// [`Error::DriveTimeout`] naming the joint and the state.
#[derive(Debug, Clone)]
pub struct DriveMaster {
    joint: String,
    units: JointUnits,
    timeout: Duration,
    goal: DriveGoal,
    state: DriveState,
    since: Option<Instant>,
    target: i32,
    last_cw: u16,
    reached: bool,
    timed_out: bool,
    /// `target` is a position demand the drive holds (kept while it is in Operation enabled or
    /// Quick stop active); otherwise the target follows the actual position.
    hold_valid: bool,
}

impl DriveMaster {
    /// A master for `joint` (its name appears in errors) with `units` (validated) and the
    /// per-state transition `timeout`. The initial goal is Disabled.
    pub fn new(joint: &str, units: JointUnits, timeout: Duration) -> Result<Self> {
        units.validate(joint)?;
        Ok(Self {
            joint: joint.to_owned(),
            units,
            timeout,
            goal: DriveGoal::Disabled,
            state: DriveState::Unknown,
            since: None,
            target: 0,
            last_cw: cw::DISABLE_VOLTAGE,
            reached: false,
            timed_out: false,
            hold_valid: false,
        })
    }

    /// The joint name.
    pub fn joint(&self) -> &str {
        &self.joint
    }

    /// The unit conversion.
    pub fn units(&self) -> &JointUnits {
        &self.units
    }

    /// The current goal.
    pub fn goal(&self) -> DriveGoal {
        self.goal
    }

    /// The last decoded drive state.
    pub fn state(&self) -> DriveState {
        self.state
    }

    /// Whether the drive is in Operation enabled and the goal is Enabled.
    pub fn is_enabled(&self) -> bool {
        self.goal == DriveGoal::Enabled && self.state == DriveState::OperationEnabled
    }

    fn set_goal(&mut self, g: DriveGoal) {
        if self.goal != g {
            self.goal = g;
            self.reached = false;
            self.timed_out = false;
            self.since = None;
        }
    }

    /// Drive towards Operation enabled (resetting a fault if needed).
    pub fn enable(&mut self) {
        self.set_goal(DriveGoal::Enabled);
    }

    /// Takes over a drive that already holds (Operation enabled or Quick stop active, e.g. left
    /// by a previous master): the goal becomes Enabled and `target_counts` (the drive's own
    /// target 0x607A, read back) is sent from the first RPDO on, so neither the enable nor the
    /// first target moves the joint. A drive in Quick stop active is brought back with *enable
    /// operation* (transition 16). If the drive turns out not to hold, the target follows the
    /// actual position as for [`enable`](Self::enable).
    pub fn adopt(&mut self, target_counts: i32) {
        self.set_goal(DriveGoal::Enabled);
        self.target = target_counts;
        self.hold_valid = true;
    }

    /// Whether the target is a demand the drive holds (see the module docs).
    pub fn holds_target(&self) -> bool {
        self.hold_valid
    }

    /// Drive towards Switch on disabled.
    pub fn disable(&mut self) {
        self.set_goal(DriveGoal::Disabled);
    }

    /// Quick stop (from Operation enabled; from other states the drive is disabled).
    pub fn quick_stop(&mut self) {
        self.set_goal(DriveGoal::QuickStop);
    }

    /// The target in counts.
    pub fn target_counts(&self) -> i32 {
        self.target
    }

    /// Sets the target (counts); effective only while enabled (otherwise the target follows
    /// the actual position).
    pub fn set_target_counts(&mut self, counts: i32) {
        if self.is_enabled() {
            self.target = counts;
        }
    }

    /// Sets the target (rad); errors name the joint if out of range. Effective only while
    /// enabled.
    pub fn set_target_rad(&mut self, q: f64) -> Result<()> {
        let c = self.units.rad_to_counts(&self.joint, q)?;
        self.set_target_counts(c);
        Ok(())
    }

    /// Joint position (rad) of a feedback.
    pub fn position_rad(&self, fb: &DriveFeedback) -> f64 {
        self.units.counts_to_rad(fb.position)
    }

    /// Joint torque (N·m) from the feedback's current actual value.
    pub fn torque_nm(&self, fb: &DriveFeedback) -> f64 {
        self.units.current_to_torque(fb.current)
    }

    fn controlword_for(&self, s: DriveState) -> u16 {
        use DriveState as S;
        match self.goal {
            DriveGoal::Enabled => match s {
                S::Fault => {
                    // Rising edge of bit 7: low first, then high.
                    if self.last_cw & cw::FAULT_RESET != 0 {
                        cw::DISABLE_VOLTAGE
                    } else {
                        cw::FAULT_RESET
                    }
                }
                S::NotReadyToSwitchOn | S::FaultReactionActive | S::Unknown => cw::DISABLE_VOLTAGE,
                S::SwitchOnDisabled => cw::SHUTDOWN,
                S::ReadyToSwitchOn => cw::SWITCH_ON,
                // Transition 16 (quick stop active → operation enabled), allowed with the
                // quick-stop option codes 5–8 under which a drive stays in quick stop; never
                // disable voltage, which would drop the torque of a drive that holds.
                S::SwitchedOn | S::OperationEnabled | S::QuickStopActive => cw::ENABLE_OPERATION,
            },
            DriveGoal::Disabled => cw::DISABLE_VOLTAGE,
            DriveGoal::QuickStop => match s {
                S::OperationEnabled | S::QuickStopActive => cw::QUICK_STOP,
                _ => cw::DISABLE_VOLTAGE,
            },
        }
    }

    fn goal_reached(&self, s: DriveState) -> bool {
        match self.goal {
            DriveGoal::Enabled => s == DriveState::OperationEnabled,
            DriveGoal::Disabled => matches!(
                s,
                DriveState::SwitchOnDisabled | DriveState::Fault | DriveState::NotReadyToSwitchOn
            ),
            DriveGoal::QuickStop => matches!(
                s,
                DriveState::QuickStopActive | DriveState::SwitchOnDisabled | DriveState::Fault
            ),
        }
    }

    /// One cycle: feedback in, RPDO1 content out. Allocation-free (except the error path).
    pub fn cycle(&mut self, fb: &DriveFeedback, now: Instant) -> Result<DriveCycle> {
        let s = fb.state();
        let mut event = None;
        if s != self.state || self.since.is_none() {
            self.state = s;
            self.since = Some(now);
            self.timed_out = false;
        }
        let faulty = matches!(s, DriveState::Fault | DriveState::FaultReactionActive);
        if self.reached && self.goal == DriveGoal::Enabled && s != DriveState::OperationEnabled {
            // The drive left Operation enabled without being told to (fault, reboot, local
            // disable): report once and fall back to Disabled; re-enabling is the caller's call.
            // A drive that quick-stopped by itself (a local quick-stop input) still holds: it is
            // kept in quick stop, never sent disable voltage.
            self.goal = if s == DriveState::QuickStopActive {
                DriveGoal::QuickStop
            } else {
                DriveGoal::Disabled
            };
            self.reached = false;
            event = Some(if faulty {
                DriveEvent::Faulted {
                    statusword: fb.statusword,
                }
            } else {
                DriveEvent::EnableLost {
                    statusword: fb.statusword,
                }
            });
        }
        if !matches!(
            s,
            DriveState::OperationEnabled | DriveState::QuickStopActive
        ) {
            // No torque: the drive holds nothing, so the target follows the actual position and
            // the enable is jump-free.
            self.hold_valid = false;
        }
        if !self.hold_valid {
            self.target = fb.position;
        }
        let reached = self.goal_reached(s);
        if reached && self.goal == DriveGoal::Enabled {
            // Enabled: from here the target is the demand the drive holds (the position at the
            // enable, then what the caller sets), also through a quick stop.
            self.hold_valid = true;
        }
        if reached && !self.reached {
            event = event.or(Some(match self.goal {
                DriveGoal::Enabled => DriveEvent::Enabled {
                    position: fb.position,
                },
                DriveGoal::Disabled => DriveEvent::Disabled,
                DriveGoal::QuickStop => DriveEvent::QuickStopped,
            }));
        }
        self.reached = reached;
        let controlword = self.controlword_for(s);
        self.last_cw = controlword;
        let command = DriveCommand {
            controlword,
            target: self.target,
        };
        if !reached && !self.timed_out {
            let waited = self
                .since
                .map_or(Duration::ZERO, |t| now.saturating_duration_since(t));
            if waited > self.timeout {
                self.timed_out = true;
                return Err(Error::DriveTimeout {
                    joint: self.joint.clone(),
                    goal: self.goal.name(),
                    state: s,
                    waited,
                });
            }
        }
        Ok(DriveCycle {
            command,
            state: s,
            event,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::super::Cia402Drive;
    use super::*;

    fn run_to_enabled(start: DriveState) -> (usize, DriveMaster, Cia402Drive) {
        let mut m =
            DriveMaster::new("left_j2", JointUnits::default(), Duration::from_millis(50)).unwrap();
        let mut d = Cia402Drive::in_state(start);
        d.clear_fault_condition();
        m.enable();
        let mut sw = d.statusword();
        for k in 0..20 {
            let fb = DriveFeedback {
                statusword: sw,
                position: 1234,
                current: 0,
            };
            let c = m.cycle(&fb, Instant::from_millis(k as u64)).unwrap();
            assert_eq!(
                c.command.target, 1234,
                "target must equal actual until enabled"
            );
            if m.is_enabled() {
                return (k, m, d);
            }
            sw = d.apply(c.command.controlword);
        }
        panic!("not enabled from {start:?}, stuck in {:?}", d.state());
    }

    #[test]
    fn enable_reaches_operation_enabled_from_every_start_state() {
        for s in DriveState::DEFINED {
            let (cycles, m, d) = run_to_enabled(s);
            assert_eq!(d.state(), DriveState::OperationEnabled, "from {s:?}");
            assert!(cycles <= 6, "from {s:?} took {cycles} cycles");
            assert_eq!(m.target_counts(), 1234);
        }
    }

    #[test]
    fn a_drive_that_never_leaves_a_state_times_out_naming_joint_and_state() {
        let mut m =
            DriveMaster::new("right_j5", JointUnits::default(), Duration::from_millis(10)).unwrap();
        m.enable();
        let fb = DriveFeedback {
            statusword: 0x0040,
            position: 0,
            current: 0,
        };
        for t in 0..=10 {
            m.cycle(&fb, Instant::from_millis(t)).unwrap();
        }
        match m.cycle(&fb, Instant::from_millis(11)) {
            Err(Error::DriveTimeout {
                joint, state, goal, ..
            }) => {
                assert_eq!(joint, "right_j5");
                assert_eq!(state, DriveState::SwitchOnDisabled);
                assert_eq!(goal, "enable");
            }
            other => panic!("{other:?}"),
        }
        // Reported once per stuck state.
        assert!(m.cycle(&fb, Instant::from_millis(12)).is_ok());
    }

    #[test]
    fn targets_apply_only_while_enabled_and_a_fault_drops_the_goal() {
        let (_, mut m, mut d) = run_to_enabled(DriveState::SwitchOnDisabled);
        m.set_target_counts(5000);
        let fb = DriveFeedback {
            statusword: d.statusword(),
            position: 1300,
            current: 0,
        };
        let c = m.cycle(&fb, Instant::from_millis(100)).unwrap();
        assert_eq!(c.command.target, 5000);
        assert_eq!(c.command.controlword, cw::ENABLE_OPERATION);
        d.raise_fault();
        let fb = DriveFeedback {
            statusword: d.statusword(),
            position: 1400,
            current: 0,
        };
        let c = m.cycle(&fb, Instant::from_millis(101)).unwrap();
        assert!(matches!(c.event, Some(DriveEvent::Faulted { .. })));
        assert_eq!(m.goal(), DriveGoal::Disabled);
        assert_eq!(c.command.target, 1400);
        m.set_target_counts(9999);
        assert_eq!(m.target_counts(), 1400);
    }

    #[test]
    fn a_drive_that_drops_out_of_operation_enabled_by_itself_is_reported_and_not_re_enabled() {
        let (_, mut m, _) = run_to_enabled(DriveState::SwitchOnDisabled);
        // The drive rebooted: back in Switch on disabled.
        let d = Cia402Drive::in_state(DriveState::SwitchOnDisabled);
        let fb = DriveFeedback {
            statusword: d.statusword(),
            position: 2000,
            current: 0,
        };
        let c = m.cycle(&fb, Instant::from_millis(100)).unwrap();
        assert_eq!(
            c.event,
            Some(DriveEvent::EnableLost {
                statusword: d.statusword()
            })
        );
        assert_eq!(m.goal(), DriveGoal::Disabled);
        assert_eq!(c.command.controlword, cw::DISABLE_VOLTAGE);
        assert_eq!(c.command.target, 2000);
    }

    #[test]
    fn quick_stop_and_disable_reach_their_states() {
        let (_, mut m, mut d) = run_to_enabled(DriveState::SwitchOnDisabled);
        m.quick_stop();
        let mut ev = None;
        for k in 0..3 {
            let fb = DriveFeedback {
                statusword: d.statusword(),
                position: 0,
                current: 0,
            };
            let c = m.cycle(&fb, Instant::from_millis(200 + k)).unwrap();
            ev = ev.or(c.event);
            d.apply(c.command.controlword);
        }
        assert_eq!(d.state(), DriveState::QuickStopActive);
        assert_eq!(ev, Some(DriveEvent::QuickStopped));
        m.disable();
        for k in 0..3 {
            let fb = DriveFeedback {
                statusword: d.statusword(),
                position: 0,
                current: 0,
            };
            let c = m.cycle(&fb, Instant::from_millis(300 + k)).unwrap();
            d.apply(c.command.controlword);
        }
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
    }

    /// Runs `m` against `d` for `n` cycles with the actual position `actual`; returns every
    /// controlword and target sent.
    fn run(m: &mut DriveMaster, d: &mut Cia402Drive, actual: i32, n: u64) -> Vec<(u16, i32)> {
        let mut sent = Vec::new();
        for k in 0..n {
            let fb = DriveFeedback {
                statusword: d.statusword(),
                position: actual,
                current: 0,
            };
            let c = m.cycle(&fb, Instant::from_millis(k)).unwrap();
            sent.push((c.command.controlword, c.command.target));
            d.apply(c.command.controlword);
        }
        sent
    }

    #[test]
    fn an_adopted_drive_keeps_its_own_target_and_is_never_sent_a_torque_off_command() {
        for start in [DriveState::OperationEnabled, DriveState::QuickStopActive] {
            let mut m =
                DriveMaster::new("left_j1", JointUnits::default(), Duration::from_millis(50))
                    .unwrap();
            let mut d = Cia402Drive::in_state(start);
            // The drive holds 10_000 counts and sags to 9_000 under its load.
            m.adopt(10_000);
            let sent = run(&mut m, &mut d, 9_000, 5);
            for &(c, t) in &sent {
                assert_eq!(t, 10_000, "from {start:?}: target must stay the held one");
                assert_eq!(c, cw::ENABLE_OPERATION, "from {start:?}: sent {c:#06x}");
            }
            assert_eq!(d.state(), DriveState::OperationEnabled, "from {start:?}");
            assert!(m.is_enabled());
            m.set_target_counts(10_010);
            assert_eq!(
                run(&mut m, &mut d, 9_000, 1)[0],
                (cw::ENABLE_OPERATION, 10_010)
            );
        }
    }

    #[test]
    fn a_quick_stop_keeps_the_held_target_and_enable_returns_by_transition_16() {
        let (_, mut m, mut d) = run_to_enabled(DriveState::SwitchOnDisabled);
        m.set_target_counts(1500);
        m.quick_stop();
        let sent = run(&mut m, &mut d, 1234, 3);
        assert!(
            sent.iter().all(|&(c, t)| c == cw::QUICK_STOP && t == 1500),
            "{sent:?}"
        );
        assert_eq!(d.state(), DriveState::QuickStopActive);
        m.enable();
        let sent = run(&mut m, &mut d, 1234, 3);
        assert!(
            sent.iter()
                .all(|&(c, t)| c == cw::ENABLE_OPERATION && t == 1500),
            "{sent:?}"
        );
        assert_eq!(d.state(), DriveState::OperationEnabled);
    }

    #[test]
    fn a_drive_that_quick_stops_by_itself_stays_in_quick_stop() {
        let (_, mut m, _) = run_to_enabled(DriveState::SwitchOnDisabled);
        let mut d = Cia402Drive::in_state(DriveState::QuickStopActive);
        let sent = run(&mut m, &mut d, 1234, 3);
        assert!(
            sent.iter().all(|&(c, _)| c == cw::QUICK_STOP),
            "never disable voltage to a drive in quick stop: {sent:?}"
        );
        assert_eq!(d.state(), DriveState::QuickStopActive);
        assert_eq!(m.goal(), DriveGoal::QuickStop);
    }
}
