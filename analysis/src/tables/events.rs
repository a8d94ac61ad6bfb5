//! The event tables: set-point changes (`setpoints`), faults (`faults`), the recorder's
//! health reports (`recorder_status`) and operator input changes (`operator_events`).

use super::columns::*;
use crate::error::Result;
use arrow::datatypes::DataType;
use arrow::record_batch::RecordBatch;
use schema::pb;

use DataType::{Boolean, Float64, Int64, UInt32, Utf8};

const SETPOINT_COLS: [Col; 4] = [
    LOG_TIME,
    col(
        "t",
        Float64,
        Some("s"),
        "time from which the set-point holds",
    ),
    col("p_d", Float64, Some("rad"), "set-point swing angle"),
    col(
        "source",
        Utf8,
        None,
        "who set it: scenario, operator, or a replay tag",
    ),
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

const FAULT_COLS: [Col; 7] = [
    LOG_TIME,
    col("t", Float64, Some("s"), "time of detection"),
    col(
        "tick",
        Int64,
        Some("1"),
        "tick on which the fault was detected (u = 0 from it on)",
    ),
    col(
        "code",
        UInt32,
        None,
        "fault bits (FaultFlag OR); 0 marks the clearing of a latched fault",
    ),
    col("flags", Utf8, None, "names of the fault bits, |-separated"),
    col("cause", Utf8, None, "human-readable cause"),
    col(
        "latched",
        Boolean,
        None,
        "u stays 0 until the operator re-enables",
    ),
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

const STATUS_COLS: [Col; 12] = [
    LOG_TIME,
    col("t", Float64, Some("s"), "time of the report"),
    col("ticks", Int64, Some("1"), "controller ticks run so far"),
    col("frames_rx", Int64, Some("1"), "CAN frames received so far"),
    col("frames_tx", Int64, Some("1"), "CAN frames sent so far"),
    col(
        "queue_depth",
        Int64,
        Some("1"),
        "messages waiting in the logging queue",
    ),
    col(
        "dropped",
        Int64,
        Some("1"),
        "log messages dropped because the queue was full (cumulative)",
    ),
    col(
        "deadline_misses",
        Int64,
        Some("1"),
        "ticks that missed their deadline (cumulative)",
    ),
    col(
        "lateness_last",
        Float64,
        Some("s"),
        "lateness of the latest tick",
    ),
    col(
        "lateness_max",
        Float64,
        Some("s"),
        "largest lateness so far",
    ),
    col("faults", Int64, Some("1"), "faults raised so far"),
    col(
        "bytes_written",
        Int64,
        Some("bytes"),
        "bytes written to the log so far",
    ),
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

const OPERATOR_COLS: [Col; 6] = [
    LOG_TIME,
    col("t", Float64, Some("s"), "time of the event"),
    col("enable", Boolean, None, "control enabled by the operator"),
    col("deadman", Boolean, None, "dead-man switch held"),
    col(
        "p_d",
        Float64,
        Some("rad"),
        "set-point requested by the operator",
    ),
    col("what", Utf8, None, "short description of the change"),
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
