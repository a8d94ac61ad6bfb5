//! The recorder's logging path: the control thread pushes fixed-size [`Record`]s into a
//! bounded lock-free queue ([`crossbeam_queue::ArrayQueue`]; never blocks, drops and counts
//! when full), and a writer thread turns them into MCAP messages, closes a chunk at least
//! every `chunk_s`, rotates files by size and duration, and keeps going (dropping and
//! counting) when the disk fails.
//!
//! Durability (SPEC §8.1): every closed chunk is flushed out of the writer's buffer and
//! `fdatasync`ed, and chunks close at least every second of log time, so a power cut loses
//! at most about one second; a finished file is `fsync`ed before its rename from
//! `STEM-NNN.mcap.partial` to `STEM-NNN.mcap`, and the directory is synced after the partial
//! file is created and after each rename. A recording never overwrites a file: numbering
//! continues after the highest `STEM-NNN` already in the directory, files are created with
//! `create_new`, and the rename refuses an existing target.

use crate::error::chain;
pub use crate::error::FileError;
use crate::frame::Frame;
use crossbeam_queue::ArrayQueue;
pub use runlog::TickLog;
use safety::{Cause, ShortText};
use schema::{pb, LogWriter, RunMetadata, WriterOptions};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, ErrorKind, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Direction of a logged CAN frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dir {
    /// Received.
    Rx,
    /// Sent by the recorder.
    Tx,
}

/// Recorder status as logged (a `Copy` mirror of `pb::RecorderStatus`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[allow(missing_docs)]
pub struct StatusRec {
    pub t: f64,
    pub ticks: u64,
    pub frames_rx: u64,
    pub frames_tx: u64,
    pub queue_depth: u32,
    pub dropped: u64,
    pub deadline_misses: u64,
    pub lateness_last: f64,
    pub lateness_max: f64,
    pub faults: u64,
}

/// Everything the control thread logs; fixed size, no heap.
#[derive(Debug, Clone, Copy)]
pub enum Record {
    /// A controller tick.
    Tick(TickLog),
    /// A CAN frame received or sent.
    Frame {
        /// Direction.
        dir: Dir,
        /// The frame (its timestamp is the kernel's or hardware's, if any).
        frame: Frame,
    },
    /// A fault detected by the safety layer.
    Fault {
        /// Time [s].
        t: f64,
        /// Tick.
        tick: u64,
        /// Its cause.
        cause: Cause,
    },
    /// Something worth a line on `/fault` that latches nothing (a gap closed with its
    /// error bound, the bus re-opened, a latched fault cleared): written with
    /// `latched = false`.
    Note {
        /// Time [s].
        t: f64,
        /// Tick.
        tick: u64,
        /// Fault bits it concerns (0: a latched fault was cleared).
        code: u32,
        /// What happened.
        text: ShortText,
    },
    /// A state change of the safety state machine (arm, engage, release, disarm).
    Operator {
        /// Time [s].
        t: f64,
        /// Engaged after the event.
        enable: bool,
        /// Set-point in force [rad].
        p_d: f64,
        /// What happened.
        what: &'static str,
    },
    /// A set-point change.
    Setpoint {
        /// Time [s].
        t: f64,
        /// New set-point [rad].
        p_d: f64,
        /// Where it came from.
        source: &'static str,
    },
    /// A recorder status sample.
    Status(StatusRec),
}

/// A record with its log time [ns since the Unix epoch, or the run's virtual clock].
#[derive(Debug, Clone, Copy)]
pub struct Stamped {
    /// Log time [ns].
    pub log_ns: u64,
    /// The record.
    pub rec: Record,
}

