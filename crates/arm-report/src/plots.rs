//! PNG figures reproducing Fig. 4-15 of the paper from one run with NDO compensation and/or
//! one without.
//!
//! Text is drawn with a TrueType font loaded at run time (plotters' `ab_glyph` backend has
//! no system font lookup): `$ARM_REPORT_FONT` if set, else DejaVu Sans, else any `.ttf`
//! under `/usr/share/fonts` or `/usr/local/share/fonts`. `scripts/setup.sh` installs
//! `fonts-dejavu-core`.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use arm_control::record::{CycleRecord, RunRecord};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};

use arm_schema::Fault;

use crate::summary::{safe_stop_time_s, SafeStop};

/// Largest number of points drawn per series (min/max decimation above it).
pub const MAX_POINTS_PER_SERIES: usize = 4000;
/// Largest number of subplots in one figure; further channels are left out (and the title
/// says so).
pub const MAX_SUBPLOTS: usize = 16;

/// Why plotting failed.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No usable TrueType font on this machine.
    #[error("no usable TrueType font for the plots ({0}); run scripts/setup.sh as root to install fonts-dejavu-core, or set ARM_REPORT_FONT to a .ttf file")]
    NoFont(String),
    /// Neither run was given.
    #[error("plot_runs needs at least one run")]
    NoRuns,
    /// The two runs have different numbers of links.
    #[error("runs disagree on the number of links: {on} (NDO on) vs {off} (NDO off)")]
    LinkMismatch {
        /// n of the NDO-on run.
        on: usize,
        /// n of the NDO-off run.
        off: usize,
    },
    /// A run has no records or an unsupported n.
    #[error("run cannot be plotted: {0}")]
    BadRun(String),
    /// The output directory could not be created.
    #[error("cannot create {path}: {source}")]
    Io {
        /// Directory.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// plotters failed while drawing or encoding.
    #[error("drawing {path} failed: {msg}")]
    Draw {
        /// File being drawn.
        path: PathBuf,
        /// plotters' message.
        msg: String,
    },
}

const FONT_FAMILY: &str = "sans-serif";
const FONT_DIRS: [&str; 2] = ["/usr/share/fonts", "/usr/local/share/fonts"];
const DEJAVU: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

fn collect_ttf(dir: &Path, out: &mut Vec<PathBuf>, depth: usize) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() && depth < 6 {
            collect_ttf(&p, out, depth + 1);
        } else if p.extension().is_some_and(|x| x.eq_ignore_ascii_case("ttf")) {
            out.push(p);
        }
    }
}

/// Candidate regular fonts, best first.
fn font_candidates() -> Vec<PathBuf> {
    let mut c: Vec<PathBuf> = Vec::new();
    if let Some(p) = std::env::var_os("ARM_REPORT_FONT") {
        c.push(PathBuf::from(p));
    }
    c.extend(DEJAVU.iter().map(PathBuf::from));
    let mut found = Vec::new();
    for d in FONT_DIRS {
        collect_ttf(Path::new(d), &mut found, 0);
    }
    // Deterministic order; plain sans faces before bold/italic/other faces.
    let rank = |p: &PathBuf| {
        let name = p
            .file_name()
            .map(|s| s.to_string_lossy().to_lowercase())
            .unwrap_or_default();
        let styled = ["bold", "italic", "oblique", "light", "mono", "math"]
            .iter()
            .any(|s| name.contains(s));
        (styled, !name.contains("sans"), p.clone())
    };
    found.sort_by_key(rank);
    c.extend(found);
    c
}

fn load_font(path: &Path) -> Option<&'static [u8]> {
    let bytes = std::fs::read(path).ok()?;
    // Fonts are registered once per process and live as long as it: leaking is intended.
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    register_font(FONT_FAMILY, FontStyle::Normal, bytes)
        .ok()
        .map(|_| bytes)
}

fn init_font() -> Result<PathBuf, String> {
    let candidates = font_candidates();
    for p in &candidates {
        if load_font(p).is_some() {
            // Bold face for titles, if one sits next to the regular one.
            if let Some(bold) = bold_sibling(p) {
                if let Ok(b) = std::fs::read(&bold) {
                    let b: &'static [u8] = Box::leak(b.into_boxed_slice());
                    let _ = register_font(FONT_FAMILY, FontStyle::Bold, b);
                }
            }
            return Ok(p.clone());
        }
    }
    Err(format!(
        "tried $ARM_REPORT_FONT, {} and every .ttf under {}",
        DEJAVU.join(", "),
        FONT_DIRS.join(", ")
    ))
}

fn bold_sibling(p: &Path) -> Option<PathBuf> {
    let stem = p.file_stem()?.to_str()?;
    let b = p.with_file_name(format!("{stem}-Bold.ttf"));
    b.exists().then_some(b)
}

