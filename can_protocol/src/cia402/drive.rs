//! The device-side CiA 402 drive state machine: statusword from controlword, fault, quick stop.

use super::{DriveState, cw, sw};

/// Commands decoded from a controlword (CiA 402 table "device control commands").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Command {
    Shutdown,
    SwitchOn,
    EnableOperation,
    DisableVoltage,
    QuickStop,
    None,
}

fn decode(c: u16) -> Command {
    if c & cw::FAULT_RESET != 0 {
        // While bit 7 is set, only the fault reset (edge) is considered.
        return Command::None;
    }
    if c & 0x02 == 0 {
        Command::DisableVoltage
    } else if c & 0x04 == 0 {
        Command::QuickStop
    } else if c & 0x01 == 0 {
        Command::Shutdown
    } else if c & 0x08 == 0 {
        Command::SwitchOn
    } else {
        Command::EnableOperation
    }
}

/// The controlwords a drive applied while it held (Operation enabled or Quick stop active),
/// counted per command (one count per cycle the command was applied, and one per controlword
/// written by SDO or asynchronous RPDO, which the device applies on receipt): emulated drives record
/// them so tests can assert that no master ever dropped the torque of a holding drive.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HoldingCommands {
    /// Disable voltage (→ Switch on disabled: torque off).
    pub disable_voltage: u64,
    /// Shutdown (→ Ready to switch on: torque off).
    pub shutdown: u64,
    /// Switch on / disable operation (→ Switched on: torque off).
    pub switch_on: u64,
    /// Fault reset (bit 7 set).
    pub fault_reset: u64,
    /// Quick stop.
    pub quick_stop: u64,
    /// Enable operation.
    pub enable_operation: u64,
}

impl HoldingCommands {
    /// Commands that take the torque off a holding drive (disable voltage, shutdown, switch
    /// on / disable operation, fault reset).
    pub fn torque_off(&self) -> u64 {
        self.disable_voltage + self.shutdown + self.switch_on + self.fault_reset
    }
}

/// The drive's power state machine (device side).
///
/// Call [`complete_self_test`](Self::complete_self_test) at power-on (transition 1), then
/// [`Cia402Drive::apply`] once per cycle with the active controlword and on each controlword
/// written outside the cycle; it returns the statusword. [`raise_fault`](Self::raise_fault) (e.g. with an EMCY) goes to Fault reaction
/// active, then Fault on the next cycle; a rising edge of controlword bit 7 resets it once the
/// fault condition is cleared. Quick stop from Operation enabled follows the quick stop option
/// code ([`set_quick_stop_option`](Self::set_quick_stop_option), 0x605A, default 6: stay in
/// Quick stop active until Disable voltage or Enable operation). Losing the master is
/// [`abort_connection`](Self::abort_connection) (0x6007).
#[derive(Debug, Clone)]
pub struct Cia402Drive {
    state: DriveState,
    last_cw: u16,
    fault_condition: bool,
    extra_status: u16,
    holding_commands: HoldingCommands,
    quick_stop_option: i16,
}

/// The quick stop option code (0x605A) a drive uses unless told otherwise: 6, slow down on the
/// quick-stop ramp and stay in Quick stop active.
pub const DEFAULT_QUICK_STOP_OPTION: i16 = 6;

/// What a drive does when it loses the master (0x6007 abort connection option code, CiA 402-2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AbortConnection {
    /// 0: no action (the drive keeps tracking its last target).
    NoAction,
    /// 1: fault signal (→ Fault reaction active → Fault).
    Fault,
    /// 2: disable voltage command (→ Switch on disabled: power stage off).
    DisableVoltage,
    /// 3: quick stop command (→ Quick stop active, then as the quick stop option code 0x605A).
    QuickStop,
}

impl AbortConnection {
    /// The option for a 0x6007 value (`None` outside 0..=3).
    pub const fn from_code(code: i16) -> Option<Self> {
        match code {
            0 => Some(Self::NoAction),
            1 => Some(Self::Fault),
            2 => Some(Self::DisableVoltage),
            3 => Some(Self::QuickStop),
            _ => None,
        }
    }
}

impl Default for Cia402Drive {
    fn default() -> Self {
        Self::new()
    }
}