/// Counters shared by the control thread, the writer and the status line.
#[derive(Debug, Default)]
pub struct Counters {
    /// Ticks run.
    pub ticks: AtomicU64,
    /// Frames received.
    pub frames_rx: AtomicU64,
    /// Frames sent.
    pub frames_tx: AtomicU64,
    /// Records dropped because the queue was full.
    pub dropped_queue: AtomicU64,
    /// Records dropped because the disk failed.
    pub dropped_io: AtomicU64,
    /// Records written.
    pub written: AtomicU64,
    /// Faults raised.
    pub faults: AtomicU64,
    /// Ticks that started a whole period late or more.
    pub deadline_misses: AtomicU64,
    /// Lateness of the last tick [ns].
    pub lateness_last_ns: AtomicU64,
    /// Largest lateness [ns].
    pub lateness_max_ns: AtomicU64,
    /// Bytes of finished files plus the current file's bytes so far.
    pub bytes: AtomicU64,
    /// The heartbeat's state code of the last tick (0 disarmed, 1 armed, 2 engaged,
    /// 3 disarmed with a latched fault).
    pub state: AtomicU64,
    /// Records waiting in the queue after the last tick.
    pub queue_depth: AtomicU64,
    /// Times the bus failed and was dropped.
    pub bus_outages: AtomicU64,
    /// Received frames the bus lost before the loop read them (kernel receive queue full).
    pub rx_dropped: AtomicU64,
}

impl Counters {
    /// All records dropped, whatever the reason.
    pub fn dropped(&self) -> u64 {
        self.dropped_queue.load(Ordering::Relaxed) + self.dropped_io.load(Ordering::Relaxed)
    }
}

/// The producer side: non-blocking push, counted drop when full. Real-time safe.
#[derive(Debug, Clone)]
pub struct LogQueue {
    q: Arc<ArrayQueue<Stamped>>,
    counters: Arc<Counters>,
}

impl LogQueue {
    /// Largest queue [`LogQueue::new`] allocates, in records (a record is a few hundred
    /// bytes, so about 200 MB at most).
    pub const MAX_CAPACITY: usize = 1 << 20;

    /// A queue of `capacity` records, clamped to `1..=`[`Self::MAX_CAPACITY`] (configs are
    /// validated before; this only bounds the allocation).
    pub fn new(capacity: usize, counters: Arc<Counters>) -> Self {
        Self {
            q: Arc::new(ArrayQueue::new(capacity.clamp(1, Self::MAX_CAPACITY))),
            counters,
        }
    }

    /// Records the queue holds at most.
    pub fn capacity(&self) -> usize {
        self.q.capacity()
    }

