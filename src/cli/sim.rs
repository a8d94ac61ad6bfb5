//! `excavlog sim` (one simulated trial, or the paper's studies in parallel) and
//! `excavlog score` (SPEC §7 scores of any log).

use super::replay::emit;
use anyhow::{bail, Context, Result};
use clap::Args;
use controller::Controller;
use indicatif::{ProgressBar, ProgressStyle};
use plant::{study, Pose, Scenario, SetpointStep, Setting};
use rayon::prelude::*;
use runlog::{score_trace, write_trace, LogRun};
use schema::RunKind;
use scores::{table, SegmentScores};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `excavlog sim`.
#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct SimArgs {
    /// Pose of the front attachment: extended, flexed or custom (the config's inertias).
    #[arg(long, value_parser = Pose::parse)]
    pose: Option<Pose>,
    /// Inertia setting of the controller: A, B or C.
    #[arg(long, value_parser = Setting::parse)]
    setting: Option<Setting>,
    /// Predictor look-ahead Td_hat [s] (0 disables the predictor), 0 to 10.
    #[arg(long = "td-hat", value_parser = td_hat_arg)]
    td_hat: Option<f64>,
    /// Switching-surface time constant H [s], > 0 and at most 1000.
    #[arg(long, value_parser = h_arg)]
    h: Option<f64>,
    /// Set-point [degrees], at most 5729 either way.
    #[arg(long = "pd-deg", value_parser = super::args::set_point_deg)]
    pd_deg: Option<f64>,
    /// Duration [s], > 0 and at most 1 000 000 periods (the trace is kept in memory).
    #[arg(long, value_parser = duration_arg)]
    duration: Option<f64>,
    /// The simulated machine: paper-swing (the reference plant, default) or
    /// swing-compressible (compressible oil, spool dynamics, friction; `plant/README.md`).
    #[arg(long, value_parser = plant::MachineKind::parse)]
    machine: Option<plant::MachineKind>,
    /// The machine's true valve deadtime T_d [s], 0 to 10.
    #[arg(long = "plant-td", value_parser = super::args::deadtime)]
    plant_td: Option<f64>,
    /// Seed of the sensor noise (and of the robustness study's draws).
    #[arg(long)]
    seed: Option<u64>,
    /// Controller version and overrides, NAME@VERSION[,KEY=VALUE...] (default smc@1).
    #[arg(long)]
    controller: Option<String>,
    /// Scenario file (TOML); the flags above override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run a study instead of one trial: `settings` (Figs. 8/9) or `robustness` (Fig. 10).
    #[arg(long)]
    study: Option<String>,
    /// Trials per pose of the robustness study, 1 to 10000.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=MAX_TRIALS))]
    trials: u64,
    /// Output: a .mcap file for one trial, a directory for a study.
    #[arg(long)]
    out: PathBuf,
}

/// Most trials per pose of the robustness study (`--trials`).
const MAX_TRIALS: u64 = 10_000;

/// Parses a finite number for the scenario field `key` (named in the error, as the
/// scenario file spells it).
fn finite(s: &str, key: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("`{key}` must be a finite number")),
    }
}

/// `--td-hat`: 0 to 10 s (the controller also bounds it to 10000 periods).
fn td_hat_arg(s: &str) -> Result<f64, String> {
    let v = finite(s, "td_hat")?;
    if (0.0..=10.0).contains(&v) {
        Ok(v)
    } else {
        Err("`td_hat` must be between 0 and 10 s".into())
    }
}

/// `--h`: > 0 and at most 1000 s.
fn h_arg(s: &str) -> Result<f64, String> {
    let v = finite(s, "h")?;
    if v > 0.0 && v <= 1000.0 {
        Ok(v)
    } else {
        Err("`h` must be > 0 and at most 1000 s".into())
    }
}

