//! `excavlog replay ci DIR`: the regression gate on the golden logs.
//!
//! For every log of `DIR/manifest.toml` ([`Manifest`]) it runs
//!
//! 1. the **open-loop check** with the controller that ran (bit-exact unless the entry sets
//!    `open_loop_tol`): a divergence means a compiled-in version changed behaviour, which a
//!    new version number should have announced; it cannot be blessed away;
//! 2. the **recorded scores** (SPEC §7 of the log as recorded) against the expectations;
//! 3. the **closed-loop scores** of the baseline on the built-in plant against the
//!    expectations, and the **plant fidelity**;
//! 4. optionally, **candidate** controllers (`--controller`), scored on the baseline's
//!    window, against the baseline's expectations: a candidate fails where it is worse.
//!
//! A score *regresses* when it is worse (all SPEC §7 scores are lower-is-better) than
//! expected by more than `max(abs, rel*|expected|)`; a better score passes with a note
//! (bless to record it). A score that was defined and is no longer (the run stops
//! reaching the band) regresses; a changed set-point or segment count fails.
//!
//! The gate fails closed: every number of the manifest is checked when it is read
//! (finite, tolerances non-negative, each named on error), every score key of an
//! expectation must be present (`"undefined"` for a score the run does not define), and
//! a gate with no log is an error. Hold segments (the controller not in charge) are
//! expected as holds and carry no scores.
//!
//! `--bless` rewrites the expectations from what the logs give now and prints every
//! change; logs in `DIR` missing from the manifest are added. It refuses (exit 2, naming
//! them) while any log has an error or an open-loop divergence, and writes regressions
//! only with `--accept-regressions` (they are printed as regressions either way).
//! Outputs: a summary table, JUnit XML and a markdown report, each written whole (via a
//! temporary file). Exit: 0 all pass, 1 a divergence or regression, 2 an error
//! (unreadable log, manifest, refused bless).

use crate::check::{self, CheckReport};
use crate::closed::{self, Fidelity, PlantSetup};
use crate::counterfactual::baseline_controller;
use crate::error::{ReplayError, Result};
use crate::recording::Recording;
use crate::variants::Variant;
use crate::window::{Columns, WindowScores};
use rayon::prelude::*;
use scores::SegmentScores;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Name of the manifest in a golden-log directory.
pub const MANIFEST: &str = "manifest.toml";

/// A tolerance: a difference is allowed up to `max(abs, rel*|expected|)`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tol {
    /// Relative part.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rel: Option<f64>,
    /// Absolute part (in the score's unit).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub abs: Option<f64>,
}

/// Tolerances: a default and per-key overrides (`t_reach`, `sigma_rms`, ...,
/// `fidelity_pos_rms`, `fidelity_vel_rms`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    /// Relative part for every key without its own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rel: Option<f64>,
    /// Absolute part for every key without its own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub abs: Option<f64>,
    /// Per-key tolerances.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub keys: BTreeMap<String, Tol>,
}

/// Built-in tolerance of a key when the manifest says nothing: 1 % relative with small
/// absolute floors; times to within 2 ticks; sign changes to within 2.
pub fn builtin_tol(key: &str) -> (f64, f64) {
    match key {
        "p_d" => (0.0, 1e-12),
        "t_reach" | "t_sliding" | "settle_time" => (0.0, 0.02),
        "u_sign_changes" => (0.1, 2.0),
        "penetration" | "overshoot" => (0.01, 1e-4),
        "fidelity_pos_rms" => (0.05, 1e-6),
        "fidelity_vel_rms" => (0.05, 1e-5),
        _ => (0.01, 1e-9),
    }
}

/// Keys a tolerance may name: the SPEC §7 scores and the two fidelity figures.
pub fn tolerance_keys() -> Vec<&'static str> {
    let mut k = SegmentScores::keys().to_vec();
    k.extend(["fidelity_pos_rms", "fidelity_vel_rms"]);
    k
}

/// The expected fidelity of a log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpectedFidelity {
    /// Position RMS [rad].
    pub pos_rms: f64,
    /// Velocity RMS [rad/s].
    pub vel_rms: f64,
}

/// One golden log and what it is expected to give.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Entry {
    /// File name, relative to the manifest's directory.
    pub file: String,
    /// What the trial is and why it is in the set.
    #[serde(default)]
    pub description: String,
    /// Tolerance of the open-loop check (0: bit-exact).
    #[serde(default)]
    pub open_loop_tol: f64,
    /// Tolerances for this log (override the manifest's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<Tolerances>,
    /// Expected plant fidelity.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fidelity: Option<ExpectedFidelity>,
    /// Expected scores of the run as recorded, per segment.
    #[serde(serialize_with = "ser_segments")]
    pub recorded: Vec<SegmentScores>,
    /// Expected scores of the baseline on the built-in plant, per segment.
    #[serde(serialize_with = "ser_segments")]
    pub closed_loop: Vec<SegmentScores>,
}

/// How the manifest writes a score the run does not define (TOML has no null).
pub const UNDEFINED: &str = "undefined";

/// One expected segment as a TOML table: `segment`, `p_d`, `hold = true` for a hold
/// (no scores), else every score key, `"undefined"` where the run does not define it.
struct SegTable<'a>(&'a SegmentScores);

impl Serialize for SegTable<'_> {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let s = self.0;
        let mut m = ser.serialize_map(None)?;
        m.serialize_entry("segment", &(s.segment as u64))?;
        m.serialize_entry("p_d", &s.p_d)?;
        if s.hold {
            m.serialize_entry("hold", &true)?;
            return m.end();
        }
        for (k, v) in s.fields() {
            match (k, v) {
                ("p_d", _) => {}
                ("u_sign_changes", _) => m.serialize_entry(k, &s.u_sign_changes)?,
                (_, Some(x)) => m.serialize_entry(k, &x)?,
                (_, None) => m.serialize_entry(k, UNDEFINED)?,
            }
        }
        m.end()
    }
}

fn ser_segments<S: serde::Serializer>(
    segs: &[SegmentScores],
    ser: S,
) -> std::result::Result<S::Ok, S::Error> {
    ser.collect_seq(segs.iter().map(SegTable))
}

/// Largest relative tolerance a manifest may give (`rel`): 10 = 1000 %.
pub const MAX_REL_TOL: f64 = 10.0;
/// Largest absolute tolerance a manifest may give (`abs`, in the score's unit).
pub const MAX_ABS_TOL: f64 = 1e3;
/// Largest `open_loop_tol` a manifest may give (relative, with an absolute floor of the
/// same size: see [`check::differs`]).
pub const MAX_OPEN_LOOP_TOL: f64 = 1e-3;

/// Checks a manifest number: finite, and non-negative when `nonneg`.
fn check_num(what: &str, x: f64, nonneg: bool) -> std::result::Result<(), String> {
    if !x.is_finite() {
        return Err(format!("{what} = {x} is not a finite number"));
    }
    if nonneg && x < 0.0 {
        return Err(format!("{what} = {x} is negative"));
    }
    Ok(())
}

/// Checks a tolerance: finite, non-negative and at most `max`.
fn check_tol(what: &str, x: f64, max: f64) -> std::result::Result<(), String> {
    check_num(what, x, true)?;
    if x > max {
        return Err(format!(
            "{what} = {} is above the largest tolerance allowed, {}",
            crate::variants::short_num(x),
            crate::variants::short_num(max)
        ));
    }
    Ok(())
}

fn tol_max(k: &str) -> f64 {
    if k == "rel" {
        MAX_REL_TOL
    } else {
        MAX_ABS_TOL
    }
}

