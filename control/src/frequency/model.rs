//! Trident's own linear model of the control loop around a hold point: what a
//! frequency-response measurement should find.
//!
//! **Plant.** Linearised at rest at the hold point, the task-space dynamics are M·ẍ = F with
//! M = Me(hold) (2×2; Ce·q̇ is quadratic in the speed and vanishes). The force is held over
//! each period h (zero-order hold), so the exact discretisation of the double integrator is
//!
//! ```text
//! x(k+1) = x(k) + h·v(k) + (h²/2)·M⁻¹F(k−d)      v(k+1) = v(k) + h·M⁻¹F(k−d)
//! X(z) = (h²/2)·(z+1)/(z−1)²·z^(−d)·M⁻¹F(z)
//! ```
//! where d is the plant's actuation delay in periods (`actuation.delay_cycles`: the torque
//! computed at cycle k is applied over period k + d).
//!
//! **Timing**, as [`ClosedLoop::cycle`](crate::experiment::ClosedLoop::cycle) runs it: at cycle
//! k the encoders are read (the position x(k) at t = kh), the estimator turns them into x̂(k)
//! and v̂(k), the reference r(k) and the injected force d(k) are sampled at t = kh, the
//! controller computes F(k) = K·(r(k) − x̂(k)) − D·v̂(k) + d(k), and the plant integrates over
//! [kh, (k+1)h) with the torque the delay line releases. A measurement's input and output at
//! cycle k are r(k) (or d(k)) and x̂(k), so the model's transfer functions relate exactly those.
//!
//! **Velocity.** Exact (a drive with joint-rate feedback: v̂(k) = v(k), which the ZOH makes
//! V = 2(z−1)/(h(z+1))·X), or the estimator's backward difference of the encoder angles,
//! optionally through its first-order low-pass at `cutoff_hz`
//! (α = 1 − e^{−2π·fc·h}; see [`crate::estimation`]): V = α/(1 − (1−α)z⁻¹)·(1 − z⁻¹)/h·X.
//! Joint rates map to task rates linearly at the hold, so filtering joint rates is filtering
//! task rates. Encoder quantization and noise are left out.
//!
//! **Controller gains** (F = K·e + D·ė as a task force; τ = T_K·e + T_D·ė as joint torques):
//! - CT: K = M·Klp, D = M·Kld (τ = (Sᵀ)⁺·F);
//! - NCT: the same with the nonlinear gains taken at the excitation's amplitude — kp(e) at
//!   |e| = `error_amplitude_m` (kp·|e|^(a1−1), or its linear-zone value kp·d1^(a1−1) inside d1)
//!   and kd at its small-rate value kd·d2^(a2−1). This is a describing approximation: NCT's
//!   response depends on the amplitude, and the model is only right near the amplitude used
//!   ([`LoopModel::amplitude_dependent`], [`LoopModel::error_amplitude_m`]);
//! - APD: K = Kp, D = Kd (a force law), τ = (Sᵀ)⁺·F;
//! - PD, NPD (joint space): linearised through S at the hold, τ = Kp·S·e − Kd·S·v̂, so
//!   K = SᵀKpS, D = SᵀKdS; NPD's gains at the joint errors a task error of `error_amplitude_m`
//!   can cause at most (|e_i| = amplitude·‖S_i‖).
//!
//! Friction is left out: CT and NCT compensate the model's friction, which the `ideal` plant
//! has exactly; what another plant's friction differs by (and its Coulomb part reversing inside
//! the hold) shows up as a difference between measurement and model, and as lower coherence.
//! The closed loop is then, with P = (h²/2)(z+1)/(z−1)²·z^(−d) and W the velocity's transfer,
//!
//! ```text
//! X = (I + P·M⁻¹·(K + D·W))⁻¹ · P·M⁻¹ · (K·R + Dist)
//! ```
//! [`LoopModel::closed_loop`] is its diagonal element x_a/r_a (T), [`LoopModel::disturbance`]
//! x_a/d_a [m/N].

use std::f64::consts::TAU;

use nalgebra::{Complex, Matrix2, Matrix3x2, Vector2, Vector3};

