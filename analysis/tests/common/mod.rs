//! Test helpers: simulated logs of the reference plant, and a recorder-like log with CAN
//! frames and the trial machine's DBC attached.

#![allow(dead_code)]

use controller::Controller;
use plant::{Pose, Scenario, Setting};
use schema::{pb, LogWriter, RunKind};
use std::path::{Path, PathBuf};

/// Simulates the reference scenario with the given plant deadtime and look-ahead and
/// writes it to `dir/name.mcap`.
pub fn sim_log(dir: &Path, name: &str, plant_td: f64, td_hat: f64, duration: f64) -> PathBuf {
    let mut s = Scenario {
        pose: Pose::Extended,
        setting: Setting::B,
        td_hat,
        duration,
        ..Scenario::default()
    };
    s.plant.td = plant_td;
    s.name = name.to_string();
    let ctl = s.build_controller().expect("controller");
    let id = ctl.identity().clone();
    let trace = plant::simulate(&s).expect("simulates");
    let path = dir.join(format!("{name}.mcap"));
    runlog::write_trace(&path, &s, &id, &trace, RunKind::Sim).expect("writes")
}

/// The trial machine's DBC (recorder/dbc/excavator.dbc).
pub fn machine_dbc() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../recorder/dbc/excavator.dbc"
    ))
    .expect("the project's DBC")
}

/// A gyro frame (ID 0x120) with yaw rate `v` rad/s and counter `c`.
pub fn gyro_frame(v: f64, c: u8) -> pb::CanFrame {
    let raw = ((v / 1e-6).round() as i32 as u32) & 0x00FF_FFFF;
    let mut data = vec![0u8; 8];
    data[0] = raw as u8;
    data[1] = (raw >> 8) as u8;
    data[2] = (raw >> 16) as u8;
    data[6] = c & 0x0F;
    pb::CanFrame {
        bus: "vcan0".into(),
        id: 0x120,
        data,
        ..pb::CanFrame::default()
    }
}

/// A spool command frame (ID 0x200) with `u` and enable.
pub fn spool_frame(u: f64) -> pb::CanFrame {
    let raw = ((u * 32767.0).round() as i16) as u16;
    let mut data = vec![0u8; 8];
    data[0] = raw as u8;
    data[1] = (raw >> 8) as u8;
    data[2] = 1;
    pb::CanFrame {
        bus: "vcan0".into(),
        id: 0x200,
        data,
        ..pb::CanFrame::default()
    }
}

/// A recorder-like log: ticks of a simulated run re-timed to wall-clock log times, one
/// gyro frame received and one spool frame sent per tick, recorder status every 10 ticks,
/// a fault, and the DBC attached. Returns the path and the number of ticks.
pub fn recorder_like_log(dir: &Path, name: &str) -> (PathBuf, usize) {
    let src = sim_log(dir, &format!("{name}-src"), 0.3, 0.3, 3.0);
    let log = schema::Log::open(&src).expect("reads");
    let mut meta = schema::RunMetadata::with_kind(RunKind::Record);
    for (k, v) in log.metadata() {
        if k != schema::keys::SCHEMA_VERSION && k != schema::keys::KIND && k != schema::keys::PLANT
        {
            meta.set(k.clone(), v.clone());
        }
    }
    meta.set("machine", "test-bench");
    meta.set("trial", "T-042");
    let path = dir.join(format!("{name}.mcap"));
    let mut w = LogWriter::create(&path, &meta).expect("creates");
    let t0: u64 = 1_700_000_000_000_000_000;
    for (i, (_, t)) in log.ticks().iter().enumerate() {
        let lt = t0 + (t.t * 1e9).round() as u64;
        w.write_can_rx(lt - 1_000_000, &gyro_frame(t.v, (i % 16) as u8))
            .expect("rx");
        let mut tick = *t;
        tick.lateness = 1e-4 * (i % 7) as f64;
        w.write_tick(lt, &tick).expect("tick");
        w.write_can_tx(lt + 200_000, &spool_frame(t.u)).expect("tx");
        if i % 10 == 0 {
            w.write_recorder_status(
                lt,
                &pb::RecorderStatus {
                    t: t.t,
                    ticks: i as u64,
                    frames_rx: i as u64 + 1,
                    frames_tx: i as u64,
                    dropped: (i / 100) as u64,
                    lateness_max: 2e-4,
                    ..pb::RecorderStatus::default()
                },
            )
            .expect("status");
        }
        if i == 150 {
            w.write_fault(
                lt,
                &pb::Fault {
                    t: t.t,
                    tick: t.tick,
                    code: pb::FaultFlag::GyroCounter as u32,
                    cause: "gyro counter jumped from 3 to 5".into(),
                    latched: true,
                },
            )
            .expect("fault");
        }
    }
    w.attach("excavator.dbc", "text/plain", machine_dbc().as_bytes())
        .expect("attach");
    let n = log.ticks().len();
    (w.finish().expect("finish"), n)
}
