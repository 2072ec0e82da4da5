//! [`EthercatDrive`]: three CiA 402 drives in cyclic synchronous torque behind the runtime's
//! [`Drive`] trait.
//!
//! # One exchange per cycle, and its order
//! The loop calls `read`, computes, then `write`. `write` packs this cycle's torque and
//! controlwords and performs the cycle's single process-data exchange (one LRW frame, with the
//! AL-status checks), so **the torque computed in a cycle goes out in that cycle's frame**. The
//! inputs that frame brings back are what the next cycle's `read` returns. Drives on distributed
//! clocks latch them at their SYNC0 pulse (the frame's DC cycle offset says how long before the
//! frame that was), free-running drives as the frame passes: feedback is about a period old
//! when the controller uses it, the bus's inherent delay (the simulated plant's one-period
//! torque delay stands for the same thing). The timestamp of the feedback is the loop time of
//! the `read` that first returns it, so a lost frame leaves it unchanged and the loop's
//! feedback watchdog sees it.
//!
//! With distributed clocks, start-up measures where SYNC0 falls and offers the loop a deadline
//! anchor ([`Drive::deadline_anchor`]) [`DEADLINE_AFTER_SYNC0`] of a period after a pulse: the
//! frame then has most of the period to reach the drives before the pulse that applies its
//! torque. Keeping the loop on the DC clock over hours (the clocks drift) is not done here.
//!
//! With `drive.extrapolate_feedback` (the default), `read` carries each position forward over
//! the feedback's age (from its latch to the cycle's scheduled start, bounded at three periods)
//! through the last three latches ([`FeedbackPredictor`]): the controller then compares the
//! reference at the cycle's time with the position at that time, as it does on the simulated
//! robot, and neither a missed deadline (two periods between exchanges) nor a late wake-up
//! shows as a jump of motion in the error or the velocity.

use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use trident_runtime::cia402::{Cia402State, controlword};
use trident_runtime::{
    CycleTime, Drive, DriveError, DriveFeedback, DriveInfo, DriveMonitor, DriveStartError,
    DriveState,
};
use trident_runtime::{LoopCpu, RealtimeConfig};

use crate::bus::{Bus, BusError};
use crate::config::{DriveConfig, TorqueOff};
use crate::frozen::{FROZEN_CYCLES, FrozenInputs};
use crate::keepalive::KeepAlive;
use crate::pdo::{Inputs, Outputs, RX_BYTES, TX_BYTES};
use crate::phase_lock::PhaseLock;
use crate::predictor::FeedbackPredictor;

/// What the master asks of an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Request {
    Off,
    Enable,
    /// Fault reset, for this many cycles more at most: every axis in fault gets rising edges
    /// of the controlword's bit 7 until it leaves fault.
    Reset(u16),
}

/// How fast the DC-to-loop clock offset may grow per exchange [ns]: 50 µs/s at 2 ms, far above
/// the drift of two quartz clocks, far below the jitter of a frame's sending.
const DC_OFFSET_CREEP_NS: i64 = 100;

/// Where in the SYNC0 cycle the loop's deadlines fall [periods after the pulse]: the frame then
/// has most of a period to reach the drives before the next pulse applies its torque, about a
/// period after it was computed (the delay the simulated robot's plant models), and the
/// feedback the next cycle reads was latched only this long before it.
pub const DEADLINE_AFTER_SYNC0: f64 = 0.1;

/// How long a fault reset may take before the fault shows again [s]: a drive's fault reaction
/// (braking, then "fault") comes first, and the reset edge counts only in "fault".
const RESET_TIMEOUT_S: f64 = 0.5;

