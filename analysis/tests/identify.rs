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

#[test]
fn cli_exit_3_when_not_identifiable_and_numbers_validated() {
    use analysis::cli::{run_identify, IdentifyArgs};
    use std::process::ExitCode;
    let dir = tempfile::tempdir().expect("tempdir");
    let args = |file: std::path::PathBuf| IdentifyArgs {
        file,
        json: true,
        max_delay: 1.0,
        level: 0.95,
        max_half_width: 0.02,
        fit: "td,bias".into(),
    };
    let small = noisy_log(dir.path(), "small", 0.0, 2e-3);
    let clean = noisy_log(dir.path(), "clean", 5.0, 0.0);
    assert_eq!(
        run_identify(args(small.clone())).expect("runs"),
        ExitCode::from(3)
    );
    assert_eq!(
        run_identify(args(clean.clone())).expect("runs"),
        ExitCode::SUCCESS
    );
    for bad in [
        IdentifyArgs {
            max_delay: 1e300,
            ..args(clean.clone())
        },
        IdentifyArgs {
            max_delay: f64::NAN,
            ..args(clean.clone())
        },
        IdentifyArgs {
            max_delay: -1.0,
            ..args(clean.clone())
        },
        IdentifyArgs {
            level: 1.0,
            ..args(clean.clone())
        },
        IdentifyArgs {
            level: f64::NAN,
            ..args(clean.clone())
        },
        IdentifyArgs {
            max_half_width: 0.0,
            ..args(clean.clone())
        },
        IdentifyArgs {
            fit: "bias".into(),
            ..args(clean.clone())
        },
        IdentifyArgs {
            fit: "td,td".into(),
            ..args(clean.clone())
        },
        IdentifyArgs {
            fit: "td,nope".into(),
            ..args(clean.clone())
        },
    ] {
        let what = format!("{bad:?}");
        assert!(run_identify(bad).is_err(), "accepted {what}");
    }
}
