//! [`EthercatDrive`]: three CiA 402 drives in cyclic synchronous torque behind the runtime's
//! [`Drive`] trait.
//!
//! # One exchange per cycle, and its order
//! The loop calls `read`, computes, then `write`. `write` packs this cycle's torque and
//! controlwords and performs the cycle's single process-data exchange (one LRW frame, with the
//! AL-status checks), so **the torque computed in a cycle goes out in that cycle's frame**. The
//! inputs that frame brings back (latched by each drive as the frame passed) are what the next
//! cycle's `read` returns: feedback is one period old when the controller uses it, the bus's
//! inherent delay (the simulated plant's one-period torque delay stands for the same thing).
//! The timestamp of the feedback is the loop time of the `read` that first returns it, so a
//! lost frame leaves it unchanged and the loop's feedback watchdog sees it.
//!
//! With `drive.extrapolate_feedback` (the default), `read` carries each position forward over
//! the feedback's age (from the exchange that brought it to the read, bounded at three periods)
//! with the rate measured between the last two exchanges: the controller then compares the
//! reference at the cycle's time with the position at that time, as it does on the simulated
//! robot, and a missed deadline (two periods between exchanges) does not show as a jump of one
//! period of motion in the error.

use std::sync::Arc;
use std::time::Instant;

use nalgebra::Vector3;
use trident_runtime::cia402::{Cia402State, controlword};
use trident_runtime::{
    CycleTime, Drive, DriveError, DriveFeedback, DriveInfo, DriveMonitor, DriveStartError,
    DriveState,
};

use crate::bus::{Bus, BusError};
use crate::config::{DriveConfig, TorqueOff};
use crate::pdo::{Inputs, Outputs, RX_BYTES, TX_BYTES};

/// What the master asks of an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Request {
    Off,
    Enable,
    /// Fault reset: the controlword's bit 7 low this many cycles more, then high.
    Reset(u8),
}

/// Cycles of a fault reset: one low (an edge needs it), two high.
const RESET_CYCLES: u8 = 3;

/// The controlword for `request` given the axis's `state` (CiA 402 transitions).
fn controlword_for(request: Request, state: Cia402State, torque_off: TorqueOff) -> u16 {
    match request {
        Request::Enable => state
            .controlword_towards_enabled()
            .unwrap_or(controlword::DISABLE_VOLTAGE),
        Request::Off => match torque_off {
            TorqueOff::DisableVoltage => controlword::DISABLE_VOLTAGE,
            TorqueOff::QuickStop => controlword::QUICK_STOP,
        },
        Request::Reset(n) if n >= RESET_CYCLES => controlword::DISABLE_VOLTAGE,
        Request::Reset(_) => controlword::FAULT_RESET,
    }
}

/// Three CiA 402 drives on an EtherCAT bus (see the module docs).
pub struct EthercatDrive {
    config: DriveConfig,
    period_s: f64,
    torque_limit_nm: f64,
    bus: Option<Bus>,
    /// Per configured axis: its bus position and joint.
    joints: [usize; 3],
    positions: [usize; 3],
    request: Request,
    /// Cycles left in which a fault still shown is the one being reset (the drive's statusword
    /// reaches the master a frame after the reset edge).
    reset_grace: u8,
    outputs: [[u8; RX_BYTES]; 3],
    inputs: [[u8; TX_BYTES]; 3],
    decoded: [Inputs; 3],
    fresh: bool,
    timestamp_ns: u64,
    monitor: Arc<DriveMonitor>,
    late: Option<Arc<crate::txrx::TxRxCounters>>,
    /// When the last good exchange came back, and the positions it brought [counts].
    exchanged_at: Option<(Instant, [i32; 3])>,
    /// Per axis, the position's rate between the last two good exchanges [counts/s].
    rate_counts_s: [f64; 3],
}

impl EthercatDrive {
    /// A drive for `config` (validated by the caller) at the loop's `period_s`, limited to
    /// `torque_limit_nm` at each joint; nothing touches the bus before `start`.
    pub fn new(config: DriveConfig, period_s: f64, torque_limit_nm: f64) -> Self {
        Self {
            config,
            period_s,
            torque_limit_nm,
            bus: None,
            joints: [0, 1, 2],
            positions: [0, 1, 2],
            request: Request::Off,
            reset_grace: 0,
            outputs: [[0; RX_BYTES]; 3],
            inputs: [[0; TX_BYTES]; 3],
            decoded: [Inputs::default(); 3],
            fresh: false,
            timestamp_ns: 0,
            monitor: Arc::new(DriveMonitor::new(true)),
            late: None,
            exchanged_at: None,
            rate_counts_s: [0.0; 3],
        }
    }

    fn start_error(e: BusError) -> DriveStartError {
        let error = match &e {
            BusError::Refused(_) => DriveError::Refused { code: 0 },
            BusError::Interface { .. } => DriveError::NotStarted,
            BusError::Bus { .. } => DriveError::Communication,
        };
        DriveStartError {
            error,
            detail: e.to_string(),
        }
    }

    fn state_of(&self, axis: usize) -> Cia402State {
        Cia402State::from_statusword(self.decoded[axis].statusword)
    }