/// Loads and registers the plot font once per process; returns the font file used.
pub fn ensure_font() -> Result<&'static Path, PlotError> {
    static FONT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match FONT.get_or_init(init_font) {
        Ok(p) => Ok(p.as_path()),
        Err(e) => Err(PlotError::NoFont(e.clone())),
    }
}

/// `(t, value)` points of one channel, min/max-decimated to at most `max_points`, non-finite
/// values dropped.
pub fn decimate(
    records: &[CycleRecord],
    value: impl Fn(&CycleRecord) -> f64,
    max_points: usize,
) -> Vec<(f64, f64)> {
    let finite = |r: &CycleRecord| {
        let v = value(r);
        (r.t.is_finite() && v.is_finite()).then_some((r.t, v))
    };
    if records.len() <= max_points.max(2) {
        return records.iter().filter_map(finite).collect();
    }
    // Each bucket contributes its minimum and its maximum, in time order.
    let buckets = (max_points / 2).max(1);
    let size = records.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets);
    for chunk in records.chunks(size) {
        let mut lo: Option<(usize, f64)> = None;
        let mut hi: Option<(usize, f64)> = None;
        for (i, r) in chunk.iter().enumerate() {
            let Some((_, v)) = finite(r) else { continue };
            if lo.is_none_or(|(_, l)| v < l) {
                lo = Some((i, v));
            }
            if hi.is_none_or(|(_, h)| v > h) {
                hi = Some((i, v));
            }
        }
        if let (Some((il, vl)), Some((ih, vh))) = (lo, hi) {
            let (a, b) = if il <= ih {
                ((il, vl), (ih, vh))
            } else {
                ((ih, vh), (il, vl))
            };
            out.push((chunk[a.0].t, a.1));
            if b.0 != a.0 {
                out.push((chunk[b.0].t, b.1));
            }
        }
    }
    out
}

/// Where a run entered its safe state, to mark in its time plots: the samples after it show
/// the safe action (zero torque or hold), not the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct SafeStopMark {
    /// Time of the safe stop from the start of the run \[s\].
    pub t_s: f64,
    /// The fault the driver named (drawn as its JSON spelling, e.g. `stale_command`).
    pub fault: Fault,
}

impl SafeStopMark {
    /// The mark of `stop` in `run`: at the time of the record of the stop's cycle, or
    /// cycle / rate if that record is missing.
    pub fn new(run: &RunRecord, stop: &SafeStop) -> Self {
        let t_s = run
            .records
            .iter()
            .find(|r| r.seq == stop.cycle)
            .map_or_else(|| safe_stop_time_s(stop, run.rate_hz), |r| r.t);
        Self {
            t_s,
            fault: stop.fault,
        }
    }
}

/// Safe stops of the run with NDO compensation and of the one without (`None`: that run did
/// not stop, or is not plotted).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SafeStops {
    /// The NDO-on run's stop.
    pub on: Option<SafeStopMark>,
    /// The NDO-off run's stop.
    pub off: Option<SafeStopMark>,
}

/// A vertical line with a label.
struct VLine {
    t: f64,
    label: String,
}

/// The safe-stop lines of a figure showing the runs marked `true` in `(on, off)`, and the
/// title's suffix. Lines name their run only when the figure shows both.
fn stop_lines(stops: &SafeStops, shows: (bool, bool)) -> (Vec<VLine>, String) {
    let both = shows.0 && shows.1;
    let mut lines = Vec::new();
    for (stop, shown, which) in [
        (&stops.on, shows.0, "NDO on"),
        (&stops.off, shows.1, "NDO off"),
    ] {
        if let (Some(m), true) = (stop, shown) {
            let label = if both {
                format!("safe stop: {} ({which})", m.fault)
            } else {
                format!("safe stop: {}", m.fault)
            };
            lines.push(VLine { t: m.t_s, label });
        }
    }
    let suffix = match lines.len() {
        0 => String::new(),
        1 if both => {
            let which = if stops.on.is_some() {
                "NDO on"
            } else {
                "NDO off"
            };
            format!(" ({which} run ended in safe state)")
        }
        _ => " (ended in safe state)".to_owned(),
    };
    (lines, suffix)
}

/// One curve.
struct Series {
    label: String,
    color: RGBColor,
    dashed: bool,
    points: Vec<(f64, f64)>,
}

/// One subplot.
struct Panel {
    caption: String,
    y_desc: String,
    series: Vec<Series>,
}

const BLUE_: RGBColor = RGBColor(31, 119, 180);
const ORANGE_: RGBColor = RGBColor(230, 110, 0);
const GREEN_: RGBColor = RGBColor(30, 150, 30);
const RED_: RGBColor = RGBColor(200, 30, 30);
const PURPLE_: RGBColor = RGBColor(140, 80, 190);

