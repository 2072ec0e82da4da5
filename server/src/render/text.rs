//! Text in snapshots, drawn by the GPU: a glyph atlas rasterized once from the embedded font
//! (DejaVu Sans, the one the figures use) and textured quads that sample it (pure layout here;
//! the texture and its pipeline live in [`super::Renderer`]).

use ab_glyph::{Font, FontRef, PxScale, ScaleFont};

/// The font, embedded so a snapshot looks the same on a machine without fonts.
pub const FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

/// The size glyphs are rasterized at [px per em]; text is drawn at any size by scaling the quads.
pub const ATLAS_EM_PX: f32 = 48.0;

/// The characters the atlas holds: printable ASCII and the few symbols labels use.
const EXTRA: &str = "µ·×→−±|≈";

/// One glyph in the atlas, metrics in atlas pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GlyphEntry {
    /// Its rectangle in the atlas [px]: x, y, width, height.
    pub rect: [u32; 4],
    /// From the pen position on the baseline to the rectangle's top-left [px].
    pub offset: [f32; 2],
    /// How far the pen moves [px].
    pub advance: f32,
}

/// The rasterized glyphs: an 8-bit coverage image and where each character is in it.
#[derive(Debug, Clone)]
pub struct GlyphAtlas {
    /// Width of the image [px].
    pub width: u32,
    /// Height of the image [px].
    pub height: u32,
    /// Coverage, 0–255, row by row.
    pub pixels: Vec<u8>,
    glyphs: Vec<(char, GlyphEntry)>,
    /// Ascent above the baseline [px].
    pub ascent: f32,
}

impl GlyphAtlas {
    /// Rasterize the atlas (a few milliseconds; once per renderer).
    pub fn build() -> Self {
        let font = FontRef::try_from_slice(FONT).expect("the embedded font parses");
        let scale = PxScale::from(ATLAS_EM_PX);
        let scaled = font.as_scaled(scale);
        let chars: Vec<char> = (' '..='~').chain(EXTRA.chars()).collect();
        let (width, pad) = (1024u32, 2u32);
        let (mut x, mut y, mut row_height) = (pad, pad, 0u32);
        let mut placed = Vec::new();
        for &c in &chars {
            let id = font.glyph_id(c);
            let advance = scaled.h_advance(id);
            let glyph = id.with_scale_and_position(scale, ab_glyph::point(0.0, 0.0));
            let Some(outlined) = font.outline_glyph(glyph) else {
                placed.push((
                    c,
                    GlyphEntry {
                        advance,
                        ..Default::default()
                    },
                    None,
                ));
                continue;
            };
            let b = outlined.px_bounds();
            let (w, h) = (b.width().ceil() as u32, b.height().ceil() as u32);
            if x + w + pad > width {
                (x, y, row_height) = (pad, y + row_height + pad, 0);
            }
            let entry = GlyphEntry {
                rect: [x, y, w, h],
                offset: [b.min.x, b.min.y],
                advance,
            };
            placed.push((c, entry, Some(outlined)));
            x += w + pad;
            row_height = row_height.max(h);
        }
        let height = (y + row_height + pad).next_power_of_two();
        let mut pixels = vec![0u8; (width * height) as usize];
        let mut glyphs = Vec::with_capacity(placed.len());
        for (c, entry, outlined) in placed {
            if let Some(o) = outlined {
                let [gx, gy, gw, gh] = entry.rect;
                o.draw(|px, py, coverage| {
                    if px < gw && py < gh {
                        let i = ((gy + py) * width + gx + px) as usize;
                        pixels[i] = (coverage.clamp(0.0, 1.0) * 255.0).round() as u8;
                    }
                });
            }
            glyphs.push((c, entry));
        }
        Self {
            width,
            height,
            pixels,
            glyphs,
            ascent: scaled.ascent(),
        }
    }

    /// The entry of `c`, or of `?` for a character the atlas lacks.
    pub fn glyph(&self, c: char) -> GlyphEntry {
        self.glyphs
            .iter()
            .find(|(g, _)| *g == c)
            .or_else(|| self.glyphs.iter().find(|(g, _)| *g == '?'))
            .map(|(_, e)| *e)
            .unwrap_or_default()
    }

    /// The width of `text` at `size_px` [px].
    pub fn measure(&self, text: &str, size_px: f64) -> f64 {
        let k = size_px / ATLAS_EM_PX as f64;
        text.chars().map(|c| self.glyph(c).advance as f64 * k).sum()
    }
}

/// How a label sits on its anchor point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Align {
    /// The text starts at the anchor.
    Left,
    /// The text is centred on it.
    Centre,
    /// The text ends at it.
    Right,
}

