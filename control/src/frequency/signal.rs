//! The excitation of a frequency-response measurement: a logarithmic chirp or a Schroeder-phased
//! multisine over a band, repeated for a number of averages, with a short raised-cosine fade so
//! that the value and its slope are continuous where it starts and ends.
//!
//! **Chirp** (the default): each average is the same logarithmic sweep over `duration_s` = T,
//! every decade the same time: value A·w(τ)·sin ψ(τ) with the instantaneous frequency
//! f(τ) = ψ′(τ)/2π = f₀·(f₁/f₀)^((τ − τf)/(T − 2τf)), f₀ = `f_min_hz`, f₁ = `f_max_hz`, τf the
//! fade. The fade w rises over the first and falls over the last τf =
//! [`fade_s`](ExcitationSignal::fade_s) of every sweep (sin² ramps: w and w′ are zero at both
//! ends), so consecutive averages join with value and slope zero; the sweep runs a little
//! beyond the band during the fades (by the factor (f₁/f₀)^(τf/(T − 2τf)), 6 % for the
//! defaults), so that the whole band from f₀ to f₁ is swept at full amplitude. `amplitude` is
//! the peak.
//!
//! **Multisine**: tones on harmonics nᵢ of 1/`duration_s` (periodic with one average), about
//! [`MULTISINE_TONES_PER_DECADE`] per decade from the first harmonic at or above `f_min_hz` up
//! to `f_max_hz`, at least two harmonics apart (so that a Hann window over one period keeps
//! them apart), equal amplitudes and Schroeder's phases,
//! φᵢ = −2π(i·nᵢ − Σ_{l<i} n_l)/N (the phases of a sweep that spends 1/N of the period on each
//! tone; for consecutive harmonics −πi(i+1)/N, Schroeder's formula). The averages are periods
//! of the same signal, faded in over the first and out over the last
//! [`fade_s`](ExcitationSignal::fade_s) of the whole. Each tone has the amplitude A/√N, so the
//! multisine carries the power of a sine of amplitude A (RMS A/√2). Its peak is higher
//! ([`ExcitationSignal::peak`]): log-spaced tones reach down to a few cycles per period, too few
//! for any closed-form phases to spread them out in time, so the crest factor (peak/RMS) stays
//! near 3.4 for the default band (random phases: about 3.8; a chirp: √2) — about 2.4·A.
//! [`check`](super::check) predicts the motion from the tones themselves, so it accounts for
//! that; where the peak matters, the chirp is the better excitation.

use std::f64::consts::{PI, TAU};

use serde::{Deserialize, Serialize};

use super::FrequencyError;

/// Default reference amplitude [m] (peak of the chirp on the position reference): 0.5 mm.
///
/// What limits a small amplitude is Coulomb friction reversing inside the hold: the controller
/// compensates it at the samples, the plant's reverses between them, and near the top of the
/// band, where |T| and so the motion are smallest, that error is largest relative to the motion
/// (it falls about as 1/amplitude). With CT and the paper's gains at 2 ms on the `ideal` plant
/// it bends the measured T away from the linear loop by 1.5 dB and 4.6° at 50 Hz with 0.3 mm,
/// 0.8 dB and 2.9° with 0.5 mm (γ² ≥ 0.99 over 0.5–50 Hz either way); the peak joint torque is
/// then about 9 N·m of 30. On the `paper` plant (Stribeck friction 1.6/3.2 N·m against the
/// model's 1.0, one period of delay, differenced encoders) friction dominates far more: γ²
/// falls to about 0.8–0.85 near 50 Hz at 0.5 mm and reaches 0.95 only near 0.8 mm, where the
/// torque already nears the limit.
pub const DEFAULT_REFERENCE_AMPLITUDE_M: f64 = 5e-4;

