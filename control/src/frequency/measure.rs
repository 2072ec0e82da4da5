//! Running a frequency-response measurement on the simulated plant, and checking a request
//! against the robot's limits before anything moves.

use std::f64::consts::TAU;

use nalgebra::{Complex, Vector2, Vector3};

use super::FrequencyError;
use super::model::LoopModel;
use super::signal::{InjectionInput, SignalKind};
use super::welch::log_frequencies;
use crate::controller::{ControllerConfig, FrictionPlacement};
use crate::experiment::{ClosedLoop, ExperimentConfig, ExperimentError, RunSample};
use crate::kinematics::{KinematicsError, SingularityMargins};
use crate::plant::PlantConfig;
use crate::robot::{RobotDescription, RobotModel};
use crate::trajectory::{InjectionPath, PathLimits, Trajectory};

/// What a measurement recorded, one sample per control cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// The injected value each cycle, as the controller saw it (m or N).
    pub input: Vec<f64>,
    /// The estimated position on the excited axis minus the hold [m].
    pub output: Vec<f64>,
    /// The estimated position on the other axis minus the hold [m] (the coupling).
    pub cross_output: Vec<f64>,
    /// Control period [s].
    pub period_s: f64,
    /// Largest |τ| per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
    /// Largest |x − hold| per axis, true position [m].
    pub peak_excursion_m: [f64; 2],
    /// Cycles with a saturated actuator.
    pub saturated_cycles: usize,
}

impl Measurement {
    /// Cycles recorded.
    pub fn cycles(&self) -> usize {
        self.input.len()
    }
}

/// Run `path` closed loop on `plant` from rest at its hold point, with `controller`, the
/// period and estimator of `config` (its `start_m` and `extra_time_s` are ignored), and record
/// input and output every cycle.
pub fn measure_on_plant(
    robot: &RobotDescription,
    plant: &PlantConfig,
    controller: ControllerConfig,
    path: &InjectionPath,
    config: &ExperimentConfig,
) -> Result<Measurement, ExperimentError> {
    path.signal
        .validate(config.period_s)
        .map_err(|e| ExperimentError::Invalid {
            field: "signal",
            reason: e.to_string(),
        })?;
    let config = ExperimentConfig {
        start_m: Some(path.hold_m),
        extra_time_s: 0.0,
        ..*config
    };
    let cycles = (path.duration_s() / config.period_s + 1e-9).floor() as usize + 1;
    let mut closed_loop = ClosedLoop::new(
        robot,
        plant,
        controller,
        Trajectory::Injection(*path),
        &config,
    )?;
    let a = path.axis.index();
    let other = 1 - a;
    let mut m = Measurement {
        input: Vec::with_capacity(cycles),
        output: Vec::with_capacity(cycles),
        cross_output: Vec::with_capacity(cycles),
        period_s: config.period_s,
        peak_torque_nm: [0.0; 3],
        peak_excursion_m: [0.0; 2],
        saturated_cycles: 0,
    };
    let mut sample = RunSample::default();
    for _ in 0..cycles {
        closed_loop.cycle(&mut sample)?;
        let injected = match path.input {
            InjectionInput::Reference => sample.reference.position_m[a] - path.hold_m[a],
            InjectionInput::Force => sample.reference.disturbance_n[a],
        };
        m.input.push(injected);
        m.output
            .push(sample.estimate.position_m[a] - path.hold_m[a]);
        m.cross_output
            .push(sample.estimate.position_m[other] - path.hold_m[other]);
        for j in 0..3 {
            m.peak_torque_nm[j] = m.peak_torque_nm[j].max(sample.torque_nm[j].abs());
        }
        for axis in 0..2 {
            let excursion = (sample.position_m[axis] - path.hold_m[axis]).abs();
            m.peak_excursion_m[axis] = m.peak_excursion_m[axis].max(excursion);
        }
        m.saturated_cycles += usize::from(sample.saturated);
    }
    Ok(m)
}

