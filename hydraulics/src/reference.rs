//! Slow reference implementations used to cross-check the closed forms (tests, benchmarks).
//!
//! Not for the hot path: plain bisection on the defining relation of Γ_s.

use crate::Actuator;

/// Γ_s(η, v, u) by bisection on `φ(f) = f - Γ(v + η f, u)`, which is strictly increasing
/// in `f` (slope at least 1). Converges to the last representable bracket.
pub fn gamma_s_bisect(act: &Actuator, eta: f64, v: f64, u: f64) -> f64 {
    // Sign of φ(f): negative, zero (f inside the set Γ(w)), or positive.
    let phi = |f: f64| -> f64 {
        let w = v + eta * f;
        let g = act.gamma(w, u);
        if f < g.lo {
            f - g.lo
        } else if f > g.hi {
            f - g.hi
        } else {
            0.0
        }
    };
    let margin = 1.0;
    let mut lo = -act.f_rm() - margin;
    let mut hi = act.f_hm() + margin;
    for _ in 0..400 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        let s = phi(mid);
        if s == 0.0 {
            return mid;
        } else if s < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}
