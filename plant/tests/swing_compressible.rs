//! `swing-compressible`: convergence in the step, the quasistatic limit against
//! `paper-swing`, determinism, parameter validation, the interface shared with
//! `paper-swing`, and physical checks (natural frequency, relief, stick-slip).

#![allow(clippy::unwrap_used)] // tests: a panic is how a test fails

use controller::{Smc, SmcParams};
use plant::{
    run_closed_loop, CompressibleParams, InertiaPreset, Machine, MachineKind, PaperSwing,
    PlantParams, Pose, SwingCompressible, SwingPlant, Trace, MACHINE_NAMES,
};

const P_D: f64 = std::f64::consts::FRAC_PI_2;

/// The project's controller as `plant::run` drives it: Setting B, `Td_hat = 0.3 s`.
fn controller(j_cab: f64, j_up: f64) -> Smc {
    Smc::new(SmcParams {
        m_c: j_cab,
        m_p: j_up,
        td_hat: 0.3,
        ..SmcParams::default()
    })
    .unwrap()
}

fn closed_loop<P: SwingPlant>(plant: &mut P, j_cab: f64, j_up: f64, secs: f64) -> Trace {
    let mut c = controller(j_cab, j_up);
    run_closed_loop(plant, &mut c, (secs / 0.01).round() as u64, |_| P_D, |_| {})
}

fn max_abs_diff(a: &Trace, b: &Trace, f: fn(&plant::TickRecord) -> f64) -> f64 {
    assert_eq!(a.ticks.len(), b.ticks.len());
    a.ticks
        .iter()
        .zip(&b.ticks)
        .map(|(x, y)| (f(x) - f(y)).abs())
        .fold(0.0, f64::max)
}

#[test]
fn halving_the_step_changes_a_12s_closed_loop_trajectory_by_less_than_1e_4_rad() {
    for pose in [Pose::Extended, Pose::Flexed] {
        let p = CompressibleParams::preset(pose, InertiaPreset::Experiment);
        let half = CompressibleParams {
            step: p.step / 2.0,
            ..p
        };
        let mut m1 = SwingCompressible::new(p, 3).unwrap();
        let mut m2 = SwingCompressible::new(half, 3).unwrap();
        let a = closed_loop(&mut m1, p.j_cab, p.j_up, 12.0);
        let b = closed_loop(&mut m2, p.j_cab, p.j_up, 12.0);
        let dx = max_abs_diff(&a, &b, |r| r.plant.x_c);
        assert!(dx < 1e-4, "{pose:?}: max |dx_c| = {dx:e} rad");
        // The swing really moved (the comparison is not between two machines at rest).
        assert!(a.ticks.last().unwrap().plant.x_c > 1.0);
        assert_eq!(m1.solver_stats().unconverged, 0);
        assert_eq!(m2.solver_stats().unconverged, 0);
    }
}

/// Measured: gaps of 5.6e-3, 6.1e-5 and 6.7e-6 rad at 1, 1e2 and 1e4 times the default
/// bulk modulus (6.4e-6 at 1e5: the floor of the regularisations).
/// With the bulk modulus 1e4 times larger, the spool of SPEC §6 and near-ideal valves,
/// the machine's trajectory approaches `paper-swing`'s; the remaining gap comes from the
/// regularisations that keep the model a smooth ODE (laminar orifices below 1 Pa,
/// relief valves with a 1 kPa override) and the finite oil stiffness, and it shrinks as
/// the bulk modulus grows.
#[test]
fn quasistatic_limit_approaches_paper_swing() {
    let reference = {
        let mut ps = PaperSwing::new(PlantParams::default(), 0).unwrap();
        closed_loop(&mut ps, 3.37e4, 1.34e5, 12.0)
    };
    let gap = |scale: f64| {
        let p = CompressibleParams::quasistatic_limit(scale);
        let mut m = SwingCompressible::new(p, 0).unwrap();
        let tr = closed_loop(&mut m, p.j_cab, p.j_up, 12.0);
        assert_eq!(m.solver_stats().unconverged, 0, "scale {scale}");
        max_abs_diff(&tr, &reference, |r| r.plant.x_c)
    };
    let (g1, g2, g3) = (gap(1.0), gap(1e2), gap(1e4));
    assert!(g3 < 2e-5, "gap at 1e4 x beta: {g3:e} rad");
    assert!(g3 < g2 && g2 < g1, "gaps {g1:e} {g2:e} {g3:e}");
    // The default compressibility alone (same spool, ideal valves) makes a difference.
    assert!(g1 > 1e-3, "gap at the default beta: {g1:e}");
}