/// What the linear model predicts a request will do, and the limits it was checked against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Largest |x − hold| per axis [m].
    pub peak_excursion_m: [f64; 2],
    /// Largest end-effector speed [m/s].
    pub peak_speed_m_s: f64,
    /// Largest |joint rate| per actuator [rad/s].
    pub peak_joint_rate_rad_s: [f64; 3],
    /// Largest |τ| per actuator: the commanded feedback (and injected force) plus a bound on the
    /// friction compensation at the peak joint rates [N·m].
    pub peak_torque_nm: [f64; 3],
    /// The robot's torque limit [N·m].
    pub torque_limit_nm: f64,
    /// The speed limit [m/s].
    pub speed_limit_m_s: f64,
    /// The worst singularity margins over the excursion's corners.
    pub worst_margins: SingularityMargins,
    /// Whether the loop's response depends on the amplitude (NCT, NPD).
    pub amplitude_dependent: bool,
    /// The error amplitude the model's nonlinear gains were taken at [m].
    pub error_amplitude_m: f64,
}

/// Check `path` before it runs: the band against the loop's period, then what `loop_model`
/// predicts — the peak excursion (A·max|T| for a reference injection, A·max|x/d| for a force;
/// for a multisine the peak of the predicted motion over one period), the peak speed and joint
/// rates, the peak joint torque — against `model`'s reach and the margins, `limits`'s speed
/// limit and `model`'s torque limit. The error says which limit, the value and the limit.
pub fn check(
    model: &RobotModel,
    path: &InjectionPath,
    loop_model: &LoopModel,
    limits: &PathLimits,
) -> Result<Prediction, FrequencyError> {
    path.signal.validate(loop_model.period_s())?;
    let peaks = predicted_peaks(path, loop_model);
    let friction = friction_bound(model, loop_model, &peaks.joint_rate);
    let mut prediction = Prediction {
        peak_excursion_m: peaks.position.into(),
        peak_speed_m_s: peaks.speed,
        peak_joint_rate_rad_s: peaks.joint_rate.into(),
        peak_torque_nm: (peaks.torque + friction).into(),
        torque_limit_nm: model.torque_limit_nm,
        speed_limit_m_s: limits.max_speed_m_s,
        worst_margins: SingularityMargins {
            min_sin_passive: f64::INFINITY,
            sigma_min_u: f64::INFINITY,
        },
        amplitude_dependent: loop_model.amplitude_dependent(),
        error_amplitude_m: loop_model.error_amplitude_m(),
    };
    let mechanism = model.mechanism();
    let (ex, ey) = (peaks.position.x, peaks.position.y);
    let corners = [(0.0, 0.0), (ex, ey), (ex, -ey), (-ex, ey), (-ex, -ey)];
    for (dx, dy) in corners {
        let p = path.hold_m + Vector2::new(dx, dy);
        let poses = mechanism.poses(&p).map_err(|e| match e {
            KinematicsError::Unreachable { chain, .. } => FrequencyError::Unreachable {
                x: p.x,
                y: p.y,
                chain,
            },
            other => FrequencyError::invalid("at", other.to_string()),
        })?;
        let m = mechanism.margins(&poses);
        if !m.satisfies(&limits.margins) {
            return Err(FrequencyError::Singularity {
                x: p.x,
                y: p.y,
                min_sin_passive: m.min_sin_passive,
                sigma_min_u: m.sigma_min_u,
                required_sin_passive: limits.margins.min_sin_passive,
                required_sigma_u: limits.margins.sigma_min_u,
            });
        }
        let w = &mut prediction.worst_margins;
        w.min_sin_passive = w.min_sin_passive.min(m.min_sin_passive);
        w.sigma_min_u = w.sigma_min_u.min(m.sigma_min_u);
    }
    if prediction.peak_speed_m_s > limits.max_speed_m_s {
        return Err(FrequencyError::SpeedLimit {
            speed_m_s: prediction.peak_speed_m_s,
            limit_m_s: limits.max_speed_m_s,
        });
    }
    for (i, torque) in prediction.peak_torque_nm.iter().enumerate() {
        if *torque > model.torque_limit_nm {
            return Err(FrequencyError::TorqueLimit {
                actuator: i + 1,
                torque_nm: *torque,
                limit_nm: model.torque_limit_nm,
            });
        }
    }
    Ok(prediction)
}

/// A multisine tone's frequency and its position and torque phasors.
type Tone = (f64, Vector2<Complex<f64>>, Vector3<Complex<f64>>);

struct Peaks {
    position: Vector2<f64>,
    speed: f64,
    joint_rate: Vector3<f64>,
    torque: Vector3<f64>,
}

