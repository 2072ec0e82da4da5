//! The frequency response of the loop, measured: `trident frf` on the simulator and
//! `POST /api/frf` on the live robot (a job that moves it), both through [`FrfRequest`] and
//! [`FrfReport`].
//!
//! An excitation ([`trident_control::frequency`]: a logarithmic chirp or a multisine) is
//! superimposed on a hold point, on one task axis, either on the position reference (no
//! derivative fed forward: the closed loop T = x/r, and from it the open loop L = T/(1 − T)
//! and its margins) or on the task-space force (the disturbance response x/d). The recorded
//! cycles give H1 = P_yx/P_xx with Welch's averaging and the coherence γ²; beside them, the
//! prediction of the loop's own linear model (the gains, the period, the zero-order hold, the
//! plant's delay, the estimator's velocity). The report carries both, the figures of both,
//! and says when the response depends on the amplitude (NCT).
//!
//! # Layout
//! - this file: the request, its checks and defaults, the report.
//! - [`figure`]: the Bode plot (magnitude, phase, coherence) as a PNG.
//! - [`live`]: the job's body on the live robot.

pub mod figure;
pub mod live;

use nalgebra::{Complex, Vector2};
use serde::{Deserialize, Serialize};
use trident_control::frequency::{
    self, COHERENCE_THRESHOLD, ExcitationSignal, FrequencyError, FrequencyResponse, InjectionInput,
    LoopFigures, LoopModel, Measurement, SignalKind, TaskAxis, VelocityModel,
};
use trident_control::trajectory::{InjectionPath, PathLimits};
use trident_control::{ControllerConfig, RobotModel};

/// Points per decade of the analysis (a chirp's; a multisine is analysed at its tones).
pub const POINTS_PER_DECADE: usize = 24;

/// What a measurement asks for (`POST /api/frf`'s body; `trident frf`'s options). Every field
/// but `input` and `axis` has a default.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FrfRequest {
    /// `reference` (T = x/r) or `force` (x/d).
    #[schema(value_type = String, example = "reference")]
    pub input: InjectionInput,
    /// `x` or `y`.
    #[schema(value_type = String, example = "x")]
    pub axis: TaskAxis,
    /// `chirp` (logarithmic; the default) or `multisine`.
    #[serde(default)]
    #[schema(value_type = Option<String>)]
    pub signal: Option<SignalKind>,
    /// Peak of the excitation [m for `reference`, N for `force`] (default 0.3 mm / 15 N).
    #[serde(default)]
    pub amplitude: Option<f64>,
    /// Lowest frequency [Hz] (default 0.5).
    #[serde(default)]
    pub f_min_hz: Option<f64>,
    /// Highest frequency [Hz] (default 50).
    #[serde(default)]
    pub f_max_hz: Option<f64>,
    /// One average [s] (default 20).
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// Averages (default 3).
    #[serde(default)]
    pub averages: Option<usize>,
    /// The hold point [m] (default: the robot's home).
    #[serde(default)]
    pub at_m: Option<[f64; 2]>,
}

impl FrfRequest {
    /// The signal asked for, defaults filled in.
    pub fn signal(&self) -> ExcitationSignal {
        let d = ExcitationSignal::default_for(self.input);
        ExcitationSignal {
            kind: self.signal.unwrap_or(d.kind),
            amplitude: self.amplitude.unwrap_or(d.amplitude),
            f_min_hz: self.f_min_hz.unwrap_or(d.f_min_hz),
            f_max_hz: self.f_max_hz.unwrap_or(d.f_max_hz),
            duration_s: self.duration_s.unwrap_or(d.duration_s),
            averages: self.averages.unwrap_or(d.averages),
        }
    }

    /// The injection path on `model` (the hold defaults to its home); errors name the field.
    pub fn path(&self, model: &RobotModel) -> Result<InjectionPath, String> {
        let hold = self.at_m.map_or(model.home_m, Vector2::from);
        InjectionPath::new(hold, self.input, self.axis, self.signal()).map_err(|e| e.to_string())
    }
}

