//! The gate and the figures cannot mislead (issue 13): tampered metadata never panics and
//! its errors name the key; hold segments (the controller not in charge) are holds in
//! `ci`, `sim` and `sweep`; sweeps count and rank each variant by its own runs; `sim`
//! gives ratios only on a common window; `--bless` fails closed.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use controller::Controller;
use plant::{Scenario, SetpointStep};
use replay::ci::{run_ci, CiOptions, Manifest, Status};
use replay::closed::{self, PlantSetup};
use replay::counterfactual::{baseline_controller, replay_sim, report_json};
use replay::sweep::{parse_grid, run_sweep, SweepSpec};
use replay::synthetic::{InjectedFault, Trial};
use replay::variants::{build_all, Variant};
use replay::window::{Columns, WindowScores};
use replay::Recording;
use schema::{pb, Log, LogWriter, RunMetadata};
use std::path::{Path, PathBuf};

fn sim_log(dir: &Path, name: &str, s: &Scenario) -> PathBuf {
    let ctl = s.build_controller().unwrap();
    let trace = plant::simulate(s).unwrap();
    runlog::write_trace(
        &dir.join(name),
        s,
        ctl.identity(),
        &trace,
        schema::RunKind::Sim,
    )
    .unwrap()
}

/// Copies a log with its metadata replaced by `meta` and `edit` applied to its ticks.
fn rewrite(
    src: &Path,
    dst: &Path,
    meta: impl FnOnce(&mut Vec<(String, String)>),
    edit: impl Fn(&mut pb::Tick),
) {
    let log = Log::open(src).unwrap();
    let mut kv: Vec<(String, String)> = log
        .metadata()
        .iter()
        .filter(|(k, _)| k.as_str() != schema::keys::SCHEMA_VERSION)
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    meta(&mut kv);
    let mut m = RunMetadata::new();
    for (k, v) in kv {
        m.set(k, v);
    }
    let mut w = LogWriter::create(dst, &m).unwrap();
    for (ns, s) in log.setpoints() {
        w.write_setpoint(*ns, s).unwrap();
    }
    for (ns, t) in log.ticks() {
        let mut t = *t;
        edit(&mut t);
        w.write_tick(*ns, &t).unwrap();
    }
    for (ns, p) in log.plant_states() {
        w.write_plant_state(*ns, p).unwrap();
    }
    for (ns, f) in log.faults() {
        w.write_fault(*ns, f).unwrap();
    }
    w.finish().unwrap();
}

/// A recorder-style trial: a hold at 0 until the operator engages at 0.5 s, 90 degrees,
/// a gyro fault at 4 s latched until 5 s, during which the set-point is held at the
/// recorded position (as the recorder does while not engaged), then 90 degrees again.
fn trial_with_holds(dir: &Path) -> PathBuf {
    let step = |t: f64, p_d: f64| SetpointStep { t, p_d };
    let target = std::f64::consts::FRAC_PI_2;
    let mut trial = Trial {
        scenario: Scenario {
            name: "holds".into(),
            duration: 9.0,
            setpoints: vec![step(0.0, 0.0), step(0.5, target)],
            ..Scenario::default()
        },
        enable_tick: 50,
        fault: Some(InjectedFault {
            tick: 400,
            reenable_tick: 500,
            code: controller::faults::BAD_CRC,
            cause: "test".into(),
        }),
    };
    // First pass: where the machine coasts to with u = 0 (the same whatever the
    // set-point, since the command is forced). Held where the recorded run's sigma ends
    // the hold in the band: the baseline, which reproduces the recording, reaches there;
    // a variant elsewhere does not.
    let raw = trial.write(&dir.join("raw.mcap")).unwrap();
    let log = Log::open(&raw).unwrap();
    let h = trial.scenario.controller_params().h;
    let end = log.ticks().iter().find(|(_, t)| t.tick == 499).unwrap().1;
    let held = end.p + h * end.v;
    std::fs::remove_file(raw).unwrap();
    trial.scenario.setpoints = vec![
        step(0.0, 0.0),
        step(0.5, target),
        step(4.0, held),
        step(5.0, target),
    ];
    trial.write(&dir.join("holds.mcap")).unwrap()
}

