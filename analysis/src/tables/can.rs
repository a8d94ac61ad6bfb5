//! The CAN tables: every raw frame (`can_frames`) and every signal decoded through the
//! log's DBC (`can_signals`), on the run's clock.

use super::columns::*;
use crate::error::{AnalysisError, Result};
use crate::load::LoadedRun;
use arrow::array::BinaryBuilder;
use arrow::datatypes::DataType;
use arrow::record_batch::RecordBatch;
use can::dbc::{Dbc, LoadMode};
use schema::pb;
use std::sync::Arc;

use DataType::{Binary, Boolean, Float64, Int64, UInt32, Utf8};

/// The run clock of a log time: seconds since the first tick's log time, plus that tick's
/// `t` (so CAN data lines up with ticks); without ticks, since the first CAN frame.
#[derive(Debug, Clone, Copy)]
pub struct RunClock {
    origin_ns: u64,
    origin_t: f64,
}

impl RunClock {
    /// The clock of `log`.
    pub fn of(log: &schema::Log) -> Self {
        if let Some((lt, m)) = log.ticks().first() {
            return Self {
                origin_ns: *lt,
                origin_t: m.t,
            };
        }
        let first = log
            .can_rx()
            .first()
            .map(|(lt, _)| *lt)
            .into_iter()
            .chain(log.can_tx().first().map(|(lt, _)| *lt))
            .min()
            .unwrap_or(0);
        Self {
            origin_ns: first,
            origin_t: 0.0,
        }
    }

    /// Run time [s] of a log time [ns].
    pub fn t(&self, log_time_ns: u64) -> f64 {
        let d = log_time_ns as i128 - self.origin_ns as i128;
        self.origin_t + d as f64 * 1e-9
    }
}

/// Every CAN frame of a log, received then sent, each in log-time order, with its
/// direction (`rx`/`tx`).
pub fn all_frames(log: &schema::Log) -> Vec<(&'static str, u64, &pb::CanFrame)> {
    let mut v: Vec<_> = log
        .can_rx()
        .iter()
        .map(|(lt, f)| ("rx", *lt, f))
        .chain(log.can_tx().iter().map(|(lt, f)| ("tx", *lt, f)))
        .collect();
    v.sort_by_key(|(_, lt, _)| *lt);
    v
}

pub(super) static FRAME_COLS: [Col; 16] = [
    LOG_TIME,
    col(
        "t",
        Float64,
        Some("s"),
        "run clock derived from the log time (aligned with the ticks' t)",
    ),
    col(
        "direction",
        Utf8,
        None,
        "rx: received by the recorder; tx: sent by it",
    ),
    proto("CanFrame", "bus", Utf8),
    proto("CanFrame", "id", UInt32),
    proto("CanFrame", "extended", Boolean),
    proto("CanFrame", "fd", Boolean),
    proto("CanFrame", "brs", Boolean),
    proto("CanFrame", "esi", Boolean),
    proto("CanFrame", "rtr", Boolean),
    proto("CanFrame", "error", Boolean),
    // The frame's length in bytes (`frame_len`), not the record's `dlc` code: its own doc.
    col(
        "dlc",
        Int64,
        Some("bytes"),
        "payload length; for a remote frame the length it requests",
    ),
    proto("CanFrame", "data", Binary),
    proto("CanFrame", "hw_timestamp_ns", Int64),
    proto("CanFrame", "kernel_timestamp_ns", Int64),
    ncol(
        "message",
        Utf8,
        None,
        "DBC message name; null when the DBC has no such identifier (or there is no DBC)",
    ),
];

/// The first attachment of `log` whose name ends in `.dbc` (case-insensitive).
pub fn dbc_attachment(log: &schema::Log) -> Option<&schema::LogAttachment> {
    log.attachments()
        .iter()
        .find(|a| a.name.to_ascii_lowercase().ends_with(".dbc"))
}

/// The DBC attached to `run`'s log, loaded leniently (UTF-8 or Windows-1252; what the
/// codec cannot use is dropped, each with a warning on stderr); `Ok(None)` when the log
/// has none.
pub fn log_dbc(run: &LoadedRun) -> Result<Option<Dbc>> {
    match dbc_attachment(&run.log) {
        None => Ok(None),
        Some(a) => {
            let origin = format!("{} (attachment {})", run.file(), a.name);
            match Dbc::load_bytes(&a.data, &origin, LoadMode::Lenient) {
                Ok((dbc, warnings)) => {
                    for w in warnings {
                        eprintln!("warning: {origin}: {w}");
                    }
                    Ok(Some(dbc))
                }
                Err(why) => Err(AnalysisError::Dbc {
                    file: run.file(),
                    attachment: a.name.clone(),
                    why,
                }),
            }
        }
    }
}

/// A frame's length: its data's, or for a remote frame the length it requests (0 in
/// schema version 1 logs, which did not keep it).
fn frame_len(f: &pb::CanFrame) -> usize {
    match can::record::from_record(f) {
        Ok(fr) => fr.len(),
        Err(_) => f.data.len(),
    }
}