/// A request checked and ready: the path and the model's prediction of its loop.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// What runs.
    pub path: InjectionPath,
    /// The loop's linear model.
    pub model: LoopModel,
    /// What the model predicts it will do (checked against the limits).
    pub prediction: frequency::Prediction,
    /// What the check changed (a default amplitude lowered to fit the limits).
    pub notes: Vec<String>,
}

/// Where a measurement runs: what its check and its model need besides the request.
#[derive(Debug, Clone, Copy)]
pub struct LoopSetup<'a> {
    /// The model the controller uses.
    pub model: &'a RobotModel,
    /// The controller in effect.
    pub controller: &'a ControllerConfig,
    /// The loop's period [s].
    pub period_s: f64,
    /// The plant's actuation delay [cycles].
    pub delay_cycles: usize,
    /// Where the controller's velocity comes from.
    pub velocity: VelocityModel,
    /// The workspace margins and the speed limit.
    pub limits: PathLimits,
    /// The supervisor's following-error limit [m].
    pub following_error_m: f64,
}

/// Why a request was refused: a limit it would cross (a smaller amplitude may fit), or
/// anything else.
enum Refused {
    Limit(String),
    Invalid(String),
}

/// Check `request` on `setup`: the band against the period, then the predicted excursion,
/// speed and torque against the workspace, the singularity margins and the limits, and the
/// predicted tracking error against [`FOLLOWING_ERROR_SHARE`] of the following-error limit
/// (an excitation that would trip the supervisor is refused before it moves). The error says
/// which. A request that leaves the amplitude to its default gets the largest of 0.75ᵏ times
/// the default (k ≤ 12) that fits, and a note saying so: the defaults work for every law.
pub fn prepare(request: &FrfRequest, setup: &LoopSetup<'_>) -> Result<Prepared, String> {
    let first = match prepare_at(request, setup) {
        Ok(p) => return Ok(p),
        Err(Refused::Invalid(e)) => return Err(e),
        Err(Refused::Limit(e)) if request.amplitude.is_some() => return Err(e),
        Err(Refused::Limit(e)) => e,
    };
    let default = request.signal().amplitude;
    let mut amplitude = default;
    for _ in 0..12 {
        amplitude *= 0.75;
        let lowered = FrfRequest {
            amplitude: Some(amplitude),
            ..request.clone()
        };
        match prepare_at(&lowered, setup) {
            Ok(mut p) => {
                p.notes.push(format!(
                    "the default amplitude {} would cross a limit ({first}); lowered to {}",
                    amplitude_text(default, request.input),
                    amplitude_text(amplitude, request.input)
                ));
                return Ok(p);
            }
            Err(Refused::Limit(_)) => continue,
            Err(Refused::Invalid(e)) => return Err(e),
        }
    }
    Err(first)
}

fn prepare_at(request: &FrfRequest, setup: &LoopSetup<'_>) -> Result<Prepared, Refused> {
    let invalid = |e: String| Refused::Invalid(e);
    let path = request.path(setup.model).map_err(invalid)?;
    path.signal
        .validate(setup.period_s)
        .map_err(|e| invalid(e.to_string()))?;
    let loop_model = LoopModel::for_injection(
        setup.model,
        setup.controller,
        &path,
        setup.period_s,
        setup.delay_cycles,
        setup.velocity,
    )
    .map_err(|e| invalid(e.to_string()))?;
    let prediction =
        frequency::check(setup.model, &path, &loop_model, &setup.limits).map_err(|e| match e {
            FrequencyError::Invalid { .. } => Refused::Invalid(e.to_string()),
            _ => Refused::Limit(e.to_string()),
        })?;
    let error_m = predicted_error_m(&path, &loop_model);
    // With room for what the linear model leaves out (friction, the plant's differences).
    if error_m > FOLLOWING_ERROR_SHARE * setup.following_error_m {
        return Err(Refused::Limit(format!(
            "the excitation would leave a tracking error of about {:.3} mm, above {:.0} % of the following-error limit {:.3} mm (limits.following_error_m): lower `amplitude` or `f_max_hz`",
            error_m * 1e3,
            FOLLOWING_ERROR_SHARE * 100.0,
            setup.following_error_m * 1e3
        )));
    }
    Ok(Prepared {
        path,
        model: loop_model,
        prediction,
        notes: Vec::new(),
    })
}

