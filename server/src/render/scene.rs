//! What a snapshot shows, and its tessellation into coloured triangles (pure: no GPU).
//!
//! The picture is the dashboard's 2D view: light grid (1 cm, 5 cm) and a 5 cm scale bar, the
//! workspace outline, the three bases, active and passive links as thick lines with round ends,
//! joints as discs, the end-effector, the desired path (dashed), the actual trail (optionally
//! coloured by tracking error, with a gradient legend), the reference marker, and an inset that
//! magnifies the error around the end-effector (its ring is 0.5 mm). [`labels`] gives the text
//! ("5 cm", the legend's numbers, the inset's ring, the run and its time), drawn from a glyph
//! atlas by the renderer.

use nalgebra::Vector2;
use trident_control::RobotDescription;
use trident_runtime::Mode;

use crate::run_row::RunRow;

/// Radius of the magnifier's outer ring in error units [m].
pub const INSET_RING_M: f64 = 0.0005;

/// One trail point with its tracking error magnitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrailPoint {
    /// Position [m].
    pub position_m: [f64; 2],
    /// |error| there [m].
    pub error_m: f64,
}

/// Everything a snapshot draws.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Bases [m].
    pub bases_m: [[f64; 2]; 3],
    /// Active link lengths [m].
    pub active_link_m: [f64; 3],
    /// The workspace outline (where the margins hold) [m].
    pub outline_m: Vec<[f64; 2]>,
    /// A point from which the outline is star-shaped (the robot's home) [m].
    pub outline_centre_m: [f64; 2],
    /// Active joint angles now [rad].
    pub angles_rad: [f64; 3],
    /// End-effector position now [m].
    pub position_m: [f64; 2],
    /// Where it should be now [m].
    pub reference_m: Option<[f64; 2]>,
    /// Tracking error now (reference − position) [m], for the magnifier.
    pub error_m: [f64; 2],
    /// The desired path [m].
    pub path_m: Vec<[f64; 2]>,
    /// The actual trail.
    pub trail: Vec<TrailPoint>,
    /// Colour the trail by its error (with a legend from 0 to `error_scale_m`).
    pub colour_by_error: bool,
    /// Full scale of the error colours [m].
    pub error_scale_m: f64,
    /// The line at the top right: the run and the time shown (e.g. `run-… · t = 12.34 s`).
    pub caption: Option<String>,
}

impl Scene {
    /// The robot at `position_m` at rest, nothing else.
    pub fn at_rest(
        robot: &RobotDescription,
        outline_m: Vec<[f64; 2]>,
        position_m: [f64; 2],
    ) -> Self {
        let mechanism = robot.mechanism();
        let angles = mechanism
            .joint_angles(&Vector2::from(position_m), None)
            .map(|a| [a.active_rad[0], a.active_rad[1], a.active_rad[2]])
            .unwrap_or([0.0; 3]);
        Self {
            bases_m: [0, 1, 2].map(|i| robot.chain[i].base_m),
            active_link_m: [0, 1, 2].map(|i| robot.chain[i].active_link_m),
            outline_m,
            outline_centre_m: robot.home_m,
            angles_rad: angles,
            position_m,
            reference_m: None,
            error_m: [0.0; 2],
            path_m: Vec::new(),
            trail: Vec::new(),
            colour_by_error: true,
            error_scale_m: INSET_RING_M,
            caption: None,
        }
    }

    /// A recorded run (its rows): the desired path, the trail while running or stopping with
    /// its errors, and the pose of the last row.
    pub fn from_run(
        robot: &RobotDescription,
        outline_m: Vec<[f64; 2]>,
        rows: &[RunRow],
    ) -> Result<Self, String> {
        let last = rows.last().ok_or("no samples")?;
        let mut scene = Self::at_rest(robot, outline_m, robot.home_m);
        for r in rows {
            scene.path_m.push([r.xd, r.yd]);
            if matches!(r.mode, Mode::Running | Mode::Stopping) {
                scene.trail.push(TrailPoint {
                    position_m: [r.x, r.y],
                    error_m: r.ex.hypot(r.ey),
                });
            }
        }
        scene.angles_rad = [last.qa1, last.qa2, last.qa3];
        scene.position_m = [last.x, last.y];
        scene.reference_m = Some([last.xd, last.yd]);
        scene.error_m = [last.ex, last.ey];
        scene.caption = Some(format!("t = {:.2} s", last.t));
        scene.auto_error_scale();
        Ok(scene)
    }