#[test]
fn same_seed_same_bits_other_seed_other_bits() {
    let p = CompressibleParams::default();
    let run = |seed| {
        let mut m = SwingCompressible::new(p, seed).unwrap();
        closed_loop(&mut m, p.j_cab, p.j_up, 4.0)
    };
    let (a, b, c) = (run(9), run(9), run(10));
    assert_eq!(a.ticks, b.ticks);
    assert_ne!(a.ticks, c.ticks);
}

#[test]
fn absurd_parameters_are_refused_naming_the_field() {
    let d = CompressibleParams::default();
    d.validate().unwrap();
    let cases: Vec<(CompressibleParams, &str)> = vec![
        (
            CompressibleParams {
                bulk_modulus: 0.0,
                ..d
            },
            "bulk_modulus",
        ),
        (
            CompressibleParams {
                bulk_modulus: f64::NAN,
                ..d
            },
            "bulk_modulus",
        ),
        (
            CompressibleParams {
                bulk_modulus: 1e20,
                ..d
            },
            "bulk_modulus",
        ),
        (
            CompressibleParams {
                volume_head: -1e-3,
                ..d
            },
            "volume_head",
        ),
        (
            CompressibleParams {
                volume_rod: 10.0,
                ..d
            },
            "volume_rod",
        ),
        (
            CompressibleParams {
                volume_pump: 0.0,
                ..d
            },
            "volume_pump",
        ),
        (
            CompressibleParams {
                volume_change: 2.0,
                ..d
            },
            "volume_change",
        ),
        (
            CompressibleParams {
                dead_band: 0.9,
                ..d
            },
            "dead_band",
        ),
        (
            CompressibleParams {
                laminar_pressure: 0.0,
                ..d
            },
            "laminar_pressure",
        ),
        (
            CompressibleParams {
                relief_override: f64::INFINITY,
                ..d
            },
            "relief_override",
        ),
        (
            CompressibleParams {
                check_override: -1.0,
                ..d
            },
            "check_override",
        ),
        (CompressibleParams { leakage: 1.0, ..d }, "leakage"),
        (CompressibleParams { j_cab: 0.0, ..d }, "j_cab"),
        (CompressibleParams { j_up: 1.0e3, ..d }, "j_up"),
        (CompressibleParams { step: 0.1, ..d }, "step"),
        (CompressibleParams { w0: 1e5, ..d }, "w0"),
        (CompressibleParams { td: -0.1, ..d }, "td"),
        (
            CompressibleParams {
                coulomb_friction: -1.0,
                ..d
            },
            "coulomb_friction",
        ),
        (
            CompressibleParams {
                gyro_jitter: 1.0,
                ..d
            },
            "gyro_jitter",
        ),
        (
            CompressibleParams {
                gyro_noise_std: 1e3,
                ..d
            },
            "gyro_noise_std",
        ),
        (CompressibleParams { k_l: 1e14, ..d }, "k_l"),
    ];
    for (p, field) in cases {
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains(&format!("`{field}`")), "{field}: {e}");
        assert!(SwingCompressible::new(p, 0).is_err(), "{field}");
    }
    let mut bad = d;
    bad.actuator.q = -1.0;
    assert!(bad.validate().unwrap_err().to_string().contains("`q`"));
    let e = CompressibleParams::from_toml_str("bulk_modulus = -1.0").unwrap_err();
    assert!(e.to_string().contains("bulk_modulus"), "{e}");
    let e = CompressibleParams::from_toml_str("bogus = 1").unwrap_err();
    assert!(e.to_string().contains("bogus"), "{e}");
}

