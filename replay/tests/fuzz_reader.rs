//! A stable-toolchain fuzz harness for the log reader and replay's interpretation of
//! logs, for machines without nightly Rust (the `cargo fuzz` target in `fuzz/` needs it).
//!
//! Deterministic: seeded mutations of valid logs (a simulated one, a recorder-style one
//! with overrides and a fault, and the golden logs in `logs/` when present), two kinds:
//!
//! * **byte level**: bit flips, byte overwrites, truncations, deletions, insertions,
//!   duplicated and swapped ranges, zeroed ranges — this exercises the MCAP reader;
//! * **structure level**: a valid MCAP file whose content is hostile — metadata JSON cut
//!   or with wrong types and absurd values, non-finite and extreme tick values, ticks out
//!   of order or repeated, missing channels — this exercises replay's checks and engines.
//!
//! Every input must give `Ok` or an `Err`, never a panic; a panicking input is saved to
//! `target/fuzz-crash-*.mcap`. `FUZZ_ITERATIONS` (default 400) and `FUZZ_SECONDS` (a time
//! budget, default none) bound the run.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use controller::Controller;
use plant::{Scenario, SetpointStep};
use replay::check::check;
use replay::closed::{counterfactual, PlantSetup};
use replay::counterfactual::baseline_controller;
use replay::synthetic::{InjectedFault, Trial};
use replay::Recording;
use schema::{pb, Log, LogWriter, RunMetadata};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// SplitMix64, so the harness has no dependencies and is reproducible.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

fn seeds(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let s = Scenario {
        duration: 1.0,
        setpoints: vec![
            SetpointStep { t: 0.0, p_d: 0.5 },
            SetpointStep { t: 0.5, p_d: -0.2 },
        ],
        ..Scenario::default()
    };
    let ctl = s.build_controller().unwrap();
    let trace = plant::simulate(&s).unwrap();
    let p = runlog::write_trace(
        &dir.join("sim.mcap"),
        &s,
        ctl.identity(),
        &trace,
        schema::RunKind::Sim,
    )
    .unwrap();
    out.push(("sim".to_string(), std::fs::read(p).unwrap()));
    let trial = Trial {
        scenario: Scenario {
            name: "fuzz-fault".into(),
            duration: 1.0,
            ..Scenario::default()
        },
        enable_tick: 5,
        fault: Some(InjectedFault {
            tick: 40,
            reenable_tick: 60,
            code: 4,
            cause: "fuzz".into(),
        }),
    };
    let p = trial.write(&dir.join("fault.mcap")).unwrap();
    out.push(("fault".to_string(), std::fs::read(p).unwrap()));
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("../logs");
    if let Ok(rd) = std::fs::read_dir(&golden) {
        let mut files: Vec<PathBuf> = rd
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .collect();
        files.sort();
        for f in files.into_iter().take(3) {
            if let Ok(b) = std::fs::read(&f) {
                out.push((f.display().to_string(), b));
            }
        }
    }
    out
}

fn mutate_bytes(rng: &mut Rng, src: &[u8]) -> Vec<u8> {
    let mut b = src.to_vec();
    for _ in 0..1 + rng.below(4) {
        let n = b.len();
        if n == 0 {
            b.push(rng.next() as u8);
            continue;
        }
        match rng.below(8) {
            0 => {
                let i = rng.below(n);
                b[i] ^= 1 << rng.below(8);
            }
            1 => {
                let i = rng.below(n);
                b[i] = [0, 0xff, 0x7f, 0x80][rng.below(4)];
            }
            2 => b.truncate(rng.below(n)),
            3 => {
                let i = rng.below(n);
                let len = rng.below(64).min(n - i);
                b.drain(i..i + len);
            }
            4 => {
                let i = rng.below(n);
                let extra: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
                b.splice(i..i, extra);
            }
            5 => {
                let i = rng.below(n);
                let len = rng.below(256).min(n - i);
                let chunk = b[i..i + len].to_vec();
                let j = rng.below(n);
                b.splice(j..j, chunk);
            }
            6 => {
                let i = rng.below(n);
                let len = rng.below(128).min(n - i);
                b[i..i + len].iter_mut().for_each(|x| *x = 0);
            }
            _ => {
                // Overwrite a little-endian length-like field with a huge value.
                let i = rng.below(n.saturating_sub(8).max(1));
                let v = [u64::MAX, u64::MAX / 2, 1 << 40, 0][rng.below(4)];
                for (k, byte) in v.to_le_bytes().iter().enumerate() {
                    if i + k < b.len() {
                        b[i + k] = *byte;
                    }
                }
            }
        }
    }
    b
}

const HOSTILE: [f64; 10] = [
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    0.0,
    -0.0,
    1e308,
    -1e308,
    5e-324,
    1e6,
    -3.0,
];

