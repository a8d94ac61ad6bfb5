//! Pins `paper-swing`'s trajectories to those of the plant as it was before its speed-up
//! (issue 10, item 4): a set of closed-loop (and two open-loop) runs is compared, every
//! 10th tick, with reference trajectories stored in `tests/fixtures/trajectory_pin.json`,
//! which were produced by the code before any optimisation. The test fails when a cab
//! angle (rad) or velocity (rad/s) differs by more than 1e-12 anywhere; it also reports
//! that every run is still bit-identical (a hash of every tick's full state and command).
//!
//! A stored fixture rather than a private copy of the old substep: the fixture freezes the
//! old behaviour of the whole chain (the actuator model in `hydraulics` included, which an
//! optimisation may touch too), so the oracle cannot be changed along with the code.
//!
//! Regenerate (only from code known to be right): `PIN_WRITE=1 cargo test --release -p
//! plant --test trajectory_pin`.

// A panic is how a test fails; the fixture writer writes a file; the report prints.
#![allow(
    clippy::unwrap_used,
    clippy::disallowed_methods,
    clippy::disallowed_macros
)]

use plant::{
    run_open_loop, simulate, simulate_batch, study, MachineKind, PaperSwing, PlantParams, Pose,
    Scenario, SetpointStep, Setting, SwingState, Trace, J_CAB,
};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Sampling of the stored trajectories: every `EVERY`th tick.
const EVERY: usize = 10;
/// Allowed difference of a sampled angle [rad] or velocity [rad/s].
const TOL: f64 = 1e-12;

#[derive(Debug, Serialize, Deserialize)]
struct Pinned {
    name: String,
    ticks: usize,
    /// FNV-1a of the bits of every tick's full state and command.
    hash: String,
    /// Sampled values as Rust's shortest round-trip decimal (parsed back exactly, which
    /// JSON numbers through `serde_json` without `float_roundtrip` are not).
    x_c: Vec<String>,
    /// See `x_c`.
    w_c: Vec<String>,
}

#[derive(Debug, Serialize, Deserialize)]
struct Fixture {
    every: usize,
    runs: Vec<Pinned>,
}

fn fnv(h: &mut u64, x: f64) {
    for b in x.to_bits().to_le_bytes() {
        *h ^= u64::from(b);
        *h = h.wrapping_mul(0x0100_0000_01b3);
    }
}

fn state_words(s: &SwingState) -> [f64; 9] {
    [
        s.x_c, s.w_c, s.x_l, s.w_l, s.x_a, s.f_act, s.y1, s.y2, s.u_f,
    ]
}

fn pin(name: &str, states: &[(SwingState, [f64; 3])]) -> Pinned {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for (s, u) in states {
        for x in state_words(s) {
            fnv(&mut h, x);
        }
        for x in u {
            fnv(&mut h, *x);
        }
    }
    let sampled: Vec<_> = states.iter().step_by(EVERY).collect();
    Pinned {
        name: name.to_string(),
        ticks: states.len(),
        hash: format!("{h:016x}"),
        x_c: sampled
            .iter()
            .map(|(s, _)| format!("{:?}", s.x_c))
            .collect(),
        w_c: sampled
            .iter()
            .map(|(s, _)| format!("{:?}", s.w_c))
            .collect(),
    }
}

fn closed(name: &str, sc: &Scenario) -> Pinned {
    pin_trace(name, &simulate(sc).unwrap())
}

fn pin_trace(name: &str, tr: &Trace) -> Pinned {
    let states: Vec<_> = tr
        .ticks
        .iter()
        .map(|r| (r.plant, [r.u_sent, r.input.p, r.input.v]))
        .collect();
    pin(name, &states)
}

fn open(name: &str, params: PlantParams, seed: u64, commands: &[f64]) -> Pinned {
    let mut plant = PaperSwing::new(params, seed).unwrap();
    let out = run_open_loop(&mut plant, commands, 0.01);
    let states: Vec<_> = out.iter().map(|(s, (p, v))| (*s, [0.0, *p, *v])).collect();
    pin(name, &states)
}

