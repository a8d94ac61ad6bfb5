//! Benchmarks of the reference plant: simulated seconds per wall second (one core) of the
//! plant alone, of a 60 s closed-loop run and of four such runs one after the other and
//! batched (criterion's throughput, in "elem/s" = x real time), one closed-loop reference
//! trial, and the 200-trial robustness study on all cores.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use plant::{
    simulate, simulate_batch, study, Lockstep, PaperSwing, PlantParams, Pose, Scenario, Setting,
};
use rayon::prelude::*;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    // One 60 s closed-loop run (reference scenario, 6 001 ticks, 600 000 substeps): the
    // unit of a replay campaign. Throughput: simulated seconds per wall second.
    let mut g = c.benchmark_group("x_real_time");
    g.throughput(Throughput::Elements(60));
    g.bench_function("closed_loop_60s", |b| {
        let sc = Scenario {
            duration: 60.0,
            ..Scenario::default()
        };
        b.iter(|| {
            black_box(
                simulate(black_box(&sc))
                    .expect("valid scenario")
                    .ticks
                    .len(),
            )
        })
    });

    // Four different 60 s runs (Settings A/B/C extended, B flexed) on one core: one after
    // the other, and through `simulate_batch`, which interleaves their plants (a campaign's
    // throughput per core).
    let four: Vec<Scenario> = [
        (Pose::Extended, Setting::A),
        (Pose::Extended, Setting::B),
        (Pose::Extended, Setting::C),
        (Pose::Flexed, Setting::B),
    ]
    .into_iter()
    .map(|(pose, setting)| Scenario {
        pose,
        setting,
        duration: 60.0,
        ..Scenario::default()
    })
    .collect();
    g.throughput(Throughput::Elements(240));
    g.bench_function("closed_loop_60s_x4_one_after_the_other", |b| {
        b.iter(|| {
            let n: usize = four
                .iter()
                .map(|sc| simulate(black_box(sc)).expect("valid").ticks.len())
                .sum();
            black_box(n)
        })
    });
    g.bench_function("closed_loop_60s_x4_batch", |b| {
        b.iter(|| {
            let n: usize = simulate_batch(black_box(&four))
                .into_iter()
                .map(|r| r.expect("valid").ticks.len())
                .sum();
            black_box(n)
        })
    });

    // One simulated second of the plant alone (10 000 substeps), with a moving command so
    // the actuator is never trivially at rest.
    g.throughput(Throughput::Elements(1));
    g.bench_function("plant_one_simulated_second", |b| {
        let mut plant = PaperSwing::new(PlantParams::default(), 0).expect("valid plant");
        let mut k = 0u32;
        b.iter(|| {
            for _ in 0..100 {
                k = k.wrapping_add(1);
                let u = 0.6 * (f64::from(k % 400) / 400.0 * std::f64::consts::TAU).sin();
                plant.advance(black_box(u), 0.01);
            }
            black_box(plant.state().x_c)
        })
    });
    g.finish();

    // The plant alone, one simulated second (100 periods of 100 substeps, a moving
    // command) of K plants on one core: stepped alone (K = 1), their scalar substeps in
    // turn, and through `Lockstep` (four plants to an AVX2 register where the processor
    // has it). Throughput: simulated seconds per wall second, summed over the K plants
    // (aggregate x real time of one core).
    let mut g = c.benchmark_group("plant_lanes");
    let cmd = |j: usize, i: usize| {
        0.6 * ((j % 400) as f64 / 400.0 * std::f64::consts::TAU + i as f64).sin()
    };
    for k in [1usize, 4, 8, 11, 12] {
        g.throughput(Throughput::Elements(k as u64));
        let fresh = || -> Vec<PaperSwing> {
            (0..k)
                .map(|_| PaperSwing::new(PlantParams::default(), 0).expect("valid plant"))
                .collect()
        };
        g.bench_function(format!("{k}_scalar_in_turn"), |b| {
            let mut ps = fresh();
            let mut j = 0;
            b.iter(|| {
                for _ in 0..100 {
                    j += 1;
                    let u: Vec<f64> = (0..k).map(|i| cmd(j, i)).collect();
                    for _ in 0..100 {
                        for (p, &u) in ps.iter_mut().zip(&u) {
                            p.substep(black_box(u));
                        }
                    }
                }
                black_box(ps[0].state().x_c)
            })
        });
        g.bench_function(format!("{k}_lockstep"), |b| {
            let mut ps = fresh();
            let mut plan = Lockstep::new(&ps.iter().collect::<Vec<_>>());
            let mut j = 0;
            b.iter(|| {
                for _ in 0..100 {
                    j += 1;
                    let u: Vec<f64> = (0..k).map(|i| cmd(j, i)).collect();
                    let mut refs: Vec<&mut PaperSwing> = ps.iter_mut().collect();
                    plan.advance(&mut refs, black_box(&u), 100);
                }
                black_box(ps[0].state().x_c)
            })
        });
    }
    g.finish();

    c.bench_function("closed_loop_reference_trial_12s", |b| {
        let sc = Scenario::default();
        b.iter(|| {
            black_box(
                simulate(black_box(&sc))
                    .expect("valid scenario")
                    .ticks
                    .len(),
            )
        })
    });

    let mut g = c.benchmark_group("study");
    g.sample_size(10);
    g.bench_function("robustness_2x100_trials_20s", |b| {
        let trials = study::robustness(100, 0);
        b.iter(|| {
            let n: usize = trials
                .par_iter()
                .map(|(sc, _)| simulate(sc).expect("valid scenario").ticks.len())
                .sum();
            black_box(n)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