/// `--duration`: > 0 and at most 30 days; the scenario then bounds it to
/// [`plant::limits::MAX_TICKS`] periods.
fn duration_arg(s: &str) -> Result<f64, String> {
    let v = finite(s, "duration")?;
    if v > 0.0 && v <= plant::limits::TIME_MAX {
        Ok(v)
    } else {
        Err(format!(
            "`duration` must be a time > 0 and at most {} s (30 days), and at most {} \
             periods (the trace is kept in memory)",
            plant::limits::TIME_MAX,
            plant::limits::MAX_TICKS
        ))
    }
}

/// Arguments of `excavlog score`.
#[derive(Debug, Args)]
pub struct ScoreArgs {
    /// Logs to score.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Print a JSON array, one object per run segment.
    #[arg(long)]
    json: bool,
}

/// Loads the scenario from `--config` (or the default) and applies the flags.
fn scenario_from(a: &SimArgs) -> Result<Scenario> {
    let mut s = match &a.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading scenario file {}", path.display()))?;
            Scenario::from_toml_str(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => Scenario::default(),
    };
    if let Some(p) = a.pose {
        s.pose = p;
    }
    if let Some(x) = a.setting {
        s.setting = x;
        s.m_c = None;
        s.m_p = None;
    }
    if let Some(x) = a.td_hat {
        s.td_hat = x;
    }
    if let Some(x) = a.h {
        s.h = x;
    }
    if let Some(deg) = a.pd_deg {
        s.setpoints = vec![SetpointStep {
            t: 0.0,
            p_d: deg.to_radians(),
        }];
    }
    if let Some(x) = a.duration {
        s.duration = x;
    }
    if let Some(m) = a.machine {
        // The flag picks the machine; a config's settings for another model do not apply.
        if m != s.machine.model {
            s.machine = plant::MachineSpec {
                model: m,
                ..plant::MachineSpec::default()
            };
        }
    }
    if let Some(x) = a.plant_td {
        s.set_deadtime(x);
    }
    if let Some(x) = a.seed {
        s.seed = x;
    }
    if let Some(c) = &a.controller {
        s.controller = c.clone();
    }
    if a.config.is_none() {
        s.name = format!(
            "{}-{:?}-td{:.0}",
            s.pose.name(),
            s.setting,
            s.td_hat * 1000.0
        );
        if s.machine.model != plant::MachineKind::PaperSwing {
            s.name = format!("{}-{}", s.name, s.machine.model.name());
        }
    }
    // The error names the field (`scenario: …`); a controller error also the flag.
    s.validate().map_err(|e| match (&e, &a.controller) {
        (plant::ScenarioError::Controller(_), Some(c)) => {
            anyhow::Error::new(e).context(format!("--controller {c}"))
        }
        _ => anyhow::Error::new(e),
    })?;
    Ok(s)
}

/// Simulates `s`, writes its log to `out`, and returns its scores.
fn simulate_to(s: &Scenario, out: &Path) -> Result<Vec<SegmentScores>> {
    let ctl = s.build_controller()?;
    let identity = ctl.identity().clone();
    let trace = plant::simulate(s)?;
    write_trace(out, s, &identity, &trace, RunKind::Sim)
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(score_trace(&trace, s.h))
}

