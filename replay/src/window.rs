//! Scoring of counterfactual runs (SPEC §7) on a common window.
//!
//! A variant that reaches the sliding band later than another is scored by `sigma_rms`
//! over fewer ticks; to compare fairly, the window-dependent scores (`sigma_rms`,
//! `sigma_max`, `penetration`) of every variant are computed from the baseline's reaching
//! tick to the end of each set-point segment. The other scores do not depend on the
//! window; `t_reach` stays the variant's own. Each run is scored with its own `H` and
//! predictor horizon, on the plant's true `p`, `v`.

use scores::{segments, SegmentScores, REACH_BAND};

pub use runlog::Columns;

/// Scores of a run on another run's window (implemented for [`Columns`]).
pub trait WindowScores {
    /// The reaching tick (index) of every set-point segment, `None` where the band is
    /// never reached.
    fn reach_ticks(&self) -> Vec<Option<usize>>;
    /// Scores with the window-dependent scores computed from `window[i]` (a tick index,
    /// normally the baseline's reaching tick) to the end of segment `i`; `None` windows
    /// give `None` scores. Segments beyond `window` keep their own window.
    fn score_in_window(&self, window: &[Option<usize>]) -> Vec<SegmentScores>;
}

fn sigma(c: &Columns, k: usize, p_d: f64) -> f64 {
    c.p[k] - p_d + c.h * c.v[k]
}

impl WindowScores for Columns {
    fn reach_ticks(&self) -> Vec<Option<usize>> {
        segments(&self.p_d)
            .into_iter()
            .map(|(a, b)| {
                let p_d = self.p_d[a];
                (a..=b).find(|&k| sigma(self, k, p_d).abs() <= REACH_BAND)
            })
            .collect()
    }

    fn score_in_window(&self, window: &[Option<usize>]) -> Vec<SegmentScores> {
        let mut own = self.score_own();
        for ((seg, (a, b)), w) in own.iter_mut().zip(segments(&self.p_d)).zip(window) {
            let p_d = self.p_d[a];
            let dir = if p_d == self.p[a] {
                0.0
            } else {
                (p_d - self.p[a]).signum()
            };
            match w.filter(|&r| r >= a && r <= b) {
                Some(r) => {
                    let (mut sq, mut mx, mut pen) = (0.0, 0.0f64, f64::NEG_INFINITY);
                    for k in r..=b {
                        let s = sigma(self, k, p_d);
                        sq += s * s;
                        mx = mx.max(s.abs());
                        pen = pen.max(dir * s);
                    }
                    seg.sigma_rms = Some((sq / (b - r + 1) as f64).sqrt());
                    seg.sigma_max = Some(mx);
                    seg.penetration = Some(pen);
                }
                None => {
                    seg.sigma_rms = None;
                    seg.sigma_max = None;
                    seg.penetration = None;
                }
            }
        }
        own
    }
}

/// `a / b` for two scores, `None` when either is undefined or `b` is 0.
pub fn ratio(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b != 0.0 && a.is_finite() && b.is_finite() => Some(a / b),
        (Some(a), Some(b)) if a == 0.0 && b == 0.0 => Some(1.0),
        _ => None,
    }
}

/// Mean over the scored segments (holds left out) of a score (`None` if any of them
/// lacks it, or none is scored): the single figure sweeps rank by.
pub fn mean_over_segments(
    segs: &[SegmentScores],
    f: impl Fn(&SegmentScores) -> Option<f64>,
) -> Option<f64> {
    let mut s = 0.0;
    let mut n = 0usize;
    for x in segs.iter().filter(|x| !x.hold) {
        s += f(x)?;
        n += 1;
    }
    (n > 0).then(|| s / n as f64)
}

/// Whether the run reached the sliding band (on its own: its `t_reach`) in every scored
/// segment (holds left out); a run of holds only has reached nothing.
pub fn reached_every_segment(segs: &[SegmentScores]) -> bool {
    let mut scored = segs.iter().filter(|x| !x.hold).peekable();
    scored.peek().is_some() && scored.all(|x| x.t_reach.is_some())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    fn cols() -> Columns {
        // Two segments: approach 1.0 then 0.0; sigma with h = 0 is p - p_d.
        let p = vec![0.0, 0.5, 0.995, 1.0, 1.0, 0.5, 0.004, 0.0];
        let n = p.len();
        Columns {
            t: (0..n).map(|k| k as f64 * 0.01).collect(),
            v: vec![0.0; n],
            p_d: vec![1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0],
            u: vec![0.0; n],
            p_hat: p.clone(),
            p,
            engaged: Vec::new(),
            horizon: 0,
            h: 0.0,
        }
    }

    #[test]
    fn own_window_equals_scores_crate_and_baseline_window_moves() {
        let c = cols();
        let own = c.score_own();
        assert_eq!(c.reach_ticks(), vec![Some(2), Some(6)]);
        // The own window, given explicitly, changes nothing.
        assert_eq!(c.score_in_window(&c.reach_ticks()), own);
        // An earlier window includes the larger errors.
        let w = c.score_in_window(&[Some(1), Some(5)]);
        assert!(w[0].sigma_rms.unwrap() > own[0].sigma_rms.unwrap());
        assert_eq!(w[0].sigma_max, Some(0.5));
        assert_eq!(w[0].t_reach, own[0].t_reach);
        let none = c.score_in_window(&[None, Some(6)]);
        assert_eq!(none[0].sigma_rms, None);
        assert_eq!(none[1], own[1]);
    }

    #[test]
    fn holds_are_left_out_of_means() {
        let mut c = cols();
        let all = c.score_own();
        c.engaged = vec![false, false, false, false, true, true, true, true];
        let s = c.score_own();
        assert!(s[0].hold && !s[1].hold);
        assert_eq!(
            mean_over_segments(&s, |x| x.sigma_rms),
            all[1].sigma_rms,
            "the hold's figures do not dilute the mean"
        );
        assert!(reached_every_segment(&s));
        c.engaged = vec![false; 8];
        assert!(!reached_every_segment(&c.score_own()));
        assert_eq!(mean_over_segments(&c.score_own(), |x| x.sigma_rms), None);
    }

    #[test]
    fn ratios() {
        assert_eq!(ratio(Some(2.0), Some(4.0)), Some(0.5));
        assert_eq!(ratio(Some(0.0), Some(0.0)), Some(1.0));
        assert_eq!(ratio(Some(1.0), Some(0.0)), None);
        assert_eq!(ratio(None, Some(1.0)), None);
    }
}
