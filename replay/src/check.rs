//! Open-loop replay (`excavlog replay check`): the recorded inputs are fed tick by tick
//! into a controller and every output and internal variable is compared with what the log
//! recorded.
//!
//! Inputs per tick: the measured `p`, `v` and the set-point `p_d`; on ticks the safety
//! layer overrode (`overridden`, e.g. before the operator enabled or after a fault) the
//! controller is told the command actually sent ([`Controller::override_sent`]), so its
//! predictor holds what the machine really received, as on the machine. On other ticks it
//! keeps its own output (a modified controller's predictor holds its own commands).
//!
//! Comparison rule, per variable: a tick differs when `|a-b| > max(tol, tol*max(|a|,|b|))`;
//! NaN equals NaN (a faulted tick's internals are NaN); an infinity equals only itself.
//! With the default `tol = 0` any difference counts, which is bit-exactness up to the sign
//! of zero. A tick's `fault` field ORs the safety layer's bits with the controller's own
//! ([`controller::faults::NON_FINITE_INPUT`], the only one a controller sets): `fault` is
//! compared on that bit, on the ticks the safety layer did not override.

use crate::error::{guard, Result};
use crate::recording::Recording;
use controller::{Controller, Identity, TickInput, TickOutput};
use schema::pb;
use std::cell::Cell;

/// The variables compared, in report order.
pub const VARIABLES: [&str; 13] = [
    "u",
    "u_ctrl",
    "p_hat",
    "v_hat",
    "v_f",
    "v_s",
    "f_star",
    "f_lo",
    "f_hi",
    "f",
    "sigma",
    "sigma_hat",
    "fault",
];

/// The fault bits a controller sets itself (the safety layer sets the others).
pub const CONTROLLER_FAULT_BITS: u32 = controller::faults::NON_FINITE_INPUT;

/// Whether two values differ under tolerance `tol` (see the [module documentation](self)).
#[inline]
pub fn differs(a: f64, b: f64, tol: f64) -> bool {
    match (a.is_nan(), b.is_nan()) {
        (true, true) => return false,
        (true, false) | (false, true) => return true,
        _ => {}
    }
    if a.is_infinite() || b.is_infinite() {
        return a != b;
    }
    (a - b).abs() > tol.max(tol * a.abs().max(b.abs()))
}

/// Where a variable first differed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Divergence {
    /// Tick index.
    pub tick: u64,
    /// Tick time [s] as recorded.
    pub t: f64,
    /// The recorded value.
    pub recorded: f64,
    /// The replayed value.
    pub replayed: f64,
}

/// Differences of one variable over the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VarStats {
    /// Variable name (one of [`VARIABLES`]).
    pub name: &'static str,
    /// Largest `|a-b|` (infinite when a value was NaN or infinite on one side only).
    pub max_abs: f64,
    /// Largest `|a-b| / max(|a|,|b|)` (0 when both are 0).
    pub max_rel: f64,
    /// Ticks on which the variable differs.
    pub divergent_ticks: u64,
    /// The first of them.
    pub first: Option<Divergence>,
}

impl VarStats {
    fn new(name: &'static str) -> Self {
        Self {
            name,
            max_abs: 0.0,
            max_rel: 0.0,
            divergent_ticks: 0,
            first: None,
        }
    }

    #[inline]
    fn add(&mut self, tick: u64, t: f64, recorded: f64, replayed: f64, tol: f64) {
        let (a, b) = (recorded, replayed);
        if a.is_nan() && b.is_nan() {
            return;
        }
        let d = if a.is_finite() && b.is_finite() {
            (a - b).abs()
        } else if a == b {
            0.0
        } else {
            f64::INFINITY
        };
        if d > self.max_abs {
            self.max_abs = d;
        }
        let m = a.abs().max(b.abs());
        let r = if d == 0.0 {
            0.0
        } else if m.is_finite() {
            d / m
        } else {
            f64::INFINITY
        };
        if r > self.max_rel {
            self.max_rel = r;
        }
        if differs(a, b, tol) {
            self.divergent_ticks += 1;
            if self.first.is_none() {
                self.first = Some(Divergence {
                    tick,
                    t,
                    recorded,
                    replayed,
                });
            }
        }
    }
}

