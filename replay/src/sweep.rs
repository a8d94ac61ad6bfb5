//! `excavlog replay sweep`: a grid of parameter values (`--grid KEY=V1,V2,…`, several
//! grids make a cartesian product) and/or a Monte Carlo over the plant
//! (`--monte-carlo N --perturb 15% --seed S`), every run closed loop on the plant
//! configured from the log, in parallel, ranked best first.
//!
//! Monte Carlo follows the robustness study of SPEC §6: in trial `i` each of the 18
//! Table 1 symbols of the plant's actuator is scaled independently by `1-p`, `1` or `1+p`
//! (drawn from stream `i` of seed `S`), the sensor noise is seeded `S+i`, and the
//! controller is nominal (the variant as given). Without Monte Carlo there is one trial:
//! the log's plant and seed exactly.
//!
//! Every run is scored on the window of the baseline (the controller that ran) on the
//! same trial plant. A run's figure is the mean over its scored set-point segments (hold
//! segments, where the controller was not in charge, are left out) of `sigma_rms`; a
//! variant's is the mean over its runs. A run *reached* when its own `t_reach` is defined
//! in every scored segment. Ranking: fewest runs that miss the sliding band (each
//! variant's own runs), then lowest mean `sigma_rms`.

use crate::closed::{self, PlantSetup};
use crate::counterfactual::baseline_controller;
use crate::error::{ReplayError, Result};
use crate::recording::Recording;
use crate::variants::{json_num, spec_text, Variant};
use crate::window::{mean_over_segments, ratio, reached_every_segment, Columns, WindowScores};
use controller::{Controller, Identity, Smc};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use plant::rng::Rng;
use rayon::prelude::*;
use scores::SegmentScores;

/// One `--grid KEY=V1,V2,…` axis.
#[derive(Debug, Clone, PartialEq)]
pub struct GridAxis {
    /// Parameter key (any key of the controller, e.g. `td_hat`, `h`, `m_p`, `v_max`).
    pub key: String,
    /// Values, in the order given.
    pub values: Vec<f64>,
}

/// Parses `KEY=V1,V2,…`.
pub fn parse_grid(text: &str) -> Result<GridAxis> {
    let what = format!("--grid {text}");
    let (key, vals) = text
        .split_once('=')
        .ok_or_else(|| ReplayError::input(&what, "expected KEY=V1,V2,…"))?;
    let key = key.trim();
    if key.is_empty() {
        return Err(ReplayError::input(&what, "empty parameter key"));
    }
    let mut values = Vec::new();
    for v in vals.split(',') {
        let x: f64 = v.trim().parse().map_err(|_| {
            ReplayError::input(
                &what,
                format!("value `{}` of `{key}` is not a number", v.trim()),
            )
        })?;
        if !x.is_finite() {
            return Err(ReplayError::input(
                &what,
                format!("value `{x}` is not finite"),
            ));
        }
        values.push(controller::registry::canonical_zero(x));
    }
    Ok(GridAxis {
        key: key.to_string(),
        values,
    })
}

/// Parses a perturbation: `15%` or `0.15`, in `[0, 1)`.
pub fn parse_perturb(text: &str) -> Result<f64> {
    let what = format!("--perturb {text}");
    let t = text.trim();
    let (num, scale) = match t.strip_suffix('%') {
        Some(n) => (n, 0.01),
        None => (t, 1.0),
    };
    let x: f64 = num.trim().parse().map_err(|_| {
        ReplayError::input(
            &what,
            "expected a fraction like 0.15 or a percentage like 15%",
        )
    })?;
    let p = x * scale;
    if !(0.0..1.0).contains(&p) {
        return Err(ReplayError::input(&what, format!("{p} is not in [0, 1)")));
    }
    Ok(p)
}

/// The Monte Carlo settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonteCarlo {
    /// Trials.
    pub trials: u64,
    /// Relative perturbation `p` of each Table 1 symbol.
    pub perturb: f64,
    /// Seed `S`.
    pub seed: u64,
}

