//! Frequency-response measurement: the excitation, the estimate, the loop's own linear model
//! beside it, and the figures read off both.
//!
//! A measurement superimposes an excitation ([`ExcitationSignal`]: a logarithmic chirp or a
//! Schroeder multisine, 0.5–50 Hz, 3 × 20 s by default) on a hold point, on one task axis
//! ([`TaskAxis`]), at one of two injection points ([`InjectionInput`]):
//!
//! - `reference`: added to the position reference without its derivatives, so the measurement
//!   is the feedback loop's closed-loop response T = x/r (and, with unity feedback, the open
//!   loop L = T/(1 − T), its margins and crossovers);
//! - `force`: added to the controller's task-space force before it is distributed
//!   ([`Reference::disturbance_n`](crate::Reference::disturbance_n)), measuring the disturbance
//!   response x/d [m/N].
//!
//! The path is a [`Trajectory::Injection`](crate::Trajectory::Injection)
//! ([`InjectionPath`](crate::trajectory::InjectionPath)). [`welch::estimate`] turns the recorded
//! input and output into H1 = P_yx/P_xx with Welch's averaging (Hann, 50 % overlap) and the
//! coherence γ² per frequency; points with γ² below [`COHERENCE_THRESHOLD`] are marked, not
//! dropped. [`LoopModel`] is Trident's own prediction of the same loop: the controller's gains
//! linearised at the hold, the period, the zero-order hold, the plant's delay and the
//! estimator's velocity. [`loop_figures`] reads the −3 dB bandwidth and the resonance peak of T
//! and the margins of L off a sampled response (the model's on a dense grid:
//! [`LoopModel::figures`]). [`check`] predicts a request's excursion, speed and torque and
//! refuses one that would cross a limit, saying which; [`measure_on_plant`] runs it on the
//! simulated plant.
//!
//! Conventions: `bandwidth_hz` is where |T| falls 3 dB below its low-frequency value;
//! `phase_deg` is the phase of x/r (lag negative); `coherence` is γ² ∈ [0, 1]. For NCT (gains
//! that depend on the error) the response depends on the amplitude: the model takes the gains
//! at the amplitude used ([`LoopModel::amplitude_dependent`]).
//!
//! Accuracy (control/tests/frequency_response.rs): CT with the paper's gains on the `ideal`
//! plant at 2 ms, reference injection, the defaults — the measured T agrees with the model
//! within 1 dB and 5° from 0.5 to 50 Hz wherever γ² ≥ 0.95, and the margins within 0.5 dB / 2°.
//!
//! # Example
//! CT on the `ideal` plant, a short chirp on x, against the model:
//! ```
//! use trident_control::frequency::{self, ExcitationSignal, InjectionInput, LoopModel, TaskAxis,
//!     VelocityModel, WelchConfig};
//! use trident_control::trajectory::InjectionPath;
//! use trident_control::{experiment::ExperimentConfig, ControllerConfig, ControllerGains,
//!     PlantConfig, RobotDescription, RobotModel};
//!
//! let robot = RobotDescription::default_robot();
//! let model = RobotModel::new(&robot);
//! let signal = ExcitationSignal {
//!     f_min_hz: 2.0,
//!     f_max_hz: 40.0,
//!     duration_s: 2.0,
//!     averages: 2,
//!     ..ExcitationSignal::default()
//! };
//! let path = InjectionPath::new(model.home_m, InjectionInput::Reference, TaskAxis::X, signal)
//!     .unwrap();
//! let controller = ControllerConfig::new(ControllerGains::CT_PAPER);
//! let config = ExperimentConfig::default();
//! let predicted = LoopModel::for_injection(&model, &controller, &path, config.period_s, 0,
//!     VelocityModel::Exact).unwrap();
//! frequency::check(&model, &path, &predicted,
//!     &trident_control::trajectory::PathLimits::with_margins(robot.margins())).unwrap();
//! let plant = PlantConfig::preset("ideal").unwrap();
//! let measured = frequency::measure_on_plant(&robot, &plant, controller, &path, &config).unwrap();
//! let response = frequency::welch::estimate(&measured.input, &measured.output,
//!     measured.period_s, 2.0, 40.0, 10, &WelchConfig::for_signal(&signal)).unwrap();
//! for (i, f) in response.frequencies_hz.iter().enumerate() {
//!     let t = predicted.closed_loop(TaskAxis::X, *f);
//!     let gap_db = 20.0 * (response.response[i].norm() / t.norm()).log10();
//!     assert!(response.coherence[i] < 0.95 || gap_db.abs() < 1.0, "{f} Hz: {gap_db} dB");
//! }
//! ```

