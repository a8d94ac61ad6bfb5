//! The registry of compiled-in controller versions, addressed as `NAME@VERSION` with
//! parameter overrides (`smc@1,td_hat=0.4,m_p=1.34e5`), and their reconstruction from
//! the identity a log carries.

use crate::{Controller, Identity, Smc, SmcParams};

/// One compiled-in controller version.
#[derive(Debug, Clone, Copy)]
pub struct VersionInfo {
    /// Registry name.
    pub name: &'static str,
    /// Version number.
    pub version: u32,
    /// One line on what it does.
    pub summary: &'static str,
}

/// Every controller version this build knows.
pub const VERSIONS: [VersionInfo; 2] = [
    VersionInfo {
        name: "smc",
        version: 1,
        summary: "the paper's sliding-mode law (33) with the deadtime predictor (37)",
    },
    VersionInfo {
        name: "smc-satvel",
        version: 1,
        summary: "law (33) with the surface's velocity saturated at v_max (the paper's \
                  future work): bounded approach speed on large steps",
    },
];

/// Default `v_max` of `smc-satvel` [rad/s] when the spec does not set it.
pub const DEFAULT_V_MAX: f64 = 0.6;

/// Errors of the registry: unknown names, versions or keys, bad values.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RegistryError {
    /// The spec text is not `NAME@VERSION[,KEY=VALUE...]`.
    #[error("controller spec `{spec}`: {why}")]
    Syntax {
        /// The text given.
        spec: String,
        /// What is wrong with it.
        why: String,
    },
    /// No controller of that name and version is compiled in.
    #[error("unknown controller `{name}@{version}` (known: {known})")]
    Unknown {
        /// Name asked for.
        name: String,
        /// Version asked for.
        version: u32,
        /// The known `NAME@VERSION`s.
        known: String,
    },
    /// A parameter key is not one of the controller's.
    #[error("controller `{name}`: {why}")]
    Key {
        /// Controller name.
        name: String,
        /// The message naming the key.
        why: String,
    },
    /// The parameters do not validate.
    #[error("controller `{name}`: {}", param_text(.error))]
    Param {
        /// Controller name.
        name: String,
        /// The validation error, naming field and value.
        error: hydraulics::ParamError,
    },
    /// A log's identity could not be turned back into a controller.
    #[error("controller identity `{label}`: {why}")]
    Identity {
        /// `NAME@VERSION#HASH`.
        label: String,
        /// What is wrong.
        why: String,
    },
}

/// A number in its shortest form that parses back to the same `f64` (`0.4`, `2`, `1e308`),
/// never hundreds of digits.
pub fn short_num(x: f64) -> String {
    let s = format!("{x:?}");
    match s.strip_suffix(".0") {
        Some(whole) => whole.to_string(),
        None => s,
    }
}

/// A parameter error with its value in shortest round-trip form.
fn param_text(e: &hydraulics::ParamError) -> String {
    match e {
        hydraulics::ParamError::Invalid {
            field,
            value,
            reason,
        } => format!("parameter `{field}` = {}: {reason}", short_num(*value)),
        other => other.to_string(),
    }
}

/// `x` with a negative zero made positive: `-0` and `0` are the same setting and must give
/// the same parameter hash and label.
pub fn canonical_zero(x: f64) -> f64 {
    if x == 0.0 {
        0.0
    } else {
        x
    }
}

/// A parsed `NAME@VERSION[,KEY=VALUE…]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerSpec {
    /// Registry name.
    pub name: String,
    /// Version.
    pub version: u32,
    /// Parameter overrides, in the order given.
    pub overrides: Vec<(String, f64)>,
}

/// Parses `NAME@VERSION[,KEY=VALUE…]` (the version may be omitted: latest).
pub fn parse_spec(text: &str) -> Result<ControllerSpec, RegistryError> {
    let syntax = |why: &str| RegistryError::Syntax {
        spec: text.to_string(),
        why: why.to_string(),
    };
    let mut parts = text.split(',');
    let head = parts.next().unwrap_or("").trim();
    if head.is_empty() {
        return Err(syntax("empty controller name"));
    }
    let (name, version) = match head.split_once('@') {
        Some((n, v)) => (
            n.to_string(),
            v.parse::<u32>()
                .map_err(|_| syntax(&format!("version `{v}` is not a whole number")))?,
        ),
        None => {
            let latest = VERSIONS
                .iter()
                .filter(|i| i.name == head)
                .map(|i| i.version)
                .max()
                .unwrap_or(1);
            (head.to_string(), latest)
        }
    };
    let mut overrides = Vec::new();
    for kv in parts {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| syntax(&format!("`{kv}` is not KEY=VALUE")))?;
        let value: f64 = v
            .trim()
            .parse()
            .map_err(|_| syntax(&format!("value of `{}` (`{v}`) is not a number", k.trim())))?;
        let k = k.trim();
        if overrides.iter().any(|(key, _): &(String, f64)| key == k) {
            return Err(syntax(&format!(
                "key `{k}` is given twice: give each parameter once"
            )));
        }
        overrides.push((k.to_string(), canonical_zero(value)));
    }
    Ok(ControllerSpec {
        name,
        version,
        overrides,
    })
}

