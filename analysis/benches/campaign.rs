//! Benchmark of issue 10, item 5: campaign throughput, end to end from the log files to
//! the Parquet dataset (reading, the closed loops of the baseline and every variant, the
//! fidelity run, scoring, writing the parts), in one process on one core and on both.
//!
//! The workload: 8 logs of 60 s (6 001 ticks each), the baseline plus 4 variants: 40
//! closed-loop runs, 2 400 simulated seconds per iteration. Criterion reports runs/s
//! (elements); simulated seconds per second are 60 times that.
//!
//! Run: `cargo bench -p analysis --bench campaign`.

use analysis::campaign::{run_campaign, CampaignOptions, Shard};
use controller::Controller;
use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use plant::Scenario;
use replay::variants::Variant;
use schema::RunKind;
use std::path::{Path, PathBuf};
use std::time::Duration;

const LOGS: usize = 8;
const VARIANTS: [&str; 4] = [
    "smc@1,td_hat=0.4",
    "smc@1,td_hat=0.2",
    "smc@1,h=1.0",
    "smc-satvel@1,v_max=0.5",
];

/// `LOGS` simulated 60 s trials with different deadtimes and seeds, written to `dir`.
fn fleet(dir: &Path) -> Vec<PathBuf> {
    (0..LOGS)
        .map(|i| {
            let mut s = Scenario {
                duration: 60.0,
                name: format!("bench-{i}"),
                seed: i as u64,
                ..Scenario::default()
            };
            s.plant.td = 0.27 + 0.01 * i as f64;
            let id = s.build_controller().expect("controller").identity().clone();
            let trace = plant::simulate(&s).expect("simulates");
            runlog::write_trace(
                &dir.join(format!("t{i}.mcap")),
                &s,
                &id,
                &trace,
                RunKind::Sim,
            )
            .expect("writes")
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = fleet(dir.path());
    let variants: Vec<Variant> = VARIANTS
        .iter()
        .map(|v| Variant::parse(v).expect("variant"))
        .collect();
    let runs = (LOGS * (1 + VARIANTS.len())) as u64;
    let mut g = c.benchmark_group("campaign");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    g.throughput(Throughput::Elements(runs));
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        g.bench_function(
            format!("8 logs x 60 s, baseline + 4 variants, {threads} thread(s)"),
            |b| {
                b.iter_batched(
                    || tempfile::tempdir().expect("out"),
                    |out| {
                        let opts = CampaignOptions {
                            variants: variants.clone(),
                            plant: None,
                            out: out.path().join("ds"),
                            shard: Shard::default(),
                        };
                        pool.install(|| run_campaign(&logs, &opts, &mut |_, _| {}))
                            .expect("campaign");
                        out
                    },
                    BatchSize::PerIteration,
                );
            },
        );
    }
    g.finish();
}

criterion_group!(campaign_benches, benches);
criterion_main!(campaign_benches);
