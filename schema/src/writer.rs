//! [`LogWriter`]: writes an excavlog log as an indexed, chunked, zstd-compressed MCAP file.
//!
//! Layout of a file, in order: the MCAP header (`library` = `excavlog <version>`), the
//! `excavlog` metadata record, one small chunk holding the schema and channel records of
//! every channel of the format, then chunks of messages (and attachments between them),
//! then the summary section and footer written by [`LogWriter::finish`].
//!
//! Durability: a chunk is written out whole when it is closed (the writer never seeks back
//! into a half-written chunk), so a file cut at any byte holds every chunk closed before the
//! cut, and [`crate::recover()`] gets them back. A chunk is closed when its uncompressed size
//! reaches [`WriterOptions::chunk_size`], when a message comes [`WriterOptions::max_chunk_span`]
//! or more of log time after the chunk's first message, on [`LogWriter::flush_chunk`], and
//! by [`LogWriter::flush_if_due`]. With [`WriterOptions::sync_on_flush`] every closed chunk
//! is also flushed out of any buffer and synced to the disk (`fdatasync`), which bounds what
//! a power cut loses: files made by [`LogWriter::create`] sync themselves, any other writer
//! syncs the handle given to [`LogWriter::set_sync_file`].
//!
//! Chunk boundaries depend only on the messages and their log times, never on the wall
//! clock, so a simulation writes the same bytes every time.

use std::{
    collections::BTreeMap,
    fs::File,
    io::{self, BufWriter, Seek, SeekFrom, Write},
    path::{Path, PathBuf},
    sync::{
        atomic::{AtomicU64, Ordering},
        Arc,
    },
};

use mcap::records::MessageHeader;

use crate::{
    channel::{Channel, MESSAGE_ENCODING, SCHEMA_ENCODING},
    error::SchemaError,
    metadata::{keys, RunMetadata, METADATA_NAME},
    pb, LIBRARY, SCHEMA_VERSION, SOFTWARE_VERSION,
};

/// Bytes a message record takes in a chunk besides its payload: opcode, record length,
/// channel id, sequence, log time, publish time.
const MESSAGE_RECORD_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;

/// Options of a [`LogWriter`]. Start from [`WriterOptions::default`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriterOptions {
    chunk_size: u64,
    max_chunk_span_ns: Option<u64>,
    compression_level: u32,
    sync_on_flush: bool,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            chunk_size: Self::DEFAULT_CHUNK_SIZE,
            max_chunk_span_ns: Some(Self::DEFAULT_MAX_CHUNK_SPAN_NS),
            compression_level: 0,
            sync_on_flush: false,
        }
    }
}

impl WriterOptions {
    /// Default of [`Self::chunk_size`]: 1 MiB.
    pub const DEFAULT_CHUNK_SIZE: u64 = 1024 * 1024;
    /// Default of [`Self::max_chunk_span`]: 1 s.
    pub const DEFAULT_MAX_CHUNK_SPAN_NS: u64 = 1_000_000_000;

    /// Closes a chunk once its uncompressed records reach `bytes` (at least 1). Default
    /// [`Self::DEFAULT_CHUNK_SIZE`]. Smaller chunks lose less on a crash and compress worse.
    pub fn chunk_size(mut self, bytes: u64) -> Self {
        self.chunk_size = bytes.max(1);
        self
    }

    /// Closes the open chunk before a message whose log time is `span_ns` or more after the
    /// chunk's first message; `None` disables this. Default 1 s
    /// ([`Self::DEFAULT_MAX_CHUNK_SPAN_NS`]).
    pub fn max_chunk_span(mut self, span_ns: Option<u64>) -> Self {
        self.max_chunk_span_ns = span_ns;
        self
    }

    /// zstd compression level; 0 (the default) means zstd's default level (3).
    pub fn compression_level(mut self, level: u32) -> Self {
        self.compression_level = level;
        self
    }

    /// After closing each chunk (or attachment), flush the inner writer and sync the file's
    /// data to the disk (`fdatasync`). Has an effect for files made by [`LogWriter::create`]
    /// and writers given a [`LogWriter::set_sync_file`]. Default `false`; the recorder turns
    /// it on so that a power cut loses at most about one [`Self::max_chunk_span`].
    pub fn sync_on_flush(mut self, sync: bool) -> Self {
        self.sync_on_flush = sync;
        self
    }