fn series(
    label: impl Into<String>,
    color: RGBColor,
    dashed: bool,
    run: &RunRecord,
    value: impl Fn(&CycleRecord) -> f64,
) -> Series {
    Series {
        label: label.into(),
        color,
        dashed,
        points: decimate(&run.records, value, MAX_POINTS_PER_SERIES),
    }
}

fn bounds(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let pts = || panel.series.iter().flat_map(|s| s.points.iter());
    let fold = |f: fn(&(f64, f64)) -> f64| {
        pts()
            .map(f)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            })
    };
    let (mut x0, mut x1) = fold(|p| p.0);
    let (mut y0, mut y1) = fold(|p| p.1);
    if x0 > x1 {
        (x0, x1) = (0.0, 1.0);
    } else if x0 == x1 {
        x1 = x0 + 1.0;
    }
    if y0 > y1 {
        (y0, y1) = (-1.0, 1.0);
    } else {
        let span = y1 - y0;
        let pad = if span > 1e-12 * y0.abs().max(y1.abs()) && span > 0.0 {
            0.06 * span
        } else {
            0.1 * y0.abs().max(1e-3)
        };
        y0 -= pad;
        y1 += pad;
    }
    ((x0, x1), (y0, y1))
}

/// Legend box size as a fraction of the plot area (`plot_px`), for label font 15 (about 8 px
/// a character) and 19 px a row.
fn legend_fractions(panel: &Panel, (w, h): (u32, u32)) -> (f64, f64) {
    let chars = panel
        .series
        .iter()
        .map(|s| s.label.chars().count())
        .max()
        .unwrap_or(0);
    let fx = (60.0 + 8.0 * chars as f64) / f64::from(w.max(1));
    let fy = (20.0 + 19.0 * panel.series.len() as f64) / f64::from(h.max(1));
    (fx, fy)
}

type Range2 = ((f64, f64), (f64, f64));

/// The plot corner whose legend box would hide the fewest points (upper right on ties), and
/// how many it hides.
fn legend_corner(
    panel: &Panel,
    ((x0, x1), (y0, y1)): Range2,
    (fx, fy): (f64, f64),
) -> (SeriesLabelPosition, usize) {
    let corners = [
        (SeriesLabelPosition::UpperRight, true, true),
        (SeriesLabelPosition::UpperLeft, false, true),
        (SeriesLabelPosition::LowerRight, true, false),
        (SeriesLabelPosition::LowerLeft, false, false),
    ];
    let hidden = |right: bool, upper: bool| {
        let pts = panel.series.iter().flat_map(|s| s.points.iter());
        pts.filter(|(x, y)| {
            let nx = (x - x0) / (x1 - x0);
            let ny = (y - y0) / (y1 - y0);
            let in_x = if right { nx > 1.0 - fx } else { nx < fx };
            let in_y = if upper { ny > 1.0 - fy } else { ny < fy };
            in_x && in_y
        })
        .count()
    };
    let mut best = (SeriesLabelPosition::UpperRight, usize::MAX);
    for (pos, right, upper) in corners {
        let c = hidden(right, upper);
        if c < best.1 {
            best = (pos, c);
        }
    }
    best
}

/// Axis ranges and legend position: if the legend would hide data in every corner and is
/// small enough, the y range grows at the top to make room for it.
fn ranges_and_legend(panel: &Panel, plot_px: (u32, u32)) -> (Range2, SeriesLabelPosition) {
    let (xr, (y0, y1)) = bounds(panel);
    let (fx, fy) = legend_fractions(panel, plot_px);
    let (corner, hidden) = legend_corner(panel, (xr, (y0, y1)), (fx, fy));
    if hidden > 0 && fy <= 0.3 {
        let top = y1 + (y1 - y0) * fy / (1.0 - fy);
        ((xr, (y0, top)), SeriesLabelPosition::UpperRight)
    } else {
        ((xr, (y0, y1)), corner)
    }
}

/// Grid (rows, columns) and image size for `k` panels.
fn layout(k: usize) -> ((usize, usize), (u32, u32)) {
    let cols = match k {
        0..=3 => 1,
        4..=8 => 2,
        _ => 4,
    };
    let rows = k.div_ceil(cols).max(1);
    let width = match cols {
        1 => 1000,
        2 => 1300,
        _ => 1800,
    };
    let height = (60 + rows as u32 * 300).max(600);
    ((rows, cols), (width, height))
}

const X_LABEL_PX: u32 = 48;
const Y_LABEL_PX: u32 = 80;

