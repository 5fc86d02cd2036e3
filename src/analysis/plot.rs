//! Line plots with error bars, as PNG or SVG: kappa against H (paper Fig. 7), and action
//! error or returns against data size, one line per learner with the expert's return as
//! a reference line (Figs. 5 and 6).
//!
//! Text is drawn with a TrueType font file loaded at run time (no system font
//! libraries): `$CAUSIL_FONT` if set, else the first of [`FONT_CANDIDATES`] that exists
//! (Debian: package `fonts-dejavu-core`).

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::error::{Error, Result};

/// Environment variable naming the font file for plot text (overrides the candidates).
pub const FONT_ENV: &str = "CAUSIL_FONT";

/// Font files tried in order when `$CAUSIL_FONT` is not set.
pub const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
];

/// One line of a plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// The name shown in the legend.
    pub name: String,
    /// Points `(x, y, standard error of y)`; a standard error of 0 draws no error bar.
    /// They are joined in order of x.
    pub points: Vec<(f64, f64, f64)>,
}

/// A line plot: several series with error bars, and horizontal reference lines.
#[derive(Debug, Clone, PartialEq)]
pub struct LinePlot {
    /// Title above the plot.
    pub title: String,
    /// Label of the x axis.
    pub x_label: String,
    /// Label of the y axis.
    pub y_label: String,
    /// The lines, each with its own colour and marker; the first is drawn on top.
    pub series: Vec<Series>,
    /// Horizontal dashed lines `(legend name, y)`, e.g. the expert's return.
    pub reference_lines: Vec<(String, f64)>,
}

/// The image formats [`LinePlot::render`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    /// A PNG bitmap.
    Png,
    /// An SVG drawing.
    Svg,
}

impl ImageFormat {
    /// The format named by the file's extension (`.png` or `.svg`, case-insensitive), so a
    /// command can reject a bad name before any work.
    pub fn from_path(path: &Path) -> Result<ImageFormat> {
        let extension = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match extension.as_deref() {
            Some("png") => Ok(ImageFormat::Png),
            Some("svg") => Ok(ImageFormat::Svg),
            _ => Err(Error::file(path, "a plot file must end in .png or .svg")),
        }
    }
}

/// Image size in pixels.
const SIZE: (u32, u32) = (1000, 600);
/// Margin around the chart, in pixels.
const CHART_MARGIN: u32 = 16;
/// Legend text size, and where its text starts (after the line sample).
const LEGEND_FONT: u32 = 18;
const LEGEND_TEXT_X: i32 = 60;
/// Font family name the loaded font is registered under.
const FAMILY: &str = "sans-serif";
/// The Okabe-Ito colours (distinguishable with colour-blindness), one per series; each
/// series also has its own marker (as many as colours).
const COLOURS: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
    RGBColor(240, 228, 66),
];
/// Colours of the reference lines.
const REFERENCE_COLOURS: [RGBColor; 3] = [
    RGBColor(60, 60, 60),
    RGBColor(140, 140, 140),
    RGBColor(120, 80, 40),
];

/// Draws each `(stem, plot)` into `out_dir` as `<stem>.png` and `<stem>.svg`; refuses to
/// replace a file unless `force`, checking every name before drawing any. Returns the
/// files written.
pub fn render_figures<'a>(
    figures: impl IntoIterator<Item = (&'a str, &'a LinePlot)>,
    out_dir: &Path,
    force: bool,
) -> Result<Vec<std::path::PathBuf>> {
    let paths: Vec<(&LinePlot, std::path::PathBuf)> = figures
        .into_iter()
        .flat_map(|(stem, plot)| {
            ["png", "svg"].map(|extension| (plot, out_dir.join(format!("{stem}.{extension}"))))
        })
        .collect();
    for (_, path) in &paths {
        crate::files::check_output(path, force)?;
    }
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    for (plot, path) in &paths {
        plot.render(path)?;
    }
    Ok(paths.into_iter().map(|(_, path)| path).collect())
}

impl LinePlot {
    /// Draws the plot to `path`: PNG for `.png`, SVG for `.svg` (case-insensitive).
    /// Errors on another extension, a non-finite value, a negative standard error, a plot
    /// without points, a missing font or a file that cannot be written.
    pub fn render(&self, path: &Path) -> Result<()> {
        let format = ImageFormat::from_path(path)?;
        self.check()?;
        load_font()?;
        let failed = |e: String| Error::file(path, format!("cannot draw the plot: {e}"));
        // Drawn to a temporary file and renamed: a full disk leaves no truncated image.
        crate::files::write_atomic_with(path, |tmp| match format {
            ImageFormat::Png => {
                let root = BitMapBackend::new(tmp, SIZE).into_drawing_area();
                self.draw(&root).map_err(failed)
            }
            ImageFormat::Svg => {
                let root = SVGBackend::new(tmp, SIZE).into_drawing_area();
                self.draw(&root).map_err(failed)
            }
        })
    }

