//! The deadtime estimate's bias and coverage on a seeded benchmark (issue 13, defect 7):
//! simulated logs over `T_d` 0.15-0.5 s, gyro noise 0-2e-3 rad/s (with a bias), set-point
//! steps 0.5-90 degrees, half from `excavlog sim` (closed loop, no CAN) and half virtual
//! recordings through the recorder and the simulated machine's CAN (quantisation, the
//! recorder's 2 ms from gyro sample to command, integrated position). Each log's
//! interval at 95 % must contain the plant's true deadtime at the nominal rate, minus a
//! one-sided binomial margin; a log the estimator calls not identifiable does not count
//! towards coverage, but the refusals are bounded and must be for small or noisy motions.
//!
//! `IDENTIFY_BENCH_N` (default 200) sets the number of logs; the figures are printed
//! (`cargo test --release -p analysis --test identify_benchmark -- --nocapture`) and go
//! into the README.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a panic is how a test fails

use analysis::identify::{identify, DeadtimeOptions};
use analysis::load::LoadedRun;
use plant::rng::Rng;
use plant::{Pose, Scenario, SetpointStep, Setting};
use recorder::control::{record_virtual, RecordOptions};
use recorder::trial::LoadedTrial;
use schema::RunKind;
use std::path::{Path, PathBuf};

/// One benchmark case.
#[derive(Debug, Clone, Copy)]
struct Case {
    i: usize,
    td: f64,
    noise: f64,
    bias: f64,
    step_deg: f64,
    recorded: bool,
    td_hat: f64,
    seed: u64,
}

fn cases(n: usize) -> Vec<Case> {
    let mut r = Rng::new(0x1DE7_2026);
    (0..n)
        .map(|i| {
            let td = 0.15 + 0.35 * r.uniform();
            // A fifth noise-free, the rest uniform to 2e-3 rad/s.
            let noise = if i % 5 == 0 { 0.0 } else { 2e-3 * r.uniform() };
            let bias = if noise > 0.0 {
                1e-3 * (r.uniform() - 0.5)
            } else {
                0.0
            };
            // Log-uniform 0.5 to 90 degrees, alternating sign.
            let step_deg = 0.5 * (180f64).powf(r.uniform()) * if i % 2 == 0 { 1.0 } else { -1.0 };
            let td_hat = [0.15, 0.3, 0.45][r.below(3) as usize];
            Case {
                i,
                td,
                noise,
                bias,
                step_deg,
                recorded: i % 2 == 1,
                td_hat,
                seed: r.next_u64() >> 1,
            }
        })
        .collect()
}

fn scenario(c: &Case) -> Scenario {
    let mut s = Scenario {
        name: format!("bench-{}", c.i),
        pose: if c.i % 3 == 2 {
            Pose::Flexed
        } else {
            Pose::Extended
        },
        setting: Setting::B,
        td_hat: c.td_hat,
        duration: 10.0,
        seed: c.seed,
        setpoints: vec![SetpointStep {
            t: 0.0,
            p_d: c.step_deg.to_radians(),
        }],
        ..Scenario::default()
    };
    s.plant.td = c.td;
    s.plant.realism.gyro_noise_std = c.noise;
    s.plant.realism.gyro_bias = c.bias;
    s
}

fn make_log(dir: &Path, c: &Case) -> PathBuf {
    let s = scenario(c);
    if c.recorded {
        let mut trial = LoadedTrial::example().unwrap();
        trial.config.model = s.clone();
        trial.config.controller_params.td_hat = c.td_hat;
        trial.config.model.setpoints[0].t = 0.0;
        let out = dir.join(format!("rec-{}", c.i));
        let opts = RecordOptions {
            out_dir: out,
            listen_only: false,
            duration: Some(s.duration),
            bus_name: "sim (virtual)".into(),
            fail_after_bytes: None,
            first_deadline_ns: 0,
        };
        let (summary, _) = record_virtual(&trial, &opts).unwrap();
        summary.writer.files[0].clone()
    } else {
        let ctl = s.build_controller().unwrap();
        let id = controller::Controller::identity(&ctl).clone();
        let trace = plant::simulate(&s).unwrap();
        let path = dir.join(format!("sim-{}.mcap", c.i));
        runlog::write_trace(&path, &s, &id, &trace, RunKind::Sim).unwrap()
    }
}

/// What one log gave.
#[derive(Debug, Clone)]
struct Outcome {
    case: Case,
    identifiable: bool,
    estimate: f64,
    se: f64,
    interval: [f64; 2],
    verdict: Option<String>,
    model_ratio: f64,
    rms: f64,
}

fn run_case(dir: &Path, c: &Case) -> Outcome {
    let path = make_log(dir, c);
    let run = LoadedRun::open(&path, format!("bench-{}", c.i)).unwrap();
    let id = identify(&run, &DeadtimeOptions::default()).unwrap();
    assert!(id.plant_td.is_some_and(|t| (t - c.td).abs() < 1e-12));
    Outcome {
        case: *c,
        identifiable: id.identifiable,
        estimate: id.td_estimate,
        se: id.td_uncertainty,
        interval: id.td_interval,
        verdict: id.verdict,
        model_ratio: id.fit.model_ratio,
        rms: id.fit.fit.rms_after,
    }
}