impl Cia402Drive {
    /// A drive just powered, before its self-test: Not ready to switch on (it goes to Switch on
    /// disabled with [`complete_self_test`](Self::complete_self_test), or on the first `apply`).
    pub fn new() -> Self {
        Self {
            state: DriveState::NotReadyToSwitchOn,
            last_cw: 0,
            fault_condition: false,
            extra_status: 0,
            holding_commands: HoldingCommands::default(),
            quick_stop_option: DEFAULT_QUICK_STOP_OPTION,
        }
    }

    /// A drive starting in `state` (for tests of the master from any start state).
    pub fn in_state(state: DriveState) -> Self {
        Self {
            state,
            last_cw: 0,
            fault_condition: matches!(state, DriveState::Fault | DriveState::FaultReactionActive),
            extra_status: 0,
            holding_commands: HoldingCommands::default(),
            quick_stop_option: DEFAULT_QUICK_STOP_OPTION,
        }
    }

    /// Transition 1: the self-test and initialisation are done, Not ready to switch on → Switch
    /// on disabled, with no controlword (CiA 402 makes this step automatic; a drive shows Switch
    /// on disabled from its boot-up on). Only from Not ready to switch on: every other state
    /// (Fault, a holding drive, ...) is kept. Returns whether the transition happened.
    pub fn complete_self_test(&mut self) -> bool {
        if self.state != DriveState::NotReadyToSwitchOn {
            return false;
        }
        self.state = DriveState::SwitchOnDisabled;
        true
    }

    /// Sets the quick stop option code (0x605A): 0 → a quick stop goes straight to Switch on
    /// disabled; 1–4 → Quick stop active while the drive slows down, then Switch on disabled
    /// (transition 12, at the next [`apply`](Self::apply) or [`settle`](Self::settle): from a
    /// still demand the ramp has nothing to do); 5–8 → the drive stays in Quick stop active,
    /// holding position with the power stage on. Other values are kept as 6.
    pub fn set_quick_stop_option(&mut self, code: i16) {
        self.quick_stop_option = if (0..=8).contains(&code) {
            code
        } else {
            DEFAULT_QUICK_STOP_OPTION
        };
    }

    /// The quick stop option code in use.
    pub fn quick_stop_option(&self) -> i16 {
        self.quick_stop_option
    }

    /// A quick stop whose option code ends in Switch on disabled (1–4) has finished its ramp:
    /// Quick stop active → Switch on disabled (transition 12). Nothing in any other case.
    pub fn settle(&mut self) {
        if self.state == DriveState::QuickStopActive && (1..=4).contains(&self.quick_stop_option) {
            self.state = DriveState::SwitchOnDisabled;
        }
    }

    /// The drive lost its master (heartbeat consumer timeout): in Operation enabled it performs
    /// `option` (0x6007) on its own — no controlword, so [`holding_commands`](Self::holding_commands)
    /// does not count it; in every other state nothing happens. A fault signal leaves no fault
    /// condition behind (a fault reset succeeds once a master is back). Returns whether the
    /// state changed.
    pub fn abort_connection(&mut self, option: AbortConnection) -> bool {
        if self.state != DriveState::OperationEnabled {
            return false;
        }
        self.state = match option {
            AbortConnection::NoAction => return false,
            AbortConnection::Fault => DriveState::FaultReactionActive,
            AbortConnection::DisableVoltage => DriveState::SwitchOnDisabled,
            AbortConnection::QuickStop if self.quick_stop_option == 0 => {
                DriveState::SwitchOnDisabled
            }
            AbortConnection::QuickStop => DriveState::QuickStopActive,
        };
        true
    }

    /// The controlwords applied while the drive held, per command.
    pub fn holding_commands(&self) -> HoldingCommands {
        self.holding_commands
    }

    /// The current state.
    pub fn state(&self) -> DriveState {
        self.state
    }

    /// Whether the power stage is enabled (the servo follows the target).
    pub fn is_operation_enabled(&self) -> bool {
        self.state == DriveState::OperationEnabled
    }

    /// A fault occurs: → Fault reaction active (transition 13). The condition persists until
    /// [`clear_fault_condition`](Self::clear_fault_condition).
    pub fn raise_fault(&mut self) {
        self.fault_condition = true;
        if !matches!(
            self.state,
            DriveState::Fault | DriveState::FaultReactionActive
        ) {
            self.state = DriveState::FaultReactionActive;
        }
    }

    /// The cause of the fault has gone; a fault reset can now succeed.
    pub fn clear_fault_condition(&mut self) {
        self.fault_condition = false;
    }

    /// Extra statusword bits (warning, target reached, following error...) the application
    /// sets; the state bits are always computed.
    pub fn set_extra_status(&mut self, bits: u16) {
        self.extra_status = bits & !0x6F;
    }