/// Default force amplitude [N] (peak of the chirp on the task-space force): 40 N moves the
/// end-effector at 50 Hz about as much as [`DEFAULT_REFERENCE_AMPLITUDE_M`] on the reference
/// (CT, paper gains, Me ≈ 4 kg at home: x/d ≈ 3.2 µm/N there), about 0.6 mm near the loop's
/// resonance.
pub const DEFAULT_FORCE_AMPLITUDE_N: f64 = 40.0;

/// Default band [Hz].
pub const DEFAULT_F_MIN_HZ: f64 = 0.5;
/// Default band [Hz].
pub const DEFAULT_F_MAX_HZ: f64 = 50.0;
/// Default length of one average [s].
pub const DEFAULT_DURATION_S: f64 = 20.0;
/// Default number of averages.
pub const DEFAULT_AVERAGES: usize = 3;

/// An average must last at least this many periods of `f_min_hz`.
pub const MIN_PERIODS_OF_F_MIN: f64 = 4.0;
/// Largest number of averages.
pub const MAX_AVERAGES: usize = 20;
/// Longest excitation, all averages together [s].
pub const MAX_TOTAL_DURATION_S: f64 = 600.0;
/// The band must end at or below this fraction of the control rate (0.4/period: well below
/// Nyquist, where the zero-order hold still passes the excitation).
pub const MAX_F_MAX_PER_RATE: f64 = 0.4;
/// Tones per decade of a multisine (about: neighbouring tones stay two harmonics apart).
pub const MULTISINE_TONES_PER_DECADE: f64 = 20.0;
/// Most tones of a multisine.
pub const MAX_MULTISINE_TONES: usize = 256;
/// Longest fade-in/out [s].
pub const MAX_FADE_S: f64 = 0.25;

/// The waveform.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum SignalKind {
    /// A logarithmic sweep per average.
    #[default]
    Chirp,
    /// A Schroeder-phased multisine, periodic with one average.
    Multisine,
}

/// Where the excitation enters the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum InjectionInput {
    /// Added to the position reference of one task axis (its derivatives are not fed forward):
    /// the measurement is the closed loop T = x/r [m/m].
    #[default]
    Reference,
    /// Added to the task-space force before it is distributed: the disturbance response x/d
    /// [m/N].
    Force,
}

impl InjectionInput {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Reference => "reference",
            Self::Force => "force",
        }
    }

    /// The unit of the injected value.
    pub fn unit(self) -> &'static str {
        match self {
            Self::Reference => "m",
            Self::Force => "N",
        }
    }
}

/// One task-space axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum TaskAxis {
    /// x.
    #[default]
    X,
    /// y.
    Y,
}

impl TaskAxis {
    /// 0 for x, 1 for y.
    pub fn index(self) -> usize {
        match self {
            Self::X => 0,
            Self::Y => 1,
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::X => "x",
            Self::Y => "y",
        }
    }
}

/// The excitation's parameters (plain data: files, requests); [`ExcitationSignal::value`]
/// samples it, allocation-free.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct ExcitationSignal {
    /// Chirp or multisine.
    pub kind: SignalKind,
    /// Peak of the chirp; for a multisine the amplitude of the sine of the same power [m for a
    /// reference injection, N for a force].
    pub amplitude: f64,
    /// Lowest frequency [Hz].
    pub f_min_hz: f64,
    /// Highest frequency [Hz].
    pub f_max_hz: f64,
    /// One average (one sweep, or one period of the multisine) [s].
    pub duration_s: f64,
    /// Averages: sweeps or periods, one after the other.
    pub averages: usize,
}

impl Default for ExcitationSignal {
    /// A logarithmic chirp from 0.5 to 50 Hz, 3 averages of 20 s, on the reference with
    /// [`DEFAULT_REFERENCE_AMPLITUDE_M`].
    fn default() -> Self {
        Self::default_for(InjectionInput::Reference)
    }
}

