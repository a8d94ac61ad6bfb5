//! Writes a small sample log with every channel of the format, for interop tests.
//!
//! Usage: `cargo run --release -p schema --example write_sample -- OUT.mcap`
//!
//! The values follow simple formulas of the tick index `k` so that a test in another
//! language can check them: see `tests/python/test_mcap_interop.py`, which must be changed
//! with this file.

use std::{path::PathBuf, process::ExitCode};

use schema::{keys, pb, LogWriter, RunKind, RunMetadata, SchemaError, WriterOptions};

/// Ticks in the sample.
const TICKS: u64 = 50;
/// Controller period [ns].
const PERIOD_NS: u64 = 10_000_000;

fn main() -> ExitCode {
    let Some(out) = std::env::args_os().nth(1).map(PathBuf::from) else {
        eprintln!("usage: write_sample OUT.mcap");
        return ExitCode::from(2);
    };
    match write(&out) {
        Ok(path) => {
            println!("{}", path.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("write_sample: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The tick message of tick `k`.
fn tick(k: u64) -> pb::Tick {
    let kf = k as f64;
    let p = kf / 1000.0;
    let v = kf / 100.0;
    let p_d = std::f64::consts::FRAC_PI_2;
    let overridden = k % 10 == 7;
    let u_ctrl = ((k % 21) as f64 - 10.0) / 10.0;
    pb::Tick {
        tick: k,
        t: kf * 0.01,
        p,
        v,
        p_d,
        u: if overridden { 0.0 } else { u_ctrl },
        u_ctrl,
        enabled: k >= 5,
        overridden,
        p_hat: p + 0.5,
        v_hat: v + 0.25,
        v_f: v + 0.125,
        v_s: (p_d - p) / 1.51,
        f_star: kf * 100.0,
        f_lo: -77285.0,
        f_hi: 77285.0,
        f: (kf * 100.0).clamp(-77285.0, 77285.0),
        sigma: p - p_d + 1.5 * v,
        sigma_hat: p + 0.5 - p_d + 1.5 * (v + 0.25),
        fault: if overridden { 1 } else { 0 },
        lateness: kf * 1e-6,
    }
}

fn write(out: &std::path::Path) -> Result<PathBuf, SchemaError> {
    let meta = RunMetadata::with_kind(RunKind::Sim)
        .with(
            keys::CONTROLLER,
            r#"{"name":"sliding-mode","version":"1","H":1.5,"T":0.01}"#,
        )
        .with(keys::PLANT, r#"{"name":"paper-swing"}"#)
        .with(
            keys::SCENARIO,
            r#"{"name":"write_sample","p_d":1.5707963267948966}"#,
        )
        .with("sample", "write_sample");
    // Small chunks so the sample has several.
    let options = WriterOptions::default().chunk_size(4096);
    let mut w = LogWriter::create_with_options(out, &meta, options)?;
    w.write_setpoint(
        0,
        &pb::Setpoint {
            t: 0.0,
            p_d: std::f64::consts::FRAC_PI_2,
            source: "scenario".into(),
        },
    )?;
    w.write_operator_event(
        0,
        &pb::OperatorEvent {
            t: 0.0,
            enable: true,
            deadman: true,
            p_d: std::f64::consts::FRAC_PI_2,
            what: "enable".into(),
        },
    )?;
    for k in 0..TICKS {
        let log_time = k * PERIOD_NS;
        let kf = k as f64;
        w.write_can_rx(
            log_time,
            &pb::CanFrame {
                bus: "vcan0".into(),
                id: 0x101,
                data: vec![k as u8, 1, 2, 3, 4, 5, 6, 7],
                hw_timestamp_ns: 0,
                kernel_timestamp_ns: 1_700_000_000_000_000_000 + log_time,
                ..Default::default()
            },
        )?;
        let t = tick(k);
        w.write_tick(log_time, &t)?;
        w.write_can_tx(
            log_time,
            &pb::CanFrame {
                bus: "vcan0".into(),
                id: 0x18FF_0201,
                extended: true,
                fd: k % 2 == 1,
                brs: k % 2 == 1,
                data: vec![k as u8; if k % 2 == 1 { 12 } else { 8 }],
                ..Default::default()
            },
        )?;
        w.write_plant_state(
            log_time,
            &pb::PlantState {
                tick: k,
                t: kf * 0.01,
                x_c: t.p,
                w_c: t.v,
                x_l: t.p * 0.5,
                w_l: t.v * 0.5,
                x_a: t.p * 2.0,
                f_act: t.f,
                u_f: t.u * 0.5,
            },
        )?;
        if k == 17 {
            w.write_fault(
                log_time,
                &pb::Fault {
                    t: kf * 0.01,
                    tick: k,
                    code: pb::FaultFlag::GyroStale as u32,
                    cause: "gyro sample 25 ms old".into(),
                    latched: true,
                },
            )?;
        }
        if k == 30 {
            w.write_setpoint(
                log_time,
                &pb::Setpoint {
                    t: kf * 0.01,
                    p_d: 1.0,
                    source: "operator".into(),
                },
            )?;
            w.write_operator_event(
                log_time,
                &pb::OperatorEvent {
                    t: kf * 0.01,
                    enable: true,
                    deadman: false,
                    p_d: 1.0,
                    what: "deadman released".into(),
                },
            )?;
        }
        if k % 10 == 9 {
            w.write_recorder_status(
                log_time,
                &pb::RecorderStatus {
                    t: kf * 0.01,
                    ticks: k + 1,
                    frames_rx: k + 1,
                    frames_tx: k + 1,
                    queue_depth: 3,
                    dropped: 0,
                    deadline_misses: k / 10,
                    lateness_last: 1e-4,
                    lateness_max: 2e-4,
                    faults: u64::from(k >= 17),
                    bytes_written: w.bytes_written(),
                },
            )?;
        }
    }
    w.attach(
        "config.toml",
        "application/toml",
        b"[controller]\nH = 1.5\n",
    )?;
    w.finish()
}
