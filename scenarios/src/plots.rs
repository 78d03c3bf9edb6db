//! PNG figures for the closed-loop bench: error over time (the paper's Figure 2), true and
//! estimated trajectories over the airway, and success-rate bars per method.
//!
//! Text goes through `ab_glyph` with DejaVu Sans compiled into the binary
//! (`scenarios/assets/fonts/`), so no system font, fontconfig or freetype is needed, and the
//! same input gives byte-identical PNGs on every machine. Each figure is drawn into a memory
//! buffer, encoded as PNG and written with [`bronchosim::dataset::write_atomic`], so a figure
//! on disk is always complete.
//!
//! ```no_run
//! use bronchosim_scenarios::plots::{ErrorSeries, error_over_time};
//! let series = ErrorSeries {
//!     title: "airway-07, route to RB6".into(),
//!     t_s: vec![0.0, 0.1, 0.2],
//!     degraded: vec![false, true, false],
//!     branch: vec![Some("Trachea".into()), Some("Trachea".into()), Some("RMB".into())],
//!     lines: vec![("PANSv2".into(), vec![1.0, 7.5, 2.0])],
//!     bound_mm: None,
//! };
//! error_over_time(std::path::Path::new("error.png"), &series)?;
//! # Ok::<(), bronchosim_scenarios::plots::PlotError>(())
//! ```

use std::error::Error;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use bronchosim::dataset::{DatasetError, write_atomic};
use image::ImageEncoder;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};

/// Width and height of the error-over-time figure, pixels.
pub const ERROR_SIZE_PX: (u32, u32) = (1200, 500);
/// Width and height of the trajectory figure (two panels side by side), pixels.
pub const TRAJECTORY_SIZE_PX: (u32, u32) = (1200, 640);
/// Width and height of the success-rate bar chart, pixels.
pub const BARS_SIZE_PX: (u32, u32) = (1000, 520);
/// Largest automatic y-axis cap of the error plot, mm: errors after a loss can be metres, and a
/// scale that shows them would flatten every error that matters.
pub const MAX_AUTO_ERROR_CAP_MM: f64 = 50.0;
/// Success-rate thresholds drawn as dashed lines on the error plot, mm (SR-5 and SR-10).
pub const SR_THRESHOLDS_MM: [f64; 2] = [5.0, 10.0];

/// Fill of degraded spans. Slightly blue so that it never equals an anti-aliased grey of black
/// text on white (tests count its pixels).
pub const DEGRADED_RGB: (u8, u8, u8) = (222, 222, 232);
/// Line colours of the methods (error plot) in order, cycling; tableau-10 without its grey,
/// which is kept for shading and the airway.
pub const METHOD_RGB: [(u8, u8, u8); 9] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
];
/// Colour of the true trajectory.
pub const TRUTH_RGB: (u8, u8, u8) = (31, 119, 180);
/// Colour of the estimated trajectory.
pub const ESTIMATE_RGB: (u8, u8, u8) = (214, 39, 40);
/// Colour of the airway centerlines: grey with a touch of blue, so that it never equals an
/// anti-aliased grey of text (tests count its pixels).
pub const CENTERLINE_RGB: (u8, u8, u8) = (150, 150, 162);
/// Bar colours: SR-5, SR-10.
pub const BAR_RGB: [(u8, u8, u8); 2] = [(31, 119, 180), (158, 202, 225)];

/// The family name our font is registered under. plotters' own defaults (legend text, mesh
/// labels) ask for "sans-serif", so registering under that name covers them too.
const FONT_FAMILY: &str = "sans-serif";
/// DejaVu Sans (Bitstream Vera licence, redistributable; text beside the file).
static FONT_BYTES: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

const SEPARATOR: RGBColor = RGBColor(180, 180, 180);
const MESH_LIGHT: RGBColor = RGBColor(242, 242, 242);
const MESH_BOLD: RGBColor = RGBColor(214, 214, 214);
const THRESHOLD: RGBColor = RGBColor(80, 80, 80);
const TEXT: RGBColor = RGBColor(30, 30, 30);
const STRIP_TINTS: [RGBColor; 2] = [RGBColor(238, 242, 248), RGBColor(226, 232, 242)];

/// What went wrong making a figure. Every variant names the figure's path (last).
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The data cannot be plotted as given: empty, lengths that disagree, values out of range.
    #[error("{field} {problem}: {path}")]
    Invalid {
        /// The offending field, e.g. `lines[1].errors_mm` or `t_s[4]`.
        field: String,
        /// What is wrong and what is allowed.
        problem: String,
        /// The figure that was to be written.
        path: PathBuf,
    },
    /// plotters failed to draw (it should not with valid data; the message is plotters').
    #[error("drawing failed ({message}): {path}")]
    Draw {
        /// plotters' message.
        message: String,
        /// The figure that was to be written.
        path: PathBuf,
    },
    /// PNG encoding failed.
    #[error("PNG encoding failed ({source}): {path}")]
    Encode {
        /// The encoder's error.
        source: image::ImageError,
        /// The figure that was to be written.
        path: PathBuf,
    },
    /// Writing the file failed (the error names the path).
    #[error(transparent)]
    Write(#[from] DatasetError),
}

/// Position error over time for one run, optionally several methods: the paper's Figure 2.
///
/// Every per-frame vector has one entry per frame of `t_s`; `degraded` and `branch` may also be
/// empty, meaning "not known" (no shading, no branch strip).
#[derive(Clone, Debug, PartialEq)]
pub struct ErrorSeries {
    /// Figure title (e.g. scenario name and route).
    pub title: String,
    /// Frame times, s; finite and non-decreasing. Frame indices work too (the axis says s).
    pub t_s: Vec<f64>,
    /// Whether each frame was degraded (artifacts, occlusion); shaded grey.
    pub degraded: Vec<bool>,
    /// The true branch the camera is in at each frame (`None`: unknown or outside the tree).
    pub branch: Vec<Option<String>>,
    /// One line per method: (method name, position error per frame in mm). Non-finite errors
    /// (NaN: no estimate) leave gaps; negative errors are rejected.
    pub lines: Vec<(String, Vec<f64>)>,
    /// Top of the y axis, mm; `None` picks it from the data (the 99th percentile plus room,
    /// at least 15 mm so the 10 mm threshold shows, at most [`MAX_AUTO_ERROR_CAP_MM`]). Errors
    /// above it are drawn at the top, and the axis label says so.
    pub bound_mm: Option<f64>,
}

