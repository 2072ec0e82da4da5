//! One simulated CiA 402 servo drive: its object dictionary (CiA 301 communication objects,
//! the CiA 402 drive profile objects, PDO mapping and assignment), its device state machine
//! (CiA 402 §6.2), and cyclic synchronous torque (mode 10) against one joint of the plant.

use std::collections::BTreeMap;

/// A device's identity object 0x1018.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    /// 0x1018:1.
    pub vendor_id: u32,
    /// 0x1018:2.
    pub product_code: u32,
    /// 0x1018:3.
    pub revision: u32,
    /// 0x1018:4.
    pub serial: u32,
}

/// Supported-drive-modes bit of cyclic synchronous torque in 0x6502 (CiA 402 §6.3.3).
pub const MODE_BIT_CST: u32 = 1 << 9;
/// Profile position, profile velocity, homing, CSP, CSV and CST.
pub const DEFAULT_SUPPORTED_MODES: u32 = 0b11_1010_0101;
/// Mode of operation 10: cyclic synchronous torque.
pub const MODE_CST: i8 = 10;
/// The error code a drive reports when the sync manager watchdog expired (CiA 301: life guard
/// or heartbeat error — the communication watchdog class).
pub const WATCHDOG_ERROR_CODE: u16 = 0x8130;

/// How a simulated drive is built and mounted on the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoConfig {
    /// 0x1018.
    pub identity: Identity,
    /// 0x1008 and the SII name.
    pub name: String,
    /// Which active joint of the plant the drive's motor turns (0, 1 or 2).
    pub joint: usize,
    /// +1 when a positive motor count turns the joint counter-clockwise, −1 otherwise.
    pub direction: f64,
    /// The joint angle at motor count 0 [rad].
    pub zero_offset_rad: f64,
    /// 0x608F:1: encoder increments per motor revolution.
    pub counts_per_revolution: u32,
    /// 0x6091:1 motor revolutions per 0x6091:2 (= 1) shaft revolution.
    pub gear_ratio: u32,
    /// 0x6076: motor rated torque [mN·m].
    pub rated_torque_mnm: u32,
    /// 0x6502.
    pub supported_modes: u32,
    /// Whether the ESC has distributed clocks.
    pub distributed_clocks: bool,
    /// 0x6092:1 feed per 0x6092:2 (= 1) shaft revolution; `None`: encoder increments per
    /// shaft revolution (0x608F × 0x6091), so position is in increments.
    pub feed_constant: Option<u32>,
    /// 0x60A8, the SI unit of position (CiA 402 / ETG.6010: prefix, unit, denominator, 0):
    /// increments (0x00B50000) by default.
    pub si_unit_position: u32,
    /// 0x60A9, the SI unit of velocity: increments per second (0x00B50300) by default.
    pub si_unit_velocity: u32,
}

impl ServoConfig {
    /// A drive of the shipped robot on `joint`: 17-bit encoder, 50:1 gear, 0.64 N·m rated
    /// (32 N·m at the joint, above the robot's 30 N·m limit), serial `joint + 1`.
    pub fn robot_axis(joint: usize) -> Self {
        Self {
            identity: Identity {
                vendor_id: 0x0000_0E51,
                product_code: 0x0000_0402,
                revision: 0x0001_0000,
                serial: joint as u32 + 1,
            },
            name: format!("Trident sim servo {}", joint + 1),
            joint,
            direction: 1.0,
            zero_offset_rad: 0.0,
            counts_per_revolution: 1 << 17,
            gear_ratio: 50,
            rated_torque_mnm: 640,
            supported_modes: DEFAULT_SUPPORTED_MODES,
            distributed_clocks: true,
            feed_constant: None,
            si_unit_position: 0x00B5_0000,
            si_unit_velocity: 0x00B5_0300,
        }
    }

    /// Joint torque [N·m] per per-mille of rated motor torque.
    pub fn joint_nm_per_permille(&self) -> f64 {
        self.rated_torque_mnm as f64 * 1e-6 * self.gear_ratio as f64 * self.direction
    }

