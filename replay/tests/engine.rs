//! End-to-end tests of the replay engines on logs written by the simulation code, by the
//! recorder-style generator and by replay itself: bit-exact open loop, divergence at the
//! right tick, exact reproduction of a simulated run by the closed-loop baseline,
//! overrides, shifted initial positions, sweeps and Monte Carlo.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use controller::Controller;
use plant::{Realism, Scenario, SetpointStep};
use replay::check::{check, VARIABLES};
use replay::closed::{self, PlantSetup};
use replay::counterfactual::{baseline_controller, replay_sim, RunName, Window};
use replay::sweep::{parse_grid, run_sweep, MonteCarlo, SweepSpec};
use replay::synthetic::{InjectedFault, Trial};
use replay::variants::{build_all, Variant};
use replay::Recording;
use schema::{pb, Log, LogWriter, RunMetadata};
use std::path::{Path, PathBuf};

fn sim_log(dir: &Path, name: &str, s: &Scenario) -> PathBuf {
    let ctl = s.build_controller().unwrap();
    let trace = plant::simulate(s).unwrap();
    let path = dir.join(name);
    runlog::write_trace(&path, s, ctl.identity(), &trace, schema::RunKind::Sim).unwrap()
}

fn short(duration: f64) -> Scenario {
    Scenario {
        duration,
        ..Scenario::default()
    }
}

