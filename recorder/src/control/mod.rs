//! The recorder's control loop: every period, at an absolute deadline, it takes the frames
//! that came in (gyro, operator), lets the safety layer decide, runs the controller,
//! sends the spool command (or `u = 0`), and pushes every frame, tick, fault, operator
//! event and status sample to the logging queue. It never waits on the disk.
//!
//! The loop talks to the machine through a [`Link`]: a real bus in real time
//! ([`RealLink`]), or the simulated machine in virtual time ([`VirtualLink`],
//! deterministic and as fast as the CPU allows).

mod io;
mod link;
pub mod rt;
mod tx_confirm;

pub use crate::error::RecordError;
pub use link::{arrival, Link, RealLink, Reopen, VirtualLink};

use crate::frame::Frame;
use crate::integrity::RollingCounter;
use crate::log_writer::{
    Counters, Dir, LogQueue, Record, SinkConfig, StatusRec, TickLog, WriterHandle, WriterReport,
};
use crate::roles::{RecorderStatus, RoleCodecs};
use crate::sim_machine::SimMachine;
use crate::trial::LoadedTrial;
use controller::faults;
use controller::{Controller, TickInput};
use io::{Io, REOPEN_BACKOFF_NS};
use safety::{
    BusFaultKind, Command, Config as SafetyConfig, Event, FrameFault, Gap, GyroUse, Position,
    Safety, ShortText,
};
use schema::{keys, RunKind, RunMetadata};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use tx_confirm::{TxConfirm, TX_CONFIRM_TIMEOUT_NS};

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
    /// Ticks on which the controller was in charge (engaged).
    pub engaged_ticks: u64,
    /// Times the bus failed and was dropped (then re-opened with back-off).
    pub bus_outages: u64,
    /// Sent frames the bus never confirmed (on a bus that confirms, [`Link::confirms_tx`]).
    pub frames_tx_unconfirmed: u64,
    /// Received frames the bus lost before they were read ([`Link::rx_dropped`]).
    pub frames_rx_dropped: u64,
    /// Sum of the position error bounds of the gyro gaps [rad].
    pub position_error_bound: f64,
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
    if bus.starts_with("sim") {
        m.set(keys::MACHINE, c.model.machine.metadata_json(c.model.pose));
    }
    m.set("dbc", trial.dbc_name.clone());
    m
}

/// The safety state machine's settings for a trial.
pub fn safety_config(
    trial: &LoadedTrial,
    codecs: &RoleCodecs,
    period_ns: u64,
    listen_only: bool,
) -> SafetyConfig {
    let s = &trial.config.safety;
    SafetyConfig {
        gyro_stale_ns: s.stale_periods.saturating_mul(period_ns),
        operator_timeout_ns: s.operator_timeout_periods.saturating_mul(period_ns),
        gyro_counter_bits: codecs.gyro.counter_bits(),
        operator_counter_bits: codecs.operator.counter_bits(),
        listen_only,
        yaw_rate_range: dbc_range(codecs.gyro.yaw_rate_signal()),
        set_point_range: dbc_range(codecs.operator.set_point_signal()),
    }
}

/// A signal's DBC range (unbounded when the DBC gives none, `[0|0]`).
fn dbc_range(s: &crate::dbc::SignalDef) -> (f64, f64) {
    if s.has_range() {
        (s.min(), s.max())
    } else {
        (f64::NEG_INFINITY, f64::INFINITY)
    }
}

