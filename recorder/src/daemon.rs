//! The recorder's control loop: every period, at an absolute deadline, it takes the frames
//! that came in (gyro, operator), lets the safety layer decide, runs the controller,
//! sends the spool command (or `u = 0`), and pushes every frame, tick, fault, operator
//! event and status sample to the logging queue. It never waits on the disk.
//!
//! The loop talks to the machine through a [`Link`]: a real bus in real time
//! ([`RealLink`]), or the simulated machine in virtual time ([`VirtualLink`],
//! deterministic and as fast as the CPU allows).

use crate::bus::{Bus, BusError};
use crate::frame::Frame;
use crate::integrity::RollingCounter;
use crate::logging::{
    Counters, Dir, LogQueue, Record, SinkConfig, StatusRec, TickRec, WriterHandle, WriterReport,
};
use crate::machine::SimMachine;
use crate::roles::{RecorderStatus, RoleCodecs};
use crate::safety::{Safety, SafetyConfig};
use crate::trial::LoadedTrial;
use controller::{Controller, TickInput};
use schema::{keys, RunKind, RunMetadata};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// How the loop meets the machine: time, frames in, frames out.
pub trait Link {
    /// Now [ns] on the loop's monotonic clock (0 at the link's start).
    fn now_ns(&self) -> u64;
    /// Log time [ns] of a loop time (wall clock in real time; the loop time in virtual
    /// time).
    fn log_time_ns(&self, loop_ns: u64) -> u64;
    /// Receives frames until `deadline_ns`, handing each to `on_frame` with its receive
    /// time, and returns at the deadline (absolute: lateness does not accumulate).
    fn wait_until(
        &mut self,
        deadline_ns: u64,
        on_frame: &mut dyn FnMut(Frame, u64),
    ) -> Result<(), BusError>;
    /// Sends a frame.
    fn send(&mut self, f: &Frame) -> Result<(), BusError>;
}

/// A bus in real time: `clock_nanosleep` to absolute deadlines, frames read while waiting
/// and stamped with `CLOCK_MONOTONIC` on receipt.
pub struct RealLink<B: Bus> {
    bus: B,
    start_mono: u64,
    start_wall: u64,
}

impl<B: Bus> RealLink<B> {
    /// Starts the link's clock now.
    pub fn new(bus: B) -> Self {
        Self {
            bus,
            start_mono: crate::rt::monotonic_ns(),
            start_wall: crate::rt::realtime_ns(),
        }
    }
}

impl<B: Bus> Link for RealLink<B> {
    fn now_ns(&self) -> u64 {
        crate::rt::monotonic_ns() - self.start_mono
    }
    fn log_time_ns(&self, loop_ns: u64) -> u64 {
        self.start_wall + loop_ns
    }
    fn wait_until(
        &mut self,
        deadline_ns: u64,
        on_frame: &mut dyn FnMut(Frame, u64),
    ) -> Result<(), BusError> {
        // Read frames until shortly before the deadline, then sleep to it exactly.
        const MARGIN_NS: u64 = 300_000;
        loop {
            let now = self.now_ns();
            if now + MARGIN_NS >= deadline_ns {
                break;
            }
            let wait = Duration::from_nanos(deadline_ns - now - MARGIN_NS);
            if let Some(f) = self.bus.recv(wait)? {
                let t = self.now_ns();
                on_frame(f, t);
            }
        }
        crate::rt::sleep_until(self.start_mono + deadline_ns);
        while let Some(f) = self.bus.try_recv()? {
            let t = self.now_ns();
            on_frame(f, t);
        }
        Ok(())
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        self.bus.send(f)
    }
}

/// The simulated machine in virtual time: waiting to a deadline integrates the machine to
/// it; sending a frame hands it to the machine at the current time. Deterministic.
pub struct VirtualLink {
    machine: SimMachine,
    now: u64,
}

