//! Arrow tables of a log, one per kind of data: what [`crate::export`] writes to Parquet
//! and what a notebook would want in memory.
//!
//! Every column carries its unit in the Arrow field metadata (`unit`, SI as in the log
//! format; `1` for dimensionless quantities) and a one-line `description`. Integers that
//! the log holds as `u64` (tick counts, nanoseconds) are `Int64` so that every SQL engine
//! reads them; fault bits and CAN identifiers are `UInt32`.
//!
//! | table | one row per | from |
//! |---|---|---|
//! | `ticks` | controller tick | `/controller/tick` (every internal variable) |
//! | `plant_state` | tick of a simulation | `/plant/state` |
//! | `setpoints` | set-point change | `/setpoint` |
//! | `faults` | fault raised or cleared | `/fault` |
//! | `can_frames` | raw CAN frame, received or sent | `/can/rx`, `/can/tx` |
//! | `can_signals` | signal of a frame decoded through the log's DBC | `/can/*` + DBC attachment |
//! | `recorder_status` | recorder health report | `/recorder/status` |
//! | `operator_events` | operator input change | `/operator/event` |
//! | `runs` | run: metadata and SPEC §7 scores of its longest set-point segment | metadata + ticks |
//! | `scores` | set-point segment: SPEC §7 scores | ticks |

use crate::error::{AnalysisError, Result};
use crate::load::LoadedRun;
use arrow::array::{
    Array, ArrayRef, BinaryBuilder, BooleanArray, Float64Array, Int64Array, MapBuilder,
    StringArray, StringBuilder, UInt32Array,
};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use can::dbc::{Dbc, LoadMode};
use schema::pb;
use std::collections::HashMap;
use std::sync::Arc;

/// Names of the per-run tables, in the order they are written (`runs` last: a run appears
/// there only once all its other tables are complete).
pub const TABLES: [&str; 10] = [
    "ticks",
    "plant_state",
    "setpoints",
    "faults",
    "can_frames",
    "can_signals",
    "recorder_status",
    "operator_events",
    "scores",
    "runs",
];

/// A column definition: name, type, unit (None for non-quantities) and description.
struct Col {
    name: &'static str,
    dt: DataType,
    nullable: bool,
    unit: Option<&'static str>,
    desc: &'static str,
}

const fn col(
    name: &'static str,
    dt: DataType,
    unit: Option<&'static str>,
    desc: &'static str,
) -> Col {
    Col {
        name,
        dt,
        nullable: false,
        unit,
        desc,
    }
}

const fn ncol(
    name: &'static str,
    dt: DataType,
    unit: Option<&'static str>,
    desc: &'static str,
) -> Col {
    Col {
        name,
        dt,
        nullable: true,
        unit,
        desc,
    }
}

fn field(c: &Col) -> Field {
    let mut md = HashMap::new();
    if let Some(u) = c.unit {
        md.insert("unit".to_string(), u.to_string());
    }
    md.insert("description".to_string(), c.desc.to_string());
    Field::new(c.name, c.dt.clone(), c.nullable).with_metadata(md)
}

fn batch(table: &str, cols: &[Col], arrays: Vec<ArrayRef>) -> Result<RecordBatch> {
    let schema = Schema::new(cols.iter().map(field).collect::<Vec<_>>());
    RecordBatch::try_new(Arc::new(schema), arrays).map_err(|source| AnalysisError::Arrow {
        table: table.to_string(),
        source,
    })
}