#[test]
fn hold_segments_are_holds_and_never_fail_a_candidate() {
    let dir = tempfile::tempdir().unwrap();
    let path = trial_with_holds(dir.path());
    let rec = Recording::open(&path).unwrap();
    let s = rec.run.scores().unwrap();
    let holds: Vec<bool> = s.iter().map(|x| x.hold).collect();
    assert_eq!(holds, [true, false, true, false], "{s:?}");
    assert!(s[0]
        .fields()
        .iter()
        .all(|(k, v)| *k == "p_d" || v.is_none()));

    // The defect: scored as if the controller were in charge, the candidate "never
    // reaches the band" on the fault's hold, where the baseline does.
    let setup = PlantSetup::from_recording(&rec).unwrap();
    let mut base = baseline_controller(&rec).unwrap();
    let bt = closed::counterfactual(&rec, &setup, &mut base).unwrap();
    let cand = Variant::parse("smc@1,td_hat=0.45").unwrap();
    let mut c = cand.build(&rec.base_params).unwrap();
    let ct = closed::counterfactual(&rec, &setup, &mut c).unwrap();
    let old_base = Columns::from_trace(&bt, base.params().h);
    let old_cand = Columns::from_trace(&ct, c.params().h).score_in_window(&old_base.reach_ticks());
    let old_base = old_base.score_own();
    let worse = old_base[2]
        .fields()
        .into_iter()
        .zip(old_cand[2].fields())
        .any(|((k, b), (_, c))| match (b, c) {
            _ if k == "p_d" => false,
            (Some(_), None) => true,
            (Some(b), Some(c)) => c > b + (0.01 * b.abs()).max(0.02),
            _ => false,
        });
    assert!(
        worse,
        "the log reproduces the defect: {:?} / {:?}",
        old_base[2], old_cand[2]
    );

    // The gate: bless, then the candidate passes on the holds (and is judged elsewhere).
    let g = dir.path();
    let r = run_ci(
        g,
        &CiOptions {
            bless: true,
            ..CiOptions::default()
        },
    )
    .unwrap();
    assert_eq!(r.exit_code(), 0, "{}", replay::ci::report_text(&r));
    let m = Manifest::load(&g.join("manifest.toml")).unwrap();
    let cl: Vec<bool> = m.logs[0].closed_loop.iter().map(|x| x.hold).collect();
    assert_eq!(cl, [true, false, true, false]);
    let text = std::fs::read_to_string(g.join("manifest.toml")).unwrap();
    assert!(text.contains("hold = true"), "{text}");
    let r = run_ci(
        g,
        &CiOptions {
            candidates: vec![cand],
            ..CiOptions::default()
        },
    )
    .unwrap();
    let case = r.logs[0]
        .cases
        .iter()
        .find(|c| c.name.starts_with("candidate"))
        .unwrap();
    assert!(
        case.details
            .iter()
            .all(|d| !d.contains("seg 2") && !d.contains("seg 0")),
        "{:?}",
        case.details
    );

    // sim: holds are marked in JSON; sweep: holds are left out of the means, so the
    // sweep's figures are the scored segments' (here the mean of segments 1 and 3).
    let built = build_all(&[], &rec.base_params).unwrap();
    let sim = replay_sim(&rec, &built, None).unwrap();
    let j = report_json(&sim);
    let rows = j.as_array().unwrap();
    assert!(rows
        .iter()
        .filter(|o| o["segment"] == 0)
        .all(|o| o["hold"] == true && o["sigma_rms"].is_null()));
    let base_row = sim.baseline().unwrap();
    let sw = run_sweep(
        &rec,
        &SweepSpec {
            base: None,
            grid: vec![],
            monte_carlo: None,
        },
        false,
    )
    .unwrap();
    let b = &sw.results[0];
    let seg = |i: usize| base_row.segments[i];
    let want_t = (seg(1).t_reach.unwrap() + seg(3).t_reach.unwrap()) / 2.0;
    let want_s = (seg(1).sigma_rms.unwrap() + seg(3).sigma_rms.unwrap()) / 2.0;
    assert!((b.t_reach_mean.unwrap() - want_t).abs() < 1e-12, "{b:?}");
    assert!((b.sigma_rms_mean.unwrap() - want_s).abs() < 1e-12, "{b:?}");
    assert!(b.t_sliding_mean.is_some());
}

