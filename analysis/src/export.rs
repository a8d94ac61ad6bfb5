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
//! (`.part-0.parquet.<pid>.tmp`, ignored by dataset readers) and renamed into place, so
//! a file that has its final name is complete, whenever the export is killed. (Files are
//! not fsynced: this is derived data, re-exported from the logs after a power loss.) A run's `runs` file is written
//! last: a run listed in `runs` has all its tables.
//!
//! Identity: the partition value is the run id of [`crate::load::content_run_id`] (the
//! log's trial id and a digest of its bytes), and every file carries the full digest
//! (`excavlog.content_sha256`). Exporting the same log again rewrites the same partitions
//! with the same rows; a different log whose id is taken (a digest-prefix collision) is
//! refused, naming both, before anything is written.

use crate::error::{AnalysisError, Result};
use crate::load::LoadedRun;
use crate::tables;
use arrow::array::{Array, BooleanArray, Float64Array, Int64Array, UInt32Array};
use arrow::datatypes::DataType;
use arrow::record_batch::RecordBatch;
use parquet::arrow::arrow_writer::{
    compute_leaves, ArrowColumnChunk, ArrowColumnWriter, ArrowLeafColumn,
};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::data_type::{BoolType, DoubleType, Int32Type, Int64Type};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::file::writer::SerializedColumnWriter;
use parquet::schema::types::ColumnPath;
use runlog::shard::{fnv1a, shard_key, Shard};
use serde::{Deserialize, Serialize};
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

/// Whether a column is worth a dictionary: its value changes on fewer than 1 row in 16
/// (constants, flags, set-points), where RLE-encoded dictionary indices make it nearly
/// free. Measured floats change every row: for them a dictionary only costs time.
fn repetitive(col: &dyn Array) -> bool {
    fn changes<T: PartialEq + Copy>(v: &[T]) -> usize {
        v.windows(2).filter(|w| w[0] != w[1]).count()
    }
    let n = col.len().max(1);
    let c = if let Some(a) = col.as_any().downcast_ref::<Float64Array>() {
        a.values()
            .windows(2)
            .filter(|w| w[0].to_bits() != w[1].to_bits())
            .count()
    } else if let Some(a) = col.as_any().downcast_ref::<Int64Array>() {
        changes(a.values())
    } else if let Some(a) = col.as_any().downcast_ref::<UInt32Array>() {
        changes(a.values())
    } else {
        // strings, binaries, booleans: the writer's defaults (dictionary) do well.
        return true;
    };
    c * 16 < n
}

/// Writer settings. Tables of measured floats (`ticks`, `plant_state`) are written
/// without block compression (Snappy gains a few percent on such floats and halves the
/// throughput) and with a dictionary only on their repetitive columns; the other tables
/// use Snappy and dictionaries. Chunk statistics for pruning.
fn properties(table: &str, batch: &RecordBatch, kv: Vec<KeyValue>) -> WriterProperties {
    let float_heavy = matches!(table, "ticks" | "plant_state");
    let mut b = WriterProperties::builder()
        .set_statistics_enabled(EnabledStatistics::Chunk)
        .set_key_value_metadata(Some(kv))
        .set_created_by(format!("excavlog {}", env!("CARGO_PKG_VERSION")));
    if float_heavy {
        b = b
            .set_compression(Compression::UNCOMPRESSED)
            .set_dictionary_enabled(false)
            .set_statistics_enabled(EnabledStatistics::None)
            .set_write_batch_size(8192)
            .set_data_page_size_limit(4 << 20);
        for (f, col) in batch.schema().fields().iter().zip(batch.columns()) {
            if repetitive(col.as_ref()) {
                b = b.set_column_dictionary_enabled(ColumnPath::from(f.name().as_str()), true);
            }
        }
    } else {
        b = b
            .set_compression(Compression::SNAPPY)
            .set_dictionary_enabled(true);
    }
    b.build()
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
    kv.push(KeyValue::new(
        "excavlog.content_sha256".into(),
        run.content_sha256.clone(),
    ));
    kv
}

