//! Benchmark of one controller tick with the 30-step predictor (Setting B, `Td_hat = 0.3 s`).

use controller::{Controller, Smc, SmcParams, TickInput};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let mut ctl = Smc::new(SmcParams::default()).expect("default parameters are valid");
    // Warm the predictor buffer with a realistic command history.
    let mut p = 0.0;
    for k in 0..200 {
        let v = 0.4 * (k as f64 * 0.01).min(1.0);
        p += v * 0.01;
        ctl.tick(&TickInput {
            p,
            v,
            p_d: std::f64::consts::FRAC_PI_2,
        });
    }
    let mut k = 0u32;
    c.bench_function("controller_tick_predictor_30", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let p = 0.8 + 1e-4 * f64::from(k % 100);
            black_box(ctl.tick(black_box(&TickInput {
                p,
                v: 0.35,
                p_d: std::f64::consts::FRAC_PI_2,
            })))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
