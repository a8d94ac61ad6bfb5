//! Property test over trial configurations (issue 11, item 7): whatever numbers a trial
//! TOML holds (0, negative, NaN, infinities, 1e300, huge integers, wrong types), loading
//! it either fails with an error that names the file and the field, or gives a
//! configuration that a short virtual recording runs without panicking, in bounded time,
//! with a bounded queue and the expected number of ticks.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used, clippy::expect_used)] // a panic is how a test fails

use proptest::prelude::*;
use proptest::test_runner::TestRunner;
use recorder::control::{self, RecordOptions};
use recorder::error::chain;
use recorder::trial::{limits, LoadedTrial};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Duration;

/// Every numeric key of a trial configuration: (TOML table, key), and a range of
/// plausible values `(lo, hi, integer)` the generator also draws from, so that most cases
/// get past loading and are recorded.
type Field = (&'static str, &'static str);
const FIELDS: &[(Field, (f64, f64, bool))] = &[
    (("controller_params", "t"), (0.001, 0.2, false)),
    (("controller_params", "h"), (0.1, 10.0, false)),
    (("controller_params", "m_c"), (1e3, 1e6, false)),
    (("controller_params", "m_p"), (1e3, 1e6, false)),
    (("controller_params", "td_hat"), (0.0, 0.5, false)),
    (("controller_params", "g_hat"), (-1e4, 1e4, false)),
    (("model", "period"), (0.001, 1.0, false)),
    (("model", "duration"), (0.01, 100.0, false)),
    (("model", "td_hat"), (0.0, 1.0, false)),
    (("model", "h"), (0.1, 10.0, false)),
    (("model", "g_hat"), (-1e4, 1e4, false)),
    (("model", "seed"), (0.0, 1e9, true)),
    (("model", "m_c"), (1e3, 1e6, false)),
    (("model", "m_p"), (1e3, 1e6, false)),
    (("model.plant", "td"), (0.0, 1.0, false)),
    (("model.plant", "step"), (1e-5, 1e-3, false)),
    (("model.plant", "j_cab"), (1e3, 1e5, false)),
    (("model.plant", "k_s"), (1e6, 1e8, false)),
    (("model.plant", "w0"), (10.0, 200.0, false)),
    (("model.plant.realism", "gyro_noise_std"), (0.0, 0.1, false)),
    (("model.plant.realism", "gyro_bias"), (-0.01, 0.01, false)),
    (
        ("model.plant.realism", "gyro_resolution"),
        (0.0, 0.01, false),
    ),
    (
        ("model.plant.realism", "coulomb_friction"),
        (0.0, 1e4, false),
    ),
    (
        ("model.plant.realism", "viscous_friction"),
        (0.0, 1e4, false),
    ),
    (
        ("model.plant.realism", "external_torque"),
        (-1e4, 1e4, false),
    ),
    (("sim", "enable_at"), (0.0, 1.0, false)),
    (("log", "rotate_mb"), (1.0, 1000.0, false)),
    (("log", "rotate_s"), (1.0, 1000.0, false)),
    (("log", "chunk_s"), (0.01, 1.0, false)),
    (("log", "queue"), (16.0, 100_000.0, true)),
    (("rt", "fifo_priority"), (0.0, 0.0, true)),
    (("safety", "stale_periods"), (1.0, 10.0, true)),
    (("safety", "operator_timeout_periods"), (1.0, 5.0, true)),
];

/// A plausible value of field `i` of [`FIELDS`].
fn plausible(i: usize) -> impl Strategy<Value = (Field, String)> {
    let (f, (lo, hi, int)) = FIELDS[i];
    (0.0f64..=1.0).prop_map(move |x| {
        let v = lo + x * (hi - lo);
        let text = if int {
            format!("{}", v.round() as i64)
        } else {
            format!("{v:e}")
        };
        (f, text)
    })
}

/// A TOML value for a numeric field: absurd ones, wrong types, and plausible numbers.
fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => prop::sample::select(vec![
            "0", "-1", "1", "2", "5", "16", "50", "51", "0.0", "-0.0", "1e300", "-1e300",
            "1e-300", "1e-12", "nan", "-nan", "inf", "-inf", "\"NaN\"", "\"1\"", "true",
            "[]", "{}", "9223372036854775807", "-9223372036854775808", "100000000000",
            "1e11", "0.001", "0.01", "0.02", "0.5", "1.0", "1.5", "10", "100", "1000000",
            "1000001", "2592000", "2592001", "65536", "1e-6", "1e-4", "1e-3", "1e9",
        ])
        .prop_map(str::to_string),
        2 => (-1e4f64..1e4).prop_map(|x| format!("{x:e}")),
        1 => (0.0f64..2.0).prop_map(|x| format!("{x}")),
        1 => any::<i64>().prop_map(|x| x.to_string()),
        1 => (0i64..200).prop_map(|x| x.to_string()),
    ]
}

