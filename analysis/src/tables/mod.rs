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

mod can;
mod columns;
mod events;
mod runs;
mod ticks;

pub use can::{all_frames, can_frames, can_signals, dbc_attachment, log_dbc, RunClock};
pub use events::{fault_names, faults, operator_events, recorder_status, setpoints};
pub use runs::{primary_segment, runs_table, scores_table, RunSummary};
pub use ticks::{plant_state, ticks};

use crate::error::Result;
use crate::load::LoadedRun;
use arrow::record_batch::RecordBatch;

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
