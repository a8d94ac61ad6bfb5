//! Command-line entry points of the analysis subcommands: clap argument structs and one
//! `run_*` function each, which the `excavlog` binary dispatches to.
//!
//! Exit codes (as everywhere in excavlog): 0 success; 2 an error, printed once by the
//! binary with its causes. `export` keeps going past a log it cannot read (the others are
//! exported) and still exits 2 naming each bad file; `view`, `report` and `identify`
//! write nothing when any input is bad.

use analysis::error::{describe, AnalysisError};
use analysis::export::export_run;
use analysis::identify::plant_fit::FitParam;
use analysis::identify::{identify, DeadtimeOptions};
use analysis::load::{open_logs, LoadedRun};
use analysis::view::{view, Sink};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `excavlog export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Logs to export (simulated, recorded or replayed), or directories of `*.mcap`.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Output directory of the Parquet dataset (`table/run_id=…/part-0.parquet`).
    #[arg(long, value_name = "DIR")]
    pub parquet: PathBuf,
    /// Export only this process's part of the logs (by a hash of their file names) and
    /// write DIR/_export-K-of-N.json for `excavlog merge`: K/N (1-based), or auto
    /// (JOB_COMPLETION_INDEX with JOB_COMPLETIONS, SLURM_ARRAY_TASK_ID with
    /// SLURM_ARRAY_TASK_COUNT, or EXCAVLOG_SHARD=K/N).
    #[arg(long, value_name = "K/N|auto")]
    pub shard: Option<String>,
}

/// Arguments of `excavlog view`.
#[derive(Debug, Args)]
pub struct ViewArgs {
    /// Logs to show, each under its own entity path.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Save the recording to this `.rrd` file.
    #[arg(long, value_name = "OUT.rrd", conflicts_with = "spawn")]
    pub save: Option<PathBuf>,
    /// Stream to a Rerun Viewer started from `rerun` on PATH (the default without --save).
    #[arg(long)]
    pub spawn: bool,
    /// Also show each run's replayed baseline (the controller that ran, closed loop on
    /// replay's plant) as the run `<run>-replayed`; the replayed logs are written to
    /// `OUT.rrd.replay/` beside `--save` (a temporary directory when streaming).
    #[arg(long)]
    pub replay: bool,
    /// With --replay: replay on this plant file instead of each log's own plant.
    #[arg(long, value_name = "FILE", requires = "replay")]
    pub plant: Option<PathBuf>,
}

/// Arguments of `excavlog report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Logs to report on; several are also overlaid.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Output directory (`index.html` and PNG figures).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Overlay each run with its replayed baseline (the controller that ran, closed loop
    /// on replay's plant), with the plant's fidelity; the replayed logs go to
    /// `DIR/replay-<run>/`.
    #[arg(long)]
    pub replay: bool,
    /// With --replay: replay on this plant file instead of each log's own plant.
    #[arg(long, value_name = "FILE", requires = "replay")]
    pub plant: Option<PathBuf>,
}

/// The plant file of `--plant`, read and checked.
fn plant_file(p: &Option<PathBuf>) -> Result<Option<(PathBuf, runlog::plant_file::PlantFile)>> {
    Ok(match p {
        Some(p) => Some((p.clone(), runlog::plant_file::PlantFile::load(p)?)),
        None => None,
    })
}

/// Arguments of `excavlog identify`. Exit codes: 0 identified; 3 the log does not pin
/// the deadtime down ("not identifiable from this log", the reason printed, and in
/// `--json` `identifiable: false` with `verdict`); 2 an error.
#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// The log.
    pub file: PathBuf,
    /// Print JSON (keys `identifiable`, `verdict`, `td_estimate`, `td_uncertainty`,
    /// `td_interval`, `td_hat_suggested`, `fit`, `predictor`, …).
    #[arg(long)]
    pub json: bool,
    /// Largest deadtime searched [s].
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    pub max_delay: f64,
    /// Confidence level of the interval (between 0.5 and 0.999).
    #[arg(long, default_value_t = 0.95, value_name = "P")]
    pub level: f64,
    /// Widest interval half-width still called identified [s].
    #[arg(long, default_value_t = 0.02, value_name = "S")]
    pub max_half_width: f64,
    /// Free parameters of the plant fit, comma-separated (`td` required; also `bias`,
    /// `j_up`, `j_cab`, `k_s`, `d_s`, `k_l`, `d_l`, `w0`).
    #[arg(long, default_value = "td,bias", value_name = "LIST")]
    pub fit: String,
}