fn f64s(v: Vec<f64>) -> ArrayRef {
    Arc::new(Float64Array::from(v))
}
fn i64s(v: Vec<i64>) -> ArrayRef {
    Arc::new(Int64Array::from(v))
}
fn u32s(v: Vec<u32>) -> ArrayRef {
    Arc::new(UInt32Array::from(v))
}
fn bools(v: Vec<bool>) -> ArrayRef {
    Arc::new(BooleanArray::from(v))
}
fn strs<S: AsRef<str>>(v: &[S]) -> ArrayRef {
    Arc::new(StringArray::from_iter_values(v.iter().map(AsRef::as_ref)))
}
fn opt_f64s(v: Vec<Option<f64>>) -> ArrayRef {
    Arc::new(Float64Array::from(v))
}
fn opt_i64s(v: Vec<Option<i64>>) -> ArrayRef {
    Arc::new(Int64Array::from(v))
}
fn opt_strs(v: Vec<Option<String>>) -> ArrayRef {
    Arc::new(StringArray::from(v))
}

/// Nanoseconds as `i64` (saturating: log times are far below 2^63).
fn ns(x: u64) -> i64 {
    i64::try_from(x).unwrap_or(i64::MAX)
}

use DataType::{Binary, Boolean, Float64, Int64, UInt32, Utf8};

const LOG_TIME: Col = col(
    "log_time_ns",
    Int64,
    Some("ns"),
    "MCAP log time of the message (ns since the Unix epoch on the machine, since the start in simulations)",
);

const TICK_COLS: [Col; 22] = [
    LOG_TIME,
    col(
        "tick",
        Int64,
        Some("1"),
        "tick index k, from 0 at the start of the run",
    ),
    col(
        "t",
        Float64,
        Some("s"),
        "time of the tick on the run's clock",
    ),
    col(
        "p",
        Float64,
        Some("rad"),
        "measured swing angle p_k the controller received",
    ),
    col(
        "v",
        Float64,
        Some("rad/s"),
        "measured swing angular velocity v_k the controller received",
    ),
    col("p_d", Float64, Some("rad"), "set-point in force this tick"),
    col(
        "u",
        Float64,
        Some("1"),
        "spool command actually sent, after the safety layer, in [-1, 1]",
    ),
    col(
        "u_ctrl",
        Float64,
        Some("1"),
        "controller output u_k before any safety override",
    ),
    col(
        "enabled",
        Boolean,
        None,
        "operator had enabled control this tick",
    ),
    col(
        "overridden",
        Boolean,
        None,
        "the safety layer forced u = 0 this tick",
    ),
    col(
        "p_hat",
        Float64,
        Some("rad"),
        "predicted swing angle at the end of the look-ahead",
    ),
    col(
        "v_hat",
        Float64,
        Some("rad/s"),
        "predicted swing velocity at the end of the look-ahead",
    ),
    col(
        "v_f",
        Float64,
        Some("rad/s"),
        "free velocity v_hat + g_hat T / M_c",
    ),
    col(
        "v_s",
        Float64,
        Some("rad/s"),
        "velocity demanded by the sliding surface (p_d - p_hat)/(H + T)",
    ),
    col(
        "f_star",
        Float64,
        Some("N m"),
        "unclamped force f* = (v_s - v_f) M_c / T",
    ),
    col(
        "f_lo",
        Float64,
        Some("N m"),
        "lowest force the actuator can give, Gamma_s(T/M_c, v_f, -1)",
    ),
    col(
        "f_hi",
        Float64,
        Some("N m"),
        "highest force the actuator can give, Gamma_s(T/M_c, v_f, +1)",
    ),
    col(
        "f",
        Float64,
        Some("N m"),
        "commanded force clamp(f*, f_lo, f_hi)",
    ),
    col(
        "sigma",
        Float64,
        Some("rad"),
        "switching function p - p_d + H v (measured state)",
    ),
    col(
        "sigma_hat",
        Float64,
        Some("rad"),
        "switching function from the predicted state",
    ),
    col(
        "fault",
        UInt32,
        None,
        "fault bits active this tick (FaultFlag OR); 0 = none",
    ),
    col(
        "lateness",
        Float64,
        Some("s"),
        "how late the tick ran against its deadline (recorder; 0 in simulations)",
    ),
];