#[test]
fn deadtime_interval_covers_the_truth_at_its_level() {
    let n: usize = std::env::var("IDENTIFY_BENCH_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let dir = tempfile::tempdir().unwrap();
    let all = cases(n);
    let start = std::time::Instant::now();
    let threads = std::thread::available_parallelism()
        .map_or(1, |p| p.get())
        .min(2);
    let mut outcomes: Vec<Outcome> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let all = &all;
                let dir = dir.path();
                s.spawn(move || {
                    all.iter()
                        .skip(t)
                        .step_by(threads)
                        .map(|c| run_case(dir, c))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    });
    outcomes.sort_by_key(|o| o.case.i);
    let elapsed = start.elapsed().as_secs_f64();

    println!("  i kind  T_d     noise    step°    estimate   ± (1σ)     95 % interval        ok");
    for o in &outcomes {
        let c = &o.case;
        let inside = o.interval[0] <= c.td && c.td <= o.interval[1];
        println!(
            "{:3} {} {:.4} {:.2e} {:7.2} {:.6} {:.2e} [{:.5}, {:.5}] {}",
            c.i,
            if c.recorded { "rec " } else { "sim " },
            c.td,
            c.noise,
            c.step_deg,
            o.estimate,
            o.se,
            o.interval[0],
            o.interval[1],
            if !o.identifiable {
                format!("not identifiable: {}", o.verdict.as_deref().unwrap_or(""))
            } else if inside {
                "covered".into()
            } else {
                "MISSED".into()
            }
        );
    }
    let ident: Vec<&Outcome> = outcomes.iter().filter(|o| o.identifiable).collect();
    let m = ident.len();
    let covered = ident
        .iter()
        .filter(|o| o.interval[0] <= o.case.td && o.case.td <= o.interval[1])
        .count();
    let covered_1s = ident
        .iter()
        .filter(|o| (o.estimate - o.case.td).abs() <= o.se)
        .count();
    let errors: Vec<f64> = ident.iter().map(|o| o.estimate - o.case.td).collect();
    let mean = errors.iter().sum::<f64>() / m.max(1) as f64;
    let max = errors.iter().fold(0.0f64, |a, e| a.max(e.abs()));
    let z: Vec<f64> = ident
        .iter()
        .map(|o| (o.estimate - o.case.td) / o.se)
        .collect();
    let z_rms = (z.iter().map(|x| x * x).sum::<f64>() / m.max(1) as f64).sqrt();
    let coverage = covered as f64 / m.max(1) as f64;
    // One-sided binomial margin at 1 %: z_0.99 sqrt(p (1 - p) / m).
    let nominal = 0.95;
    let margin = 2.326 * (nominal * (1.0 - nominal) / m.max(1) as f64).sqrt();
    let ratio_max = outcomes.iter().map(|o| o.model_ratio).fold(0.0, f64::max);
    let mut by_ratio: Vec<&Outcome> = outcomes.iter().collect();
    by_ratio.sort_by(|a, b| b.model_ratio.total_cmp(&a.model_ratio));
    for o in by_ratio.iter().take(8) {
        println!(
            "ratio {:.2} (residual RMS {:.2e} rad/s): {:?}",
            o.model_ratio, o.rms, o.case
        );
    }
    println!(
        "model adequacy: residual / noise at most {ratio_max:.2} (threshold {})",
        analysis::identify::MODEL_RATIO_MAX
    );
    // Every benchmark log is simulated with the plant it is fitted with: none may be
    // called a model mismatch.
    assert!(ratio_max <= analysis::identify::MODEL_RATIO_MAX);
    println!(
        "benchmark: {n} logs in {elapsed:.1} s ({threads} threads); {m} identified, {} not \
         identifiable; 95 % coverage {covered}/{m} = {coverage:.3} (pass >= {:.3}); 1σ \
         coverage {covered_1s}/{m} = {:.3} (nominal 0.683); error mean {:+.2e} s, max |e| \
         {max:.2e} s; RMS of error/σ {z_rms:.2}",
        n - m,
        nominal - margin,
        covered_1s as f64 / m.max(1) as f64,
        mean
    );
    assert!(
        coverage >= nominal - margin,
        "95 % coverage {coverage:.3} below {:.3}",
        nominal - margin
    );
    // Refusals: bounded, explained, and never for a large, clean motion.
    assert!(m * 10 >= n * 7, "only {m} of {n} identified");
    for o in &outcomes {
        if !o.identifiable {
            assert!(o
                .verdict
                .as_deref()
                .is_some_and(|v| v.starts_with("not identifiable")));
            assert!(
                o.case.step_deg.abs() < 10.0 || o.case.noise > 1e-3,
                "refused a {}° step with noise {}: {:?}",
                o.case.step_deg,
                o.case.noise,
                o.verdict
            );
        }
    }
    // The bias is gone: well below a millisecond on average.
    assert!(mean.abs() < 5e-4, "mean error {mean}");
}
