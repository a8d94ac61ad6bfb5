//! The recorder's logging path: the control thread pushes fixed-size [`Record`]s into a
//! bounded lock-free queue ([`crossbeam_queue::ArrayQueue`]; never blocks, drops and counts
//! when full), and a writer thread turns them into MCAP messages, closes a chunk at least
//! every `chunk_s`, rotates files by size and duration, and keeps going (dropping and
//! counting) when the disk fails.

use crate::frame::Frame;
use crate::safety::Cause;
use crossbeam_queue::ArrayQueue;
use schema::{pb, LogWriter, RunMetadata, WriterOptions};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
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

/// One controller tick as logged (a `Copy` mirror of `pb::Tick`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[allow(missing_docs)]
pub struct TickRec {
    pub tick: u64,
    pub t: f64,
    pub p: f64,
    pub v: f64,
    pub p_d: f64,
    pub u: f64,
    pub u_ctrl: f64,
    pub enabled: bool,
    pub overridden: bool,
    pub p_hat: f64,
    pub v_hat: f64,
    pub v_f: f64,
    pub v_s: f64,
    pub f_star: f64,
    pub f_lo: f64,
    pub f_hi: f64,
    pub f: f64,
    pub sigma: f64,
    pub sigma_hat: f64,
    pub fault: u32,
    pub lateness: f64,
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
    Tick(TickRec),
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
    /// An operator event (enable, release, set-point change).
    Operator {
        /// Time [s].
        t: f64,
        /// Enable switch and dead-man both on.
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
    /// A queue of `capacity` records.
    pub fn new(capacity: usize, counters: Arc<Counters>) -> Self {
        Self {
            q: Arc::new(ArrayQueue::new(capacity.max(1))),
            counters,
        }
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

/// Where and how the writer writes.
#[derive(Debug, Clone)]
pub struct SinkConfig {
    /// Output directory.
    pub dir: PathBuf,
    /// File name stem; files are `STEM-NNN.mcap`.
    pub stem: String,
    /// Run metadata written into every file (with `file_index` added).
    pub meta: RunMetadata,
    /// Attachments written into every file (name, media type, bytes).
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// Rotate after this many bytes.
    pub rotate_bytes: u64,
    /// Rotate after this much log time [ns].
    pub rotate_ns: u64,
    /// Close a chunk at least this often [ns of log time].
    pub chunk_ns: u64,
    /// Test hook: the disk fails after this many bytes in all (across files).
    pub fail_after_bytes: Option<u64>,
    /// Log times are wall-clock times: an idle writer closes chunks by the wall clock.
    pub wall_clock: bool,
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
}

/// The writer thread's state.
struct Writer {
    cfg: SinkConfig,
    counters: Arc<Counters>,
    budget: Option<Arc<AtomicU64>>,
    file: Option<OpenFile>,
    seq: u32,
    finished_bytes: u64,
    report: WriterReport,
    /// After a disk error, no new file before this log time.
    retry_at_ns: u64,
    last_log_ns: u64,
}

impl Writer {
    fn open(&mut self) -> Result<(), String> {
        let path = self
            .cfg
            .dir
            .join(format!("{}-{:03}.mcap", self.cfg.stem, self.seq));
        let partial = schema::partial_path(&path);
        let file = File::create(&partial).map_err(|e| format!("{}: {e}", partial.display()))?;
        let inner = FailAfter {
            inner: file,
            budget: self.budget.clone(),
        };
        let mut meta = self.cfg.meta.clone();
        meta.set("file_index", self.seq.to_string());
        let opts = WriterOptions::default()
            .max_chunk_span(Some(self.cfg.chunk_ns))
            .sync_on_flush(true);
        let mut writer = LogWriter::with_options(
            BufWriter::new(inner),
            &partial.display().to_string(),
            &meta,
            opts,
        )
        .map_err(|e| e.to_string())?;
        for (name, media, data) in &self.cfg.attachments {
            writer
                .attach(name, media, data)
                .map_err(|e| e.to_string())?;
        }
        self.seq += 1;
        self.file = Some(OpenFile {
            writer,
            partial,
            path,
            first_log_ns: None,
            base_bytes: self.finished_bytes,
        });
        Ok(())
    }

    fn fail(&mut self, what: String) {
        if let Some(f) = self.file.take() {
            if !self.report.partial_files.contains(&f.partial) {
                self.report.partial_files.push(f.partial);
            }
        }
        if self.report.errors.len() < 8 {
            self.report.errors.push(what);
        }
        self.retry_at_ns = self.last_log_ns.saturating_add(1_000_000_000);
    }

    fn close(&mut self) {
        if let Some(f) = self.file.take() {
            let partial = f.partial.clone();
            let path = f.path.clone();
            match finish_file(f.writer, &partial, &path) {
                Ok(bytes) => {
                    self.finished_bytes += bytes;
                    self.report.files.push(path);
                }
                Err(e) => {
                    self.report.partial_files.push(partial);
                    if self.report.errors.len() < 8 {
                        self.report.errors.push(e);
                    }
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
                self.fail(e);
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

fn finish_file(writer: Sink, partial: &Path, path: &Path) -> Result<u64, String> {
    let bytes = writer.bytes_written();
    let buf = writer.finish_into_inner().map_err(|e| chain(&e))?;
    let inner = buf
        .into_inner()
        .map_err(|e| format!("{}: flushing: {}", partial.display(), e.error()))?;
    inner
        .inner
        .sync_all()
        .map_err(|e| format!("{}: syncing: {e}", partial.display()))?;
    std::fs::rename(partial, path).map_err(|e| format!("{}: renaming: {e}", path.display()))?;
    Ok(bytes)
}

/// An error with its chain of causes, `a: b: c`.
fn chain(e: &dyn std::error::Error) -> String {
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

fn write_record(w: &mut Sink, s: &Stamped) -> Result<(), schema::SchemaError> {
    let ns = s.log_ns;
    match &s.rec {
        Record::Tick(t) => w.write_tick(
            ns,
            &pb::Tick {
                tick: t.tick,
                t: t.t,
                p: t.p,
                v: t.v,
                p_d: t.p_d,
                u: t.u,
                u_ctrl: t.u_ctrl,
                enabled: t.enabled,
                overridden: t.overridden,
                p_hat: t.p_hat,
                v_hat: t.v_hat,
                v_f: t.v_f,
                v_s: t.v_s,
                f_star: t.f_star,
                f_lo: t.f_lo,
                f_hi: t.f_hi,
                f: t.f,
                sigma: t.sigma,
                sigma_hat: t.sigma_hat,
                fault: t.fault,
                lateness: t.lateness,
            },
        ),
        Record::Frame { dir, frame } => {
            let msg = pb::CanFrame {
                bus: "can0".into(),
                id: frame.id(),
                extended: frame.is_extended(),
                fd: frame.is_fd(),
                brs: frame.brs(),
                esi: frame.esi(),
                rtr: frame.is_remote(),
                error: frame.is_error(),
                data: frame.data().to_vec(),
                hw_timestamp_ns: 0,
                kernel_timestamp_ns: frame.timestamp_ns().unwrap_or(0),
            };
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
                latched: !matches!(cause, Cause::OperatorRelease),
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
    pub fn start(queue: &LogQueue, cfg: SinkConfig) -> std::io::Result<Self> {
        std::fs::create_dir_all(&cfg.dir)?;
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
                    seq: 0,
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
                            w.last_log_ns.max(crate::rt::realtime_ns())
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
