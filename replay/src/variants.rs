//! Controller variants: the compiled-in versions of the registry addressed as
//! `NAME@VERSION[,KEY=VALUE…]` on the command line (`--controller smc@1,td_hat=0.4`) or
//! listed in a variants file (`--controller-file variants.toml`), built on top of the
//! parameters of the controller that ran in a log.
//!
//! A variants file is a list of `[[variant]]` tables:
//!
//! ```toml
//! [[variant]]
//! label = "longer look-ahead"        # optional; default: the spec text
//! controller = "smc@1"               # NAME@VERSION, may carry ,KEY=VALUE overrides
//! params = { td_hat = 0.4 }          # optional further overrides
//!
//! [[variant]]
//! controller = "smc-satvel@1,v_max=0.5"
//! ```
//!
//! Unknown keys are refused. Parameters not overridden keep the log's values (the
//! controller that ran), so `smc@1,td_hat=0.4` means "what ran, with a longer look-ahead".

use crate::error::{ReplayError, Result};
use controller::{registry, Controller, ControllerSpec, Smc, SmcParams};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One controller variant to replay: a registry version with parameter overrides.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// How tables name it (the spec text unless the variants file gives a label).
    pub label: String,
    /// Where it came from, for error messages (`--controller …`, `FILE: variant 2`).
    pub origin: String,
    /// The registry name, version and overrides.
    pub spec: ControllerSpec,
}

impl Variant {
    /// Parses `NAME@VERSION[,KEY=VALUE…]` given on the command line.
    pub fn parse(text: &str) -> Result<Self> {
        let origin = format!("--controller {text}");
        let spec = registry::parse_spec(text).map_err(|error| ReplayError::Controller {
            context: origin.clone(),
            error,
        })?;
        Ok(Self {
            label: text.trim().to_string(),
            origin,
            spec,
        })
    }

    /// Builds the controller on top of `base` (the log's controller parameters). Unknown
    /// names, versions and keys, and invalid values, are errors naming them.
    pub fn build(&self, base: &SmcParams) -> Result<Smc> {
        registry::build(&self.spec, base).map_err(|error| ReplayError::Controller {
            context: self.origin.clone(),
            error,
        })
    }

    /// The overrides as a JSON object (`{"td_hat": 0.4}`), for outputs.
    pub fn overrides_json(&self) -> serde_json::Value {
        let mut m = serde_json::Map::new();
        for (k, v) in &self.spec.overrides {
            m.insert(k.clone(), json_num(*v));
        }
        serde_json::Value::Object(m)
    }

    /// This variant with one more override (used by sweeps).
    pub fn with_override(&self, key: &str, value: f64) -> Self {
        let mut v = self.clone();
        v.spec.overrides.retain(|(k, _)| k != key);
        v.spec
            .overrides
            .push((key.to_string(), registry::canonical_zero(value)));
        v.label = spec_text(&v.spec);
        v
    }
}

/// `NAME@VERSION,K=V,…` of a spec, values in their shortest round-trip form.
pub fn spec_text(spec: &ControllerSpec) -> String {
    let mut s = format!("{}@{}", spec.name, spec.version);
    for (k, v) in &spec.overrides {
        s.push_str(&format!(",{k}={}", short_num(*v)));
    }
    s
}

/// A number in its shortest form that parses back to the same `f64` (`0.4`, `2`, `1e300`,
/// `1e-7`), never hundreds of digits.
pub fn short_num(x: f64) -> String {
    let s = format!("{x:?}");
    match s.strip_suffix(".0") {
        Some(whole) => whole.to_string(),
        None => s,
    }
}

/// A JSON number, or `null` when not finite (JSON has no NaN).
pub fn json_num(x: f64) -> serde_json::Value {
    if x.is_finite() {
        serde_json::Value::from(x)
    } else {
        serde_json::Value::Null
    }
}

/// A variants file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct VariantsFile {
    #[serde(default)]
    variant: Vec<VariantEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct VariantEntry {
    label: Option<String>,
    controller: String,
    #[serde(default)]
    params: BTreeMap<String, f64>,
}

/// Reads a variants file (see the [module documentation](self)).
pub fn load_file(path: &Path) -> Result<Vec<Variant>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| ReplayError::io(path, "reading the variants file", e))?;
    parse_file(&text, &path.display().to_string())
}

/// Parses the text of a variants file named `name`.
pub fn parse_file(text: &str, name: &str) -> Result<Vec<Variant>> {
    let file: VariantsFile =
        toml::from_str(text).map_err(|e| ReplayError::input(name, e.to_string()))?;
    if file.variant.is_empty() {
        return Err(ReplayError::input(
            name,
            "no [[variant]] tables: give at least one `controller = \"NAME@VERSION\"`",
        ));
    }
    let mut out = Vec::with_capacity(file.variant.len());
    for (i, e) in file.variant.into_iter().enumerate() {
        let origin = format!("{name}: variant {} (`{}`)", i + 1, e.controller);
        let mut spec =
            registry::parse_spec(&e.controller).map_err(|error| ReplayError::Controller {
                context: origin.clone(),
                error,
            })?;
        for (k, v) in e.params {
            if spec.overrides.iter().any(|(key, _)| *key == k) {
                return Err(ReplayError::input(
                    &origin,
                    format!(
                        "key `{k}` is given twice (in `controller` and in `params`): give \
                         each parameter once"
                    ),
                ));
            }
            spec.overrides.push((k, registry::canonical_zero(v)));
        }
        out.push(Variant {
            label: e.label.unwrap_or_else(|| spec_text(&spec)),
            origin,
            spec,
        });
    }
    Ok(out)
}

