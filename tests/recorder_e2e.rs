//! End-to-end tests of the recorder across processes: `excavlog record` against
//! `excavlog machine` over socketcand on localhost, in real time; SIGKILL and SIGTERM in
//! the middle of a trial; `excavlog recover`; candump import and export.
//!
//! Tolerance of a recorded trial against `excavlog sim` on the same scenario: the
//! recorder sees the plant through CAN (yaw rate quantised to 1e-6 rad/s, set-point to
//! 1e-5 rad, command to 1/32767), integrates the gyro for the position, and runs
//! unsynchronised with the machine's 100 Hz gyro: the sample a tick uses is 0-10 ms old
//! (plus TCP latency), by the phase between the two clocks, which is random per run and
//! steady within it. That age is extra loop delay, and `sigma_rms` is steep in it (+17 %
//! for 8 ms), so the reference is `sim` with the valve deadtime lengthened by the mean
//! sample age measured in the log (tick time less the machine's own stamp of the gyro
//! frame the tick used). Measured on this machine over six trials with mean ages of
//! 1.7-8.1 ms: `sigma_rms` within 3 % of that reference (against `sim` at the bare
//! deadtime: +4 % to +15 %, the earlier flake), `t_reach` within 0.01 s, `u_tv` within
//! 4 %. Asserted, around the span of references 1 ms either side of the measured age:
//! `sigma_rms` within 15 %, `t_reach` within 0.05 s, `u_tv` within 10 %, final error
//! below 0.5°.
//!
//! The reference assumes a steady loop delay. Two things break that on a shared 2-core CI
//! machine, and both were seen: the phase between the clocks within about 0.5 ms of the
//! gyro's period (ticks alternate between a fresh sample and one a period old: `u_tv`
//! +30 %), and the machine or the recorder starved by the other tests (`u_tv` up to
//! twice the reference, `sigma_rms` 17 % off). So both real-time processes run under
//! SCHED_FIFO where permitted (as a recorder on a machine would), and a trial whose log
//! shows an unsteady delay is recorded again, at most three times, before judging.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

mod campaign;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The real-time trials (a machine and a recorder each, on 2 cores in CI) run one at a
/// time: run side by side they would judge the scheduler, not the recorder.
static REAL_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds [`REAL_TIME`] for one test (a failed test does not poison it for the others).
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    REAL_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

/// Starts `excavlog machine` on a free port (under SCHED_FIFO where permitted); returns
/// the child and its address.
fn start_machine(extra: &[&str]) -> (Child, String) {
    let mut child = campaign::excavlog_fifo(campaign::RECORDER_FIFO - 1)
        .args(["machine", "--listen", "127.0.0.1:0", "--duration", "60"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line).unwrap();
    let addr = line
        .split_whitespace()
        .find(|w| w.starts_with("127.0.0.1:"))
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_string();
    (child, addr)
}

fn mcaps(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(ext))
        .collect();
    v.sort();
    v
}

fn scores(files: &[PathBuf]) -> Vec<serde_json::Value> {
    let out = excavlog()
        .arg("score")
        .args(files)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v.as_array().unwrap().clone()
}

/// Total variation of the command over consecutive engaged ticks, with each one-tick
/// closure (`u = 0` between two commands of the same sign) bridged; and how many such
/// closures there were.
fn command_variation(log: &schema::Log) -> (f64, usize) {
    let engaged: Vec<Vec<f64>> = log
        .ticks()
        .chunk_by(|(_, a), (_, b)| a.enabled == b.enabled)
        .filter(|run| run[0].1.enabled)
        .map(|run| run.iter().map(|(_, t)| t.u).collect())
        .collect();
    let (mut tv, mut closures) = (0.0, 0);
    for mut u in engaged {
        for k in 1..u.len().saturating_sub(1) {
            if u[k] == 0.0 && u[k - 1] * u[k + 1] > 0.0 {
                u[k] = 0.5 * (u[k - 1] + u[k + 1]);
                closures += 1;
            }
        }
        tv += u.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>();
    }
    (tv, closures)
}

/// The trial DBC's `SwingGyro` frame (`BO_ 288`).
const GYRO_ID: u32 = 0x120;