/// The controlword for `request` given the axis's `state` (CiA 402 transitions) and the
/// controlword it was sent last cycle.
fn controlword_for(
    request: Request,
    state: Cia402State,
    previous: u16,
    torque_off: TorqueOff,
) -> u16 {
    match request {
        Request::Enable => state
            .controlword_towards_enabled()
            .unwrap_or(controlword::DISABLE_VOLTAGE),
        Request::Off => match torque_off {
            TorqueOff::DisableVoltage => controlword::DISABLE_VOLTAGE,
            TorqueOff::QuickStop => controlword::QUICK_STOP,
        },
        // The reset acts on the rising edge, and only in "fault": low, high, low, high… there
        // (a drive still in its fault reaction ignores it, so it gets another edge later).
        Request::Reset(_) if state == Cia402State::Fault && previous & 0x80 == 0 => {
            controlword::FAULT_RESET
        }
        Request::Reset(_) => controlword::DISABLE_VOLTAGE,
    }
}

/// Per axis, whether it reached "operation enabled" under the present enable request. An axis
/// that then leaves it by itself (safe torque off, a quick-stop input, undervoltage) is not
/// walked back to enabled: that takes a new request from the operator (the loop latches a drive
/// fault meanwhile, whose reset and enable are that request).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
struct EnableWatch {
    /// Seen below "operation enabled" under this request: only an axis that came up under it
    /// counts as reached (a statusword read just after a disable may still show it enabled).
    below: [bool; 3],
    reached: [bool; 3],
    dropped: [bool; 3],
}

impl EnableWatch {
    /// A new request: nothing reached, nothing dropped.
    fn restart(&mut self) {
        *self = Self::default();
    }

    /// Whether `axis`, now in `state` under an enable request, has dropped out of "operation
    /// enabled" on its own since the request (it stays so until the next one).
    fn dropped_out(&mut self, axis: usize, state: Cia402State) -> bool {
        if state == Cia402State::OperationEnabled {
            self.reached[axis] |= self.below[axis];
        } else if self.reached[axis] {
            self.dropped[axis] = true;
        } else {
            self.below[axis] = true;
        }
        self.dropped[axis]
    }
}

