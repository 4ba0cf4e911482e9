//! PNG figures drawn with `plotters`.
//!
//! Text needs a TrueType font: `GENEPI_FONT` names one, else the usual system locations are tried
//! (Debian's `fonts-dejavu-core` provides one).

use plotters::drawing::DrawingAreaErrorKind;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Why a figure was not written.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No TrueType font for the labels.
    #[error(
        "no TrueType font found for plot labels: set GENEPI_FONT to a .ttf file (on Debian: apt-get install fonts-dejavu-core)"
    )]
    NoFont,
    /// Plotters could not draw it.
    #[error("drawing {path}: {message}")]
    Draw {
        /// The figure's file.
        path: PathBuf,
        /// Plotters' error.
        message: String,
    },
    /// The PNG could not be written.
    #[error("writing {path}: {source}")]
    Write {
        /// The figure's file.
        path: PathBuf,
        /// The encoder's or the file system's error.
        source: png::EncodingError,
    },
}

/// The result of drawing a figure.
pub type Result<T = (), E = Error> = std::result::Result<T, E>;

/// A plotters error while drawing into memory (the file's path is added by [`write_png`]).
#[derive(Debug)]
struct DrawError(String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for DrawError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        DrawError(e.to_string())
    }
}

const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation/LiberationSans-Regular.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
    "/Library/Fonts/Arial.ttf",
];

