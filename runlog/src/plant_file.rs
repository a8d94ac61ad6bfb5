//! Plant files: a plant for closed-loop replay written as TOML (`excavlog calibrate
//! --out plant.toml`), read by `replay sim`, `replay sweep` and `replay ci` (`--plant
//! FILE`, a manifest's `plant`) in place of the plant a log's metadata names.
//!
//! ```toml
//! [plant]
//! name = "paper-swing"
//! [plant.params]            # every PlantParams field, as the `plant` metadata has them
//! td = 0.31
//! # ...
//! [calibration]             # optional: where the parameters came from
//! tool = "excavlog 0.1.0 calibrate"
//! logs = [{ file = "trial.mcap", run_id = "...", ticks = 1260 }]
//! # the fitted parameters, residuals and warnings
//! ```
//!
//! Loading is strict: an unknown key, a plant this build does not have or parameters the
//! plant refuses are errors naming the file and what is wrong.

use crate::PlantInfo;
use plant::{COMPRESSIBLE_NAME, PLANT_NAME};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The largest plant file read [bytes] (one is about 2 KB).
pub const MAX_BYTES: u64 = 1 << 20;

/// A plant file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantFile {
    /// The plant: its name (`paper-swing`) and every parameter.
    pub plant: PlantInfo,
    /// How the parameters were obtained, when calibrated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<Provenance>,
}

/// Where a calibrated plant's parameters came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// The program and version that fitted it (`excavlog 0.1.0 calibrate`).
    pub tool: String,
    /// The logs it was fitted to.
    pub logs: Vec<SourceLog>,
    /// The fitted parameters, in the order asked.
    pub params: Vec<FittedParam>,
    /// Residual RMS of the measured velocity at the start values (the log's plant) [rad/s].
    pub rms_before: f64,
    /// Residual RMS after the fit [rad/s].
    pub rms_after: f64,
    /// Fraction of the measured velocity's variance the fitted model explains.
    pub r_squared: f64,
    /// Ticks in the fit.
    pub samples: usize,
    /// Sample-to-valve latency of the logs added to the fitted deadtime in `[plant.params]
    /// td` (closed-loop replay has no other place for it) [s].
    #[serde(default)]
    pub latency_added: f64,
    /// What the fit could not pin down (parameters not identifiable from these logs).
    #[serde(default)]
    pub warnings: Vec<String>,
}

/// A log a plant was fitted to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceLog {
    /// Its path as given.
    pub file: String,
    /// Its run id (metadata `run_id`), when it has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_id: Option<String>,
    /// Ticks of it in the fit.
    pub ticks: usize,
}

/// One fitted parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FittedParam {
    /// Its name (`td`, `bias`, `j_up`, …).
    pub name: String,
    /// Start value.
    pub start: f64,
    /// Estimate.
    pub value: f64,
    /// Standard error (one standard deviation).
    pub std_error: f64,
}

/// Why a plant file cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum PlantFileError {
    /// The file cannot be read or written (the message quotes the OS error).
    #[error("{path}: {what}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        cause: std::io::Error,
    },
    /// The file cannot be written (the cause names the path and the OS error).
    #[error("writing the plant file")]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        error: schema::SchemaError,
    },
    /// The file is larger than any plant file ([`MAX_BYTES`]).
    #[error("{path}: {bytes} bytes or more: not a plant file (at most {MAX_BYTES} bytes)")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size (or what was read of it).
        bytes: u64,
    },
    /// The file is not a plant file (TOML syntax, an unknown or missing key).
    #[error("{path}: not a plant file: {why}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (it names the key and line).
        why: String,
    },
    /// It names a plant this build does not have.
    #[error(
        "{path}: [plant] name `{name}`: replay's plant is `{PLANT_NAME}` or `{COMPRESSIBLE_NAME}`"
    )]
    UnknownPlant {
        /// The file.
        path: PathBuf,
        /// The name given.
        name: String,
    },
    /// `[plant.compressible]` present for `paper-swing`, or missing for
    /// `swing-compressible`.
    #[error("{path}: [plant] name `{name}` {why}")]
    Compressible {
        /// The file.
        path: PathBuf,
        /// The name given.
        name: String,
        /// What is wrong.
        why: &'static str,
    },
    /// A parameter outside what a simulation accepts.
    #[error("{path}: [{table}]")]
    Range {
        /// The file.
        path: PathBuf,
        /// The table.
        table: &'static str,
        /// Which parameter and why.
        #[source]
        error: hydraulics::ParamError,
    },
    /// The plant refuses its parameters.
    #[error("{path}: [plant.params]")]
    Params {
        /// The file.
        path: PathBuf,
        /// What the plant said.
        #[source]
        error: hydraulics::ParamError,
    },
}