    fn check(&self) -> Result<()> {
        if self.series.iter().all(|s| s.points.is_empty()) {
            return Err(Error::Invalid(format!(
                "plot {:?}: no points to draw",
                self.title
            )));
        }
        for s in &self.series {
            if let Some(p) = s.points.iter().find(|(x, y, se)| {
                !(x.is_finite() && y.is_finite() && se.is_finite() && *se >= 0.0)
            }) {
                return Err(Error::Invalid(format!(
                    "plot {:?}, series {:?}: point {p:?} is not finite or has a negative \
                     standard error",
                    self.title, s.name
                )));
            }
        }
        if let Some((name, y)) = self.reference_lines.iter().find(|(_, y)| !y.is_finite()) {
            return Err(Error::Invalid(format!(
                "plot {:?}: reference line {name:?} at {y} is not finite",
                self.title
            )));
        }
        Ok(())
    }

    /// The axis ranges, padded so that no marker or error bar touches the frame.
    fn ranges(&self) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
        let points = self.series.iter().flat_map(|s| s.points.iter());
        let xs = points.clone().map(|p| p.0);
        let ys = points
            .flat_map(|p| [p.1 - p.2, p.1 + p.2])
            .chain(self.reference_lines.iter().map(|r| r.1));
        (padded(xs, 0.05), padded(ys, 0.08))
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        root.fill(&WHITE).map_err(e)?;
        let body = root
            .margin(12, 0, 0, 0)
            .titled(&self.title, (FAMILY, 26))
            .map_err(e)?;
        // The legend sits in its own column right of the chart, so it never covers data.
        let legend_font: TextStyle = (FAMILY, LEGEND_FONT).into();
        let mut text_width = 0;
        for name in self
            .series
            .iter()
            .map(|s| &s.name)
            .chain(self.reference_lines.iter().map(|r| &r.0))
        {
            text_width = text_width.max(root.estimate_text_size(name, &legend_font).map_err(e)?.0);
        }
        let legend_width = (LEGEND_TEXT_X as u32 + text_width + 16).min(SIZE.0 * 9 / 20);
        let (chart_area, legend_area) = body.split_horizontally(SIZE.0 - legend_width);

        let (x_range, y_range) = self.ranges();
        let (x0, x1) = (x_range.start, x_range.end);
        let mut chart = ChartBuilder::on(&chart_area)
            .margin(CHART_MARGIN)
            .x_label_area_size(60)
            .y_label_area_size(80)
            .build_cartesian_2d(x_range, y_range)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .axis_desc_style((FAMILY, 22))
            .label_style((FAMILY, 18))
            .x_label_formatter(&tick_label)
            .y_label_formatter(&tick_label)
            .bold_line_style(RGBColor(225, 225, 225))
            .light_line_style(TRANSPARENT)
            .draw()
            .map_err(e)?;

        for (i, (name, y)) in self.reference_lines.iter().enumerate() {
            let style = REFERENCE_COLOURS[i % REFERENCE_COLOURS.len()].stroke_width(2);
            chart
                .draw_series(DashedLineSeries::new([(x0, *y), (x1, *y)], 10, 6, style))
                .map_err(e)?;
            legend_entry(&legend_area, i + self.series.len(), name, style, None).map_err(e)?;
        }
        // Last series first, so the first one is drawn on top.
        for (i, series) in self.series.iter().enumerate().rev() {
            let colour = COLOURS[i % COLOURS.len()];
            let mut points = series.points.clone();
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(|p| (p.0, p.1)),
                    colour.stroke_width(2),
                ))
                .map_err(e)?;
            // Error bars as plain paths: plotters' ErrorBar also circles the mean, which
            // would hide the series' own marker.
            let plotting = chart.plotting_area();
            for p in points.iter().filter(|p| p.2 > 0.0) {
                let (lo, hi) = (
                    plotting.map_coordinate(&(p.0, p.1 - p.2)),
                    plotting.map_coordinate(&(p.0, p.1 + p.2)),
                );
                let style = colour.stroke_width(2);
                for path in [
                    vec![lo, hi],
                    vec![(lo.0 - 6, lo.1), (lo.0 + 6, lo.1)],
                    vec![(hi.0 - 6, hi.1), (hi.0 + 6, hi.1)],
                ] {
                    root.draw(&PathElement::new(path, style)).map_err(e)?;
                }
            }
            for p in &points {
                let at = plotting.map_coordinate(&(p.0, p.1));
                marker(root, i, at, colour).map_err(e)?;
            }
            legend_entry(
                &legend_area,
                i,
                &series.name,
                colour.stroke_width(2),
                Some((i, colour)),
            )
            .map_err(e)?;
        }
        root.present().map_err(e)
    }
}