/// Rows per row group.
const ROW_GROUP_ROWS: usize = 1 << 20;

/// Encodes `batch` as Parquet into `out`: one row group per [`ROW_GROUP_ROWS`] rows, the
/// columns of each encoded in parallel (up to 4 threads) when the batch is large.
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
    let props = properties(table, batch, kv);
    // ArrowWriter sets up the Parquet schema and the embedded Arrow schema (field
    // metadata, units) in the key-value metadata; the row groups are written below.
    let (mut file, factory) = ArrowWriter::try_new(out, batch.schema(), Some(props))
        .and_then(ArrowWriter::into_serialized_writer)
        .map_err(perr)?;
    let schema = batch.schema();
    let threads = std::thread::available_parallelism()
        .map_or(1, usize::from)
        .clamp(1, 4);
    let mut start = 0;
    let mut index = 0;
    while start < batch.num_rows() {
        let len = ROW_GROUP_ROWS.min(batch.num_rows() - start);
        let part = batch.slice(start, len);
        let writers = factory.create_column_writers(index).map_err(perr)?;
        // Required primitive columns take the direct path (values straight into the
        // column writer, no Arrow level computation); the others are encoded as Arrow
        // leaves, in parallel when large.
        let mut slow = Vec::new();
        let mut plan = Vec::with_capacity(part.num_columns());
        let mut writers = writers.into_iter();
        for (i, (field, column)) in schema.fields().iter().zip(part.columns()).enumerate() {
            if !field.is_nullable() && direct(column.as_ref()) {
                let _ = writers.next();
                plan.push(None);
                continue;
            }
            let mut leaves = Vec::new();
            for leaf in compute_leaves(field, column).map_err(perr)? {
                let w = writers.next().ok_or_else(|| {
                    perr(parquet::errors::ParquetError::General(
                        "fewer column writers than leaves".into(),
                    ))
                })?;
                leaves.push(slow.len());
                slow.push((w, leaf));
            }
            plan.push(Some((i, leaves)));
        }
        let mut chunks: Vec<Option<parquet::errors::Result<ArrowColumnChunk>>> =
            encode_all(slow, if len >= 1 << 16 { threads } else { 1 })
                .into_iter()
                .map(Some)
                .collect();
        let mut rg = file.next_row_group().map_err(perr)?;
        for (column, step) in part.columns().iter().zip(plan) {
            match step {
                None => {
                    let mut cw = rg.next_column().map_err(perr)?.ok_or_else(|| {
                        perr(parquet::errors::ParquetError::General(
                            "missing column".into(),
                        ))
                    })?;
                    write_direct(&mut cw, column.as_ref()).map_err(perr)?;
                    cw.close().map_err(perr)?;
                }
                Some((_, leaves)) => {
                    for l in leaves {
                        let chunk = chunks[l].take().ok_or_else(|| {
                            perr(parquet::errors::ParquetError::General(
                                "chunk used twice".into(),
                            ))
                        })?;
                        chunk
                            .map_err(perr)?
                            .append_to_row_group(&mut rg)
                            .map_err(perr)?;
                    }
                }
            }
        }
        rg.close().map_err(perr)?;
        start += len;
        index += 1;
    }
    file.into_inner().map_err(perr)
}

type Job = (ArrowColumnWriter, ArrowLeafColumn);
type Chunk = parquet::errors::Result<ArrowColumnChunk>;

fn encode((mut w, leaf): Job) -> Chunk {
    w.write(&leaf)?;
    w.close()
}

