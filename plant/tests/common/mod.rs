//! Helpers of the `swing-compressible` findings and report: the project's controller in
//! the paper's settings, closed-loop runs and their scores, the velocity-fluctuation
//! measure.

#![allow(dead_code, clippy::unwrap_used)] // each test binary uses a part; tests may panic

use controller::{Smc, SmcParams};
use plant::{run_closed_loop, CompressibleParams, Setting, SwingCompressible, Trace};
use scores::{score, SegmentScores, Series};

/// Set-point of the paper's trials [rad] (90°).
pub const P_D: f64 = std::f64::consts::FRAC_PI_2;
/// Switching-surface time constant of the paper's trials [s].
pub const H: f64 = 1.5;

/// Scores a run on the machine's true angle and velocity (SPEC §7).
pub fn scores_of(tr: &Trace) -> SegmentScores {
    let col = |f: fn(&plant::TickRecord) -> f64| tr.ticks.iter().map(f).collect::<Vec<_>>();
    let (t, p, v) = (col(|r| r.t), col(|r| r.plant.x_c), col(|r| r.plant.w_c));
    let (pd, u, ph) = (
        col(|r| r.input.p_d),
        col(|r| r.u_sent),
        col(|r| r.out.p_hat),
    );
    let s = Series {
        t: &t,
        p: &p,
        v: &v,
        p_d: &pd,
        u: &u,
        p_hat: &ph,
        horizon: tr.horizon,
        h: H,
    };
    score(&s).unwrap()[0]
}

/// The controller of `setting` for the machine's `J_cab`, `J_up` (SPEC §5), `T = 10 ms`,
/// `H = 1.5 s`, Table 1 as its nominal model.
pub fn controller(params: &CompressibleParams, setting: Setting, td_hat: f64) -> Smc {
    let (j_cab, j_up) = (params.j_cab, params.j_up);
    let (m_c, m_p) = match setting {
        Setting::A => (j_cab, j_cab),
        Setting::B => (j_cab, j_up),
        Setting::C => (j_up, j_up),
    };
    Smc::new(SmcParams {
        m_c,
        m_p,
        td_hat,
        h: H,
        ..SmcParams::default()
    })
    .unwrap()
}

/// A closed-loop run of `secs` seconds to 90° on the machine (seed 1) and its scores.
pub fn run_setting(
    params: &CompressibleParams,
    setting: Setting,
    td_hat: f64,
    secs: f64,
) -> (Trace, SegmentScores) {
    let mut m = SwingCompressible::new(*params, 1).unwrap();
    let mut c = controller(params, setting, td_hat);
    let tr = run_closed_loop(
        &mut m,
        &mut c,
        (secs / 0.01).round() as u64,
        |_| P_D,
        |_| {},
    );
    assert_eq!(m.solver_stats().unconverged, 0);
    let s = scores_of(&tr);
    (tr, s)
}

/// Velocity fluctuation over `[t0, t1]` [rad/s]: the RMS, about its least-squares line,
/// of the velocity's departure from what the switching surface asks,
/// `v - (p_d - p)/H = sigma/H`, on the machine's true state. The line removes the slow
/// drift of the sliding offset; what remains is the oscillation of `v` about the
/// surface's velocity.
pub fn fluctuation(tr: &Trace, h: f64, t0: f64, t1: f64) -> f64 {
    let pts: Vec<(f64, f64)> = tr
        .ticks
        .iter()
        .filter(|r| r.t >= t0 - 1e-9 && r.t <= t1 + 1e-9)
        .map(|r| (r.t, (r.plant.x_c - r.input.p_d + h * r.plant.w_c) / h))
        .collect();
    let n = pts.len() as f64;
    let (mt, my) = (
        pts.iter().map(|p| p.0).sum::<f64>() / n,
        pts.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxy: f64 = pts.iter().map(|p| (p.0 - mt) * (p.1 - my)).sum();
    let sxx: f64 = pts.iter().map(|p| (p.0 - mt) * (p.0 - mt)).sum();
    let slope = sxy / sxx;
    let ss: f64 = pts
        .iter()
        .map(|p| (p.1 - my - slope * (p.0 - mt)).powi(2))
        .sum();
    (ss / n).sqrt()
}
