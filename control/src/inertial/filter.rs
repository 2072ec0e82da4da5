//! From a recording to the samples of the inertial fit: zero-phase low-pass filtering,
//! differentiation, torque pairing and the Coulomb sign column.
//!
//! # What is done to a [`Recording`]
//! 1. **Checks.** Time, position and torque of every cycle must be finite (else
//!    [`FitError::NonFinite`] naming the 0-based cycle), the time strictly increasing and
//!    nearly uniform (every step within ±50 % of the mean step; a recording with a gap must be
//!    split into two recordings), all three columns of equal length (else
//!    [`FitError::Malformed`]). The recorded *velocity* is not read: it is an estimate with its
//!    own lag, and the fit needs the acceleration anyway, so both come from the positions.
//! 2. **Filter.** Each position coordinate is filtered by [`zero_phase_lowpass`] (a 4th-order
//!    Butterworth run forward then backward, at the recording's mean sample rate) with
//!    [`FilterConfig::cutoff_hz`]. The torques are filtered with the *same* filter, so that
//!    both sides of the joint equation see the same attenuation and no relative delay.
//! 3. **Differentiate.** Velocity and acceleration are the three-point central differences of
//!    the filtered positions at each cycle, written for non-uniform times. The times used are
//!    the recorded ones filtered by the same filter: a uniform clock passes unchanged (the
//!    filter passes ramps), and on a jittery clock the filter, which sees samples not times,
//!    returns to first order the positions at the filtered times (differencing them over the
//!    raw times would turn a 5 % jitter into a 5 % velocity error). With h₋ = tₖ − tₖ₋₁,
//!    h₊ = tₖ₊₁ − tₖ,
//!    ẋₖ = (h₋²xₖ₊₁ − h₊²xₖ₋₁ + (h₊² − h₋²)xₖ)/(h₊h₋(h₊ + h₋)) and
//!    ẍₖ = 2(h₋xₖ₊₁ − (h₊ + h₋)xₖ + h₊xₖ₋₁)/(h₊h₋(h₊ + h₋)). Differencing amplifies noise by
//!    up to (2/h)² at the highest frequencies; the filter has removed those first, so the
//!    differences of the filtered positions are as clean as the filter's passband allows.
//! 4. **Torque pairing.** The torque of a row acts from its cycle to the next (zero-order
//!    hold) and the plant may apply it `d` cycles late. The acceleration at cycle k is a
//!    difference over [tₖ₋₁, tₖ₊₁], during which the torques of rows k−d−1 and k−d act, so the
//!    state at k is paired with τ̄ₖ = ½(τ_{k−d−1} + τ_{k−d}) (of the filtered torques).
//! 5. **Coulomb sign.** The joint rates θ̇ = S(x)·ẋ come from the filtered state; their sign
//!    (−1, 0 or +1) is a step at every reversal, and the torque the fit explains saw that step
//!    paired and filtered. So the sign is paired like the torque,
//!    ½(sgn θ̇_{k−½} + sgn θ̇_{k+½}) with the rates at the half cycles interpolated
//!    (½(θ̇ₖ + θ̇ₖ₊₁)): a reversal between two half cycles gives one sample at 0, as the paired
//!    torque does. Then that sequence is filtered by the same filter (values in about
//!    [−1.1, 1.1] near reversals, ±1 away from them).
//! 6. **Rows kept.** The first and last ⌈2·fs/fc⌉ cycles (two periods of the cutoff) are left
//!    out: the odd reflection at the ends continues position and slope but not curvature, so
//!    accelerations there are biased. Then every [`FilterConfig::decimation`]-th cycle is kept
//!    (after filtering: nothing aliases) and, of those, only cycles where every joint moves
//!    at least [`FilterConfig::reversal_window_rad_s`] (near a reversal, friction is not the
//!    Coulomb + viscous law: stiction, Stribeck, backlash; and the filtered sign is in its
//!    transition).
//!
//! Nothing here crosses two recordings: each is filtered and differentiated on its own.

use nalgebra::{Matrix3x2, Vector2, Vector3};

use crate::identification::Recording;
use crate::inertial::fit::FitError;
use crate::kinematics::Mechanism;