/// The pinned closed-loop runs, built from today's public API only (90° written 1.5708 on
/// purpose, as in the golden logs).
#[allow(clippy::approx_constant)]
fn scenarios() -> Vec<(String, Scenario)> {
    let mut out = Vec::new();
    // The grid: both poses, Settings A/B/C, Td_hat 0 / 0.3 / 0.6, 12 s each.
    for pose in [Pose::Extended, Pose::Flexed] {
        for setting in [Setting::A, Setting::B, Setting::C] {
            for td_hat in [0.0, 0.3, 0.6] {
                let sc = Scenario {
                    pose,
                    setting,
                    td_hat,
                    ..Scenario::default()
                };
                out.push((
                    format!("{}-{setting:?}-td{:.0}", pose.name(), td_hat * 1000.0),
                    sc,
                ));
            }
        }
    }
    // Every realism option at once: noisy, biased, quantised, integrated gyro; friction
    // (stick-slip), an external torque.
    let mut sc = Scenario {
        duration: 20.0,
        seed: 7,
        setpoints: vec![
            SetpointStep { t: 0.0, p_d: 1.2 },
            SetpointStep { t: 10.0, p_d: 0.3 },
        ],
        ..Scenario::default()
    };
    sc.plant.realism.gyro_noise_std = 2e-3;
    sc.plant.realism.gyro_bias = 1e-3;
    sc.plant.realism.gyro_resolution = 1e-4;
    sc.plant.realism.integrate_position = true;
    sc.plant.realism.coulomb_friction = 2000.0;
    sc.plant.realism.viscous_friction = 5000.0;
    sc.plant.realism.external_torque = 3000.0;
    out.push(("realism-all".to_string(), sc));
    // Noise alone (seeded), flexed, Setting A.
    let mut sc = Scenario {
        pose: Pose::Flexed,
        setting: Setting::A,
        seed: 42,
        ..Scenario::default()
    };
    sc.plant.realism.gyro_noise_std = 1e-3;
    out.push(("noise-flexed-A".to_string(), sc));
    // Friction strong enough to stick, without the gyro options.
    let mut sc = Scenario::default();
    sc.plant.realism.coulomb_friction = 3.0e4;
    out.push(("coulomb-stick".to_string(), sc));
    // A saturating command: large steps both ways, the controller at ±1.
    let sc = Scenario {
        setting: Setting::C,
        td_hat: 0.0,
        duration: 15.0,
        setpoints: vec![
            SetpointStep { t: 0.0, p_d: 4.0 },
            SetpointStep { t: 7.0, p_d: -3.0 },
        ],
        ..Scenario::default()
    };
    out.push(("saturating".to_string(), sc));
    // A long run: 60 s, set-points changing every 10 s.
    let sc = Scenario {
        duration: 60.0,
        setpoints: (0..6)
            .map(|i| SetpointStep {
                t: 10.0 * f64::from(i),
                p_d: [1.5708, 0.5, -1.0, 2.0, 0.0, 1.0][i as usize],
            })
            .collect(),
        ..Scenario::default()
    };
    out.push(("long-60s".to_string(), sc));
    // No valve deadtime (empty line) and no attachment (J_up = J_cab).
    let mut sc = Scenario::default();
    sc.plant.td = 0.0;
    out.push(("no-deadtime".to_string(), sc));
    let mut sc = Scenario {
        pose: Pose::Custom,
        setting: Setting::A,
        ..Scenario::default()
    };
    sc.plant.j_up = J_CAB;
    out.push(("no-attachment".to_string(), sc));
    // Perturbed actuators of the robustness study (asymmetric sides), 20 s.
    for (sc, _) in study::robustness(2, 0) {
        out.push((sc.name.clone(), sc));
    }
    out
}

