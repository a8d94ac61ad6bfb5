//! Analysis of excavlog logs: what engineers use to look at runs after the fact.
//!
//! Every log the project writes (a simulation, a trial recorded on the machine, a
//! counterfactual replay) goes through the same code here:
//!
//! - [`export`]: Arrow tables of every kind of data, written as a Hive-partitioned Parquet
//!   dataset (`table/run_id=…/part-0.parquet`) with a `runs` table of metadata and SPEC §7
//!   scores, for notebooks and SQL engines over a whole campaign.
//! - [`view`]: a Rerun recording (`.rrd`, or streamed to a spawned viewer) with the series,
//!   the phase plane and a blueprint, several runs side by side.
//! - [`report`]: a self-contained HTML page with the paper's figure per run (PNG), overlays
//!   and the score table.
//! - [`identify`]: the plant's deadtime estimated from commands and measured velocity, the
//!   `Td_hat` it suggests, and the predictor's realised error over its horizon.
//! - [`calibrate`]: replay's plant fitted to recorded trials, written as a plant file.
//! - [`campaign`]: every variant against every log of a set, as a Parquet dataset
//!   partitioned by variant; sharded, resumable, merged.
//! - [`overlay`]: a run and its replayed baseline, for `report` and `view`.
//! - [`validate`]: the counterfactual's error measured: predictions on the calibrated and
//!   the uncalibrated plant against a machine that is not the model.
//!
//! Data enters through [`load`] (strict log reading, one error naming the file), is turned
//! into columns by [`tables`] (CAN signals through the `can` crate's DBC codec), and leaves through the four
//! modules above. The command lines (clap arguments, exit codes) are in the `excavlog`
//! binary (`src/cli/analysis.rs`).

#![warn(missing_docs)]

pub mod calibrate;
pub mod campaign;
pub mod error;
pub mod export;
pub mod identify;
pub mod load;
pub mod overlay;
pub mod plot;
pub mod report;
pub mod store;
pub mod tables;
pub mod validate;
pub mod view;

pub use error::AnalysisError;
pub use load::LoadedRun;
