//! Campaigns (`excavlog replay campaign`): every controller variant against every log of a
//! set, closed loop on each log's plant (or a plant file), written as a Parquet dataset
//! Hive-partitioned by variant, with a summary per variant; sharded deterministically so
//! that batch engines (a Kubernetes Indexed Job, a Slurm job array, a CI matrix) can run
//! the shards, and merged back (`excavlog merge`) into what one process would have written.
//!
//! Layout: `DIR/variant=<slug>/part-<run_id>.parquet`, one file per log and variant, each
//! written whole. A rerun skips every log whose files are all there (resumable), and work
//! is one log at a time (bounded memory: one log's counterfactuals). Each row is one set-
//! point segment of one log under one variant, scored on the baseline's window as
//! `replay sim` scores variants, with the ratios to the baseline, the plant fidelity, the
//! variant's identity and the log's run id.
//!
//! A shard `K/N` (1-based `K`) takes the logs whose path, as given, hashes (FNV-1a, 64 bit)
//! to `K - 1` modulo `N`: the same partition on every machine, whatever the order of the
//! inputs.

use crate::{AnalysisError, LoadedRun};
use arrow::array::{ArrayRef, Float64Array, RecordBatch, StringArray, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use replay::counterfactual::{replay_sim, RunName};
use replay::variants::{build_all, Variant};
use replay::Recording;
use runlog::plant_file::PlantFile;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Which part of the inputs this process takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Shard {
    /// 0-based index.
    pub index: u64,
    /// Number of shards (at least 1).
    pub count: u64,
}

impl Default for Shard {
    fn default() -> Self {
        Self { index: 0, count: 1 }
    }
}

fn shard_err(why: String) -> AnalysisError {
    AnalysisError::Input {
        file: "--shard".into(),
        why,
    }
}

impl Shard {
    /// Parses `K/N` (1 ≤ K ≤ N ≤ 100000), or `auto` ([`Shard::from_env`]).
    pub fn parse(text: &str) -> Result<Self, AnalysisError> {
        if text.trim() == "auto" {
            return Self::from_env(&|k| std::env::var(k).ok());
        }
        let (k, n) = text
            .split_once('/')
            .ok_or_else(|| shard_err(format!("`{text}`: expected K/N (e.g. 2/3) or auto")))?;
        let num = |s: &str, what: &str| {
            s.trim()
                .parse::<u64>()
                .map_err(|e| shard_err(format!("`{text}`: {what} `{s}`: {e}")))
        };
        let (k, n) = (num(k, "K")?, num(n, "N")?);
        Self::new(k, n).map_err(|why| shard_err(format!("`{text}`: {why}")))
    }

    fn new(k: u64, n: u64) -> Result<Self, String> {
        if n == 0 || n > 100_000 {
            return Err(format!("N = {n}: between 1 and 100000 shards"));
        }
        if k == 0 || k > n {
            return Err(format!("K = {k}: between 1 and N = {n} (K counts from 1)"));
        }
        Ok(Self {
            index: k - 1,
            count: n,
        })
    }

    /// The shard from the batch engine's environment (`var` reads a variable): a
    /// Kubernetes Indexed Job (`JOB_COMPLETION_INDEX`, 0-based, with the completion count
    /// in `JOB_COMPLETIONS`, which the Job's template passes), a Slurm job array
    /// (`SLURM_ARRAY_TASK_ID` with `SLURM_ARRAY_TASK_MIN` and `SLURM_ARRAY_TASK_COUNT`),
    /// or `EXCAVLOG_SHARD=K/N` (a GitHub Actions matrix, anything else).
    pub fn from_env(var: &dyn Fn(&str) -> Option<String>) -> Result<Self, AnalysisError> {
        let num = |k: &str| -> Result<Option<u64>, AnalysisError> {
            var(k)
                .map(|v| {
                    v.trim()
                        .parse::<u64>()
                        .map_err(|e| shard_err(format!("auto: {k} = `{v}`: {e}")))
                })
                .transpose()
        };
        if let Some(i) = num("JOB_COMPLETION_INDEX")? {
            let n = num("JOB_COMPLETIONS")?.ok_or_else(|| {
                shard_err("auto: JOB_COMPLETION_INDEX is set but JOB_COMPLETIONS is not (pass the Job's completions to the pod)".into())
            })?;
            return Self::new(i + 1, n).map_err(|w| shard_err(format!("auto (Kubernetes): {w}")));
        }
        if let Some(i) = num("SLURM_ARRAY_TASK_ID")? {
            let n = num("SLURM_ARRAY_TASK_COUNT")?.ok_or_else(|| {
                shard_err(
                    "auto: SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not".into(),
                )
            })?;
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let k = i.checked_sub(min).ok_or_else(|| {
                shard_err(format!(
                    "auto: SLURM_ARRAY_TASK_ID {i} below SLURM_ARRAY_TASK_MIN {min}"
                ))
            })?;
            return Self::new(k + 1, n).map_err(|w| shard_err(format!("auto (Slurm): {w}")));
        }
        if let Some(s) = var("EXCAVLOG_SHARD") {
            return Self::parse(&s);
        }
        Err(shard_err(
            "auto: none of JOB_COMPLETION_INDEX, SLURM_ARRAY_TASK_ID or EXCAVLOG_SHARD is set"
                .into(),
        ))
    }

    /// Whether the input named `key` (its path as given) is this shard's.
    pub fn owns(&self, key: &str) -> bool {
        fnv1a(key.as_bytes()) % self.count == self.index
    }
}

/// FNV-1a, 64 bit: a stable hash (the same on every machine and version).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The logs of `inputs`: files as given, directories by their `*.mcap` files (sorted, not
/// recursive). Duplicates (the same path twice) are kept once.
pub fn expand_inputs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, AnalysisError> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| AnalysisError::io(p, "listing the logs", e))?
                .flatten()
                .map(|e| e.path())
                .filter(|q| q.extension().is_some_and(|x| x == "mcap") && q.is_file())
                .collect();
            v.sort();
            out.extend(v);
        } else {
            out.push(p.clone());
        }
    }
    let mut seen = std::collections::BTreeSet::new();
    out.retain(|p| seen.insert(p.clone()));
    Ok(out)
}