impl PlantFile {
    /// Reads and checks a plant file.
    pub fn load(path: &Path) -> Result<Self, PlantFileError> {
        use std::io::Read as _;
        let io = |cause| PlantFileError::Io {
            path: path.to_path_buf(),
            what: "reading the plant file",
            cause,
        };
        let f = std::fs::File::open(path).map_err(io)?;
        let mut bytes = Vec::new();
        f.take(MAX_BYTES + 1).read_to_end(&mut bytes).map_err(io)?;
        if bytes.len() as u64 > MAX_BYTES {
            return Err(PlantFileError::TooLarge {
                path: path.to_path_buf(),
                bytes: bytes.len() as u64,
            });
        }
        let text = String::from_utf8(bytes).map_err(|e| PlantFileError::Parse {
            path: path.to_path_buf(),
            why: format!("not UTF-8 text ({e})"),
        })?;
        Self::parse(&text, path)
    }

    /// Parses and checks the text of a plant file (`path` names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self, PlantFileError> {
        let parse_err = |why: String| PlantFileError::Parse {
            path: path.to_path_buf(),
            why,
        };
        let table: toml::Table =
            toml::from_str(text).map_err(|e| parse_err(e.to_string().trim_end().to_string()))?;
        let f: PlantFile = table
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| parse_err(e.to_string().trim_end().to_string()))?;
        // `[plant]` is strict too (its type also reads logs' metadata, which stays lenient),
        // and a plant file is a whole plant: a parameter left out would silently take a
        // built-in default, not the log's value.
        if let Some(plant) = table.get("plant").and_then(toml::Value::as_table) {
            if let Some(k) = plant
                .keys()
                .find(|k| !matches!(k.as_str(), "name" | "params" | "compressible"))
            {
                return Err(parse_err(format!(
                    "unknown key `plant.{k}` (expected name, params, compressible)"
                )));
            }
            let mut missing = Vec::new();
            if let Some(given) = plant.get("params").and_then(toml::Value::as_table) {
                missing_keys(
                    given,
                    &table_of(&plant::PlantParams::default()),
                    "plant.params",
                    &mut missing,
                );
            }
            if let Some(given) = plant.get("compressible").and_then(toml::Value::as_table) {
                missing_keys(
                    given,
                    &table_of(&plant::CompressibleParams::default()),
                    "plant.compressible",
                    &mut missing,
                );
            }
            if !missing.is_empty() {
                return Err(parse_err(format!(
                    "missing {} (a plant file gives every parameter: `excavlog calibrate` writes them all)",
                    missing.join(", ")
                )));
            }
        }
        let compressible = match f.plant.name.as_str() {
            PLANT_NAME => false,
            COMPRESSIBLE_NAME => true,
            _ => {
                return Err(PlantFileError::UnknownPlant {
                    path: path.to_path_buf(),
                    name: f.plant.name,
                })
            }
        };
        let bad = |why| PlantFileError::Compressible {
            path: path.to_path_buf(),
            name: f.plant.name.clone(),
            why,
        };
        let params = |error| PlantFileError::Params {
            path: path.to_path_buf(),
            error,
        };
        match (&f.plant.compressible, compressible) {
            (None, true) => return Err(bad("needs a [plant.compressible] table (its parameters)")),
            (Some(_), false) => return Err(bad("takes no [plant.compressible] table")),
            (Some(c), true) => c.validate().map_err(params)?,
            (None, false) => {}
        }
        f.plant.params.validate().map_err(params)?;
        // What a simulation accepts (the plant alone accepts more).
        let (step, td) = match &f.plant.compressible {
            Some(c) => (c.step, c.td),
            None => (f.plant.params.step, f.plant.params.td),
        };
        let table = if compressible {
            "plant.compressible"
        } else {
            "plant.params"
        };
        plant::limits::within(
            "step",
            step,
            plant::limits::STEP_MIN,
            plant::limits::STEP_MAX,
            "must be between 1e-6 and 1e-3 s",
        )
        .and_then(|()| {
            plant::limits::within(
                "td",
                td,
                0.0,
                plant::limits::TD_MAX,
                "must be between 0 and 10 s",
            )
        })
        .map_err(|error| PlantFileError::Range {
            path: path.to_path_buf(),
            table,
            error,
        })?;
        Ok(f)
    }

    /// The file as TOML.
    pub fn to_toml(&self) -> String {
        // Every field is a number, a string, a table or an array of them: this cannot fail.
        toml::to_string(self).unwrap_or_default()
    }

    /// Writes the file whole: to a temporary file beside `path`, then renamed over it, so
    /// a reader never sees half a plant.
    pub fn write(&self, path: &Path) -> Result<(), PlantFileError> {
        schema::write_whole(path, self.to_toml().as_bytes()).map_err(|error| {
            PlantFileError::Write {
                path: path.to_path_buf(),
                error,
            }
        })
    }

    /// What the metadata key `plant_calibration` of a log replayed on this plant holds:
    /// the file's path and its provenance, as JSON.
    pub fn metadata_json(&self, path: &Path) -> String {
        serde_json::json!({
            "file": path.display().to_string(),
            "calibration": self.calibration,
        })
        .to_string()
    }

    /// One line saying what this plant is, for reports: `paper-swing from F (calibrated
    /// on 2 logs: a.mcap, b.mcap; velocity residual 3.1e-3 -> 4.0e-4 rad/s)`.
    pub fn describe(&self, path: &Path) -> String {
        match &self.calibration {
            None => format!("{} from {}", self.plant.name, path.display()),
            Some(c) => {
                let names: Vec<&str> = c.logs.iter().map(|l| l.file.as_str()).collect();
                format!(
                    "{} from {} (calibrated on {} log{}: {}; velocity residual {:.2e} -> {:.2e} rad/s)",
                    self.plant.name,
                    path.display(),
                    c.logs.len(),
                    if c.logs.len() == 1 { "" } else { "s" },
                    names.join(", "),
                    c.rms_before,
                    c.rms_after
                )
            }
        }
    }
}