    /// Pushes a record; when the queue is full it is dropped and counted. Never blocks.
    #[inline]
    pub fn push(&self, log_ns: u64, rec: Record) {
        if self.q.push(Stamped { log_ns, rec }).is_err() {
            self.counters.dropped_queue.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Pushes a record if there is room; `false` (nothing counted) when full. For
    /// producers that may wait (benchmarks, imports), never the control thread.
    pub fn try_push(&self, log_ns: u64, rec: Record) -> bool {
        self.q.push(Stamped { log_ns, rec }).is_ok()
    }

    /// Records waiting.
    pub fn depth(&self) -> usize {
        self.q.len()
    }
}

/// Where and how the writer writes. Out-of-range values are clamped by the writer (see
/// [`SinkConfig::clamped`]); none makes it panic, spin or allocate without bound.
#[derive(Debug, Clone)]
pub struct SinkConfig {
    /// Output directory.
    pub dir: PathBuf,
    /// File name stem; files are `STEM-NNN.mcap`, numbered after the highest `NNN` already
    /// in `dir`. Path separators are replaced by `_`; an empty stem is `log`.
    pub stem: String,
    /// Run metadata written into every file, with `file_index` added: the file's position
    /// in this recording (0, 1, ...), whatever its `NNN`.
    pub meta: RunMetadata,
    /// Attachments written into every file (name, media type, bytes).
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// Rotate after this many bytes (at least [`SinkConfig::MIN_ROTATE_BYTES`]).
    pub rotate_bytes: u64,
    /// Rotate after this much log time [ns] (at least [`SinkConfig::MIN_ROTATE_NS`]).
    pub rotate_ns: u64,
    /// Close (and sync) a chunk at least this often [ns of log time], within
    /// [`SinkConfig::MIN_CHUNK_NS`]`..=`[`SinkConfig::MAX_CHUNK_NS`].
    pub chunk_ns: u64,
    /// Test hook: the disk fails after this many bytes in all (across files).
    pub fail_after_bytes: Option<u64>,
    /// Log times are wall-clock times: an idle writer closes chunks by the wall clock.
    pub wall_clock: bool,
}

impl SinkConfig {
    /// Shortest chunk span: 10 ms (each closed chunk costs an `fdatasync`).
    pub const MIN_CHUNK_NS: u64 = 10_000_000;
    /// Longest chunk span: 1 s, what SPEC §8.1 allows a power cut to lose.
    pub const MAX_CHUNK_NS: u64 = 1_000_000_000;
    /// Smallest rotation size: 64 KiB (below, every record would start a file).
    pub const MIN_ROTATE_BYTES: u64 = 64 * 1024;
    /// Shortest rotation period: 100 ms of log time.
    pub const MIN_ROTATE_NS: u64 = 100_000_000;

    /// The configuration the writer uses: chunk span, rotation limits and stem brought
    /// into range (see the field docs).
    pub fn clamped(mut self) -> Self {
        self.chunk_ns = self.chunk_ns.clamp(Self::MIN_CHUNK_NS, Self::MAX_CHUNK_NS);
        self.rotate_bytes = self.rotate_bytes.max(Self::MIN_ROTATE_BYTES);
        self.rotate_ns = self.rotate_ns.max(Self::MIN_ROTATE_NS);
        self.stem = self
            .stem
            .chars()
            .map(|c| {
                if std::path::is_separator(c) || c == '\0' {
                    '_'
                } else {
                    c
                }
            })
            .collect();
        if self.stem.is_empty() {
            self.stem = "log".into();
        }
        self
    }
}

/// The `NNN` of `name` if it is `STEM-NNN.mcap` or `STEM-NNN.mcap.partial`.
fn file_index(name: &str, stem: &str) -> Option<u32> {
    let rest = name.strip_prefix(stem)?.strip_prefix('-')?;
    let digits = rest
        .strip_suffix(".mcap")
        .or_else(|| rest.strip_suffix(".mcap.partial"))?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// The first file index after every `STEM-NNN.mcap(.partial)` in `dir` (0 when none).
fn next_index(dir: &Path, stem: &str) -> std::io::Result<u32> {
    let mut next = 0u32;
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        if let Some(i) = entry.file_name().to_str().and_then(|n| file_index(n, stem)) {
            next = next.max(i.saturating_add(1));
        }
    }
    Ok(next)
}

/// Renames `from` to `to` unless `to` exists (then fails with `AlreadyExists`), atomically
/// where the file system supports it.
fn rename_no_replace(from: &Path, to: &Path) -> std::io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::ffi::OsStrExt;
        let cstr = |p: &Path| {
            std::ffi::CString::new(p.as_os_str().as_bytes())
                .map_err(|_| std::io::Error::new(ErrorKind::InvalidInput, "NUL in a path"))
        };
        let (a, b) = (cstr(from)?, cstr(to)?);
        // SAFETY: two valid NUL-terminated paths; renameat2 reads them only.
        let r = unsafe {
            libc::syscall(
                libc::SYS_renameat2,
                libc::AT_FDCWD,
                a.as_ptr(),
                libc::AT_FDCWD,
                b.as_ptr(),
                libc::RENAME_NOREPLACE,
            )
        };
        if r == 0 {
            return Ok(());
        }
        let e = std::io::Error::last_os_error();
        // EINVAL / ENOSYS: this file system or kernel has no RENAME_NOREPLACE.
        if !matches!(e.raw_os_error(), Some(libc::EINVAL | libc::ENOSYS)) {
            return Err(e);
        }
    }
    if to.symlink_metadata().is_ok() {
        return Err(std::io::Error::new(
            ErrorKind::AlreadyExists,
            "the finished file's name is taken",
        ));
    }
    std::fs::rename(from, to)
}

/// A file that starts failing every write after a byte budget (for testing a failing
/// disk).
struct FailAfter {
    inner: File,
    budget: Option<Arc<AtomicU64>>,
}