fn check_tolerances(what: &str, t: &Tolerances) -> std::result::Result<(), String> {
    for (k, x) in [("rel", t.rel), ("abs", t.abs)] {
        if let Some(x) = x {
            check_tol(&format!("{what} {k}"), x, tol_max(k))?;
        }
    }
    let known = tolerance_keys();
    for (key, kt) in &t.keys {
        if !known.contains(&key.as_str()) {
            return Err(format!(
                "{what}: [keys.{key}] is not a score (known: {})",
                known.join(", ")
            ));
        }
        for (k, x) in [("rel", kt.rel), ("abs", kt.abs)] {
            if let Some(x) = x {
                check_tol(&format!("{what} keys.{key}.{k}"), x, tol_max(k))?;
            }
        }
    }
    Ok(())
}

/// Reads one expected segment (see [`SegTable`]); `what` names it in errors.
fn parse_segment(
    what: &str,
    index: usize,
    t: &toml::Table,
) -> std::result::Result<SegmentScores, String> {
    let num = |key: &str| -> std::result::Result<Option<f64>, String> {
        match t.get(key) {
            None => Err(format!(
                "{what}: key `{key}` is missing (write `{key} = \"{UNDEFINED}\"` for a score \
                 the run does not define)"
            )),
            Some(toml::Value::Float(x)) => {
                check_num(&format!("{what} {key}"), *x, false)?;
                Ok(Some(*x))
            }
            Some(toml::Value::Integer(i)) => Ok(Some(*i as f64)),
            Some(toml::Value::String(s)) if s == UNDEFINED => Ok(None),
            Some(v) => Err(format!(
                "{what} {key} = {v}: expected a number or \"{UNDEFINED}\""
            )),
        }
    };
    let defined = |key: &str| -> std::result::Result<f64, String> {
        num(key)?.ok_or_else(|| format!("{what} {key}: this score is always defined"))
    };
    let segment = match t.get("segment") {
        Some(toml::Value::Integer(i)) if *i == index as i64 => index,
        Some(v) => {
            return Err(format!(
                "{what}: segment = {v}, expected {index} (segments in order from 0)"
            ))
        }
        None => return Err(format!("{what}: key `segment` is missing")),
    };
    let hold = match t.get("hold") {
        None => false,
        Some(toml::Value::Boolean(b)) => *b,
        Some(v) => return Err(format!("{what} hold = {v}: expected true or false")),
    };
    let p_d = defined("p_d")?;
    let mut sc = SegmentScores::hold(segment, p_d);
    sc.hold = hold;
    let keys = SegmentScores::keys();
    for k in t.keys() {
        let allowed = matches!(k.as_str(), "segment" | "hold" | "p_d")
            || (!hold && keys.contains(&k.as_str()));
        if !allowed {
            return Err(if hold {
                format!("{what}: a hold has no scores, but `{k}` is given")
            } else {
                format!("{what}: unknown key `{k}`")
            });
        }
    }
    if hold {
        return Ok(sc);
    }
    sc.t_reach = num("t_reach")?;
    sc.t_sliding = num("t_sliding")?;
    sc.sigma_rms = num("sigma_rms")?;
    sc.sigma_max = num("sigma_max")?;
    sc.penetration = num("penetration")?;
    sc.final_error = defined("final_error")?;
    sc.settle_time = num("settle_time")?;
    sc.overshoot = defined("overshoot")?;
    sc.u_tv = defined("u_tv")?;
    sc.u_sign_changes = match t.get("u_sign_changes") {
        Some(toml::Value::Integer(i)) if *i >= 0 => *i as u64,
        Some(v) => {
            return Err(format!(
                "{what} u_sign_changes = {v}: expected a count (an integer >= 0)"
            ))
        }
        None => return Err(format!("{what}: key `u_sign_changes` is missing")),
    };
    sc.pred_rmse = num("pred_rmse")?;
    check_defined(what, &sc)?;
    Ok(sc)
}

/// The scores measured from the first tick in the band (`scores::score`): defined exactly
/// when `t_reach` is. None of them is better or worse for being defined: an expectation of
/// `"undefined"` that is now defined is not an improvement.
pub const REACH_DEPENDENT: [&str; 3] = ["sigma_rms", "sigma_max", "penetration"];

/// Scores whose being defined says nothing good or bad by itself ([`REACH_DEPENDENT`],
/// `t_sliding`, defined only for a run that reaches, and `pred_rmse`, defined when the
/// predictor's horizon fits in the segment): "undefined -> defined" is not an improvement.
pub const UNORDERED_WHEN_UNDEFINED: [&str; 5] = [
    "sigma_rms",
    "sigma_max",
    "penetration",
    "t_sliding",
    "pred_rmse",
];

/// Refuses an expected segment no run can give (mirrors `scores::score`): the
/// [`REACH_DEPENDENT`] scores defined exactly when `t_reach` is; `t_sliding` only when
/// `t_reach` is, and not before it; `t_sliding` undefined (the last tick outside the
/// band) only with `sigma_max > 0.01`; `settle_time` undefined exactly when `final_error`
/// is outside the 0.5° settling band.
fn check_defined(what: &str, sc: &SegmentScores) -> std::result::Result<(), String> {
    let f = |v: Option<f64>| v.map_or(format!("\"{UNDEFINED}\""), |x| x.to_string());
    let reach = sc.t_reach.is_some();
    for (key, v) in [
        ("sigma_rms", sc.sigma_rms),
        ("sigma_max", sc.sigma_max),
        ("penetration", sc.penetration),
    ] {
        if v.is_some() != reach {
            return Err(format!(
                "{what} {key} = {} with t_reach = {}: {key} is defined exactly when t_reach \
                 is (it is measured from the first tick in the band), so no run gives this",
                f(v),
                f(sc.t_reach)
            ));
        }
    }
    match (sc.t_reach, sc.t_sliding) {
        (None, Some(ts)) => {
            return Err(format!(
                "{what} t_sliding = {ts} with t_reach = \"{UNDEFINED}\": a run that never \
                 reaches the band never slides, so no run gives this"
            ))
        }
        (Some(tr), Some(ts)) if ts < tr => {
            return Err(format!(
                "{what} t_sliding = {ts} is before t_reach = {tr}: no run gives this"
            ))
        }
        (Some(_), None) if sc.sigma_max.is_some_and(|m| m <= scores::REACH_BAND) => {
            return Err(format!(
                "{what} t_sliding = \"{UNDEFINED}\" (the last tick outside the band) with \
                 sigma_max = {} <= {}: no run gives this",
                f(sc.sigma_max),
                scores::REACH_BAND
            ))
        }
        _ => {}
    }
    let unsettled = sc.final_error > scores::SETTLE_BAND;
    if sc.settle_time.is_none() != unsettled {
        return Err(format!(
            "{what} settle_time = {} with final_error = {}: settle_time is undefined exactly \
             when the final error is outside the settling band ({} rad), so no run gives this",
            f(sc.settle_time),
            sc.final_error,
            scores::SETTLE_BAND
        ));
    }
    Ok(())
}

/// A manifest as written, before its numbers are checked.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawManifest {
    version: u32,
    #[serde(default)]
    tolerance: Tolerances,
    #[serde(default, rename = "log")]
    logs: Vec<RawEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEntry {
    file: String,
    #[serde(default)]
    description: String,
    #[serde(default)]
    open_loop_tol: f64,
    tolerance: Option<Tolerances>,
    fidelity: Option<ExpectedFidelity>,
    #[serde(default)]
    recorded: Vec<toml::Table>,
    #[serde(default)]
    closed_loop: Vec<toml::Table>,
}

