//! The figures of a closed loop from its sampled response T(f): the −3 dB bandwidth and the
//! resonance peak of T, and, through the open loop L = T/(1 − T) (unity feedback), the gain and
//! phase margins with their crossover frequencies.
//!
//! - low-frequency level: |T| at the lowest usable point;
//! - bandwidth: where |T| first falls 3 dB below that level (interpolated linearly in dB over
//!   log f);
//! - resonance peak: max |T| in dB minus the low-frequency level (≥ 0);
//! - crossover: where |L| first falls through 1 (0 dB); phase margin 180° + ∠L there, with ∠L
//!   taken in (−360°, 0°];
//! - phase crossover: from the crossover up, where ∠L (unwrapped from the crossover, starting in
//!   (−360°, 0°]) first falls through −180°; gain margin −20·log₁₀|L| there. Without a crossover
//!   in the band the search starts at the lowest point.
//!
//! A figure whose crossing is not inside the sampled band is `None`. Points marked unusable
//! (low coherence) are skipped, so a crossing is interpolated between the usable points around
//! it.

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

/// What a closed loop's response says about it; `None` where the crossing lies outside the
/// sampled band.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct LoopFigures {
    /// Where |T| falls 3 dB below its low-frequency value [Hz].
    pub bandwidth_hz: Option<f64>,
    /// Largest |T| above its low-frequency value [dB].
    pub resonance_peak_db: Option<f64>,
    /// −20·log₁₀|L| where ∠L falls through −180° [dB].
    pub gain_margin_db: Option<f64>,
    /// 180° + ∠L where |L| falls through 1 [°].
    pub phase_margin_deg: Option<f64>,
    /// Where |L| falls through 1 [Hz].
    pub crossover_hz: Option<f64>,
    /// Where ∠L falls through −180° [Hz].
    pub phase_crossover_hz: Option<f64>,
}

/// The open loop of a unity-feedback closed loop: L = T/(1 − T).
pub fn open_loop(closed_loop: Complex<f64>) -> Complex<f64> {
    closed_loop / (Complex::new(1.0, 0.0) - closed_loop)
}

/// The phases of `response` in degrees, unwrapped from the first point (taken in (−180°, 180°])
/// so that neighbours differ by less than 180°.
pub fn unwrapped_phase_deg(response: &[Complex<f64>]) -> Vec<f64> {
    unwrap_from(response.iter().map(|h| h.arg().to_degrees()), false)
}

/// Unwrap principal phases [°]; the first is kept in (−180, 180] or, with `negative`, moved
/// into (−360, 0].
fn unwrap_from(phases: impl Iterator<Item = f64>, negative: bool) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    for p in phases {
        let value = match out.last() {
            None if negative && p > 0.0 => p - 360.0,
            None => p,
            Some(prev) => p + 360.0 * ((prev - p) / 360.0).round(),
        };
        out.push(value);
    }
    out
}

/// Where `y` first falls through `level` between neighbours, interpolated in log f: the
/// frequency and the fraction between the two points (index of the lower one).
fn falling_through(f: &[f64], y: &[f64], level: f64, from: usize) -> Option<(f64, usize, f64)> {
    for i in (from + 1)..y.len() {
        if y[i - 1] >= level && y[i] < level {
            let u = (level - y[i - 1]) / (y[i] - y[i - 1]);
            let ln = f[i - 1].ln() + u * (f[i].ln() - f[i - 1].ln());
            return Some((ln.exp(), i - 1, u));
        }
    }
    None
}