/// Columns of the `ticks` table built in one pass over the messages.
macro_rules! tick_pass {
    ($rows:expr, $($name:ident : $ty:ty = $get:expr),* $(,)?) => {{
        let rows = $rows;
        $(let mut $name: Vec<$ty> = Vec::with_capacity(rows.len());)*
        for (lt, m) in rows {
            let (lt, m): (&u64, &pb::Tick) = (lt, m);
            let _ = (lt, m);
            $($name.push($get(lt, m));)*
        }
        vec![$(column_of($name)),*]
    }};
}

/// A vector as an Arrow array.
trait IntoColumn {
    fn into_column(self) -> ArrayRef;
}
impl IntoColumn for Vec<f64> {
    fn into_column(self) -> ArrayRef {
        f64s(self)
    }
}
impl IntoColumn for Vec<i64> {
    fn into_column(self) -> ArrayRef {
        i64s(self)
    }
}
impl IntoColumn for Vec<u32> {
    fn into_column(self) -> ArrayRef {
        u32s(self)
    }
}
impl IntoColumn for Vec<bool> {
    fn into_column(self) -> ArrayRef {
        bools(self)
    }
}
fn column_of<T: IntoColumn>(v: T) -> ArrayRef {
    v.into_column()
}

/// The first 11 columns of [`TICK_COLS`].
fn tick_columns_a(rows: &[(u64, pb::Tick)]) -> Vec<ArrayRef> {
    tick_pass!(rows,
        log_time: i64 = |lt: &u64, _m: &pb::Tick| ns(*lt),
        tick: i64 = |_lt, m: &pb::Tick| ns(m.tick),
        t: f64 = |_lt, m: &pb::Tick| m.t,
        p: f64 = |_lt, m: &pb::Tick| m.p,
        v: f64 = |_lt, m: &pb::Tick| m.v,
        p_d: f64 = |_lt, m: &pb::Tick| m.p_d,
        u: f64 = |_lt, m: &pb::Tick| m.u,
        u_ctrl: f64 = |_lt, m: &pb::Tick| m.u_ctrl,
        enabled: bool = |_lt, m: &pb::Tick| m.enabled,
        overridden: bool = |_lt, m: &pb::Tick| m.overridden,
        p_hat: f64 = |_lt, m: &pb::Tick| m.p_hat,
    )
}

/// The last 11 columns of [`TICK_COLS`].
fn tick_columns_b(rows: &[(u64, pb::Tick)]) -> Vec<ArrayRef> {
    tick_pass!(rows,
        v_hat: f64 = |_lt, m: &pb::Tick| m.v_hat,
        v_f: f64 = |_lt, m: &pb::Tick| m.v_f,
        v_s: f64 = |_lt, m: &pb::Tick| m.v_s,
        f_star: f64 = |_lt, m: &pb::Tick| m.f_star,
        f_lo: f64 = |_lt, m: &pb::Tick| m.f_lo,
        f_hi: f64 = |_lt, m: &pb::Tick| m.f_hi,
        f: f64 = |_lt, m: &pb::Tick| m.f,
        sigma: f64 = |_lt, m: &pb::Tick| m.sigma,
        sigma_hat: f64 = |_lt, m: &pb::Tick| m.sigma_hat,
        fault: u32 = |_lt, m: &pb::Tick| m.fault,
        lateness: f64 = |_lt, m: &pb::Tick| m.lateness,
    )
}

/// The `ticks` table: every `/controller/tick` message with every internal variable.
/// Large logs build the two halves of the columns on two threads.
pub fn ticks(log: &schema::Log) -> Result<RecordBatch> {
    let rows = log.ticks();
    let mut arrays = if rows.len() >= 1 << 16 {
        std::thread::scope(|s| {
            let b = std::thread::Builder::new()
                .name("ticks-columns".into())
                .spawn_scoped(s, || tick_columns_b(rows));
            let mut a = tick_columns_a(rows);
            match b.map(|h| h.join()) {
                Ok(Ok(b)) => a.extend(b),
                // No second thread (or it failed): build the other half here.
                _ => a.extend(tick_columns_b(rows)),
            }
            a
        })
    } else {
        let mut a = tick_columns_a(rows);
        a.extend(tick_columns_b(rows));
        a
    };
    arrays.truncate(TICK_COLS.len());
    batch("ticks", &TICK_COLS, arrays)
}