impl RawEntry {
    fn check(self) -> std::result::Result<Entry, String> {
        let name = format!("log `{}`", self.file);
        check_tol(
            &format!("{name}: open_loop_tol"),
            self.open_loop_tol,
            MAX_OPEN_LOOP_TOL,
        )?;
        if let Some(t) = &self.tolerance {
            check_tolerances(&format!("{name}: [log.tolerance]"), t)?;
        }
        if let Some(f) = &self.fidelity {
            check_num(&format!("{name}: fidelity pos_rms"), f.pos_rms, true)?;
            check_num(&format!("{name}: fidelity vel_rms"), f.vel_rms, true)?;
        }
        let segs = |what: &str, v: &[toml::Table]| {
            v.iter()
                .enumerate()
                .map(|(i, t)| parse_segment(&format!("{name}: {what} segment {i}"), i, t))
                .collect::<std::result::Result<Vec<_>, String>>()
        };
        Ok(Entry {
            recorded: segs("recorded", &self.recorded)?,
            closed_loop: segs("closed_loop", &self.closed_loop)?,
            file: self.file,
            description: self.description,
            open_loop_tol: self.open_loop_tol,
            tolerance: self.tolerance,
            fidelity: self.fidelity,
        })
    }
}

impl Entry {
    fn new(file: &str, description: String) -> Self {
        Self {
            file: file.to_string(),
            description,
            open_loop_tol: 0.0,
            tolerance: None,
            fidelity: None,
            recorded: Vec::new(),
            closed_loop: Vec::new(),
        }
    }
}

/// The manifest format this build reads and writes. Version 1 left an undefined score
/// implicit (an absent key), so a deleted key passed; version 2 spells it out.
pub const MANIFEST_VERSION: u32 = 2;

/// `logs/manifest.toml`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Manifest {
    /// Format version of the manifest ([`MANIFEST_VERSION`]).
    pub version: u32,
    /// Default tolerances.
    #[serde(default)]
    pub tolerance: Tolerances,
    /// The golden logs.
    #[serde(default, rename = "log")]
    pub logs: Vec<Entry>,
}

impl Default for Manifest {
    fn default() -> Self {
        Self {
            version: MANIFEST_VERSION,
            tolerance: Tolerances::default(),
            logs: Vec::new(),
        }
    }
}

/// The comment written at the top of a blessed manifest.
const MANIFEST_HEADER: &str = "\
# Golden logs of `excavlog replay ci` and what they are expected to give (SPEC §7 scores
# per set-point segment: of the run as recorded, and of the controller that ran replayed
# closed loop on the built-in plant; plus the plant's fidelity).
#
# Regenerate logs and expectations with logs/make_golden.sh. Update expectations only on
# purpose: `excavlog replay ci logs/ --bless` rewrites them and prints what changed.
# A score regresses when it is worse than expected by more than max(abs, rel*|expected|);
# [tolerance] is the default, [tolerance.keys.KEY] per key, [log.tolerance] per log.
# Every score key is required: \"undefined\" where the run does not define the score (it
# never reaches the sliding band, never settles...). A hold segment (the controller not in
# charge: not engaged, or overridden, on every tick) has `hold = true` and no scores.
";

impl Manifest {
    /// Parses a manifest; `name` is used in errors.
    pub fn parse(text: &str, name: &str) -> Result<Self> {
        // The version first, so that an old manifest gets a clear message.
        let version = match toml::from_str::<toml::Table>(text)
            .map_err(|e| ReplayError::input(name, e.to_string()))?
            .get("version")
        {
            None => None,
            Some(toml::Value::Integer(v)) => Some(*v),
            Some(v) => {
                return Err(ReplayError::input(
                    name,
                    format!(
                        "version = {v}: the version must be an integer (this build reads \
                         version = {MANIFEST_VERSION})"
                    ),
                ))
            }
        };
        if version != Some(i64::from(MANIFEST_VERSION)) {
            let v = version.map_or("missing".to_string(), |v| v.to_string());
            return Err(ReplayError::input(
                name,
                format!(
                    "manifest version {v} is not {MANIFEST_VERSION} (this build reads \
                     {MANIFEST_VERSION}: every score key spelled out, \"{UNDEFINED}\" \
                     where undefined)"
                ),
            ));
        }
        let raw: RawManifest =
            toml::from_str(text).map_err(|e| ReplayError::input(name, e.to_string()))?;
        check_tolerances("[tolerance]", &raw.tolerance).map_err(|e| ReplayError::input(name, e))?;
        let m = Manifest {
            version: raw.version,
            tolerance: raw.tolerance,
            logs: raw
                .logs
                .into_iter()
                .map(RawEntry::check)
                .collect::<std::result::Result<_, _>>()
                .map_err(|e| ReplayError::input(name, e))?,
        };
        let mut seen = std::collections::BTreeSet::new();
        for e in &m.logs {
            if !seen.insert(e.file.as_str()) {
                return Err(ReplayError::input(
                    name,
                    format!("log `{}` is listed twice", e.file),
                ));
            }
            if e.file.contains('/') || e.file.contains('\\') {
                return Err(ReplayError::input(
                    name,
                    format!(
                        "log `{}`: give a file name in the manifest's directory",
                        e.file
                    ),
                ));
            }
        }
        Ok(m)
    }

    /// Reads `path`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ReplayError::io(path, "reading the manifest", e))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The manifest as TOML, with its header comment.
    pub fn to_toml(&self) -> Result<String> {
        let body = toml::to_string(self)
            .map_err(|e| ReplayError::input("manifest", format!("cannot serialise: {e}")))?;
        Ok(format!("{MANIFEST_HEADER}\n{body}"))
    }

    /// The tolerance of `key` for `entry`: the entry's key, the entry's default, the
    /// manifest's key, the manifest's default, then [`builtin_tol`].
    pub fn tol(&self, entry: &Entry, key: &str) -> (f64, f64) {
        let (mut rel, mut abs) = builtin_tol(key);
        let layers = [Some(&self.tolerance), entry.tolerance.as_ref()];
        for t in layers.into_iter().flatten() {
            if let Some(r) = t.rel {
                rel = r;
            }
            if let Some(a) = t.abs {
                abs = a;
            }
            if let Some(k) = t.keys.get(key) {
                if let Some(r) = k.rel {
                    rel = r;
                }
                if let Some(a) = k.abs {
                    abs = a;
                }
            }
        }
        // p_d is the schedule, not a score: only an explicit per-key tolerance loosens it.
        if key == "p_d" {
            let explicit = layers
                .into_iter()
                .flatten()
                .filter_map(|t| t.keys.get("p_d"))
                .next_back();
            return explicit.map_or(builtin_tol("p_d"), |k| {
                (k.rel.unwrap_or(0.0), k.abs.unwrap_or(1e-12))
            });
        }
        (rel, abs)
    }
}

/// Writes `bytes` to `path` whole: into a temporary file beside it, then renamed, so a
/// reader never sees a half-written report.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| ReplayError::io(dir, "creating the output directory", e))?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(|e| ReplayError::io(&tmp, "writing", e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        ReplayError::io(path, "renaming the finished file into place", e)
    })
}

/// Verdict of one test case.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// As expected.
    Pass,
    /// Diverged or regressed.
    Fail,
    /// Could not be evaluated (bad log, missing file...).
    Error,
}

/// One test case of one log (`open_loop`, `recorded_scores`, `closed_loop_scores`,
/// `fidelity`, `candidate NAME`).
#[derive(Debug, Clone)]
pub struct Case {
    /// Case name.
    pub name: String,
    /// Verdict.
    pub status: Status,
    /// One line for the summary.
    pub summary: String,
    /// Every difference found (regressions, improvements, divergences).
    pub details: Vec<String>,
    /// Wall time [s].
    pub time: f64,
}