/// Arguments of `excavlog calibrate`. Exit codes: 0 calibrated (warnings, if any, on
/// stderr and in the file); 2 an error (nothing written).
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// The recorded trials (one or more), fitted together.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// The plant file to write (TOML; whole or not at all).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Free parameters, comma-separated (`td` required; also `bias`, `j_up`, `j_cab`,
    /// `k_s`, `d_s`, `k_l`, `d_l`, `w0`, `coulomb_friction`, `viscous_friction`, and for
    /// swing-compressible `bulk_modulus`).
    #[arg(long, default_value = "td,bias,j_up", value_name = "LIST")]
    pub params: String,
    /// The model fitted: paper-swing (replay's built-in plant, default) or
    /// swing-compressible (the plant file then makes replay run that model).
    #[arg(long, default_value = "paper-swing", value_parser = plant::MachineKind::parse)]
    pub model: plant::MachineKind,
    /// Largest deadtime searched [s].
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    pub max_delay: f64,
    /// Print JSON (keys `plant_file`, `fit`, `latency`, `latency_added`, `warnings`)
    /// instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// The free parameters of a comma-separated `list` (`flag` names it in errors).
fn fit_params(list: &str, flag: &str) -> Result<Vec<FitParam>> {
    let mut free = Vec::new();
    for name in list.split(',') {
        let p = FitParam::parse(name).map_err(|e| anyhow::anyhow!("{flag}: {e}"))?;
        if free.contains(&p) {
            bail!("{flag}: `{}` given twice", p.name());
        }
        free.push(p);
    }
    if !free.contains(&FitParam::Td) {
        bail!("{flag} must include `td` (the deadtime), got {list:?}");
    }
    Ok(free)
}

/// `excavlog calibrate`.
pub fn run_calibrate(a: CalibrateArgs) -> Result<ExitCode> {
    use std::fmt::Write as _;
    let free = fit_params(&a.params, "--params")?;
    if !(a.max_delay.is_finite() && a.max_delay > 0.0 && a.max_delay <= 10.0) {
        bail!("--max-delay must be in (0, 10] s, got {}", a.max_delay);
    }
    for log in &a.logs {
        super::distinct_output(log, &a.out, "calibrate")?;
    }
    let runs = load_strict(&a.logs)?;
    let opts = analysis::calibrate::CalibrateOptions {
        model: a.model,
        free,
        td_max: a.max_delay,
        ..Default::default()
    };
    let cal = analysis::calibrate::calibrate(&runs, &opts).map_err(flat)?;
    cal.plant_file.write(&a.out)?;
    for w in &cal.warnings {
        eprintln!("warning: {w}");
    }
    if a.json {
        emit(&format!("{}\n", serde_json::to_string_pretty(&cal)?))?;
        return Ok(ExitCode::SUCCESS);
    }
    let f = &cal.fit;
    let mut t = String::new();
    writeln!(
        t,
        "calibrated {} on {} log{} ({} ticks): velocity residual RMS {:.3e} rad/s at the start values, {:.3e} after the deadtime grid, {:.3e} after the fit; R² {:.4}",
        a.model.name(),
        runs.len(),
        if runs.len() == 1 { "" } else { "s" },
        f.samples,
        f.rms_start,
        f.rms_before,
        f.rms_after,
        f.r_squared
    )?;
    writeln!(
        t,
        "  {:<6} {:>14} {:>14} {:>12}",
        "param", "start", "estimate", "std error"
    )?;
    for e in &f.params {
        writeln!(
            t,
            "  {:<6} {:>14.6e} {:>14.6e} {:>12.3e}",
            e.name, e.start, e.value, e.std_error
        )?;
    }
    if f.params.len() > 1 {
        writeln!(t, "  correlations:")?;
        for (i, row) in f.correlation.iter().enumerate() {
            let cells: Vec<String> = row.iter().map(|c| format!("{c:+.3}")).collect();
            writeln!(t, "  {:<6} {}", f.params[i].name, cells.join(" "))?;
        }
    }
    if cal.latency_added > 0.0 {
        writeln!(
            t,
            "  plant td = fitted td + {:.2} ms sample-to-valve latency (the loop delay replay models)",
            cal.latency_added * 1e3
        )?;
    }
    writeln!(t, "wrote {}", a.out.display())?;
    emit(&t)?;
    Ok(ExitCode::SUCCESS)
}

