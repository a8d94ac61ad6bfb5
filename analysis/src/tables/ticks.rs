//! The controller's ticks (`ticks`) and the simulated plant's true state (`plant_state`).

use super::columns::*;
use crate::error::Result;
use arrow::array::ArrayRef;
use arrow::datatypes::DataType;
use arrow::record_batch::RecordBatch;
use schema::pb;

use DataType::{Boolean, Float64, Int64, UInt32};

pub(super) static TICK_COLS: [Col; 22] = [
    LOG_TIME,
    proto("Tick", "tick", Int64),
    proto("Tick", "t", Float64),
    proto("Tick", "p", Float64),
    proto("Tick", "v", Float64),
    proto("Tick", "p_d", Float64),
    proto("Tick", "u", Float64),
    proto("Tick", "u_ctrl", Float64),
    proto("Tick", "enabled", Boolean),
    proto("Tick", "overridden", Boolean),
    proto("Tick", "p_hat", Float64),
    proto("Tick", "v_hat", Float64),
    proto("Tick", "v_f", Float64),
    proto("Tick", "v_s", Float64),
    proto("Tick", "f_star", Float64),
    proto("Tick", "f_lo", Float64),
    proto("Tick", "f_hi", Float64),
    proto("Tick", "f", Float64),
    proto("Tick", "sigma", Float64),
    proto("Tick", "sigma_hat", Float64),
    proto("Tick", "fault", UInt32),
    proto("Tick", "lateness", Float64),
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

pub(super) static PLANT_COLS: [Col; 10] = [
    LOG_TIME,
    proto("PlantState", "tick", Int64),
    proto("PlantState", "t", Float64),
    proto("PlantState", "x_c", Float64),
    proto("PlantState", "w_c", Float64),
    proto("PlantState", "x_l", Float64),
    proto("PlantState", "w_l", Float64),
    proto("PlantState", "x_a", Float64),
    proto("PlantState", "f_act", Float64),
    proto("PlantState", "u_f", Float64),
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