/// A partition value safe in a path and a Hive key: `[A-Za-z0-9._-]`, others `_`, with
/// the label's hash appended when it had to change (so two labels never collide).
pub fn slug(label: &str) -> String {
    let s: String = label
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '_'
            }
        })
        .take(80)
        .collect();
    if s == label {
        s
    } else {
        format!("{s}-{:08x}", fnv1a(label.as_bytes()) as u32)
    }
}

/// Settings of a campaign.
#[derive(Debug, Clone)]
pub struct CampaignOptions {
    /// The variants (the baseline, the controller that ran, is always run too).
    pub variants: Vec<Variant>,
    /// A plant file every log runs on, with its path (default: each log's own plant).
    pub plant: Option<(PathBuf, PlantFile)>,
    /// The output directory.
    pub out: PathBuf,
    /// This process's shard.
    pub shard: Shard,
}

/// What a campaign did.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignRun {
    /// Logs in the inputs.
    pub logs: usize,
    /// Logs in this shard.
    pub in_shard: usize,
    /// Logs of the shard already done (every variant's file there): skipped.
    pub skipped: usize,
    /// Logs run now.
    pub ran: usize,
    /// The summary of the whole output directory.
    pub summary: Vec<VariantSummary>,
}

/// The dataset's columns.
fn schema() -> Arc<Schema> {
    let f = |n: &str, t: DataType, null: bool| Field::new(n, t, null);
    let mut fields = vec![
        f("run_id", DataType::Utf8, false),
        f("file", DataType::Utf8, false),
        f("label", DataType::Utf8, false),
        f("controller", DataType::Utf8, false),
        f("params_hash", DataType::Utf8, false),
        f("baseline", DataType::Utf8, false),
        f("plant", DataType::Utf8, false),
        f("segment", DataType::UInt32, false),
        f("p_d", DataType::Float64, false),
    ];
    for k in SCORE_KEYS {
        fields.push(f(k, DataType::Float64, true));
    }
    for k in RATIO_KEYS {
        fields.push(f(&format!("{k}_ratio"), DataType::Float64, true));
    }
    fields.push(f("fidelity_pos_rms", DataType::Float64, false));
    fields.push(f("fidelity_vel_rms", DataType::Float64, false));
    Arc::new(Schema::new(fields))
}