#[test]
fn sweep_counts_and_ranks_each_variant_by_its_own_runs() {
    let dir = tempfile::tempdir().unwrap();
    let path = sim_log(
        dir.path(),
        "ref.mcap",
        &Scenario {
            duration: 8.0,
            ..Scenario::default()
        },
    );
    let rec = Recording::open(&path).unwrap();
    let spec = SweepSpec {
        base: Some(Variant::parse("smc-satvel@1").unwrap()),
        grid: vec![parse_grid("v_max=0.01,0.5").unwrap()],
        monte_carlo: None,
    };
    let r = run_sweep(&rec, &spec, false).unwrap();
    let slow = r
        .results
        .iter()
        .find(|v| v.variant.label.contains("v_max=0.01"))
        .unwrap();
    assert_eq!(
        slow.reached, 0,
        "v_max = 0.01 never reaches the band: {slow:?}"
    );
    assert_eq!(
        r.results.last().unwrap().variant.label,
        slow.variant.label,
        "the non-reaching variant ranks last"
    );
    // The baseline row names the controller that ran, not the sweep's base.
    let base = r.results.iter().find(|v| v.is_baseline).unwrap();
    assert!(
        base.variant.label.contains("smc@1") && !base.variant.label.contains("satvel"),
        "{}",
        base.variant.label
    );
    assert_eq!(base.identity.name, "smc");
    let text = replay::sweep::report_text(&r);
    assert!(text.contains("0/1"), "{text}");

    // A repeated key is refused, not swept twice.
    let dup = SweepSpec {
        base: None,
        grid: vec![
            parse_grid("td_hat=0.2").unwrap(),
            parse_grid("td_hat=0.3").unwrap(),
        ],
        monte_carlo: None,
    };
    let e = run_sweep(&rec, &dup, false).unwrap_err().to_string();
    assert!(e.contains("td_hat") && e.contains("twice"), "{e}");
}

#[test]
fn sim_ratios_only_on_a_common_window() {
    let dir = tempfile::tempdir().unwrap();
    let path = sim_log(
        dir.path(),
        "ref.mcap",
        &Scenario {
            duration: 8.0,
            ..Scenario::default()
        },
    );
    let rec = Recording::open(&path).unwrap();
    let vs = vec![Variant::parse("smc@1,td_hat=0.45").unwrap()];
    let built = build_all(&vs, &rec.base_params).unwrap();
    let r = replay_sim(&rec, &built, None).unwrap();
    let j = report_json(&r);
    for o in j.as_array().unwrap() {
        let ratios = &o["ratio_to_baseline"];
        assert!(ratios.is_object(), "every row has ratios: {o}");
        assert!(
            o["plant_fidelity"].is_object(),
            "every row has the fidelity: {o}"
        );
        assert!(o.get("t_sliding").is_some(), "{o}");
        let is_variant = o["run"].is_object();
        if o["window"] == "own" && o["run"] != "baseline" {
            for k in ["sigma_rms", "sigma_max", "penetration"] {
                assert!(ratios[k].is_null(), "{k} of an own-window row: {o}");
            }
        }
        if is_variant && o["window"] == "baseline" {
            assert!(ratios["sigma_rms"].is_number(), "{o}");
        }
        if o["run"] == "recorded" {
            assert!(ratios["final_error"].is_number(), "{o}");
        }
    }
}

