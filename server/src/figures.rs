//! PNG figures with plotters: stacked or side-by-side panels of line series.
//!
//! The font (DejaVu Sans, `assets/fonts/`) is embedded, so figures render identically on a
//! machine with no fonts installed.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, anyhow};
use plotters::prelude::*;

static FONT: Once = Once::new();

/// Register the embedded font once (every figure calls it first).
pub(crate) fn register_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
        // Registration only fails for an unparsable font, which a build-time asset is not.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, bytes);
    });
}

/// The colours of the three controllers (and more series), print-friendly.
pub const PALETTE: [RGBColor; 5] = [
    RGBColor(0, 0, 0),
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

/// One line series.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// Colour.
    pub color: RGBColor,
    /// Dashed (used for the desired path).
    pub dashed: bool,
    /// Points (x, y).
    pub points: Vec<(f64, f64)>,
}

/// One panel.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Caption.
    pub title: String,
    /// x-axis label with unit.
    pub x_label: String,
    /// y-axis label with unit.
    pub y_label: String,
    /// Series to draw.
    pub series: Vec<Series>,
    /// Same scale on both axes (for paths).
    pub equal_aspect: bool,
}

fn bounds(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = x;
    for s in &panel.series {
        for &(px, py) in &s.points {
            x = (x.0.min(px), x.1.max(px));
            y = (y.0.min(py), y.1.max(py));
        }
    }
    let pad = |(lo, hi): (f64, f64)| {
        let span = if hi > lo { hi - lo } else { lo.abs().max(1e-9) };
        (lo - 0.05 * span, hi + 0.05 * span)
    };
    let (mut x, mut y) = (pad(x), pad(y));
    if panel.equal_aspect {
        let span = (x.1 - x.0).max(y.1 - y.0) / 2.0;
        let (cx, cy) = ((x.0 + x.1) / 2.0, (y.0 + y.1) / 2.0);
        x = (cx - span, cx + span);
        y = (cy - span, cy + span);
    }
    (x, y)
}

/// Draw one line series on `chart` with its legend entry: 2 px solid, or 1 px dashed.
pub(crate) fn draw_line<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    points: &[(f64, f64)],
    color: RGBColor,
    dashed: bool,
    label: &str,
) -> anyhow::Result<()>
where
    DB: DrawingBackend + 'a,
    CT: CoordTranslate<From = (f64, f64)>,
{
    let style = ShapeStyle::from(&color).stroke_width(if dashed { 1 } else { 2 });
    let legend = move |(x, y): (i32, i32)| {
        PathElement::new(
            vec![(x, y), (x + 18, y)],
            ShapeStyle::from(&color).stroke_width(2),
        )
    };
    if dashed {
        chart
            .draw_series(DashedLineSeries::new(points.iter().copied(), 6, 4, style))
            .map_err(|e| anyhow!("{e}"))?
            .label(label)
            .legend(legend);
    } else {
        chart
            .draw_series(LineSeries::new(points.iter().copied(), style))
            .map_err(|e| anyhow!("{e}"))?
            .label(label)
            .legend(legend);
    }
    Ok(())
}

/// Draw `panels` into a PNG of `size` pixels, in a grid of `rows` × `columns`, under `title`.
pub fn draw(
    path: &Path,
    size: (u32, u32),
    title: &str,
    rows: usize,
    columns: usize,
    panels: &[Panel],
) -> anyhow::Result<()> {
    register_font();
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| anyhow!("{e}"))?;
    let areas = root.split_evenly((rows, columns));
    for (area, panel) in areas.iter().zip(panels) {
        let ((x0, x1), (y0, y1)) = bounds(panel);
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(38)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc(panel.x_label.as_str())
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 13))
            .light_line_style(RGBColor(235, 235, 235))
            .x_label_formatter(&|v| format!("{v:.3}"))
            .y_label_formatter(&|v| format!("{v:.3}"))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for s in &panel.series {
            draw_line(&mut chart, &s.points, s.color, s.dashed, &s.label)?;
        }
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 12))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
    }
    root.present()
        .map_err(|e| anyhow!("{e}"))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
