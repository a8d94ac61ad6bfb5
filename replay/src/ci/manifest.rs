//! The manifest (`manifest.toml`): expectations and tolerances, read with every number
//! checked and named on error, and written back with its header comment.

use crate::error::{ReplayError, Result};
use crate::variants::short_num;
use scores::SegmentScores;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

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
    /// A plant file (relative to the manifest's directory) the closed loop and the
    /// fidelity run on instead of the log's own plant (e.g. one `excavlog calibrate`
    /// fitted to this log): the gate then guards the calibration too.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant: Option<String>,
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
/// same size: see [`crate::check::differs`]).
pub const MAX_OPEN_LOOP_TOL: f64 = 1e-3;

/// What is wrong with a number or an expectation of the manifest; `what` names where it
/// is (`log `a.mcap`: recorded segment 0`, `[tolerance] rel`...). Read into
/// [`ReplayError::Input`] with the manifest's name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ManifestError {
    /// A number is NaN or infinite.
    #[error("{what} = {x} is not a finite number")]
    NotFinite {
        /// Where.
        what: String,
        /// The number.
        x: f64,
    },
    /// A number that must be non-negative is negative.
    #[error("{what} = {x} is negative")]
    Negative {
        /// Where.
        what: String,
        /// The number.
        x: f64,
    },
    /// A tolerance above its bound ([`MAX_REL_TOL`], [`MAX_ABS_TOL`], [`MAX_OPEN_LOOP_TOL`]).
    #[error(
        "{what} = {} is above the largest tolerance allowed, {}",
        short_num(*.x),
        short_num(*.max)
    )]
    TooLarge {
        /// Where.
        what: String,
        /// The tolerance.
        x: f64,
        /// Its bound.
        max: f64,
    },
    /// `[keys.KEY]` names no score.
    #[error("{what}: [keys.{key}] is not a score (known: {known})")]
    UnknownTolKey {
        /// Where.
        what: String,
        /// The key.
        key: String,
        /// The keys a tolerance may name, comma-separated.
        known: String,
    },
    /// A score key of an expectation is missing.
    #[error(
        "{what}: key `{key}` is missing (write `{key} = \"{UNDEFINED}\"` for a score the run \
         does not define)"
    )]
    MissingScore {
        /// Where.
        what: String,
        /// The key.
        key: String,
    },
    /// A key that is no score (`segment`, `u_sign_changes`) is missing.
    #[error("{what}: key `{key}` is missing")]
    MissingKey {
        /// Where.
        what: String,
        /// The key.
        key: &'static str,
    },
    /// A score is neither a number nor `"undefined"`.
    #[error("{what} {key} = {value}: expected a number or \"{UNDEFINED}\"")]
    NotANumber {
        /// Where.
        what: String,
        /// The key.
        key: String,
        /// The value as written.
        value: String,
    },
    /// A score every run defines is `"undefined"`.
    #[error("{what} {key}: this score is always defined")]
    AlwaysDefined {
        /// Where.
        what: String,
        /// The key.
        key: String,
    },
    /// Segments out of order.
    #[error("{what}: segment = {value}, expected {index} (segments in order from 0)")]
    SegmentIndex {
        /// Where.
        what: String,
        /// The value as written.
        value: String,
        /// The index expected.
        index: usize,
    },
    /// `hold` is not a boolean.
    #[error("{what} hold = {value}: expected true or false")]
    HoldNotBool {
        /// Where.
        what: String,
        /// The value as written.
        value: String,
    },
    /// A hold segment with a score.
    #[error("{what}: a hold has no scores, but `{key}` is given")]
    HoldWithScore {
        /// Where.
        what: String,
        /// The score given.
        key: String,
    },
    /// A key that is no score.
    #[error("{what}: unknown key `{key}`")]
    UnknownKey {
        /// Where.
        what: String,
        /// The key.
        key: String,
    },
    /// `u_sign_changes` is not a count.
    #[error("{what} u_sign_changes = {value}: expected a count (an integer >= 0)")]
    NotACount {
        /// Where.
        what: String,
        /// The value as written.
        value: String,
    },
    /// A [`REACH_DEPENDENT`] score defined while `t_reach` is not, or the reverse.
    #[error(
        "{what} {key} = {value} with t_reach = {t_reach}: {key} is defined exactly when \
         t_reach is (it is measured from the first tick in the band), so no run gives this"
    )]
    ReachDependent {
        /// Where.
        what: String,
        /// The score.
        key: &'static str,
        /// Its value as the manifest writes it.
        value: String,
        /// `t_reach` as the manifest writes it.
        t_reach: String,
    },
    /// `t_sliding` defined for a run that never reaches the band.
    #[error(
        "{what} t_sliding = {t_sliding} with t_reach = \"{UNDEFINED}\": a run that never \
         reaches the band never slides, so no run gives this"
    )]
    SlidesWithoutReach {
        /// Where.
        what: String,
        /// `t_sliding`.
        t_sliding: f64,
    },
    /// `t_sliding` before `t_reach`.
    #[error("{what} t_sliding = {t_sliding} is before t_reach = {t_reach}: no run gives this")]
    SlidesBeforeReach {
        /// Where.
        what: String,
        /// `t_sliding`.
        t_sliding: f64,
        /// `t_reach`.
        t_reach: f64,
    },
    /// `t_sliding` undefined although `sigma_max` stays in the band.
    #[error(
        "{what} t_sliding = \"{UNDEFINED}\" (the last tick outside the band) with \
         sigma_max = {sigma_max} <= {}: no run gives this",
        scores::REACH_BAND
    )]
    NeverSlides {
        /// Where.
        what: String,
        /// `sigma_max` as the manifest writes it.
        sigma_max: String,
    },
    /// `settle_time` defined or not against what `final_error` says.
    #[error(
        "{what} settle_time = {settle_time} with final_error = {final_error}: settle_time is \
         undefined exactly when the final error is outside the settling band ({} rad), so no \
         run gives this",
        scores::SETTLE_BAND
    )]
    SettleMismatch {
        /// Where.
        what: String,
        /// `settle_time` as the manifest writes it.
        settle_time: String,
        /// `final_error`.
        final_error: f64,
    },
}

