//! Benchmarks of `swing-compressible` on one core: one simulated second of the machine
//! alone (10 000 substeps with a moving command; real-time factor = 1 s / the time per
//! iteration) and one 12 s closed-loop trial with the project's controller.

use controller::{Smc, SmcParams};
use criterion::{criterion_group, criterion_main, Criterion};
use plant::{run_closed_loop, CompressibleParams, InertiaPreset, Pose, SwingCompressible};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let params = CompressibleParams::preset(Pose::Extended, InertiaPreset::Experiment);
    c.bench_function("compressible_one_simulated_second", |b| {
        let mut m = SwingCompressible::new(params, 0).expect("valid machine");
        let mut k = 0u32;
        b.iter(|| {
            for _ in 0..100 {
                k = k.wrapping_add(1);
                // Full strokes both ways: reliefs, check valves and the dead band all act.
                let u = 0.8 * (f64::from(k % 400) / 400.0 * std::f64::consts::TAU).sin();
                m.advance(black_box(u), 0.01);
            }
            black_box(m.state().x_c)
        })
    });

    c.bench_function("compressible_closed_loop_trial_12s", |b| {
        b.iter(|| {
            let mut m = SwingCompressible::new(params, 0).expect("valid machine");
            let mut ctl = Smc::new(SmcParams {
                m_c: params.j_cab,
                m_p: params.j_up,
                td_hat: 0.4,
                ..SmcParams::default()
            })
            .expect("valid controller");
            let tr = run_closed_loop(
                &mut m,
                &mut ctl,
                1200,
                |_| std::f64::consts::FRAC_PI_2,
                |_| {},
            );
            black_box(tr.ticks.len())
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
