//! PNG figures of runs, drawn with `plotters` into memory and encoded with `png`.
//!
//! The font is embedded (Ubuntu Light from `epaint_default_fonts`, registered with
//! plotters' `ab_glyph` backend), so figures render the same on a fresh machine with no
//! system fonts.
//!
//! The run figure is the paper's: angle, velocity, input and `sigma` against time on the
//! left, the phase portrait `(p - p_d, v)` with the switching line `sigma = 0` on the
//! right; the overlay figure draws the same for several runs. Each figure is first laid
//! out as a [`Plan`] (pure data: panel and legend rectangles, every line with what it
//! shows and how it is stroked), then rendered, so the layout is tested without pixels:
//!
//! - one shared legend below every panel (never over one), sized to the number of runs,
//!   swatch and name of each entry centred on the same row;
//! - each run its own style ([`run_stroke`]): 12 distinct colours, then the same colours
//!   dashed and dotted (36 distinct styles);
//! - every run's set-point `p_d` (thin, dashed, drawn first) under its angle `p`, and
//!   every run's switching line `sigma = 0` (its own `H`);
//! - `sigma` from one source: `p - p_d + H v` of the scored `p`, `v` (the plant's truth
//!   in a simulation, the measurements in a trial, as SPEC §7 scores them), never the
//!   tick's own `sigma` mixed in;
//! - the sliding phase at its own scale: a `sigma` panel at ±0.02 rad with the ±0.01 rad
//!   band, and a phase portrait zoomed on the target with the band around `sigma = 0`;
//! - hold segments (the controller not in charge, not scored) shaded grey and left out of
//!   the phase portraits.

use crate::identify::PredictorError;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};
use std::sync::Once;

/// The data of one run to draw.
#[derive(Debug, Clone, Copy)]
pub struct RunSeries<'a> {
    /// Label in legends.
    pub label: &'a str,
    /// Tick times [s].
    pub t: &'a [f64],
    /// Angle [rad] (as scored: the plant's truth when `truth`, else measured).
    pub p: &'a [f64],
    /// Set-point [rad].
    pub p_d: &'a [f64],
    /// Velocity [rad/s] (as scored, like `p`).
    pub v: &'a [f64],
    /// Command sent.
    pub u: &'a [f64],
    /// H [s] (slope of the switching line).
    pub h: f64,
    /// Whether `p` and `v` are the plant's true states (a simulation) or measurements.
    pub truth: bool,
    /// Hold segments (controller not in charge, not scored) as inclusive tick ranges.
    pub holds: &'a [(usize, usize)],
}

/// Figure width [px].
pub const WIDTH: u32 = 1200;
/// Height of the panels of the run figure [px] (the legend below adds to it).
pub const PANELS_HEIGHT: u32 = 900;
/// Height of the title strip [px].
const TITLE_H: u32 = 30;
/// Height of one legend row [px].
pub const LEGEND_ROW: u32 = 20;
/// Half-width of the `sigma` zoom panel [rad].
pub const SIGMA_ZOOM: f64 = 0.02;
/// Half-width in `p - p_d` of the zoomed phase portrait [rad].
pub const PHASE_ZOOM: f64 = 0.05;

const FONT: &str = "sans-serif";
const LEGEND_FONT: u32 = 12;

static FONTS: Once = Once::new();

fn init_fonts() {
    FONTS.call_once(|| {
        // The bytes are a valid font shipped with the crate; failing here would only
        // mean text is missing, which `draw` reports.
        let _ = register_font(FONT, FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT);
    });
}

/// Run colours: 12 distinct (Tableau 10 without its grey, black, mustard).
pub const COLORS: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 0),
    RGBColor(230, 171, 2),
    RGBColor(0, 0, 128),
];

/// Fill of hold segments.
pub const HOLD_FILL: RGBColor = RGBColor(222, 222, 222);
const BAND: RGBColor = RGBColor(120, 120, 120);

/// How a line is dashed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dash {
    /// Continuous.
    Solid,
    /// Dashes of 7 px, gaps of 4 px.
    Dashed,
    /// Dots: 2 px on, 3 px off.
    Dotted,
}

/// How a line is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stroke {
    /// Colour.
    pub color: RGBColor,
    /// Width [px].
    pub width: u32,
    /// Dash pattern.
    pub dash: Dash,
}

/// The style of run `i`'s angle (and other motion) lines: distinct for 36 runs.
pub fn run_stroke(i: usize) -> Stroke {
    Stroke {
        color: COLORS[i % COLORS.len()],
        width: 2,
        dash: [Dash::Solid, Dash::Dashed, Dash::Dotted][(i / COLORS.len()) % 3],
    }
}

fn thin(color: RGBColor, dash: Dash) -> Stroke {
    Stroke {
        color,
        width: 1,
        dash,
    }
}

/// What a line shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kind {
    /// Angle `p`.
    Position,
    /// Set-point `p_d`.
    SetPoint,
    /// Velocity `v`.
    Velocity,
    /// Command `u`.
    Input,
    /// `sigma = p - p_d + H v`.
    Sigma,
    /// An edge of the `|sigma| <= 0.01 rad` band.
    BandEdge,
    /// A phase-portrait trajectory `(p - p_d, v)` of one segment.
    Phase,
    /// The switching line `sigma = 0` of one run.
    SwitchingLine,
}