const PLANT_COLS: [Col; 10] = [
    LOG_TIME,
    col(
        "tick",
        Int64,
        Some("1"),
        "controller tick this state belongs to (sampled before u_k acts)",
    ),
    col("t", Float64, Some("s"), "plant time"),
    col(
        "x_c",
        Float64,
        Some("rad"),
        "cab swing angle (what the sensors read as p)",
    ),
    col(
        "w_c",
        Float64,
        Some("rad/s"),
        "cab swing angular velocity (what the gyro reads as v)",
    ),
    col(
        "x_l",
        Float64,
        Some("rad"),
        "front attachment angle; 0 when absent",
    ),
    col(
        "w_l",
        Float64,
        Some("rad/s"),
        "front attachment angular velocity; 0 when absent",
    ),
    col(
        "x_a",
        Float64,
        Some("rad"),
        "actuator output angle at the swing axis",
    ),
    col(
        "f_act",
        Float64,
        Some("N m"),
        "torque delivered by the actuator",
    ),
    col(
        "u_f",
        Float64,
        Some("1"),
        "valve input after the deadtime and the second-order lag",
    ),
];

/// The `plant_state` table: the simulated plant's true state per tick.
pub fn plant_state(log: &schema::Log) -> Result<RecordBatch> {
    let rows = log.plant_states();
    let g = |f: fn(&pb::PlantState) -> f64| f64s(rows.iter().map(|(_, m)| f(m)).collect());
    batch(
        "plant_state",
        &PLANT_COLS,
        vec![
            i64s(rows.iter().map(|(lt, _)| ns(*lt)).collect()),
            i64s(rows.iter().map(|(_, m)| ns(m.tick)).collect()),
            g(|m| m.t),
            g(|m| m.x_c),
            g(|m| m.w_c),
            g(|m| m.x_l),
            g(|m| m.w_l),
            g(|m| m.x_a),
            g(|m| m.f_act),
            g(|m| m.u_f),
        ],
    )
}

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