/// Encodes Arrow leaves on up to `threads` named threads, results in input order.
fn encode_all(jobs: Vec<Job>, threads: usize) -> Vec<Chunk> {
    if threads <= 1 || jobs.len() <= 1 {
        return jobs.into_iter().map(encode).collect();
    }
    let n = jobs.len();
    let mut lanes: Vec<Vec<(usize, Job)>> = (0..threads).map(|_| Vec::new()).collect();
    for (i, job) in jobs.into_iter().enumerate() {
        lanes[i % threads].push((i, job));
    }
    let mut done: Vec<(usize, Chunk)> = std::thread::scope(|s| {
        let handles: Vec<_> = lanes
            .into_iter()
            .map(|lane| {
                std::thread::Builder::new()
                    .name("parquet-encode".into())
                    .spawn_scoped(s, move || {
                        lane.into_iter()
                            .map(|(i, job)| (i, encode(job)))
                            .collect::<Vec<_>>()
                    })
            })
            .collect();
        let fail =
            |why: String| vec![(usize::MAX, Err(parquet::errors::ParquetError::General(why)))];
        handles
            .into_iter()
            .flat_map(|h| match h {
                Ok(h) => h
                    .join()
                    .unwrap_or_else(|_| fail("an encoding thread panicked".into())),
                Err(e) => fail(format!("cannot start an encoding thread: {e}")),
            })
            .collect()
    });
    done.sort_by_key(|(i, _)| *i);
    if done.len() != n {
        done.truncate(n);
    }
    done.into_iter().map(|(_, c)| c).collect()
}

/// Whether a column of a non-nullable field can take the direct path: a primitive
/// without nulls.
fn direct(col: &dyn Array) -> bool {
    col.null_count() == 0
        && matches!(
            col.data_type(),
            DataType::Float64 | DataType::Int64 | DataType::UInt32 | DataType::Boolean
        )
}

/// Writes a [`direct`] column's values into its column writer.
fn write_direct(
    cw: &mut SerializedColumnWriter<'_>,
    col: &dyn Array,
) -> parquet::errors::Result<()> {
    let any = col.as_any();
    if let Some(a) = any.downcast_ref::<Float64Array>() {
        cw.typed::<DoubleType>()
            .write_batch(a.values(), None, None)?;
    } else if let Some(a) = any.downcast_ref::<Int64Array>() {
        cw.typed::<Int64Type>()
            .write_batch(a.values(), None, None)?;
    } else if let Some(a) = any.downcast_ref::<UInt32Array>() {
        // UINT_32 is stored as INT32 bits, as the Arrow writer does.
        let v: Vec<i32> = a.values().iter().map(|x| *x as i32).collect();
        cw.typed::<Int32Type>().write_batch(&v, None, None)?;
    } else if let Some(a) = any.downcast_ref::<BooleanArray>() {
        let v: Vec<bool> = a.values().iter().collect();
        cw.typed::<BoolType>().write_batch(&v, None, None)?;
    } else {
        return Err(parquet::errors::ParquetError::General(format!(
            "no direct path for {}",
            col.data_type()
        )));
    }
    Ok(())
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
        buf.into_inner()
            .map_err(|e| AnalysisError::io(&tmp, "writing", e.into_error()))?;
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

/// The `(content digest, source file)` recorded in an already exported `runs` file of
/// `run_id` under `dir`, if there is one that names a digest.
fn exported_identity(dir: &Path, run_id: &str) -> Result<Option<(String, String)>> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let path = partition_file(dir, "runs", run_id);
    let file = match fs::File::open(&path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(AnalysisError::io(&path, "opening the exported run", e)),
    };
    let reader = SerializedFileReader::new(file).map_err(|e| AnalysisError::Input {
        file: path.display().to_string(),
        why: format!("an existing file of the dataset is not readable Parquet: {e}"),
    })?;
    let kv = reader.metadata().file_metadata().key_value_metadata();
    let get = |k: &str| {
        kv.and_then(|kv| kv.iter().find(|x| x.key == k))
            .and_then(|x| x.value.clone())
    };
    Ok(get("excavlog.content_sha256")
        .filter(|s| !s.is_empty())
        .map(|sha| (sha, get("excavlog.source_file").unwrap_or_default())))
}

