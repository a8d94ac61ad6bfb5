//! `excavlog report`: a self-contained HTML page and PNG figures for one or more runs.
//!
//! `DIR/index.html` needs nothing but itself: the figures are inlined as `data:` URIs, the
//! style is inline, and a Content-Security-Policy forbids any network access. The same
//! figures are also written beside it as PNG files (`run-<id>.png`, `overlay.png` when
//! several runs are given, `predictor.png`) for slides and papers.
//!
//! The page holds, in order: the runs (each with its line style in the figures), the
//! SPEC §7 score table (every run, every set-point segment, every score under its SPEC
//! name, `t_sliding` included; a hold segment is a row saying so, with no scores), the
//! deadtime identification and the predictor's realised error of every run (a histogram
//! per run; a run whose identification failed is named under the figure), the overlay of
//! all runs, and each run's figure (the paper's: angle, velocity, input, `sigma` against
//! time, the sliding phase zoomed to the band, and the phase portrait with the switching
//! line; see [`crate::plot`]) with its metadata.
//!
//! A small inline script records script errors into the page (`#page-errors`) and marks
//! `<body>` once every image has decoded (`data-status`, `data-images` = images/decoded,
//! `data-image-sizes`, `data-legend` = run swatches/rendered/distinct styles), so a
//! headless browser can check the page. Every file is written through a temporary file
//! renamed into place, `index.html` last.

use crate::error::{AnalysisError, Result};
use crate::identify::{self, DeadtimeOptions, Identification};
use crate::load::LoadedRun;
use crate::plot::{self, RunSeries};
use scores::table;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What a report wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOutput {
    /// The HTML page.
    pub index: PathBuf,
    /// The PNG figures.
    pub figures: Vec<PathBuf>,
    /// What the page says could not be done (a run whose baseline could not be replayed).
    pub warnings: Vec<String>,
}

/// Escapes text for HTML.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// Standard base64 (RFC 4648, with padding).
pub fn base64(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut o = String::with_capacity(data.len().div_ceil(3) * 4);
    for ch in data.chunks(3) {
        let b = [ch[0], *ch.get(1).unwrap_or(&0), *ch.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        o.push(A[(n >> 18) as usize & 63] as char);
        o.push(A[(n >> 12) as usize & 63] as char);
        o.push(if ch.len() > 1 {
            A[(n >> 6) as usize & 63] as char
        } else {
            '='
        });
        o.push(if ch.len() > 2 {
            A[n as usize & 63] as char
        } else {
            '='
        });
    }
    o
}

fn write_atomic(path: &Path, data: &[u8]) -> Result<()> {
    Ok(schema::write_whole(path, data)?)
}

/// The hold segments of a run as inclusive tick ranges: the segments its scores call
/// holds (the controller never in charge).
fn holds_of(run: &LoadedRun, r: &runlog::LogRun) -> Vec<(usize, usize)> {
    if r.p_d.is_empty() {
        return Vec::new();
    }
    let segs = scores::segments(&r.p_d);
    run.scores
        .iter()
        .filter(|s| s.hold)
        .filter_map(|s| segs.get(s.segment).copied())
        .collect()
}

fn series_of<'a>(
    run: &'a LoadedRun,
    r: &'a runlog::LogRun,
    holds: &'a [(usize, usize)],
) -> RunSeries<'a> {
    RunSeries {
        label: &run.label,
        t: &r.t,
        p: &r.p,
        p_d: &r.p_d,
        v: &r.v,
        u: &r.u,
        h: r.h,
        truth: r.plant_truth,
        holds,
    }
}

fn num(x: Option<f64>) -> String {
    table::num(x)
}

/// The SPEC §7 score table of every run and set-point segment, with every score under
/// its SPEC name (`t_sliding` included); a hold segment is a row saying so, with no
/// scores.
fn score_table(runs: &[LoadedRun]) -> String {
    let mut html = String::from(
        "<h2>Sliding-accuracy scores (SPEC §7)</h2><div class=wide><table id=scores><tr><th class=l>run</th><th>segment</th>",
    );
    for k in scores::SegmentScores::keys() {
        let _ = write!(html, "<th>{}</th>", esc(k));
    }
    html.push_str("</tr>");
    let cols = scores::SegmentScores::FIELDS + 1;
    for r in runs {
        if r.scores.is_empty() {
            let _ = write!(
                html,
                "<tr><td class=l>{}</td><td class=l colspan={cols}>{}</td></tr>",
                esc(&r.label),
                esc(r.run_problem.as_deref().unwrap_or("no scores"))
            );
        }
        for s in &r.scores {
            let row = s.table_row();
            if s.hold {
                let _ = write!(
                    html,
                    "<tr class=hold><td class=\"l id\">{}</td><td>{}</td><td>{}</td><td class=l colspan={}>hold: controller not in charge, not scored</td></tr>",
                    esc(&r.label),
                    s.segment,
                    esc(&num(Some(s.p_d))),
                    scores::SegmentScores::FIELDS - 1
                );
                continue;
            }
            let _ = write!(html, "<tr><td class=\"l id\">{}</td>", esc(&r.label));
            for c in row {
                let _ = write!(html, "<td>{}</td>", esc(&c));
            }
            html.push_str("</tr>");
        }
    }
    html.push_str("</table></div><p>Units: rad, s; <code>sigma_rms</code> is the primary score (lower is better); <code>t_sliding</code>: from the segment's start to the last entry into the band (|sigma| <= 0.01 rad to the end); <code>-</code>: undefined (the run never reached the band); hold rows (shaded grey in the figures) are segments the controller was not in charge of, left out of means and verdicts.</p>");
    html
}