const FRAME_COLS: [Col; 16] = [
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
    col("bus", Utf8, None, "bus (interface) name"),
    col("id", UInt32, None, "arbitration identifier"),
    col("extended", Boolean, None, "29-bit identifier"),
    col("fd", Boolean, None, "CAN FD frame"),
    col("brs", Boolean, None, "CAN FD bit-rate switch"),
    col("esi", Boolean, None, "CAN FD error state indicator"),
    col("rtr", Boolean, None, "remote transmission request"),
    col("error", Boolean, None, "error frame"),
    col(
        "dlc",
        Int64,
        Some("bytes"),
        "payload length; for a remote frame the length it requests",
    ),
    col("data", Binary, None, "payload bytes"),
    col(
        "hw_timestamp_ns",
        Int64,
        Some("ns"),
        "hardware timestamp since the Unix epoch; 0 when absent",
    ),
    col(
        "kernel_timestamp_ns",
        Int64,
        Some("ns"),
        "kernel receive timestamp since the Unix epoch; 0 when absent",
    ),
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

const SIGNAL_COLS: [Col; 11] = [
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
    col("bus", Utf8, None, "bus (interface) name"),
    col("id", UInt32, None, "arbitration identifier"),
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

/// Unit and description of each SPEC §7 score, by key of [`scores::SegmentScores::fields`].
const SCORE_UNITS: [(&str, &str, &str); scores::SegmentScores::FIELDS] = [
    ("p_d", "rad", "set-point of the segment"),
    (
        "t_reach",
        "s",
        "time to the first tick with |sigma| <= 0.01 rad; null if never",
    ),
    (
        "t_sliding",
        "s",
        "time after which |sigma| <= 0.01 rad holds to the segment's end; null if never",
    ),
    (
        "sigma_rms",
        "rad",
        "RMS of sigma from t_reach on (primary score, lower is better)",
    ),
    ("sigma_max", "rad", "max |sigma| from t_reach on"),
    (
        "penetration",
        "rad",
        "max of sign(p_d - p_0) sigma from t_reach on",
    ),
    (
        "final_error",
        "rad",
        "|p_K - p_d| at the segment's last tick",
    ),
    (
        "settle_time",
        "s",
        "time after which |p - p_d| stays within 0.5 deg",
    ),
    (
        "overshoot",
        "rad",
        "max of sign(p_d - p_0)(p - p_d), floored at 0",
    ),
    ("u_tv", "1", "total variation of u (chattering)"),
    ("u_sign_changes", "1", "number of sign changes of u"),
    (
        "pred_rmse",
        "rad",
        "RMS of p_hat_k - p_{k+n} (predictor error over its horizon)",
    ),
];

fn score_fields() -> Vec<Field> {
    let mut md = HashMap::new();
    md.insert(
        "description".to_string(),
        "the controller was not in charge (not engaged, or overridden, on every tick): a \
         hold, its scores are null"
            .to_string(),
    );
    let hold = Field::new("hold", Boolean, true).with_metadata(md);
    std::iter::once(hold)
        .chain(SCORE_UNITS.iter().map(|(k, u, d)| {
            let dt = if *k == "u_sign_changes" {
                Int64
            } else {
                Float64
            };
            let mut md = HashMap::new();
            md.insert("unit".to_string(), u.to_string());
            md.insert("description".to_string(), d.to_string());
            Field::new(*k, dt, true).with_metadata(md)
        }))
        .collect()
}

fn score_columns(rows: &[Option<&scores::SegmentScores>]) -> Vec<ArrayRef> {
    debug_assert!(SCORE_UNITS
        .iter()
        .zip(scores::SegmentScores::keys())
        .all(|((a, _, _), b)| *a == b));
    let hold: ArrayRef = Arc::new(BooleanArray::from(
        rows.iter().map(|s| s.map(|s| s.hold)).collect::<Vec<_>>(),
    ));
    std::iter::once(hold)
        .chain(
            SCORE_UNITS
                .iter()
                .enumerate()
                .map(|(i, (k, _, _))| -> ArrayRef {
                    if *k == "u_sign_changes" {
                        opt_i64s(
                            rows.iter()
                                .map(|s| {
                                    s.filter(|s| !s.hold).map(|s| {
                                        i64::try_from(s.u_sign_changes).unwrap_or(i64::MAX)
                                    })
                                })
                                .collect(),
                        )
                    } else {
                        opt_f64s(
                            rows.iter()
                                .map(|s| s.and_then(|s| s.fields()[i].1))
                                .collect(),
                        )
                    }
                }),
        )
        .collect()
}

/// The `scores` table of a run: one row per set-point segment.
pub fn scores_table(run: &LoadedRun) -> Result<RecordBatch> {
    let mut fields = vec![field(&col(
        "segment",
        Int64,
        Some("1"),
        "set-point segment index, from 0",
    ))];
    fields.extend(score_fields());
    let rows: Vec<Option<&scores::SegmentScores>> = run.scores.iter().map(Some).collect();
    let mut arrays = vec![i64s(run.scores.iter().map(|s| s.segment as i64).collect())];
    arrays.extend(score_columns(&rows));
    RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays).map_err(|source| {
        AnalysisError::Arrow {
            table: "scores".into(),
            source,
        }
    })
}

/// What the `runs` table says about a run, besides its scores.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunSummary {
    /// Run id.
    pub run_id: String,
    /// The log as given.
    pub source_file: String,
    /// `sim`, `record` or `replay`.
    pub kind: Option<String>,
    /// Controller name, version and parameter hash.
    pub controller_name: Option<String>,
    /// Controller version.
    pub controller_version: Option<i64>,
    /// Hash of the controller parameters.
    pub controller_params_hash: Option<String>,
    /// Controller period T [s].
    pub period: Option<f64>,
    /// H [s].
    pub h: Option<f64>,
    /// M_c [kg m^2].
    pub m_c: Option<f64>,
    /// M_p [kg m^2].
    pub m_p: Option<f64>,
    /// Td_hat [s].
    pub td_hat: Option<f64>,
    /// Predictor horizon n [ticks].
    pub horizon: Option<i64>,
    /// The plant's name.
    pub plant_name: Option<String>,
    /// The plant's true deadtime T_d [s] (simulations).
    pub plant_td: Option<f64>,
    /// Scenario name.
    pub scenario_name: Option<String>,
    /// Ticks in the log.
    pub n_ticks: i64,
    /// First and last tick time [s].
    pub t_start: Option<f64>,
    /// Last tick time [s].
    pub t_end: Option<f64>,
    /// Set-point segments scored.
    pub n_segments: i64,
    /// Whether the scores use the plant's true state (simulation).
    pub plant_truth: Option<bool>,
    /// Why the run has no scores, if it has none.
    pub problem: Option<String>,
}