impl ExcitationSignal {
    /// The default signal with the default amplitude of `input`.
    pub fn default_for(input: InjectionInput) -> Self {
        Self {
            kind: SignalKind::Chirp,
            amplitude: match input {
                InjectionInput::Reference => DEFAULT_REFERENCE_AMPLITUDE_M,
                InjectionInput::Force => DEFAULT_FORCE_AMPLITUDE_N,
            },
            f_min_hz: DEFAULT_F_MIN_HZ,
            f_max_hz: DEFAULT_F_MAX_HZ,
            duration_s: DEFAULT_DURATION_S,
            averages: DEFAULT_AVERAGES,
        }
    }

    /// All averages [s].
    pub fn total_duration_s(&self) -> f64 {
        self.duration_s * self.averages as f64
    }

    /// The fade-in and fade-out [s]: a fortieth of one average, at most [`MAX_FADE_S`].
    pub fn fade_s(&self) -> f64 {
        (self.duration_s / 40.0).min(MAX_FADE_S)
    }

    /// The chirp's lowest and highest instantaneous frequency, in the fades [Hz].
    pub fn sweep_range_hz(&self) -> (f64, f64) {
        let (fade, period) = (self.fade_s(), self.duration_s);
        let stretch = (self.f_max_hz / self.f_min_hz).powf(fade / (period - 2.0 * fade));
        (self.f_min_hz / stretch, self.f_max_hz * stretch)
    }

