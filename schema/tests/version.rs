//! The reader refuses logs whose format it does not know: newer or missing schema
//! version, no excavlog metadata, a known channel with the wrong schema.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

mod common;

use std::{collections::BTreeMap, io::Cursor};

use common::*;
use prost::Message as _;
use schema::{Channel, Log, SchemaError, METADATA_NAME};

/// A log written with the MCAP crate directly, as a future (or foreign) writer would:
/// `metadata` as the excavlog record (none if `None`), one tick on `/controller/tick`
/// declared with schema `schema_name` and message encoding `encoding`.
fn foreign_log(metadata: Option<&[(&str, &str)]>, schema_name: &str, encoding: &str) -> Vec<u8> {
    let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
    if let Some(entries) = metadata {
        let map: BTreeMap<String, String> = entries
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        w.write_metadata(&mcap::records::Metadata {
            name: METADATA_NAME.into(),
            metadata: map,
        })
        .unwrap();
    }
    let schema = w
        .add_schema(schema_name, "protobuf", Channel::Tick.schema_data())
        .unwrap();
    let ch = w
        .add_channel(schema, "/controller/tick", encoding, &BTreeMap::new())
        .unwrap();
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 0,
            publish_time: 0,
        },
        &tick(0).encode_to_vec(),
    )
    .unwrap();
    w.finish().unwrap();
    w.into_inner().into_inner()
}

const TICK: &str = "excavlog.v1.Tick";

#[test]
fn a_foreign_writer_following_the_format_is_read() {
    let bytes = foreign_log(Some(&[("schema_version", "1")]), TICK, "protobuf");
    let log = Log::from_bytes(&bytes).unwrap();
    assert_eq!(log.ticks(), &[(0, tick(0))]);
}

#[test]
fn newer_schema_version_is_refused_naming_the_version() {
    let bytes = foreign_log(Some(&[("schema_version", "999")]), TICK, "protobuf");
    let err = Log::from_bytes_named(&bytes, "future.mcap").unwrap_err();
    assert!(
        matches!(
            err,
            SchemaError::UnsupportedSchemaVersion {
                found: 999,
                supported: schema::SCHEMA_VERSION,
                ..
            }
        ),
        "{err}"
    );
    let msg = err.to_string();
    assert!(msg.contains("999") && msg.contains("future.mcap"), "{msg}");
}

#[test]
fn newer_version_wins_over_undecodable_messages() {
    // A v999 log may well have messages this build cannot decode: say "too new", not
    // "corrupt".
    let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
    let mut map = BTreeMap::new();
    map.insert("schema_version".to_owned(), "999".to_owned());
    let schema = w
        .add_schema(TICK, "protobuf", Channel::Tick.schema_data())
        .unwrap();
    let ch = w
        .add_channel(schema, "/controller/tick", "protobuf", &BTreeMap::new())
        .unwrap();
    let header = mcap::records::MessageHeader {
        channel_id: ch,
        sequence: 0,
        log_time: 0,
        publish_time: 0,
    };
    // Field 1 with wire type 7 (invalid).
    w.write_to_known_channel(&header, &[0x0f, 0xff]).unwrap();
    // Metadata after the messages.
    w.write_metadata(&mcap::records::Metadata {
        name: METADATA_NAME.into(),
        metadata: map,
    })
    .unwrap();
    w.finish().unwrap();
    let bytes = w.into_inner().into_inner();
    let err = Log::from_bytes(&bytes).unwrap_err();
    assert!(
        matches!(err, SchemaError::UnsupportedSchemaVersion { .. }),
        "{err}"
    );
}

#[test]
fn undecodable_message_names_channel_and_index() {
    let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
    let mut map = BTreeMap::new();
    map.insert("schema_version".to_owned(), "1".to_owned());
    w.write_metadata(&mcap::records::Metadata {
        name: METADATA_NAME.into(),
        metadata: map,
    })
    .unwrap();
    let schema = w
        .add_schema(TICK, "protobuf", Channel::Tick.schema_data())
        .unwrap();
    let ch = w
        .add_channel(schema, "/controller/tick", "protobuf", &BTreeMap::new())
        .unwrap();
    for (seq, data) in [tick(0).encode_to_vec(), vec![0x0f, 0xff]]
        .iter()
        .enumerate()
    {
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: seq as u32,
            log_time: seq as u64,
            publish_time: 0,
        };
        w.write_to_known_channel(&header, data).unwrap();
    }
    w.finish().unwrap();
    let bytes = w.into_inner().into_inner();
    let err = Log::from_bytes_named(&bytes, "bad.mcap").unwrap_err();
    match &err {
        SchemaError::Decode { channel, index, .. } => {
            assert_eq!(channel, "/controller/tick");
            assert_eq!(*index, 1);
        }
        other => panic!("{other}"),
    }
    assert!(err.to_string().contains("bad.mcap"));
}

#[test]
fn missing_schema_version_is_refused() {
    let bytes = foreign_log(Some(&[("kind", "sim")]), TICK, "protobuf");
    let err = Log::from_bytes(&bytes).unwrap_err();
    assert!(
        matches!(err, SchemaError::MissingSchemaVersion { .. }),
        "{err}"
    );
}

#[test]
fn invalid_schema_version_is_refused() {
    for bad in ["", "0", "one", "1.1", "-1", "99999999999"] {
        let bytes = foreign_log(Some(&[("schema_version", bad)]), TICK, "protobuf");
        let err = Log::from_bytes(&bytes).unwrap_err();
        assert!(
            matches!(err, SchemaError::InvalidSchemaVersion { .. }),
            "{bad:?}: {err}"
        );
    }
}

#[test]
fn missing_metadata_is_refused() {
    let bytes = foreign_log(None, TICK, "protobuf");
    let err = Log::from_bytes(&bytes).unwrap_err();
    assert!(matches!(err, SchemaError::MissingMetadata { .. }), "{err}");
}

#[test]
fn known_channel_with_another_schema_is_refused() {
    let bytes = foreign_log(Some(&[("schema_version", "1")]), "other.Tick", "protobuf");
    let err = Log::from_bytes(&bytes).unwrap_err();
    assert!(matches!(err, SchemaError::WrongSchema { .. }), "{err}");
    assert!(err.to_string().contains("/controller/tick"), "{err}");
    let bytes = foreign_log(Some(&[("schema_version", "1")]), TICK, "json");
    let err = Log::from_bytes(&bytes).unwrap_err();
    assert!(matches!(err, SchemaError::WrongSchema { .. }), "{err}");
}

#[test]
fn unknown_channels_are_listed_not_decoded() {
    let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
    let mut map = BTreeMap::new();
    map.insert("schema_version".to_owned(), "1".to_owned());
    w.write_metadata(&mcap::records::Metadata {
        name: METADATA_NAME.into(),
        metadata: map,
    })
    .unwrap();
    let ch = w
        .add_channel(0, "/future/thing", "cbor", &BTreeMap::new())
        .unwrap();
    let header = mcap::records::MessageHeader {
        channel_id: ch,
        sequence: 0,
        log_time: 0,
        publish_time: 0,
    };
    w.write_to_known_channel(&header, &[1, 2, 3]).unwrap();
    w.finish().unwrap();
    let log = Log::from_bytes(&w.into_inner().into_inner()).unwrap();
    assert_eq!(log.topics().len(), 1);
    assert_eq!(log.topics()[0].topic, "/future/thing");
    assert_eq!(log.topics()[0].message_count, 1);
    assert!(!log.topics()[0].known);
}
