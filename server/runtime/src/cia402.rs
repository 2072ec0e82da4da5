//! CiA 402 (IEC 61800-7-201) as the drive boundary speaks it: the device states decoded from the
//! statusword, the controlword commands that move between them, and the meaning of the standard
//! error codes (object 0x603F, CiA 301 emergency codes). Pure functions; no I/O.

use serde::Serialize;

/// A CiA 402 device state (CiA 402 §6.2.1), decoded from the statusword.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Cia402State {
    /// Not ready to switch on: the drive's self-test.
    #[default]
    NotReadyToSwitchOn,
    /// Switch on disabled: power stage off, waiting for "shutdown".
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on: power stage ready, no torque.
    SwitchedOn,
    /// Operation enabled: the drive follows its target.
    OperationEnabled,
    /// Quick stop active: the drive brakes by itself.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault: torque off until a fault reset.
    Fault,
}

impl Cia402State {
    /// The state a statusword shows (bits 0–3, 5 and 6; CiA 402 Table 30).
    pub fn from_statusword(statusword: u16) -> Self {
        use Cia402State::*;
        if statusword & 0x4F == 0x00 {
            NotReadyToSwitchOn
        } else if statusword & 0x4F == 0x40 {
            SwitchOnDisabled
        } else if statusword & 0x6F == 0x21 {
            ReadyToSwitchOn
        } else if statusword & 0x6F == 0x23 {
            SwitchedOn
        } else if statusword & 0x6F == 0x27 {
            OperationEnabled
        } else if statusword & 0x6F == 0x07 {
            QuickStopActive
        } else if statusword & 0x4F == 0x0F {
            FaultReactionActive
        } else if statusword & 0x4F == 0x08 {
            Fault
        } else {
            // Bit patterns the table does not list read as the safe side.
            NotReadyToSwitchOn
        }
    }

    /// The API's name: `operation-enabled`, `fault`, …
    pub fn name(self) -> &'static str {
        use Cia402State::*;
        match self {
            NotReadyToSwitchOn => "not-ready-to-switch-on",
            SwitchOnDisabled => "switch-on-disabled",
            ReadyToSwitchOn => "ready-to-switch-on",
            SwitchedOn => "switched-on",
            OperationEnabled => "operation-enabled",
            QuickStopActive => "quick-stop-active",
            FaultReactionActive => "fault-reaction-active",
            Fault => "fault",
        }
    }

    /// A small code for lock-free publication (0–7, in declaration order).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// From [`code`](Self::code).
    pub fn from_code(code: u8) -> Self {
        use Cia402State::*;
        [
            NotReadyToSwitchOn,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            QuickStopActive,
            FaultReactionActive,
            Fault,
        ]
        .get(code as usize)
        .copied()
        .unwrap_or_default()
    }

    /// Whether the drive is in fault or reacting to one.
    pub fn is_fault(self) -> bool {
        matches!(self, Cia402State::Fault | Cia402State::FaultReactionActive)
    }

    /// The controlword that moves the drive one step towards "operation enabled" (CiA 402
    /// transitions 2, 3, 4), or keeps it there; from a quick stop, disable voltage first
    /// (transition 12). `None` from a fault: only a fault reset leaves it.
    pub fn controlword_towards_enabled(self) -> Option<u16> {
        use Cia402State::*;
        match self {
            NotReadyToSwitchOn => Some(controlword::DISABLE_VOLTAGE),
            SwitchOnDisabled => Some(controlword::SHUTDOWN),
            ReadyToSwitchOn => Some(controlword::SWITCH_ON),
            SwitchedOn | OperationEnabled => Some(controlword::ENABLE_OPERATION),
            QuickStopActive => Some(controlword::DISABLE_VOLTAGE),
            FaultReactionActive | Fault => None,
        }
    }
}

/// Controlword commands (CiA 402 Table 28).
pub mod controlword {
    /// Shutdown: to "ready to switch on".
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on: to "switched on".
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation: to "operation enabled".
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Disable voltage: power stage off at once ("switch on disabled").
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop: the drive brakes, then "switch on disabled".
    pub const QUICK_STOP: u16 = 0x0002;
    /// Fault reset: acts on the rising edge of this bit.
    pub const FAULT_RESET: u16 = 0x0080;
}

