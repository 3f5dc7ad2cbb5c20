//! Plots of a telemetry run and of run reports, as PNG figures matching the paper's:
//!
//! - `fig5_internal_force.png`: internal (squeeze) force, desired vs actual (and the simulation's
//!   ground truth), with the load events marked (paper Fig. 5; the desired force is eq. (9)'s
//!   W*_r,dx or a constant, the commanded one the PID output of eq. (10)).
//! - `fig7_disturbances.png`: object position (x, y, z) and the norms of the left and right load
//!   torque estimates τ̂_l (eq. (12)) over the disturbance windows (paper Fig. 7).
//! - `fig9_joint6_limit.png`: left joint 6 against its 0.8 rad upper limit (paper Fig. 9).
//! - `comparison.png`: HQP vs baselines from run reports (JSON), one bar group per metric.
//! - `capacity_map.png`: held / slipped / lost per box mass × true μ with the capacity lines, one
//!   panel per loading (`clampd-sim sweep`, [`plot_capacity_map`]).
//!
//! Drawn with `plotters`' bitmap backend; text uses the DejaVu Sans font compiled into the binary
//! (`src/plot/fonts/`, Bitstream Vera license), so no system font is needed.

use std::fmt::Display;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::telemetry::{self, Event, Telemetry, TelemetryError};

/// The font every figure uses, registered as `sans-serif` by [`register_fonts`].
static DEJAVU_SANS: &[u8] = include_bytes!("plot/fonts/DejaVuSans.ttf");

const FONT: &str = "sans-serif";

/// Upper limit of joint 6 of each arm, `docs/CONVENTIONS.md` (used when the file has no
/// `qlim_hi_left_j6` column).
pub const JOINT6_UPPER_LIMIT_RAD: f64 = 0.8;

/// Errors of the plotting layer.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The telemetry file could not be read (names the file, line and column).
    #[error(transparent)]
    Telemetry(#[from] TelemetryError),
    /// A run report is unreadable or lacks a field.
    #[error("run report {}: {reason}", file.display())]
    Report {
        /// The report file.
        file: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Drawing or encoding a figure failed.
    #[error("cannot draw {}: {message}", file.display())]
    Draw {
        /// The figure file.
        file: PathBuf,
        /// The backend's message.
        message: String,
    },
    /// The output directory could not be created.
    #[error("cannot create output directory {}: {source}", path.display())]
    OutputDir {
        /// The directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The embedded font could not be registered.
    #[error("the embedded DejaVu Sans font could not be registered")]
    Font,
    /// The telemetry has too few rows to plot.
    #[error("{}: {rows} data rows, at least 2 are needed to plot", file.display())]
    TooFewRows {
        /// The telemetry file.
        file: PathBuf,
        /// Rows it holds.
        rows: usize,
    },
    /// Bad command line, or a call without the inputs it needs.
    #[error("{0}")]
    Usage(String),
}

/// Result of the plotting layer.
pub type Result<T, E = PlotError> = std::result::Result<T, E>;

/// Pixel size of the figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlotOptions {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl Default for PlotOptions {
    fn default() -> Self {
        Self {
            width: 1600,
            height: 900,
        }
    }
}

/// One of the figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Figure {
    /// `fig5_internal_force.png`.
    InternalForce,
    /// `fig7_disturbances.png`.
    Disturbances,
    /// `fig9_joint6_limit.png`.
    Joint6Limit,
    /// `comparison.png`.
    Comparison,
}

impl Figure {
    /// The file name the figure is written to.
    pub fn file_name(self) -> &'static str {
        match self {
            Figure::InternalForce => "fig5_internal_force.png",
            Figure::Disturbances => "fig7_disturbances.png",
            Figure::Joint6Limit => "fig9_joint6_limit.png",
            Figure::Comparison => "comparison.png",
        }
    }
}

/// A figure that was not drawn because the telemetry lacks a column it needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    /// The figure.
    pub figure: Figure,
    /// The first missing column.
    pub missing_column: String,
}

/// What a plot run wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PlotReport {
    /// Figures written, in order.
    pub written: Vec<PathBuf>,
    /// Figures skipped for missing columns.
    pub skipped: Vec<Skipped>,
}

/// Registers the embedded DejaVu Sans as `sans-serif` (once per process; later calls return the
/// first outcome). Every drawing function calls it.
pub fn register_fonts() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, DEJAVU_SANS).is_ok()
    });
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

fn draw_err<E: Display>(file: &Path) -> impl Fn(E) -> PlotError + '_ {
    move |e| PlotError::Draw {
        file: file.to_owned(),
        message: e.to_string(),
    }
}

fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| PlotError::OutputDir {
        path: dir.to_owned(),
        source,
    })
}

/// Reads the telemetry file at `path` and writes its figures into `out_dir`.
pub fn plot_file(path: &Path, out_dir: &Path, opts: &PlotOptions) -> Result<PlotReport> {
    let run = telemetry::read_path(path)?;
    plot_run(&run, out_dir, opts)
}

/// Reads the parts of one rotated recording, in order (see [`telemetry::read_parts`]), and
/// writes the figures of the whole run into `out_dir`.
pub fn plot_parts(paths: &[PathBuf], out_dir: &Path, opts: &PlotOptions) -> Result<PlotReport> {
    let run = telemetry::read_parts(paths)?;
    plot_run(&run, out_dir, opts)
}

