//! The Bode plot of a report: magnitude, phase and coherence over a logarithmic frequency
//! axis, the measurement solid (low-coherence points ringed), the model dashed, the figures
//! in the title.

use std::path::Path;

use anyhow::{Context as _, anyhow};
use plotters::prelude::*;

use super::FrfReport;
use crate::figures::{PALETTE, draw_line, register_font};
use trident_control::frequency::InjectionInput;

/// A frequency tick as people write it: 0.5, 1, 10, 50.
fn frequency_label(v: &f64) -> String {
    if *v >= 1.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

fn bounds(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if lo > hi {
        return (-1.0, 1.0);
    }
    let span = (hi - lo).max(1e-6);
    (lo - pad * span, hi + pad * span)
}

/// Write `report` as a Bode plot to `path` (PNG, 1200 × 1000).
pub fn write_png(report: &FrfReport, path: &Path) -> anyhow::Result<()> {
    register_font();
    let f = &report.frequencies_hz;
    let (f0, f1) = (
        f.first().copied().unwrap_or(0.5) * 0.9,
        f.last().copied().unwrap_or(50.0) * 1.1,
    );
    let what = match report.input {
        InjectionInput::Reference => "T = x/r",
        InjectionInput::Force => "x/d [dB re 1 m/N]",
    };
    let fmt = |v: Option<f64>, unit: &str| v.map_or("—".into(), |v| format!("{v:.1} {unit}"));
    let title = match report.input {
        InjectionInput::Reference => format!(
            "{} on {}, {} — bandwidth {} (model {}), GM {} (model {}), PM {} (model {})",
            report.controller.to_uppercase(),
            report.axis.name(),
            super::amplitude_text(report.amplitude, report.input),
            fmt(report.measured.bandwidth_hz, "Hz"),
            fmt(report.model.bandwidth_hz, "Hz"),
            fmt(report.measured.gain_margin_db, "dB"),
            fmt(report.model.gain_margin_db, "dB"),
            fmt(report.measured.phase_margin_deg, "°"),
            fmt(report.model.phase_margin_deg, "°"),
        ),
        InjectionInput::Force => format!(
            "{} on {}, disturbance response at {}",
            report.controller.to_uppercase(),
            report.axis.name(),
            super::amplitude_text(report.amplitude, report.input)
        ),
    };
    let root = BitMapBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let root = root
        .titled(&title, ("sans-serif", 18))
        .map_err(|e| anyhow!("{e}"))?;
    let (top, rest) = root.split_vertically(400);
    let (middle, bottom) = rest.split_vertically(330);
    let panels = [
        (
            &top,
            format!("magnitude of {what}"),
            "magnitude [dB]",
            &report.magnitude_db,
            &report.model_magnitude_db,
        ),
        (
            &middle,
            "phase (lag negative)".to_string(),
            "phase [°]",
            &report.phase_deg,
            &report.model_phase_deg,
        ),
    ];
    for (area, caption, y_label, measured, model) in panels {
        let y = bounds(measured.iter().chain(model.iter()).copied(), 0.08);
        let mut chart = ChartBuilder::on(area)
            .caption(caption, ("sans-serif", 15))
            .margin(8)
            .x_label_area_size(34)
            .y_label_area_size(64)
            .build_cartesian_2d((f0..f1).log_scale(), y.0..y.1)
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("frequency [Hz]")
            .y_desc(y_label)
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 13))
            .light_line_style(RGBColor(235, 235, 235))
            .x_label_formatter(&frequency_label)
            .y_label_formatter(&|v| format!("{v:.1}"))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        let points = |v: &[f64]| f.iter().copied().zip(v.iter().copied()).collect::<Vec<_>>();
        draw_line(&mut chart, &points(measured), PALETTE[2], false, "measured")?;
        draw_line(&mut chart, &points(model), PALETTE[1], true, "model")?;
        let low: Vec<(f64, f64)> = f
            .iter()
            .zip(measured.iter())
            .zip(&report.low_coherence)
            .filter(|(_, low)| **low)
            .map(|((f, v), _)| (*f, *v))
            .collect();
        chart
            .draw_series(
                low.into_iter()
                    .map(|p| Circle::new(p, 4, ShapeStyle::from(&RGBColor(120, 120, 120)))),
            )
            .map_err(|e| anyhow!("{e}"))?
            .label(format!("coherence < {}", report.coherence_threshold))
            .legend(|(x, y)| {
                Circle::new((x + 9, y), 4, ShapeStyle::from(&RGBColor(120, 120, 120)))
            });
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 12))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .position(SeriesLabelPosition::LowerLeft)
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
    }
    let mut chart = ChartBuilder::on(&bottom)
        .caption("coherence γ²", ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(34)
        .y_label_area_size(64)
        .build_cartesian_2d((f0..f1).log_scale(), 0.0..1.05)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("frequency [Hz]")
        .y_desc("γ²")
        .label_style(("sans-serif", 12))
        .axis_desc_style(("sans-serif", 13))
        .light_line_style(RGBColor(235, 235, 235))
        .x_label_formatter(&frequency_label)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    draw_line(
        &mut chart,
        &f.iter()
            .copied()
            .zip(report.coherence.iter().copied())
            .collect::<Vec<_>>(),
        PALETTE[3],
        false,
        "coherence",
    )?;
    draw_line(
        &mut chart,
        &[
            (f0, report.coherence_threshold),
            (f1, report.coherence_threshold),
        ],
        RGBColor(120, 120, 120),
        true,
        "threshold",
    )?;
    root.present()
        .map_err(|e| anyhow!("{e}"))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
