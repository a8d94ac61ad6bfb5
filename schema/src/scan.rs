//! The one pass over an MCAP file that both the strict reader ([`crate::Log`]) and
//! [`crate::recover()`] use.
//!
//! It walks the file's records in order with the MCAP crate's sans-I/O linear reader,
//! decodes each chunk on its own (CRC checked before any record of it is used), tracks the
//! schema and channel definitions, and hands schemas, channels, messages, metadata and
//! attachments to a [`Visitor`].
//!
//! Two modes: [`Mode::Strict`] refuses anything short of a complete, consistent file (end
//! magic, footer, CRCs, statistics). [`Mode::Lenient`] reads as far as the record framing
//! allows, drops chunks that fail their CRC or do not decode, and reports what it dropped.
//!
//! Defensive measures against hostile or damaged input, since this must never panic:
//! every record length is capped at the file length (and decompressed chunks at
//! [`CHUNK_LIMIT`]); length prefixes of strings are checked against their record before
//! the MCAP crate parses it (its parser would otherwise reserve memory for a corrupt length,
//! or slice out of bounds on a short attachment record); and the whole pass runs inside
//! `catch_unwind`, so a parser bug nobody found yet becomes an error, not a crash.

use std::{
    collections::{BTreeMap, HashMap},
    panic::{catch_unwind, AssertUnwindSafe},
};

use mcap::{
    parse_record,
    records::{op, MessageHeader, Record, Statistics},
    sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions},
    McapError, MAGIC,
};

use crate::error::SchemaError;

/// Largest decompressed chunk accepted: 256 MiB (the writer's chunks are about 1 MiB).
pub(crate) const CHUNK_LIMIT: usize = 256 * 1024 * 1024;

/// How much damage a scan accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Mode {
    /// Any damage is an error.
    Strict,
    /// Keep what can be read; report the rest.
    Lenient,
}

/// A schema record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct SchemaDef {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A channel record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ChannelDef {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

/// An attachment record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct AttachmentRec {
    pub log_time: u64,
    pub create_time: u64,
    pub name: String,
    pub media_type: String,
    pub data: Vec<u8>,
}

/// Receives the content of a file, in file order. Each schema and channel is given once,
/// before anything that uses it. An error from a visitor ends the scan in both modes.
pub(crate) trait Visitor {
    /// The MCAP header.
    fn header(&mut self, _profile: &str, _library: &str) {}
    /// A new schema.
    fn schema(&mut self, _schema: &SchemaDef) -> Result<(), SchemaError> {
        Ok(())
    }
    /// A new channel, with its schema (`None` for schema id 0).
    fn channel(
        &mut self,
        channel: &ChannelDef,
        schema: Option<&SchemaDef>,
    ) -> Result<(), SchemaError>;
    /// A message on a known channel.
    fn message(
        &mut self,
        channel: &ChannelDef,
        header: &MessageHeader,
        data: &[u8],
    ) -> Result<(), SchemaError>;
    /// A metadata record.
    fn metadata(
        &mut self,
        offset: u64,
        name: String,
        entries: BTreeMap<String, String>,
    ) -> Result<(), SchemaError>;
    /// An attachment.
    fn attachment(&mut self, attachment: AttachmentRec) -> Result<(), SchemaError>;
}

/// What a scan found, besides what it gave the visitor.
#[derive(Debug, Clone, Default)]
pub(crate) struct ScanOutcome {
    /// Length of the input.
    pub len: u64,
    /// End of the last record read whole (the input's length for a complete file).
    pub good_end: u64,
    /// The footer was read.
    pub complete: bool,
    /// Chunks read and used.
    pub chunks_ok: u64,
    /// Chunks dropped (lenient mode).
    pub chunks_bad: u64,
    /// Messages given to the visitor.
    pub messages: u64,
    /// Messages dropped because their channel was never defined (lenient mode).
    pub orphans: u64,
    /// Why reading stopped before the end of the file (lenient mode).
    pub stop_reason: Option<String>,
    /// Records and chunks skipped, one line each (lenient mode).
    pub problems: Vec<String>,
}