/// The legend swatch of run `i` in the page: its colour and dash in the figures.
fn swatch(i: usize, id: &str) -> String {
    let s = plot::run_stroke(i);
    let dash = match s.dash {
        plot::Dash::Solid => "solid",
        plot::Dash::Dashed => "dashed",
        plot::Dash::Dotted => "dotted",
    };
    format!(
        "<span class=sw data-run=\"{}\" style=\"border-top:3px {dash} rgb({},{},{})\"></span>",
        esc(id),
        s.color.0,
        s.color.1,
        s.color.2
    )
}

const STYLE: &str =
    "body{font-family:system-ui,sans-serif;margin:24px;color:#222;max-width:1300px}\
.wide{overflow-x:auto;max-width:100%}table{border-collapse:collapse;margin:8px 0 20px;font-size:13px}th,td{border:1px solid #ccc;padding:3px 8px;\
text-align:right;font-variant-numeric:tabular-nums}th{background:#f2f2f2}td.l,th.l{text-align:left}td.id{white-space:nowrap}\
img{max-width:100%;border:1px solid #ddd}code{background:#f4f4f4;padding:0 3px}\
.warn{color:#a40}details{margin:6px 0 18px}\
.sw{display:inline-block;width:30px;height:0;vertical-align:middle}tr.hold td{color:#777;background:#eee}";

const SCRIPT: &str = "window.__errors=[];window.addEventListener('error',function(e){\
window.__errors.push(String(e.message||e));var d=document.getElementById('page-errors');\
if(d){d.textContent=window.__errors.join('\\n');}},true);\
window.addEventListener('load',function(){var imgs=document.images,ok=0;\
for(var i=0;i<imgs.length;i++){if(imgs[i].complete&&imgs[i].naturalWidth>0){ok++;}}\
document.body.setAttribute('data-images',imgs.length+'/'+ok);\
var sizes=[];for(var i=0;i<imgs.length;i++){sizes.push(imgs[i].naturalWidth+'x'+imgs[i].naturalHeight);}\
document.body.setAttribute('data-image-sizes',sizes.join(' '));\
var sw=document.querySelectorAll('.sw'),seen={},vis=0;for(var i=0;i<sw.length;i++){\
var cs=getComputedStyle(sw[i]);if(sw[i].getBoundingClientRect().width>0&&cs.borderTopWidth!=='0px'){vis++;}\
seen[cs.borderTopColor+' '+cs.borderTopStyle]=1;}\
document.body.setAttribute('data-legend',sw.length+'/'+vis+'/'+Object.keys(seen).length);\
document.body.setAttribute('data-status',window.__errors.length?'errors':'loaded');});";

/// Settings of a report.
#[derive(Debug, Clone, Default)]
pub struct ReportOptions {
    /// Overlay each run with its replayed baseline ([`crate::overlay`]): the controller
    /// that ran, closed loop on replay's plant; the replayed logs go to `DIR/replay-<run>/`.
    pub replay: bool,
    /// The plant file the replays run on, with its path (default: each log's own plant).
    pub plant: Option<(PathBuf, runlog::plant_file::PlantFile)>,
}

/// Writes the report of `runs` into `dir` ([`report_with`] with the default settings).
pub fn report(runs: &[LoadedRun], dir: &Path) -> Result<ReportOutput> {
    report_with(runs, dir, &ReportOptions::default())
}

