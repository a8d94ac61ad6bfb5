//! One (or `N`) 60 s closed-loop runs of the reference scenario on `paper-swing`: the
//! workload of the speed figures in `plant/README.md`, small enough to profile under
//! `valgrind --tool=callgrind`.
//!
//! `cargo run --release -p plant --example closed_loop_60s [N]`

use plant::{simulate, Scenario};
use std::time::Instant;

fn main() {
    let n: u32 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1);
    let sc = Scenario {
        duration: 60.0,
        ..Scenario::default()
    };
    let t0 = Instant::now();
    let mut last = 0.0;
    for _ in 0..n {
        match simulate(&sc) {
            Ok(tr) => last = tr.ticks.last().map_or(0.0, |r| r.plant.x_c),
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(2);
            }
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "{n} x 60 s: {:.2} ms per run, {:.0}x real time (final x_c {last:.12})",
        dt / f64::from(n) * 1e3,
        60.0 * f64::from(n) / dt
    );
}