/// A rectangle in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// Left edge.
    pub x: i32,
    /// Top edge.
    pub y: i32,
    /// Width.
    pub w: u32,
    /// Height.
    pub h: u32,
}

impl Rect {
    /// Whether `o` lies wholly inside `self`.
    pub fn contains(&self, o: &Rect) -> bool {
        o.x >= self.x
            && o.y >= self.y
            && o.x + o.w as i32 <= self.x + self.w as i32
            && o.y + o.h as i32 <= self.y + self.h as i32
    }

    /// Whether the two rectangles share any pixel.
    pub fn overlaps(&self, o: &Rect) -> bool {
        self.x < o.x + o.w as i32
            && o.x < self.x + self.w as i32
            && self.y < o.y + o.h as i32
            && o.y < self.y + self.h as i32
    }

    /// Vertical centre.
    pub fn mid_y(&self) -> i32 {
        self.y + self.h as i32 / 2
    }
}

/// One polyline of a panel.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// What it shows.
    pub kind: Kind,
    /// The run (index into the figure's runs) it belongs to, if any.
    pub run: Option<usize>,
    /// How it is drawn.
    pub stroke: Stroke,
    /// Points in data coordinates (clipped to the panel when drawn).
    pub pts: Vec<(f64, f64)>,
}

/// One panel: axes, hold shading and lines, drawn in order (later lines on top).
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Caption.
    pub title: String,
    /// x-axis description.
    pub x_desc: String,
    /// y-axis description.
    pub y_desc: String,
    /// Where it is drawn.
    pub rect: Rect,
    /// x range.
    pub x_range: (f64, f64),
    /// y range.
    pub y_range: (f64, f64),
    /// x intervals shaded as holds.
    pub holds: Vec<(f64, f64)>,
    /// The lines, bottom first.
    pub lines: Vec<Line>,
}

/// What a legend entry's swatch shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Swatch {
    /// A line stroke.
    Line(Stroke),
    /// A filled box.
    Fill(RGBColor),
}

/// One legend entry.
#[derive(Debug, Clone, PartialEq)]
pub struct LegendEntry {
    /// The whole entry (swatch and label).
    pub rect: Rect,
    /// The swatch.
    pub swatch_rect: Rect,
    /// The label's box.
    pub label_rect: Rect,
    /// The swatch's style.
    pub swatch: Swatch,
    /// The text.
    pub label: String,
    /// The run it names, if it names one.
    pub run: Option<usize>,
}

/// A figure laid out, ready to render.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Width [px].
    pub width: u32,
    /// Height [px].
    pub height: u32,
    /// Title.
    pub title: String,
    /// The panels.
    pub panels: Vec<Panel>,
    /// The shared legend's box (below the panels).
    pub legend: Rect,
    /// The legend's entries.
    pub entries: Vec<LegendEntry>,
    /// Lines of text in the legend box (what `sigma` is computed from, ...).
    pub notes: Vec<(Rect, String)>,
}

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

/// Why a figure could not be drawn or encoded.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The plotting library refused to draw (its error, as it prints it with `{:?}`: the
    /// type is generic over the backend).
    #[error("{0}")]
    Draw(String),
    /// The PNG encoder failed.
    #[error(transparent)]
    Png(#[from] png::EncodingError),
}

fn err<E: std::fmt::Debug>(e: E) -> PlotError {
    PlotError::Draw(format!("{e:?}"))
}

fn text_size(s: &str, size: u32) -> (u32, u32) {
    init_fonts();
    (FONT, size)
        .into_font()
        .box_size(s)
        .unwrap_or((s.chars().count() as u32 * size / 2, size))
}

/// `s` cut (with `...`) to at most `max` pixels wide at the legend font.
fn fit_label(s: &str, max: u32) -> String {
    if text_size(s, LEGEND_FONT).0 <= max {
        return s.to_string();
    }
    let chars: Vec<char> = s.chars().collect();
    let mut n = chars.len();
    while n > 1 {
        n -= 1;
        let t: String = chars[..n].iter().collect::<String>() + "...";
        if text_size(&t, LEGEND_FONT).0 <= max {
            return t;
        }
    }
    "...".into()
}

/// Lays entries out in a grid of equal columns from `y0`; returns the height used.
fn grid(items: Vec<(Swatch, String, Option<usize>)>, y0: i32, out: &mut Vec<LegendEntry>) -> u32 {
    if items.is_empty() {
        return 0;
    }
    const SW: u32 = 30;
    const GAP: u32 = 6;
    const PAD: u32 = 18;
    let avail = WIDTH - 20;
    let max_label = avail - SW - GAP - PAD;
    let items: Vec<_> = items
        .into_iter()
        .map(|(s, l, r)| (s, fit_label(&l, max_label), r))
        .collect();
    let col_w = items
        .iter()
        .map(|(_, l, _)| SW + GAP + text_size(l, LEGEND_FONT).0 + PAD)
        .max()
        .unwrap_or(1)
        .clamp(1, avail);
    let cols = (avail / col_w).max(1) as usize;
    let rows = items.len().div_ceil(cols);
    for (k, (swatch, label, run)) in items.into_iter().enumerate() {
        let (row, col) = (k / cols, k % cols);
        let x = 10 + (col as u32 * col_w) as i32;
        let y = y0 + (row as u32 * LEGEND_ROW) as i32;
        let tw = text_size(&label, LEGEND_FONT).0;
        let rect = Rect {
            x,
            y,
            w: col_w - PAD / 2,
            h: LEGEND_ROW,
        };
        let swatch_rect = Rect {
            x,
            y: y + 4,
            w: SW,
            h: LEGEND_ROW - 8,
        };
        let label_rect = Rect {
            x: x + (SW + GAP) as i32,
            y: y + 2,
            w: tw.min(col_w - SW - GAP),
            h: LEGEND_ROW - 4,
        };
        out.push(LegendEntry {
            rect,
            swatch_rect,
            label_rect,
            swatch,
            label,
            run,
        });
    }
    rows as u32 * LEGEND_ROW
}