/// The figures of the closed loop sampled as `closed_loop` at `frequencies_hz` (ascending),
/// skipping points where `usable` is false (a shorter or empty mask counts the rest usable).
pub fn loop_figures(
    frequencies_hz: &[f64],
    closed_loop: &[Complex<f64>],
    usable: &[bool],
) -> LoopFigures {
    let mut f = Vec::with_capacity(frequencies_hz.len());
    let mut t = Vec::with_capacity(frequencies_hz.len());
    for (i, (fi, ti)) in frequencies_hz.iter().zip(closed_loop).enumerate() {
        let ok = usable.get(i).copied().unwrap_or(true)
            && fi.is_finite()
            && *fi > 0.0
            && ti.re.is_finite()
            && ti.im.is_finite()
            && ti.norm() > 0.0
            && *ti != Complex::new(1.0, 0.0);
        if ok {
            f.push(*fi);
            t.push(*ti);
        }
    }
    let mut figures = LoopFigures::default();
    if f.len() < 2 {
        return figures;
    }
    let magnitude_db: Vec<f64> = t.iter().map(|h| 20.0 * h.norm().log10()).collect();
    let low = magnitude_db[0];
    figures.bandwidth_hz = falling_through(&f, &magnitude_db, low - 3.0, 0).map(|c| c.0);
    let peak = magnitude_db
        .iter()
        .fold(f64::NEG_INFINITY, |m, v| m.max(*v));
    figures.resonance_peak_db = Some(peak - low);

    let l: Vec<Complex<f64>> = t.iter().map(|h| open_loop(*h)).collect();
    let l_db: Vec<f64> = l.iter().map(|h| 20.0 * h.norm().log10()).collect();
    let crossover = falling_through(&f, &l_db, 0.0, 0);
    let mut search_from = 0;
    if let Some((fc, i, u)) = crossover {
        let pair = unwrap_from(
            [l[i].arg(), l[i + 1].arg()]
                .map(f64::to_degrees)
                .into_iter(),
            true,
        );
        let mut phase = pair[0] + u * (pair[1] - pair[0]);
        // Into (−360°, 0°]: the margin then lies in (−180°, 180°].
        phase -= 360.0 * (phase / 360.0).ceil();
        figures.crossover_hz = Some(fc);
        figures.phase_margin_deg = Some(180.0 + phase);
        search_from = i;
    }
    let phase = unwrap_from(l[search_from..].iter().map(|h| h.arg().to_degrees()), true);
    if let Some((fp, i, u)) = falling_through(&f[search_from..], &phase, -180.0, 0) {
        let j = search_from + i;
        figures.phase_crossover_hz = Some(fp);
        figures.gain_margin_db = Some(-(l_db[j] + u * (l_db[j + 1] - l_db[j])));
    }
    figures
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frequency::welch::log_frequencies;
    use std::f64::consts::TAU;

    /// L(s) = k·e^{−sτ}/(s(s + a)), closed with unity feedback.
    fn analytic(f_hz: f64, k: f64, a: f64, tau: f64) -> (Complex<f64>, Complex<f64>) {
        let s = Complex::new(0.0, TAU * f_hz);
        let l = Complex::new(k, 0.0) * (-s * tau).exp() / (s * (s + a));
        (l, l / (Complex::new(1.0, 0.0) + l))
    }

    /// Bisection of a monotone g on [lo, hi] for g = 0.
    fn root(lo: f64, hi: f64, g: impl Fn(f64) -> f64) -> f64 {
        let (mut lo, mut hi) = (lo, hi);
        let sign_lo = g(lo).signum();
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if g(mid).signum() == sign_lo {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }

    #[test]
    fn margins_of_an_analytic_loop() {
        let (k, a, tau) = (4000.0, 40.0, 0.004);
        let f = log_frequencies(0.1, 200.0, 400);
        let t: Vec<Complex<f64>> = f.iter().map(|f| analytic(*f, k, a, tau).1).collect();
        let figures = loop_figures(&f, &t, &[]);
        // Exact: |L| = 1 and ∠L = −180°.
        let fc = root(0.1, 200.0, |f| analytic(f, k, a, tau).0.norm() - 1.0);
        let l_c = analytic(fc, k, a, tau).0;
        let mut phase_c = l_c.arg().to_degrees();
        if phase_c > 0.0 {
            phase_c -= 360.0;
        }
        let pm = 180.0 + phase_c;
        // ∠L = −90° − atan(ω/a) − ωτ, monotone: −180° where atan(ω/a) + ωτ = 90°.
        let fp = root(0.1, 200.0, |f| {
            let w = TAU * f;
            (w / a).atan() + w * tau - std::f64::consts::FRAC_PI_2
        });
        let gm = -20.0 * analytic(fp, k, a, tau).0.norm().log10();
        assert!(
            (figures.crossover_hz.unwrap() / fc - 1.0).abs() < 1e-3,
            "{figures:?} {fc}"
        );
        assert!(
            (figures.phase_margin_deg.unwrap() - pm).abs() < 0.05,
            "{figures:?} {pm}"
        );
        assert!(
            (figures.phase_crossover_hz.unwrap() / fp - 1.0).abs() < 1e-3,
            "{figures:?} {fp}"
        );
        assert!(
            (figures.gain_margin_db.unwrap() - gm).abs() < 0.02,
            "{figures:?} {gm}"
        );
        assert!(pm > 20.0 && pm < 70.0 && gm > 3.0, "{pm} {gm}");
        // Bandwidth: |T| = 1/√2 of its low-frequency value (≈ 1).
        let low = t[0].norm();
        let fb = root(fc, fp * 2.0, |f| {
            20.0 * (analytic(f, k, a, tau).1.norm() / low).log10() + 3.0
        });
        assert!(
            (figures.bandwidth_hz.unwrap() / fb - 1.0).abs() < 1e-3,
            "{figures:?} {fb}"
        );
        let peak = t.iter().map(|h| h.norm()).fold(0.0, f64::max);
        assert!((figures.resonance_peak_db.unwrap() - 20.0 * (peak / low).log10()).abs() < 1e-9);
    }

    #[test]
    fn crossings_outside_the_band_are_none_and_unusable_points_are_skipped() {
        let (k, a, tau) = (4000.0, 40.0, 0.004);
        // Below the crossover only.
        let f = log_frequencies(0.1, 2.0, 50);
        let t: Vec<Complex<f64>> = f.iter().map(|f| analytic(*f, k, a, tau).1).collect();
        let figures = loop_figures(&f, &t, &[]);
        assert_eq!(figures.crossover_hz, None);
        assert_eq!(figures.phase_margin_deg, None);
        assert_eq!(figures.gain_margin_db, None);
        assert_eq!(figures.bandwidth_hz, None);
        // A wild point marked unusable changes nothing.
        let f = log_frequencies(0.1, 200.0, 100);
        let mut t: Vec<Complex<f64>> = f.iter().map(|f| analytic(*f, k, a, tau).1).collect();
        let clean = loop_figures(&f, &t, &[]);
        let i = f
            .iter()
            .position(|v| *v > clean.crossover_hz.unwrap())
            .unwrap();
        t[i] = Complex::new(-40.0, 3.0);
        let mut usable = vec![true; f.len()];
        usable[i] = false;
        let masked = loop_figures(&f, &t, &usable);
        assert!((masked.crossover_hz.unwrap() / clean.crossover_hz.unwrap() - 1.0).abs() < 1e-2);
        assert!((masked.phase_margin_deg.unwrap() - clean.phase_margin_deg.unwrap()).abs() < 0.5);
        assert_ne!(loop_figures(&f, &t, &[]), clean);
    }

    #[test]
    fn phase_unwrapping_is_continuous() {
        let h: Vec<Complex<f64>> = (0..50)
            .map(|k| Complex::from_polar(1.0, -0.3 * k as f64))
            .collect();
        let p = unwrapped_phase_deg(&h);
        for (k, v) in p.iter().enumerate() {
            assert!((v + (0.3 * k as f64).to_degrees()).abs() < 1e-9);
        }
    }
}
