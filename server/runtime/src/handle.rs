//! [`RuntimeHandle`]: the rest of the system's side of the loop. It validates on the caller's
//! side (trajectories with their approach move, gains), sends commands through the lock-free
//! queue, waits for answers, and reads samples, events and statistics.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use crossbeam_queue::ArrayQueue;
use nalgebra::Vector2;
use trident_control::kinematics::Mechanism;
use trident_control::trajectory::{LinePath, PathLimits, PathSummary, Trajectory, validate};
use trident_control::{Controller, ControllerConfig, RobotModel};

use crate::command::{
    Answer, AnswerSlot, Command, Envelope, Garbage, LoadedTrajectory, PendingAnswer, Refusal,
    StartAwayReason, StopRequests,
};
use crate::ring::RingReader;
use crate::sample::{Event, Sample};
use crate::timing::{LoopStats, StatsSnapshot};
use crate::{CommandError, config::RuntimeConfig};

/// A loaded trajectory's version and what validation found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadReport {
    /// The trajectory version the samples will carry.
    pub version: u64,
    /// Validation's summary of the path itself.
    pub summary: PathSummary,
    /// Length of the approach move that will be prepended, if any [m].
    pub approach_m: Option<f64>,
}

/// A trajectory and its approach move, validated by [`RuntimeHandle::plan`]: what
/// [`RuntimeHandle::load_planned`] sends, and what a preview should show.
#[derive(Debug, Clone)]
pub struct PlannedMotion {
    /// The path and the approach move to it.
    pub loaded: LoadedTrajectory,
    /// Validation's summary of the path itself.
    pub summary: PathSummary,
}

impl PlannedMotion {
    /// Length of the approach move, if there is one [m].
    pub fn approach_m(&self) -> Option<f64> {
        self.loaded.approach.map(|a| (a.to_m() - a.from_m()).norm())
    }
}

/// What the controllers are built from: the model they cancel and the configuration last
/// applied. Held on the handle's side only (the loop thread never locks it); held across
/// building a controller and sending it, so a gains change and a model change never race.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ControlBasis {
    pub model: RobotModel,
    pub config: ControllerConfig,
}

pub(crate) struct Shared {
    pub config: RuntimeConfig,
    /// The model the runtime was built with: geometry, limits, margins, home.
    pub model: RobotModel,
    /// The model the controllers use now and the last configuration applied.
    pub control: std::sync::Mutex<ControlBasis>,
    pub mechanism: Mechanism,
    pub queue: Arc<ArrayQueue<Envelope>>,
    pub garbage: Arc<ArrayQueue<Garbage>>,
    pub stops: Arc<StopRequests>,
    pub stats: Arc<LoopStats>,
    pub samples: RingReader<Sample>,
    pub events: RingReader<Event>,
    /// What each cycle consumed, from cycle 0 (never advanced: readers are clones).
    pub inputs: RingReader<crate::LoopInput>,
    /// The payloads of the commands sent.
    pub journal: Arc<crate::Journal>,
    /// The loop's state before its first cycle.
    pub initial_state: crate::LoopState,
    /// The workspace outline of the model, computed once at build.
    pub outline_m: Vec<[f64; 2]>,
    /// What the drive publishes per axis and per bus.
    pub drive_monitor: Arc<crate::DriveMonitor>,
    /// What the drive said at start-up.
    pub drive_info: crate::DriveInfo,
    /// How the loop's estimator takes velocity (the filter chosen for the drive).
    pub estimator: trident_control::estimation::EstimatorConfig,
    /// The torque limit the controllers clamp at: the smallest of the configured one, the
    /// robot's and the drive's [N·m].
    pub torque_limit_nm: f64,
    /// Why the loop thread died (a panic), set once when it does; never set by a shutdown.
    pub loop_failure: std::sync::OnceLock<String>,
}

/// The rest of the system's side of the loop: send commands, read samples, events and
/// statistics. Cheap to clone; usable from any thread.
#[derive(Clone)]
pub struct RuntimeHandle {
    pub(crate) shared: Arc<Shared>,
}

/// How long the convenience methods wait for an answer.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);

