//! PNG figures of runs, drawn with `plotters` into memory and encoded with `png`.
//!
//! The font is embedded (Ubuntu Light from `epaint_default_fonts`, registered with
//! plotters' `ab_glyph` backend), so figures render the same on a fresh machine with no
//! system fonts.
//!
//! The run figure is the paper's: angle, velocity, input and `sigma` against time on the
//! left, the phase portrait `(p - p_d, v)` with the switching line `sigma = 0` on the
//! right. The overlay figure draws the same for several runs, one colour each.

use crate::identify::PredictorError;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use std::sync::Once;

/// The data of one run to draw.
#[derive(Debug, Clone, Copy)]
pub struct RunSeries<'a> {
    /// Label in legends.
    pub label: &'a str,
    /// Tick times [s].
    pub t: &'a [f64],
    /// Angle [rad].
    pub p: &'a [f64],
    /// Set-point [rad].
    pub p_d: &'a [f64],
    /// Velocity [rad/s].
    pub v: &'a [f64],
    /// Command sent.
    pub u: &'a [f64],
    /// Switching function [rad].
    pub sigma: &'a [f64],
    /// H [s] (slope of the switching line).
    pub h: f64,
}

/// Figure width [px].
pub const WIDTH: u32 = 1200;
/// Figure height [px].
pub const HEIGHT: u32 = 860;

const FONT: &str = "sans-serif";

static FONTS: Once = Once::new();

fn init_fonts() {
    FONTS.call_once(|| {
        // The bytes are a valid font shipped with the crate; failing here would only
        // mean text is missing, which `draw` reports.
        let _ = register_font(FONT, FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT);
    });
}

/// Run colours.
pub const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

fn range(xs: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in xs.filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else {
        0.5 * lo.abs().max(1e-3)
    };
    (lo - pad, hi + pad)
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

fn err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// One time-series panel: several `(label, colour, t, y)` lines.
fn time_panel(
    area: &Area,
    title: &str,
    y_desc: &str,
    lines: &[Line<'_>],
    legend: bool,
) -> Result<(), String> {
    let (x0, x1) = range(lines.iter().flat_map(|l| l.2.iter().copied()));
    let (y0, y1) = range(lines.iter().flat_map(|l| l.3.iter().copied()));
    let mut chart = ChartBuilder::on(area)
        .margin(6)
        .caption(title, (FONT, 15))
        .x_label_area_size(34)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(y_desc)
        .label_style((FONT, 11))
        .axis_desc_style((FONT, 12))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    for (label, c, t, y) in lines {
        let c = *c;
        chart
            .draw_series(LineSeries::new(
                t.iter().zip(y.iter()).map(|(a, b)| (*a, *b)),
                c.stroke_width(1),
            ))
            .map_err(err)?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    if legend {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font((FONT, 11))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// The phase portrait of several runs with the switching line of the first.
fn phase_panel(area: &Area, runs: &[(RunSeries, RGBColor)]) -> Result<(), String> {
    let xs = || {
        runs.iter()
            .flat_map(|(r, _)| r.p.iter().zip(r.p_d).map(|(p, d)| p - d))
    };
    let (x0, x1) = range(xs().chain([0.0]));
    let (y0, y1) = range(
        runs.iter()
            .flat_map(|(r, _)| r.v.iter().copied())
            .chain([0.0]),
    );
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .caption("phase portrait, switching line sigma = 0", (FONT, 15))
        .x_label_area_size(30)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("p - p_d [rad]")
        .y_desc("v [rad/s]")
        .label_style((FONT, 11))
        .axis_desc_style((FONT, 12))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    let grey = RGBColor(110, 110, 110);
    if let Some((r, _)) = runs.first() {
        if r.h > 0.0 {
            let h = r.h;
            // v = -(p - p_d)/H, clipped to the plot.
            let pts: Vec<(f64, f64)> = (0..=200)
                .map(|i| x0 + (x1 - x0) * f64::from(i) / 200.0)
                .map(|x| (x, -x / h))
                .filter(|(_, y)| *y >= y0 && *y <= y1)
                .collect();
            chart
                .draw_series(LineSeries::new(pts, grey.stroke_width(1)))
                .map_err(err)?
                .label(format!("sigma = 0 (H = {h} s)"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], grey.stroke_width(2))
                });
        }
    }
    for (r, c) in runs {
        let c = *c;
        // One line per set-point segment: a set-point change is a jump in p - p_d, not
        // a motion.
        let segs = scores::segments(r.p_d);
        for (j, (a, b)) in segs.iter().enumerate() {
            let (a, b) = (*a, (*b).min(r.v.len().saturating_sub(1)));
            let s = chart
                .draw_series(LineSeries::new(
                    (a..=b).map(|k| (r.p[k] - r.p_d[k], r.v[k])),
                    c.stroke_width(1),
                ))
                .map_err(err)?;
            if j == 0 {
                s.label(r.label).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
            }
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FONT, 11))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .draw()
        .map_err(err)?;
    Ok(())
}

/// Encodes an RGB buffer as PNG.
pub fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(rgb.len() / 8);
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        w.write_image_data(rgb).map_err(|e| e.to_string())?;
        w.finish().map_err(|e| e.to_string())?;
    }
    Ok(out)
}

fn render(
    width: u32,
    height: u32,
    draw: impl FnOnce(&Area) -> Result<(), String>,
) -> Result<Vec<u8>, String> {
    init_fonts();
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        draw(&root)?;
        root.present().map_err(err)?;
    }
    encode_png(&buf, width, height)
}

