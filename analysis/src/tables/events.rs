//! The event tables: set-point changes (`setpoints`), faults (`faults`), the recorder's
//! health reports (`recorder_status`) and operator input changes (`operator_events`).

use super::columns::*;
use crate::error::Result;
use arrow::datatypes::DataType;
use arrow::record_batch::RecordBatch;
use schema::pb;

use DataType::{Boolean, Float64, Int64, UInt32, Utf8};

pub(super) static SETPOINT_COLS: [Col; 4] = [
    LOG_TIME,
    proto("Setpoint", "t", Float64),
    proto("Setpoint", "p_d", Float64),
    proto("Setpoint", "source", Utf8),
];

/// The `setpoints` table.
pub fn setpoints(log: &schema::Log) -> Result<RecordBatch> {
    let rows = log.setpoints();
    batch(
        "setpoints",
        &SETPOINT_COLS,
        vec![
            i64s(rows.iter().map(|(lt, _)| ns(*lt)).collect()),
            f64s(rows.iter().map(|(_, m)| m.t).collect()),
            f64s(rows.iter().map(|(_, m)| m.p_d).collect()),
            strs(
                &rows
                    .iter()
                    .map(|(_, m)| m.source.as_str())
                    .collect::<Vec<_>>(),
            ),
        ],
    )
}

/// Names of the fault bits of `code`, `|`-separated (`GYRO_STALE|TX`); unknown bits as
/// `BIT<n>`; empty for 0.
pub fn fault_names(code: u32) -> String {
    let mut out = Vec::new();
    for bit in 0..32 {
        let b = 1u32 << bit;
        if code & b == 0 {
            continue;
        }
        let name = i32::try_from(b)
            .ok()
            .and_then(|b| pb::FaultFlag::try_from(b).ok())
            .map(|f| {
                f.as_str_name()
                    .trim_start_matches("FAULT_FLAG_")
                    .to_string()
            })
            .unwrap_or_else(|| format!("BIT{bit}"));
        out.push(name);
    }
    out.join("|")
}

pub(super) static FAULT_COLS: [Col; 7] = [
    LOG_TIME,
    proto("Fault", "t", Float64),
    proto("Fault", "tick", Int64),
    proto("Fault", "code", UInt32),
    col("flags", Utf8, None, "names of the fault bits, |-separated"),
    proto("Fault", "cause", Utf8),
    proto("Fault", "latched", Boolean),
];

/// The `faults` table.
pub fn faults(log: &schema::Log) -> Result<RecordBatch> {
    let rows = log.faults();
    batch(
        "faults",
        &FAULT_COLS,
        vec![
            i64s(rows.iter().map(|(lt, _)| ns(*lt)).collect()),
            f64s(rows.iter().map(|(_, m)| m.t).collect()),
            i64s(rows.iter().map(|(_, m)| ns(m.tick)).collect()),
            u32s(rows.iter().map(|(_, m)| m.code).collect()),
            strs(
                &rows
                    .iter()
                    .map(|(_, m)| fault_names(m.code))
                    .collect::<Vec<_>>(),
            ),
            strs(
                &rows
                    .iter()
                    .map(|(_, m)| m.cause.as_str())
                    .collect::<Vec<_>>(),
            ),
            bools(rows.iter().map(|(_, m)| m.latched).collect()),
        ],
    )
}

pub(super) static STATUS_COLS: [Col; 12] = [
    LOG_TIME,
    proto("RecorderStatus", "t", Float64),
    proto("RecorderStatus", "ticks", Int64),
    proto("RecorderStatus", "frames_rx", Int64),
    proto("RecorderStatus", "frames_tx", Int64),
    proto("RecorderStatus", "queue_depth", Int64),
    proto("RecorderStatus", "dropped", Int64),
    proto("RecorderStatus", "deadline_misses", Int64),
    proto("RecorderStatus", "lateness_last", Float64),
    proto("RecorderStatus", "lateness_max", Float64),
    proto("RecorderStatus", "faults", Int64),
    proto("RecorderStatus", "bytes_written", Int64),
];

/// The `recorder_status` table.
pub fn recorder_status(log: &schema::Log) -> Result<RecordBatch> {
    let rows = log.recorder_statuses();
    let i = |g: fn(&pb::RecorderStatus) -> u64| i64s(rows.iter().map(|(_, m)| ns(g(m))).collect());
    batch(
        "recorder_status",
        &STATUS_COLS,
        vec![
            i64s(rows.iter().map(|(lt, _)| ns(*lt)).collect()),
            f64s(rows.iter().map(|(_, m)| m.t).collect()),
            i(|m| m.ticks),
            i(|m| m.frames_rx),
            i(|m| m.frames_tx),
            i(|m| u64::from(m.queue_depth)),
            i(|m| m.dropped),
            i(|m| m.deadline_misses),
            f64s(rows.iter().map(|(_, m)| m.lateness_last).collect()),
            f64s(rows.iter().map(|(_, m)| m.lateness_max).collect()),
            i(|m| m.faults),
            i(|m| m.bytes_written),
        ],
    )
}

pub(super) static OPERATOR_COLS: [Col; 6] = [
    LOG_TIME,
    proto("OperatorEvent", "t", Float64),
    proto("OperatorEvent", "enable", Boolean),
    proto("OperatorEvent", "deadman", Boolean),
    proto("OperatorEvent", "p_d", Float64),
    proto("OperatorEvent", "what", Utf8),
];

/// The `operator_events` table.
pub fn operator_events(log: &schema::Log) -> Result<RecordBatch> {
    let rows = log.operator_events();
    batch(
        "operator_events",
        &OPERATOR_COLS,
        vec![
            i64s(rows.iter().map(|(lt, _)| ns(*lt)).collect()),
            f64s(rows.iter().map(|(_, m)| m.t).collect()),
            bools(rows.iter().map(|(_, m)| m.enable).collect()),
            bools(rows.iter().map(|(_, m)| m.deadman).collect()),
            f64s(rows.iter().map(|(_, m)| m.p_d).collect()),
            strs(
                &rows
                    .iter()
                    .map(|(_, m)| m.what.as_str())
                    .collect::<Vec<_>>(),
            ),
        ],
    )
}