/// Cuts a run's ticks into `(first, last, is_hold)` set-point segments.
fn segments_of(r: &RunSeries) -> Vec<(usize, usize, bool)> {
    if r.t.is_empty() {
        return Vec::new();
    }
    scores::segments(r.p_d)
        .into_iter()
        .map(|(a, b)| (a, b, r.holds.contains(&(a, b))))
        .collect()
}

fn sigma_of(r: &RunSeries) -> Vec<(f64, f64)> {
    (0..r.t.len().min(r.p.len()).min(r.v.len()).min(r.p_d.len()))
        .map(|k| (r.t[k], r.p[k] - r.p_d[k] + r.h * r.v[k]))
        .collect()
}

fn pts(t: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    t.iter().zip(y).map(|(a, b)| (*a, *b)).collect()
}

/// Splits a rectangle into `n` equal rows.
fn rows(r: Rect, n: u32) -> Vec<Rect> {
    let h = r.h / n;
    (0..n)
        .map(|i| Rect {
            x: r.x,
            y: r.y + (i * h) as i32,
            w: r.w,
            h,
        })
        .collect()
}

/// What `sigma` is computed from, for the legend.
pub fn sigma_source(runs: &[RunSeries]) -> &'static str {
    match (runs.iter().all(|r| r.truth), runs.iter().any(|r| r.truth)) {
        (true, _) => "sigma = p - p_d + H v of the plant's true p, v (as SPEC §7 scores a simulation)",
        (false, false) => "sigma = p - p_d + H v of the measured p, v (as SPEC §7 scores a trial)",
        _ => "sigma = p - p_d + H v of the scored p, v: the plant's truth in simulated runs, the measurements in recorded ones (SPEC §7)",
    }
}