/// The peaks of the predicted motion and torque.
fn predicted_peaks(path: &InjectionPath, m: &LoopModel) -> Peaks {
    let s = m.velocity_map().map(|v| Complex::new(v, 0.0));
    let (input, axis) = (path.input, path.axis);
    let mut peaks = Peaks {
        position: Vector2::zeros(),
        speed: 0.0,
        joint_rate: Vector3::zeros(),
        torque: Vector3::zeros(),
    };
    match path.signal.kind {
        SignalKind::Chirp => {
            // A sweep passes one frequency at a time: the peak is the largest response.
            let a = Complex::new(path.signal.amplitude, 0.0);
            for f in log_frequencies(path.signal.f_min_hz, path.signal.f_max_hz, 100) {
                let jw = Complex::new(0.0, TAU * f);
                let x = m.response_vector(input, axis, f) * a;
                let v = x * jw;
                let rates = s * v;
                let tau = m.torque_vector(input, axis, f) * a;
                for i in 0..2 {
                    peaks.position[i] = peaks.position[i].max(x[i].norm());
                }
                peaks.speed = peaks.speed.max((v[0].norm_sqr() + v[1].norm_sqr()).sqrt());
                for j in 0..3 {
                    peaks.joint_rate[j] = peaks.joint_rate[j].max(rates[j].norm());
                    peaks.torque[j] = peaks.torque[j].max(tau[j].norm());
                }
            }
        }
        SignalKind::Multisine => {
            // Every tone at once: the peaks of the predicted signals over one period.
            let tones: Vec<Tone> = path
                .signal
                .tones()
                .into_iter()
                .map(|(f, a, phase)| {
                    let c = Complex::from_polar(a, phase);
                    let x = m.response_vector(input, axis, f) * c;
                    (f, x, m.torque_vector(input, axis, f) * c)
                })
                .collect();
            let period = path.signal.duration_s;
            let steps = ((40.0 * path.signal.f_max_hz * period).ceil() as usize).clamp(1, 400_000);
            for k in 0..steps {
                let t = period * k as f64 / steps as f64;
                let (mut x, mut v, mut tau) =
                    (Vector2::zeros(), Vector2::zeros(), Vector3::zeros());
                for (f, xc, tc) in &tones {
                    let e = Complex::from_polar(1.0, TAU * (f * t).fract());
                    let jw = Complex::new(0.0, TAU * f);
                    x += (xc * e).map(|c| c.re);
                    v += (xc * (e * jw)).map(|c| c.re);
                    tau += (tc * e).map(|c| c.re);
                }
                let rates = s.map(|c| c.re) * v;
                for i in 0..2 {
                    peaks.position[i] = peaks.position[i].max(x[i].abs());
                }
                peaks.speed = peaks.speed.max(v.norm());
                for j in 0..3 {
                    peaks.joint_rate[j] = peaks.joint_rate[j].max(rates[j].abs());
                    peaks.torque[j] = peaks.torque[j].max(tau[j].abs());
                }
            }
        }
    }
    peaks
}