/// Share of the following-error limit a predicted tracking error may use.
pub const FOLLOWING_ERROR_SHARE: f64 = 0.7;

/// The largest tracking error the model predicts over the band [m]: A·max|1 − T| for a
/// reference injection (r − x), A·max|x/d| for a force (the hold is the reference).
pub fn predicted_error_m(path: &InjectionPath, model: &LoopModel) -> f64 {
    let f = frequency::log_frequencies(path.signal.f_min_hz, path.signal.f_max_hz, 50);
    let one = Complex::new(1.0, 0.0);
    let peak = f
        .iter()
        .map(|f| match path.input {
            InjectionInput::Reference => (one - model.closed_loop(path.axis, *f)).norm(),
            InjectionInput::Force => model.disturbance(path.axis, *f).norm(),
        })
        .fold(0.0, f64::max);
    path.signal.peak() * peak
}

/// An amplitude as people read it: millimetres for a reference, newtons for a force.
pub fn amplitude_text(amplitude: f64, input: InjectionInput) -> String {
    match input {
        InjectionInput::Reference => format!("{:.3} mm", amplitude * 1e3),
        InjectionInput::Force => format!("{amplitude:.2} N"),
    }
}

/// A measured frequency response with the model's beside it: `trident frf --json`, the job's
/// result, `GET /api/frf`'s items. Magnitudes are of x/r (dB) or x/d (dB re 1 m/N); phases in
/// degrees, lag negative, unwrapped from the lowest frequency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct FrfReport {
    /// The job that measured it (none offline).
    pub id: Option<String>,
    /// When it finished [ms since the Unix epoch].
    pub finished_unix_ms: u64,
    /// Where the excitation entered.
    #[schema(value_type = String)]
    pub input: InjectionInput,
    /// The excited axis.
    #[schema(value_type = String)]
    pub axis: TaskAxis,
    /// The control law (`ct`, `nct`, …).
    pub controller: String,
    /// Its gains (as `GET /api/controller` gives them).
    #[schema(value_type = Object)]
    pub gains: serde_json::Value,
    /// The gains version in effect (live).
    pub gains_version: Option<u64>,
    /// The excitation's peak, in `amplitude_unit`.
    pub amplitude: f64,
    /// `m` (reference) or `N` (force).
    pub amplitude_unit: String,
    /// Whether the loop's response depends on the amplitude (NCT's, NPD's nonlinear gains):
    /// then this is the response at this amplitude only.
    pub amplitude_dependent: bool,
    /// What to keep in mind reading it.
    pub notes: Vec<String>,
    /// `chirp` or `multisine`.
    #[schema(value_type = String)]
    pub signal: SignalKind,
    /// The band [Hz].
    pub f_min_hz: f64,
    /// The band [Hz].
    pub f_max_hz: f64,
    /// One average [s].
    pub duration_s: f64,
    /// Averages.
    pub averages: usize,
    /// The hold point [m].
    pub at_m: [f64; 2],
    /// The loop's period [s].
    pub period_s: f64,
    /// The actuation delay the model assumed [cycles].
    pub delay_cycles: usize,
    /// The plant (offline) or the drive (live).
    pub plant: String,
    /// Cycles recorded.
    pub cycles: usize,
    /// Welch segments averaged (Hann window, 50 % overlap).
    pub segments: usize,
    /// The coherence below which a point is marked.
    pub coherence_threshold: f64,
    /// Largest |τ| per actuator during the measurement [N·m].
    pub peak_torque_nm: [f64; 3],
    /// The analysis frequencies [Hz].
    pub frequencies_hz: Vec<f64>,
    /// |H| [dB].
    pub magnitude_db: Vec<f64>,
    /// ∠H [°].
    pub phase_deg: Vec<f64>,
    /// γ² ∈ [0, 1].
    pub coherence: Vec<f64>,
    /// γ² below the threshold (marked, not hidden).
    pub low_coherence: Vec<bool>,
    /// The model's |H| [dB].
    pub model_magnitude_db: Vec<f64>,
    /// The model's ∠H [°].
    pub model_phase_deg: Vec<f64>,
    /// The measurement's figures (reference injection; null where the crossing is outside the
    /// band or has too little coherence): `bandwidth_hz` (−3 dB of T), `resonance_peak_db`,
    /// `gain_margin_db`, `phase_margin_deg`, `crossover_hz`, `phase_crossover_hz` of
    /// L = T/(1 − T), at the top level of the report.
    #[serde(flatten)]
    pub measured: LoopFigures,
    /// The model's figures (on a dense grid to the Nyquist band, so they always exist).
    pub model: LoopFigures,
}

