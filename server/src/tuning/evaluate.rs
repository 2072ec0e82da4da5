//! One set of gains, one plant, one closed-loop run: the scores the tuning decides by. Runs are
//! independent, so a batch is spread over worker threads.

use std::sync::atomic::{AtomicUsize, Ordering};

use trident_control::experiment::{self, ExperimentConfig};
use trident_control::plant::PlantFriction;
use trident_control::{
    ControllerConfig, ControllerGains, PlantConfig, RobotDescription, Trajectory,
};

/// What one run says about a set of gains.
#[derive(Debug, Clone, PartialEq)]
pub struct Score {
    /// The gains.
    pub gains: ControllerGains,
    /// RMS tracking error per axis [m].
    pub rms_error_m: [f64; 2],
    /// Largest |error| per axis [m].
    pub max_error_m: [f64; 2],
    /// Largest |error rate| per axis [m/s].
    pub max_error_rate_m_s: [f64; 2],
    /// Largest |torque| per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
    /// Share of the error's energy above the oscillation cutoff (0 = none, 1 = all ringing).
    pub oscillation: f64,
    /// Largest Theorem 1 V along the run.
    pub max_lyapunov: f64,
    /// Ran to the end without a fault, with bounded errors and a finite V.
    pub stable: bool,
    /// Why not, when not.
    pub failure: Option<String>,
    /// The error signal per cycle (x, y) [m], for the report's figures.
    pub errors_m: Vec<(f64, [f64; 2])>,
}

impl Score {
    /// √(rms_x² + rms_y²) [m].
    pub fn rms_norm_m(&self) -> f64 {
        self.rms_error_m[0].hypot(self.rms_error_m[1])
    }

    /// Largest peak torque [N·m].
    pub fn peak_torque_max_nm(&self) -> f64 {
        self.peak_torque_nm.iter().fold(0.0, |a, b| a.max(*b))
    }
}

/// Above this frequency an error component counts as ringing [Hz]. The paper's paths are
/// slow (the circle turns at 1.3 Hz); the loop's own resonance sits above 10 Hz.
pub const OSCILLATION_CUTOFF_HZ: f64 = 12.0;

/// A stable run's errors stay below this [m].
const MAX_STABLE_ERROR_M: f64 = 5e-3;

/// Share of the energy of `signal` (sampled every `period_s`, mean removed) above `cutoff_hz`.
pub fn energy_above(signal: &[f64], period_s: f64, cutoff_hz: f64) -> f64 {
    let n = signal.len();
    if n < 8 {
        return 0.0;
    }
    let mean = signal.iter().sum::<f64>() / n as f64;
    let x: Vec<f64> = signal.iter().map(|v| v - mean).collect();
    let (mut high, mut total) = (0.0, 0.0);
    // A direct DFT: a few hundred to a few thousand samples, once per run.
    for k in 1..=n / 2 {
        let w = std::f64::consts::TAU * k as f64 / n as f64;
        let (mut re, mut im) = (0.0, 0.0);
        let (step_cos, step_sin) = (w.cos(), w.sin());
        let (mut c, mut s) = (1.0, 0.0);
        for v in &x {
            re += v * c;
            im -= v * s;
            let next_c = c * step_cos - s * step_sin;
            s = s * step_cos + c * step_sin;
            c = next_c;
        }
        let power = re * re + im * im;
        total += power;
        if k as f64 / (n as f64 * period_s) > cutoff_hz {
            high += power;
        }
    }
    if total > 0.0 { high / total } else { 0.0 }
}