/// Scans `bytes` (named `file` in errors) in `mode`, giving its content to `visitor`.
pub(crate) fn scan(
    bytes: &[u8],
    file: &str,
    mode: Mode,
    visitor: &mut dyn Visitor,
) -> Result<ScanOutcome, SchemaError> {
    if bytes.is_empty() {
        return Err(SchemaError::Empty { file: file.into() });
    }
    if bytes.len() < MAGIC.len() && MAGIC.starts_with(bytes) {
        return Err(SchemaError::Truncated {
            file: file.into(),
            offset: 0,
            len: bytes.len() as u64,
        });
    }
    if !bytes.starts_with(MAGIC) {
        return Err(SchemaError::NotMcap { file: file.into() });
    }
    let result = catch_unwind(AssertUnwindSafe(|| {
        Scanner::new(bytes, file, mode).run(visitor)
    }));
    match result {
        Ok(r) => r,
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".to_owned());
            Err(SchemaError::ParserPanic {
                file: file.into(),
                what,
            })
        }
    }
}

/// A record found inside a chunk.
enum Inner {
    Schema(SchemaDef),
    Channel(ChannelDef),
    Message(MessageHeader, Vec<u8>),
}

struct Scanner<'a> {
    bytes: &'a [u8],
    file: &'a str,
    mode: Mode,
    schemas: HashMap<u16, SchemaDef>,
    channels: HashMap<u16, ChannelDef>,
    out: ScanOutcome,
    statistics: Option<Statistics>,
    chunk_index: u64,
    records: u64,
}

impl<'a> Scanner<'a> {
    fn new(bytes: &'a [u8], file: &'a str, mode: Mode) -> Self {
        Scanner {
            bytes,
            file,
            mode,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            out: ScanOutcome {
                len: bytes.len() as u64,
                good_end: MAGIC.len() as u64,
                ..ScanOutcome::default()
            },
            statistics: None,
            chunk_index: 0,
            records: 0,
        }
    }

    fn strict(&self) -> bool {
        self.mode == Mode::Strict
    }

    fn malformed(&self, offset: u64, what: impl std::fmt::Display) -> SchemaError {
        SchemaError::Malformed {
            file: self.file.into(),
            offset,
            what: what.to_string(),
        }
    }