/// The result of replaying one controller open loop over a log.
#[derive(Debug, Clone)]
pub struct CheckReport {
    /// The log.
    pub file: String,
    /// How the variant is named (`the controller that ran` for the default).
    pub label: String,
    /// The replayed controller's identity.
    pub identity: Identity,
    /// Whether this is the controller that ran (same name, version and parameter hash).
    pub same_as_recorded: bool,
    /// The tolerance used.
    pub tol: f64,
    /// Ticks replayed.
    pub ticks: usize,
    /// Ticks the safety layer overrode.
    pub overridden: usize,
    /// Per-variable differences, in [`VARIABLES`] order.
    pub vars: Vec<VarStats>,
    /// Notes on the log (see [`Recording::warnings`]).
    pub warnings: Vec<String>,
}

impl CheckReport {
    /// True when no variable differs on any tick.
    pub fn equal(&self) -> bool {
        self.vars.iter().all(|v| v.divergent_ticks == 0)
    }

    /// The earliest divergence over all variables (ties: report order).
    pub fn first_divergence(&self) -> Option<(&'static str, Divergence)> {
        self.vars
            .iter()
            .filter_map(|v| v.first.map(|d| (v.name, d)))
            .min_by_key(|(_, d)| d.tick)
    }
}

/// The recorded and replayed values of every compared variable on one tick.
#[inline]
fn pairs(t: &pb::Tick, out: &TickOutput, sent: f64) -> [(f64, f64); 13] {
    [
        (t.u, sent),
        (t.u_ctrl, out.u),
        (t.p_hat, out.p_hat),
        (t.v_hat, out.v_hat),
        (t.v_f, out.v_f),
        (t.v_s, out.v_s),
        (t.f_star, out.f_star),
        (t.f_lo, out.f_lo),
        (t.f_hi, out.f_hi),
        (t.f, out.f),
        (t.sigma, out.sigma),
        (t.sigma_hat, out.sigma_hat),
        (
            f64::from(t.fault & CONTROLLER_FAULT_BITS),
            f64::from(out.fault & CONTROLLER_FAULT_BITS),
        ),
    ]
}

/// Replays `ctl` open loop over the recording and compares. The controller is reset
/// first. Does not allocate per tick. A panic of the controller is an error naming the
/// tick.
pub fn check(
    rec: &Recording,
    ctl: &mut dyn Controller,
    label: &str,
    tol: f64,
) -> Result<CheckReport> {
    let at = Cell::new(0);
    let what = format!("controller `{}` ({label})", ctl.identity().label());
    let vars = guard(rec.file(), &what, &at, || compare(rec, ctl, tol, &at))?;
    let identity = ctl.identity().clone();
    let ran = rec.identity();
    Ok(CheckReport {
        file: rec.file().to_string(),
        label: label.to_string(),
        same_as_recorded: identity.name == ran.name
            && identity.version == ran.version
            && identity.params_hash == ran.params_hash,
        identity,
        tol,
        ticks: rec.ticks().len(),
        overridden: rec.overridden_ticks(),
        vars: vars.to_vec(),
        warnings: rec.warnings.clone(),
    })
}

fn compare(rec: &Recording, ctl: &mut dyn Controller, tol: f64, at: &Cell<u64>) -> [VarStats; 13] {
    ctl.reset();
    let mut vars = VARIABLES.map(VarStats::new);
    let fault_idx = VARIABLES.len() - 1;
    for t in rec.ticks() {
        at.set(t.tick);
        let input = TickInput {
            p: t.p,
            v: t.v,
            p_d: t.p_d,
        };
        let (out, sent) =
            controller::tick_then_override(
                ctl,
                &input,
                |out| {
                    if t.overridden {
                        t.u
                    } else {
                        out.u
                    }
                },
            );
        for (i, (a, b)) in pairs(t, &out, sent).into_iter().enumerate() {
            if i == fault_idx && t.overridden {
                continue;
            }
            vars[i].add(t.tick, t.t, a, b, tol);
        }
    }
    vars
}