    /// A full scale for the error colours: the trail's largest error rounded up to 0.1 mm.
    pub fn auto_error_scale(&mut self) {
        let max = self.trail.iter().map(|p| p.error_m).fold(0.0, f64::max);
        self.error_scale_m = ((max / 1e-4).ceil() * 1e-4).max(1e-4);
    }
}

/// One vertex: clip-space position and linear RGBA.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Vertex {
    /// Clip space x, y.
    pub position: [f32; 2],
    /// Linear-light RGBA, straight alpha.
    pub color: [f32; 4],
}

/// Bytes per vertex in the vertex buffer.
pub const VERTEX_BYTES: usize = 24;

impl Vertex {
    /// Append the vertex's bytes (little-endian f32s).
    pub fn write(&self, out: &mut Vec<u8>) {
        for v in self.position.iter().chain(self.color.iter()) {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

/// An sRGB colour (0–255 per channel, alpha 0–1) in linear light.
fn rgb(hex: u32, alpha: f32) -> [f32; 4] {
    let channel = |shift: u32| {
        let c = ((hex >> shift) & 0xff) as f32 / 255.0;
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    [channel(16), channel(8), channel(0), alpha]
}

/// The error colour ramp: blue (0) → teal → amber → red (full scale), in linear light.
pub fn error_colour(fraction: f64) -> [f32; 4] {
    const STOPS: [u32; 4] = [0x1f5fbf, 0x1c9a8a, 0xe0a000, 0xc62828];
    let f = fraction.clamp(0.0, 1.0) * 3.0;
    let k = (f.floor() as usize).min(2);
    let t = (f - k as f64) as f32;
    let (a, b) = (rgb(STOPS[k], 1.0), rgb(STOPS[k + 1], 1.0));
    [0, 1, 2, 3].map(|i| a[i] + (b[i] - a[i]) * t)
}

/// Triangles in pixel space, converted to clip space at the end.
struct Canvas {
    width: f64,
    height: f64,
    vertices: Vec<Vertex>,
}

type Px = Vector2<f64>;

impl Canvas {
    fn vertex(&mut self, p: Px, color: [f32; 4]) {
        self.vertices.push(Vertex {
            position: [
                (p.x / self.width * 2.0 - 1.0) as f32,
                (1.0 - p.y / self.height * 2.0) as f32,
            ],
            color,
        });
    }

    fn triangle(&mut self, a: Px, b: Px, c: Px, color: [f32; 4]) {
        self.vertex(a, color);
        self.vertex(b, color);
        self.vertex(c, color);
    }

    fn quad(&mut self, a: Px, b: Px, c: Px, d: Px, color: [f32; 4]) {
        self.triangle(a, b, c, color);
        self.triangle(a, c, d, color);
    }

    fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, color: [f32; 4]) {
        self.quad(
            Px::new(x0, y0),
            Px::new(x1, y0),
            Px::new(x1, y1),
            Px::new(x0, y1),
            color,
        );
    }

    fn segment(&mut self, a: Px, b: Px, width: f64, color: [f32; 4]) {
        let d = b - a;
        let len = d.norm();
        if len <= 0.0 {
            return;
        }
        let n = Px::new(-d.y, d.x) / len * (width / 2.0);
        self.quad(a + n, b + n, b - n, a - n, color);
    }

    fn disc(&mut self, c: Px, r: f64, color: [f32; 4]) {
        let n = 40;
        for k in 0..n {
            let a0 = std::f64::consts::TAU * k as f64 / n as f64;
            let a1 = std::f64::consts::TAU * (k + 1) as f64 / n as f64;
            self.triangle(
                c,
                c + Px::new(a0.cos(), a0.sin()) * r,
                c + Px::new(a1.cos(), a1.sin()) * r,
                color,
            );
        }
    }

    fn ring(&mut self, c: Px, r: f64, width: f64, color: [f32; 4]) {
        let n = 64;
        let (ri, ro) = (r - width / 2.0, r + width / 2.0);
        for k in 0..n {
            let a0 = std::f64::consts::TAU * k as f64 / n as f64;
            let a1 = std::f64::consts::TAU * (k + 1) as f64 / n as f64;
            let (u0, u1) = (Px::new(a0.cos(), a0.sin()), Px::new(a1.cos(), a1.sin()));
            self.quad(c + u0 * ri, c + u0 * ro, c + u1 * ro, c + u1 * ri, color);
        }
    }

    /// A + of two bars, `arm` from the centre, `thickness` wide.
    fn crosshair(&mut self, p: Px, arm: f64, thickness: f64, color: [f32; 4]) {
        let t = thickness / 2.0;
        self.rect(p.x - arm, p.y - t, p.x + arm, p.y + t, color);
        self.rect(p.x - t, p.y - arm, p.x + t, p.y + arm, color);
    }

    /// A thick line with round ends.
    fn link(&mut self, a: Px, b: Px, width: f64, color: [f32; 4]) {
        self.segment(a, b, width, color);
        self.disc(a, width / 2.0, color);
        self.disc(b, width / 2.0, color);
    }

    fn dashed(&mut self, points: &[Px], width: f64, dash: f64, gap: f64, color: [f32; 4]) {
        let mut on = true;
        let mut left = dash;
        for w in points.windows(2) {
            let (mut a, b) = (w[0], w[1]);
            let mut remaining = (b - a).norm();
            while remaining > 0.0 {
                let step = remaining.min(left);
                let next = a + (b - a).normalize() * step;
                if on {
                    self.segment(a, next, width, color);
                }
                a = next;
                remaining -= step;
                left -= step;
                if left <= 1e-9 {
                    on = !on;
                    left = if on { dash } else { gap };
                }
            }
        }
    }
}

/// World → pixel mapping that fits the workspace and the bases, y up.
struct View {
    scale: f64,
    ox: f64,
    oy: f64,
    x0: f64,
    y0: f64,
    height: f64,
}

impl View {
    fn fit(scene: &Scene, width: f64, height: f64) -> Self {
        let (mut x0, mut y0, mut x1, mut y1) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        // Everything that is drawn: the workspace, the bases and the passive joints now.
        let joints: Vec<[f64; 2]> = (0..3)
            .map(|i| {
                let (b, q) = (scene.bases_m[i], scene.angles_rad[i]);
                [
                    b[0] + scene.active_link_m[i] * q.cos(),
                    b[1] + scene.active_link_m[i] * q.sin(),
                ]
            })
            .collect();
        for p in scene
            .outline_m
            .iter()
            .chain(scene.bases_m.iter())
            .chain(joints.iter())
        {
            x0 = x0.min(p[0]);
            y0 = y0.min(p[1]);
            x1 = x1.max(p[0]);
            y1 = y1.max(p[1]);
        }
        let pad = 0.04;
        let (x0, y0, x1, y1) = (x0 - pad, y0 - pad, x1 + pad, y1 + pad);
        let scale = (width / (x1 - x0)).min(height / (y1 - y0));
        Self {
            scale,
            ox: (width - scale * (x1 - x0)) / 2.0,
            oy: (height - scale * (y1 - y0)) / 2.0,
            x0,
            y0,
            height,
        }
    }

    fn px(&self, p: [f64; 2]) -> Px {
        Px::new(
            self.ox + (p[0] - self.x0) * self.scale,
            self.height - self.oy - (p[1] - self.y0) * self.scale,
        )
    }

    fn world_x(&self, px: f64) -> f64 {
        self.x0 + (px - self.ox) / self.scale
    }

    fn world_y(&self, py: f64) -> f64 {
        self.y0 + (self.height - self.oy - py) / self.scale
    }
}

/// The most points of the path, and of the trail, one image draws: with the spacings below,
/// a bound on the vertices (and so on the vertex buffer) whatever the run's length.
pub const MAX_DRAWN_POINTS: usize = 20_000;
/// The desired path is drawn through points at least this far apart [px].
const PATH_SPACING_PX: f64 = 0.5;
/// The trail is drawn through points at least this far apart [px].
const TRAIL_SPACING_PX: f64 = 1.0;

/// The indices of `points` (in pixels) to draw: runs of consecutive points within
/// `spacing_px` of the run's first are each drawn as one point, the one of largest `weight`;
/// the first and last points are always kept. The spacing grows so that at most
/// [`MAX_DRAWN_POINTS`] (+1) are kept.
pub(crate) fn decimate(
    points: &[Px],
    weight: impl Fn(usize) -> f64,
    spacing_px: f64,
) -> Vec<usize> {
    let n = points.len();
    if n <= 2 {
        return (0..n).collect();
    }
    let length: f64 = points.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    let spacing = spacing_px.max(length / MAX_DRAWN_POINTS as f64);
    let mut kept = vec![0];
    let (mut start, mut best) = (1, 1);
    for i in 1..n - 1 {
        if (points[i] - points[start]).norm() >= spacing {
            kept.push(best);
            (start, best) = (i, i);
        } else if weight(i) > weight(best) {
            best = i;
        }
    }
    if start < n - 1 {
        kept.push(best);
    }
    kept.push(n - 1);
    kept.dedup();
    kept
}

/// Tessellate `scene` for a `width` × `height` image.
pub fn tessellate(scene: &Scene, width: u32, height: u32) -> Vec<Vertex> {
    let (w, h) = (width as f64, height as f64);
    let mut c = Canvas {
        width: w,
        height: h,
        vertices: Vec::with_capacity(64 * 1024),
    };
    let view = View::fit(scene, w, h);
    // Line widths scale with the image, so that a 4096 px picture looks like an 800 px one.
    let u = w.min(h) / 800.0;

    c.rect(0.0, 0.0, w, h, rgb(0xffffff, 1.0));
    // Grid: 1 cm, darker every 5 cm, over the whole image.
    let (gx0, gx1) = (
        (view.world_x(0.0) * 100.0).ceil() as i64,
        (view.world_x(w) * 100.0).floor() as i64,
    );
    let (gy0, gy1) = (
        (view.world_y(h) * 100.0).ceil() as i64,
        (view.world_y(0.0) * 100.0).floor() as i64,
    );
    for g in gx0..=gx1 {
        let x = view.px([g as f64 / 100.0, 0.0]).x;
        let color = if g % 5 == 0 {
            rgb(0xe1e6eb, 1.0)
        } else {
            rgb(0xf1f3f5, 1.0)
        };
        c.rect(x - 0.5 * u, 0.0, x + 0.5 * u, h, color);
    }
    for g in gy0..=gy1 {
        let y = view.px([0.0, g as f64 / 100.0]).y;
        let color = if g % 5 == 0 {
            rgb(0xe1e6eb, 1.0)
        } else {
            rgb(0xf1f3f5, 1.0)
        };
        c.rect(0.0, y - 0.5 * u, w, y + 0.5 * u, color);
    }

    // Workspace: a fan from the centre (the outline is star-shaped from it), then its edge.
    if scene.outline_m.len() > 2 {
        let centre = view.px(scene.outline_centre_m);
        let n = scene.outline_m.len();
        for k in 0..n {
            let (a, b) = (
                view.px(scene.outline_m[k]),
                view.px(scene.outline_m[(k + 1) % n]),
            );
            c.triangle(centre, a, b, rgb(0x1f5fbf, 0.07));
        }
        for k in 0..n {
            let (a, b) = (
                view.px(scene.outline_m[k]),
                view.px(scene.outline_m[(k + 1) % n]),
            );
            c.segment(a, b, 1.5 * u, rgb(0x1f5fbf, 0.5));
        }
    }

    // Desired path, dashed; thinned to what the image can show.
    let path: Vec<Px> = scene.path_m.iter().map(|p| view.px(*p)).collect();
    let path: Vec<Px> = decimate(&path, |_| 0.0, PATH_SPACING_PX)
        .into_iter()
        .map(|i| path[i])
        .collect();
    c.dashed(&path, 2.0 * u, 8.0 * u, 5.0 * u, rgb(0x5d6b7a, 1.0));

    // Actual trail, thinned to a point per pixel of its length, each kept point the largest
    // error of those it stands for (so the picture keeps the error's peaks).
    let trail: Vec<Px> = scene.trail.iter().map(|p| view.px(p.position_m)).collect();
    let kept = decimate(&trail, |i| scene.trail[i].error_m, TRAIL_SPACING_PX);
    for w2 in kept.windows(2) {
        let color = if scene.colour_by_error {
            error_colour(scene.trail[w2[1]].error_m / scene.error_scale_m)
        } else {
            rgb(0xe07b00, 1.0)
        };
        let (a, b) = (trail[w2[0]], trail[w2[1]]);
        c.segment(a, b, 3.0 * u, color);
        c.disc(b, 1.5 * u, color);
    }

    // Chains.
    let o = view.px(scene.position_m);
    for i in 0..3 {
        let base = scene.bases_m[i];
        let q = scene.angles_rad[i];
        let joint = [
            base[0] + scene.active_link_m[i] * q.cos(),
            base[1] + scene.active_link_m[i] * q.sin(),
        ];
        let (a, b) = (view.px(base), view.px(joint));
        c.link(a, b, 12.0 * u, rgb(0x2b3a4e, 1.0));
        c.link(b, o, 8.0 * u, rgb(0x7d93ad, 1.0));
        c.disc(b, 6.0 * u, rgb(0x2b3a4e, 1.0));
        c.disc(b, 3.5 * u, rgb(0xffffff, 1.0));
        let s = 11.0 * u;
        c.rect(a.x - s, a.y - s, a.x + s, a.y + s, rgb(0x1d232b, 1.0));
        c.disc(a, 4.0 * u, rgb(0x7d93ad, 1.0));
    }
    c.disc(o, 8.0 * u, rgb(0x1d232b, 1.0));
    c.disc(o, 3.0 * u, rgb(0xffffff, 1.0));

    // Where it should be now.
    if let Some(r) = scene.reference_m {
        c.crosshair(view.px(r), 12.0 * u, 2.0 * u, rgb(0xc62828, 1.0));
    }

    // The magnifier: the error around the reference, ring = 0.5 mm (and 0.25 mm).
    // Top left: the corner the shipped robot leaves free.
    let (centre, r) = inset_circle(u);
    c.disc(centre, r + 1.5 * u, rgb(0xc5ccd4, 1.0));
    c.disc(centre, r, rgb(0xffffff, 1.0));
    c.ring(centre, r / 2.0, 1.0 * u, rgb(0xe1e6eb, 1.0));
    c.crosshair(centre, 10.0 * u, 2.0 * u, rgb(0xc62828, 1.0));
    let k = r / INSET_RING_M;
    // The robot is at reference − error: draw it there, clamped to the ring.
    let mut d = Px::new(-scene.error_m[0], scene.error_m[1]) * k;
    if d.norm() > r {
        d *= r / d.norm();
    }
    c.disc(centre + d, 5.0 * u, rgb(0x1d232b, 1.0));

    // Scale bar: 5 cm with end ticks.
    let bar = 0.05 * view.scale;
    let (x, y) = (20.0 * u, h - 22.0 * u);
    c.rect(x, y - 1.5 * u, x + bar, y + 1.5 * u, rgb(0x1d232b, 1.0));
    c.rect(
        x - 1.5 * u,
        y - 7.0 * u,
        x + 1.5 * u,
        y + 7.0 * u,
        rgb(0x1d232b, 1.0),
    );
    c.rect(
        x + bar - 1.5 * u,
        y - 7.0 * u,
        x + bar + 1.5 * u,
        y + 7.0 * u,
        rgb(0x1d232b, 1.0),
    );

    // Error legend: a gradient bar from 0 to full scale, with ticks at quarters.
    if scene.colour_by_error && !scene.trail.is_empty() {
        let (lx, ly, lw, lh) = legend_box(w, h, u);
        let steps = 50;
        for s in 0..steps {
            let f0 = s as f64 / steps as f64;
            let f1 = (s + 1) as f64 / steps as f64;
            c.rect(
                lx + lw * f0,
                ly,
                lx + lw * f1 + 0.5,
                ly + lh,
                error_colour((f0 + f1) / 2.0),
            );
        }
        for q in 0..=4 {
            let x = lx + lw * q as f64 / 4.0;
            c.rect(
                x - 0.75 * u,
                ly + lh,
                x + 0.75 * u,
                ly + lh + 6.0 * u,
                rgb(0x1d232b, 1.0),
            );
        }
    }
    c.vertices
}

/// The magnifier's centre and radius [px].
fn inset_circle(u: f64) -> (Px, f64) {
    let r = 70.0 * u;
    (Px::new(r + 18.0 * u, r + 18.0 * u), r)
}

/// The error legend's bar: left, top, width, height [px].
fn legend_box(w: f64, h: f64, u: f64) -> (f64, f64, f64, f64) {
    let (lw, lh) = (200.0 * u, 10.0 * u);
    ((w - lw) / 2.0, h - 44.0 * u, lw, lh)
}

/// The text of the picture, placed beside what it names: "5 cm" over the scale bar, the error
/// legend's numbers under its ticks (µm), the inset's ring, and the caption at the top right.
pub fn labels(scene: &Scene, width: u32, height: u32) -> Vec<super::text::Label> {
    use super::text::{Align, Label};
    let (w, h) = (width as f64, height as f64);
    let u = w.min(h) / 800.0;
    let ink = rgb(0x1d232b, 1.0);
    let muted = rgb(0x55606b, 1.0);
    let label = |text: String, x_px: f64, baseline_px: f64, size: f64, color, align| Label {
        text,
        x_px,
        baseline_px,
        size_px: size * u,
        color,
        align,
    };
    let mut out = vec![label(
        "5 cm".into(),
        20.0 * u,
        h - 34.0 * u,
        15.0,
        ink,
        Align::Left,
    )];
    let (centre, r) = inset_circle(u);
    out.push(label(
        "error (ring 0.5 mm)".into(),
        centre.x,
        centre.y + r + 18.0 * u,
        13.0,
        muted,
        Align::Centre,
    ));
    if scene.colour_by_error && !scene.trail.is_empty() {
        let (lx, ly, lw, lh) = legend_box(w, h, u);
        let full_um = scene.error_scale_m * 1e6;
        for q in 0..=4 {
            let value = full_um * q as f64 / 4.0;
            out.push(label(
                format!("{value:.0}"),
                lx + lw * q as f64 / 4.0,
                ly + lh + 22.0 * u,
                12.0,
                ink,
                Align::Centre,
            ));
        }
        out.push(label(
            "|error| [µm]".into(),
            lx - 8.0 * u,
            ly + lh,
            12.0,
            muted,
            Align::Right,
        ));
    }
    if let Some(caption) = &scene.caption {
        out.push(label(
            caption.clone(),
            w - 16.0 * u,
            28.0 * u,
            15.0,
            ink,
            Align::Right,
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seeded random walks of every length: the kept indices rise, include both ends and the
    /// largest weight, leave no dropped point farther than twice the spacing from a kept one,
    /// and stay within the bound.
    #[test]
    fn decimation_keeps_ends_peaks_and_shape_within_its_bound() {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for case in 0..300 {
            let n = [0, 1, 2, 3, 10, 1000, 30_000][case % 7];
            let step = [0.01, 0.3, 2.0][case % 3];
            let mut p = Px::new(400.0, 400.0);
            let mut points = Vec::with_capacity(n);
            let mut weights = Vec::with_capacity(n);
            for _ in 0..n {
                p += Px::new(next() - 0.5, next() - 0.5) * step;
                points.push(p);
                weights.push(next());
            }
            let kept = decimate(&points, |i| weights[i], 1.0);
            if n == 0 {
                assert!(kept.is_empty());
                continue;
            }
            assert_eq!((kept[0], *kept.last().unwrap()), (0, n - 1));
            assert!(kept.windows(2).all(|w| w[0] < w[1]));
            assert!(kept.len() <= MAX_DRAWN_POINTS + 3);
            let peak = (0..n)
                .max_by(|a, b| weights[*a].total_cmp(&weights[*b]))
                .unwrap();
            assert!(kept.contains(&peak), "the largest weight is kept");
            let length: f64 = points.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
            let spacing = 1.0f64.max(length / MAX_DRAWN_POINTS as f64);
            for (i, q) in points.iter().enumerate() {
                // Within the spacing of its run's first point, as the kept one is.
                let near = kept
                    .iter()
                    .any(|k| (points[*k] - q).norm() <= 2.0 * spacing + 1e-9);
                assert!(near, "point {i} of {n} is near a kept one");
            }
        }
    }

    /// Issue 14, defect 3: a 100 000-point trail (a 200-s run) tessellates to a bounded
    /// vertex buffer, far under wgpu's 256 MiB.
    #[test]
    fn regression_a_long_run_needs_a_bounded_vertex_buffer() {
        let robot = RobotDescription::default_robot();
        let mut scene = Scene::at_rest(&robot, Vec::new(), robot.home_m);
        scene.trail = (0..100_000)
            .map(|k| {
                let a = k as f64 * 0.004;
                TrailPoint {
                    position_m: [0.29 + 0.06 * a.cos(), 0.25 + 0.06 * a.sin()],
                    error_m: 1e-4 * (1.0 + (k as f64 * 0.01).sin()),
                }
            })
            .collect();
        scene.path_m = scene.trail.iter().map(|p| p.position_m).collect();
        let vertices = tessellate(&scene, 4096, 4096);
        let bytes = vertices.len() * VERTEX_BYTES;
        assert!(bytes < 64 << 20, "{bytes} bytes of vertices");
    }

    fn scene() -> Scene {
        let robot = RobotDescription::default_robot();
        let outline: Vec<[f64; 2]> = (0..36)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 36.0;
                [0.29 + 0.1 * a.cos(), 0.25 + 0.1 * a.sin()]
            })
            .collect();
        Scene::at_rest(&robot, outline, robot.home_m)
    }

    #[test]
    fn every_vertex_is_finite_and_within_a_line_width_of_the_image() {
        let mut s = scene();
        s.trail = (0..100)
            .map(|k| TrailPoint {
                position_m: [0.29 + 0.0005 * k as f64, 0.25],
                error_m: 1e-5 * k as f64,
            })
            .collect();
        s.path_m = s.trail.iter().map(|p| p.position_m).collect();
        s.auto_error_scale();
        assert!((s.error_scale_m - 1e-3).abs() < 1e-12);
        let v = tessellate(&s, 800, 600);
        assert_eq!(v.len() % 3, 0);
        assert!(v.len() > 1000);
        for x in &v {
            // Grid lines at the edge reach half a line width past it; the GPU clips them.
            assert!(
                x.position.iter().all(|c| c.is_finite() && c.abs() <= 1.01),
                "{x:?}"
            );
            assert!(x.color.iter().all(|c| (0.0..=1.0).contains(c)));
        }
    }

    #[test]
    fn the_error_ramp_runs_from_blue_to_red() {
        let (low, high) = (error_colour(0.0), error_colour(1.0));
        assert!(low[2] > low[0] && high[0] > high[2]);
        assert_eq!(error_colour(2.0), high);
    }
}