impl RunSummary {
    /// The summary of a loaded run.
    pub fn of(run: &LoadedRun) -> Self {
        let meta = run.log.metadata();
        let ticks = run.log.ticks();
        let mut s = RunSummary {
            run_id: run.run_id.clone(),
            source_file: run.file(),
            kind: meta.get(schema::keys::KIND).cloned(),
            n_ticks: ticks.len() as i64,
            t_start: ticks.first().map(|(_, m)| m.t),
            t_end: ticks.last().map(|(_, m)| m.t),
            n_segments: run.scores.len() as i64,
            scenario_name: meta.get("scenario_name").cloned(),
            problem: run.run_problem.clone(),
            ..Self::default()
        };
        if let Some(r) = &run.run {
            let p = &r.identity.params;
            let num = |k: &str| p.get(k).and_then(serde_json::Value::as_f64);
            s.controller_name = Some(r.identity.name.clone());
            s.controller_version = Some(i64::from(r.identity.version));
            s.controller_params_hash = Some(r.identity.params_hash.clone());
            s.period = num("t");
            s.h = Some(r.h);
            s.m_c = num("m_c");
            s.m_p = num("m_p");
            s.td_hat = num("td_hat");
            s.horizon = Some(r.horizon as i64);
            s.plant_truth = Some(r.plant_truth);
            if let Some(pl) = &r.plant {
                s.plant_name = Some(pl.name.clone());
                s.plant_td = Some(pl.params.td);
            }
            if s.scenario_name.is_none() {
                s.scenario_name = r.scenario.as_ref().map(|x| x.name.clone());
            }
        }
        s
    }
}

/// The segment that stands for a run in the `runs` table: its longest scored set-point
/// segment (the first of equally long ones; a hold, where the controller was not in
/// charge, only when there is nothing else). A recorded trial starts with a hold at the
/// old set-point before the operator engages; the segment that matters is the long one.
pub fn primary_segment(run: &LoadedRun) -> Option<&scores::SegmentScores> {
    let r = run.run.as_ref()?;
    let segs = scores::segments(&r.p_d);
    let mut best: Option<(usize, (bool, usize))> = None;
    for (i, (a, b)) in segs.iter().enumerate() {
        let scored = run.scores.get(i).is_some_and(|s| !s.hold);
        let len = (scored, b - a + 1);
        if best.is_none_or(|(_, l)| len > l) {
            best = Some((i, len));
        }
    }
    best.and_then(|(i, _)| run.scores.get(i))
}