/// Exports one run: every table, `runs` last. Refused, with nothing written, when the
/// dataset already holds a different log under the same run id.
pub fn export_run(run: &LoadedRun, dir: &Path) -> Result<RunExport> {
    if let Some((sha, source)) = exported_identity(dir, &run.run_id)? {
        if !run.content_sha256.is_empty() && sha != run.content_sha256 {
            return Err(AnalysisError::Input {
                file: run.file(),
                why: format!(
                    "run id {} is already taken in {} by a different log ({source}, \
                     sha256 {sha}; this one is {}): not replacing it",
                    run.run_id,
                    dir.display(),
                    run.content_sha256
                ),
            });
        }
    }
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

/// The format of [`ExportManifest`].
pub const EXPORT_MANIFEST_FORMAT: u32 = 1;

/// A sharded export's manifest (`DIR/_export-K-of-N.json`, written whole once the shard
/// exported every log it owns): what `excavlog merge` checks before it copies anything.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExportManifest {
    /// The format ([`EXPORT_MANIFEST_FORMAT`]).
    pub format: u32,
    /// The shard that wrote it (1/1 for a whole export or a merge).
    pub shard: Shard,
    /// Fingerprint of the whole input set: FNV-1a of the sorted, distinct file names, hex.
    pub inputs: String,
    /// Distinct file names in the whole input set.
    pub input_logs: usize,
    /// The run ids the shard exported, sorted.
    pub run_ids: Vec<String>,
}

impl ExportManifest {
    /// The manifest of `shard` of an export of `logs` (all the shards' inputs), with no
    /// run yet.
    pub fn new(shard: Shard, logs: &[PathBuf]) -> Self {
        let mut keys: Vec<String> = logs.iter().map(|p| shard_key(p)).collect();
        keys.sort();
        keys.dedup();
        Self {
            format: EXPORT_MANIFEST_FORMAT,
            shard,
            inputs: format!("{:016x}", fnv1a(keys.join("\n").as_bytes())),
            input_logs: keys.len(),
            run_ids: Vec::new(),
        }
    }

    /// Its file name, `_export-K-of-N.json`.
    pub fn file_name(&self) -> String {
        format!(
            "_export-{}-of-{}.json",
            self.shard.index + 1,
            self.shard.count
        )
    }

    /// Why `other` is not of the same export as `self` (inputs, count, format), or `None`.
    fn disagreement(&self, other: &Self) -> Option<String> {
        if self.format != other.format {
            Some(format!("formats {} and {}", other.format, self.format))
        } else if self.inputs != other.inputs || self.input_logs != other.input_logs {
            Some(format!(
                "the input sets differ ({} logs, fingerprint {}, against {} logs, {})",
                other.input_logs, other.inputs, self.input_logs, self.inputs
            ))
        } else {
            None
        }
    }

    /// Writes it into `dir` (whole); returns the path.
    pub fn write(&self, dir: &Path) -> Result<PathBuf> {
        let path = dir.join(self.file_name());
        let text = serde_json::to_string_pretty(self).map_err(|e| AnalysisError::Input {
            file: path.display().to_string(),
            why: format!("cannot serialise the manifest: {e}"),
        })?;
        schema::write_whole(&path, format!("{text}\n").as_bytes())?;
        Ok(path)
    }
}

/// Whether `name` is an export manifest's file name (`_export-K-of-N.json`).
pub fn is_manifest_name(name: &str) -> bool {
    runlog::shard::is_shard_file(name, "export")
}