fn draw_figure(
    path: &Path,
    title: &str,
    panels: &[Panel],
    stops: &[VLine],
) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.to_path_buf(),
        msg: e.to_string(),
    };
    let ((rows, cols), size) = layout(panels.len());
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let title_font = title_font(&root, title, size.0);
    let body = root.titled(title, title_font).map_err(|e| err(&e))?;
    let areas = body.split_evenly((rows, cols));
    for (panel, area) in panels.iter().zip(&areas) {
        draw_panel(path, area, panel, stops, cols)?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// The bold title font, shrunk until `title` fits in `width` pixels: a title with a
/// safe-stop note can outgrow the image.
fn title_font(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    width: u32,
) -> FontDesc<'static> {
    // (`FontDesc::style` keeps the old face in plotters 0.3.7: build the bold one directly.)
    let mut title_size = 26.0;
    while title_size > 12.0 {
        let f = FontDesc::new(FontFamily::SansSerif, title_size, FontStyle::Bold);
        match root.estimate_text_size(title, &TextStyle::from(f)) {
            Ok((w, _)) if w + 20 > width => title_size -= 1.0,
            _ => break,
        }
    }
    FontDesc::new(FontFamily::SansSerif, title_size, FontStyle::Bold)
}

/// One panel of a figure in `area`: its series, the safe-stop lines `stops` and the legend.
fn draw_panel(
    path: &Path,
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    panel: &Panel,
    stops: &[VLine],
    cols: usize,
) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.to_path_buf(),
        msg: e.to_string(),
    };

    let (aw, ah) = area.dim_in_pixel();
    let plot_px = (
        aw.saturating_sub(Y_LABEL_PX + 35),
        ah.saturating_sub(X_LABEL_PX + 50),
    );
    let (((mut x0, mut x1), (y0, y1)), corner) = ranges_and_legend(panel, plot_px);
    for l in stops.iter().filter(|l| l.t.is_finite()) {
        x0 = x0.min(l.t);
        x1 = x1.max(l.t);
    }
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.caption, (FONT_FAMILY, 20))
        .margin(10)
        .margin_right(25)
        .x_label_area_size(X_LABEL_PX)
        .y_label_area_size(Y_LABEL_PX)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(panel.y_desc.as_str())
        .label_style((FONT_FAMILY, 15))
        .axis_desc_style((FONT_FAMILY, 17))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .x_labels(if cols > 2 { 6 } else { 10 })
        .y_labels(7)
        .draw()
        .map_err(|e| err(&e))?;
    for s in &panel.series {
        let style = s.color.stroke_width(2);
        let color = s.color;
        let anno = if s.dashed {
            chart
                .draw_series(DashedLineSeries::new(s.points.iter().copied(), 9, 6, style))
                .map_err(|e| err(&e))?
        } else {
            chart
                .draw_series(LineSeries::new(s.points.iter().copied(), style))
                .map_err(|e| err(&e))?
        };
        let dashed = s.dashed;
        anno.label(s.label.as_str()).legend(move |(x, y)| {
            let st = color.stroke_width(2);
            if dashed {
                PathElement::new(vec![(x, y), (x + 8, y)], st)
            } else {
                PathElement::new(vec![(x, y), (x + 22, y)], st)
            }
        });
    }
    for l in stops {
        let line = [(l.t, y0), (l.t, y1)];
        chart
            .draw_series(LineSeries::new(line, BLACK.stroke_width(2)))
            .map_err(|e| err(&e))?;
        // Label beside the line's top, on the side with room for it.
        let right_half = l.t > x0 + 0.5 * (x1 - x0);
        let (anchor, text) = if right_half {
            (HPos::Right, format!("{} ", l.label))
        } else {
            (HPos::Left, format!(" {}", l.label))
        };
        let style = TextStyle::from((FONT_FAMILY, 15).into_font())
            .color(&BLACK)
            .pos(Pos::new(anchor, VPos::Top));
        let at = (l.t, y1 - 0.02 * (y1 - y0));
        chart
            .draw_series(std::iter::once(Text::new(text, at, style)))
            .map_err(|e| err(&e))?;
    }
    chart
        .configure_series_labels()
        .position(corner)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(150, 150, 150))
        .label_font((FONT_FAMILY, 15))
        .draw()
        .map_err(|e| err(&e))?;
    Ok(())
}

/// Paper figure number of channel `i` (0-based) in a figure family, only for n = 2.
fn fig_no(n: usize, first: usize, i: usize) -> String {
    if n == 2 && first > 0 {
        format!("Fig. {}: ", first + i)
    } else {
        String::new()
    }
}

fn capped_title(title: String, shown: usize, total: usize) -> String {
    if shown < total {
        format!("{title} (first {shown} of {total} channels)")
    } else {
        title
    }
}

fn check_run(run: &RunRecord, what: &str) -> Result<(), PlotError> {
    if run.n == 0 || run.n > shared_types::MAX_LINKS {
        return Err(PlotError::BadRun(format!("{what}: n = {}", run.n)));
    }
    if run.records.is_empty() {
        return Err(PlotError::BadRun(format!("{what}: no records")));
    }
    Ok(())
}