    /// Motor counts per joint radian (signed by the direction).
    pub fn counts_per_joint_rad(&self) -> f64 {
        self.counts_per_revolution as f64 * self.gear_ratio as f64 * self.direction
            / std::f64::consts::TAU
    }
}

/// The CiA 402 device states (CiA 402 §6.2.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State402 {
    /// Not ready to switch on (self-test).
    NotReadyToSwitchOn,
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on.
    SwitchedOn,
    /// Operation enabled: torque follows the target.
    OperationEnabled,
    /// Quick stop active: braking to standstill.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

impl State402 {
    /// The statusword bits 0–6 of the state (bit 4, voltage enabled, where the power stage is
    /// on) plus bit 9, remote.
    pub fn statusword(self) -> u16 {
        let bits = match self {
            State402::NotReadyToSwitchOn => 0x0000,
            State402::SwitchOnDisabled => 0x0040,
            State402::ReadyToSwitchOn => 0x0021,
            State402::SwitchedOn => 0x0033,
            State402::OperationEnabled => 0x0037,
            State402::QuickStopActive => 0x0017,
            State402::FaultReactionActive => 0x000F,
            State402::Fault => 0x0008,
        };
        bits | 0x0200
    }
}

/// A value's type in the dictionary.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    U8,
    U16,
    U32,
    I8,
    I16,
    I32,
    Text,
}

impl Kind {
    fn bits(self) -> u8 {
        match self {
            Kind::U8 | Kind::I8 => 8,
            Kind::U16 | Kind::I16 => 16,
            Kind::U32 | Kind::I32 => 32,
            Kind::Text => 0,
        }
    }
}

/// Which process data an object may be mapped into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mappable {
    No,
    Rx,
    Tx,
}

#[derive(Debug, Clone)]
struct Object {
    kind: Kind,
    writable: bool,
    mappable: Mappable,
    value: Vec<u8>,
}

/// SDO abort codes (CiA 301 §7.2.4.3.17) the dictionary uses.
pub mod abort {
    /// Object does not exist in the object dictionary.
    pub const NO_OBJECT: u32 = 0x0602_0000;
    /// Sub-index does not exist.
    pub const NO_SUBINDEX: u32 = 0x0609_0011;
    /// Attempt to write a read-only object.
    pub const READ_ONLY: u32 = 0x0601_0002;
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH: u32 = 0x0607_0010;
    /// Object cannot be mapped to the PDO.
    pub const NOT_MAPPABLE: u32 = 0x0604_0041;
    /// The number and length of the objects to be mapped would exceed the PDO length.
    pub const PDO_TOO_LONG: u32 = 0x0604_0042;
    /// Data cannot be transferred because of the present device state.
    pub const DEVICE_STATE: u32 = 0x0800_0022;
    /// Sub-index 0 must be 0 before the entries change (ETG.1000.6 PDO configuration).
    pub const SUBINDEX0_NOT_ZERO: u32 = 0x0601_0003;
    /// Value range of parameter exceeded.
    pub const VALUE_RANGE: u32 = 0x0609_0030;
}

/// One drive: dictionary, state machine and the mechanics of its axis.
#[derive(Debug, Clone)]
pub struct Servo {
    /// How it was built.
    pub config: ServoConfig,
    objects: BTreeMap<(u16, u8), Object>,
    /// The CiA 402 state.
    pub state: State402,
    previous_controlword: u16,
    /// The error code 0x603F.
    pub error_code: u16,
    /// Torque applied to the joint now [N·m].
    pub applied_nm: f64,
    fault_reaction_frames: u32,
    /// A state this drive refuses to enter (fault injection).
    pub refused_state: Option<State402>,
    /// The encoder and statusword stop updating (fault injection).
    pub frozen: bool,
    /// The mode of operation this drive shows (0x6061) whatever it was set to (fault
    /// injection: a drive that left cyclic synchronous torque on its own).
    pub mode_shown: Option<i8>,
    /// A fault whose cause stays (fault injection): after a reset the drive faults again with
    /// this code this many process-data frames later, as a drive re-checking its power stage.
    pub persistent_fault: Option<(u16, u32)>,
    refault_in: Option<u32>,
    unwrapped_rad: Option<f64>,
}