/// Builds the controller a spec names, starting from `base` (the scenario's or log's
/// parameters) and applying the overrides.
pub fn build(spec: &ControllerSpec, base: &SmcParams) -> Result<Smc, RegistryError> {
    let mut p = *base;
    match (spec.name.as_str(), spec.version) {
        ("smc", 1) => p.v_max = None,
        ("smc-satvel", 1) => {
            p.v_max = Some(p.v_max.unwrap_or(DEFAULT_V_MAX));
        }
        _ => {
            return Err(RegistryError::Unknown {
                name: spec.name.clone(),
                version: spec.version,
                known: VERSIONS
                    .iter()
                    .map(|i| format!("{}@{}", i.name, i.version))
                    .collect::<Vec<_>>()
                    .join(", "),
            })
        }
    }
    for (k, v) in &spec.overrides {
        if k == "v_max" && spec.name == "smc" {
            return Err(RegistryError::Key {
                name: spec.name.clone(),
                why: "`v_max` belongs to `smc-satvel`, not the paper's law".to_string(),
            });
        }
        p.set(k, *v).map_err(|e| RegistryError::Key {
            name: spec.name.clone(),
            why: e.to_string(),
        })?;
    }
    Smc::new(p).map_err(|error| RegistryError::Param {
        name: spec.name.clone(),
        error,
    })
}

/// Rebuilds the controller that a log's identity describes, checking that the rebuilt
/// controller has the same name, version and parameter hash.
pub fn from_identity(id: &Identity) -> Result<Smc, RegistryError> {
    let bad = |why: String| RegistryError::Identity {
        label: id.label(),
        why,
    };
    let params: SmcParams = serde_json::from_value(id.params.clone())
        .map_err(|e| bad(format!("parameters do not parse: {e}")))?;
    let spec = ControllerSpec {
        name: id.name.clone(),
        version: id.version,
        overrides: Vec::new(),
    };
    let c = build(&spec, &params)?;
    if c.identity().params_hash != id.params_hash {
        return Err(bad(format!(
            "parameter hash {} of the rebuilt controller differs from the log's",
            c.identity().params_hash
        )));
    }
    Ok(c)
}

/// A boxed controller for code that holds several versions at once.
pub fn boxed(c: Smc) -> Box<dyn Controller> {
    Box::new(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_specs() {
        let s = parse_spec("smc@1,td_hat=0.4,m_p=1.34e5").unwrap();
        assert_eq!(s.name, "smc");
        assert_eq!(s.version, 1);
        assert_eq!(
            s.overrides,
            vec![("td_hat".into(), 0.4), ("m_p".into(), 1.34e5)]
        );
        assert_eq!(parse_spec("smc-satvel").unwrap().version, 1);
        let e = parse_spec("smc@1,td_hat=0.3,td_hat=0.4").unwrap_err();
        assert!(e.to_string().contains("`td_hat` is given twice"), "{e}");
        let z = parse_spec("smc@1,td_hat=-0").unwrap();
        assert_eq!(z.overrides[0].1.to_bits(), 0.0f64.to_bits());
        assert!(parse_spec("smc@x").is_err());
        assert!(parse_spec("smc@1,td_hat").is_err());
        assert!(parse_spec("smc@1,td_hat=abc")
            .unwrap_err()
            .to_string()
            .contains("td_hat"));
    }

    #[test]
    fn builds_and_rejects() {
        let base = SmcParams::default();
        let c = build(&parse_spec("smc@1,td_hat=0.4").unwrap(), &base).unwrap();
        assert_eq!(c.horizon(), 40);
        let e = build(&parse_spec("smc@7").unwrap(), &base).unwrap_err();
        assert!(e.to_string().contains("smc@7"), "{e}");
        let e = build(&parse_spec("smc@1,foo=1").unwrap(), &base).unwrap_err();
        assert!(e.to_string().contains("foo"), "{e}");
        let e = build(&parse_spec("smc@1,h=-1").unwrap(), &base).unwrap_err();
        assert!(e.to_string().contains("`h`"), "{e}");
        let e = build(&parse_spec("smc@1,td_hat=1e308").unwrap(), &base).unwrap_err();
        assert!(
            e.to_string().contains("`td_hat` = 1e308:") && !e.to_string().contains("000000"),
            "{e}"
        );
        let sv = build(&parse_spec("smc-satvel@1,v_max=0.3").unwrap(), &base).unwrap();
        assert_eq!(sv.identity().name, "smc-satvel");
        assert_eq!(sv.params().v_max, Some(0.3));
    }

    #[test]
    fn identity_round_trip() {
        let c = build(
            &parse_spec("smc-satvel@1,td_hat=0.25").unwrap(),
            &SmcParams::default(),
        )
        .unwrap();
        let id = c.identity().clone();
        let back = from_identity(&id).unwrap();
        assert_eq!(back.identity(), &id);
        let mut tampered = id.clone();
        tampered.params_hash = "0000000000000000".into();
        assert!(from_identity(&tampered).is_err());
    }
}
