//! The excavlog log format: the one file format that simulations, the recorder daemon on
//! the machine and replay all write, and every tool reads.
//!
//! A log is an [MCAP](https://mcap.dev/spec) file:
//!
//! - **Channels** ([`Channel`], [`topics`]): `/controller/tick`, `/plant/state`,
//!   `/setpoint`, `/fault`, `/can/rx`, `/can/tx`, `/recorder/status`, `/operator/event`.
//!   Every message is protobuf (message encoding `protobuf`); the messages are defined in
//!   `schema/proto/excavlog/v1/*.proto` (package `excavlog.v1`, SI units, each field's unit
//!   in its comment as a `[unit: …]` tag: [`field_doc()`]) and generated into [`pb`].
//! - **Schemas**: encoding `protobuf`, name = the fully qualified message name (e.g.
//!   `excavlog.v1.Tick`), data = a `FileDescriptorSet` of the defining `.proto` file with its
//!   comments. Generic MCAP tools (Foxglove, Python `mcap-protobuf-support`) decode a log
//!   with no excavlog code.
//! - **Metadata**: one record named [`METADATA_NAME`] (`excavlog`) with string key/values
//!   ([`RunMetadata`], [`keys`]), always including `schema_version` ([`SCHEMA_VERSION`]) and
//!   `software_version`.
//! - **Attachments**: configuration files, the DBC, anything a replay needs to know what ran.
//! - **Layout**: chunked, zstd-compressed, indexed; header `library` = `excavlog <version>`,
//!   empty profile. See [`writer`] for chunking and durability.
//!
//! Write with [`LogWriter`], read with [`Log`], repair a cut file with [`recover()`].
//!
//! # Versioning
//!
//! [`SCHEMA_VERSION`] changes only for a change old readers would misread: a field renumbered
//! or retyped, a unit or meaning changed, a channel renamed. Adding protobuf fields (with new
//! numbers), [`pb::FaultFlag`] bits, channels or metadata keys is compatible and keeps the
//! version, because readers ignore what they do not know. A reader refuses logs of a newer
//! version than its own, and logs without one, and reads every older one. A new version
//! goes with a new protobuf package (`excavlog.v2`) if messages change incompatibly.
//!
//! History:
//! - **1**: the first format.
//! - **2**: a frame record ([`pb::CanFrame`]) keeps what the frame carried: `dlc` (new
//!   field 12: a remote frame's requested length, a raw DLC 9..15) and `bus` as each frame's
//!   own interface (version 1 wrote `can0` for every frame). The wire change is additive
//!   (the package stays `excavlog.v1`), but a version 1 reader would silently read a
//!   version 2 remote frame as DLC 0: hence the step. Version 1 logs read as before (their
//!   `dlc` is 0: a remote frame's length unknown, every other frame's the one of its data).

#![warn(missing_docs)]

pub mod channel;
pub mod error;
pub mod field_doc;
pub mod metadata;
pub mod reader;
pub mod recover;
mod scan;
pub mod writer;

/// The protobuf messages of the format (package `excavlog.v1`), generated at build time
/// from `schema/proto/excavlog/v1/*.proto`.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod pb {
    include!(concat!(env!("OUT_DIR"), "/excavlog.v1.rs"));
}

pub use channel::{topics, Channel, LogMessage, DESCRIPTOR_SET, MESSAGE_ENCODING, SCHEMA_ENCODING};
pub use error::error_chain;
pub use error::SchemaError;
pub use field_doc::{field_doc, FieldDoc, FIELD_DOCS};
pub use metadata::{keys, RunKind, RunMetadata, UnknownRunKind, METADATA_NAME};
pub use reader::{Log, LogAttachment, Messages, TopicInfo};
pub use recover::{recover, recover_bytes, RecoverReport, RECOVERY_METADATA_NAME};
pub use writer::{check_replaceable, partial_path, write_whole, LogWriter, WriterOptions};

/// Version of the log format this build writes and the newest it reads. See the crate
/// documentation for when it changes.
pub const SCHEMA_VERSION: u32 = 2;

/// Version of this software, written as `software_version` unless the caller gives one.
pub const SOFTWARE_VERSION: &str = env!("CARGO_PKG_VERSION");

/// The MCAP header's `library` field: `excavlog <version>`.
pub const LIBRARY: &str = concat!("excavlog ", env!("CARGO_PKG_VERSION"));