/// Writes fig. 5, 7 and 9 of one run into `out_dir`; a figure whose required columns are missing
/// is skipped and listed in the report.
pub fn plot_run(run: &Telemetry, out_dir: &Path, opts: &PlotOptions) -> Result<PlotReport> {
    register_fonts()?;
    if run.rows() < 2 {
        return Err(PlotError::TooFewRows {
            file: run.file().to_owned(),
            rows: run.rows(),
        });
    }
    create_dir(out_dir)?;
    let mut report = PlotReport::default();
    type Drawer = fn(&Telemetry, &Path, &PlotOptions) -> Result<()>;
    let figures: [(Figure, &[&str], Drawer); 3] = [
        (
            Figure::InternalForce,
            &["squeeze", "squeeze_target"],
            plot_internal_force,
        ),
        (
            Figure::Disturbances,
            &["obj_x", "obj_y", "obj_z"],
            plot_disturbances,
        ),
        (Figure::Joint6Limit, &["q_left_j6"], plot_joint6_limit),
    ];
    for (figure, required, draw) in figures {
        if let Some(missing) = required.iter().find(|c| run.column(c).is_none()) {
            report.skipped.push(Skipped {
                figure,
                missing_column: (*missing).to_owned(),
            });
            continue;
        }
        let path = out_dir.join(figure.file_name());
        draw(run, &path, opts)?;
        report.written.push(path);
    }
    Ok(report)
}

/// Reduces a curve to at most about `2 × buckets` points, keeping each bucket's minimum and
/// maximum in time order, so peaks survive and drawing stays fast at 1 kHz × minutes.
fn decimate(t: &[f64], y: &[f64], buckets: usize) -> Vec<(f64, f64)> {
    let n = t.len().min(y.len());
    let finite = |i: &usize| t[*i].is_finite() && y[*i].is_finite();
    if n <= 2 * buckets.max(1) {
        return (0..n).filter(finite).map(|i| (t[i], y[i])).collect();
    }
    let per = n.div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets + 2);
    for start in (0..n).step_by(per) {
        let idx: Vec<usize> = (start..(start + per).min(n)).filter(finite).collect();
        let (Some(&lo), Some(&hi)) = (
            idx.iter().min_by(|a, b| y[**a].total_cmp(&y[**b])),
            idx.iter().max_by(|a, b| y[**a].total_cmp(&y[**b])),
        ) else {
            continue;
        };
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.push((t[a], y[a]));
        if b != a {
            out.push((t[b], y[b]));
        }
    }
    out
}

/// (min, max) of the finite values of several curves, widened by 8 % (or ±1 for a flat curve).
fn y_range<'a>(curves: impl IntoIterator<Item = &'a [f64]>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for c in curves {
        for &v in c.iter().filter(|v| v.is_finite()) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = hi - lo;
    let pad = if span > 1e-12 {
        0.08 * span
    } else {
        lo.abs().max(1.0) * 0.05
    };
    (lo - pad, hi + pad)
}

fn time_range(t: &[f64]) -> (f64, f64) {
    let lo = t.iter().copied().find(|v| v.is_finite()).unwrap_or(0.0);
    let hi = t
        .iter()
        .rev()
        .copied()
        .find(|v| v.is_finite())
        .unwrap_or(lo + 1.0);
    if hi > lo { (lo, hi) } else { (lo, lo + 1.0) }
}

/// Events with labels starting `load` (fig. 5 marks those; all instants if there are none).
fn load_events(events: &[Event]) -> Vec<Event> {
    let loads: Vec<Event> = events
        .iter()
        .filter(|e| e.label.as_str().starts_with("load"))
        .copied()
        .collect();
    if loads.is_empty() {
        events.iter().filter(|e| !e.is_window()).copied().collect()
    } else {
        loads
    }
}

const C_ACTUAL: RGBColor = RGBColor(31, 119, 180);
const C_DESIRED: RGBColor = RGBColor(214, 39, 40);
const C_COMMAND: RGBColor = RGBColor(127, 127, 127);
const C_TRUTH: RGBColor = RGBColor(44, 160, 44);
const C_EVENT: RGBColor = RGBColor(148, 103, 189);
const C_WINDOW: RGBColor = RGBColor(255, 187, 120);
const C_LIMIT: RGBColor = RGBColor(0, 0, 0);
const AXES: [RGBColor; 3] = [
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(31, 119, 180),
];
const STRATEGY_COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

fn build_chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    file: &Path,
    caption: &str,
    x: (f64, f64),
    y: (f64, f64),
    y_desc: &str,
    scale: f64,
) -> Result<Chart<'a, 'b>> {
    let px = |v: f64| (v * scale).round().max(8.0) as u32;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, px(30.0)))
        .margin(px(18.0))
        .x_label_area_size(px(60.0))
        .y_label_area_size(px(95.0))
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(draw_err(file))?;
    chart
        .configure_mesh()
        .x_desc("time t [s]")
        .y_desc(y_desc)
        .label_style((FONT, px(19.0)))
        .axis_desc_style((FONT, px(22.0)))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(draw_err(file))?;
    Ok(chart)
}

