//! Counterfactual validation, measured (`excavlog validate`): how well does a replay on a
//! calibrated plant predict what the machine does under another controller?
//!
//! On the simulated `swing-compressible` machine (compressible oil, spool dynamics,
//! friction: not the model), in the pose asked:
//!
//! 1. the baseline trial (Setting B, `Td_hat = 0.3`, `H = 1.5`) is run and logged;
//! 2. replay's plant is calibrated on that log ([`crate::calibrate`]);
//! 3. every variant (look-aheads 0.15-0.6 s, Settings A and C, `H` 1.0 and 2.0,
//!    `smc-satvel` with two `v_max`) is predicted by closed-loop replay of the baseline's
//!    log, on the calibrated plant and on the log's own uncalibrated `paper-swing`;
//! 4. every variant is run on the machine itself and logged;
//! 5. predicted and actual are compared per variant.
//!
//! Scores that depend on the window (`sigma_rms`, `sigma_max`, the penetration, `u_tv`,
//! …) are compared on a common window (SPEC §7, "Comparing two runs"): both the
//! prediction and the actual run are scored from the tick at which the actual run reached
//! the band. `t_reach`, `t_sliding`, the overshoot and the final error are each run's own.
//! The rank correlation is Spearman's over the variants and the baseline, on `sigma_rms`
//! (ties share their mean rank), and the median error is over the same runs: those the
//! machine brings into the band (a run it never brings there has no window to compare on;
//! it is listed in `excluded` with what each plant predicted).

use crate::calibrate::{calibrate, CalibrateOptions};
use crate::identify::plant_fit::FitParam;
use crate::{AnalysisError, LoadedRun};
use controller::Controller;
use plant::{MachineKind, MachineSpec, Pose, Scenario};
use replay::closed::{counterfactual, PlantSetup};
use replay::variants::Variant;
use replay::window::WindowScores;
use replay::Recording;
use runlog::plant_file::PlantFile;
use runlog::Columns;
use schema::RunKind;
use scores::SegmentScores;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// The variants validated, as controller specs on the baseline (`smc@1`, the paper's
/// Setting B with `Td_hat = 0.3` and `H = 1.5`): label and spec.
pub fn variant_specs(j_up: f64) -> Vec<(String, String)> {
    let (a_c, a_p) = plant::Setting::A.inertias(j_up);
    let (c_c, c_p) = plant::Setting::C.inertias(j_up);
    let mut v: Vec<(String, String)> = [0.15, 0.45, 0.6]
        .iter()
        .map(|td| (format!("td_hat={td}"), format!("smc@1,td_hat={td}")))
        .collect();
    v.push(("setting A".into(), format!("smc@1,m_c={a_c},m_p={a_p}")));
    v.push(("setting C".into(), format!("smc@1,m_c={c_c},m_p={c_p}")));
    for h in [1.0, 2.0] {
        v.push((format!("H={h}"), format!("smc@1,h={h}")));
    }
    for vmax in [0.3, 0.6] {
        v.push((
            format!("smc-satvel v_max={vmax}"),
            format!("smc-satvel@1,v_max={vmax}"),
        ));
    }
    v
}

/// Settings of a validation.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidateOptions {
    /// Pose of the front attachment (extended or flexed).
    pub pose: Pose,
    /// Shortened trials (8 s instead of the scenario's 12 s).
    pub quick: bool,
    /// Directory for the logs (baseline, every actual run) and the calibrated plant.
    pub out_dir: PathBuf,
    /// Free parameters of the calibration.
    pub params: Vec<FitParam>,
}

/// SPEC §7 scores of one run of one variant, as JSON keys (`null` where undefined).
pub type Scores = serde_json::Map<String, serde_json::Value>;

/// One variant's predicted and actual scores.
#[derive(Debug, Clone, Serialize)]
pub struct VariantValidation {
    /// Its label (`baseline`, `td_hat=0.45`, `setting A`, …).
    pub variant: String,
    /// The controller spec it runs.
    pub spec: String,
    /// Predicted by replay on the calibrated plant.
    pub predicted: Scores,
    /// Predicted by replay on the log's own (uncalibrated) plant.
    pub predicted_uncalibrated: Scores,
    /// What the machine did.
    pub actual: Scores,
    /// Relative error of the calibrated prediction of `sigma_rms`.
    pub sigma_rms_rel_error_calibrated: Option<f64>,
    /// Relative error of the uncalibrated prediction of `sigma_rms`.
    pub sigma_rms_rel_error_uncalibrated: Option<f64>,
}