#[test]
fn toml_round_trip() {
    let p = CompressibleParams::preset(Pose::Flexed, InertiaPreset::Experiment);
    let back = CompressibleParams::from_toml_str(&p.to_toml()).unwrap();
    assert_eq!(back, p);
    let q =
        CompressibleParams::from_toml_str("bulk_modulus = 1.2e9\n[actuator]\nq = 3.0e-3").unwrap();
    assert_eq!((q.bulk_modulus, q.actuator.q), (1.2e9, 3.0e-3));
}

#[test]
fn presets_and_natural_frequency() {
    let ex = CompressibleParams::preset(Pose::Extended, InertiaPreset::Experiment);
    let fl = CompressibleParams::preset(Pose::Flexed, InertiaPreset::Experiment);
    assert!((ex.j_up / ex.j_cab - 9.92).abs() < 1e-12);
    assert!((fl.j_up / fl.j_cab - 4.61).abs() < 1e-12);
    let sim = CompressibleParams::preset(Pose::Flexed, InertiaPreset::Simulation);
    assert_eq!((sim.j_cab, sim.j_up), (3.37e4, 5.66e4));
    let k = ex.hydraulic_stiffness();
    assert!((0.9e7..1.1e7).contains(&k), "k_h = {k:e}");
    let f = ex.natural_frequency_hz();
    assert!((1.0..2.0).contains(&f), "f_n = {f} Hz");
    let f_fl = fl.natural_frequency_hz();
    assert!(f_fl > f && f_fl < 2.5, "flexed f_n = {f_fl} Hz");
}

/// With the valves closed and both chambers at 10 MPa, a step of external torque (small
/// enough that neither chamber reaches 0 or its relief) makes
/// the swing ring on the trapped oil: the period between peaks of the velocity of the
/// centre of inertia is within 3 % of `1 / f_n` (the oil spring in series with `k_s`,
/// against cab and attachment), and the swing oscillates about the static deflection
/// `g (1/k_h + 1/k_s)`.
#[test]
fn trapped_oil_rings_at_the_hydraulic_natural_frequency() {
    let p = CompressibleParams {
        coulomb_friction: 0.0,
        viscous_friction: 0.0,
        leakage: 0.0,
        initial_pressure: 1.0e7,
        external_torque: 2.0e4,
        ..CompressibleParams::default()
    };
    let mut m = SwingCompressible::new(p, 0).unwrap();
    let (mut v, mut x) = (Vec::new(), Vec::new());
    let h = 1e-3;
    for _ in 0..3000 {
        m.advance(0.0, h);
        // Velocity of the centre of inertia: the cab-attachment mode (12 Hz) cancels.
        let s = m.state();
        v.push((p.j_cab * s.w_c + (p.j_up - p.j_cab) * s.w_l) / p.j_up);
        x.push(s.x_c);
    }
    let peaks: Vec<usize> = (1..v.len() - 1)
        .filter(|&i| v[i] > v[i - 1] && v[i] >= v[i + 1] && v[i] > 0.0)
        .collect();
    assert!(peaks.len() >= 4, "{peaks:?}");
    let period = (peaks[2] - peaks[1]) as f64 * h;
    let expect = 1.0 / p.natural_frequency_hz();
    assert!(
        (period - expect).abs() < 0.03 * expect,
        "period {period} s vs {expect} s"
    );
    let x_static = p.external_torque * (1.0 / p.hydraulic_stiffness() + 1.0 / p.k_s);
    // Mean over two whole periods.
    let window = &x[peaks[1]..peaks[3]];
    let mean = window.iter().sum::<f64>() / window.len() as f64;
    assert!(
        (mean - x_static).abs() < 0.1 * x_static,
        "mean x {mean} vs {x_static}"
    );
}