/// `values`' range widened by `fraction` of its span on each side (by 1 or 10% of the
/// value when the span is 0).
fn padded(values: impl Iterator<Item = f64>, fraction: f64) -> std::ops::Range<f64> {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let span = hi - lo;
    let pad = if span > 0.0 {
        span * fraction
    } else {
        (0.1 * lo.abs()).max(1.0)
    };
    lo - pad..hi + pad
}

/// A tick label: plain decimals without trailing zeros, scientific for very large or small.
fn tick_label(v: &f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        return format!("{v:.1e}");
    }
    let text = format!("{v:.4}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" {
        "0".into()
    } else {
        text.into()
    }
}

/// Draws the marker of series `index` at pixel `at`: circle, hollow triangle, square,
/// cross, hollow circle, triangle, then again (hollow and filled alternate, so two series
/// on the same point both show).
fn marker<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    index: usize,
    at: (i32, i32),
    colour: RGBColor,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let filled = colour.filled();
    let hollow = colour.stroke_width(2);
    match index % COLOURS.len() {
        0 => area.draw(&Circle::new(at, 6, filled)),
        1 => area.draw(&PathElement::new(triangle(at, 10), hollow)),
        2 => area.draw(&Rectangle::new(
            [(at.0 - 5, at.1 - 5), (at.0 + 5, at.1 + 5)],
            filled,
        )),
        3 => area.draw(&Cross::new(at, 6, colour.stroke_width(3))),
        4 => area.draw(&Circle::new(at, 8, hollow)),
        5 => area.draw(&Polygon::new(triangle(at, 7), filled)),
        6 => area.draw(&Rectangle::new(
            [(at.0 - 6, at.1 - 6), (at.0 + 6, at.1 + 6)],
            hollow,
        )),
        _ => area.draw(&PathElement::new(
            vec![
                (at.0, at.1 - 8),
                (at.0 + 8, at.1),
                (at.0, at.1 + 8),
                (at.0 - 8, at.1),
                (at.0, at.1 - 8),
            ],
            hollow,
        )),
    }
}

/// The corners of an upward triangle of circumradius `size` around `at`, the first repeated
/// at the end so that a path closes it.
fn triangle(at: (i32, i32), size: i32) -> Vec<(i32, i32)> {
    [-90.0_f64, 30.0, 150.0, -90.0]
        .iter()
        .map(|deg| {
            let rad = deg.to_radians();
            (
                at.0 + (rad.cos() * size as f64).round() as i32,
                at.1 + (rad.sin() * size as f64).round() as i32,
            )
        })
        .collect()
}

/// Legend row `row`: a line sample (dashed for reference lines, with the series' marker
/// otherwise) and the name.
fn legend_entry<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    row: usize,
    name: &str,
    style: ShapeStyle,
    series_marker: Option<(usize, RGBColor)>,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    // Top-aligned with the plotting area.
    let y = CHART_MARGIN as i32 + 12 + 30 * row as i32;
    let (x0, x1) = (8, LEGEND_TEXT_X - 10);
    match series_marker {
        Some((index, colour)) => {
            area.draw(&PathElement::new([(x0, y), (x1, y)], style))?;
            marker(area, index, ((x0 + x1) / 2, y), colour)?;
        }
        None => area.draw(&DashedPathElement::new([(x0, y), (x1, y)], 8, 5, style))?,
    }
    area.draw(&Text::new(
        name.to_string(),
        (LEGEND_TEXT_X, y),
        (FAMILY, LEGEND_FONT)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Left, VPos::Center)),
    ))
}

/// Registers the plot font once per process: `$CAUSIL_FONT`, else the first existing
/// [`FONT_CANDIDATES`] entry.
fn load_font() -> Result<()> {
    static LOADED: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    LOADED
        .get_or_init(|| {
            let path = match std::env::var_os(FONT_ENV) {
                Some(p) => std::path::PathBuf::from(p),
                None => FONT_CANDIDATES
                    .iter()
                    .map(std::path::PathBuf::from)
                    .find(|p| p.is_file())
                    .ok_or_else(|| {
                        format!(
                            "no font for the plot's text: install Debian's fonts-dejavu-core \
                             or set {FONT_ENV} to a .ttf file (looked for {})",
                            FONT_CANDIDATES.join(", ")
                        )
                    })?,
            };
            let bytes = std::fs::read(&path)
                .map_err(|e| format!("cannot read the plot font {}: {e}", path.display()))?;
            // plotters keeps fonts for the whole process: leak the one file, once.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font(FAMILY, FontStyle::Normal, bytes)
                .map_err(|_| format!("{} is not a TrueType or OpenType font", path.display()))
        })
        .clone()
        .map_err(Error::Invalid)
}

#[cfg(test)]
mod tests;
