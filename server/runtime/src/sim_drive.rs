//! The simulated robot behind the [`Drive`] trait, with fault injection for tests.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU32, AtomicU64, Ordering};

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};
use trident_control::RobotDescription;
use trident_control::plant::{Plant, PlantConfig, PlantError};

use super::cia402::Cia402State;
use super::clock::VirtualClock;
use super::drive::{
    CycleTime, Drive, DriveError, DriveFeedback, DriveInfo, DriveStartError, DriveState,
};
use super::drive_monitor::DriveMonitor;
use super::ring::{Record, RingReader, RingWriter, broadcast_ring};
use super::words;

/// Fault code the simulated drive reports when its plant cannot continue (the mechanism left
/// its reachable workspace or the state became non-finite).
pub const SIM_PLANT_FAILURE: u16 = 0xFF01;

/// Fault code the simulated drive reports when its process-data watchdog expires: no torque
/// command for longer than [`SimDriveConfig::watchdog_periods`] (CiA 301 "life guard or
/// heartbeat error").
pub const SIM_WATCHDOG: u16 = 0x8130;

/// The simulated drive's default watchdog [loop periods]: 250 ms at the default 2 ms period.
/// The host's stalls, not a drive, end the loop's writes here: on a shared 2-core VM under
/// ordinary load they reach about 100 ms, and three periods (a real drive's setting) faulted
/// the simulated robot during the README's First steps. 250 ms rides out 2.5 times the largest
/// such stall and still takes torque off a loop that hung for a quarter of a second.
/// [`SimDriveConfig::STRICT`] is a real drive's.
pub const DEFAULT_WATCHDOG_PERIODS: u32 = 125;

/// How the simulated drive behaves where a real one would be configured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimDriveConfig {
    /// The drive's process-data watchdog [loop periods]: the last torque applies for at most
    /// this long after the last write, then the drive faults ([`SIM_WATCHDOG`]) with torque
    /// off, as a CiA 402 drive's sync-manager watchdog does when frames stop. 0 turns it off
    /// (the held torque then applies however long the loop stalls).
    pub watchdog_periods: u32,
}

impl Default for SimDriveConfig {
    fn default() -> Self {
        Self {
            watchdog_periods: DEFAULT_WATCHDOG_PERIODS,
        }
    }
}

impl SimDriveConfig {
    /// Strict like a real drive's watchdog: three periods (one late write must not trip it).
    pub const STRICT: Self = Self {
        watchdog_periods: 3,
    };

    /// The watchdog in time for a loop of period `period_s` [s]; `None` when off.
    fn watchdog_s(self, period_s: f64) -> Option<f64> {
        (self.watchdog_periods > 0).then(|| period_s * f64::from(self.watchdog_periods))
    }
}

/// Damping of a clamped joint's brake [N·m·s/rad]: 0.1 rad/s already needs more than the
/// actuator limit, so the joint is blocked for practical purposes.
pub const CLAMP_DAMPING_NM_S_PER_RAD: f64 = 500.0;

/// Faults to inject into a running [`SimDrive`], from any thread (all atomics).
#[derive(Debug, Default)]
pub struct FaultInjector {
    stale_feedback: AtomicBool,
    frozen_encoder: AtomicBool,
    nan_feedback: AtomicBool,
    drive_fault: AtomicU32,
    stall_write_ns: AtomicU64,
    clamped_joint: AtomicU8,
    force_x_bits: AtomicU64,
    force_y_bits: AtomicU64,
    failed_writes: AtomicU32,
    failed_reads: AtomicU32,
    refuse_requests: AtomicBool,
    panic_in_read: AtomicBool,
}