impl VirtualLink {
    /// A link to `machine` at time 0.
    pub fn new(machine: SimMachine) -> Self {
        Self { machine, now: 0 }
    }
    /// The machine (for tests: its true state).
    pub fn machine(&self) -> &SimMachine {
        &self.machine
    }
}

impl Link for VirtualLink {
    fn now_ns(&self) -> u64 {
        self.now
    }
    fn log_time_ns(&self, loop_ns: u64) -> u64 {
        loop_ns
    }
    fn wait_until(
        &mut self,
        deadline_ns: u64,
        on_frame: &mut dyn FnMut(Frame, u64),
    ) -> Result<(), BusError> {
        self.machine.advance_to(deadline_ns);
        self.now = self.now.max(deadline_ns);
        while let Some(f) = self.machine.pop_frame() {
            let t = f.timestamp_ns().unwrap_or(self.now);
            on_frame(f, t);
        }
        Ok(())
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        self.machine.receive(f);
        Ok(())
    }
}

/// Options of one recording.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// Output directory.
    pub out_dir: PathBuf,
    /// Record without transmitting anything.
    pub listen_only: bool,
    /// Stop after this long [s] (else at `stop`).
    pub duration: Option<f64>,
    /// Bus description for the metadata (`sim`, `socketcand://…`).
    pub bus_name: String,
    /// Test hook: the disk fails after this many bytes.
    pub fail_after_bytes: Option<u64>,
    /// Offset of the first tick after the loop starts [ns] (virtual time: the offset to
    /// the machine's gyro frames).
    pub first_deadline_ns: u64,
}

/// What a recording did.
#[derive(Debug, Clone, Default)]
pub struct RecordSummary {
    /// Ticks run.
    pub ticks: u64,
    /// Frames received and sent.
    pub frames_rx: u64,
    /// Frames sent.
    pub frames_tx: u64,
    /// Records dropped (queue full or disk errors).
    pub dropped: u64,
    /// Faults raised.
    pub faults: u64,
    /// Ticks a whole period late or more.
    pub deadline_misses: u64,
    /// Largest lateness [s].
    pub lateness_max: f64,
    /// Frames the allow-list refused to send.
    pub refused_tx: u64,
    /// The writer's report (files written).
    pub writer: WriterReport,
    /// Warnings (real-time settings not permitted...).
    pub warnings: Vec<String>,
}

/// The metadata of a recorded trial.
pub fn trial_metadata(
    trial: &LoadedTrial,
    identity: &controller::Identity,
    bus: &str,
) -> RunMetadata {
    let c = &trial.config;
    // The plant as the recorder sees it: the model, measured through this recorder's
    // sensor chain (position integrated from the gyro, the DBC's yaw-rate resolution).
    let mut params = c.model.plant_params();
    params.realism.integrate_position = true;
    if params.realism.gyro_resolution == 0.0 {
        if let Ok(codecs) = RoleCodecs::new(&trial.dbc, &trial.roles) {
            params.realism.gyro_resolution = codecs.gyro.yaw_rate_signal().resolution();
        }
    }
    let plant = serde_json::json!({
        "name": plant::PLANT_NAME,
        "params": params,
    });
    let mut m = RunMetadata::with_kind(RunKind::Record);
    m.set(
        keys::CONTROLLER,
        serde_json::to_string(identity).unwrap_or_default(),
    );
    m.set(keys::PLANT, plant.to_string());
    m.set(
        keys::SCENARIO,
        serde_json::to_string(&c.model).unwrap_or_default(),
    );
    m.set("trial_id", c.trial_id.clone());
    m.set("operator", c.operator.clone());
    m.set("machine_id", c.machine_id.clone());
    m.set("bus", bus.to_string());
    m.set("dbc", trial.dbc_name.clone());
    m
}