/// The keys of `full` (recursively) that `given` lacks, as `at.key` paths.
fn missing_keys(given: &toml::Table, full: &toml::Table, at: &str, out: &mut Vec<String>) {
    for (k, v) in full {
        match (given.get(k), v.as_table()) {
            (None, _) => out.push(format!("`{at}.{k}`")),
            (Some(g), Some(sub)) => {
                if let Some(g) = g.as_table() {
                    missing_keys(g, sub, &format!("{at}.{k}"), out);
                }
            }
            _ => {}
        }
    }
}

/// `v` as a TOML table (the key sets of the parameter types); empty if it is not one.
fn table_of<T: Serialize>(v: &T) -> toml::Table {
    toml::Table::try_from(v).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant::PlantParams;

    fn file() -> PlantFile {
        PlantFile {
            plant: PlantInfo {
                name: PLANT_NAME.into(),
                params: PlantParams {
                    td: 0.3125,
                    ..PlantParams::default()
                },
                compressible: None,
            },
            calibration: Some(Provenance {
                tool: "test".into(),
                logs: vec![SourceLog {
                    file: "a.mcap".into(),
                    run_id: Some("r".into()),
                    ticks: 10,
                }],
                params: vec![FittedParam {
                    name: "td".into(),
                    start: 0.3,
                    value: 0.3125,
                    std_error: 1e-3,
                }],
                rms_before: 1e-2,
                rms_after: 1e-4,
                r_squared: 0.99,
                samples: 10,
                latency_added: 0.0,
                warnings: vec![],
            }),
        }
    }

    #[test]
    fn round_trips_bit_exactly() {
        let f = file();
        let back = PlantFile::parse(&f.to_toml(), Path::new("p.toml")).expect("parses");
        assert_eq!(back, f);
        assert_eq!(back.plant.params.td.to_bits(), 0.3125f64.to_bits());
    }

    #[test]
    fn refuses_what_is_not_a_plant_file() {
        let p = Path::new("p.toml");
        let text = file().to_toml();
        let typo = text.replace("td = ", "tdd = ");
        let e = PlantFile::parse(&typo, p)
            .expect_err("unknown key")
            .to_string();
        assert!(e.contains("p.toml") && e.contains("tdd"), "{e}");
        let other = text.replace("name = \"paper-swing\"", "name = \"other\"");
        let e = PlantFile::parse(&other, p).expect_err("plant").to_string();
        assert!(e.contains("`other`"), "{e}");
        let e = PlantFile::parse(
            &text.replace("[plant.params]", "foo = 1\n[plant.params]"),
            p,
        )
        .expect_err("unknown [plant] key")
        .to_string();
        assert!(e.contains("plant.foo"), "{e}");
        let without: String = text
            .lines()
            .filter(|l| !l.starts_with("j_up = "))
            .map(|l| format!("{l}\n"))
            .collect();
        let e = PlantFile::parse(&without, p)
            .expect_err("missing key")
            .to_string();
        assert!(e.contains("`plant.params.j_up`"), "{e}");
        for (from, to) in [
            ("step = 0.0001", "step = 0.003"),
            ("td = 0.3125", "td = 11.0"),
        ] {
            let e = PlantFile::parse(&text.replace(from, to), p).expect_err("range");
            assert!(matches!(e, PlantFileError::Range { .. }), "{e}");
        }
        let neg = text.replace("td = 0.3125", "td = -1.0");
        assert!(matches!(
            PlantFile::parse(&neg, p),
            Err(PlantFileError::Params { .. })
        ));
        assert!(PlantFile::parse("not toml [", p).is_err());
    }

    #[test]
    fn a_compressible_plant_needs_its_table() {
        let p = Path::new("p.toml");
        let mut f = file();
        f.plant.name = COMPRESSIBLE_NAME.into();
        let e = PlantFile::parse(&f.to_toml(), p)
            .expect_err("no table")
            .to_string();
        assert!(e.contains("[plant.compressible]"), "{e}");
        f.plant.compressible = Some(plant::CompressibleParams::default());
        let back = PlantFile::parse(&f.to_toml(), p).expect("parses");
        assert_eq!(back, f);
        let mut g = file();
        g.plant.compressible = Some(plant::CompressibleParams::default());
        let e = PlantFile::parse(&g.to_toml(), p)
            .expect_err("table for paper-swing")
            .to_string();
        assert!(e.contains("takes no"), "{e}");
        let text = f.to_toml().replace("bulk_modulus = ", "bulk_modulus = -");
        assert!(matches!(
            PlantFile::parse(&text, p),
            Err(PlantFileError::Params { .. })
        ));
    }
}