/// Lays out the paper's figure for one or several runs.
pub fn runs_plan(runs: &[RunSeries], title: &str) -> Plan {
    let body = Rect {
        x: 0,
        y: TITLE_H as i32,
        w: WIDTH,
        h: PANELS_HEIGHT - TITLE_H,
    };
    let left_w = WIDTH * 58 / 100;
    let left = rows(Rect { w: left_w, ..body }, 5);
    let right = Rect {
        x: left_w as i32,
        w: WIDTH - left_w,
        ..body
    };
    let right_top = Rect {
        h: right.h * 58 / 100,
        ..right
    };
    let right_bottom = Rect {
        y: right.y + right_top.h as i32,
        h: right.h - right_top.h,
        ..right
    };
    let segs: Vec<Vec<(usize, usize, bool)>> = runs.iter().map(segments_of).collect();
    let holds_t: Vec<(f64, f64)> = runs
        .iter()
        .zip(&segs)
        .flat_map(|(r, s)| {
            s.iter().filter(|x| x.2).map(|&(a, b, _)| {
                let end = r.t.get(b + 1).copied().unwrap_or(r.t[b]);
                (r.t[a], end)
            })
        })
        .collect();
    let t_range = range(runs.iter().flat_map(|r| r.t.iter().copied()));
    let sigmas: Vec<Vec<(f64, f64)>> = runs.iter().map(sigma_of).collect();
    let motion = |kind: Kind, f: &dyn Fn(usize) -> Vec<(f64, f64)>| -> Vec<Line> {
        (0..runs.len())
            .map(|i| Line {
                kind,
                run: Some(i),
                stroke: run_stroke(i),
                pts: f(i),
            })
            .collect()
    };
    let y_of = |lines: &[Line]| range(lines.iter().flat_map(|l| l.pts.iter().map(|p| p.1)));
    let time_panel = |rect: Rect, title: &str, y_desc: &str, lines: Vec<Line>, y_range| Panel {
        title: title.into(),
        x_desc: "t [s]".into(),
        y_desc: y_desc.into(),
        rect,
        x_range: t_range,
        y_range,
        holds: holds_t.clone(),
        lines,
    };
    let mut panels = Vec::new();
    // Angle: every run's set-point first (thin, dashed), then every angle above them.
    let mut angle: Vec<Line> = (0..runs.len())
        .map(|i| Line {
            kind: Kind::SetPoint,
            run: Some(i),
            stroke: thin(run_stroke(i).color, Dash::Dashed),
            pts: pts(runs[i].t, runs[i].p_d),
        })
        .collect();
    angle.extend(motion(Kind::Position, &|i| pts(runs[i].t, runs[i].p)));
    let yr = y_of(&angle);
    panels.push(time_panel(
        left[0],
        "swing angle p and set-point p_d",
        "p [rad]",
        angle,
        yr,
    ));
    let vel = motion(Kind::Velocity, &|i| pts(runs[i].t, runs[i].v));
    let yr = y_of(&vel);
    panels.push(time_panel(
        left[1],
        "angular velocity",
        "v [rad/s]",
        vel,
        yr,
    ));
    let inp = motion(Kind::Input, &|i| pts(runs[i].t, runs[i].u));
    let yr = y_of(&inp);
    panels.push(time_panel(left[2], "control input (sent)", "u", inp, yr));
    let sig = motion(Kind::Sigma, &|i| sigmas[i].clone());
    let yr = y_of(&sig);
    panels.push(time_panel(
        left[3],
        "switching function sigma = p - p_d + H v (reaching phase)",
        "sigma [rad]",
        sig,
        yr,
    ));
    let band = scores::REACH_BAND;
    let mut zoom: Vec<Line> = [-band, band]
        .iter()
        .map(|&b| Line {
            kind: Kind::BandEdge,
            run: None,
            stroke: thin(BAND, Dash::Dashed),
            pts: vec![(t_range.0, b), (t_range.1, b)],
        })
        .collect();
    zoom.extend(motion(Kind::Sigma, &|i| sigmas[i].clone()));
    panels.push(time_panel(
        left[4],
        "sliding phase: sigma at the |sigma| <= 0.01 rad band (zoom)",
        "sigma [rad]",
        zoom,
        (-SIGMA_ZOOM, SIGMA_ZOOM),
    ));
    // Phase portraits: every controlled segment of every run (holds left out), every
    // run's switching line.
    let phase_lines: Vec<Line> = runs
        .iter()
        .zip(&segs)
        .enumerate()
        .flat_map(|(i, (r, s))| {
            s.iter().filter(|x| !x.2).map(move |&(a, b, _)| Line {
                kind: Kind::Phase,
                run: Some(i),
                stroke: run_stroke(i),
                pts: (a..=b
                    .min(r.v.len().saturating_sub(1))
                    .min(r.p.len().saturating_sub(1)))
                    .map(|k| (r.p[k] - r.p_d[k], r.v[k]))
                    .collect(),
            })
        })
        .collect();
    let xr = range(
        phase_lines
            .iter()
            .flat_map(|l| l.pts.iter().map(|p| p.0))
            .chain([0.0]),
    );
    let yr = range(
        phase_lines
            .iter()
            .flat_map(|l| l.pts.iter().map(|p| p.1))
            .chain([0.0]),
    );
    let switching = |xr: (f64, f64), offsets: &[f64]| -> Vec<Line> {
        let mut out = Vec::new();
        for (i, r) in runs.iter().enumerate() {
            if !(r.h > 0.0 && r.h.is_finite()) {
                continue;
            }
            for &o in offsets {
                // sigma = o: v = (o - x) / H
                out.push(Line {
                    kind: if o == 0.0 {
                        Kind::SwitchingLine
                    } else {
                        Kind::BandEdge
                    },
                    run: (o == 0.0).then_some(i),
                    stroke: if o == 0.0 {
                        thin(run_stroke(i).color, Dash::Dotted)
                    } else {
                        thin(BAND, Dash::Dashed)
                    },
                    pts: vec![(xr.0, (o - xr.0) / r.h), (xr.1, (o - xr.1) / r.h)],
                });
            }
        }
        out
    };
    let mut lines = switching(xr, &[0.0]);
    lines.extend(phase_lines.iter().cloned());
    let hs: Vec<String> = {
        let mut v: Vec<String> = runs.iter().map(|r| format!("{}", r.h)).collect();
        v.dedup();
        v
    };
    panels.push(Panel {
        title: format!(
            "phase portrait, switching line sigma = 0 (H = {} s)",
            if hs.len() == 1 {
                hs[0].clone()
            } else {
                "per run".into()
            }
        ),
        x_desc: "p - p_d [rad]".into(),
        y_desc: "v [rad/s]".into(),
        rect: right_top,
        x_range: xr,
        y_range: yr,
        holds: Vec::new(),
        lines,
    });
    let hz = runs
        .iter()
        .map(|r| r.h)
        .filter(|h| *h > 0.0 && h.is_finite())
        .fold(f64::INFINITY, f64::min);
    let hz = if hz.is_finite() { hz } else { 1.0 };
    let zx = (-PHASE_ZOOM, PHASE_ZOOM);
    let zy = (-1.4 * PHASE_ZOOM / hz, 1.4 * PHASE_ZOOM / hz);
    let mut lines = switching(zx, &[-band, band]);
    lines.dedup_by(|a, b| a.pts == b.pts);
    lines.extend(switching(zx, &[0.0]));
    lines.extend(phase_lines);
    panels.push(Panel {
        title: "sliding phase: near the target, |sigma| <= 0.01 rad band".into(),
        x_desc: "p - p_d [rad]".into(),
        y_desc: "v [rad/s]".into(),
        rect: right_bottom,
        x_range: zx,
        y_range: zy,
        holds: Vec::new(),
        lines,
    });
    // The shared legend below the panels.
    let black = RGBColor(40, 40, 40);
    let key = vec![
        (
            Swatch::Line(Stroke {
                color: black,
                width: 2,
                dash: Dash::Solid,
            }),
            "p, v, u, sigma, phase: the run's style".to_string(),
            None,
        ),
        (
            Swatch::Line(thin(black, Dash::Dashed)),
            "set-point p_d: the run's colour, thin dashed".into(),
            None,
        ),
        (
            Swatch::Line(thin(black, Dash::Dotted)),
            "switching line sigma = 0: the run's colour, dotted".into(),
            None,
        ),
        (
            Swatch::Line(thin(BAND, Dash::Dashed)),
            "|sigma| = 0.01 rad band".into(),
            None,
        ),
        (
            Swatch::Fill(HOLD_FILL),
            "hold: controller not in charge, not scored".into(),
            None,
        ),
    ];
    let mut entries = Vec::new();
    let top = PANELS_HEIGHT as i32 + 8;
    let mut y = top + 4;
    y += grid(key, y, &mut entries) as i32;
    let mut notes = Vec::new();
    let note = sigma_source(runs).to_string();
    let (nw, _) = text_size(&note, LEGEND_FONT);
    notes.push((
        Rect {
            x: 10,
            y: y + 2,
            w: nw.min(WIDTH - 20),
            h: LEGEND_ROW - 4,
        },
        note,
    ));
    y += LEGEND_ROW as i32 + 6;
    let run_items = runs
        .iter()
        .enumerate()
        .map(|(i, r)| (Swatch::Line(run_stroke(i)), r.label.to_string(), Some(i)))
        .collect();
    y += grid(run_items, y, &mut entries) as i32;
    let legend = Rect {
        x: 4,
        y: top,
        w: WIDTH - 8,
        h: (y + 4 - top) as u32,
    };
    Plan {
        width: WIDTH,
        height: (legend.y + legend.h as i32 + 6) as u32,
        title: title.into(),
        panels,
        legend,
        entries,
        notes,
    }
}