/// Checks, before anything is sent, that the allow-list lets the recorder send its
/// command and its heartbeat (unless listen-only).
pub fn check_allow_list(trial: &LoadedTrial, codecs: &RoleCodecs) -> Result<(), RecordError> {
    let allowed = trial.allowed_tx();
    for (what, m) in [
        ("spool command", codecs.spool.message()),
        ("heartbeat", codecs.status.message()),
    ] {
        if !allowed.contains(&(m.id(), m.is_extended())) {
            return Err(RecordError::AllowList {
                allowed: allowed
                    .iter()
                    .map(|(id, _)| format!("0x{id:X}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                what,
                id: m.id(),
                name: m.name().to_string(),
            });
        }
    }
    Ok(())
}

/// The control loop between ticks: the controller, the safety state machine and the
/// integrated position, what the last frames said, and the loop's own counters. The
/// recording is [`ControlLoop::on_frame`] for each frame that comes in while waiting for a
/// deadline, then [`ControlLoop::tick`] at the deadline (decide, run the controller,
/// send), which ends with [`ControlLoop::log`] (the tick's records to the queue).
struct ControlLoop<'a> {
    ctl: controller::Smc,
    codecs: &'a RoleCodecs,
    queue: &'a LogQueue,
    counters: &'a Counters,
    safety: Safety,
    position: Position,
    yaw_sig: crate::dbc::SignalDef,
    /// The yaw rate's raw "not available" value.
    na_raw: i128,
    io: Io<'a>,
    period: f64,
    period_ns: u64,
    /// The last gyro sample's yaw rate [rad/s] (NaN before the first).
    v: f64,
    /// The set-point held while not engaged: the position when control was given up.
    p_hold: Option<f64>,
    last_p_d: Option<f64>,
    tick: u64,
    lat_max: u64,
    /// Ticks on which the controller was in charge (engaged).
    engaged_ticks: u64,
    /// Gyro gaps found since the last tick (logged with it).
    gaps: [Option<Gap>; 4],
    lost_logged: u64,
    /// The open bus's count of frames it dropped ([`Link::rx_dropped`]), as last seen.
    rx_dropped_seen: u64,
}

/// What a tick computed, for its records.
struct TickDone {
    t: f64,
    log_ns: u64,
    p: f64,
    p_d: f64,
    out: controller::TickOutput,
    cmd: Command,
    lateness: u64,
}

impl ControlLoop<'_> {
    /// A frame that came in at loop time `rx` (`log_base`: the log time of loop time 0):
    /// logged, then handed to the safety layer by its role; an echo of our own frame
    /// confirms a sent one instead.
    fn on_frame(&mut self, f: Frame, rx: u64, log_base: u64) {
        let Self {
            codecs,
            queue,
            counters,
            safety,
            position,
            yaw_sig,
            na_raw,
            io,
            v,
            gaps,
            ..
        } = self;
        let (yaw_sig, na_raw) = (&*yaw_sig, *na_raw);
        io.tx.saw(f.timestamp_ns());
        if f.is_echo() {
            // Our own frame, confirmed: logged as sent, not as received.
            io.tx.on_echo(&f, queue, log_base);
            return;
        }
        counters.frames_rx.fetch_add(1, Ordering::Relaxed);
        queue.push(
            log_base + rx,
            Record::Frame {
                dir: Dir::Rx,
                frame: f,
            },
        );
        if f.is_error() {
            // An error frame is the interface reporting a bus error (bus-off,
            // a failed transmission...): SPEC §8.1, any bus error disarms.
            let mut text = ShortText::new("");
            let _ = write!(text, "error frame, class 0x{:X}", f.id());
            safety.on_bus_error(BusFaultKind::Receive, text.as_str());
        } else if !io.listen_only && (codecs.spool.matches(&f) || codecs.status.matches(&f)) {
            // Another node sends what only the recorder may send (its own come back as
            // echoes, or not at all): a second commander of the same valve.
            let mut text = ShortText::new("");
            let _ = write!(
                text,
                "another node sends 0x{:X}, the recorder's own {}: two commanders on one bus",
                f.id(),
                if codecs.spool.matches(&f) {
                    "spool command"
                } else {
                    "heartbeat"
                }
            );
            safety.on_bus_error(BusFaultKind::Malformed, text.as_str());
        } else if codecs.gyro.matches(&f) {
            let na = f.data().len() >= yaw_sig.min_len() && yaw_sig.raw_value(f.data()) == na_raw;
            let decoded = if na {
                Err(FrameFault::NotAvailable)
            } else {
                codecs.gyro.decode(&f).map(Into::into).map_err(Into::into)
            };
            if let GyroUse::Sample(rate) = safety.on_gyro(rx, decoded) {
                *v = rate;
                if let Some(g) = position.on_sample(rx, rate) {
                    if let Some(slot) = gaps.iter_mut().find(|s| s.is_none()) {
                        *slot = Some(g);
                    }
                }
            }
        } else if codecs.operator.matches(&f) {
            safety.on_operator(
                rx,
                codecs
                    .operator
                    .decode(&f)
                    .map(Into::into)
                    .map_err(Into::into),
            );
        }
    }

    /// The tick at `deadline`: the lateness, a re-open or a lost sent frame, the safety
    /// verdict, the controller's tick and the frames sent, then [`ControlLoop::log`].
    /// Returns the loop time the tick ran at.
    fn tick(&mut self, link: &mut dyn Link, deadline: u64) -> u64 {
        let Self {
            ctl,
            codecs,
            queue,
            counters,
            safety,
            position,
            io,
            period,
            period_ns,
            v,
            p_hold,
            lat_max,
            rx_dropped_seen,
            ..
        } = self;
        let tick = self.tick;
        let t = tick as f64 * *period;
        let now = link.now_ns();
        let log_ns = link.log_time_ns(now);
        let lateness = now.saturating_sub(deadline);
        *lat_max = (*lat_max).max(lateness);
        counters.lateness_last_ns.store(lateness, Ordering::Relaxed);
        counters.lateness_max_ns.store(*lat_max, Ordering::Relaxed);
        if lateness >= *period_ns {
            counters.deadline_misses.fetch_add(1, Ordering::Relaxed);
        }
        if !link.is_open() {
            io.maybe_reopen(link, now, log_ns, t, tick);
        }
        // Frames the kernel dropped because our receive queue was full: a receive failure
        // (gyro or operator frames may be among them), and the echoes of frames sent may
        // be among them too.
        let dropped = link.rx_dropped();
        if dropped > *rx_dropped_seen {
            let n = dropped - *rx_dropped_seen;
            counters.rx_dropped.fetch_add(n, Ordering::Relaxed);
            io.tx.echoes_may_be_lost();
            let mut text = ShortText::new("");
            let _ = write!(
                text,
                "the kernel dropped {n} received frames: the socket's receive queue was full"
            );
            safety.on_bus_error(BusFaultKind::Receive, text.as_str());
            // Also as a note of its own: a flood can fill the tick's fault slots.
            queue.push(
                link.log_time_ns(now),
                Record::Note {
                    t,
                    tick,
                    code: faults::BUS,
                    text,
                },
            );
        }
        *rx_dropped_seen = dropped;
        // A sent frame the bus never confirmed did not reach the valve: a bus error.
        io.tx.expire(now, queue, link.log_time_ns(0));
        if let Some(e) = io.tx.take_lost(now) {
            io.bus_error(link, safety, &e, true);
        }

        // Decide, run the controller, decide again on its output. A loop that was away
        // longer than the operator timeout does not resume control by itself.
        safety.on_tick_late(lateness);
        let verdict = safety.evaluate(now);
        let p = position.p();
        let p_d = match verdict.set_point {
            Some(sp) if verdict.engaged() => sp,
            _ => *p_hold.get_or_insert(p),
        };
        let mut cmd = Command::CLOSED;
        let (out, _) = controller::tick_then_override(ctl, &TickInput { p, v: *v, p_d }, |out| {
            let decided = safety.command(out.u, out.fault);
            let verdict = safety.current();
            // The heartbeat with the state and fault of this very tick, then the command
            // frame (every tick: u = 0 and the enable bit clear unless engaged). A heartbeat
            // that cannot be sent is a bus error: the command is then the closed one.
            let st = RecorderStatus {
                state: verdict.heartbeat_state(),
                fault: verdict.code,
                tick,
                drops: counters.dropped(),
            };
            if let Ok(f) = codecs.status.encode(&st) {
                io.send(link, safety, &f);
            }
            let decided = if safety.state() == safety::State::Engaged {
                decided
            } else {
                Command::CLOSED
            };
            // What the valve got: nothing sent is u = 0 (the predictor's U holds that).
            if io.send_command(link, safety, decided) {
                cmd = decided;
            }
            cmd.u()
        });
        self.log(TickDone {
            t,
            log_ns,
            p,
            p_d,
            out,
            cmd,
            lateness,
        });
        self.tick += 1;
        now
    }

    /// The tick's records: faults and events, notes, the set-point when it changed, the
    /// tick itself and (every 10th) a status sample.
    fn log(&mut self, d: TickDone) {
        let TickDone {
            t,
            log_ns,
            p,
            p_d,
            out,
            cmd,
            lateness,
        } = d;
        let tick = self.tick;
        let Self {
            queue,
            counters,
            safety,
            v,
            p_hold,
            last_p_d,
            lat_max,
            gaps,
            lost_logged,
            engaged_ticks,
            ..
        } = self;
        *engaged_ticks += u64::from(cmd.enable());
        let verdict = safety.current();
        for cause in safety.take_causes() {
            counters.faults.fetch_add(1, Ordering::Relaxed);
            queue.push(log_ns, Record::Fault { t, tick, cause });
        }
        if safety.lost_causes() > *lost_logged {
            let mut text = ShortText::new("");
            let _ = write!(
                text,
                "{} faults or events in one tick were not logged one by one",
                safety.lost_causes() - *lost_logged
            );
            *lost_logged = safety.lost_causes();
            queue.push(
                log_ns,
                Record::Note {
                    t,
                    tick,
                    code: verdict.fault,
                    text,
                },
            );
        }
        for ev in safety.take_events() {
            match ev {
                Event::Engaged => *p_hold = None,
                Event::Disarmed(_) => *p_hold = Some(p),
                _ => {}
            }
            queue.push(
                log_ns,
                Record::Operator {
                    t,
                    // Engaged after this event (not at the end of the tick: several
                    // events can come in one tick).
                    enable: matches!(ev, Event::Engaged),
                    p_d,
                    what: ev.what(),
                },
            );
        }
        for g in gaps.iter_mut().filter_map(Option::take) {
            let mut text = ShortText::new("");
            let _ = write!(
                text,
                "gyro gap of {:.3} s integrated; position error bound {:.4} rad",
                g.seconds(),
                g.error_bound
            );
            queue.push(
                log_ns,
                Record::Note {
                    t,
                    tick,
                    code: faults::STALE_SENSOR,
                    text,
                },
            );
        }
        if last_p_d.map(f64::to_bits) != Some(p_d.to_bits()) {
            queue.push(
                log_ns,
                Record::Setpoint {
                    t,
                    p_d,
                    source: if verdict.engaged() {
                        "operator"
                    } else {
                        "hold"
                    },
                },
            );
            *last_p_d = Some(p_d);
        }

        counters.state.store(
            u64::from(safety.current().heartbeat_state()),
            Ordering::Relaxed,
        );
        counters
            .queue_depth
            .store(queue.depth() as u64, Ordering::Relaxed);

        queue.push(
            log_ns,
            Record::Tick(TickLog {
                tick,
                t,
                input: TickInput { p, v: *v, p_d },
                out,
                u_sent: cmd.u(),
                enabled: cmd.enable(),
                // The safety layer is in charge unless engaged (and clamps even then).
                overridden: !cmd.enable() || cmd.u().to_bits() != out.u.to_bits(),
                fault_extra: verdict.fault,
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
                    lateness_max: *lat_max as f64 * 1e-9,
                    faults: counters.faults.load(Ordering::Relaxed),
                }),
            );
        }
    }
}