/// The chamber pressures stay within what the valves allow: at most the relief setting
/// plus the override at the full pump flow, at least the check valve's depression.
#[test]
fn pressures_respect_the_relief_and_check_valves() {
    let p = CompressibleParams::default();
    let mut m = SwingCompressible::new(p, 0).unwrap();
    let (mut hi, mut lo) = (f64::MIN, f64::MAX);
    for k in 0..800 {
        let u = if (k / 100) % 2 == 0 { 1.0 } else { -1.0 };
        m.advance(u, 0.01);
        let h = m.hydraulics();
        hi = hi.max(h.p_h).max(h.p_r);
        lo = lo.min(h.p_h).min(h.p_r);
        assert!(h.p_p <= p.actuator.p_m + 1.01 * p.relief_override);
    }
    assert!(hi > p.actuator.p_hm, "reliefs never reached: {hi}");
    assert!(hi <= p.actuator.p_hm + 1.01 * p.relief_override, "{hi}");
    assert!(lo >= -1.01 * p.check_override, "{lo}");
    assert!(lo < 0.0, "check valves never opened: {lo}");
    assert_eq!(m.solver_stats().unconverged, 0);
}

/// Stick-slip: a torque below the Coulomb friction leaves the swing exactly at rest (no
/// chattering sign), one above it moves it.
#[test]
fn bearing_friction_holds_at_rest_without_chatter() {
    let base = CompressibleParams {
        gyro_noise_std: 0.0,
        gyro_bias: 0.0,
        ..CompressibleParams::default()
    };
    let below = CompressibleParams {
        external_torque: 0.9 * base.coulomb_friction,
        ..base
    };
    let mut m = SwingCompressible::new(below, 0).unwrap();
    for _ in 0..200 {
        m.advance(0.0, 0.01);
        assert_eq!(m.state().w_c, 0.0);
    }
    assert_eq!(m.state().x_c, 0.0);
    let above = CompressibleParams {
        external_torque: 3.0 * base.coulomb_friction,
        ..base
    };
    let mut m = SwingCompressible::new(above, 0).unwrap();
    m.advance(0.0, 0.5);
    assert!(
        m.state().w_c > 0.0 && m.state().x_c > 0.0,
        "{:?}",
        m.state()
    );
}

#[test]
fn gyro_model_noise_bias_quantisation() {
    let p = CompressibleParams {
        gyro_noise_std: 0.0,
        gyro_jitter: 0.0,
        gyro_bias: 1.0e-3,
        gyro_resolution: 1.0e-4,
        integrate_position: true,
        ..CompressibleParams::default()
    };
    let mut m = SwingCompressible::new(p, 0).unwrap();
    let (p0, v0) = m.read_sensors(0.01);
    assert_eq!((p0, v0), (0.0, 1.0e-3));
    // At rest the integrated position drifts by the bias.
    for _ in 0..100 {
        m.advance(0.0, 0.01);
        m.read_sensors(0.01);
    }
    let (p1, _) = m.read_sensors(0.01);
    assert!((p1 - 101.0 * 0.01 * 1.0e-3).abs() < 1e-12, "{p1}");
    let noisy = CompressibleParams {
        gyro_noise_std: 2.0e-3,
        gyro_bias: 0.0,
        gyro_resolution: 0.0,
        ..CompressibleParams::default()
    };
    let mut m = SwingCompressible::new(noisy, 5).unwrap();
    let xs: Vec<f64> = (0..4000).map(|_| m.read_sensors(0.01).1).collect();
    let rms = (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt();
    assert!((rms - 2.0e-3).abs() < 1.5e-4, "{rms}");
    let q = CompressibleParams::default();
    let mut m = SwingCompressible::new(q, 5).unwrap();
    for _ in 0..50 {
        let v = m.read_sensors(0.01).1;
        let steps = v / q.gyro_resolution;
        assert!((steps - steps.round()).abs() < 1e-6, "{v}");
    }
}

/// The sample jitter delays what the gyro reports by up to `latency + jitter`: during a
/// steady acceleration the reading lags the true velocity by `a * age`.
#[test]
fn gyro_sample_age_lags_an_accelerating_swing() {
    let p = CompressibleParams {
        gyro_noise_std: 0.0,
        gyro_bias: 0.0,
        gyro_resolution: 0.0,
        gyro_latency: 5e-3,
        gyro_jitter: 5e-3,
        coulomb_friction: 0.0,
        viscous_friction: 0.0,
        ..CompressibleParams::default()
    };
    let mut m = SwingCompressible::new(p, 1).unwrap();
    let mut lags = Vec::new();
    for k in 0..60 {
        m.advance(1.0, 0.01);
        let w_prev = m.state().w_c;
        let v = m.read_sensors(0.01).1;
        if k > 40 {
            lags.push(w_prev - v);
        }
    }
    assert!(lags.iter().all(|&l| l > 0.0), "{lags:?}");
    let (lo, hi) = lags
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &l| (a.min(l), b.max(l)));
    assert!(hi > 1.3 * lo, "jitter changes the lag: {lo} {hi}");
}