impl Case {
    fn error(name: &str, why: String) -> Self {
        Self {
            name: name.into(),
            status: Status::Error,
            summary: "error".into(),
            details: vec![why],
            time: 0.0,
        }
    }
}

/// The cases of one log, and what it gives now (for `--bless`).
#[derive(Debug, Clone)]
pub struct LogResult {
    /// File name.
    pub file: String,
    /// The manifest's description.
    pub description: String,
    /// The cases, in order.
    pub cases: Vec<Case>,
    /// What the log gives now, as manifest expectations.
    pub actual: Option<Entry>,
}

impl LogResult {
    /// The worst status of the cases.
    pub fn status(&self) -> Status {
        if self.cases.iter().any(|c| c.status == Status::Error) {
            Status::Error
        } else if self.cases.iter().any(|c| c.status == Status::Fail) {
            Status::Fail
        } else {
            Status::Pass
        }
    }

    fn case(&self, name: &str) -> Option<&Case> {
        self.cases.iter().find(|c| c.name == name)
    }
}

/// What `replay ci` found.
#[derive(Debug, Clone)]
pub struct CiReport {
    /// The directory.
    pub dir: PathBuf,
    /// One result per log.
    pub logs: Vec<LogResult>,
    /// With `--bless`: every expectation that changed.
    pub changes: Vec<String>,
    /// Whether `--bless` was asked for.
    pub bless: bool,
    /// Whether the manifest was rewritten.
    pub blessed: bool,
    /// With `--bless`: the errors and divergences that stopped it (nothing written).
    pub refused: Vec<String>,
    /// With `--bless` without `--accept-regressions`: regressed cases not written.
    pub unblessed: usize,
    /// Wall time [s].
    pub time: f64,
}

impl CiReport {
    /// Count of logs per status.
    pub fn counts(&self) -> (usize, usize, usize) {
        let mut c = (0, 0, 0);
        for l in &self.logs {
            match l.status() {
                Status::Pass => c.0 += 1,
                Status::Fail => c.1 += 1,
                Status::Error => c.2 += 1,
            }
        }
        c
    }

    /// 0 all pass, 1 any failure (or regressions `--bless` did not write), 2 any error
    /// (or a refused `--bless`).
    pub fn exit_code(&self) -> u8 {
        if !self.refused.is_empty() {
            return 2;
        }
        match self.counts() {
            (_, _, e) if e > 0 => 2,
            (_, f, _) if f > 0 => 1,
            _ => 0,
        }
    }
}

/// Options of [`run_ci`].
#[derive(Debug, Clone, Default)]
pub struct CiOptions {
    /// Rewrite the expectations.
    pub bless: bool,
    /// With `bless`: write regressions too (they are printed as regressions).
    pub accept_regressions: bool,
    /// Candidate controllers scored against the baseline's expectations.
    pub candidates: Vec<Variant>,
}

/// Direction-aware comparison of one score.
fn compare_value(
    out: &mut Vec<String>,
    fail: &mut bool,
    what: &str,
    key: &str,
    expected: Option<f64>,
    actual: Option<f64>,
    (rel, abs): (f64, f64),
) {
    match (expected, actual) {
        (None, None) => {}
        (Some(e), None) => {
            *fail = true;
            out.push(format!(
                "{what} {key}: expected {e}, now undefined (regressed: never reaches the band)"
            ));
        }
        (None, Some(a)) if UNORDERED_WHEN_UNDEFINED.contains(&key) => {
            // Being defined is neither better nor worse: nothing to compare it with.
            *fail = true;
            out.push(format!(
                "{what} {key}: expected undefined, now {a}: no expectation to compare it \
                 with, not an improvement (run --bless)"
            ));
        }
        (None, Some(a)) => out.push(format!(
            "{what} {key}: expected undefined, now {a} (improved)"
        )),
        (Some(e), Some(a)) => {
            let allowed = abs.max(rel * e.abs());
            let d = a - e;
            if !allowed.is_finite() || !e.is_finite() {
                // The manifest is checked when read; fail closed all the same.
                *fail = true;
                out.push(format!(
                    "{what} {key}: expected {e} with tolerance {allowed}: not a finite comparison (regressed)"
                ));
                return;
            }
            if key == "p_d" {
                if d.abs() > allowed || d.is_nan() {
                    *fail = true;
                    out.push(format!(
                        "{what} {key}: set-point {a} differs from expected {e}"
                    ));
                }
            } else if d > allowed || d.is_nan() {
                *fail = true;
                out.push(format!(
                    "{what} {key}: {a} is worse than expected {e} by {d:.3e} (allowed {allowed:.3e}) (regressed)"
                ));
            } else if -d > allowed {
                out.push(format!(
                    "{what} {key}: {a} is better than expected {e} by {:.3e} (improved)",
                    -d
                ));
            }
        }
    }
}

/// Compares per-segment scores with expectations; returns (failed, details).
fn compare_scores(
    m: &Manifest,
    entry: &Entry,
    what: &str,
    expected: &[SegmentScores],
    actual: &[SegmentScores],
) -> (bool, Vec<String>) {
    let mut out = Vec::new();
    let mut fail = false;
    if expected.is_empty() {
        return (
            true,
            vec![format!(
                "{what}: no expectations in the manifest (run --bless)"
            )],
        );
    }
    if expected.len() != actual.len() {
        return (
            true,
            vec![format!(
                "{what}: {} set-point segments, expected {}",
                actual.len(),
                expected.len()
            )],
        );
    }
    for (e, a) in expected.iter().zip(actual) {
        let label = format!("{what} seg {}", a.segment);
        if e.hold != a.hold {
            fail = true;
            out.push(if e.hold {
                format!("{label}: expected a hold (controller not in charge), now scored")
            } else {
                format!("{label}: expected scores, now a hold (controller not in charge)")
            });
            continue;
        }
        for ((k, ev), (_, av)) in e.fields().into_iter().zip(a.fields()) {
            compare_value(&mut out, &mut fail, &label, k, ev, av, m.tol(entry, k));
        }
    }
    (fail, out)
}

fn scores_case(name: &str, fail: bool, details: Vec<String>, time: f64) -> Case {
    let regressions = details.iter().filter(|d| !d.contains("(improved")).count();
    let improvements = details.len() - regressions;
    Case {
        name: name.into(),
        status: if fail { Status::Fail } else { Status::Pass },
        summary: if fail {
            format!("{regressions} regressed")
        } else if improvements > 0 {
            format!("ok, {improvements} better")
        } else {
            "ok".into()
        },
        details,
        time,
    }
}

fn open_loop_case(r: &CheckReport, time: f64) -> Case {
    let mut details = r.warnings.clone();
    let (status, summary) = match r.first_divergence() {
        None => (Status::Pass, "equal".to_string()),
        Some((name, d)) => {
            for v in r.vars.iter().filter(|v| v.divergent_ticks > 0) {
                details.push(format!(
                    "{}: {} divergent ticks, max abs {:.3e}, max rel {:.3e}, first at tick {}",
                    v.name,
                    v.divergent_ticks,
                    v.max_abs,
                    v.max_rel,
                    v.first.map_or(0, |d| d.tick)
                ));
            }
            (
                Status::Fail,
                format!("diverged at tick {} ({name}, t = {:.2} s)", d.tick, d.t),
            )
        }
    };
    Case {
        name: "open_loop".into(),
        status,
        summary,
        details,
        time,
    }
}

