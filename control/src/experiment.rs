//! Closed-loop runs of controller + plant + trajectory, and their metrics.
//!
//! [`ClosedLoop`] is one simulated control loop, cycle by cycle, in the same order as the
//! real-time thread: read the encoders → estimate → sample the reference → controller → plant
//! (zero-order hold over one period). [`run`] drives it over a trajectory and records every cycle.
//! [`paper_runs`] lists the paper's comparison: line and circle × CT, NCT parameters 1 and 2.

use nalgebra::{Vector2, Vector3};

use crate::controller::{
    ControlFault, ControlInput, ControlOutput, Controller, ControllerConfig, ControllerGains,
    Status,
};
use crate::estimation::{Estimate, Estimator, EstimatorConfig};
use crate::kinematics::KinematicsError;
use crate::npd::GainError;
use crate::plant::{Plant, PlantConfig, PlantError};
use crate::robot::{RobotDescription, RobotModel};
use crate::state::{MeasuredState, Reference};
use crate::trajectory::{CirclePath, LinePath, Trajectory};

/// Settings of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExperimentConfig {
    /// Control period [s].
    pub period_s: f64,
    /// Estimator settings.
    pub estimator: EstimatorConfig,
    /// Time simulated after the trajectory ends [s].
    pub extra_time_s: f64,
    /// Where the plant starts, at rest [m]; `None`: the trajectory's start.
    pub start_m: Option<Vector2<f64>>,
}

impl Default for ExperimentConfig {
    /// The paper's 2 ms period, no settling time.
    fn default() -> Self {
        Self {
            period_s: 0.002,
            estimator: EstimatorConfig::default(),
            extra_time_s: 0.0,
            start_m: None,
        }
    }
}

/// Why a run stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExperimentError {
    /// The plant could not be built or left its workspace.
    #[error("{0}")]
    Plant(#[from] PlantError),
    /// Invalid controller configuration.
    #[error("{0}")]
    Gains(#[from] GainError),
    /// The estimator failed.
    #[error("at t = {t_s:.4} s the state estimate failed: {error}")]
    Estimation {
        /// Time [s].
        t_s: f64,
        /// Why.
        error: KinematicsError,
    },
    /// The controller returned no torque.
    #[error("at t = {t_s:.4} s the controller failed: {fault}")]
    Controller {
        /// Time [s].
        t_s: f64,
        /// Why.
        fault: ControlFault,
    },
    /// Bad settings.
    #[error("`{field}` {reason}")]
    Invalid {
        /// Field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// One recorded cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunSample {
    /// Time [s].
    pub t_s: f64,
    /// The reference.
    pub reference: Reference,
    /// True plant position at `t_s` [m].
    pub position_m: Vector2<f64>,
    /// True plant velocity [m/s].
    pub velocity_m_s: Vector2<f64>,
    /// What the estimator saw [m].
    pub estimate: Estimate,
    /// True tracking error qd − q [m].
    pub error_m: Vector2<f64>,
    /// Commanded torques [N·m].
    pub torque_nm: Vector3<f64>,
    /// The controller's full output.
    pub control: ControlOutput,
    /// Whether any actuator saturated.
    pub saturated: bool,
}

/// Summary of a run.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunMetrics {
    /// RMS tracking error per axis [m].
    pub rms_error_m: [f64; 2],
    /// Largest |error| per axis [m].
    pub max_error_m: [f64; 2],
    /// Largest |τ| per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
    /// Cycles run.
    pub cycles: usize,
    /// Cycles with a saturated actuator.
    pub saturated_cycles: usize,
}

impl RunMetrics {
    /// Metrics of recorded samples.
    pub fn of(samples: &[RunSample]) -> Self {
        let mut m = RunMetrics {
            cycles: samples.len(),
            ..Self::default()
        };
        let mut sum_sq = [0.0; 2];
        for s in samples {
            for axis in 0..2 {
                sum_sq[axis] += s.error_m[axis] * s.error_m[axis];
                m.max_error_m[axis] = m.max_error_m[axis].max(s.error_m[axis].abs());
            }
            for j in 0..3 {
                m.peak_torque_nm[j] = m.peak_torque_nm[j].max(s.torque_nm[j].abs());
            }
            m.saturated_cycles += usize::from(s.saturated);
        }
        let n = samples.len().max(1) as f64;
        m.rms_error_m = sum_sq.map(|s| (s / n).sqrt());
        m
    }
}

/// A recorded run.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// Every cycle.
    pub samples: Vec<RunSample>,
    /// Its summary.
    pub metrics: RunMetrics,
}

/// One simulated control loop.
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    plant: Plant,
    estimator: Estimator,
    controller: Controller,
    trajectory: Trajectory,
    period_s: f64,
    cycle: u64,
    estimate: Estimate,
    output: ControlOutput,
}