    /// The configured chunk size in bytes.
    pub fn get_chunk_size(&self) -> u64 {
        self.chunk_size
    }

    /// The configured maximal chunk span in ns.
    pub fn get_max_chunk_span(&self) -> Option<u64> {
        self.max_chunk_span_ns
    }

    pub(crate) fn mcap_options(&self) -> mcap::WriteOptions {
        mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(self.compression_level)
            // Compress on the caller's thread: deterministic, and no threads of its own next
            // to a real-time loop.
            .compression_threads(0)
            .profile("")
            .library(LIBRARY)
            // The writer closes chunks itself (see `LogWriter::after_write`).
            .chunk_size(None)
            // Buffer each chunk and write it whole: no seeking back into a half-written
            // chunk, so a cut file ends in complete records.
            .disable_seeking(true)
    }
}

/// Counts the bytes passed to the inner writer and answers `stream_position` without a
/// system call.
struct Counting<W> {
    inner: W,
    pos: u64,
    written: Arc<AtomicU64>,
}

impl<W: Write> Write for Counting<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.written.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

impl<W: Seek> Seek for Counting<W> {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.pos = self.inner.seek(pos)?;
        Ok(self.pos)
    }

    fn stream_position(&mut self) -> io::Result<u64> {
        Ok(self.pos)
    }
}

/// Where a file-backed writer renames its output on [`LogWriter::finish`].
#[derive(Debug)]
struct FileTarget {
    partial: PathBuf,
    final_path: PathBuf,
}

/// A second handle on the open file, to sync it while the first is inside the writer.
#[derive(Debug)]
struct SyncTarget {
    file: File,
    /// Name for error messages.
    path: PathBuf,
}

/// Writes one excavlog log. See the [module documentation](self) for the layout.
///
/// Not real-time safe (it allocates, compresses and does I/O): the recorder calls it from
/// its writer thread, never from the control loop.
pub struct LogWriter<W: Write + Seek> {
    mcap: mcap::Writer<Counting<W>>,
    name: String,
    options: WriterOptions,
    channel_ids: [u16; Channel::ALL.len()],
    sequences: [u32; Channel::ALL.len()],
    /// Log time of the first message of the open chunk; `None` when no chunk is open.
    chunk_first_log_time: Option<u64>,
    /// Uncompressed bytes of messages in the open chunk.
    chunk_bytes: u64,
    /// Largest log time written so far.
    last_log_time: u64,
    messages: u64,
    written: Arc<AtomicU64>,
    file: Option<FileTarget>,
    sync: Option<SyncTarget>,
    /// `fdatasync` calls made on `sync` (successful or not).
    data_syncs: u64,
}

impl<W: Write + Seek> std::fmt::Debug for LogWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter")
            .field("name", &self.name)
            .field("options", &self.options)
            .field("messages", &self.messages)
            .field("bytes_written", &self.bytes_written())
            .finish_non_exhaustive()
    }
}

/// The path a file-backed writer writes to until [`LogWriter::finish`]: `path` with
/// `.partial` appended, e.g. `run.mcap.partial`.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".partial");
    PathBuf::from(s)
}

/// Checks that `path` may be replaced by a file renamed over it: absent, or a regular
/// file. A rename would replace a symbolic link (not its target), a device node (as root:
/// `/dev/full` would become a file), a FIFO or a socket, so those are refused; the error
/// (kind `InvalidInput`) says what the path is.
pub fn check_replaceable(path: &Path) -> io::Result<()> {
    let m = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    let t = m.file_type();
    let what = if t.is_file() {
        return Ok(());
    } else if t.is_symlink() {
        "a symbolic link"
    } else if t.is_dir() {
        "a directory"
    } else {
        "a device, FIFO or socket, not a regular file"
    };
    Err(io::Error::new(
        io::ErrorKind::InvalidInput,
        format!("is {what}: the output is written to a temporary file renamed over it, which would replace it; give the path of a regular file"),
    ))
}