/// The SPEC §7 scores written (on the baseline's window for the variants).
const SCORE_KEYS: [&str; 8] = [
    "t_reach",
    "t_sliding",
    "sigma_rms",
    "sigma_max",
    "final_error",
    "settle_time",
    "overshoot",
    "u_tv",
];
/// The scores with a ratio to the baseline.
const RATIO_KEYS: [&str; 3] = ["sigma_rms", "sigma_max", "u_tv"];

fn score(s: &scores::SegmentScores, key: &str) -> Option<f64> {
    s.fields()
        .into_iter()
        .find(|(k, _)| *k == key)
        .and_then(|(_, v)| v)
        .filter(|x| x.is_finite())
}

/// The part file of `run_id` under `variant`.
fn part_path(out: &Path, variant_slug: &str, run_id: &str) -> PathBuf {
    out.join(format!("variant={variant_slug}"))
        .join(format!("part-{run_id}.parquet"))
}

/// Runs the campaign over `logs` (expanded inputs); `progress` is called after each log
/// with (done, total).
pub fn run_campaign(
    logs: &[PathBuf],
    opts: &CampaignOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<CampaignRun, AnalysisError> {
    // The directory exists even for a shard with no logs, so that a merge finds it.
    std::fs::create_dir_all(&opts.out)
        .map_err(|e| AnalysisError::io(&opts.out, "creating the output directory", e))?;
    let mine: Vec<&PathBuf> = logs
        .iter()
        .filter(|p| opts.shard.owns(&p.to_string_lossy()))
        .collect();
    let mut labels = vec!["baseline".to_string()];
    labels.extend(opts.variants.iter().map(|v| v.label.clone()));
    let slugs: Vec<String> = labels.iter().map(|l| slug(l)).collect();
    let mut seen = BTreeMap::new();
    for (l, s) in labels.iter().zip(&slugs) {
        if let Some(other) = seen.insert(s.clone(), l.clone()) {
            return Err(AnalysisError::Input {
                file: "--controller".into(),
                why: format!("variants `{other}` and `{l}` have the same label"),
            });
        }
    }
    let (mut skipped, mut ran) = (0, 0);
    for (i, path) in mine.iter().enumerate() {
        let run = LoadedRun::open_identified(path)?;
        let done = slugs
            .iter()
            .all(|s| part_path(&opts.out, s, &run.run_id).is_file());
        if done {
            skipped += 1;
        } else {
            run_one(&run, opts, &labels, &slugs)?;
            ran += 1;
        }
        progress(i + 1, mine.len());
    }
    Ok(CampaignRun {
        logs: logs.len(),
        in_shard: mine.len(),
        skipped,
        ran,
        summary: summarize(&opts.out)?,
    })
}

/// One log under every variant: one part file per variant.
fn run_one(
    run: &LoadedRun,
    opts: &CampaignOptions,
    labels: &[String],
    slugs: &[String],
) -> Result<(), AnalysisError> {
    let bad = |e: replay::ReplayError| AnalysisError::Input {
        file: run.file(),
        why: format!("{e:#}"),
    };
    let mut rec = Recording::from_log(&run.log).map_err(bad)?;
    if let Some((p, f)) = &opts.plant {
        rec.use_plant_file(p, f);
    }
    let built = build_all(&opts.variants, &rec.base_params).map_err(bad)?;
    let report = replay_sim(&rec, &built, None).map_err(bad)?;
    let base = report.baseline().cloned();
    let base_segs = base
        .as_ref()
        .map(|b| b.segments.clone())
        .unwrap_or_default();
    let base_label = base
        .as_ref()
        .map(|b| b.identity.label())
        .unwrap_or_default();
    for (label, s) in labels.iter().zip(slugs) {
        // The baseline on its own window; each variant on the baseline's.
        let row = report.rows.iter().find(|r| match (&r.run, label.as_str()) {
            (RunName::Baseline, "baseline") => true,
            (RunName::Variant { label: l, .. }, _) => {
                l == label && r.window == replay::counterfactual::Window::Baseline
            }
            _ => false,
        });
        let Some(row) = row else {
            return Err(AnalysisError::Input {
                file: run.file(),
                why: format!("the replay gave no run for variant `{label}`"),
            });
        };
        let segs: Vec<&scores::SegmentScores> = row.segments.iter().filter(|x| !x.hold).collect();
        let n = segs.len();
        let text = |v: &str| -> ArrayRef { Arc::new(StringArray::from(vec![v; n])) };
        let mut cols: Vec<ArrayRef> = vec![
            text(&run.run_id),
            text(&run.file()),
            text(label),
            text(&row.identity.label()),
            text(&row.identity.params_hash),
            text(&base_label),
            text(&report.plant),
            Arc::new(UInt32Array::from(
                segs.iter().map(|x| x.segment as u32).collect::<Vec<_>>(),
            )),
            Arc::new(Float64Array::from(
                segs.iter().map(|x| x.p_d).collect::<Vec<_>>(),
            )),
        ];
        for k in SCORE_KEYS {
            cols.push(Arc::new(Float64Array::from(
                segs.iter().map(|x| score(x, k)).collect::<Vec<_>>(),
            )));
        }
        for k in RATIO_KEYS {
            cols.push(Arc::new(Float64Array::from(
                segs.iter()
                    .map(|x| {
                        let b = base_segs.iter().find(|b| b.segment == x.segment)?;
                        replay::window::ratio(score(x, k), score(b, k))
                    })
                    .collect::<Vec<_>>(),
            )));
        }
        cols.push(Arc::new(Float64Array::from(vec![
            report.fidelity.pos_rms;
            n
        ])));
        cols.push(Arc::new(Float64Array::from(vec![
            report.fidelity.vel_rms;
            n
        ])));
        let batch =
            RecordBatch::try_new(schema(), cols).map_err(|source| AnalysisError::Arrow {
                table: "campaign".to_string(),
                source,
            })?;
        let path = part_path(&opts.out, s, &run.run_id);
        let mut bytes = Vec::new();
        {
            let mut w = parquet::arrow::ArrowWriter::try_new(&mut bytes, batch.schema(), None)
                .map_err(|source| AnalysisError::Parquet {
                    path: path.clone(),
                    source,
                })?;
            w.write(&batch)
                .and_then(|()| w.close().map(|_| ()))
                .map_err(|source| AnalysisError::Parquet {
                    path: path.clone(),
                    source,
                })?;
        }
        schema::write_whole(&path, &bytes)?;
    }
    Ok(())
}

/// One variant's line of the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VariantSummary {
    /// The partition value (`variant=<slug>`).
    pub variant: String,
    /// Its label.
    pub label: String,
    /// Logs it ran on.
    pub runs: usize,
    /// Set-point segments scored.
    pub segments: usize,
    /// Segments in which it never reached the band.
    pub missing_band: usize,
    /// Median `sigma_rms` ratio to the baseline (on the baseline's window).
    pub median_sigma_rms_ratio: Option<f64>,
    /// Largest `sigma_rms` ratio.
    pub worst_sigma_rms_ratio: Option<f64>,
    /// Segments worse than the baseline: `sigma_rms` more than [`REGRESSION`] above it, or
    /// the band missed where the baseline reached it.
    pub regressions: usize,
}

