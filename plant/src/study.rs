//! The paper's studies as lists of scenarios: the settings grid of Figs. 8/9 and the
//! robustness study of Fig. 10 (SPEC §6).

use crate::rng::Rng;
use crate::scenario::{Pose, Scenario, Setting};

/// `Td_hat` values of the settings grid: 0, then 0.15 to 0.45 s by 0.05.
pub const GRID_TD_HATS: [f64; 8] = [0.0, 0.15, 0.20, 0.25, 0.30, 0.35, 0.40, 0.45];

/// Both poses × Settings A/B/C × [`GRID_TD_HATS`], 12 s each (48 scenarios).
pub fn settings_grid() -> Vec<Scenario> {
    let mut out = Vec::new();
    for pose in [Pose::Extended, Pose::Flexed] {
        for setting in [Setting::A, Setting::B, Setting::C] {
            for td_hat in GRID_TD_HATS {
                out.push(Scenario {
                    name: format!("{}-{:?}-td{:03.0}", pose.name(), setting, td_hat * 1000.0),
                    pose,
                    setting,
                    td_hat,
                    ..Scenario::default()
                });
            }
        }
    }
    out
}

/// Scale factors the robustness study draws from, for each Table 1 symbol.
pub const ROBUSTNESS_FACTORS: [f64; 3] = [0.85, 1.0, 1.15];

/// The 18 factors of trial `trial` of the robustness study for `pose` with `seed`.
pub fn robustness_factors(seed: u64, pose: Pose, trial: u64) -> [f64; 18] {
    let pose_stream = match pose {
        Pose::Extended => 0,
        Pose::Flexed => 1 << 32,
        Pose::Custom => 2 << 32,
    };
    let mut rng = Rng::stream(seed, pose_stream | trial);
    let mut f = [1.0; 18];
    for x in &mut f {
        *x = ROBUSTNESS_FACTORS[rng.below(3) as usize];
    }
    f
}

/// `trials` robustness trials per pose (both poses): plant Table 1 symbols scaled by
/// 0.85, 1 or 1.15 (seeded), controller nominal, Setting B, `Td_hat = 0.3 s`, 20 s.
pub fn robustness(trials: u64, seed: u64) -> Vec<(Scenario, [f64; 18])> {
    let mut out = Vec::new();
    for pose in [Pose::Extended, Pose::Flexed] {
        for trial in 0..trials {
            let factors = robustness_factors(seed, pose, trial);
            let mut s = Scenario {
                name: format!("robust-{}-{trial:03}", pose.name()),
                pose,
                setting: Setting::B,
                td_hat: 0.3,
                duration: 20.0,
                seed: seed.wrapping_add(trial),
                ..Scenario::default()
            };
            s.plant.actuator = s.plant.actuator.scaled(&factors);
            out.push((s, factors));
        }
    }
    out
}
