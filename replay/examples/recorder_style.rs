//! Writes a recorder-style log made in simulation (see `replay::synthetic`): operator
//! enable, an injected, latched gyro fault and re-enable, no `/plant/state`. Used by
//! `logs/make_golden.sh` until `excavlog record` can record such trials against the
//! simulated machine.
//!
//! ```text
//! cargo run --release -p replay --example recorder_style -- \
//!     --config logs/scenarios/fault.toml --enable-tick 20 \
//!     --fault-tick 250 --reenable-tick 320 --out logs/flexed-B-fault.mcap
//! ```

use anyhow::{Context, Result};
use clap::Parser;
use plant::Scenario;
use replay::synthetic::{InjectedFault, Trial};
use std::path::PathBuf;

/// Writes a recorder-style log made in simulation.
#[derive(Debug, Parser)]
struct Args {
    /// Scenario file (TOML, as for `excavlog sim --config`).
    #[arg(long)]
    config: PathBuf,
    /// Tick on which the operator enables control.
    #[arg(long, default_value_t = 0)]
    enable_tick: u64,
    /// Tick whose gyro frame is rejected (bad CRC): u = 0 from there, latched.
    #[arg(long)]
    fault_tick: Option<u64>,
    /// Tick on which the operator re-enables.
    #[arg(long)]
    reenable_tick: Option<u64>,
    /// Output log.
    #[arg(long)]
    out: PathBuf,
}

fn main() -> Result<()> {
    let a = Args::parse();
    let text = std::fs::read_to_string(&a.config)
        .with_context(|| format!("reading {}", a.config.display()))?;
    let scenario =
        Scenario::from_toml_str(&text).with_context(|| format!("in {}", a.config.display()))?;
    let fault = match (a.fault_tick, a.reenable_tick) {
        (Some(tick), Some(reenable_tick)) => Some(InjectedFault {
            tick,
            reenable_tick,
            code: controller::faults::BAD_CRC | controller::faults::LATCHED,
            cause: format!("gyro frame CRC mismatch at tick {tick}"),
        }),
        (None, None) => None,
        _ => anyhow::bail!("give both --fault-tick and --reenable-tick, or neither"),
    };
    let trial = Trial {
        scenario,
        enable_tick: a.enable_tick,
        fault,
    };
    let path = trial.write(&a.out)?;
    println!("{}: {}", path.display(), trial.describe());
    Ok(())
}