/// `plant` with its inertia (rotor, links, payload) and friction scaled.
pub fn perturbed(
    plant: &PlantConfig,
    inertia_scale: f64,
    friction_scale: f64,
    robot: &RobotDescription,
) -> PlantConfig {
    let mut p = plant.clone();
    p.name = format!(
        "{} (inertia ×{inertia_scale}, friction ×{friction_scale})",
        plant.name
    );
    p.inertia.rotor_inertia_scale *= inertia_scale;
    p.inertia.active_link_scale *= inertia_scale;
    p.inertia.passive_link_scale *= inertia_scale;
    p.inertia.payload_kg *= inertia_scale;
    p.friction = match p.friction {
        PlantFriction::None => PlantFriction::None,
        PlantFriction::Nominal => {
            let mut f = robot.joint_friction();
            f.coulomb_nm = f.coulomb_nm.map(|v| v * friction_scale);
            f.viscous_nm_s_per_rad = f.viscous_nm_s_per_rad.map(|v| v * friction_scale);
            PlantFriction::CoulombViscous(f)
        }
        PlantFriction::CoulombViscous(mut f) => {
            f.coulomb_nm = f.coulomb_nm.map(|v| v * friction_scale);
            f.viscous_nm_s_per_rad = f.viscous_nm_s_per_rad.map(|v| v * friction_scale);
            PlantFriction::CoulombViscous(f)
        }
        PlantFriction::Stribeck(mut f) => {
            f.coulomb_nm *= friction_scale;
            f.static_nm *= friction_scale;
            f.viscous_nm_s_per_rad *= friction_scale;
            PlantFriction::Stribeck(f)
        }
    };
    p
}

/// The four corners of ±`fraction` in inertia and friction.
pub fn corners(plant: &PlantConfig, fraction: f64, robot: &RobotDescription) -> Vec<PlantConfig> {
    let mut out = Vec::new();
    for inertia in [1.0 - fraction, 1.0 + fraction] {
        for friction in [1.0 - fraction, 1.0 + fraction] {
            out.push(perturbed(plant, inertia, friction, robot));
        }
    }
    out
}

/// Runs gains on plants, in parallel, counting runs.
#[derive(Debug)]
pub struct Evaluator {
    /// The robot (the controllers' model).
    pub robot: RobotDescription,
    /// The trajectory tuned for.
    pub trajectory: Trajectory,
    /// Period and the hold after the trajectory.
    pub experiment: ExperimentConfig,
    /// Worker threads.
    pub threads: usize,
    /// When set, every run not yet begun is skipped (scored unstable, `cancelled`), so a
    /// cancelled tuning job ends within one simulation per worker.
    pub cancel: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    runs: AtomicUsize,
}

impl Evaluator {
    /// An evaluator for `trajectory` on `robot` with `threads` workers.
    pub fn new(robot: RobotDescription, trajectory: Trajectory, threads: usize) -> Self {
        Self {
            robot,
            trajectory,
            experiment: ExperimentConfig {
                // A short hold after the path shows whether it settles or rings.
                extra_time_s: 0.2,
                ..ExperimentConfig::default()
            },
            threads: threads.max(1),
            cancel: None,
            runs: AtomicUsize::new(0),
        }
    }

    /// Whether the work it is part of was cancelled.
    pub fn cancelled(&self) -> bool {
        self.cancel
            .as_ref()
            .is_some_and(|c| c.load(Ordering::Acquire))
    }

    /// Simulated runs so far.
    pub fn runs(&self) -> usize {
        self.runs.load(Ordering::Relaxed)
    }

    /// The robot's torque limit [N·m].
    pub fn torque_limit_nm(&self) -> f64 {
        self.robot.limits.torque_nm
    }