/// Writes `bytes` to `path` whole: into a temporary file beside it (synced), then renamed
/// over it, so a reader never sees half a file; the temporary file is removed on any
/// error, and a `path` that is not a regular file is refused ([`check_replaceable`]).
/// Creates missing parent directories.
pub fn write_whole(path: &Path, bytes: &[u8]) -> Result<(), SchemaError> {
    use std::io::Write as _;
    check_replaceable(path).map_err(|e| SchemaError::io(path, "checking the output path", e))?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| SchemaError::io(dir, "creating the output directory", e))?;
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut f = File::create(&tmp)
            .map_err(|e| SchemaError::io(&tmp, "creating the temporary file", e))?;
        f.write_all(bytes)
            .and_then(|()| f.sync_all())
            .map_err(|e| SchemaError::io(&tmp, "writing", e))?;
        drop(f);
        std::fs::rename(&tmp, path)
            .map_err(|e| SchemaError::io(path, "renaming the finished file into place", e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

impl LogWriter<BufWriter<File>> {
    /// Creates a log that will be at `path` once [`Self::finish`] succeeds; until then it is
    /// written to [`partial_path`]`(path)`, so a crashed run never leaves a file that looks
    /// complete. An existing partial file is replaced; an existing `path` is replaced by
    /// `finish`. Uses [`WriterOptions::default`].
    pub fn create(path: &Path, meta: &RunMetadata) -> Result<Self, SchemaError> {
        Self::create_with_options(path, meta, WriterOptions::default())
    }

    /// Like [`Self::create`] with the given options.
    pub fn create_with_options(
        path: &Path,
        meta: &RunMetadata,
        options: WriterOptions,
    ) -> Result<Self, SchemaError> {
        // Check before creating anything on disk.
        check_metadata(meta)?;
        check_replaceable(path)
            .map_err(|e| SchemaError::io(path, "checking the output path", e))?;
        let partial = partial_path(path);
        let file = File::create(&partial)
            .map_err(|e| SchemaError::io(&partial, "creating the log file", e))?;
        let sync = file
            .try_clone()
            .map_err(|e| SchemaError::io(&partial, "duplicating the log file handle", e))?;
        let name = partial.display().to_string();
        let mut writer = Self::start(BufWriter::new(file), name, meta, options)?;
        writer.file = Some(FileTarget {
            partial: partial.clone(),
            final_path: path.to_owned(),
        });
        // The definitions chunk is already closed; make it durable like any other.
        writer.set_sync_target(SyncTarget {
            file: sync,
            path: partial,
        })?;
        Ok(writer)
    }

    /// Closes the open chunk, writes the summary and footer, syncs the file to the disk and
    /// renames it from the partial path to its final path, which it returns.
    pub fn finish(mut self) -> Result<PathBuf, SchemaError> {
        let target = self.file.take();
        let name = self.name.clone();
        let buffered = self.finish_into_inner()?;
        let file = buffered.into_inner().map_err(|e| SchemaError::Write {
            file: name.clone(),
            what: "flushing the end of the file".into(),
            cause: mcap::McapError::Io(e.into_error()),
        })?;
        let Some(target) = target else {
            // Unreachable: only `create` makes this type with a target. Nothing to rename.
            return Ok(PathBuf::from(name));
        };
        file.sync_all()
            .map_err(|e| SchemaError::io(&target.partial, "syncing the log to disk", e))?;
        drop(file);
        std::fs::rename(&target.partial, &target.final_path).map_err(|e| {
            // Nothing that looks like a log is left behind.
            let _ = std::fs::remove_file(&target.partial);
            SchemaError::io(&target.final_path, "renaming the finished log", e)
        })?;
        // Best effort: the data itself is synced.
        let _ = sync_parent_dir(&target.final_path);
        Ok(target.final_path)
    }

    /// Path of the file being written (the partial path until `finish`).
    pub fn partial_file(&self) -> Option<&Path> {
        self.file.as_ref().map(|t| t.partial.as_path())
    }
}

/// Syncs the directory holding `path` (`fsync` on the directory), so that a file created or
/// renamed in it survives a power cut. Some file systems refuse to sync directories; callers
/// that treat this as best effort ignore the error.
pub fn sync_parent_dir(path: &Path) -> io::Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    File::open(dir)?.sync_all()
}

fn check_metadata(meta: &RunMetadata) -> Result<(), SchemaError> {
    if meta.entries.contains_key(keys::SCHEMA_VERSION) {
        return Err(SchemaError::ReservedKey {
            key: keys::SCHEMA_VERSION.to_owned(),
        });
    }
    Ok(())
}

impl<W: Write + Seek> LogWriter<W> {
    /// Starts a log on any seekable writer (e.g. a `Cursor<Vec<u8>>` in tests), with default
    /// options. `name` is only used in error messages. The writer never seeks, but the MCAP
    /// library asks for `Seek`.
    pub fn new(inner: W, name: &str, meta: &RunMetadata) -> Result<Self, SchemaError> {
        Self::with_options(inner, name, meta, WriterOptions::default())
    }

    /// Like [`Self::new`] with the given options.
    pub fn with_options(
        inner: W,
        name: &str,
        meta: &RunMetadata,
        options: WriterOptions,
    ) -> Result<Self, SchemaError> {
        check_metadata(meta)?;
        Self::start(inner, name.to_owned(), meta, options)
    }

    fn start(
        mut inner: W,
        name: String,
        meta: &RunMetadata,
        options: WriterOptions,
    ) -> Result<Self, SchemaError> {
        let start = inner
            .stream_position()
            .map_err(|e| write_err(&name, "starting the file", mcap::McapError::Io(e)))?;
        let written = Arc::new(AtomicU64::new(0));
        let counting = Counting {
            inner,
            pos: start,
            written: Arc::clone(&written),
        };
        let mcap = options
            .mcap_options()
            .create(counting)
            .map_err(|e| write_err(&name, "writing the MCAP header", e))?;
        let mut w = LogWriter {
            mcap,
            name,
            options,
            channel_ids: [0; Channel::ALL.len()],
            sequences: [0; Channel::ALL.len()],
            chunk_first_log_time: None,
            chunk_bytes: 0,
            last_log_time: 0,
            messages: 0,
            written,
            file: None,
            sync: None,
            data_syncs: 0,
        };

        let mut entries = meta.entries.clone();
        entries.insert(keys::SCHEMA_VERSION.to_owned(), SCHEMA_VERSION.to_string());
        entries
            .entry(keys::SOFTWARE_VERSION.to_owned())
            .or_insert_with(|| SOFTWARE_VERSION.to_owned());
        w.mcap
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_NAME.to_owned(),
                metadata: entries,
            })
            .map_err(|e| write_err(&w.name, "writing the run metadata", e))?;

        // Every channel up front, in a chunk of their own: a later damaged chunk cannot take
        // the definitions with it.
        let no_meta = BTreeMap::new();
        for ch in Channel::ALL {
            let schema_id = w
                .mcap
                .add_schema(ch.schema_name(), SCHEMA_ENCODING, ch.schema_data())
                .map_err(|e| write_err(&w.name, format!("adding the schema of {ch}"), e))?;
            w.channel_ids[ch.index()] = w
                .mcap
                .add_channel(schema_id, ch.topic(), MESSAGE_ENCODING, &no_meta)
                .map_err(|e| write_err(&w.name, format!("adding channel {ch}"), e))?;
        }
        w.mcap
            .flush()
            .map_err(|e| write_err(&w.name, "closing the definitions chunk", e))?;
        Ok(w)
    }

    /// Writes the summary and footer and returns the inner writer (flushed). For a file made
    /// by [`LogWriter::create`], use [`LogWriter::finish`] instead, which also renames it.
    pub fn finish_into_inner(mut self) -> Result<W, SchemaError> {
        self.mcap
            .finish()
            .map_err(|e| write_err(&self.name, "writing the summary and footer", e))?;
        let mut counting = self.mcap.into_inner();
        counting
            .inner
            .flush()
            .map_err(|e| write_err(&self.name, "flushing", mcap::McapError::Io(e)))?;
        Ok(counting.inner)
    }

    /// Writes `msg` on `channel` at `log_time_ns` (ns on the run's clock; the publish time is
    /// the same). Prefer the typed `write_*` methods; this one is for code generic over
    /// channels, and it does not check that `msg` is the channel's type.
    pub fn write_message<M: prost::Message>(
        &mut self,
        channel: Channel,
        log_time_ns: u64,
        msg: &M,
    ) -> Result<(), SchemaError> {
        let data = msg.encode_to_vec();
        self.write_encoded(channel, log_time_ns, &data)
    }

    fn write_encoded(
        &mut self,
        channel: Channel,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), SchemaError> {
        if let (Some(first), Some(span)) =
            (self.chunk_first_log_time, self.options.max_chunk_span_ns)
        {
            if log_time_ns.saturating_sub(first) >= span {
                self.flush_chunk()?;
            }
        }
        let i = channel.index();
        let header = MessageHeader {
            channel_id: self.channel_ids[i],
            sequence: self.sequences[i],
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(|e| write_err(&self.name, format!("writing a message on {channel}"), e))?;
        self.sequences[i] = self.sequences[i].wrapping_add(1);
        self.messages += 1;
        self.last_log_time = self.last_log_time.max(log_time_ns);
        self.chunk_first_log_time.get_or_insert(log_time_ns);
        self.chunk_bytes += MESSAGE_RECORD_OVERHEAD + data.len() as u64;
        if self.chunk_bytes >= self.options.chunk_size {
            self.flush_chunk()?;
        }
        Ok(())
    }

    /// Writes a controller tick on `/controller/tick`.
    pub fn write_tick(&mut self, log_time_ns: u64, msg: &pb::Tick) -> Result<(), SchemaError> {
        self.write_message(Channel::Tick, log_time_ns, msg)
    }

    /// Writes a plant state on `/plant/state`.
    pub fn write_plant_state(
        &mut self,
        log_time_ns: u64,
        msg: &pb::PlantState,
    ) -> Result<(), SchemaError> {
        self.write_message(Channel::PlantState, log_time_ns, msg)
    }

    /// Writes a set-point change on `/setpoint`.
    pub fn write_setpoint(
        &mut self,
        log_time_ns: u64,
        msg: &pb::Setpoint,
    ) -> Result<(), SchemaError> {
        self.write_message(Channel::Setpoint, log_time_ns, msg)
    }

    /// Writes a fault on `/fault`.
    pub fn write_fault(&mut self, log_time_ns: u64, msg: &pb::Fault) -> Result<(), SchemaError> {
        self.write_message(Channel::Fault, log_time_ns, msg)
    }

    /// Writes a received CAN frame on `/can/rx`.
    pub fn write_can_rx(
        &mut self,
        log_time_ns: u64,
        msg: &pb::CanFrame,
    ) -> Result<(), SchemaError> {
        self.write_message(Channel::CanRx, log_time_ns, msg)
    }

    /// Writes a sent CAN frame on `/can/tx`.
    pub fn write_can_tx(
        &mut self,
        log_time_ns: u64,
        msg: &pb::CanFrame,
    ) -> Result<(), SchemaError> {
        self.write_message(Channel::CanTx, log_time_ns, msg)
    }

    /// Writes a recorder status on `/recorder/status`.
    pub fn write_recorder_status(
        &mut self,
        log_time_ns: u64,
        msg: &pb::RecorderStatus,
    ) -> Result<(), SchemaError> {
        self.write_message(Channel::RecorderStatus, log_time_ns, msg)
    }

    /// Writes an operator event on `/operator/event`.
    pub fn write_operator_event(
        &mut self,
        log_time_ns: u64,
        msg: &pb::OperatorEvent,
    ) -> Result<(), SchemaError> {
        self.write_message(Channel::OperatorEvent, log_time_ns, msg)
    }

    /// Attaches a file (a config, a DBC...) with the log time of the latest message written
    /// so far. Closes the open chunk first. Names should be unique within a log.
    pub fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), SchemaError> {
        self.attach_at(self.last_log_time, name, media_type, data)
    }

    /// Attaches a file with the given log time (also used as its creation time).
    pub fn attach_at(
        &mut self,
        log_time_ns: u64,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> Result<(), SchemaError> {
        self.mcap
            .attach(&mcap::Attachment {
                log_time: log_time_ns,
                create_time: log_time_ns,
                name: name.to_owned(),
                media_type: media_type.to_owned(),
                data: std::borrow::Cow::Borrowed(data),
            })
            .map_err(|e| write_err(&self.name, format!("attaching `{name}`"), e))?;
        self.chunk_closed();
        self.sync_if_asked()
    }

    /// Closes the open chunk (if any), writes it out and flushes the writer to the operating
    /// system; with [`WriterOptions::sync_on_flush`], also syncs it to the disk. Call it at
    /// least once a second (or rely on [`WriterOptions::max_chunk_span`]) to bound what a
    /// crash loses.
    pub fn flush_chunk(&mut self) -> Result<(), SchemaError> {
        self.mcap
            .flush()
            .map_err(|e| write_err(&self.name, "closing a chunk", e))?;
        self.chunk_closed();
        self.sync_if_asked()
    }

    /// Closes the open chunk if its first message is [`WriterOptions::max_chunk_span`] or more
    /// older than `now_log_time_ns`. For a writer thread that has had no message for a while:
    /// call it on each wake-up. Returns whether a chunk was closed.
    pub fn flush_if_due(&mut self, now_log_time_ns: u64) -> Result<bool, SchemaError> {
        match (self.chunk_first_log_time, self.options.max_chunk_span_ns) {
            (Some(first), Some(span)) if now_log_time_ns.saturating_sub(first) >= span => {
                self.flush_chunk()?;
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    /// With [`WriterOptions::sync_on_flush`], syncs `file` to the disk (`fdatasync`, after
    /// flushing the inner writer) after every chunk or attachment written from now on, and
    /// once now (the header, definitions and any attachments so far). `file` must be a
    /// handle on the file the inner writer writes (e.g. from [`File::try_clone`]); `path`
    /// names it in errors. For writers made by [`Self::new`] or [`Self::with_options`] on
    /// a file, typically through a buffer or wrapper; [`Self::create`] does this itself.
    pub fn set_sync_file(&mut self, file: File, path: &Path) -> Result<(), SchemaError> {
        self.set_sync_target(SyncTarget {
            file,
            path: path.to_owned(),
        })
    }

    fn set_sync_target(&mut self, target: SyncTarget) -> Result<(), SchemaError> {
        self.sync = Some(target);
        self.sync_if_asked()
    }

    /// `fdatasync` calls made so far (see [`WriterOptions::sync_on_flush`]); 0 without a
    /// file to sync.
    pub fn data_syncs(&self) -> u64 {
        self.data_syncs
    }

    /// Whether a chunk is open, i.e. messages were written since the last chunk closed.
    pub fn has_open_chunk(&self) -> bool {
        self.chunk_first_log_time.is_some()
    }

    /// Bytes handed to the inner writer so far (compressed chunks, indexes, metadata...);
    /// messages in the open chunk are not counted until it closes.
    pub fn bytes_written(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    /// Messages written so far, on all channels.
    pub fn messages_written(&self) -> u64 {
        self.messages
    }

    /// The options this writer was made with.
    pub fn options(&self) -> &WriterOptions {
        &self.options
    }

    fn chunk_closed(&mut self) {
        self.chunk_first_log_time = None;
        self.chunk_bytes = 0;
    }

    /// Called with no chunk open (one was just closed, or an attachment written): flushes
    /// the inner writer, so every byte so far is in the operating system, then syncs them.
    fn sync_if_asked(&mut self) -> Result<(), SchemaError> {
        if !self.options.sync_on_flush || self.sync.is_none() {
            return Ok(());
        }
        // No chunk is open here, so this only flushes the writers below (a `BufWriter`...).
        self.mcap
            .flush()
            .map_err(|e| write_err(&self.name, "flushing before a sync", e))?;
        if let Some(target) = &self.sync {
            self.data_syncs += 1;
            target
                .file
                .sync_data()
                .map_err(|e| SchemaError::io(&target.path, "syncing the log to disk", e))?;
        }
        Ok(())
    }
}

fn write_err(file: &str, what: impl Into<String>, source: mcap::McapError) -> SchemaError {
    SchemaError::Write {
        file: file.to_owned(),
        what: what.into(),
        cause: source,
    }
}

#[allow(dead_code)]
fn assert_send() {
    fn is_send<T: Send>() {}
    is_send::<LogWriter<BufWriter<File>>>();
    is_send::<LogWriter<std::io::Cursor<Vec<u8>>>>();
}