/// The standard meaning of a CiA 402 / CiA 301 error code (object 0x603F): the exact code where
/// the standard lists it, else the meaning of its class.
pub fn error_text(code: u16) -> &'static str {
    match code {
        0x0000 => "no error",
        0x1000 => "generic error",
        0x2100 => "current on device input side",
        0x2200 => "current inside the device",
        0x2300 => "current on device output side",
        0x2310 => "continuous over-current",
        0x2320 => "short circuit or earth leakage",
        0x2330 => "earth leakage",
        0x2340 => "short circuit",
        0x3110 => "mains over-voltage",
        0x3120 => "mains under-voltage",
        0x3210 => "DC link over-voltage",
        0x3220 => "DC link under-voltage",
        0x4110 => "excess ambient temperature",
        0x4210 => "excess device temperature",
        0x4310 => "excess drive temperature",
        0x5112 => "supply voltage low",
        0x5114 => "supply voltage (U1) failure",
        0x5441 => "safe torque off or contact 1 open",
        0x5530 => "EEPROM / data storage error",
        0x6010 => "software reset (watchdog)",
        0x6320 => "parameter error",
        0x7110 => "brake chopper failure",
        0x7120 => "motor error",
        0x7121 => "motor blocked",
        0x7122 => "motor error or commutation malfunction",
        0x7303 => "resolver 1 fault",
        0x7305 => "incremental sensor 1 fault",
        0x7310 => "speed sensor error",
        0x7320 => "position sensor error",
        0x7500 => "communication error",
        0x8110 => "CAN overrun (objects lost)",
        0x8130 => "life guard or heartbeat error (communication watchdog)",
        0x8311 => "excess torque",
        0x8400 => "velocity speed controller error",
        0x8500 => "position controller error",
        0x8611 => "following error",
        0x8612 => "reference limit",
        0x8700 => "sync controller error",
        0x9000 => "external error",
        0xFF01 => "device specific: the simulated plant cannot continue",
        _ => match code >> 12 {
            0x1 => "generic error",
            0x2 => "current",
            0x3 => "voltage",
            0x4 => "temperature",
            0x5 => "device hardware",
            0x6 => "device software",
            0x7 => "additional modules",
            0x8 => "monitoring",
            0x9 => "external error",
            0xF => "device specific",
            _ => "unknown error class",
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_state_of_the_table_decodes_whatever_the_other_bits() {
        use Cia402State::*;
        let table = [
            (0x0000, NotReadyToSwitchOn),
            (0x0040, SwitchOnDisabled),
            (0x0021, ReadyToSwitchOn),
            (0x0023, SwitchedOn),
            (0x0027, OperationEnabled),
            (0x0007, QuickStopActive),
            (0x000F, FaultReactionActive),
            (0x0008, Fault),
        ];
        // Bits 4 (voltage enabled), 7 (warning), 8–15 do not change the state; bit 5 does only
        // where the table uses it.
        for (bits, state) in table {
            for other in [0x0000u16, 0x0010, 0x0080, 0x0200, 0x0400, 0x1000, 0xFF10] {
                let word = bits | (other & !0x006F);
                assert_eq!(Cia402State::from_statusword(word), state, "{word:#06x}");
            }
            assert_eq!(Cia402State::from_code(state.code()), state);
        }
        // Bit 5 (quick stop) is don't-care for "switch on disabled" and "fault".
        assert_eq!(Cia402State::from_statusword(0x0060), SwitchOnDisabled);
        assert_eq!(Cia402State::from_statusword(0x0028), Fault);
    }

    #[test]
    fn the_walk_to_enabled_follows_the_transitions() {
        use Cia402State::*;
        assert_eq!(SwitchOnDisabled.controlword_towards_enabled(), Some(0x06));
        assert_eq!(ReadyToSwitchOn.controlword_towards_enabled(), Some(0x07));
        assert_eq!(SwitchedOn.controlword_towards_enabled(), Some(0x0F));
        assert_eq!(OperationEnabled.controlword_towards_enabled(), Some(0x0F));
        assert_eq!(Fault.controlword_towards_enabled(), None);
    }

    #[test]
    fn error_codes_have_their_standard_meaning_or_class() {
        assert_eq!(error_text(0x2310), "continuous over-current");
        assert_eq!(error_text(0x8611), "following error");
        assert_eq!(error_text(0x4399), "temperature");
        assert_eq!(error_text(0xFF42), "device specific");
    }
}
