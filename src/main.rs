//! `excavlog`: run, record and replay the sliding-mode swing controller of a hydraulic
//! excavator. This file only parses the command line and dispatches; each subcommand
//! lives with the crate that owns it.
//!
//! Exit codes: 0 success; 1 a negative verdict (replay divergence, regression); 2 an
//! error (bad input, I/O), printed once with its chain of causes.

mod sim;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Run, record and replay the sliding-mode swing controller of a hydraulic excavator.
#[derive(Debug, Parser)]
#[command(name = "excavlog", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run a simulated trial (or a study) against the built-in plant and log it to MCAP.
    Sim(sim::SimArgs),
    /// Print the sliding-accuracy scores (SPEC §7) of logs.
    Score(sim::ScoreArgs),
    /// Run the controller live on a CAN bus (the simulated machine, socketcand or
    /// SocketCAN) and record every frame, tick and fault to MCAP.
    Record(recorder::cli::RecordArgs),
    /// Serve the simulated machine (the reference plant behind CAN frames) over socketcand, or stand it on a CAN bus (`--bus socketcan://IFACE`).
    Machine(recorder::cli::MachineArgs),
    /// Rebuild a valid, indexed log from a truncated one and say what was lost.
    Recover(recorder::cli::RecoverArgs),
    /// Import a `candump -L` log as an MCAP file of CAN frames.
    ImportCandump(recorder::cli::ImportCandumpArgs),
    /// Export the CAN frames of a log as a `candump -L` file.
    ExportCandump(recorder::cli::ExportCandumpArgs),
    /// The DBC codec on files: decode a candump file, encode messages (scripts, and the
    /// differential tests against cantools).
    #[command(subcommand)]
    Dbc(recorder::cli::DbcCmd),
    /// Replay logs through controller versions: open-loop check, closed-loop
    /// counterfactuals on the built-in plant, sweeps, and the golden-log CI gate.
    #[command(subcommand)]
    Replay(replay::cli::ReplayCmd),
    /// Export logs as a Parquet dataset: one table per kind of data, Hive-partitioned by
    /// run (`table/run_id=…/part-0.parquet`), plus a `runs` table of metadata and scores.
    Export(analysis::cli::ExportArgs),
    /// Show logs in Rerun: save a `.rrd` recording or stream to a spawned viewer.
    View(analysis::cli::ViewArgs),
    /// Write a self-contained HTML report with the paper's figure per run, overlays and
    /// the score table.
    Report(analysis::cli::ReportArgs),
    /// Estimate the plant's deadtime from a log (and the Td_hat it suggests), with the
    /// predictor's realised error.
    Identify(analysis::cli::IdentifyArgs),
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.cmd {
        Cmd::Sim(a) => sim::run_sim(a),
        Cmd::Score(a) => sim::run_score(a),
        Cmd::Record(a) => recorder::cli::run_record(a),
        Cmd::Machine(a) => recorder::cli::run_machine(a),
        Cmd::Recover(a) => recorder::cli::run_recover(a),
        Cmd::ImportCandump(a) => recorder::cli::run_import_candump(a),
        Cmd::ExportCandump(a) => recorder::cli::run_export_candump(a),
        Cmd::Dbc(c) => recorder::cli::run_dbc(c),
        Cmd::Replay(c) => replay::cli::run(c),
        Cmd::Export(a) => analysis::cli::run_export(a),
        Cmd::View(a) => analysis::cli::run_view(a),
        Cmd::Report(a) => analysis::cli::run_report(a),
        Cmd::Identify(a) => analysis::cli::run_identify(a),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
