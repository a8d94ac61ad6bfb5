//! The deadtime estimate on simulated logs whose plant deadtime is known (issue 5, item 4):
//! within 20 ms for T_d = 0.2, 0.3 and 0.4 s, whatever Td_hat the controller ran with.

mod common;

use analysis::identify::{identify, DeadtimeOptions};
use analysis::load::LoadedRun;

#[test]
fn deadtime_within_20_ms_of_the_plants() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (td, td_hat) in [(0.2, 0.3), (0.3, 0.3), (0.4, 0.3), (0.3, 0.0), (0.4, 0.45)] {
        let name = format!("td{}-hat{}", (td * 1000.0) as u32, (td_hat * 1000.0) as u32);
        let path = common::sim_log(dir.path(), &name, td, td_hat, 12.0);
        let run = LoadedRun::open(&path, name.clone()).expect("loads");
        let id = identify(&run, &DeadtimeOptions::default()).expect("identifies");
        assert_eq!(id.plant_td, Some(td));
        assert!(
            (id.td_estimate - td).abs() < 0.020,
            "{name}: estimate {:.4} ± {:.4} s, plant {td} s",
            id.td_estimate,
            id.td_uncertainty
        );
        assert!(
            id.td_uncertainty > 0.0 && id.td_uncertainty < 0.02,
            "{name}: ± {}",
            id.td_uncertainty
        );
        assert!(
            (id.td_hat_suggested - td).abs() < 0.0101,
            "{name}: suggests {}",
            id.td_hat_suggested
        );
        // The predictor's error distribution is there and agrees with SPEC §7 pred_rmse.
        let p = &id.predictor;
        assert_eq!(p.horizon, (td_hat / 0.01 + 1e-9).floor() as usize);
        assert_eq!(p.histogram.counts.iter().sum::<u64>() as usize, p.samples);
        if p.horizon > 0 {
            let spec = run.scores[0].pred_rmse.expect("pred_rmse");
            let ours = p.pred_rmse.expect("rmse");
            assert!(
                (spec - ours).abs() <= 1e-9 * spec.max(1e-12) + 1e-15,
                "{spec} vs {ours}"
            );
        }
    }
}

/// A simulated log of a set-point step of `step_deg` with gyro noise `noise` rad/s.
fn noisy_log(dir: &std::path::Path, name: &str, step_deg: f64, noise: f64) -> std::path::PathBuf {
    use plant::{Scenario, SetpointStep};
    let mut s = Scenario {
        name: name.into(),
        duration: 6.0,
        seed: 11,
        setpoints: vec![SetpointStep {
            t: 0.0,
            p_d: step_deg.to_radians(),
        }],
        ..Scenario::default()
    };
    s.plant.realism.gyro_noise_std = noise;
    let ctl = s.build_controller().expect("controller");
    let id = controller::Controller::identity(&ctl).clone();
    let trace = plant::simulate(&s).expect("simulates");
    let path = dir.join(format!("{name}.mcap"));
    runlog::write_trace(&path, &s, &id, &trace, schema::RunKind::Sim).expect("writes")
}

#[test]
fn a_motion_too_small_for_the_noise_is_not_identifiable() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (step, noise) in [(0.0, 2e-3), (0.05, 2e-3)] {
        let path = noisy_log(dir.path(), "small", step, noise);
        let run = LoadedRun::open(&path, "small".into()).expect("loads");
        let id = identify(&run, &DeadtimeOptions::default()).expect("fits");
        assert!(
            !id.identifiable,
            "{step}° with {noise}: {} ± {}",
            id.td_estimate, id.td_uncertainty
        );
        let v = id.verdict.expect("verdict");
        assert!(v.starts_with("not identifiable from this log"), "{v}");
        // The same log, clean, is identified.
        let clean = noisy_log(dir.path(), "clean", 5.0, 0.0);
        let run = LoadedRun::open(&clean, "clean".into()).expect("loads");
        let id = identify(&run, &DeadtimeOptions::default()).expect("fits");
        assert!(id.identifiable, "{:?}", id.verdict);
        assert!((id.td_estimate - 0.3).abs() < 1e-4, "{}", id.td_estimate);
    }
}

