//! Benchmarks of the actuator model: the closed-form Γ_s against the bisection reference.

use criterion::{criterion_group, criterion_main, Criterion};
use hydraulics::{reference::gamma_s_bisect, Actuator};
use std::hint::black_box;

/// A fixed spread of operating points (velocity, input) around the controller's use.
fn points() -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for i in 0..16 {
        for j in 0..8 {
            let v = -1.5 + 0.2 * i as f64;
            let u = -1.0 + 2.0 * j as f64 / 7.0;
            out.push((v, u));
        }
    }
    out
}

fn bench(c: &mut Criterion) {
    let a = Actuator::default();
    let pts = points();
    let eta = 0.01 / 3.37e4;
    let mut g = c.benchmark_group("gamma_s");
    g.bench_function("closed_form", |b| {
        let mut i = 0;
        b.iter(|| {
            let (v, u) = pts[i % pts.len()];
            i += 1;
            black_box(a.gamma_s(black_box(eta), black_box(v), black_box(u)))
        })
    });
    g.bench_function("bisection", |b| {
        let mut i = 0;
        b.iter(|| {
            let (v, u) = pts[i % pts.len()];
            i += 1;
            black_box(gamma_s_bisect(
                &a,
                black_box(eta),
                black_box(v),
                black_box(u),
            ))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