/// Three CiA 402 drives on an EtherCAT bus (see the module docs).
pub struct EthercatDrive {
    config: DriveConfig,
    period_s: f64,
    torque_limit_nm: f64,
    bus: Option<Bus>,
    /// The bus while start-up hands it to the loop (kept exchanging: the drives' watchdog).
    held: Option<KeepAlive>,
    /// Per configured axis: its bus position and joint.
    joints: [usize; 3],
    positions: [usize; 3],
    request: Request,
    /// Per configured axis, the controlword sent last cycle.
    sent_controlword: [u16; 3],
    /// `enable` came while a fault reset ran: enable once it is done.
    enable_after_reset: bool,
    /// Which axes reached "operation enabled" under the present enable request.
    enable_watch: EnableWatch,
    /// Good exchanges since the last request (enable, disable, reset): a request is done when
    /// fresh statuswords say so (those from before it, or from a bus that was out of OP, prove
    /// nothing: a disable then an enable at once must not find the drives still enabled).
    exchanges_since_request: u8,
    outputs: [[u8; RX_BYTES]; 3],
    inputs: [[u8; TX_BYTES]; 3],
    decoded: [Inputs; 3],
    /// Each axis's position counter, unwrapped across its 32-bit roll-over.
    unwrapped: [crate::scaling::CountUnwrap; 3],
    fresh: bool,
    timestamp_ns: u64,
    monitor: Arc<DriveMonitor>,
    late: Option<Arc<crate::txrx::TxRxCounters>>,
    /// The cycle being run (from `read`): the loop clock then [ns], and the same instant.
    cycle_clock: (u64, Instant),
    /// The positions of the last good exchanges, on the loop clock, to carry them forward.
    predictor: FeedbackPredictor,
    /// With distributed clocks: the DC system time minus the loop clock [ns], the least seen
    /// (a frame passes the reference clock after it is sent, never before), creeping up so as
    /// to follow the clocks' drift.
    dc_minus_loop_ns: Option<i64>,
    /// The loop's deadlines steered to their phase on the distributed clock.
    phase_lock: PhaseLock,
    /// The shift the last exchange asked for [ns], handed to the cadence once.
    deadline_shift_ns: i64,
    /// Where the loop's deadlines should fall (distributed clocks only).
    anchor: Option<Instant>,
    /// Drives whose inputs stopped changing.
    frozen: FrozenInputs,
    /// Per bus position, the target torque that went out this cycle [per-mille].
    targets: [i16; 3],
    /// The scheduling the TX/RX thread asks for.
    realtime: RealtimeConfig,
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
            held: None,
            joints: [0, 1, 2],
            positions: [0, 1, 2],
            request: Request::Off,
            sent_controlword: [0; 3],
            enable_after_reset: false,
            enable_watch: EnableWatch::default(),
            exchanges_since_request: 0,
            outputs: [[0; RX_BYTES]; 3],
            inputs: [[0; TX_BYTES]; 3],
            decoded: [Inputs::default(); 3],
            unwrapped: Default::default(),
            fresh: false,
            timestamp_ns: 0,
            monitor: Arc::new(DriveMonitor::new(true).with_frozen_cycles(FROZEN_CYCLES)),
            late: None,
            cycle_clock: (0, Instant::now()),
            predictor: FeedbackPredictor::default(),
            dc_minus_loop_ns: None,
            phase_lock: PhaseLock::new(period_s),
            deadline_shift_ns: 0,
            anchor: None,
            frozen: FrozenInputs::default(),
            targets: [0; 3],
            realtime: RealtimeConfig {
                cpu: LoopCpu::Unpinned,
                ..RealtimeConfig::default()
            },
        }
    }

    /// Give the TX/RX thread the loop's scheduling (`realtime`, resolved by
    /// [`trident_runtime::realtime::partition`]): its SCHED_FIFO priority and CPU. The loop
    /// waits on that thread in every exchange, so behind the loop's other threads it would
    /// carry their delays into the cycle.
    pub fn with_realtime(mut self, realtime: RealtimeConfig) -> Self {
        self.realtime = realtime;
        self
    }

    /// The TX/RX thread's counters (frames sent, received, late; exchanges timed out on the
    /// loop's own thread), once the bus is up.
    pub fn txrx_counters(&self) -> Option<Arc<crate::txrx::TxRxCounters>> {
        self.late.clone()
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

    /// Where the loop's deadlines should fall: [`DEADLINE_AFTER_SYNC0`] of a period after a SYNC0
    /// pulse, from the exchange (of a few, a period apart) that came back fastest (its frame
    /// passed the reference clock nearest to when it was sent).
    fn find_anchor(&mut self) -> Option<Instant> {
        use std::sync::atomic::Ordering::Relaxed;
        let period = std::time::Duration::from_secs_f64(self.period_s);
        let mut best: Option<(std::time::Duration, Instant)> = None;
        for _ in 0..20 {
            let sent = Instant::now();
            self.cycle_clock = (0, sent);
            if self.write(&Vector3::zeros()).is_ok() {
                let took = sent.elapsed();
                let offset = self.monitor.bus.dc_cycle_offset_ns.load(Relaxed);
                let pulse = sent.checked_sub(std::time::Duration::from_nanos(offset))?;
                if best.is_none_or(|(t, _)| took < t) {
                    best = Some((took, pulse));
                }
            }
            std::thread::sleep(period.saturating_sub(sent.elapsed()));
        }
        best.map(|(_, pulse)| pulse + period.mul_f64(DEADLINE_AFTER_SYNC0))
    }

    fn state_of(&self, axis: usize) -> Cia402State {
        Cia402State::from_statusword(self.decoded[axis].statusword)
    }

    /// The drives' states reduced for the loop, and the fault code of the first faulted axis.
    fn reduce(&self) -> (DriveState, u16) {
        for axis in 0..3 {
            // While a reset runs, the fault it resets is not a new one.
            let resetting = matches!(self.request, Request::Reset(_));
            if self.state_of(axis).is_fault() && !resetting {
                // A fault with no code still needs one to show: CiA 301's "generic error".
                let code = self.decoded[axis].error_code;
                return (DriveState::Fault, if code == 0 { 0x1000 } else { code });
            }
            // Enabled in another mode than cyclic synchronous torque, the drive would take the
            // target torque for something else (or ignore it): a fault, never torque.
            if self.state_of(axis) == Cia402State::OperationEnabled
                && self.exchanges_since_request >= 2
                && self.decoded[axis].mode_display != MODE_CST
            {
                return (DriveState::Fault, WRONG_MODE_CODE);
            }
        }
        // Two: a drive's statusword may show its state a cycle after the controlword.
        let all_enabled = self.exchanges_since_request >= 2
            && (0..3).all(|a| self.state_of(a) == Cia402State::OperationEnabled);
        match self.request {
            Request::Enable if all_enabled => (DriveState::Enabled, 0),
            Request::Enable => (DriveState::Enabling, 0),
            Request::Reset(_) if self.enable_after_reset => (DriveState::Enabling, 0),
            _ => (DriveState::Disabled, 0),
        }
    }
}