/// Runs a recording on `link` until `stop` is set or the duration passes.
pub fn record(
    trial: &LoadedTrial,
    link: &mut dyn Link,
    opts: &RecordOptions,
    stop: &AtomicBool,
    counters: Arc<Counters>,
    mut on_status: impl FnMut(&Counters, usize),
) -> Result<RecordSummary, String> {
    let cfg = &trial.config;
    let mut ctl = trial.build_controller().map_err(|e| e.to_string())?;
    let identity = ctl.identity().clone();
    let codecs = RoleCodecs::new(&trial.dbc, &trial.roles).map_err(|e| e.to_string())?;
    let period_ns = (ctl.period() * 1e9).round() as u64;
    let period = ctl.period();
    let mut summary = RecordSummary::default();

    let queue = LogQueue::new(cfg.log.queue, counters.clone());
    let sink = SinkConfig {
        dir: opts.out_dir.clone(),
        stem: cfg.trial_id.clone(),
        meta: trial_metadata(trial, &identity, &opts.bus_name),
        attachments: vec![
            (
                "trial.toml".into(),
                "application/toml".into(),
                trial.text.clone().into_bytes(),
            ),
            (
                trial.dbc_name.clone(),
                "text/x-dbc".into(),
                trial.dbc.source().as_bytes().to_vec(),
            ),
        ],
        rotate_bytes: (cfg.log.rotate_mb * 1024.0 * 1024.0) as u64,
        rotate_ns: (cfg.log.rotate_s * 1e9) as u64,
        chunk_ns: (cfg.log.chunk_s * 1e9) as u64,
        fail_after_bytes: opts.fail_after_bytes,
        wall_clock: link.log_time_ns(0) != 0,
    };
    let writer = WriterHandle::start(&queue, sink)
        .map_err(|e| format!("output directory {}: {e}", opts.out_dir.display()))?;

    // Real-time settings: a clear warning now (not at the end) when not permitted.
    let mut rt_results = Vec::new();
    if cfg.rt.mlockall {
        rt_results.push(crate::rt::lock_memory());
    }
    if cfg.rt.fifo_priority > 0 {
        rt_results.push(crate::rt::set_fifo(cfg.rt.fifo_priority));
    }
    for w in rt_results.into_iter().filter_map(Result::err) {
        eprintln!("warning: {w}");
        summary.warnings.push(w);
    }

    let mut safety = Safety::new(SafetyConfig {
        period_ns,
        stale_periods: cfg.safety.stale_periods,
        counter_bits: codecs.gyro.counter_bits(),
    });
    let allowed = trial.allowed_tx();
    let mut spool_counter = RollingCounter::new(codecs.spool.counter_bits());
    let yaw_sig = codecs.gyro.yaw_rate_signal().clone();
    let na_raw = -(1i128 << (yaw_sig.size() - 1));
    // The first tick comes one offset after the loop starts (real time: after the files
    // are open), so it has the frames of that interval.
    let start_ns = link.now_ns() + opts.first_deadline_ns;
    let end_ns = opts.duration.map(|d| start_ns + (d * 1e9) as u64);

    let mut deadline = start_ns;
    let mut p = 0.0f64;
    let mut p_hold: Option<f64> = None;
    let mut last_p_d: Option<f64> = None;
    let mut was_enabled = false;
    let mut tick: u64 = 0;
    let mut lat_max = 0u64;
    let mut last_fault = 0u32;

    let send =
        |link: &mut dyn Link, f: &Frame, summary: &mut RecordSummary| -> Result<(), String> {
            if opts.listen_only {
                return Ok(());
            }
            if !allowed.contains(&(f.id(), f.is_extended())) {
                summary.refused_tx += 1;
                return Ok(());
            }
            link.send(f)
                .map_err(|e| format!("sending on the bus: {e}"))?;
            counters.frames_tx.fetch_add(1, Ordering::Relaxed);
            queue.push(
                link.log_time_ns(link.now_ns()),
                Record::Frame {
                    dir: Dir::Tx,
                    frame: *f,
                },
            );
            Ok(())
        };

    loop {
        if stop.load(Ordering::Relaxed) || end_ns.is_some_and(|e| deadline > e) {
            break;
        }
        {
            let queue = &queue;
            let counters = &counters;
            let safety = &mut safety;
            let codecs = &codecs;
            let log_base = link.log_time_ns(0);
            let mut on_frame = |f: Frame, rx: u64| {
                counters.frames_rx.fetch_add(1, Ordering::Relaxed);
                queue.push(
                    log_base + rx,
                    Record::Frame {
                        dir: Dir::Rx,
                        frame: f,
                    },
                );
                if codecs.gyro.matches(&f) {
                    let decoded = codecs.gyro.decode(&f);
                    let na = f.data().len() >= yaw_sig.min_len()
                        && yaw_sig.raw_value(f.data()) == na_raw;
                    safety.on_gyro(rx, decoded, na);
                } else if codecs.operator.matches(&f) {
                    safety.on_operator(codecs.operator.decode(&f));
                }
            };
            link.wait_until(deadline, &mut on_frame)
                .map_err(|e| format!("bus: {e}"))?;
        }
        let now = link.now_ns();
        let log_ns = link.log_time_ns(now);
        let lateness = now.saturating_sub(deadline);
        lat_max = lat_max.max(lateness);
        counters.lateness_last_ns.store(lateness, Ordering::Relaxed);
        counters.lateness_max_ns.store(lat_max, Ordering::Relaxed);
        if lateness >= period_ns {
            counters.deadline_misses.fetch_add(1, Ordering::Relaxed);
        }
        let t = tick as f64 * period;

        let verdict = safety.evaluate(now);
        for cause in safety.take_new() {
            counters.faults.fetch_add(1, Ordering::Relaxed);
            queue.push(log_ns, Record::Fault { t, tick, cause });
        }
        // Position from the integrated gyro, as on the machine.
        let v = safety.yaw_rate();
        if tick > 0 && v.is_finite() {
            p += period * v;
        }
        // While disabled the set-point holds the position where the machine stopped.
        let p_d = if verdict.enabled {
            p_hold = None;
            safety.set_point().unwrap_or(p)
        } else {
            *p_hold.get_or_insert(p)
        };
        if verdict.enabled != was_enabled {
            queue.push(
                log_ns,
                Record::Operator {
                    t,
                    enable: verdict.enabled,
                    p_d,
                    what: if verdict.enabled { "enable" } else { "release" },
                },
            );
            was_enabled = verdict.enabled;
        }
        if last_p_d.map(f64::to_bits) != Some(p_d.to_bits()) {
            queue.push(
                log_ns,
                Record::Setpoint {
                    t,
                    p_d,
                    source: if verdict.enabled { "operator" } else { "hold" },
                },
            );
            last_p_d = Some(p_d);
        }

        let out = ctl.tick(&TickInput { p, v, p_d });
        let allow = verdict.allow && out.fault == 0;
        let u = if allow { out.u } else { 0.0 };
        if !allow {
            ctl.override_sent(0.0);
        }
        if let Ok(f) = codecs.spool.encode(u, allow, spool_counter.next_value()) {
            send(link, &f, &mut summary)?;
        }
        let fault = verdict.fault | out.fault;
        if tick.is_multiple_of(10) || fault != last_fault {
            let st = RecorderStatus {
                state: if allow {
                    2
                } else if fault != 0 {
                    3
                } else {
                    1
                },
                fault: fault_code(fault),
                tick,
                drops: counters.dropped(),
            };
            if tick.is_multiple_of(10) {
                if let Ok(f) = codecs.status.encode(&st) {
                    send(link, &f, &mut summary)?;
                }
            }
            last_fault = fault;
        }
        queue.push(
            log_ns,
            Record::Tick(TickRec {
                tick,
                t,
                p,
                v,
                p_d,
                u,
                u_ctrl: out.u,
                enabled: verdict.enabled,
                overridden: !allow,
                p_hat: out.p_hat,
                v_hat: out.v_hat,
                v_f: out.v_f,
                v_s: out.v_s,
                f_star: out.f_star,
                f_lo: out.f_lo,
                f_hi: out.f_hi,
                f: out.f,
                sigma: out.sigma,
                sigma_hat: out.sigma_hat,
                fault,
                lateness: lateness as f64 * 1e-9,
            }),
        );
        counters.ticks.fetch_add(1, Ordering::Relaxed);
        if tick.is_multiple_of(10) {
            queue.push(
                log_ns,
                Record::Status(StatusRec {
                    t,
                    ticks: tick + 1,
                    frames_rx: counters.frames_rx.load(Ordering::Relaxed),
                    frames_tx: counters.frames_tx.load(Ordering::Relaxed),
                    queue_depth: queue.depth() as u32,
                    dropped: counters.dropped(),
                    deadline_misses: counters.deadline_misses.load(Ordering::Relaxed),
                    lateness_last: lateness as f64 * 1e-9,
                    lateness_max: lat_max as f64 * 1e-9,
                    faults: counters.faults.load(Ordering::Relaxed),
                }),
            );
            on_status(&counters, queue.depth());
        }
        tick += 1;
        deadline += period_ns;
        // More than one period behind: skip to the next deadline instead of bursting.
        if now > deadline + period_ns {
            let behind = (now - deadline) / period_ns;
            deadline += behind * period_ns;
        }
    }
    // Leave the valves closed.
    if let Ok(f) = codecs.spool.encode(0.0, false, spool_counter.next_value()) {
        let _ = send(link, &f, &mut summary);
    }
    summary.writer = writer.finish();
    summary.ticks = counters.ticks.load(Ordering::Relaxed);
    summary.frames_rx = counters.frames_rx.load(Ordering::Relaxed);
    summary.frames_tx = counters.frames_tx.load(Ordering::Relaxed);
    summary.dropped = counters.dropped();
    summary.faults = counters.faults.load(Ordering::Relaxed);
    summary.deadline_misses = counters.deadline_misses.load(Ordering::Relaxed);
    summary.lateness_max = lat_max as f64 * 1e-9;
    Ok(summary)
}