impl FaultInjector {
    /// Feedback stops updating: the same angles and the same timestamp every cycle.
    pub fn set_stale_feedback(&self, on: bool) {
        self.stale_feedback.store(on, Ordering::Release);
    }
    /// The encoders stop changing while the timestamp still advances (a broken encoder).
    pub fn set_frozen_encoder(&self, on: bool) {
        self.frozen_encoder.store(on, Ordering::Release);
    }
    /// The next read panics on the loop thread (a bug in the loop, for the tests of what a
    /// dying loop does: torque off, reported, the server exits).
    pub fn inject_panic(&self) {
        self.panic_in_read.store(true, Ordering::Release);
    }
    /// The first encoder reads NaN.
    pub fn set_nan_feedback(&self, on: bool) {
        self.nan_feedback.store(on, Ordering::Release);
    }
    /// The drive faults with `code` (non-zero) at its next read and stays faulted until reset.
    pub fn trigger_drive_fault(&self, code: u16) {
        self.drive_fault
            .store(code.max(1) as u32, Ordering::Release);
    }
    /// Every write blocks for `stall_s` (0 to stop) [s].
    pub fn set_stalled_write(&self, stall_s: f64) {
        self.stall_write_ns
            .store((stall_s.max(0.0) * 1e9) as u64, Ordering::Release);
    }
    /// Block active joint `joint` (0-based), or free all with `None`.
    pub fn set_clamped_joint(&self, joint: Option<usize>) {
        self.clamped_joint
            .store(joint.map_or(0, |j| (j.min(2) + 1) as u8), Ordering::Release);
    }
    /// An external force on the end-effector [N].
    pub fn set_external_force(&self, force_n: Vector2<f64>) {
        self.force_x_bits
            .store(force_n.x.to_bits(), Ordering::Release);
        self.force_y_bits
            .store(force_n.y.to_bits(), Ordering::Release);
    }
    /// The next `n` writes fail with [`DriveError::Communication`] (the torque is not applied).
    pub fn fail_writes(&self, n: u32) {
        self.failed_writes.store(n, Ordering::Release);
    }
    /// The next `n` reads fail with [`DriveError::Communication`].
    pub fn fail_reads(&self, n: u32) {
        self.failed_reads.store(n, Ordering::Release);
    }
    /// Enable, disable and reset requests fail with [`DriveError::Refused`] while on.
    pub fn set_refuse_requests(&self, on: bool) {
        self.refuse_requests.store(on, Ordering::Release);
    }
    /// Remove every injected fault (a latched drive fault still needs a reset).
    pub fn clear(&self) {
        self.set_stale_feedback(false);
        self.set_frozen_encoder(false);
        self.set_nan_feedback(false);
        self.set_stalled_write(0.0);
        self.set_clamped_joint(None);
        self.set_external_force(Vector2::zeros());
        self.fail_writes(0);
        self.fail_reads(0);
        self.set_refuse_requests(false);
    }
    /// Take one injected failure from `counter`, if any is left.
    fn take(counter: &AtomicU32) -> bool {
        counter
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| n.checked_sub(1))
            .is_ok()
    }
    fn refused(&self) -> Result<(), DriveError> {
        if self.refuse_requests.load(Ordering::Acquire) {
            Err(DriveError::Refused { code: 0 })
        } else {
            Ok(())
        }
    }
    fn external_force(&self) -> Vector2<f64> {
        Vector2::new(
            f64::from_bits(self.force_x_bits.load(Ordering::Acquire)),
            f64::from_bits(self.force_y_bits.load(Ordering::Acquire)),
        )
    }
}

/// The simulated drive's whole state between two cycles: the plant (its motion, delay line,
/// noise generator) and the drive's own (power state, held torque, watchdog). What a what-if
/// starts from ([`SimDrive::resume`]); published every cycle when asked
/// ([`SimDrive::publish_states`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SimState {
    /// The loop cycle this is the state before (the number of periods stepped between cycles).
    pub before_cycle: u64,
    plant: Plant,
    state: DriveState,
    fault_code: u16,
    command_nm: Vector3<f64>,
    last: DriveFeedback,
    frozen_angles: Option<Vector3<f64>>,
    stepped_ahead_s: f64,
    plant_failed: bool,
    since_write_s: f64,
}

/// Words a [`SimState`] takes at most in its ring.
pub const SIM_STATE_WORDS: usize = 320;

/// A [`SimState`] in the word format ([`crate::words`]), as its ring carries it.
#[derive(Debug, Clone, Copy)]
pub struct SimStateRecord {
    words: [u64; SIM_STATE_WORDS],
}

