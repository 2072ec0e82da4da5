//! [`SimRig`]: the simulated robot, its loop and a virtual clock in one value — the set-up that
//! tests, benchmarks and offline runs share.

use std::sync::Arc;

use trident_control::trajectory::{CirclePath, CircleStart, Direction, Trajectory};
use trident_control::{ControllerConfig, ControllerGains, PlantConfig, RobotDescription};

use crate::clock::VirtualClock;
use crate::command::{Answer, Command};
use crate::config::RuntimeConfig;
use crate::handle::RuntimeHandle;
use crate::ring::RingReader;
use crate::sim_drive::{FaultInjector, SimDrive, SimDriveConfig, SimStateRecord};
use crate::stepper::Stepper;
use crate::{CommandError, RuntimeError};

/// A [`SimDrive`] whose stalls advance a [`VirtualClock`], the loop built over it, and a
/// [`Stepper`] on that clock.
pub struct SimRig {
    /// The handle (plan, send, subscribe).
    pub handle: RuntimeHandle,
    /// The loop, stepped in the calling thread.
    pub stepper: Stepper,
    /// The simulated drive's fault injector.
    pub faults: Arc<FaultInjector>,
    /// The shared virtual clock.
    pub clock: VirtualClock,
    /// The simulated drive's state before every cycle, when asked for
    /// ([`with_sim_states`](Self::with_sim_states)).
    pub sim_states: Option<RingReader<SimStateRecord>>,
}

impl SimRig {
    /// `robot` with plant differences `plant`, the runtime `config` and the first `controller`.
    pub fn new(
        robot: &RobotDescription,
        plant: &PlantConfig,
        config: RuntimeConfig,
        controller: ControllerConfig,
    ) -> Result<Self, RuntimeError> {
        Self::with_sim_drive(robot, plant, config, controller, SimDriveConfig::default())
    }

    /// The same with the simulated drive's own settings `sim` (its watchdog).
    pub fn with_sim_drive(
        robot: &RobotDescription,
        plant: &PlantConfig,
        config: RuntimeConfig,
        controller: ControllerConfig,
        sim: SimDriveConfig,
    ) -> Result<Self, RuntimeError> {
        Self::build(robot, plant, config, controller, sim, None)
    }

    /// As [`new`](Self::new), the drive publishing its state before every cycle into a ring of
    /// `capacity` ([`sim_states`](Self::sim_states)): what a what-if starts from.
    pub fn with_sim_states(
        robot: &RobotDescription,
        plant: &PlantConfig,
        config: RuntimeConfig,
        controller: ControllerConfig,
        capacity: usize,
    ) -> Result<Self, RuntimeError> {
        let sim = SimDriveConfig::default();
        Self::build(robot, plant, config, controller, sim, Some(capacity))
    }

    fn build(
        robot: &RobotDescription,
        plant: &PlantConfig,
        config: RuntimeConfig,
        controller: ControllerConfig,
        sim: SimDriveConfig,
        states: Option<usize>,
    ) -> Result<Self, RuntimeError> {
        let clock = VirtualClock::new();
        let mut drive = SimDrive::new(robot, plant, config.period_s)?
            .with_config(sim)
            .with_virtual_time(clock.clone());
        let sim_states = states.map(|capacity| drive.publish_states(capacity));
        let faults = drive.faults();
        let (control_loop, handle) = crate::build(config, robot, Box::new(drive), controller)?;
        let stepper = Stepper::new(control_loop, &handle, clock.clone());
        Ok(Self {
            handle,
            stepper,
            faults,
            clock,
            sim_states,
        })
    }

    /// The shipped robot with plant preset `plant` (`ideal`, `frictionless`, `paper`) and
    /// `config`.
    pub fn with_plant(plant: &str, config: RuntimeConfig, gains: ControllerGains) -> Self {
        let plant = PlantConfig::load(plant).expect("a shipped plant preset");
        Self::new(
            &RobotDescription::default_robot(),
            &plant,
            config,
            ControllerConfig::new(gains),
        )
        .expect("the shipped robot, presets and defaults are valid")
    }

    /// The shipped robot on the `paper` plant with the default configuration.
    pub fn paper(gains: ControllerGains) -> Self {
        Self::with_plant("paper", RuntimeConfig::default(), gains)
    }

    /// Send `command`, run one cycle, and return the loop's answer (the loop answers every
    /// command in the cycle that takes it).
    pub fn command(&mut self, command: Command) -> Result<Answer, CommandError> {
        let pending = self.handle.send(command)?;
        self.stepper.run(1);
        self.handle.collect_garbage();
        Ok(pending
            .try_answer()
            .expect("the loop answers a command in the cycle that takes it"))
    }

    /// Plan `trajectory` from where the robot is (validated, with the approach move when
    /// `approach`), load it, and run the cycle that takes it.
    pub fn load(&mut self, trajectory: Trajectory, approach: bool) -> Result<Answer, CommandError> {
        let planned = self.handle.plan(trajectory, approach)?;
        self.command(Command::Load(Box::new(planned.loaded)))
    }
}

/// A circle of 6 cm radius around the robot's home at 0.5 m/s, 1000 turns (ramped in at the
/// paper's limits): a motion that outlasts any benchmark, so every measured cycle is on it.
pub fn endless_circle() -> Trajectory {
    Trajectory::Circle(CirclePath::paper_turns(
        1000.0,
        Direction::Ccw,
        CircleStart::PAPER_RAMP,
    ))
}