/// What to sweep.
#[derive(Debug, Clone)]
pub struct SweepSpec {
    /// The variant the grid modifies (default: the controller that ran).
    pub base: Option<Variant>,
    /// Grid axes (cartesian product; none: the base alone).
    pub grid: Vec<GridAxis>,
    /// Monte Carlo over the plant, if any.
    pub monte_carlo: Option<MonteCarlo>,
}

/// Refuses a grid that names a key twice or repeats a value (duplicate variants).
pub fn check_grid(grid: &[GridAxis]) -> Result<()> {
    for (i, a) in grid.iter().enumerate() {
        if grid[..i].iter().any(|b| b.key == a.key) {
            return Err(ReplayError::input(
                format!("--grid {}=…", a.key),
                format!(
                    "key `{}` is given twice: give all its values in one --grid",
                    a.key
                ),
            ));
        }
        for (j, x) in a.values.iter().enumerate() {
            if a.values[..j].iter().any(|y| y.to_bits() == x.to_bits()) {
                return Err(ReplayError::input(
                    format!("--grid {}=…", a.key),
                    format!(
                        "value {} of `{}` is given twice",
                        crate::variants::short_num(*x),
                        a.key
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Refuses a grid key that the base variant (`--controller`) already fixes: the grid
/// would silently replace it.
pub fn check_grid_base(base: &Variant, grid: &[GridAxis]) -> Result<()> {
    for a in grid {
        if let Some((_, x)) = base.spec.overrides.iter().find(|(k, _)| *k == a.key) {
            return Err(ReplayError::input(
                format!("--grid {}=…", a.key),
                format!(
                    "key `{}` is already fixed by {} ({}={}): give it in the grid or in the \
                     controller, not both",
                    a.key,
                    base.origin,
                    a.key,
                    crate::variants::short_num(*x)
                ),
            ));
        }
    }
    Ok(())
}

/// The variants of the grid, in order (the last axis varies fastest).
pub fn grid_variants(base: &Variant, grid: &[GridAxis]) -> Vec<Variant> {
    let mut out = vec![base.clone()];
    for axis in grid {
        let mut next = Vec::with_capacity(out.len() * axis.values.len());
        for v in &out {
            for x in &axis.values {
                next.push(v.with_override(&axis.key, *x));
            }
        }
        out = next;
    }
    out
}

/// The scale factors of Monte Carlo trial `trial`.
pub fn trial_factors(mc: &MonteCarlo, trial: u64) -> [f64; 18] {
    let mut rng = Rng::stream(mc.seed, trial);
    let choices = [1.0 - mc.perturb, 1.0, 1.0 + mc.perturb];
    let mut f = [1.0; 18];
    for x in &mut f {
        *x = choices[rng.below(3) as usize];
    }
    f
}

/// The plants of the sweep's trials.
pub fn trial_plants(rec: &Recording, mc: Option<&MonteCarlo>) -> Result<Vec<PlantSetup>> {
    let nominal = PlantSetup::from_recording(rec)?;
    Ok(match mc {
        None => vec![nominal],
        Some(mc) => (0..mc.trials)
            .map(|i| {
                let mut s = nominal;
                let f = trial_factors(mc, i);
                s.params.actuator = s.params.actuator.scaled(&f);
                if let Some(c) = s.compressible.as_mut() {
                    c.actuator = c.actuator.scaled(&f);
                }
                s.seed = mc.seed.wrapping_add(i);
                s
            })
            .collect(),
    })
}

/// A variant's result over all trials.
#[derive(Debug, Clone)]
pub struct VariantResult {
    /// The variant (its label is the spec text).
    pub variant: Variant,
    /// Its controller's identity.
    pub identity: Identity,
    /// Whether it is the controller that ran.
    pub is_baseline: bool,
    /// Runs (trials).
    pub runs: usize,
    /// Runs in which the variant itself reached the sliding band in every scored segment.
    pub reached: usize,
    /// Mean over reaching runs of the run's mean `sigma_rms` (baseline window) [rad].
    pub sigma_rms_mean: Option<f64>,
    /// Standard deviation of it over those runs [rad].
    pub sigma_rms_std: Option<f64>,
    /// The worst run's [rad].
    pub sigma_rms_worst: Option<f64>,
    /// Mean `t_reach` over reaching runs [s].
    pub t_reach_mean: Option<f64>,
    /// Mean `t_sliding` over the runs that slide to the end of every scored segment [s].
    pub t_sliding_mean: Option<f64>,
    /// Mean `final_error` over all runs [rad].
    pub final_error_mean: Option<f64>,
    /// Mean `overshoot` over all runs [rad].
    pub overshoot_mean: Option<f64>,
    /// Mean `u_tv` over all runs.
    pub u_tv_mean: Option<f64>,
    /// `sigma_rms_mean` over the baseline's.
    pub ratio_to_baseline: Option<f64>,
}

/// The result of a sweep, best variant first.
#[derive(Debug, Clone)]
pub struct SweepReport {
    /// The log.
    pub file: String,
    /// Which plant the runs used (before any Monte Carlo perturbation).
    pub plant: String,
    /// Grid keys, for CSV columns.
    pub keys: Vec<String>,
    /// Trials per variant.
    pub trials: usize,
    /// The Monte Carlo settings, if any.
    pub monte_carlo: Option<MonteCarlo>,
    /// Results, best first.
    pub results: Vec<VariantResult>,
}

fn mean(xs: &[f64]) -> Option<f64> {
    (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
}

fn aggregate(
    variant: Variant,
    identity: Identity,
    is_baseline: bool,
    runs: &[Vec<SegmentScores>],
) -> VariantResult {
    let per_run: Vec<Option<f64>> = runs
        .iter()
        .map(|s| mean_over_segments(s, |x| x.sigma_rms))
        .collect();
    let ok: Vec<f64> = per_run.iter().flatten().copied().collect();
    let m = mean(&ok);
    let std = m.map(|m| (ok.iter().map(|x| (x - m).powi(2)).sum::<f64>() / ok.len() as f64).sqrt());
    let t_reach: Vec<f64> = runs
        .iter()
        .filter_map(|s| mean_over_segments(s, |x| x.t_reach))
        .collect();
    let t_sliding: Vec<f64> = runs
        .iter()
        .filter_map(|s| mean_over_segments(s, |x| x.t_sliding))
        .collect();
    let all = |f: fn(&SegmentScores) -> f64| -> Vec<f64> {
        runs.iter()
            .filter_map(|s| mean_over_segments(s, |x| Some(f(x))))
            .collect()
    };
    VariantResult {
        variant,
        identity,
        is_baseline,
        runs: runs.len(),
        reached: runs.iter().filter(|s| reached_every_segment(s)).count(),
        sigma_rms_mean: m,
        sigma_rms_std: std,
        sigma_rms_worst: ok.iter().copied().reduce(f64::max),
        t_reach_mean: mean(&t_reach),
        t_sliding_mean: mean(&t_sliding),
        final_error_mean: mean(&all(|x| x.final_error)),
        overshoot_mean: mean(&all(|x| x.overshoot)),
        u_tv_mean: mean(&all(|x| x.u_tv)),
        ratio_to_baseline: None,
    }
}

fn progress(len: u64, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs {elapsed} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// Runs the sweep. `show_progress` draws a progress bar on stderr (only when it is a
/// terminal).
pub fn run_sweep(rec: &Recording, spec: &SweepSpec, show_progress: bool) -> Result<SweepReport> {
    check_grid(&spec.grid)?;
    let base_ctl = baseline_controller(rec)?;
    let base_params = rec.base_params;
    // The controller that ran: the baseline every run is windowed and compared on.
    let ran = Variant {
        label: format!(
            "{}@{}",
            base_ctl.identity().name,
            base_ctl.identity().version
        ),
        origin: format!("{}: metadata key `controller`", rec.file()),
        spec: controller::ControllerSpec {
            name: base_ctl.identity().name.clone(),
            version: base_ctl.identity().version,
            overrides: Vec::new(),
        },
    };
    let base_variant = spec.base.clone().unwrap_or_else(|| ran.clone());
    check_grid_base(&base_variant, &spec.grid)?;
    let variants = grid_variants(&base_variant, &spec.grid);
    let mut built: Vec<(Variant, Smc)> = Vec::with_capacity(variants.len());
    for v in variants {
        let c = v.build(&base_params)?;
        closed::check_period(rec, &c, &v.label)?;
        built.push((v, c));
    }
    let plants = trial_plants(rec, spec.monte_carlo.as_ref())?;
    let same = |c: &Smc| {
        let (a, b) = (c.identity(), base_ctl.identity());
        a.name == b.name && a.version == b.version && a.params_hash == b.params_hash
    };
    let others: Vec<usize> = (0..built.len()).filter(|&i| !same(&built[i].1)).collect();
    let total = plants.len() * (1 + others.len());
    let bar = progress(total as u64, show_progress);

    // Phase 1: the baseline on every trial plant gives the windows.
    let base_runs: Vec<Result<BaselineRun>> = plants
        .par_iter()
        .map(|setup| {
            let mut c = base_ctl.clone();
            let trace = closed::counterfactual(rec, setup, &mut c)?;
            let cols = Columns::from_trace(&trace, c.params().h).with_engaged(rec.ticks());
            bar.inc(1);
            Ok((cols.reach_ticks(), cols.score_own()))
        })
        .collect();
    let mut windows = Vec::with_capacity(plants.len());
    let mut base_scores = Vec::with_capacity(plants.len());
    for r in base_runs {
        let (w, s) = r?;
        windows.push(w);
        base_scores.push(s);
    }

    // Phase 2: every other variant on every trial plant.
    let jobs: Vec<(usize, usize)> = others
        .iter()
        .flat_map(|&v| (0..plants.len()).map(move |t| (v, t)))
        .collect();
    let results: Vec<Result<Vec<SegmentScores>>> = jobs
        .par_iter()
        .map(|&(v, t)| {
            let mut c = built[v].1.clone();
            let trace = closed::counterfactual(rec, &plants[t], &mut c)?;
            let cols = Columns::from_trace(&trace, c.params().h).with_engaged(rec.ticks());
            bar.inc(1);
            Ok(cols.score_in_window(&windows[t]))
        })
        .collect();
    bar.finish_and_clear();
    let mut per_variant: Vec<Vec<Vec<SegmentScores>>> = vec![Vec::new(); built.len()];
    for (r, &(v, _)) in results.into_iter().zip(&jobs) {
        per_variant[v].push(r?);
    }

    let mut out = Vec::with_capacity(built.len() + 1);
    let base_result = aggregate(ran, base_ctl.identity().clone(), true, &base_scores);
    let base_mean = base_result.sigma_rms_mean;
    let mut base_listed = false;
    for (i, (v, c)) in built.iter().enumerate() {
        let mut r = if same(c) {
            base_listed = true;
            let mut r = base_result.clone();
            r.variant = v.clone();
            r
        } else {
            aggregate(v.clone(), c.identity().clone(), false, &per_variant[i])
        };
        r.ratio_to_baseline = ratio(r.sigma_rms_mean, base_mean);
        out.push(r);
    }
    if !base_listed {
        let mut r = base_result;
        r.variant.label = format!("baseline ({})", spec_text(&r.variant.spec));
        r.ratio_to_baseline = ratio(base_mean, base_mean);
        out.push(r);
    }
    out.sort_by(|a, b| {
        (a.runs - a.reached)
            .cmp(&(b.runs - b.reached))
            .then_with(|| {
                let x = a.sigma_rms_mean.unwrap_or(f64::INFINITY);
                let y = b.sigma_rms_mean.unwrap_or(f64::INFINITY);
                x.total_cmp(&y)
            })
    });
    Ok(SweepReport {
        file: rec.file().to_string(),
        plant: rec.plant_description(),
        keys: spec.grid.iter().map(|a| a.key.clone()).collect(),
        trials: plants.len(),
        monte_carlo: spec.monte_carlo,
        results: out,
    })
}

/// A baseline run on one trial plant: its reaching ticks (the window) and scores.
type BaselineRun = (Vec<Option<usize>>, Vec<SegmentScores>);

fn override_of(v: &Variant, key: &str) -> Option<f64> {
    v.spec
        .overrides
        .iter()
        .rev()
        .find(|(k, _)| k == key)
        .map(|(_, x)| *x)
}

/// The result table as text.
pub fn report_text(r: &SweepReport) -> String {
    use scores::table::{num, render};
    let mut s = format!(
        "{}: {} variant(s) x {} trial(s){}, scored on the baseline's window, best first\nplant: {}\n",
        r.file,
        r.results.len(),
        r.trials,
        r.monte_carlo.map_or(String::new(), |mc| format!(
            " (Monte Carlo: plant Table 1 symbols scaled by 1±{}, seed {})",
            mc.perturb, mc.seed
        )),
        r.plant
    );
    let rows: Vec<Vec<String>> = r
        .results
        .iter()
        .enumerate()
        .map(|(i, v)| {
            vec![
                (i + 1).to_string(),
                v.variant.label.clone(),
                v.identity.label(),
                format!("{}/{}", v.reached, v.runs),
                num(v.sigma_rms_mean),
                v.ratio_to_baseline
                    .map_or("-".into(), |x| format!("{x:.3}")),
                num(v.sigma_rms_std),
                num(v.sigma_rms_worst),
                num(v.t_reach_mean),
                num(v.t_sliding_mean),
                num(v.final_error_mean),
                num(v.overshoot_mean),
                num(v.u_tv_mean),
            ]
        })
        .collect();
    s.push_str(&render(
        &[
            "rank",
            "variant",
            "controller",
            "reached",
            "sigma_rms",
            "x base",
            "std",
            "worst",
            "t_reach",
            "t_slide",
            "final_err",
            "overshoot",
            "u_tv",
        ],
        &rows,
    ));
    s
}

/// The result table as JSON (an array, best first).
pub fn report_json(r: &SweepReport) -> serde_json::Value {
    let o = |x: Option<f64>| x.map_or(serde_json::Value::Null, json_num);
    serde_json::Value::Array(
        r.results
            .iter()
            .enumerate()
            .map(|(i, v)| {
                serde_json::json!({
                    "rank": i + 1,
                    "file": r.file,
                    "variant": v.variant.label,
                    "plant": r.plant,
                    "baseline": v.is_baseline,
                    "controller": {
                        "name": v.identity.name,
                        "version": v.identity.version,
                        "params_hash": v.identity.params_hash,
                        "overrides": v.variant.overrides_json(),
                    },
                    "runs": v.runs,
                    "reached": v.reached,
                    "sigma_rms_mean": o(v.sigma_rms_mean),
                    "sigma_rms_std": o(v.sigma_rms_std),
                    "sigma_rms_worst": o(v.sigma_rms_worst),
                    "ratio_to_baseline": o(v.ratio_to_baseline),
                    "t_reach_mean": o(v.t_reach_mean),
                    "t_sliding_mean": o(v.t_sliding_mean),
                    "final_error_mean": o(v.final_error_mean),
                    "overshoot_mean": o(v.overshoot_mean),
                    "u_tv_mean": o(v.u_tv_mean),
                })
            })
            .collect(),
    )
}

/// CSV field, quoted when needed.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The result table as CSV: one row per variant, best first, one column per grid key.
pub fn report_csv(r: &SweepReport) -> String {
    let o = |x: Option<f64>| x.map_or(String::new(), crate::variants::short_num);
    let mut head = vec![
        "rank".to_string(),
        "variant".into(),
        "name".into(),
        "version".into(),
        "params_hash".into(),
        "baseline".into(),
    ];
    head.extend(r.keys.iter().cloned());
    head.extend(
        [
            "runs",
            "reached",
            "sigma_rms_mean",
            "sigma_rms_std",
            "sigma_rms_worst",
            "ratio_to_baseline",
            "t_reach_mean",
            "t_sliding_mean",
            "final_error_mean",
            "overshoot_mean",
            "u_tv_mean",
        ]
        .map(String::from),
    );
    let mut s = head
        .iter()
        .map(|h| csv_field(h))
        .collect::<Vec<_>>()
        .join(",");
    s.push('\n');
    for (i, v) in r.results.iter().enumerate() {
        let mut row = vec![
            (i + 1).to_string(),
            csv_field(&v.variant.label),
            csv_field(&v.identity.name),
            v.identity.version.to_string(),
            v.identity.params_hash.clone(),
            v.is_baseline.to_string(),
        ];
        for k in &r.keys {
            row.push(o(override_of(&v.variant, k)));
        }
        row.extend([
            v.runs.to_string(),
            v.reached.to_string(),
            o(v.sigma_rms_mean),
            o(v.sigma_rms_std),
            o(v.sigma_rms_worst),
            o(v.ratio_to_baseline),
            o(v.t_reach_mean),
            o(v.t_sliding_mean),
            o(v.final_error_mean),
            o(v.overshoot_mean),
            o(v.u_tv_mean),
        ]);
        s.push_str(&row.join(","));
        s.push('\n');
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    #[test]
    fn grids_and_perturbations() {
        let g = parse_grid("td_hat=0.2, 0.3,0.4").unwrap();
        assert_eq!(g.values, vec![0.2, 0.3, 0.4]);
        assert!(parse_grid("td_hat").is_err());
        let e = parse_grid("td_hat=0.2,x").unwrap_err().to_string();
        assert!(e.contains("`x`") && e.contains("td_hat"), "{e}");
        assert_eq!(parse_perturb("15%").unwrap(), 0.15);
        assert_eq!(parse_perturb("0.15").unwrap(), 0.15);
        assert!(parse_perturb("150%").is_err());
        assert!(parse_perturb("abc").is_err());

        let base = Variant::parse("smc@1").unwrap();
        let vs = grid_variants(
            &base,
            &[
                parse_grid("td_hat=0.2,0.3").unwrap(),
                parse_grid("h=1,2,3").unwrap(),
            ],
        );
        assert_eq!(vs.len(), 6);
        assert_eq!(vs[1].label, "smc@1,td_hat=0.2,h=2");
        assert_eq!(grid_variants(&base, &[]).len(), 1);
    }

    #[test]
    fn repeated_grid_keys_and_values_are_refused() {
        let a = parse_grid("td_hat=0.2,0.3").unwrap();
        let b = parse_grid("td_hat=0.4").unwrap();
        let e = check_grid(&[a.clone(), b]).unwrap_err().to_string();
        assert!(e.contains("td_hat") && e.contains("twice"), "{e}");
        let e = check_grid(&[parse_grid("h=1,1.0").unwrap()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("twice"), "{e}");
        assert!(check_grid(&[a, parse_grid("h=1,2").unwrap()]).is_ok());
        // -0 is 0: the same variant twice.
        let z = parse_grid("td_hat=0,-0").unwrap();
        assert_eq!(z.values[1].to_bits(), 0.0f64.to_bits());
        let e = check_grid(&[z]).unwrap_err().to_string();
        assert!(e.contains("value 0 of `td_hat` is given twice"), "{e}");
        // A key the controller already fixes is not silently replaced by the grid.
        let base = Variant::parse("smc@1,td_hat=0.4").unwrap();
        let e = check_grid_base(&base, &[parse_grid("td_hat=0.3,0.5").unwrap()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`td_hat` is already fixed by --controller smc@1,td_hat=0.4"),
            "{e}"
        );
        assert!(check_grid_base(&base, &[parse_grid("h=1,2").unwrap()]).is_ok());
    }

    #[test]
    fn labels_print_short_numbers() {
        let base = Variant::parse("smc@1").unwrap();
        let v = base
            .with_override("v_max", 1e300)
            .with_override("h", 0.1 + 0.2);
        assert_eq!(v.label, "smc@1,v_max=1e300,h=0.30000000000000004");
        assert_eq!(base.with_override("h", 2.0).label, "smc@1,h=2");
        assert_eq!(base.with_override("h", 1e-7).label, "smc@1,h=1e-7");
    }

    #[test]
    fn trial_factors_are_seeded_and_discrete() {
        let mc = MonteCarlo {
            trials: 10,
            perturb: 0.15,
            seed: 7,
        };
        assert_eq!(trial_factors(&mc, 3), trial_factors(&mc, 3));
        assert_ne!(trial_factors(&mc, 3), trial_factors(&mc, 4));
        for f in trial_factors(&mc, 5) {
            assert!([0.85, 1.0, 1.15].contains(&f), "{f}");
        }
    }

    #[test]
    fn csv_quotes() {
        assert_eq!(csv_field("a,b"), "\"a,b\"");
        assert_eq!(csv_field("plain"), "plain");
    }
}