/// Every stage of replay on a recording, none of which may panic; the first error.
fn replay_all(path: &Path) -> Result<(), String> {
    let rec = Recording::open(path).map_err(|e| format!("{e:#}"))?;
    let mut c = baseline_controller(&rec).map_err(|e| format!("{e:#}"))?;
    replay::check::check(&rec, &mut c, "ran", 0.0).map_err(|e| format!("{e:#}"))?;
    rec.run.scores().map_err(|e| format!("{e:#}"))?;
    let built = build_all(&[], &rec.base_params).map_err(|e| format!("{e:#}"))?;
    replay_sim(&rec, &built, None).map_err(|e| format!("{e:#}"))?;
    c.identity().label();
    Ok(())
}

/// Mutations of a JSON value: at every leaf (to depth 3) a wrong type, a non-physical
/// number, an empty value; every field removed.
fn json_mutations(v: &serde_json::Value, depth: usize, out: &mut Vec<serde_json::Value>) {
    use serde_json::json;
    let leaves = [
        json!(null),
        json!("x"),
        json!(""),
        json!(-1.0),
        json!(0),
        json!(1e308),
        json!(-1e308),
        json!([]),
        json!({}),
        json!(true),
        json!(u64::MAX),
    ];
    out.extend(leaves.iter().cloned());
    if depth == 0 {
        return;
    }
    if let serde_json::Value::Object(m) = v {
        for (k, x) in m {
            let mut removed = m.clone();
            removed.remove(k);
            out.push(serde_json::Value::Object(removed));
            let mut inner = Vec::new();
            json_mutations(x, depth - 1, &mut inner);
            for y in inner {
                let mut c = m.clone();
                c.insert(k.clone(), y);
                out.push(serde_json::Value::Object(c));
            }
        }
    }
    if let serde_json::Value::String(s) = v {
        // Shortened strings: a truncated hash, a name cut short.
        for n in [0, 1, 7] {
            out.push(json!(s.chars().take(n).collect::<String>()));
        }
    }
}

#[test]
fn tampered_metadata_never_panics_and_names_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let logs = [
        sim_log(
            dir.path(),
            "sim.mcap",
            &Scenario {
                duration: 1.0,
                ..Scenario::default()
            },
        ),
        trial_with_holds(dir.path()),
    ];
    let mut tried = 0;
    let mut problems = Vec::new();
    for src in &logs {
        let meta = Log::open(src).unwrap().metadata().clone();
        for (key, value) in &meta {
            if key == schema::keys::SCHEMA_VERSION {
                continue;
            }
            let mut values: Vec<Option<String>> =
                vec![None, Some(String::new()), Some("{garbage".into())];
            if let Ok(j) = serde_json::from_str::<serde_json::Value>(value) {
                let mut muts = Vec::new();
                json_mutations(&j, 3, &mut muts);
                values.extend(muts.iter().map(|m| Some(m.to_string())));
            } else {
                values.extend([Some("-1".into()), Some("18446744073709551616".into())]);
            }
            for v in values {
                let dst = dir.path().join("tampered.mcap");
                rewrite(
                    src,
                    &dst,
                    |kv| {
                        kv.retain(|(k, _)| k != key);
                        if let Some(v) = &v {
                            kv.push((key.clone(), v.clone()));
                        }
                    },
                    |_| {},
                );
                tried += 1;
                let what = format!("{} {key} = {v:?}", src.display());
                match std::panic::catch_unwind(|| replay_all(&dst)) {
                    Err(_) => problems.push(format!("PANIC {what}")),
                    Ok(Err(e)) if !e.contains(&format!("`{key}`")) => {
                        problems.push(format!("error without the key: {what}: {e}"));
                    }
                    Ok(_) => {}
                }
            }
        }
    }
    assert!(tried > 300, "{tried} mutations");
    assert!(
        problems.is_empty(),
        "{} of {tried} mutations:\n{}",
        problems.len(),
        problems.join("\n")
    );
}

