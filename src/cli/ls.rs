//! `excavlog ls`: what a set of logs holds (size, duration, messages, chunks, the trial and
//! controller of its metadata), read from each file's footer, summary and metadata record
//! only: no chunk is read, so listing a bucket of logs costs a few small ranged requests
//! per log, not their bytes.

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `excavlog ls`.
#[derive(Debug, Args)]
pub struct LsArgs {
    /// Logs: files, directories (their `*.mcap`), globs, or object-storage URLs
    /// (`s3://bucket/prefix/`, `s3://bucket/logs/*.mcap`).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// One JSON object per log, as an array.
    #[arg(long)]
    pub json: bool,
}

/// `excavlog ls`.
pub fn run_ls(a: LsArgs) -> Result<ExitCode> {
    use analysis::store::{read_summary, Source};
    let logs = analysis::campaign::expand_inputs(&a.inputs)?;
    if logs.is_empty() {
        anyhow::bail!("no logs in {:?}", a.inputs);
    }
    let mut rows = Vec::new();
    let mut json = Vec::new();
    let mut failed = 0;
    for p in &logs {
        let s = match Source::parse(p).and_then(|src| read_summary(&src)) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("error: {e}");
                failed += 1;
                continue;
            }
        };
        let m = |k: &str| s.metadata.get(k).cloned().unwrap_or_default();
        let controller: serde_json::Value =
            serde_json::from_str(&m("controller")).unwrap_or(serde_json::Value::Null);
        let ctl = match (controller.get("name"), controller.get("version")) {
            (Some(n), Some(v)) => format!("{}@{}", n.as_str().unwrap_or("?"), v),
            _ => "-".into(),
        };
        let duration = s.end_ns.saturating_sub(s.start_ns) as f64 * 1e-9;
        let trial = [m("trial_id"), m("scenario_name")]
            .into_iter()
            .find(|x| !x.is_empty())
            .unwrap_or_else(|| "-".into());
        rows.push(vec![
            p.display().to_string(),
            s.size.to_string(),
            format!("{duration:.2}"),
            s.messages.to_string(),
            s.chunks.to_string(),
            m("kind"),
            trial.clone(),
            ctl.clone(),
        ]);
        json.push(serde_json::json!({
            "log": p.display().to_string(),
            "size": s.size,
            "duration_s": duration,
            "messages": s.messages,
            "chunks": s.chunks,
            "topics": s.topics.iter().map(|(t, n)| serde_json::json!({"topic": t, "messages": n})).collect::<Vec<_>>(),
            "kind": m("kind"),
            "trial": trial,
            "controller": ctl,
            "schema_version": m("schema_version"),
            "bytes_read": s.fetched,
        }));
    }
    if a.json {
        super::analysis::emit(&format!("{}\n", serde_json::to_string_pretty(&json)?))?;
    } else {
        super::analysis::emit(&scores::table::render(
            &[
                "log",
                "bytes",
                "duration [s]",
                "messages",
                "chunks",
                "kind",
                "trial",
                "controller",
            ],
            &rows,
        ))?;
    }
    if failed > 0 {
        anyhow::bail!(
            "{failed} of {} logs could not be read (see above)",
            logs.len()
        );
    }
    Ok(ExitCode::SUCCESS)
}