/// A line of text to draw: anchored on its baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    /// What it says.
    pub text: String,
    /// The anchor [px from the image's left].
    pub x_px: f64,
    /// The baseline [px from the image's top].
    pub baseline_px: f64,
    /// The font size [px per em].
    pub size_px: f64,
    /// Linear RGBA, straight alpha.
    pub color: [f32; 4],
    /// Where the anchor is along the text.
    pub align: Align,
}

/// One vertex of a text quad: clip-space position, atlas coordinates (0–1), colour.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TextVertex {
    /// Clip space x, y.
    pub position: [f32; 2],
    /// Atlas u, v.
    pub uv: [f32; 2],
    /// Linear-light RGBA, straight alpha.
    pub color: [f32; 4],
}

/// Bytes per text vertex.
pub const TEXT_VERTEX_BYTES: usize = 32;

impl TextVertex {
    /// Append the vertex's bytes (little-endian f32s).
    pub fn write(&self, out: &mut Vec<u8>) {
        for v in self.position.iter().chain(&self.uv).chain(&self.color) {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

/// The quads (two triangles per glyph) of `labels` in a `width` × `height` image.
pub fn layout(atlas: &GlyphAtlas, labels: &[Label], width: u32, height: u32) -> Vec<TextVertex> {
    let (w, h) = (width as f64, height as f64);
    let clip = |x: f64, y: f64| [(x / w * 2.0 - 1.0) as f32, (1.0 - y / h * 2.0) as f32];
    let (aw, ah) = (atlas.width as f32, atlas.height as f32);
    let mut out = Vec::new();
    for label in labels {
        let k = label.size_px / ATLAS_EM_PX as f64;
        let mut pen = match label.align {
            Align::Left => label.x_px,
            Align::Centre => label.x_px - atlas.measure(&label.text, label.size_px) / 2.0,
            Align::Right => label.x_px - atlas.measure(&label.text, label.size_px),
        };
        for c in label.text.chars() {
            let g = atlas.glyph(c);
            let [gx, gy, gw, gh] = g.rect;
            if gw > 0 && gh > 0 {
                let x0 = pen + g.offset[0] as f64 * k;
                let y0 = label.baseline_px + g.offset[1] as f64 * k;
                let (x1, y1) = (x0 + gw as f64 * k, y0 + gh as f64 * k);
                let (u0, v0) = (gx as f32 / aw, gy as f32 / ah);
                let (u1, v1) = ((gx + gw) as f32 / aw, (gy + gh) as f32 / ah);
                let v = |x, y, u, vv| TextVertex {
                    position: clip(x, y),
                    uv: [u, vv],
                    color: label.color,
                };
                let (a, b, cc, d) = (
                    v(x0, y0, u0, v0),
                    v(x1, y0, u1, v0),
                    v(x1, y1, u1, v1),
                    v(x0, y1, u0, v1),
                );
                out.extend_from_slice(&[a, b, cc, a, cc, d]);
            }
            pen += g.advance as f64 * k;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_atlas_holds_every_label_character_with_ink() {
        let atlas = GlyphAtlas::build();
        for c in "0123456789 cm µm run-t=s.·|error|".chars() {
            let g = atlas.glyph(c);
            assert!(g.advance > 0.0, "{c:?}");
            if c != ' ' {
                let [x, y, w, h] = g.rect;
                assert!(w > 0 && h > 0, "{c:?}");
                let ink: u32 = (y..y + h)
                    .flat_map(|r| (x..x + w).map(move |col| (r, col)))
                    .map(|(r, col)| atlas.pixels[(r * atlas.width + col) as usize] as u32)
                    .sum();
                assert!(ink > 0, "{c:?} has no ink");
            }
        }
        assert!(atlas.height <= 1024);
    }

    #[test]
    fn labels_lay_out_left_centred_and_right_within_their_measure() {
        let atlas = GlyphAtlas::build();
        let label = |align| Label {
            text: "5 cm".into(),
            x_px: 400.0,
            baseline_px: 300.0,
            size_px: 16.0,
            color: [0.0, 0.0, 0.0, 1.0],
            align,
        };
        let width = atlas.measure("5 cm", 16.0);
        assert!(width > 20.0 && width < 50.0, "{width}");
        for (align, left) in [
            (Align::Left, 400.0),
            (Align::Centre, 400.0 - width / 2.0),
            (Align::Right, 400.0 - width),
        ] {
            let quads = layout(&atlas, &[label(align)], 800, 600);
            // "5", "c", "m": three glyphs with ink, six vertices each.
            assert_eq!(quads.len(), 18);
            let xs: Vec<f64> = quads
                .iter()
                .map(|v| (v.position[0] as f64 + 1.0) / 2.0 * 800.0)
                .collect();
            let min = xs.iter().copied().fold(f64::INFINITY, f64::min);
            let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            assert!(
                min >= left - 1.0 && max <= left + width + 1.0,
                "{align:?}: {min}–{max}"
            );
        }
    }
}