    /// The drives' states reduced for the loop, and the fault code of the first faulted axis.
    fn reduce(&self) -> (DriveState, u16) {
        for axis in 0..3 {
            if self.state_of(axis).is_fault() && self.reset_grace == 0 {
                // A fault with no code still needs one to show: CiA 301's "generic error".
                let code = self.decoded[axis].error_code;
                return (DriveState::Fault, if code == 0 { 0x1000 } else { code });
            }
        }
        let all_enabled = (0..3).all(|a| self.state_of(a) == Cia402State::OperationEnabled);
        match self.request {
            Request::Enable if all_enabled => (DriveState::Enabled, 0),
            Request::Enable => (DriveState::Enabling, 0),
            _ => (DriveState::Disabled, 0),
        }
    }
}

impl Drive for EthercatDrive {
    fn start(&mut self) -> Result<DriveInfo, DriveStartError> {
        let attempts = self.config.startup_attempts.max(1);
        let mut last = None;
        for attempt in 1..=attempts {
            match Bus::start(&self.config, self.period_s) {
                Ok(bus) => {
                    for (i, a) in bus.axes.iter().enumerate() {
                        self.joints[i] = a.joint;
                        self.positions[i] = a.position;
                        self.monitor.set_joint(i, a.joint);
                    }
                    let mut details = bus.details.clone();
                    if attempt > 1 {
                        details.push(format!("bus up at attempt {attempt} of {attempts}"));
                    }
                    let limit = bus
                        .axes
                        .iter()
                        .map(|a| (a.scaling.nm_per_permille() * i16::MAX as f64).abs())
                        .fold(self.torque_limit_nm, f64::min);
                    self.late = bus.txrx_counters();
                    self.bus = Some(bus);
                    self.request = Request::Off;
                    // The first inputs, so that the loop's first read has the drives' positions.
                    let first = (0..50).any(|_| self.write(&Vector3::zeros()).is_ok());
                    if !first {
                        self.stop();
                        last = Some(BusError::Bus {
                            what: "the first process-data exchange".into(),
                            reason: "no valid answer in 50 tries".into(),
                        });
                        continue;
                    }
                    return Ok(DriveInfo {
                        name: format!(
                            "EtherCAT: three CiA 402 drives on {}",
                            self.config.interface.as_deref().unwrap_or("?")
                        ),
                        torque_limit_nm: limit,
                        rate_feedback: self.config.use_velocity_actual,
                        kind: "ethercat",
                        details,
                    });
                }
                Err(e @ (BusError::Refused(_) | BusError::Interface { .. })) => {
                    return Err(Self::start_error(e));
                }
                Err(e) => {
                    tracing::warn!(attempt, attempts, error = %e, "EtherCAT bring-up failed");
                    last = Some(e);
                }
            }
        }
        Err(Self::start_error(last.expect("at least one attempt")))
    }

    fn read(&mut self, time: &CycleTime, feedback: &mut DriveFeedback) -> Result<(), DriveError> {
        if self.bus.is_none() {
            return Err(DriveError::NotStarted);
        }
        if self.fresh {
            self.fresh = false;
            self.timestamp_ns = time.now_ns;
        }
        let bus = self.bus.as_ref().expect("checked above");
        // Feedback age: from the exchange that brought it to now (one period in steady state,
        // more after a missed deadline or a lost frame), bounded so that a dead bus is not
        // extrapolated far.
        let age_s = match (self.config.extrapolate_feedback, self.exchanged_at) {
            (true, Some((at, _))) => at.elapsed().as_secs_f64().min(3.0 * self.period_s),
            _ => 0.0,
        };
        let mut angles = Vector3::zeros();
        let mut rates = Vector3::zeros();
        let mut torque = Vector3::zeros();
        for axis in 0..3 {
            let i = &self.decoded[axis];
            let s = &bus.axes[axis].scaling;
            let joint = self.joints[axis];
            angles[joint] =
                s.angle_rad(i.position) + s.rad_per_count() * self.rate_counts_s[axis] * age_s;
            rates[joint] = s.rate_rad_s(i.velocity);
            torque[joint] = s.torque_nm(i.torque);
            self.monitor
                .publish_axis(axis, i.statusword, i.error_code, torque[joint]);
        }
        let (state, fault_code) = self.reduce();
        *feedback = DriveFeedback {
            timestamp_ns: self.timestamp_ns,
            angles_rad: angles,
            rates_rad_s: self.config.use_velocity_actual.then_some(rates),
            torque_actual_nm: torque,
            state,
            fault_code,
        };
        Ok(())
    }