/// Bless a directory, then return its manifest's text.
fn blessed(dir: &Path) -> String {
    let r = run_ci(
        dir,
        &CiOptions {
            bless: true,
            ..CiOptions::default()
        },
    )
    .unwrap();
    assert_eq!(r.exit_code(), 0, "{}", replay::ci::report_text(&r));
    std::fs::read_to_string(dir.join("manifest.toml")).unwrap()
}

#[test]
fn bless_fails_closed() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path();
    let short = Scenario {
        duration: 3.0,
        ..Scenario::default()
    };
    let a = sim_log(g, "a.mcap", &short);
    let b = sim_log(g, "b.mcap", &short);
    sim_log(g, "c.mcap", &short);
    let text = blessed(g);
    let bless = |accept: bool| {
        run_ci(
            g,
            &CiOptions {
                bless: true,
                accept_regressions: accept,
                ..CiOptions::default()
            },
        )
        .unwrap()
    };

    // Garbage and a truncated log: errors, and --bless refuses them (exit 2, named).
    let good_b = std::fs::read(&b).unwrap();
    std::fs::write(&a, b"not an mcap file").unwrap();
    std::fs::write(&b, &good_b[..good_b.len() / 2]).unwrap();
    let r = bless(false);
    let out = replay::ci::report_text(&r);
    assert_eq!(r.exit_code(), 2, "{out}");
    assert!(
        out.contains("refused") && out.contains("a.mcap") && out.contains("b.mcap"),
        "{out}"
    );
    assert_eq!(
        std::fs::read_to_string(g.join("manifest.toml")).unwrap(),
        text
    );
    assert_eq!(
        bless(true).exit_code(),
        2,
        "--accept-regressions does not bless errors"
    );
    std::fs::write(&b, &good_b).unwrap();
    let c = g.join("c.mcap");
    let good_c = std::fs::read(&c).unwrap();
    std::fs::copy(&b, &a).unwrap();

    // An unknown plant: closed loop and fidelity cannot run: refused, expectations kept.
    rewrite(
        &b,
        &c,
        |kv| {
            for (k, v) in kv.iter_mut() {
                if k == schema::keys::PLANT {
                    *v = v.replace("paper-swing", "other-swing");
                }
            }
        },
        |_| {},
    );
    let r = bless(false);
    assert_eq!(r.exit_code(), 2, "{}", replay::ci::report_text(&r));
    assert_eq!(
        std::fs::read_to_string(g.join("manifest.toml")).unwrap(),
        text
    );
    std::fs::write(&c, &good_c).unwrap();

    // An open-loop divergence (u_ctrl changed by 1e-12 on one tick): refused.
    let diverged = g.join("tmp.mcap");
    rewrite(
        &c,
        &diverged,
        |_| {},
        |t| {
            if t.tick == 77 {
                t.u_ctrl += 1e-12;
            }
        },
    );
    std::fs::rename(&diverged, &c).unwrap();
    let r = bless(true);
    let out = replay::ci::report_text(&r);
    assert_eq!(r.exit_code(), 2, "{out}");
    assert!(out.contains("c.mcap open_loop"), "{out}");
    std::fs::write(&c, &good_c).unwrap();

    // A regression (an expectation halved) is printed as one and written only with
    // --accept-regressions.
    let m: toml::Value = toml::from_str(&text).unwrap();
    let want = m["log"][0]["closed_loop"][0]["sigma_rms"]
        .as_float()
        .unwrap();
    let tampered = text.replacen(
        &format!("sigma_rms = {want}\n"),
        &format!("sigma_rms = {}\n", want / 2.0),
        1,
    );
    assert_ne!(tampered, text);
    std::fs::write(g.join("manifest.toml"), &tampered).unwrap();
    let r = bless(false);
    let out = replay::ci::report_text(&r);
    assert_eq!(r.exit_code(), 1, "{out}");
    assert!(
        out.contains("regressed") && out.contains("--accept-regressions"),
        "{out}"
    );
    assert_eq!(
        std::fs::read_to_string(g.join("manifest.toml")).unwrap(),
        tampered
    );
    let r = bless(true);
    let out = replay::ci::report_text(&r);
    assert_eq!(r.exit_code(), 0, "{out}");
    assert!(
        out.contains("accepted:") && out.contains("regressed"),
        "{out}"
    );
    assert_eq!(
        std::fs::read_to_string(g.join("manifest.toml")).unwrap(),
        text
    );
}