impl Write for FailAfter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Some(b) = &self.budget {
            let left = b.load(Ordering::Relaxed);
            if left < buf.len() as u64 {
                b.store(0, Ordering::Relaxed);
                return Err(std::io::Error::other("injected write error (failing disk)"));
            }
            b.fetch_sub(buf.len() as u64, Ordering::Relaxed);
        }
        self.inner.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for FailAfter {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

type Sink = LogWriter<BufWriter<FailAfter>>;

struct OpenFile {
    writer: Sink,
    partial: PathBuf,
    path: PathBuf,
    first_log_ns: Option<u64>,
    base_bytes: u64,
}

/// What the writer did, returned when it stops.
#[derive(Debug, Clone, Default)]
pub struct WriterReport {
    /// Finished files, in order.
    pub files: Vec<PathBuf>,
    /// Partial files left by disk errors (recoverable with `excavlog recover`).
    pub partial_files: Vec<PathBuf>,
    /// Disk errors seen (the first few, with their file).
    pub errors: Vec<String>,
    /// Successful `fdatasync`s of log files (one per closed chunk, plus one per file for
    /// its header and attachments).
    pub data_syncs: u64,
    /// Successful `fsync`s of finished files (one per file, before its rename).
    pub file_syncs: u64,
    /// Successful `fsync`s of the output directory (after each partial file is created and
    /// after each rename).
    pub dir_syncs: u64,
}

/// The writer thread's state.
struct Writer {
    cfg: SinkConfig,
    counters: Arc<Counters>,
    budget: Option<Arc<AtomicU64>>,
    file: Option<OpenFile>,
    /// Index in the name (`NNN`) of the next file to try.
    seq: u32,
    /// Files started by this recording (the next file's `file_index`).
    started: u32,
    finished_bytes: u64,
    report: WriterReport,
    /// After a disk error, no new file before this log time.
    retry_at_ns: u64,
    last_log_ns: u64,
}

#[allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "the writer thread: the one place that does file I/O, off the control loop"
)]
impl Writer {
    /// Creates the next `STEM-NNN.mcap.partial` whose name and final name are both free
    /// (`create_new`: never truncates), and syncs the directory.
    fn create_partial(&mut self) -> Result<(File, PathBuf, PathBuf), FileError> {
        // Bounded: another recorder racing for the same names takes at most a few.
        for _ in 0..1000 {
            let seq = self.seq;
            let next = seq.checked_add(1).ok_or_else(|| FileError::NoIndex {
                dir: self.cfg.dir.clone(),
            })?;
            let path = self
                .cfg
                .dir
                .join(format!("{}-{:03}.mcap", self.cfg.stem, seq));
            let partial = schema::partial_path(&path);
            self.seq = next;
            if path.symlink_metadata().is_ok() {
                continue;
            }
            match OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&partial)
            {
                Ok(file) => {
                    self.sync_dir(&partial);
                    return Ok((file, partial, path));
                }
                Err(e) if e.kind() == ErrorKind::AlreadyExists => continue,
                Err(source) => {
                    return Err(FileError::Io {
                        path: partial,
                        what: "creating",
                        source,
                    })
                }
            }
        }
        Err(FileError::NoFreeName {
            dir: self.cfg.dir.clone(),
            stem: self.cfg.stem.clone(),
        })
    }

    /// Syncs the directory of `path`; a failure is reported, not fatal (the data is synced).
    fn sync_dir(&mut self, path: &Path) {
        match schema::writer::sync_parent_dir(path) {
            Ok(()) => self.report.dir_syncs += 1,
            Err(e) => self.note(format!("{}: syncing its directory: {e}", path.display())),
        }
    }

    fn note(&mut self, what: String) {
        if self.report.errors.len() < 8 {
            self.report.errors.push(what);
        }
    }

    fn open(&mut self) -> Result<(), FileError> {
        let (file, partial, path) = self.create_partial()?;
        let r = self.start_file(file, &partial);
        match r {
            Ok(writer) => {
                self.started += 1;
                self.file = Some(OpenFile {
                    writer,
                    partial,
                    path,
                    first_log_ns: None,
                    base_bytes: self.finished_bytes,
                });
                Ok(())
            }
            Err(e) => {
                // The file is ours (`create_new`) and holds no message: remove it and retry
                // under the same name, so a dead disk does not leave one file per retry.
                if std::fs::remove_file(&partial).is_ok() {
                    if let Some(i) = partial
                        .file_name()
                        .and_then(|n| n.to_str())
                        .and_then(|n| file_index(n, &self.cfg.stem))
                    {
                        self.seq = self.seq.min(i);
                    }
                } else if !self.report.partial_files.contains(&partial) {
                    self.report.partial_files.push(partial);
                }
                Err(e)
            }
        }
    }

    /// Writes the header, metadata and attachments into a new file and syncs them.
    fn start_file(&mut self, file: File, partial: &Path) -> Result<Sink, FileError> {
        let sync = file.try_clone().map_err(|source| FileError::Io {
            path: partial.to_path_buf(),
            what: "duplicating the handle",
            source,
        })?;
        let inner = FailAfter {
            inner: file,
            budget: self.budget.clone(),
        };
        let mut meta = self.cfg.meta.clone();
        meta.set("file_index", self.started.to_string());
        let opts = WriterOptions::default()
            .max_chunk_span(Some(self.cfg.chunk_ns))
            .sync_on_flush(true);
        let mut writer = LogWriter::with_options(
            BufWriter::new(inner),
            &partial.display().to_string(),
            &meta,
            opts,
        )?;
        for (name, media, data) in &self.cfg.attachments {
            writer.attach(name, media, data)?;
        }
        // From here on every closed chunk is synced; this first sync covers the header,
        // definitions and attachments.
        writer.set_sync_file(sync, partial)?;
        Ok(writer)
    }

    fn fail(&mut self, what: String) {
        if let Some(f) = self.file.take() {
            self.report.data_syncs += f.writer.data_syncs();
            if !self.report.partial_files.contains(&f.partial) {
                self.report.partial_files.push(f.partial);
            }
        }
        self.note(what);
        self.retry_at_ns = self.last_log_ns.saturating_add(1_000_000_000);
    }

    fn close(&mut self) {
        if let Some(f) = self.file.take() {
            self.report.data_syncs += f.writer.data_syncs();
            let partial = f.partial.clone();
            let path = f.path.clone();
            match finish_file(f.writer, &partial) {
                Ok(bytes) => {
                    self.report.file_syncs += 1;
                    match rename_no_replace(&partial, &path) {
                        Ok(()) => {
                            self.sync_dir(&path);
                            self.finished_bytes += bytes;
                            self.report.files.push(path);
                        }
                        Err(e) => {
                            self.report.partial_files.push(partial);
                            self.note(format!("{}: renaming: {e}", path.display()));
                        }
                    }
                }
                Err(e) => {
                    self.report.partial_files.push(partial);
                    self.note(chain(&e));
                }
            }
        }
    }

    fn write(&mut self, s: &Stamped) {
        self.last_log_ns = self.last_log_ns.max(s.log_ns);
        if self.file.is_none() {
            if s.log_ns < self.retry_at_ns && self.retry_at_ns != 0 {
                self.counters.dropped_io.fetch_add(1, Ordering::Relaxed);
                return;
            }
            if let Err(e) = self.open() {
                self.fail(chain(&e));
                self.counters.dropped_io.fetch_add(1, Ordering::Relaxed);
                return;
            }
        }
        let Some(f) = self.file.as_mut() else {
            return;
        };
        let first = *f.first_log_ns.get_or_insert(s.log_ns);
        let r = write_record(&mut f.writer, s)
            .and_then(|()| f.writer.flush_if_due(s.log_ns).map(|_| ()));
        match r {
            Ok(()) => {
                self.counters.written.fetch_add(1, Ordering::Relaxed);
                let bytes = f.writer.bytes_written();
                self.counters
                    .bytes
                    .store(f.base_bytes + bytes, Ordering::Relaxed);
                if bytes >= self.cfg.rotate_bytes
                    || s.log_ns.saturating_sub(first) >= self.cfg.rotate_ns
                {
                    self.close();
                }
            }
            Err(e) => {
                self.counters.dropped_io.fetch_add(1, Ordering::Relaxed);
                self.fail(chain(&e));
            }
        }
    }

    fn idle(&mut self, now_log_ns: u64) {
        if let Some(f) = self.file.as_mut() {
            if let Err(e) = f.writer.flush_if_due(now_log_ns) {
                self.fail(chain(&e));
            }
        }
    }
}