/// The `runs` table: one row per run, its metadata and the SPEC §7 scores of its longest
/// set-point segment (column `segment` says which; all segments are in `scores`).
pub fn runs_table(runs: &[&LoadedRun]) -> Result<RecordBatch> {
    let sums: Vec<RunSummary> = runs.iter().map(|r| RunSummary::of(r)).collect();
    let meta_str = |k: &str| -> ArrayRef {
        opt_strs(
            runs.iter()
                .map(|r| r.log.metadata().get(k).cloned())
                .collect(),
        )
    };
    let cols: Vec<Col> = vec![
        col(
            "run_id",
            Utf8,
            None,
            "run identifier (the log's file stem, made safe)",
        ),
        col("source_file", Utf8, None, "the log file as given to export"),
        ncol(
            "kind",
            Utf8,
            None,
            "what produced the log: sim, record or replay",
        ),
        ncol("schema_version", Utf8, None, "log format version"),
        ncol(
            "software_version",
            Utf8,
            None,
            "version of the software that wrote the log",
        ),
        ncol("controller_name", Utf8, None, "controller registry name"),
        ncol(
            "controller_version",
            Int64,
            None,
            "controller version under that name",
        ),
        ncol(
            "controller_params_hash",
            Utf8,
            None,
            "FNV-1a 64 of the canonical parameter JSON",
        ),
        ncol("period", Float64, Some("s"), "controller sampling period T"),
        ncol("h", Float64, Some("s"), "switching-surface time constant H"),
        ncol("m_c", Float64, Some("kg m^2"), "controller inertia M_c"),
        ncol("m_p", Float64, Some("kg m^2"), "predictor inertia M_p"),
        ncol("td_hat", Float64, Some("s"), "predictor look-ahead Td_hat"),
        ncol(
            "horizon",
            Int64,
            Some("1"),
            "predictor horizon n = floor(Td_hat/T)",
        ),
        ncol("plant_name", Utf8, None, "simulated plant name"),
        ncol(
            "plant_td",
            Float64,
            Some("s"),
            "simulated plant's true valve deadtime T_d",
        ),
        ncol("scenario_name", Utf8, None, "scenario name"),
        col("n_ticks", Int64, Some("1"), "controller ticks in the log"),
        ncol("t_start", Float64, Some("s"), "first tick time"),
        ncol("t_end", Float64, Some("s"), "last tick time"),
        col(
            "n_segments",
            Int64,
            Some("1"),
            "set-point segments scored (see table scores)",
        ),
        ncol(
            "plant_truth",
            Boolean,
            None,
            "scores use the plant's true state (simulation) rather than measurements",
        ),
        ncol(
            "problem",
            Utf8,
            None,
            "why the run has no scores, if it has none",
        ),
        ncol(
            "controller",
            Utf8,
            None,
            "controller identity and parameters (JSON, metadata key controller)",
        ),
        ncol(
            "plant",
            Utf8,
            None,
            "plant name and parameters (JSON, metadata key plant)",
        ),
        ncol(
            "scenario",
            Utf8,
            None,
            "scenario (JSON, metadata key scenario)",
        ),
    ];
    let mut arrays: Vec<ArrayRef> = vec![
        strs(&sums.iter().map(|s| s.run_id.as_str()).collect::<Vec<_>>()),
        strs(
            &sums
                .iter()
                .map(|s| s.source_file.as_str())
                .collect::<Vec<_>>(),
        ),
        opt_strs(sums.iter().map(|s| s.kind.clone()).collect()),
        meta_str(schema::keys::SCHEMA_VERSION),
        meta_str(schema::keys::SOFTWARE_VERSION),
        opt_strs(sums.iter().map(|s| s.controller_name.clone()).collect()),
        opt_i64s(sums.iter().map(|s| s.controller_version).collect()),
        opt_strs(
            sums.iter()
                .map(|s| s.controller_params_hash.clone())
                .collect(),
        ),
        opt_f64s(sums.iter().map(|s| s.period).collect()),
        opt_f64s(sums.iter().map(|s| s.h).collect()),
        opt_f64s(sums.iter().map(|s| s.m_c).collect()),
        opt_f64s(sums.iter().map(|s| s.m_p).collect()),
        opt_f64s(sums.iter().map(|s| s.td_hat).collect()),
        opt_i64s(sums.iter().map(|s| s.horizon).collect()),
        opt_strs(sums.iter().map(|s| s.plant_name.clone()).collect()),
        opt_f64s(sums.iter().map(|s| s.plant_td).collect()),
        opt_strs(sums.iter().map(|s| s.scenario_name.clone()).collect()),
        i64s(sums.iter().map(|s| s.n_ticks).collect()),
        opt_f64s(sums.iter().map(|s| s.t_start).collect()),
        opt_f64s(sums.iter().map(|s| s.t_end).collect()),
        i64s(sums.iter().map(|s| s.n_segments).collect()),
        Arc::new(BooleanArray::from(
            sums.iter().map(|s| s.plant_truth).collect::<Vec<_>>(),
        )),
        opt_strs(sums.iter().map(|s| s.problem.clone()).collect()),
        meta_str(schema::keys::CONTROLLER),
        meta_str(schema::keys::PLANT),
        meta_str(schema::keys::SCENARIO),
    ];
    // Every metadata entry, whatever the writer put there (machine, trial, operator...).
    let mut mb = MapBuilder::new(None, StringBuilder::new(), StringBuilder::new());
    for r in runs {
        for (k, v) in r.log.metadata() {
            mb.keys().append_value(k);
            mb.values().append_value(v);
        }
        mb.append(true).map_err(|source| AnalysisError::Arrow {
            table: "runs".into(),
            source,
        })?;
    }
    let map = mb.finish();
    let mut fields: Vec<Field> = cols.iter().map(field).collect();
    let mut md = HashMap::new();
    md.insert(
        "description".to_string(),
        "every key/value of the log's excavlog metadata record".to_string(),
    );
    fields.push(Field::new("metadata", map.data_type().clone(), false).with_metadata(md));
    arrays.push(Arc::new(map));
    let firsts: Vec<Option<&scores::SegmentScores>> =
        runs.iter().map(|r| primary_segment(r)).collect();
    fields.push(field(&ncol(
        "segment",
        Int64,
        Some("1"),
        "the set-point segment whose scores follow: the run's longest",
    )));
    arrays.push(opt_i64s(
        firsts.iter().map(|s| s.map(|s| s.segment as i64)).collect(),
    ));
    fields.extend(score_fields());
    arrays.extend(score_columns(&firsts));
    RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays).map_err(|source| {
        AnalysisError::Arrow {
            table: "runs".into(),
            source,
        }
    })
}

/// Every table of one run, by name, in [`TABLES`] order.
pub fn run_tables(run: &LoadedRun) -> Result<Vec<(&'static str, RecordBatch)>> {
    let dbc = log_dbc(run)?;
    let log = &run.log;
    Ok(vec![
        ("ticks", ticks(log)?),
        ("plant_state", plant_state(log)?),
        ("setpoints", setpoints(log)?),
        ("faults", faults(log)?),
        ("can_frames", can_frames(log, dbc.as_ref())?),
        ("can_signals", can_signals(log, dbc.as_ref())?),
        ("recorder_status", recorder_status(log)?),
        ("operator_events", operator_events(log)?),
        ("scores", scores_table(run)?),
        ("runs", runs_table(&[run])?),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_bits_have_names() {
        use schema::pb::FaultFlag;
        assert_eq!(fault_names(0), "");
        let code = FaultFlag::GyroStale as u32 | FaultFlag::Tx as u32;
        assert_eq!(fault_names(code), "GYRO_STALE|TX");
        assert_eq!(fault_names(1 << 30), "BIT30");
    }
}