/// True and estimated camera paths over the airway centerlines, in a coronal and a sagittal
/// panel. Points are camera positions in the world (LPS) frame, mm.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryPlot {
    /// Figure title.
    pub title: String,
    /// Airway centerline polylines (one per branch), world mm.
    pub centerlines_mm: Vec<Vec<[f64; 3]>>,
    /// True camera position per frame, world mm.
    pub truth_mm: Vec<[f64; 3]>,
    /// Estimated camera position per frame, world mm (same length as `truth_mm`); a point
    /// with a non-finite coordinate (no estimate) leaves a gap.
    pub estimate_mm: Vec<[f64; 3]>,
    /// Legend name of the estimate (e.g. "PANSv2").
    pub estimate_label: String,
}

/// Success rates per method for a grouped bar chart.
#[derive(Clone, Debug, PartialEq)]
pub struct SuccessBars {
    /// Figure title.
    pub title: String,
    /// (method, SR-5, SR-10), rates as fractions in 0..=1 (drawn as percent). NaN: no value,
    /// drawn as "n/a" without a bar.
    pub methods: Vec<(String, f64, f64)>,
}

/// Writes the error-over-time figure ([`ERROR_SIZE_PX`]) to `path`.
///
/// Degraded frames are merged into grey spans, each frame covering half the gap to its
/// neighbours; the true branch runs are labelled in a strip above the plot (runs too narrow
/// for their name stay unlabelled) with light separators at each change; dashed lines mark
/// [`SR_THRESHOLDS_MM`].
pub fn error_over_time(path: &Path, series: &ErrorSeries) -> Result<(), PlotError> {
    check_error_series(series).map_err(invalid_at(path))?;
    render_png(path, ERROR_SIZE_PX, |root| {
        draw_error_over_time(root, series)
    })
}

/// Writes the trajectory figure ([`TRAJECTORY_SIZE_PX`]) to `path`: a coronal panel (x across,
/// patient right on the image left as radiologists view it; z up) and a sagittal panel (y
/// across, anterior left, viewed from the patient's left; z up), at the same equal scale.
pub fn trajectories(path: &Path, plot: &TrajectoryPlot) -> Result<(), PlotError> {
    check_trajectories(plot).map_err(invalid_at(path))?;
    render_png(path, TRAJECTORY_SIZE_PX, |root| {
        draw_trajectories(root, plot)
    })
}

/// Writes the success-rate bar chart ([`BARS_SIZE_PX`]) to `path`: SR-5 and SR-10 side by side
/// per method, in percent, each value printed above its bar.
pub fn success_bars(path: &Path, bars: &SuccessBars) -> Result<(), PlotError> {
    check_bars(bars).map_err(invalid_at(path))?;
    render_png(path, BARS_SIZE_PX, |root| draw_success_bars(root, bars))
}

/// (field, problem) of the first thing wrong with the input.
type Invalid = (String, String);

/// Turns an [`Invalid`] into the error for the figure at `path`.
fn invalid_at(path: &Path) -> impl FnOnce(Invalid) -> PlotError + '_ {
    move |(field, problem)| PlotError::Invalid {
        field,
        problem,
        path: path.to_path_buf(),
    }
}
type Root<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult = Result<(), Box<dyn Error>>;

fn check_error_series(s: &ErrorSeries) -> Result<(), Invalid> {
    let n = s.t_s.len();
    if n == 0 {
        return Err((
            "t_s".into(),
            "is empty; at least one frame is needed".into(),
        ));
    }
    for (i, t) in s.t_s.iter().enumerate() {
        if !t.is_finite() {
            return Err((format!("t_s[{i}]"), format!("is {t}; times must be finite")));
        }
        if i > 0 && *t < s.t_s[i - 1] {
            return Err((
                format!("t_s[{i}]"),
                format!(
                    "is {t} after {}; times must be non-decreasing",
                    s.t_s[i - 1]
                ),
            ));
        }
    }
    if !s.degraded.is_empty() && s.degraded.len() != n {
        return Err((
            "degraded".into(),
            format!(
                "has {} frames, t_s has {n}; give one per frame or none",
                s.degraded.len()
            ),
        ));
    }
    if !s.branch.is_empty() && s.branch.len() != n {
        return Err((
            "branch".into(),
            format!(
                "has {} frames, t_s has {n}; give one per frame or none",
                s.branch.len()
            ),
        ));
    }
    if s.lines.is_empty() {
        return Err((
            "lines".into(),
            "is empty; at least one method is needed".into(),
        ));
    }
    for (k, (name, errors)) in s.lines.iter().enumerate() {
        if errors.len() != n {
            return Err((
                format!("lines[{k}] ({name:?})"),
                format!("has {} errors, t_s has {n} frames", errors.len()),
            ));
        }
        if let Some(i) = errors.iter().position(|e| *e < 0.0) {
            return Err((
                format!("lines[{k}] ({name:?}) frame {i}"),
                format!("is {} mm; errors are distances, >= 0", errors[i]),
            ));
        }
    }
    if let Some(b) = s.bound_mm
        && !(b.is_finite() && b > 0.0)
    {
        return Err((
            "bound_mm".into(),
            format!("is {b}; it must be finite and > 0 (or None for automatic)"),
        ));
    }
    Ok(())
}

fn check_trajectories(p: &TrajectoryPlot) -> Result<(), Invalid> {
    if p.truth_mm.is_empty() {
        return Err((
            "truth_mm".into(),
            "is empty; at least one frame is needed".into(),
        ));
    }
    if p.estimate_mm.len() != p.truth_mm.len() {
        return Err((
            "estimate_mm".into(),
            format!(
                "has {} frames, truth_mm has {}; give one per frame (NaN where none)",
                p.estimate_mm.len(),
                p.truth_mm.len()
            ),
        ));
    }
    if !p.truth_mm.iter().any(finite3) {
        return Err((
            "truth_mm".into(),
            "has no finite point; nothing to place the view on".into(),
        ));
    }
    Ok(())
}

fn check_bars(b: &SuccessBars) -> Result<(), Invalid> {
    if b.methods.is_empty() {
        return Err((
            "methods".into(),
            "is empty; at least one method is needed".into(),
        ));
    }
    for (k, (name, sr5, sr10)) in b.methods.iter().enumerate() {
        for (which, v) in [("SR-5", sr5), ("SR-10", sr10)] {
            if !v.is_nan() && !(0.0..=1.0).contains(v) {
                return Err((
                    format!("methods[{k}] ({name:?}) {which}"),
                    format!("is {v}; rates are fractions in 0..=1 (NaN for no value)"),
                ));
            }
        }
    }
    Ok(())
}

fn finite3(q: &[f64; 3]) -> bool {
    q.iter().all(|c| c.is_finite())
}

/// Registers the bundled font once per process.
fn ensure_font() -> Result<(), String> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| register_font(FONT_FAMILY, FontStyle::Normal, FONT_BYTES).is_ok());
    if ok {
        Ok(())
    } else {
        Err("the bundled font DejaVuSans.ttf could not be parsed".into())
    }
}