/// Runs a recording on `link` until `stop` is set or the duration passes. The loop only
/// publishes [`Counters`]; whoever wants a status line draws it from them on another
/// thread.
pub fn record(
    trial: &LoadedTrial,
    link: &mut dyn Link,
    opts: &RecordOptions,
    stop: &AtomicBool,
    counters: Arc<Counters>,
) -> Result<RecordSummary, RecordError> {
    let cfg = &trial.config;
    let ctl = trial.build_controller()?;
    let identity = ctl.identity().clone();
    let codecs = RoleCodecs::new(&trial.dbc, &trial.roles)?;
    if !opts.listen_only {
        check_allow_list(trial, &codecs)?;
    }
    let period = ctl.period();
    let period_ns = (period * 1e9).round() as u64;
    if !(period.is_finite() && period_ns > 0) {
        return Err(RecordError::Period(period));
    }
    let mut summary = RecordSummary::default();

    let queue = LogQueue::new(cfg.log.queue, counters.clone());
    let sink = SinkConfig {
        dir: opts.out_dir.clone(),
        stem: cfg.trial_id.clone(),
        meta: {
            let mut m = trial_metadata(trial, &identity, &opts.bus_name);
            m.set(
                "tx_confirmation",
                if link.confirms_tx() {
                    "echo: a /can/tx frame is logged when the interface handed it back, \
                     kernel_timestamp_ns = when it went out (0: never confirmed)"
                } else {
                    "none: a /can/tx frame is logged when the bus took it"
                },
            );
            m
        },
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
    let writer = WriterHandle::start(&queue, sink).map_err(|source| RecordError::OutDir {
        path: opts.out_dir.clone(),
        source,
    })?;

    // Real-time settings: a clear warning now (not at the end) when not permitted.
    let mut rt_results = Vec::new();
    if cfg.rt.mlockall {
        rt_results.push(crate::control::rt::lock_memory());
    }
    if cfg.rt.fifo_priority > 0 {
        rt_results.push(crate::control::rt::set_fifo(cfg.rt.fifo_priority));
    }
    for w in rt_results.into_iter().filter_map(Result::err) {
        #[allow(
            clippy::disallowed_macros,
            reason = "set-up, before the first tick: the warning must show now, not at the end"
        )]
        {
            eprintln!("warning: {w}");
        }
        summary.warnings.push(w.to_string());
    }

    let safety_cfg = safety_config(trial, &codecs, period_ns, opts.listen_only);
    let yaw_sig = codecs.gyro.yaw_rate_signal().clone();
    let na_raw = -(1i128 << (yaw_sig.size() - 1));
    let io = Io {
        queue: &queue,
        status: &codecs.status,
        tick: 0,
        spool: &codecs.spool,
        spool_counter: RollingCounter::new(codecs.spool.counter_bits()),
        counters: &counters,
        listen_only: opts.listen_only,
        reopen_at: None,
        backoff: REOPEN_BACKOFF_NS.0,
        down_since: 0,
        outages: 0,
        tx: TxConfirm::default(),
    };
    let mut lp = ControlLoop {
        ctl,
        codecs: &codecs,
        queue: &queue,
        counters: &counters,
        safety: Safety::new(safety_cfg),
        position: Position::new(0.0, safety_cfg.gyro_stale_ns),
        yaw_sig,
        na_raw,
        io,
        period,
        period_ns,
        v: f64::NAN,
        p_hold: None,
        last_p_d: None,
        tick: 0,
        lat_max: 0,
        engaged_ticks: 0,
        gaps: [None; 4],
        lost_logged: 0,
        rx_dropped_seen: 0,
    };
    // The first tick comes one offset after the loop starts (real time: after the files
    // are open), so it has the frames of that interval.
    let start_ns = link.now_ns().saturating_add(opts.first_deadline_ns);
    let end_ns = opts
        .duration
        .map(|d| start_ns.saturating_add((d * 1e9).min(u64::MAX as f64) as u64));
    let mut deadline = start_ns;
    loop {
        if stop.load(Ordering::Relaxed) || end_ns.is_some_and(|e| deadline > e) {
            break;
        }
        lp.io.tick = lp.tick;
        // The frames of this period.
        let log_base = link.log_time_ns(0);
        if let Err(e) = link.wait_until(deadline, &mut |f, rx| lp.on_frame(f, rx, log_base)) {
            lp.io.bus_error(link, &mut lp.safety, &e, false);
            // Sleep out the rest of the period without the bus.
            let _ = link.wait_until(deadline, &mut |_, _| {});
        }
        let now = lp.tick(link, deadline);
        deadline = deadline.saturating_add(period_ns);
        // More than one period behind: skip to the next deadline instead of bursting.
        if now > deadline.saturating_add(period_ns) {
            let behind = (now - deadline) / period_ns;
            deadline = deadline.saturating_add(behind.saturating_mul(period_ns));
        }
    }
    // Leave the valves closed, and say so.
    lp.io.send_command(link, &mut lp.safety, Command::CLOSED);
    let st = RecorderStatus {
        state: 4,
        fault: lp.safety.current().code,
        tick: lp.tick,
        drops: counters.dropped(),
    };
    if let Ok(f) = codecs.status.encode(&st) {
        lp.io.send(link, &mut lp.safety, &f);
    }
    // The echoes of the last frames (what else comes in that moment is taken as ever).
    let log_base = link.log_time_ns(0);
    let until = link.now_ns().saturating_add(TX_CONFIRM_TIMEOUT_NS);
    while !lp.io.tx.pending.is_empty() && link.is_open() && link.now_ns() < until {
        let step = link.now_ns().saturating_add(1_000_000).min(until);
        if link
            .wait_until(step, &mut |f, rx| lp.on_frame(f, rx, log_base))
            .is_err()
        {
            break;
        }
    }
    let ControlLoop {
        mut io,
        tick,
        lat_max,
        position,
        engaged_ticks,
        ..
    } = lp;
    io.tx.flush(&queue, log_base);
    if io.tx.unconfirmed > 0 {
        let mut text = ShortText::new("");
        let _ = write!(
            text,
            "{} sent frames were never confirmed by the interface (logged with no \
             timestamp)",
            io.tx.unconfirmed
        );
        queue.push(
            link.log_time_ns(link.now_ns()),
            Record::Note {
                t: tick as f64 * period,
                tick,
                code: faults::BUS,
                text,
            },
        );
    }
    summary.frames_tx_unconfirmed = io.tx.unconfirmed;
    summary.frames_rx_dropped = counters.rx_dropped.load(Ordering::Relaxed);
    summary.bus_outages = io.outages;
    summary.writer = writer.finish();
    summary.ticks = counters.ticks.load(Ordering::Relaxed);
    summary.frames_rx = counters.frames_rx.load(Ordering::Relaxed);
    summary.frames_tx = counters.frames_tx.load(Ordering::Relaxed);
    summary.dropped = counters.dropped();
    summary.faults = counters.faults.load(Ordering::Relaxed);
    summary.deadline_misses = counters.deadline_misses.load(Ordering::Relaxed);
    summary.lateness_max = lat_max as f64 * 1e-9;
    summary.engaged_ticks = engaged_ticks;
    summary.position_error_bound = position.error_bound();
    Ok(summary)
}

