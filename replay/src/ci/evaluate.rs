//! One golden log against its manifest entry: the open-loop check, the score comparisons
//! (direction-aware, with tolerances), the closed loop, the fidelity and the candidates.

use super::{
    Case, CiOptions, Entry, ExpectedFidelity, LogResult, Manifest, Status, UNORDERED_WHEN_UNDEFINED,
};
use crate::check::{self, CheckReport};
use crate::closed::{self, Fidelity, PlantSetup};
use crate::counterfactual::baseline_controller;
use crate::recording::Recording;
use crate::window::{Columns, WindowScores};
use scores::SegmentScores;
use std::path::Path;
use std::time::Instant;

/// Direction-aware comparison of one score.
fn compare_value(
    out: &mut Vec<String>,
    fail: &mut bool,
    what: &str,
    key: &str,
    expected: Option<f64>,
    actual: Option<f64>,
    (rel, abs): (f64, f64),
) {
    match (expected, actual) {
        (None, None) => {}
        (Some(e), None) => {
            *fail = true;
            out.push(format!(
                "{what} {key}: expected {e}, now undefined (regressed: never reaches the band)"
            ));
        }
        (None, Some(a)) if UNORDERED_WHEN_UNDEFINED.contains(&key) => {
            // Being defined is neither better nor worse: nothing to compare it with.
            *fail = true;
            out.push(format!(
                "{what} {key}: expected undefined, now {a}: no expectation to compare it \
                 with, not an improvement (run --bless)"
            ));
        }
        (None, Some(a)) => out.push(format!(
            "{what} {key}: expected undefined, now {a} (improved)"
        )),
        (Some(e), Some(a)) => {
            let allowed = abs.max(rel * e.abs());
            let d = a - e;
            if !allowed.is_finite() || !e.is_finite() {
                // The manifest is checked when read; fail closed all the same.
                *fail = true;
                out.push(format!(
                    "{what} {key}: expected {e} with tolerance {allowed}: not a finite comparison (regressed)"
                ));
                return;
            }
            if key == "p_d" {
                if d.abs() > allowed || d.is_nan() {
                    *fail = true;
                    out.push(format!(
                        "{what} {key}: set-point {a} differs from expected {e}"
                    ));
                }
            } else if d > allowed || d.is_nan() {
                *fail = true;
                out.push(format!(
                    "{what} {key}: {a} is worse than expected {e} by {d:.3e} (allowed {allowed:.3e}) (regressed)"
                ));
            } else if -d > allowed {
                out.push(format!(
                    "{what} {key}: {a} is better than expected {e} by {:.3e} (improved)",
                    -d
                ));
            }
        }
    }
}

/// Compares per-segment scores with expectations; returns (failed, details).
pub(super) fn compare_scores(
    m: &Manifest,
    entry: &Entry,
    what: &str,
    expected: &[SegmentScores],
    actual: &[SegmentScores],
) -> (bool, Vec<String>) {
    let mut out = Vec::new();
    let mut fail = false;
    if expected.is_empty() {
        return (
            true,
            vec![format!(
                "{what}: no expectations in the manifest (run --bless)"
            )],
        );
    }
    if expected.len() != actual.len() {
        return (
            true,
            vec![format!(
                "{what}: {} set-point segments, expected {}",
                actual.len(),
                expected.len()
            )],
        );
    }
    for (e, a) in expected.iter().zip(actual) {
        let label = format!("{what} seg {}", a.segment);
        if e.hold != a.hold {
            fail = true;
            out.push(if e.hold {
                format!("{label}: expected a hold (controller not in charge), now scored")
            } else {
                format!("{label}: expected scores, now a hold (controller not in charge)")
            });
            continue;
        }
        for ((k, ev), (_, av)) in e.fields().into_iter().zip(a.fields()) {
            compare_value(&mut out, &mut fail, &label, k, ev, av, m.tol(entry, k));
        }
    }
    (fail, out)
}

/// A scores case: failed when `fail`, its summary counting regressions and improvements.
fn scores_case(name: &str, fail: bool, details: Vec<String>, time: f64) -> Case {
    let regressions = details.iter().filter(|d| !d.contains("(improved")).count();
    let improvements = details.len() - regressions;
    Case {
        name: name.into(),
        status: if fail { Status::Fail } else { Status::Pass },
        summary: if fail {
            format!("{regressions} regressed")
        } else if improvements > 0 {
            format!("ok, {improvements} better")
        } else {
            "ok".into()
        },
        details,
        time,
    }
}

/// The open-loop case: equal, or where it diverged and every divergent variable.
fn open_loop_case(r: &CheckReport, time: f64) -> Case {
    let mut details = r.warnings.clone();
    let (status, summary) = match r.first_divergence() {
        None => (Status::Pass, "equal".to_string()),
        Some((name, d)) => {
            for v in r.vars.iter().filter(|v| v.divergent_ticks > 0) {
                details.push(format!(
                    "{}: {} divergent ticks, max abs {:.3e}, max rel {:.3e}, first at tick {}",
                    v.name,
                    v.divergent_ticks,
                    v.max_abs,
                    v.max_rel,
                    v.first.map_or(0, |d| d.tick)
                ));
            }
            (
                Status::Fail,
                format!("diverged at tick {} ({name}, t = {:.2} s)", d.tick, d.t),
            )
        }
    };
    Case {
        name: "open_loop".into(),
        status,
        summary,
        details,
        time,
    }
}