/// Draws with `draw` into an RGB buffer of `size_px`, encodes it as PNG and writes it
/// atomically to `path`.
fn render_png(
    path: &Path,
    size_px: (u32, u32),
    draw: impl FnOnce(&Root<'_>) -> DrawResult,
) -> Result<(), PlotError> {
    let draw_err = |message: String| PlotError::Draw {
        message,
        path: path.to_path_buf(),
    };
    ensure_font().map_err(draw_err)?;
    let (w, h) = size_px;
    let mut rgb = vec![255_u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size_px).into_drawing_area();
        let result: DrawResult = (|| {
            root.fill(&WHITE)?;
            draw(&root)?;
            root.present()?;
            Ok(())
        })();
        result.map_err(|e| draw_err(e.to_string()))?;
    }
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&rgb, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|source| PlotError::Encode {
            source,
            path: path.to_path_buf(),
        })?;
    write_atomic(path, &png)?;
    Ok(())
}

/// Tick label: whole numbers without decimals ("10", not "10.0"), others with one.
fn tick(v: &f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{:.0}", v.round())
    } else {
        format!("{v:.1}")
    }
}

fn rgb(c: (u8, u8, u8)) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

fn font(size: f64) -> TextStyle<'static> {
    TextStyle::from((FONT_FAMILY, size).into_font()).color(&TEXT)
}

fn anchored(size: f64, h: HPos, v: VPos) -> TextStyle<'static> {
    font(size).pos(Pos::new(h, v))
}

/// Start and end of each frame on the time axis: half-way to its neighbours, clamped to the
/// axis `[t_first, t_last]`.
fn frame_edges(t_s: &[f64]) -> Vec<(f64, f64)> {
    let n = t_s.len();
    (0..n)
        .map(|i| {
            let lo = if i == 0 {
                t_s[0]
            } else {
                0.5 * (t_s[i - 1] + t_s[i])
            };
            let hi = if i + 1 == n {
                t_s[n - 1]
            } else {
                0.5 * (t_s[i] + t_s[i + 1])
            };
            (lo, hi)
        })
        .collect()
}

/// Runs of equal consecutive values as (first frame, last frame inclusive).
fn runs<T: PartialEq>(values: &[T]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=values.len() {
        if i == values.len() || values[i] != values[start] {
            out.push((start, i - 1));
            start = i;
        }
    }
    out
}

/// Degraded spans as time intervals, consecutive degraded frames merged.
fn degraded_spans(t_s: &[f64], degraded: &[bool]) -> Vec<(f64, f64)> {
    let edges = frame_edges(t_s);
    runs(degraded)
        .into_iter()
        .filter(|&(a, _)| degraded[a])
        .map(|(a, b)| (edges[a].0, edges[b].1))
        .collect()
}

/// The y-axis cap of the error plot, mm, and whether any error lies above it.
fn error_cap_mm(series: &ErrorSeries) -> (f64, bool) {
    let mut finite: Vec<f64> = series
        .lines
        .iter()
        .flat_map(|(_, e)| e.iter().copied())
        .filter(|e| e.is_finite())
        .collect();
    finite.sort_by(f64::total_cmp);
    let cap = series.bound_mm.unwrap_or_else(|| {
        let p99 = if finite.is_empty() {
            0.0
        } else {
            let rank = (0.99 * finite.len() as f64).ceil() as usize;
            finite[rank.clamp(1, finite.len()) - 1]
        };
        // Round up to 5 mm steps so the axis ticks land on round numbers.
        ((p99 * 1.1).clamp(12.0, MAX_AUTO_ERROR_CAP_MM) / 5.0).ceil() * 5.0
    });
    let over = series
        .lines
        .iter()
        .any(|(_, e)| e.iter().any(|v| !v.is_nan() && *v > cap));
    (cap, over)
}

/// Contiguous runs of finite values as point lists, values clamped to `cap`.
fn finite_segments(t_s: &[f64], values: &[f64], cap: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut current = Vec::new();
    for (t, v) in t_s.iter().zip(values) {
        if v.is_nan() {
            if !current.is_empty() {
                out.push(std::mem::take(&mut current));
            }
        } else {
            current.push((*t, v.min(cap)));
        }
    }
    if !current.is_empty() {
        out.push(current);
    }
    out
}

fn x_range(t_s: &[f64]) -> (f64, f64) {
    let (a, b) = (t_s[0], t_s[t_s.len() - 1]);
    if b > a { (a, b) } else { (a - 0.5, a + 0.5) }
}

