//! Frame integrity: CRC-8 checksums and rolling (alive) counters.
//!
//! SPEC §8: a bad CRC or a counter jump on the gyro frame is a fault. The
//! project's DBC puts an 8-bit CRC in the last byte of its safety frames and
//! a 4-bit rolling counter beside it. The CRC covers **every other byte of the
//! payload, in order** (bytes `0..len` without the CRC byte itself), with the
//! algorithm the role configuration names ([`CrcKind`]):
//!
//! | name | poly | init | xorout | check("123456789") |
//! |---|---|---|---|---|
//! | `j1850` CRC-8 SAE J1850 (default) | 0x1D | 0xFF | 0xFF | 0x4B |
//! | `autosar` CRC-8 AUTOSAR (CRC8H2F) | 0x2F | 0xFF | 0xFF | 0xDF |
//!
//! Both are the AUTOSAR CRC library's `Crc_CalculateCRC8` / `Crc_CalculateCRC8H2F`
//! (not reflected), taken from the `crc` crate's catalogue. The CAN identifier is not
//! part of the CRC (no E2E data ID). The receiver's rolling-counter check is
//! [`CounterCheck`] (re-exported by the `safety` crate, which runs it).

use crc::{Crc, CRC_8_AUTOSAR, CRC_8_SAE_J1850};
use serde::{Deserialize, Serialize};

pub use crate::counter::{CounterCheck, CounterStatus};

/// The `crc` crate's CRC-8/SAE-J1850 (table-driven).
static J1850: Crc<u8> = Crc::<u8>::new(&CRC_8_SAE_J1850);
/// The `crc` crate's CRC-8/AUTOSAR (table-driven).
static AUTOSAR: Crc<u8> = Crc::<u8>::new(&CRC_8_AUTOSAR);

/// CRC-8 SAE J1850: poly 0x1D, init 0xFF, xorout 0xFF, not reflected.
pub fn crc8_j1850(bytes: &[u8]) -> u8 {
    J1850.checksum(bytes)
}

/// CRC-8 AUTOSAR (CRC8H2F): poly 0x2F, init 0xFF, xorout 0xFF, not reflected.
pub fn crc8_autosar(bytes: &[u8]) -> u8 {
    AUTOSAR.checksum(bytes)
}

/// Which CRC-8 a frame uses. Written `"j1850"` or `"autosar"` in TOML.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CrcKind {
    /// CRC-8 SAE J1850 ([`crc8_j1850`]).
    #[default]
    J1850,
    /// CRC-8 AUTOSAR CRC8H2F ([`crc8_autosar`]).
    Autosar,
}

impl CrcKind {
    fn algorithm(self) -> &'static Crc<u8> {
        match self {
            CrcKind::J1850 => &J1850,
            CrcKind::Autosar => &AUTOSAR,
        }
    }

    /// The CRC of `bytes`.
    pub fn compute(self, bytes: &[u8]) -> u8 {
        self.algorithm().checksum(bytes)
    }

    /// The CRC of a payload over all bytes except the one at `crc_byte`
    /// (the CRC's own position), as the project's frames use it. A `crc_byte`
    /// past the payload leaves every byte in.
    pub fn over_payload(self, payload: &[u8], crc_byte: usize) -> u8 {
        let mut d = self.algorithm().digest();
        match (payload.get(..crc_byte), payload.get(crc_byte + 1..)) {
            (Some(head), Some(tail)) => {
                d.update(head);
                d.update(tail);
            }
            _ => d.update(payload),
        }
        d.finalize()
    }
}

/// Sender-side rolling counter of 1..=8 bits.
#[derive(Debug, Clone, Copy)]
pub struct RollingCounter {
    modulus: u16,
    next: u8,
}

impl RollingCounter {
    /// A counter of `bits` bits (clamped to 1..=8) starting at 0.
    pub fn new(bits: u8) -> Self {
        RollingCounter {
            modulus: 1u16 << bits.clamp(1, 8),
            next: 0,
        }
    }

    /// Returns the value to send now and advances.
    pub fn next_value(&mut self) -> u8 {
        let v = self.next;
        self.next = ((u16::from(v) + 1) % self.modulus) as u8;
        v
    }

    /// The value the next call to [`RollingCounter::next_value`] returns.
    pub fn peek(&self) -> u8 {
        self.next
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    #[test]
    fn check_values() {
        assert_eq!(crc8_j1850(b"123456789"), 0x4B);
        assert_eq!(crc8_autosar(b"123456789"), 0xDF);
    }

    #[test]
    fn autosar_library_vectors() {
        // AUTOSAR SWS CRC Library, 8-bit SAE J1850 and 8-bit 0x2F examples.
        let cases: [(&[u8], u8, u8); 7] = [
            (&[0x00, 0x00, 0x00, 0x00], 0x59, 0x12),
            (&[0xF2, 0x01, 0x83], 0x37, 0xC2),
            (&[0x0F, 0xAA, 0x00, 0x55], 0x79, 0xC6),
            (&[0x00, 0xFF, 0x55, 0x11], 0xB8, 0x77),
            (
                &[0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF],
                0xCB,
                0x11,
            ),
            (&[0x92, 0x6B, 0x55], 0x8C, 0x33),
            (&[0xFF, 0xFF, 0xFF, 0xFF], 0x74, 0x6C),
        ];
        for (data, j1850, h2f) in cases {
            assert_eq!(crc8_j1850(data), j1850, "J1850 {data:02X?}");
            assert_eq!(crc8_autosar(data), h2f, "H2F {data:02X?}");
        }
        assert_eq!(crc8_j1850(&[]), 0x00);
    }

    #[test]
    fn over_payload_skips_crc_byte() {
        let p = [0xF2, 0x01, 0xAB, 0x83];
        assert_eq!(CrcKind::J1850.over_payload(&p, 2), 0x37);
        assert_eq!(CrcKind::Autosar.over_payload(&p, 2), 0xC2);
    }

    #[test]
    fn counter_check() {
        let mut c = CounterCheck::new(4);
        assert_eq!(c.check(14), CounterStatus::First);
        assert_eq!(c.check(15), CounterStatus::Ok);
        assert_eq!(c.check(0), CounterStatus::Ok);
        assert_eq!(c.check(0), CounterStatus::Repeated);
        assert_eq!(
            c.check(3),
            CounterStatus::Jump {
                expected: 1,
                got: 3,
                skipped: 2
            }
        );
        assert_eq!(c.check(4), CounterStatus::Ok);
        assert_eq!(c.check(16), CounterStatus::Invalid { got: 16 });
        assert_eq!(c.check(5), CounterStatus::Ok);
        c.reset();
        assert_eq!(c.check(9), CounterStatus::First);
    }

    #[test]
    fn rolling_counter_wraps() {
        let mut r = RollingCounter::new(4);
        let mut c = CounterCheck::new(4);
        for i in 0..40u32 {
            let v = r.next_value();
            assert_eq!(u32::from(v), i % 16);
            assert!(c.check(v).is_ok());
        }
        let mut r8 = RollingCounter::new(8);
        for _ in 0..255 {
            r8.next_value();
        }
        assert_eq!(r8.next_value(), 255);
        assert_eq!(r8.peek(), 0);
    }
}