    /// One run.
    pub fn score(&self, gains: ControllerGains, plant: &PlantConfig) -> Score {
        self.runs.fetch_add(1, Ordering::Relaxed);
        let mut score = Score {
            gains,
            rms_error_m: [f64::INFINITY; 2],
            max_error_m: [f64::INFINITY; 2],
            max_error_rate_m_s: [f64::INFINITY; 2],
            peak_torque_nm: [f64::INFINITY; 3],
            oscillation: 1.0,
            max_lyapunov: f64::INFINITY,
            stable: false,
            failure: None,
            errors_m: Vec::new(),
        };
        if let Err(e) = gains.validate() {
            score.failure = Some(e.to_string());
            return score;
        }
        if self.cancelled() {
            score.failure = Some("cancelled".into());
            return score;
        }
        let run = match experiment::run(
            &self.robot,
            plant,
            ControllerConfig::new(gains),
            &self.trajectory,
            &self.experiment,
        ) {
            Ok(run) => run,
            Err(e) => {
                score.failure = Some(e.to_string());
                return score;
            }
        };
        let m = run.metrics;
        score.rms_error_m = m.rms_error_m;
        score.max_error_m = m.max_error_m;
        score.peak_torque_nm = m.peak_torque_nm;
        let mut rate = [0.0f64; 2];
        let mut v_max = 0.0f64;
        for s in &run.samples {
            let e_dot = s.reference.velocity_m_s - s.velocity_m_s;
            rate[0] = rate[0].max(e_dot.x.abs());
            rate[1] = rate[1].max(e_dot.y.abs());
            v_max = v_max.max(s.control.lyapunov);
        }
        score.max_error_rate_m_s = rate;
        score.max_lyapunov = v_max;
        // Ringing after the first 50 ms (the start transient is not an oscillation).
        let skip = (0.05 / self.experiment.period_s) as usize;
        let tail = &run.samples[skip.min(run.samples.len())..];
        let ex: Vec<f64> = tail.iter().map(|s| s.error_m.x).collect();
        let ey: Vec<f64> = tail.iter().map(|s| s.error_m.y).collect();
        let p = self.experiment.period_s;
        score.oscillation = energy_above(&ex, p, OSCILLATION_CUTOFF_HZ).max(energy_above(
            &ey,
            p,
            OSCILLATION_CUTOFF_HZ,
        ));
        score.errors_m = run
            .samples
            .iter()
            .map(|s| (s.t_s, [s.error_m.x, s.error_m.y]))
            .collect();
        let bounded = m.max_error_m.iter().all(|e| *e < MAX_STABLE_ERROR_M);
        score.stable = bounded && v_max.is_finite();
        if !score.stable {
            score.failure = Some(format!(
                "errors up to {:.2} mm, V up to {v_max:.3e}",
                m.max_error_m[0].max(m.max_error_m[1]) * 1e3
            ));
        }
        score
    }

    /// Many runs, spread over the worker threads; the scores in the jobs' order.
    pub fn score_all(&self, jobs: &[(ControllerGains, &PlantConfig)]) -> Vec<Score> {
        let next = AtomicUsize::new(0);
        let mut out: Vec<Option<Score>> = vec![None; jobs.len()];
        std::thread::scope(|scope| {
            let workers: Vec<_> = (0..self.threads.min(jobs.len()).max(1))
                .map(|_| {
                    scope.spawn(|| {
                        let mut done = Vec::new();
                        loop {
                            let k = next.fetch_add(1, Ordering::Relaxed);
                            let Some((gains, plant)) = jobs.get(k) else {
                                break;
                            };
                            done.push((k, self.score(*gains, plant)));
                        }
                        done
                    })
                })
                .collect();
            for w in workers {
                for (k, s) in w.join().expect("a tuning worker panicked") {
                    out[k] = Some(s);
                }
            }
        });
        out.into_iter()
            .map(|s| s.expect("every job scored"))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn energy_above_a_cutoff_separates_slow_from_fast_components() {
        let period = 0.002;
        let signal = |f_hz: f64| -> Vec<f64> {
            (0..1000)
                .map(|k| (std::f64::consts::TAU * f_hz * k as f64 * period).sin())
                .collect()
        };
        assert!(energy_above(&signal(2.0), period, 12.0) < 0.01);
        assert!(energy_above(&signal(25.0), period, 12.0) > 0.99);
        let mixed: Vec<f64> = signal(2.0)
            .iter()
            .zip(signal(25.0))
            .map(|(a, b)| a + b)
            .collect();
        let share = energy_above(&mixed, period, 12.0);
        assert!((share - 0.5).abs() < 0.02, "{share}");
    }
}
