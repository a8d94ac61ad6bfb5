//! The recorder's loop against the simulated machine in virtual time: a whole trial, its
//! scores against `excavlog sim`'s, the safety layer on injected faults, the allow-list,
//! listen-only, and a failing disk.

use recorder::daemon::{record_virtual, RecordOptions};
use recorder::trial::LoadedTrial;
use runlog::LogRun;

fn opts(dir: &std::path::Path, duration: f64) -> RecordOptions {
    RecordOptions {
        out_dir: dir.to_path_buf(),
        listen_only: false,
        duration: Some(duration),
        bus_name: "sim (virtual)".into(),
        fail_after_bytes: None,
        first_deadline_ns: 0,
    }
}

#[test]
fn virtual_trial_matches_the_simulation() {
    let trial = LoadedTrial::example().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (summary, machine) = record_virtual(&trial, &opts(dir.path(), 12.5)).unwrap();
    assert_eq!(summary.writer.files.len(), 1, "{:?}", summary.writer);
    assert_eq!(summary.dropped, 0);
    let run = LogRun::open(&summary.writer.files[0]).unwrap();
    let scores = run.scores().unwrap();
    let seg = scores
        .iter()
        .find(|s| (s.p_d - std::f64::consts::FRAC_PI_2).abs() < 1e-4)
        .unwrap();
    let sim = plant::simulate(&trial.config.model).unwrap();
    let reference = runlog::score_trace(&sim, 1.5)[0];
    println!(
        "recorded {seg:?}\nsim      {reference:?}\nmachine {:?}",
        machine.state()
    );
    let (a, b) = (seg.sigma_rms.unwrap(), reference.sigma_rms.unwrap());
    assert!((a - b).abs() / b < 0.05, "sigma_rms {a} vs {b}");
    assert!((seg.t_reach.unwrap() - reference.t_reach.unwrap()).abs() <= 0.05);
    assert!((seg.u_tv - reference.u_tv).abs() / reference.u_tv < 0.05);
    assert!(seg.final_error < 0.5f64.to_radians());
}