/// Vertical lines with labels at instant events, shaded bands with labels over windows.
fn draw_events(
    chart: &mut Chart<'_, '_>,
    file: &Path,
    events: &[Event],
    y: (f64, f64),
    scale: f64,
) -> Result<()> {
    let font_px = (17.0 * scale).round().max(8.0) as u32;
    let font = (FONT, font_px).into_font();
    let top = y.1 - (y.1 - y.0) * 0.02;
    for (i, e) in events.iter().enumerate() {
        // Stagger labels over three rows so neighbours do not overlap.
        let row = (i % 3) as f64;
        let label_y = top - (y.1 - y.0) * 0.05 * row;
        match e.end_s {
            Some(end) => {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(e.start_s, y.0), (end, y.1)],
                        C_WINDOW.mix(0.25).filled(),
                    )))
                    .map_err(draw_err(file))?;
            }
            None => {
                chart
                    .draw_series(DashedLineSeries::new(
                        vec![(e.start_s, y.0), (e.start_s, y.1)],
                        8,
                        5,
                        C_EVENT.stroke_width(2),
                    ))
                    .map_err(draw_err(file))?;
            }
        }
        // Offset a few pixels right of the marker, so a label starting with `l` stays readable.
        let offset = ((6.0 * scale).round() as i32).max(3);
        chart
            .draw_series(std::iter::once(
                EmptyElement::at((e.start_s, label_y))
                    + Text::new(
                        e.label.as_str().to_owned(),
                        (offset, 0),
                        font.clone().color(&RGBColor(60, 60, 60)),
                    ),
            ))
            .map_err(draw_err(file))?;
    }
    Ok(())
}

fn draw_line(
    chart: &mut Chart<'_, '_>,
    file: &Path,
    points: Vec<(f64, f64)>,
    color: RGBColor,
    width: u32,
    dashed: bool,
    label: &str,
) -> Result<()> {
    let style = color.stroke_width(width);
    let anno = if dashed {
        chart
            .draw_series(DashedLineSeries::new(points, 12, 6, style))
            .map_err(draw_err(file))?
    } else {
        chart
            .draw_series(LineSeries::new(points, style))
            .map_err(draw_err(file))?
    };
    anno.label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 28, y)], style));
    Ok(())
}

fn draw_legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    file: &Path,
    scale: f64,
    position: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .label_font((FONT, (18.0 * scale).round().max(8.0) as u32))
        .position(position)
        .draw()
        .map_err(draw_err(file))?;
    Ok(())
}

fn scale_of(opts: &PlotOptions) -> f64 {
    (f64::from(opts.width.min(opts.height * 16 / 9)) / 1600.0).clamp(0.4, 3.0)
}

fn require<'a>(run: &'a Telemetry, name: &str) -> Result<&'a [f64]> {
    Ok(run.require(name)?)
}

/// Fig. 5: internal force, desired (`squeeze_target`, eq. (9) or the constant) vs actual
/// (`squeeze`), the PID command of eq. (10) (`squeeze_cmd`) and the ground truth (`gt_squeeze`)
/// when present, with the load events marked.
pub fn plot_internal_force(run: &Telemetry, path: &Path, opts: &PlotOptions) -> Result<()> {
    register_fonts()?;
    let t = run.time();
    let actual = require(run, "squeeze")?;
    let desired = require(run, "squeeze_target")?;
    let command = run.column("squeeze_cmd");
    let truth = run.column("gt_squeeze");
    let mut curves = vec![actual, desired];
    curves.extend(command);
    curves.extend(truth);
    let y = y_range(curves);
    let x = time_range(t);
    let scale = scale_of(opts);
    let buckets = opts.width as usize;
    let root = BitMapBackend::new(path, (opts.width, opts.height)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err(path))?;
    let caption = format!("Internal force — {}", run.metadata().scenario);
    let mut chart = build_chart(&root, path, &caption, x, y, "internal force [N]", scale)?;
    draw_events(&mut chart, path, &load_events(run.events()), y, scale)?;
    if let Some(cmd) = command {
        draw_line(
            &mut chart,
            path,
            decimate(t, cmd, buckets),
            C_COMMAND,
            1,
            false,
            "commanded (PID, eq. 10)",
        )?;
    }
    draw_line(
        &mut chart,
        path,
        decimate(t, desired, buckets),
        C_DESIRED,
        3,
        true,
        "desired",
    )?;
    draw_line(
        &mut chart,
        path,
        decimate(t, actual, buckets),
        C_ACTUAL,
        2,
        false,
        "actual (estimate)",
    )?;
    if let Some(gt) = truth {
        draw_line(
            &mut chart,
            path,
            decimate(t, gt, buckets),
            C_TRUTH,
            2,
            false,
            "ground truth (sim)",
        )?;
    }
    draw_legend(&mut chart, path, scale, SeriesLabelPosition::LowerRight)?;
    root.present().map_err(draw_err(path))?;
    Ok(())
}

/// Norm over the 7 joints of one arm of a per-joint quantity, or `None` if a joint is missing.
fn arm_norm(run: &Telemetry, prefix: &str, arm: &str) -> Option<Vec<f64>> {
    let cols: Vec<&[f64]> = (1..=7)
        .map(|j| run.column(&format!("{prefix}_{arm}_j{j}")))
        .collect::<Option<_>>()?;
    Some(
        (0..run.rows())
            .map(|k| cols.iter().map(|c| c[k] * c[k]).sum::<f64>().sqrt())
            .collect(),
    )
}

