//! Round trip of every message type and of the metadata, attachments and topic summary;
//! the schema records carry descriptor sets that define their messages.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

mod common;

use std::io::Cursor;

use common::*;
use prost::Message as _;
use schema::{
    keys, pb, topics, Channel, Log, LogWriter, RunMetadata, SchemaError, LIBRARY, SCHEMA_VERSION,
    SOFTWARE_VERSION,
};

#[test]
fn every_channel_round_trips() {
    let mut w = LogWriter::new(Cursor::new(Vec::new()), "mem", &meta()).unwrap();
    let ticks: Vec<_> = (0..25).map(|k| (k * 10_000_000, tick(k))).collect();
    let plants: Vec<_> = (0..25)
        .map(|k| (k * 10_000_000 + 1, plant_state(k)))
        .collect();
    let rx: Vec<_> = (0..30).map(|k| (k * 1000, can_frame(k))).collect();
    let tx: Vec<_> = (0..20).map(|k| (k * 1000 + 7, can_frame(k + 50))).collect();
    let setpoints = vec![
        (
            0,
            pb::Setpoint {
                t: 0.0,
                p_d: 1.5,
                source: "scenario".into(),
            },
        ),
        (
            5,
            pb::Setpoint {
                t: 5.0,
                p_d: -0.5,
                source: "operator".into(),
            },
        ),
    ];
    let faults = vec![(
        3,
        pb::Fault {
            t: 0.03,
            tick: 3,
            code: pb::FaultFlag::GyroCrc as u32 | pb::FaultFlag::GyroCounter as u32,
            cause: "bad CRC ünïcødé".into(),
            latched: true,
        },
    )];
    let statuses = vec![(
        9,
        pb::RecorderStatus {
            t: 1.0,
            ticks: 100,
            frames_rx: 200,
            frames_tx: 100,
            queue_depth: 4,
            dropped: 1,
            deadline_misses: 2,
            lateness_last: 1e-4,
            lateness_max: 3e-3,
            faults: 1,
            bytes_written: 12345,
        },
    )];
    let events = vec![(
        2,
        pb::OperatorEvent {
            t: 0.02,
            enable: true,
            deadman: true,
            p_d: 0.7,
            what: "enable".into(),
        },
    )];
    for (t, m) in &setpoints {
        w.write_setpoint(*t, m).unwrap();
    }
    for (t, m) in &events {
        w.write_operator_event(*t, m).unwrap();
    }
    for (t, m) in &ticks {
        w.write_tick(*t, m).unwrap();
    }
    for (t, m) in &plants {
        w.write_plant_state(*t, m).unwrap();
    }
    for (t, m) in &rx {
        w.write_can_rx(*t, m).unwrap();
    }
    for (t, m) in &tx {
        w.write_can_tx(*t, m).unwrap();
    }
    for (t, m) in &faults {
        w.write_fault(*t, m).unwrap();
    }
    for (t, m) in &statuses {
        w.write_recorder_status(*t, m).unwrap();
    }
    w.attach("config.toml", "application/toml", b"[a]\nb = 1\n")
        .unwrap();
    w.attach_at(77, "machine.dbc", "text/plain", b"VERSION \"\"")
        .unwrap();
    let bytes = w.finish_into_inner().unwrap().into_inner();

    let log = Log::from_bytes(&bytes).unwrap();
    assert_eq!(log.ticks(), &ticks[..]);
    assert_eq!(log.plant_states(), &plants[..]);
    assert_eq!(log.can_rx(), &rx[..]);
    assert_eq!(log.can_tx(), &tx[..]);
    assert_eq!(log.setpoints(), &setpoints[..]);
    assert_eq!(log.faults(), &faults[..]);
    assert_eq!(log.recorder_statuses(), &statuses[..]);
    assert_eq!(log.operator_events(), &events[..]);

    assert_eq!(log.library(), LIBRARY);
    assert_eq!(LIBRARY, format!("excavlog {SOFTWARE_VERSION}"));
    assert_eq!(log.schema_version(), SCHEMA_VERSION);
    let md = log.metadata();
    assert_eq!(md[keys::SCHEMA_VERSION], SCHEMA_VERSION.to_string());
    assert_eq!(md[keys::SOFTWARE_VERSION], SOFTWARE_VERSION);
    assert_eq!(md[keys::KIND], "sim");
    assert_eq!(md[keys::CONTROLLER], r#"{"name":"smc"}"#);
    assert_eq!(md[keys::PLANT], r#"{"name":"paper-swing"}"#);
    assert_eq!(md[keys::SCENARIO], r#"{"p_d":1.5}"#);
    assert_eq!(log.metadata_records().len(), 1);

    assert_eq!(log.attachments().len(), 2);
    let a = log.attachment("config.toml").unwrap();
    assert_eq!(a.media_type, "application/toml");
    assert_eq!(a.data, b"[a]\nb = 1\n");
    // Stamped with the latest log time written.
    assert_eq!(a.log_time, 24 * 10_000_000 + 1);
    assert_eq!(log.attachment("machine.dbc").unwrap().log_time, 77);

    let counts: Vec<(&str, u64, &str)> = log
        .topics()
        .iter()
        .map(|t| (t.topic.as_str(), t.message_count, t.schema_name.as_str()))
        .collect();
    assert_eq!(
        counts,
        vec![
            (topics::CAN_RX, 30, "excavlog.v1.CanFrame"),
            (topics::CAN_TX, 20, "excavlog.v1.CanFrame"),
            (topics::TICK, 25, "excavlog.v1.Tick"),
            (topics::FAULT, 1, "excavlog.v1.Fault"),
            (topics::OPERATOR_EVENT, 1, "excavlog.v1.OperatorEvent"),
            (topics::PLANT_STATE, 25, "excavlog.v1.PlantState"),
            (topics::RECORDER_STATUS, 1, "excavlog.v1.RecorderStatus"),
            (topics::SETPOINT, 2, "excavlog.v1.Setpoint"),
        ]
    );
    assert!(log
        .topics()
        .iter()
        .all(|t| t.known && t.message_encoding == "protobuf"));
    assert_eq!(log.message_count(), 105);
}

#[test]
fn empty_log_round_trips_with_every_channel_declared() {
    let w = LogWriter::new(Cursor::new(Vec::new()), "mem", &RunMetadata::new()).unwrap();
    let bytes = w.finish_into_inner().unwrap().into_inner();
    let log = Log::from_bytes(&bytes).unwrap();
    assert_eq!(log.topics().len(), Channel::ALL.len());
    assert_eq!(log.message_count(), 0);
    assert!(log.ticks().is_empty());
    assert_eq!(log.metadata().len(), 2, "schema and software versions only");
}

#[test]
fn schema_version_is_reserved() {
    let meta = RunMetadata::new().with(keys::SCHEMA_VERSION, "2");
    let err = LogWriter::new(Cursor::new(Vec::new()), "mem", &meta).unwrap_err();
    assert!(matches!(err, SchemaError::ReservedKey { .. }), "{err}");
}

#[test]
fn software_version_can_be_given() {
    let meta = RunMetadata::new().with(keys::SOFTWARE_VERSION, "0.1.0-3-gabcdef");
    let w = LogWriter::new(Cursor::new(Vec::new()), "mem", &meta).unwrap();
    let log = Log::from_bytes(&w.finish_into_inner().unwrap().into_inner()).unwrap();
    assert_eq!(log.metadata()[keys::SOFTWARE_VERSION], "0.1.0-3-gabcdef");
}

#[test]
fn schema_data_defines_each_message_with_units() {
    for ch in Channel::ALL {
        let fds = prost_types::FileDescriptorSet::decode(ch.schema_data()).unwrap();
        let (package, name) = ch.schema_name().rsplit_once('.').unwrap();
        let file = fds
            .file
            .iter()
            .find(|f| f.package() == package && f.message_type.iter().any(|m| m.name() == name))
            .unwrap_or_else(|| panic!("{} not in its descriptor set", ch.schema_name()));
        // Comments (with the units) travel with the schema.
        assert!(file.source_code_info.is_some(), "{}", ch.schema_name());
        assert_eq!(file.syntax(), "proto3");
    }
    let all = prost_types::FileDescriptorSet::decode(schema::DESCRIPTOR_SET).unwrap();
    assert_eq!(all.file.len(), 7);
}

#[test]
fn channel_table() {
    for ch in Channel::ALL {
        assert_eq!(Channel::from_topic(ch.topic()), Some(ch));
        assert_eq!(ch.to_string(), ch.topic());
    }
    assert_eq!(Channel::from_topic("/nope"), None);
    assert_eq!(Channel::Tick.topic(), "/controller/tick");
    assert_eq!(Channel::CanTx.schema_name(), "excavlog.v1.CanFrame");
    assert_eq!(
        "record".parse::<schema::RunKind>().unwrap(),
        schema::RunKind::Record
    );
    assert!("bogus".parse::<schema::RunKind>().is_err());
}
