//! [`Log`]: reads a whole excavlog log into memory, with typed access to every channel.
//!
//! Reading is strict: the file must be a complete MCAP file (end magic, footer, valid CRCs,
//! statistics that match), carry an `excavlog` metadata record whose `schema_version` this
//! build understands, and declare each channel of the format with its protobuf schema. A
//! file that fails any of this is refused with a [`SchemaError`] naming the file and the
//! problem; no input makes it panic. A log cut short by a crash is read with
//! [`Log::open_lenient`] (or repaired once with [`crate::recover()`]).
//!
//! Channels this build does not know (added by a newer writer of the same schema version)
//! are listed by [`Log::topics`] and otherwise ignored, as are protobuf fields it does not
//! know.

use std::{
    collections::{BTreeMap, HashMap},
    path::Path,
};

use mcap::records::MessageHeader;

use crate::{
    channel::{Channel, LogMessage, MESSAGE_ENCODING, SCHEMA_ENCODING},
    error::SchemaError,
    metadata::{keys, METADATA_NAME},
    pb,
    recover::{recover_bytes, RecoverReport},
    scan::{scan, AttachmentRec, ChannelDef, Mode, SchemaDef, Visitor},
    SCHEMA_VERSION,
};

/// An attachment of a log (a config file, a DBC...).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogAttachment {
    /// Name, e.g. `recorder.toml`.
    pub name: String,
    /// Media type, e.g. `application/toml`.
    pub media_type: String,
    /// Log time it was attached at, in ns.
    pub log_time: u64,
    /// Creation time, in ns.
    pub create_time: u64,
    /// Content.
    pub data: Vec<u8>,
}

/// One channel of a log and how many messages it holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    /// Topic name, e.g. `/controller/tick`.
    pub topic: String,
    /// Schema name, e.g. `excavlog.v1.Tick` (empty if the channel has none).
    pub schema_name: String,
    /// Message encoding, `protobuf` for the format's channels.
    pub message_encoding: String,
    /// Messages on the channel.
    pub message_count: u64,
    /// Whether this build knows the channel (and so decodes it).
    pub known: bool,
}

/// Messages of one channel: `(log_time_ns, message)` in file order.
pub type Messages<M> = Vec<(u64, M)>;

/// A whole log in memory. See the [module documentation](self).
#[derive(Debug, Clone, Default)]
pub struct Log {
    file: String,
    library: String,
    schema_version: u32,
    metadata: BTreeMap<String, String>,
    metadata_records: Vec<(String, BTreeMap<String, String>)>,
    attachments: Vec<LogAttachment>,
    topics: Vec<TopicInfo>,
    ticks: Messages<pb::Tick>,
    plant_states: Messages<pb::PlantState>,
    setpoints: Messages<pb::Setpoint>,
    faults: Messages<pb::Fault>,
    can_rx: Messages<pb::CanFrame>,
    can_tx: Messages<pb::CanFrame>,
    recorder_statuses: Messages<pb::RecorderStatus>,
    operator_events: Messages<pb::OperatorEvent>,
}

impl Log {
    /// Reads and checks the log at `path`. Not for a file still being written.
    pub fn open(path: &Path) -> Result<Log, SchemaError> {
        let bytes = std::fs::read(path).map_err(|e| SchemaError::io(path, "reading the log", e))?;
        Self::from_bytes_named(&bytes, &path.display().to_string())
    }

    /// Reads a log held in memory; errors call it `<memory>`.
    pub fn from_bytes(bytes: &[u8]) -> Result<Log, SchemaError> {
        Self::from_bytes_named(bytes, "<memory>")
    }

    /// Reads a log held in memory; errors call it `name`.
    pub fn from_bytes_named(bytes: &[u8], name: &str) -> Result<Log, SchemaError> {
        let mut v = LogVisitor::new(name);
        scan(bytes, name, Mode::Strict, &mut v)?;
        v.finish()
    }

    /// Reads what can be read of a damaged log, e.g. one whose writer was killed: every
    /// complete chunk is kept (as [`crate::recover()`] would keep it), and the report says
    /// what was lost. The metadata must still be readable and of a known schema version.
    pub fn open_lenient(path: &Path) -> Result<(Log, RecoverReport), SchemaError> {
        let bytes = std::fs::read(path).map_err(|e| SchemaError::io(path, "reading the log", e))?;
        Self::from_bytes_lenient(&bytes, &path.display().to_string())
    }

    /// Like [`Self::open_lenient`] for bytes in memory; errors call them `name`.
    pub fn from_bytes_lenient(
        bytes: &[u8],
        name: &str,
    ) -> Result<(Log, RecoverReport), SchemaError> {
        let (repaired, report) = recover_bytes(bytes, name)?;
        let log = Self::from_bytes_named(&repaired, name)?;
        Ok((log, report))
    }