fn mutate_json(rng: &mut Rng, text: &str) -> String {
    match rng.below(5) {
        0 => text[..rng.below(text.len() + 1).min(text.len())].to_string(),
        1 => text.replacen(
            "0.3",
            ["1e300", "-1", "\"x\"", "null", "1e-300"][rng.below(5)],
            1,
        ),
        2 => text.replacen("0.01", ["0", "1e9", "-0.01", "NaN"][rng.below(4)], 1),
        3 => text.replacen("paper-swing", "other-plant", 1),
        _ => text.replacen("\"smc", "\"pid", 1),
    }
}

/// A valid MCAP file with hostile content.
fn mutate_structure(rng: &mut Rng, src: &[u8]) -> Option<Vec<u8>> {
    let log = Log::from_bytes(src).ok()?;
    let mut meta = RunMetadata::new();
    for (k, v) in log.metadata() {
        if k == schema::keys::SCHEMA_VERSION {
            continue;
        }
        let v = if rng.below(4) == 0 {
            mutate_json(rng, v)
        } else {
            v.clone()
        };
        if rng.below(12) != 0 {
            meta.set(k.clone(), v);
        }
    }
    let mut ticks: Vec<(u64, pb::Tick)> = log.ticks().to_vec();
    for _ in 0..rng.below(6) {
        if ticks.is_empty() {
            break;
        }
        let i = rng.below(ticks.len());
        let x = HOSTILE[rng.below(HOSTILE.len())];
        let t = &mut ticks[i].1;
        match rng.below(9) {
            0 => t.p = x,
            1 => t.v = x,
            2 => t.p_d = x,
            3 => t.u = x,
            4 => t.t = x,
            5 => t.overridden = !t.overridden,
            6 => t.tick = [u64::MAX, 0, t.tick + 1][rng.below(3)],
            7 => {
                let dup = ticks[i];
                ticks.insert(i, dup);
            }
            _ => {
                ticks.truncate(i);
            }
        }
    }
    let mut out = std::io::Cursor::new(Vec::new());
    let mut w = LogWriter::new(&mut out, "fuzz", &meta).ok()?;
    for (ns, s) in log.setpoints() {
        w.write_setpoint(*ns, s).ok()?;
    }
    for (ns, t) in &ticks {
        w.write_tick(*ns, t).ok()?;
    }
    if rng.below(3) != 0 {
        for (ns, p) in log.plant_states() {
            w.write_plant_state(*ns, p).ok()?;
        }
    }
    w.finish_into_inner().ok()?;
    Some(out.into_inner())
}

/// Everything replay does with a log, on one input. Errors are fine; panics are not.
fn exercise(bytes: &[u8]) {
    let Ok(rec) = Recording::from_bytes(bytes, "fuzz-input") else {
        return;
    };
    let _ = rec.run.scores();
    let Ok(mut ctl) = baseline_controller(&rec) else {
        return;
    };
    // Replay turns a panic of a controller or the plant into an error saying so: for the
    // fuzzer that is still a crash.
    let no_panic = |r: Result<(), replay::ReplayError>| {
        if let Err(e) = r {
            let e = e.to_string();
            assert!(!e.contains("panicked"), "{e}");
        }
    };
    no_panic(check(&rec, &mut ctl, "ran", 0.0).map(|_| ()));
    if rec.ticks().len() <= 2000 {
        if let Ok(setup) = PlantSetup::from_recording(&rec) {
            no_panic(counterfactual(&rec, &setup, &mut ctl).map(|_| ()));
            no_panic(replay::closed::fidelity(&rec, &setup).map(|_| ()));
        }
    }
}

#[test]
fn mutated_logs_never_panic() {
    let iterations: usize = std::env::var("FUZZ_ITERATIONS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(400);
    let budget = std::env::var("FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .map(Duration::from_secs_f64);
    let dir = tempfile::tempdir().unwrap();
    let corpus = seeds(dir.path());
    let mut rng = Rng(0x0e8c_a71c);
    let start = Instant::now();
    let mut parsed = 0;
    let mut done = 0;
    // Silence the default hook while panics are caught; report them ourselves.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut crash: Option<(usize, String, PathBuf)> = None;
    for i in 0..iterations {
        if budget.is_some_and(|b| start.elapsed() > b) {
            break;
        }
        let (name, src) = &corpus[i % corpus.len()];
        let input = if i % 3 == 2 {
            mutate_structure(&mut rng, src).unwrap_or_else(|| mutate_bytes(&mut rng, src))
        } else {
            mutate_bytes(&mut rng, src)
        };
        if Recording::from_bytes(&input, "x").is_ok() {
            parsed += 1;
        }
        if catch_unwind(AssertUnwindSafe(|| exercise(&input))).is_err() {
            let path = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join(format!("../target/fuzz-crash-{i}.mcap"));
            let _ = std::fs::write(&path, &input);
            crash = Some((i, name.clone(), path));
            break;
        }
        done += 1;
    }
    std::panic::set_hook(hook);
    if let Some((i, name, path)) = crash {
        panic!(
            "iteration {i} (mutation of {name}) panicked; input saved to {}",
            path.display()
        );
    }
    eprintln!(
        "fuzz_reader: {done} inputs ({parsed} still readable) in {:.1} s",
        start.elapsed().as_secs_f64()
    );
    assert!(done > 0);
}
