//! Figures of `swing-compressible` quoted in `plant/README.md`, printed (ignored by
//! default: `cargo test --release -p plant --test compressible_report -- --ignored
//! --nocapture`).

#![allow(clippy::unwrap_used, clippy::disallowed_macros)] // a report: prints, may panic

mod common;

use common::{fluctuation, run_setting};
use plant::{CompressibleParams, InertiaPreset, Pose, Setting};

#[test]
#[ignore]
fn report_findings_grid() {
    for pose in [Pose::Extended, Pose::Flexed] {
        let params = CompressibleParams::preset(pose, InertiaPreset::Experiment);
        println!(
            "{pose:?}: J_cab {:.4e} J_up {:.4e} k_h {:.3e} N m/rad f_n {:.3} Hz",
            params.j_cab,
            params.j_up,
            params.hydraulic_stiffness(),
            params.natural_frequency_hz()
        );
        println!(
            "  set td   t_reach t_slid  sigma_rms penetr  final    overshoot u_tv   sgn  fluct35"
        );
        for setting in [Setting::A, Setting::B, Setting::C] {
            for td in [0.0, 0.3, 0.4, 0.5, 0.6] {
                let (tr, s) = run_setting(&params, setting, td, 12.0);
                let o = |x: Option<f64>| x.map_or("   -   ".to_string(), |v| format!("{v:7.4}"));
                println!(
                    "  {setting:?}  {td:.1}  {} {} {}   {} {:.5} {:.5}   {:6.2} {:3}  {:.5}",
                    o(s.t_reach),
                    o(s.t_sliding),
                    o(s.sigma_rms),
                    o(s.penetration),
                    s.final_error,
                    s.overshoot,
                    s.u_tv,
                    s.u_sign_changes,
                    fluctuation(&tr, 1.5, 3.0, 5.0)
                );
            }
        }
    }
}

#[test]
#[ignore]
fn report_paper_swing_penetration() {
    use plant::{run_closed_loop, PaperSwing, PlantParams};
    for (j_up, pose) in [(1.34e5, "extended"), (5.66e4, "flexed")] {
        for setting in [Setting::A, Setting::B, Setting::C] {
            for td in [0.3, 0.4] {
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
                let mut c = common::controller(&params, setting, td);
                let tr = run_closed_loop(&mut ps, &mut c, 1200, |_| common::P_D, |_| {});
                let s = common::scores_of(&tr);
                println!(
                    "paper-swing {pose} {setting:?} td {td}: penetration {:?} sigma_rms {:?}",
                    s.penetration, s.sigma_rms
                );
            }
        }
    }
}

#[test]
#[ignore]
fn report_convergence_and_limit() {
    use plant::{run_closed_loop, PaperSwing, PlantParams, SwingCompressible};
    let traj = |p: CompressibleParams, td: f64| {
        let mut m = SwingCompressible::new(p, 3).unwrap();
        let mut c = common::controller(&p, Setting::B, td);
        let tr = run_closed_loop(&mut m, &mut c, 1200, |_| common::P_D, |_| {});
        let st = *m.solver_stats();
        (tr, st)
    };
    for pose in [Pose::Extended, Pose::Flexed] {
        let p = CompressibleParams::preset(pose, InertiaPreset::Experiment);
        for td in [0.3, 0.4] {
            let (a, sa) = traj(p, td);
            let (b, _) = traj(
                CompressibleParams {
                    step: p.step / 2.0,
                    ..p
                },
                td,
            );
            let (c, _) = traj(
                CompressibleParams {
                    step: p.step / 4.0,
                    ..p
                },
                td,
            );
            let d = |x: &plant::Trace, y: &plant::Trace| {
                x.ticks
                    .iter()
                    .zip(&y.ticks)
                    .map(|(r, s)| (r.plant.x_c - s.plant.x_c).abs())
                    .fold(0.0, f64::max)
            };
            println!(
                "{pose:?} B td {td}: max|dx| h vs h/2 {:.3e} rad, h/2 vs h/4 {:.3e} rad; Newton {:.2} it/substep, {} unconverged",
                d(&a, &b), d(&b, &c), sa.iterations as f64 / sa.substeps as f64, sa.unconverged
            );
        }
    }
    let reference = {
        let mut ps = PaperSwing::new(PlantParams::default(), 0).unwrap();
        let p = CompressibleParams::default();
        let mut c = common::controller(&p, Setting::B, 0.3);
        run_closed_loop(&mut ps, &mut c, 1200, |_| common::P_D, |_| {})
    };
    for scale in [1.0, 1e1, 1e2, 1e3, 1e4, 1e5] {
        let p = CompressibleParams::quasistatic_limit(scale);
        let (tr, _) = traj(p, 0.3);
        let g = tr
            .ticks
            .iter()
            .zip(&reference.ticks)
            .map(|(a, b)| (a.plant.x_c - b.plant.x_c).abs())
            .fold(0.0, f64::max);
        println!("limit: beta x {scale:e}: max|x_c - x_c(paper-swing)| = {g:.3e} rad");
    }
}

