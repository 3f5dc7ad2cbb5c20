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
/// fault condition is cleared. Quick stop from Operation enabled stays in Quick stop active
/// (option code 6 behaviour) until Disable voltage or Enable operation.
#[derive(Debug, Clone)]
pub struct Cia402Drive {
    state: DriveState,
    last_cw: u16,
    fault_condition: bool,
    extra_status: u16,
    holding_commands: HoldingCommands,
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
}