/// The export manifests in `dir` (none when it does not exist), sorted by file name; each
/// checked for its format and that its name is its shard's.
pub fn export_manifests(dir: &Path) -> Result<Vec<(PathBuf, ExportManifest)>> {
    let rd = match fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(AnalysisError::io(dir, "listing the dataset", e)),
    };
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|e| AnalysisError::io(dir, "listing the dataset", e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if !is_manifest_name(&name) {
            continue;
        }
        let p = e.path();
        let bad = |why: String| AnalysisError::Input {
            file: p.display().to_string(),
            why,
        };
        let text = fs::read_to_string(&p).map_err(|e| AnalysisError::io(&p, "reading", e))?;
        let m: ExportManifest =
            serde_json::from_str(&text).map_err(|e| bad(format!("not an export manifest: {e}")))?;
        if m.format != EXPORT_MANIFEST_FORMAT {
            return Err(bad(format!(
                "format {} (this excavlog reads format {EXPORT_MANIFEST_FORMAT})",
                m.format
            )));
        }
        if m.shard.count == 0 || m.shard.index >= m.shard.count {
            return Err(bad(format!(
                "shard index {} of {}: not a shard",
                m.shard.index, m.shard.count
            )));
        }
        if m.file_name() != name {
            return Err(bad(format!(
                "holds shard {}/{} but is named {name}",
                m.shard.index + 1,
                m.shard.count
            )));
        }
        out.push((p, m));
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

/// Refuses to export `manifest`'s shard into `dir` when `dir` holds the manifest of
/// another export (other inputs, or another shard count): the shards would not merge.
pub fn check_export_dir(dir: &Path, manifest: &ExportManifest) -> Result<()> {
    for (p, m) in export_manifests(dir)? {
        let why = manifest.disagreement(&m).or_else(|| {
            (m.shard.count != manifest.shard.count)
                .then(|| format!("{} shards against {}", m.shard.count, manifest.shard.count))
        });
        if let Some(why) = why {
            return Err(AnalysisError::Input {
                file: p.display().to_string(),
                why: format!(
                    "{} holds another export: {why}; give another --parquet",
                    dir.display()
                ),
            });
        }
    }
    Ok(())
}

/// The logs of `inputs`: files as given, directories by their `*.mcap` files (sorted, not
/// recursive). Unlike `campaign::expand_inputs` a file given twice is kept twice, so
/// the loader can warn about it.
pub fn expand_dirs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut v = Vec::new();
            for e in fs::read_dir(p).map_err(|e| AnalysisError::io(p, "listing the logs", e))? {
                let q = e
                    .map_err(|e| AnalysisError::io(p, "listing the logs", e))?
                    .path();
                if q.extension().is_some_and(|x| x == "mcap") && q.is_file() {
                    v.push(q);
                }
            }
            v.sort();
            out.extend(v);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

/// What [`merge_exports`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportMerge {
    /// The whole export's manifest (written into `--out`).
    pub manifest: ExportManifest,
    /// Files copied (those already in `--out`, identical, are not counted).
    pub copied: usize,
    /// Files in the merged dataset.
    pub files: usize,
}

/// The visible entries (not `.hidden`, not `_manifests`) of `dir` that are directories,
/// sorted by name.
fn sub_dirs(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    for e in fs::read_dir(dir).map_err(|e| AnalysisError::io(dir, "listing the dataset", e))? {
        let e = e.map_err(|e| AnalysisError::io(dir, "listing the dataset", e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') || name.starts_with('_') {
            continue;
        }
        let p = e.path();
        if p.is_dir() {
            out.push((name, p));
        } else {
            return Err(AnalysisError::Input {
                file: p.display().to_string(),
                why: "is a file where the dataset holds table directories: not an export".into(),
            });
        }
    }
    out.sort();
    Ok(out)
}

/// Reads a partition file's footer and checks it is `table` of `run_id`; returns its
/// SHA-256.
fn check_partition(path: &Path, table: &str, run_id: &str) -> Result<[u8; 32]> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    use sha2::Digest;
    let bytes = fs::read(path).map_err(|e| AnalysisError::io(path, "reading", e))?;
    let bad = |why: String| AnalysisError::Input {
        file: path.display().to_string(),
        why,
    };
    let file = fs::File::open(path).map_err(|e| AnalysisError::io(path, "opening", e))?;
    let reader =
        SerializedFileReader::new(file).map_err(|e| bad(format!("not readable Parquet: {e}")))?;
    let kv = reader.metadata().file_metadata().key_value_metadata();
    let get = |k: &str| {
        kv.and_then(|kv| kv.iter().find(|x| x.key == k))
            .and_then(|x| x.value.clone())
    };
    if get("excavlog.run_id").as_deref() != Some(run_id)
        || get("excavlog.table").as_deref() != Some(table)
    {
        return Err(bad(format!(
            "holds table {:?} of run {:?}, not the {table} of {run_id} its path names",
            get("excavlog.table").unwrap_or_default(),
            get("excavlog.run_id").unwrap_or_default()
        )));
    }
    Ok(sha2::Sha256::digest(&bytes).into())
}