/// Clips the segment `a`-`b` to the box (Liang-Barsky); `None` if outside.
fn clip_segment(
    a: (f64, f64),
    b: (f64, f64),
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - x0),
        (dx, x1 - a.0),
        (-dy, a.1 - y0),
        (dy, y1 - a.1),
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

/// The parts of a polyline inside the box (non-finite points break it).
pub fn clip_polyline(pts: &[(f64, f64)], xr: (f64, f64), yr: (f64, f64)) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let finite = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
    if pts.len() == 1 && finite(&pts[0]) {
        let p = pts[0];
        if p.0 >= xr.0 && p.0 <= xr.1 && p.1 >= yr.0 && p.1 <= yr.1 {
            out.push(vec![p]);
        }
        return out;
    }
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let piece = if finite(&a) && finite(&b) {
            clip_segment(a, b, xr, yr)
        } else {
            None
        };
        match piece {
            Some((p, q)) => {
                if cur.last() != Some(&p) {
                    if !cur.is_empty() {
                        out.push(std::mem::take(&mut cur));
                    }
                    cur.push(p);
                }
                cur.push(q);
            }
            None => {
                if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Encodes an RGB buffer as PNG.
pub fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, PlotError> {
    let mut out = Vec::with_capacity(rgb.len() / 8);
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc.write_header()?;
        w.write_image_data(rgb)?;
        w.finish()?;
    }
    Ok(out)
}

fn render(
    width: u32,
    height: u32,
    draw: impl FnOnce(&Area) -> Result<(), PlotError>,
) -> Result<Vec<u8>, PlotError> {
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

fn sub<'a>(root: &Area<'a>, r: Rect) -> Area<'a> {
    root.clone().shrink((r.x, r.y), (r.w, r.h))
}

fn shape(s: Stroke) -> ShapeStyle {
    s.color.stroke_width(s.width)
}

/// Splits a pixel path where it turns back sharply (more than 120°): plotters joins
/// thick segments with an unbounded miter on the inner side, a spike at such a turn.
fn split_sharp(px: Vec<(i32, i32)>) -> Vec<Vec<(i32, i32)>> {
    let mut out = Vec::new();
    let mut cur = Vec::with_capacity(px.len());
    for (k, &p) in px.iter().enumerate() {
        cur.push(p);
        if k > 0 && k + 1 < px.len() {
            let (a, b) = (px[k - 1], px[k + 1]);
            let u = (f64::from(p.0 - a.0), f64::from(p.1 - a.1));
            let v = (f64::from(b.0 - p.0), f64::from(b.1 - p.1));
            let dot = u.0 * v.0 + u.1 * v.1;
            let norm = (u.0.hypot(u.1)) * (v.0.hypot(v.1));
            if norm > 0.0 && dot < -0.5 * norm {
                out.push(std::mem::replace(&mut cur, vec![p]));
            }
        }
    }
    if cur.len() > 1 || out.is_empty() {
        out.push(cur);
    }
    out
}