/// Fig. 7: object position (x, y, z, relative to its value at the first row, in mm; desired
/// dashed) and ‖τ̂_l‖ (eq. (12)) of each arm, with the disturbance windows shaded.
pub fn plot_disturbances(run: &Telemetry, path: &Path, opts: &PlotOptions) -> Result<()> {
    register_fonts()?;
    let t = run.time();
    let x = time_range(t);
    let scale = scale_of(opts);
    let buckets = opts.width as usize;
    let rel = |c: &[f64]| -> Vec<f64> {
        let c0 = c.iter().copied().find(|v| v.is_finite()).unwrap_or(0.0);
        c.iter().map(|v| (v - c0) * 1e3).collect()
    };
    let axes = ["x", "y", "z"];
    let mut pos = Vec::new();
    let mut desired = Vec::new();
    for a in axes {
        let p = require(run, &format!("obj_{a}"))?;
        desired.push(run.column(&format!("obj_d_{a}")).map(|d| {
            // Relative to the actual position's first value, so both share the origin.
            let p0 = p.iter().copied().find(|v| v.is_finite()).unwrap_or(0.0);
            d.iter().map(|v| (v - p0) * 1e3).collect::<Vec<f64>>()
        }));
        pos.push(rel(p));
    }
    let root = BitMapBackend::new(path, (opts.width, opts.height)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err(path))?;
    let (upper, lower) = root.split_vertically(opts.height / 2);
    let y = y_range(
        pos.iter()
            .map(Vec::as_slice)
            .chain(desired.iter().flatten().map(Vec::as_slice)),
    );
    let caption = format!(
        "Object position under disturbances — {}",
        run.metadata().scenario
    );
    let mut chart = build_chart(
        &upper,
        path,
        &caption,
        x,
        y,
        "object position − initial [mm]",
        scale,
    )?;
    draw_events(&mut chart, path, run.events(), y, scale)?;
    for (i, a) in axes.iter().enumerate() {
        if let Some(d) = &desired[i] {
            draw_line(
                &mut chart,
                path,
                decimate(t, d, buckets),
                AXES[i],
                1,
                true,
                &format!("{a} desired"),
            )?;
        }
        draw_line(
            &mut chart,
            path,
            decimate(t, &pos[i], buckets),
            AXES[i],
            2,
            false,
            a,
        )?;
    }
    draw_legend(&mut chart, path, scale, SeriesLabelPosition::UpperLeft)?;

    let left = arm_norm(run, "tau_l", "left");
    let right = arm_norm(run, "tau_l", "right");
    let curves: Vec<&[f64]> = left.iter().chain(right.iter()).map(Vec::as_slice).collect();
    let y = y_range(curves.iter().copied().chain([[0.0].as_slice()]));
    let mut chart = build_chart(
        &lower,
        path,
        "Load torque estimate τ̂_l (eq. 12)",
        x,
        y,
        "‖τ_l‖ estimate [Nm]",
        scale,
    )?;
    draw_events(&mut chart, path, run.events(), y, scale)?;
    if let Some(l) = &left {
        draw_line(
            &mut chart,
            path,
            decimate(t, l, buckets),
            C_ACTUAL,
            2,
            false,
            "left arm",
        )?;
    }
    if let Some(r) = &right {
        draw_line(
            &mut chart,
            path,
            decimate(t, r, buckets),
            C_DESIRED,
            2,
            false,
            "right arm",
        )?;
    }
    if left.is_none() && right.is_none() {
        chart
            .draw_series(std::iter::once(Text::new(
                "no tau_l_<joint> columns in this file",
                ((x.0 + x.1) / 2.0, (y.0 + y.1) / 2.0),
                (FONT, (22.0 * scale) as u32).into_font(),
            )))
            .map_err(draw_err(path))?;
    } else {
        draw_legend(&mut chart, path, scale, SeriesLabelPosition::UpperLeft)?;
    }
    root.present().map_err(draw_err(path))?;
    Ok(())
}

/// Fig. 9: left joint 6 position (and its target) against its upper limit (`qlim_hi_left_j6`, or
/// 0.8 rad from the conventions), dashed.
pub fn plot_joint6_limit(run: &Telemetry, path: &Path, opts: &PlotOptions) -> Result<()> {
    register_fonts()?;
    let t = run.time();
    let q = require(run, "q_left_j6")?;
    let target = run.column("q_target_left_j6");
    let limit: Vec<f64> = match run.column("qlim_hi_left_j6") {
        Some(l) => l.to_vec(),
        None => vec![JOINT6_UPPER_LIMIT_RAD; t.len()],
    };
    let x = time_range(t);
    let mut curves = vec![q, limit.as_slice()];
    curves.extend(target);
    let y = y_range(curves);
    let scale = scale_of(opts);
    let buckets = opts.width as usize;
    let root = BitMapBackend::new(path, (opts.width, opts.height)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err(path))?;
    let caption = format!("Left joint 6 and its limit — {}", run.metadata().scenario);
    let mut chart = build_chart(&root, path, &caption, x, y, "joint position q [rad]", scale)?;
    draw_events(&mut chart, path, run.events(), y, scale)?;
    if let Some(tg) = target {
        draw_line(
            &mut chart,
            path,
            decimate(t, tg, buckets),
            C_COMMAND,
            1,
            false,
            "target q_left_j6",
        )?;
    }
    draw_line(
        &mut chart,
        path,
        decimate(t, &limit, buckets),
        C_LIMIT,
        2,
        true,
        "upper limit",
    )?;
    draw_line(
        &mut chart,
        path,
        decimate(t, q, buckets),
        C_ACTUAL,
        3,
        false,
        "q_left_j6",
    )?;
    draw_legend(&mut chart, path, scale, SeriesLabelPosition::LowerRight)?;
    root.present().map_err(draw_err(path))?;
    Ok(())
}