const MAPPING_ENTRIES: u8 = 8;

impl Servo {
    /// A drive in "not ready to switch on", its PDOs mapped to the vendor's defaults
    /// (controlword + target position, statusword + position actual): a master must map its own.
    pub fn new(config: ServoConfig) -> Self {
        let mut s = Self {
            objects: BTreeMap::new(),
            state: State402::NotReadyToSwitchOn,
            previous_controlword: 0,
            error_code: 0,
            applied_nm: 0.0,
            fault_reaction_frames: 0,
            refused_state: None,
            frozen: false,
            mode_shown: None,
            persistent_fault: None,
            refault_in: None,
            unwrapped_rad: None,
            config,
        };
        let c = s.config.clone();
        use Kind::*;
        use Mappable::*;
        s.def(0x1000, 0, U32, false, No, 0x0002_0192);
        s.def_text(0x1008, &c.name);
        s.def(0x1018, 0, U8, false, No, 4);
        s.def(0x1018, 1, U32, false, No, c.identity.vendor_id as i64);
        s.def(0x1018, 2, U32, false, No, c.identity.product_code as i64);
        s.def(0x1018, 3, U32, false, No, c.identity.revision as i64);
        s.def(0x1018, 4, U32, false, No, c.identity.serial as i64);
        for (pdo, first, second) in [
            (0x1600u16, 0x6040_0010u32, 0x607A_0020u32),
            (0x1A00, 0x6041_0010, 0x6064_0020),
        ] {
            s.def(pdo, 0, U8, true, No, 2);
            s.def(pdo, 1, U32, true, No, first as i64);
            s.def(pdo, 2, U32, true, No, second as i64);
            for sub in 3..=MAPPING_ENTRIES {
                s.def(pdo, sub, U32, true, No, 0);
            }
        }
        s.def(0x1C00, 0, U8, false, No, 4);
        for sub in 1..=4u8 {
            s.def(0x1C00, sub, U8, false, No, sub as i64);
        }
        for (assign, pdo) in [(0x1C12u16, 0x1600), (0x1C13, 0x1A00)] {
            s.def(assign, 0, U8, true, No, 1);
            s.def(assign, 1, U16, true, No, pdo);
            s.def(assign, 2, U16, true, No, 0);
        }
        s.def(0x603F, 0, U16, false, Tx, 0);
        s.def(0x6040, 0, U16, true, Rx, 0);
        s.def(0x6041, 0, U16, false, Tx, s.state.statusword() as i64);
        s.def(0x6007, 0, I16, true, No, 3);
        s.def(0x605A, 0, I16, true, No, 2);
        s.def(0x605E, 0, I16, true, No, 2);
        s.def(0x6060, 0, I8, true, Rx, 0);
        s.def(0x6061, 0, I8, false, Tx, 0);
        s.def(0x6064, 0, I32, false, Tx, 0);
        s.def(0x606C, 0, I32, false, Tx, 0);
        s.def(0x6071, 0, I16, true, Rx, 0);
        s.def(0x6072, 0, U16, true, Rx, 3000);
        s.def(0x6076, 0, U32, false, No, c.rated_torque_mnm as i64);
        s.def(0x6077, 0, I16, false, Tx, 0);
        s.def(0x607A, 0, I32, true, Rx, 0);
        s.def(0x608F, 0, U8, false, No, 2);
        s.def(0x608F, 1, U32, false, No, c.counts_per_revolution as i64);
        s.def(0x608F, 2, U32, false, No, 1);
        s.def(0x6091, 0, U8, false, No, 2);
        s.def(0x6091, 1, U32, false, No, c.gear_ratio as i64);
        s.def(0x6091, 2, U32, false, No, 1);
        s.def(0x6092, 0, U8, false, No, 2);
        let feed = c
            .feed_constant
            .unwrap_or(c.counts_per_revolution * c.gear_ratio);
        s.def(0x6092, 1, U32, false, No, feed as i64);
        s.def(0x6092, 2, U32, false, No, 1);
        s.def(0x60A8, 0, U32, false, No, c.si_unit_position as i64);
        s.def(0x60A9, 0, U32, false, No, c.si_unit_velocity as i64);
        s.def(0x6502, 0, U32, false, No, c.supported_modes as i64);
        s
    }

