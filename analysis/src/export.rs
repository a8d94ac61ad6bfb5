//! `excavlog export`: a campaign of logs as one Parquet dataset.
//!
//! Layout (Hive partitioning, so pyarrow, polars, DuckDB and Spark read a whole campaign
//! as one dataset and prune by run):
//!
//! ```text
//! DIR/ticks/run_id=<id>/part-0.parquet
//! DIR/plant_state/run_id=<id>/part-0.parquet
//! …                                            (every table of crate::tables::TABLES)
//! DIR/runs/run_id=<id>/part-0.parquet          (one row: metadata + SPEC §7 scores)
//! ```
//!
//! The partition column `run_id` lives in the path only (as Hive readers expect); each
//! file also names its run in its key-value metadata (`excavlog.run_id`), next to every
//! entry of the log's run metadata (`controller`, `plant`, `scenario`, `kind`,
//! `schema_version`, …) under its own key. Every run gets every table, empty if the log
//! has no such data, so a query over a table always finds it.
//!
//! Durability: each file is written to a hidden temporary file in its partition directory
//! (`.part-0.parquet.<pid>.tmp`, ignored by dataset readers), synced and renamed into
//! place, so a file that has its final name is complete. A run's `runs` file is written
//! last: a run listed in `runs` has all its tables. Exporting a run again replaces its
//! partitions.

use crate::error::{AnalysisError, Result};
use crate::load::LoadedRun;
use crate::tables;
use arrow::record_batch::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

/// What was written for one run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunExport {
    /// The run id (partition value).
    pub run_id: String,
    /// `(table, rows, file)` for each table written.
    pub files: Vec<(&'static str, usize, PathBuf)>,
}

/// Writer settings: Snappy, no dictionary for the float-heavy tables (floats do not repeat;
/// a dictionary only costs time), chunk statistics for pruning.
fn properties(table: &str, kv: Vec<KeyValue>) -> WriterProperties {
    let float_heavy = matches!(table, "ticks" | "plant_state");
    WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_dictionary_enabled(!float_heavy)
        .set_statistics_enabled(EnabledStatistics::Chunk)
        .set_max_row_group_row_count(Some(1 << 20))
        .set_key_value_metadata(Some(kv))
        .set_created_by(format!("excavlog {}", env!("CARGO_PKG_VERSION")))
        .build()
}

/// The key-value metadata of a run's files: every run metadata entry, plus
/// `excavlog.run_id`, `excavlog.table`, `excavlog.source_file`.
pub fn file_metadata(run: &LoadedRun, table: &str) -> Vec<KeyValue> {
    let mut kv: Vec<KeyValue> = run
        .log
        .metadata()
        .iter()
        .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
        .collect();
    kv.push(KeyValue::new("excavlog.run_id".into(), run.run_id.clone()));
    kv.push(KeyValue::new("excavlog.table".into(), table.to_string()));
    kv.push(KeyValue::new("excavlog.source_file".into(), run.file()));
    kv
}

/// Encodes `batch` as Parquet into `out`.
pub fn write_parquet<W: Write + Send>(
    out: W,
    table: &str,
    batch: &RecordBatch,
    kv: Vec<KeyValue>,
    path_for_errors: &Path,
) -> Result<W> {
    let perr = |source| AnalysisError::Parquet {
        path: path_for_errors.to_path_buf(),
        source,
    };
    let mut w =
        ArrowWriter::try_new(out, batch.schema(), Some(properties(table, kv))).map_err(perr)?;
    w.write(batch).map_err(perr)?;
    w.into_inner().map_err(perr)
}

/// Writes `batch` to `path` through a temporary file renamed into place.
pub fn write_file_atomic(
    path: &Path,
    table: &str,
    batch: &RecordBatch,
    kv: Vec<KeyValue>,
) -> Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(|e| AnalysisError::io(dir, "creating the directory", e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "part".into());
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let file = fs::File::create(&tmp)
            .map_err(|e| AnalysisError::io(&tmp, "creating a temporary file", e))?;
        let buf = std::io::BufWriter::with_capacity(1 << 20, file);
        let buf = write_parquet(buf, table, batch, kv, path)?;
        let file = buf
            .into_inner()
            .map_err(|e| AnalysisError::io(&tmp, "writing", e.into_error()))?;
        file.sync_all()
            .map_err(|e| AnalysisError::io(&tmp, "syncing", e))?;
        fs::rename(&tmp, path)
            .map_err(|e| AnalysisError::io(path, "renaming the finished file into place", e))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// The file of `table` for `run_id` under `dir`.
pub fn partition_file(dir: &Path, table: &str, run_id: &str) -> PathBuf {
    dir.join(table)
        .join(format!("run_id={run_id}"))
        .join("part-0.parquet")
}

/// Exports one run: every table, `runs` last.
pub fn export_run(run: &LoadedRun, dir: &Path) -> Result<RunExport> {
    let tables = tables::run_tables(run)?;
    let mut files = Vec::with_capacity(tables.len());
    for (name, batch) in tables {
        let path = partition_file(dir, name, &run.run_id);
        write_file_atomic(&path, name, &batch, file_metadata(run, name))?;
        files.push((name, batch.num_rows(), path));
    }
    Ok(RunExport {
        run_id: run.run_id.clone(),
        files,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partition_paths_are_hive_style() {
        assert_eq!(
            partition_file(Path::new("out"), "ticks", "a-1"),
            PathBuf::from("out/ticks/run_id=a-1/part-0.parquet")
        );
    }
}
