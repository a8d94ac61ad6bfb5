//! Parsers of the command lines' numbers (clap `value_parser`s): each checks the range
//! and says it, so that clap names the flag and exits 2.

use recorder::trial::limits;

fn number(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("`{s}` is not a finite number"))
    }
}

fn between(s: &str, lo: f64, hi: f64, unit: &str) -> Result<f64, String> {
    let v = number(s)?;
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(format!("must be between {lo} and {hi}{unit}"))
    }
}

/// `--duration` of `record` and `machine`: > 0 and at most 30 days [s].
pub fn duration(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v > 0.0 && v <= limits::DURATION_MAX {
        Ok(v)
    } else {
        Err(format!(
            "must be a time > 0 and at most {} s (30 days)",
            limits::DURATION_MAX
        ))
    }
}

/// A time from the start (`--enable-at`): 0 to 30 days [s].
pub fn time(s: &str) -> Result<f64, String> {
    between(s, limits::TIME.0, limits::TIME.1, " s (30 days)")
}

/// The plant's valve deadtime (`--plant-td`): 0 to 10 s.
pub fn deadtime(s: &str) -> Result<f64, String> {
    between(s, 0.0, plant::limits::TD_MAX, " s")
}

/// A set-point in degrees (`--pd-deg`): at most 100 rad (about 5730°) either way.
pub fn set_point_deg(s: &str) -> Result<f64, String> {
    let m = plant::limits::P_D_MAX.to_degrees().floor();
    between(s, -m, m, " degrees")
}

/// Gyro noise standard deviation (`--gyro-noise`): 0 to 10 rad/s.
pub fn gyro_noise(s: &str) -> Result<f64, String> {
    between(s, 0.0, plant::limits::GYRO_NOISE_MAX, " rad/s")
}

/// Gyro bias (`--gyro-bias`): -10 to 10 rad/s.
pub fn gyro_bias(s: &str) -> Result<f64, String> {
    let m = plant::limits::GYRO_BIAS_MAX;
    between(s, -m, m, " rad/s")
}

/// External torque (`--external-torque`): -1e9 to 1e9 N m.
pub fn torque(s: &str) -> Result<f64, String> {
    let m = plant::limits::TORQUE_MAX;
    between(s, -m, m, " N m")
}