    fn run(mut self, visitor: &mut dyn Visitor) -> Result<ScanOutcome, SchemaError> {
        let strict = self.strict();
        let options = LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_skip_end_magic(!strict)
            .with_check_finishes_after_end_magic(strict)
            // Lenient: chunks still have their CRCs; the section CRCs would only end the
            // scan at the end of a section already read.
            .with_validate_data_section_crc(strict)
            .with_validate_summary_section_crc(strict)
            .with_record_length_limit(self.bytes.len());
        let mut reader = LinearReader::new_with_options(options);
        let mut fed = 0usize;
        let mut offset = MAGIC.len() as u64;
        while let Some(event) = reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(want)) => {
                    let n = want.min(self.bytes.len() - fed);
                    reader.insert(n).copy_from_slice(&self.bytes[fed..fed + n]);
                    reader.notify_read(n);
                    fed += n;
                }
                Ok(LinearReadEvent::Record { opcode, data }) => {
                    let record_len = 9 + data.len() as u64;
                    self.record(offset, opcode, data, visitor)?;
                    offset += record_len;
                    self.out.good_end = offset;
                }
                Err(err) => {
                    let cut = match err {
                        McapError::UnexpectedEof => true,
                        // A record claiming to run past the end of the file: the file was
                        // cut inside it.
                        McapError::RecordTooLarge { len, .. } => {
                            offset.saturating_add(9).saturating_add(len) > self.out.len
                        }
                        _ => false,
                    };
                    if strict {
                        return Err(match err {
                            _ if cut => SchemaError::Truncated {
                                file: self.file.into(),
                                offset,
                                len: self.out.len,
                            },
                            source => SchemaError::Corrupt {
                                file: self.file.into(),
                                offset,
                                cause: source,
                            },
                        });
                    }
                    self.out.stop_reason = Some(match err {
                        _ if cut => {
                            format!("the file ends in the middle of the record at byte {offset}")
                        }
                        other => format!("unreadable record at byte {offset}: {other}"),
                    });
                    break;
                }
            }
        }
        if self.out.complete {
            self.out.good_end = self.out.len.min(offset + MAGIC.len() as u64);
        } else if strict {
            return Err(SchemaError::Truncated {
                file: self.file.into(),
                offset,
                len: self.out.len,
            });
        }
        if strict {
            self.check_statistics(offset)?;
        }
        Ok(self.out)
    }

    /// Compares the summary's statistics, if any, with what was read.
    fn check_statistics(&self, offset: u64) -> Result<(), SchemaError> {
        let Some(stats) = &self.statistics else {
            return Ok(());
        };
        if stats.message_count != self.out.messages {
            return Err(self.malformed(
                offset,
                format!(
                    "the statistics record counts {} messages, the file holds {}",
                    stats.message_count, self.out.messages
                ),
            ));
        }
        if u64::from(stats.chunk_count) != self.out.chunks_ok {
            return Err(self.malformed(
                offset,
                format!(
                    "the statistics record counts {} chunks, the file holds {}",
                    stats.chunk_count, self.out.chunks_ok
                ),
            ));
        }
        Ok(())
    }

    /// A record that is not inside a chunk, starting at `offset`.
    fn record(
        &mut self,
        offset: u64,
        opcode: u8,
        data: &[u8],
        visitor: &mut dyn Visitor,
    ) -> Result<(), SchemaError> {
        let first = self.records == 0;
        self.records += 1;
        if first && opcode != op::HEADER {
            // Lenient: note it and still use the record.
            let e = self.malformed(offset, "the first record is not an MCAP header");
            self.skip_or_fail(e)?;
        }
        if opcode == op::CHUNK {
            return self.chunk(offset, data, visitor);
        }
        if !matches!(
            opcode,
            op::HEADER
                | op::FOOTER
                | op::SCHEMA
                | op::CHANNEL
                | op::MESSAGE
                | op::ATTACHMENT
                | op::METADATA
                | op::STATISTICS
        ) {
            // Indexes, summary offsets, data end and unknown (private) records: nothing to
            // take from them.
            return Ok(());
        }
        let parsed = match precheck(opcode, data) {
            Err(what) => Err(self.malformed(offset, what)),
            Ok(()) => parse_record(opcode, data).map_err(|source| SchemaError::Corrupt {
                file: self.file.into(),
                offset,
                cause: source,
            }),
        };
        let record = match parsed {
            Ok(r) => r,
            Err(e) => return self.skip_or_fail(e),
        };
        match record {
            Record::Header(h) if first => visitor.header(&h.profile, &h.library),
            Record::Footer(_) => self.out.complete = true,
            Record::Schema { header, data } => {
                let def = SchemaDef {
                    id: header.id,
                    name: header.name,
                    encoding: header.encoding,
                    data: data.into_owned(),
                };
                if let Err(what) = self.check_schema(&def) {
                    return self.skip_or_fail(self.malformed(offset, what));
                }
                self.define_schema(def, visitor)?;
            }
            Record::Channel(c) => {
                let def = channel_def(c);
                if let Err(what) = self.check_channel(&def) {
                    return self.skip_or_fail(self.malformed(offset, what));
                }
                self.define_channel(def, visitor)?;
            }
            Record::Message { header, data } => {
                self.message(offset, &header, &data, visitor)?;
            }
            Record::Attachment { header, data, .. } => {
                visitor.attachment(AttachmentRec {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data: data.into_owned(),
                })?;
            }
            Record::Metadata(m) => visitor.metadata(offset, m.name, m.metadata)?,
            Record::Statistics(s) => self.statistics = Some(s),
            _ => {}
        }
        Ok(())
    }

    /// In strict mode returns `e`; in lenient mode notes it (the caller skips what it is
    /// about, unless it says otherwise) and goes on.
    fn skip_or_fail(&mut self, e: SchemaError) -> Result<(), SchemaError> {
        if self.strict() {
            Err(e)
        } else {
            self.out.problems.push(format!("skipped: {e}"));
            Ok(())
        }
    }

    /// Whether a schema record agrees with any earlier one of the same id.
    fn check_schema(&self, def: &SchemaDef) -> Result<(), Defect> {
        if def.id == 0 {
            return Err(Defect::SchemaIdZero(def.name.clone()));
        }
        match self.schemas.get(&def.id) {
            Some(old) if old != def => Err(Defect::SchemaTwice {
                id: def.id,
                old: old.name.clone(),
                new: def.name.clone(),
            }),
            _ => Ok(()),
        }
    }

    /// Whether a channel record agrees with any earlier one and names a known schema.
    fn check_channel(&self, def: &ChannelDef) -> Result<(), Defect> {
        if def.schema_id != 0 && !self.schemas.contains_key(&def.schema_id) {
            return Err(Defect::UndefinedSchema {
                topic: def.topic.clone(),
                schema_id: def.schema_id,
            });
        }
        match self.channels.get(&def.id) {
            Some(old) if old != def => Err(Defect::ChannelTwice {
                id: def.id,
                old: old.topic.clone(),
                new: def.topic.clone(),
            }),
            _ => Ok(()),
        }
    }

    fn define_schema(
        &mut self,
        def: SchemaDef,
        visitor: &mut dyn Visitor,
    ) -> Result<(), SchemaError> {
        if self.schemas.contains_key(&def.id) {
            return Ok(());
        }
        visitor.schema(&def)?;
        self.schemas.insert(def.id, def);
        Ok(())
    }

    fn define_channel(
        &mut self,
        def: ChannelDef,
        visitor: &mut dyn Visitor,
    ) -> Result<(), SchemaError> {
        if self.channels.contains_key(&def.id) {
            return Ok(());
        }
        visitor.channel(&def, self.schemas.get(&def.schema_id))?;
        self.channels.insert(def.id, def);
        Ok(())
    }

    fn message(
        &mut self,
        offset: u64,
        header: &MessageHeader,
        data: &[u8],
        visitor: &mut dyn Visitor,
    ) -> Result<(), SchemaError> {
        match self.channels.get(&header.channel_id) {
            Some(channel) => {
                visitor.message(channel, header, data)?;
                self.out.messages += 1;
                Ok(())
            }
            None if self.strict() => Err(self.malformed(
                offset,
                format!(
                    "a message uses channel id {}, which is not defined before it",
                    header.channel_id
                ),
            )),
            None => {
                self.out.orphans += 1;
                Ok(())
            }
        }
    }

    /// A chunk record starting at `offset`, with body `body`.
    fn chunk(
        &mut self,
        offset: u64,
        body: &[u8],
        visitor: &mut dyn Visitor,
    ) -> Result<(), SchemaError> {
        let index = self.chunk_index;
        self.chunk_index += 1;
        let file = self.file;
        let bad = |what: Defect| SchemaError::BadChunk {
            file: file.into(),
            chunk: index,
            offset,
            what: what.to_string(),
        };
        let records = match read_chunk(body) {
            Ok(r) => r,
            Err(what) => {
                let e = bad(what);
                return self.drop_chunk(e);
            }
        };
        // Check the chunk's definitions as a whole before using any of it, so that a
        // lenient scan drops a bad chunk entirely.
        let mut schemas: HashMap<u16, &SchemaDef> = HashMap::new();
        let mut channels: HashMap<u16, &ChannelDef> = HashMap::new();
        for r in &records {
            let problem = match r {
                Inner::Schema(s) => {
                    self.check_schema(s)
                        .err()
                        .or_else(|| match schemas.insert(s.id, s) {
                            Some(old) if old != s => Some(Defect::SchemaTwiceInChunk(s.id)),
                            _ => None,
                        })
                }
                Inner::Channel(c) => {
                    if c.schema_id != 0
                        && !self.schemas.contains_key(&c.schema_id)
                        && !schemas.contains_key(&c.schema_id)
                    {
                        Some(Defect::UndefinedSchema {
                            topic: c.topic.clone(),
                            schema_id: c.schema_id,
                        })
                    } else {
                        match self
                            .channels
                            .get(&c.id)
                            .or_else(|| channels.get(&c.id).copied())
                        {
                            Some(old) if old != c => Some(Defect::ChannelTwice {
                                id: c.id,
                                old: old.topic.clone(),
                                new: c.topic.clone(),
                            }),
                            _ => {
                                channels.insert(c.id, c);
                                None
                            }
                        }
                    }
                }
                Inner::Message(..) => None,
            };
            if let Some(what) = problem {
                let e = bad(what);
                return self.drop_chunk(e);
            }
        }
        for r in records {
            match r {
                Inner::Schema(s) => self.define_schema(s, visitor)?,
                Inner::Channel(c) => self.define_channel(c, visitor)?,
                Inner::Message(h, data) => self.message(offset, &h, &data, visitor)?,
            }
        }
        self.out.chunks_ok += 1;
        Ok(())
    }

    fn drop_chunk(&mut self, e: SchemaError) -> Result<(), SchemaError> {
        if self.strict() {
            return Err(e);
        }
        self.out.chunks_bad += 1;
        self.out.problems.push(format!("dropped: {e}"));
        Ok(())
    }
}