/// Evaluates one golden log against its entry.
fn evaluate(m: &Manifest, dir: &Path, entry: &Entry, opts: &CiOptions) -> LogResult {
    let path = dir.join(&entry.file);
    let mut res = LogResult {
        file: entry.file.clone(),
        description: entry.description.clone(),
        cases: Vec::new(),
        actual: None,
    };
    let t0 = Instant::now();
    let rec = match Recording::open(&path) {
        Ok(r) => r,
        Err(e) => {
            res.cases.push(Case::error("load", format!("{e:#}")));
            return res;
        }
    };
    let load_time = t0.elapsed().as_secs_f64();
    let mut actual = Entry {
        recorded: Vec::new(),
        closed_loop: Vec::new(),
        fidelity: None,
        ..entry.clone()
    };
    let base = match baseline_controller(&rec) {
        Ok(b) => b,
        Err(e) => {
            res.cases.push(Case::error("open_loop", format!("{e:#}")));
            return res;
        }
    };

    // 1. Open loop.
    let t = Instant::now();
    let mut c = base.clone();
    match check::check(&rec, &mut c, "the controller that ran", entry.open_loop_tol) {
        Ok(report) => res.cases.push(open_loop_case(
            &report,
            load_time + t.elapsed().as_secs_f64(),
        )),
        Err(e) => res.cases.push(Case::error("open_loop", format!("{e:#}"))),
    }

    // 2. Recorded scores.
    let t = Instant::now();
    match rec.run.scores() {
        Ok(s) => {
            let (fail, d) = compare_scores(m, entry, "recorded", &entry.recorded, &s);
            res.cases.push(scores_case(
                "recorded_scores",
                fail,
                d,
                t.elapsed().as_secs_f64(),
            ));
            actual.recorded = s;
        }
        Err(e) => res
            .cases
            .push(Case::error("recorded_scores", e.to_string())),
    }

    // 3. Closed loop and fidelity.
    let t = Instant::now();
    let setup = match PlantSetup::from_recording(&rec) {
        Ok(s) => s,
        Err(e) => {
            res.cases
                .push(Case::error("closed_loop_scores", format!("{e:#}")));
            res.actual = Some(actual);
            return res;
        }
    };
    let mut c = base.clone();
    let window = match closed::counterfactual(&rec, &setup, &mut c) {
        Ok(trace) => {
            let cols = Columns::from_trace(&trace, base.params().h).with_engaged(rec.ticks());
            let s = cols.score_own();
            let (fail, d) = compare_scores(m, entry, "closed loop", &entry.closed_loop, &s);
            res.cases.push(scores_case(
                "closed_loop_scores",
                fail,
                d,
                t.elapsed().as_secs_f64(),
            ));
            actual.closed_loop = s;
            Some(cols.reach_ticks())
        }
        Err(e) => {
            res.cases
                .push(Case::error("closed_loop_scores", format!("{e:#}")));
            None
        }
    };
    let t = Instant::now();
    match closed::fidelity(&rec, &setup) {
        Ok(f) => {
            res.cases
                .push(fidelity_case(m, entry, &f, t.elapsed().as_secs_f64()));
            actual.fidelity = Some(ExpectedFidelity {
                pos_rms: f.pos_rms,
                vel_rms: f.vel_rms,
            });
        }
        Err(e) => res.cases.push(Case::error("fidelity", format!("{e:#}"))),
    }

    // 4. Candidates.
    if let Some(window) = window {
        for v in &opts.candidates {
            let t = Instant::now();
            let name = format!("candidate {}", v.label);
            let run = v.build(&rec.base_params).and_then(|mut c| {
                closed::check_period(&rec, &c, &v.label)?;
                let trace = closed::counterfactual(&rec, &setup, &mut c)?;
                Ok(Columns::from_trace(&trace, c.params().h)
                    .with_engaged(rec.ticks())
                    .score_in_window(&window))
            });
            match run {
                Ok(s) => {
                    let what = format!("{} vs expected baseline", v.label);
                    let (fail, d) = compare_scores(m, entry, &what, &entry.closed_loop, &s);
                    res.cases
                        .push(scores_case(&name, fail, d, t.elapsed().as_secs_f64()));
                }
                Err(e) => res.cases.push(Case::error(&name, format!("{e:#}"))),
            }
        }
    }
    res.actual = Some(actual);
    res
}

fn fidelity_case(m: &Manifest, entry: &Entry, f: &Fidelity, time: f64) -> Case {
    let mut d = Vec::new();
    let mut fail = false;
    match &entry.fidelity {
        None => {
            fail = true;
            d.push("fidelity: no expectation in the manifest (run --bless)".to_string());
        }
        Some(e) => {
            for (key, ev, av) in [
                ("fidelity_pos_rms", e.pos_rms, f.pos_rms),
                ("fidelity_vel_rms", e.vel_rms, f.vel_rms),
            ] {
                compare_value(
                    &mut d,
                    &mut fail,
                    "fidelity",
                    key,
                    Some(ev),
                    Some(av),
                    m.tol(entry, key),
                );
            }
        }
    }
    let mut c = scores_case("fidelity", fail, d, time);
    c.summary = format!("{} (pos {:.2e} rad)", c.summary, f.pos_rms);
    c
}

/// The `.mcap` files of `dir`, sorted.
fn list_logs(dir: &Path) -> Result<Vec<String>> {
    let rd =
        std::fs::read_dir(dir).map_err(|e| ReplayError::io(dir, "listing the golden logs", e))?;
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|e| ReplayError::io(dir, "listing the golden logs", e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".mcap") && e.path().is_file() {
            out.push(name);
        }
    }
    out.sort();
    Ok(out)
}

/// A description for a log new to the manifest, from its metadata.
fn describe_new(dir: &Path, file: &str) -> String {
    schema::Log::open(&dir.join(file))
        .ok()
        .and_then(|l| l.metadata().get("scenario_name").cloned())
        .map_or_else(
            || "added by --bless".to_string(),
            |n| format!("{n} (added by --bless)"),
        )
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "no message".into())
}

