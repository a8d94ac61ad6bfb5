//! [`recover()`]: rebuilds a valid, indexed log from a damaged one, typically a
//! `.mcap.partial` left by a writer that was killed or lost power.
//!
//! The input is read record by record from the start, without its summary or footer (a
//! cut file has neither). Everything in the records read whole is kept: the metadata, the
//! attachments, and every message of every chunk that decompresses and passes its CRC.
//! Reading stops at the first record whose framing is unreadable, normally the one the cut
//! went through; a chunk that is complete but corrupt is dropped and reading goes on. The
//! output has the original schema and channel ids, sequence numbers and times, plus a
//! metadata record named `excavlog.recovery` that says what was lost. [`recover()`] writes
//! it to a temporary name next to the output and renames it only when it is complete and
//! holds an excavlog log (its `excavlog` metadata and at least one message); otherwise it
//! removes the temporary file and fails, so no output that looks complete is left behind.

use std::{
    collections::BTreeMap,
    fs::{File, OpenOptions},
    io::{self, BufWriter, Cursor, Seek, Write},
    path::{Path, PathBuf},
};

use mcap::records::MessageHeader;

use crate::{
    error::SchemaError,
    metadata::{keys, METADATA_NAME},
    scan::{scan, AttachmentRec, ChannelDef, Mode, SchemaDef, Visitor},
    writer::{sync_parent_dir, WriterOptions},
};

/// Name of the metadata record that [`recover()`] adds to its output.
pub const RECOVERY_METADATA_NAME: &str = "excavlog.recovery";

/// What [`recover()`] kept and lost.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct RecoverReport {
    /// Size of the input, in bytes.
    pub input_bytes: u64,
    /// Bytes at the start of the input read as whole records (all of it for a complete file).
    pub bytes_kept: u64,
    /// Bytes at the tail that could not be read (`input_bytes - bytes_kept`): the record the
    /// cut went through and anything after it.
    pub bytes_lost: u64,
    /// Messages kept.
    pub messages: u64,
    /// Chunks kept (a writer's first chunk holds only the channel definitions).
    pub chunks: u64,
    /// Complete chunks dropped because they failed their CRC or did not decode.
    pub chunks_dropped: u64,
    /// Messages dropped because their channel definition was lost.
    pub orphan_messages: u64,
    /// Attachments kept.
    pub attachments: u64,
    /// Metadata records kept (not counting the one `recover` adds).
    pub metadata_records: u64,
    /// Whether the input had its footer, i.e. was not cut.
    pub input_complete: bool,
    /// The input's schema version, if its `excavlog` metadata was read.
    pub schema_version: Option<String>,
    /// Whether a metadata record named `excavlog` was read (with or without a version).
    pub excavlog_metadata: bool,
    /// Why reading stopped before the end of the input, if it did.
    pub stop_reason: Option<String>,
    /// Records and chunks skipped or dropped, one line each.
    pub problems: Vec<String>,
}

impl RecoverReport {
    /// Whether anything at all was lost.
    pub fn lost_anything(&self) -> bool {
        self.bytes_lost > 0
            || self.chunks_dropped > 0
            || self.orphan_messages > 0
            || !self.problems.is_empty()
    }
}

impl std::fmt::Display for RecoverReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "kept {} messages in {} chunks, {} attachments, {} metadata records; lost {} of {} \
             bytes at the tail, {} corrupt chunks, {} messages without a channel",
            self.messages,
            self.chunks,
            self.attachments,
            self.metadata_records,
            self.bytes_lost,
            self.input_bytes,
            self.chunks_dropped,
            self.orphan_messages
        )?;
        if let Some(reason) = &self.stop_reason {
            write!(f, " ({reason})")?;
        }
        Ok(())
    }
}