/// Evaluates one golden log against its entry.
pub(super) fn evaluate(m: &Manifest, dir: &Path, entry: &Entry, opts: &CiOptions) -> LogResult {
    let path = dir.join(&entry.file);
    let mut res = LogResult {
        file: entry.file.clone(),
        description: entry.description.clone(),
        cases: Vec::new(),
        actual: None,
    };
    let t0 = Instant::now();
    let mut rec = match Recording::open(&path) {
        Ok(r) => r,
        Err(e) => {
            res.cases.push(Case::error("load", format!("{e:#}")));
            return res;
        }
    };
    if let Some((path, f)) = &opts.plant {
        rec.use_plant_file(path, f);
    } else if let Some(p) = &entry.plant {
        let plant_path = dir.join(p);
        match runlog::plant_file::PlantFile::load(&plant_path) {
            Ok(f) => rec.use_plant_file(&plant_path, &f),
            Err(e) => {
                res.cases.push(Case::error(
                    "load",
                    format!("log `{}`: plant: {}", entry.file, schema::error_chain(&e)),
                ));
                return res;
            }
        }
    }
    let load_time = t0.elapsed().as_secs_f64();
    let mut actual = Entry {
        recorded: Vec::new(),
        closed_loop: Vec::new(),
        fidelity: None,
        ..entry.clone()
    };
    let base = match baseline_controller(&rec) {
        Ok(b) => b,
        Err(e) => {
            res.cases.push(Case::error("open_loop", format!("{e:#}")));
            return res;
        }
    };

    // 1. Open loop.
    let t = Instant::now();
    let mut c = base.clone();
    match check::check(&rec, &mut c, "the controller that ran", entry.open_loop_tol) {
        Ok(report) => res.cases.push(open_loop_case(
            &report,
            load_time + t.elapsed().as_secs_f64(),
        )),
        Err(e) => res.cases.push(Case::error("open_loop", format!("{e:#}"))),
    }

    // 2. Recorded scores.
    let t = Instant::now();
    match rec.run.scores() {
        Ok(s) => {
            let (fail, d) = compare_scores(m, entry, "recorded", &entry.recorded, &s);
            res.cases.push(scores_case(
                "recorded_scores",
                fail,
                d,
                t.elapsed().as_secs_f64(),
            ));
            actual.recorded = s;
        }
        Err(e) => res
            .cases
            .push(Case::error("recorded_scores", e.to_string())),
    }

    // 3. Closed loop and fidelity.
    let t = Instant::now();
    let setup = match PlantSetup::from_recording(&rec) {
        Ok(s) => s,
        Err(e) => {
            res.cases
                .push(Case::error("closed_loop_scores", format!("{e:#}")));
            res.actual = Some(actual);
            return res;
        }
    };
    let mut c = base.clone();
    let window = match closed::counterfactual(&rec, &setup, &mut c) {
        Ok(trace) => {
            let cols = Columns::from_trace(&trace, base.params().h).with_engaged(rec.ticks());
            let s = cols.score_own();
            let (fail, d) = compare_scores(m, entry, "closed loop", &entry.closed_loop, &s);
            res.cases.push(scores_case(
                "closed_loop_scores",
                fail,
                d,
                t.elapsed().as_secs_f64(),
            ));
            actual.closed_loop = s;
            Some(cols.reach_ticks())
        }
        Err(e) => {
            res.cases
                .push(Case::error("closed_loop_scores", format!("{e:#}")));
            None
        }
    };
    let t = Instant::now();
    match closed::fidelity(&rec, &setup) {
        Ok(f) => {
            res.cases
                .push(fidelity_case(m, entry, &f, t.elapsed().as_secs_f64()));
            actual.fidelity = Some(ExpectedFidelity {
                pos_rms: f.pos_rms,
                vel_rms: f.vel_rms,
            });
        }
        Err(e) => res.cases.push(Case::error("fidelity", format!("{e:#}"))),
    }

    // 4. Candidates.
    if let Some(window) = window {
        for v in &opts.candidates {
            let t = Instant::now();
            let name = format!("candidate {}", v.label);
            let run = v.build(&rec.base_params).and_then(|mut c| {
                closed::check_period(&rec, &c, &v.label)?;
                let trace = closed::counterfactual(&rec, &setup, &mut c)?;
                Ok(Columns::from_trace(&trace, c.params().h)
                    .with_engaged(rec.ticks())
                    .score_in_window(&window))
            });
            match run {
                Ok(s) => {
                    let what = format!("{} vs expected baseline", v.label);
                    let (fail, d) = compare_scores(m, entry, &what, &entry.closed_loop, &s);
                    res.cases
                        .push(scores_case(&name, fail, d, t.elapsed().as_secs_f64()));
                }
                Err(e) => res.cases.push(Case::error(&name, format!("{e:#}"))),
            }
        }
    }
    res.actual = Some(actual);
    res
}

/// The fidelity case: both RMS figures against their expectation.
fn fidelity_case(m: &Manifest, entry: &Entry, f: &Fidelity, time: f64) -> Case {
    let mut d = Vec::new();
    let mut fail = false;
    match &entry.fidelity {
        None => {
            fail = true;
            d.push("fidelity: no expectation in the manifest (run --bless)".to_string());
        }
        Some(e) => {
            for (key, ev, av) in [
                ("fidelity_pos_rms", e.pos_rms, f.pos_rms),
                ("fidelity_vel_rms", e.vel_rms, f.vel_rms),
            ] {
                compare_value(
                    &mut d,
                    &mut fail,
                    "fidelity",
                    key,
                    Some(ev),
                    Some(av),
                    m.tol(entry, key),
                );
            }
        }
    }
    let mut c = scores_case("fidelity", fail, d, time);
    c.summary = format!("{} (pos {:.2e} rad)", c.summary, f.pos_rms);
    c
}