/// The variants of `--controller` options and `--controller-file` files, in that order.
pub fn collect(specs: &[String], files: &[PathBuf]) -> Result<Vec<Variant>> {
    let mut out = Vec::new();
    for s in specs {
        out.push(Variant::parse(s)?);
    }
    for f in files {
        out.extend(load_file(f)?);
    }
    Ok(out)
}

/// A variant built against a log: its label, spec and the controller (with its
/// identity: name, version, parameter hash).
#[derive(Debug, Clone)]
pub struct Built {
    /// The variant.
    pub variant: Variant,
    /// The controller, in its initial state.
    pub controller: Smc,
}

impl Built {
    /// `label (NAME@VERSION#HASH)`, how tables name it.
    pub fn display(&self) -> String {
        let id = self.controller.identity().label();
        if self.variant.label == id {
            id
        } else {
            format!("{} ({id})", self.variant.label)
        }
    }
}

/// Builds every variant against `base`, failing on the first bad one.
pub fn build_all(variants: &[Variant], base: &SmcParams) -> Result<Vec<Built>> {
    variants
        .iter()
        .map(|v| {
            Ok(Built {
                controller: v.build(base)?,
                variant: v.clone(),
            })
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    #[test]
    fn parses_cli_specs() {
        let v = Variant::parse("smc@1,td_hat=0.4,m_p=1.34e5").unwrap();
        assert_eq!(v.spec.name, "smc");
        assert_eq!(v.spec.overrides.len(), 2);
        let c = v.build(&SmcParams::default()).unwrap();
        assert_eq!(c.params().td_hat, 0.4);
        let e = Variant::parse("smc@1,foo=1")
            .unwrap()
            .build(&SmcParams::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("foo") && e.contains("--controller"), "{e}");
        let e = Variant::parse("pid@3")
            .unwrap()
            .build(&SmcParams::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("pid@3"), "{e}");
        assert!(Variant::parse("smc@x").is_err());
    }

    #[test]
    fn parses_files() {
        let text = r#"
[[variant]]
label = "look further"
controller = "smc@1"
params = { td_hat = 0.4 }

[[variant]]
controller = "smc-satvel@1,v_max=0.5"
"#;
        let vs = parse_file(text, "v.toml").unwrap();
        assert_eq!(vs.len(), 2);
        assert_eq!(vs[0].label, "look further");
        assert_eq!(vs[0].spec.overrides, vec![("td_hat".to_string(), 0.4)]);
        assert_eq!(vs[1].label, "smc-satvel@1,v_max=0.5");
        let base = SmcParams::default();
        let b = build_all(&vs, &base).unwrap();
        assert_eq!(b[1].controller.identity().name, "smc-satvel");
        assert!(b[0].display().contains("smc@1#"));

        let e = parse_file("[[variant]]\ncontroler = \"smc@1\"", "v.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("v.toml") && e.contains("controler"), "{e}");
        let e = parse_file("", "v.toml").unwrap_err().to_string();
        assert!(e.contains("no [[variant]]"), "{e}");
        let vs = parse_file(
            "[[variant]]\ncontroller = \"smc@1\"\nparams = {zz = 1.0}",
            "f",
        )
        .unwrap();
        let e = build_all(&vs, &base).unwrap_err().to_string();
        assert!(e.contains("zz") && e.contains("f: variant 1"), "{e}");
    }

    #[test]
    fn a_key_given_twice_is_refused_and_negative_zero_is_zero() {
        let e = Variant::parse("smc@1,td_hat=0.3,td_hat=0.4")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`td_hat` is given twice") && e.contains("--controller"),
            "{e}"
        );
        let e = parse_file(
            "[[variant]]\ncontroller = \"smc@1,td_hat=0.3\"\nparams = { td_hat = 0.4 }",
            "v.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("`td_hat` is given twice") && e.contains("v.toml"),
            "{e}"
        );
        let base = SmcParams::default();
        let zero = Variant::parse("smc@1,td_hat=0").unwrap();
        let neg = Variant::parse("smc@1,td_hat=-0").unwrap();
        assert_eq!(neg.spec, zero.spec);
        let (a, b) = (zero.build(&base).unwrap(), neg.build(&base).unwrap());
        assert_eq!(a.identity().params_hash, b.identity().params_hash);
        let w = zero.with_override("h", -0.0);
        assert_eq!(w.spec.overrides[1].1.to_bits(), 0.0f64.to_bits());
        assert_eq!(w.label, "smc@1,td_hat=0,h=0");
    }

    #[test]
    fn a_huge_value_is_printed_short() {
        let e = Variant::parse("smc@1,td_hat=1e308")
            .unwrap()
            .build(&SmcParams::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("`td_hat` = 1e308:") && e.len() < 200, "{e}");
    }

    #[test]
    fn overrides_replace() {
        let v = Variant::parse("smc@1,td_hat=0.2").unwrap();
        let w = v.with_override("td_hat", 0.35);
        assert_eq!(w.spec.overrides, vec![("td_hat".to_string(), 0.35)]);
        assert_eq!(w.label, "smc@1,td_hat=0.35");
    }
}
