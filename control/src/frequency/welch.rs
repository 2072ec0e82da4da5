//! The H1 estimate of a frequency response from a recorded input and output, with Welch's
//! averaging, and the coherence γ² per frequency.
//!
//! The record is cut into segments of [`WelchConfig::segment_s`] that overlap by
//! [`WelchConfig::overlap`] (50 % by default); each segment's mean is removed and a Hann window
//! w(n) = sin²(πn/N) applied; at each evaluation frequency f the windowed segments' discrete
//! Fourier sums X(f) = Σ w(n)x(n)e^{−j2πfnT} (a direct sum by phasor rotation, re-anchored
//! every 1024 samples — no FFT, any frequency, not only bins) accumulate
//! P_xx = Σ|X|², P_yy = Σ|Y|², P_yx = Σ Y·X̄ over the segments, and
//!
//! ```text
//! H1(f) = P_yx / P_xx          γ²(f) = |P_yx|² / (P_xx·P_yy)
//! ```
//! H1 is unbiased by noise on the output; γ² is 1 for a noise-free linear system and falls
//! with output noise, nonlinearity (friction reversing, say) and leakage. The window's scale
//! cancels in both ratios. A point where the input has no power gets H = 0 and γ² = 0.
//!
//! **The default segment** is [`DEFAULT_SEGMENT_PERIODS`] periods of the lowest frequency
//! (8 s for the default 0.5 Hz): the Hann window's main lobe is ±2 bins wide, so the lowest
//! point sits four bins above DC, clear of the mean's leakage, and its estimate smooths the
//! response over f_min ± f_min/2; a 60 s record then gives 14 segments at 50 % overlap. A
//! multisine is best analysed with one segment per period (its tones then fall on bins, two
//! bins apart: the Hann window keeps them separate) — [`WelchConfig::for_signal`] chooses.

use std::f64::consts::{PI, TAU};

use nalgebra::Complex;

use super::FrequencyError;
use super::signal::{ExcitationSignal, SignalKind};

/// Default segment length in periods of the lowest frequency of interest.
pub const DEFAULT_SEGMENT_PERIODS: f64 = 4.0;

/// Default evaluation points per decade.
pub const DEFAULT_POINTS_PER_DECADE: usize = 20;

/// Samples between re-anchoring the rotating phasor on an exact sin/cos.
const REANCHOR: usize = 1024;

/// A record at least this share of one segment is analysed as one shorter segment.
pub const SHORT_RECORD_SHARE: f64 = 0.99;

/// Welch's segmentation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WelchConfig {
    /// Segment length [s].
    pub segment_s: f64,
    /// Overlap of consecutive segments, a fraction in [0, 1).
    pub overlap: f64,
}

impl Default for WelchConfig {
    /// 8 s segments (four periods of 0.5 Hz), Hann, 50 % overlap.
    fn default() -> Self {
        Self::for_band(super::signal::DEFAULT_F_MIN_HZ)
    }
}

impl WelchConfig {
    /// Segments of [`DEFAULT_SEGMENT_PERIODS`] periods of `f_min_hz`, 50 % overlap.
    pub fn for_band(f_min_hz: f64) -> Self {
        Self {
            segment_s: DEFAULT_SEGMENT_PERIODS / f_min_hz,
            overlap: 0.5,
        }
    }

    /// The segmentation for a record of `signal`: a chirp as [`for_band`](Self::for_band) of its
    /// lowest frequency, but at most half the record (so that at least three overlapping
    /// segments cover all of it: with one, the sweep's end lies outside every segment and γ²
    /// is 1 by construction); a multisine one period per segment, 50 % overlap.
    pub fn for_signal(signal: &ExcitationSignal) -> Self {
        match signal.kind {
            SignalKind::Chirp => {
                let mut c = Self::for_band(signal.f_min_hz);
                c.segment_s = c.segment_s.min(signal.total_duration_s() / 2.0);
                c
            }
            SignalKind::Multisine => Self {
                segment_s: signal.duration_s,
                overlap: 0.5,
            },
        }
    }
}

/// A measured frequency response.
#[derive(Debug, Clone, PartialEq)]
pub struct FrequencyResponse {
    /// Where it was evaluated [Hz].
    pub frequencies_hz: Vec<f64>,
    /// H1 = output/input at each frequency (complex).
    pub response: Vec<Complex<f64>>,
    /// γ² at each frequency, in [0, 1].
    pub coherence: Vec<f64>,
    /// Segments averaged.
    pub segments: usize,
}

impl FrequencyResponse {
    /// |H| in dB at each frequency.
    pub fn magnitude_db(&self) -> Vec<f64> {
        self.response
            .iter()
            .map(|h| 20.0 * h.norm().log10())
            .collect()
    }

