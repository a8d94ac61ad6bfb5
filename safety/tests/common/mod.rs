//! Tables the tests share: the fault bit and the heartbeat code of each cause, written from
//! `controller::faults` and the DBC's `FaultCode` value table.

use controller::faults;
use safety::{BusFaultKind, Cause, FrameFault};

/// The fault bit of a cause (the meanings of `controller::faults`).
pub fn model_bit(c: &Cause) -> u32 {
    match c {
        Cause::GyroStale { .. } => faults::STALE_SENSOR,
        Cause::GyroFrame(f) => match f {
            FrameFault::BadCrc { .. } => faults::BAD_CRC,
            FrameFault::NonFinite { .. } | FrameFault::NotAvailable => faults::NON_FINITE_INPUT,
            FrameFault::SensorStatus { .. } => faults::SENSOR_STATUS,
            FrameFault::OutOfRange { .. } | FrameFault::Malformed { .. } => faults::OUT_OF_RANGE,
        },
        Cause::GyroCounter { .. } => faults::COUNTER_JUMP,
        Cause::OperatorStale { .. } => faults::OPERATOR_STALE,
        Cause::OperatorFrame(_) | Cause::OperatorCounter { .. } => faults::OPERATOR_FRAME,
        Cause::EnableCleared | Cause::DeadManReleased => faults::OPERATOR_RELEASE,
        Cause::Controller { .. } => faults::CONTROLLER_OUTPUT,
        Cause::Bus { kind, .. } => match kind {
            BusFaultKind::Send | BusFaultKind::Overflow => faults::TX,
            BusFaultKind::Receive | BusFaultKind::Closed | BusFaultKind::Malformed => faults::BUS,
        },
        Cause::TickOverrun { .. } => faults::DEADLINE,
    }
}

/// The heartbeat's fault code (the DBC's `FaultCode` table).
pub fn model_code(c: &Cause) -> u8 {
    match c {
        Cause::GyroStale { .. } => 1,
        Cause::GyroCounter { .. } => 2,
        Cause::GyroFrame(FrameFault::BadCrc { .. }) => 3,
        Cause::GyroFrame(FrameFault::SensorStatus { .. }) => 5,
        Cause::GyroFrame(_) => 4,
        Cause::EnableCleared => 6,
        Cause::DeadManReleased => 7,
        // "SetPointRange" is a range; a non-finite ("not available") set-point is a bad frame.
        Cause::OperatorFrame(FrameFault::OutOfRange { .. }) => 11,
        Cause::OperatorFrame(_) | Cause::OperatorCounter { .. } => 8,
        Cause::Bus { .. } => 9,
        Cause::OperatorStale { .. } => 12,
        Cause::Controller { .. } => 13,
        // "TickOverrun".
        Cause::TickOverrun { .. } => 10,
    }
}
