//! A small raster canvas: lines, dots, rectangles and 8×8 bitmap text, saved as PNG. Pure
//! Rust, with the font built in, so pictures render on a headless machine.

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use std::path::Path;

pub type Colour = [u8; 3];

pub const WHITE: Colour = [255, 255, 255];
pub const BLACK: Colour = [20, 20, 20];
pub const GRID: Colour = [225, 225, 225];

pub struct Canvas {
    pub img: RgbImage,
}

impl Canvas {
    pub fn new(w: u32, h: u32) -> Canvas {
        Canvas { img: RgbImage::from_pixel(w, h, Rgb(WHITE)) }
    }

    pub fn width(&self) -> u32 {
        self.img.width()
    }

    pub fn height(&self) -> u32 {
        self.img.height()
    }

    pub fn put(&mut self, x: i64, y: i64, c: Colour) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, Rgb(c));
        }
    }

    pub fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Colour) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.put(x, y, c);
            }
        }
    }

    pub fn dot(&mut self, cx: f64, cy: f64, r: f64, c: Colour) {
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if (dx * dx + dy * dy) as f64 <= r * r {
                    self.put(cx.round() as i64 + dx, cy.round() as i64 + dy, c);
                }
            }
        }
    }

    /// A line of the given width (pixels), by stepping along its length.
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, width: f64, c: Colour) {
        let steps = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as usize;
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            if width <= 1.0 {
                self.put(x.round() as i64, y.round() as i64, c);
            } else {
                self.dot(x, y, width / 2.0, c);
            }
        }
    }

    /// Text with its top-left corner at (x, y), each glyph 8·scale pixels.
    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: i64, c: Colour) {
        use font8x8::UnicodeFonts;
        for (i, ch) in s.chars().enumerate() {
            let glyph = font8x8::BASIC_FONTS.get(ch).or_else(|| font8x8::BASIC_FONTS.get('?')).unwrap_or([0; 8]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits >> col & 1 == 1 {
                        let (px, py) = (x + (i as i64 * 8 + col) * scale, y + row as i64 * scale);
                        self.rect(px, py, px + scale - 1, py + scale - 1, c);
                    }
                }
            }
        }
    }

    pub fn text_width(s: &str, scale: i64) -> i64 {
        s.chars().count() as i64 * 8 * scale
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        crate::fsutil::replace_atomic(path, |tmp| {
            self.img
                .save_with_format(tmp, image::ImageFormat::Png)
                .with_context(|| format!("cannot write {}", tmp.display()))
        })
    }
}

/// A plot area inside a canvas, mapping data coordinates to pixels, with axes and ticks.
pub struct Axes {
    pub left: f64,
    pub top: f64,
    pub width: f64,
    pub height: f64,
    pub x: (f64, f64),
    pub y: (f64, f64),
}

/// About five round tick values covering [lo, hi].
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = (hi - lo).abs().max(1e-12);
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| span / s <= 6.0).unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn label(v: f64) -> String {
    if v.abs() >= 100.0 || v == v.round() {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

impl Axes {
    pub fn px(&self, x: f64) -> f64 {
        self.left + (x - self.x.0) / (self.x.1 - self.x.0) * self.width
    }

    pub fn py(&self, y: f64) -> f64 {
        self.top + self.height - (y - self.y.0) / (self.y.1 - self.y.0) * self.height
    }

    /// Frame, grid, tick labels, axis names and title.
    pub fn draw(&self, c: &mut Canvas, title: &str, xname: &str, yname: &str) {
        for t in ticks(self.x.0, self.x.1) {
            let x = self.px(t);
            c.line(x, self.top, x, self.top + self.height, 1.0, GRID);
            let s = label(t);
            c.text(x as i64 - Canvas::text_width(&s, 1) / 2, (self.top + self.height) as i64 + 6, &s, 1, BLACK);
        }
        for t in ticks(self.y.0, self.y.1) {
            let y = self.py(t);
            c.line(self.left, y, self.left + self.width, y, 1.0, GRID);
            let s = label(t);
            c.text(self.left as i64 - Canvas::text_width(&s, 1) - 6, y as i64 - 4, &s, 1, BLACK);
        }
        let (l, t, r, b) = (self.left, self.top, self.left + self.width, self.top + self.height);
        for (x0, y0, x1, y1) in [(l, t, r, t), (r, t, r, b), (l, b, r, b), (l, t, l, b)] {
            c.line(x0, y0, x1, y1, 1.0, BLACK);
        }
        c.text(l as i64, t as i64 - 22, title, 2, BLACK);
        c.text((l + self.width / 2.0) as i64 - Canvas::text_width(xname, 1) / 2, b as i64 + 20, xname, 1, BLACK);
        c.text(l as i64 - 6 - Canvas::text_width(yname, 1).min(l as i64 - 6), t as i64 - 10, yname, 1, BLACK);
    }

    /// A polyline through the finite points of a series.
    pub fn series(&self, c: &mut Canvas, pts: &[(f64, f64)], width: f64, colour: Colour) {
        let finite: Vec<_> = pts.iter().filter(|(x, y)| x.is_finite() && y.is_finite()).collect();
        for w in finite.windows(2) {
            c.line(self.px(w[0].0), self.py(w[0].1), self.px(w[1].0), self.py(w[1].1), width, colour);
        }
        if finite.len() == 1 {
            c.dot(self.px(finite[0].0), self.py(finite[0].1), width + 1.0, colour);
        }
    }

    /// Legend entries stacked at the top right inside the plot.
    pub fn legend(&self, c: &mut Canvas, entries: &[(&str, Colour)]) {
        let right = (self.left + self.width) as i64 - 8;
        for (i, (name, colour)) in entries.iter().enumerate() {
            let y = self.top as i64 + 8 + i as i64 * 14;
            let x = right - Canvas::text_width(name, 1) - 24;
            c.rect(x, y + 2, x + 14, y + 5, *colour);
            c.text(x + 20, y, name, 1, BLACK);
        }
    }
}

/// Data range of some values with a margin, never empty.
pub fn range(values: impl Iterator<Item = f64>, margin: f64) -> (f64, f64) {
    let (lo, hi) = values.filter(|v| v.is_finite()).fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    if lo > hi {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * margin).max(1e-3);
    (lo - pad, hi + pad)
}
