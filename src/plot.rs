//! PNG figures drawn with `plotters`.
//!
//! Text needs a TrueType font: `GENEPI_FONT` names one, else the usual system locations are tried
//! (Debian's `fonts-dejavu-core` provides one).

use anyhow::{Context, Result, anyhow};
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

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
pub fn ensure_font() -> Result<()> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let env = std::env::var("GENEPI_FONT").ok();
        let candidates = env.iter().map(String::as_str).chain(FONT_CANDIDATES.iter().copied());
        for path in candidates {
            if let Ok(bytes) = std::fs::read(path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return Ok(());
                }
            }
        }
        Err("no TrueType font found for plot labels: set GENEPI_FONT to a .ttf file \
             (on Debian: apt-get install fonts-dejavu-core)"
            .to_owned())
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

/// One vehicle's trajectory: `(t, x, v)` points in time order.
pub type Trajectory = Vec<(f32, f32, f32)>;

/// Speed colour: red when standing, through yellow, to green at `v_ref` and blue above.
pub fn speed_colour(v: f32, v_ref: f32) -> HSLColor {
    let f = (v / v_ref).clamp(0.0, 1.25) as f64;
    let hue = if f <= 1.0 { 0.33 * f } else { 0.33 + (f - 1.0) / 0.25 * 0.27 };
    HSLColor(hue, 0.85, 0.45)
}

/// Time–space diagram: position against time, one line per vehicle, coloured by speed.
pub fn time_space(path: &Path, title: &str, trajectories: &[Trajectory], road_length: f32, v_ref: f32) -> Result<()> {
    ensure_font()?;
    let t_max = trajectories.iter().flat_map(|t| t.last()).map(|p| p.0).fold(1.0f32, f32::max);
    let root = BitMapBackend::new(path, (1200, 760)).into_drawing_area();
    root.fill(&WHITE)?;
    let (main, bar) = root.split_horizontally(1080);
    let mut chart = ChartBuilder::on(&main)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0f32..t_max, 0f32..road_length)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("position (m)")
        .label_style(("sans-serif", 15))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    for tr in trajectories {
        chart.draw_series(tr.windows(2).map(|w| {
            let colour = speed_colour(0.5 * (w[0].2 + w[1].2), v_ref);
            PathElement::new(vec![(w[0].0, w[0].1), (w[1].0, w[1].1)], colour.stroke_width(2))
        }))?;
    }
    colour_bar(&bar, v_ref)?;
    root.present().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn colour_bar<DB: DrawingBackend>(area: &DrawingArea<DB, plotters::coord::Shift>, v_ref: f32) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let top = 1.25 * v_ref;
    let mut c = ChartBuilder::on(area)
        .margin_top(46)
        .margin_bottom(56)
        .margin_right(8)
        .y_label_area_size(0)
        .right_y_label_area_size(64)
        .build_cartesian_2d(0f32..1.0, 0f32..top)
        .map_err(|e| anyhow!("{e}"))?;
    c.configure_mesh()
        .disable_x_mesh()
        .disable_x_axis()
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 15))
        .y_desc("speed (m/s)")
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    let steps = 60;
    c.draw_series((0..steps).map(|k| {
        let v0 = top * k as f32 / steps as f32;
        let v1 = top * (k + 1) as f32 / steps as f32;
        Rectangle::new([(0.0, v0), (1.0, v1)], speed_colour(0.5 * (v0 + v1), v_ref).filled())
    }))
    .map_err(|e| anyhow!("{e}"))?;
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
}

/// A chart of curves against time, one colour per curve, with a legend.
pub fn time_series(
    path: &Path,
    title: &str,
    y_desc: &str,
    curves: &[Curve],
    y_range: Option<(f32, f32)>,
) -> Result<()> {
    ensure_font()?;
    let finite = || curves.iter().flat_map(|c| c.points.iter().filter(|p| p.1.is_finite()));
    let t_max = finite().map(|p| p.0).fold(1.0f32, f32::max);
    let (lo, hi) = y_range.unwrap_or_else(|| {
        let refs = curves.iter().filter_map(|c| c.reference);
        let ys = finite().map(|p| p.1).chain(refs);
        let (lo, hi) = ys.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
        if lo.is_finite() { (lo - 0.05 * (hi - lo + 1e-3), hi + 0.05 * (hi - lo + 1e-3)) } else { (0.0, 1.0) }
    });
    let root = BitMapBackend::new(path, (1200, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0f32..t_max, lo..hi)?;
    chart.configure_mesh().x_desc("time (s)").y_desc(y_desc).label_style(("sans-serif", 15)).draw()?;
    for (k, c) in curves.iter().enumerate() {
        let colour = Palette99::pick(k).to_rgba();
        let mut first = true;
        let mut run: Vec<(f32, f32)> = Vec::new();
        let mut runs = Vec::new();
        for &p in &c.points {
            if p.1.is_finite() {
                run.push((p.0, p.1.clamp(lo, hi)));
            } else if !run.is_empty() {
                runs.push(std::mem::take(&mut run));
            }
        }
        if !run.is_empty() {
            runs.push(run);
        }
        for r in runs {
            let s = chart.draw_series(LineSeries::new(r, colour.stroke_width(2)))?;
            if first {
                s.label(c.label.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3)));
                first = false;
            }
        }
        if let Some(y) = c.reference {
            chart.draw_series(DashedLineSeries::new(vec![(0.0, y), (t_max, y)], 10, 6, colour.stroke_width(2)))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