/// An injection string with random (possibly absurd) numbers.
fn injection() -> impl Strategy<Value = String> {
    let num = prop::sample::select(vec![
        "0", "0.01", "0.02", "1", "-1", "1e300", "nan", "inf", "2592000", "2592001", "x", "",
    ]);
    let kind = prop::sample::select(vec![
        "gyro-dropout",
        "bad-crc",
        "nan",
        "counter-jump",
        "operator-release",
        "smoke",
    ]);
    (kind, num.clone(), prop::option::of(num)).prop_map(|(k, a, d)| match d {
        Some(d) => format!("{k}@{a}:{d}"),
        None => format!("{k}@{a}"),
    })
}

/// A configuration: 1 to 4 numeric fields set to random values, maybe an injection, a
/// set-point step and an allow-list with random numbers.
#[derive(Debug, Clone)]
struct Case {
    fields: Vec<(Field, String)>,
    injection: Option<String>,
    setpoint: Option<(String, String)>,
    allowed_tx: Option<String>,
    /// The controller spec, maybe with a period override.
    controller: Option<String>,
}

impl Case {
    fn toml(&self) -> String {
        let mut top = Vec::new();
        let mut tables: Vec<(&str, Vec<String>)> = Vec::new();
        let mut put = |table: &'static str, line: String| {
            if table.is_empty() {
                top.push(line);
            } else if let Some((_, v)) = tables.iter_mut().find(|(t, _)| *t == table) {
                v.push(line);
            } else {
                tables.push((table, vec![line]));
            }
        };
        for ((table, key), v) in &self.fields {
            put(table, format!("{key} = {v}"));
        }
        if let Some(i) = &self.injection {
            put("sim", format!("injections = [{i:?}]"));
        }
        if let Some(a) = &self.allowed_tx {
            put("", format!("allowed_tx = [0x200, 0x7A0, {a}]"));
        }
        if let Some(c) = &self.controller {
            put("", format!("controller = {c:?}"));
        }
        let mut out = top.join("\n");
        out.push('\n');
        for (t, lines) in &tables {
            out.push_str(&format!("[{t}]\n{}\n", lines.join("\n")));
        }
        if let Some((t, p)) = &self.setpoint {
            out.push_str(&format!("[[model.setpoints]]\nt = {t}\np_d = {p}\n"));
        }
        out
    }

    /// The names an error about this case may use.
    fn names(&self) -> Vec<String> {
        let mut n: Vec<String> = self
            .fields
            .iter()
            .map(|((_, k), _)| k.to_string())
            .collect();
        if self.injection.is_some() {
            n.extend(["injections".into(), "injection".into()]);
        }
        if self.setpoint.is_some() {
            n.extend(["setpoints".into(), "t".into(), "p_d".into()]);
        }
        if self.allowed_tx.is_some() {
            n.push("allowed_tx".into());
        }
        if self.controller.is_some() {
            // The spec's period override, or the period it makes too short or too long
            // for the operator timeout.
            n.extend(["controller".into(), "t".into(), "period".into()]);
        }
        n
    }
}

fn case() -> impl Strategy<Value = Case> {
    let good = (0..FIELDS.len()).prop_flat_map(plausible);
    let absurd = (prop::sample::select(FIELDS.to_vec()), value()).prop_map(|((f, _), v)| (f, v));
    (
        prop::collection::vec(good, 0..=6),
        prop::collection::vec(absurd, 0..=2),
        prop::option::weighted(0.3, injection()),
        prop::option::weighted(0.1, (value(), value())),
        prop::option::weighted(0.05, value()),
        prop::option::weighted(
            0.1,
            prop::sample::select(vec![
                "smc@1,t=0",
                "smc@1,t=1e-12",
                "smc@1,t=0.002",
                "smc@1,t=0.5",
                "smc@1,t=2",
                "smc@1,t=1e300",
                "smc@1,t=nan",
                "smc-satvel@1",
            ])
            .prop_map(str::to_string),
        ),
    )
        .prop_map(
            |(good, absurd, injection, setpoint, allowed_tx, controller)| {
                // The absurd values win; one value per key (TOML rejects a key given
                // twice: that error would name it too, but says nothing about ranges).
                let mut fields = absurd;
                fields.extend(good);
                let mut seen = Vec::new();
                fields.retain(|(f, _)| {
                    let new = !seen.contains(f);
                    seen.push(*f);
                    new
                });
                // Keep the real-time settings harmless: never ask for SCHED_FIFO in a
                // test (a valid priority would run the test thread at real-time
                // priority).
                fields.retain(|((t, k), v)| {
                    !(*t == "rt"
                        && *k == "fifo_priority"
                        && v.parse::<i64>().is_ok_and(|p| (1..=99).contains(&p)))
                });
                fields.sort();
                Case {
                    fields,
                    injection,
                    setpoint,
                    allowed_tx,
                    controller,
                }
            },
        )
}