/// Registers a system font as plotters' "sans-serif" once per process.
pub fn ensure_font() -> Result {
    static FONT: OnceLock<bool> = OnceLock::new();
    FONT.get_or_init(|| {
        let env = std::env::var("GENEPI_FONT").ok();
        let candidates = env.iter().map(String::as_str).chain(FONT_CANDIDATES.iter().copied());
        for path in candidates {
            if let Ok(bytes) = std::fs::read(path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
    .then_some(())
    .ok_or(Error::NoFont)
}

/// One vehicle's trajectory: `(t, x, v)` points in time order.
pub type Trajectory = Vec<(f32, f32, f32)>;

/// Trajectories on a ring from `(vehicle, t, position, speed)` samples in time order: one per vehicle and
/// lap (a lap ends where the position wraps back), so that no line crosses the figure at a wrap.
pub fn ring_laps(samples: impl Iterator<Item = (usize, f32, f32, f32)>, vehicles: usize) -> Vec<Trajectory> {
    let mut laps: Vec<Trajectory> = Vec::new();
    let mut current: Vec<Trajectory> = vec![Vec::new(); vehicles];
    for (k, t, x, v) in samples {
        let lap = &mut current[k];
        if lap.last().is_some_and(|q| x < q.1) {
            laps.push(std::mem::take(lap));
        }
        lap.push((t, x, v));
    }
    laps.extend(current.into_iter().filter(|l| !l.is_empty()));
    laps
}

/// Paul Tol's "muted" qualitative scheme (colour-blind safe, <https://personal.sron.nl/~pault/>) with
/// its pale grey last: agent `k` is drawn in `AGENT_COLOURS[k % 10]` in every figure of a run.
pub const AGENT_COLOURS: [RGBColor; 10] = [
    RGBColor(0x33, 0x22, 0x88),
    RGBColor(0x88, 0xCC, 0xEE),
    RGBColor(0x44, 0xAA, 0x99),
    RGBColor(0x11, 0x77, 0x33),
    RGBColor(0x99, 0x99, 0x33),
    RGBColor(0xDD, 0xCC, 0x77),
    RGBColor(0xCC, 0x66, 0x77),
    RGBColor(0x88, 0x22, 0x55),
    RGBColor(0xAA, 0x44, 0x99),
    RGBColor(0x77, 0x77, 0x77),
];

/// The colour of agent `agent`, the same in every figure.
pub fn agent_colour(agent: usize) -> RGBColor {
    AGENT_COLOURS[agent % AGENT_COLOURS.len()]
}

/// viridis (matplotlib's default sequential map: perceptually uniform, readable with colour-vision
/// deficiencies and in grey), sampled at ten evenly spaced points of its published table.
const VIRIDIS: [(u8, u8, u8); 10] = [
    (0x44, 0x01, 0x54),
    (0x48, 0x28, 0x78),
    (0x3E, 0x4A, 0x89),
    (0x31, 0x68, 0x8E),
    (0x26, 0x82, 0x8E),
    (0x1F, 0x9E, 0x89),
    (0x35, 0xB7, 0x79),
    (0x6D, 0xCD, 0x59),
    (0xB4, 0xDE, 0x2C),
    (0xFD, 0xE7, 0x25),
];

/// Speed colour on the viridis map over `range` (dark: slowest of the data, yellow: fastest).
pub fn speed_colour(v: f32, (lo, hi): (f32, f32)) -> RGBColor {
    let f = if hi > lo { ((v - lo) / (hi - lo)).clamp(0.0, 1.0) } else { 0.5 };
    let x = f * (VIRIDIS.len() - 1) as f32;
    let k = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let w = x - k as f32;
    let mix = |a: u8, b: u8| (a as f32 + w * (b as f32 - a as f32)).round() as u8;
    let (a, b) = (VIRIDIS[k], VIRIDIS[k + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// `(lo, hi)` of `values` with 5 % of the span added on each side, or `fallback` without finite values.
pub fn fitted(values: impl Iterator<Item = f32>, fallback: (f32, f32)) -> (f32, f32) {
    let (lo, hi) =
        values.filter(|v| v.is_finite()).fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
    if !lo.is_finite() {
        return fallback;
    }
    let pad = 0.05 * (hi - lo).max(1e-3);
    (lo - pad, hi + pad)
}

/// Draws a figure of `size` pixels with `draw` into memory and writes it to `path` as an 8-bit RGB PNG
/// (the `png` crate directly: plotters' own file encoder would add the whole `image` crate to the build).
fn write_png<F>(path: &Path, (w, h): (u32, u32), draw: F) -> Result
where
    F: FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), DrawError>,
{
    let mut pixels = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        draw(&root)
            .and_then(|()| Ok(root.present()?))
            .map_err(|DrawError(message)| Error::Draw { path: path.to_owned(), message })?;
    }
    let written = std::fs::File::create(path).map_err(png::EncodingError::from).and_then(|file| {
        let mut png = png::Encoder::new(std::io::BufWriter::new(file), w, h);
        png.set_color(png::ColorType::Rgb);
        png.set_depth(png::BitDepth::Eight);
        png.write_header()?.write_image_data(&pixels)
    });
    written.map_err(|source| Error::Write { path: path.to_owned(), source })
}

/// Time–space diagram: position against time, one line per vehicle, coloured by speed on a scale
/// fitted to the speeds drawn (its colour bar on the right).
pub fn time_space(path: &Path, title: &str, trajectories: &[Trajectory], road_length: f32) -> Result {
    ensure_font()?;
    let points = || trajectories.iter().flatten();
    let (t0, t1) = fitted(points().map(|p| p.0), (0.0, 1.0));
    let (x0, x1) = fitted(points().map(|p| p.1), (0.0, road_length));
    let speeds = {
        let (lo, hi) = points()
            .map(|p| p.2)
            .filter(|v| v.is_finite())
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        if lo.is_finite() && hi > lo {
            (lo, hi)
        } else if lo.is_finite() {
            (lo - 0.5, lo + 0.5)
        } else {
            (0.0, 1.0)
        }
    };
    write_png(path, (1200, 760), |root| {
        root.fill(&WHITE)?;
        let (main, bar) = root.split_horizontally(1080);
        let mut chart = ChartBuilder::on(&main)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d(t0.max(0.0)..t1, x0.max(0.0)..x1.min(road_length.max(x1)))?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("position (m)")
            .label_style(("sans-serif", 15))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        for tr in trajectories {
            chart.draw_series(tr.windows(2).map(|w| {
                let colour = speed_colour(0.5 * (w[0].2 + w[1].2), speeds);
                PathElement::new(vec![(w[0].0, w[0].1), (w[1].0, w[1].1)], colour.stroke_width(2))
            }))?;
        }
        colour_bar(&bar, speeds)?;
        Ok(())
    })
}

fn colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    (lo, hi): (f32, f32),
) -> Result<(), DrawError> {
    let mut c = ChartBuilder::on(area)
        .margin_top(46)
        .margin_bottom(56)
        .margin_right(8)
        .y_label_area_size(0)
        .right_y_label_area_size(64)
        .build_cartesian_2d(0f32..1.0, lo..hi)?;
    c.configure_mesh()
        .disable_x_mesh()
        .disable_x_axis()
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 15))
        .y_desc("speed (m/s)")
        .draw()?;
    let steps = 60;
    c.draw_series((0..steps).map(|k| {
        let v0 = lo + (hi - lo) * k as f32 / steps as f32;
        let v1 = lo + (hi - lo) * (k + 1) as f32 / steps as f32;
        Rectangle::new([(0.0, v0), (1.0, v1)], speed_colour(0.5 * (v0 + v1), (lo, hi)).filled())
    }))?;
    Ok(())
}

/// One line of a time-series chart.
#[derive(Debug, Clone)]
pub struct Curve {
    /// Legend text.
    pub label: String,
    /// `(t, y)` in time order; a non-finite `y` breaks the line.
    pub points: Vec<(f32, f32)>,
    /// A dashed horizontal line in the same colour (an agent's δ, say).
    pub reference: Option<f32>,
    /// Its colour: [`agent_colour`] of the agent it belongs to, so that an agent keeps its colour
    /// across the figures of a run.
    pub colour: RGBColor,
    /// Drawn dashed (the second driver of a comparison, say).
    pub dashed: bool,
}

impl Curve {
    /// A solid curve in the colour of agent `agent`.
    pub fn of_agent(agent: usize, label: String, points: Vec<(f32, f32)>, reference: Option<f32>) -> Self {
        Self { label, points, reference, colour: agent_colour(agent), dashed: false }
    }
}

/// The finite runs of `points` (a non-finite value ends a run).
fn runs(points: &[(f32, f32)]) -> Vec<Vec<(f32, f32)>> {
    let mut out = Vec::new();
    let mut run: Vec<(f32, f32)> = Vec::new();
    for &p in points {
        if p.1.is_finite() {
            run.push(p);
        } else if !run.is_empty() {
            out.push(std::mem::take(&mut run));
        }
    }
    if !run.is_empty() {
        out.push(run);
    }
    out
}

/// A chart of curves against time, axes fitted to the data (and to the reference lines), the legend in
/// a panel of its own to the right so that it never covers a curve.
pub fn time_series(path: &Path, title: &str, y_desc: &str, curves: &[Curve]) -> Result {
    line_chart(path, title, ("time (s)", Some(0.0)), y_desc, curves)
}

/// A chart of curves (`points` are `(x, y)`), axes fitted to the data (the x axis starting no lower
/// than `x_floor` when given) and to the reference lines, the legend beside it.
pub fn line_chart(
    path: &Path,
    title: &str,
    (x_desc, x_floor): (&str, Option<f32>),
    y_desc: &str,
    curves: &[Curve],
) -> Result {
    ensure_font()?;
    let finite = || curves.iter().flat_map(|c| c.points.iter().filter(|p| p.1.is_finite()));
    let (t0, t1) = fitted(finite().map(|p| p.0), (0.0, 1.0));
    let (lo, hi) = fitted(finite().map(|p| p.1).chain(curves.iter().filter_map(|c| c.reference)), (0.0, 1.0));
    let (t0, t1) = (x_floor.map_or(t0, |f| t0.max(f)), t1);
    let legend_width = 300;
    write_png(path, (1200 + legend_width, 700), |root| {
        root.fill(&WHITE)?;
        let (main, legend) = root.split_horizontally(1200);
        let mut chart = ChartBuilder::on(&main)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d(t0..t1, lo..hi)?;
        chart.configure_mesh().x_desc(x_desc).y_desc(y_desc).label_style(("sans-serif", 15)).draw()?;
        for c in curves {
            let style = c.colour.stroke_width(2);
            for r in runs(&c.points) {
                if c.dashed {
                    chart.draw_series(DashedLineSeries::new(r, 8, 5, style))?;
                } else {
                    chart.draw_series(LineSeries::new(r, style))?;
                }
            }
            if let Some(y) = c.reference {
                chart.draw_series(DashedLineSeries::new(vec![(t0, y), (t1, y)], 10, 6, c.colour.stroke_width(2)))?;
            }
        }
        // The legend: a line sample and the label per curve, top to bottom, beside the chart.
        let row = 22;
        for (k, c) in curves.iter().enumerate() {
            let y = 52 + row * k as i32;
            if y + row > 700 {
                legend.draw(&Text::new(format!("… and {} more", curves.len() - k), (8, y), ("sans-serif", 13)))?;
                break;
            }
            let style = c.colour.stroke_width(3);
            if c.dashed {
                for x in (6..34).step_by(9) {
                    legend.draw(&PathElement::new(vec![(x, y + 7), (x + 5, y + 7)], style))?;
                }
            } else {
                legend.draw(&PathElement::new(vec![(6, y + 7), (34, y + 7)], style))?;
            }
            legend.draw(&Text::new(c.label.clone(), (42, y), ("sans-serif", 13)))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speed_colours_span_viridis_over_the_fitted_range() {
        assert_eq!(speed_colour(10.0, (10.0, 20.0)), RGBColor(0x44, 0x01, 0x54));
        assert_eq!(speed_colour(20.0, (10.0, 20.0)), RGBColor(0xFD, 0xE7, 0x25));
        assert_eq!(speed_colour(99.0, (10.0, 20.0)), speed_colour(20.0, (10.0, 20.0)), "clamped");
        let mid = speed_colour(15.0, (10.0, 20.0));
        assert_ne!(mid, speed_colour(14.0, (10.0, 20.0)), "the scale resolves 1 m/s over a 10 m/s range");
    }

    #[test]
    fn axes_fit_the_data_and_agents_keep_their_colour() {
        let (lo, hi) = fitted([1.0, 2.0, f32::NAN].into_iter(), (0.0, 4.0));
        assert!((lo - 0.95).abs() < 1e-6 && (hi - 2.05).abs() < 1e-6, "{lo} {hi}");
        assert_eq!(fitted(std::iter::empty(), (0.0, 4.0)), (0.0, 4.0));
        assert_eq!(agent_colour(3), agent_colour(13));
        assert_ne!(agent_colour(3), agent_colour(4));
        let c = Curve::of_agent(3, "a".into(), vec![(0.0, 1.0), (1.0, f32::NAN), (2.0, 1.0), (3.0, 2.0)], None);
        assert_eq!(c.colour, agent_colour(3));
        assert_eq!(runs(&c.points).len(), 2);
    }
}
