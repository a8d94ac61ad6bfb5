//! The shipped DBC and role table: layout, scalings, encode/decode round trips
//! of every role signal within its resolution, CRC and fault detection.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use std::path::PathBuf;

use proptest::prelude::*;
use recorder::dbc::{ByteOrder, ValueKind};
use recorder::integrity::{crc8_j1850, CounterCheck, CounterStatus, CrcKind, RollingCounter};
use recorder::roles::{OperatorInput, RecorderStatus, RoleFault};
use recorder::{Dbc, Frame, RoleCodecs, Roles};

fn dbc_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("dbc/excavator.dbc")
}

fn dbc() -> Dbc {
    Dbc::from_file(dbc_path()).unwrap()
}

fn codecs() -> RoleCodecs {
    RoleCodecs::new(&dbc(), &Roles::default()).unwrap()
}

#[test]
fn built_in_copy_matches_file() {
    let text = std::fs::read_to_string(dbc_path()).unwrap();
    assert_eq!(text, recorder::EXCAVATOR_DBC);
    assert_eq!(dbc().source(), recorder::EXCAVATOR_DBC);
}

#[test]
fn messages_ids_and_scalings() {
    let d = dbc();
    let expect = [
        ("SwingGyro", 0x120, Some(10), "GYRO"),
        ("SpoolCommand", 0x200, Some(10), "RECORDER"),
        ("Operator", 0x300, Some(20), "PANEL"),
        ("RecorderStatus", 0x7A0, Some(10), "RECORDER"),
    ];
    assert_eq!(d.messages().len(), expect.len());
    for (name, id, cycle, tx) in expect {
        let m = d.message_by_name(name).unwrap();
        assert_eq!(m.id(), id, "{name}");
        assert!(!m.is_extended());
        assert_eq!(m.size(), 8);
        assert_eq!(m.cycle_time_ms(), cycle, "{name}");
        assert_eq!(m.transmitter(), Some(tx));
        assert_eq!(d.message_by_id(id, false).unwrap().name(), name);
    }
    let yaw = d
        .message_by_name("SwingGyro")
        .unwrap()
        .signal("YawRate")
        .unwrap();
    assert_eq!(yaw.size(), 24);
    assert_eq!(yaw.kind(), ValueKind::Signed);
    assert_eq!(yaw.byte_order(), ByteOrder::LittleEndian);
    assert_eq!(yaw.factor(), 1e-6);
    assert_eq!((yaw.min(), yaw.max()), (-4.0, 4.0));
    assert_eq!(yaw.unit(), "rad/s");
    let u = d
        .message_by_name("SpoolCommand")
        .unwrap()
        .signal("SpoolU")
        .unwrap();
    assert!((u.factor() - 1.0 / 32767.0).abs() < 1e-18);
    assert_eq!(u.size(), 16);
    let sp = d
        .message_by_name("Operator")
        .unwrap()
        .signal("SetPoint")
        .unwrap();
    assert_eq!(sp.factor(), 1e-5);
    let st = d
        .message_by_name("SwingGyro")
        .unwrap()
        .signal("GyroStatus")
        .unwrap();
    assert_eq!(st.describe(0), Some("OK"));
    let fc = d
        .message_by_name("RecorderStatus")
        .unwrap()
        .signal("FaultCode")
        .unwrap();
    assert_eq!(fc.describe(3), Some("GyroCrc"));
}

#[test]
fn roles_toml_file_equals_defaults() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("dbc/roles.toml");
    let r = Roles::from_file(path).unwrap();
    assert_eq!(r, Roles::default());
    let again = Roles::from_toml_str(&r.to_toml_string()).unwrap();
    assert_eq!(again, r);
    // Partial tables take the defaults for the rest.
    let partial = Roles::from_toml_str("[gyro]\ncrc_kind = \"autosar\"\n").unwrap();
    assert_eq!(partial.gyro.crc_kind, CrcKind::Autosar);
    assert_eq!(partial.gyro.message, "SwingGyro");
    assert_eq!(partial.spool, Roles::default().spool);
}

#[test]
fn roles_errors_name_the_role() {
    let e = Roles::from_toml_str("[gyro]\nnope = 1\n").unwrap_err();
    assert!(e.to_string().contains("nope"), "{e}");
    let mut r = Roles::default();
    r.gyro.yaw_rate = "Missing".into();
    let e = RoleCodecs::new(&dbc(), &r).unwrap_err();
    assert!(
        e.to_string().contains("gyro.yaw_rate") && e.to_string().contains("Missing"),
        "{e}"
    );
    let mut r = Roles::default();
    r.spool.message = "NoSuchMessage".into();
    let e = RoleCodecs::new(&dbc(), &r).unwrap_err();
    assert!(e.to_string().contains("NoSuchMessage"), "{e}");
    let mut r = Roles::default();
    r.gyro.crc = "YawRate".into();
    let e = RoleCodecs::new(&dbc(), &r).unwrap_err();
    assert!(e.to_string().contains("gyro.crc"), "{e}");
    let mut r = Roles::default();
    r.gyro.counter = "YawRate".into();
    assert!(RoleCodecs::new(&dbc(), &r).is_err());
}