fn channel_def(c: mcap::records::Channel) -> ChannelDef {
    ChannelDef {
        id: c.id,
        schema_id: c.schema_id,
        topic: c.topic,
        message_encoding: c.message_encoding,
        metadata: c.metadata,
    }
}

/// Decompresses a chunk (given the body of its record) and returns its records. The CRC of
/// the decompressed data is checked before any record is parsed.
fn read_chunk(body: &[u8]) -> Result<Vec<Inner>, Defect> {
    let options = LinearReaderOptions::default()
        .with_skip_start_magic(true)
        .with_skip_end_magic(true)
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(CHUNK_LIMIT);
    let mut reader = LinearReader::new_with_options(options);
    let mut prefix = [0u8; 9];
    prefix[0] = op::CHUNK;
    prefix[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
    let mut sources: [&[u8]; 2] = [&prefix, body];
    let mut out = Vec::new();
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(want) => {
                let src = if sources[0].is_empty() { 1 } else { 0 };
                let n = want.min(sources[src].len());
                reader.insert(n).copy_from_slice(&sources[src][..n]);
                reader.notify_read(n);
                sources[src] = &sources[src][n..];
            }
            LinearReadEvent::Record { opcode, data } => {
                precheck(opcode, data)?;
                match parse_record(opcode, data)? {
                    Record::Schema { header, data } => out.push(Inner::Schema(SchemaDef {
                        id: header.id,
                        name: header.name,
                        encoding: header.encoding,
                        data: data.into_owned(),
                    })),
                    Record::Channel(c) => out.push(Inner::Channel(channel_def(c))),
                    Record::Message { header, data } => {
                        out.push(Inner::Message(header, data.into_owned()))
                    }
                    other => return Err(Defect::RecordInChunk(other.opcode())),
                }
            }
        }
    }
    Ok(out)
}