/// Arguments of `excavlog validate`.
#[derive(Debug, Args)]
pub struct ValidateArgs {
    /// Pose of the front attachment: extended or flexed.
    #[arg(long, default_value = "extended", value_parser = plant::Pose::parse)]
    pub pose: plant::Pose,
    /// Shortened trials (8 s instead of 12 s).
    #[arg(long)]
    pub quick: bool,
    /// Directory for the logs (the baseline, every variant's actual run) and the
    /// calibrated plant (`plant.toml`).
    #[arg(long, default_value = "validate-out", value_name = "DIR")]
    pub out: PathBuf,
    /// Free parameters of the calibration, comma-separated (`td` required).
    #[arg(long, default_value = "td,bias,j_up,k_s,d_s", value_name = "LIST")]
    pub params: String,
    /// Print JSON (keys `variants`, `spearman_calibrated`, `spearman_uncalibrated`,
    /// `median_sigma_rms_rel_error_calibrated`, `median_sigma_rms_rel_error_uncalibrated`,
    /// `plant_file`, `warnings`, …) instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `excavlog validate`.
pub fn run_validate(a: ValidateArgs) -> Result<ExitCode> {
    use std::fmt::Write as _;
    if a.pose == plant::Pose::Custom {
        bail!("--pose: extended or flexed (the validation runs the machine's presets)");
    }
    let opts = analysis::validate::ValidateOptions {
        pose: a.pose,
        quick: a.quick,
        out_dir: a.out.clone(),
        params: fit_params(&a.params, "--params")?,
    };
    let v = analysis::validate::validate(&opts).map_err(flat)?;
    for w in &v.warnings {
        eprintln!("warning: calibration: {w}");
    }
    if a.json {
        emit(&format!("{}\n", serde_json::to_string_pretty(&v)?))?;
        return Ok(ExitCode::SUCCESS);
    }
    let num = |m: &analysis::validate::Scores, k: &str| {
        m.get(k)
            .and_then(serde_json::Value::as_f64)
            .map_or("-".to_string(), |x| format!("{x:.4}"))
    };
    let pct = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{:.0} %", 100.0 * x));
    let mut t = String::new();
    writeln!(
        t,
        "validation on {} ({} pose, {} s trials): predicted by replay of the baseline's log on \
         the calibrated plant (cal) and on the log's paper-swing (uncal), against the machine \
         (actual); window-dependent scores from the actual run's reaching tick",
        v.machine, v.pose, v.duration
    )?;
    let keys = ["sigma_rms", "t_reach", "t_sliding", "u_tv", "overshoot"];
    let mut head = vec!["variant".to_string()];
    for k in keys {
        head.extend([format!("{k} actual"), "cal".into(), "uncal".into()]);
    }
    head.extend(["err cal".into(), "err uncal".into()]);
    let mut rows = vec![head];
    for r in &v.variants {
        let mut row = vec![r.variant.clone()];
        for k in keys {
            row.extend([
                num(&r.actual, k),
                num(&r.predicted, k),
                num(&r.predicted_uncalibrated, k),
            ]);
        }
        row.extend([
            pct(r.sigma_rms_rel_error_calibrated),
            pct(r.sigma_rms_rel_error_uncalibrated),
        ]);
        rows.push(row);
    }
    t.push_str(&scores::table::aligned(&rows));
    let f = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.3}"));
    for x in &v.excluded {
        writeln!(t, "left out of the comparison: {x}")?;
    }
    writeln!(
        t,
        "sigma_rms over {} of {} runs: Spearman {} calibrated, {} uncalibrated; median relative error {} calibrated, {} uncalibrated",
        v.runs_compared,
        v.variants.len(),
        f(v.spearman_calibrated),
        f(v.spearman_uncalibrated),
        pct(v.median_sigma_rms_rel_error_calibrated),
        pct(v.median_sigma_rms_rel_error_uncalibrated)
    )?;
    writeln!(t, "logs and plant.toml in {}", a.out.display())?;
    emit(&t)?;
    Ok(ExitCode::SUCCESS)
}

/// An analysis error for the binary's one `{:#}` print: its message already names the
/// file and the cause, so the chain is not repeated.
fn flat(e: AnalysisError) -> anyhow::Error {
    anyhow::anyhow!("{}", describe(&e))
}

/// Reads every log (see [`open_logs`]), warning on stderr about each one given twice.
fn open_noting(files: &[PathBuf]) -> (Vec<LoadedRun>, Vec<AnalysisError>) {
    let o = open_logs(files);
    for (p, first) in &o.duplicates {
        eprintln!(
            "warning: {} is the same log as {} (same bytes): read once",
            p.display(),
            first.display()
        );
    }
    (o.runs, o.errors)
}