/// Age [s] of the gyro sample each engaged tick used: the tick's log time less the
/// machine's stamp (socketcand carries it; same host clock) of the last gyro frame
/// received before the tick.
fn gyro_ages_s(log: &schema::Log) -> Vec<f64> {
    let rx: Vec<(u64, u64)> = log
        .can_rx()
        .iter()
        .filter(|(_, f)| f.id == GYRO_ID)
        .map(|(t, f)| (*t, f.kernel_timestamp_ns))
        .collect();
    assert!(
        rx.iter().all(|&(_, k)| k > 0),
        "gyro frames without a stamp"
    );
    let ages: Vec<f64> = log
        .ticks()
        .iter()
        .filter(|(_, tick)| tick.enabled)
        .filter_map(|&(t, _)| {
            let used = rx.partition_point(|&(r, _)| r <= t).checked_sub(1)?;
            Some(t.saturating_sub(rx[used].1) as f64 * 1e-9)
        })
        .collect();
    assert!(ages.len() > 1000, "{} engaged ticks", ages.len());
    ages
}

/// Why a recorded trial does not meet the premise of its reference (`sim` with one
/// constant extra loop delay), or `None` when it does: the gyro sample's age steady
/// (at least 95 % of engaged ticks within 1.5 ms of the median age; a phase between the
/// two clocks near the gyro's period makes ticks alternate between a fresh sample and one
/// a period old) and the recorder's ticks on time (at most 2 % of them later than 2 ms).
fn premise_violation(ages: &[f64], log: &schema::Log) -> Option<String> {
    let mut sorted = ages.to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let steady = ages
        .iter()
        .filter(|a| (*a - median).abs() <= 1.5e-3)
        .count() as f64
        / ages.len() as f64;
    let engaged: Vec<f64> = log
        .ticks()
        .iter()
        .filter(|(_, t)| t.enabled)
        .map(|(_, t)| t.lateness)
        .collect();
    let late = engaged.iter().filter(|l| **l > 2e-3).count() as f64 / engaged.len() as f64;
    eprintln!(
        "trial premise: gyro age median {:.2} ms, {:.1} % within 1.5 ms of it; {:.2} % of ticks later than 2 ms",
        median * 1e3,
        steady * 100.0,
        late * 100.0
    );
    if steady < 0.95 {
        Some(format!(
            "gyro sample age not steady: {:.1} % of ticks within 1.5 ms of the median {:.2} ms",
            steady * 100.0,
            median * 1e3
        ))
    } else if late > 0.02 {
        Some(format!("{:.2} % of ticks later than 2 ms", late * 100.0))
    } else {
        None
    }
}

/// Records one 12.6 s trial of `cfg` against a fresh `excavlog machine` over socketcand;
/// returns its log's path.
fn record_trial(cfg: &Path, logs: &Path) -> PathBuf {
    let (mut machine, addr) = start_machine(&[]);
    let out = excavlog()
        .args([
            "record",
            "--bus",
            &format!("socketcand://{addr}/can0"),
            "--duration",
            "12.6",
            "--config",
        ])
        .arg(cfg)
        .arg("--out")
        .arg(logs)
        .output()
        .unwrap();
    let _ = machine.kill();
    let _ = machine.wait();
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let files = mcaps(logs, ".mcap");
    assert_eq!(files.len(), 1);
    files[0].clone()
}