impl Default for SimStateRecord {
    fn default() -> Self {
        Self {
            words: [0; SIM_STATE_WORDS],
        }
    }
}

impl SimStateRecord {
    /// The cycle the state it holds precedes (its first word), without decoding it.
    pub fn before_cycle(&self) -> u64 {
        self.words[0]
    }

    /// The state it holds; `None` for an empty record.
    pub fn state(&self) -> Option<SimState> {
        words::from_words(&self.words).ok().map(|(s, _)| s)
    }
}

impl Record for SimStateRecord {
    const WORDS: usize = SIM_STATE_WORDS;
    fn encode(&self, out: &mut [u64]) {
        out.copy_from_slice(&self.words);
    }
    fn decode(from: &[u64]) -> Self {
        let mut r = Self::default();
        r.words.copy_from_slice(from);
        r
    }
}

/// The plant of the control core as a drive, stepped in the loop thread: after each cycle
/// ([`Drive::between_cycles`], outside the cycle's compute time) it moves on one period under
/// the torque just written; a `read` that finds more scheduled time gone (missed deadlines)
/// steps the rest, then reads the encoders.
pub struct SimDrive {
    plant: Plant,
    torque_limit_nm: f64,
    rate_feedback: bool,
    /// The plant's encoder counts per joint revolution (0: exact).
    counts_per_rev: u64,
    faults: Arc<FaultInjector>,
    state: DriveState,
    fault_code: u16,
    command_nm: Vector3<f64>,
    last: DriveFeedback,
    frozen_angles: Option<Vector3<f64>>,
    started: bool,
    virtual_time: Option<VirtualClock>,
    monitor: Arc<DriveMonitor>,
    /// Plant time already stepped towards the next read [s].
    stepped_ahead_s: f64,
    /// Where the plant is put back when a reset clears a plant failure [m].
    home_m: Vector2<f64>,
    /// The plant could not go on (left the workspace, non-finite state).
    plant_failed: bool,
    /// The loop's period [s].
    period_s: f64,
    /// The process-data watchdog [s]; `None` when off.
    watchdog_s: Option<f64>,
    /// The same [loop periods], for the fault's explanation.
    watchdog_periods: u32,
    /// Plant time since the last write that reached the drive [s].
    since_write_s: f64,
    /// Where each cycle's state goes, when asked for.
    states: Option<Box<StatePublisher>>,
}

/// The ring of [`SimState`]s and the record being filled.
struct StatePublisher {
    ring: RingWriter<SimStateRecord>,
    record: SimStateRecord,
    cycles: u64,
}

impl SimDrive {
    /// The robot of `robot` with differences `plant`, at rest at the robot's home position.
    pub fn new(
        robot: &RobotDescription,
        plant: &PlantConfig,
        period_s: f64,
    ) -> Result<Self, PlantError> {
        let home = Vector2::from(robot.home_m);
        let plant_model = Plant::new(robot, plant, period_s, home)?;
        Ok(Self {
            plant: plant_model,
            torque_limit_nm: plant
                .actuation
                .torque_limit_nm
                .unwrap_or(robot.limits.torque_nm),
            rate_feedback: plant.encoder.joint_rate_feedback,
            counts_per_rev: plant.encoder.counts_per_rev,
            faults: Arc::default(),
            state: DriveState::Disabled,
            fault_code: 0,
            command_nm: Vector3::zeros(),
            last: DriveFeedback::default(),
            frozen_angles: None,
            started: false,
            virtual_time: None,
            monitor: Arc::new(DriveMonitor::new(false)),
            stepped_ahead_s: 0.0,
            home_m: home,
            plant_failed: false,
            period_s,
            watchdog_s: SimDriveConfig::default().watchdog_s(period_s),
            watchdog_periods: SimDriveConfig::default().watchdog_periods,
            since_write_s: 0.0,
            states: None,
        })
    }