/// Loads every log, or fails naming each one that cannot be read.
fn load_strict(files: &[PathBuf]) -> Result<Vec<LoadedRun>> {
    let (runs, errors) = open_noting(files);
    match errors.len() {
        0 => Ok(runs),
        1 => Err(errors
            .into_iter()
            .next()
            .map(flat)
            .unwrap_or_else(|| anyhow::anyhow!("unreadable log"))),
        n => {
            for e in &errors {
                eprintln!("error: {}", describe(e));
            }
            bail!(
                "{n} of {} logs cannot be read; nothing written",
                files.len()
            )
        }
    }
}

/// `excavlog export`.
pub fn run_export(a: ExportArgs) -> Result<ExitCode> {
    super::replay::local_only(&a.parquet, "--parquet")?;
    let inputs = analysis::export::expand_dirs(&a.files).map_err(flat)?;
    if inputs.is_empty() {
        bail!("no logs in {:?}", a.files);
    }
    let shard = a
        .shard
        .as_deref()
        .map(runlog::shard::Shard::parse)
        .transpose()?;
    let mut manifest = shard.map(|s| analysis::export::ExportManifest::new(s, &inputs));
    if let Some(m) = &manifest {
        analysis::export::check_export_dir(&a.parquet, m).map_err(flat)?;
    }
    let files: Vec<PathBuf> = match shard {
        Some(s) => inputs
            .iter()
            .filter(|p| s.owns(&runlog::shard::shard_key(p)))
            .cloned()
            .collect(),
        None => inputs.clone(),
    };
    let (runs, errors) = open_noting(&files);
    let mut failed = errors.len();
    for e in &errors {
        eprintln!("error: {}", describe(e));
    }
    let mut rows = Vec::new();
    for r in &runs {
        match export_run(r, &a.parquet) {
            Ok(x) => rows.push(x),
            Err(e) => {
                eprintln!("error: {}", describe(&e));
                failed += 1;
            }
        }
    }
    for x in &rows {
        let counts: Vec<String> = x
            .files
            .iter()
            .filter(|(t, n, _)| *n > 0 || *t == "ticks")
            .map(|(t, n, _)| format!("{t}={n}"))
            .collect();
        println!("{}: {}", x.run_id, counts.join(" "));
    }
    if failed > 0 {
        bail!(
            "{failed} of {} logs were not exported (see above); {} exported into {}{}",
            files.len(),
            rows.len(),
            a.parquet.display(),
            if manifest.is_some() {
                "; no shard manifest written"
            } else {
                ""
            }
        );
    }
    if let (Some(m), Some(s)) = (&mut manifest, shard) {
        let mut ids: Vec<String> = rows.iter().map(|x| x.run_id.clone()).collect();
        ids.sort();
        ids.dedup();
        m.run_ids = ids;
        let p = m.write(&a.parquet).map_err(flat)?;
        eprintln!(
            "shard {}/{}: {} of {} logs; manifest {}",
            s.index + 1,
            s.count,
            files.len(),
            inputs.len(),
            p.display()
        );
    }
    println!("{} runs exported into {}", rows.len(), a.parquet.display());
    Ok(ExitCode::SUCCESS)
}

