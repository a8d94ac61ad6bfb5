//! Position from the gyro (SPEC §8.1): each sample is integrated over its own interval,
//! the time since the previous sample by receive timestamps, never a held value per tick.
//! An interval longer than the gap threshold is a gap: it is integrated all the same and
//! reported with a bound on the position error it may have caused.

/// A gap between two gyro samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gap {
    /// Receive time of the sample before the gap [ns].
    pub from_ns: u64,
    /// Receive time of the sample after it [ns].
    pub to_ns: u64,
    /// Bound on the position error the gap may have caused [rad]: `gap × max |v|`, with
    /// `max |v|` the largest speed seen so far in the run, the samples at both ends included.
    pub error_bound: f64,
}

impl Gap {
    /// Length of the gap [s].
    pub fn seconds(&self) -> f64 {
        (self.to_ns - self.from_ns) as f64 / 1e9
    }
}

/// The integrator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Position {
    p: f64,
    last_ns: Option<u64>,
    gap_ns: u64,
    v_max: f64,
    bound: f64,
}

impl Position {
    /// Starts at `p0` [rad]; an interval longer than `gap_ns` is a gap.
    pub fn new(p0: f64, gap_ns: u64) -> Self {
        Self {
            p: p0,
            last_ns: None,
            gap_ns,
            v_max: 0.0,
            bound: 0.0,
        }
    }

    /// Integrates a sample of yaw rate `v` [rad/s] received at `rx_ns` over the interval
    /// since the previous sample (the first sample only starts the clock). Returns the gap
    /// it closed, if the interval was one. A sample older than the previous is ignored.
    pub fn on_sample(&mut self, rx_ns: u64, v: f64) -> Option<Gap> {
        if !v.is_finite() {
            return None;
        }
        self.v_max = self.v_max.max(v.abs());
        let Some(last) = self.last_ns else {
            self.last_ns = Some(rx_ns);
            return None;
        };
        if rx_ns < last {
            return None;
        }
        let dt_ns = rx_ns - last;
        self.p += v * (dt_ns as f64 / 1e9);
        self.last_ns = Some(rx_ns);
        if dt_ns > self.gap_ns {
            let gap = Gap {
                from_ns: last,
                to_ns: rx_ns,
                error_bound: dt_ns as f64 / 1e9 * self.v_max,
            };
            self.bound += gap.error_bound;
            Some(gap)
        } else {
            None
        }
    }

    /// The position [rad].
    pub fn p(&self) -> f64 {
        self.p
    }

    /// Sum of the error bounds of every gap so far [rad].
    pub fn error_bound(&self) -> f64 {
        self.bound
    }
}