    /// Publish the drive's state before every cycle into a ring of `capacity`; its reader
    /// (made before the first cycle, so it sees them all).
    pub fn publish_states(&mut self, capacity: usize) -> RingReader<SimStateRecord> {
        let (ring, reader) = broadcast_ring(capacity);
        self.states = Some(Box::new(StatePublisher {
            ring,
            record: SimStateRecord::default(),
            cycles: 0,
        }));
        reader
    }

    /// The state before the next cycle.
    pub fn state(&self, before_cycle: u64) -> SimState {
        SimState {
            before_cycle,
            plant: self.plant.clone(),
            state: self.state,
            fault_code: self.fault_code,
            command_nm: self.command_nm,
            last: self.last,
            frozen_angles: self.frozen_angles,
            stepped_ahead_s: self.stepped_ahead_s,
            plant_failed: self.plant_failed,
            since_write_s: self.since_write_s,
        }
    }

    /// Into the ring, if there is one (allocates nothing: the state is plain data and its
    /// words go into the record kept for it).
    fn publish_state(&mut self) {
        let state = self.state(self.states.as_ref().map_or(0, |p| p.cycles));
        if let Some(p) = &mut self.states {
            if words::to_words(&state, &mut p.record.words).is_ok() {
                p.ring.push(&p.record);
            }
            p.cycles += 1;
        }
    }

    /// The drive of `robot` and `plant` (as [`new`](Self::new)) in a recorded `state`, started:
    /// a what-if goes on from where the run began.
    pub fn resume(
        robot: &RobotDescription,
        plant: &PlantConfig,
        period_s: f64,
        state: SimState,
    ) -> Result<Self, PlantError> {
        let mut drive = Self::new(robot, plant, period_s)?;
        drive.plant = state.plant;
        drive.state = state.state;
        drive.fault_code = state.fault_code;
        drive.command_nm = state.command_nm;
        drive.last = state.last;
        drive.frozen_angles = state.frozen_angles;
        drive.stepped_ahead_s = state.stepped_ahead_s;
        drive.plant_failed = state.plant_failed;
        drive.since_write_s = state.since_write_s;
        drive.started = true;
        Ok(drive)
    }

    /// The drive of `robot` and `plant`, started, enabled and holding `torque_nm`, its
    /// end-effector at `position_m` moving at `velocity_m_s`: a what-if on another plant than
    /// the run's (or a drive run's) starts where the run's estimate was.
    pub fn resume_at(
        robot: &RobotDescription,
        plant: &PlantConfig,
        period_s: f64,
        position_m: Vector2<f64>,
        velocity_m_s: Vector2<f64>,
        enabled: bool,
    ) -> Result<Self, PlantError> {
        let mut drive = Self::new(robot, plant, period_s)?;
        drive.plant.place_at_rest(position_m)?;
        drive.plant.set_velocity(velocity_m_s);
        drive.state = if enabled {
            DriveState::Enabled
        } else {
            DriveState::Disabled
        };
        drive.started = true;
        Ok(drive)
    }

    /// The drive's own settings (its watchdog).
    pub fn with_config(mut self, config: SimDriveConfig) -> Self {
        self.watchdog_s = config.watchdog_s(self.period_s);
        self.watchdog_periods = config.watchdog_periods;
        self
    }

    /// Let a stalled write pass on this virtual clock instead of sleeping.
    pub fn with_virtual_time(mut self, clock: VirtualClock) -> Self {
        self.virtual_time = Some(clock);
        self
    }

    /// The fault injector (share it with tests or the API).
    pub fn faults(&self) -> Arc<FaultInjector> {
        self.faults.clone()
    }

    /// The plant (true state, for tests).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The three axes as CiA 402 drives would show them (one power state for all).
    fn publish(&self) {
        let state = match self.state {
            DriveState::Disabled => Cia402State::SwitchOnDisabled,
            DriveState::Enabling => Cia402State::SwitchedOn,
            DriveState::Enabled => Cia402State::OperationEnabled,
            DriveState::Fault => Cia402State::Fault,
        };
        let statusword = match state {
            Cia402State::SwitchOnDisabled => 0x0240,
            Cia402State::SwitchedOn => 0x0233,
            Cia402State::OperationEnabled => 0x0237,
            _ => 0x0208,
        };
        let torque = self.plant.applied_torque_nm();
        for axis in 0..3 {
            self.monitor
                .publish_axis(axis, statusword, self.fault_code, torque[axis]);
        }
    }