/// The manifest `text` with `lines` in its `[tolerance]` table.
fn with_tol(text: &str, lines: &str) -> String {
    if text.contains("\n[tolerance]\n") {
        text.replacen("\n[tolerance]\n", &format!("\n[tolerance]\n{lines}\n"), 1)
    } else {
        text.replacen("[[log]]", &format!("[tolerance]\n{lines}\n\n[[log]]"), 1)
    }
}

#[test]
fn the_manifest_fails_closed() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path();
    let short = Scenario {
        duration: 2.0,
        ..Scenario::default()
    };
    let a = sim_log(g, "a.mcap", &short);
    let text = blessed(g);
    let ci = || run_ci(g, &CiOptions::default());
    assert_eq!(ci().unwrap().exit_code(), 0);

    // A changed u_ctrl of 1e-12 with open_loop_tol = nan: an error, not "equal".
    let good = std::fs::read(&a).unwrap();
    let tmp = g.join("tmp.mcap");
    rewrite(
        &a,
        &tmp,
        |_| {},
        |t| {
            if t.tick == 30 {
                t.u_ctrl += 1e-12;
            }
        },
    );
    std::fs::rename(&tmp, &a).unwrap();
    let nan_tol = text.replace(
        "file = \"a.mcap\"",
        "file = \"a.mcap\"\nopen_loop_tol = nan",
    );
    let edits: Vec<(String, &str)> = vec![
        (nan_tol, "open_loop_tol"),
        (with_tol(&text, "rel = nan\nabs = nan"), "rel = NaN"),
        (with_tol(&text, "rel = -0.5"), "negative"),
    ];
    for (t, needle) in &edits {
        std::fs::write(g.join("manifest.toml"), t).unwrap();
        let e = ci().unwrap_err().to_string();
        assert!(
            e.contains(needle) && e.contains("manifest.toml"),
            "{needle}: {e}"
        );
    }
    std::fs::write(&a, &good).unwrap();

    // A halved sigma_rms with NaN tolerances, a deleted key, an inf expectation.
    let m: toml::Value = toml::from_str(&text).unwrap();
    let want = m["log"][0]["closed_loop"][0]["sigma_rms"]
        .as_float()
        .unwrap();
    let line = format!("sigma_rms = {want}\n");
    for (t, needle) in [
        (text.replacen(&line, "", 1), "`sigma_rms` is missing"),
        (
            text.replacen(&line, "sigma_rms = inf\n", 1),
            "sigma_rms = inf",
        ),
        (
            with_tol(
                &text.replacen(&line, &format!("sigma_rms = {}\n", want / 2.0), 1),
                "rel = nan\nabs = nan",
            ),
            "NaN",
        ),
    ] {
        assert_ne!(t, text);
        std::fs::write(g.join("manifest.toml"), &t).unwrap();
        let e = ci().unwrap_err().to_string();
        assert!(
            e.contains(needle) && e.contains("a.mcap") || e.contains("[tolerance]"),
            "{needle}: {e}"
        );
    }

    // An empty manifest over an empty directory checks nothing: an error.
    let empty = tempfile::tempdir().unwrap();
    std::fs::write(empty.path().join("manifest.toml"), "version = 2\n").unwrap();
    let e = run_ci(empty.path(), &CiOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("no golden logs"), "{e}");
    let e = run_ci(
        empty.path(),
        &CiOptions {
            bless: true,
            ..CiOptions::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("no golden logs"), "{e}");
    let _ = Status::Pass;
}