/// What is wrong inside a record or a chunk: the `what` of [`SchemaError::Malformed`] and
/// [`SchemaError::BadChunk`].
#[derive(Debug, thiserror::Error)]
enum Defect {
    /// A schema record with id 0 (reserved for "no schema").
    #[error("schema `{0}` has the invalid id 0")]
    SchemaIdZero(String),
    /// Two different schema records with one id.
    #[error("schema id {id} is defined twice, as `{old}` and as `{new}`")]
    SchemaTwice {
        /// The id.
        id: u16,
        /// The earlier schema's name.
        old: String,
        /// The later one's.
        new: String,
    },
    /// Two different schema records with one id in one chunk.
    #[error("schema id {0} is defined twice in the chunk")]
    SchemaTwiceInChunk(u16),
    /// A channel names a schema not defined before it.
    #[error("channel {topic} uses schema id {schema_id}, which is not defined before it")]
    UndefinedSchema {
        /// The channel's topic.
        topic: String,
        /// The schema id it names.
        schema_id: u16,
    },
    /// Two different channel records with one id.
    #[error("channel id {id} is defined twice, as {old} and as {new}")]
    ChannelTwice {
        /// The id.
        id: u16,
        /// The earlier channel's topic.
        old: String,
        /// The later one's.
        new: String,
    },
    /// A length-prefixed field runs past the end of its record.
    #[error("record of type {opcode:#04x} ({len} bytes) has a field longer than the record")]
    FieldOverrun {
        /// The record's opcode.
        opcode: u8,
        /// The record's length.
        len: usize,
    },
    /// A record a chunk may not hold.
    #[error(
        "a record of type {0:#04x} is inside a chunk (only schemas, channels and messages may be)"
    )]
    RecordInChunk(u8),
    /// The MCAP reader's own error (CRC, decompression, record).
    #[error(transparent)]
    Mcap(#[from] mcap::McapError),
}

