//! `--bless`: what changed between the manifest and what the logs give now, and the
//! rewrite of the manifest (refused while any log has an error or a divergence).

use super::{write_atomic, Case, CiOptions, Entry, ExpectedFidelity, LogResult, Manifest, Status};
use crate::error::Result;
use std::path::Path;

/// What `--bless` did (see [`CiReport`](super::CiReport)).
#[derive(Debug, Default)]
pub(super) struct Blessing {
    /// Every expectation that changed.
    pub changes: Vec<String>,
    /// Whether the manifest was rewritten.
    pub blessed: bool,
    /// The errors and divergences that stopped it.
    pub refused: Vec<String>,
    /// Regressed cases not written.
    pub unblessed: usize,
}

/// `--bless`: decides what may be written, rewrites the manifest at `mpath` from what the
/// logs give now (`logs`, one per entry of `entries`) and marks the blessed cases.
pub(super) fn bless(
    manifest: &Manifest,
    mpath: &Path,
    entries: &[(Entry, bool)],
    logs: &mut [LogResult],
    opts: &CiOptions,
) -> Result<Blessing> {
    let mut changes = Vec::new();
    let mut blessed = false;
    let mut refused = Vec::new();
    // What cannot be blessed: errors, divergences, unlisted files that went missing.
    for r in logs.iter() {
        for c in &r.cases {
            let divergence = c.name == "open_loop" && c.status == Status::Fail;
            if c.status == Status::Error || divergence {
                refused.push(format!(
                    "{} {}: {}",
                    r.file,
                    c.name,
                    c.details.first().map_or(c.summary.as_str(), String::as_str)
                ));
            }
        }
    }
    // Regressions (worse than expected beyond tolerance) need --accept-regressions;
    // a log new to the manifest or without expectations has nothing to regress from.
    let regressed = |c: &Case| {
        c.status == Status::Fail
            && c.name != "open_loop"
            && c.name != "manifest"
            && !c.name.starts_with("candidate ")
            && c.details
                .iter()
                .any(|d| !d.contains("(run --bless)") && !d.contains("(improved"))
    };
    let mut unblessed = logs
        .iter()
        .flat_map(|r| &r.cases)
        .filter(|c| regressed(c))
        .count();
    let mut next = manifest.clone();
    next.logs.clear();
    for ((old, listed), r) in entries.iter().zip(logs.iter()) {
        if let Some(a) = &r.actual {
            describe_changes(&mut changes, old, a, *listed);
            next.logs.push(a.clone());
        } else {
            next.logs.push(old.clone());
        }
    }
    let write = refused.is_empty() && (unblessed == 0 || opts.accept_regressions);
    if write && next != *manifest {
        write_atomic(mpath, next.to_toml()?.as_bytes())?;
        blessed = true;
    }
    if write {
        unblessed = 0;
        for r in logs.iter_mut() {
            for c in &mut r.cases {
                let blessable = c.name != "open_loop" && !c.name.starts_with("candidate ");
                if !blessable || c.status == Status::Error {
                    continue;
                }
                if regressed(c) {
                    // Accepted on purpose: still shown as what it is.
                    c.status = Status::Pass;
                    c.summary = "regression blessed".into();
                    for d in &mut c.details {
                        d.insert_str(0, "accepted: ");
                    }
                } else if c.status == Status::Fail || !c.details.is_empty() {
                    c.status = Status::Pass;
                    c.summary = "blessed".into();
                    // What changed is listed once, in `changes`.
                    c.details.clear();
                }
            }
            r.cases.retain(|c| c.name != "manifest");
        }
    }
    Ok(Blessing {
        changes,
        blessed,
        refused,
        unblessed,
    })
}

/// Appends to `out` every expectation of `old` that `new` changes (`listed`: whether the
/// log was in the manifest).
fn describe_changes(out: &mut Vec<String>, old: &Entry, new: &Entry, listed: bool) {
    if !listed {
        out.push(format!("{}: added to the manifest", new.file));
    }
    for (what, e, a) in [
        ("recorded", &old.recorded, &new.recorded),
        ("closed loop", &old.closed_loop, &new.closed_loop),
    ] {
        if e.len() != a.len() {
            out.push(format!(
                "{}: {what}: {} -> {} segments",
                new.file,
                e.len(),
                a.len()
            ));
            for y in a {
                let vals: Vec<String> = y
                    .fields()
                    .into_iter()
                    .map(|(k, v)| {
                        format!("{k} {}", v.map_or("-".to_string(), |v| format!("{v:.6}")))
                    })
                    .collect();
                out.push(format!(
                    "{}: {what} seg {}: {}",
                    new.file,
                    y.segment,
                    vals.join(", ")
                ));
            }
            continue;
        }
        for (x, y) in e.iter().zip(a) {
            if x.hold != y.hold {
                let w = |h: bool| if h { "a hold" } else { "scored" };
                out.push(format!(
                    "{}: {what} seg {}: {} -> {}",
                    new.file,
                    y.segment,
                    w(x.hold),
                    w(y.hold)
                ));
                continue;
            }
            for ((k, xv), (_, yv)) in x.fields().into_iter().zip(y.fields()) {
                if xv.map(f64::to_bits) != yv.map(f64::to_bits) {
                    let f = |v: Option<f64>| v.map_or("undefined".to_string(), |v| format!("{v}"));
                    let rel = match (xv, yv) {
                        (Some(x), Some(y)) if x != 0.0 => {
                            format!(" ({:+.3}%)", (y - x) / x.abs() * 100.0)
                        }
                        _ => String::new(),
                    };
                    out.push(format!(
                        "{}: {what} seg {} {k}: {} -> {}{rel}",
                        new.file,
                        y.segment,
                        f(xv),
                        f(yv)
                    ));
                }
            }
        }
    }
    let fx = |f: &Option<ExpectedFidelity>| f.map(|f| (f.pos_rms.to_bits(), f.vel_rms.to_bits()));
    if fx(&old.fidelity) != fx(&new.fidelity) {
        let s = |f: &Option<ExpectedFidelity>| {
            f.map_or("none".to_string(), |f| {
                format!("pos {:e} vel {:e}", f.pos_rms, f.vel_rms)
            })
        };
        out.push(format!(
            "{}: fidelity: {} -> {}",
            new.file,
            s(&old.fidelity),
            s(&new.fidelity)
        ));
    }
}
