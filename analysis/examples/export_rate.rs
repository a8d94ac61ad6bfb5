//! Export throughput, wall clock and CPU time per stage (so a figure measured on a busy
//! machine still says what the code costs): builds a log of N ticks in memory, then
//! times the `ticks` table build, the Parquet encoding and the file write.
//!
//! Run: `cargo run --release -p analysis --example export_rate -- [N] [OUT_DIR]`

#[path = "../tests/common/mod.rs"]
mod common;

use schema::{LogWriter, RunKind};
use std::time::Instant;

/// CPU time of this process so far [s] (user + system, from /proc/self/stat).
fn cpu() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = s
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let ticks = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|x| x.parse().ok())
        .unwrap_or(1_000_000);
    let dir = std::env::args()
        .nth(2)
        .map(std::path::PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let tmp = tempfile::tempdir().expect("tempdir");
    let src = common::sim_log(tmp.path(), "src", 0.3, 0.3, 12.0);
    let src = schema::Log::open(&src).expect("reads");
    let mut w = LogWriter::new(
        std::io::Cursor::new(Vec::new()),
        "mem",
        &schema::RunMetadata::with_kind(RunKind::Sim),
    )
    .expect("writer");
    for k in 0..n {
        let mut t = src.ticks()[k % src.ticks().len()].1;
        t.tick = k as u64;
        w.write_tick(k as u64 * 10_000_000, &t).expect("tick");
    }
    let bytes = w.finish_into_inner().expect("finish").into_inner();
    let log = schema::Log::from_bytes(&bytes).expect("reads");
    let path = dir.join("export_rate.parquet");
    for round in 0..3 {
        let (w0, c0) = (Instant::now(), cpu());
        let batch = analysis::tables::ticks(&log).expect("table");
        let (w1, c1) = (Instant::now(), cpu());
        let out =
            analysis::export::write_parquet(std::io::sink(), "ticks", &batch, Vec::new(), &path)
                .expect("encode");
        let (w2, c2) = (Instant::now(), cpu());
        let f =
            std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&path).expect("file"));
        let f =
            analysis::export::write_parquet(f, "ticks", &batch, Vec::new(), &path).expect("write");
        drop(f);
        let (w3, c3) = (Instant::now(), cpu());
        let _ = std::fs::remove_file(&path);
        let _ = out;
        let rate = |a: Instant, b: Instant| n as f64 / (b - a).as_secs_f64() / 1e6;
        let crate_ = |a: f64, b: f64| {
            if b > a {
                n as f64 / (b - a) / 1e6
            } else {
                f64::NAN
            }
        };
        println!(
            "round {round}: table {:.1} M rows/s (cpu {:.1}), encode {:.1} M rows/s (cpu {:.1}), file {:.1} M rows/s (cpu {:.1}), table+file {:.1} M rows/s wall",
            rate(w0, w1), crate_(c0, c1), rate(w1, w2), crate_(c1, c2), rate(w2, w3), crate_(c2, c3),
            n as f64 / ((w1 - w0) + (w3 - w2)).as_secs_f64() / 1e6,
        );
        let _ = c3;
    }
}
