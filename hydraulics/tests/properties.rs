//! Property tests of the actuator model (SPEC §3-4): monotonicity, bounds, inverse and
//! the closed-form Γ_s against bisection.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use hydraulics::{reference::gamma_s_bisect, Actuator, ActuatorParams, ParamError};
use proptest::prelude::*;

fn act() -> Actuator {
    Actuator::default()
}

/// Inputs including the special values the controller produces (0, ±1, tiny).
fn input() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1.0f64..=1.0,
        Just(0.0),
        Just(1.0),
        Just(-1.0),
        (-1e-6f64..1e-6),
        Just(1e-300),
        Just(-1e-300),
    ]
}

fn velocity() -> impl Strategy<Value = f64> {
    prop_oneof![
        -3.0f64..=3.0,
        Just(0.0),
        (-1e-7f64..1e-7),
        Just(1.388),
        Just(-1.388)
    ]
}

fn rel_close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()).max(1.0)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    #[test]
    fn gamma_bounded_and_single_valued_off_rest(v in velocity(), u in input()) {
        let a = act();
        let g = a.gamma(v, u);
        prop_assert!(g.lo <= g.hi);
        prop_assert!(g.lo >= -a.f_rm() && g.hi <= a.f_hm(), "{:?}", g);
        if v != 0.0 {
            prop_assert!(g.is_single());
        }
    }

    #[test]
    fn gamma_nondecreasing_in_u(v in velocity(), u1 in input(), u2 in input()) {
        let a = act();
        let (lo, hi) = if u1 <= u2 { (u1, u2) } else { (u2, u1) };
        let g1 = a.gamma(v, lo);
        let g2 = a.gamma(v, hi);
        prop_assert!(g1.lo <= g2.lo && g1.hi <= g2.hi, "v={v} u={lo}->{g1:?} u={hi}->{g2:?}");
    }

    #[test]
    fn gamma_nonincreasing_in_v(v1 in velocity(), v2 in velocity(), u in input()) {
        let a = act();
        let (lo, hi) = if v1 <= v2 { (v1, v2) } else { (v2, v1) };
        let g1 = a.gamma(lo, u);
        let g2 = a.gamma(hi, u);
        // Maximal monotone (nonincreasing): every value at the larger v is <= every value
        // at the smaller v, except the shared set at a common point.
        if lo < hi {
            prop_assert!(g2.hi <= g1.lo + 1e-9 * a.f_hm(), "u={u} v={lo}->{g1:?} v={hi}->{g2:?}");
        }
    }

    #[test]
    fn theta_in_unit_range(v in velocity(), f in -1e5f64..1e5) {
        let t = act().theta_s(v, f);
        prop_assert!((-1.0..=1.0).contains(&t), "theta({v},{f}) = {t}");
    }

    #[test]
    fn gamma_s_satisfies_defining_relation(
        eta in (-8.0f64..-4.0).prop_map(|e| 10f64.powf(e)),
        v in velocity(),
        u in input(),
    ) {
        let a = act();
        let (f, w) = a.gamma_s_with_velocity(eta, v, u);
        // f ∈ Γ(v + η f, u) in its well-posed form: f is where the strictly increasing
        // φ(x) = x - Γ(v + η x, u) changes sign.
        let phi_sign = |x: f64| {
            let g = a.gamma(v + eta * x, u);
            if x < g.lo { -1 } else if x > g.hi { 1 } else { 0 }
        };
        let d = 1e-9 * f.abs().max(1.0);
        prop_assert!(phi_sign(f - d) <= 0 && phi_sign(f + d) >= 0, "f={f} not a root for η={eta} v={v} u={u}");
        prop_assert!((w - (v + eta * f)).abs() <= 1e-12 * (1.0 + v.abs()), "w={w} v+ηf={}", v + eta * f);
        prop_assert_eq!(a.gamma_s(eta, v, u), f);
    }

    #[test]
    fn gamma_s_closed_form_matches_bisection(
        eta in (-8.0f64..-4.0).prop_map(|e| 10f64.powf(e)),
        v in velocity(),
        u in input(),
    ) {
        let a = act();
        let closed = a.gamma_s(eta, v, u);
        let bis = gamma_s_bisect(&a, eta, v, u);
        prop_assert!(rel_close(closed, bis, 1e-9), "η={eta} v={v} u={u}: closed {closed} bisection {bis}");
    }

    #[test]
    fn gamma_s_matches_bisection_on_perturbed_actuators(
        eta in (-8.0f64..-4.0).prop_map(|e| 10f64.powf(e)),
        v in velocity(),
        u in input(),
        k in proptest::collection::vec(prop_oneof![Just(0.85), Just(1.0), Just(1.15)], 18),
    ) {
        let mut f = [1.0; 18];
        f.copy_from_slice(&k);
        let a = Actuator::new(ActuatorParams::default().scaled(&f)).unwrap();
        let closed = a.gamma_s(eta, v, u);
        let bis = gamma_s_bisect(&a, eta, v, u);
        prop_assert!(rel_close(closed, bis, 1e-9), "η={eta} v={v} u={u}: closed {closed} bisection {bis}");
    }
}

proptest! {
    // Γ has plateaus in u (saturation, the F_hM - F_rM level): many samples are skipped.
    #![proptest_config(ProptestConfig { cases: 20_000, max_global_rejects: 1_000_000, ..ProptestConfig::default() })]

    #[test]
    fn theta_inverts_gamma_where_strictly_increasing(
        speed in 1e-3f64..3.0,
        stroke in 1e-3f64..0.999,
        negative in any::<bool>(),
    ) {
        // Γ is flat in u where the input opposes the motion; sample where it can increase.
        let (v, u) = if negative { (-speed, -stroke) } else { (speed, stroke) };
        let a = act();
        let d = 1e-6;
        let g = a.gamma(v, u).lo;
        let below = a.gamma(v, u - d).lo;
        let above = a.gamma(v, u + d).lo;
        prop_assume!(below < g && g < above);
        let back = a.theta_s(v, g);
        prop_assert!((back - u).abs() <= 1e-9, "v={v} u={u} f={g} theta={back}");
    }

}

#[test]
fn rejects_bad_parameters_naming_the_field() {
    let bad = [
        ("a_h = -1.0", "a_h"),
        ("rho = 0.0", "rho"),
        ("q = nan", "q"),
        ("p_m = inf", "p_m"),
        ("u_b = 2.0", "u_b"),
    ];
    for (text, field) in bad {
        let e = ActuatorParams::from_toml_str(text).unwrap_err();
        match &e {
            ParamError::Invalid { field: f, .. } => assert_eq!(*f, field, "{text}"),
            other => panic!("{text}: unexpected {other}"),
        }
        assert!(e.to_string().contains(field), "{e}");
    }
    let e = ActuatorParams::from_toml_str("a_hh = 1.0").unwrap_err();
    assert!(e.to_string().contains("a_hh"), "{e}");
    assert!(Actuator::new(ActuatorParams {
        a_r: 0.0,
        ..Default::default()
    })
    .is_err());
}

#[test]
fn toml_defaults_to_table1() {
    let p = ActuatorParams::from_toml_str("p_m = 3.0e7").unwrap();
    assert_eq!(p.p_m, 3.0e7);
    assert_eq!(p.a_h, ActuatorParams::default().a_h);
}