/// The report as JSON.
pub fn report_json(r: &CheckReport) -> serde_json::Value {
    use crate::variants::json_num;
    let first = r.first_divergence().map(|(name, d)| {
        serde_json::json!({
            "variable": name,
            "tick": d.tick,
            "t": json_num(d.t),
        })
    });
    let vars: Vec<serde_json::Value> = r
        .vars
        .iter()
        .map(|v| {
            serde_json::json!({
                "variable": v.name,
                "max_abs": json_num(v.max_abs),
                "max_rel": json_num(v.max_rel),
                "divergent_ticks": v.divergent_ticks,
                "first_divergent_tick": v.first.map(|d| d.tick),
                "first_divergent_t": v.first.map(|d| json_num(d.t)),
                "recorded": v.first.map(|d| json_num(d.recorded)),
                "replayed": v.first.map(|d| json_num(d.replayed)),
            })
        })
        .collect();
    serde_json::json!({
        "file": r.file,
        "label": r.label,
        "controller": {
            "name": r.identity.name,
            "version": r.identity.version,
            "params_hash": r.identity.params_hash,
            "params": r.identity.params,
        },
        "same_as_recorded": r.same_as_recorded,
        "tol": r.tol,
        "ticks": r.ticks,
        "overridden_ticks": r.overridden,
        "equal": r.equal(),
        "first_divergence": first,
        "variables": vars,
        "warnings": r.warnings,
    })
}

/// The report as text: a verdict line and one row per variable.
pub fn report_text(r: &CheckReport) -> String {
    use scores::table::{num, render};
    let ran = if r.same_as_recorded && r.label != "the controller that ran" {
        ", the controller that ran"
    } else {
        ""
    };
    let tol = if r.tol == 0.0 {
        "0 (bit-exact)".to_string()
    } else {
        format!("{}", r.tol)
    };
    let mut s = format!(
        "{}: {} ({}{ran}), tol {tol}\n",
        r.file,
        r.label,
        r.identity.label()
    );
    for w in &r.warnings {
        s.push_str(&format!("warning: {w}\n"));
    }
    match r.first_divergence() {
        None => s.push_str(&format!(
            "EQUAL: {} ticks ({} overridden), every output and internal variable matches\n",
            r.ticks, r.overridden
        )),
        Some((name, d)) => s.push_str(&format!(
            "DIVERGENT: first at tick {} (t = {:.3} s) in `{name}`: recorded {}, replayed {}\n",
            d.tick, d.t, d.recorded, d.replayed
        )),
    }
    let rows: Vec<Vec<String>> = r
        .vars
        .iter()
        .map(|v| {
            vec![
                v.name.to_string(),
                num(Some(v.max_abs)),
                num(Some(v.max_rel)),
                v.divergent_ticks.to_string(),
                v.first.map_or("-".into(), |d| d.tick.to_string()),
                v.first.map_or("-".into(), |d| format!("{:.3}", d.t)),
            ]
        })
        .collect();
    s.push_str(&render(
        &[
            "variable",
            "max_abs",
            "max_rel",
            "divergent",
            "first_tick",
            "first_t",
        ],
        &rows,
    ));
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::differs;

    #[test]
    fn tolerance_rule() {
        assert!(!differs(1.0, 1.0, 0.0));
        assert!(differs(1.0, 1.0 + f64::EPSILON, 0.0));
        assert!(!differs(0.0, -0.0, 0.0));
        assert!(!differs(f64::NAN, f64::NAN, 0.0));
        assert!(differs(f64::NAN, 0.0, 1.0));
        assert!(differs(1.0, f64::NAN, 1e9));
        assert!(!differs(f64::INFINITY, f64::INFINITY, 0.0));
        assert!(differs(f64::INFINITY, 1e300, 0.5));
        assert!(differs(f64::INFINITY, f64::NEG_INFINITY, 0.5));
        // Absolute floor for small values, relative for large ones.
        assert!(!differs(1e-12, 2e-12, 1e-9));
        assert!(differs(1e-6, 3e-6, 1e-9));
        assert!(!differs(1e6, 1e6 + 1e-4, 1e-9));
        assert!(differs(1e6, 1e6 + 1e-2, 1e-9));
        // Exactly at the threshold is not a difference (strictly greater counts).
        assert!(!differs(0.0, 0.5, 0.5));
        assert!(differs(0.0, 0.5000001, 0.5));
    }
}
