//! The controller's ticks (`ticks`) and the simulated plant's true state (`plant_state`).

use super::columns::*;
use crate::error::Result;
use arrow::array::ArrayRef;
use arrow::datatypes::DataType;
use arrow::record_batch::RecordBatch;
use schema::pb;

use DataType::{Boolean, Float64, Int64, UInt32};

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