/// The result of a validation.
#[derive(Debug, Clone, Serialize)]
pub struct Validation {
    /// The machine the trials ran on.
    pub machine: String,
    /// The pose.
    pub pose: String,
    /// Trial length [s].
    pub duration: f64,
    /// The calibrated plant (as written to `plant.toml` in the output directory).
    pub plant_file: PlantFile,
    /// One entry per run: the baseline, then each variant.
    pub variants: Vec<VariantValidation>,
    /// Spearman's rank correlation of predicted (calibrated) and actual `sigma_rms`.
    pub spearman_calibrated: Option<f64>,
    /// The same for the uncalibrated plant.
    pub spearman_uncalibrated: Option<f64>,
    /// Median relative `sigma_rms` error of the calibrated predictions.
    pub median_sigma_rms_rel_error_calibrated: Option<f64>,
    /// The same for the uncalibrated plant.
    pub median_sigma_rms_rel_error_uncalibrated: Option<f64>,
    /// Runs in the rank correlation and the medians: those whose `sigma_rms` the
    /// machine and both predictions define.
    pub runs_compared: usize,
    /// The runs left out of them, each with why and what each plant predicted.
    pub excluded: Vec<String>,
    /// Things to know (calibration warnings).
    pub warnings: Vec<String>,
}

fn err(what: impl Into<String>, why: impl std::fmt::Display) -> AnalysisError {
    AnalysisError::Input {
        file: what.into(),
        why: why.to_string(),
    }
}

fn json_scores(s: &SegmentScores) -> Scores {
    let mut m = Scores::new();
    for (k, v) in s.fields() {
        let x = if k == "u_sign_changes" {
            serde_json::Value::from(s.u_sign_changes)
        } else {
            v.filter(|x| x.is_finite())
                .map_or(serde_json::Value::Null, serde_json::Value::from)
        };
        m.insert(k.into(), x);
    }
    m
}

/// The set-point segment a trial is judged on: the last (the step; a trial may start
/// with a hold).
fn last(segs: Vec<SegmentScores>, what: &str) -> Result<SegmentScores, AnalysisError> {
    segs.into_iter()
        .last()
        .ok_or_else(|| err(what, "no set-point segment to score"))
}

/// Average ranks (1-based) of `x`, NaN ranked last.
fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    let key = |i: usize| if x[i].is_nan() { f64::INFINITY } else { x[i] };
    idx.sort_by(|&a, &b| key(a).total_cmp(&key(b)));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && key(idx[j + 1]) == key(idx[i]) {
            j += 1;
        }
        let mean = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = mean;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation (Pearson on average ranks); `None` below 3 points or