#[test]
fn recorded_trial_over_socketcand_agrees_with_the_simulation() {
    let _serial = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    // This test judges agreement with the simulation, not real-time faults: on a loaded
    // 2-core CI machine a gyro or operator frame can be scheduled 20-50 ms late, which the
    // SPEC's limits (2 and 5 periods) rightly treat as a latched fault. The fault campaign
    // tests those limits; here they are widened so scheduler noise cannot end the trial.
    // The recorder's loop runs under SCHED_FIFO where permitted, as on a machine.
    let shipped = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("recorder/trials/sim-paper-b.toml"),
    )
    .unwrap();
    let cfg_text = shipped.replace(
        "stale_periods = 2",
        "stale_periods = 10\noperator_timeout_periods = 50",
    );
    assert_ne!(cfg_text, shipped);
    let cfg_text = campaign::with_fifo(&cfg_text);
    let cfg = dir.path().join("trial.toml");
    std::fs::write(&cfg, cfg_text).unwrap();
    // A trial whose loop delay was not steady (see `premise_violation`) is not judged
    // against a constant-delay reference: it is recorded again, at most three times in
    // all, and the test fails when none meets the premise.
    let mut refused = Vec::new();
    let (file, log, ages) = loop {
        let logs = dir.path().join(format!("logs{}", refused.len()));
        let file = record_trial(&cfg, &logs);
        let log = schema::Log::open(&file).unwrap();
        let ages = gyro_ages_s(&log);
        match premise_violation(&ages, &log) {
            None => break (file, log, ages),
            Some(why) => {
                eprintln!("trial {} not judged: {why}", refused.len() + 1);
                refused.push(why);
                assert!(
                    refused.len() < 3,
                    "no trial in three had a steady loop delay: {refused:?}"
                );
            }
        }
    };
    let segs = scores(std::slice::from_ref(&file));
    let trial = segs
        .iter()
        .find(|s| (s["p_d"].as_f64().unwrap() - std::f64::consts::FRAC_PI_2).abs() < 1e-4)
        .expect("a 90° segment");
    let age = ages.iter().sum::<f64>() / ages.len() as f64;
    let (tv, closures) = command_variation(&log);
    let mut trial = trial.clone();
    trial["u_tv_bridged"] = tv.into();
    let trial = &trial;
    assert!(
        (0.0..0.02).contains(&age),
        "mean gyro sample age {age} s: the recorder is not using fresh samples"
    );
    // The references: `sim` at the deadtime plus the measured age, and 1 ms either side
    // (the command's way to the machine is not in the log, and the age jitters from tick
    // to tick). Scores are not smooth in the delay (`u_tv` jumps by 13 % between 8.5 and
    // 9 ms, where one tick's command falls into the valve's dead band), so the trial is
    // held to its tolerance around the span of the three, not around one of them.
    let references: Vec<serde_json::Value> = [-1e-3, 0.0, 1e-3]
        .iter()
        .map(|d| {
            let sim = dir.path().join(format!("sim{d}.mcap"));
            assert!(excavlog()
                .args(["sim", "--td-hat", "0.3", "--plant-td"])
                .arg(format!("{:.4}", 0.3 + (age + d).max(0.0)))
                .arg("--out")
                .arg(&sim)
                .status()
                .unwrap()
                .success());
            let mut score = scores(std::slice::from_ref(&sim))[0].clone();
            let (tv, _) = command_variation(&schema::Log::open(&sim).unwrap());
            score["u_tv_bridged"] = tv.into();
            score
        })
        .collect();
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap();
    let span = |k: &str| {
        let v = references.iter().map(|r| f(r, k));
        (
            v.clone().fold(f64::INFINITY, f64::min),
            v.fold(f64::NEG_INFINITY, f64::max),
        )
    };
    let within_rel = |k: &str, tol: f64| {
        let (lo, hi) = span(k);
        let x = f(trial, k);
        assert!(
            x >= lo * (1.0 - tol) && x <= hi * (1.0 + tol),
            "{k} {x} outside {lo}..{hi} ± {tol} (references at deadtime 0.3 s + mean sample age {age} s ± 1 ms)"
        );
    };
    eprintln!(
        "trial: sigma_rms {} t_reach {} u_tv_bridged {} closures {closures}, mean gyro age {age} s; references: {}",
        f(trial, "sigma_rms"),
        f(trial, "t_reach"),
        f(trial, "u_tv_bridged"),
        references
            .iter()
            .map(|r| format!("({} {} {})", f(r, "sigma_rms"), f(r, "t_reach"), f(r, "u_tv_bridged")))
            .collect::<Vec<_>>()
            .join(" ")
    );
    within_rel("sigma_rms", 0.15);
    // `u_tv` without one-tick closures of the valve: a command that dips into the valve
    // model's dead band for a single tick adds 2|u| (about 0.15, 12 % of the total) and
    // comes and goes with the tick-to-tick jitter of the age. Chattering is what this
    // judges, so those closures are bridged (on both sides) and counted apart.
    within_rel("u_tv_bridged", 0.10);
    assert!(closures <= 3, "{closures} one-tick valve closures");
    let (lo, hi) = span("t_reach");
    assert!(
        f(trial, "t_reach") >= lo - 0.05 && f(trial, "t_reach") <= hi + 0.05,
        "t_reach {} outside {lo}..{hi} ± 0.05 s",
        f(trial, "t_reach")
    );
    assert!(f(trial, "final_error") < 0.5f64.to_radians());
    // The log has the CAN traffic both ways and the DBC and config attached.
    assert!(log.can_rx().len() > 1000 && log.can_tx().len() > 1000);
    assert!(log.attachment("excavator.dbc").is_some() && log.attachment("trial.toml").is_some());
    assert_eq!(
        log.metadata().get("kind").map(String::as_str),
        Some("record")
    );
}