/// `text` with `key` of closed-loop segment 0 set to `value` (the line must exist).
fn set_closed_loop_key(text: &str, key: &str, value: &str) -> String {
    let at = text.find("[[log.closed_loop]]").unwrap();
    let start = at + text[at..].find(&format!("\n{key} = ")).unwrap() + 1;
    let end = start + text[start..].find('\n').unwrap();
    format!("{}{key} = {value}{}", &text[..start], &text[end..])
}

#[test]
fn an_undefined_score_no_run_can_give_is_a_manifest_error_never_an_improvement() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path();
    let short = Scenario {
        duration: 2.0,
        ..Scenario::default()
    };
    sim_log(g, "a.mcap", &short);
    let text = blessed(g);
    let m: toml::Value = toml::from_str(&text).unwrap();
    let seg0 = &m["log"][0]["closed_loop"][0];
    assert!(seg0["t_reach"].as_float().is_some(), "{text}");
    let ci = || run_ci(g, &CiOptions::default());
    let write = |t: &str| std::fs::write(g.join("manifest.toml"), t).unwrap();

    // Every score that is defined, set to "undefined" while t_reach is defined: a manifest
    // error naming log, segment and key, or (no rule the manifest can check) a failure;
    // never a pass as "improved".
    for key in [
        "sigma_rms",
        "sigma_max",
        "penetration",
        "t_sliding",
        "settle_time",
        "pred_rmse",
    ] {
        if seg0[key].as_str().is_some() {
            continue;
        }
        write(&set_closed_loop_key(&text, key, "\"undefined\""));
        match ci() {
            Err(e) => {
                let e = e.to_string();
                assert!(
                    e.contains("a.mcap") && e.contains("closed_loop segment 0") && e.contains(key),
                    "{key}: {e}"
                );
            }
            Ok(r) => {
                assert!(
                    !["sigma_rms", "sigma_max", "penetration"].contains(&key),
                    "{key}: must be a manifest error"
                );
                let out = replay::ci::report_text(&r);
                assert_eq!(r.exit_code(), 1, "{key}: {out}");
                assert!(
                    out.contains(key) && !out.contains("(improved)"),
                    "{key}: {out}"
                );
            }
        }
    }
    for key in ["sigma_rms", "sigma_max", "penetration"] {
        assert!(seg0[key].as_float().is_some(), "{key}: {text}");
    }
    // settle_time is undefined exactly when the final error is outside the 0.5° band.
    if seg0["final_error"].as_float().unwrap() <= scores::SETTLE_BAND {
        write(&set_closed_loop_key(&text, "settle_time", "\"undefined\""));
        let e = ci().unwrap_err().to_string();
        assert!(
            e.contains("settle_time") && e.contains("final_error"),
            "{e}"
        );
    }
    // t_reach undefined while the scores measured from it are defined.
    write(&set_closed_loop_key(&text, "t_reach", "\"undefined\""));
    let e = ci().unwrap_err().to_string();
    assert!(
        e.contains("t_reach") && e.contains("closed_loop segment 0"),
        "{e}"
    );

    // A consistent "never reaches": t_reach improves, the rest has nothing to compare
    // with, so the log fails until blessed; --bless writes it without
    // --accept-regressions.
    let mut never = text.clone();
    for key in [
        "t_reach",
        "t_sliding",
        "sigma_rms",
        "sigma_max",
        "penetration",
    ] {
        never = set_closed_loop_key(&never, key, "\"undefined\"");
    }
    write(&never);
    let r = ci().unwrap();
    let out = replay::ci::report_text(&r);
    assert_eq!(r.exit_code(), 1, "{out}");
    assert!(out.contains("t_reach: expected undefined") && out.contains("(improved)"));
    for key in ["sigma_rms", "sigma_max", "penetration", "t_sliding"] {
        if seg0[key].as_str().is_some() {
            continue;
        }
        let line = out
            .lines()
            .find(|l| l.contains(&format!("{key}: expected undefined")))
            .unwrap_or_else(|| panic!("{key}: {out}"));
        assert!(line.contains("not an improvement"), "{line}");
    }
    assert_eq!(blessed(g), text);
}