    fn def(&mut self, index: u16, sub: u8, kind: Kind, writable: bool, map: Mappable, v: i64) {
        let len = kind.bits() as usize / 8;
        let value = v.to_le_bytes()[..len].to_vec();
        self.objects.insert(
            (index, sub),
            Object {
                kind,
                writable,
                mappable: map,
                value,
            },
        );
    }

    fn def_text(&mut self, index: u16, text: &str) {
        self.objects.insert(
            (index, 0),
            Object {
                kind: Kind::Text,
                writable: false,
                mappable: Mappable::No,
                value: text.as_bytes().to_vec(),
            },
        );
    }

    /// The value of object `index:sub` (0 when there is none), as a master sets and reads it.
    pub fn object(&self, index: u16, sub: u8) -> i64 {
        self.get(index, sub)
    }

    fn get(&self, index: u16, sub: u8) -> i64 {
        let Some(o) = self.objects.get(&(index, sub)) else {
            return 0;
        };
        let mut raw = [0u8; 8];
        raw[..o.value.len().min(8)].copy_from_slice(&o.value[..o.value.len().min(8)]);
        let unsigned = i64::from_le_bytes(raw);
        match o.kind {
            Kind::I8 => unsigned as u8 as i8 as i64,
            Kind::I16 => unsigned as u16 as i16 as i64,
            Kind::I32 => unsigned as u32 as i32 as i64,
            _ => unsigned,
        }
    }

    fn set(&mut self, index: u16, sub: u8, v: i64) {
        if let Some(o) = self.objects.get_mut(&(index, sub)) {
            let len = o.value.len();
            o.value.copy_from_slice(&v.to_le_bytes()[..len]);
        }
    }

    /// SDO upload (read) of `index:sub`: the value's bytes, or an abort code.
    pub fn upload(&self, index: u16, sub: u8) -> Result<Vec<u8>, u32> {
        match self.objects.get(&(index, sub)) {
            Some(o) => Ok(o.value.clone()),
            None if self.objects.keys().any(|(i, _)| *i == index) => Err(abort::NO_SUBINDEX),
            None => Err(abort::NO_OBJECT),
        }
    }

