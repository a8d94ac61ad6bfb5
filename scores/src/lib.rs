//! Sliding-accuracy scores of a run (SPEC §7), computed from plain per-tick series so that
//! simulations, recorded trials and counterfactual replays are scored by the same code.
//!
//! A run with several set-points is cut into segments at each change of `p_d`; each
//! segment is scored on its own, with times measured from the segment's first tick.
//!
//! A segment in which the controller was never in charge (every tick recorded while not
//! engaged, or with the command forced by the safety layer: the one-tick hold a recorded
//! trial starts with, the wait before the operator engages) is a **hold**
//! ([`SegmentScores::hold`]): it has no scores, is shown as a hold and is left out of
//! means and verdicts.

use serde::{Deserialize, Serialize};

/// Width of the reaching band: `|sigma| <= 0.01 rad` ends the reaching phase.
pub const REACH_BAND: f64 = 0.01;
/// Settling band: 0.5° [rad].
pub const SETTLE_BAND: f64 = std::f64::consts::PI / 360.0;

/// Per-tick series of one run (all slices the same length).
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    /// Tick times [s].
    pub t: &'a [f64],
    /// Position [rad]: the plant's true one in simulation, the measured one in a trial.
    pub p: &'a [f64],
    /// Velocity [rad/s], likewise.
    pub v: &'a [f64],
    /// Set-point [rad].
    pub p_d: &'a [f64],
    /// Command sent [-].
    pub u: &'a [f64],
    /// Predicted position `p_hat` [rad].
    pub p_hat: &'a [f64],
    /// Predictor horizon `n` in ticks.
    pub horizon: usize,
    /// Switching-surface time constant `H` [s].
    pub h: f64,
}

/// The scores of one set-point segment (SPEC §7). `None` where undefined.
///
/// A hold ([`SegmentScores::hold`]) has no scores: `None`, and 0 for the scores that are
/// always defined, which [`SegmentScores::fields`] reports as `None` too.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SegmentScores {
    /// Segment index (0 for the first set-point).
    pub segment: usize,
    /// Set-point of the segment [rad].
    pub p_d: f64,
    /// The controller was never in charge during the segment (not engaged, or overridden,
    /// on every tick): a hold, not scored.
    #[serde(default)]
    pub hold: bool,
    /// Time from the segment's start to the first tick with `|sigma| <= 0.01` [s].
    pub t_reach: Option<f64>,
    /// Time from the segment's start after which `|sigma| <= 0.01` holds to its end [s].
    #[serde(default)]
    pub t_sliding: Option<f64>,
    /// RMS of `sigma` from `t_reach` to the segment's end [rad] (primary score).
    pub sigma_rms: Option<f64>,
    /// Max `|sigma|` over the same ticks [rad].
    pub sigma_max: Option<f64>,
    /// Max of `sign(p_d - p_0) sigma` over the same ticks [rad].
    pub penetration: Option<f64>,
    /// `|p_K - p_d|` at the segment's last tick [rad].
    pub final_error: f64,
    /// Time from the segment's start after which `|p - p_d|` stays within 0.5° [s].
    pub settle_time: Option<f64>,
    /// Max of `sign(p_d - p_0)(p - p_d)`, floored at 0 [rad].
    pub overshoot: f64,
    /// Total variation of `u` over the segment.
    pub u_tv: f64,
    /// Number of sign changes of `u` over the segment.
    pub u_sign_changes: u64,
    /// RMS of `p_hat_k - p_{k+n}` over the segment's ticks with `k + n` inside it [rad].
    pub pred_rmse: Option<f64>,
}

/// Error for series that cannot be scored.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreError(pub String);

impl std::fmt::Display for ScoreError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ScoreError {}

/// Index ranges `[start, end]` (inclusive) of the set-point segments of `p_d`.
pub fn segments(p_d: &[f64]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    if p_d.is_empty() {
        return out;
    }
    let mut start = 0;
    for k in 1..p_d.len() {
        if p_d[k].to_bits() != p_d[k - 1].to_bits() {
            out.push((start, k - 1));
            start = k;
        }
    }
    out.push((start, p_d.len() - 1));
    out
}