/// Rewrites a log with `edit` applied to its ticks (metadata and other channels kept).
fn rewrite(src: &Path, dst: &Path, edit: impl Fn(&mut pb::Tick), drop_plant: bool) {
    let log = Log::open(src).unwrap();
    let mut meta = RunMetadata::new();
    for (k, v) in log.metadata() {
        if k != schema::keys::SCHEMA_VERSION {
            meta.set(k.clone(), v.clone());
        }
    }
    let mut w = LogWriter::create(dst, &meta).unwrap();
    for (ns, s) in log.setpoints() {
        w.write_setpoint(*ns, s).unwrap();
    }
    for (ns, t) in log.ticks() {
        let mut t = *t;
        edit(&mut t);
        w.write_tick(*ns, &t).unwrap();
    }
    if !drop_plant {
        for (ns, p) in log.plant_states() {
            w.write_plant_state(*ns, p).unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn unmodified_log_is_bit_exact_and_modified_td_hat_diverges_where_the_plant_moves() {
    let dir = tempfile::tempdir().unwrap();
    let path = sim_log(dir.path(), "ref.mcap", &short(4.0));
    let rec = Recording::open(&path).unwrap();
    let mut c = baseline_controller(&rec).unwrap();
    let r = check(&rec, &mut c, "ran", 0.0).unwrap();
    assert!(r.equal(), "{:?}", r.first_divergence());
    assert!(r.same_as_recorded);
    assert_eq!(r.ticks, 401);
    assert!(r.vars.iter().all(|v| v.max_abs == 0.0));

    // A longer look-ahead sees nothing different while the plant is at rest (the extra
    // predictor steps integrate zero commands at zero velocity); the first tick at which
    // the gyro reads motion is the first divergent one.
    let moving = rec
        .ticks()
        .iter()
        .find(|t| t.v != 0.0 || t.p != 0.0)
        .unwrap()
        .tick;
    let v = Variant::parse("smc@1,td_hat=0.4").unwrap();
    let mut c = v.build(&rec.base_params).unwrap();
    let r = check(&rec, &mut c, &v.label, 0.0).unwrap();
    assert!(!r.equal());
    assert!(!r.same_as_recorded);
    let (name, d) = r.first_divergence().unwrap();
    assert_eq!(d.tick, moving, "first divergence in {name}");
    assert!((d.t - moving as f64 * 0.01).abs() < 1e-12);
    let p_hat = &r.vars[VARIABLES.iter().position(|v| *v == "p_hat").unwrap()];
    assert_eq!(p_hat.first.unwrap().tick, moving);
    assert!(moving > 30, "the plant's deadtime delays motion: {moving}");
    // A loose tolerance hides small differences but not this one.
    let mut c = v.build(&rec.base_params).unwrap();
    assert!(!check(&rec, &mut c, "x", 1e-3).unwrap().equal());
}

#[test]
fn a_single_altered_value_is_found_at_its_tick() {
    let dir = tempfile::tempdir().unwrap();
    let src = sim_log(dir.path(), "ref.mcap", &short(3.0));
    let dst = dir.path().join("edited.mcap");
    rewrite(
        &src,
        &dst,
        |t| {
            if t.tick == 123 {
                t.p_hat = f64::from_bits(t.p_hat.to_bits() + 1);
            }
        },
        false,
    );
    let rec = Recording::open(&dst).unwrap();
    let mut c = baseline_controller(&rec).unwrap();
    let r = check(&rec, &mut c, "ran", 0.0).unwrap();
    let (name, d) = r.first_divergence().unwrap();
    assert_eq!((name, d.tick), ("p_hat", 123));
    let p_hat = &r.vars[VARIABLES.iter().position(|v| *v == "p_hat").unwrap()];
    assert_eq!(p_hat.divergent_ticks, 1);
    assert!(p_hat.max_rel < 1e-15 && p_hat.max_rel > 0.0);
    assert_eq!(r.vars.iter().map(|v| v.divergent_ticks).sum::<u64>(), 1);
    // Within a tolerance it is equal.
    let mut c = baseline_controller(&rec).unwrap();
    assert!(check(&rec, &mut c, "ran", 1e-12).unwrap().equal());
}

#[test]
fn baseline_reproduces_the_simulated_run_exactly() {
    let dir = tempfile::tempdir().unwrap();
    for (name, s) in [
        ("ref.mcap", short(12.0)),
        (
            "realism.mcap",
            Scenario {
                duration: 6.0,
                seed: 11,
                plant: plant::PlantParams {
                    realism: Realism {
                        gyro_noise_std: 2e-3,
                        gyro_bias: 5e-4,
                        gyro_resolution: 1e-4,
                        integrate_position: true,
                        ..Realism::default()
                    },
                    ..Default::default()
                },
                ..Scenario::default()
            },
        ),
        (
            "multi.mcap",
            Scenario {
                duration: 9.0,
                controller: "smc-satvel@1,v_max=0.5".into(),
                setpoints: vec![
                    SetpointStep { t: 0.0, p_d: 1.0 },
                    SetpointStep { t: 4.0, p_d: -0.5 },
                    SetpointStep { t: 7.0, p_d: 0.2 },
                ],
                ..Scenario::default()
            },
        ),
    ] {
        let path = sim_log(dir.path(), name, &s);
        let rec = Recording::open(&path).unwrap();
        let out = dir.path().join(format!("{name}.out"));
        let rep = replay_sim(&rec, &[], Some(&out)).unwrap();
        let recorded = &rep.rows[0];
        let base = rep.baseline().unwrap();
        assert_eq!(recorded.run, RunName::Recorded);
        assert_eq!(recorded.segments, base.segments, "{name}");
        assert_eq!(rep.fidelity.pos_rms, 0.0, "{name}");
        assert_eq!(rep.fidelity.vel_rms, 0.0, "{name}");
        // The baseline's log has the recorded ticks, bit for bit.
        let orig = Log::open(&path).unwrap();
        let back = Log::open(base.log.as_ref().unwrap()).unwrap();
        assert_eq!(orig.ticks().len(), back.ticks().len());
        for ((_, a), (_, b)) in orig.ticks().iter().zip(back.ticks()) {
            assert_eq!(a, b, "{name} tick {}", a.tick);
        }
        assert_eq!(orig.plant_states(), back.plant_states());
        // And it replays open loop to itself.
        let again = Recording::open(base.log.as_ref().unwrap()).unwrap();
        let mut c = baseline_controller(&again).unwrap();
        assert!(check(&again, &mut c, "ran", 0.0).unwrap().equal());
    }
}

#[test]
fn variants_are_scored_on_the_baseline_window() {
    let dir = tempfile::tempdir().unwrap();
    let path = sim_log(dir.path(), "ref.mcap", &short(8.0));
    let rec = Recording::open(&path).unwrap();
    let vs = vec![
        Variant::parse("smc@1,td_hat=0.2").unwrap(),
        Variant::parse("smc-satvel@1,v_max=0.5").unwrap(),
    ];
    let built = build_all(&vs, &rec.base_params).unwrap();
    let rep = replay_sim(&rec, &built, None).unwrap();
    // recorded, baseline, then (baseline window, own window) per variant.
    assert_eq!(rep.rows.len(), 2 + 2 * vs.len());
    let base = rep.baseline().unwrap().segments[0];
    for pair in rep.rows[2..].chunks(2) {
        assert_eq!(pair[0].window, Window::Baseline);
        assert_eq!(pair[1].window, Window::Own);
        let (bw, own) = (pair[0].segments[0], pair[1].segments[0]);
        assert_eq!(bw.t_reach, own.t_reach);
        assert_eq!(bw.final_error, own.final_error);
        if own.t_reach > base.t_reach {
            // The baseline window starts earlier: it includes more of the reaching phase.
            assert!(bw.sigma_rms >= own.sigma_rms);
        }
    }
    let json = replay::counterfactual::report_json(&rep);
    let arr = json.as_array().unwrap();
    assert_eq!(arr[0]["run"], "recorded");
    assert_eq!(arr[1]["run"], "baseline");
    assert_eq!(arr[2]["run"]["name"], "smc");
    assert_eq!(arr[2]["window"], "baseline");
    assert_eq!(arr[1]["ratio_to_baseline"]["sigma_rms"], 1.0);
    for k in [
        "t_reach",
        "sigma_rms",
        "sigma_max",
        "penetration",
        "final_error",
        "settle_time",
        "overshoot",
        "u_tv",
        "u_sign_changes",
        "pred_rmse",
    ] {
        assert!(arr[2].get(k).is_some(), "{k}");
    }
    // A variant that changes the period cannot be replayed on the log's schedule.
    let bad = build_all(&[Variant::parse("smc@1,t=0.02").unwrap()], &rec.base_params).unwrap();
    let e = replay_sim(&rec, &bad, None).unwrap_err().to_string();
    assert!(e.contains("ref.mcap") && e.contains("0.02"), "{e}");
}

#[test]
fn overrides_and_faults_are_replayed() {
    let dir = tempfile::tempdir().unwrap();
    let trial = Trial {
        scenario: Scenario {
            name: "fault".into(),
            duration: 6.0,
            ..Scenario::default()
        },
        enable_tick: 20,
        fault: Some(InjectedFault {
            tick: 250,
            reenable_tick: 320,
            code: controller::faults::BAD_CRC,
            cause: "test".into(),
        }),
    };
    let path = trial.write(&dir.path().join("fault.mcap")).unwrap();
    let rec = Recording::open(&path).unwrap();
    assert_eq!(rec.overridden_ticks(), 20 + 70);
    assert!(!rec.run.plant_truth);
    let mut c = baseline_controller(&rec).unwrap();
    let r = check(&rec, &mut c, "ran", 0.0).unwrap();
    assert!(r.equal(), "{:?}", r.first_divergence());
    // Without the overrides the predictor would hold the controller's own outputs: the
    // replay would not match. Emulate that by clearing the flags.
    let cleared = dir.path().join("cleared.mcap");
    rewrite(&path, &cleared, |t| t.overridden = false, true);
    let rec2 = Recording::open(&cleared).unwrap();
    let mut c = baseline_controller(&rec2).unwrap();
    let r2 = check(&rec2, &mut c, "ran", 0.0).unwrap();
    let (name, d) = r2.first_divergence().unwrap();
    assert_eq!((name, d.tick), ("u", 0), "u sent differs from u_ctrl");

    // Closed loop: the baseline with the same overrides follows the recording exactly
    // (the held gyro sample only fed an overridden tick).
    let setup = PlantSetup::from_recording(&rec).unwrap();
    let mut c = baseline_controller(&rec).unwrap();
    let trace = closed::counterfactual(&rec, &setup, &mut c).unwrap();
    for (a, b) in trace.ticks.iter().zip(rec.ticks()) {
        assert_eq!(a.u_sent.to_bits(), b.u.to_bits(), "tick {}", b.tick);
        if b.tick != 250 {
            assert_eq!(a.input.p.to_bits(), b.p.to_bits(), "tick {}", b.tick);
        }
    }
    // Fidelity: only the held sample of tick 250 differs from the plant's reading.
    let f = closed::fidelity(&rec, &setup).unwrap();
    let one_tick = f.pos_max / (f.ticks as f64).sqrt();
    assert!(
        (f.pos_rms - one_tick).abs() < 1e-12 * one_tick.max(1.0),
        "{f:?}"
    );
    assert!(f.pos_max > 0.0 && f.pos_max < 0.01, "{f:?}");
}

#[test]
fn a_log_starting_away_from_zero_replays_in_shifted_coordinates() {
    let dir = tempfile::tempdir().unwrap();
    let src = sim_log(dir.path(), "ref.mcap", &short(5.0));
    let dst = dir.path().join("shifted.mcap");
    let p0 = 0.7;
    rewrite(
        &src,
        &dst,
        |t| {
            t.p += p0;
            t.p_d += p0;
            t.p_hat += p0;
        },
        true,
    );
    let rec = Recording::open(&dst).unwrap();
    assert_eq!(rec.p0, p0);
    // Open loop: equal up to the rounding of the shift.
    let mut c = baseline_controller(&rec).unwrap();
    assert!(check(&rec, &mut c, "ran", 1e-9).unwrap().equal());
    // Closed loop: the trajectory is the original one, shifted.
    let orig = Recording::open(&src).unwrap();
    let setup = PlantSetup::from_recording(&rec).unwrap();
    let mut c = baseline_controller(&rec).unwrap();
    let trace = closed::counterfactual(&rec, &setup, &mut c).unwrap();
    for (a, b) in trace.ticks.iter().zip(orig.ticks()) {
        assert!((a.input.p - (b.p + p0)).abs() < 1e-9, "tick {}", b.tick);
        assert!((a.u_sent - b.u).abs() < 1e-6, "tick {}", b.tick);
    }
    let f = closed::fidelity(&rec, &setup).unwrap();
    assert!(f.pos_rms < 1e-9, "{f:?}");
}

#[test]
fn sweeps_rank_and_monte_carlo_is_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let path = sim_log(dir.path(), "ref.mcap", &short(6.0));
    let rec = Recording::open(&path).unwrap();
    let spec = SweepSpec {
        base: None,
        grid: vec![parse_grid("td_hat=0,0.3").unwrap()],
        monte_carlo: None,
    };
    let r = run_sweep(&rec, &spec, false).unwrap();
    assert_eq!(r.results.len(), 2, "td_hat=0.3 is the baseline itself");
    assert!(r.results.iter().any(|v| v.is_baseline));
    let means: Vec<f64> = r
        .results
        .iter()
        .map(|v| v.sigma_rms_mean.unwrap_or(f64::INFINITY))
        .collect();
    assert!(means.windows(2).all(|w| w[0] <= w[1]), "{means:?}");
    // The baseline's sweep figure is the closed-loop baseline's own score.
    let b = r.results.iter().find(|v| v.is_baseline).unwrap();
    let own = rec.run.scores().unwrap()[0].sigma_rms;
    assert_eq!(b.sigma_rms_mean, own);
    assert_eq!(b.ratio_to_baseline, Some(1.0));

    let mc = SweepSpec {
        base: None,
        grid: vec![],
        monte_carlo: Some(MonteCarlo {
            trials: 6,
            perturb: 0.15,
            seed: 3,
        }),
    };
    let a = run_sweep(&rec, &mc, false).unwrap();
    let b = run_sweep(&rec, &mc, false).unwrap();
    assert_eq!(a.results.len(), 1);
    assert_eq!(a.results[0].runs, 6);
    assert_eq!(a.results[0].sigma_rms_mean, b.results[0].sigma_rms_mean);
    assert!(a.results[0].sigma_rms_std.unwrap() > 0.0);
    let csv = replay::sweep::report_csv(&r);
    assert!(csv.lines().next().unwrap().contains(",td_hat,"));
    assert_eq!(csv.lines().count(), 3);

    let bad = SweepSpec {
        base: None,
        grid: vec![parse_grid("nope=1,2").unwrap()],
        monte_carlo: None,
    };
    let e = run_sweep(&rec, &bad, false).unwrap_err().to_string();
    assert!(e.contains("nope"), "{e}");
}

#[test]
fn bad_logs_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = sim_log(dir.path(), "ref.mcap", &short(1.0));
    let bytes = std::fs::read(&good).unwrap();
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("empty.mcap", vec![]),
        ("text.mcap", b"hello, not a log".to_vec()),
        ("cut.mcap", bytes[..bytes.len() / 2].to_vec()),
        ("flipped.mcap", {
            let mut b = bytes.clone();
            let i = b.len() / 3;
            b[i] ^= 0x5a;
            b
        }),
    ];
    for (name, b) in cases {
        let p = dir.path().join(name);
        std::fs::write(&p, b).unwrap();
        let e = Recording::open(&p).unwrap_err().to_string();
        assert!(e.contains(name), "{name}: {e}");
    }
    // A log without controller metadata.
    let p = dir.path().join("nometa.mcap");
    let mut w = LogWriter::create(&p, &RunMetadata::with_kind(schema::RunKind::Sim)).unwrap();
    w.write_tick(0, &pb::Tick::default()).unwrap();
    w.finish().unwrap();
    let e = Recording::open(&p).unwrap_err().to_string();
    assert!(e.contains("nometa.mcap") && e.contains("controller"), "{e}");
    // A log without ticks.
    let p = dir.path().join("noticks.mcap");
    rewrite(&good, &p, |_| {}, false);
    let log = Log::open(&p).unwrap();
    let mut meta = RunMetadata::new();
    for (k, v) in log.metadata() {
        if k != schema::keys::SCHEMA_VERSION {
            meta.set(k.clone(), v.clone());
        }
    }
    let w = LogWriter::create(&p, &meta).unwrap();
    w.finish().unwrap();
    let e = Recording::open(&p).unwrap_err().to_string();
    assert!(
        e.contains("noticks.mcap") && e.contains("/controller/tick"),
        "{e}"
    );
    // A gap in the ticks.
    let p = dir.path().join("gap.mcap");
    let src = Log::open(&good).unwrap();
    let mut w = LogWriter::create(&p, &meta).unwrap();
    for (ns, t) in src.ticks() {
        if t.tick != 40 {
            w.write_tick(*ns, t).unwrap();
        }
    }
    w.finish().unwrap();
    let e = Recording::open(&p).unwrap_err().to_string();
    assert!(
        e.contains("gap.mcap") && e.contains("tick 39 to tick 41"),
        "{e}"
    );
    // No plant metadata: open loop works, closed loop says what is missing.
    let p = dir.path().join("noplant.mcap");
    let mut meta2 = meta.clone();
    meta2.entries.remove(schema::keys::PLANT);
    let mut w = LogWriter::create(&p, &meta2).unwrap();
    for (ns, t) in src.ticks() {
        w.write_tick(*ns, t).unwrap();
    }
    w.finish().unwrap();
    let rec = Recording::open(&p).unwrap();
    let mut c = baseline_controller(&rec).unwrap();
    assert!(check(&rec, &mut c, "ran", 0.0).unwrap().equal());
    let e = replay_sim(&rec, &[], None).unwrap_err().to_string();
    assert!(e.contains("noplant.mcap") && e.contains("`plant`"), "{e}");
}
