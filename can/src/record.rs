//! A [`Frame`] as the log format's frame record ([`schema::pb::CanFrame`]) and back:
//! the one conversion the recorder, `import-candump`, `export-candump` and the tests
//! use (feature `schema`).
//!
//! Records of schema version 1 have no `dlc` (it reads as 0) and read as before:
//! a remote frame of length 0, every other frame with the DLC of its data length.

use schema::pb;

use crate::frame::{Frame, FrameError, Iface, CAN_MAX_LEN};

/// The frame record of `f`, with `f`'s interface (or `default_bus` when it has
/// none) and its timestamp as the kernel timestamp (0 when absent).
pub fn to_record(f: &Frame, default_bus: &str) -> pb::CanFrame {
    pb::CanFrame {
        bus: if f.iface().is_empty() {
            default_bus.to_string()
        } else {
            f.iface().as_str().to_string()
        },
        id: f.id(),
        extended: f.is_extended(),
        fd: f.is_fd(),
        brs: f.brs(),
        esi: f.esi(),
        rtr: f.is_remote(),
        error: f.is_error(),
        data: f.data().to_vec(),
        hw_timestamp_ns: f.hw_timestamp_ns().unwrap_or(0),
        kernel_timestamp_ns: f.timestamp_ns().unwrap_or(0),
        dlc: u32::from(f.dlc()),
    }
}

/// The frame a record describes (any schema version), with its interface; the
/// timestamp is left unset (the caller picks the log time or a record timestamp).
pub fn from_record(m: &pb::CanFrame) -> Result<Frame, FrameError> {
    let dlc = u8::try_from(m.dlc).unwrap_or(u8::MAX);
    let f = if m.error {
        Frame::new_error(m.id, &m.data)?
    } else if m.rtr {
        let len = usize::from(dlc).min(CAN_MAX_LEN);
        let r = Frame::new_remote(m.id, m.extended, len)?;
        if dlc > 8 {
            r.with_raw_dlc(dlc)?
        } else {
            r
        }
    } else if m.fd {
        Frame::new_fd(m.id, m.extended, &m.data, m.brs, m.esi)?
    } else {
        let d = Frame::new(m.id, m.extended, &m.data)?;
        if dlc > 8 {
            d.with_raw_dlc(dlc)?
        } else {
            d
        }
    };
    Ok(f.with_iface(Iface::new(&m.bus)?))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_dlc_and_iface() {
        let frames = [
            Frame::new_remote(0x123, false, 7).unwrap(),
            Frame::new_remote(0x123, true, 8)
                .unwrap()
                .with_raw_dlc(9)
                .unwrap(),
            Frame::new(0x10, false, &[1; 8])
                .unwrap()
                .with_raw_dlc(14)
                .unwrap(),
            Frame::new_fd(0x10, true, &[2; 12], true, true).unwrap(),
            Frame::new_error(0x80, &[]).unwrap(),
        ];
        for f in frames {
            let f = f.with_iface(Iface::new("vcan3").unwrap());
            let r = to_record(&f, "can0");
            assert_eq!(r.bus, "vcan3");
            let g = from_record(&r).unwrap();
            assert_eq!(g, f);
            assert_eq!((g.dlc(), g.iface().as_str()), (f.dlc(), "vcan3"));
        }
        let r = to_record(&Frame::new(1, false, &[]).unwrap(), "can9");
        assert_eq!(r.bus, "can9");
    }

    /// A record as schema version 1 wrote it (no `dlc`) still reads.
    #[test]
    fn both_receive_timestamps_reach_the_record() {
        let f = Frame::new(0x120, false, &[1; 8])
            .unwrap()
            .with_timestamp_ns(Some(1_700_000_000_123_456_789))
            .with_hw_timestamp_ns(Some(42_000));
        let r = to_record(&f, "can0");
        assert_eq!(r.kernel_timestamp_ns, 1_700_000_000_123_456_789);
        assert_eq!(r.hw_timestamp_ns, 42_000);
        let none = to_record(&Frame::new(0x120, false, &[]).unwrap(), "can0");
        assert_eq!((none.kernel_timestamp_ns, none.hw_timestamp_ns), (0, 0));
    }

    #[test]
    fn version_1_record_reads() {
        let v1 = pb::CanFrame {
            bus: "can0".into(),
            id: 0x120,
            data: vec![1, 2, 3],
            ..pb::CanFrame::default()
        };
        let f = from_record(&v1).unwrap();
        assert_eq!((f.len(), f.dlc(), f.data()), (3, 3, &[1u8, 2, 3][..]));
        let rtr = pb::CanFrame { rtr: true, ..v1 };
        let f = from_record(&rtr).unwrap();
        assert!(f.is_remote());
        assert_eq!(f.len(), 0);
    }
}