    /// Move the plant on by `dt_s` under the torque held now (none unless enabled), with the
    /// injected brake and external force.
    fn step(&mut self, dt_s: f64) {
        let faults = &self.faults;
        let clamp = faults.clamped_joint.load(Ordering::Acquire);
        self.plant.set_joint_brake(
            (clamp > 0).then(|| ((clamp - 1) as usize, CLAMP_DAMPING_NM_S_PER_RAD)),
        );
        self.plant.set_external_force(faults.external_force());
        let mut dt_s = dt_s;
        if self.state == DriveState::Enabled
            && let Some(watchdog_s) = self.watchdog_s
            && self.since_write_s + dt_s > watchdog_s
        {
            // Process data stopped coming: the held torque applies up to the watchdog, then
            // the drive faults and takes it off, whatever the loop does later. How long the
            // loop was silent goes to the monitor, for the fault's explanation (a host stall).
            self.monitor.publish_sim_watchdog(
                self.since_write_s + dt_s,
                watchdog_s,
                self.watchdog_periods,
            );
            let held_s = (watchdog_s - self.since_write_s).max(0.0);
            if held_s > 0.0 && self.plant.step_for(&self.command_nm, held_s).is_err() {
                self.fail(SIM_PLANT_FAILURE);
                return;
            }
            self.since_write_s += held_s;
            dt_s -= held_s;
            self.fail(SIM_WATCHDOG);
        }
        self.since_write_s += dt_s;
        let torque = if self.state == DriveState::Enabled {
            self.command_nm
        } else {
            Vector3::zeros()
        };
        if self.plant.step_for(&torque, dt_s).is_err() {
            self.fail(SIM_PLANT_FAILURE);
        }
    }

    fn fail(&mut self, code: u16) {
        self.plant_failed |= code == SIM_PLANT_FAILURE;
        self.state = DriveState::Fault;
        self.fault_code = code;
        self.command_nm = Vector3::zeros();
        self.plant.cut_torque();
    }
}

impl Drive for SimDrive {
    fn start(&mut self) -> Result<DriveInfo, DriveStartError> {
        self.started = true;
        if self.states.is_some() {
            // The state before cycle 0.
            self.publish_state();
        }
        Ok(DriveInfo {
            reset_settle_s: 0.0,
            joint_rad_per_count: (self.counts_per_rev > 0)
                .then(|| [std::f64::consts::TAU / self.counts_per_rev as f64; 3]),
            name: "simulated robot".into(),
            torque_limit_nm: self.torque_limit_nm,
            rate_feedback: self.rate_feedback,
            kind: "sim",
            details: vec!["the control core's plant, stepped in the loop thread".into()],
        })
    }