    /// SDO download (write) of `data` to `index:sub`; `pre_op` is whether the EtherCAT state
    /// allows PDO configuration (PRE-OP).
    pub fn download(&mut self, index: u16, sub: u8, data: &[u8], pre_op: bool) -> Result<(), u32> {
        let Some(o) = self.objects.get(&(index, sub)) else {
            return Err(if self.objects.keys().any(|(i, _)| *i == index) {
                abort::NO_SUBINDEX
            } else {
                abort::NO_OBJECT
            });
        };
        if !o.writable {
            return Err(abort::READ_ONLY);
        }
        let len = o.value.len();
        if data.len() < len {
            return Err(abort::LENGTH);
        }
        let mut raw = [0u8; 8];
        raw[..len].copy_from_slice(&data[..len]);
        let value = i64::from_le_bytes(raw);
        let configuration = matches!(index, 0x1600..=0x17FF | 0x1A00..=0x1BFF | 0x1C12 | 0x1C13);
        if configuration {
            if !pre_op {
                return Err(abort::DEVICE_STATE);
            }
            if sub > 0 && self.get(index, 0) != 0 {
                return Err(abort::SUBINDEX0_NOT_ZERO);
            }
            match index {
                0x1600..=0x17FF | 0x1A00..=0x1BFF if sub > 0 => {
                    let wanted = if index < 0x1A00 {
                        Mappable::Rx
                    } else {
                        Mappable::Tx
                    };
                    let (object, object_sub, bits) =
                        ((value >> 16) as u16, (value >> 8) as u8, value as u8);
                    if value != 0 {
                        let ok = self
                            .objects
                            .get(&(object, object_sub))
                            .is_some_and(|o| o.mappable == wanted && o.kind.bits() == bits);
                        if !ok {
                            return Err(abort::NOT_MAPPABLE);
                        }
                    }
                }
                0x1600..=0x17FF | 0x1A00..=0x1BFF => {
                    if value as u8 > MAPPING_ENTRIES {
                        return Err(abort::PDO_TOO_LONG);
                    }
                }
                0x1C12 | 0x1C13 if sub > 0 => {
                    let range = if index == 0x1C12 {
                        0x1600..=0x17FF
                    } else {
                        0x1A00..=0x1BFF
                    };
                    if value != 0
                        && !(range.contains(&(value as u16))
                            && self.objects.contains_key(&(value as u16, 0)))
                    {
                        return Err(abort::VALUE_RANGE);
                    }
                }
                _ => {
                    if value > 2 {
                        return Err(abort::VALUE_RANGE);
                    }
                }
            }
        }
        self.set(index, sub, value);
        Ok(())
    }

    /// The mapped entries of one direction, in order: (object, sub-index, bits).
    fn mapped(&self, assign: u16) -> Vec<(u16, u8, u8)> {
        let mut entries = Vec::new();
        for slot in 1..=self.get(assign, 0) as u8 {
            let pdo = self.get(assign, slot) as u16;
            for sub in 1..=self.get(pdo, 0) as u8 {
                let m = self.get(pdo, sub) as u32;
                entries.push(((m >> 16) as u16, (m >> 8) as u8, m as u8));
            }
        }
        entries
    }

    /// Bytes of outputs (RxPDO) and inputs (TxPDO) that the mapping asks for.
    pub fn process_data_sizes(&self) -> (usize, usize) {
        let bytes = |assign| {
            self.mapped(assign)
                .iter()
                .map(|(_, _, bits)| *bits as usize)
                .sum::<usize>()
                .div_ceil(8)
        };
        (bytes(0x1C12), bytes(0x1C13))
    }

    /// The inputs (TxPDO) as mapped.
    pub fn inputs(&self, out: &mut [u8]) {
        let mut at = 0;
        for (index, sub, bits) in self.mapped(0x1C13) {
            let len = bits as usize / 8;
            if at + len > out.len() {
                break;
            }
            let v = self.get(index, sub);
            out[at..at + len].copy_from_slice(&v.to_le_bytes()[..len]);
            at += len;
        }
    }

    /// Take the outputs (RxPDO) as mapped, then run the state machine on the controlword.
    pub fn outputs(&mut self, data: &[u8]) {
        let mut at = 0;
        for (index, sub, bits) in self.mapped(0x1C12) {
            let len = bits as usize / 8;
            if at + len > data.len() {
                break;
            }
            let mut raw = [0u8; 8];
            raw[..len].copy_from_slice(&data[at..at + len]);
            self.set(index, sub, i64::from_le_bytes(raw));
            at += len;
        }
        self.run_state_machine();
    }

    /// The self-test after power-on (the ESC reached PRE-OP): "switch on disabled".
    pub fn boot(&mut self) {
        if self.state == State402::NotReadyToSwitchOn {
            self.state = State402::SwitchOnDisabled;
            self.refresh_status();
        }
    }