use super::FrequencyError;
use super::margins::{LoopFigures, loop_figures, open_loop};
use super::signal::{InjectionInput, TaskAxis};
use crate::controller::{ControllerConfig, ControllerGains, ControllerKind, FrictionPlacement};
use crate::dynamics::Evaluation;
use crate::estimation::{EstimatorConfig, VelocitySource};
use crate::npd::gain;
use crate::plant::PlantConfig;
use crate::robot::RobotModel;
use crate::trajectory::InjectionPath;

type C = Complex<f64>;

/// Lowest frequency of [`LoopModel::figures`]'s grid [Hz].
pub const MODEL_GRID_F_MIN_HZ: f64 = 0.05;
/// Highest frequency of [`LoopModel::figures`]'s grid, as a fraction of the control rate.
pub const MODEL_GRID_F_MAX_PER_RATE: f64 = 0.45;
/// Points per decade of [`LoopModel::figures`]'s grid.
pub const MODEL_GRID_POINTS_PER_DECADE: usize = 400;

/// Where the controller's velocity comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VelocityModel {
    /// The plant's own rates at the sample (joint-rate feedback).
    Exact,
    /// Backward differences of the encoder angles, through a first-order low-pass at
    /// `cutoff_hz` when set.
    Differenced {
        /// The estimator's low-pass cut-off [Hz]; `None`: raw differences.
        cutoff_hz: Option<f64>,
    },
}

impl VelocityModel {
    /// The velocity the estimator configured as `estimator` makes of `plant`'s encoders.
    pub fn of(plant: &PlantConfig, estimator: &EstimatorConfig) -> Self {
        Self::of_drive(plant.encoder.joint_rate_feedback, estimator)
    }

    /// The velocity the estimator configured as `estimator` makes of a drive that reports
    /// joint rates (`rate_feedback`) or not.
    pub fn of_drive(rate_feedback: bool, estimator: &EstimatorConfig) -> Self {
        if rate_feedback && estimator.velocity == VelocitySource::Auto {
            Self::Exact
        } else {
            Self::Differenced {
                cutoff_hz: estimator.cutoff_hz.filter(|c| *c > 0.0),
            }
        }
    }
}

/// The linear discrete model of the loop around a hold point (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopModel {
    mass: Matrix2<f64>,
    plant_mass: Matrix2<f64>,
    stiffness: Matrix2<f64>,
    damping: Matrix2<f64>,
    torque_stiffness: Matrix3x2<f64>,
    torque_damping: Matrix3x2<f64>,
    distribution: Matrix3x2<f64>,
    velocity_map: Matrix3x2<f64>,
    period_s: f64,
    delay_cycles: usize,
    velocity: VelocityModel,
    error_amplitude_m: f64,
    kind: ControllerKind,
    friction: FrictionPlacement,
    amplitude_dependent: bool,
}

