//! Receiver-side check of a rolling counter (SPEC §8: +1 modulo 2^bits per frame).

/// Outcome of checking one received rolling counter value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CounterStatus {
    /// The first value seen (or the first after [`CounterCheck::reset`]).
    First,
    /// Exactly one step after the previous value (modulo the counter range).
    Ok,
    /// The same value as before: a stale or duplicated frame.
    Repeated,
    /// Not the expected value: frames were lost or reordered.
    Jump {
        /// The value that should have come.
        expected: u8,
        /// The value that came.
        got: u8,
        /// How many values were skipped (`got - expected` modulo the range).
        skipped: u8,
    },
    /// The value does not fit in the counter's bit width.
    Invalid {
        /// The value that came.
        got: u8,
    },
}

impl CounterStatus {
    /// Whether this outcome is acceptable (`First` or `Ok`).
    pub fn is_ok(self) -> bool {
        matches!(self, CounterStatus::First | CounterStatus::Ok)
    }
}

/// Receiver-side check of a rolling counter of 1..=8 bits: each value must be
/// the previous plus one, modulo `2^bits`.
#[derive(Debug, Clone, Copy)]
pub struct CounterCheck {
    modulus: u16,
    last: Option<u8>,
}

impl CounterCheck {
    /// A check for a counter of `bits` bits (clamped to 1..=8).
    pub fn new(bits: u8) -> Self {
        CounterCheck {
            modulus: 1u16 << bits.clamp(1, 8),
            last: None,
        }
    }

    /// Forgets the previous value: the next one is [`CounterStatus::First`].
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The last accepted value, if any.
    pub fn last(&self) -> Option<u8> {
        self.last
    }

    /// The value that should come next (0 before the first).
    pub fn expected(&self) -> u8 {
        self.last
            .map_or(0, |p| ((u16::from(p) + 1) % self.modulus) as u8)
    }

    /// Checks a received value and remembers it (a jump resynchronises on the
    /// new value, so one lost frame gives one fault, not a fault forever).
    pub fn check(&mut self, value: u8) -> CounterStatus {
        if u16::from(value) >= self.modulus {
            return CounterStatus::Invalid { got: value };
        }
        let prev = self.last.replace(value);
        match prev {
            None => CounterStatus::First,
            Some(p) => {
                let expected = ((u16::from(p) + 1) % self.modulus) as u8;
                if value == expected {
                    CounterStatus::Ok
                } else if value == p {
                    CounterStatus::Repeated
                } else {
                    let skipped = ((u16::from(value) + self.modulus - u16::from(expected))
                        % self.modulus) as u8;
                    CounterStatus::Jump {
                        expected,
                        got: value,
                        skipped,
                    }
                }
            }
        }
    }
}