    /// Enter fault reaction with `code` (a detected or injected fault).
    pub fn fault(&mut self, code: u16) {
        if !matches!(self.state, State402::Fault | State402::FaultReactionActive) {
            self.state = State402::FaultReactionActive;
            self.fault_reaction_frames = 2;
        }
        self.error_code = code;
        self.applied_nm = 0.0;
        self.refresh_status();
    }

    /// The EtherCAT state left OP (or the watchdog expired): outputs no longer valid.
    pub fn outputs_invalid(&mut self, watchdog: bool) {
        if watchdog
            && matches!(
                self.state,
                State402::OperationEnabled | State402::QuickStopActive
            )
        {
            self.fault(WATCHDOG_ERROR_CODE);
        } else if !matches!(self.state, State402::Fault | State402::FaultReactionActive) {
            if matches!(
                self.state,
                State402::OperationEnabled | State402::SwitchedOn | State402::QuickStopActive
            ) {
                self.state = State402::SwitchOnDisabled;
            }
            self.applied_nm = 0.0;
            self.refresh_status();
        }
    }

    fn enter(&mut self, next: State402) {
        if self.refused_state == Some(next) {
            return;
        }
        self.state = next;
    }

    fn run_state_machine(&mut self) {
        use State402::*;
        let cw = self.get(0x6040, 0) as u16;
        let reset_edge = cw & 0x80 != 0 && self.previous_controlword & 0x80 == 0;
        self.previous_controlword = cw;
        let disable_voltage = cw & 0x02 == 0;
        let quick_stop = cw & 0x06 == 0x02;
        let shutdown = cw & 0x87 == 0x06;
        let switch_on = cw & 0x8F == 0x07;
        let enable_operation = cw & 0x8F == 0x0F;
        if let Some(n) = self.refault_in {
            if n == 0 {
                self.refault_in = None;
                if let Some((code, _)) = self.persistent_fault {
                    self.fault(code);
                }
            } else {
                self.refault_in = Some(n - 1);
            }
        }
        if reset_edge && self.state == Fault {
            self.refault_in = self.persistent_fault.map(|(_, frames)| frames);
        }
        match self.state {
            NotReadyToSwitchOn => self.enter(SwitchOnDisabled),
            SwitchOnDisabled if shutdown => self.enter(ReadyToSwitchOn),
            ReadyToSwitchOn if disable_voltage || quick_stop => self.enter(SwitchOnDisabled),
            ReadyToSwitchOn if switch_on => self.enter(SwitchedOn),
            // 3 + 4 in one step, as CiA 402 allows.
            ReadyToSwitchOn if enable_operation => {
                self.enter(SwitchedOn);
                if self.state == SwitchedOn {
                    self.enter(OperationEnabled);
                }
            }
            SwitchedOn if disable_voltage || quick_stop => self.enter(SwitchOnDisabled),
            SwitchedOn if shutdown => self.enter(ReadyToSwitchOn),
            SwitchedOn if enable_operation => self.enter(OperationEnabled),
            OperationEnabled if disable_voltage => self.enter(SwitchOnDisabled),
            OperationEnabled if quick_stop => self.enter(QuickStopActive),
            OperationEnabled if shutdown => self.enter(ReadyToSwitchOn),
            OperationEnabled if switch_on => self.enter(SwitchedOn),
            QuickStopActive if disable_voltage => self.enter(SwitchOnDisabled),
            FaultReactionActive => {
                self.fault_reaction_frames = self.fault_reaction_frames.saturating_sub(1);
                if self.fault_reaction_frames == 0 {
                    self.state = Fault;
                }
            }
            Fault if reset_edge => {
                self.error_code = 0;
                self.enter(SwitchOnDisabled);
            }
            _ => {}
        }
        let mode = self.get(0x6060, 0) as i8;
        let supported =
            mode > 0 && mode < 32 && self.config.supported_modes & (1 << (mode - 1)) != 0;
        if let Some(shown) = self.mode_shown {
            self.set(0x6061, 0, shown as i64);
        } else if supported {
            self.set(0x6061, 0, mode as i64);
        }
        self.refresh_status();
    }