/// Writes the paper's figures for a run with NDO compensation (`on`) and/or without (`off`)
/// into `out_dir` (created if missing) and returns the files written:
///
/// * `fig04-07_disturbance_link<i>.png`, `fig04-07_disturbance_motor<i>.png`: applied vs
///   NDO-estimated disturbance per channel (Fig. 4-7), from `on` (else `off`: the NDO
///   estimates either way);
/// * `fig08-09_link_angles.png`: q_L,i with NDO solid, without dashed (Fig. 8-9);
/// * `fig10-13_velocities.png`: true vs estimated link and motor speeds (Fig. 10-13);
/// * `fig14-15_torques.png`: u_i with vs without NDO (Fig. 14-15);
/// * with a motion reference (`RunRecord::reference`): `tracking.png`, q_d against q_L per
///   link, and `tracking_error.png`, q_L − q_d per link, with NDO solid, without dashed.
///
/// Figures with one subplot per channel show at most [`MAX_SUBPLOTS`] channels.
pub fn plot_runs(
    out_dir: &Path,
    on: Option<&RunRecord>,
    off: Option<&RunRecord>,
) -> Result<Vec<PathBuf>, PlotError> {
    plot_runs_marked(out_dir, on, off, &SafeStops::default())
}

/// [`plot_runs`], with each run's safe stop (if any) marked in every figure showing that run:
/// a vertical line at the stop, labelled "safe stop: <fault>", and "(ended in safe state)" in
/// the title.
pub fn plot_runs_marked(
    out_dir: &Path,
    on: Option<&RunRecord>,
    off: Option<&RunRecord>,
    stops: &SafeStops,
) -> Result<Vec<PathBuf>, PlotError> {
    if let Some(r) = on {
        check_run(r, "NDO-on run")?;
    }
    if let Some(r) = off {
        check_run(r, "NDO-off run")?;
    }
    let primary = on.or(off).ok_or(PlotError::NoRuns)?;
    if let (Some(a), Some(b)) = (on, off) {
        if a.n != b.n {
            return Err(PlotError::LinkMismatch { on: a.n, off: b.n });
        }
    }
    ensure_font()?;
    std::fs::create_dir_all(out_dir).map_err(|source| PlotError::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let figs = Figures {
        out_dir,
        on,
        off,
        n: primary.n,
        stops: stop_lines(stops, (on.is_some(), off.is_some())),
    };
    // Fig. 4-7 show the primary run only; the others every run given.
    let mut written =
        figs.disturbances(primary, stop_lines(stops, (on.is_some(), on.is_none())))?;
    written.push(figs.on_off(
        "fig08-09_link_angles.png",
        "Fig. 8-9: link angles, with NDO (solid) and without NDO (dashed)",
        (8, "angular position of link", "q_L", "rad"),
        |c, i| c.q_l[i],
    )?);
    written.push(figs.velocities()?);
    written.push(figs.on_off(
        "fig14-15_torques.png",
        "Fig. 14-15: control torques, with NDO (solid) and without NDO (dashed)",
        (14, "control input of motor", "u_", "N m"),
        |c, i| c.u[i],
    )?);
    if primary.reference {
        written.push(figs.tracking()?);
        written.push(figs.on_off(
            "tracking_error.png",
            "Tracking error q_L - q_d, with NDO (solid) and without NDO (dashed)",
            (0, "tracking error of link", "e_", "rad"),
            |c, i| c.q_l[i] - c.qd[i],
        )?);
    }
    Ok(written)
}

/// What every figure of one [`plot_runs_marked`] call shares.
struct Figures<'a> {
    out_dir: &'a Path,
    on: Option<&'a RunRecord>,
    off: Option<&'a RunRecord>,
    /// Links.
    n: usize,
    /// The safe-stop lines of a figure of every run given, and its title's suffix.
    stops: (Vec<VLine>, String),
}