/// Scores every set-point segment of a run in which the controller was always in charge.
pub fn score(s: &Series) -> Result<Vec<SegmentScores>, ScoreError> {
    score_engaged(s, None)
}

/// Scores every set-point segment of a run; `engaged[k]` says whether the controller was
/// in charge at tick `k` (engaged and not overridden; `None`: on every tick). A segment
/// with no engaged tick is a hold.
pub fn score_engaged(
    s: &Series,
    engaged: Option<&[bool]>,
) -> Result<Vec<SegmentScores>, ScoreError> {
    let n = s.t.len();
    if let Some(e) = engaged {
        if e.len() != n {
            return Err(ScoreError(format!(
                "series `engaged` has {} samples, `t` has {n}",
                e.len()
            )));
        }
    }
    for (name, len) in [
        ("p", s.p.len()),
        ("v", s.v.len()),
        ("p_d", s.p_d.len()),
        ("u", s.u.len()),
        ("p_hat", s.p_hat.len()),
    ] {
        if len != n {
            return Err(ScoreError(format!(
                "series `{name}` has {len} samples, `t` has {n}"
            )));
        }
    }
    if n == 0 {
        return Err(ScoreError("no ticks to score".into()));
    }
    Ok(segments(s.p_d)
        .into_iter()
        .enumerate()
        .map(|(i, (a, b))| {
            if engaged.is_some_and(|e| !e[a..=b].iter().any(|&x| x)) {
                SegmentScores::hold(i, s.p_d[a])
            } else {
                score_segment(s, i, a, b)
            }
        })
        .collect())
}

fn rms(sum_sq: f64, count: usize) -> Option<f64> {
    (count > 0).then(|| (sum_sq / count as f64).sqrt())
}

