//! Benchmarks of replay against the targets of issue 4: open-loop replay of a 60 s log at
//! least 1000× real time (under 60 ms); one 12 s closed-loop counterfactual under 20 ms;
//! `replay ci` over every golden log under 10 s; a 200-run Monte Carlo under 3 s.

use controller::Controller;
use criterion::{criterion_group, criterion_main, Criterion};
use plant::{Scenario, SetpointStep};
use replay::check::check;
use replay::ci::{run_ci, CiOptions};
use replay::closed::{counterfactual, PlantSetup};
use replay::counterfactual::baseline_controller;
use replay::sweep::{run_sweep, MonteCarlo, SweepSpec};
use replay::Recording;
use std::hint::black_box;
use std::path::Path;

/// A simulated log of `s`, as bytes.
fn log_bytes(dir: &Path, name: &str, s: &Scenario) -> Vec<u8> {
    let ctl = s.build_controller().expect("valid scenario");
    let trace = plant::simulate(s).expect("valid scenario");
    let path = dir.join(name);
    runlog::write_trace(&path, s, ctl.identity(), &trace, schema::RunKind::Sim)
        .expect("log written");
    std::fs::read(&path).expect("log read")
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temp dir");
    // 60 s with set-points in both directions, so the swing keeps moving.
    let long = Scenario {
        duration: 60.0,
        setpoints: [(0.0, 1.2), (15.0, -0.5), (30.0, 0.8), (45.0, 0.0)]
            .map(|(t, p_d)| SetpointStep { t, p_d })
            .to_vec(),
        ..Scenario::default()
    };
    let long_bytes = log_bytes(dir.path(), "long.mcap", &long);
    let long_rec = Recording::from_bytes(&long_bytes, "long.mcap").expect("log");
    let ref_bytes = log_bytes(dir.path(), "ref.mcap", &Scenario::default());
    let ref_rec = Recording::from_bytes(&ref_bytes, "ref.mcap").expect("log");

    c.bench_function("open_loop_check_60s_log", |b| {
        let mut ctl = baseline_controller(&long_rec).expect("controller");
        b.iter(|| {
            let r = check(black_box(&long_rec), &mut ctl, "ran", 0.0).expect("replay");
            assert!(r.equal());
            black_box(r.ticks)
        })
    });

    c.bench_function("open_loop_check_60s_log_with_reading", |b| {
        b.iter(|| {
            let rec = Recording::from_bytes(black_box(&long_bytes), "long.mcap").expect("log");
            let mut ctl = baseline_controller(&rec).expect("controller");
            black_box(check(&rec, &mut ctl, "ran", 0.0).expect("replay").equal())
        })
    });

    c.bench_function("closed_loop_counterfactual_12s", |b| {
        let setup = PlantSetup::from_recording(&ref_rec).expect("plant");
        let mut ctl = baseline_controller(&ref_rec).expect("controller");
        b.iter(|| {
            let t = counterfactual(black_box(&ref_rec), &setup, &mut ctl).expect("run");
            black_box(t.ticks.len())
        })
    });

    let mut g = c.benchmark_group("heavy");
    g.sample_size(10);
    g.bench_function("monte_carlo_200_runs_12s", |b| {
        let spec = SweepSpec {
            base: None,
            grid: Vec::new(),
            monte_carlo: Some(MonteCarlo {
                trials: 200,
                perturb: 0.15,
                seed: 1,
            }),
        };
        b.iter(|| {
            let r = run_sweep(black_box(&ref_rec), &spec, false).expect("sweep");
            black_box(r.results.len())
        })
    });
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("../logs");
    if golden.join(replay::ci::MANIFEST).exists() {
        g.bench_function("replay_ci_golden_logs", |b| {
            b.iter(|| {
                let r = run_ci(&golden, &CiOptions::default()).expect("ci");
                black_box(r.exit_code())
            })
        });
    }
    g.finish();
    lockstep(c, &long_rec);
}

/// The baseline and 10 variants of one 60 s log (`replay sim` with 10 variants, the unit
/// of a campaign), closed loop: one after the other and in lockstep
/// (`closed::counterfactual_many`) on one thread, and `replay_sim` on every core.
/// Throughput: simulated seconds of closed loop per wall second (11 x 60 s per iteration).
fn lockstep(c: &mut Criterion, rec: &Recording) {
    use controller::{Smc, SmcParams};
    use replay::closed::counterfactual_many;
    use replay::variants::{build_all, Variant};
    let setup = PlantSetup::from_recording(rec).expect("plant");
    let base = baseline_controller(rec).expect("controller");
    let p = *base.params();
    let mut ctls = vec![base];
    for i in 0..10 {
        let f = 0.8 + 0.04 * f64::from(i);
        ctls.push(
            Smc::new(SmcParams {
                h: p.h * f,
                m_p: p.m_p * (2.0 - f),
                ..p
            })
            .expect("variant"),
        );
    }
    let mut g = c.benchmark_group("baseline_and_10_variants_60s");
    g.sample_size(10);
    g.throughput(criterion::Throughput::Elements(11 * 60));
    g.bench_function("one_core_one_after_the_other", |b| {
        b.iter(|| {
            let n: usize = ctls
                .iter()
                .map(|c| {
                    let mut c = c.clone();
                    counterfactual(rec, &setup, &mut c)
                        .expect("run")
                        .ticks
                        .len()
                })
                .sum();
            black_box(n)
        })
    });
    g.bench_function("one_core_lockstep", |b| {
        b.iter(|| {
            let mut cs = ctls.clone();
            let mut refs: Vec<&mut dyn Controller> =
                cs.iter_mut().map(|c| c as &mut dyn Controller).collect();
            let n: usize = counterfactual_many(rec, &setup, &mut refs)
                .into_iter()
                .map(|t| t.expect("run").ticks.len())
                .sum();
            black_box(n)
        })
    });
    let variants: Vec<Variant> = (0..10)
        .map(|i| {
            let f = 0.8 + 0.04 * f64::from(i);
            Variant::parse(&format!("smc@1,h={},m_p={}", p.h * f, p.m_p * (2.0 - f)))
                .expect("variant")
        })
        .collect();
    let built = build_all(&variants, &p).expect("variants");
    // `replay sim` with 10 variants, all cores: 11 closed loops and the fidelity run.
    g.throughput(criterion::Throughput::Elements(12 * 60));
    // What `replay_sim` ran before the lockstep groups: one closed loop per rayon job,
    // then the fidelity run (scores left out, a few percent of the time).
    g.bench_function("runs_one_per_job_all_cores_then_fidelity", |b| {
        use rayon::prelude::*;
        b.iter(|| {
            let n: usize = ctls
                .par_iter()
                .map(|c| {
                    let mut c = c.clone();
                    counterfactual(rec, &setup, &mut c)
                        .expect("run")
                        .ticks
                        .len()
                })
                .sum();
            let f = replay::closed::fidelity(rec, &setup).expect("fidelity");
            black_box((n, f.ticks))
        })
    });
    g.bench_function("replay_sim_all_cores", |b| {
        b.iter(|| {
            let r = replay::counterfactual::replay_sim(rec, &built, None).expect("sim");
            black_box(r.rows.len())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
