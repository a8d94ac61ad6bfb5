//! Where a `paper-swing` substep's time goes: ns per substep with K plants stepped in turn
//! (K = 1 is latency-bound, large K throughput-bound), next to the latency and throughput
//! of the divider (scalar and 2-lane `divsd`/`sqrtsd`/`divpd`/`sqrtpd`), all in ns.
//!
//! `cargo run --release -p plant --example substep_probe [K]`

// A timing tool, not pure code: it reads the clock and prints.
#![allow(clippy::disallowed_methods, clippy::disallowed_macros)]

use plant::{PaperSwing, PlantParams};
use std::hint::black_box;
use std::time::Instant;

const N: usize = 2_000_000;

fn plants(k: usize) -> f64 {
    let mut ps: Vec<PaperSwing> = (0..k)
        .map(|_| PaperSwing::new(PlantParams::default(), 0).expect("valid"))
        .collect();
    let steps = N / k;
    let t0 = Instant::now();
    for j in 0..steps {
        let base = ((j / 100) % 400) as f64 / 400.0 * std::f64::consts::TAU;
        for (i, p) in ps.iter_mut().enumerate() {
            p.substep(0.6 * (base + i as f64).sin());
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    black_box(ps.iter().map(|p| p.state().x_c).sum::<f64>());
    dt / (steps * k) as f64 * 1e9
}

/// ns per operation of 8 independent chains of `op`.
fn throughput(op: fn(f64) -> f64) -> f64 {
    let mut x = [1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8].map(black_box);
    let t0 = Instant::now();
    for _ in 0..N / 8 {
        for v in x.iter_mut() {
            *v = op(*v);
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    black_box(x);
    dt / N as f64 * 1e9
}

/// ns per operation of one dependent chain of `op`.
fn latency(op: fn(f64) -> f64) -> f64 {
    let mut x = black_box(1.1);
    let t0 = Instant::now();
    for _ in 0..N {
        x = op(x);
    }
    let dt = t0.elapsed().as_secs_f64();
    black_box(x);
    dt / N as f64 * 1e9
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "sse2")]
fn pair_throughput(sqrt: bool) -> f64 {
    use std::arch::x86_64::*;
    let mut x = [
        _mm_set_pd(1.1, 1.2),
        _mm_set_pd(1.3, 1.4),
        _mm_set_pd(1.5, 1.6),
        _mm_set_pd(1.7, 1.8),
    ];
    let d = _mm_set1_pd(black_box(1.000_000_1));
    let one = _mm_set1_pd(1.0);
    let t0 = Instant::now();
    for _ in 0..N / 8 {
        for v in x.iter_mut() {
            *v = if sqrt {
                _mm_add_pd(_mm_sqrt_pd(*v), one)
            } else {
                _mm_div_pd(*v, d)
            };
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    black_box(x);
    dt / N as f64 * 1e9
}

fn main() {
    if let Some(k) = std::env::args().nth(1).and_then(|a| a.parse().ok()) {
        println!("K = {k}: {:.1} ns per plant-substep", plants(k));
        return;
    }
    let cyc = |ns: f64| ns;
    let d = black_box(1.000_000_1);
    for (name, t, l) in [
        (
            "divsd",
            throughput(|x| x / 1.000_000_1),
            latency(|x| x / 1.000_000_1),
        ),
        (
            "sqrtsd(+1)",
            throughput(|x| x.sqrt() + 1.0),
            latency(|x| x.sqrt() + 1.0),
        ),
        ("addsd", throughput(|x| x + 1.0), latency(|x| x + 1.0)),
        (
            "mulsd",
            throughput(|x| x * 1.000_000_1),
            latency(|x| x * 1.000_000_1),
        ),
    ] {
        println!(
            "{name:>12}: throughput {:.1} ns, latency {:.1} ns",
            cyc(t),
            cyc(l)
        );
    }
    black_box(d);
    #[cfg(target_arch = "x86_64")]
    println!(
        "2-lane divpd: {:.1} ns per lane, sqrtpd(+1): {:.1} ns per lane",
        // SAFETY: SSE2 is part of the x86_64 baseline.
        cyc(unsafe { pair_throughput(false) }),
        // SAFETY: as above.
        cyc(unsafe { pair_throughput(true) })
    );
    for k in [1, 2, 3, 4, 6, 8, 12] {
        let ns = plants(k);
        println!(
            "K = {k:>2} plants in turn: {ns:.1} ns per plant-substep \
             ({:.0}x real time per core)",
            1e9 / (ns * 1e4)
        );
    }
}