    /// ∠H in degrees at each frequency, unwrapped from the lowest frequency up (lag negative).
    pub fn phase_deg(&self) -> Vec<f64> {
        super::margins::unwrapped_phase_deg(&self.response)
    }

    /// Which points have γ² ≥ `threshold` (the others are marked, not dropped).
    pub fn usable(&self, threshold: f64) -> Vec<bool> {
        self.coherence.iter().map(|c| *c >= threshold).collect()
    }
}

/// `points_per_decade` log-spaced frequencies from `f_min_hz` to `f_max_hz`, both included
/// (at least the two ends).
pub fn log_frequencies(f_min_hz: f64, f_max_hz: f64, points_per_decade: usize) -> Vec<f64> {
    if !(f_min_hz > 0.0 && f_max_hz > f_min_hz && f_max_hz.is_finite()) {
        return vec![f_min_hz];
    }
    let decades = (f_max_hz / f_min_hz).log10();
    let steps = ((decades * points_per_decade.max(1) as f64).ceil() as usize).max(1);
    (0..=steps)
        .map(|k| f_min_hz * (f_max_hz / f_min_hz).powf(k as f64 / steps as f64))
        .collect()
}

/// H1 and γ² of `output` against `input` (one sample each per `period_s`) at
/// `points_per_decade` log-spaced frequencies from `f_min_hz` to `f_max_hz`.
pub fn estimate(
    input: &[f64],
    output: &[f64],
    period_s: f64,
    f_min_hz: f64,
    f_max_hz: f64,
    points_per_decade: usize,
    config: &WelchConfig,
) -> Result<FrequencyResponse, FrequencyError> {
    if !(f_min_hz.is_finite() && f_min_hz > 0.0) {
        return Err(FrequencyError::invalid(
            "f_min_hz",
            format!("must be finite and positive, got {f_min_hz}"),
        ));
    }
    if !(f_max_hz.is_finite() && f_max_hz > f_min_hz) {
        return Err(FrequencyError::invalid(
            "f_max_hz",
            format!("must be finite and above f_min_hz = {f_min_hz}, got {f_max_hz}"),
        ));
    }
    if points_per_decade == 0 {
        return Err(FrequencyError::invalid(
            "points_per_decade",
            "must be at least 1",
        ));
    }
    let frequencies = log_frequencies(f_min_hz, f_max_hz, points_per_decade);
    estimate_at(input, output, period_s, &frequencies, config)
}