/// A copy of `src` with the `plant` metadata's `key` multiplied by `factor` (every other
/// record and message as it was): the log's own plant model made slightly wrong.
fn with_plant_scaled(src: &std::path::Path, dst: &std::path::Path, key: &str, factor: f64) {
    fn walk(v: &mut serde_json::Value, key: &str, factor: f64) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m.iter_mut() {
                    match x.as_f64() {
                        Some(f) if k == key => *x = serde_json::json!(f * factor),
                        _ => walk(x, key, factor),
                    }
                }
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(|x| walk(x, key, factor)),
            _ => {}
        }
    }
    let log = schema::Log::open(src).expect("golden log");
    let mut meta = schema::RunMetadata::new();
    for (k, v) in log.metadata() {
        if k == schema::keys::SCHEMA_VERSION {
            continue;
        }
        let v = if k == "plant" {
            let mut p: serde_json::Value = serde_json::from_str(v).expect("plant json");
            walk(&mut p, key, factor);
            p.to_string()
        } else {
            v.clone()
        };
        meta.set(k.clone(), v);
    }
    let mut w = schema::LogWriter::create(dst, &meta).expect("writer");
    for (ns, t) in log.setpoints() {
        w.write_setpoint(*ns, t).expect("write");
    }
    for (ns, t) in log.ticks() {
        w.write_tick(*ns, t).expect("write");
    }
    for (ns, p) in log.plant_states() {
        w.write_plant_state(*ns, p).expect("write");
    }
    for (ns, f) in log.faults() {
        w.write_fault(*ns, f).expect("write");
    }
    for (ns, f) in log.can_rx() {
        w.write_can_rx(*ns, f).expect("write");
    }
    for (ns, f) in log.can_tx() {
        w.write_can_tx(*ns, f).expect("write");
    }
    w.finish().expect("finish");
}

/// The adversary's case: the realism log's plant with `j_up` 5 % off gave 0.286 ± 0.004
/// (true 0.3) as identifiable. The residual is several times the gyro noise: the model
/// does not fit, the interval would only cover the noise; not identifiable (exit 3 from the binary,
/// `tests/identify_cli.rs`), no suggested Td_hat. The unaltered copy still identifies.
#[test]
fn a_plant_model_that_does_not_fit_the_log_is_not_identifiable() {
    use analysis::identify::MODEL_RATIO_MAX;
    let golden =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../logs/extended-B-realism.mcap");
    let dir = tempfile::tempdir().expect("tempdir");
    let same = dir.path().join("same.mcap");
    let off = dir.path().join("jup105.mcap");
    with_plant_scaled(&golden, &same, "j_up", 1.0);
    with_plant_scaled(&golden, &off, "j_up", 1.05);

    let id = identify(
        &LoadedRun::open(&same, "same".into()).expect("opens"),
        &DeadtimeOptions::default(),
    )
    .expect("fits");
    assert!(id.identifiable, "{:?}", id.verdict);
    assert!(
        id.fit.model_ratio < MODEL_RATIO_MAX / 1.5,
        "{}",
        id.fit.model_ratio
    );

    let id = identify(
        &LoadedRun::open(&off, "off".into()).expect("opens"),
        &DeadtimeOptions::default(),
    )
    .expect("fits");
    assert!(
        !id.identifiable,
        "{} ± {}",
        id.td_estimate, id.td_uncertainty
    );
    let v = id.verdict.clone().unwrap_or_default();
    assert!(
        v.contains("does not fit") && v.contains("gyro noise"),
        "{v}"
    );
    assert!(
        id.fit.model_ratio > MODEL_RATIO_MAX,
        "{}",
        id.fit.model_ratio
    );
    assert!(id.td_hat_suggested.is_nan());
    let json = serde_json::to_value(&id).expect("json");
    assert!(json["td_hat_suggested"].is_null(), "{json}");
    assert!(id.td_interval[0] >= 0.0);
}

/// `--level` has one range and one message, the library's; a level prints as 99.9, not 100.
#[test]
fn level_has_one_range_and_prints_short() {
    use analysis::identify::{check_level, percent, LEVEL_RANGE};
    assert_eq!(LEVEL_RANGE, [0.5, 0.999]);
    assert!(check_level(0.999).is_ok() && check_level(0.5).is_ok());
    for bad in [0.4999, 0.9991, 1.0, f64::NAN] {
        assert!(check_level(bad).is_err(), "{bad}");
    }
    assert_eq!(percent(0.999), "99.9");
    assert_eq!(percent(0.95), "95");
    // The library refuses what the CLI refuses, with the same words.
    let (dir, log) = {
        let d = tempfile::tempdir().expect("tempdir");
        let p = noisy_log(d.path(), "lvl", 5.0, 0.0);
        (d, p)
    };
    let run = LoadedRun::open(&log, "lvl".into()).expect("opens");
    let opts = DeadtimeOptions {
        level: 0.9994,
        ..DeadtimeOptions::default()
    };
    let e = identify(&run, &opts).expect_err("refused").to_string();
    assert!(
        e.contains(&check_level(0.9994).unwrap_err().to_string()),
        "{e}"
    );
    drop(dir);
}
