//! The paper's experimental findings (Section V-B) on the `swing-compressible` machine,
//! with ONE parameter set: the documented defaults with the experiment's inertia ratios
//! ([`InertiaPreset::Experiment`]), never changed per test. Where a finding is only partly
//! reproduced, the test asserts what the machine does and says so; `plant/README.md`
//! gives the numbers (`tests/compressible_report.rs` prints them).

#![allow(clippy::unwrap_used)] // tests: a panic is how a test fails

mod common;

use common::{fluctuation, run_setting, scores_of, H};
use plant::{
    run_closed_loop, CompressibleParams, InertiaPreset, PaperSwing, PlantParams, Pose, Setting,
};
use scores::SegmentScores;

const SETTINGS: [Setting; 3] = [Setting::A, Setting::B, Setting::C];

fn machine(pose: Pose) -> CompressibleParams {
    CompressibleParams::preset(pose, InertiaPreset::Experiment)
}

fn run(pose: Pose, setting: Setting, td_hat: f64) -> SegmentScores {
    run_setting(&machine(pose), setting, td_hat, 12.0).1
}

/// "In both configurations with all settings, the state trajectory penetrated the
/// switching surface." With the look-ahead at the spool's deadtime (300 ms) the state
/// crosses the surface by more than 0.1 rad after reaching it, in every setting and both
/// poses. `paper-swing` (the controller's own model, same deadtime) penetrates too after
/// its reaching phase (0.067 rad extended, 0.078 flexed, Setting B), but the machine
/// more than twice as far in Setting B, the setting that slides best on the model: the
/// surplus comes from what the quasistatic model leaves out. NOT reproduced for every
/// look-ahead: with 400 ms and more Settings B and C stop penetrating in the flexed
/// pose, and B from 500 ms in the extended one (see the README).
#[test]
fn the_state_penetrates_the_surface_in_all_settings_and_both_poses() {
    for pose in [Pose::Extended, Pose::Flexed] {
        for setting in SETTINGS {
            let s = run(pose, setting, 0.3);
            let pen = s.penetration.unwrap();
            assert!(pen > 0.1, "{pose:?} {setting:?}: penetration {pen}");
        }
    }
    for (j_up, pose) in [(1.34e5, Pose::Extended), (5.66e4, Pose::Flexed)] {
        let plant = PlantParams {
            j_up,
            ..PlantParams::default()
        };
        let mut ps = PaperSwing::new(plant, 0).unwrap();
        let params = CompressibleParams {
            j_cab: plant.j_cab,
            j_up,
            ..CompressibleParams::default()
        };
        let mut c = common::controller(&params, Setting::B, 0.3);
        let tr = run_closed_loop(&mut ps, &mut c, 1200, |_| common::P_D, |_| {});
        let model = scores_of(&tr).penetration.unwrap();
        let real = run(pose, Setting::B, 0.3).penetration.unwrap();
        assert!(
            real > 2.0 * model,
            "{pose:?}: machine {real} vs paper-swing {model}"
        );
    }
}

/// "The swing angle p converges to the desired angle p_d except the case without the
/// deadtime compensation": in the extended pose with `Td_hat = 0` the state never stays
/// in the 0.01 rad band (`t_sliding` is null) and its RMS distance from the surface is
/// more than 5 times that of any predictor setting of 300 ms or more in Setting B.
#[test]
fn without_the_predictor_the_extended_swing_does_not_converge_to_the_band() {
    let with: Vec<f64> = [0.3, 0.4, 0.5, 0.6]
        .iter()
        .map(|&td| run(Pose::Extended, Setting::B, td).sigma_rms.unwrap())
        .collect();
    let worst_with = with.iter().copied().fold(0.0, f64::max);
    for setting in SETTINGS {
        let s = run(Pose::Extended, setting, 0.0);
        assert_eq!(s.t_sliding, None, "{setting:?}: {s:?}");
        let rms = s.sigma_rms.unwrap();
        assert!(rms > 5.0 * worst_with, "{setting:?}: {rms} vs {worst_with}");
    }
}