/// One run report: the scenario and strategy names, whether the object was held, and its numeric
/// metrics (every top-level number of the JSON object, in file order).
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    /// The report file.
    pub file: PathBuf,
    /// `scenario`, if present (the bar group of the comparison figure).
    pub scenario: Option<String>,
    /// `strategy` (e.g. `hqp`, `null_space`, `weighted_qp`).
    pub strategy: String,
    /// `held`, if present.
    pub held: Option<bool>,
    /// Numeric fields, e.g. `("max_box_displacement_arm_only_m", 0.004)`.
    pub metrics: Vec<(String, f64)>,
}

/// Reads a run report (a JSON object with a string `strategy`).
pub fn read_report(path: &Path) -> Result<RunReport> {
    let bad = |reason: String| PlotError::Report {
        file: path.to_owned(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        bad(format!(
            "not JSON at line {} column {}: {e}",
            e.line(),
            e.column()
        ))
    })?;
    let serde_json::Value::Object(map) = value else {
        return Err(bad("the top level is not a JSON object".into()));
    };
    let strategy = match map.get("strategy") {
        Some(serde_json::Value::String(s)) if !s.is_empty() => s.clone(),
        Some(other) => {
            return Err(bad(format!(
                "`strategy` is not a non-empty string: {other}"
            )));
        }
        None => return Err(bad("no `strategy` field".into())),
    };
    let scenario = match map.get("scenario") {
        None | Some(serde_json::Value::Null) => None,
        Some(serde_json::Value::String(s)) if !s.is_empty() => Some(s.clone()),
        Some(other) => {
            return Err(bad(format!(
                "`scenario` is not a non-empty string: {other}"
            )));
        }
    };
    let held = match map.get("held") {
        None | Some(serde_json::Value::Null) => None,
        Some(serde_json::Value::Bool(b)) => Some(*b),
        Some(other) => return Err(bad(format!("`held` is not a boolean: {other}"))),
    };
    let metrics = map
        .iter()
        .filter_map(|(k, v)| v.as_f64().filter(|x| x.is_finite()).map(|x| (k.clone(), x)))
        .collect();
    Ok(RunReport {
        file: path.to_owned(),
        scenario,
        strategy,
        held,
        metrics,
    })
}

/// The comparison's metrics, in panel order, with the title each panel gets. Other numeric fields
/// of a report are shown after these (up to six panels), except the run's bookkeeping.
const COMPARISON_METRICS: [(&str, &str); 6] = [
    (
        "max_box_displacement_arm_only_m",
        "box displacement under arm-only forces",
    ),
    ("max_slip_m", "max slip of the box against the pads"),
    ("max_joint_limit_violation_rad", "joint-limit violation"),
    ("box_drop_m", "box drop"),
    ("internal_force_min_n", "internal force, min while clamped"),
    ("internal_force_max_n", "internal force, max while clamped"),
];

/// Report fields that describe the run, not the controller's outcome.
const BOOKKEEPING: [&str; 8] = [
    "simulated_s",
    "cycles",
    "wall_s",
    "speed_vs_real_time",
    "step_us_p50",
    "step_us_p99",
    "step_us_max",
    "true_normal_force_final_n",
];

/// (title, unit, factor) of a metric from its name's unit suffix: metres are shown in mm and
/// radians in mrad (the comparison's quantities are small), forces in N.
fn metric_title(name: &str) -> (String, &'static str, f64) {
    const SUFFIXES: [(&str, &str, f64); 8] = [
        ("_rad", "mrad", 1e3),
        ("_mm", "mm", 1.0),
        ("_nm", "N·m", 1.0),
        ("_us", "µs", 1.0),
        ("_ms", "ms", 1.0),
        ("_m", "mm", 1e3),
        ("_n", "N", 1.0),
        ("_s", "s", 1.0),
    ];
    let title = COMPARISON_METRICS
        .iter()
        .find(|(k, _)| *k == name)
        .map(|(_, t)| (*t).to_owned());
    for (suffix, unit, factor) in SUFFIXES {
        if let Some(stem) = name.strip_suffix(suffix) {
            return (
                title.unwrap_or_else(|| stem.replace('_', " ")),
                unit,
                factor,
            );
        }
    }
    (title.unwrap_or_else(|| name.replace('_', " ")), "-", 1.0)
}

fn short(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if (1e-3..1e4).contains(&v.abs()) {
        let digits = (3 - v.abs().log10().floor() as i32 - 1).max(0) as usize;
        format!("{v:.digits$}")
    } else {
        format!("{v:.2e}")
    }
}

/// Distinct values in order of first appearance.
fn first_seen<'a>(items: impl IntoIterator<Item = &'a str>) -> Vec<&'a str> {
    let mut out: Vec<&str> = Vec::new();
    for s in items {
        if !out.contains(&s) {
            out.push(s);
        }
    }
    out
}