/// Writes the summary and footer, flushes the buffer and `fsync`s the file; returns the
/// bytes written before the summary.
fn finish_file(writer: Sink, partial: &Path) -> Result<u64, FileError> {
    let bytes = writer.bytes_written();
    let buf = writer.finish_into_inner()?;
    let inner = buf.into_inner().map_err(|e| FileError::Io {
        path: partial.to_path_buf(),
        what: "flushing",
        source: e.into_error(),
    })?;
    inner.inner.sync_all().map_err(|source| FileError::Io {
        path: partial.to_path_buf(),
        what: "syncing",
        source,
    })?;
    Ok(bytes)
}

fn write_record(w: &mut Sink, s: &Stamped) -> Result<(), schema::SchemaError> {
    let ns = s.log_ns;
    match &s.rec {
        Record::Tick(t) => w.write_tick(ns, &t.to_pb()),
        Record::Frame { dir, frame } => {
            // A frame of a bus that does not name its interface (the in-process
            // hub) is logged on `can0`, as before.
            let msg = can::record::to_record(frame, "can0");
            match dir {
                Dir::Rx => w.write_can_rx(ns, &msg),
                Dir::Tx => w.write_can_tx(ns, &msg),
            }
        }
        Record::Fault { t, tick, cause } => w.write_fault(
            ns,
            &pb::Fault {
                t: *t,
                tick: *tick,
                code: cause.bit(),
                cause: cause.to_string(),
                latched: true,
            },
        ),
        Record::Note {
            t,
            tick,
            code,
            text,
        } => w.write_fault(
            ns,
            &pb::Fault {
                t: *t,
                tick: *tick,
                code: *code,
                cause: text.to_string(),
                latched: false,
            },
        ),
        Record::Operator {
            t,
            enable,
            p_d,
            what,
        } => w.write_operator_event(
            ns,
            &pb::OperatorEvent {
                t: *t,
                enable: *enable,
                deadman: *enable,
                p_d: *p_d,
                what: (*what).to_string(),
            },
        ),
        Record::Setpoint { t, p_d, source } => w.write_setpoint(
            ns,
            &pb::Setpoint {
                t: *t,
                p_d: *p_d,
                source: (*source).to_string(),
            },
        ),
        Record::Status(st) => w.write_recorder_status(
            ns,
            &pb::RecorderStatus {
                t: st.t,
                ticks: st.ticks,
                frames_rx: st.frames_rx,
                frames_tx: st.frames_tx,
                queue_depth: st.queue_depth,
                dropped: st.dropped,
                deadline_misses: st.deadline_misses,
                lateness_last: st.lateness_last,
                lateness_max: st.lateness_max,
                faults: st.faults,
                bytes_written: 0,
            },
        ),
    }
}