    /// The file name (or the name given to an in-memory log).
    pub fn file(&self) -> &str {
        &self.file
    }

    /// The MCAP header's `library` field, e.g. `excavlog 0.1.0`.
    pub fn library(&self) -> &str {
        &self.library
    }

    /// The log's schema version (at most [`SCHEMA_VERSION`]).
    pub fn schema_version(&self) -> u32 {
        self.schema_version
    }

    /// The run metadata: the key/values of the `excavlog` metadata record.
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Every metadata record of the file, `(name, entries)`, in file order (the `excavlog`
    /// one included; [`crate::recover()`] adds one named `excavlog.recovery`).
    pub fn metadata_records(&self) -> &[(String, BTreeMap<String, String>)] {
        &self.metadata_records
    }

    /// The attachments, in file order.
    pub fn attachments(&self) -> &[LogAttachment] {
        &self.attachments
    }

    /// The first attachment named `name`.
    pub fn attachment(&self, name: &str) -> Option<&LogAttachment> {
        self.attachments.iter().find(|a| a.name == name)
    }

    /// Every channel of the file with its message count, sorted by topic.
    pub fn topics(&self) -> &[TopicInfo] {
        &self.topics
    }

    /// Messages in the whole log, on every channel.
    pub fn message_count(&self) -> u64 {
        self.topics.iter().map(|t| t.message_count).sum()
    }

    /// `/controller/tick`.
    pub fn ticks(&self) -> &[(u64, pb::Tick)] {
        &self.ticks
    }

    /// `/plant/state`.
    pub fn plant_states(&self) -> &[(u64, pb::PlantState)] {
        &self.plant_states
    }

    /// `/setpoint`.
    pub fn setpoints(&self) -> &[(u64, pb::Setpoint)] {
        &self.setpoints
    }

    /// `/fault`.
    pub fn faults(&self) -> &[(u64, pb::Fault)] {
        &self.faults
    }

    /// `/can/rx`.
    pub fn can_rx(&self) -> &[(u64, pb::CanFrame)] {
        &self.can_rx
    }

    /// `/can/tx`.
    pub fn can_tx(&self) -> &[(u64, pb::CanFrame)] {
        &self.can_tx
    }

    /// `/recorder/status`.
    pub fn recorder_statuses(&self) -> &[(u64, pb::RecorderStatus)] {
        &self.recorder_statuses
    }

    /// `/operator/event`.
    pub fn operator_events(&self) -> &[(u64, pb::OperatorEvent)] {
        &self.operator_events
    }
}

/// Builds a [`Log`] from a strict scan.
struct LogVisitor {
    log: Log,
    /// Channel id -> (index in `log.topics`, the format's channel if known).
    channels: HashMap<u16, (usize, Option<Channel>)>,
    saw_metadata: bool,
    /// The first decode error, reported only once the schema version is known to be fine
    /// (a newer format would explain it better).
    decode_error: Option<SchemaError>,
}

impl LogVisitor {
    fn new(file: &str) -> Self {
        LogVisitor {
            log: Log {
                file: file.to_owned(),
                ..Log::default()
            },
            channels: HashMap::new(),
            saw_metadata: false,
            decode_error: None,
        }
    }

    fn finish(mut self) -> Result<Log, SchemaError> {
        let file = self.log.file.clone();
        if !self.saw_metadata {
            return Err(SchemaError::MissingMetadata { file });
        }
        let version = self
            .log
            .metadata
            .get(keys::SCHEMA_VERSION)
            .ok_or_else(|| SchemaError::MissingSchemaVersion { file: file.clone() })?;
        let version = parse_version(version).ok_or_else(|| SchemaError::InvalidSchemaVersion {
            file: file.clone(),
            found: version.clone(),
        })?;
        if version > SCHEMA_VERSION {
            return Err(SchemaError::UnsupportedSchemaVersion {
                file,
                found: version,
                supported: SCHEMA_VERSION,
            });
        }
        if let Some(e) = self.decode_error {
            return Err(e);
        }
        self.log.schema_version = version;
        self.log.topics.sort_by(|a, b| a.topic.cmp(&b.topic));
        Ok(self.log)
    }