fn draw_panel(root: &Area, p: &Panel) -> Result<(), PlotError> {
    let area = sub(root, p.rect);
    let (x0, x1) = p.x_range;
    let (y0, y1) = p.y_range;
    let mut chart = ChartBuilder::on(&area)
        .margin(6)
        .caption(&p.title, (FONT, 14))
        .x_label_area_size(32)
        .y_label_area_size(62)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(p.x_desc.as_str())
        .y_desc(p.y_desc.as_str())
        .label_style((FONT, 11))
        .axis_desc_style((FONT, 12))
        .light_line_style(RGBColor(238, 238, 238))
        .draw()
        .map_err(err)?;
    let holds: Vec<(f64, f64)> = p
        .holds
        .iter()
        .map(|&(a, b)| (a.max(x0), b.min(x1)))
        .filter(|(a, b)| b > a)
        .collect();
    chart
        .draw_series(
            holds
                .iter()
                .map(|&(a, b)| Rectangle::new([(a, y0), (b, y1)], HOLD_FILL.mix(0.7).filled())),
        )
        .map_err(err)?;
    for l in &p.lines {
        for piece in clip_polyline(&l.pts, p.x_range, p.y_range) {
            // Drawn in pixels, consecutive points on one pixel merged: plotters' thick
            // lines spike where two vertices coincide.
            let mut px: Vec<(i32, i32)> = piece.iter().map(|q| chart.backend_coord(q)).collect();
            px.dedup();
            if px.len() == 1 {
                px.push(px[0]);
            }
            let st = shape(l.stroke);
            let paths = if l.stroke.width > 1 && l.stroke.dash == Dash::Solid {
                split_sharp(px)
            } else {
                vec![px]
            };
            for px in paths {
                match l.stroke.dash {
                    Dash::Solid => root.draw(&PathElement::new(px, st)),
                    Dash::Dashed => root.draw(&DashedPathElement::new(px, 7, 4, st)),
                    Dash::Dotted => root.draw(&DashedPathElement::new(px, 2, 3, st)),
                }
                .map_err(err)?;
            }
        }
    }
    Ok(())
}

fn draw_legend(root: &Area, plan: &Plan) -> Result<(), PlotError> {
    let l = plan.legend;
    root.draw(&Rectangle::new(
        [(l.x, l.y), (l.x + l.w as i32, l.y + l.h as i32)],
        RGBColor(180, 180, 180).stroke_width(1),
    ))
    .map_err(err)?;
    let text = TextStyle::from((FONT, LEGEND_FONT).into_font())
        .color(&BLACK)
        .pos(Pos::new(HPos::Left, VPos::Center));
    for e in &plan.entries {
        let s = e.swatch_rect;
        let y = e.rect.mid_y();
        match e.swatch {
            Swatch::Line(st) => {
                let pts = vec![(s.x, y), (s.x + s.w as i32, y)];
                let style = shape(st);
                match st.dash {
                    Dash::Solid => root.draw(&PathElement::new(pts, style)),
                    Dash::Dashed => root.draw(&DashedPathElement::new(pts, 7, 4, style)),
                    Dash::Dotted => root.draw(&DashedPathElement::new(pts, 2, 3, style)),
                }
                .map_err(err)?;
            }
            Swatch::Fill(c) => {
                root.draw(&Rectangle::new(
                    [(s.x, s.y), (s.x + s.w as i32, s.y + s.h as i32)],
                    c.filled(),
                ))
                .map_err(err)?;
            }
        }
        root.draw_text(&e.label, &text, (e.label_rect.x, y))
            .map_err(err)?;
    }
    for (r, s) in &plan.notes {
        root.draw_text(s, &text, (r.x, r.mid_y())).map_err(err)?;
    }
    Ok(())
}

/// Renders a [`Plan`] as PNG.
pub fn render_plan(plan: &Plan) -> Result<Vec<u8>, PlotError> {
    render(plan.width, plan.height, |root| {
        root.draw_text(
            &plan.title,
            &TextStyle::from((FONT, 18).into_font())
                .color(&BLACK)
                .pos(Pos::new(HPos::Center, VPos::Center)),
            (plan.width as i32 / 2, TITLE_H as i32 / 2),
        )
        .map_err(err)?;
        for p in &plan.panels {
            draw_panel(root, p)?;
        }
        draw_legend(root, plan)
    })
}

/// The paper's figure for one or several runs (overlaid, one style each), as PNG.
pub fn runs_figure(runs: &[RunSeries], title: &str) -> Result<Vec<u8>, PlotError> {
    render_plan(&runs_plan(runs, title))
}

/// Columns of the predictor figure.
pub const PREDICTOR_COLS: usize = 4;
/// Height of one row of the predictor figure [px].
pub const PREDICTOR_ROW: u32 = 300;

/// The cells of the predictor figure for `n` runs: (width, height, one cell per run).
pub fn predictor_grid(n: usize) -> (u32, u32, Vec<Rect>) {
    let cols = n.clamp(1, PREDICTOR_COLS) as u32;
    let rows = n.div_ceil(PREDICTOR_COLS).max(1) as u32;
    let w = WIDTH / cols;
    let cells = (0..n as u32)
        .map(|k| Rect {
            x: ((k % cols) * w) as i32,
            y: ((k / cols) * PREDICTOR_ROW) as i32,
            w,
            h: PREDICTOR_ROW,
        })
        .collect();
    (WIDTH, rows * PREDICTOR_ROW, cells)
}