mod margins;
mod measure;
mod model;
mod signal;
pub mod welch;

pub use margins::{LoopFigures, loop_figures, open_loop, unwrapped_phase_deg};
pub use measure::{Measurement, Prediction, check, measure_on_plant};
pub use model::{
    LoopModel, MODEL_GRID_F_MAX_PER_RATE, MODEL_GRID_F_MIN_HZ, MODEL_GRID_POINTS_PER_DECADE,
    VelocityModel,
};
pub use signal::{
    DEFAULT_AVERAGES, DEFAULT_DURATION_S, DEFAULT_F_MAX_HZ, DEFAULT_F_MIN_HZ,
    DEFAULT_FORCE_AMPLITUDE_N, DEFAULT_REFERENCE_AMPLITUDE_M, ExcitationSignal, InjectionInput,
    MAX_AVERAGES, MAX_F_MAX_PER_RATE, MAX_FADE_S, MAX_MULTISINE_TONES, MAX_TOTAL_DURATION_S,
    MIN_PERIODS_OF_F_MIN, MULTISINE_TONES_PER_DECADE, SignalKind, TaskAxis,
};
pub use welch::{
    DEFAULT_POINTS_PER_DECADE, DEFAULT_SEGMENT_PERIODS, FrequencyResponse, WelchConfig,
    log_frequencies,
};

/// Points with γ² below this are marked low-coherence; the accuracy above holds where γ² is at
/// or above it.
pub const COHERENCE_THRESHOLD: f64 = 0.95;

/// Why a measurement request or an estimate was refused. Each names the field or the limit,
/// the value and the bound.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrequencyError {
    /// A parameter out of range.
    #[error("`{field}` {reason}")]
    Invalid {
        /// The parameter, e.g. `f_max_hz` or `amplitude`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The excursion would leave the workspace.
    #[error(
        "the excitation would reach ({x:.4}, {y:.4}) m, out of reach of chain {chain} (lower `amplitude` or move `at`)",
        chain = chain + 1
    )]
    Unreachable {
        /// The point [m].
        x: f64,
        /// The point [m].
        y: f64,
        /// Chain index, 0-based.
        chain: usize,
    },
    /// The excursion would come too close to a singularity.
    #[error(
        "the excitation would reach ({x:.4}, {y:.4}) m, too close to a singularity: min |sin θb| = {min_sin_passive:.3} (required {required_sin_passive:.3}), σmin(U) = {sigma_min_u:.3} (required {required_sigma_u:.3}) (lower `amplitude` or move `at`)"
    )]
    Singularity {
        /// The point [m].
        x: f64,
        /// The point [m].
        y: f64,
        /// min |sin θb| there.
        min_sin_passive: f64,
        /// σmin(U) there.
        sigma_min_u: f64,
        /// The required serial margin.
        required_sin_passive: f64,
        /// The required parallel margin.
        required_sigma_u: f64,
    },
    /// An actuator would need more torque than it may give.
    #[error(
        "the excitation would need about {torque_nm:.2} N·m at actuator {actuator}, above the torque limit {limit_nm} N·m (lower `amplitude` or `f_max_hz`)"
    )]
    TorqueLimit {
        /// The actuator, 1-based.
        actuator: usize,
        /// The predicted peak [N·m].
        torque_nm: f64,
        /// The limit [N·m].
        limit_nm: f64,
    },
    /// The end-effector would move faster than allowed.
    #[error(
        "the excitation would move the end-effector at about {speed_m_s:.4} m/s, above the speed limit {limit_m_s} m/s (lower `amplitude` or `f_max_hz`)"
    )]
    SpeedLimit {
        /// The predicted peak [m/s].
        speed_m_s: f64,
        /// The limit [m/s].
        limit_m_s: f64,
    },
}

impl FrequencyError {
    pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// The H1 estimate of `measurement` for its `signal`: at `points_per_decade` log-spaced
/// frequencies over the band for a chirp, at the tones for a multisine, segmented by
/// [`WelchConfig::for_signal`].
pub fn analyse(
    measurement: &Measurement,
    signal: &ExcitationSignal,
    points_per_decade: usize,
) -> Result<FrequencyResponse, FrequencyError> {
    let frequencies = signal.analysis_frequencies_hz(points_per_decade);
    welch::estimate_at(
        &measurement.input,
        &measurement.output,
        measurement.period_s,
        &frequencies,
        &WelchConfig::for_signal(signal),
    )
}
