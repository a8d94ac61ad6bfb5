//! The gyro as both machine models read it: the velocity with bias, white noise and
//! quantisation, and the position the machine reports (the integrated gyro, as on the
//! paper's machine, or the true angle). One implementation, so both models' sensors stay
//! the same bits for the same inputs and seed.

use crate::rng::Rng;

/// The gyro's error model (a model's parameters pass them in).
#[derive(Debug, Clone, Copy)]
pub(crate) struct GyroErrors {
    /// Bias [rad/s].
    pub bias: f64,
    /// Standard deviation of the white noise [rad/s]; 0 = none.
    pub noise_std: f64,
    /// Quantisation step [rad/s]; 0 = none.
    pub resolution: f64,
}

impl GyroErrors {
    /// The reading of the true velocity `w` [rad/s]: plus bias, plus noise (one draw of
    /// `rng` when there is noise), quantised.
    pub fn read(&self, w: f64, rng: &mut Rng) -> f64 {
        let mut v = w + self.bias;
        if self.noise_std > 0.0 {
            v += self.noise_std * rng.normal();
        }
        if self.resolution > 0.0 {
            v = (v / self.resolution).round() * self.resolution;
        }
        v
    }
}

/// The position a machine reports at each tick.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ReportedPosition {
    p_int: f64,
    first_read: bool,
}

impl ReportedPosition {
    /// Before the first read.
    pub fn new() -> Self {
        Self {
            p_int: 0.0,
            first_read: true,
        }
    }

    /// The position at a tick: with `integrate`, the integral of the gyro readings `v`
    /// over `period` from the true angle at the first read (`p_k = p_{k-1} + T v_k`); else
    /// the true angle `x_c`.
    pub fn read(&mut self, x_c: f64, v: f64, period: f64, integrate: bool) -> f64 {
        let p = if integrate {
            if self.first_read {
                self.p_int = x_c;
            } else {
                self.p_int += period * v;
            }
            self.p_int
        } else {
            x_c
        };
        self.first_read = false;
        p
    }
}