/// A bound on the friction compensation's torque at joint rates up to `rates` [N·m].
fn friction_bound(model: &RobotModel, m: &LoopModel, rates: &Vector3<f64>) -> Vector3<f64> {
    let f = &model.friction;
    let level = Vector3::from_fn(|i, _| f.coulomb_nm[i] + f.viscous_nm_s_per_rad[i] * rates[i]);
    match m.friction() {
        FrictionPlacement::Off => Vector3::zeros(),
        FrictionPlacement::Direct => level,
        FrictionPlacement::PseudoInverse => {
            let through = (m.distribution() * m.velocity_map().transpose()).abs();
            through * level
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::ControllerGains;
    use crate::frequency::{ExcitationSignal, TaskAxis, VelocityModel};

    fn setup(input: InjectionInput, amplitude: f64) -> (RobotModel, InjectionPath, LoopModel) {
        let robot = RobotDescription::default_robot();
        let model = RobotModel::new(&robot);
        let path = InjectionPath::new(
            model.home_m,
            input,
            TaskAxis::X,
            ExcitationSignal {
                amplitude,
                ..ExcitationSignal::default_for(input)
            },
        )
        .unwrap();
        let loop_model = ct_loop(&model, &path);
        (model, path, loop_model)
    }

    /// CT's loop around `path` at 2 ms, no delay, exact velocity.
    fn ct_loop(model: &RobotModel, path: &InjectionPath) -> LoopModel {
        LoopModel::for_injection(
            model,
            &ControllerConfig::new(ControllerGains::CT_PAPER),
            path,
            0.002,
            0,
            VelocityModel::Exact,
        )
        .unwrap()
    }

    #[test]
    fn the_default_request_passes_with_room() {
        let robot = RobotDescription::default_robot();
        for input in [InjectionInput::Reference, InjectionInput::Force] {
            let amplitude = ExcitationSignal::default_for(input).amplitude;
            let (model, path, lm) = setup(input, amplitude);
            let p = check(
                &model,
                &path,
                &lm,
                &PathLimits::with_margins(robot.margins()),
            )
            .unwrap();
            assert!(
                p.peak_torque_nm
                    .iter()
                    .all(|t| *t < 0.5 * p.torque_limit_nm),
                "{p:?}"
            );
            assert!(
                p.peak_excursion_m[0] < 2e-3 && p.peak_speed_m_s < 0.5,
                "{p:?}"
            );
            assert!(!p.amplitude_dependent);
        }
    }

    #[test]
    fn an_amplitude_past_the_torque_limit_is_refused_by_name() {
        let robot = RobotDescription::default_robot();
        let (model, path, lm) = setup(InjectionInput::Reference, 5e-3);
        let e = check(
            &model,
            &path,
            &lm,
            &PathLimits::with_margins(robot.margins()),
        )
        .unwrap_err();
        match e {
            FrequencyError::TorqueLimit {
                torque_nm,
                limit_nm,
                ..
            } => assert!(torque_nm > limit_nm && limit_nm == 30.0),
            ref other => panic!("{other}"),
        }
        let text = e.to_string();
        assert!(
            text.contains("torque limit") && text.contains("30"),
            "{text}"
        );
        // A force too large as well.
        let (model, path, lm) = setup(InjectionInput::Force, 400.0);
        let e = check(
            &model,
            &path,
            &lm,
            &PathLimits::with_margins(robot.margins()),
        )
        .unwrap_err();
        assert!(matches!(e, FrequencyError::TorqueLimit { .. }), "{e}");
    }

    #[test]
    fn a_hold_near_the_workspace_edge_is_refused_by_the_margins() {
        let robot = RobotDescription::default_robot();
        let (model, path, lm) = setup(InjectionInput::Reference, 1e-3);
        let mut limits = PathLimits::with_margins(robot.margins());
        // Move the required margin to just above what the hold point has.
        let poses = model.mechanism().poses(&path.hold_m).unwrap();
        let here = model.mechanism().margins(&poses);
        limits.margins.sigma_min_u = here.sigma_min_u - 1e-6;
        match check(&model, &path, &lm, &limits) {
            Err(e @ FrequencyError::Singularity { .. }) => {
                assert!(e.to_string().contains("singularity"), "{e}");
            }
            // The margin may grow on one side and shrink on the other; at home it shrinks in x.
            other => panic!("{other:?}"),
        }
        let mut fast = PathLimits::with_margins(robot.margins());
        fast.max_speed_m_s = 1e-3;
        let e = check(&model, &path, &lm, &fast).unwrap_err();
        assert!(matches!(e, FrequencyError::SpeedLimit { .. }), "{e}");
        assert!(e.to_string().contains("speed limit"), "{e}");
    }

    #[test]
    fn a_multisine_is_checked_on_its_predicted_peak() {
        let robot = RobotDescription::default_robot();
        let (model, mut path, _) = setup(InjectionInput::Reference, 3e-4);
        path.signal.kind = SignalKind::Multisine;
        let lm = ct_loop(&model, &path);
        let p = check(
            &model,
            &path,
            &lm,
            &PathLimits::with_margins(robot.margins()),
        )
        .unwrap();
        // Near the signal's own peak (|T| ≈ 1 over most of the band, a resonance near the top).
        let peak = path.signal.peak();
        assert!(
            p.peak_excursion_m[0] > 0.5 * peak && p.peak_excursion_m[0] < 2.0 * peak,
            "{p:?} {peak}"
        );
    }
}