    fn read(&mut self, time: &CycleTime, feedback: &mut DriveFeedback) -> Result<(), DriveError> {
        if !self.started {
            return Err(DriveError::NotStarted);
        }
        let faults = self.faults.clone();
        if faults.panic_in_read.swap(false, Ordering::AcqRel) {
            panic!("injected panic in the simulated drive's read");
        }
        if FaultInjector::take(&faults.failed_reads) {
            return Err(DriveError::Communication);
        }
        let injected = faults.drive_fault.swap(0, Ordering::AcqRel);
        if injected != 0 {
            self.fail(injected as u16);
        }
        // Scheduled time the step between cycles did not cover (missed deadlines, or a first
        // cycle after none); sub-nanosecond leftovers are rounding.
        let rest_s = time.dt_s - std::mem::take(&mut self.stepped_ahead_s);
        if rest_s > 1e-9 {
            self.step(rest_s);
        }
        if self.state == DriveState::Enabling {
            // CiA 402 takes a few controlword steps; one cycle stands for them here.
            self.state = DriveState::Enabled;
            self.since_write_s = 0.0;
        }
        if faults.stale_feedback.load(Ordering::Acquire) && self.last.timestamp_ns > 0 {
            *feedback = self.last;
            return Ok(());
        }
        let reading = match self.plant.read() {
            Ok(r) => r,
            Err(_) => {
                self.fail(SIM_PLANT_FAILURE);
                *feedback = DriveFeedback {
                    timestamp_ns: time.now_ns,
                    state: self.state,
                    fault_code: self.fault_code,
                    ..self.last
                };
                return Ok(());
            }
        };
        let mut angles = reading.angles_rad;
        if faults.frozen_encoder.load(Ordering::Acquire) {
            angles = *self.frozen_angles.get_or_insert(angles);
        } else {
            self.frozen_angles = None;
        }
        if faults.nan_feedback.load(Ordering::Acquire) {
            angles[0] = f64::NAN;
        }
        *feedback = DriveFeedback {
            timestamp_ns: time.now_ns,
            angles_rad: angles,
            rates_rad_s: reading.rates_rad_s,
            torque_actual_nm: self.plant.applied_torque_nm(),
            state: self.state,
            fault_code: self.fault_code,
        };
        self.last = *feedback;
        self.publish();
        Ok(())
    }

    fn write(&mut self, torque_nm: &Vector3<f64>) -> Result<(), DriveError> {
        if !self.started {
            return Err(DriveError::NotStarted);
        }
        let stall_ns = self.faults.stall_write_ns.load(Ordering::Acquire);
        if stall_ns > 0 {
            match &self.virtual_time {
                Some(clock) => clock.advance_ns(stall_ns),
                None => std::thread::sleep(std::time::Duration::from_nanos(stall_ns)),
            }
        }
        if FaultInjector::take(&self.faults.failed_writes) {
            // A lost frame: the drive keeps its previous command until its own watchdog.
            return Err(DriveError::Communication);
        }
        self.since_write_s = 0.0;
        if self.state == DriveState::Enabled {
            self.command_nm = *torque_nm;
        }
        Ok(())
    }

    fn between_cycles(&mut self, period_s: f64) {
        if self.started && period_s > 0.0 {
            self.step(period_s);
            self.stepped_ahead_s = period_s;
        }
        if self.states.is_some() {
            self.publish_state();
        }
    }

    fn enable(&mut self) -> Result<(), DriveError> {
        self.faults.refused()?;
        match self.state {
            DriveState::Disabled => self.state = DriveState::Enabling,
            DriveState::Fault => {
                return Err(DriveError::Fault {
                    code: self.fault_code,
                });
            }
            DriveState::Enabling | DriveState::Enabled => {}
        }
        Ok(())
    }

    fn disable(&mut self) -> Result<(), DriveError> {
        // Torque off always happens on the simulated power stage; a refusal is still reported.
        if self.state != DriveState::Fault {
            self.state = DriveState::Disabled;
        }
        self.command_nm = Vector3::zeros();
        self.faults.refused()
    }

    fn reset_fault(&mut self) -> Result<(), DriveError> {
        self.faults.refused()?;
        if self.state == DriveState::Fault {
            // A plant that ran off cannot go on: clearing the code alone let the next read
            // fault again, so the reset answered ok while the mode stayed in fault. The
            // simulator's way of removing the cause: the arm back at home, at rest.
            if self.plant_failed {
                self.plant
                    .place_at_rest(self.home_m)
                    .map_err(|_| DriveError::Refused {
                        code: SIM_PLANT_FAILURE,
                    })?;
                self.frozen_angles = None;
                self.last = DriveFeedback::default();
                self.plant_failed = false;
            }
            self.state = DriveState::Disabled;
            self.fault_code = 0;
            self.monitor.clear_sim_watchdog();
        }
        Ok(())
    }

    fn monitor(&self) -> Arc<DriveMonitor> {
        self.monitor.clone()
    }

    fn stop(&mut self) {
        self.state = if self.state == DriveState::Fault {
            DriveState::Fault
        } else {
            DriveState::Disabled
        };
        self.command_nm = Vector3::zeros();
        self.started = false;
    }
}