    fn decode<M: LogMessage>(
        &mut self,
        channel: Channel,
        index: u64,
        header: &MessageHeader,
        data: &[u8],
    ) -> Option<(u64, M)> {
        match M::decode(data) {
            Ok(m) => Some((header.log_time, m)),
            Err(source) => {
                self.decode_error.get_or_insert(SchemaError::Decode {
                    file: self.log.file.clone(),
                    channel: channel.topic().to_owned(),
                    index,
                    schema: M::SCHEMA_NAME,
                    cause: source,
                });
                None
            }
        }
    }
}

/// Parses a schema version: a positive decimal integer.
fn parse_version(s: &str) -> Option<u32> {
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    s.parse().ok().filter(|v| *v > 0)
}

impl Visitor for LogVisitor {
    fn header(&mut self, _profile: &str, library: &str) {
        self.log.library = library.to_owned();
    }

    fn channel(&mut self, c: &ChannelDef, schema: Option<&SchemaDef>) -> Result<(), SchemaError> {
        let known = Channel::from_topic(&c.topic);
        if let Some(ch) = known {
            let ok = c.message_encoding == MESSAGE_ENCODING
                && schema
                    .is_some_and(|s| s.encoding == SCHEMA_ENCODING && s.name == ch.schema_name());
            if !ok {
                return Err(SchemaError::WrongSchema {
                    file: self.log.file.clone(),
                    channel: c.topic.clone(),
                    expected: ch.schema_name(),
                    found: match schema {
                        Some(s) => format!(
                            "schema `{}` (schema encoding `{}`, message encoding `{}`)",
                            s.name, s.encoding, c.message_encoding
                        ),
                        None => format!("no schema (message encoding `{}`)", c.message_encoding),
                    },
                });
            }
        }
        self.channels.insert(c.id, (self.log.topics.len(), known));
        self.log.topics.push(TopicInfo {
            topic: c.topic.clone(),
            schema_name: schema.map(|s| s.name.clone()).unwrap_or_default(),
            message_encoding: c.message_encoding.clone(),
            message_count: 0,
            known: known.is_some(),
        });
        Ok(())
    }

    fn message(
        &mut self,
        c: &ChannelDef,
        header: &MessageHeader,
        data: &[u8],
    ) -> Result<(), SchemaError> {
        let Some(&(slot, known)) = self.channels.get(&c.id) else {
            return Ok(());
        };
        let index = self.log.topics[slot].message_count;
        self.log.topics[slot].message_count += 1;
        let Some(ch) = known else {
            return Ok(());
        };
        match ch {
            Channel::Tick => {
                if let Some(m) = self.decode(ch, index, header, data) {
                    self.log.ticks.push(m);
                }
            }
            Channel::PlantState => {
                if let Some(m) = self.decode(ch, index, header, data) {
                    self.log.plant_states.push(m);
                }
            }
            Channel::Setpoint => {
                if let Some(m) = self.decode(ch, index, header, data) {
                    self.log.setpoints.push(m);
                }
            }
            Channel::Fault => {
                if let Some(m) = self.decode(ch, index, header, data) {
                    self.log.faults.push(m);
                }
            }
            Channel::CanRx => {
                if let Some(m) = self.decode(ch, index, header, data) {
                    self.log.can_rx.push(m);
                }
            }
            Channel::CanTx => {
                if let Some(m) = self.decode(ch, index, header, data) {
                    self.log.can_tx.push(m);
                }
            }
            Channel::RecorderStatus => {
                if let Some(m) = self.decode(ch, index, header, data) {
                    self.log.recorder_statuses.push(m);
                }
            }
            Channel::OperatorEvent => {
                if let Some(m) = self.decode(ch, index, header, data) {
                    self.log.operator_events.push(m);
                }
            }
        }
        Ok(())
    }

    fn metadata(
        &mut self,
        offset: u64,
        name: String,
        entries: BTreeMap<String, String>,
    ) -> Result<(), SchemaError> {
        if name == METADATA_NAME {
            if self.saw_metadata {
                return Err(SchemaError::Malformed {
                    file: self.log.file.clone(),
                    offset,
                    what: format!("a second `{METADATA_NAME}` metadata record"),
                });
            }
            self.saw_metadata = true;
            self.log.metadata = entries.clone();
        }
        self.log.metadata_records.push((name, entries));
        Ok(())
    }

    fn attachment(&mut self, a: AttachmentRec) -> Result<(), SchemaError> {
        self.log.attachments.push(LogAttachment {
            name: a.name,
            media_type: a.media_type,
            log_time: a.log_time,
            create_time: a.create_time,
            data: a.data,
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::parse_version;

    #[test]
    fn versions() {
        assert_eq!(parse_version("1"), Some(1));
        assert_eq!(parse_version("999"), Some(999));
        assert_eq!(parse_version("0"), None);
        assert_eq!(parse_version(""), None);
        assert_eq!(parse_version("+1"), None);
        assert_eq!(parse_version("1.0"), None);
        assert_eq!(parse_version("99999999999"), None);
    }
}