/// What the report says of where it was measured.
#[derive(Debug, Clone)]
pub struct Context {
    /// The control law's name.
    pub controller: String,
    /// The gains as JSON.
    pub gains: serde_json::Value,
    /// The gains version (live).
    pub gains_version: Option<u64>,
    /// The plant or drive.
    pub plant: String,
    /// The job's id (live).
    pub id: Option<String>,
}

/// The report of `measurement` of `prepared`: the estimate, the model at the same
/// frequencies, the figures of both.
pub fn report(
    prepared: &Prepared,
    measurement: &Measurement,
    context: Context,
) -> Result<FrfReport, String> {
    let path = &prepared.path;
    let response: FrequencyResponse =
        frequency::analyse(measurement, &path.signal, POINTS_PER_DECADE)
            .map_err(|e| e.to_string())?;
    let f = &response.frequencies_hz;
    // With one segment γ² is 1 by construction: nothing tells noise from response.
    let single = response.segments < 2;
    let usable = if single {
        vec![false; response.frequencies_hz.len()]
    } else {
        response.usable(COHERENCE_THRESHOLD)
    };
    let model: Vec<Complex<f64>> = prepared.model.responses(path.input, path.axis, f);
    let db = |h: &[Complex<f64>]| {
        h.iter()
            .map(|h| 20.0 * h.norm().log10())
            .collect::<Vec<_>>()
    };
    // Margins are the reference injection's: a disturbance response has none.
    let (measured, model_figures) = match path.input {
        InjectionInput::Reference => (
            frequency::loop_figures(f, &response.response, &usable),
            prepared.model.figures(path.axis),
        ),
        InjectionInput::Force => (LoopFigures::default(), LoopFigures::default()),
    };
    let mut notes = prepared.notes.clone();
    if prepared.model.amplitude_dependent() {
        notes.push(format!(
            "{}'s gains depend on the error: this is the response at an amplitude of {}; the model takes the gains at an error of {:.3} mm",
            context.controller.to_uppercase(),
            amplitude_text(path.signal.amplitude, path.input),
            prepared.model.error_amplitude_m() * 1e3
        ));
    }
    let low = usable.iter().filter(|u| !**u).count();
    if single {
        notes.push(
            "one Welch segment: the coherence cannot be estimated (every point is marked); measure 2 averages or more".into(),
        );
    } else if low > 0 {
        notes.push(format!(
            "{low} of {} points have coherence below {COHERENCE_THRESHOLD} (marked): more averages or a larger amplitude raise it",
            usable.len()
        ));
    }
    if path.input == InjectionInput::Reference && measured.phase_crossover_hz.is_none() {
        notes.push(format!(
            "the open loop's phase does not reach −180° below {} Hz: no gain margin is measured in this band (raise f_max_hz)",
            path.signal.f_max_hz
        ));
    }
    Ok(FrfReport {
        id: context.id,
        finished_unix_ms: crate::telemetry::unix_now_ms(),
        input: path.input,
        axis: path.axis,
        controller: context.controller,
        gains: context.gains,
        gains_version: context.gains_version,
        amplitude: path.signal.amplitude,
        amplitude_unit: path.input.unit().into(),
        amplitude_dependent: prepared.model.amplitude_dependent(),
        notes,
        signal: path.signal.kind,
        f_min_hz: path.signal.f_min_hz,
        f_max_hz: path.signal.f_max_hz,
        duration_s: path.signal.duration_s,
        averages: path.signal.averages,
        at_m: [path.hold_m.x, path.hold_m.y],
        period_s: measurement.period_s,
        delay_cycles: prepared.model.delay_cycles(),
        plant: context.plant,
        cycles: measurement.cycles(),
        segments: response.segments,
        coherence_threshold: COHERENCE_THRESHOLD,
        peak_torque_nm: measurement.peak_torque_nm,
        magnitude_db: response.magnitude_db(),
        phase_deg: response.phase_deg(),
        coherence: response.coherence.clone(),
        low_coherence: usable.iter().map(|u| !u).collect(),
        model_magnitude_db: db(&model),
        model_phase_deg: frequency::unwrapped_phase_deg(&model),
        frequencies_hz: response.frequencies_hz.clone(),
        measured,
        model: model_figures,
    })
}