/// `comparison.png`: one panel per metric (those of `COMPARISON_METRICS` first), the bars
/// grouped by scenario (x axis) and coloured by strategy (legend), each labelled with its value;
/// a run that lost the object is marked `LOST`. Lengths are in mm, angles in mrad.
pub fn plot_comparison(reports: &[RunReport], path: &Path, opts: &PlotOptions) -> Result<()> {
    register_fonts()?;
    if reports.is_empty() {
        return Err(PlotError::Usage("no run report given".into()));
    }
    let mut names: Vec<String> = Vec::new();
    let has = |name: &str| {
        reports
            .iter()
            .any(|r| r.metrics.iter().any(|(k, _)| k == name))
    };
    for (preferred, _) in COMPARISON_METRICS {
        if has(preferred) {
            names.push(preferred.into());
        }
    }
    for r in reports {
        for (k, _) in &r.metrics {
            if !names.contains(k) && !BOOKKEEPING.contains(&k.as_str()) {
                names.push(k.clone());
            }
        }
    }
    names.truncate(6);
    let scenarios = first_seen(reports.iter().map(|r| r.scenario.as_deref().unwrap_or("")));
    let strategies = first_seen(reports.iter().map(|r| r.strategy.as_str()));
    // Bar slot of every report: its scenario group, its strategy's place within the group.
    let slots = strategies.len();
    let slot_of = |r: &RunReport| {
        let g = scenarios
            .iter()
            .position(|s| *s == r.scenario.as_deref().unwrap_or(""))
            .unwrap_or(0);
        let k = strategies
            .iter()
            .position(|s| *s == r.strategy)
            .unwrap_or(0);
        (g, k)
    };
    let scale = scale_of(opts);
    let px = |v: f64| (v * scale).round().max(8.0) as u32;
    let root = BitMapBackend::new(path, (opts.width, opts.height)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err(path))?;
    let all_held = reports.iter().all(|r| r.held == Some(true));
    let title = if all_held {
        "HQP vs baselines (every run held the object)"
    } else {
        "HQP vs baselines"
    };
    let root = root
        .margin(px(12.0), 0, 0, 0)
        .titled(title, (FONT, px(32.0)))
        .map_err(draw_err(path))?;
    if names.is_empty() {
        root.draw(&Text::new(
            "the reports have no numeric metric",
            (px(40.0) as i32, px(40.0) as i32),
            (FONT, px(24.0)).into_font(),
        ))
        .map_err(draw_err(path))?;
        root.present().map_err(draw_err(path))?;
        return Ok(());
    }
    let cols = names.len().min(3);
    let rows = names.len().div_ceil(cols);
    let panels = root.split_evenly((rows, cols));
    let groups = scenarios.len();
    let width = 0.8 / slots as f64;
    for (p, (panel, name)) in panels.iter().zip(&names).enumerate() {
        let (title, unit, factor) = metric_title(name);
        let values: Vec<Option<f64>> = reports
            .iter()
            .map(|r| {
                r.metrics
                    .iter()
                    .find(|(k, _)| k == name)
                    .map(|(_, v)| *v * factor)
            })
            .collect();
        let max = values.iter().flatten().fold(0.0f64, |m, v| m.max(*v));
        let min = values.iter().flatten().fold(0.0f64, |m, v| m.min(*v));
        // An all-zero metric (no joint-limit violation) still gets a readable axis.
        let span = if max - min > 1e-9 { max - min } else { 1.0 };
        let mut chart = ChartBuilder::on(panel)
            .caption(&title, (FONT, px(20.0)))
            .margin(px(14.0))
            .x_label_area_size(px(40.0))
            .y_label_area_size(px(80.0))
            .build_cartesian_2d(0.0..groups as f64, (min - 0.02 * span)..(min + 1.2 * span))
            .map_err(draw_err(path))?;
        let group_names: Vec<String> = scenarios.iter().map(|s| (*s).to_owned()).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor();
                if (x - i - 0.5).abs() < 1e-6 && i >= 0.0 && (i as usize) < group_names.len() {
                    group_names[i as usize].clone()
                } else {
                    String::new()
                }
            })
            .y_desc(format!("[{unit}]"))
            .label_style((FONT, px(16.0)))
            .axis_desc_style((FONT, px(18.0)))
            .draw()
            .map_err(draw_err(path))?;
        let label_font = (FONT, px(15.0)).into_font();
        for (k, strategy) in strategies.iter().enumerate() {
            let color = STRATEGY_COLORS[k % STRATEGY_COLORS.len()];
            let bars: Vec<Rectangle<(f64, f64)>> = reports
                .iter()
                .zip(&values)
                .filter(|(r, v)| r.strategy == *strategy && v.is_some())
                .map(|(r, v)| {
                    let (g, _) = slot_of(r);
                    let x0 = g as f64 + 0.1 + k as f64 * width;
                    Rectangle::new(
                        [(x0, 0.0), (x0 + 0.9 * width, v.unwrap_or(0.0))],
                        color.filled(),
                    )
                })
                .collect();
            let series = chart.draw_series(bars).map_err(draw_err(path))?;
            // One legend (in the first panel) names the strategies' colours.
            if p == 0 {
                series.label(*strategy).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 20, y + 6)], color.filled())
                });
            }
        }
        for (r, v) in reports.iter().zip(&values) {
            let (g, k) = slot_of(r);
            let x0 = g as f64 + 0.1 + k as f64 * width;
            let text = match (v, r.held) {
                (Some(v), Some(false)) => format!("{} LOST", short(*v)),
                (Some(v), _) => short(*v),
                (None, _) => "n/a".into(),
            };
            let y = v.unwrap_or(0.0).max(0.0) + 0.03 * span;
            chart
                .draw_series(std::iter::once(Text::new(
                    text,
                    (x0, y),
                    label_font.clone(),
                )))
                .map_err(draw_err(path))?;
        }
        if p == 0 {
            draw_legend(
                &mut chart,
                path,
                scale * 0.85,
                SeriesLabelPosition::UpperLeft,
            )?;
        }
    }
    root.present().map_err(draw_err(path))?;
    Ok(())
}

