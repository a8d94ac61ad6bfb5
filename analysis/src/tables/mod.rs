//! Arrow tables of a log, one per kind of data: what [`crate::export`] writes to Parquet
//! and what a notebook would want in memory.
//!
//! Every column carries its unit in the Arrow field metadata (`unit`, SI as in the log
//! format; `1` for dimensionless quantities) and a one-line `description`. A column that
//! is a protobuf field takes both from the field's `.proto` comment
//! ([`schema::field_doc()`]); derived and run-level columns have theirs here. Integers that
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
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::columns::{field, Col, Doc};
    use super::*;

    /// Every table built from protobuf messages, its columns and the message they read.
    fn proto_tables() -> [(&'static str, &'static [Col], &'static str); 8] {
        [
            ("ticks", &ticks::TICK_COLS, "Tick"),
            ("plant_state", &ticks::PLANT_COLS, "PlantState"),
            ("setpoints", &events::SETPOINT_COLS, "Setpoint"),
            ("faults", &events::FAULT_COLS, "Fault"),
            ("recorder_status", &events::STATUS_COLS, "RecorderStatus"),
            ("operator_events", &events::OPERATOR_COLS, "OperatorEvent"),
            ("can_frames", &can::FRAME_COLS, "CanFrame"),
            ("can_signals", &can::SIGNAL_COLS, "CanFrame"),
        ]
    }

    #[test]
    fn proto_columns_have_exactly_the_proto_unit_and_description() {
        let mut n = 0;
        for (table, cols, message) in proto_tables() {
            for c in cols {
                let Doc::Proto(m) = c.doc else { continue };
                assert_eq!(m, message, "{table}.{}", c.name);
                let d = schema::field_doc(m, c.name)
                    .unwrap_or_else(|| panic!("{table}.{}: {m} has no field {}", c.name, c.name));
                assert!(d.unit_tag.is_some(), "{m}.{}: no unit tag", c.name);
                let f = field(c);
                let md = f.metadata();
                assert_eq!(
                    md.get("unit").map(String::as_str),
                    d.unit(),
                    "{table}.{}",
                    c.name
                );
                assert_eq!(md["description"], d.description, "{table}.{}", c.name);
                n += 1;
            }
        }
        assert!(n >= 60, "{n} proto columns");
        // Every field of the messages the tables read documents its unit.
        for d in schema::FIELD_DOCS
            .iter()
            .filter(|d| proto_tables().iter().any(|(_, _, m)| *m == d.message))
        {
            assert!(
                d.unit_tag.is_some(),
                "{}.{}: no `[unit: …]` tag",
                d.message,
                d.field
            );
        }
    }

    #[test]
    fn tables_carry_their_columns_metadata() {
        let w = schema::LogWriter::new(
            std::io::Cursor::new(Vec::new()),
            "mem",
            &schema::RunMetadata::new(),
        )
        .unwrap();
        let log = schema::Log::from_bytes(&w.finish_into_inner().unwrap().into_inner()).unwrap();
        let built = [
            ticks(&log).unwrap(),
            plant_state(&log).unwrap(),
            setpoints(&log).unwrap(),
            faults(&log).unwrap(),
            recorder_status(&log).unwrap(),
            operator_events(&log).unwrap(),
            can_frames(&log, None).unwrap(),
            can_signals(&log, None).unwrap(),
        ];
        for ((table, cols, _), b) in proto_tables().into_iter().zip(&built) {
            let want: Vec<_> = cols.iter().map(field).collect();
            let got: Vec<_> = b
                .schema()
                .fields()
                .iter()
                .map(|f| f.as_ref().clone())
                .collect();
            assert_eq!(got, want, "{table}");
        }
    }

    #[test]
    fn fault_bits_have_names() {
        use schema::pb::FaultFlag;
        assert_eq!(fault_names(0), "");
        let code = FaultFlag::GyroStale as u32 | FaultFlag::Tx as u32;
        assert_eq!(fault_names(code), "GYRO_STALE|TX");
        assert_eq!(fault_names(1 << 30), "BIT30");
    }
}