/// The relative `sigma_rms` increase that counts as a regression in the summary.
pub const REGRESSION: f64 = 0.05;

/// The summary of the dataset in `dir` (every `variant=*/part-*.parquet`), by variant.
pub fn summarize(dir: &Path) -> Result<Vec<VariantSummary>, AnalysisError> {
    use arrow::array::Array;
    let mut out = Vec::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    let mut parts: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| AnalysisError::io(dir, "listing the dataset", e))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("variant="))
        })
        .collect();
    parts.sort();
    for vdir in parts {
        let variant = vdir
            .file_name()
            .map(|n| {
                n.to_string_lossy()
                    .trim_start_matches("variant=")
                    .to_string()
            })
            .unwrap_or_default();
        let mut files: Vec<PathBuf> = std::fs::read_dir(&vdir)
            .map_err(|e| AnalysisError::io(&vdir, "listing the dataset", e))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
            .collect();
        files.sort();
        let mut s = VariantSummary {
            variant,
            label: String::new(),
            runs: 0,
            segments: 0,
            missing_band: 0,
            median_sigma_rms_ratio: None,
            worst_sigma_rms_ratio: None,
            regressions: 0,
        };
        let mut ratios = Vec::new();
        for f in &files {
            let file = std::fs::File::open(f).map_err(|e| AnalysisError::io(f, "opening", e))?;
            let perr = |source| AnalysisError::Parquet {
                path: f.clone(),
                source,
            };
            let reader =
                parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
                    .and_then(|b| b.build())
                    .map_err(perr)?;
            s.runs += 1;
            for batch in reader {
                let batch = batch.map_err(|source| AnalysisError::Arrow {
                    table: "campaign".to_string(),
                    source,
                })?;
                let col = |name: &str| -> Result<Float64Array, AnalysisError> {
                    batch
                        .column_by_name(name)
                        .and_then(|c| c.as_any().downcast_ref::<Float64Array>().cloned())
                        .ok_or_else(|| AnalysisError::Input {
                            file: f.display().to_string(),
                            why: format!("no Float64 column `{name}`: not a campaign part"),
                        })
                };
                if let Some(l) = batch
                    .column_by_name("label")
                    .and_then(|c| c.as_any().downcast_ref::<StringArray>().cloned())
                    .filter(|l| !l.is_empty())
                {
                    s.label = l.value(0).to_string();
                }
                let reach = col("t_reach")?;
                let ratio = col("sigma_rms_ratio")?;
                for i in 0..batch.num_rows() {
                    s.segments += 1;
                    let missed = reach.is_null(i);
                    if missed {
                        s.missing_band += 1;
                    }
                    if ratio.is_valid(i) {
                        let r = ratio.value(i);
                        ratios.push(r);
                        if r > 1.0 + REGRESSION {
                            s.regressions += 1;
                        }
                    } else if missed {
                        // The band missed: a regression unless the baseline missed it too
                        // (then the ratio is undefined for both and it is not counted).
                        s.regressions += usize::from(s.variant != "baseline");
                    }
                }
            }
        }
        ratios.sort_by(f64::total_cmp);
        s.median_sigma_rms_ratio = (!ratios.is_empty()).then(|| {
            let n = ratios.len();
            if n % 2 == 1 {
                ratios[n / 2]
            } else {
                0.5 * (ratios[n / 2 - 1] + ratios[n / 2])
            }
        });
        s.worst_sigma_rms_ratio = ratios.last().copied();
        out.push(s);
    }
    Ok(out)
}