/// Runs the gate over `dir` (see the [module documentation](self)).
pub fn run_ci(dir: &Path, opts: &CiOptions) -> Result<CiReport> {
    let t0 = Instant::now();
    let mpath = dir.join(MANIFEST);
    let manifest = if mpath.exists() || !opts.bless {
        Manifest::load(&mpath)?
    } else {
        Manifest::default()
    };
    let files = list_logs(dir)?;
    let mut entries: Vec<(Entry, bool)> = manifest.logs.iter().map(|e| (e.clone(), true)).collect();
    for f in &files {
        if !manifest.logs.iter().any(|e| &e.file == f) {
            entries.push((Entry::new(f, describe_new(dir, f)), false));
        }
    }
    if entries.is_empty() {
        return Err(ReplayError::input(
            mpath.display().to_string(),
            format!(
                "no golden logs: the manifest lists none and {} holds no .mcap file, so the \
                 gate would check nothing",
                dir.display()
            ),
        ));
    }
    let mut logs: Vec<LogResult> = entries
        .par_iter()
        .map(|(e, listed)| {
            if !files.contains(&e.file) {
                return LogResult {
                    file: e.file.clone(),
                    description: e.description.clone(),
                    cases: vec![Case::error(
                        "load",
                        format!(
                            "{}: listed in {MANIFEST} but not found",
                            dir.join(&e.file).display()
                        ),
                    )],
                    actual: None,
                };
            }
            let mut r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                evaluate(&manifest, dir, e, opts)
            }))
            .unwrap_or_else(|p| LogResult {
                file: e.file.clone(),
                description: e.description.clone(),
                cases: vec![Case::error(
                    "load",
                    format!(
                        "{}: replaying it panicked ({}): a bug on this input; report it with \
                         the log",
                        dir.join(&e.file).display(),
                        panic_message(p.as_ref())
                    ),
                )],
                actual: None,
            });
            if !listed && !opts.bless {
                r.cases.insert(
                    0,
                    Case {
                        name: "manifest".into(),
                        status: Status::Fail,
                        summary: "not in manifest".into(),
                        details: vec![format!(
                            "{} is not in {MANIFEST}: add it with --bless",
                            e.file
                        )],
                        time: 0.0,
                    },
                );
            }
            r
        })
        .collect();

    let mut changes = Vec::new();
    let mut blessed = false;
    let mut refused = Vec::new();
    let mut unblessed = 0;
    if opts.bless {
        // What cannot be blessed: errors, divergences, unlisted files that went missing.
        for r in &logs {
            for c in &r.cases {
                let divergence = c.name == "open_loop" && c.status == Status::Fail;
                if c.status == Status::Error || divergence {
                    refused.push(format!(
                        "{} {}: {}",
                        r.file,
                        c.name,
                        c.details.first().map_or(c.summary.as_str(), String::as_str)
                    ));
                }
            }
        }
        // Regressions (worse than expected beyond tolerance) need --accept-regressions;
        // a log new to the manifest or without expectations has nothing to regress from.
        let regressed = |c: &Case| {
            c.status == Status::Fail
                && c.name != "open_loop"
                && c.name != "manifest"
                && !c.name.starts_with("candidate ")
                && c.details
                    .iter()
                    .any(|d| !d.contains("(run --bless)") && !d.contains("(improved"))
        };
        unblessed = logs
            .iter()
            .flat_map(|r| &r.cases)
            .filter(|c| regressed(c))
            .count();
        let mut next = manifest.clone();
        next.logs.clear();
        for ((old, listed), r) in entries.iter().zip(&logs) {
            if let Some(a) = &r.actual {
                describe_changes(&mut changes, old, a, *listed);
                next.logs.push(a.clone());
            } else {
                next.logs.push(old.clone());
            }
        }
        let write = refused.is_empty() && (unblessed == 0 || opts.accept_regressions);
        if write && next != manifest {
            write_atomic(&mpath, next.to_toml()?.as_bytes())?;
            blessed = true;
        }
        if write {
            unblessed = 0;
            for r in &mut logs {
                for c in &mut r.cases {
                    let blessable = c.name != "open_loop" && !c.name.starts_with("candidate ");
                    if !blessable || c.status == Status::Error {
                        continue;
                    }
                    if regressed(c) {
                        // Accepted on purpose: still shown as what it is.
                        c.status = Status::Pass;
                        c.summary = "regression blessed".into();
                        for d in &mut c.details {
                            d.insert_str(0, "accepted: ");
                        }
                    } else if c.status == Status::Fail || !c.details.is_empty() {
                        c.status = Status::Pass;
                        c.summary = "blessed".into();
                        // What changed is listed once, in `changes`.
                        c.details.clear();
                    }
                }
                r.cases.retain(|c| c.name != "manifest");
            }
        }
    }
    Ok(CiReport {
        dir: dir.to_path_buf(),
        logs,
        changes,
        bless: opts.bless,
        blessed,
        refused,
        unblessed,
        time: t0.elapsed().as_secs_f64(),
    })
}

fn describe_changes(out: &mut Vec<String>, old: &Entry, new: &Entry, listed: bool) {
    if !listed {
        out.push(format!("{}: added to the manifest", new.file));
    }
    for (what, e, a) in [
        ("recorded", &old.recorded, &new.recorded),
        ("closed loop", &old.closed_loop, &new.closed_loop),
    ] {
        if e.len() != a.len() {
            out.push(format!(
                "{}: {what}: {} -> {} segments",
                new.file,
                e.len(),
                a.len()
            ));
            for y in a {
                let vals: Vec<String> = y
                    .fields()
                    .into_iter()
                    .map(|(k, v)| {
                        format!("{k} {}", v.map_or("-".to_string(), |v| format!("{v:.6}")))
                    })
                    .collect();
                out.push(format!(
                    "{}: {what} seg {}: {}",
                    new.file,
                    y.segment,
                    vals.join(", ")
                ));
            }
            continue;
        }
        for (x, y) in e.iter().zip(a) {
            if x.hold != y.hold {
                let w = |h: bool| if h { "a hold" } else { "scored" };
                out.push(format!(
                    "{}: {what} seg {}: {} -> {}",
                    new.file,
                    y.segment,
                    w(x.hold),
                    w(y.hold)
                ));
                continue;
            }
            for ((k, xv), (_, yv)) in x.fields().into_iter().zip(y.fields()) {
                if xv.map(f64::to_bits) != yv.map(f64::to_bits) {
                    let f = |v: Option<f64>| v.map_or("undefined".to_string(), |v| format!("{v}"));
                    let rel = match (xv, yv) {
                        (Some(x), Some(y)) if x != 0.0 => {
                            format!(" ({:+.3}%)", (y - x) / x.abs() * 100.0)
                        }
                        _ => String::new(),
                    };
                    out.push(format!(
                        "{}: {what} seg {} {k}: {} -> {}{rel}",
                        new.file,
                        y.segment,
                        f(xv),
                        f(yv)
                    ));
                }
            }
        }
    }
    let fx = |f: &Option<ExpectedFidelity>| f.map(|f| (f.pos_rms.to_bits(), f.vel_rms.to_bits()));
    if fx(&old.fidelity) != fx(&new.fidelity) {
        let s = |f: &Option<ExpectedFidelity>| {
            f.map_or("none".to_string(), |f| {
                format!("pos {:e} vel {:e}", f.pos_rms, f.vel_rms)
            })
        };
        out.push(format!(
            "{}: fidelity: {} -> {}",
            new.file,
            s(&old.fidelity),
            s(&new.fidelity)
        ));
    }
}

fn status_word(s: Status) -> &'static str {
    match s {
        Status::Pass => "PASS",
        Status::Fail => "FAIL",
        Status::Error => "ERROR",
    }
}

const CASE_COLUMNS: [(&str, &str); 4] = [
    ("open_loop", "open loop"),
    ("recorded_scores", "recorded"),
    ("closed_loop_scores", "closed loop"),
    ("fidelity", "fidelity"),
];

fn summary_rows(r: &CiReport) -> Vec<Vec<String>> {
    r.logs
        .iter()
        .map(|l| {
            let mut row = vec![l.file.clone()];
            for (c, _) in CASE_COLUMNS {
                row.push(l.case(c).map_or("-".to_string(), |c| {
                    if c.status == Status::Error {
                        "error".to_string()
                    } else {
                        c.summary.clone()
                    }
                }));
            }
            let cands: Vec<&Case> = l
                .cases
                .iter()
                .filter(|c| c.name.starts_with("candidate "))
                .collect();
            row.push(if cands.is_empty() {
                "-".into()
            } else {
                let bad = cands.iter().filter(|c| c.status != Status::Pass).count();
                format!("{}/{} ok", cands.len() - bad, cands.len())
            });
            row.push(status_word(l.status()).into());
            row
        })
        .collect()
}

const SUMMARY_HEADERS: [&str; 7] = [
    "log",
    "open loop",
    "recorded",
    "closed loop",
    "fidelity",
    "candidates",
    "verdict",
];