/// How recordings are turned into samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterConfig {
    /// Cutoff of the zero-phase low-pass applied to positions, torques and the sign column
    /// [Hz]: the frequency at which the forward-backward response is ½ (−6 dB); it is flat to
    /// 10⁻⁴ below 0.3·cutoff. Must be below 0.45 × the sample rate.
    pub cutoff_hz: f64,
    /// Keep every this many cycles after filtering [cycles] (1 keeps all). Filtered neighbours
    /// are strongly correlated: rows closer than 1/(2·cutoff) add little information and make
    /// the standard errors optimistic. Best about fs/(2·cutoff).
    pub decimation: usize,
    /// Cycles where any active joint moves slower than this are left out [rad/s]: near a
    /// reversal the friction law does not hold and the filtered sign is in transition.
    pub reversal_window_rad_s: f64,
}

impl Default for FilterConfig {
    /// For 500 Hz sampling: a 25 Hz cutoff (8× the highest excitation frequency the tests use,
    /// 3 Hz, so its harmonics pass too; the passband is flat to 10⁻⁴ up to 7.5 Hz), decimation
    /// 10 (rows at 50 Hz, twice the cutoff: there the filtered noise of neighbouring rows is
    /// nearly uncorrelated, as the standard errors assume; at decimation 4 they came out about
    /// 1.5× too small) and a 0.1 rad/s reversal window (as the friction-only fit's
    /// `min_joint_rate_rad_s`). At another sample rate fs keep decimation ≈ fs/(2·cutoff).
    fn default() -> Self {
        Self {
            cutoff_hz: 25.0,
            decimation: 10,
            reversal_window_rad_s: 0.1,
        }
    }
}

/// One cycle, as the inertial fit uses it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DynamicSample {
    /// Time of the cycle, filtered like the positions (the recorded time on a uniform clock)
    /// [s].
    pub time_s: f64,
    /// Filtered end-effector position [m].
    pub position_m: Vector2<f64>,
    /// Its central difference [m/s].
    pub velocity_m_s: Vector2<f64>,
    /// Its second central difference [m/s²].
    pub acceleration_m_s2: Vector2<f64>,
    /// The filtered, delay-paired torque τ̄ₖ = ½(τ_{k−d−1} + τ_{k−d}) [N·m].
    pub torque_nm: Vector3<f64>,
    /// The sign of each active joint's rate, paired like the torque and filtered [-], for the
    /// Coulomb columns.
    pub sign: Vector3<f64>,
}

/// Steps may deviate from the mean step by this fraction at most.
const MAX_STEP_DEVIATION: f64 = 0.5;
/// Cycles left out at each end, in periods of the cutoff.
const EDGE_CUTOFF_PERIODS: f64 = 2.0;
/// Odd-reflection padding at each end, in periods of the cutoff (at least [`MIN_PADDING`]).
const PADDING_CUTOFF_PERIODS: f64 = 6.0;
/// Shortest padding [samples] (scipy's default for two biquads is 3·(2·2 + 1) = 15).
const MIN_PADDING: usize = 15;

/// One second-order section, transposed direct form II, a0 = 1.
#[derive(Debug, Clone, Copy)]
struct Biquad {
    b0: f64,
    b1: f64,
    b2: f64,
    a1: f64,
    a2: f64,
}

impl Biquad {
    /// A Butterworth low-pass section of quality `q`, bilinear transform with prewarping,
    /// `k` = tan(π·fc/fs). Its gain at DC is exactly 1.
    fn lowpass(k: f64, q: f64) -> Self {
        let k2 = k * k;
        let norm = 1.0 / (1.0 + k / q + k2);
        let b0 = k2 * norm;
        Self {
            b0,
            b1: 2.0 * b0,
            b2: b0,
            a1: 2.0 * (k2 - 1.0) * norm,
            a2: (1.0 - k / q + k2) * norm,
        }
    }

