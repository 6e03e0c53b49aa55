//! Pictures drawn with `plotters` into memory and written as PNG: the shared pieces of
//! every chart (the bundled font, a legend panel beside the plot so that it never covers
//! data, the colours) and the picture type that `render` and `study` save.

use anyhow::{anyhow, Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// The paper's colours: moving found, static found, static called moving, moving missed.
pub const MOVING: RGBColor = RGBColor(220, 30, 30);
pub const STATIC: RGBColor = RGBColor(150, 150, 150);
pub const FALSE_MOVING: RGBColor = RGBColor(30, 170, 50);
pub const FALSE_STATIC: RGBColor = RGBColor(40, 80, 230);
pub const ORANGE: RGBColor = RGBColor(240, 140, 20);

/// The fine grid lines between ticks: barely there.
pub const FAINT: RGBColor = RGBColor(242, 242, 242);

/// Tick text of a whole-number axis (frames): nothing between the integers.
pub fn whole(v: &f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        String::new()
    }
}

/// Width of the legend panel on the right of a chart.
pub const LEGEND_WIDTH: u32 = 250;

const FONT: &[u8] = include_bytes!("font/DejaVuSans.ttf");

/// The bundled font under the name `sans-serif`, registered once per process.
fn register_font() -> Result<()> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = DONE.get_or_init(|| plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok());
    if *ok {
        Ok(())
    } else {
        Err(anyhow!("the bundled font cannot be read"))
    }
}

pub fn font(size: u32) -> TextStyle<'static> {
    ("sans-serif", size).into_font().color(&BLACK)
}

/// Turns a drawing error into one that says what was being drawn.
pub fn drawn<T, E: std::fmt::Debug>(r: std::result::Result<T, E>) -> Result<T> {
    r.map_err(|e| anyhow!("drawing failed: {e:?}"))
}

/// An RGB picture in memory.
pub struct Picture {
    pub width: u32,
    pub height: u32,
    rgb: Vec<u8>,
}

pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

impl Picture {
    /// A white `width × height` picture drawn by `paint`.
    pub fn draw(width: u32, height: u32, paint: impl FnOnce(&Area) -> Result<()>) -> Result<Picture> {
        register_font()?;
        let mut rgb = vec![255u8; (width * height * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
            drawn(root.fill(&WHITE))?;
            paint(&root)?;
            drawn(root.present())?;
        }
        Ok(Picture { width, height, rgb })
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let img = image::RgbImage::from_raw(self.width, self.height, self.rgb.clone())
            .context("a picture buffer of the wrong size")?;
        crate::fsutil::replace_atomic(path, |tmp| {
            img.save_with_format(tmp, image::ImageFormat::Png)
                .with_context(|| format!("cannot write {}", tmp.display()))
        })
    }

    /// The pixels, row by row, RGB.
    pub fn rgb(&self) -> &[u8] {
        &self.rgb
    }

    /// The colour at (x, y), for the tests.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * self.width + x) * 3) as usize;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

/// A chart with two float axes.
pub type XyChart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A chart on `area` over `x` × `y`, with its title, its axis names and the grid drawn;
/// `x_ticks` writes the x tick labels.
pub fn xy_chart<'a, 'b>(
    area: &'a Area<'b>,
    title: &str,
    (x, y): ((f64, f64), (f64, f64)),
    (x_name, y_name): (&str, &str),
    x_ticks: &dyn Fn(&f64) -> String,
) -> Result<XyChart<'a, 'b>> {
    let mut chart = drawn(
        ChartBuilder::on(area)
            .caption(title, font(17))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(55)
            .build_cartesian_2d(x.0..x.1, y.0..y.1),
    )?;
    drawn(
        chart
            .configure_mesh()
            .x_desc(x_name)
            .y_desc(y_name)
            .axis_desc_style(font(15))
            .label_style(font(13))
            .x_label_formatter(x_ticks)
            .y_label_formatter(&tick)
            .light_line_style(FAINT)
            .draw(),
    )?;
    Ok(chart)
}

/// How a legend entry is drawn.
#[derive(Debug, Clone, Copy)]
pub enum Key {
    Dot(RGBColor),
    Line(RGBColor),
    /// A shaded band or region.
    Band(RGBAColor),
    /// A marker drawn as a large hollow circle.
    Ring(RGBColor),
}

/// The legend in its own panel (`area`, right of the plot), one entry a line, with an
/// optional heading and notes under the entries.
pub fn legend(area: &Area, heading: &str, entries: &[(&str, Key)], notes: &[String]) -> Result<()> {
    let mut y = 60;
    if !heading.is_empty() {
        drawn(area.draw(&Text::new(heading.to_string(), (10, y - 25), font(15))))?;
    }
    for (label, key) in entries {
        match key {
            Key::Dot(c) => drawn(area.draw(&Circle::new((22, y), 5, c.filled())))?,
            Key::Line(c) => drawn(area.draw(&PathElement::new(vec![(10, y), (34, y)], c.stroke_width(3))))?,
            Key::Band(c) => drawn(area.draw(&Rectangle::new([(10, y - 7), (34, y + 7)], c.filled())))?,
            Key::Ring(c) => drawn(area.draw(&Circle::new((22, y), 8, c.stroke_width(2))))?,
        }
        drawn(area.draw(&Text::new(label.to_string(), (42, y - 8), font(14))))?;
        y += 26;
    }
    for note in notes {
        y += 6;
        drawn(area.draw(&Text::new(note.clone(), (10, y - 8), font(13))))?;
        y += 18;
    }
    Ok(())
}

/// Tick text: round numbers without trailing digits that carry nothing.
pub fn tick(v: &f64) -> String {
    let a = v.abs();
    if a >= 100.0 || (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else if a >= 0.1 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}

/// [lo, hi] of the finite values, widened by `margin` of the span (and to a unit span
/// where all values are equal).
pub fn range(values: impl Iterator<Item = f64>, margin: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = (hi - lo) * margin;
    (lo - pad, hi + pad)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_drop_digits_that_carry_nothing() {
        assert_eq!([tick(&2.0), tick(&0.585), tick(&12.25), tick(&0.0512)], ["2", "0.58", "12.2", "0.051"]);
    }

    #[test]
    fn a_picture_draws_text_with_the_bundled_font() {
        let p = Picture::draw(200, 60, |a| drawn(a.draw(&Text::new("Radar 42", (10, 10), font(30))))).unwrap();
        let dark = (0..200).flat_map(|x| (0..60).map(move |y| (x, y))).filter(|&(x, y)| p.pixel(x, y)[0] < 100).count();
        assert!(dark > 100, "glyphs were drawn: {dark} dark pixels");
    }
}