/// The summary table and every finding, as text.
pub fn report_text(r: &CiReport) -> String {
    let mut s = scores::table::render(&SUMMARY_HEADERS, &summary_rows(r));
    for l in &r.logs {
        for c in &l.cases {
            if c.status != Status::Pass || !c.details.is_empty() {
                for d in &c.details {
                    s.push_str(&format!(
                        "{} [{}] {}: {d}\n",
                        status_word(c.status),
                        l.file,
                        c.name
                    ));
                }
            }
        }
    }
    if r.bless {
        s.push_str(&format!("--bless: {} change(s)\n", r.changes.len()));
        for c in &r.changes {
            s.push_str(&format!("  {c}\n"));
        }
        if !r.refused.is_empty() {
            s.push_str(&format!(
                "--bless refused: {} error(s) or divergence(s) cannot be blessed; manifest \
                 unchanged\n",
                r.refused.len()
            ));
            for c in &r.refused {
                s.push_str(&format!("  {c}\n"));
            }
        } else if r.unblessed > 0 {
            s.push_str(&format!(
                "--bless: {} regressed case(s) not written: rerun with --bless \
                 --accept-regressions to record them; manifest unchanged\n",
                r.unblessed
            ));
        } else if r.blessed {
            s.push_str(&format!("rewrote {}\n", r.dir.join(MANIFEST).display()));
        } else {
            s.push_str("manifest unchanged\n");
        }
    }
    let (p, f, e) = r.counts();
    s.push_str(&format!(
        "{} logs: {p} passed, {f} failed, {e} errors ({:.2} s)\n",
        r.logs.len(),
        r.time
    ));
    s
}

/// Whether XML 1.0 allows `c` in a document (its `Char` production).
fn xml_char(c: char) -> bool {
    matches!(c as u32, 0x9 | 0xA | 0xD | 0x20..=0xD7FF | 0xE000..=0xFFFD | 0x10000..=0x10FFFF)
}

fn xml_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if !xml_char(c) => o.push('\u{FFFD}'),
            c => o.push(c),
        }
    }
    o
}

/// The report as JUnit XML: one test suite, one test case per log and check.
pub fn report_junit(r: &CiReport) -> String {
    let cases: Vec<(&LogResult, &Case)> = r
        .logs
        .iter()
        .flat_map(|l| l.cases.iter().map(move |c| (l, c)))
        .collect();
    let fails = cases
        .iter()
        .filter(|(_, c)| c.status == Status::Fail)
        .count();
    let errs = cases
        .iter()
        .filter(|(_, c)| c.status == Status::Error)
        .count();
    let mut s = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    s.push_str(&format!(
        "<testsuites name=\"excavlog replay ci\" tests=\"{}\" failures=\"{fails}\" errors=\"{errs}\" time=\"{:.3}\">\n",
        cases.len(),
        r.time
    ));
    s.push_str(&format!(
        "  <testsuite name=\"{}\" tests=\"{}\" failures=\"{fails}\" errors=\"{errs}\" time=\"{:.3}\">\n",
        xml_escape(&r.dir.display().to_string()),
        cases.len(),
        r.time
    ));
    for (l, c) in cases {
        let class = format!("replay.{}", l.file.trim_end_matches(".mcap"));
        s.push_str(&format!(
            "    <testcase classname=\"{}\" name=\"{}\" time=\"{:.4}\"",
            xml_escape(&class),
            xml_escape(&c.name),
            c.time
        ));
        let body = xml_escape(&c.details.join("\n"));
        match c.status {
            Status::Pass if c.details.is_empty() => s.push_str("/>\n"),
            Status::Pass => s.push_str(&format!(
                ">\n      <system-out>{body}</system-out>\n    </testcase>\n"
            )),
            Status::Fail => s.push_str(&format!(
                ">\n      <failure message=\"{}\">{body}</failure>\n    </testcase>\n",
                xml_escape(&c.summary)
            )),
            Status::Error => s.push_str(&format!(
                ">\n      <error message=\"{}\">{body}</error>\n    </testcase>\n",
                xml_escape(c.details.first().map_or("error", String::as_str))
            )),
        }
    }
    s.push_str("  </testsuite>\n</testsuites>\n");
    s
}