/// How long a reset is watched before it is reported cleared [s]: drives re-check their power
/// stage and encoder after a fault reset and may fault again about half a second later when
/// the cause is still there.
pub const RESET_SETTLE_S: f64 = 1.0;

/// Cyclic synchronous torque (0x6060/0x6061 = 10).
pub const MODE_CST: i8 = 10;

/// The fault code Trident reports for an enabled axis whose mode display (0x6061) is not
/// cyclic synchronous torque: CiA 301's "parameter error" (0x6320), the drive's setting of its
/// mode being what is wrong.
pub const WRONG_MODE_CODE: u16 = 0x6320;

impl EthercatDrive {
    /// Take the bus back from the keep-alive thread (once, at the loop's first call of any
    /// kind — a command can come before the first read —; at most a period's wait).
    fn resume(&mut self) {
        if let Some(held) = self.held.take()
            && let Some((bus, inputs)) = held.finish()
        {
            self.bus = Some(bus);
            self.inputs = inputs;
        }
    }
}

impl Drive for EthercatDrive {
    fn start(&mut self) -> Result<DriveInfo, DriveStartError> {
        let attempts = self.config.startup_attempts.max(1);
        let mut last = None;
        for attempt in 1..=attempts {
            match Bus::start(
                &self.config,
                self.period_s,
                self.torque_limit_nm,
                &self.realtime,
            ) {
                Ok(bus) => {
                    self.predictor.clear();
                    self.dc_minus_loop_ns = None;
                    for (i, a) in bus.axes.iter().enumerate() {
                        self.joints[i] = a.joint;
                        self.positions[i] = a.position;
                        self.monitor.set_joint(a.position, a.joint);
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
                    self.anchor = None;
                    if self.bus.as_ref().is_some_and(|b| b.distributed_clocks) {
                        self.anchor = self.find_anchor();
                        if self.anchor.is_some() {
                            details.push(format!(
                                "loop deadlines {:.0} µs after SYNC0",
                                DEADLINE_AFTER_SYNC0 * self.period_s * 1e6
                            ));
                        }
                        self.predictor.clear();
                        self.dc_minus_loop_ns = None;
                    }
                    // The phases above were off the loop's grid: learn the target from its own.
                    self.phase_lock.clear();
                    self.deadline_shift_ns = 0;
                    let mut resolution = [0.0; 3];
                    if let Some(bus) = &self.bus {
                        for a in &bus.axes {
                            resolution[a.joint] = a.scaling.rad_per_count().abs();
                        }
                    }
                    // Kept exchanging until the loop's first cycle takes the bus.
                    if let Some(bus) = self.bus.take() {
                        let period = Duration::from_secs_f64(self.period_s);
                        match KeepAlive::start(bus, self.outputs, period) {
                            Ok(held) => self.held = Some(held),
                            Err(e) => {
                                return Err(Self::start_error(BusError::Bus {
                                    what: "the keep-alive thread".into(),
                                    reason: e.to_string(),
                                }));
                            }
                        }
                    }
                    return Ok(DriveInfo {
                        name: format!(
                            "EtherCAT: three CiA 402 drives on {}",
                            self.config.interface.as_deref().unwrap_or("?")
                        ),
                        torque_limit_nm: limit,
                        rate_feedback: self.config.use_velocity_actual,
                        kind: "ethercat",
                        reset_settle_s: RESET_SETTLE_S,
                        joint_rad_per_count: Some(resolution),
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
        self.resume();
        if self.bus.is_none() {
            return Err(DriveError::NotStarted);
        }
        if self.fresh {
            self.fresh = false;
            self.timestamp_ns = time.now_ns;
        }
        let bus = self.bus.as_ref().expect("checked above");
        // Feedback age: from when the drives latched it to this cycle's deadline, the time the
        // reference is taken at (about a period in steady state, more after a missed deadline
        // or a lost frame), bounded so that a dead bus is not extrapolated far.
        self.cycle_clock = (time.now_ns, Instant::now());
        let max_age_ns = (3.0 * self.period_s * 1e9) as u64;
        let mut angles = Vector3::zeros();
        let mut rates = Vector3::zeros();
        let mut torque = Vector3::zeros();
        for axis in 0..3 {
            let i = &self.decoded[axis];
            let s = &bus.axes[axis].scaling;
            let joint = self.joints[axis];
            let ahead = if self.config.extrapolate_feedback {
                self.predictor
                    .ahead_counts(axis, time.deadline_ns, max_age_ns)
            } else {
                0.0
            };
            let counts = self.unwrapped[axis].update(i.position);
            angles[joint] = s.angle_rad_of(counts) + s.rad_per_count() * ahead;
            rates[joint] = s.rate_rad_s(i.velocity);
            torque[joint] = s.torque_nm(i.torque);
            self.monitor.publish_axis(
                self.positions[axis],
                i.statusword,
                i.error_code,
                torque[joint],
            );
        }
        let (state, fault_code) = self.reduce();
        if state == DriveState::Enabling {
            for axis in 0..3 {
                self.monitor
                    .publish_enabling(self.positions[axis], self.decoded[axis].statusword);
            }
        }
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
        self.resume();
        let Some(bus) = self.bus.as_ref() else {
            return Err(DriveError::NotStarted);
        };
        if let Request::Reset(n) = self.request {
            // Two: a drive's statusword may show its state a cycle after the controlword.
            let done =
                self.exchanges_since_request >= 2 && (0..3).all(|a| !self.state_of(a).is_fault());
            self.request = match (done || n == 0, self.enable_after_reset) {
                (false, _) => Request::Reset(n - 1),
                (true, true) => Request::Enable,
                (true, false) => Request::Off,
            };
            self.enable_watch.restart();
            if !matches!(self.request, Request::Reset(_)) {
                self.enable_after_reset = false;
            }
        }
        let (state, _) = self.reduce();
        for axis in 0..3 {
            let ax_state = self.state_of(axis);
            let dropped_out =
                self.request == Request::Enable && self.enable_watch.dropped_out(axis, ax_state);
            let cw = if dropped_out {
                controlword::DISABLE_VOLTAGE
            } else {
                controlword_for(
                    self.request,
                    ax_state,
                    self.sent_controlword[axis],
                    self.config.torque_off,
                )
            };
            self.sent_controlword[axis] = cw;
            let joint = self.joints[axis];
            let target = if state == DriveState::Enabled && self.request == Request::Enable {
                let t = torque_nm[joint].clamp(-self.torque_limit_nm, self.torque_limit_nm);
                bus.axes[axis].scaling.target_torque(t)
            } else {
                0
            };
            self.targets[self.positions[axis]] = target;
            Outputs {
                controlword: cw,
                target_torque: target,
                mode: MODE_CST,
            }
            .pack(&mut self.outputs[self.positions[axis]]);
        }
        let counters = &self.monitor.bus;
        let started = Instant::now();
        let sent_ns =
            self.cycle_clock.0 + started.duration_since(self.cycle_clock.1).as_nanos() as u64;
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
                if bus.distributed_clocks {
                    self.deadline_shift_ns = self.phase_lock.update(x.dc_cycle_offset_ns);
                }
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
                let mut frozen = None;
                for axis in 0..3 {
                    let p = self.positions[axis];
                    let enabled = self.state_of(axis) == Cia402State::OperationEnabled;
                    if self
                        .frozen
                        .update(p, &self.inputs[p], self.targets[p], enabled)
                    {
                        frozen = Some(p);
                    }
                    if let Some(i) = Inputs::unpack(&self.inputs[p]) {
                        self.decoded[axis] = i;
                    }
                }
                if let Some(p) = frozen {
                    // Not feedback: the robot may be moving whatever these inputs say.
                    self.monitor.publish_frozen(p);
                    return Err(DriveError::Communication);
                }
                // Drives on distributed clocks latch at SYNC0, the frame's cycle offset ago, a
                // pulse time on the DC clock (exact, where the frame's own timing jitters);
                // free-running ones as the frame passes.
                let latched_ns = match x.dc_system_time_ns {
                    Some(dc) => {
                        let seen = dc as i64 - sent_ns as i64;
                        let offset = match self.dc_minus_loop_ns {
                            Some(o) => (o + DC_OFFSET_CREEP_NS).min(seen),
                            None => seen,
                        };
                        self.dc_minus_loop_ns = Some(offset);
                        (dc.saturating_sub(x.dc_cycle_offset_ns) as i64 - offset).max(0) as u64
                    }
                    None => sent_ns,
                };
                self.predictor
                    .latch(latched_ns, [0, 1, 2].map(|a| self.decoded[a].position));
                self.exchanges_since_request = self.exchanges_since_request.saturating_add(1);
                self.fresh = true;
                Ok(())
            }
            Err(ethercrab::error::Error::WorkingCounter { .. }) => {
                counters
                    .working_counter_errors
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                Err(DriveError::Communication)
            }
            Err(_) => {
                counters
                    .lost_frames
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                Err(DriveError::Timeout)
            }
        }
    }

    fn enable(&mut self) -> Result<(), DriveError> {
        self.resume();
        if self.bus.is_none() {
            return Err(DriveError::NotStarted);
        }
        if let (DriveState::Fault, code) = self.reduce() {
            return Err(DriveError::Fault { code });
        }
        if matches!(self.request, Request::Reset(_)) {
            // The reset's edges first; the enable follows it.
            self.enable_after_reset = true;
            return Ok(());
        }
        if self.request != Request::Enable {
            self.request = Request::Enable;
            self.exchanges_since_request = 0;
            self.enable_watch.restart();
        }
        Ok(())
    }

    fn disable(&mut self) -> Result<(), DriveError> {
        self.resume();
        if self.request != Request::Off {
            self.request = Request::Off;
            self.exchanges_since_request = 0;
        }
        self.enable_watch.restart();
        self.enable_after_reset = false;
        if self.bus.is_none() {
            return Err(DriveError::NotStarted);
        }
        Ok(())
    }

    fn reset_fault(&mut self) -> Result<(), DriveError> {
        self.resume();
        let Some(bus) = self.bus.as_ref() else {
            return Err(DriveError::NotStarted);
        };
        // A request, not the cyclic exchange: a few register frames where a drive left OP.
        bus.recover_op().map_err(|_| DriveError::Communication)?;
        self.request = Request::Reset((RESET_TIMEOUT_S / self.period_s).ceil() as u16);
        self.monitor.clear_frozen();
        self.exchanges_since_request = 0;
        Ok(())
    }

    fn stop(&mut self) {
        self.resume();
        if let Some(mut bus) = self.bus.take() {
            // Torque off on every axis before the bus goes down.
            self.request = Request::Off;
            for out in &mut self.outputs {
                Outputs {
                    controlword: controlword::DISABLE_VOLTAGE,
                    target_torque: 0,
                    mode: MODE_CST,
                }
                .pack(out);
            }
            let _ = bus.exchange(&self.outputs, &mut self.inputs);
            bus.stop();
        }
    }

    fn deadline_anchor(&self) -> Option<Instant> {
        self.anchor
    }

    /// The phase lock's correction of the next deadline ([`PhaseLock`]), once.
    fn deadline_shift_ns(&mut self) -> i64 {
        std::mem::take(&mut self.deadline_shift_ns)
    }

    fn monitor(&self) -> Arc<DriveMonitor> {
        self.monitor.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_monitor_says_when_inputs_count_as_frozen() {
        let drive = EthercatDrive::new(DriveConfig::default(), 0.002, 30.0);
        assert_eq!(drive.monitor().frozen_cycles(), FROZEN_CYCLES);
    }

    /// An axis that left "operation enabled" by itself (safe torque off, a quick-stop input)
    /// was walked back to enabled while the enable request stood; now it stays out until a new
    /// request, and the others are unaffected.
    #[test]
    fn regression_an_axis_that_dropped_out_was_walked_back_to_enabled() {
        use Cia402State::*;
        let mut watch = EnableWatch::default();
        // A stale "operation enabled" read just after a disable is not reaching it.
        assert!(!watch.dropped_out(0, OperationEnabled));
        // Walking up is not dropping out.
        for state in [SwitchOnDisabled, ReadyToSwitchOn, SwitchedOn] {
            assert!(!watch.dropped_out(0, state));
        }
        assert!(!watch.dropped_out(0, OperationEnabled));
        assert!(!watch.dropped_out(1, SwitchedOn));
        // Axis 0 loses "operation enabled" on its own: it stays out, whatever it shows next.
        assert!(watch.dropped_out(0, SwitchOnDisabled));
        assert!(watch.dropped_out(0, ReadyToSwitchOn));
        assert!(watch.dropped_out(0, OperationEnabled));
        assert!(!watch.dropped_out(1, OperationEnabled));
        // A new request starts afresh.
        watch.restart();
        assert!(!watch.dropped_out(0, SwitchOnDisabled));
    }

    #[test]
    fn controlwords_walk_the_state_machine_and_reset_on_an_edge() {
        use Cia402State::*;
        let dv = TorqueOff::DisableVoltage;
        assert_eq!(
            controlword_for(Request::Enable, SwitchOnDisabled, 0, dv),
            0x06
        );
        assert_eq!(
            controlword_for(Request::Enable, ReadyToSwitchOn, 0, dv),
            0x07
        );
        assert_eq!(controlword_for(Request::Enable, SwitchedOn, 0, dv), 0x0F);
        assert_eq!(controlword_for(Request::Enable, Fault, 0, dv), 0x00);
        assert_eq!(controlword_for(Request::Off, OperationEnabled, 0, dv), 0x00);
        assert_eq!(
            controlword_for(Request::Off, OperationEnabled, 0, TorqueOff::QuickStop),
            0x02
        );
        // In fault: low, then the rising edge, then low again for the next edge.
        let mut previous = 0x80;
        let words: Vec<u16> = (0..4)
            .map(|_| {
                previous = controlword_for(Request::Reset(9), Fault, previous, dv);
                previous
            })
            .collect();
        assert_eq!(words, vec![0x00, 0x80, 0x00, 0x80]);
        // Still braking: no edge yet (it would be lost).
        assert_eq!(
            controlword_for(Request::Reset(9), FaultReactionActive, 0, dv),
            0x00
        );
        assert_eq!(
            controlword_for(Request::Reset(9), SwitchOnDisabled, 0, dv),
            0x00
        );
    }
}