/// Merges the outputs of `export --shard` in `dirs` into `out` (see [`ExportManifest`]).
///
/// Checked before anything is written: every input holds export manifests, all of one
/// export (same inputs) and together every shard `1..N`; every partition of an input is
/// of a run its manifests list, every listed run has every table, each file reads as
/// Parquet and names the table and run of its path; a partition two inputs (or an input
/// and `out`) both hold must be byte for byte the same. Then each file is copied whole
/// and the whole export's manifest (`_export-1-of-1.json`, every run id) is written last,
/// so the result equals `export --shard 1/1` of all the inputs.
pub fn merge_exports(dirs: &[PathBuf], out: &Path) -> Result<ExportMerge> {
    use std::collections::{BTreeMap, BTreeSet};
    let mut all: Vec<(PathBuf, PathBuf, ExportManifest)> = Vec::new();
    for d in dirs {
        if !d.is_dir() {
            return Err(AnalysisError::Input {
                file: d.display().to_string(),
                why: "not a directory".into(),
            });
        }
        let ms = export_manifests(d)?;
        if ms.is_empty() {
            return Err(AnalysisError::Input {
                file: d.display().to_string(),
                why: "holds no _export-K-of-N.json: not the output of `excavlog export --shard`"
                    .into(),
            });
        }
        all.extend(ms.into_iter().map(|(p, m)| (d.clone(), p, m)));
    }
    if out.exists() && !out.is_dir() {
        return Err(AnalysisError::Input {
            file: out.display().to_string(),
            why: "exists and is not a directory: --out names the merged dataset's directory".into(),
        });
    }
    let (_, first_path, first) = all[0].clone();
    for (_, p, m) in &all[1..] {
        let why = first.disagreement(m).or_else(|| {
            (m.shard.count != first.shard.count)
                .then(|| format!("{} shards against {}", m.shard.count, first.shard.count))
        });
        if let Some(why) = why {
            return Err(AnalysisError::Input {
                file: p.display().to_string(),
                why: format!("is not of the export of {}: {why}", first_path.display()),
            });
        }
    }
    for (p, m) in export_manifests(out)? {
        if let Some(why) = first.disagreement(&m) {
            return Err(AnalysisError::Input {
                file: p.display().to_string(),
                why: format!("--out {} holds another export: {why}", out.display()),
            });
        }
    }
    let mut shards: BTreeMap<u64, (PathBuf, ExportManifest)> = BTreeMap::new();
    for (_, p, m) in &all {
        if let Some((q, other)) = shards.get(&m.shard.index) {
            if other != m {
                return Err(AnalysisError::Input {
                    file: p.display().to_string(),
                    why: format!(
                        "shard {}/{} is given twice, with other runs than {}",
                        m.shard.index + 1,
                        m.shard.count,
                        q.display()
                    ),
                });
            }
        }
        shards.insert(m.shard.index, (p.clone(), m.clone()));
    }
    let have = shards.keys().copied().collect();
    if let Some(missing) = runlog::shard::missing(first.shard.count, &have) {
        return Err(AnalysisError::Input {
            file: "merge".into(),
            why: format!(
                "shards missing: {missing} (each shard's --parquet directory must be given)"
            ),
        });
    }
    // Every partition of every input, checked; then the plan of what to copy.
    let mut plan: BTreeMap<PathBuf, (PathBuf, [u8; 32])> = BTreeMap::new();
    let mut run_ids = BTreeSet::new();
    let mut seen_dirs = BTreeSet::new();
    for d in dirs {
        if !seen_dirs.insert(d.canonicalize().unwrap_or_else(|_| d.clone())) {
            continue;
        }
        let listed: BTreeSet<&str> = all
            .iter()
            .filter(|(x, _, _)| x == d)
            .flat_map(|(_, _, m)| m.run_ids.iter().map(String::as_str))
            .collect();
        let mut found: BTreeMap<&str, BTreeSet<String>> = BTreeMap::new();
        for (table, tdir) in sub_dirs(d)? {
            if !tables::TABLES.contains(&table.as_str()) {
                return Err(AnalysisError::Input {
                    file: tdir.display().to_string(),
                    why: format!("is no table of an export ({})", tables::TABLES.join(", ")),
                });
            }
            for (part, pdir) in sub_dirs(&tdir)? {
                let Some(run_id) = part.strip_prefix("run_id=") else {
                    return Err(AnalysisError::Input {
                        file: pdir.display().to_string(),
                        why: "is not a run_id=<id> partition".into(),
                    });
                };
                let Some(run_id) = listed.get(run_id).copied() else {
                    return Err(AnalysisError::Input {
                        file: pdir.display().to_string(),
                        why: format!(
                            "run {run_id} is in no manifest of {}: not exported by its shards",
                            d.display()
                        ),
                    });
                };
                let file = pdir.join("part-0.parquet");
                let hash = check_partition(&file, &table, run_id)?;
                found.entry(run_id).or_default().insert(table.clone());
                let rel = PathBuf::from(&table).join(&part).join("part-0.parquet");
                if let Some((src, h)) = plan.get(&rel) {
                    if *h != hash {
                        return Err(AnalysisError::Input {
                            file: file.display().to_string(),
                            why: format!(
                                "differs from {} (the same partition from two shards that disagree)",
                                src.display()
                            ),
                        });
                    }
                    continue;
                }
                let dest = out.join(&rel);
                if dest.is_file() {
                    use sha2::Digest;
                    let b = fs::read(&dest).map_err(|e| AnalysisError::io(&dest, "reading", e))?;
                    let h: [u8; 32] = sha2::Sha256::digest(&b).into();
                    if h != hash {
                        return Err(AnalysisError::Input {
                            file: file.display().to_string(),
                            why: format!("differs from {}, already in --out", dest.display()),
                        });
                    }
                }
                plan.insert(rel, (file, hash));
            }
        }
        for id in &listed {
            let have = found.get(id);
            let lacking: Vec<&str> = tables::TABLES
                .iter()
                .copied()
                .filter(|t| !have.is_some_and(|h| h.contains(*t)))
                .collect();
            if !lacking.is_empty() {
                return Err(AnalysisError::Input {
                    file: d.display().to_string(),
                    why: format!(
                        "its manifest lists run {id} but the tables {} of it are missing",
                        lacking.join(", ")
                    ),
                });
            }
            run_ids.insert((*id).to_string());
        }
    }
    // An earlier merge's manifest would make a merge that stops half-way look complete:
    // it is written again last.
    let whole = out.join(
        ExportManifest {
            shard: Shard::default(),
            ..first.clone()
        }
        .file_name(),
    );
    if whole.is_file() {
        fs::remove_file(&whole).map_err(|e| AnalysisError::io(&whole, "removing", e))?;
    }
    let mut copied = 0;
    for (rel, (src, hash)) in &plan {
        let dest = out.join(rel);
        if dest.is_file() {
            continue;
        }
        use sha2::Digest;
        let bytes = fs::read(src).map_err(|e| AnalysisError::io(src, "reading", e))?;
        let h: [u8; 32] = sha2::Sha256::digest(&bytes).into();
        if h != *hash {
            return Err(AnalysisError::Input {
                file: src.display().to_string(),
                why: "changed while it was being merged".into(),
            });
        }
        schema::write_whole(&dest, &bytes)?;
        copied += 1;
    }
    let manifest = ExportManifest {
        shard: Shard::default(),
        run_ids: run_ids.into_iter().collect(),
        ..first
    };
    manifest.write(out)?;
    Ok(ExportMerge {
        manifest,
        copied,
        files: plan.len(),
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
