//! The recorded run and its replayed baseline side by side: the controller that ran,
//! replayed closed loop on replay's plant (the log's, or a calibrated plant file), so
//! `report` and `view` show where the model departs from the machine.
//!
//! On a log of `excavlog sim` on `paper-swing` the two coincide bit for bit; on a trial
//! on another machine (or a real one) the gap between them is the plant's misfit, which
//! the plant fidelity (recorded commands fed open loop) sums up.

use crate::{AnalysisError, LoadedRun};
use replay::closed::Fidelity;
use replay::counterfactual::replay_sim;
use replay::Recording;
use runlog::plant_file::PlantFile;
use std::path::Path;

/// A run's replayed baseline.
#[derive(Debug, Clone)]
pub struct Replayed {
    /// The replayed baseline as a run (label `<label>-replayed`).
    pub run: LoadedRun,
    /// Which plant it ran on.
    pub plant: String,
    /// The plant's fidelity on the recorded run.
    pub fidelity: Fidelity,
}

/// Replays `run`'s baseline closed loop on its plant (or `plant`, a plant file), writing
/// the replayed log into `dir` (`baseline.mcap`), and loads it.
pub fn replay_baseline(
    run: &LoadedRun,
    plant: Option<(&Path, &PlantFile)>,
    dir: &Path,
) -> Result<Replayed, AnalysisError> {
    let why = |e: replay::ReplayError| AnalysisError::Input {
        file: run.file(),
        why: format!("cannot replay its baseline: {e:#}"),
    };
    let mut rec = Recording::from_log(&run.log).map_err(why)?;
    if let Some((path, f)) = plant {
        rec.use_plant_file(path, f);
    }
    let report = replay_sim(&rec, &[], Some(dir)).map_err(why)?;
    let log = report
        .baseline()
        .and_then(|b| b.log.clone())
        .ok_or_else(|| AnalysisError::Input {
            file: run.file(),
            why: "the replay wrote no baseline log".into(),
        })?;
    let mut replayed = LoadedRun::open(&log, format!("{}-replayed", run.run_id))?;
    replayed.label = format!("{}-replayed", run.label);
    Ok(Replayed {
        run: replayed,
        plant: report.plant,
        fidelity: report.fidelity,
    })
}