/// A histogram of the predictor's realised error, one panel per run (every run given,
/// four to a row), as PNG; `(index, label, error)`, the index choosing the run's colour.
pub fn predictor_figure(runs: &[(usize, &str, &PredictorError)]) -> Result<Vec<u8>, PlotError> {
    let (w, h, cells) = predictor_grid(runs.len());
    render(w, h, |root| {
        for ((i, label, e), cell) in runs.iter().zip(cells) {
            let area = sub(root, cell);
            let hist = &e.histogram;
            if hist.counts.is_empty() || hist.edges.len() < 2 {
                area.titled(&format!("{label}: no predictor samples"), (FONT, 14))
                    .map_err(err)?;
                continue;
            }
            let x0 = hist.edges[0];
            let x1 = hist.edges[hist.edges.len() - 1].max(x0 + 1e-12);
            let ymax = hist.counts.iter().copied().max().unwrap_or(1).max(1) as f64;
            let mut chart = ChartBuilder::on(&area)
                .margin(8)
                .caption(fit_label(label, cell.w - 16), (FONT, 12))
                .x_label_area_size(30)
                .y_label_area_size(48)
                .build_cartesian_2d(x0..x1, 0.0..ymax * 1.05)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc(format!(
                    "p_hat[k] - p[k+{}] [rad], rmse {:.3e}",
                    e.horizon,
                    e.pred_rmse.unwrap_or(f64::NAN)
                ))
                .y_desc("ticks")
                .label_style((FONT, 10))
                .axis_desc_style((FONT, 11))
                .x_labels(5)
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(err)?;
            let c = run_stroke(*i).color;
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
    use std::collections::HashSet;

    #[test]
    fn png_roundtrip_header() {
        let png = encode_png(&[255, 0, 0, 0, 255, 0], 2, 1).expect("encodes");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    }

    struct Data {
        t: Vec<f64>,
        p: Vec<Vec<f64>>,
        p_d: Vec<Vec<f64>>,
        labels: Vec<String>,
        holds: Vec<(usize, usize)>,
    }

    fn data(n: usize) -> Data {
        let t: Vec<f64> = (0..400).map(|k| k as f64 * 0.01).collect();
        let p_d: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                t.iter()
                    .map(|&x| {
                        if x < 0.095 {
                            0.0
                        } else {
                            1.0 + 0.05 * i as f64
                        }
                    })
                    .collect()
            })
            .collect();
        let p = p_d
            .iter()
            .map(|d| {
                t.iter()
                    .zip(d)
                    .map(|(x, d)| d * (1.0 - (-x).exp()))
                    .collect()
            })
            .collect();
        Data {
            t,
            p,
            p_d,
            labels: (0..n)
                .map(|i| format!("sim-extended-B-td{:03}-run-{i}", 150 + 25 * i))
                .collect(),
            holds: vec![(0, 9)],
        }
    }

    fn series(d: &Data) -> Vec<RunSeries<'_>> {
        (0..d.labels.len())
            .map(|i| RunSeries {
                label: &d.labels[i],
                t: &d.t,
                p: &d.p[i],
                p_d: &d.p_d[i],
                v: &d.p[i],
                u: &d.p[i],
                h: 1.5,
                truth: true,
                holds: &d.holds,
            })
            .collect()
    }

    #[test]
    fn draws_a_figure_with_text() {
        let d = data(1);
        let png = runs_figure(&series(&d), "test").expect("draws");
        assert!(
            png.len() > 10_000,
            "a figure with lines and text, got {} bytes",
            png.len()
        );
    }

    #[test]
    fn the_legend_is_outside_every_panel_and_inside_the_figure() {
        for n in [1, 5, 9, 12, 40] {
            let d = data(n);
            let plan = runs_plan(&series(&d), "t");
            let fig = Rect {
                x: 0,
                y: 0,
                w: plan.width,
                h: plan.height,
            };
            assert!(
                fig.contains(&plan.legend),
                "n={n}: {:?} in {fig:?}",
                plan.legend
            );
            for p in &plan.panels {
                assert!(fig.contains(&p.rect), "n={n}");
                assert!(
                    !p.rect.overlaps(&plan.legend),
                    "n={n}: legend over {}",
                    p.title
                );
            }
            let run_entries: Vec<_> = plan.entries.iter().filter(|e| e.run.is_some()).collect();
            assert_eq!(run_entries.len(), n, "every run in the legend");
            for (k, e) in plan.entries.iter().enumerate() {
                assert!(
                    plan.legend.contains(&e.rect),
                    "n={n}: entry {k} outside the legend"
                );
                assert!(e.rect.contains(&e.swatch_rect) && e.rect.contains(&e.label_rect));
                assert!(!e.swatch_rect.overlaps(&e.label_rect));
                // Swatch and name on the same row.
                assert!(
                    (e.swatch_rect.mid_y() - e.label_rect.mid_y()).abs() <= 1,
                    "n={n}"
                );
                for f in &plan.entries[k + 1..] {
                    assert!(
                        !e.rect.overlaps(&f.rect),
                        "n={n}: {} over {}",
                        e.label,
                        f.label
                    );
                }
            }
            for (r, _) in &plan.notes {
                assert!(plan.legend.contains(r));
                assert!(plan.entries.iter().all(|e| !e.rect.overlaps(r)));
            }
        }
    }

    #[test]
    fn twelve_runs_have_twelve_colours_and_36_distinct_styles() {
        let colours: HashSet<_> = (0..12).map(|i| run_stroke(i).color).collect();
        assert_eq!(colours.len(), 12);
        let styles: HashSet<_> = (0..36)
            .map(|i| {
                let s = run_stroke(i);
                (s.color, s.dash)
            })
            .collect();
        assert_eq!(styles.len(), 36);
        // Nothing else in the figure is drawn in a run colour.
        assert!(!COLORS.contains(&HOLD_FILL) && !COLORS.contains(&BAND));
    }

    #[test]
    fn every_run_has_its_set_point_under_its_angle_and_its_switching_line() {
        let d = data(12);
        let plan = runs_plan(&series(&d), "t");
        let angle = &plan.panels[0];
        let last_setpoint = angle.lines.iter().rposition(|l| l.kind == Kind::SetPoint);
        let first_p = angle.lines.iter().position(|l| l.kind == Kind::Position);
        assert!(
            last_setpoint.expect("set-points") < first_p.expect("angles"),
            "p above p_d"
        );
        for i in 0..12 {
            let sp = angle
                .lines
                .iter()
                .find(|l| l.kind == Kind::SetPoint && l.run == Some(i))
                .unwrap_or_else(|| panic!("run {i}'s set-point"));
            assert_eq!(sp.pts.len(), d.t.len());
            assert!((sp.pts.last().unwrap().1 - d.p_d[i][399]).abs() < 1e-12);
            for p in &plan.panels[5..] {
                assert!(
                    p.lines
                        .iter()
                        .any(|l| l.kind == Kind::SwitchingLine && l.run == Some(i)),
                    "run {i}'s switching line in {}",
                    p.title
                );
            }
        }
    }

    #[test]
    fn sigma_is_computed_from_the_drawn_states_and_zoomed_to_the_band() {
        let d = data(2);
        let plan = runs_plan(&series(&d), "t");
        let sig: Vec<_> = plan.panels[3]
            .lines
            .iter()
            .filter(|l| l.kind == Kind::Sigma)
            .collect();
        assert_eq!(sig.len(), 2);
        for (k, (t, s)) in sig[1].pts.iter().enumerate() {
            assert_eq!(*t, d.t[k]);
            let want = d.p[1][k] - d.p_d[1][k] + 1.5 * d.p[1][k];
            assert!((s - want).abs() < 1e-12);
        }
        let zoom = &plan.panels[4];
        assert_eq!(zoom.y_range, (-SIGMA_ZOOM, SIGMA_ZOOM));
        assert!(zoom.y_range.1 < 3.0 * scores::REACH_BAND);
        assert_eq!(
            zoom.lines
                .iter()
                .filter(|l| l.kind == Kind::BandEdge)
                .count(),
            2
        );
        assert!(plan.notes.iter().any(|(_, s)| s.contains("true p, v")));
        let pz = &plan.panels[6];
        assert!(pz.x_range.1 <= PHASE_ZOOM);
    }

    #[test]
    fn holds_are_shaded_and_left_out_of_the_phase_portrait() {
        let d = data(3);
        let plan = runs_plan(&series(&d), "t");
        for p in &plan.panels[..5] {
            assert_eq!(p.holds.len(), 3, "{}", p.title);
            assert!((p.holds[0].1 - 0.1).abs() < 1e-12);
        }
        let phase: Vec<_> = plan.panels[5]
            .lines
            .iter()
            .filter(|l| l.kind == Kind::Phase)
            .collect();
        assert_eq!(
            phase.len(),
            3,
            "one controlled segment per run, not the hold"
        );
        assert!(phase.iter().all(|l| l.pts.len() == 390));
        assert!(plan.entries.iter().any(|e| e.label.starts_with("hold")));
    }

    #[test]
    fn clipping_keeps_what_is_inside() {
        let pieces = clip_polyline(
            &[
                (0.0, 0.0),
                (1.0, 2.0),
                (2.0, 0.0),
                (3.0, f64::NAN),
                (4.0, 0.0),
                (5.0, 0.0),
            ],
            (0.0, 10.0),
            (-1.0, 1.0),
        );
        assert_eq!(pieces.len(), 3, "{pieces:?}");
        assert_eq!(pieces[0], vec![(0.0, 0.0), (0.5, 1.0)]);
        assert_eq!(pieces[1], vec![(1.5, 1.0), (2.0, 0.0)]);
        assert_eq!(pieces[2], vec![(4.0, 0.0), (5.0, 0.0)]);
    }

    #[test]
    fn the_predictor_grid_has_a_cell_for_every_run() {
        for n in [1, 4, 5, 12, 13] {
            let (w, h, cells) = predictor_grid(n);
            assert_eq!(cells.len(), n);
            let fig = Rect { x: 0, y: 0, w, h };
            for (k, c) in cells.iter().enumerate() {
                assert!(fig.contains(c));
                assert!(cells[k + 1..].iter().all(|d| !d.overlaps(c)));
            }
        }
    }
}