#[test]
fn sent_ids_are_spool_and_status() {
    assert_eq!(codecs().sent_ids(), [(0x200, false), (0x7A0, false)]);
}

#[test]
fn gyro_frame_layout_and_crc() {
    let c = codecs();
    let f = c.gyro.encode(1.234567, 0, 5).unwrap();
    assert_eq!(f.id(), 0x120);
    let d = f.data();
    assert_eq!(d.len(), 8);
    // 1.234567 rad/s = raw 1234567 = 0x12D687, little endian in bytes 0..3.
    assert_eq!(d[..3], [0x87, 0xD6, 0x12]);
    assert_eq!(d[6] & 0x0F, 5);
    assert_eq!(d[7], crc8_j1850(&d[..7]));
    let r = c.gyro.decode(&f).unwrap();
    assert!((r.yaw_rate - 1.234567).abs() < 1e-12);
    assert_eq!(r.counter, 5);
    // Negative values are two's complement over 24 bits.
    let f = c.gyro.encode(-1e-6, 0, 0).unwrap();
    assert_eq!(f.data()[..3], [0xFF, 0xFF, 0xFF]);
}

#[test]
fn gyro_faults() {
    let c = codecs();
    let good = c.gyro.encode(0.5, 0, 1).unwrap();
    // Flip one payload bit: CRC mismatch.
    let mut d = [0u8; 8];
    d.copy_from_slice(good.data());
    d[1] ^= 0x10;
    let bad = Frame::new(0x120, false, &d).unwrap();
    assert!(matches!(c.gyro.decode(&bad), Err(RoleFault::BadCrc { .. })));
    // Out of range (5 rad/s > 4) with a correct CRC.
    let mut d = [0u8; 8];
    let raw: i32 = 5_000_000;
    d[..3].copy_from_slice(&raw.to_le_bytes()[..3]);
    c.gyro.seal(&mut d);
    let f = Frame::new(0x120, false, &d).unwrap();
    assert!(matches!(
        c.gyro.decode(&f),
        Err(RoleFault::OutOfRange {
            signal: "yaw_rate",
            ..
        })
    ));
    // Sensor status not OK.
    let f = c.gyro.encode(0.1, 3, 2).unwrap();
    assert_eq!(
        c.gyro.decode(&f),
        Err(RoleFault::SensorStatus { status: 3 })
    );
    // Short, wrong id, remote.
    let f = Frame::new(0x120, false, &[0; 7]).unwrap();
    assert_eq!(c.gyro.decode(&f), Err(RoleFault::Short { need: 8, got: 7 }));
    let f = Frame::new(0x121, false, &[0; 8]).unwrap();
    assert_eq!(c.gyro.decode(&f), Err(RoleFault::WrongId { id: 0x121 }));
    let f = Frame::new_remote(0x120, false, 8).unwrap();
    assert_eq!(c.gyro.decode(&f), Err(RoleFault::WrongKind));
    // Encoding refuses non-finite and out-of-range values.
    assert!(c.gyro.encode(f64::NAN, 0, 0).is_err());
    assert!(c.gyro.encode(4.5, 0, 0).is_err());
}

#[test]
fn counter_jump_detection_on_a_stream() {
    let c = codecs();
    let mut tx = RollingCounter::new(c.gyro.counter_bits());
    let mut rx = CounterCheck::new(c.gyro.counter_bits());
    let mut statuses = vec![];
    for i in 0..40 {
        let f = c.gyro.encode(0.0, 0, tx.next_value()).unwrap();
        if i == 20 || i == 21 {
            continue; // two frames lost
        }
        let r = c.gyro.decode(&f).unwrap();
        statuses.push(rx.check(r.counter));
    }
    let jumps: Vec<_> = statuses.iter().filter(|s| !s.is_ok()).collect();
    assert_eq!(
        jumps,
        [&CounterStatus::Jump {
            expected: 4,
            got: 6,
            skipped: 2
        }]
    );
}

#[test]
fn spool_encoding() {
    let c = codecs();
    for (u, raw) in [(1.0, 32767i16), (-1.0, -32767), (0.0, 0), (0.25, 8192)] {
        let f = c.spool.encode(u, true, 3).unwrap();
        assert_eq!(
            i16::from_le_bytes([f.data()[0], f.data()[1]]),
            raw,
            "u = {u}"
        );
        assert_eq!(f.data()[2] & 1, 1);
        assert_eq!(f.data()[7], crc8_j1850(&f.data()[..7]));
        let back = c.spool.decode(&f).unwrap();
        assert!((back.u - u).abs() <= 0.5 / 32767.0);
        assert!(back.enable);
        assert_eq!(back.counter, 3);
    }
    assert!(c.spool.encode(1.01, true, 0).is_err());
    assert!(c.spool.encode(f64::INFINITY, true, 0).is_err());
    assert!(c.spool.encode(0.0, true, 16).is_err());
}

