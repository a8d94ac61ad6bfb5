//! The run-level tables: SPEC §7 scores per set-point segment (`scores`) and one row per
//! run with its metadata and the scores of its longest segment (`runs`).

use super::columns::*;
use crate::error::{AnalysisError, Result};
use crate::load::LoadedRun;
use arrow::array::{Array, ArrayRef, BooleanArray, MapBuilder, StringBuilder};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use std::collections::HashMap;
use std::sync::Arc;

use DataType::{Boolean, Float64, Int64, Utf8};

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
    /// The simulated machine the run was recorded on (metadata `machine`), if simulated.
    pub machine: Option<String>,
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
            machine: runlog::machine_model(meta),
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
        ncol(
            "plant_name",
            Utf8,
            None,
            "the plant that models the machine (metadata `plant`, what replay runs)",
        ),
        ncol(
            "plant_td",
            Float64,
            Some("s"),
            "that plant's valve deadtime T_d",
        ),
        ncol(
            "machine",
            Utf8,
            None,
            "the simulated machine the run was recorded on (metadata `machine`: paper-swing, \
             swing-compressible); null for a real machine or one behind a bus",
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
        opt_strs(sums.iter().map(|s| s.machine.clone()).collect()),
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