impl ClosedLoop {
    /// A loop with the plant at rest at `config.start_m` or the trajectory's start.
    pub fn new(
        robot: &RobotDescription,
        plant: &PlantConfig,
        controller: ControllerConfig,
        trajectory: Trajectory,
        config: &ExperimentConfig,
    ) -> Result<Self, ExperimentError> {
        if !config.period_s.is_finite() || config.period_s <= 0.0 {
            return Err(ExperimentError::Invalid {
                field: "period_s",
                reason: format!("must be positive, got {}", config.period_s),
            });
        }
        let model = RobotModel::new(robot);
        Ok(Self {
            plant: Plant::new(
                robot,
                plant,
                config.period_s,
                config.start_m.unwrap_or_else(|| trajectory.start_m()),
            )?,
            estimator: Estimator::new(*model.mechanism(), config.period_s, config.estimator),
            controller: Controller::new(&model, controller)?,
            trajectory,
            period_s: config.period_s,
            cycle: 0,
            estimate: Estimate::default(),
            output: ControlOutput::default(),
        })
    }

    /// The plant, e.g. to inject a disturbance.
    pub fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }

    /// Run one cycle and record it into `sample`.
    pub fn cycle(&mut self, sample: &mut RunSample) -> Result<(), ExperimentError> {
        let t_s = self.cycle as f64 * self.period_s;
        let reading = self.plant.read()?;
        self.estimator
            .update(&reading, &mut self.estimate)
            .map_err(|error| ExperimentError::Estimation { t_s, error })?;
        let reference = self.trajectory.sample(t_s);
        let input = ControlInput {
            reference,
            measured: MeasuredState {
                position_m: self.estimate.position_m,
                velocity_m_s: self.estimate.velocity_m_s,
            },
        };
        let status = self.controller.update(&input, &mut self.output);
        if let Status::Fault(fault) = status {
            return Err(ExperimentError::Controller { t_s, fault });
        }
        *sample = RunSample {
            t_s,
            reference,
            position_m: self.plant.position_m(),
            velocity_m_s: self.plant.velocity_m_s(),
            estimate: self.estimate,
            error_m: reference.position_m - self.plant.position_m(),
            torque_nm: self.output.torque_nm,
            control: self.output,
            saturated: status == Status::Saturated,
        };
        self.plant.step(&self.output.torque_nm)?;
        self.cycle += 1;
        Ok(())
    }
}

/// Run `trajectory` closed-loop from rest at its start, over its duration plus `extra_time_s`.
pub fn run(
    robot: &RobotDescription,
    plant: &PlantConfig,
    controller: ControllerConfig,
    trajectory: &Trajectory,
    config: &ExperimentConfig,
) -> Result<Run, ExperimentError> {
    let total = trajectory.duration_s() + config.extra_time_s;
    if !total.is_finite() {
        return Err(ExperimentError::Invalid {
            field: "duration",
            reason: "the trajectory has no end".into(),
        });
    }
    let cycles = (total / config.period_s + 1e-9).floor() as usize + 1;
    let mut closed_loop = ClosedLoop::new(robot, plant, controller, trajectory.clone(), config)?;
    let mut samples = vec![RunSample::default(); cycles];
    for sample in samples.iter_mut() {
        closed_loop.cycle(sample)?;
    }
    let metrics = RunMetrics::of(&samples);
    Ok(Run { samples, metrics })
}

/// One run of the paper's comparison.
#[derive(Debug, Clone)]
pub struct PaperRun {
    /// `line` or `circle`.
    pub trajectory_name: &'static str,
    /// `ct`, `nct-p1` or `nct-p2`.
    pub controller_name: &'static str,
    /// The trajectory.
    pub trajectory: Trajectory,
    /// The controller.
    pub controller: ControllerConfig,
}

/// The paper's six runs: {line, circle} × {CT, NCT parameters 1, NCT parameters 2}.
pub fn paper_runs() -> Vec<PaperRun> {
    let trajectories = [
        ("line", Trajectory::Line(LinePath::paper())),
        ("circle", Trajectory::Circle(CirclePath::paper())),
    ];
    let controllers = [
        ("ct", ControllerGains::CT_PAPER),
        ("nct-p1", ControllerGains::NCT_PAPER_1),
        ("nct-p2", ControllerGains::NCT_PAPER_2),
    ];
    let mut runs = Vec::new();
    for (trajectory_name, trajectory) in &trajectories {
        for (controller_name, gains) in controllers {
            runs.push(PaperRun {
                trajectory_name,
                controller_name,
                trajectory: trajectory.clone(),
                controller: ControllerConfig::new(gains),
            });
        }
    }
    runs
}