/// Checks a manifest number: finite, and non-negative when `nonneg`.
fn check_num(what: &str, x: f64, nonneg: bool) -> std::result::Result<(), ManifestError> {
    if !x.is_finite() {
        return Err(ManifestError::NotFinite {
            what: what.into(),
            x,
        });
    }
    if nonneg && x < 0.0 {
        return Err(ManifestError::Negative {
            what: what.into(),
            x,
        });
    }
    Ok(())
}

/// Checks a tolerance: finite, non-negative and at most `max`.
fn check_tol(what: &str, x: f64, max: f64) -> std::result::Result<(), ManifestError> {
    check_num(what, x, true)?;
    if x > max {
        return Err(ManifestError::TooLarge {
            what: what.into(),
            x,
            max,
        });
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

fn check_tolerances(what: &str, t: &Tolerances) -> std::result::Result<(), ManifestError> {
    for (k, x) in [("rel", t.rel), ("abs", t.abs)] {
        if let Some(x) = x {
            check_tol(&format!("{what} {k}"), x, tol_max(k))?;
        }
    }
    let known = tolerance_keys();
    for (key, kt) in &t.keys {
        if !known.contains(&key.as_str()) {
            return Err(ManifestError::UnknownTolKey {
                what: what.into(),
                key: key.clone(),
                known: known.join(", "),
            });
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
) -> std::result::Result<SegmentScores, ManifestError> {
    let w = || what.to_string();
    let num = |key: &str| -> std::result::Result<Option<f64>, ManifestError> {
        match t.get(key) {
            None => Err(ManifestError::MissingScore {
                what: w(),
                key: key.into(),
            }),
            Some(toml::Value::Float(x)) => {
                check_num(&format!("{what} {key}"), *x, false)?;
                Ok(Some(*x))
            }
            Some(toml::Value::Integer(i)) => Ok(Some(*i as f64)),
            Some(toml::Value::String(s)) if s == UNDEFINED => Ok(None),
            Some(v) => Err(ManifestError::NotANumber {
                what: w(),
                key: key.into(),
                value: v.to_string(),
            }),
        }
    };
    let defined = |key: &str| -> std::result::Result<f64, ManifestError> {
        num(key)?.ok_or_else(|| ManifestError::AlwaysDefined {
            what: w(),
            key: key.into(),
        })
    };
    let segment = match t.get("segment") {
        Some(toml::Value::Integer(i)) if *i == index as i64 => index,
        Some(v) => {
            return Err(ManifestError::SegmentIndex {
                what: w(),
                value: v.to_string(),
                index,
            })
        }
        None => {
            return Err(ManifestError::MissingKey {
                what: w(),
                key: "segment",
            })
        }
    };
    let hold = match t.get("hold") {
        None => false,
        Some(toml::Value::Boolean(b)) => *b,
        Some(v) => {
            return Err(ManifestError::HoldNotBool {
                what: w(),
                value: v.to_string(),
            })
        }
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
                ManifestError::HoldWithScore {
                    what: w(),
                    key: k.clone(),
                }
            } else {
                ManifestError::UnknownKey {
                    what: w(),
                    key: k.clone(),
                }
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
            return Err(ManifestError::NotACount {
                what: w(),
                value: v.to_string(),
            })
        }
        None => {
            return Err(ManifestError::MissingKey {
                what: w(),
                key: "u_sign_changes",
            })
        }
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
fn check_defined(what: &str, sc: &SegmentScores) -> std::result::Result<(), ManifestError> {
    let f = |v: Option<f64>| v.map_or(format!("\"{UNDEFINED}\""), |x| x.to_string());
    let reach = sc.t_reach.is_some();
    for (key, v) in [
        ("sigma_rms", sc.sigma_rms),
        ("sigma_max", sc.sigma_max),
        ("penetration", sc.penetration),
    ] {
        if v.is_some() != reach {
            return Err(ManifestError::ReachDependent {
                what: what.into(),
                key,
                value: f(v),
                t_reach: f(sc.t_reach),
            });
        }
    }
    match (sc.t_reach, sc.t_sliding) {
        (None, Some(ts)) => {
            return Err(ManifestError::SlidesWithoutReach {
                what: what.into(),
                t_sliding: ts,
            })
        }
        (Some(tr), Some(ts)) if ts < tr => {
            return Err(ManifestError::SlidesBeforeReach {
                what: what.into(),
                t_sliding: ts,
                t_reach: tr,
            })
        }
        (Some(_), None) if sc.sigma_max.is_some_and(|m| m <= scores::REACH_BAND) => {
            return Err(ManifestError::NeverSlides {
                what: what.into(),
                sigma_max: f(sc.sigma_max),
            })
        }
        _ => {}
    }
    let unsettled = sc.final_error > scores::SETTLE_BAND;
    if sc.settle_time.is_none() != unsettled {
        return Err(ManifestError::SettleMismatch {
            what: what.into(),
            settle_time: f(sc.settle_time),
            final_error: sc.final_error,
        });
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
    plant: Option<String>,
    tolerance: Option<Tolerances>,
    fidelity: Option<ExpectedFidelity>,
    #[serde(default)]
    recorded: Vec<toml::Table>,
    #[serde(default)]
    closed_loop: Vec<toml::Table>,
}

impl RawEntry {
    fn check(self) -> std::result::Result<Entry, ManifestError> {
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
                .collect::<std::result::Result<Vec<_>, ManifestError>>()
        };
        Ok(Entry {
            recorded: segs("recorded", &self.recorded)?,
            closed_loop: segs("closed_loop", &self.closed_loop)?,
            file: self.file,
            description: self.description,
            open_loop_tol: self.open_loop_tol,
            plant: self.plant,
            tolerance: self.tolerance,
            fidelity: self.fidelity,
        })
    }
}

impl Entry {
    pub(super) fn new(file: &str, description: String) -> Self {
        Self {
            file: file.to_string(),
            description,
            open_loop_tol: 0.0,
            plant: None,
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
        check_tolerances("[tolerance]", &raw.tolerance)
            .map_err(|e| ReplayError::input(name, e.to_string()))?;
        let m = Manifest {
            version: raw.version,
            tolerance: raw.tolerance,
            logs: raw
                .logs
                .into_iter()
                .map(RawEntry::check)
                .collect::<std::result::Result<_, _>>()
                .map_err(|e| ReplayError::input(name, e.to_string()))?,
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
    schema::write_whole(path, bytes).map_err(|error| ReplayError::Write {
        path: path.to_path_buf(),
        error,
    })
}