#[test]
#[ignore]
fn report_convergence_over_settings_and_seeds() {
    use plant::{run_closed_loop, SwingCompressible};
    let mut worst = (0.0f64, String::new());
    for pose in [Pose::Extended, Pose::Flexed] {
        let p = CompressibleParams::preset(pose, InertiaPreset::Experiment);
        for setting in [Setting::A, Setting::B, Setting::C] {
            for td in [0.0, 0.3, 0.6] {
                for seed in [1, 2] {
                    let traj = |p: CompressibleParams| {
                        let mut m = SwingCompressible::new(p, seed).unwrap();
                        let mut c = common::controller(&p, setting, td);
                        run_closed_loop(&mut m, &mut c, 1200, |_| common::P_D, |_| {})
                    };
                    let (a, b) = (
                        traj(p),
                        traj(CompressibleParams {
                            step: p.step / 2.0,
                            ..p
                        }),
                    );
                    let d = a
                        .ticks
                        .iter()
                        .zip(&b.ticks)
                        .map(|(r, s)| (r.plant.x_c - s.plant.x_c).abs())
                        .fold(0.0, f64::max);
                    println!("  {pose:?} {setting:?} td {td} seed {seed}: {d:.3e}");
                    if d > worst.0 {
                        worst = (d, format!("{pose:?} {setting:?} td {td} seed {seed}"));
                    }
                }
            }
        }
    }
    println!(
        "worst max|x_c(h) - x_c(h/2)| = {:.3e} rad at {}",
        worst.0, worst.1
    );
}

#[test]
#[ignore]
fn report_open_loop_convergence_of_chattering_commands() {
    use plant::{run_closed_loop, run_open_loop, SwingCompressible};
    for (pose, setting, td) in [
        (Pose::Extended, Setting::C, 0.0),
        (Pose::Extended, Setting::C, 0.6),
        (Pose::Flexed, Setting::A, 0.0),
    ] {
        let p = CompressibleParams::preset(pose, InertiaPreset::Experiment);
        let mut m = SwingCompressible::new(p, 2).unwrap();
        let mut c = common::controller(&p, setting, td);
        let tr = run_closed_loop(&mut m, &mut c, 1200, |_| common::P_D, |_| {});
        let u: Vec<f64> = tr.ticks[..1200].iter().map(|r| r.u_sent).collect();
        let ol = |p: CompressibleParams| {
            let mut m = SwingCompressible::new(p, 2).unwrap();
            run_open_loop(&mut m, &u, 0.01)
        };
        let (a, b) = (
            ol(p),
            ol(CompressibleParams {
                step: p.step / 2.0,
                ..p
            }),
        );
        let d = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x.0.x_c - y.0.x_c).abs())
            .fold(0.0, f64::max);
        println!(
            "open loop {pose:?} {setting:?} td {td}: u_tv {:.1}, max|dx_c| {d:.3e} rad",
            u.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>()
        );
    }
}