/// The heartbeat's fault code (the DBC's value table) for a set of fault bits.
fn fault_code(bits: u32) -> u8 {
    use controller::faults as f;
    if bits & f::STALE_SENSOR != 0 {
        1
    } else if bits & f::COUNTER_JUMP != 0 {
        2
    } else if bits & f::BAD_CRC != 0 {
        3
    } else if bits & (f::OUT_OF_RANGE | f::NON_FINITE_INPUT) != 0 {
        4
    } else if bits & f::OPERATOR_RELEASE != 0 {
        7
    } else {
        0
    }
}

/// The simulated machine a trial configuration describes (`[model]` and `[sim]`).
pub fn machine_config(trial: &LoadedTrial) -> crate::machine::MachineConfig {
    crate::machine::MachineConfig {
        scenario: trial.config.model.clone(),
        enable_at: trial.config.sim.enable_at,
        injections: trial.injections.clone(),
        ..crate::machine::MachineConfig::default()
    }
}

/// Offset of the recorder's ticks after the simulated machine's gyro frames in virtual
/// time [ns]: the bus and processing latency of a real installation, fixed so that
/// virtual recordings are reproducible.
pub const VIRTUAL_TICK_OFFSET_NS: u64 = 2_000_000;

/// Records a trial against the simulated machine in virtual time (deterministic, as fast
/// as the CPU allows). Returns the summary and the machine at the end.
pub fn record_virtual(
    trial: &LoadedTrial,
    opts: &RecordOptions,
) -> Result<(RecordSummary, SimMachine), String> {
    let machine = SimMachine::new(machine_config(trial), &trial.dbc, &trial.roles)?;
    let mut link = VirtualLink::new(machine);
    let stop = AtomicBool::new(false);
    let opts = RecordOptions {
        first_deadline_ns: VIRTUAL_TICK_OFFSET_NS,
        ..opts.clone()
    };
    let summary = record(
        trial,
        &mut link,
        &opts,
        &stop,
        Arc::new(Counters::default()),
        |_, _| {},
    )?;
    Ok((summary, link.machine))
}