fn md_cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The report as markdown: verdict, summary table, findings, blessed changes.
pub fn report_markdown(r: &CiReport) -> String {
    let (p, f, e) = r.counts();
    let verdict = match r.exit_code() {
        0 => "passed",
        1 => "FAILED",
        _ => "ERROR",
    };
    let mut s = format!(
        "# Replay CI: {verdict}\n\n{} golden logs in `{}`: {p} passed, {f} failed, {e} errors ({:.2} s).\n\n",
        r.logs.len(),
        r.dir.display(),
        r.time
    );
    s.push_str(&format!("| {} |\n", SUMMARY_HEADERS.join(" | ")));
    s.push_str(&format!("|{}\n", "---|".repeat(SUMMARY_HEADERS.len())));
    for row in summary_rows(r) {
        let cells: Vec<String> = row.iter().map(|c| md_cell(c)).collect();
        s.push_str(&format!("| {} |\n", cells.join(" | ")));
    }
    let findings: Vec<String> = r
        .logs
        .iter()
        .flat_map(|l| {
            l.cases.iter().flat_map(move |c| {
                c.details.iter().map(move |d| {
                    format!(
                        "- **{}** `{}` {}: {}",
                        status_word(c.status),
                        l.file,
                        c.name,
                        md_cell(d)
                    )
                })
            })
        })
        .collect();
    if !findings.is_empty() {
        s.push_str("\n## Findings\n\n");
        s.push_str(&findings.join("\n"));
        s.push('\n');
    }
    if !r.refused.is_empty() {
        s.push_str("\n## Bless refused (manifest unchanged)\n\n");
        for c in &r.refused {
            s.push_str(&format!("- {}\n", md_cell(c)));
        }
    } else if r.unblessed > 0 {
        s.push_str(&format!(
            "\n{} regressed case(s) not blessed: `--bless --accept-regressions` records them.\n",
            r.unblessed
        ));
    }
    if !r.changes.is_empty() {
        s.push_str(if r.blessed {
            "\n## Blessed changes\n\n"
        } else {
            "\n## Changes (not written)\n\n"
        });
        for c in &r.changes {
            s.push_str(&format!("- {}\n", md_cell(c)));
        }
    }
    s.push_str("\n## Logs\n\n");
    for l in &r.logs {
        s.push_str(&format!("- `{}`: {}\n", l.file, md_cell(&l.description)));
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    fn seg(sigma_rms: Option<f64>) -> SegmentScores {
        SegmentScores {
            segment: 0,
            p_d: 1.0,
            hold: false,
            t_reach: Some(1.5),
            t_sliding: Some(1.6),
            sigma_rms,
            sigma_max: Some(0.02),
            penetration: Some(0.001),
            final_error: 1e-3,
            settle_time: Some(3.0),
            overshoot: 0.0,
            u_tv: 1.2,
            u_sign_changes: 3,
            pred_rmse: Some(1e-3),
        }
    }

    #[test]
    fn regressions_only_when_worse() {
        let m = Manifest::default();
        let e = Entry::new("x.mcap", String::new());
        let (fail, d) = compare_scores(&m, &e, "cl", &[seg(Some(0.01))], &[seg(Some(0.01005))]);
        assert!(!fail && d.is_empty(), "{d:?}");
        let (fail, d) = compare_scores(&m, &e, "cl", &[seg(Some(0.01))], &[seg(Some(0.0102))]);
        assert!(
            fail && d[0].contains("sigma_rms") && d[0].contains("regressed"),
            "{d:?}"
        );
        let (fail, d) = compare_scores(&m, &e, "cl", &[seg(Some(0.01))], &[seg(Some(0.009))]);
        assert!(!fail && d[0].contains("improved"), "{d:?}");
        let (fail, d) = compare_scores(&m, &e, "cl", &[seg(Some(0.01))], &[seg(None)]);
        assert!(fail && d[0].contains("undefined"), "{d:?}");
        let mut other = seg(Some(0.01));
        other.p_d = 1.1;
        let (fail, _) = compare_scores(&m, &e, "cl", &[seg(Some(0.01))], &[other]);
        assert!(fail);
        let (fail, d) = compare_scores(&m, &e, "cl", &[], &[seg(Some(0.01))]);
        assert!(fail && d[0].contains("--bless"));
    }

    #[test]
    fn tolerance_layers() {
        let mut m = Manifest::default();
        let mut e = Entry::new("x.mcap", String::new());
        assert_eq!(m.tol(&e, "sigma_rms"), (0.01, 1e-9));
        m.tolerance.rel = Some(0.05);
        assert_eq!(m.tol(&e, "sigma_rms").0, 0.05);
        m.tolerance.keys.insert(
            "sigma_rms".into(),
            Tol {
                rel: Some(0.1),
                abs: None,
            },
        );
        assert_eq!(m.tol(&e, "sigma_rms"), (0.1, 1e-9));
        e.tolerance = Some(Tolerances {
            rel: None,
            abs: Some(1.0),
            keys: BTreeMap::new(),
        });
        assert_eq!(m.tol(&e, "sigma_rms"), (0.1, 1.0));
        // The schedule is not loosened by a general tolerance.
        assert_eq!(m.tol(&e, "p_d"), (0.0, 1e-12));
    }

    #[test]
    fn manifest_round_trip_and_errors() {
        let mut m = Manifest::default();
        let mut e = Entry::new("a.mcap", "desc".into());
        e.closed_loop = vec![seg(Some(0.0118)), SegmentScores::hold(1, 0.5)];
        e.fidelity = Some(ExpectedFidelity {
            pos_rms: 0.0,
            vel_rms: 1e-7,
        });
        m.logs.push(e);
        let text = m.to_toml().unwrap();
        assert_eq!(Manifest::parse(&text, "m").unwrap(), m);
        let err = Manifest::parse("version = 3", "m.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("m.toml") && err.contains("version 3"), "{err}");
        let err = Manifest::parse("version = 2\n[[log]]\nfile = \"a\"\nbogus = 1", "m.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("bogus"), "{err}");
        let err = Manifest::parse(
            "version = 2\n[[log]]\nfile = \"a\"\n[[log]]\nfile = \"a\"",
            "m.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("twice"), "{err}");
    }

    #[test]
    fn xml_is_escaped() {
        assert_eq!(
            xml_escape("a<b & \"c\"\u{1}\u{FFFF}\u{FFFE}é\u{1F600}"),
            "a&lt;b &amp; &quot;c&quot;\u{FFFD}\u{FFFD}\u{FFFD}é\u{1F600}"
        );
        for c in ['\u{0}', '\u{8}', '\u{B}', '\u{1F}', '\u{FFFE}', '\u{FFFF}'] {
            assert!(xml_escape(&c.to_string()).chars().all(xml_char), "{c:?}");
        }
    }

    /// A manifest with one log whose recorded segment 0 is `seg`.
    fn manifest_with(seg_lines: &str, extra: &str) -> String {
        format!("version = 2\n{extra}\n[[log]]\nfile = \"a.mcap\"\n[[log.recorded]]\n{seg_lines}\n")
    }

    fn full_segment() -> String {
        let mut m = Manifest::default();
        let mut e = Entry::new("a.mcap", String::new());
        let mut s = seg(Some(0.01));
        s.settle_time = None;
        s.final_error = 0.1;
        e.recorded = vec![s];
        m.logs.push(e);
        let text = m.to_toml().unwrap();
        let at = text.find("[[log.recorded]]").unwrap() + "[[log.recorded]]".len();
        text[at..].trim().to_string()
    }

    #[test]
    fn every_manifest_number_is_checked_and_named() {
        let full = full_segment();
        assert!(full.contains("settle_time = \"undefined\""), "{full}");
        assert!(Manifest::parse(&manifest_with(&full, ""), "m").is_ok());
        // NaN, infinite and negative tolerances, anywhere.
        for (extra, needle) in [
            ("[tolerance]\nrel = nan", "rel = NaN"),
            ("[tolerance]\nabs = nan", "abs = NaN"),
            ("[tolerance]\nabs = -1e-3", "negative"),
            ("[tolerance]\nrel = inf", "rel = inf"),
            (
                "[tolerance.keys.sigma_rms]\nrel = nan",
                "keys.sigma_rms.rel",
            ),
            ("[tolerance.keys.sigma_rmss]\nrel = 0.1", "sigma_rmss"),
        ] {
            let e = Manifest::parse(&manifest_with(&full, extra), "m.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle) && e.contains("m.toml"), "{extra}: {e}");
        }
        let per_log = manifest_with(&full, "").replace(
            "file = \"a.mcap\"",
            "file = \"a.mcap\"\nopen_loop_tol = nan",
        );
        let e = Manifest::parse(&per_log, "m").unwrap_err().to_string();
        assert!(e.contains("open_loop_tol") && e.contains("a.mcap"), "{e}");
        let per_log = manifest_with(&full, "").replace(
            "file = \"a.mcap\"",
            "file = \"a.mcap\"\nopen_loop_tol = -1.0",
        );
        assert!(Manifest::parse(&per_log, "m").is_err());
        // Expectations: inf, NaN, a deleted key, a wrong type.
        for (from, to, needle) in [
            ("u_tv = 1.2", "u_tv = inf", "u_tv = inf"),
            ("t_reach = 1.5", "t_reach = nan", "t_reach = NaN"),
            ("t_reach = 1.5", "", "`t_reach` is missing"),
            (
                "settle_time = \"undefined\"",
                "",
                "`settle_time` is missing",
            ),
            (
                "final_error = 0.1",
                "final_error = \"undefined\"",
                "always defined",
            ),
            (
                "u_sign_changes = 3",
                "u_sign_changes = -3",
                "u_sign_changes",
            ),
            (
                "u_sign_changes = 3",
                "u_sign_changes = 3.5",
                "u_sign_changes",
            ),
            ("t_reach = 1.5", "t_reach = \"soon\"", "t_reach"),
            ("segment = 0", "segment = 1", "segment"),
        ] {
            assert!(full.contains(from), "{from} in {full}");
            let e = Manifest::parse(&manifest_with(&full.replace(from, to), ""), "m")
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(needle) && e.contains("a.mcap"),
                "{from} -> {to}: {e}"
            );
        }
        // A hold has no scores.
        assert!(Manifest::parse(
            &manifest_with("segment = 0\np_d = 0.0\nhold = true", ""),
            "m"
        )
        .is_ok());
        let e = Manifest::parse(
            &manifest_with("segment = 0\np_d = 0.0\nhold = true\nu_tv = 0.0", ""),
            "m",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("hold"), "{e}");
    }

    #[test]
    fn holds_compare_as_holds() {
        let m = Manifest::default();
        let e = Entry::new("x.mcap", String::new());
        let mut hold = seg(Some(0.01));
        hold.hold = true;
        let mut hold_worse = seg(None);
        hold_worse.hold = true;
        // Whatever a hold's formulas give, it is not scored.
        let (fail, d) = compare_scores(&m, &e, "cl", &[hold], &[hold_worse]);
        assert!(!fail && d.is_empty(), "{d:?}");
        let (fail, d) = compare_scores(&m, &e, "cl", &[hold], &[seg(Some(0.01))]);
        assert!(fail && d[0].contains("hold"), "{d:?}");
    }
}