/// The pinned runs: the closed-loop scenarios, then two open-loop runs.
fn runs() -> Vec<Pinned> {
    let mut out: Vec<Pinned> = scenarios().iter().map(|(n, sc)| closed(n, sc)).collect();
    // Open loop: a sine beyond full stroke (the valve clamps), and a slow square wave.
    let sine: Vec<f64> = (0..1000)
        .map(|k| 1.3 * (f64::from(k) * 0.013).sin())
        .collect();
    out.push(open("open-sine-1.3", PlantParams::default(), 0, &sine));
    let square: Vec<f64> = (0..1500)
        .map(|k| if (k / 150) % 2 == 0 { 0.7 } else { -0.4 })
        .collect();
    let mut p = PlantParams {
        j_up: plant::J_UP_FLEXED,
        ..PlantParams::default()
    };
    p.realism.gyro_noise_std = 5e-4;
    p.realism.integrate_position = true;
    out.push(open("open-square-flexed", p, 3, &square));
    out
}

fn fixture_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/trajectory_pin.json")
}

#[test]
fn trajectories_equal_the_pinned_ones_within_1e_12() {
    let now = runs();
    let path = fixture_path();
    if std::env::var_os("PIN_WRITE").is_some() {
        let f = Fixture {
            every: EVERY,
            runs: now,
        };
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, serde_json::to_string(&f).unwrap() + "\n").unwrap();
        return;
    }
    let pinned: Fixture = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(pinned.every, EVERY);
    assert_eq!(pinned.runs.len(), now.len(), "number of pinned runs");
    let (mut dx, mut dw, mut identical) = (0.0f64, 0.0f64, 0);
    for (old, new) in pinned.runs.iter().zip(&now) {
        assert_eq!(old.name, new.name);
        assert_eq!(old.ticks, new.ticks, "{}: tick count", new.name);
        assert_eq!(old.x_c.len(), new.x_c.len(), "{}", new.name);
        let mut run_dx = 0.0f64;
        let mut run_dw = 0.0f64;
        let num = |s: &str| s.parse::<f64>().unwrap();
        for i in 0..old.x_c.len() {
            run_dx = run_dx.max((num(&old.x_c[i]) - num(&new.x_c[i])).abs());
            run_dw = run_dw.max((num(&old.w_c[i]) - num(&new.w_c[i])).abs());
        }
        assert!(
            run_dx <= TOL && run_dw <= TOL,
            "{}: max |dx_c| {run_dx:e} rad, |dw_c| {run_dw:e} rad/s",
            new.name
        );
        dx = dx.max(run_dx);
        dw = dw.max(run_dw);
        identical += usize::from(old.hash == new.hash);
    }
    println!(
        "trajectory pin: {} runs, max |dx_c| = {dx:e} rad, max |dw_c| = {dw:e} rad/s, \
         {identical}/{} bit-identical over every tick",
        now.len(),
        now.len()
    );
    // Stronger than the 1e-12: today's plant is the old one's bits on every tick
    // of every run (the substep work and the gyro refactor reorder nothing). A change
    // that moves bits within the tolerance must say so here.
    assert_eq!(identical, now.len(), "runs no longer bit-identical");
}

#[test]
fn a_batch_gives_each_run_the_bits_of_simulate() {
    let mut named = scenarios();
    // A run on the other machine model (run alone) and an invalid one (an error) in between.
    let mut other = Scenario::default();
    other.machine.model = MachineKind::SwingCompressible;
    named.insert(5, ("compressible".to_string(), other));
    named.insert(
        9,
        (
            "invalid".to_string(),
            Scenario {
                duration: -1.0,
                ..Scenario::default()
            },
        ),
    );
    let scs: Vec<Scenario> = named.iter().map(|(_, sc)| sc.clone()).collect();
    let batch = simulate_batch(&scs);
    assert_eq!(batch.len(), scs.len());
    for ((name, sc), got) in named.iter().zip(&batch) {
        match (simulate(sc), got) {
            (Ok(want), Ok(got)) => {
                assert_eq!(
                    pin_trace(name, &want).hash,
                    pin_trace(name, got).hash,
                    "{name}"
                );
                assert_eq!(want.ticks, got.ticks, "{name}");
                assert_eq!((want.horizon, want.period), (got.horizon, got.period));
            }
            (Err(want), Err(got)) => assert_eq!(&want, got, "{name}"),
            (want, got) => panic!("{name}: {want:?} vs {got:?}"),
        }
    }
}