/// without spread.
pub fn spearman(a: &[f64], b: &[f64]) -> Option<f64> {
    if a.len() != b.len() || a.len() < 3 {
        return None;
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    (va > 0.0 && vb > 0.0).then(|| cov / (va * vb).sqrt())
}

fn median(mut x: Vec<f64>) -> Option<f64> {
    if x.is_empty() {
        return None;
    }
    x.sort_by(f64::total_cmp);
    let n = x.len();
    Some(if n % 2 == 1 {
        x[n / 2]
    } else {
        0.5 * (x[n / 2 - 1] + x[n / 2])
    })
}

fn rel_error(p: Option<f64>, a: Option<f64>) -> Option<f64> {
    match (p, a) {
        (Some(p), Some(a)) if a != 0.0 && p.is_finite() && a.is_finite() => {
            Some((p - a).abs() / a.abs())
        }
        _ => None,
    }
}

/// The machine's scenario for a controller `spec` (the validated pose, the default
/// swing-compressible machine, the paper's set-point).
fn machine_scenario(opts: &ValidateOptions, spec: &str) -> Result<Scenario, AnalysisError> {
    let mut s = Scenario {
        pose: opts.pose,
        machine: MachineSpec {
            model: MachineKind::SwingCompressible,
            ..MachineSpec::default()
        },
        controller: spec.to_string(),
        ..Scenario::default()
    };
    if opts.quick {
        s.duration = 8.0;
    }
    s.name = format!("validate-{}", opts.pose.name());
    s.validate()
        .map_err(|e| err(format!("validate: variant {spec}"), e))?;
    Ok(s)
}

/// Runs the machine under `spec`, writes its log to `path`, returns its columns.
fn run_machine(
    opts: &ValidateOptions,
    spec: &str,
    path: &Path,
) -> Result<(Columns, controller::Identity), AnalysisError> {
    let s = machine_scenario(opts, spec)?;
    let ctl = s
        .build_controller()
        .map_err(|e| err(format!("validate: variant {spec}"), e))?;
    let identity = ctl.identity().clone();
    let trace = plant::simulate(&s).map_err(|e| err(format!("validate: variant {spec}"), e))?;
    runlog::write_trace(path, &s, &identity, &trace, RunKind::Sim)?;
    Ok((Columns::from_trace(&trace, ctl.params().h), identity))
}

/// Runs the whole validation (see the module's documentation).
pub fn validate(opts: &ValidateOptions) -> Result<Validation, AnalysisError> {
    std::fs::create_dir_all(&opts.out_dir).map_err(|source| AnalysisError::Io {
        path: opts.out_dir.clone(),
        what: "creating the output directory",
        source,
    })?;
    // 1. The baseline trial.
    let base_spec = "smc@1";
    let base_path = opts.out_dir.join("baseline.mcap");
    let (base_cols, _) = run_machine(opts, base_spec, &base_path)?;
    // 2. Calibration on it.
    let base_run = LoadedRun::open_identified(&base_path)?;
    let cal = calibrate(
        std::slice::from_ref(&base_run),
        &CalibrateOptions {
            free: opts.params.clone(),
            ..CalibrateOptions::default()
        },
    )?;
    let plant_path = opts.out_dir.join("plant.toml");
    cal.plant_file
        .write(&plant_path)
        .map_err(|e| err("validate", schema::error_chain(&e)))?;
    // 3. The predictions, on both plants.
    let uncal = Recording::open(&base_path)
        .map_err(|e| err(base_path.display().to_string(), format!("{e:#}")))?;
    let mut calibrated = uncal.clone();
    calibrated.use_plant_file(&plant_path, &cal.plant_file);
    let j_up = plant::Scenario {
        pose: opts.pose,
        ..Scenario::default()
    }
    .plant_params()
    .j_up;
    let mut specs = vec![("baseline".to_string(), base_spec.to_string())];
    specs.extend(variant_specs(j_up));
    let mut out = Vec::with_capacity(specs.len());
    for (i, (label, spec)) in specs.iter().enumerate() {
        let what = format!("validate: variant {label}");
        let variant = Variant::parse(spec).map_err(|e| err(&what, format!("{e:#}")))?;
        let built = variant
            .build(&uncal.base_params)
            .map_err(|e| err(&what, format!("{e:#}")))?;
        // 4. The machine under the same controller.
        let path = if i == 0 {
            base_path.clone()
        } else {
            opts.out_dir.join(format!("actual-{i:02}.mcap"))
        };
        let (actual_cols, identity) = if i == 0 {
            (base_cols.clone(), built.identity().clone())
        } else {
            run_machine(opts, spec, &path)?
        };
        if identity.params_hash != built.identity().params_hash {
            return Err(err(
                &what,
                format!(
                    "the replayed controller ({}) is not the one the machine ran ({})",
                    built.identity().label(),
                    identity.label()
                ),
            ));
        }
        let window = actual_cols.reach_ticks();
        let actual = last(actual_cols.score_own(), &what)?;
        let predict = |rec: &Recording| -> Result<SegmentScores, AnalysisError> {
            let setup =
                PlantSetup::from_recording(rec).map_err(|e| err(&what, format!("{e:#}")))?;
            let mut ctl = built.clone();
            let trace =
                counterfactual(rec, &setup, &mut ctl).map_err(|e| err(&what, format!("{e:#}")))?;
            let cols = Columns::from_trace(&trace, ctl.params().h).with_engaged(rec.ticks());
            last(cols.score_in_window(&window), &what)
        };
        let p_cal = predict(&calibrated)?;
        let p_uncal = predict(&uncal)?;
        out.push(VariantValidation {
            variant: label.clone(),
            spec: spec.clone(),
            sigma_rms_rel_error_calibrated: rel_error(p_cal.sigma_rms, actual.sigma_rms),
            sigma_rms_rel_error_uncalibrated: rel_error(p_uncal.sigma_rms, actual.sigma_rms),
            predicted: json_scores(&p_cal),
            predicted_uncalibrated: json_scores(&p_uncal),
            actual: json_scores(&actual),
        });
    }
    // The runs whose `sigma_rms` all three define: a run the machine never brings into
    // the band has no window to compare on, and is listed apart (with whether each plant
    // predicted it to reach) rather than ranked as a tie.
    let sig = |m: &Scores| m["sigma_rms"].as_f64();
    let reaches = |m: &Scores| m["t_reach"].as_f64().is_some();
    let compared: Vec<&VariantValidation> = out
        .iter()
        .filter(|v| {
            sig(&v.actual).is_some()
                && sig(&v.predicted).is_some()
                && sig(&v.predicted_uncalibrated).is_some()
        })
        .collect();
    let excluded: Vec<String> = out
        .iter()
        .filter(|v| !compared.iter().any(|c| c.variant == v.variant))
        .map(|v| {
            let said = |m: &Scores| {
                if reaches(m) {
                    "predicted it to reach"
                } else {
                    "predicted it not to reach"
                }
            };
            format!(
                "{}: {} (calibrated plant {}, uncalibrated plant {})",
                v.variant,
                if reaches(&v.actual) {
                    "a prediction has no sigma_rms on the machine's window"
                } else {
                    "the machine never reached the band"
                },
                said(&v.predicted),
                said(&v.predicted_uncalibrated)
            )
        })
        .collect();
    let col = |f: &dyn Fn(&VariantValidation) -> Option<f64>| -> Vec<f64> {
        compared.iter().map(|v| f(v).unwrap_or(f64::NAN)).collect()
    };
    let actual = col(&|v| sig(&v.actual));
    let pc = col(&|v| sig(&v.predicted));
    let pu = col(&|v| sig(&v.predicted_uncalibrated));
    let median_of = |f: &dyn Fn(&VariantValidation) -> Option<f64>| {
        median(compared.iter().filter_map(|v| f(v)).collect())
    };
    let median_cal = median_of(&|v| v.sigma_rms_rel_error_calibrated);
    let median_uncal = median_of(&|v| v.sigma_rms_rel_error_uncalibrated);
    let runs_compared = compared.len();
    Ok(Validation {
        machine: MachineKind::SwingCompressible.name().to_string(),
        pose: opts.pose.name().to_string(),
        duration: machine_scenario(opts, base_spec)?.duration,
        plant_file: cal.plant_file,
        spearman_calibrated: spearman(&pc, &actual),
        spearman_uncalibrated: spearman(&pu, &actual),
        median_sigma_rms_rel_error_calibrated: median_cal,
        median_sigma_rms_rel_error_uncalibrated: median_uncal,
        runs_compared,
        excluded,
        variants: out,
        warnings: cal.warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_of_known_orders() {
        let a = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(spearman(&a, &[10.0, 20.0, 30.0, 40.0]), Some(1.0));
        assert_eq!(spearman(&a, &[4.0, 3.0, 2.0, 1.0]), Some(-1.0));
        // One swap of neighbours in four: 1 - 6 * 2 / (4 * 15) = 0.8.
        let r = spearman(&a, &[1.0, 3.0, 2.0, 4.0]).unwrap();
        assert!((r - 0.8).abs() < 1e-12, "{r}");
        // NaN ranks last; ties share their rank.
        assert_eq!(ranks(&[f64::NAN, 1.0, 1.0]), vec![3.0, 1.5, 1.5]);
        assert_eq!(spearman(&a, &[1.0, 1.0, 1.0, 1.0]), None);
        assert_eq!(spearman(&a[..2], &a[..2]), None);
    }

    #[test]
    fn medians() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(vec![]), None);
    }
}