/// What happened to the box in one cell of a capacity map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CapacityOutcome {
    /// Slipped at most 5 mm, still in the grip.
    Held,
    /// Slipped more than 5 mm, still in the grip.
    Slipped,
    /// Still resting on its support at the end: never lifted.
    NotLifted,
    /// Left the grip.
    Lost,
}

/// One cell of a capacity map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CapacityPoint {
    /// True friction coefficient (x).
    pub mu: f64,
    /// Box mass (kg, y).
    pub mass_kg: f64,
    /// Held, slipped, not lifted or lost.
    pub outcome: CapacityOutcome,
    /// Friction can hold it (m g ≤ factor · 2 μ f_max); a holdable cell not held is ringed.
    pub holdable: bool,
}

/// One panel (loading) of a capacity map.
#[derive(Debug, Clone, PartialEq)]
pub struct CapacityPanel {
    /// Panel caption.
    pub title: String,
    /// Its cells.
    pub points: Vec<CapacityPoint>,
}

/// The lines of a capacity map: physical capacity m = 2 μ f_max / g, its `holdable_factor`
/// fraction, and the modelled capacity 2 μ_model f_max / g (independent of the true μ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CapacityLines {
    /// Largest normal force per contact (N).
    pub f_max_n: f64,
    /// Friction coefficient the controller models.
    pub mu_model: f64,
    /// Gravity (m/s²).
    pub g: f64,
    /// The holdable fraction of the physical capacity (e.g. 0.9).
    pub holdable_factor: f64,
}

/// `capacity_map.png`: x = true μ, y = box mass, a marker per cell coloured by outcome (held green,
/// slipped orange, not lifted grey, lost red; holdable cells that were not held ringed in black), with the physical
/// capacity line m = 2 μ f_max / g, its holdable fraction and the modelled capacity; one panel per
/// loading.
pub fn plot_capacity_map(
    panels: &[CapacityPanel],
    lines: &CapacityLines,
    path: &Path,
    opts: &PlotOptions,
) -> Result<()> {
    register_fonts()?;
    let points = panels.iter().flat_map(|p| p.points.iter());
    let (mut mu_lo, mut mu_hi, mut m_hi) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    for p in points {
        mu_lo = mu_lo.min(p.mu);
        mu_hi = mu_hi.max(p.mu);
        m_hi = m_hi.max(p.mass_kg);
    }
    if !mu_lo.is_finite() {
        return Err(PlotError::Usage("no capacity-map cell given".into()));
    }
    let pad = ((mu_hi - mu_lo) * 0.08).max(0.02);
    let x = ((mu_lo - pad).max(0.0), mu_hi + pad);
    let y = (0.0, m_hi * 1.12 + 0.1);
    let scale = (f64::from(opts.height) / 900.0).clamp(0.4, 3.0);
    let px = |v: f64| (v * scale).round().max(8.0) as u32;
    let root = BitMapBackend::new(path, (opts.width, opts.height)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err(path))?;
    let title = format!(
        "Capacity map: f_max {:.0} N per contact, modelled μ {:.2}",
        lines.f_max_n, lines.mu_model
    );
    let root = root
        .margin(px(12.0), 0, 0, 0)
        .titled(&title, (FONT, px(30.0)))
        .map_err(draw_err(path))?;
    let (legend, body) = root.split_vertically(px(46.0));
    let areas = body.split_evenly((1, panels.len().max(1)));
    let orange = RGBColor(255, 127, 14);
    let held_label = "held (≤ 5 mm slip)".to_string();
    draw_capacity_legend(
        &legend,
        path,
        scale,
        &[
            (LegendMark::Line(C_LIMIT, false), "capacity 2 μ f_max / g"),
            (
                LegendMark::Line(C_LIMIT, true),
                &format!("{} × capacity (holdable)", lines.holdable_factor),
            ),
            (LegendMark::Line(C_ACTUAL, true), "modelled 2 μ_m f_max / g"),
            (LegendMark::Dot(C_TRUTH), &held_label),
            (LegendMark::Dot(orange), "slipped > 5 mm"),
            (LegendMark::Dot(C_COMMAND), "not lifted"),
            (LegendMark::Dot(C_DESIRED), "lost"),
            (LegendMark::Ring, "holdable, not held"),
        ],
    )?;
    let capacity = |mu: f64| 2.0 * mu * lines.f_max_n / lines.g;
    // The line m = k · 2 μ f_max / g inside the plot (cut where it leaves the top).
    let curve = |k: f64| -> Vec<(f64, f64)> {
        let top = y.1 * lines.g / (2.0 * k * lines.f_max_n);
        [x.0, x.1.min(top)]
            .into_iter()
            .filter(|&mu| mu >= x.0)
            .map(|mu| (mu, k * capacity(mu)))
            .collect()
    };
    let modelled = capacity(lines.mu_model);
    for (area, panel) in areas.iter().zip(panels) {
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, (FONT, px(22.0)))
            .margin(px(14.0))
            .x_label_area_size(px(55.0))
            .y_label_area_size(px(70.0))
            .build_cartesian_2d(x.0..x.1, y.0..y.1)
            .map_err(draw_err(path))?;
        chart
            .configure_mesh()
            .x_desc("true friction μ")
            .y_desc("box mass [kg]")
            .label_style((FONT, px(18.0)))
            .axis_desc_style((FONT, px(20.0)))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(draw_err(path))?;
        let mut line = |points: Vec<(f64, f64)>, color: RGBColor, dashed: bool| {
            let style = color.stroke_width(2);
            if dashed {
                chart
                    .draw_series(DashedLineSeries::new(points, 12, 6, style))
                    .map(|_| ())
            } else {
                chart
                    .draw_series(LineSeries::new(points, style))
                    .map(|_| ())
            }
        };
        line(curve(1.0), C_LIMIT, false).map_err(draw_err(path))?;
        line(curve(lines.holdable_factor), C_LIMIT, true).map_err(draw_err(path))?;
        if modelled < y.1 {
            line(vec![(x.0, modelled), (x.1, modelled)], C_ACTUAL, true).map_err(draw_err(path))?;
        }
        let radius = px(8.0) as i32;
        for (outcome, color) in [
            (CapacityOutcome::Held, C_TRUTH),
            (CapacityOutcome::Slipped, orange),
            (CapacityOutcome::NotLifted, C_COMMAND),
            (CapacityOutcome::Lost, C_DESIRED),
        ] {
            chart
                .draw_series(
                    panel
                        .points
                        .iter()
                        .filter(|p| p.outcome == outcome)
                        .map(|p| Circle::new((p.mu, p.mass_kg), radius, color.filled())),
                )
                .map_err(draw_err(path))?;
        }
        let ring = px(12.0) as i32;
        chart
            .draw_series(
                panel
                    .points
                    .iter()
                    .filter(|p| p.holdable && p.outcome != CapacityOutcome::Held)
                    .map(|p| Circle::new((p.mu, p.mass_kg), ring, BLACK.stroke_width(2))),
            )
            .map_err(draw_err(path))?;
    }
    root.present().map_err(draw_err(path))?;
    Ok(())
}