    /// Filter `data` in place, forward (`reverse` false) or backward, starting in the steady
    /// state of a constant input equal to the first value met (scipy's `lfilter_zi` scaled).
    fn run(&self, data: &mut [f64], reverse: bool) {
        let Some(&first) = (if reverse { data.last() } else { data.first() }) else {
            return;
        };
        let mut z1 = (1.0 - self.b0) * first;
        let mut z2 = (self.b2 - self.a2) * first;
        let mut step = |x: &mut f64| {
            let input = *x;
            let y = self.b0 * input + z1;
            z1 = self.b1 * input - self.a1 * y + z2;
            z2 = self.b2 * input - self.a2 * y;
            *x = y;
        };
        if reverse {
            data.iter_mut().rev().for_each(&mut step);
        } else {
            data.iter_mut().for_each(&mut step);
        }
    }
}

/// The two sections of a 4th-order Butterworth low-pass (pole pairs of quality
/// 1/(2 cos(π/8)) and 1/(2 cos(3π/8))).
fn butterworth4(sample_rate_hz: f64, cutoff_hz: f64) -> [Biquad; 2] {
    let k = (std::f64::consts::PI * cutoff_hz / sample_rate_hz).tan();
    [
        Biquad::lowpass(k, 1.0 / (2.0 * (std::f64::consts::PI / 8.0).cos())),
        Biquad::lowpass(k, 1.0 / (2.0 * (3.0 * std::f64::consts::PI / 8.0).cos())),
    ]
}

/// Check that a cutoff can be realised at a sample rate.
fn check_cutoff(sample_rate_hz: f64, cutoff_hz: f64) -> Result<(), FitError> {
    if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
        return Err(FitError::InvalidConfig(format!(
            "sample rate {sample_rate_hz} Hz is not positive"
        )));
    }
    if !(cutoff_hz.is_finite() && cutoff_hz > 0.0 && cutoff_hz < 0.45 * sample_rate_hz) {
        return Err(FitError::InvalidConfig(format!(
            "cutoff {cutoff_hz} Hz must be positive and below 0.45 × the sample rate {sample_rate_hz} Hz"
        )));
    }
    Ok(())
}

/// Zero-phase low-pass filter (filtfilt) of `signal`, sampled uniformly at `sample_rate_hz`,
/// into `out` (cleared first; it is also the work buffer: no other allocation).
///
/// A 4th-order Butterworth low-pass (two biquads) runs forward, then backward over its own
/// output. The combined response is |H(f)|² = 1/(1 + (f/fc)⁸) with no phase shift: `cutoff_hz`
/// is the frequency where the amplitude is **½** (−6 dB; each pass is −3 dB there), and
/// 8th-order roll-off above it. Before filtering, the signal is extended at both ends by its odd
/// reflection (x₋ⱼ = 2x₀ − xⱼ, like scipy's `filtfilt(padtype='odd')`), over max(15, 6·fs/fc)
/// samples (fewer when the signal is shorter), and each pass starts in the steady state of its
/// first input; value and slope are continuous at the ends, so they do not ring.
///
/// Errors: [`FitError::InvalidConfig`] unless 0 < `cutoff_hz` < 0.45·`sample_rate_hz`.
pub fn zero_phase_lowpass(
    signal: &[f64],
    sample_rate_hz: f64,
    cutoff_hz: f64,
    out: &mut Vec<f64>,
) -> Result<(), FitError> {
    check_cutoff(sample_rate_hz, cutoff_hz)?;
    out.clear();
    let n = signal.len();
    if n < 2 {
        out.extend_from_slice(signal);
        return Ok(());
    }
    let wanted = (PADDING_CUTOFF_PERIODS * sample_rate_hz / cutoff_hz).ceil() as usize;
    let pad = wanted.max(MIN_PADDING).min(n - 1);
    let (first, last) = (signal[0], signal[n - 1]);
    out.reserve(n + 2 * pad);
    out.extend((1..=pad).rev().map(|j| 2.0 * first - signal[j]));
    out.extend_from_slice(signal);
    out.extend((1..=pad).map(|j| 2.0 * last - signal[n - 1 - j]));
    let sections = butterworth4(sample_rate_hz, cutoff_hz);
    for s in &sections {
        s.run(out, false);
    }
    for s in sections.iter().rev() {
        s.run(out, true);
    }
    out.copy_within(pad..pad + n, 0);
    out.truncate(n);
    Ok(())
}