#[test]
fn tolerances_have_upper_bounds_and_the_version_is_an_integer() {
    let full = "version = 2\n[[log]]\nfile = \"a.mcap\"\n";
    assert!(Manifest::parse(full, "m").is_ok());
    let ok = full.replace(
        "file = \"a.mcap\"",
        "file = \"a.mcap\"\nopen_loop_tol = 1e-3",
    );
    assert!(Manifest::parse(&format!("{ok}\n[tolerance]\nrel = 10.0\nabs = 1e3\n"), "m").is_ok());
    for (edit, needle) in [
        ("[tolerance]\nrel = 1e308", "[tolerance] rel = 1e308"),
        ("[tolerance]\nrel = 10.5", "rel = 10.5"),
        ("[tolerance]\nabs = 1001.0", "abs = 1001"),
        (
            "[tolerance.keys.t_reach]\nabs = 1e300",
            "keys.t_reach.abs = 1e300",
        ),
        ("[log.tolerance]\nrel = 11.0", "[log.tolerance] rel = 11"),
    ] {
        let t = format!("{full}{edit}\n");
        let e = Manifest::parse(&t, "m.toml").unwrap_err().to_string();
        assert!(
            e.contains(needle) && e.contains("largest") && e.contains("m.toml"),
            "{edit}: {e}"
        );
    }
    let t = full.replace(
        "file = \"a.mcap\"",
        "file = \"a.mcap\"\nopen_loop_tol = 1e308",
    );
    let e = Manifest::parse(&t, "m").unwrap_err().to_string();
    assert!(
        e.contains("a.mcap") && e.contains("open_loop_tol = 1e308") && e.contains("largest"),
        "{e}"
    );
    for v in ["2.0", "\"2\"", "2e0"] {
        let e = Manifest::parse(&full.replace("version = 2", &format!("version = {v}")), "m")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("must be an integer") && !e.contains("missing"),
            "{v}: {e}"
        );
    }
    let e = Manifest::parse("[[log]]\nfile = \"a\"\n", "m")
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing"), "{e}");
}

#[test]
fn sweep_and_sim_refuse_repeated_and_shadowed_keys_and_zero_is_zero() {
    let dir = tempfile::tempdir().unwrap();
    let path = sim_log(
        dir.path(),
        "ref.mcap",
        &Scenario {
            duration: 2.0,
            ..Scenario::default()
        },
    );
    let rec = Recording::open(&path).unwrap();
    let sweep = |base: Option<&str>, grid: &str| {
        run_sweep(
            &rec,
            &SweepSpec {
                base: base.map(|b| Variant::parse(b).unwrap()),
                grid: vec![parse_grid(grid).unwrap()],
                monte_carlo: None,
            },
            false,
        )
    };
    // td_hat=0 and td_hat=-0 are one variant: a duplicate, refused.
    let e = sweep(None, "td_hat=0,-0").unwrap_err().to_string();
    assert!(e.contains("given twice"), "{e}");
    // The grid key is fixed by the controller: refused, not silently replaced.
    let e = sweep(Some("smc@1,td_hat=0.4"), "td_hat=0.3,0.5")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`td_hat` is already fixed") && e.contains("0.4"),
        "{e}"
    );
    assert!(sweep(Some("smc@1,td_hat=0.4"), "h=1.5,2").is_ok());
    // A key repeated in one controller spec.
    let e = Variant::parse("smc@1,td_hat=0.3,td_hat=0.4")
        .unwrap_err()
        .to_string();
    assert!(e.contains("`td_hat` is given twice"), "{e}");
    // A huge value is printed short.
    let e = Variant::parse("smc@1,td_hat=1e308")
        .unwrap()
        .build(&rec.base_params)
        .unwrap_err()
        .to_string();
    assert!(e.contains("= 1e308:") && !e.contains("00000000"), "{e}");
}