/// "Setting B is more suitable than Settings A and C because the state trajectory is
/// the closest to the switching surface and the chattering of the control input u is
/// smaller." Reproduced against A (sigma_rms more than 3 times lower) and for the
/// chattering against C (`u_tv` more than 4 times lower), at 300 and 400 ms. NOT
/// reproduced: C slides as close as B on this machine (within 10 %, C slightly lower).
#[test]
fn extended_setting_b_slides_better_than_a_and_chatters_less_than_c() {
    for td in [0.3, 0.4] {
        let [a, b, c] = SETTINGS.map(|s| run(Pose::Extended, s, td));
        let (ra, rb, rc) = (
            a.sigma_rms.unwrap(),
            b.sigma_rms.unwrap(),
            c.sigma_rms.unwrap(),
        );
        assert!(ra > 3.0 * rb, "td {td}: A {ra} vs B {rb}");
        assert!(
            c.u_tv > 4.0 * b.u_tv,
            "td {td}: u_tv C {} vs B {}",
            c.u_tv,
            b.u_tv
        );
        assert!((rc - rb).abs() < 0.1 * rb, "td {td}: C {rc} vs B {rb}");
    }
}

/// "The undesirable velocity fluctuation seen in t ∈ [3 s, 5 s] with Td_hat = 300 ms is
/// suppressed with larger values of Td_hat." Measure: [`common::fluctuation`], the RMS
/// about its trend of `v - (p_d - p)/H` over [3, 5] s. In Setting B, 400 and 500 ms
/// cut it by more than 3 times; NOT reproduced at 600 ms, where the look-ahead exceeds
/// the machine's effective delay and the fluctuation comes back (above 300 ms's).
#[test]
fn extended_300ms_leaves_a_velocity_fluctuation_that_400_and_500ms_suppress() {
    let p = machine(Pose::Extended);
    let f = |td| fluctuation(&run_setting(&p, Setting::B, td, 12.0).0, H, 3.0, 5.0);
    let (f3, f4, f5, f6) = (f(0.3), f(0.4), f(0.5), f(0.6));
    assert!(f3 > 3.0 * f4, "300 ms {f3} vs 400 ms {f4}");
    assert!(f3 > 3.0 * f5, "300 ms {f3} vs 500 ms {f5}");
    assert!(
        f6 > f3,
        "600 ms {f6} vs 300 ms {f3} (expected to come back)"
    );
}

/// "In the flexed configuration the setting of the inertia parameters does not largely
/// affect the results, and the behaviour is acceptable with Td_hat from 300 to 600 ms."
/// Reproduced in part: from 300 to 600 ms every setting reaches the band, converges
/// within 0.75° without overshoot; Settings A and B differ less than in the extended
/// pose. NOT reproduced: the settings still differ (A's sigma_rms 2.6 times B's at
/// 300 ms; C at 600 ms penetrates by 0.46 rad with `u_tv` near 10).
#[test]
fn flexed_settings_differ_less_and_300_to_600ms_behave_acceptably() {
    for setting in SETTINGS {
        for td in [0.3, 0.4, 0.5, 0.6] {
            let s = run(Pose::Flexed, setting, td);
            assert!(s.t_reach.is_some(), "{setting:?} {td}: {s:?}");
            assert!(
                s.final_error < 0.75_f64.to_radians(),
                "{setting:?} {td}: {s:?}"
            );
            assert!(s.overshoot == 0.0, "{setting:?} {td}: {s:?}");
        }
    }
    for td in [0.3, 0.4] {
        let ratio = |pose| {
            let a = run(pose, Setting::A, td).sigma_rms.unwrap();
            let b = run(pose, Setting::B, td).sigma_rms.unwrap();
            a / b
        };
        let (ext, fl) = (ratio(Pose::Extended), ratio(Pose::Flexed));
        assert!(fl < ext, "td {td}: A/B flexed {fl} vs extended {ext}");
    }
}