/// Recovers the log at `input` into a new, valid log at `output` (written to a temporary
/// file next to it first, renamed when complete; an existing `output` is replaced). Fails,
/// leaving no output, when `input` cannot be read or is not MCAP at all, when what could be
/// read holds no `excavlog` metadata ([`SchemaError::MissingMetadata`] or
/// [`SchemaError::MissingSchemaVersion`]) or no message ([`SchemaError::Malformed`]), or
/// when `output` cannot be written. Damage inside a usable log is reported.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, SchemaError> {
    let same = match (input.canonicalize(), output.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => input == output,
    };
    if same {
        return Err(SchemaError::SameFile {
            path: output.to_owned(),
        });
    }
    let bytes = std::fs::read(input)
        .map_err(|e| SchemaError::io(input, "reading the log to recover", e))?;
    let name = input.display().to_string();
    let (file, temp) = create_temp(output)?;
    let result = recover_into(&bytes, &name, BufWriter::new(file))
        .and_then(|(buffered, report)| {
            check_usable(&report, &name)?;
            let file = buffered
                .into_inner()
                .map_err(|e| SchemaError::io(&temp, "writing the recovered log", e.into_error()))?;
            file.sync_all()
                .map_err(|e| SchemaError::io(&temp, "syncing the recovered log", e))?;
            Ok(report)
        })
        .and_then(|report| {
            std::fs::rename(&temp, output)
                .map_err(|e| SchemaError::io(output, "renaming the recovered log", e))?;
            Ok(report)
        });
    match result {
        Ok(report) => {
            // Best effort: the file itself is synced.
            let _ = sync_parent_dir(output);
            Ok(report)
        }
        Err(e) => {
            // Never leave a half-written or unusable output behind.
            let _ = std::fs::remove_file(&temp);
            Err(e)
        }
    }
}