    /// Check the parameters for a loop running every `period_s`; the error names the field.
    pub fn validate(&self, period_s: f64) -> Result<(), FrequencyError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(FrequencyError::invalid(
                "period_s",
                format!("must be finite and positive, got {period_s}"),
            ));
        }
        self.validate_parameters()?;
        let limit = MAX_F_MAX_PER_RATE / period_s;
        if self.f_max_hz > limit * (1.0 + 1e-12) {
            return Err(FrequencyError::invalid(
                "f_max_hz",
                format!(
                    "must be at most {MAX_F_MAX_PER_RATE}/period = {limit} Hz at a period of {} ms, got {} Hz",
                    period_s * 1e3,
                    self.f_max_hz
                ),
            ));
        }
        Ok(())
    }

    /// The checks that do not depend on the control period.
    pub(crate) fn validate_parameters(&self) -> Result<(), FrequencyError> {
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(FrequencyError::invalid(
                    field,
                    format!("must be finite and positive, got {v}"),
                ))
            }
        };
        positive("amplitude", self.amplitude)?;
        positive("f_min_hz", self.f_min_hz)?;
        positive("f_max_hz", self.f_max_hz)?;
        positive("duration_s", self.duration_s)?;
        if self.f_max_hz <= self.f_min_hz {
            return Err(FrequencyError::invalid(
                "f_max_hz",
                format!(
                    "must be above f_min_hz = {} Hz, got {} Hz",
                    self.f_min_hz, self.f_max_hz
                ),
            ));
        }
        let shortest = MIN_PERIODS_OF_F_MIN / self.f_min_hz;
        if self.duration_s < shortest * (1.0 - 1e-12) {
            return Err(FrequencyError::invalid(
                "duration_s",
                format!(
                    "must be at least {MIN_PERIODS_OF_F_MIN}/f_min_hz = {shortest} s (four periods of the lowest frequency), got {} s",
                    self.duration_s
                ),
            ));
        }
        if self.averages == 0 || self.averages > MAX_AVERAGES {
            return Err(FrequencyError::invalid(
                "averages",
                format!(
                    "must be between 1 and {MAX_AVERAGES}, got {}",
                    self.averages
                ),
            ));
        }
        let total = self.total_duration_s();
        if total > MAX_TOTAL_DURATION_S * (1.0 + 1e-12) {
            return Err(FrequencyError::invalid(
                "duration_s",
                format!(
                    "times averages must be at most {MAX_TOTAL_DURATION_S} s, got {} s × {} = {total} s",
                    self.duration_s, self.averages
                ),
            ));
        }
        if self.kind == SignalKind::Multisine {
            let tones = self.tone_count();
            if tones == 0 {
                return Err(FrequencyError::invalid(
                    "f_max_hz",
                    format!(
                        "leaves no harmonic of 1/duration_s = {} Hz between f_min_hz and f_max_hz for a multisine",
                        1.0 / self.duration_s
                    ),
                ));
            }
            if tones > MAX_MULTISINE_TONES {
                return Err(FrequencyError::invalid(
                    "f_max_hz",
                    format!(
                        "gives {tones} multisine tones, at most {MAX_MULTISINE_TONES}: narrow the band"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The value at `t_s` [s] since the start (m or N); 0 before the start and after the end.
    /// Allocation-free; a multisine costs one cosine per tone.
    pub fn value(&self, t_s: f64) -> f64 {
        let total = self.total_duration_s();
        if !(t_s > 0.0 && t_s < total) {
            return 0.0;
        }
        let period = self.duration_s;
        let fade = self.fade_s();
        match self.kind {
            SignalKind::Chirp => {
                // The phase within the average keeps the sweeps identical to round-off.
                let tau = t_s % period;
                let w = fade_weight(tau, period, fade);
                if w == 0.0 {
                    return 0.0;
                }
                // ψ(τ) = 2π f₀ T′/ln k · (k^((τ − τf)/T′) − k^(−τf/T′)), T′ = T − 2τf.
                let ln_ratio = (self.f_max_hz / self.f_min_hz).ln();
                let sweep = period - 2.0 * fade;
                let phase = TAU * self.f_min_hz * sweep / ln_ratio
                    * ((ln_ratio * (tau - fade) / sweep).exp() - (-ln_ratio * fade / sweep).exp());
                self.amplitude * w * phase.sin()
            }
            SignalKind::Multisine => {
                let w = fade_weight(t_s, total, fade);
                if w == 0.0 {
                    return 0.0;
                }
                let tau = t_s % period;
                let n = self.tone_count();
                if n == 0 {
                    return 0.0;
                }
                let mut sum = 0.0;
                self.for_each_tone(n, |harmonic, phase| {
                    // (nᵢ τ / T) mod 1 keeps the argument small over long records.
                    let cycles = (harmonic * tau / period).fract();
                    sum += (TAU * cycles + phase).cos();
                });
                self.amplitude * w * sum / (n as f64).sqrt()
            }
        }
    }

    /// The instantaneous frequency of a chirp at `t_s` [Hz] (the sweep's, ignoring the fade);
    /// `None` for a multisine or outside the signal.
    pub fn instantaneous_frequency_hz(&self, t_s: f64) -> Option<f64> {
        if self.kind != SignalKind::Chirp || !(t_s >= 0.0 && t_s < self.total_duration_s()) {
            return None;
        }
        let tau = t_s % self.duration_s;
        let fade = self.fade_s();
        let sweep = self.duration_s - 2.0 * fade;
        Some(self.f_min_hz * (self.f_max_hz / self.f_min_hz).powf((tau - fade) / sweep))
    }

    /// The multisine's tone frequencies [Hz] (empty for a chirp).
    pub fn tone_frequencies_hz(&self) -> Vec<f64> {
        let mut tones = Vec::new();
        if self.kind == SignalKind::Multisine {
            let n = self.tone_count();
            self.for_each_tone(n, |harmonic, _| tones.push(harmonic / self.duration_s));
        }
        tones
    }

    /// The multisine's tones as (frequency [Hz], amplitude, phase [rad]) of
    /// a·cos(2πft + φ) before the fade (empty for a chirp).
    pub fn tones(&self) -> Vec<(f64, f64, f64)> {
        let mut tones = Vec::new();
        if self.kind == SignalKind::Multisine {
            let n = self.tone_count();
            let a = self.amplitude / (n.max(1) as f64).sqrt();
            self.for_each_tone(n, |harmonic, phase| {
                tones.push((harmonic / self.duration_s, a, phase));
            });
        }
        tones
    }

    /// The frequencies a measurement with this signal is evaluated at [Hz]: for a chirp
    /// `points_per_decade` log-spaced points over the band, for a multisine its tones.
    pub fn analysis_frequencies_hz(&self, points_per_decade: usize) -> Vec<f64> {
        match self.kind {
            SignalKind::Chirp => {
                super::welch::log_frequencies(self.f_min_hz, self.f_max_hz, points_per_decade)
            }
            SignalKind::Multisine => self.tone_frequencies_hz(),
        }
    }

    /// The largest |value| over the signal: the amplitude for a chirp; for a multisine found
    /// on one period, sampled at 40 points per period of its highest tone.
    pub fn peak(&self) -> f64 {
        match self.kind {
            SignalKind::Chirp => self.amplitude,
            SignalKind::Multisine => {
                let tones = self.tones();
                let steps =
                    ((40.0 * self.f_max_hz * self.duration_s).ceil() as usize).clamp(1, 4_000_000);
                let mut peak = 0.0f64;
                for k in 0..steps {
                    let t = self.duration_s * k as f64 / steps as f64;
                    let v: f64 = tones
                        .iter()
                        .map(|(f, a, p)| a * (TAU * (f * t).fract() + p).cos())
                        .sum();
                    peak = peak.max(v.abs());
                }
                peak
            }
        }
    }

    /// The multisine's harmonics of 1/`duration_s`: from the first at or above `f_min_hz`,
    /// each the next log step (10^(1/20)) up but at least two above the previous, up to
    /// `f_max_hz`. Calls `f(nᵢ, i)` in order; returns the count.
    fn harmonics(&self, mut f: impl FnMut(f64, usize)) -> usize {
        let (lo, hi) = (
            self.f_min_hz * self.duration_s,
            self.f_max_hz * self.duration_s,
        );
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0) {
            return 0;
        }
        let step = 10f64.powf(1.0 / MULTISINE_TONES_PER_DECADE);
        let mut n = (lo - 1e-9).ceil().max(1.0);
        let mut count = 0;
        while n <= hi + 1e-9 && count <= MAX_MULTISINE_TONES {
            f(n, count);
            count += 1;
            n = (n * step).round().max(n + 2.0);
        }
        count
    }

    fn tone_count(&self) -> usize {
        self.harmonics(|_, _| {})
    }

    /// Each tone's harmonic and Schroeder phase, for `n` tones.
    fn for_each_tone(&self, n: usize, mut f: impl FnMut(f64, f64)) {
        let mut below = 0.0;
        let count = n as f64;
        self.harmonics(|harmonic, i| {
            let phase = -TAU * ((i as f64 * harmonic - below) / count).fract();
            below += harmonic;
            f(harmonic, phase);
        });
    }
}

/// A sin² ramp over `fade` at both ends of [0, `length`]: 0 with zero slope at 0 and `length`.
fn fade_weight(t: f64, length: f64, fade: f64) -> f64 {
    if t <= 0.0 || t >= length {
        return 0.0;
    }
    let edge = t.min(length - t);
    if edge >= fade {
        1.0
    } else {
        (0.5 * PI * edge / fade).sin().powi(2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_is_a_60_s_chirp_over_half_to_50_hz() {
        let s = ExcitationSignal::default();
        assert_eq!(s.kind, SignalKind::Chirp);
        assert_eq!(s.total_duration_s(), 60.0);
        assert_eq!((s.f_min_hz, s.f_max_hz), (0.5, 50.0));
        assert_eq!(s.amplitude, DEFAULT_REFERENCE_AMPLITUDE_M);
        assert_eq!(
            ExcitationSignal::default_for(InjectionInput::Force).amplitude,
            DEFAULT_FORCE_AMPLITUDE_N
        );
        s.validate(0.002).unwrap();
    }

    #[test]
    fn the_chirp_sweeps_the_band_each_average() {
        let s = ExcitationSignal::default();
        let f = |t| s.instantaneous_frequency_hz(t).unwrap();
        let fade = s.fade_s();
        assert_eq!(fade, 0.25);
        // The band at full amplitude, between the fades.
        assert!((f(fade) - 0.5).abs() < 1e-12);
        assert!((f(20.0 - fade) - 50.0).abs() < 1e-9);
        let (lo, hi) = s.sweep_range_hz();
        assert!((f(0.0) - lo).abs() < 1e-12 && (f(19.999_999_999) - hi).abs() < 1e-6);
        assert!(hi < 1.07 * 50.0 && lo > 0.5 / 1.07, "{lo} {hi}");
        // Logarithmic: the middle of the sweep is the geometric mean, 5 Hz.
        assert!((f(10.0) - 5.0).abs() < 1e-9);
        assert!((f(20.0) - lo).abs() < 1e-9 && (f(50.0) - 5.0).abs() < 1e-9);
        // Every average the same sweep.
        for k in 0..2000 {
            let t = 0.01 * k as f64 + 0.001;
            assert!((s.value(t) - s.value(t + 20.0)).abs() < 1e-12);
            assert!((s.value(t) - s.value(t + 40.0)).abs() < 1e-12);
        }
        // The zero crossings' spacing follows the instantaneous frequency.
        let h = 1e-5;
        let mut last: Option<f64> = None;
        let mut t = 14.0;
        while t < 14.5 {
            if s.value(t) <= 0.0 && s.value(t + h) > 0.0 {
                if let Some(prev) = last {
                    let measured = 1.0 / (t - prev);
                    let expected = f(t - 0.5 * (t - prev));
                    assert!(
                        (measured / expected - 1.0).abs() < 1e-3,
                        "{measured} {expected}"
                    );
                }
                last = Some(t);
            }
            t += h;
        }
        assert!(last.is_some());
    }

    #[test]
    fn the_chirp_keeps_its_amplitude_and_starts_and_joins_smoothly() {
        let s = ExcitationSignal::default();
        let a = s.amplitude;
        let mut peak = 0.0f64;
        for k in 0..600_000 {
            let v = s.value(k as f64 * 1e-4);
            assert!(v.abs() <= a * (1.0 + 1e-12));
            peak = peak.max(v.abs());
        }
        assert!(peak > 0.999 * a, "{peak}");
        assert_eq!(s.value(0.0), 0.0);
        assert_eq!(s.value(-1.0), 0.0);
        assert_eq!(s.value(60.0), 0.0);
        assert_eq!(s.value(61.0), 0.0);
        // Value and slope continuous (→ 0) at the start, at the joins and at the end.
        let h = 1e-6;
        for t0 in [0.0, 20.0, 40.0, 60.0] {
            for t in [t0 - h, t0 + h] {
                assert!(s.value(t).abs() < 1e-9 * a, "value at {t}: {}", s.value(t));
                let slope = (s.value(t + h) - s.value(t - h)) / (2.0 * h);
                assert!(slope.abs() < 1e-3 * a, "slope at {t}: {slope}");
            }
        }
        // The slope is bounded everywhere by the sweep's: no steps.
        let mut worst = 0.0f64;
        let dt = 1e-4;
        for k in 0..600_000 {
            let t = k as f64 * dt;
            let slope = (s.value(t + dt) - s.value(t)) / dt;
            worst = worst.max(slope.abs());
        }
        assert!(worst < 1.01 * TAU * s.sweep_range_hz().1 * a, "{worst}");
    }

    #[test]
    fn the_multisine_is_periodic_and_in_band_with_schroeder_phases() {
        let s = ExcitationSignal {
            kind: SignalKind::Multisine,
            ..ExcitationSignal::default()
        };
        s.validate(0.002).unwrap();
        let tones = s.tone_frequencies_hz();
        assert!(tones.len() > 30 && tones.len() < 60, "{}", tones.len());
        assert!(tones[0] >= 0.5 - 1e-12 && *tones.last().unwrap() <= 50.0 + 1e-12);
        for w in tones.windows(2) {
            // Harmonics of 1/20 s, at least two apart.
            assert!(w[1] - w[0] >= 2.0 / 20.0 - 1e-12);
            assert!(((w[1] * 20.0) - (w[1] * 20.0).round()).abs() < 1e-9);
        }
        // Periodic with one average away from the fades.
        for k in 0..1000 {
            let t = 1.0 + 0.0173 * k as f64;
            assert!((s.value(t) - s.value(t + 20.0)).abs() < 1e-9 * s.amplitude);
        }
        // The power of a sine of the same amplitude; Schroeder's phases keep the peak below
        // what random phases give (about 3.8 times the RMS for these tones).
        let (mut sum_sq, n) = (0.0, 200_000);
        for k in 0..n {
            let v = s.value(20.0 + 20.0 * k as f64 / n as f64);
            sum_sq += v * v;
        }
        let rms = (sum_sq / n as f64).sqrt();
        assert!(
            (rms / (s.amplitude / 2f64.sqrt()) - 1.0).abs() < 0.01,
            "{rms}"
        );
        let peak = s.peak();
        assert!(peak / rms < 3.6, "crest factor {}", peak / rms);
        assert!(peak > s.amplitude, "{peak}");
        assert!(s.value(0.0) == 0.0 && s.value(60.0) == 0.0);
        let h = 1e-6;
        assert!(s.value(h).abs() < 1e-6 * s.amplitude);
        assert!(((s.value(2.0 * h) - s.value(h)) / h).abs() < 1e-2 * s.amplitude);
    }

    #[test]
    fn validation_names_the_field() {
        let field = |s: ExcitationSignal, period: f64| match s.validate(period) {
            Err(FrequencyError::Invalid { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        let d = ExcitationSignal::default();
        assert_eq!(
            field(
                ExcitationSignal {
                    amplitude: 0.0,
                    ..d
                },
                0.002
            ),
            "amplitude"
        );
        assert_eq!(
            field(
                ExcitationSignal {
                    f_min_hz: f64::NAN,
                    ..d
                },
                0.002
            ),
            "f_min_hz"
        );
        assert_eq!(
            field(ExcitationSignal { f_max_hz: 0.4, ..d }, 0.002),
            "f_max_hz"
        );
        // 0.4 / 2 ms = 200 Hz.
        assert_eq!(
            field(
                ExcitationSignal {
                    f_max_hz: 201.0,
                    ..d
                },
                0.002
            ),
            "f_max_hz"
        );
        ExcitationSignal {
            f_max_hz: 200.0,
            ..d
        }
        .validate(0.002)
        .unwrap();
        assert_eq!(
            field(
                ExcitationSignal {
                    duration_s: 7.9,
                    ..d
                },
                0.002
            ),
            "duration_s"
        );
        assert_eq!(
            field(ExcitationSignal { averages: 0, ..d }, 0.002),
            "averages"
        );
        assert_eq!(
            field(ExcitationSignal { averages: 21, ..d }, 0.002),
            "averages"
        );
        assert_eq!(
            field(
                ExcitationSignal {
                    duration_s: 40.0,
                    averages: 16,
                    ..d
                },
                0.002
            ),
            "duration_s"
        );
        assert_eq!(field(d, 0.0), "period_s");
        let e = ExcitationSignal {
            f_max_hz: 300.0,
            ..d
        }
        .validate(0.002)
        .unwrap_err();
        assert!(e.to_string().contains("200 Hz"), "{e}");
    }
}