impl FrfReport {
    /// The CSV: `f_hz,magnitude_db,phase_deg,coherence,low_coherence,model_magnitude_db,model_phase_deg`.
    pub fn csv(&self) -> String {
        use std::fmt::Write;
        let mut out = String::from(
            "f_hz,magnitude_db,phase_deg,coherence,low_coherence,model_magnitude_db,model_phase_deg\n",
        );
        for i in 0..self.frequencies_hz.len() {
            let _ = writeln!(
                out,
                "{},{},{},{},{},{},{}",
                self.frequencies_hz[i],
                self.magnitude_db[i],
                self.phase_deg[i],
                self.coherence[i],
                u8::from(self.low_coherence[i]),
                self.model_magnitude_db[i],
                self.model_phase_deg[i]
            );
        }
        out
    }

    /// The figures, as the command line prints them.
    pub fn summary(&self) -> String {
        let v =
            |x: Option<f64>, unit: &str| x.map_or("—".to_string(), |x| format!("{x:.2} {unit}"));
        let mut s = format!(
            "{} injection on {}, {} at {}, {} × {} s, {}–{} Hz, {} cycles, {} segments\n",
            self.input.name(),
            self.axis.name(),
            self.controller.to_uppercase(),
            amplitude_text(self.amplitude, self.input),
            self.averages,
            self.duration_s,
            self.f_min_hz,
            self.f_max_hz,
            self.cycles,
            self.segments
        );
        if self.input == InjectionInput::Reference {
            s += &format!("{:<22}{:>14}{:>14}\n", "", "measured", "model");
            for (name, m, p, unit) in [
                (
                    "bandwidth (−3 dB)",
                    self.measured.bandwidth_hz,
                    self.model.bandwidth_hz,
                    "Hz",
                ),
                (
                    "resonance peak",
                    self.measured.resonance_peak_db,
                    self.model.resonance_peak_db,
                    "dB",
                ),
                (
                    "gain margin",
                    self.measured.gain_margin_db,
                    self.model.gain_margin_db,
                    "dB",
                ),
                (
                    "phase margin",
                    self.measured.phase_margin_deg,
                    self.model.phase_margin_deg,
                    "°",
                ),
                (
                    "crossover",
                    self.measured.crossover_hz,
                    self.model.crossover_hz,
                    "Hz",
                ),
                (
                    "phase crossover",
                    self.measured.phase_crossover_hz,
                    self.model.phase_crossover_hz,
                    "Hz",
                ),
            ] {
                s += &format!("{name:<22}{:>14}{:>14}\n", v(m, unit), v(p, unit));
            }
        }
        let coherent = self.low_coherence.iter().filter(|l| !**l).count();
        s += &format!(
            "coherence ≥ {}: {coherent} of {} points; peak torque {:.2} / {:.2} / {:.2} N·m\n",
            self.coherence_threshold,
            self.frequencies_hz.len(),
            self.peak_torque_nm[0],
            self.peak_torque_nm[1],
            self.peak_torque_nm[2]
        );
        for n in &self.notes {
            s += &format!("note: {n}\n");
        }
        s
    }
}