/// Creates (`create_new`: never truncating anything) a temporary file next to `output`,
/// named `OUTPUT.recovering-PID[-N]`.
fn create_temp(output: &Path) -> Result<(File, PathBuf), SchemaError> {
    let pid = std::process::id();
    let mut last = None;
    for n in 0..100u32 {
        let mut s = output.as_os_str().to_owned();
        s.push(if n == 0 {
            format!(".recovering-{pid}")
        } else {
            format!(".recovering-{pid}-{n}")
        });
        let temp = PathBuf::from(s);
        match OpenOptions::new().write(true).create_new(true).open(&temp) {
            Ok(f) => return Ok((f, temp)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last = Some((temp, e)),
            Err(e) => return Err(SchemaError::io(&temp, "creating the recovered log", e)),
        }
    }
    let (temp, e) = last.unwrap_or_else(|| (output.to_owned(), io::ErrorKind::Other.into()));
    Err(SchemaError::io(&temp, "creating the recovered log", e))
}

/// Whether a recovered log is worth keeping: the `excavlog` metadata with its schema
/// version, and at least one message.
fn check_usable(report: &RecoverReport, name: &str) -> Result<(), SchemaError> {
    if !report.excavlog_metadata {
        return Err(SchemaError::MissingMetadata {
            file: name.to_owned(),
        });
    }
    if report.schema_version.is_none() {
        return Err(SchemaError::MissingSchemaVersion {
            file: name.to_owned(),
        });
    }
    if report.messages == 0 {
        let why = match &report.stop_reason {
            Some(r) => format!("; reading stopped: {r}"),
            None => String::new(),
        };
        return Err(SchemaError::Malformed {
            file: name.to_owned(),
            offset: report.bytes_kept,
            what: format!(
                "nothing to recover: no message in the {} readable bytes ({} corrupt chunks \
                 dropped){why}",
                report.bytes_kept, report.chunks_dropped
            ),
        });
    }
    Ok(())
}

/// Recovers a log held in memory (errors call it `name`); returns the repaired file.
pub fn recover_bytes(input: &[u8], name: &str) -> Result<(Vec<u8>, RecoverReport), SchemaError> {
    let (cursor, report) = recover_into(input, name, Cursor::new(Vec::new()))?;
    Ok((cursor.into_inner(), report))
}

fn recover_into<W: Write + Seek>(
    input: &[u8],
    name: &str,
    out: W,
) -> Result<(W, RecoverReport), SchemaError> {
    let out_name = format!("{name} (recovered)");
    let werr = |what: &str, source: mcap::McapError| SchemaError::Write {
        file: out_name.clone(),
        what: what.to_owned(),
        cause: source,
    };
    let options = WriterOptions::default()
        .mcap_options()
        .chunk_size(Some(WriterOptions::DEFAULT_CHUNK_SIZE));
    let writer = options
        .create(out)
        .map_err(|e| werr("writing the MCAP header", e))?;
    let mut v = RecoverVisitor {
        writer,
        name: out_name.clone(),
        attachments: 0,
        metadata_records: 0,
        schema_version: None,
        excavlog_metadata: false,
    };
    let outcome = scan(input, name, Mode::Lenient, &mut v)?;
    let report = RecoverReport {
        input_bytes: outcome.len,
        bytes_kept: outcome.good_end,
        bytes_lost: outcome.len - outcome.good_end,
        messages: outcome.messages,
        chunks: outcome.chunks_ok,
        chunks_dropped: outcome.chunks_bad,
        orphan_messages: outcome.orphans,
        attachments: v.attachments,
        metadata_records: v.metadata_records,
        input_complete: outcome.complete,
        schema_version: v.schema_version.clone(),
        excavlog_metadata: v.excavlog_metadata,
        stop_reason: outcome.stop_reason,
        problems: outcome.problems,
    };
    let mut entries = BTreeMap::new();
    entries.insert("source".to_owned(), name.to_owned());
    entries.insert("input_bytes".to_owned(), report.input_bytes.to_string());
    entries.insert("bytes_lost".to_owned(), report.bytes_lost.to_string());
    entries.insert("messages".to_owned(), report.messages.to_string());
    entries.insert("chunks".to_owned(), report.chunks.to_string());
    entries.insert(
        "chunks_dropped".to_owned(),
        report.chunks_dropped.to_string(),
    );
    entries.insert(
        "orphan_messages".to_owned(),
        report.orphan_messages.to_string(),
    );
    entries.insert(
        "input_complete".to_owned(),
        report.input_complete.to_string(),
    );
    if let Some(reason) = &report.stop_reason {
        entries.insert("stop_reason".to_owned(), reason.clone());
    }
    let mut writer = v.writer;
    writer
        .write_metadata(&mcap::records::Metadata {
            name: RECOVERY_METADATA_NAME.to_owned(),
            metadata: entries,
        })
        .map_err(|e| werr("writing the recovery metadata", e))?;
    writer
        .finish()
        .map_err(|e| werr("writing the summary and footer", e))?;
    let mut inner = writer.into_inner();
    inner
        .flush()
        .map_err(|e| werr("flushing", mcap::McapError::Io(e)))?;
    Ok((inner, report))
}

/// Copies what a lenient scan finds into a new MCAP writer.
struct RecoverVisitor<W: Write + Seek> {
    writer: mcap::Writer<W>,
    name: String,
    attachments: u64,
    metadata_records: u64,
    schema_version: Option<String>,
    excavlog_metadata: bool,
}

impl<W: Write + Seek> RecoverVisitor<W> {
    fn err(&self, what: String, source: mcap::McapError) -> SchemaError {
        SchemaError::Write {
            file: self.name.clone(),
            what,
            cause: source,
        }
    }
}

impl<W: Write + Seek> Visitor for RecoverVisitor<W> {
    fn schema(&mut self, s: &SchemaDef) -> Result<(), SchemaError> {
        self.writer
            .add_schema_with_id(s.id, &s.name, &s.encoding, &s.data)
            .map_err(|e| self.err(format!("copying schema `{}`", s.name), e))?;
        Ok(())
    }

    fn channel(&mut self, c: &ChannelDef, _schema: Option<&SchemaDef>) -> Result<(), SchemaError> {
        self.writer
            .add_channel_with_id(
                c.id,
                c.schema_id,
                &c.topic,
                &c.message_encoding,
                &c.metadata,
            )
            .map_err(|e| self.err(format!("copying channel {}", c.topic), e))?;
        Ok(())
    }

    fn message(
        &mut self,
        c: &ChannelDef,
        header: &MessageHeader,
        data: &[u8],
    ) -> Result<(), SchemaError> {
        self.writer
            .write_to_known_channel(header, data)
            .map_err(|e| self.err(format!("copying a message on {}", c.topic), e))
    }

    fn metadata(
        &mut self,
        _offset: u64,
        name: String,
        entries: BTreeMap<String, String>,
    ) -> Result<(), SchemaError> {
        if name == METADATA_NAME && self.schema_version.is_none() {
            self.excavlog_metadata = true;
            self.schema_version = entries.get(keys::SCHEMA_VERSION).cloned();
        }
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.clone(),
                metadata: entries,
            })
            .map_err(|e| self.err(format!("copying metadata `{name}`"), e))?;
        self.metadata_records += 1;
        Ok(())
    }

    fn attachment(&mut self, a: AttachmentRec) -> Result<(), SchemaError> {
        self.writer
            .attach(&mcap::Attachment {
                log_time: a.log_time,
                create_time: a.create_time,
                name: a.name.clone(),
                media_type: a.media_type,
                data: std::borrow::Cow::Owned(a.data),
            })
            .map_err(|e| self.err(format!("copying attachment `{}`", a.name), e))?;
        self.attachments += 1;
        Ok(())
    }
}