impl LoopModel {
    /// The loop of `controller` on `model` around `hold_m`, every `period_s`, with the plant's
    /// actuation delay `delay_cycles`, the velocity `velocity`, and nonlinear gains taken at an
    /// error of `error_amplitude_m` [m] (ignored by the linear laws).
    pub fn new(
        model: &RobotModel,
        controller: &ControllerConfig,
        hold_m: Vector2<f64>,
        period_s: f64,
        delay_cycles: usize,
        velocity: VelocityModel,
        error_amplitude_m: f64,
    ) -> Result<Self, FrequencyError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(FrequencyError::invalid(
                "period_s",
                format!("must be finite and positive, got {period_s}"),
            ));
        }
        if !(error_amplitude_m.is_finite() && error_amplitude_m >= 0.0) {
            return Err(FrequencyError::invalid(
                "amplitude",
                format!("must be finite and non-negative, got {error_amplitude_m}"),
            ));
        }
        if let VelocityModel::Differenced { cutoff_hz: Some(c) } = velocity
            && !(c.is_finite() && c > 0.0)
        {
            return Err(FrequencyError::invalid(
                "cutoff_hz",
                format!("must be finite and positive, got {c}"),
            ));
        }
        controller
            .validate()
            .map_err(|e| FrequencyError::invalid(format!("gains.{}", e.field), e.reason))?;
        let mut eval = Evaluation::default();
        model
            .dynamics
            .evaluate(&hold_m, &Vector2::zeros(), &mut eval)
            .map_err(|e| FrequencyError::invalid("at", format!("the hold point: {e}")))?;
        let (mass, s) = (eval.mass, eval.velocity_map);
        let distribution = eval.torque_distribution();
        let a = error_amplitude_m;
        let diag2 = |v: [f64; 2]| Matrix2::from_diagonal(&Vector2::from(v));
        let diag3 = |v: [f64; 3]| nalgebra::Matrix3::from_diagonal(&Vector3::from(v));
        let (torque_stiffness, torque_damping, amplitude_dependent) = match controller.gains {
            ControllerGains::Ct(g) => (
                distribution * mass * diag2(g.klp),
                distribution * mass * diag2(g.kld),
                false,
            ),
            ControllerGains::Nct(axes) => {
                let kp = axes.map(|x| gain(x.kp, a, x.a1, x.d1));
                let kd = axes.map(|x| gain(x.kd, 0.0, x.a2, x.d2));
                let nonlinear = axes.iter().any(|x| x.a1 != 1.0 || x.a2 != 1.0);
                (
                    distribution * mass * diag2(kp),
                    distribution * mass * diag2(kd),
                    nonlinear,
                )
            }
            ControllerGains::Apd(g) => (
                distribution * diag2(g.kp),
                distribution * diag2(g.kd),
                false,
            ),
            ControllerGains::Pd(g) => (diag3(g.kp) * s, diag3(g.kd) * s, false),
            ControllerGains::Npd(axes) => {
                let kp = [0, 1, 2].map(|i| {
                    let joint_error = a * s.row(i).norm();
                    gain(axes[i].kp, joint_error, axes[i].a1, axes[i].d1)
                });
                let kd = axes.map(|x| gain(x.kd, 0.0, x.a2, x.d2));
                let nonlinear = axes.iter().any(|x| x.a1 != 1.0 || x.a2 != 1.0);
                (diag3(kp) * s, diag3(kd) * s, nonlinear)
            }
        };
        Ok(Self {
            mass,
            plant_mass: mass,
            stiffness: s.transpose() * torque_stiffness,
            damping: s.transpose() * torque_damping,
            torque_stiffness,
            torque_damping,
            distribution,
            velocity_map: s,
            period_s,
            delay_cycles,
            velocity,
            error_amplitude_m,
            kind: controller.gains.kind(),
            friction: controller.friction_placement(),
            amplitude_dependent,
        })
    }

    /// The model for measuring `path` on a plant with actuation delay `delay_cycles` and
    /// velocity `velocity`: nonlinear gains at the path's error amplitude — the signal's
    /// amplitude for a reference injection; for a force, the amplitude times the largest
    /// |x/d| over the band of the model with its small-error gains.
    pub fn for_injection(
        model: &RobotModel,
        controller: &ControllerConfig,
        path: &InjectionPath,
        period_s: f64,
        delay_cycles: usize,
        velocity: VelocityModel,
    ) -> Result<Self, FrequencyError> {
        let build = |amplitude| {
            Self::new(
                model,
                controller,
                path.hold_m,
                period_s,
                delay_cycles,
                velocity,
                amplitude,
            )
        };
        match path.input {
            InjectionInput::Reference => build(path.signal.amplitude),
            InjectionInput::Force => {
                let small = build(0.0)?;
                if !small.amplitude_dependent {
                    return Ok(small);
                }
                let grid =
                    super::welch::log_frequencies(path.signal.f_min_hz, path.signal.f_max_hz, 50);
                let peak = grid
                    .iter()
                    .map(|f| small.disturbance(path.axis, *f).norm())
                    .fold(0.0, f64::max);
                build(path.signal.amplitude * peak)
            }
        }
    }

    /// The same loop on a plant whose task-space mass at the hold differs from the
    /// controller's model (e.g. [`PlantConfig::true_dynamics`] evaluated there): the
    /// controller's gains stay as they were.
    pub fn with_plant_mass(mut self, plant_mass: Matrix2<f64>) -> Self {
        self.plant_mass = plant_mass;
        self
    }

    /// Control period [s].
    pub fn period_s(&self) -> f64 {
        self.period_s
    }
    /// Actuation delay [periods].
    pub fn delay_cycles(&self) -> usize {
        self.delay_cycles
    }
    /// The velocity model.
    pub fn velocity(&self) -> VelocityModel {
        self.velocity
    }
    /// The controller's law.
    pub fn kind(&self) -> ControllerKind {
        self.kind
    }
    /// Where the controller puts its friction compensation (not part of the linear model).
    pub fn friction(&self) -> FrictionPlacement {
        self.friction
    }
    /// Whether the gains depend on the error (NCT, NPD with exponents ≠ 1): then the response
    /// depends on the amplitude and the model holds near [`error_amplitude_m`](Self::error_amplitude_m) only.
    pub fn amplitude_dependent(&self) -> bool {
        self.amplitude_dependent
    }
    /// The error amplitude the nonlinear gains were taken at [m].
    pub fn error_amplitude_m(&self) -> f64 {
        self.error_amplitude_m
    }
    /// Me at the hold point (the controller's model) [kg].
    pub fn mass(&self) -> Matrix2<f64> {
        self.mass
    }
    /// The plant's task-space mass the model integrates [kg].
    pub fn plant_mass(&self) -> Matrix2<f64> {
        self.plant_mass
    }
    /// The task-space stiffness K [N/m].
    pub fn stiffness(&self) -> Matrix2<f64> {
        self.stiffness
    }
    /// The task-space damping D [N·s/m].
    pub fn damping(&self) -> Matrix2<f64> {
        self.damping
    }
    /// S at the hold point (task velocity → joint rates).
    pub fn velocity_map(&self) -> Matrix3x2<f64> {
        self.velocity_map
    }
    /// (Sᵀ)⁺ at the hold point (task force → joint torques).
    pub fn distribution(&self) -> Matrix3x2<f64> {
        self.distribution
    }

    /// x_axis / r_axis at `f_hz`: the closed loop T.
    pub fn closed_loop(&self, axis: TaskAxis, f_hz: f64) -> Complex<f64> {
        let a = axis.index();
        self.response_vector(InjectionInput::Reference, axis, f_hz)[a]
    }

    /// x_axis / d_axis at `f_hz` [m/N]: the disturbance response.
    pub fn disturbance(&self, axis: TaskAxis, f_hz: f64) -> Complex<f64> {
        let a = axis.index();
        self.response_vector(InjectionInput::Force, axis, f_hz)[a]
    }

    /// L = T/(1 − T) on `axis` at `f_hz` (the open loop a reference injection measures).
    pub fn open_loop(&self, axis: TaskAxis, f_hz: f64) -> Complex<f64> {
        open_loop(self.closed_loop(axis, f_hz))
    }

    /// x_axis per unit of `input` on `axis` at `f_hz` (T, or x/d [m/N]).
    pub fn response(&self, input: InjectionInput, axis: TaskAxis, f_hz: f64) -> Complex<f64> {
        self.response_vector(input, axis, f_hz)[axis.index()]
    }

    /// [`response`](Self::response) at each of `frequencies_hz`.
    pub fn responses(
        &self,
        input: InjectionInput,
        axis: TaskAxis,
        frequencies_hz: &[f64],
    ) -> Vec<Complex<f64>> {
        frequencies_hz
            .iter()
            .map(|f| self.response(input, axis, *f))
            .collect()
    }

    /// Both axes' positions per unit of `input` on `axis` at `f_hz` (the column of the 2×2
    /// transfer matrix; the off-axis element is the coupling).
    pub fn response_vector(
        &self,
        input: InjectionInput,
        axis: TaskAxis,
        f_hz: f64,
    ) -> Vector2<Complex<f64>> {
        self.solve(input, axis, f_hz).0
    }

    /// The commanded joint torques per unit of `input` on `axis` at `f_hz` [N·m per m or N]
    /// (before the delay, as the controller outputs them).
    pub fn torque_vector(
        &self,
        input: InjectionInput,
        axis: TaskAxis,
        f_hz: f64,
    ) -> Vector3<Complex<f64>> {
        self.solve(input, axis, f_hz).1
    }

    /// Position and torque columns at `f_hz`.
    fn solve(
        &self,
        input: InjectionInput,
        axis: TaskAxis,
        f_hz: f64,
    ) -> (Vector2<Complex<f64>>, Vector3<Complex<f64>>) {
        let h = self.period_s;
        let one = C::new(1.0, 0.0);
        let z = C::from_polar(1.0, TAU * f_hz * h);
        let z_inv = one / z;
        let delay = z_inv.powu(self.delay_cycles as u32);
        let p = (z + one) / ((z - one) * (z - one)) * (0.5 * h * h) * delay;
        let w = match self.velocity {
            VelocityModel::Exact => (z - one) / (z + one) * (2.0 / h),
            VelocityModel::Differenced { cutoff_hz } => {
                let alpha = cutoff_hz.map_or(1.0, |fc| 1.0 - (-TAU * fc * h).exp());
                (one - z_inv) / h * alpha / (one - z_inv * (1.0 - alpha))
            }
        };
        let cx = |m: &Matrix2<f64>| m.map(|v| C::new(v, 0.0));
        let m_inv = cx(&self.plant_mass.try_inverse().unwrap_or_else(Matrix2::zeros));
        let (k, d) = (cx(&self.stiffness), cx(&self.damping));
        let system = Matrix2::<C>::identity() + m_inv * (k + d * w) * p;
        let unit = {
            let mut u = Vector2::<C>::zeros();
            u[axis.index()] = one;
            u
        };
        let drive = match input {
            InjectionInput::Reference => k * unit,
            InjectionInput::Force => unit,
        };
        let x = system
            .try_inverse()
            .map_or_else(Vector2::zeros, |inv| inv * (m_inv * drive * p));
        let tk = self.torque_stiffness.map(|v| C::new(v, 0.0));
        let td = self.torque_damping.map(|v| C::new(v, 0.0));
        let torque = match input {
            InjectionInput::Reference => tk * (unit - x) - td * x * w,
            InjectionInput::Force => {
                -(tk * x) - td * x * w + self.distribution.map(|v| C::new(v, 0.0)) * unit
            }
        };
        (x, torque)
    }

    /// The model's loop figures on `axis`, from T on a dense grid from
    /// [`MODEL_GRID_F_MIN_HZ`] to [`MODEL_GRID_F_MAX_PER_RATE`]/period, so that its margins
    /// exist for any stable loop.
    pub fn figures(&self, axis: TaskAxis) -> LoopFigures {
        let f = super::welch::log_frequencies(
            MODEL_GRID_F_MIN_HZ,
            MODEL_GRID_F_MAX_PER_RATE / self.period_s,
            MODEL_GRID_POINTS_PER_DECADE,
        );
        let t = self.responses(InjectionInput::Reference, axis, &f);
        loop_figures(&f, &t, &[])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::RobotDescription;

    fn ct_model(delay: usize, velocity: VelocityModel) -> LoopModel {
        let robot = RobotDescription::default_robot();
        let model = RobotModel::new(&robot);
        LoopModel::new(
            &model,
            &ControllerConfig::new(ControllerGains::CT_PAPER),
            model.home_m,
            0.002,
            delay,
            velocity,
            3e-4,
        )
        .unwrap()
    }

    /// CT decouples the axes: T is the scalar loop of the double integrator with
    /// Klp = 20000, Kld = 150, which a direct simulation of the difference equations confirms.
    #[test]
    fn ct_on_the_ideal_loop_matches_a_simulated_difference_equation() {
        let m = ct_model(0, VelocityModel::Exact);
        let h = 0.002;
        for f in [0.5, 5.0, 20.0, 45.0] {
            // Simulate x'' = Klp(r − x) − Kld v with ZOH, r = cos(ωkh), long enough to settle.
            let (mut x, mut v) = (0.0, 0.0);
            let n = 20_000;
            let w = TAU * f * h;
            let (mut sum_r, mut sum_x) = (C::new(0.0, 0.0), C::new(0.0, 0.0));
            for k in 0..n {
                let r = (w * k as f64).cos();
                if k >= n / 2 {
                    let e = C::from_polar(1.0, -w * k as f64);
                    sum_r += e * r;
                    sum_x += e * x;
                }
                let a = 20000.0 * (r - x) - 150.0 * v;
                x += h * v + 0.5 * h * h * a;
                v += h * a;
            }
            let simulated = sum_x / sum_r;
            let model = m.closed_loop(TaskAxis::X, f);
            assert!(
                (simulated - model).norm() < 2e-3 * model.norm(),
                "{f} Hz: {simulated} vs {model}"
            );
            assert!((m.closed_loop(TaskAxis::Y, f) - model).norm() < 1e-9);
        }
        // Unity at low frequency, with the lag of the damping on the measurement: −ω·Kld/Klp.
        let low = m.closed_loop(TaskAxis::X, 0.05);
        assert!((low.norm() - 1.0).abs() < 1e-4, "{low}");
        let lag = -TAU * 0.05 * 150.0 / 20000.0;
        assert!((low.arg() - lag).abs() < 0.05 * lag.abs(), "{low}");
    }

    #[test]
    fn delay_and_differencing_cost_phase() {
        let ideal = ct_model(0, VelocityModel::Exact);
        let paper = ct_model(1, VelocityModel::Differenced { cutoff_hz: None });
        let (a, b) = (ideal.figures(TaskAxis::X), paper.figures(TaskAxis::X));
        assert!(
            b.phase_margin_deg.unwrap() < a.phase_margin_deg.unwrap(),
            "{a:?} {b:?}"
        );
        assert!(
            b.gain_margin_db.unwrap() < a.gain_margin_db.unwrap(),
            "{a:?} {b:?}"
        );
        assert!(
            a.bandwidth_hz.unwrap() > 20.0 && a.bandwidth_hz.unwrap() < 60.0,
            "{a:?}"
        );
    }

    #[test]
    fn the_disturbance_response_is_the_compliance_at_low_frequency() {
        let m = ct_model(0, VelocityModel::Exact);
        // x/d → K⁻¹ as f → 0 (K = Me·Klp), off-diagonal coupling included.
        let k_inv = m.stiffness().try_inverse().unwrap();
        let col = m.response_vector(InjectionInput::Force, TaskAxis::X, 0.01);
        assert!((col[0].re - k_inv[(0, 0)]).abs() < 1e-3 * k_inv[(0, 0)].abs());
        assert!((col[1].re - k_inv[(1, 0)]).abs() < 1e-3 * k_inv[(0, 0)].abs());
        // A static force: the feedback settles at −d, so the commanded torque, feedback plus
        // injection, vanishes.
        let tau = m.torque_vector(InjectionInput::Force, TaskAxis::X, 0.01);
        assert!(tau.iter().all(|t| t.norm() < 1e-3), "{tau}");
    }

    #[test]
    fn nct_is_amplitude_dependent_and_stiffer_at_small_amplitude() {
        let robot = RobotDescription::default_robot();
        let model = RobotModel::new(&robot);
        let config = ControllerConfig::new(ControllerGains::NCT_PAPER_1);
        let at = |a| {
            LoopModel::new(
                &model,
                &config,
                model.home_m,
                0.002,
                0,
                VelocityModel::Exact,
                a,
            )
            .unwrap()
        };
        let (small, large) = (at(3e-4), at(3e-3));
        assert!(small.amplitude_dependent());
        assert!(small.stiffness()[(0, 0)] > 1.9 * large.stiffness()[(0, 0)]);
        assert!(!ct_model(0, VelocityModel::Exact).amplitude_dependent());
        // kp·d1^(a1−1) ≈ 20000 inside the linear zone: NCT's small-error gains are CT's.
        let inside = at(1e-4);
        let ct = ct_model(0, VelocityModel::Exact);
        let ratio = inside.stiffness()[(0, 0)] / ct.stiffness()[(0, 0)];
        assert!(
            (ratio - 2400.0 * 3e-4f64.powf(-0.3) / 20000.0).abs() < 1e-9,
            "{ratio}"
        );
    }

    #[test]
    fn joint_space_gains_map_through_s() {
        let robot = RobotDescription::default_robot();
        let model = RobotModel::new(&robot);
        let config = ControllerConfig::new(ControllerGains::default_for(ControllerKind::Pd));
        let m = LoopModel::new(
            &model,
            &config,
            model.home_m,
            0.002,
            0,
            VelocityModel::Exact,
            3e-4,
        )
        .unwrap();
        let s = m.velocity_map();
        assert!((m.stiffness() - s.transpose() * s * 2500.0).norm() < 1e-6);
        let f = m.figures(TaskAxis::Y);
        assert!(f.phase_margin_deg.unwrap() > 20.0, "{f:?}");
    }
}
