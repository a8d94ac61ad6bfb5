//! Helpers shared by the integration tests: sample messages and in-memory logs.

#![allow(dead_code)]

use std::io::Cursor;

use schema::{pb, LogWriter, RunKind, RunMetadata, WriterOptions};

/// Tick `k` with every field set to something distinct.
pub fn tick(k: u64) -> pb::Tick {
    let kf = k as f64;
    pb::Tick {
        tick: k,
        t: kf * 0.01,
        p: kf * 1e-3,
        v: -kf * 1e-2,
        p_d: 1.5,
        u: 0.25,
        u_ctrl: -0.5,
        enabled: k.is_multiple_of(2),
        overridden: k.is_multiple_of(3),
        p_hat: 1.0 + kf,
        v_hat: 2.0 + kf,
        v_f: 3.0 + kf,
        v_s: 4.0 + kf,
        f_star: 5.0 + kf,
        f_lo: -6.0,
        f_hi: 7.0,
        f: 8.0,
        sigma: 9.0,
        sigma_hat: 10.0,
        fault: (k as u32) & 0x1ff,
        lateness: kf * 1e-6,
    }
}

pub fn plant_state(k: u64) -> pb::PlantState {
    let kf = k as f64;
    pb::PlantState {
        tick: k,
        t: kf * 0.01,
        x_c: 1.0 + kf,
        w_c: 2.0 + kf,
        x_l: 3.0 + kf,
        w_l: 4.0 + kf,
        x_a: 5.0 + kf,
        f_act: 6.0 + kf,
        u_f: 0.7,
    }
}

pub fn can_frame(k: u64) -> pb::CanFrame {
    pb::CanFrame {
        bus: format!("can{}", k % 2),
        id: 0x100 + k as u32,
        extended: k % 2 == 1,
        fd: k % 3 == 1,
        brs: k % 5 == 1,
        esi: k % 7 == 1,
        rtr: k % 11 == 1,
        error: k % 13 == 1,
        data: (0..(k % 9) as u8).collect(),
        hw_timestamp_ns: k * 1000,
        kernel_timestamp_ns: k * 1001,
        dlc: (k % 9) as u32,
    }
}

pub fn meta() -> RunMetadata {
    RunMetadata::with_kind(RunKind::Sim)
        .with(schema::keys::CONTROLLER, r#"{"name":"smc"}"#)
        .with(schema::keys::PLANT, r#"{"name":"paper-swing"}"#)
        .with(schema::keys::SCENARIO, r#"{"p_d":1.5}"#)
}

/// A log of `n` ticks at 10 ms, with a chunk closed after every `per_chunk` ticks, in
/// memory. Returns the bytes and `bytes_written()` after each explicit chunk close.
pub fn chunked_ticks(n: u64, per_chunk: u64) -> (Vec<u8>, Vec<u64>) {
    let options = WriterOptions::default()
        .chunk_size(u64::MAX)
        .max_chunk_span(None);
    let mut w = LogWriter::with_options(Cursor::new(Vec::new()), "mem", &meta(), options).unwrap();
    let mut boundaries = vec![w.bytes_written()];
    for k in 0..n {
        w.write_tick(k * 10_000_000, &tick(k)).unwrap();
        if (k + 1) % per_chunk == 0 {
            w.flush_chunk().unwrap();
            boundaries.push(w.bytes_written());
        }
    }
    (w.finish_into_inner().unwrap().into_inner(), boundaries)
}

/// A log with every channel, an attachment, and a few chunks.
pub fn full_log() -> Vec<u8> {
    log_with(40, 2048)
}

/// Like [`full_log`], smaller: for tests that read it thousands of times.
pub fn small_log() -> Vec<u8> {
    log_with(12, 1024)
}

fn log_with(ticks: u64, chunk_size: u64) -> Vec<u8> {
    let options = WriterOptions::default().chunk_size(chunk_size);
    let mut w = LogWriter::with_options(Cursor::new(Vec::new()), "mem", &meta(), options).unwrap();
    for k in 0..ticks {
        let lt = k * 10_000_000;
        w.write_tick(lt, &tick(k)).unwrap();
        w.write_plant_state(lt, &plant_state(k)).unwrap();
        w.write_can_rx(lt, &can_frame(k)).unwrap();
        w.write_can_tx(lt, &can_frame(k + 100)).unwrap();
        if k % 10 == 0 {
            w.write_setpoint(
                lt,
                &pb::Setpoint {
                    t: k as f64 * 0.01,
                    p_d: 1.5,
                    source: "scenario".into(),
                },
            )
            .unwrap();
        }
        if k == ticks / 2 {
            w.attach("config.toml", "application/toml", b"a = 1\n")
                .unwrap();
        }
    }
    w.finish_into_inner().unwrap().into_inner()
}
