//! The deadtime estimate on simulated logs whose plant deadtime is known (issue 5, item 4):
//! within 20 ms for T_d = 0.2, 0.3 and 0.4 s, whatever Td_hat the controller ran with.

mod common;

use analysis::identify::{identify, DeadtimeOptions};
use analysis::load::LoadedRun;

#[test]
fn deadtime_within_20_ms_of_the_plants() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (td, td_hat) in [(0.2, 0.3), (0.3, 0.3), (0.4, 0.3), (0.3, 0.0), (0.4, 0.45)] {
        let name = format!("td{}-hat{}", (td * 1000.0) as u32, (td_hat * 1000.0) as u32);
        let path = common::sim_log(dir.path(), &name, td, td_hat, 12.0);
        let run = LoadedRun::open(&path, name.clone()).expect("loads");
        let id = identify(&run, &DeadtimeOptions::default()).expect("identifies");
        assert_eq!(id.plant_td, Some(td));
        assert!(
            (id.td_estimate - td).abs() < 0.020,
            "{name}: estimate {:.4} ± {:.4} s, plant {td} s",
            id.td_estimate,
            id.td_uncertainty
        );
        assert!(
            id.td_uncertainty > 0.0 && id.td_uncertainty < 0.02,
            "{name}: ± {}",
            id.td_uncertainty
        );
        assert!(
            (id.td_hat_suggested - td).abs() < 0.0101,
            "{name}: suggests {}",
            id.td_hat_suggested
        );
        // The predictor's error distribution is there and agrees with SPEC §7 pred_rmse.
        let p = &id.predictor;
        assert_eq!(p.horizon, (td_hat / 0.01 + 1e-9).floor() as usize);
        assert_eq!(p.histogram.counts.iter().sum::<u64>() as usize, p.samples);
        if p.horizon > 0 {
            let spec = run.scores[0].pred_rmse.expect("pred_rmse");
            let ours = p.pred_rmse.expect("rmse");
            assert!(
                (spec - ours).abs() <= 1e-9 * spec.max(1e-12) + 1e-15,
                "{spec} vs {ours}"
            );
        }
    }
}