/// `excavlog view`.
pub fn run_view(a: ViewArgs) -> Result<ExitCode> {
    if let Some(save) = &a.save {
        for f in &a.files {
            super::distinct_output(f, save, "view --save")?;
        }
    }
    let plant = plant_file(&a.plant)?;
    let mut runs = load_strict(&a.files)?;
    if a.replay {
        let dir = match &a.save {
            Some(p) => {
                let mut d = p.clone().into_os_string();
                d.push(".replay");
                PathBuf::from(d)
            }
            None => std::env::temp_dir().join(format!("excavlog-view-{}", std::process::id())),
        };
        let mut replayed = Vec::new();
        for r in &runs {
            let rep = analysis::overlay::replay_baseline(
                r,
                plant.as_ref().map(|(p, f)| (p.as_path(), f)),
                &dir.join(&r.label),
            )
            .map_err(flat)?;
            eprintln!(
                "{}: replayed baseline on {} (velocity fidelity {:.3e} rad/s)",
                r.label, rep.plant, rep.fidelity.vel_rms
            );
            replayed.push(rep.run);
        }
        runs.extend(replayed);
    }
    let sink = match a.save {
        Some(p) => Sink::Save(p),
        None => Sink::Spawn,
    };
    view(&runs, &sink).map_err(flat)?;
    if let Sink::Save(p) = &sink {
        println!("wrote {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// `excavlog report`.
pub fn run_report(a: ReportArgs) -> Result<ExitCode> {
    let opts = analysis::report::ReportOptions {
        replay: a.replay,
        plant: plant_file(&a.plant)?,
    };
    let runs = load_strict(&a.files)?;
    let out = analysis::report::report_with(&runs, &a.out, &opts).map_err(flat)?;
    for w in &out.warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "wrote {} ({} figures)",
        out.index.display(),
        out.figures.len()
    );
    Ok(ExitCode::SUCCESS)
}

/// Prints `text` on stdout: a closed pipe (`| head`) ends the output quietly, any other
/// write error (a full disk) is an error (exit 2): [`runlog::write_stdout`], as
/// `super::replay::emit` is.
pub fn emit(text: &str) -> Result<()> {
    runlog::write_stdout(text).map_err(|e| anyhow::Error::new(e).context("writing to stdout"))
}

/// `excavlog identify`.
pub fn run_identify(a: IdentifyArgs) -> Result<ExitCode> {
    if !(a.max_delay.is_finite() && a.max_delay > 0.0) {
        bail!(
            "--max-delay must be a positive number of seconds, got {}",
            a.max_delay
        );
    }
    analysis::identify::check_level(a.level).map_err(|e| anyhow::anyhow!("--level: {e}"))?;
    if !(a.max_half_width.is_finite() && a.max_half_width > 0.0) {
        bail!(
            "--max-half-width must be a positive number of seconds, got {}",
            a.max_half_width
        );
    }
    let free = fit_params(&a.fit, "--fit")?;
    let run = load_strict(std::slice::from_ref(&a.file))?
        .pop()
        .context("no log loaded")?;
    let opts = DeadtimeOptions {
        tau_max: a.max_delay,
        level: a.level,
        max_half_width: a.max_half_width,
        free,
        ..DeadtimeOptions::default()
    };
    let id = identify(&run, &opts).map_err(flat)?;
    if a.json {
        emit(&format!("{}\n", serde_json::to_string_pretty(&id)?))?;
    } else {
        use std::fmt::Write as _;
        let mut t = String::new();
        let opt = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.4} s"));
        writeln!(t, "{}", id.file)?;
        if let Some(v) = &id.verdict {
            writeln!(t, "  {v}")?;
        }
        writeln!(
            t,
            "  deadtime estimate   {:.4} s ± {:.4} s (1σ); {} % interval {:.4}..{:.4} s  \
             (latency {:.1} ms, searched {:.3}..{:.3} s, residual RMS {:.2e} rad/s, R² {:.4})",
            id.td_estimate,
            id.td_uncertainty,
            analysis::identify::percent(id.fit.level),
            id.td_interval[0],
            id.td_interval[1],
            1e3 * id.fit.latency,
            id.fit.search[0],
            id.fit.search[1],
            id.fit.fit.rms_after,
            id.fit.r_squared
        )?;
        for p in id.fit.fit.params.iter().filter(|p| p.name != "td") {
            writeln!(t, "  {:<19} {:.6e} ± {:.2e}", p.name, p.value, p.std_error)?;
        }
        if id.identifiable {
            writeln!(t, "  suggested Td_hat    {:.2} s", id.td_hat_suggested)?;
        }
        writeln!(t, "  configured Td_hat   {}", opt(id.td_hat_configured))?;
        writeln!(t, "  plant T_d (sim)     {}", opt(id.plant_td))?;
        let p = &id.predictor;
        let q = |x: f64| p.quantiles.iter().find(|v| v[0] == x).map(|v| v[1]);
        let e = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3e}"));
        writeln!(
            t,
            "  predictor error over n = {} ticks ({:.2} s): rmse {} rad, median {}, 5% {}, 95% {}, max |e| {}",
            p.horizon,
            p.horizon_s,
            e(p.pred_rmse),
            e(q(0.5)),
            e(q(0.05)),
            e(q(0.95)),
            e(p.max_abs)
        )?;
        emit(&t)?;
    }
    if !id.identifiable {
        eprintln!(
            "excavlog identify: {}: {}",
            id.file,
            id.verdict
                .as_deref()
                .unwrap_or("not identifiable from this log")
        );
        return Ok(ExitCode::from(3));
    }
    Ok(ExitCode::SUCCESS)
}