/// `excavlog sim`.
pub fn run_sim(a: SimArgs) -> Result<ExitCode> {
    match a.study.as_deref() {
        None => {
            let s = scenario_from(&a)?;
            if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating output directory {}", dir.display()))?;
            }
            let sc = simulate_to(&s, &a.out)?;
            print_table(&[(a.out.display().to_string(), sc)])?;
            Ok(ExitCode::SUCCESS)
        }
        Some(kind) => {
            let base = scenario_from(&a)?;
            let scenarios: Vec<Scenario> = match kind {
                "settings" => study::settings_grid()
                    .into_iter()
                    .map(|mut s| {
                        s.plant.td = base.plant.td;
                        s.machine = base.machine;
                        s.controller = base.controller.clone();
                        s
                    })
                    .collect(),
                "robustness" if base.machine.model != plant::MachineKind::PaperSwing => bail!(
                    "--study robustness varies paper-swing's Table 1 symbols (Fig. 10): it runs on \
                     paper-swing only, not on {}",
                    base.machine.model.name()
                ),
                "robustness" => study::robustness(a.trials, base.seed)
                    .into_iter()
                    .map(|(s, _)| s)
                    .collect(),
                other => bail!("unknown study `{other}` (expected settings or robustness)"),
            };
            std::fs::create_dir_all(&a.out)
                .with_context(|| format!("creating output directory {}", a.out.display()))?;
            let bar = ProgressBar::new(scenarios.len() as u64);
            bar.set_style(
                ProgressStyle::with_template("{bar:40} {pos}/{len} trials {elapsed} eta {eta}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            let results: Vec<Result<(String, Vec<SegmentScores>)>> = scenarios
                .par_iter()
                .map(|s| {
                    let path = a.out.join(format!("{}.mcap", s.name));
                    let r = simulate_to(s, &path).map(|sc| (path.display().to_string(), sc));
                    bar.inc(1);
                    r
                })
                .collect();
            bar.finish_and_clear();
            let mut rows = Vec::new();
            for r in results {
                rows.push(r?);
            }
            print_table(&rows)?;
            let json = scores_json(&rows);
            let summary = a.out.join("scores.json");
            std::fs::write(&summary, serde_json::to_string_pretty(&json)?)
                .with_context(|| format!("writing {}", summary.display()))?;
            emit(&format!(
                "{} logs and scores.json written to {}\n",
                rows.len(),
                a.out.display()
            ))?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// The `--json` form: one object per (file, segment) with exactly the SPEC §7 keys.
fn scores_json(rows: &[(String, Vec<SegmentScores>)]) -> serde_json::Value {
    let mut arr = Vec::new();
    for (file, segs) in rows {
        for s in segs {
            let mut obj = serde_json::Map::new();
            obj.insert("file".into(), file.clone().into());
            obj.insert("segment".into(), s.segment.into());
            for (k, v) in s.fields() {
                let val = match (k, v) {
                    ("u_sign_changes", _) => serde_json::Value::from(s.u_sign_changes),
                    (_, Some(x)) if x.is_finite() => serde_json::Value::from(x),
                    _ => serde_json::Value::Null,
                };
                obj.insert(k.into(), val);
            }
            arr.push(serde_json::Value::Object(obj));
        }
    }
    serde_json::Value::Array(arr)
}

fn print_table(rows: &[(String, Vec<SegmentScores>)]) -> Result<()> {
    let mut headers = vec!["file"];
    headers.extend(SegmentScores::TABLE_HEADERS);
    let mut out = Vec::new();
    for (file, segs) in rows {
        for s in segs {
            let mut r = vec![file.clone()];
            r.extend(s.table_row());
            out.push(r);
        }
    }
    emit(&table::render(&headers, &out))
}

/// `excavlog score`: every file is tried; a bad one is reported and makes the exit code 2.
pub fn run_score(a: ScoreArgs) -> Result<ExitCode> {
    let mut rows = Vec::new();
    let mut failed = false;
    for f in &a.files {
        match LogRun::open(f).and_then(|r| r.scores()) {
            Ok(sc) => rows.push((f.display().to_string(), sc)),
            Err(e) => {
                eprintln!("error: {:#}", anyhow::Error::from(e));
                failed = true;
            }
        }
    }
    if a.json {
        emit(&format!(
            "{}\n",
            serde_json::to_string_pretty(&scores_json(&rows))?
        ))?;
    } else if !rows.is_empty() {
        print_table(&rows)?;
    }
    Ok(if failed {
        ExitCode::from(2)
    } else {
        ExitCode::SUCCESS
    })
}