/// sgn with sgn(0) = 0.
fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// One recording filtered and differentiated; its buffers are reused from one recording to
/// the next (allocated once per fit).
#[derive(Debug, Default)]
pub(crate) struct Prepared {
    /// Filter input and work buffers.
    column: Vec<f64>,
    /// Filtered times.
    time: Vec<f64>,
    work: Vec<f64>,
    /// Filtered position, per axis.
    position: [Vec<f64>; 2],
    /// Filtered torque, per joint.
    torque: [Vec<f64>; 3],
    /// Filtered sign of each joint's rate, per joint.
    sign: [Vec<f64>; 3],
    /// Velocity and acceleration per cycle (zero at the two ends).
    velocity: Vec<Vector2<f64>>,
    acceleration: Vec<Vector2<f64>>,
    /// Joint rates per cycle.
    rates: Vec<Vector3<f64>>,
    /// The cycles kept, in order.
    pub(crate) kept: Vec<usize>,
    /// Cycles of the fit part that passed the edges and the decimation, before the reversal
    /// window (tells too short a recording from joints that do not move).
    pub(crate) candidates: usize,
    /// Kept cycles from this one on are held out for validation.
    pub(crate) validation_start: usize,
}

impl Prepared {
    /// Filter and differentiate `recording`; keep the cycles of module step 6 that also allow
    /// a torque delay of up to `max_delay_cycles`; hold out the last `validation_share` of the
    /// cycles. Errors name recording 0 (the caller sets the index).
    pub(crate) fn process(
        &mut self,
        recording: &Recording,
        config: &FilterConfig,
        mechanism: &Mechanism,
        max_delay_cycles: usize,
        validation_share: f64,
    ) -> Result<(), FitError> {
        self.kept.clear();
        self.candidates = 0;
        self.validation_start = 0;
        let n = recording.time_s.len();
        if recording.position_m.len() != n || recording.torque_nm.len() != n {
            return Err(FitError::Malformed {
                recording: 0,
                reason: format!(
                    "{n} times, {} positions and {} torques",
                    recording.position_m.len(),
                    recording.torque_nm.len()
                ),
            });
        }
        if config.decimation == 0 {
            return Err(FitError::InvalidConfig(
                "decimation must be at least 1".into(),
            ));
        }
        if !(config.reversal_window_rad_s >= 0.0 && config.reversal_window_rad_s.is_finite()) {
            return Err(FitError::InvalidConfig(format!(
                "reversal window {} rad/s must be finite and not negative",
                config.reversal_window_rad_s
            )));
        }
        for k in 0..n {
            let finite = recording.time_s[k].is_finite()
                && recording.position_m[k].iter().all(|v| v.is_finite())
                && recording.torque_nm[k].iter().all(|v| v.is_finite());
            if !finite {
                return Err(FitError::NonFinite {
                    recording: 0,
                    row: k,
                });
            }
        }
        if n < 3 {
            return Ok(());
        }
        let t = &recording.time_s;
        let mean_step = (t[n - 1] - t[0]) / (n - 1) as f64;
        for k in 1..n {
            let step = t[k] - t[k - 1];
            if !(step > 0.0 && (step - mean_step).abs() <= MAX_STEP_DEVIATION * mean_step) {
                return Err(FitError::Malformed {
                    recording: 0,
                    reason: format!(
                        "time step {step:.3e} s before cycle {k} is not within ±50 % of the mean step {mean_step:.3e} s (split the recording at gaps)"
                    ),
                });
            }
        }
        let rate = 1.0 / mean_step;
        check_cutoff(rate, config.cutoff_hz)?;
        // The times, filtered alike: a uniform clock passes unchanged; with jitter, the
        // filtered positions are (to first order) the positions at the filtered times.
        zero_phase_lowpass(t, rate, config.cutoff_hz, &mut self.time)?;
        for axis in 0..2 {
            self.column.clear();
            self.column
                .extend(recording.position_m.iter().map(|p| p[axis]));
            zero_phase_lowpass(&self.column, rate, config.cutoff_hz, &mut self.work)?;
            std::mem::swap(&mut self.position[axis], &mut self.work);
        }
        for joint in 0..3 {
            self.column.clear();
            self.column
                .extend(recording.torque_nm.iter().map(|tau| tau[joint]));
            zero_phase_lowpass(&self.column, rate, config.cutoff_hz, &mut self.work)?;
            std::mem::swap(&mut self.torque[joint], &mut self.work);
        }
        self.velocity.clear();
        self.acceleration.clear();
        self.rates.clear();
        self.velocity.resize(n, Vector2::zeros());
        self.acceleration.resize(n, Vector2::zeros());
        self.rates.resize(n, Vector3::zeros());
        let t = &self.time;
        for k in 1..n - 1 {
            let (hm, hp) = (t[k] - t[k - 1], t[k + 1] - t[k]);
            if !(hm > 0.0 && hp > 0.0) {
                return Err(FitError::Malformed {
                    recording: 0,
                    reason: format!("the filtered time does not increase at cycle {k}"),
                });
            }
            let d = hp * hm * (hp + hm);
            let x = |j: usize| Vector2::new(self.position[0][j], self.position[1][j]);
            let (xm, x0, xp) = (x(k - 1), x(k), x(k + 1));
            let v = (hm * hm * xp - hp * hp * xm + (hp * hp - hm * hm) * x0) / d;
            let a = 2.0 * (hm * xp - (hp + hm) * x0 + hp * xm) / d;
            let poses = mechanism.poses(&x0).map_err(|e| FitError::Kinematics {
                recording: 0,
                row: k,
                reason: e.to_string(),
            })?;
            let s: Matrix3x2<f64> =
                mechanism
                    .velocity_map(&poses)
                    .map_err(|e| FitError::Kinematics {
                        recording: 0,
                        row: k,
                        reason: e.to_string(),
                    })?;
            self.velocity[k] = v;
            self.acceleration[k] = a;
            self.rates[k] = s * v;
        }
        // The ends have no central difference: they repeat their neighbour's rates.
        self.rates[0] = self.rates[1];
        self.rates[n - 1] = self.rates[n - 2];
        for joint in 0..3 {
            // Paired like the torque: ½(sgn θ̇_{k−½} + sgn θ̇_{k+½}), the rates at the half
            // cycles interpolated.
            let r = &self.rates;
            self.column.clear();
            self.column.extend((0..n).map(|k| {
                let before = r[k.saturating_sub(1)][joint] + r[k][joint];
                let after = r[k][joint] + r[(k + 1).min(n - 1)][joint];
                0.5 * (sign(before) + sign(after))
            }));
            zero_phase_lowpass(&self.column, rate, config.cutoff_hz, &mut self.work)?;
            std::mem::swap(&mut self.sign[joint], &mut self.work);
        }
        let edge = ((EDGE_CUTOFF_PERIODS * rate / config.cutoff_hz).ceil() as usize).max(1);
        let first = edge.max(max_delay_cycles + 1);
        let last = n.saturating_sub(edge + 1);
        let share = validation_share.clamp(0.0, 1.0);
        let split = n - ((n as f64 * share).round() as usize).min(n);
        self.validation_start = 0;
        let mut k = first;
        while k <= last {
            if k < split {
                self.candidates += 1;
            }
            if self.rates[k]
                .iter()
                .all(|r| r.abs() >= config.reversal_window_rad_s)
            {
                if k < split {
                    self.validation_start += 1;
                }
                self.kept.push(k);
            }
            k += config.decimation;
        }
        Ok(())
    }