impl Figures<'_> {
    /// Fig. 4-7, one file per channel: applied vs NDO-estimated disturbance of `primary`,
    /// with its safe-stop lines `stops`.
    fn disturbances(
        &self,
        primary: &RunRecord,
        (stops, suffix): (Vec<VLine>, String),
    ) -> Result<Vec<PathBuf>, PlotError> {
        let tag = if self.on.is_some() {
            "with NDO compensation"
        } else {
            "NDO estimating, compensation off"
        };
        let mut written = Vec::new();
        for motor in [false, true] {
            for i in 0..self.n {
                let (kind, first) = if motor { ("motor", 6) } else { ("link", 4) };
                let path = self
                    .out_dir
                    .join(format!("fig04-07_disturbance_{kind}{}.png", i + 1));
                let sym = if motor { "a" } else { "L" };
                let applied = series(
                    format!("applied f_{sym}{}", i + 1),
                    BLUE_,
                    false,
                    primary,
                    |r| if motor { r.f_a[i] } else { r.f_l[i] },
                );
                let estimated = series(
                    format!("estimated fhat_{sym}{} (NDO)", i + 1),
                    RED_,
                    true,
                    primary,
                    |r| if motor { r.fhat_a[i] } else { r.fhat_l[i] },
                );
                let title = format!(
                    "{}Applied and estimated disturbance on {kind} {}{suffix}",
                    fig_no(self.n, first, i),
                    i + 1
                );
                let panel = Panel {
                    caption: tag.to_string(),
                    y_desc: format!("f_{sym}{} [N m]", i + 1),
                    series: vec![applied, estimated],
                };
                draw_figure(&path, &title, &[panel], &stops)?;
                written.push(path);
            }
        }
        Ok(written)
    }

    /// A figure `file` of one per-link quantity `value(record, i)`, a subplot per link, the
    /// run with NDO solid and the one without dashed. `(first, caption, symbol, unit)`: the
    /// paper's figure number of link 1, the subplot caption before the link number, the
    /// y axis symbol before the link number, its unit.
    fn on_off(
        &self,
        file: &str,
        title: &str,
        (first, caption, symbol, unit): (usize, &str, &str, &str),
        value: impl Fn(&CycleRecord, usize) -> f64 + Copy,
    ) -> Result<PathBuf, PlotError> {
        let path = self.out_dir.join(file);
        let shown = self.n.min(MAX_SUBPLOTS);
        let panels: Vec<Panel> = (0..shown)
            .map(|i| {
                let mut s = Vec::new();
                if let Some(r) = self.on {
                    s.push(series("with NDO", BLUE_, false, r, |c| value(c, i)));
                }
                if let Some(r) = self.off {
                    s.push(series("without NDO", ORANGE_, true, r, |c| value(c, i)));
                }
                Panel {
                    caption: format!("{}{caption} {}", fig_no(self.n, first, i), i + 1),
                    y_desc: format!("{symbol}{} [{unit}]", i + 1),
                    series: s,
                }
            })
            .collect();
        let (stops, suffix) = &self.stops;
        let title = capped_title(format!("{title}{suffix}"), shown, self.n);
        draw_figure(&path, &title, &panels, stops)?;
        Ok(path)
    }

    /// The reference q_d against the link angle q_L, a subplot per link.
    fn tracking(&self) -> Result<PathBuf, PlotError> {
        let path = self.out_dir.join("tracking.png");
        let shown = self.n.min(MAX_SUBPLOTS);
        let reference = self.on.or(self.off);
        let panels: Vec<Panel> = (0..shown)
            .map(|i| {
                let mut s = Vec::new();
                if let Some(r) = reference {
                    s.push(series("reference q_d", GREEN_, true, r, |c| c.qd[i]));
                }
                if let Some(r) = self.on {
                    s.push(series("with NDO", BLUE_, false, r, |c| c.q_l[i]));
                }
                if let Some(r) = self.off {
                    s.push(series("without NDO", ORANGE_, true, r, |c| c.q_l[i]));
                }
                Panel {
                    caption: format!("link {}", i + 1),
                    y_desc: format!("q_L{} [rad]", i + 1),
                    series: s,
                }
            })
            .collect();
        let (stops, suffix) = &self.stops;
        let title = capped_title(
            format!("Tracking: reference q_d and link angles q_L{suffix}"),
            shown,
            self.n,
        );
        draw_figure(&path, &title, &panels, stops)?;
        Ok(path)
    }

    /// Fig. 10-13: true and estimated speeds, links then motors.
    fn velocities(&self) -> Result<PathBuf, PlotError> {
        let n = self.n;
        let path = self.out_dir.join("fig10-13_velocities.png");
        let total = 2 * n;
        let shown = total.min(MAX_SUBPLOTS);
        let panels: Vec<Panel> = (0..shown)
            .map(|ch| {
                let motor = ch >= n;
                let i = if motor { ch - n } else { ch };
                let truth = move |c: &CycleRecord| if motor { c.dq_a[i] } else { c.dq_l[i] };
                let est = move |c: &CycleRecord| {
                    if motor {
                        c.dq_a_hat[i]
                    } else {
                        c.dq_l_hat[i]
                    }
                };
                let mut s = Vec::new();
                if let Some(r) = self.on {
                    s.push(series("true, with NDO", BLUE_, false, r, truth));
                    s.push(series("estimated, with NDO", GREEN_, true, r, est));
                }
                if let Some(r) = self.off {
                    s.push(series("true, without NDO", ORANGE_, false, r, truth));
                    s.push(series("estimated, without NDO", PURPLE_, true, r, est));
                }
                let (kind, sym, first) = if motor {
                    ("motor", "a", 12)
                } else {
                    ("link", "L", 10)
                };
                Panel {
                    caption: format!(
                        "{}angular velocity of {kind} {}",
                        fig_no(n, first, i),
                        i + 1
                    ),
                    y_desc: format!("dq_{sym}{} [rad/s]", i + 1),
                    series: s,
                }
            })
            .collect();
        let (stops, suffix) = &self.stops;
        let title = capped_title(
            format!(
                "Fig. 10-13: link and motor speeds, true (solid) and estimated (dashed){suffix}"
            ),
            shown,
            total,
        );
        draw_figure(&path, &title, &panels, stops)?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small closed-loop-looking run: decaying angles, sine/step disturbances.
    fn synthetic(n: usize, ndo: bool, len: usize) -> RunRecord {
        let rate = 200.0;
        let gain = if ndo { 0.05 } else { 0.4 };
        let records = (0..len)
            .map(|k| {
                let t = k as f64 / rate;
                let mut r = CycleRecord {
                    seq: k as u64,
                    t,
                    ..CycleRecord::default()
                };
                for i in 0..n {
                    let fi = i as f64 + 1.0;
                    r.f_l[i] = 10.0 * fi / n as f64 + 5.0 * (2.0 * t).sin();
                    r.f_a[i] = if (t / 2.0).floor() as i64 % 2 == 0 {
                        3.0
                    } else {
                        -3.0
                    };
                    r.fhat_l[i] = r.f_l[i] * (1.0 - (-10.0 * t).exp());
                    r.fhat_a[i] = r.f_a[i] * (1.0 - (-10.0 * t).exp());
                    r.q_l[i] = 1.5 * (-t / fi).exp() + gain * (2.0 * t).sin() / fi;
                    r.q_a[i] = r.q_l[i];
                    r.dq_l[i] = -1.5 / fi * (-t / fi).exp() + 2.0 * gain * (2.0 * t).cos() / fi;
                    r.dq_a[i] = r.dq_l[i] * 1.01;
                    r.dq_l_hat[i] = r.dq_l[i] + 0.05 * (-3.0 * t).exp();
                    r.dq_a_hat[i] = r.dq_a[i] - 0.05 * (-3.0 * t).exp();
                    r.u[i] = -40.0 * r.q_l[i] - 10.0 * r.dq_l[i];
                }
                r
            })
            .collect();
        RunRecord {
            n,
            rate_hz: rate,
            ndo,
            reference: false,
            records,
        }
    }

    fn check_png(p: &Path) {
        let bytes = std::fs::read(p).unwrap();
        assert!(
            bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
            "{} is no PNG",
            p.display()
        );
        assert!(
            bytes.len() > 10_000,
            "{} is only {} bytes",
            p.display(),
            bytes.len()
        );
    }

    #[test]
    fn writes_all_figures_for_two_links() {
        let dir = tempfile::tempdir().unwrap();
        let on = synthetic(2, true, 4000);
        let off = synthetic(2, false, 4000);
        let files = plot_runs(dir.path(), Some(&on), Some(&off)).unwrap();
        let names: Vec<String> = files
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "fig04-07_disturbance_link1.png",
                "fig04-07_disturbance_link2.png",
                "fig04-07_disturbance_motor1.png",
                "fig04-07_disturbance_motor2.png",
                "fig08-09_link_angles.png",
                "fig10-13_velocities.png",
                "fig14-15_torques.png",
            ]
        );
        for f in &files {
            check_png(f);
        }
        keep_for_inspection(&files, "");
    }

    /// With `ARM_REPORT_KEEP_PLOTS=<dir>`, copies the test's figures there to look at.
    fn keep_for_inspection(files: &[PathBuf], sub: &str) {
        if let Some(keep) = std::env::var_os("ARM_REPORT_KEEP_PLOTS") {
            let keep = PathBuf::from(keep).join(sub);
            std::fs::create_dir_all(&keep).unwrap();
            for f in files {
                std::fs::copy(f, keep.join(f.file_name().unwrap())).unwrap();
            }
        }
    }

    #[test]
    fn works_with_one_run_and_more_links() {
        let dir = tempfile::tempdir().unwrap();
        let off = synthetic(3, false, 300);
        let files = plot_runs(dir.path(), None, Some(&off)).unwrap();
        assert_eq!(files.len(), 2 * 3 + 3);
        for f in &files {
            check_png(f);
        }
        let on = synthetic(9, true, 100);
        let files = plot_runs(&dir.path().join("n9"), Some(&on), None).unwrap();
        assert_eq!(files.len(), 2 * 9 + 3);
        keep_for_inspection(&files, "n9");
    }

    fn stop_at(cycle: u64, fault: Fault) -> SafeStop {
        SafeStop {
            fault,
            cycle,
            last_good_cycle: cycle - 3,
            time_to_safe_ns: 2_100_000,
            host_stall_ns: 0,
            stale_ticks: 3,
            at_mono_ns: 0,
            detail: "test".into(),
        }
    }

    #[test]
    fn marks_safe_stops_in_every_figure_of_a_stopped_run() {
        let dir = tempfile::tempdir().unwrap();
        let on = synthetic(2, true, 4000);
        let off = synthetic(2, false, 4000);
        // Stopped at cycle 3000 of 4000 (t = 15 s at 200 Hz): the label sits left of the line.
        let mark = SafeStopMark::new(&off, &stop_at(3000, Fault::StaleCommand));
        assert_eq!(mark.t_s, 15.0);
        let stops = SafeStops {
            on: None,
            off: Some(mark.clone()),
        };
        let files = plot_runs_marked(dir.path(), Some(&on), Some(&off), &stops).unwrap();
        assert_eq!(files.len(), 7);
        for f in &files {
            check_png(f);
        }
        keep_for_inspection(&files, "safe_stop");
        // Only the stopped run: every figure, including Fig. 4-7, carries the line; the stop
        // early in the run puts the label right of it.
        let early = SafeStops {
            on: None,
            off: Some(SafeStopMark::new(
                &off,
                &stop_at(400, Fault::ControllerLost),
            )),
        };
        let files = plot_runs_marked(&dir.path().join("off"), None, Some(&off), &early).unwrap();
        assert_eq!(files.len(), 7);
        for f in &files {
            check_png(f);
        }
        // A stop at a cycle the run has no record of is placed at cycle / rate.
        let late = SafeStopMark::new(&off, &stop_at(5000, Fault::PositionLimit));
        assert_eq!(late.t_s, 25.0);
        let files = plot_runs_marked(
            &dir.path().join("late"),
            None,
            Some(&off),
            &SafeStops {
                on: None,
                off: Some(late),
            },
        )
        .unwrap();
        assert_eq!(files.len(), 7);
    }

    #[test]
    fn safe_stop_lines_and_titles() {
        let m = |fault: Fault| SafeStopMark { t_s: 9.634, fault };
        let stops = SafeStops {
            on: None,
            off: Some(m(Fault::StaleCommand)),
        };
        // A figure of both runs names the run that stopped.
        let (lines, suffix) = stop_lines(&stops, (true, true));
        assert_eq!(lines.len(), 1);
        assert_eq!(lines[0].label, "safe stop: stale_command (NDO off)");
        assert_eq!(lines[0].t, 9.634);
        assert_eq!(suffix, " (NDO off run ended in safe state)");
        // A figure of the stopped run alone.
        let (lines, suffix) = stop_lines(&stops, (false, true));
        assert_eq!(lines[0].label, "safe stop: stale_command");
        assert_eq!(suffix, " (ended in safe state)");
        // A figure of the other run only: nothing to mark.
        let (lines, suffix) = stop_lines(&stops, (true, false));
        assert!(lines.is_empty());
        assert_eq!(suffix, "");
        // Both stopped.
        let both = SafeStops {
            on: Some(m(Fault::ControllerLost)),
            off: Some(m(Fault::StaleCommand)),
        };
        let (lines, suffix) = stop_lines(&both, (true, true));
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0].label, "safe stop: controller_lost (NDO on)");
        assert_eq!(suffix, " (ended in safe state)");
    }

    #[test]
    fn rejects_bad_input() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            plot_runs(dir.path(), None, None),
            Err(PlotError::NoRuns)
        ));
        let a = synthetic(2, true, 10);
        let b = synthetic(3, false, 10);
        assert!(matches!(
            plot_runs(dir.path(), Some(&a), Some(&b)),
            Err(PlotError::LinkMismatch { on: 2, off: 3 })
        ));
    }

    #[test]
    fn decimation_keeps_extremes_and_limit() {
        let run = synthetic(1, true, 100_000);
        let sine = decimate(&run.records, |r| r.f_l[0], MAX_POINTS_PER_SERIES);
        assert!(sine.len() <= MAX_POINTS_PER_SERIES);
        assert!(sine.len() > MAX_POINTS_PER_SERIES * 9 / 10);
        assert!(sine.windows(2).all(|w| w[0].0 < w[1].0));
        // Square wave: flat buckets give one point, the extremes survive.
        let pts = decimate(&run.records, |r| r.f_a[0], MAX_POINTS_PER_SERIES);
        assert!(pts.len() <= MAX_POINTS_PER_SERIES);
        let max = pts.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        let min = pts.iter().map(|p| p.1).fold(f64::MAX, f64::min);
        assert_eq!((min, max), (-3.0, 3.0));
        let small = decimate(&run.records[..10], |r| r.t, 4000);
        assert_eq!(small.len(), 10);
    }
}