fn draw_error_over_time(root: &Root<'_>, s: &ErrorSeries) -> DrawResult {
    let (x0, x1) = x_range(&s.t_s);
    let (cap, over) = error_cap_mm(s);
    let body = root.titled(&s.title, font(22.0))?;
    let has_branches = s.branch.iter().any(Option::is_some);
    let strip_px = if has_branches { 26 } else { 0 };
    let (strip_area, plot_area) = body.split_vertically(strip_px);
    let (left_px, right_px, bottom_px) = (70, 20, 50);

    let mut chart = ChartBuilder::on(&plot_area)
        .margin_left(10)
        .margin_right(right_px)
        .margin_bottom(10)
        .x_label_area_size(bottom_px)
        .y_label_area_size(left_px)
        .build_cartesian_2d(x0..x1, 0.0..cap)?;
    let y_desc = if over {
        format!("position error (mm; clipped at {cap:.0})")
    } else {
        "position error (mm)".to_string()
    };
    chart
        .configure_mesh()
        .light_line_style(MESH_LIGHT)
        .bold_line_style(MESH_BOLD)
        .max_light_lines(1)
        .axis_style(TEXT)
        .label_style(font(13.0))
        .axis_desc_style(font(16.0))
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .x_desc("time (s)")
        .y_desc(y_desc)
        .draw()?;

    // Degraded spans under everything else.
    if s.degraded.iter().any(|d| *d) {
        let shade = rgb(DEGRADED_RGB);
        chart
            .draw_series(
                degraded_spans(&s.t_s, &s.degraded)
                    .into_iter()
                    .map(|(a, b)| Rectangle::new([(a, 0.0), (b, cap)], shade.filled())),
            )?
            .label("degraded frames")
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], shade.filled()));
    }

    // Branch changes: light separators across the plot, labels in the strip above.
    let branch_runs = if s.branch.is_empty() {
        Vec::new()
    } else {
        runs(&s.branch)
    };
    let edges = frame_edges(&s.t_s);
    let changes: Vec<f64> = branch_runs
        .iter()
        .skip(1)
        .map(|&(a, _)| edges[a].0)
        .collect();
    chart.draw_series(
        changes
            .iter()
            .map(|&t| PathElement::new(vec![(t, 0.0), (t, cap)], SEPARATOR)),
    )?;

    for (k, &limit) in SR_THRESHOLDS_MM.iter().enumerate() {
        if limit >= cap {
            continue;
        }
        let series = DashedLineSeries::new([(x0, limit), (x1, limit)], 8, 6, THRESHOLD.into());
        let drawn = chart.draw_series(series)?;
        if k == 0 {
            drawn
                .label("SR thresholds (5, 10 mm)")
                .legend(|(x, y)| DashedPathElement::new([(x, y), (x + 20, y)], 6, 4, THRESHOLD));
        }
        chart.draw_series(std::iter::once(Text::new(
            format!("{limit:.0} mm"),
            (x1, limit + 0.012 * cap),
            anchored(12.0, HPos::Right, VPos::Bottom),
        )))?;
    }

    for (k, (name, errors)) in s.lines.iter().enumerate() {
        let colour = rgb(METHOD_RGB[k % METHOD_RGB.len()]);
        let style = colour.stroke_width(2);
        let segments = finite_segments(&s.t_s, errors, cap);
        // Isolated finite frames between gaps get a dot: a one-point line draws nothing.
        chart.draw_series(
            segments
                .iter()
                .filter(|seg| seg.len() == 1)
                .map(|seg| Circle::new(seg[0], 2, colour.filled())),
        )?;
        let mut first = true;
        for seg in segments.into_iter().filter(|seg| seg.len() > 1) {
            let drawn = chart.draw_series(LineSeries::new(seg, style))?;
            if first {
                drawn
                    .label(name.as_str())
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], style));
                first = false;
            }
        }
        if first {
            // No line drawn (every error NaN or isolated): still list the method.
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
                .label(format!("{name} (no line)"))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], style));
        }
    }

    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(MESH_BOLD)
        .label_font(font(14.0))
        .draw()?;

    if has_branches {
        let mut strip = ChartBuilder::on(&strip_area)
            .margin_left(10)
            .margin_right(right_px)
            .y_label_area_size(left_px)
            .build_cartesian_2d(x0..x1, 0.0..1.0)?;
        let label_style = anchored(12.0, HPos::Center, VPos::Center);
        strip_area.draw_text(
            "branch",
            &anchored(13.0, HPos::Right, VPos::Center),
            (10 + left_px - 8, strip_px / 2),
        )?;
        for (r, &(a, b)) in branch_runs.iter().enumerate() {
            let (lo, hi) = (edges[a].0, edges[b].1);
            strip.draw_series(std::iter::once(Rectangle::new(
                [(lo, 0.05), (hi, 0.95)],
                STRIP_TINTS[r % 2].filled(),
            )))?;
            let Some(name) = &s.branch[a] else { continue };
            let width_px = strip.backend_coord(&(hi, 0.5)).0 - strip.backend_coord(&(lo, 0.5)).0;
            let (text_px, _) = root.estimate_text_size(name, &label_style)?;
            if text_px as i32 + 6 <= width_px {
                strip.draw_series(std::iter::once(Text::new(
                    name.clone(),
                    (0.5 * (lo + hi), 0.5),
                    label_style.clone(),
                )))?;
            }
        }
        strip.draw_series(
            changes
                .iter()
                .map(|&t| PathElement::new(vec![(t, 0.0), (t, 1.0)], SEPARATOR)),
        )?;
    }
    Ok(())
}

/// Widens the ranges `h` and `v` about their centres so that one data unit spans the same
/// number of pixels across and up, for a plot area of `px` (width, height) pixels, at a scale
/// of `mm_per_px` (at least what fits both ranges).
fn equal_aspect(
    h: (f64, f64),
    v: (f64, f64),
    px: (f64, f64),
    mm_per_px: f64,
) -> ((f64, f64), (f64, f64)) {
    let (hc, vc) = (0.5 * (h.0 + h.1), 0.5 * (v.0 + v.1));
    let (hw, vw) = (0.5 * mm_per_px * px.0, 0.5 * mm_per_px * px.1);
    ((hc - hw, hc + hw), (vc - vw, vc + vw))
}

/// Smallest mm per pixel at which `h` fits `px.0` and `v` fits `px.1`.
fn fit_scale(h: (f64, f64), v: (f64, f64), px: (f64, f64)) -> f64 {
    ((h.1 - h.0) / px.0).max((v.1 - v.0) / px.1)
}

/// Bounding box of finite points, per coordinate (min, max).
fn bounds<'a>(points: impl Iterator<Item = &'a [f64; 3]>) -> Option<[(f64, f64); 3]> {
    let mut b: Option<[(f64, f64); 3]> = None;
    for q in points.filter(|q| finite3(q)) {
        let bb = b.get_or_insert([(q[0], q[0]), (q[1], q[1]), (q[2], q[2])]);
        for (axis, c) in bb.iter_mut().zip(q) {
            axis.0 = axis.0.min(*c);
            axis.1 = axis.1.max(*c);
        }
    }
    b
}

/// Clips segment `a`–`b` to the box `[lo, hi]` (Liang–Barsky); `None` when it lies outside.
fn clip_segment(
    a: (f64, f64),
    b: (f64, f64),
    lo: (f64, f64),
    hi: (f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for (p, q) in [
        (-dx, a.0 - lo.0),
        (dx, hi.0 - a.0),
        (-dy, a.1 - lo.1),
        (dy, hi.1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
            if t0 > t1 {
                return None;
            }
        }
    }
    Some((
        (a.0 + t0 * dx, a.1 + t0 * dy),
        (a.0 + t1 * dx, a.1 + t1 * dy),
    ))
}

/// A 3-D polyline projected on axes (`h`, `v`) and clipped to the view: drawable pieces.
fn projected_pieces(
    points: &[[f64; 3]],
    (h, v): (usize, usize),
    lo: (f64, f64),
    hi: (f64, f64),
) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    for pair in points.windows(2) {
        let (p, q) = (&pair[0], &pair[1]);
        let clipped = if finite3(p) && finite3(q) {
            clip_segment((p[h], p[v]), (q[h], q[v]), lo, hi)
        } else {
            None
        };
        match clipped {
            Some((a, b)) => {
                if current.last() != Some(&a) {
                    if !current.is_empty() {
                        out.push(std::mem::take(&mut current));
                    }
                    current.push(a);
                }
                current.push(b);
            }
            None => {
                if !current.is_empty() {
                    out.push(std::mem::take(&mut current));
                }
            }
        }
    }
    if !current.is_empty() {
        out.push(current);
    }
    out
}

