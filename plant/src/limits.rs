//! The ranges every number of a scenario (and of the recorder's trial configuration and
//! command lines, which reuse them) must lie in. Each bound is there so that no input can
//! make a run divide by zero, loop without end or allocate without bound; each error names
//! the field, its value and the range.

use hydraulics::ParamError;

/// Shortest controller period [s] (1 kHz).
pub const PERIOD_MIN: f64 = 1e-3;
/// Longest controller period [s] (1 Hz).
pub const PERIOD_MAX: f64 = 1.0;
/// Most ticks after tick 0 of a simulated run: `sim` holds the whole trace in memory
/// (about 250 bytes a tick, so at most about 250 MB).
pub const MAX_TICKS: u64 = 1_000_000;
/// Longest time anywhere [s]: a recording, the simulated machine's run, a set-point step,
/// an injected fault, the simulated operator's enable (30 days).
pub const TIME_MAX: f64 = 30.0 * 86_400.0;
/// Most steps of a set-point schedule (the schedule is searched every tick).
pub const MAX_SETPOINTS: usize = 1_000;
/// Largest set-point magnitude [rad] (about 16 turns).
pub const P_D_MAX: f64 = 100.0;
/// Smallest plant integration step [s].
pub const STEP_MIN: f64 = 1e-6;
/// Largest plant integration step [s].
pub const STEP_MAX: f64 = 1e-3;
/// Longest valve deadtime of the plant [s].
pub const TD_MAX: f64 = 10.0;
/// Largest gyro noise standard deviation [rad/s].
pub const GYRO_NOISE_MAX: f64 = 10.0;
/// Largest gyro bias magnitude [rad/s].
pub const GYRO_BIAS_MAX: f64 = 10.0;
/// Largest gyro quantisation step [rad/s].
pub const GYRO_RESOLUTION_MAX: f64 = 1.0;
/// Largest friction and external torque magnitudes [N m, N m s/rad].
pub const TORQUE_MAX: f64 = 1e9;

/// `Ok` when `value` is finite and in `lo..=hi`, else an error naming `field` with
/// `reason` (which states the range).
pub fn within(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    reason: &'static str,
) -> Result<(), ParamError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ParamError::Invalid {
            field,
            value,
            reason,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn within_rejects_non_finite_and_outside() {
        assert!(within("x", 0.5, 0.0, 1.0, "r").is_ok());
        assert!(within("x", 1.0, 0.0, 1.0, "r").is_ok());
        for v in [f64::NAN, f64::INFINITY, -1e-9, 1.000_001, 1e300] {
            let e = within("x", v, 0.0, 1.0, "must be between 0 and 1").unwrap_err();
            assert!(e.to_string().contains("`x`"), "{e}");
        }
    }
}
