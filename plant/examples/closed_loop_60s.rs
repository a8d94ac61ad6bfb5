//! 60 s closed-loop runs of the reference scenario on `paper-swing`: the workload of the
//! speed figures in `plant/README.md`, small enough to profile under
//! `valgrind --tool=callgrind`.
//!
//! `cargo run --release -p plant --example closed_loop_60s [N [batch]]`: `N` runs (1 by
//! default) one after the other, or with `batch` through `simulate_batch` (Settings A, B,
//! C and the flexed pose in turn, so the lanes are not the same run).

// A timing tool, not pure code: it reads the clock and prints.
#![allow(clippy::disallowed_methods, clippy::disallowed_macros)]

use plant::{simulate, simulate_batch, Pose, Scenario, Setting};
use std::time::Instant;

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(1);
    let batch = args.next().is_some_and(|a| a == "batch");
    let scenarios: Vec<Scenario> = (0..n)
        .map(|i| Scenario {
            duration: 60.0,
            setting: [Setting::B, Setting::A, Setting::C, Setting::B][i % 4],
            pose: [Pose::Extended, Pose::Extended, Pose::Extended, Pose::Flexed][i % 4],
            ..Scenario::default()
        })
        .collect();
    let t0 = Instant::now();
    let results = if batch {
        simulate_batch(&scenarios)
    } else {
        scenarios.iter().map(simulate).collect()
    };
    let dt = t0.elapsed().as_secs_f64();
    let mut sum = 0.0;
    for r in results {
        match r {
            Ok(tr) => sum += tr.ticks.last().map_or(0.0, |r| r.plant.x_c),
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(2);
            }
        }
    }
    println!(
        "{n} x 60 s{}: {:.2} ms per run, {:.0}x real time (sum of final x_c {sum:.12})",
        if batch { " (batch)" } else { "" },
        dt / n as f64 * 1e3,
        60.0 * n as f64 / dt
    );
}