#[test]
fn injected_fault_over_socketcand_zeroes_the_command_and_is_logged() {
    let _serial = one_at_a_time();
    let (mut machine, addr) = start_machine(&["--inject", "bad-crc@1.5"]);
    let dir = tempfile::tempdir().unwrap();
    let st = excavlog()
        .args([
            "record",
            "--bus",
            &format!("socketcand://{addr}/can0"),
            "--duration",
            "3",
            "--out",
        ])
        .arg(dir.path())
        .stdout(Stdio::null())
        .status()
        .unwrap();
    let _ = machine.kill();
    let _ = machine.wait();
    assert!(st.success());
    let log = schema::Log::open(&mcaps(dir.path(), ".mcap")[0]).unwrap();
    let fault = log
        .faults()
        .iter()
        .map(|(_, f)| f)
        .find(|f| f.code & controller::faults::BAD_CRC != 0)
        .expect("a bad-CRC fault in the log");
    let ticks: Vec<&schema::pb::Tick> = log.ticks().iter().map(|(_, t)| t).collect();
    let k = fault.tick as usize;
    assert_eq!(ticks[k].u, 0.0);
    assert!(ticks[k].overridden && ticks[k].fault & controller::faults::BAD_CRC != 0);
    assert!(ticks[k - 1].u != 0.0, "the tick before was running");
    assert!(ticks[k..].iter().all(|t| t.u == 0.0), "latched");
    // What went out on the bus on that tick: the spool command with u = 0, enable clear.
    let dbc = recorder::excavator_dbc().unwrap();
    let codecs = recorder::RoleCodecs::new(&dbc, &recorder::Roles::default()).unwrap();
    let after: Vec<_> = log
        .can_tx()
        .iter()
        .filter(|(t, f)| *t >= log.ticks()[k].0 && f.id == 0x200)
        .map(|(_, f)| {
            codecs
                .spool
                .decode(&recorder::Frame::new(f.id, false, &f.data).unwrap())
                .unwrap()
        })
        .collect();
    assert!(!after.is_empty() && after.iter().all(|c| c.u == 0.0 && !c.enable));
}

fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: plain kill(2) on our own child's pid.
    unsafe {
        libc::kill(child.id() as libc::pid_t, sig);
    }
}

#[test]
fn sigterm_leaves_a_valid_indexed_file() {
    let _serial = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let mut child = excavlog()
        .args(["record", "--bus", "sim", "--out"])
        .arg(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2500));
    signal(&child, libc::SIGTERM);
    let st = child.wait().unwrap();
    assert!(st.success(), "{st:?}");
    let files = mcaps(dir.path(), ".mcap");
    assert_eq!(
        files.len(),
        1,
        "{:?}",
        std::fs::read_dir(dir.path()).unwrap().collect::<Vec<_>>()
    );
    assert!(mcaps(dir.path(), ".partial").is_empty());
    let log = schema::Log::open(&files[0]).unwrap();
    assert!(log.ticks().len() > 150, "{} ticks", log.ticks().len());
    // The file is indexed: it has a summary the strict reader accepted, and recovering
    // it loses nothing.
    let out = dir.path().join("copy.mcap");
    let r = schema::recover(&files[0], &out).unwrap();
    assert!(r.input_complete && r.bytes_lost == 0);
}

#[test]
fn sigkill_leaves_a_partial_file_that_recover_rebuilds() {
    let _serial = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let mut child = excavlog()
        .args(["record", "--bus", "sim", "--out"])
        .arg(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    std::thread::sleep(Duration::from_millis(3500));
    signal(&child, libc::SIGKILL);
    let _ = child.wait();
    let elapsed = start.elapsed().as_secs_f64();
    assert!(
        mcaps(dir.path(), ".mcap").is_empty(),
        "nothing may look complete"
    );
    let partial = mcaps(dir.path(), ".partial");
    assert_eq!(partial.len(), 1);
    // The strict reader refuses it, naming the file.
    let e = schema::Log::open(&partial[0]).unwrap_err().to_string();
    assert!(e.contains(".partial"), "{e}");
    let out = dir.path().join("recovered.mcap");
    let o = excavlog()
        .arg("recover")
        .arg(&partial[0])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("recovered") && text.contains("lost"),
        "{text}"
    );
    let log = schema::Log::open(&out).unwrap();
    // Chunks close every second: at most about a second (plus start-up) is lost.
    let kept = log.ticks().len() as f64 * 0.01;
    assert!(kept > elapsed - 2.0, "kept {kept:.2} s of {elapsed:.2} s");
    let again = excavlog().arg("score").arg(&out).status().unwrap();
    assert!(again.success());
}

