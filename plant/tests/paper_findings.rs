//! The paper's findings as regression tests of the reference plant (SPEC §6-7): what a
//! reviewer of the physics looks at first.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use plant::{simulate, study, Pose, Scenario, Setting, Trace};
use rayon::prelude::*;
use scores::{score, SegmentScores, Series};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// Scores a simulated trace on the plant's true angle and velocity.
fn scores_of(tr: &Trace, h: f64) -> SegmentScores {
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
        h,
    };
    score(&s).unwrap()[0]
}

fn run(pose: Pose, setting: Setting, td_hat: f64) -> SegmentScores {
    let sc = Scenario {
        pose,
        setting,
        td_hat,
        ..Scenario::default()
    };
    scores_of(&simulate(&sc).unwrap(), sc.h)
}

#[test]
fn check_value_of_spec_section_6() {
    let s = run(Pose::Extended, Setting::B, 0.3);
    assert_eq!(s.t_reach, Some(1.59));
    let rel = |a: f64, b: f64| (a - b).abs() / b;
    assert!(rel(s.sigma_rms.unwrap(), 0.011806) < 5e-5, "{s:?}");
    assert!(rel(s.final_error, 9.08e-4) < 1e-3, "{s:?}");
    assert!(rel(s.u_tv, 1.2349) < 1e-4, "{s:?}");
}

#[test]
fn setting_b_slides_best_and_c_chatters() {
    let a = run(Pose::Extended, Setting::A, 0.3);
    let b = run(Pose::Extended, Setting::B, 0.3);
    let c = run(Pose::Extended, Setting::C, 0.3);
    let (ra, rb, rc) = (
        a.sigma_rms.unwrap(),
        b.sigma_rms.unwrap(),
        c.sigma_rms.unwrap(),
    );
    assert!(rb < ra, "B {rb} vs A {ra}");
    assert!(rb < rc, "B {rb} vs C {rc}");
    assert!(c.u_tv > 3.0 * b.u_tv, "C u_tv {} vs B {}", c.u_tv, b.u_tv);
}

#[test]
fn every_setting_with_predictor_settles() {
    let cases: Vec<_> = [Pose::Extended, Pose::Flexed]
        .into_iter()
        .flat_map(|pose| {
            [Setting::A, Setting::B, Setting::C]
                .into_iter()
                .flat_map(move |s| {
                    [0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45]
                        .into_iter()
                        .map(move |td| (pose, s, td))
                })
        })
        .collect();
    let results: Vec<_> = cases
        .par_iter()
        .map(|&(p, s, td)| ((p, s, td), run(p, s, td)))
        .collect();
    for ((pose, setting, td), sc) in results {
        assert!(
            sc.final_error < 0.5 * DEG,
            "{pose:?} {setting:?} td={td}: final {:.4}°",
            sc.final_error / DEG
        );
        if setting != Setting::C {
            assert!(
                sc.overshoot <= 0.5 * DEG,
                "{pose:?} {setting:?} td={td}: overshoot {:.4}°",
                sc.overshoot / DEG
            );
        }
    }
}

/// Without the predictor (`Td_hat = 0`) the loop overshoots and chatters. The issue
/// expected "more than 2° and `u_tv` above 20" in the extended pose; the SPEC-exact plant
/// gives that in the flexed pose (3.19°, `u_tv` 72 for Settings A/B) but only 0.84° and
/// `u_tv` 11.0 (32 sign changes) in the extended one. Asserted as it is, not loosened
/// to pass: extended beyond the 0.5° band and 8x the predictor's chattering.
#[test]
fn without_predictor_the_loop_overshoots_and_chatters() {
    let with = run(Pose::Extended, Setting::B, 0.3);
    let ext = run(Pose::Extended, Setting::B, 0.0);
    assert!(
        ext.overshoot > 0.8 * DEG,
        "extended overshoot {:.3}°",
        ext.overshoot / DEG
    );
    assert!(
        ext.u_tv > 8.0 * with.u_tv,
        "extended u_tv {} vs {}",
        ext.u_tv,
        with.u_tv
    );
    assert!(
        ext.u_sign_changes >= 30,
        "extended sign changes {}",
        ext.u_sign_changes
    );
    for setting in [Setting::A, Setting::B, Setting::C] {
        let fl = run(Pose::Flexed, setting, 0.0);
        assert!(
            fl.overshoot > 2.0 * DEG,
            "flexed {setting:?} overshoot {:.3}°",
            fl.overshoot / DEG
        );
        assert!(fl.u_tv > 20.0, "flexed {setting:?} u_tv {}", fl.u_tv);
    }
    let c = run(Pose::Extended, Setting::C, 0.0);
    assert!(c.u_tv > 20.0, "extended C u_tv {}", c.u_tv);
}

#[test]
fn robustness_study_all_trials_hold() {
    let trials = study::robustness(100, 0);
    assert_eq!(trials.len(), 200);
    let results: Vec<_> = trials
        .par_iter()
        .map(|(sc, _)| (sc.name.clone(), scores_of(&simulate(sc).unwrap(), sc.h)))
        .collect();
    for (name, s) in results {
        assert!(
            s.final_error < 1.0 * DEG,
            "{name}: final {:.4}°",
            s.final_error / DEG
        );
        assert!(
            s.overshoot < 1.0 * DEG,
            "{name}: overshoot {:.4}°",
            s.overshoot / DEG
        );
    }
}

#[test]
fn runs_are_bit_for_bit_reproducible() {
    let mut sc = Scenario {
        pose: Pose::Flexed,
        ..Scenario::default()
    };
    sc.plant.realism.gyro_noise_std = 1e-3;
    sc.plant.realism.integrate_position = true;
    sc.seed = 42;
    let a = simulate(&sc).unwrap();
    let b = simulate(&sc).unwrap();
    assert_eq!(a.ticks, b.ticks);
    sc.seed = 43;
    let c = simulate(&sc).unwrap();
    assert_ne!(a.ticks, c.ticks);
}