/// Checks that every length-prefixed string (and map) of a record fits inside the record,
/// and that an attachment's data and CRC do, before the MCAP crate parses it.
fn precheck(opcode: u8, body: &[u8]) -> Result<(), Defect> {
    let mut c = Cursor { body, pos: 0 };
    let r = match opcode {
        op::HEADER => c.string().and_then(|_| c.string()),
        op::SCHEMA => c.skip(2).and_then(|_| c.string()).and_then(|_| c.string()),
        op::CHANNEL => c
            .skip(4)
            .and_then(|_| c.string())
            .and_then(|_| c.string())
            .and_then(|_| c.string_map()),
        op::CHUNK => c.skip(8 + 8 + 8 + 4).and_then(|_| c.string()),
        op::CHUNK_INDEX => c
            .skip(32)
            .and_then(|_| c.sized_block())
            .and_then(|_| c.skip(8))
            .and_then(|_| c.string()),
        op::ATTACHMENT => c
            .skip(16)
            .and_then(|_| c.string())
            .and_then(|_| c.string())
            .and_then(|_| {
                let len = c.u64()?;
                let room = c.remaining().saturating_sub(4) as u64;
                if c.remaining() < 4 || len > room {
                    Err(())
                } else {
                    Ok(())
                }
            }),
        op::ATTACHMENT_INDEX => c.skip(40).and_then(|_| c.string()).and_then(|_| c.string()),
        op::METADATA => c.string().and_then(|_| c.string_map()),
        op::METADATA_INDEX => c.skip(16).and_then(|_| c.string()),
        _ => Ok(()),
    };
    r.map_err(|()| Defect::FieldOverrun {
        opcode,
        len: body.len(),
    })
}

/// A bounds-checked reader over a record body, for [`precheck`].
struct Cursor<'a> {
    body: &'a [u8],
    pos: usize,
}

impl Cursor<'_> {
    fn remaining(&self) -> usize {
        self.body.len() - self.pos
    }

    fn skip(&mut self, n: usize) -> Result<(), ()> {
        if n > self.remaining() {
            return Err(());
        }
        self.pos += n;
        Ok(())
    }

    fn u32(&mut self) -> Result<u32, ()> {
        let b = self.body.get(self.pos..self.pos + 4).ok_or(())?;
        self.pos += 4;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Result<u64, ()> {
        let b = self.body.get(self.pos..self.pos + 8).ok_or(())?;
        self.pos += 8;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    /// A u32 length, then that many bytes.
    fn sized_block(&mut self) -> Result<usize, ()> {
        let len = usize::try_from(self.u32()?).map_err(|_| ())?;
        self.skip(len)?;
        Ok(len)
    }

    fn string(&mut self) -> Result<(), ()> {
        self.sized_block().map(|_| ())
    }

    /// A map of strings to strings: a u32 byte length, then key/value strings.
    fn string_map(&mut self) -> Result<(), ()> {
        let len = usize::try_from(self.u32()?).map_err(|_| ())?;
        if len > self.remaining() {
            return Err(());
        }
        let end = self.pos + len;
        while self.pos < end {
            self.string()?;
            self.string()?;
        }
        Ok(())
    }
}