    fn refresh_status(&mut self) {
        if self.frozen {
            return;
        }
        self.set(0x6041, 0, self.state.statusword() as i64);
        self.set(0x603F, 0, self.error_code as i64);
    }

    /// The joint torque this drive commands for the next interval, given the joint rate
    /// [rad/s] (quick stop brakes against it) [N·m].
    pub fn torque_command_nm(&mut self, joint_rate_rad_s: f64) -> f64 {
        use State402::*;
        self.applied_nm = match self.state {
            OperationEnabled if self.get(0x6061, 0) as i8 == MODE_CST => {
                let limit = self.get(0x6072, 0) as f64;
                let permille = (self.get(0x6071, 0) as f64).clamp(-limit, limit);
                permille * self.config.joint_nm_per_permille()
            }
            QuickStopActive => {
                if joint_rate_rad_s.abs() < 0.01 {
                    self.state = SwitchOnDisabled;
                    self.refresh_status();
                    0.0
                } else {
                    let limit = self.config.joint_nm_per_permille().abs() * 1000.0;
                    (-20.0 * joint_rate_rad_s).clamp(-limit, limit)
                }
            }
            _ => 0.0,
        };
        self.applied_nm
    }

    /// Latch the encoder: the joint angle (wrapped, as the plant reads it) [rad] and the joint
    /// rate [rad/s] become position and velocity actual; the torque actual follows what is
    /// applied.
    pub fn latch(&mut self, angle_rad: f64, rate_rad_s: f64) {
        if self.frozen {
            return;
        }
        let unwrapped = match self.unwrapped_rad {
            None => angle_rad,
            Some(previous) => {
                let wrapped_previous = (previous + std::f64::consts::PI)
                    .rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                let mut delta = angle_rad - wrapped_previous;
                if delta > std::f64::consts::PI {
                    delta -= std::f64::consts::TAU;
                } else if delta < -std::f64::consts::PI {
                    delta += std::f64::consts::TAU;
                }
                previous + delta
            }
        };
        self.unwrapped_rad = Some(unwrapped);
        let k = self.config.counts_per_joint_rad();
        let counts = ((unwrapped - self.config.zero_offset_rad) * k).round();
        self.set(0x6064, 0, counts as i32 as i64);
        self.set(0x606C, 0, (rate_rad_s * k).round() as i32 as i64);
        let per_permille = self.config.joint_nm_per_permille();
        self.set(
            0x6077,
            0,
            (self.applied_nm / per_permille).round() as i16 as i64,
        );
    }

    /// The statusword as the inputs carry it.
    pub fn statusword(&self) -> u16 {
        self.get(0x6041, 0) as u16
    }

    /// The controlword last received.
    pub fn controlword(&self) -> u16 {
        self.get(0x6040, 0) as u16
    }