/// Writes the report of `runs` into `dir`.
pub fn report_with(runs: &[LoadedRun], dir: &Path, opts: &ReportOptions) -> Result<ReportOutput> {
    std::fs::create_dir_all(dir)
        .map_err(|e| AnalysisError::io(dir, "creating the report directory", e))?;
    let mut figures = Vec::new();
    let mut warnings = Vec::new();
    let mut html = String::with_capacity(1 << 20);
    let title = if runs.len() == 1 {
        format!("excavlog report: {}", runs[0].label)
    } else {
        format!("excavlog report: {} runs", runs.len())
    };
    let _ = write!(
        html,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">\
<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; img-src data:; \
style-src 'unsafe-inline'; script-src 'unsafe-inline'\">\
<meta name=\"viewport\" content=\"width=device-width,initial-scale=1\">\
<title>{}</title><style>{STYLE}</style><script>{SCRIPT}</script></head><body>\
<h1>{}</h1><pre id=\"page-errors\" class=\"warn\"></pre>",
        esc(&title),
        esc(&title)
    );
    // Runs.
    html.push_str("<h2>Runs</h2><div class=wide><table><tr><th class=l>style</th><th class=l>run</th><th class=l>file</th><th class=l>run id (dataset)</th><th class=l>kind</th><th class=l>controller</th><th>T [s]</th><th>H [s]</th><th>Td_hat [s]</th><th>plant T_d [s]</th><th>ticks</th></tr>");
    for (i, r) in runs.iter().enumerate() {
        let s = crate::tables::RunSummary::of(r);
        let _ = write!(
            html,
            "<tr><td class=l>{}</td><td class=l>{}</td><td class=l><code>{}</code></td><td class=l><code>{}</code></td><td class=l>{}</td><td class=l>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            swatch(i, &r.label),
            esc(&r.label),
            esc(&r.file()),
            esc(&r.label),
            esc(s.kind.as_deref().unwrap_or("-")),
            esc(&match (&s.controller_name, s.controller_version) {
                (Some(n), Some(v)) => format!("{n}@{v}"),
                _ => "-".into(),
            }),
            num(s.period),
            num(s.h),
            num(s.td_hat),
            num(s.plant_td),
            s.n_ticks
        );
    }
    html.push_str("</table></div>");
    // Scores.
    html.push_str(&score_table(runs));
    // Identification and predictor.
    let idents: Vec<(String, Result<Identification>)> = runs
        .iter()
        .map(|r| {
            (
                r.label.clone(),
                identify::identify(r, &DeadtimeOptions::default()),
            )
        })
        .collect();
    html.push_str("<h2>Deadtime and predictor</h2><div class=wide><table><tr><th class=l>run</th><th>T_d estimate [s]</th><th>± [s]</th><th>suggested Td_hat [s]</th><th>configured Td_hat [s]</th><th>plant T_d [s]</th><th>R²</th><th>horizon n</th><th>pred_rmse [rad]</th><th>median [rad]</th><th>5% [rad]</th><th>95% [rad]</th><th>max |e| [rad]</th><th class=l>identifiable</th></tr>");
    for (id, res) in &idents {
        match res {
            Ok(i) => {
                let q = |x: f64| {
                    i.predictor
                        .quantiles
                        .iter()
                        .find(|p| p[0] == x)
                        .map(|p| p[1])
                };
                let _ = write!(
                    html,
                    "<tr><td class=l>{}</td><td>{:.4}</td><td>{:.4}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.4}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=l>{}</td></tr>",
                    esc(id),
                    i.td_estimate,
                    i.td_uncertainty,
                    // No suggestion from a log the deadtime cannot be told from.
                    num(Some(i.td_hat_suggested).filter(|x| x.is_finite())),
                    num(i.td_hat_configured),
                    num(i.plant_td),
                    i.fit.r_squared,
                    i.predictor.horizon,
                    num(i.predictor.pred_rmse),
                    num(q(0.5)),
                    num(q(0.05)),
                    num(q(0.95)),
                    num(i.predictor.max_abs),
                    if i.identifiable {
                        "yes".to_string()
                    } else {
                        esc(&format!(
                            "no: {}",
                            i.verdict.as_deref().unwrap_or("not identifiable from this log")
                        ))
                    },
                );
            }
            Err(e) => {
                let _ = write!(
                    html,
                    "<tr><td class=l>{}</td><td class=l colspan=13>{}</td></tr>",
                    esc(id),
                    esc(&e.to_string())
                );
            }
        }
    }
    html.push_str("</table></div>");
    let preds: Vec<(usize, &str, &identify::PredictorError)> = idents
        .iter()
        .enumerate()
        .filter_map(|(k, (id, r))| r.as_ref().ok().map(|i| (k, id.as_str(), &i.predictor)))
        .collect();
    let left_out: Vec<&str> = idents
        .iter()
        .filter(|(_, r)| r.is_err())
        .map(|(id, _)| id.as_str())
        .collect();
    let mut figure = |html: &mut String, name: &str, png: Vec<u8>, alt: &str| -> Result<()> {
        let path = dir.join(name);
        write_atomic(&path, &png)?;
        figures.push(path);
        let _ = write!(
            html,
            "<p><img alt=\"{}\" src=\"data:image/png;base64,{}\"></p>",
            esc(alt),
            base64(&png)
        );
        Ok(())
    };
    let plot_err = |name: &str, why: plot::PlotError| AnalysisError::Plot {
        path: dir.join(name),
        why: why.to_string(),
    };
    if !preds.is_empty() {
        let png = plot::predictor_figure(&preds).map_err(|w| plot_err("predictor.png", w))?;
        figure(
            &mut html,
            "predictor.png",
            png,
            "predictor error distribution",
        )?;
    }
    if !left_out.is_empty() {
        let _ = write!(
            html,
            "<p class=warn id=predictor-left-out>No predictor histogram (identification failed, see the table): {}</p>",
            esc(&left_out.join(", "))
        );
    }
    // Figures.
    let holds: Vec<Vec<(usize, usize)>> = runs
        .iter()
        .map(|r| r.run.as_ref().map(|x| holds_of(r, x)).unwrap_or_default())
        .collect();
    let series: Vec<RunSeries> = runs
        .iter()
        .zip(&holds)
        .filter_map(|(r, h)| r.run.as_ref().map(|x| series_of(r, x, h)))
        .collect();
    if series.len() > 1 {
        html.push_str("<h2>All runs overlaid</h2>");
        let png = plot::runs_figure(&series, "all runs").map_err(|w| plot_err("overlay.png", w))?;
        figure(&mut html, "overlay.png", png, "all runs overlaid")?;
    }
    for (r, h) in runs.iter().zip(&holds) {
        let _ = write!(html, "<h2>Run {}</h2>", esc(&r.label));
        let Some(x) = &r.run else {
            let why = r.run_problem.as_deref().unwrap_or("not a controlled run");
            let _ = write!(html, "<p class=warn>No figure: {}</p>", esc(why));
            if opts.replay {
                warnings.push(format!("run {}: no replayed baseline: {why}", r.label));
            }
            continue;
        };
        let name = format!("run-{}.png", r.label);
        let png = plot::runs_figure(
            &[series_of(r, x, h)],
            &format!("{} ({})", r.label, r.file()),
        )
        .map_err(|w| plot_err(&name, w))?;
        figure(&mut html, &name, png, &format!("figure of run {}", r.label))?;
        if opts.replay {
            let plant = opts.plant.as_ref().map(|(p, f)| (p.as_path(), f));
            match crate::overlay::replay_baseline(
                r,
                plant,
                &dir.join(format!("replay-{}", r.label)),
            ) {
                Ok(rep) => {
                    let _ = write!(
                        html,
                        "<h3>Recorded and replayed baseline</h3><p class=replay>The controller that ran, replayed closed loop on {}: plant fidelity on this run (recorded commands fed open loop) position RMS {:.3e} rad (max {:.3e}), velocity RMS {:.3e} rad/s (max {:.3e}).</p>",
                        esc(&rep.plant),
                        rep.fidelity.pos_rms,
                        rep.fidelity.pos_max,
                        rep.fidelity.vel_rms,
                        rep.fidelity.vel_max
                    );
                    if let Some(y) = rep.run.run.as_ref() {
                        let hy = holds_of(&rep.run, y);
                        let name = format!("run-{}-replayed.png", r.label);
                        let png = plot::runs_figure(
                            &[series_of(r, x, h), series_of(&rep.run, y, &hy)],
                            &format!("{}: recorded and replayed baseline", r.label),
                        )
                        .map_err(|w| plot_err(&name, w))?;
                        figure(
                            &mut html,
                            &name,
                            png,
                            &format!("run {} and its replayed baseline", r.label),
                        )?;
                    }
                }
                Err(e) => {
                    let _ = write!(
                        html,
                        "<p class=warn>No replayed baseline: {}</p>",
                        esc(&e.to_string())
                    );
                    warnings.push(format!("run {}: no replayed baseline: {e}", r.label));
                }
            }
        }
        html.push_str("<details><summary>metadata</summary><table>");
        for (k, v) in r.log.metadata() {
            let _ = write!(
                html,
                "<tr><th class=l>{}</th><td class=l><code>{}</code></td></tr>",
                esc(k),
                esc(v)
            );
        }
        html.push_str("</table></details>");
    }
    let _ = write!(
        html,
        "<p><small>Generated by excavlog {}.</small></p></body></html>",
        env!("CARGO_PKG_VERSION")
    );
    let index = dir.join("index.html");
    write_atomic(&index, html.as_bytes())?;
    Ok(ReportOutput {
        index,
        figures,
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
    }

    #[test]
    fn escapes_html() {
        assert_eq!(
            esc("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
    }
}