    /// The statusword for the current state.
    pub fn statusword(&self) -> u16 {
        let mut s = self.state.statusword_bits() | sw::REMOTE | self.extra_status;
        // Quick stop bit is active low: set in every state except Quick stop active.
        if !matches!(
            self.state,
            DriveState::QuickStopActive
                | DriveState::NotReadyToSwitchOn
                | DriveState::SwitchOnDisabled
                | DriveState::Fault
                | DriveState::FaultReactionActive
        ) {
            s |= sw::QUICK_STOP;
        }
        if self.state == DriveState::OperationEnabled {
            s |= sw::FOLLOWS_COMMAND;
        }
        s
    }

    /// Applies a controlword (one cycle of the state machine); returns the new statusword.
    pub fn apply(&mut self, control: u16) -> u16 {
        let rising_reset = control & cw::FAULT_RESET != 0 && self.last_cw & cw::FAULT_RESET == 0;
        self.last_cw = control;
        let cmd = decode(control);
        // A quick stop ending in Switch on disabled (0x605A 1–4) has stopped by now.
        self.settle();
        use DriveState as S;
        if matches!(self.state, S::OperationEnabled | S::QuickStopActive) {
            let h = &mut self.holding_commands;
            let n = match cmd {
                _ if control & cw::FAULT_RESET != 0 => &mut h.fault_reset,
                Command::DisableVoltage => &mut h.disable_voltage,
                Command::Shutdown => &mut h.shutdown,
                Command::SwitchOn => &mut h.switch_on,
                Command::QuickStop => &mut h.quick_stop,
                Command::EnableOperation | Command::None => &mut h.enable_operation,
            };
            *n = n.saturating_add(1);
        }
        self.state = match self.state {
            S::NotReadyToSwitchOn => S::SwitchOnDisabled,
            S::FaultReactionActive => S::Fault,
            S::Fault => {
                if rising_reset && !self.fault_condition {
                    S::SwitchOnDisabled
                } else {
                    S::Fault
                }
            }
            S::SwitchOnDisabled => match cmd {
                Command::Shutdown => S::ReadyToSwitchOn,
                _ => S::SwitchOnDisabled,
            },
            S::ReadyToSwitchOn => match cmd {
                Command::SwitchOn => S::SwitchedOn,
                // Transitions 3 + 4 in one step.
                Command::EnableOperation => S::OperationEnabled,
                Command::DisableVoltage | Command::QuickStop => S::SwitchOnDisabled,
                _ => S::ReadyToSwitchOn,
            },
            S::SwitchedOn => match cmd {
                Command::EnableOperation => S::OperationEnabled,
                Command::Shutdown => S::ReadyToSwitchOn,
                Command::DisableVoltage | Command::QuickStop => S::SwitchOnDisabled,
                _ => S::SwitchedOn,
            },
            S::OperationEnabled => match cmd {
                Command::SwitchOn => S::SwitchedOn,
                Command::Shutdown => S::ReadyToSwitchOn,
                Command::DisableVoltage => S::SwitchOnDisabled,
                Command::QuickStop if self.quick_stop_option == 0 => S::SwitchOnDisabled,
                Command::QuickStop => S::QuickStopActive,
                _ => S::OperationEnabled,
            },
            S::QuickStopActive => match cmd {
                Command::DisableVoltage => S::SwitchOnDisabled,
                Command::EnableOperation => S::OperationEnabled,
                _ => S::QuickStopActive,
            },
            S::Unknown => S::SwitchOnDisabled,
        };
        self.statusword()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_standard_enable_sequence_reaches_operation_enabled() {
        let mut d = Cia402Drive::new();
        assert_eq!(
            DriveState::from_statusword(d.apply(0)),
            DriveState::SwitchOnDisabled
        );
        assert_eq!(
            DriveState::from_statusword(d.apply(cw::SHUTDOWN)),
            DriveState::ReadyToSwitchOn
        );
        assert_eq!(
            DriveState::from_statusword(d.apply(cw::SWITCH_ON)),
            DriveState::SwitchedOn
        );
        let s = d.apply(cw::ENABLE_OPERATION);
        assert_eq!(DriveState::from_statusword(s), DriveState::OperationEnabled);
        assert!(s & sw::QUICK_STOP != 0);
    }

    #[test]
    fn self_test_leaves_only_not_ready_to_switch_on() {
        let mut d = Cia402Drive::new();
        assert!(d.complete_self_test());
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
        assert_eq!(d.statusword() & 0x6F, 0x40);
        for s in DriveState::DEFINED
            .into_iter()
            .filter(|&s| s != DriveState::NotReadyToSwitchOn)
        {
            let mut d = Cia402Drive::in_state(s);
            assert!(!d.complete_self_test(), "{s:?}");
            assert_eq!(d.state(), s);
        }
    }

    #[test]
    fn quick_stop_from_operation_enabled_holds_until_disable_voltage() {
        let mut d = Cia402Drive::in_state(DriveState::OperationEnabled);
        let s = d.apply(cw::QUICK_STOP);
        assert_eq!(DriveState::from_statusword(s), DriveState::QuickStopActive);
        assert_eq!(s & sw::QUICK_STOP, 0);
        d.apply(cw::QUICK_STOP);
        assert_eq!(d.state(), DriveState::QuickStopActive);
        d.apply(cw::DISABLE_VOLTAGE);
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
    }

    #[test]
    fn fault_resets_only_on_a_rising_edge_of_bit_7_after_the_cause_is_cleared() {
        let mut d = Cia402Drive::in_state(DriveState::OperationEnabled);
        d.raise_fault();
        assert_eq!(d.state(), DriveState::FaultReactionActive);
        d.apply(cw::ENABLE_OPERATION);
        assert_eq!(d.state(), DriveState::Fault);
        d.apply(cw::FAULT_RESET);
        assert_eq!(d.state(), DriveState::Fault, "cause not cleared");
        d.clear_fault_condition();
        d.apply(cw::FAULT_RESET);
        assert_eq!(d.state(), DriveState::Fault, "bit 7 held high is no edge");
        d.apply(0);
        d.apply(cw::FAULT_RESET);
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
    }

    #[test]
    fn the_quick_stop_option_code_decides_between_holding_and_switch_on_disabled() {
        for (code, after_stop, after_next) in [
            (
                0,
                DriveState::SwitchOnDisabled,
                DriveState::SwitchOnDisabled,
            ),
            (2, DriveState::QuickStopActive, DriveState::SwitchOnDisabled),
            (4, DriveState::QuickStopActive, DriveState::SwitchOnDisabled),
            (5, DriveState::QuickStopActive, DriveState::QuickStopActive),
            (6, DriveState::QuickStopActive, DriveState::QuickStopActive),
            (8, DriveState::QuickStopActive, DriveState::QuickStopActive),
        ] {
            let mut d = Cia402Drive::in_state(DriveState::OperationEnabled);
            d.set_quick_stop_option(code);
            d.apply(cw::QUICK_STOP);
            assert_eq!(d.state(), after_stop, "0x605A = {code}");
            d.apply(cw::QUICK_STOP);
            assert_eq!(d.state(), after_next, "0x605A = {code}, next cycle");
        }
    }

    #[test]
    fn losing_the_master_acts_only_in_operation_enabled_and_counts_no_controlword() {
        for (option, expect) in [
            (AbortConnection::NoAction, DriveState::OperationEnabled),
            (AbortConnection::Fault, DriveState::FaultReactionActive),
            (
                AbortConnection::DisableVoltage,
                DriveState::SwitchOnDisabled,
            ),
            (AbortConnection::QuickStop, DriveState::QuickStopActive),
        ] {
            let mut d = Cia402Drive::in_state(DriveState::OperationEnabled);
            d.abort_connection(option);
            assert_eq!(d.state(), expect, "{option:?}");
            assert_eq!(d.holding_commands(), HoldingCommands::default());
        }
        // A fault signal leaves no condition: the fault resets.
        let mut d = Cia402Drive::in_state(DriveState::OperationEnabled);
        d.abort_connection(AbortConnection::Fault);
        d.apply(0);
        d.apply(cw::FAULT_RESET);
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
        // Quick stop active already holds; a disabled drive has nothing to stop.
        for s in [DriveState::QuickStopActive, DriveState::SwitchOnDisabled] {
            let mut d = Cia402Drive::in_state(s);
            assert!(!d.abort_connection(AbortConnection::DisableVoltage));
            assert_eq!(d.state(), s);
        }
        assert_eq!(
            AbortConnection::from_code(3),
            Some(AbortConnection::QuickStop)
        );
        assert_eq!(AbortConnection::from_code(4), None);
        assert_eq!(AbortConnection::from_code(-1), None);
    }
}