/// One trajectory panel's fixed text: title, axis names, corner orientation letters.
struct PanelText {
    caption: &'static str,
    h_axis: usize,
    h_desc: &'static str,
    letters: [&'static str; 2],
}

const PANELS: [PanelText; 2] = [
    PanelText {
        caption: "coronal (seen from the front)",
        h_axis: 0,
        h_desc: "x (mm)   ← patient right | patient left →",
        letters: ["R", "L"],
    },
    PanelText {
        caption: "sagittal (seen from the patient's left)",
        h_axis: 1,
        h_desc: "y (mm)   ← anterior | posterior →",
        letters: ["A", "P"],
    },
];

type Panel<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A trajectory panel's chart on `area` with ranges `h` across and `v` up, mm.
fn build_panel<'a, 'b>(
    area: &'a Root<'b>,
    h: (f64, f64),
    v: (f64, f64),
) -> Result<Panel<'a, 'b>, Box<dyn Error>> {
    Ok(ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(h.0..h.1, v.0..v.1)?)
}

fn draw_trajectories(root: &Root<'_>, p: &TrajectoryPlot) -> DrawResult {
    let body = root.titled(&p.title, font(22.0))?;
    let (w, _) = body.dim_in_pixel();
    let halves = body.split_horizontally(w / 2);
    let areas = [halves.0.titled(PANELS[0].caption, font(16.0))?, {
        halves.1.titled(PANELS[1].caption, font(16.0))?
    }];

    // The view: airway and truth, padded; the estimate may fly far off after a loss and is
    // clipped rather than allowed to shrink the airway to a dot.
    let all = p
        .centerlines_mm
        .iter()
        .flatten()
        .chain(p.truth_mm.iter())
        .filter(|q| finite3(q));
    let b = bounds(all).ok_or("no finite point to place the view on")?;
    let pad = |r: (f64, f64)| {
        let m = (0.05 * (r.1 - r.0)).max(5.0);
        (r.0 - m, r.1 + m)
    };
    let b = [pad(b[0]), pad(b[1]), pad(b[2])];

    // Building a chart draws nothing; the first build only measures the plot area.
    let mut px = [(1.0, 1.0); 2];
    for (k, area) in areas.iter().enumerate() {
        let probe = build_panel(area, (0.0, 1.0), (0.0, 1.0))?;
        let (xr, yr) = probe.plotting_area().get_pixel_range();
        px[k] = (
            f64::from((xr.end - xr.start - 1).max(1)),
            f64::from((yr.end - yr.start - 1).max(1)),
        );
    }
    let scale = (0..2)
        .map(|k| fit_scale(b[PANELS[k].h_axis], b[2], px[k]))
        .fold(0.0_f64, f64::max);

    let truth_style = rgb(TRUTH_RGB).stroke_width(2);
    let estimate_style = rgb(ESTIMATE_RGB).stroke_width(2);
    for (k, area) in areas.iter().enumerate() {
        let panel = &PANELS[k];
        let axes = (panel.h_axis, 2);
        let (h, v) = equal_aspect(b[panel.h_axis], b[2], px[k], scale);
        let mut chart = build_panel(area, h, v)?;
        chart
            .configure_mesh()
            .light_line_style(MESH_LIGHT)
            .bold_line_style(MESH_BOLD)
            .max_light_lines(1)
            .axis_style(TEXT)
            .label_style(font(13.0))
            .axis_desc_style(font(15.0))
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .x_desc(panel.h_desc)
            .y_desc("z (mm)   superior ↑")
            .draw()?;
        let (lo, hi) = ((h.0, v.0), (h.1, v.1));

        let centerline = rgb(CENTERLINE_RGB);
        let mut first = true;
        for line in &p.centerlines_mm {
            for piece in projected_pieces(line, axes, lo, hi) {
                let drawn = chart.draw_series(LineSeries::new(piece, centerline))?;
                if first && k == 0 {
                    drawn
                        .label("airway centerlines")
                        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], centerline));
                }
                first = false;
            }
        }
        for (points, style, label) in [
            (&p.truth_mm, truth_style, "true path"),
            (&p.estimate_mm, estimate_style, p.estimate_label.as_str()),
        ] {
            let mut first = true;
            for piece in projected_pieces(points, axes, lo, hi) {
                let drawn = chart.draw_series(LineSeries::new(piece, style))?;
                if first && k == 0 {
                    drawn
                        .label(label)
                        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], style));
                }
                first = false;
            }
            if first && k == 0 {
                // Nothing of it in view (no estimate at all): still list it.
                chart
                    .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
                    .label(format!("{label} (none in view)"))
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], style));
            }
        }
        // Start of the true path.
        if let Some(start) = p.truth_mm.iter().find(|q| finite3(q)) {
            let s = (start[panel.h_axis], start[2]);
            if s.0 >= lo.0 && s.0 <= hi.0 && s.1 >= lo.1 && s.1 <= hi.1 {
                chart.draw_series(std::iter::once(Circle::new(s, 5, rgb(TRUTH_RGB).filled())))?;
            }
        }
        for (letter, x, hpos) in [
            (panel.letters[0], h.0, HPos::Left),
            (panel.letters[1], h.1, HPos::Right),
        ] {
            chart.draw_series(std::iter::once(Text::new(
                letter,
                (x, v.0),
                anchored(20.0, hpos, VPos::Bottom),
            )))?;
        }
        if k == 0 {
            // Upper right of the coronal panel: beside the trachea, above the left lung,
            // usually empty.
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(MESH_BOLD)
                .label_font(font(14.0))
                .draw()?;
        }
    }
    Ok(())
}