impl RuntimeHandle {
    /// Why the loop thread died, if it did: it panicked, sent the drive torque off and
    /// stopped. `None` while it runs and after an orderly shutdown. Nothing moves the robot
    /// any more; whoever serves it should say so and exit.
    pub fn loop_failure(&self) -> Option<&str> {
        self.shared.loop_failure.get().map(String::as_str)
    }

    /// The runtime's configuration.
    pub fn config(&self) -> &RuntimeConfig {
        &self.shared.config
    }

    /// The robot model the runtime was built with: the geometry, limits, margins and home every
    /// motion is planned against. The inertia and friction the controllers cancel may have
    /// been replaced since ([`apply_model`](Self::apply_model)); [`control_model`](Self::control_model)
    /// has them.
    pub fn model(&self) -> &RobotModel {
        &self.shared.model
    }

    fn basis(&self) -> std::sync::MutexGuard<'_, ControlBasis> {
        self.shared
            .control
            .lock()
            .unwrap_or_else(|p| p.into_inner())
    }

    /// A copy of the model the controllers use now: the boot model until a model was applied.
    pub fn control_model(&self) -> RobotModel {
        self.basis().model
    }

    /// The controller configuration last applied (the boot one until gains were changed).
    pub fn controller_config(&self) -> ControllerConfig {
        self.basis().config
    }

    /// The outline of the region that keeps the model's margins, seen from its home [m]
    /// (computed once, when the runtime was built).
    pub fn workspace_outline(&self) -> &[[f64; 2]] {
        &self.shared.outline_m
    }

    /// The drive's per-axis and bus status, published each cycle.
    pub fn drive_monitor(&self) -> &Arc<crate::DriveMonitor> {
        &self.shared.drive_monitor
    }

    /// What the drive said at start-up (kind, name, details).
    pub fn drive_info(&self) -> &crate::DriveInfo {
        &self.shared.drive_info
    }

    /// How the loop's estimator takes velocity: the drive's rates or differences, and the
    /// low-pass chosen for the drive's resolution ([`crate::velocity_filter`]).
    pub fn estimator_config(&self) -> trident_control::estimation::EstimatorConfig {
        self.shared.estimator
    }

    /// The torque limit the controllers clamp at: the smallest of `limits.torque_limit_nm`,
    /// the robot's and the drive's [N·m].
    pub fn torque_limit_nm(&self) -> f64 {
        self.shared.torque_limit_nm
    }

    /// Drop whatever the loop handed back.
    pub fn collect_garbage(&self) {
        while self.shared.garbage.pop().is_some() {}
    }

    /// Queue `command`; the answer comes within a cycle or two.
    pub fn send(&self, command: Command) -> Result<PendingAnswer, CommandError> {
        self.collect_garbage();
        let answer = Arc::new(AnswerSlot::default());
        let ticket = self.shared.stops.ticket();
        // Journaled before it is queued, so a reader of the loop's inputs finds the payload of
        // every command the loop takes.
        self.shared.journal.note(ticket, &command);
        let envelope = Envelope {
            command,
            ticket,
            answer: answer.clone(),
        };
        if self.shared.queue.push(envelope).is_err() {
            self.shared
                .stats
                .commands_dropped
                .fetch_add(1, Ordering::Relaxed);
            return Err(CommandError::QueueFull);
        }
        Ok(PendingAnswer::new(answer))
    }

    /// Send and wait; the accepted value (a version number where the command makes one).
    pub fn command(&self, command: Command, timeout: Duration) -> Result<u64, CommandError> {
        let pending = self.send(command)?;
        let answer = pending.wait(timeout);
        self.collect_garbage();
        match answer {
            Some(Answer::Accepted(v)) => Ok(v),
            Some(Answer::Refused(r)) => Err(CommandError::Refused(r)),
            None => Err(CommandError::Timeout(timeout)),
        }
    }

    /// Stop now: overtakes the queue (works even when it is full), cancels motion commands
    /// queued before it, and is never refused. Returns once the loop has applied it, or after
    /// `timeout`.
    pub fn stop(&self, timeout: Duration) -> Result<(), CommandError> {
        self.overtake(self.shared.stops.request_stop(), false, timeout)
    }

    /// Reset a latched fault, then watch: `Some(kind)` when the fault latched again (its cause
    /// is still there: a drive still in fault, an encoder still reading NaN), `None` when it
    /// stayed cleared. Watches five periods (50 ms at least), or the drive's
    /// [`reset_settle_s`](crate::DriveInfo::reset_settle_s) when longer (a second on
    /// EtherCAT); returns at once when the fault comes back. Call it off the async workers.
    pub fn reset_confirmed(
        &self,
        timeout: Duration,
    ) -> Result<Option<crate::FaultKind>, CommandError> {
        self.command(Command::Reset, timeout)?;
        let from = self.latest().map_or(0, |s| s.seq);
        let period = Duration::from_secs_f64(self.config().period_s);
        let settle = Duration::from_secs_f64(self.drive_info().reset_settle_s.max(0.0));
        let watch = (period * 5).max(Duration::from_millis(50)).max(settle);
        let until = std::time::Instant::now() + watch;
        let faulted = |s: &crate::Sample| s.seq > from && s.mode == crate::Mode::Fault;
        loop {
            let latest = self.latest();
            if let Some(s) = latest.filter(|s| faulted(s)) {
                return Ok(Some(s.fault));
            }
            let seen = latest.is_some_and(|s| s.seq >= from + 3);
            if seen && std::time::Instant::now() >= until {
                return Ok(None);
            }
            if std::time::Instant::now() >= until + Duration::from_secs(1) {
                // The loop stopped publishing: report what it shows last.
                return Ok(latest
                    .filter(|s| s.mode == crate::Mode::Fault)
                    .map(|s| s.fault));
            }
            std::thread::sleep(period.max(Duration::from_millis(1)));
        }
    }

    /// E-stop now: torque off at the loop's next cycle, whatever is queued.
    pub fn estop(&self, timeout: Duration) -> Result<(), CommandError> {
        self.overtake(self.shared.stops.request_estop(), true, timeout)
    }

    /// Ask for a stop without waiting (as [`stop`](Self::stop)); its ticket, for
    /// [`wait_applied`](Self::wait_applied).
    pub fn request_stop(&self) -> u64 {
        self.shared.stops.request_stop()
    }

    /// Ask for an e-stop without waiting (as [`estop`](Self::estop)); its ticket.
    pub fn request_estop(&self) -> u64 {
        self.shared.stops.request_estop()
    }

    /// Wait until the loop has applied the stop (`estop` false) or e-stop of `ticket`, at
    /// most `timeout`.
    pub fn wait_applied(
        &self,
        ticket: u64,
        estop: bool,
        timeout: Duration,
    ) -> Result<(), CommandError> {
        self.overtake(ticket, estop, timeout)
    }

    fn overtake(&self, ticket: u64, estop: bool, timeout: Duration) -> Result<(), CommandError> {
        let deadline = std::time::Instant::now() + timeout;
        let stats = &self.shared.stats;
        let applied = if estop {
            &stats.estop_ticket_applied
        } else {
            &stats.stop_ticket_applied
        };
        while applied.load(Ordering::Acquire) < ticket {
            if std::time::Instant::now() >= deadline {
                return Err(CommandError::Timeout(timeout));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        Ok(())
    }

    /// Where the robot is or is being held: the reference while under control, else the
    /// estimate (home before the first cycle).
    pub fn current_position(&self) -> Vector2<f64> {
        match self.latest() {
            Some(s) if s.mode.is_controlled() => s.reference_m,
            Some(s) => s.position_m,
            None => self.shared.model.home_m,
        }
    }

    /// Plan `trajectory` where the robot is now — the loop's hold position, or its reference
    /// while it moves — and validate the path and, when it starts away from there and
    /// `approach` is asked for, the approach move against reach, singularity margins and
    /// limits. Nothing is sent: [`load_planned`](Self::load_planned) sends exactly this motion,
    /// and the loop runs it or refuses it, never a motion of its own.
    pub fn plan(
        &self,
        trajectory: Trajectory,
        approach: bool,
    ) -> Result<PlannedMotion, CommandError> {
        let limits = PathLimits {
            start_tolerance_m: self.shared.config.start_tolerance_m,
            ..PathLimits::with_margins(self.shared.model.margins)
        };
        let here = self.current_position();
        let summary = validate(&trajectory, &self.shared.mechanism, &limits, None)?;
        let distance_m = (trajectory.start_m() - here).norm();
        let approach = if distance_m <= limits.start_tolerance_m {
            None
        } else if !approach {
            return Err(CommandError::Refused(Refusal::StartAway {
                distance_m,
                cause: StartAwayReason::NoApproach,
            }));
        } else {
            let line = LinePath::new(
                here,
                trajectory.start_m(),
                &self.shared.config.approach.motion_limits(),
            )?;
            validate(
                &Trajectory::Line(line),
                &self.shared.mechanism,
                &limits,
                None,
            )?;
            Some(line)
        };
        Ok(PlannedMotion {
            loaded: LoadedTrajectory {
                trajectory,
                approach,
            },
            summary,
        })
    }

    /// Send a planned motion to the loop.
    pub fn load_planned(&self, planned: PlannedMotion) -> Result<LoadReport, CommandError> {
        let approach_m = planned.approach_m();
        let summary = planned.summary;
        let version = self.command(Command::Load(Box::new(planned.loaded)), ANSWER_TIMEOUT)?;
        Ok(LoadReport {
            version,
            summary,
            approach_m,
        })
    }

    /// Plan, then load `trajectory`.
    pub fn load(&self, trajectory: Trajectory, approach: bool) -> Result<LoadReport, CommandError> {
        self.load_planned(self.plan(trajectory, approach)?)
    }

    /// Validate `config`, then switch to it (built on the [control model](Self::control_model));
    /// returns the new gains version.
    pub fn set_controller(&self, config: ControllerConfig) -> Result<u64, CommandError> {
        let mut basis = self.basis();
        let controller = Controller::new(&basis.model, config)?;
        let version = self.command(Command::SetController(Box::new(controller)), ANSWER_TIMEOUT)?;
        basis.config = config;
        Ok(version)
    }

    /// Make `model` the one the controllers cancel: a controller of the configuration in
    /// effect built on it replaces the running one (bumpless, a new gains version, returned).
    /// Only the inertia and friction may differ from the boot [`model`](Self::model): a model
    /// of another geometry, other limits, margins or home is refused
    /// ([`CommandError::ModelMismatch`]) and nothing changes.
    pub fn apply_model(&self, model: RobotModel) -> Result<u64, CommandError> {
        let boot = &self.shared.model;
        let differs = if model.dynamics.mechanism != boot.dynamics.mechanism {
            Some("geometry (the mechanism)")
        } else if model.torque_limit_nm != boot.torque_limit_nm {
            Some("torque limit")
        } else if model.margins != boot.margins {
            Some("singularity margins")
        } else if model.home_m != boot.home_m {
            Some("home position")
        } else {
            None
        };
        if let Some(what) = differs {
            return Err(CommandError::ModelMismatch(what));
        }
        let mut basis = self.basis();
        let controller = Controller::new(&model, basis.config)?;
        let version = self.command(Command::SetController(Box::new(controller)), ANSWER_TIMEOUT)?;
        basis.model = model;
        Ok(version)
    }

    /// Go on past the M0 pause the running program holds at (refused when none is).
    pub fn resume(&self) -> Result<u64, CommandError> {
        self.command(Command::Resume, ANSWER_TIMEOUT)
    }

    /// A jog velocity (and heartbeat) [m/s].
    pub fn jog(&self, velocity_m_s: Vector2<f64>) -> Result<u64, CommandError> {
        self.command(Command::Jog { velocity_m_s }, ANSWER_TIMEOUT)
    }

    /// A sample reader that starts with the next sample.
    pub fn subscribe(&self) -> RingReader<Sample> {
        let mut r = self.shared.samples.clone();
        r.skip_to_latest();
        r
    }

    /// What the recorder follows the loop with: its state before cycle 0, a reader of every
    /// cycle's inputs from cycle 0, the payload journal (see [`crate::replay`]). Take it before
    /// the loop runs, or the first cycles' inputs may be gone.
    pub fn replay_feed(&self) -> crate::ReplayFeed {
        crate::ReplayFeed {
            initial: self.shared.initial_state.clone(),
            inputs: self.shared.inputs.clone(),
            journal: self.shared.journal.clone(),
        }
    }

    /// An event reader that starts with the oldest event still kept.
    pub fn subscribe_events(&self) -> RingReader<Event> {
        self.shared.events.clone()
    }

    /// The latest sample.
    pub fn latest(&self) -> Option<Sample> {
        self.shared.samples.clone().latest()
    }

    /// The loop's statistics now.
    pub fn stats(&self) -> StatsSnapshot {
        self.shared.stats.snapshot()
    }

    /// The live statistics (histogram buckets for export).
    pub fn loop_stats(&self) -> &LoopStats {
        &self.shared.stats
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use trident_control::ControllerGains;

    use crate::{Mode, SimRig};

    /// Issue 32, §7: a stop and an e-stop racing. The e-stop takes its ticket, a stop takes a
    /// newer one and is raised first, and the loop applies the stop: the e-stop's answer
    /// waited on the newest ticket applied, and so reported the e-stop applied a cycle before
    /// the loop applied it. It now waits on the e-stops applied only.
    #[test]
    fn regression_a_stop_racing_an_estop_reported_the_estop_applied_a_cycle_early() {
        let mut rig = SimRig::paper(ControllerGains::NCT_PAPER_1);
        rig.stepper.run(10);
        let stops = &rig.handle.shared.stops;
        let estop = stops.ticket();
        let stop = rig.handle.request_stop();
        assert!(stop > estop);
        rig.stepper.run(1);
        assert!(rig.handle.wait_applied(stop, false, Duration::ZERO).is_ok());
        assert!(
            rig.handle
                .wait_applied(estop, true, Duration::ZERO)
                .is_err(),
            "the e-stop reported applied before the loop saw it"
        );
        assert_ne!(rig.handle.latest().unwrap().mode, Mode::EStop);
        stops.raise_estop(estop);
        rig.stepper.run(1);
        assert!(rig.handle.wait_applied(estop, true, Duration::ZERO).is_ok());
        assert_eq!(rig.handle.latest().unwrap().mode, Mode::EStop);
    }

    /// A model applied stays through a later gains change (the controller a gains change
    /// builds cancels the applied model, not the boot one), and a model of another geometry,
    /// torque limit, margins or home is refused with nothing changed.
    #[test]
    fn an_applied_model_survives_a_gains_change_and_another_geometry_is_refused() {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, Ordering};

        use trident_control::ControllerConfig;

        use crate::CommandError;

        let SimRig {
            handle,
            mut stepper,
            ..
        } = SimRig::paper(ControllerGains::NCT_PAPER_1);
        let done = Arc::new(AtomicBool::new(false));
        let looping = {
            let done = done.clone();
            std::thread::spawn(move || {
                while !done.load(Ordering::Relaxed) {
                    stepper.run(1);
                    std::thread::sleep(Duration::from_micros(100));
                }
            })
        };
        let boot = *handle.model();
        let mut heavier = boot;
        heavier.dynamics.end_effector_mass_kg *= 1.5;
        heavier.dynamics.chains[1].a1 *= 1.2;
        heavier.friction.coulomb_nm[0] += 0.01;
        let applied = handle
            .apply_model(heavier)
            .expect("the same geometry applies");
        assert_eq!(handle.control_model(), heavier);
        assert_eq!(*handle.model(), boot, "the boot model stays the geometry's");
        let gains = handle
            .set_controller(ControllerConfig::new(ControllerGains::NCT_PAPER_2))
            .expect("valid gains");
        assert!(gains > applied);
        assert_eq!(
            handle.control_model(),
            heavier,
            "a gains change dropped the model"
        );
        assert_eq!(
            handle.controller_config(),
            ControllerConfig::new(ControllerGains::NCT_PAPER_2)
        );
        let mut longer = heavier;
        longer.dynamics.mechanism.active_link_m[0] *= 1.1;
        let mut stronger = heavier;
        stronger.torque_limit_nm *= 2.0;
        let mut narrower = heavier;
        narrower.margins.min_sin_passive += 0.05;
        let mut elsewhere = heavier;
        elsewhere.home_m.x += 0.01;
        for model in [longer, stronger, narrower, elsewhere] {
            assert!(
                matches!(
                    handle.apply_model(model),
                    Err(CommandError::ModelMismatch(_))
                ),
                "{model:?}"
            );
        }
        assert_eq!(handle.control_model(), heavier);
        // Back to the boot model: allowed, a new version.
        assert!(handle.apply_model(boot).expect("the boot model") > gains);
        assert_eq!(handle.control_model(), boot);
        done.store(true, Ordering::Relaxed);
        looping.join().unwrap();
    }
}