#[test]
fn machine_enum_selects_by_name_and_matches_the_models() {
    assert_eq!(MACHINE_NAMES, ["paper-swing", "swing-compressible"]);
    let plant = PlantParams::default();
    let comp = CompressibleParams::default();
    let mut a = Machine::from_name("paper-swing", &plant, &comp, 0).unwrap();
    let mut b = Machine::from_name("swing-compressible", &plant, &comp, 0).unwrap();
    assert_eq!(a.kind(), MachineKind::PaperSwing);
    assert_eq!(b.name(), "swing-compressible");
    let e = Machine::from_name("swing", &plant, &comp, 0).unwrap_err();
    assert!(e.to_string().contains("`swing`"), "{e}");
    let bad = CompressibleParams {
        bulk_modulus: -1.0,
        ..comp
    };
    let e = Machine::from_name("swing-compressible", &plant, &bad, 0).unwrap_err();
    assert!(e.to_string().contains("bulk_modulus"), "{e}");
    // Through the enum, each model gives exactly its own trajectory.
    let ta = closed_loop(&mut a, 3.37e4, 1.34e5, 3.0);
    let mut ps = PaperSwing::new(plant, 0).unwrap();
    assert_eq!(ta.ticks, closed_loop(&mut ps, 3.37e4, 1.34e5, 3.0).ticks);
    let tb = closed_loop(&mut b, 3.37e4, 1.34e5, 3.0);
    let mut sc = SwingCompressible::new(comp, 0).unwrap();
    assert_eq!(tb.ticks, closed_loop(&mut sc, 3.37e4, 1.34e5, 3.0).ticks);
    assert_ne!(ta.ticks, tb.ticks);
}

/// Volumes that change with the angle (`volume_change = 1`, a vane actuator): over a
/// 2 rad swing the rod side would shrink past zero (2 L minus 5.3 L) without the floor
/// at 10 %; the machine stays finite and solvable, and its trajectory differs from the
/// motor's (`volume_change = 0`), the shrinking side stiffening as it empties.
#[test]
fn volumes_that_change_with_the_angle_stay_positive_and_matter() {
    let run = |lambda: f64| {
        let p = CompressibleParams {
            volume_change: lambda,
            ..CompressibleParams::default()
        };
        let mut m = SwingCompressible::new(p, 0).unwrap();
        let mut xs = Vec::new();
        for k in 0..600 {
            m.advance(if k < 400 { 1.0 } else { 0.0 }, 0.01);
            let h = m.hydraulics();
            assert!(h.p_h.is_finite() && h.p_r.is_finite() && h.p_p.is_finite());
            xs.push(m.state().x_c);
        }
        assert_eq!(m.solver_stats().unconverged, 0, "lambda {lambda}");
        xs
    };
    let (motor, vane) = (run(0.0), run(1.0));
    assert!(motor.last().unwrap() > &2.0, "{}", motor.last().unwrap());
    let diff = motor
        .iter()
        .zip(&vane)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(diff > 1e-4, "volume change made no difference: {diff}");
}