/// Peak resident set of this process [kB] (Linux), if known.
fn peak_rss_kb() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

const DURATION: f64 = 0.05;

fn check(c: &Case) -> Result<(), TestCaseError> {
    let text = c.toml();
    let loaded = LoadedTrial::from_toml(&text, "prop.toml", Path::new("."));
    let trial = match loaded {
        Err(e) => {
            let e = chain(&e);
            prop_assert!(e.contains("prop.toml"), "no file named in {e:?}\n{text}");
            // The field as the messages write it: `key = value` (ours and TOML's
            // snippet), `` `key` `` (parameter errors), `key[i]` (lists).
            let names = c.names();
            let named = names.iter().any(|n| {
                [format!("{n} ="), format!("`{n}`"), format!("{n}[")]
                    .iter()
                    .any(|form| e.contains(form.as_str()))
            });
            prop_assert!(named, "error names none of {names:?}: {e}\n{text}");
            REFUSED.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        }
        Ok(t) => t,
    };
    // What loaded is within the documented ranges.
    let cfg = &trial.config;
    prop_assert!((limits::QUEUE.0..=limits::QUEUE.1).contains(&cfg.log.queue));
    prop_assert!(cfg.log.chunk_s > 0.0 && cfg.log.chunk_s <= 1.0);
    prop_assert!((1..=10).contains(&cfg.safety.stale_periods));
    let ctl = trial.build_controller().unwrap();
    let period = controller::Controller::period(&ctl);
    prop_assert!((1e-3..=1.0).contains(&period), "period {period}\n{text}");
    prop_assert!(cfg.safety.operator_timeout_periods as f64 * period <= 1.0 + 1e-9);
    trial
        .validate()
        .map_err(|e| TestCaseError::fail(chain(&e)))?;

    // A short virtual recording, on its own thread with a deadline.
    let dir = tempfile::tempdir().unwrap();
    let opts = RecordOptions {
        out_dir: dir.path().to_path_buf(),
        listen_only: false,
        duration: Some(DURATION),
        bus_name: "sim".into(),
        fail_after_bytes: None,
        first_deadline_ns: 0,
    };
    let (tx, rx) = mpsc::channel();
    let t2 = trial.clone();
    let th = std::thread::spawn(move || {
        let r = control::record_virtual(&t2, &opts).map(|(s, _)| s);
        let _ = tx.send(r);
    });
    let r = match rx.recv_timeout(Duration::from_secs(60)) {
        Ok(r) => r,
        Err(mpsc::RecvTimeoutError::Timeout) => {
            return Err(TestCaseError::fail(format!(
                "record_virtual did not finish in 60 s\n{text}"
            )))
        }
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            let _ = th.join();
            return Err(TestCaseError::fail(format!(
                "record_virtual panicked\n{text}"
            )));
        }
    };
    th.join().unwrap();
    let summary = r.map_err(|e| TestCaseError::fail(format!("record_virtual: {e}\n{text}")))?;
    let period_ns = (period * 1e9).round() as u64;
    let want = (DURATION * 1e9) as u64 / period_ns + 1;
    prop_assert_eq!(summary.ticks, want, "period {} s\n{}", period, text);
    prop_assert!(!summary.writer.files.is_empty(), "no file\n{}", text);
    LOADED.fetch_add(1, Ordering::Relaxed);
    if let Some(kb) = peak_rss_kb() {
        prop_assert!(kb < 2_000_000, "peak RSS {kb} kB\n{text}");
    }
    Ok(())
}

static LOADED: AtomicUsize = AtomicUsize::new(0);
static REFUSED: AtomicUsize = AtomicUsize::new(0);