/// A running writer thread.
#[derive(Debug)]
pub struct WriterHandle {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<WriterReport>>,
}

impl WriterHandle {
    /// Starts the writer thread on `queue`.
    /// Files are numbered after the highest `STEM-NNN` already in the directory; `cfg` is
    /// [`SinkConfig::clamped`] first.
    #[allow(
        clippy::disallowed_methods,
        reason = "starts the writer thread, which waits between polls of the queue; the loop only pushes"
    )]
    pub fn start(queue: &LogQueue, cfg: SinkConfig) -> std::io::Result<Self> {
        let cfg = cfg.clamped();
        std::fs::create_dir_all(&cfg.dir)?;
        let seq = next_index(&cfg.dir, &cfg.stem)?;
        let stop = Arc::new(AtomicBool::new(false));
        let q = queue.q.clone();
        let counters = queue.counters.clone();
        let stop2 = stop.clone();
        let budget = cfg.fail_after_bytes.map(|b| Arc::new(AtomicU64::new(b)));
        let thread = std::thread::Builder::new()
            .name("excavlog-writer".into())
            .spawn(move || {
                let mut w = Writer {
                    cfg,
                    counters,
                    budget,
                    file: None,
                    seq,
                    started: 0,
                    finished_bytes: 0,
                    report: WriterReport::default(),
                    retry_at_ns: 0,
                    last_log_ns: 0,
                };
                loop {
                    let mut any = false;
                    while let Some(s) = q.pop() {
                        w.write(&s);
                        any = true;
                    }
                    if stop2.load(Ordering::Acquire) && q.is_empty() {
                        break;
                    }
                    if !any {
                        let now = if w.cfg.wall_clock {
                            w.last_log_ns.max(crate::control::rt::realtime_ns())
                        } else {
                            w.last_log_ns
                        };
                        w.idle(now);
                        std::thread::sleep(Duration::from_millis(1));
                    }
                }
                w.close();
                w.report
            })?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    /// Writes what is queued, finishes the current file (summary, indexes, rename) and
    /// returns the report.
    pub fn finish(mut self) -> WriterReport {
        self.stop.store(true, Ordering::Release);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}