    /// The delay-paired torque ½(τ_{k−d−1} + τ_{k−d}) at kept cycle `k`, for a delay `d` at
    /// most the `max_delay_cycles` given to [`Prepared::process`].
    pub(crate) fn torque(&self, k: usize, delay_cycles: usize) -> Vector3<f64> {
        let (a, b) = (k - delay_cycles - 1, k - delay_cycles);
        Vector3::from_fn(|j, _| 0.5 * (self.torque[j][a] + self.torque[j][b]))
    }

    /// The sample at kept cycle `k` with torque delay `delay_cycles`.
    pub(crate) fn sample(&self, k: usize, delay_cycles: usize) -> DynamicSample {
        DynamicSample {
            time_s: self.time[k],
            position_m: Vector2::new(self.position[0][k], self.position[1][k]),
            velocity_m_s: self.velocity[k],
            acceleration_m_s2: self.acceleration[k],
            torque_nm: self.torque(k, delay_cycles),
            sign: Vector3::new(self.sign[0][k], self.sign[1][k], self.sign[2][k]),
        }
    }
}

/// The samples of `recording` for a torque delay of `delay_cycles`, as the module docs
/// describe (all kept cycles; none held out). Errors name recording 0.
pub fn dynamic_samples(
    recording: &Recording,
    delay_cycles: usize,
    config: &FilterConfig,
    mechanism: &Mechanism,
) -> Result<Vec<DynamicSample>, FitError> {
    let mut prepared = Prepared::default();
    prepared.process(recording, config, mechanism, delay_cycles, 0.0)?;
    Ok(prepared
        .kept
        .iter()
        .map(|&k| prepared.sample(k, delay_cycles))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    const RATE: f64 = 500.0;

    fn filtered(signal: &[f64], cutoff: f64) -> Vec<f64> {
        let mut out = Vec::new();
        zero_phase_lowpass(signal, RATE, cutoff, &mut out).unwrap();
        out
    }

    /// A 3 Hz sine through the 25 Hz filter: the same amplitude (within 1 %) and its peaks at
    /// the same samples (no phase lag), ends included.
    #[test]
    fn a_sine_below_the_cutoff_keeps_its_amplitude_and_phase() {
        let n = 2000;
        let f = 3.0;
        let x: Vec<f64> = (0..n)
            .map(|k| (TAU * f * k as f64 / RATE + 0.3).sin())
            .collect();
        let y = filtered(&x, 25.0);
        assert_eq!(y.len(), n);
        let max_error = x
            .iter()
            .zip(&y)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(max_error < 1e-2, "largest deviation {max_error}");
        let peaks = |s: &[f64]| -> Vec<usize> {
            (1..s.len() - 1)
                .filter(|&k| s[k] > s[k - 1] && s[k] >= s[k + 1] && s[k] > 0.5)
                .collect()
        };
        let (px, py) = (peaks(&x), peaks(&y));
        assert!(px.len() >= 10);
        assert_eq!(px, py);
        for &k in &py {
            assert!((y[k] - x[k]).abs() < 1e-2 * x[k].abs(), "peak at {k}");
        }
    }

    /// A sine well above the cutoff is removed; at the cutoff the gain is ½.
    #[test]
    fn the_cutoff_is_where_the_zero_phase_gain_is_one_half() {
        let n = 4000;
        let amplitude = |f: f64| {
            let x: Vec<f64> = (0..n).map(|k| (TAU * f * k as f64 / RATE).sin()).collect();
            let y = filtered(&x, 25.0);
            y[1000..3000].iter().fold(0.0_f64, |m, v| m.max(v.abs()))
        };
        assert!((amplitude(25.0) - 0.5).abs() < 0.01, "{}", amplitude(25.0));
        assert!(amplitude(100.0) < 1e-4, "{}", amplitude(100.0));
    }

    /// A step is filtered symmetrically about its edge (zero phase): y(edge + j) − ½ equals
    /// ½ − y(edge − 1 − j), and the levels far from the edge are kept.
    #[test]
    fn a_step_is_filtered_symmetrically() {
        let n = 1000;
        let x: Vec<f64> = (0..n).map(|k| if k < 500 { 0.0 } else { 1.0 }).collect();
        let y = filtered(&x, 25.0);
        for j in 0..200 {
            let up = y[500 + j] - 0.5;
            let down = 0.5 - y[499 - j];
            assert!((up - down).abs() < 1e-9, "{j}: {up} vs {down}");
        }
        assert!(y[..300].iter().all(|v| v.abs() < 1e-3));
        assert!(y[700..].iter().all(|v| (v - 1.0).abs() < 1e-3));
        // An 8th-order zero-phase step overshoots a little, on both sides alike.
        let overshoot = y.iter().fold(0.0_f64, |m, v| m.max(*v)) - 1.0;
        assert!(overshoot > 0.0 && overshoot < 0.2, "{overshoot}");
    }

    /// The odd reflection: a ramp (and a constant) pass unchanged, ends included.
    #[test]
    fn ramps_pass_unchanged_to_the_ends() {
        let x: Vec<f64> = (0..300).map(|k| 2.0 + 0.01 * k as f64).collect();
        let y = filtered(&x, 25.0);
        for (a, b) in x.iter().zip(&y) {
            assert!((a - b).abs() < 1e-6, "{a} {b}");
        }
        assert_eq!(filtered(&[3.0], 25.0), vec![3.0]);
        assert!(filtered(&[], 25.0).is_empty());
    }

    #[test]
    fn a_cutoff_above_nyquist_is_refused() {
        let mut out = Vec::new();
        assert!(matches!(
            zero_phase_lowpass(&[1.0, 2.0, 3.0], RATE, 300.0, &mut out),
            Err(FitError::InvalidConfig(_))
        ));
        assert!(zero_phase_lowpass(&[1.0, 2.0, 3.0], RATE, 0.0, &mut out).is_err());
    }

    /// Velocity and acceleration of a smooth motion from positions only, with jittered
    /// (non-uniform) time steps; a row with a NaN is named.
    #[test]
    fn samples_differentiate_the_filtered_positions() {
        let model = crate::RobotModel::new(&crate::RobotDescription::default_robot());
        let mech = model.dynamics.mechanism;
        let mut rec = Recording::default();
        let mut t = 0.0;
        let motion = |t: f64| {
            let w = TAU * 0.8;
            (
                model.home_m + 0.04 * Vector2::new((w * t).sin(), (1.3 * w * t).cos()),
                0.04 * Vector2::new(w * (w * t).cos(), -1.3 * w * (1.3 * w * t).sin()),
                -0.04 * Vector2::new(w * w * (w * t).sin(), 1.69 * w * w * (1.3 * w * t).cos()),
            )
        };
        for k in 0..3000 {
            let (p, _, _) = motion(t);
            rec.push(
                t,
                p,
                Vector2::new(f64::NAN, 0.0),
                Vector3::new(1.0, 2.0, 3.0),
            );
            t += 0.002 * (1.0 + 0.1 * ((k * 7919) % 13) as f64 / 13.0 - 0.05);
        }
        let config = FilterConfig::default();
        let samples = dynamic_samples(&rec, 1, &config, &mech).unwrap();
        assert!(samples.len() > 200, "{}", samples.len());
        let mut prepared = Prepared::default();
        prepared.process(&rec, &config, &mech, 1, 0.0).unwrap();
        let mut worst = [0.0_f64; 3];
        for (s, &k) in samples.iter().zip(&prepared.kept) {
            assert!((s.time_s - rec.time_s[k]).abs() < 2e-4, "{k}");
            let (p, v, a) = motion(s.time_s);
            worst[0] = worst[0].max((s.position_m - p).norm());
            worst[1] = worst[1].max((s.velocity_m_s - v).norm() / v.norm().max(0.05));
            worst[2] = worst[2].max((s.acceleration_m_s2 - a).norm() / a.norm().max(0.5));
            assert!((s.torque_nm - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-9);
            assert!(s.sign.iter().all(|v| v.abs() <= 1.2));
        }
        // Position 1e-6 m, velocity 0.1 %, acceleration 1 % (of its scale), with 5 % jitter.
        assert!(
            worst[0] < 1e-6 && worst[1] < 1e-3 && worst[2] < 1e-2,
            "{worst:?}"
        );
        let mut backwards = rec.clone();
        backwards.time_s[700] = backwards.time_s[698];
        assert!(matches!(
            dynamic_samples(&backwards, 1, &config, &mech),
            Err(FitError::Malformed { .. })
        ));
        let mut short = rec.clone();
        short.torque_nm.pop();
        assert!(matches!(
            dynamic_samples(&short, 1, &config, &mech),
            Err(FitError::Malformed { .. })
        ));
        rec.torque_nm[1234].y = f64::INFINITY;
        assert_eq!(
            dynamic_samples(&rec, 1, &config, &mech),
            Err(FitError::NonFinite {
                recording: 0,
                row: 1234
            })
        );
    }
}