/// Cases per run (`CONFIG_PROP_CASES` overrides).
fn cases() -> u32 {
    std::env::var("CONFIG_PROP_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(400)
}

#[test]
fn no_config_panics_hangs_or_allocates_without_bound() {
    let n = cases();
    let mut runner = TestRunner::new(ProptestConfig {
        cases: n,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    if let Err(e) = runner.run(&case(), |c| check(&c)) {
        panic!("{e}");
    }
    let (ok, refused) = (
        LOADED.load(Ordering::Relaxed),
        REFUSED.load(Ordering::Relaxed),
    );
    eprintln!("{n} configurations: {ok} recorded, {refused} refused with the field named");
    // The generator reaches both outcomes often (a test that only ever refuses proves
    // nothing about the recordings).
    assert!(ok as u32 >= n / 5, "only {ok} of {n} loaded");
    assert!(refused as u32 >= n / 5, "only {refused} of {n} refused");
}

/// The reproductions of issue 11, defect 8, each refused with the field named.
#[test]
fn known_bad_configs_are_refused_with_the_field_named() {
    let cases = [
        ("[controller_params]\nt = 0", "t"),
        (
            "[controller_params]\nt = 1e-12",
            "[controller_params] t = 0.000000000001",
        ),
        ("[controller_params]\nt = 2.0", "[controller_params] t = 2"),
        ("controller = \"smc@1,t=1e-12\"", "period"),
        ("[model]\nperiod = 1e-12", "period"),
        ("[log]\nqueue = 1e11", "queue"),
        (
            "[log]\nqueue = 100000000000",
            "[log] queue = 100000000000: must be between 16 and 1000000 records",
        ),
        ("[log]\nqueue = 0", "[log] queue = 0"),
        ("[log]\nchunk_s = 5", "[log] chunk_s = 5"),
        ("[log]\nchunk_s = 0", "[log] chunk_s = 0"),
        ("[log]\nrotate_mb = 1e300", "[log] rotate_mb"),
        ("[log]\nrotate_s = nan", "[log] rotate_s = NaN"),
        ("[safety]\nstale_periods = 0", "[safety] stale_periods = 0"),
        (
            "[safety]\nstale_periods = 1000000000000",
            "[safety] stale_periods = 1000000000000",
        ),
        (
            "[safety]\noperator_timeout_periods = 0",
            "[safety] operator_timeout_periods = 0",
        ),
        (
            "[safety]\noperator_timeout_periods = 51",
            "operator_timeout_periods = 51",
        ),
        (
            "[controller_params]\nt = 0.1\n[safety]\noperator_timeout_periods = 20",
            "at most 1 s",
        ),
        ("[sim]\nenable_at = 1e300", "[sim] enable_at"),
        (
            "[sim]\ninjections = [\"gyro-dropout@1e300\"]",
            "injections[0]",
        ),
        (
            "[sim]\ninjections = [\"gyro-dropout@1:1e9\"]",
            "injections[0]",
        ),
        ("[rt]\nfifo_priority = 100", "[rt] fifo_priority = 100"),
        ("allowed_tx = [0x200, 0x7A0, 0xFFFFFFFF]", "allowed_tx[2]"),
        ("[model]\nduration = 1e300", "duration"),
        ("[model.plant]\nstep = 1e-300", "step"),
        (
            "[model.plant.realism]\ngyro_noise_std = 1e300",
            "gyro_noise_std",
        ),
        ("[[model.setpoints]]\nt = 0\np_d = 1e300", "setpoints[0]"),
    ];
    for (text, needle) in cases {
        let e = chain(&LoadedTrial::from_toml(text, "trial.toml", Path::new(".")).expect_err(text));
        assert!(
            e.contains(needle) && e.contains("trial.toml"),
            "{text}: {e}"
        );
    }
}

/// The largest queue the ranges allow is bounded memory: it is allocated up front.
#[test]
fn largest_queue_is_bounded_memory() {
    let bytes = std::mem::size_of::<recorder::log_writer::Stamped>() * limits::QUEUE.1;
    eprintln!(
        "a record is {} bytes: the largest queue takes {} MB",
        std::mem::size_of::<recorder::log_writer::Stamped>(),
        bytes / 1_000_000
    );
    assert!(bytes <= 512 << 20, "{bytes} bytes");
}

/// The edges of each range load.
#[test]
fn range_edges_load() {
    let cases = [
        "[controller_params]\nt = 0.001",
        "[controller_params]\nt = 1.0\n[safety]\noperator_timeout_periods = 1",
        "[log]\nqueue = 16\nchunk_s = 0.01\nrotate_mb = 1\nrotate_s = 1",
        "[log]\nqueue = 1000000\nchunk_s = 1\nrotate_mb = 65536\nrotate_s = 2592000",
        "[safety]\nstale_periods = 10\noperator_timeout_periods = 50",
        "[safety]\nstale_periods = 1\noperator_timeout_periods = 1",
        "[sim]\nenable_at = 2592000",
    ];
    for text in cases {
        let t = LoadedTrial::from_toml(text, "trial.toml", Path::new("."))
            .unwrap_or_else(|e| panic!("{text}: {e}"));
        t.validate().unwrap();
    }
}