fn draw_success_bars(root: &Root<'_>, bars: &SuccessBars) -> DrawResult {
    let n = bars.methods.len();
    let body = root.titled(&bars.title, font(22.0))?;
    let mut chart = ChartBuilder::on(&body)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..(n as f64 - 0.5), 0.0..109.0)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .light_line_style(MESH_LIGHT)
        .bold_line_style(MESH_BOLD)
        .max_light_lines(1)
        .axis_style(TEXT)
        .label_style(font(13.0))
        .axis_desc_style(font(16.0))
        .y_labels(12)
        // Room above 100 % holds the value labels; no ticks there.
        .y_label_formatter(&|v| {
            if *v <= 100.0 {
                format!("{v:.0}")
            } else {
                String::new()
            }
        })
        .y_desc("frames under the threshold (%)")
        .draw()?;

    let groups = [
        ("SR-5 (< 5 mm)", -0.39, -0.01),
        ("SR-10 (< 10 mm)", 0.01, 0.39),
    ];
    for (j, (label, a, b)) in groups.iter().enumerate() {
        let colour = rgb(BAR_RGB[j]);
        chart
            .draw_series(bars.methods.iter().enumerate().filter_map(|(i, m)| {
                let v = if j == 0 { m.1 } else { m.2 };
                (!v.is_nan()).then(|| {
                    let x = i as f64;
                    Rectangle::new([(x + a, 0.0), (x + b, 100.0 * v)], colour.filled())
                })
            }))?
            .label(*label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], colour.filled()));
        chart.draw_series(bars.methods.iter().enumerate().map(|(i, m)| {
            let v = if j == 0 { m.1 } else { m.2 };
            let text = if v.is_nan() {
                "n/a".to_string()
            } else {
                format!("{:.1} %", 100.0 * v)
            };
            let y = if v.is_nan() { 0.0 } else { 100.0 * v };
            Text::new(
                text,
                (i as f64 + 0.5 * (a + b), y + 1.0),
                anchored(13.0, HPos::Center, VPos::Bottom),
            )
        }))?;
    }
    // Method names under their groups.
    let name_style = anchored(15.0, HPos::Center, VPos::Top);
    for (i, (name, _, _)) in bars.methods.iter().enumerate() {
        let (x, y) = chart.backend_coord(&(i as f64, 0.0));
        root.draw_text(name, &name_style, (x, y + 10))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(MESH_BOLD)
        .label_font(font(14.0))
        .draw()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Decodes a written PNG into RGB.
    fn load(path: &Path) -> image::RgbImage {
        image::open(path).expect("decode PNG").to_rgb8()
    }

    /// Copies a rendered figure to `$BRONCHOSIM_PLOT_SAMPLES/name` when that variable is set,
    /// so a person can look at the figures the tests draw.
    fn keep(path: &Path, name: &str) {
        if let Some(dir) = std::env::var_os("BRONCHOSIM_PLOT_SAMPLES") {
            let dir = PathBuf::from(dir);
            std::fs::create_dir_all(&dir).expect("sample folder");
            std::fs::copy(path, dir.join(name)).expect("copy sample");
        }
    }

    fn count(img: &image::RgbImage, c: (u8, u8, u8)) -> usize {
        img.pixels().filter(|p| p.0 == [c.0, c.1, c.2]).count()
    }

    /// Pixels clearly darker than the background in rows `rows` (text, axes).
    fn dark_in_rows(img: &image::RgbImage, rows: std::ops::Range<u32>) -> usize {
        img.enumerate_pixels()
            .filter(|(_, y, p)| rows.contains(y) && p.0.iter().all(|c| *c < 100))
            .count()
    }

    /// 60 s at 10 Hz through three branches, two methods, one degraded stretch and a loss
    /// (PANS errors far above the cap, then NaN while it has no estimate).
    fn series() -> ErrorSeries {
        let n = 600;
        let t_s: Vec<f64> = (0..n).map(|i| f64::from(i) * 0.1).collect();
        let degraded = (0..n).map(|i| (250..320).contains(&i)).collect();
        let branch = (0..n)
            .map(|i| match i {
                0..200 => Some("Trachea".to_string()),
                200..203 => Some("LMB".to_string()),
                203..400 => Some("RMB".to_string()),
                400..560 => Some("RIB".to_string()),
                _ => None,
            })
            .collect();
        let v2 = (0..n)
            .map(|i| 2.0 + 3.0 * (f64::from(i) * 0.05).sin().abs())
            .collect();
        let pans = (0..n)
            .map(|i| match i {
                300..330 => 400.0,
                330..360 => f64::NAN,
                _ => 4.0 + 6.0 * (f64::from(i) * 0.03).cos().abs(),
            })
            .collect();
        ErrorSeries {
            title: "error over time, airway-07 route to RB6".into(),
            t_s,
            degraded,
            branch,
            lines: vec![("PANSv2".into(), v2), ("PANS".into(), pans)],
            bound_mm: None,
        }
    }

    #[test]
    fn error_plot_has_size_text_lines_and_shading() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("sub/error.png");
        error_over_time(&path, &series()).expect("plot");
        keep(&path, "error_over_time.png");
        let img = load(&path);
        assert_eq!(img.dimensions(), ERROR_SIZE_PX);
        assert!(count(&img, METHOD_RGB[0]) > 1000, "first method's line");
        assert!(count(&img, METHOD_RGB[1]) > 1000, "second method's line");
        assert!(count(&img, DEGRADED_RGB) > 5000, "degraded shading");
        assert!(dark_in_rows(&img, 0..30) > 100, "title text rendered");
        // No temporary file is left beside it.
        let names: Vec<_> = std::fs::read_dir(dir.path().join("sub"))
            .expect("list")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("error.png")]);
    }

    #[test]
    fn error_plot_without_degraded_frames_has_no_shading() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("error.png");
        let mut s = series();
        s.degraded = vec![false; s.t_s.len()];
        error_over_time(&path, &s).expect("plot");
        assert_eq!(count(&load(&path), DEGRADED_RGB), 0);
        s.degraded.clear();
        s.branch.clear();
        error_over_time(&path, &s).expect("plot without degraded and branch");
        assert_eq!(count(&load(&path), DEGRADED_RGB), 0);
    }

    #[test]
    fn error_plot_is_deterministic() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (a, b) = (dir.path().join("a.png"), dir.path().join("b.png"));
        error_over_time(&a, &series()).expect("a");
        error_over_time(&b, &series()).expect("b");
        let (a, b) = (std::fs::read(a).expect("a"), std::fs::read(b).expect("b"));
        assert_eq!(a, b);
    }

    #[test]
    fn error_plot_skips_nan_frames() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("nan.png");
        let mut s = series();
        let full = {
            error_over_time(&path, &s).expect("full");
            count(&load(&path), METHOD_RGB[0])
        };
        // Gaps of 10 frames in every 20 in the first half.
        for (i, e) in s.lines[0].1.iter_mut().enumerate() {
            if i < 300 && i % 20 < 10 {
                *e = f64::NAN;
            }
        }
        error_over_time(&path, &s).expect("with gaps");
        keep(&path, "error_over_time_gaps.png");
        let gappy = count(&load(&path), METHOD_RGB[0]);
        assert!(gappy > 0 && gappy < full, "{gappy} vs {full}");
        // A method with no estimate at all is listed but draws no line.
        s.lines[1].1 = vec![f64::NAN; s.t_s.len()];
        error_over_time(&path, &s).expect("all NaN");
        assert!(count(&load(&path), METHOD_RGB[1]) < 200);
    }

    #[test]
    fn error_plot_rejects_bad_input_naming_the_field() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bad.png");
        let check = |s: ErrorSeries, field: &str| {
            match error_over_time(&path, &s) {
                Err(PlotError::Invalid {
                    field: f, path: p, ..
                }) => {
                    assert!(f.starts_with(field), "{f} for {field}");
                    assert_eq!(p, path);
                }
                other => panic!("{field}: expected Invalid, got {other:?}"),
            }
            assert!(!path.exists());
        };
        let mut s = series();
        s.lines[1].1.pop();
        check(s, "lines[1]");
        let mut s = series();
        s.degraded.push(true);
        check(s, "degraded");
        let mut s = series();
        s.branch.truncate(3);
        check(s, "branch");
        let mut s = series();
        s.t_s[5] = -1.0;
        check(s, "t_s[5]");
        let mut s = series();
        s.t_s[5] = f64::NAN;
        check(s, "t_s[5]");
        let mut s = series();
        s.lines[0].1[7] = -0.5;
        check(s, "lines[0]");
        let mut s = series();
        s.lines.clear();
        check(s, "lines");
        let mut s = series();
        s.bound_mm = Some(0.0);
        check(s, "bound_mm");
        let s = ErrorSeries {
            t_s: vec![],
            degraded: vec![],
            branch: vec![],
            lines: vec![("x".into(), vec![])],
            ..series()
        };
        check(s, "t_s");
        let msg = {
            let mut s = series();
            s.lines[1].1.pop();
            error_over_time(&path, &s)
                .expect_err("mismatch")
                .to_string()
        };
        assert!(msg.contains("599") && msg.ends_with("bad.png"), "{msg}");
    }

    #[test]
    fn error_plot_handles_a_single_frame() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("one.png");
        let s = ErrorSeries {
            title: "one frame".into(),
            t_s: vec![3.0],
            degraded: vec![true],
            branch: vec![Some("Trachea".into())],
            lines: vec![("PANSv2".into(), vec![1.0])],
            bound_mm: None,
        };
        error_over_time(&path, &s).expect("plot");
        assert_eq!(load(&path).dimensions(), ERROR_SIZE_PX);
    }

    #[test]
    fn cap_follows_the_data_within_limits() {
        let mut s = series();
        s.lines = vec![("a".into(), vec![1.0, 2.0, 3.0])];
        s.t_s = vec![0.0, 1.0, 2.0];
        assert_eq!(error_cap_mm(&s), (15.0, false));
        s.lines[0].1 = vec![1.0, 20.0, 30.0];
        assert_eq!(error_cap_mm(&s), (35.0, false));
        s.lines[0].1 = vec![1.0, 2.0, 1e4];
        assert_eq!(error_cap_mm(&s), (MAX_AUTO_ERROR_CAP_MM, true));
        s.lines[0].1 = vec![f64::NAN; 3];
        assert_eq!(error_cap_mm(&s), (15.0, false));
        s.lines[0].1 = vec![1.0, 2.0, f64::INFINITY];
        assert!(error_cap_mm(&s).1);
        s.bound_mm = Some(8.0);
        s.lines[0].1 = vec![1.0, 9.0, 2.0];
        assert_eq!(error_cap_mm(&s), (8.0, true));
    }

    #[test]
    fn degraded_frames_merge_into_spans() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0];
        let d = [false, true, true, false, true];
        assert_eq!(degraded_spans(&t, &d), vec![(0.5, 2.5), (3.5, 4.0)]);
        assert_eq!(degraded_spans(&t, &[true; 5]), vec![(0.0, 4.0)]);
        assert!(degraded_spans(&t, &[false; 5]).is_empty());
        assert_eq!(runs(&["a", "a", "b", "a"]), vec![(0, 1), (2, 2), (3, 3)]);
    }

    #[test]
    fn segments_split_at_nan_and_clamp_to_the_cap() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0];
        let e = [1.0, 90.0, f64::NAN, 2.0, 3.0];
        assert_eq!(
            finite_segments(&t, &e, 50.0),
            vec![vec![(0.0, 1.0), (1.0, 50.0)], vec![(3.0, 2.0), (4.0, 3.0)]]
        );
    }

    /// A Y-shaped airway: trachea down the midline, main bronchi to either side.
    fn trajectory_plot() -> TrajectoryPlot {
        let trachea: Vec<[f64; 3]> = (0..=20)
            .map(|i| [0.0, 0.15 * f64::from(i) * 5.0, 100.0 - f64::from(i) * 5.0])
            .collect();
        let branch = |sx: f64| -> Vec<[f64; 3]> {
            (0..=10)
                .map(|i| {
                    let s = f64::from(i) * 5.0;
                    [sx * 0.7 * s, 15.0 + 0.1 * s, -0.7 * s]
                })
                .collect()
        };
        // Down the trachea into the left main bronchus (+x in LPS).
        let truth: Vec<[f64; 3]> = trachea.iter().chain(branch(1.0).iter()).copied().collect();
        let estimate = truth
            .iter()
            .enumerate()
            .map(|(i, q)| match i {
                12..15 => [f64::NAN; 3],
                25.. => [q[0] + 400.0, q[1], q[2]],
                _ => [q[0] + 2.0, q[1] - 1.0, q[2] + 1.5],
            })
            .collect();
        TrajectoryPlot {
            title: "trajectory, airway-07".into(),
            centerlines_mm: vec![trachea, branch(-1.0), branch(1.0)],
            truth_mm: truth,
            estimate_mm: estimate,
            estimate_label: "PANSv2".into(),
        }
    }

    #[test]
    fn trajectory_plot_has_size_and_every_layer() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("traj.png");
        trajectories(&path, &trajectory_plot()).expect("plot");
        keep(&path, "trajectories.png");
        let img = load(&path);
        assert_eq!(img.dimensions(), TRAJECTORY_SIZE_PX);
        assert!(count(&img, TRUTH_RGB) > 500, "true path");
        assert!(count(&img, ESTIMATE_RGB) > 500, "estimate");
        assert!(count(&img, CENTERLINE_RGB) > 100, "centerlines");
        assert!(dark_in_rows(&img, 0..30) > 100, "title text rendered");
    }

    #[test]
    fn coronal_panel_shows_patient_left_on_the_image_right() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("traj.png");
        let mut p = trajectory_plot();
        // Only the left main bronchus part of the true path, and no estimate.
        p.truth_mm = p.truth_mm[21..].to_vec();
        p.estimate_mm = vec![[f64::NAN; 3]; p.truth_mm.len()];
        trajectories(&path, &p).expect("plot");
        keep(&path, "trajectories_left_only.png");
        let img = load(&path);
        let half = TRAJECTORY_SIZE_PX.0 / 2;
        let mean_col = |c: (u8, u8, u8)| {
            let cols: Vec<u32> = img
                .enumerate_pixels()
                .filter(|(x, y, px)| *x < half && *y > 150 && px.0 == [c.0, c.1, c.2])
                .map(|(x, _, _)| x)
                .collect();
            assert!(!cols.is_empty());
            cols.iter().map(|x| f64::from(*x)).sum::<f64>() / cols.len() as f64
        };
        // The airway is symmetric about x = 0; the left bronchus lies right of its centre
        // (rows below the legend, whose samples would pull both means left).
        assert!(mean_col(TRUTH_RGB) > mean_col(CENTERLINE_RGB) + 40.0);
    }

    #[test]
    fn trajectory_plot_is_deterministic_and_checks_lengths() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (a, b) = (dir.path().join("a.png"), dir.path().join("b.png"));
        trajectories(&a, &trajectory_plot()).expect("a");
        trajectories(&b, &trajectory_plot()).expect("b");
        assert_eq!(std::fs::read(&a).expect("a"), std::fs::read(&b).expect("b"));

        let mut p = trajectory_plot();
        p.estimate_mm.pop();
        let err = trajectories(&a, &p).expect_err("mismatch");
        assert!(matches!(&err, PlotError::Invalid { field, .. } if field == "estimate_mm"));
        let mut p = trajectory_plot();
        p.truth_mm = vec![[f64::NAN; 3]; p.truth_mm.len()];
        let err = trajectories(&a, &p).expect_err("no finite truth");
        assert!(matches!(&err, PlotError::Invalid { field, .. } if field == "truth_mm"));
        let mut p = trajectory_plot();
        p.truth_mm.clear();
        p.estimate_mm.clear();
        assert!(trajectories(&a, &p).is_err());
        // No centerlines is fine.
        let mut p = trajectory_plot();
        p.centerlines_mm.clear();
        trajectories(&a, &p).expect("no airway");
    }

    #[test]
    fn equal_aspect_gives_the_same_mm_per_pixel_both_ways() {
        let (h, v, px) = ((-100.0, 100.0), (-200.0, 120.0), (500.0, 480.0));
        let s = fit_scale(h, v, px);
        let (h2, v2) = equal_aspect(h, v, px, s);
        let (sx, sy) = ((h2.1 - h2.0) / px.0, (v2.1 - v2.0) / px.1);
        assert!((sx - sy).abs() < 1e-12, "{sx} {sy}");
        assert!(h2.0 <= h.0 && h2.1 >= h.1 && v2.0 <= v.0 && v2.1 >= v.1);
        assert!(
            (v2.1 - v2.0 - 320.0).abs() < 1e-9,
            "the tight axis is unchanged"
        );
    }

    #[test]
    fn segments_are_clipped_to_the_view() {
        let (lo, hi) = ((0.0, 0.0), (10.0, 10.0));
        assert_eq!(
            clip_segment((-5.0, 5.0), (15.0, 5.0), lo, hi),
            Some(((0.0, 5.0), (10.0, 5.0)))
        );
        assert_eq!(clip_segment((-5.0, -5.0), (-1.0, 20.0), lo, hi), None);
        assert_eq!(
            clip_segment((2.0, 2.0), (3.0, 4.0), lo, hi),
            Some(((2.0, 2.0), (3.0, 4.0)))
        );
        let pts = [
            [1.0, 0.0, 1.0],
            [2.0, 0.0, 2.0],
            [50.0, 0.0, 2.0],
            [3.0, 0.0, 3.0],
            [f64::NAN, 0.0, 0.0],
            [4.0, 0.0, 4.0],
            [5.0, 0.0, 5.0],
        ];
        let pieces = projected_pieces(&pts, (0, 2), lo, hi);
        assert_eq!(
            pieces,
            vec![
                vec![(1.0, 1.0), (2.0, 2.0), (10.0, 2.0)],
                vec![(10.0, 2.0 + 1.0 / 47.0 * 40.0), (3.0, 3.0)],
                vec![(4.0, 4.0), (5.0, 5.0)],
            ]
        );
    }

    /// The figure the bench draws: a grown adult airway, the true path down the trachea, the
    /// right main bronchus and the intermedius, and an estimate that drifts a few mm.
    #[test]
    fn trajectory_over_a_grown_airway() {
        use bronchosim::anatomy::{TreeParams, grow};
        let tree = grow(&TreeParams::adult(), 7).expect("the adult preset grows");
        let centerlines: Vec<Vec<[f64; 3]>> = tree
            .branches
            .iter()
            .map(|b| {
                b.points_mm
                    .iter()
                    .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])
                    .collect()
            })
            .collect();
        let truth: Vec<[f64; 3]> = ["Trachea", "RMB", "RIB"]
            .iter()
            .flat_map(|n| {
                tree.branch_by_name(n)
                    .expect("central branch")
                    .points_mm
                    .iter()
                    .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])
            })
            .collect();
        let estimate = truth
            .iter()
            .enumerate()
            .map(|(i, q)| {
                let d = 0.15 * i as f64;
                [q[0] + d.sin() * 3.0, q[1] + 1.0, q[2] + d.cos() * 2.0]
            })
            .collect();
        let plot = TrajectoryPlot {
            title: format!(
                "trajectory over the grown adult airway (seed {})",
                tree.seed
            ),
            centerlines_mm: centerlines,
            truth_mm: truth,
            estimate_mm: estimate,
            estimate_label: "estimate (synthetic drift)".into(),
        };
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("grown.png");
        trajectories(&path, &plot).expect("plot");
        keep(&path, "trajectories_grown_airway.png");
        let img = load(&path);
        assert_eq!(img.dimensions(), TRAJECTORY_SIZE_PX);
        assert!(count(&img, CENTERLINE_RGB) > 5000, "the tree's centerlines");
        assert!(count(&img, TRUTH_RGB) > 300 && count(&img, ESTIMATE_RGB) > 300);
    }

    fn bars() -> SuccessBars {
        SuccessBars {
            title: "success rates, 10 airways".into(),
            methods: vec![
                ("EDM".into(), 0.039, 0.088),
                ("PANS".into(), 0.284, 0.70),
                ("PANSv2".into(), 0.465, 0.73),
            ],
        }
    }

    #[test]
    fn bars_have_size_both_colours_and_heights_in_order() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bars.png");
        success_bars(&path, &bars()).expect("plot");
        keep(&path, "success_bars.png");
        let img = load(&path);
        assert_eq!(img.dimensions(), BARS_SIZE_PX);
        let (sr5, sr10) = (count(&img, BAR_RGB[0]), count(&img, BAR_RGB[1]));
        assert!(sr5 > 1000 && sr10 > sr5, "{sr5} {sr10}");
        assert!(dark_in_rows(&img, 0..30) > 100, "title text rendered");
        let again = dir.path().join("again.png");
        success_bars(&again, &bars()).expect("again");
        assert_eq!(
            std::fs::read(&path).expect("a"),
            std::fs::read(&again).expect("b")
        );
    }

    #[test]
    fn bars_take_nan_and_reject_out_of_range() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bars.png");
        let mut b = bars();
        b.methods[2].1 = f64::NAN;
        success_bars(&path, &b).expect("NaN is no value");
        let mut b = bars();
        b.methods[1].2 = 70.0;
        let err = success_bars(&path, &b).expect_err("percent given as fraction");
        assert!(
            err.to_string().contains("methods[1] (\"PANS\") SR-10"),
            "{err}"
        );
        b.methods.clear();
        assert!(matches!(
            success_bars(&path, &b),
            Err(PlotError::Invalid { field, .. }) if field == "methods"
        ));
    }
}