fn score_segment(s: &Series, segment: usize, a: usize, b: usize) -> SegmentScores {
    let p_d = s.p_d[a];
    let t0 = s.t[a];
    let dir = (p_d - s.p[a]).signum();
    let dir = if p_d == s.p[a] { 0.0 } else { dir };
    let sigma = |k: usize| s.p[k] - p_d + s.h * s.v[k];

    let reach = (a..=b).find(|&k| sigma(k).abs() <= REACH_BAND);
    let (mut sum_sq, mut smax, mut pen) = (0.0, 0.0f64, f64::NEG_INFINITY);
    if let Some(r) = reach {
        for k in r..=b {
            let sg = sigma(k);
            sum_sq += sg * sg;
            smax = smax.max(sg.abs());
            pen = pen.max(dir * sg);
        }
    }
    let reached = reach.map(|r| b - r + 1).unwrap_or(0);
    // NaN is outside the band.
    let inside = |k: usize| sigma(k).abs() <= REACH_BAND;
    let last_outside = (a..=b).rev().find(|&k| !inside(k));
    let t_sliding = match last_outside {
        None => Some(0.0),
        Some(k) if k < b => Some(s.t[k + 1] - t0),
        Some(_) => None,
    };

    let mut overshoot = 0.0f64;
    let mut last_out = None;
    for k in a..=b {
        let e = s.p[k] - p_d;
        overshoot = overshoot.max(dir * e);
        if e.abs() > SETTLE_BAND {
            last_out = Some(k);
        }
    }
    let settle_time = match last_out {
        None => Some(0.0),
        Some(k) if k < b => Some(s.t[k + 1] - t0),
        Some(_) => None,
    };

    let mut u_tv = 0.0;
    let mut changes = 0;
    for k in a + 1..=b {
        u_tv += (s.u[k] - s.u[k - 1]).abs();
        if s.u[k] * s.u[k - 1] < 0.0 {
            changes += 1;
        }
    }

    let (mut pe_sq, mut pe_n) = (0.0, 0);
    for k in a..=b {
        let j = k + s.horizon;
        if j > b {
            break;
        }
        if s.p_hat[k].is_finite() {
            let e = s.p_hat[k] - s.p[j];
            pe_sq += e * e;
            pe_n += 1;
        }
    }

    SegmentScores {
        segment,
        p_d,
        hold: false,
        t_reach: reach.map(|r| s.t[r] - t0),
        t_sliding,
        sigma_rms: rms(sum_sq, reached),
        sigma_max: reach.map(|_| smax),
        penetration: reach.map(|_| pen),
        final_error: (s.p[b] - p_d).abs(),
        settle_time,
        overshoot,
        u_tv,
        u_sign_changes: changes,
        pred_rmse: rms(pe_sq, pe_n),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Columns `t, p, v, p_d, u` of a hand-made run.
    type Run = (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>);

    /// A hand-made run: first-order approach to the set-point.
    fn run() -> Run {
        let t: Vec<f64> = (0..=100).map(|k| k as f64 * 0.1).collect();
        let p: Vec<f64> = t.iter().map(|t| 1.0 - (-t).exp()).collect();
        let v: Vec<f64> = t.iter().map(|t| (-t).exp()).collect();
        let p_d = vec![1.0; t.len()];
        let u: Vec<f64> = t.iter().map(|t| (-t).exp() * (t * 3.0).cos()).collect();
        (t, p, v, p_d, u)
    }

    #[test]
    fn scores_a_known_run() {
        let (t, p, v, p_d, u) = run();
        let s = Series {
            t: &t,
            p: &p,
            v: &v,
            p_d: &p_d,
            u: &u,
            p_hat: &p,
            horizon: 0,
            h: 1.0,
        };
        let sc = score(&s).unwrap();
        assert_eq!(sc.len(), 1);
        let sc = sc[0];
        // sigma = p - 1 + v = 0 exactly on this trajectory: reached at once.
        assert_eq!(sc.t_reach, Some(0.0));
        assert!(sc.sigma_rms.unwrap() < 1e-15);
        assert_eq!(sc.overshoot, 0.0);
        assert!((sc.final_error - (-10.0f64).exp()).abs() < 1e-15);
        // |p - 1| = e^-t <= 0.5° from t = ln(1/0.0087266) = 4.741 s: next tick is 4.8 s.
        assert!((sc.settle_time.unwrap() - 4.8).abs() < 1e-9);
        assert_eq!(sc.pred_rmse, Some(0.0));
        assert!(sc.u_sign_changes > 0);
    }

    #[test]
    fn never_reaching_is_null() {
        let t = vec![0.0, 0.1, 0.2];
        let p = vec![0.0; 3];
        let z = vec![0.0; 3];
        let p_d = vec![1.0; 3];
        let s = Series {
            t: &t,
            p: &p,
            v: &z,
            p_d: &p_d,
            u: &z,
            p_hat: &p,
            horizon: 5,
            h: 1.5,
        };
        let sc = score(&s).unwrap()[0];
        assert_eq!(sc.t_reach, None);
        assert_eq!(sc.sigma_rms, None);
        assert_eq!(sc.sigma_max, None);
        assert_eq!(sc.settle_time, None);
        assert_eq!(sc.pred_rmse, None);
        assert_eq!(sc.final_error, 1.0);
    }

    #[test]
    fn segments_split_on_setpoint_changes() {
        assert_eq!(
            segments(&[1.0, 1.0, 2.0, 2.0, 0.5]),
            vec![(0, 1), (2, 3), (4, 4)]
        );
        let t = vec![0.0, 0.1, 0.2, 0.3];
        let p = vec![0.0, 1.2, 1.0, 0.9];
        let z = vec![0.0; 4];
        let p_d = vec![1.0, 1.0, 0.0, 0.0];
        let u = vec![1.0, -1.0, 0.5, 0.5];
        let s = Series {
            t: &t,
            p: &p,
            v: &z,
            p_d: &p_d,
            u: &u,
            p_hat: &p,
            horizon: 0,
            h: 1.0,
        };
        let sc = score(&s).unwrap();
        assert_eq!(sc.len(), 2);
        assert!((sc[0].overshoot - 0.2).abs() < 1e-12);
        assert_eq!(sc[0].u_sign_changes, 1);
        assert_eq!(sc[0].u_tv, 2.0);
        assert_eq!(sc[1].t_reach, None);
        assert!((sc[1].final_error - 0.9).abs() < 1e-12);
        let bad = Series { u: &u[..2], ..s };
        assert!(score(&bad).unwrap_err().0.contains("`u`"));
    }

    #[test]
    fn t_sliding_is_the_last_entry_into_the_band() {
        // h = 0: sigma = p - p_d. In the band at tick 1, out at tick 3, in from tick 4.
        let t: Vec<f64> = (0..7).map(|k| k as f64 * 0.1).collect();
        let p = vec![0.5, 0.995, 1.0, 1.02, 1.005, 1.0, 1.0];
        let z = vec![0.0; 7];
        let p_d = vec![1.0; 7];
        let s = Series {
            t: &t,
            p: &p,
            v: &z,
            p_d: &p_d,
            u: &z,
            p_hat: &p,
            horizon: 0,
            h: 0.0,
        };
        let sc = score(&s).unwrap()[0];
        assert!((sc.t_reach.unwrap() - 0.1).abs() < 1e-12);
        assert!((sc.t_sliding.unwrap() - 0.4).abs() < 1e-12);
        let p_out = vec![0.5, 0.995, 1.0, 1.02, 1.005, 1.0, 1.5];
        let sc = score(&Series { p: &p_out, ..s }).unwrap()[0];
        assert_eq!(sc.t_sliding, None);
        assert!(SegmentScores::keys().contains(&"t_sliding"));
    }

    #[test]
    fn a_segment_never_engaged_is_a_hold_without_scores() {
        let t = vec![0.0, 0.1, 0.2, 0.3];
        let p = vec![0.0, 0.0, 0.5, 1.0];
        let z = vec![0.0; 4];
        let p_d = vec![0.0, 1.0, 1.0, 1.0];
        let s = Series {
            t: &t,
            p: &p,
            v: &z,
            p_d: &p_d,
            u: &z,
            p_hat: &p,
            horizon: 0,
            h: 0.0,
        };
        let sc = score_engaged(&s, Some(&[false, false, true, true])).unwrap();
        assert!(sc[0].hold && !sc[1].hold);
        assert!(sc[0]
            .fields()
            .iter()
            .all(|(k, v)| *k == "p_d" || v.is_none()));
        assert_eq!(sc[0].table_row()[2], "hold");
        assert_eq!(sc[1].fields(), score(&s).unwrap()[1].fields());
        assert!(score_engaged(&s, Some(&[true])).is_err());
    }
}

/// Plain-text tables for terminal output (aligned columns, right-aligned numbers).
pub mod table {
    /// Formats `rows` under `headers` as an aligned text table, with a rule of dashes
    /// under the headers.
    pub fn render(headers: &[&str], rows: &[Vec<String>]) -> String {
        let mut all: Vec<Vec<String>> = vec![headers.iter().map(|h| h.to_string()).collect()];
        all.extend(rows.iter().cloned());
        let rule = widths(&all).iter().map(|w| "-".repeat(*w)).collect();
        all.insert(1, rule);
        aligned(&all)
    }

    /// The width of each column of `rows`: its longest cell, in characters.
    fn widths(rows: &[Vec<String>]) -> Vec<usize> {
        let n = rows.iter().map(Vec::len).max().unwrap_or(0);
        (0..n)
            .map(|c| {
                rows.iter()
                    .filter_map(|r| r.get(c))
                    .map(|x| x.chars().count())
                    .max()
                    .unwrap_or(0)
            })
            .collect()
    }

    /// Formats `rows` (the first is the header, if any) in aligned columns: the first
    /// column left-aligned, the others right-aligned, two spaces apart.
    pub fn aligned(rows: &[Vec<String>]) -> String {
        let widths = widths(rows);
        let mut out = String::new();
        for r in rows {
            let cells: Vec<String> = r
                .iter()
                .zip(&widths)
                .enumerate()
                .map(|(i, (c, w))| {
                    if i == 0 {
                        format!("{c:<w$}")
                    } else {
                        format!("{c:>w$}")
                    }
                })
                .collect();
            out.push_str(&cells.join("  "));
            out.push('\n');
        }
        out
    }

    /// A number in compact scientific-or-fixed form for tables; `-` for `None`.
    pub fn num(x: Option<f64>) -> String {
        match x {
            None => "-".to_string(),
            Some(0.0) => "0".to_string(),
            Some(v) if v.abs() >= 1e-3 && v.abs() < 1e5 => format!("{v:.5}"),
            Some(v) => format!("{v:.4e}"),
        }
    }
}

impl SegmentScores {
    /// Number of [`SegmentScores::fields`].
    pub const FIELDS: usize = 12;

    /// The scores as a JSON-ready map with exactly the SPEC §7 keys (plus `file` and
    /// `segment` added by the caller through `file`), `null` where undefined. A hold has
    /// only its `p_d`: every score is `None`.
    pub fn fields(&self) -> [(&'static str, Option<f64>); Self::FIELDS] {
        let mut f = self.raw_fields();
        if self.hold {
            for (k, v) in f.iter_mut() {
                if *k != "p_d" {
                    *v = None;
                }
            }
        }
        f
    }

    /// A hold segment at set-point `p_d`: no scores.
    pub fn hold(segment: usize, p_d: f64) -> Self {
        SegmentScores {
            segment,
            p_d,
            hold: true,
            t_reach: None,
            t_sliding: None,
            sigma_rms: None,
            sigma_max: None,
            penetration: None,
            final_error: 0.0,
            settle_time: None,
            overshoot: 0.0,
            u_tv: 0.0,
            u_sign_changes: 0,
            pred_rmse: None,
        }
    }

    /// The keys of [`SegmentScores::fields`], in order.
    pub fn keys() -> [&'static str; Self::FIELDS] {
        Self::hold(0, 0.0).raw_fields().map(|(k, _)| k)
    }

    fn raw_fields(&self) -> [(&'static str, Option<f64>); Self::FIELDS] {
        [
            ("p_d", Some(self.p_d)),
            ("t_reach", self.t_reach),
            ("t_sliding", self.t_sliding),
            ("sigma_rms", self.sigma_rms),
            ("sigma_max", self.sigma_max),
            ("penetration", self.penetration),
            ("final_error", Some(self.final_error)),
            ("settle_time", self.settle_time),
            ("overshoot", Some(self.overshoot)),
            ("u_tv", Some(self.u_tv)),
            ("u_sign_changes", Some(self.u_sign_changes as f64)),
            ("pred_rmse", self.pred_rmse),
        ]
    }

    /// Headers of [`SegmentScores::table_row`].
    pub const TABLE_HEADERS: [&'static str; Self::FIELDS + 1] = [
        "seg",
        "p_d",
        "t_reach",
        "t_slide",
        "sigma_rms",
        "sigma_max",
        "penetr",
        "final_err",
        "settle",
        "overshoot",
        "u_tv",
        "u_sc",
        "pred_rmse",
    ];

    /// One row of a text table: the segment and the [`SegmentScores::fields`] values; a
    /// hold shows `hold` in place of its scores.
    pub fn table_row(&self) -> Vec<String> {
        let mut row = vec![self.segment.to_string()];
        for (k, v) in self.fields() {
            row.push(if self.hold && k != "p_d" {
                if k == "t_reach" { "hold" } else { "" }.to_string()
            } else if k == "u_sign_changes" {
                self.u_sign_changes.to_string()
            } else {
                table::num(v)
            });
        }
        row
    }

    /// Whether the segment is scored (not a hold).
    pub fn scored(&self) -> bool {
        !self.hold
    }
}