/// A legend entry's mark in [`draw_capacity_legend`].
enum LegendMark {
    Line(RGBColor, bool),
    Dot(RGBColor),
    Ring,
}

/// One row of legend entries across `area` (the capacity map's, above its panels).
fn draw_capacity_legend(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    file: &Path,
    scale: f64,
    entries: &[(LegendMark, &str)],
) -> Result<()> {
    let px = |v: f64| (v * scale).round().max(8.0) as i32;
    let font = (FONT, px(17.0) as u32).into_font();
    let (w, h) = area.dim_in_pixel();
    let slot = w as i32 / entries.len().max(1) as i32;
    let y = h as i32 / 2;
    for (i, (mark, label)) in entries.iter().enumerate() {
        let x = slot * i as i32 + px(20.0);
        match mark {
            LegendMark::Line(c, dashed) => {
                let style = c.stroke_width(2);
                if *dashed {
                    area.draw(&PathElement::new(vec![(x, y), (x + px(10.0), y)], style))
                        .map_err(draw_err(file))?;
                    area.draw(&PathElement::new(
                        vec![(x + px(18.0), y), (x + px(30.0), y)],
                        style,
                    ))
                    .map_err(draw_err(file))?;
                } else {
                    area.draw(&PathElement::new(vec![(x, y), (x + px(30.0), y)], style))
                        .map_err(draw_err(file))?;
                }
            }
            LegendMark::Dot(c) => area
                .draw(&Circle::new((x + px(15.0), y), px(9.0), c.filled()))
                .map_err(draw_err(file))?,
            LegendMark::Ring => area
                .draw(&Circle::new(
                    (x + px(15.0), y),
                    px(13.0),
                    BLACK.stroke_width(2),
                ))
                .map_err(draw_err(file))?,
        }
        area.draw(&Text::new(
            label.to_string(),
            (x + px(38.0), y - px(10.0)),
            font.clone(),
        ))
        .map_err(draw_err(file))?;
    }
    Ok(())
}

/// A parsed `clampd-plot` command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlotArgs {
    /// The telemetry file, or the parts of one rotated recording in order (may be empty).
    pub telemetry: Vec<PathBuf>,
    /// Run reports (`*.json`).
    pub reports: Vec<PathBuf>,
    /// Output directory.
    pub out: PathBuf,
    /// Figure size.
    pub options: PlotOptions,
}

impl PlotArgs {
    /// Parses the arguments after the program name (`clampd::cli::plot::PlotCli`, as
    /// `clampd-plot` does). Files ending in `.json` are run reports, the other positional
    /// arguments are telemetry files (the parts of one recording, in order).
    pub fn parse<I: IntoIterator<Item = String>>(args: I) -> Result<Self> {
        use clap::Parser;
        crate::cli::plot::PlotCli::try_parse_from(
            std::iter::once("clampd-plot".to_owned()).chain(args),
        )
        .map_err(|e| PlotError::Usage(e.to_string()))
        .and_then(|cli| match cli.out {
            Some(_) => Ok(cli.plot_args()),
            // Only --completions or --man (exclusive) parse without --out: the binary's.
            None => Err(PlotError::Usage(
                "--completions and --man are for the clampd-plot binary".into(),
            )),
        })
    }
}

/// Runs a parsed command: the run's figures, then `comparison.png` if reports were given.
pub fn run(args: &PlotArgs) -> Result<PlotReport> {
    register_fonts()?;
    let mut report = if args.telemetry.is_empty() {
        create_dir(&args.out)?;
        PlotReport::default()
    } else {
        plot_parts(&args.telemetry, &args.out, &args.options)?
    };
    if !args.reports.is_empty() {
        let reports = args
            .reports
            .iter()
            .map(|p| read_report(p))
            .collect::<Result<Vec<_>>>()?;
        let path = args.out.join(Figure::Comparison.file_name());
        plot_comparison(&reports, &path, &args.options)?;
        report.written.push(path);
    }
    Ok(report)
}