type Line<'a> = (String, RGBColor, &'a [f64], &'a [f64]);

fn lines_of<'a>(
    colored: &[(RunSeries<'a>, RGBColor)],
    f: fn(&RunSeries<'a>) -> &'a [f64],
    name: &str,
    single: bool,
) -> Vec<Line<'a>> {
    colored
        .iter()
        .map(|(r, c)| {
            let label = if single {
                name.to_string()
            } else {
                r.label.to_string()
            };
            (label, *c, r.t, f(r))
        })
        .collect()
}

/// The paper's figure for one or several runs (overlaid, one colour each), as PNG.
pub fn runs_figure(runs: &[RunSeries], title: &str) -> Result<Vec<u8>, String> {
    render(WIDTH, HEIGHT, |root| {
        let (head, body) = root.split_vertically(30);
        head.titled(title, (FONT, 18)).map_err(err)?;
        let (left, right) = body.split_horizontally(WIDTH * 58 / 100);
        let rows = left.split_evenly((4, 1));
        let colored: Vec<(RunSeries, RGBColor)> = runs
            .iter()
            .enumerate()
            .map(|(i, r)| (*r, COLORS[i % COLORS.len()]))
            .collect();
        let single = runs.len() == 1;
        let mut angle = lines_of(&colored, |r| r.p, "p", single);
        if let Some((r, _)) = colored.first() {
            angle.push(("p_d".into(), RGBColor(120, 120, 120), r.t, r.p_d));
        }
        time_panel(&rows[0], "swing angle", "p [rad]", &angle, true)?;
        time_panel(
            &rows[1],
            "angular velocity",
            "v [rad/s]",
            &lines_of(&colored, |r| r.v, "v", single),
            !single,
        )?;
        time_panel(
            &rows[2],
            "control input",
            "u",
            &lines_of(&colored, |r| r.u, "u", single),
            false,
        )?;
        time_panel(
            &rows[3],
            "switching function",
            "sigma [rad]",
            &lines_of(&colored, |r| r.sigma, "sigma", single),
            false,
        )?;
        phase_panel(&right, &colored)
    })
}

/// A histogram of the predictor's realised error, one panel per run, as PNG.
pub fn predictor_figure(runs: &[(&str, &PredictorError)]) -> Result<Vec<u8>, String> {
    let w = 1200u32;
    let h = 320u32;
    render(w, h, |root| {
        let cols = root.split_evenly((1, runs.len().clamp(1, 4)));
        for (i, ((label, e), area)) in runs.iter().zip(cols.iter()).enumerate() {
            let hist = &e.histogram;
            if hist.counts.is_empty() {
                area.titled(&format!("{label}: no predictor samples"), (FONT, 14))
                    .map_err(err)?;
                continue;
            }
            let x0 = hist.edges[0];
            let x1 = hist.edges[hist.edges.len() - 1].max(x0 + 1e-12);
            let ymax = hist.counts.iter().copied().max().unwrap_or(1).max(1) as f64;
            let mut chart = ChartBuilder::on(area)
                .margin(8)
                .caption(
                    format!(
                        "{label}: p_hat[k] - p[k+{}], rmse {:.3e} rad",
                        e.horizon,
                        e.pred_rmse.unwrap_or(f64::NAN)
                    ),
                    (FONT, 13),
                )
                .x_label_area_size(26)
                .y_label_area_size(48)
                .build_cartesian_2d(x0..x1, 0.0..ymax * 1.05)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("error [rad]")
                .y_desc("ticks")
                .label_style((FONT, 10))
                .x_labels(5)
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(err)?;
            let c = COLORS[i % COLORS.len()];
            chart
                .draw_series(hist.counts.iter().enumerate().map(|(j, n)| {
                    Rectangle::new(
                        [(hist.edges[j], 0.0), (hist.edges[j + 1], *n as f64)],
                        c.mix(0.7).filled(),
                    )
                }))
                .map_err(err)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_roundtrip_header() {
        let png = encode_png(&[255, 0, 0, 0, 255, 0], 2, 1).expect("encodes");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    }

    #[test]
    fn draws_a_figure_with_text() {
        let t: Vec<f64> = (0..200).map(|k| k as f64 * 0.01).collect();
        let p: Vec<f64> = t.iter().map(|x| x.sin()).collect();
        let r = RunSeries {
            label: "x",
            t: &t,
            p: &p,
            p_d: &p,
            v: &p,
            u: &p,
            sigma: &p,
            h: 1.5,
        };
        let png = runs_figure(&[r], "test").expect("draws");
        assert!(
            png.len() > 10_000,
            "a figure with lines and text, got {} bytes",
            png.len()
        );
    }
}