/// H1 and γ² of `output` against `input` at the given frequencies [Hz] (each in (0, Nyquist)).
/// Scratch buffers are allocated once per call.
pub fn estimate_at(
    input: &[f64],
    output: &[f64],
    period_s: f64,
    frequencies_hz: &[f64],
    config: &WelchConfig,
) -> Result<FrequencyResponse, FrequencyError> {
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(FrequencyError::invalid(
            "period_s",
            format!("must be finite and positive, got {period_s}"),
        ));
    }
    if input.len() != output.len() {
        return Err(FrequencyError::invalid(
            "output",
            format!(
                "must have as many samples as the input ({}), got {}",
                input.len(),
                output.len()
            ),
        ));
    }
    if let Some(k) = input
        .iter()
        .chain(output.iter())
        .position(|v| !v.is_finite())
    {
        let (field, k) = if k < input.len() {
            ("input", k)
        } else {
            ("output", k - input.len())
        };
        return Err(FrequencyError::invalid(
            field,
            format!("sample {k} is not finite"),
        ));
    }
    if !(config.overlap.is_finite() && (0.0..1.0).contains(&config.overlap)) {
        return Err(FrequencyError::invalid(
            "overlap",
            format!("must be in [0, 1), got {}", config.overlap),
        ));
    }
    let n = if config.segment_s.is_finite() && config.segment_s > 0.0 {
        (config.segment_s / period_s).round() as usize
    } else {
        0
    };
    if n < 8 {
        return Err(FrequencyError::invalid(
            "segment_s",
            format!(
                "must span at least 8 samples of {period_s} s, got {} s",
                config.segment_s
            ),
        ));
    }
    // A record a few cycles short of one segment (a live measurement loses the cycle the path
    // ends in; a request of exactly 4/f_min is one segment long) is one shorter segment.
    let n = if input.len() < n && input.len() as f64 >= SHORT_RECORD_SHARE * n as f64 {
        input.len()
    } else {
        n
    };
    if input.len() < n {
        return Err(FrequencyError::invalid(
            "input",
            format!(
                "has {} samples ({} s), shorter than one segment of {} s",
                input.len(),
                input.len() as f64 * period_s,
                config.segment_s
            ),
        ));
    }
    let nyquist = 0.5 / period_s;
    if let Some(f) = frequencies_hz
        .iter()
        .find(|f| !(f.is_finite() && **f > 0.0 && **f < nyquist))
    {
        return Err(FrequencyError::invalid(
            "frequencies_hz",
            format!("must lie in (0, {nyquist}) Hz (Nyquist), got {f}"),
        ));
    }
    let hop = (((1.0 - config.overlap) * n as f64).round() as usize).max(1);
    let window: Vec<f64> = (0..n)
        .map(|k| (PI * k as f64 / n as f64).sin().powi(2))
        .collect();
    let mut xs = vec![0.0; n];
    let mut ys = vec![0.0; n];
    let m = frequencies_hz.len();
    let mut pxx = vec![0.0; m];
    let mut pyy = vec![0.0; m];
    let mut pyx = vec![Complex::new(0.0, 0.0); m];
    let mut segments = 0;
    let mut start = 0;
    while start + n <= input.len() {
        let (x, y) = (&input[start..start + n], &output[start..start + n]);
        let (mx, my) = (mean(x), mean(y));
        for k in 0..n {
            xs[k] = (x[k] - mx) * window[k];
            ys[k] = (y[k] - my) * window[k];
        }
        for (i, f) in frequencies_hz.iter().enumerate() {
            let (cx, cy) = dft_pair(&xs, &ys, f * period_s);
            pxx[i] += cx.norm_sqr();
            pyy[i] += cy.norm_sqr();
            pyx[i] += cy * cx.conj();
        }
        segments += 1;
        start += hop;
    }
    let mut response = Vec::with_capacity(m);
    let mut coherence = Vec::with_capacity(m);
    for i in 0..m {
        if pxx[i] > 0.0 && pxx[i].is_finite() {
            response.push(pyx[i] / pxx[i]);
            let c = if pyy[i] > 0.0 {
                pyx[i].norm_sqr() / (pxx[i] * pyy[i])
            } else {
                0.0
            };
            coherence.push(c.clamp(0.0, 1.0));
        } else {
            response.push(Complex::new(0.0, 0.0));
            coherence.push(0.0);
        }
    }
    Ok(FrequencyResponse {
        frequencies_hz: frequencies_hz.to_vec(),
        response,
        coherence,
        segments,
    })
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Σ x(k)e^{−j2πνk} and the same of y, ν in cycles per sample, by a rotating phasor.
fn dft_pair(x: &[f64], y: &[f64], cycles_per_sample: f64) -> (Complex<f64>, Complex<f64>) {
    let omega = TAU * cycles_per_sample;
    let step = Complex::new(omega.cos(), -omega.sin());
    let (mut sx, mut sy) = (Complex::new(0.0, 0.0), Complex::new(0.0, 0.0));
    let mut phasor = Complex::new(1.0, 0.0);
    for k in 0..x.len() {
        if k % REANCHOR == 0 {
            let angle = -TAU * (cycles_per_sample * k as f64).fract();
            phasor = Complex::new(angle.cos(), angle.sin());
        }
        sx += phasor * x[k];
        sy += phasor * y[k];
        phasor *= step;
    }
    (sx, sy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// y(k) = b0 x(k) + b1 x(k−1) − a1 y(k−1): H(z) = (b0 + b1 z⁻¹)/(1 + a1 z⁻¹).
    const B0: f64 = 0.3;
    const B1: f64 = 0.2;
    const A1: f64 = -0.6;

    fn filter(x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; x.len()];
        for k in 0..x.len() {
            let (xp, yp) = if k > 0 {
                (x[k - 1], y[k - 1])
            } else {
                (0.0, 0.0)
            };
            y[k] = B0 * x[k] + B1 * xp - A1 * yp;
        }
        y
    }

    fn exact(f_hz: f64, period_s: f64) -> Complex<f64> {
        let z_inv = Complex::from_polar(1.0, -TAU * f_hz * period_s);
        (Complex::new(B0, 0.0) + z_inv * B1) / (Complex::new(1.0, 0.0) + z_inv * A1)
    }

    fn white(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = SplitMix64::new(seed);
        (0..n).map(|_| rng.normal()).collect()
    }

    #[test]
    fn a_known_filter_is_recovered_exactly_without_noise() {
        let period = 0.002;
        let x = white(40_000, 3);
        let y = filter(&x);
        let config = WelchConfig {
            segment_s: 4.0,
            overlap: 0.5,
        };
        let r = estimate(&x, &y, period, 0.5, 200.0, 20, &config).unwrap();
        assert_eq!(r.segments, 39);
        assert_eq!(r.frequencies_hz.len(), 54);
        assert!((r.frequencies_hz[0] - 0.5).abs() < 1e-12);
        assert!((r.frequencies_hz.last().unwrap() - 200.0).abs() < 1e-9);
        for i in 0..r.frequencies_hz.len() {
            let h = exact(r.frequencies_hz[i], period);
            let rel = (r.response[i] - h).norm() / h.norm();
            // The filter's memory (a few samples) against 2000-sample segments.
            assert!(
                rel < 2e-3,
                "{} Hz: {} vs {h}",
                r.frequencies_hz[i],
                r.response[i]
            );
            assert!(r.coherence[i] > 0.999, "{}", r.coherence[i]);
        }
    }

    /// Regression: a live measurement of exactly 4/f_min loses the cycle its path ends in, and
    /// the estimate refused the 1999 samples left of a 2000-sample segment.
    #[test]
    fn a_record_one_cycle_short_of_a_segment_is_one_shorter_segment() {
        let period = 0.002;
        let x = white(1999, 9);
        let y = filter(&x);
        let config = WelchConfig {
            segment_s: 4.0,
            overlap: 0.5,
        };
        let r = estimate(&x, &y, period, 1.0, 100.0, 10, &config).unwrap();
        assert_eq!(r.segments, 1);
        let x = white(1900, 9);
        let y = filter(&x);
        assert!(estimate(&x, &y, period, 1.0, 100.0, 10, &config).is_err());
    }

    #[test]
    fn output_noise_lowers_the_coherence_but_not_h1() {
        let period = 0.002;
        let x = white(40_000, 5);
        let clean = filter(&x);
        let noise = white(40_000, 6);
        // White output noise of 0.3 times the input's level.
        let y: Vec<f64> = clean.iter().zip(&noise).map(|(c, n)| c + 0.3 * n).collect();
        let config = WelchConfig {
            segment_s: 4.0,
            overlap: 0.5,
        };
        let r = estimate(&x, &y, period, 1.0, 100.0, 10, &config).unwrap();
        for i in 0..r.frequencies_hz.len() {
            let f = r.frequencies_hz[i];
            let h = exact(f, period);
            // γ² = |H|²Sxx / (|H|²Sxx + Snn) for white x and n.
            let expected = h.norm_sqr() / (h.norm_sqr() + 0.09);
            assert!(r.coherence[i] < 0.99, "{f} Hz: {}", r.coherence[i]);
            assert!(
                (r.coherence[i] - expected).abs() < 0.15,
                "{f} Hz: γ² {} vs {expected}",
                r.coherence[i]
            );
            let rel = (r.response[i] - h).norm() / h.norm();
            assert!(rel < 0.25, "{f} Hz: {} vs {h}", r.response[i]);
        }
    }

    #[test]
    fn no_input_power_means_no_coherence() {
        let x = vec![1.0; 5000];
        let y = vec![2.0; 5000];
        let r = estimate(&x, &y, 0.002, 1.0, 10.0, 5, &WelchConfig::for_band(1.0)).unwrap();
        assert!(r.coherence.iter().all(|c| *c == 0.0));
        assert!(r.response.iter().all(|h| h.norm() == 0.0));
    }

    #[test]
    fn bad_arguments_name_the_field() {
        let x = vec![0.0; 100];
        let c = WelchConfig::default();
        let field = |e: FrequencyError| match e {
            FrequencyError::Invalid { field, .. } => field,
            other => panic!("{other}"),
        };
        let e = estimate(&x, &x[..99], 0.002, 1.0, 10.0, 5, &c).unwrap_err();
        assert_eq!(field(e), "output");
        let e = estimate(&x, &x, 0.002, 1.0, 10.0, 5, &c).unwrap_err();
        assert_eq!(field(e), "input");
        let short = WelchConfig {
            segment_s: 0.1,
            overlap: 1.0,
        };
        assert_eq!(
            field(estimate(&x, &x, 0.002, 1.0, 10.0, 5, &short).unwrap_err()),
            "overlap"
        );
        let ok = WelchConfig {
            segment_s: 0.1,
            overlap: 0.5,
        };
        assert_eq!(
            field(estimate(&x, &x, 0.002, 1.0, 300.0, 5, &ok).unwrap_err()),
            "frequencies_hz"
        );
        assert_eq!(
            field(estimate(&x, &x, 0.002, 10.0, 1.0, 5, &ok).unwrap_err()),
            "f_max_hz"
        );
        let mut nan = x.clone();
        nan[7] = f64::NAN;
        let e = estimate(&x, &nan, 0.002, 1.0, 10.0, 5, &ok).unwrap_err();
        assert!(e.to_string().contains("sample 7"), "{e}");
    }
}