/// The `can_frames` table: every raw frame, received and sent.
pub fn can_frames(log: &schema::Log, dbc: Option<&Dbc>) -> Result<RecordBatch> {
    let frames = all_frames(log);
    let clock = RunClock::of(log);
    let mut data = BinaryBuilder::with_capacity(frames.len(), frames.len() * 8);
    for (_, _, f) in &frames {
        data.append_value(&f.data);
    }
    let b = |g: fn(&pb::CanFrame) -> bool| bools(frames.iter().map(|(_, _, f)| g(f)).collect());
    batch(
        "can_frames",
        &FRAME_COLS,
        vec![
            i64s(frames.iter().map(|(_, lt, _)| ns(*lt)).collect()),
            f64s(frames.iter().map(|(_, lt, _)| clock.t(*lt)).collect()),
            strs(&frames.iter().map(|(d, _, _)| *d).collect::<Vec<_>>()),
            strs(
                &frames
                    .iter()
                    .map(|(_, _, f)| f.bus.as_str())
                    .collect::<Vec<_>>(),
            ),
            u32s(frames.iter().map(|(_, _, f)| f.id).collect()),
            b(|f| f.extended),
            b(|f| f.fd),
            b(|f| f.brs),
            b(|f| f.esi),
            b(|f| f.rtr),
            b(|f| f.error),
            i64s(frames.iter().map(|(_, _, f)| frame_len(f) as i64).collect()),
            Arc::new(data.finish()),
            i64s(
                frames
                    .iter()
                    .map(|(_, _, f)| ns(f.hw_timestamp_ns))
                    .collect(),
            ),
            i64s(
                frames
                    .iter()
                    .map(|(_, _, f)| ns(f.kernel_timestamp_ns))
                    .collect(),
            ),
            opt_strs(
                frames
                    .iter()
                    .map(|(_, _, f)| {
                        dbc.and_then(|d| d.message_by_id(f.id, f.extended))
                            .map(|m| m.name().to_string())
                    })
                    .collect(),
            ),
        ],
    )
}

pub(super) static SIGNAL_COLS: [Col; 11] = [
    LOG_TIME,
    col(
        "t",
        Float64,
        Some("s"),
        "run clock derived from the log time (aligned with the ticks' t)",
    ),
    col(
        "direction",
        Utf8,
        None,
        "rx: received by the recorder; tx: sent by it",
    ),
    proto("CanFrame", "bus", Utf8),
    proto("CanFrame", "id", UInt32),
    col("message", Utf8, None, "DBC message name"),
    col("signal", Utf8, None, "DBC signal name"),
    col(
        "value",
        Float64,
        None,
        "physical value raw * factor + offset, in the unit of column `unit`",
    ),
    col(
        "raw",
        Int64,
        None,
        "raw integer (sign-extended; the bits for IEEE floats)",
    ),
    col("unit", Utf8, None, "the signal's unit as the DBC gives it"),
    ncol(
        "label",
        Utf8,
        None,
        "value-table (VAL_) description of the raw value, if any",
    ),
];

/// The `can_signals` table (long format): one row per signal of each frame the DBC
/// describes. Empty without a DBC.
pub fn can_signals(log: &schema::Log, dbc: Option<&Dbc>) -> Result<RecordBatch> {
    let clock = RunClock::of(log);
    let mut lt = Vec::new();
    let mut t = Vec::new();
    let mut dir = Vec::new();
    let mut bus: Vec<&str> = Vec::new();
    let mut id = Vec::new();
    let mut msg: Vec<&str> = Vec::new();
    let mut sig: Vec<&str> = Vec::new();
    let mut value = Vec::new();
    let mut raw = Vec::new();
    let mut unit: Vec<&str> = Vec::new();
    let mut label: Vec<Option<String>> = Vec::new();
    if let Some(d) = dbc {
        for (direction, log_time, f) in all_frames(log) {
            if f.error || f.rtr {
                continue;
            }
            let Some(m) = d.message_by_id(f.id, f.extended) else {
                continue;
            };
            // Signals that do not lie wholly in the payload are skipped, never guessed.
            for x in m.decode_truncated(&f.data).values() {
                lt.push(ns(log_time));
                t.push(clock.t(log_time));
                dir.push(direction);
                bus.push(f.bus.as_str());
                id.push(f.id);
                msg.push(m.name());
                sig.push(x.signal.name());
                value.push(x.value);
                raw.push(x.raw());
                unit.push(x.signal.unit());
                label.push(x.label().map(str::to_string));
            }
        }
    }
    batch(
        "can_signals",
        &SIGNAL_COLS,
        vec![
            i64s(lt),
            f64s(t),
            strs(&dir),
            strs(&bus),
            u32s(id),
            strs(&msg),
            strs(&sig),
            f64s(value),
            i64s(raw),
            strs(&unit),
            opt_strs(label),
        ],
    )
}
