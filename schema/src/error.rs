//! The one error type of the crate.
//!
//! Every variant names the file it is about (a path, or the name given to an in-memory log)
//! and what is wrong with it; the underlying error is its `source()`, not repeated in the
//! message, so `{:#}` (anyhow) prints each cause once. Variants about damaged files also
//! carry the byte offset where reading stopped.

use std::{io, path::PathBuf};

/// What went wrong while writing, reading or recovering a log.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SchemaError {
    /// An operating-system I/O call failed.
    #[error("{path}: {what}")]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// What was being done, e.g. "opening the log for reading".
        what: &'static str,
        /// The underlying error.
        #[source]
        cause: io::Error,
    },

    /// The MCAP library refused to write.
    #[error("{file}: writing the log failed while {what}")]
    Write {
        /// The file being written.
        file: String,
        /// What was being written, e.g. "a message on /controller/tick".
        what: String,
        /// The underlying error.
        #[source]
        cause: mcap::McapError,
    },

    /// The caller tried to set a metadata key that the writer sets itself.
    #[error("metadata key `{key}` is set by the log writer itself and cannot be given")]
    ReservedKey {
        /// The key.
        key: String,
    },

    /// The file has no bytes at all.
    #[error("{file}: the file is empty, not an MCAP log")]
    Empty {
        /// The file concerned.
        file: String,
    },

    /// The file does not start with the MCAP magic bytes.
    #[error("{file}: not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap {
        /// The file concerned.
        file: String,
    },

    /// The file ends in the middle of a record, or before its footer.
    #[error(
        "{file}: truncated: the file ends at byte {len} in the middle of a record or before its \
         footer (last complete record ends at byte {offset}); was the writer killed? \
         `schema::recover` keeps every complete chunk"
    )]
    Truncated {
        /// The file concerned.
        file: String,
        /// End of the last complete record.
        offset: u64,
        /// Length of the file.
        len: u64,
    },

    /// An MCAP record could not be read.
    #[error("{file}: corrupt MCAP record at byte {offset}")]
    Corrupt {
        /// The file concerned.
        file: String,
        /// Start of the record (or where reading stopped).
        offset: u64,
        /// What the MCAP reader found.
        #[source]
        cause: mcap::McapError,
    },

    /// A chunk failed its CRC, did not decompress, or holds unreadable records.
    #[error("{file}: chunk {chunk} (record at byte {offset}) is corrupt: {what}")]
    BadChunk {
        /// The file concerned.
        file: String,
        /// Index of the chunk in the file, counting from 0.
        chunk: u64,
        /// Start of the chunk record.
        offset: u64,
        /// What is wrong with it (CRC mismatch, decompression error, bad record...).
        what: String,
    },

    /// The MCAP structure is inconsistent (unknown channel, conflicting definitions, counts
    /// that do not match the statistics...).
    #[error("{file}: malformed log at byte {offset}: {what}")]
    Malformed {
        /// The file concerned.
        file: String,
        /// Where the problem was found.
        offset: u64,
        /// What is wrong.
        what: String,
    },

    /// No metadata record named `excavlog`: the file is MCAP but not an excavlog log.
    #[error(
        "{file}: no `excavlog` metadata record: this MCAP file was not written by excavlog \
         (or its start is damaged)"
    )]
    MissingMetadata {
        /// The file concerned.
        file: String,
    },

    /// The `excavlog` metadata has no `schema_version` key.
    #[error(
        "{file}: the `excavlog` metadata has no `schema_version`; refusing to guess the format"
    )]
    MissingSchemaVersion {
        /// The file concerned.
        file: String,
    },

    /// `schema_version` is not a positive integer.
    #[error("{file}: schema_version `{found}` is not a positive integer")]
    InvalidSchemaVersion {
        /// The file concerned.
        file: String,
        /// The value found.
        found: String,
    },

    /// The log was written in a newer format than this build understands.
    #[error(
        "{file}: schema_version {found} is newer than this build understands (up to \
         {supported}); read it with a newer excavlog"
    )]
    UnsupportedSchemaVersion {
        /// The file concerned.
        file: String,
        /// The version in the file.
        found: u32,
        /// The newest version this build reads.
        supported: u32,
    },

    /// A known channel is declared with another schema or encoding than the format says.
    #[error("{file}: channel {channel} is declared as {found}, expected schema `{expected}` in protobuf")]
    WrongSchema {
        /// The file concerned.
        file: String,
        /// The channel's topic.
        channel: String,
        /// The schema name the format defines for this channel.
        expected: &'static str,
        /// What was found: schema name, schema encoding and message encoding.
        found: String,
    },

    /// A message's bytes are not a valid protobuf encoding of its channel's message.
    #[error("{file}: channel {channel}, message {index}: cannot decode {schema}")]
    Decode {
        /// The file concerned.
        file: String,
        /// The channel's topic.
        channel: String,
        /// Index of the message within its channel, counting from 0.
        index: u64,
        /// The message type.
        schema: &'static str,
        /// What prost found.
        #[source]
        cause: prost::DecodeError,
    },

    /// `recover` was asked to write over its input.
    #[error("{path}: recover would overwrite its own input; give another output path")]
    SameFile {
        /// The path given twice.
        path: PathBuf,
    },

    /// A bug in a library used for parsing showed up on this input (it panicked; the panic was
    /// caught). The file is damaged in a way nobody expected.
    #[error("{file}: the MCAP parser failed on this input ({what}); the file is damaged")]
    ParserPanic {
        /// The file concerned.
        file: String,
        /// The panic message.
        what: String,
    },
}

impl SchemaError {
    /// Wraps an I/O error with the path and the action that failed.
    pub(crate) fn io(path: impl Into<PathBuf>, what: &'static str, source: io::Error) -> Self {
        SchemaError::Io {
            path: path.into(),
            what,
            cause: source,
        }
    }
}

/// An error with its chain of causes, `a: b: c` (a cause whose text the message already
/// holds is not repeated): for status lines, reports and tests, which print one line.
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(c) = src {
        let t = c.to_string();
        if !s.contains(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        src = c.source();
    }
    s
}