/// The simulated machine a trial configuration describes (`[model]` and `[sim]`).
pub fn machine_config(trial: &LoadedTrial) -> crate::sim_machine::MachineConfig {
    crate::sim_machine::MachineConfig {
        scenario: trial.config.model.clone(),
        enable_at: trial.config.sim.enable_at,
        injections: trial.injections.clone(),
        ..crate::sim_machine::MachineConfig::default()
    }
}

/// Offset of the recorder's ticks after the simulated machine's gyro frames in virtual
/// time [ns]: the bus and processing latency of a real installation, fixed so that
/// virtual recordings are reproducible.
pub const VIRTUAL_TICK_OFFSET_NS: u64 = 2_000_000;

/// Records a trial against the simulated machine in virtual time (deterministic, as fast
/// as the CPU allows) for its duration. Returns the summary and the machine at the end.
pub fn record_virtual(
    trial: &LoadedTrial,
    opts: &RecordOptions,
) -> Result<(RecordSummary, SimMachine), RecordError> {
    record_virtual_until(trial, opts, &AtomicBool::new(false))
}

/// [`record_virtual`] that also ends when `stop` is set (SIGINT/SIGTERM in `--fast`), with
/// a finished file.
pub fn record_virtual_until(
    trial: &LoadedTrial,
    opts: &RecordOptions,
    stop: &AtomicBool,
) -> Result<(RecordSummary, SimMachine), RecordError> {
    let machine = SimMachine::new(machine_config(trial), &trial.dbc, &trial.roles)?;
    let mut link = VirtualLink::new(machine, trial.allowed_tx());
    let opts = RecordOptions {
        first_deadline_ns: VIRTUAL_TICK_OFFSET_NS,
        ..opts.clone()
    };
    let summary = record(trial, &mut link, &opts, stop, Arc::new(Counters::default()))?;
    Ok((summary, link.into_machine()))
}