#[test]
fn bad_config_unreachable_bus_and_unwritable_output_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("t.toml");
    std::fs::write(
        &cfg,
        "controller = \"smc@1\"\n[controller_params]\nm_c = -1.0\n",
    )
    .unwrap();
    let o = excavlog()
        .args(["record", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("m_c") && e.contains("t.toml"), "{e}");

    let o = excavlog()
        .args([
            "record",
            "--bus",
            "socketcand://127.0.0.1:1/can0",
            "--duration",
            "1",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("127.0.0.1:1"));

    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let o = excavlog()
        .args(["record", "--duration", "1", "--out"])
        .arg(file.join("sub"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("output directory"));
}

#[test]
fn candump_import_and_export_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let st = excavlog()
        .args([
            "record",
            "--bus",
            "sim",
            "--fast",
            "--duration",
            "1",
            "--out",
        ])
        .arg(dir.path())
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    let log_path = mcaps(dir.path(), ".mcap")[0].clone();
    let dump = dir.path().join("frames.log");
    assert!(excavlog()
        .arg("export-candump")
        .arg(&log_path)
        .arg(&dump)
        .status()
        .unwrap()
        .success());
    let text = std::fs::read_to_string(&dump).unwrap();
    let log = schema::Log::open(&log_path).unwrap();
    assert_eq!(
        text.lines().count(),
        log.can_rx().len() + log.can_tx().len()
    );
    let back = dir.path().join("imported.mcap");
    assert!(excavlog()
        .arg("import-candump")
        .arg(&dump)
        .arg(&back)
        .status()
        .unwrap()
        .success());
    let imported = schema::Log::open(&back).unwrap();
    assert_eq!(imported.can_rx().len(), text.lines().count());
    let mut orig: Vec<(u32, Vec<u8>)> = log
        .can_rx()
        .iter()
        .chain(log.can_tx())
        .map(|(_, f)| (f.id, f.data.clone()))
        .collect();
    let mut got: Vec<(u32, Vec<u8>)> = imported
        .can_rx()
        .iter()
        .map(|(_, f)| (f.id, f.data.clone()))
        .collect();
    orig.sort();
    got.sort();
    assert_eq!(orig, got);
    // A broken line is named with its number.
    std::fs::write(&dump, "(1.000000) can0 120#00\nnot a frame\n").unwrap();
    let o = excavlog()
        .arg("import-candump")
        .arg(&dump)
        .arg(&back)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("line 2"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Issue 8: `import-candump --dbc` takes a Windows-1252 DBC (as cantools and `excavlog
/// export` load it) and attaches it as it is; `export-candump` writes each frame's own
/// interface, a remote frame's DLC, a raw DLC and (with `--direction`) the direction.
#[test]
fn candump_import_export_keeps_what_frames_carry() {
    let dir = tempfile::tempdir().unwrap();
    let dbc = dir.path().join("cp1252.dbc");
    let text =
        "VERSION \"\"\n\nBU_: A\n\nBO_ 291 M: 8 A\n SG_ T : 0|8@1+ (1,0) [0|0] \"\u{B0}C\" A\n";
    let bytes: Vec<u8> = text
        .chars()
        .map(|c| u8::try_from(u32::from(c)).unwrap())
        .collect();
    assert!(std::str::from_utf8(&bytes).is_err());
    std::fs::write(&dbc, &bytes).unwrap();
    let dump = dir.path().join("in.log");
    let lines = [
        "(1.000001) can0 123#11 R",
        "(1.000002) vcan1 123#R7 T",
        "(1.000003) can2 124#R8_9",
        "(1.000004) can0 125#1122334455667788_E",
        "(1.000005) can0 20000080##0",
    ];
    std::fs::write(&dump, lines.join("\n") + "\n").unwrap();
    let log = dir.path().join("x.mcap");
    let o = excavlog()
        .arg("import-candump")
        .arg(&dump)
        .arg(&log)
        .arg("--dbc")
        .arg(&dbc)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let l = schema::Log::open(&log).unwrap();
    assert_eq!((l.can_rx().len(), l.can_tx().len()), (4, 1));
    assert_eq!(l.attachments()[0].data, bytes);
    let back = dir.path().join("back.log");
    assert!(excavlog()
        .arg("export-candump")
        .arg("--direction")
        .arg(&log)
        .arg(&back)
        .status()
        .unwrap()
        .success());
    let got = std::fs::read_to_string(&back).unwrap();
    assert_eq!(
        got.lines().collect::<Vec<_>>(),
        [
            "(1.000001) can0 123#11 R",
            "(1.000002) vcan1 123#R7 T",
            "(1.000003) can2 124#R8_9 R",
            "(1.000004) can0 125#1122334455667788_E R",
            "(1.000005) can0 20000080# R",
        ]
    );
}