    fn write(&mut self, torque_nm: &Vector3<f64>) -> Result<(), DriveError> {
        let Some(bus) = self.bus.as_ref() else {
            return Err(DriveError::NotStarted);
        };
        let (state, _) = self.reduce();
        for axis in 0..3 {
            let ax_state = self.state_of(axis);
            let cw = controlword_for(self.request, ax_state, self.config.torque_off);
            let joint = self.joints[axis];
            let target = if state == DriveState::Enabled && self.request == Request::Enable {
                let t = torque_nm[joint].clamp(-self.torque_limit_nm, self.torque_limit_nm);
                bus.axes[axis].scaling.target_torque(t)
            } else {
                0
            };
            Outputs {
                controlword: cw,
                target_torque: target,
                mode: 10,
            }
            .pack(&mut self.outputs[self.positions[axis]]);
        }
        self.reset_grace = self.reset_grace.saturating_sub(1);
        if let Request::Reset(n) = self.request {
            self.request = if n <= 1 {
                Request::Off
            } else {
                Request::Reset(n - 1)
            };
        }
        let counters = &self.monitor.bus;
        let started = Instant::now();
        let exchanged = bus.exchange(&self.outputs, &mut self.inputs);
        counters.exchanged(started.elapsed().as_nanos() as u64);
        if let Some(late) = &self.late {
            use std::sync::atomic::Ordering::Relaxed;
            counters.late_frames.store(late.late.load(Relaxed), Relaxed);
        }
        match exchanged {
            Ok(x) => {
                use std::sync::atomic::Ordering::Relaxed;
                counters
                    .dc_cycle_offset_ns
                    .store(x.dc_cycle_offset_ns, Relaxed);
                if x.working_counter != bus.expected_wkc {
                    counters.working_counter_errors.fetch_add(1, Relaxed);
                    return Err(DriveError::Communication);
                }
                if !x.all_op {
                    // A drive left OP (its watchdog expired, or it was told to): its outputs
                    // are no longer applied.
                    counters.state_errors.fetch_add(1, Relaxed);
                    return Err(DriveError::Communication);
                }
                for axis in 0..3 {
                    if let Some(i) = Inputs::unpack(&self.inputs[self.positions[axis]]) {
                        self.decoded[axis] = i;
                    }
                }
                let now = Instant::now();
                let positions = [0, 1, 2].map(|a| self.decoded[a].position);
                if let Some((at, before)) = self.exchanged_at {
                    let dt_s = now.duration_since(at).as_secs_f64();
                    if dt_s > 0.0 {
                        for a in 0..3 {
                            let moved = positions[a].wrapping_sub(before[a]);
                            self.rate_counts_s[a] = moved as f64 / dt_s;
                        }
                    }
                }
                self.exchanged_at = Some((now, positions));
                self.fresh = true;
                Ok(())
            }
            Err(ethercrab::error::Error::WorkingCounter { .. }) => {
                counters
                    .working_counter_errors
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                Err(DriveError::Communication)
            }
            Err(e) => {
                if std::env::var_os("TRIDENT_ECAT_DEBUG").is_some() {
                    eprintln!("exchange: {e:?}");
                }
                counters
                    .lost_frames
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                Err(DriveError::Timeout)
            }
        }
    }

    fn enable(&mut self) -> Result<(), DriveError> {
        if self.bus.is_none() {
            return Err(DriveError::NotStarted);
        }
        if let (DriveState::Fault, code) = self.reduce() {
            return Err(DriveError::Fault { code });
        }
        self.request = Request::Enable;
        Ok(())
    }

    fn disable(&mut self) -> Result<(), DriveError> {
        self.request = Request::Off;
        if self.bus.is_none() {
            return Err(DriveError::NotStarted);
        }
        Ok(())
    }

    fn reset_fault(&mut self) -> Result<(), DriveError> {
        if self.bus.is_none() {
            return Err(DriveError::NotStarted);
        }
        self.request = Request::Reset(RESET_CYCLES);
        self.reset_grace = RESET_CYCLES + 3;
        Ok(())
    }

    fn stop(&mut self) {
        if let Some(mut bus) = self.bus.take() {
            // Torque off on every axis before the bus goes down.
            self.request = Request::Off;
            for out in &mut self.outputs {
                Outputs {
                    controlword: controlword::DISABLE_VOLTAGE,
                    target_torque: 0,
                    mode: 10,
                }
                .pack(out);
            }
            let _ = bus.exchange(&self.outputs, &mut self.inputs);
            bus.stop();
        }
    }

    fn monitor(&self) -> Arc<DriveMonitor> {
        self.monitor.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controlwords_walk_the_state_machine_and_reset_on_an_edge() {
        use Cia402State::*;
        let dv = TorqueOff::DisableVoltage;
        assert_eq!(controlword_for(Request::Enable, SwitchOnDisabled, dv), 0x06);
        assert_eq!(controlword_for(Request::Enable, ReadyToSwitchOn, dv), 0x07);
        assert_eq!(controlword_for(Request::Enable, SwitchedOn, dv), 0x0F);
        assert_eq!(controlword_for(Request::Enable, Fault, dv), 0x00);
        assert_eq!(controlword_for(Request::Off, OperationEnabled, dv), 0x00);
        assert_eq!(
            controlword_for(Request::Off, OperationEnabled, TorqueOff::QuickStop),
            0x02
        );
        let words: Vec<u16> = (1..=RESET_CYCLES)
            .rev()
            .map(|n| controlword_for(Request::Reset(n), Fault, dv))
            .collect();
        assert_eq!(
            words,
            vec![0x00, 0x80, 0x80],
            "low first, then the rising edge"
        );
    }
}