#[test]
fn status_heartbeat() {
    let c = codecs();
    let s = RecorderStatus {
        state: 2,
        fault: 3,
        tick: 123_456_789,
        drops: 1_000_000,
    };
    let f = c.status.encode(&s).unwrap();
    assert_eq!(f.id(), 0x7A0);
    let back = c.status.decode(&f).unwrap();
    assert_eq!(back.state, 2);
    assert_eq!(back.fault, 3);
    assert_eq!(back.tick, 123_456_789);
    assert_eq!(back.drops, 65535, "drops saturate");
    let wrap = RecorderStatus {
        tick: (1u64 << 32) + 7,
        ..s
    };
    assert_eq!(
        c.status
            .decode(&c.status.encode(&wrap).unwrap())
            .unwrap()
            .tick,
        7
    );
}

#[test]
fn generic_decode_of_every_message() {
    let d = dbc();
    let f = d
        .encode(
            "Operator",
            &[
                ("Enable", 1.0),
                ("DeadMan", 1.0),
                ("SetPoint", -1.25),
                ("OpCounter", 9.0),
            ],
        )
        .unwrap();
    let dec = d.decode_frame(&f).unwrap().unwrap();
    assert_eq!(dec.message().name(), "Operator");
    let names: Vec<_> = dec.iter().map(|(s, _)| s.name().to_string()).collect();
    assert_eq!(
        names,
        ["Enable", "DeadMan", "SetPoint", "OpCounter", "OpCrc"]
    );
    assert!((dec.get("SetPoint").unwrap() + 1.25).abs() < 1e-9);
    assert!(d.decode(0x555, false, &[0; 8]).unwrap().is_none());
}

proptest! {
    #[test]
    fn gyro_round_trip(v in -4.0f64..=4.0, status in 0u8..1, counter in 0u8..16) {
        let c = codecs();
        let f = c.gyro.encode(v, status, counter).unwrap();
        let r = c.gyro.decode(&f).unwrap();
        prop_assert!((r.yaw_rate - v).abs() <= 0.5e-6 + 1e-12);
        prop_assert_eq!(r.counter, counter);
    }

    #[test]
    fn spool_round_trip(u in -1.0f64..=1.0, enable: bool, counter in 0u8..16) {
        let c = codecs();
        let f = c.spool.encode(u, enable, counter).unwrap();
        let r = c.spool.decode(&f).unwrap();
        prop_assert!((r.u - u).abs() <= 0.5 / 32767.0 + 1e-12);
        prop_assert_eq!(r.enable, enable);
        prop_assert_eq!(r.counter, counter);
    }

    #[test]
    fn operator_round_trip(p in -20.0f64..=20.0, enable: bool, dead_man: bool, counter in 0u8..16) {
        let c = codecs();
        let input = OperatorInput { enable, dead_man, set_point: p, counter: Some(counter) };
        let f = c.operator.encode(&input).unwrap();
        let r = c.operator.decode(&f).unwrap();
        prop_assert!((r.set_point - p).abs() <= 0.5e-5 + 1e-12);
        prop_assert_eq!(r.enable, enable);
        prop_assert_eq!(r.dead_man, dead_man);
        prop_assert_eq!(r.counter, Some(counter));
    }

    #[test]
    fn status_round_trip(state in 0u8..16, fault: u8, tick: u32, drops: u16) {
        let c = codecs();
        let s = RecorderStatus { state, fault, tick: u64::from(tick), drops: u64::from(drops) };
        prop_assert_eq!(c.status.decode(&c.status.encode(&s).unwrap()).unwrap(), s);
    }

    #[test]
    fn any_single_bit_flip_is_caught(v in -4.0f64..=4.0, counter in 0u8..16, bit in 0usize..64) {
        let c = codecs();
        let f = c.gyro.encode(v, 0, counter).unwrap();
        let mut d = [0u8; 8];
        d.copy_from_slice(f.data());
        d[bit / 8] ^= 1 << (bit % 8);
        let g = Frame::new(0x120, false, &d).unwrap();
        let caught = matches!(c.gyro.decode(&g), Err(RoleFault::BadCrc { .. }));
        prop_assert!(caught, "bit {} not caught", bit);
    }

    #[test]
    fn decoding_arbitrary_payloads_never_panics(data in proptest::collection::vec(any::<u8>(), 0..=8)) {
        let c = codecs();
        let d = dbc();
        for id in [0x120u32, 0x200, 0x300, 0x7A0] {
            let f = Frame::new(id, false, &data).unwrap();
            let _ = c.gyro.decode(&f);
            let _ = c.spool.decode(&f);
            let _ = c.operator.decode(&f);
            let _ = c.status.decode(&f);
            if let Ok(Some(dec)) = d.decode_frame(&f) {
                for (_, v) in dec.iter() {
                    prop_assert!(v.is_finite());
                }
            }
        }
    }
}
