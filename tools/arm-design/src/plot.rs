//! `ndo_response.png`: the estimation frequency response |f̂/f| (dB) and its phase per channel
//! over a logarithmic ω axis, the loop solid and the NDO alone dashed, each channel's −3 dB
//! bandwidth marked by a vertical line. Same font and colours as the run figures of
//! `arm-report` (its [`arm_report::plots::ensure_font`] loads the font).

use std::path::Path;

use arm_control::tuning::{ChannelResponse, FrequencyResponse};
use arm_report::plots::{ensure_font, PlotError};
use plotters::prelude::*;

/// The colours of `arm-report`'s figures, then a few more for longer arms.
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(230, 110, 0),
    RGBColor(30, 150, 30),
    RGBColor(200, 30, 30),
    RGBColor(140, 80, 190),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

const FONT: &str = "sans-serif";

/// Which curve of a panel.
#[derive(Clone, Copy)]
enum Quantity {
    MagnitudeDb,
    PhaseDeg,
}

fn values(ch: &ChannelResponse, q: Quantity) -> Vec<f64> {
    match q {
        Quantity::MagnitudeDb => ch.magnitude.iter().map(|m| 20.0 * m.log10()).collect(),
        Quantity::PhaseDeg => ch.phase_deg.clone(),
    }
}

/// y range of a panel over every curve shown (non-finite values left out), padded.
fn y_range(curves: &[Vec<f64>], q: Quantity) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in curves.iter().flatten().filter(|v| v.is_finite()) {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    if lo > hi {
        return (-1.0, 1.0);
    }
    if let Quantity::MagnitudeDb = q {
        // Below −60 dB the curves only show the roll-off; keep the interesting part visible.
        lo = lo.max(hi - 80.0);
    }
    let pad = 0.05 * (hi - lo).max(1.0);
    (lo - pad, hi + pad)
}

fn draw_err(path: &Path, e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw {
        path: path.to_path_buf(),
        msg: e.to_string(),
    }
}

type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<
        plotters::coord::combinators::LogCoord<f64>,
        plotters::coord::types::RangedCoordf64,
    >,
>;

/// One panel: every channel of the loop (solid) and of the NDO alone (dashed).
fn draw_panel(
    chart: &mut Chart<'_, '_>,
    path: &Path,
    loop_r: Option<&FrequencyResponse>,
    alone: &FrequencyResponse,
    q: Quantity,
    (y0, y1): (f64, f64),
) -> Result<(), PlotError> {
    for (i, ch) in alone.channels.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let pts = |r: &FrequencyResponse, ch: &ChannelResponse| {
            r.omega_rad_s
                .iter()
                .zip(values(ch, q))
                .filter(|(_, v)| v.is_finite())
                .map(|(w, v)| (*w, v.clamp(y0, y1)))
                .collect::<Vec<_>>()
        };
        if let Some(lr) = loop_r {
            let lc = &lr.channels[i];
            let bw = lc
                .bandwidth_rad_s
                .map_or("> Nyquist".to_owned(), |b| format!("{b:.3} rad/s"));
            chart
                .draw_series(LineSeries::new(pts(lr, lc), color.stroke_width(2)))
                .map_err(|e| draw_err(path, e))?
                .label(format!("{}: loop, bandwidth {bw}", lc.channel))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(2))
                });
            if let Some(b) = lc.bandwidth_rad_s {
                chart
                    .draw_series(DashedLineSeries::new(
                        [(b, y0), (b, y1)],
                        4,
                        4,
                        color.stroke_width(1),
                    ))
                    .map_err(|e| draw_err(path, e))?;
            }
        }
        chart
            .draw_series(DashedLineSeries::new(
                pts(alone, ch),
                9,
                6,
                color.stroke_width(1),
            ))
            .map_err(|e| draw_err(path, e))?
            .label(format!("{}: NDO alone", ch.channel))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 8, y)], color.stroke_width(1))
            });
    }
    Ok(())
}

/// Writes the response figure to `path`: magnitude on top, phase below. `loop_r` is None when
/// the loop is unstable at the gain (then only the NDO alone is drawn).
pub fn plot_response(
    path: &Path,
    loop_r: Option<&FrequencyResponse>,
    alone: &FrequencyResponse,
    title: &str,
) -> Result<(), PlotError> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (1300, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
    let title_font = FontDesc::new(FontFamily::SansSerif, 24.0, FontStyle::Bold);
    let body = root
        .titled(title, title_font)
        .map_err(|e| draw_err(path, e))?;
    let areas = body.split_evenly((2, 1));
    let (w0, w1) = match (alone.omega_rad_s.first(), alone.omega_rad_s.last()) {
        (Some(a), Some(b)) if a < b => (*a, *b),
        _ => return Err(PlotError::BadRun("empty frequency grid".into())),
    };
    for (area, q) in areas
        .iter()
        .zip([Quantity::MagnitudeDb, Quantity::PhaseDeg])
    {
        let mut curves: Vec<Vec<f64>> = alone.channels.iter().map(|c| values(c, q)).collect();
        if let Some(lr) = loop_r {
            curves.extend(lr.channels.iter().map(|c| values(c, q)));
        }
        let yr = y_range(&curves, q);
        let (caption, y_desc) = match q {
            Quantity::MagnitudeDb => (
                "|f̂/f| (dashed verticals: -3 dB bandwidth of the loop)",
                "|f̂/f| [dB]",
            ),
            Quantity::PhaseDeg => ("phase of f̂/f", "phase [deg]"),
        };
        let mut chart = ChartBuilder::on(area)
            .caption(caption, (FONT, 20))
            .margin(10)
            .margin_right(25)
            .x_label_area_size(48)
            .y_label_area_size(80)
            .build_cartesian_2d((w0..w1).log_scale(), yr.0..yr.1)
            .map_err(|e| draw_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("ω [rad/s]")
            .y_desc(y_desc)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(205, 205, 205))
            .draw()
            .map_err(|e| draw_err(path, e))?;
        draw_panel(&mut chart, path, loop_r, alone, q, yr)?;
        if let Quantity::PhaseDeg = q {
            continue;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(150, 150, 150))
            .label_font((FONT, 14))
            .draw()
            .map_err(|e| draw_err(path, e))?;
    }
    root.present().map_err(|e| draw_err(path, e))?;
    Ok(())
}