    /// Position actual [counts].
    pub fn position_counts(&self) -> i32 {
        self.get(0x6064, 0) as i32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mapped_for_cst() -> Servo {
        let mut s = Servo::new(ServoConfig::robot_axis(0));
        for (i, sub, v) in [
            (0x1C12u16, 0u8, 0u32),
            (0x1600, 0, 0),
            (0x1600, 1, 0x6040_0010),
            (0x1600, 2, 0x6071_0010),
            (0x1600, 3, 0x6060_0008),
            (0x1600, 0, 3),
            (0x1C12, 1, 0x1600),
            (0x1C12, 0, 1),
        ] {
            s.download(i, sub, &v.to_le_bytes(), true).unwrap();
        }
        s
    }

    #[test]
    fn pdo_mapping_follows_the_rules_of_etg_1000_6() {
        let mut s = Servo::new(ServoConfig::robot_axis(0));
        // Entries change only while sub-index 0 is 0, only in PRE-OP, only mappable objects.
        assert_eq!(
            s.download(0x1600, 1, &0x6071_0010u32.to_le_bytes(), true),
            Err(abort::SUBINDEX0_NOT_ZERO)
        );
        s.download(0x1600, 0, &[0], true).unwrap();
        assert_eq!(
            s.download(0x1600, 1, &0x6041_0010u32.to_le_bytes(), true),
            Err(abort::NOT_MAPPABLE),
            "the statusword is an input"
        );
        assert_eq!(
            s.download(0x1600, 1, &0x6071_0020u32.to_le_bytes(), true),
            Err(abort::NOT_MAPPABLE),
            "wrong length"
        );
        assert_eq!(s.download(0x1600, 0, &[0], false), Err(abort::DEVICE_STATE));
        assert_eq!(s.download(0x6041, 0, &[0, 0], true), Err(abort::READ_ONLY));
        assert_eq!(s.upload(0x7000, 0), Err(abort::NO_OBJECT));
        assert_eq!(s.upload(0x1018, 9), Err(abort::NO_SUBINDEX));
        let s = mapped_for_cst();
        assert_eq!(s.process_data_sizes(), (5, 6));
    }

    #[test]
    fn the_state_machine_walks_to_operation_enabled_and_back() {
        let mut s = mapped_for_cst();
        let cw = |s: &mut Servo, word: u16| {
            let mut out = [0u8; 5];
            out[0..2].copy_from_slice(&word.to_le_bytes());
            out[2..4].copy_from_slice(&100i16.to_le_bytes());
            out[4] = MODE_CST as u8;
            s.outputs(&out);
            s.state
        };
        assert_eq!(cw(&mut s, 0), State402::SwitchOnDisabled);
        assert_eq!(cw(&mut s, 0x06), State402::ReadyToSwitchOn);
        assert_eq!(cw(&mut s, 0x07), State402::SwitchedOn);
        assert_eq!(cw(&mut s, 0x0F), State402::OperationEnabled);
        assert_eq!(s.statusword() & 0x6F, 0x27);
        assert!((s.torque_command_nm(0.0) - 100.0 * 0.032).abs() < 1e-12);
        assert_eq!(cw(&mut s, 0x00), State402::SwitchOnDisabled);
        assert_eq!(s.torque_command_nm(0.0), 0.0);
        // A refused state stops the walk where it is.
        s.refused_state = Some(State402::SwitchedOn);
        cw(&mut s, 0x06);
        assert_eq!(cw(&mut s, 0x0F), State402::ReadyToSwitchOn);
        s.refused_state = None;
        // A fault: reaction, fault, then reset on the rising edge of bit 7 only.
        cw(&mut s, 0x0F);
        s.fault(0x2310);
        assert_eq!(cw(&mut s, 0x0F), State402::FaultReactionActive);
        assert_eq!(cw(&mut s, 0x0F), State402::Fault);
        assert_eq!(s.statusword() & 0x4F, 0x08);
        assert_eq!(cw(&mut s, 0x80), State402::SwitchOnDisabled);
        s.fault(0x2310);
        cw(&mut s, 0x80);
        assert_eq!(cw(&mut s, 0x80), State402::Fault, "no edge, no reset");
        assert_eq!(cw(&mut s, 0x00), State402::Fault);
        assert_eq!(cw(&mut s, 0x80), State402::SwitchOnDisabled);
        assert_eq!(s.error_code, 0);
    }

    #[test]
    fn the_encoder_unwraps_across_pi() {
        let mut s = Servo::new(ServoConfig::robot_axis(0));
        s.latch(3.1, 0.0);
        let before = s.position_counts();
        s.latch(-3.1, 0.0);
        let step = s.position_counts() - before;
        let expected = ((std::f64::consts::TAU - 6.2) * s.config.counts_per_joint_rad()).round();
        assert!(
            (step as f64 - expected).abs() <= 1.0,
            "{step} vs {expected}"
        );
    }
}