/// Merges campaign output directories (shards) into `out`: every part file copied (a
/// part in two inputs must be byte for byte the same, else an error naming both), then
/// summarised. The result equals the unsharded campaign's.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<Vec<VariantSummary>, AnalysisError> {
    for d in dirs {
        if !d.is_dir() {
            return Err(AnalysisError::Input {
                file: d.display().to_string(),
                why: "not a campaign output directory".into(),
            });
        }
        let vdirs = std::fs::read_dir(d)
            .map_err(|e| AnalysisError::io(d, "listing the shard", e))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.is_dir()
                    && p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with("variant="))
            });
        for vdir in vdirs {
            let name = vdir
                .file_name()
                .map(|n| n.to_os_string())
                .unwrap_or_default();
            for part in std::fs::read_dir(&vdir)
                .map_err(|e| AnalysisError::io(&vdir, "listing the shard", e))?
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
            {
                let bytes =
                    std::fs::read(&part).map_err(|e| AnalysisError::io(&part, "reading", e))?;
                let dest = out.join(&name).join(part.file_name().unwrap_or_default());
                if dest.exists() {
                    let have =
                        std::fs::read(&dest).map_err(|e| AnalysisError::io(&dest, "reading", e))?;
                    if have != bytes {
                        return Err(AnalysisError::Input {
                            file: part.display().to_string(),
                            why: format!(
                                "differs from {} (the same log and variant from two runs that disagree)",
                                dest.display()
                            ),
                        });
                    }
                    continue;
                }
                schema::write_whole(&dest, &bytes)?;
            }
        }
    }
    summarize(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_inputs() {
        let keys: Vec<String> = (0..500).map(|i| format!("logs/trial-{i}.mcap")).collect();
        for n in [1, 2, 3, 7] {
            let mut owners = vec![0; keys.len()];
            for k in 1..=n {
                let s = Shard::parse(&format!("{k}/{n}")).unwrap();
                for (i, key) in keys.iter().enumerate() {
                    owners[i] += usize::from(s.owns(key));
                }
            }
            assert!(owners.iter().all(|&o| o == 1), "{n} shards");
        }
        for bad in ["0/3", "4/3", "1/0", "x/2", "3", "", "1/100001"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn shard_from_the_engines_environment() {
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            move |k: &str| {
                pairs
                    .iter()
                    .find(|(a, _)| *a == k)
                    .map(|(_, v)| v.to_string())
            }
        };
        let k8s = env(&[("JOB_COMPLETION_INDEX", "2"), ("JOB_COMPLETIONS", "3")]);
        assert_eq!(Shard::from_env(&k8s).unwrap(), Shard { index: 2, count: 3 });
        let slurm = env(&[
            ("SLURM_ARRAY_TASK_ID", "5"),
            ("SLURM_ARRAY_TASK_MIN", "4"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]);
        assert_eq!(
            Shard::from_env(&slurm).unwrap(),
            Shard { index: 1, count: 3 }
        );
        let gh = env(&[("EXCAVLOG_SHARD", "3/3")]);
        assert_eq!(Shard::from_env(&gh).unwrap(), Shard { index: 2, count: 3 });
        assert!(Shard::from_env(&env(&[("JOB_COMPLETION_INDEX", "0")])).is_err());
        assert!(Shard::from_env(&env(&[
            ("JOB_COMPLETION_INDEX", "3"),
            ("JOB_COMPLETIONS", "3")
        ]))
        .is_err());
        assert!(Shard::from_env(&env(&[])).is_err());
    }

    #[test]
    fn slugs_are_safe_and_distinct() {
        assert_eq!(slug("baseline"), "baseline");
        let a = slug("smc@1,td_hat=0.4");
        let b = slug("smc@1,td_hat_0.4");
        assert!(
            a.chars()
                .all(|c| c.is_ascii_alphanumeric() || "._-".contains(c)),
            "{a}"
        );
        assert_ne!(a, b);
    }
}
