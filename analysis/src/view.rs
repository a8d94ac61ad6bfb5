//! `excavlog view`: logs as one Rerun recording, saved to `.rrd` or streamed to a viewer.
//!
//! Each log goes under its own entity path, `/<label>/…` (the file's stem, [`crate::load::LoadedRun::label`]), so a trial and its
//! counterfactuals sit side by side in one recording:
//!
//! | entity | what |
//! |---|---|
//! | `run` | the log's file, dataset run id and SHA-256 (text) |
//! | `angle/p`, `angle/p_d` | measured angle and set-point [rad] |
//! | `velocity/v` | measured velocity [rad/s] |
//! | `input/u`, `input/u_ctrl` | command sent and controller output |
//! | `sigma/sigma`, `sigma/sigma_hat` | switching function, measured and predicted [rad] |
//! | `force/f`, `force/f_lo`, `force/f_hi` | commanded force and its bounds [N m] |
//! | `predictor/p_hat`, `predictor/p_realised`, `predictor/error` | `p_hat[k]` against `p[k+n]`, the position one horizon later, and their difference [rad] |
//! | `recorder/lateness`, `recorder/dropped`, `recorder/deadline_misses`, `recorder/queue_depth` | recorder health (recorder logs) |
//! | `can/<rx,tx>_<ID>` | frame rate per CAN identifier [Hz], over a 1 s window every 0.1 s |
//! | `phase/trajectory`, `phase/switching_line`, `phase/axes`, `phase/state` | phase plane `(p - p_d, v)`, the line `sigma = 0`, and the state at the current time |
//! | `faults` | faults as text log entries |
//!
//! Timelines: `tick` (sequence), `time` (the run's clock, seconds from the start of the
//! run, so a trial and its replays line up) and `log_time` (the MCAP log time: a timestamp
//! when every log's times are wall-clock, otherwise the duration since each log's first
//! message).
//!
//! The Rerun Viewer's 2D view draws `y` downward: in `phase/…` the velocity axis points
//! down (the `phase/axes` labels say so).
//!
//! A blueprint lays out one view per quantity with every run overlaid, and the phase plane.
//! Only the Rerun SDK is linked (no viewer, no analytics): `--spawn` starts the `rerun`
//! executable found on `PATH` (e.g. from `pip install rerun-sdk==0.36.3`).

use crate::error::{AnalysisError, Result};
use crate::load::LoadedRun;
use crate::tables::{all_frames, fault_names, RunClock};
use re_sdk::blueprint::{
    Blueprint, ContainerLike, Horizontal, Spatial2DView, TextLogView, TimeSeriesView, Vertical,
};
use re_sdk::log::TimeColumn;
use re_sdk::{EntityPath, EntityPathPart, RecordingStream, RecordingStreamBuilder};
use re_sdk_types::archetypes::{
    LineStrips2D, Points2D, Scalars, SeriesLines, TextDocument, TextLog,
};
use re_sdk_types::components::{Color, TextLogLevel};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Where the recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sink {
    /// An `.rrd` file (written through a temporary file renamed on success).
    Save(PathBuf),
    /// A viewer started from the `rerun` executable on `PATH`.
    Spawn,
}

/// The application id of every excavlog recording.
pub const APPLICATION_ID: &str = "excavlog";

fn rerr(what: &str, e: impl std::fmt::Display) -> AnalysisError {
    AnalysisError::Rerun {
        what: what.to_string(),
        why: e.to_string(),
    }
}

/// Colours for runs, then for series within a view.
const PALETTE: [(u8, u8, u8); 8] = [
    (31, 119, 180),
    (214, 39, 40),
    (44, 160, 44),
    (255, 127, 14),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (23, 190, 207),
];

fn color(i: usize) -> Color {
    let (r, g, b) = PALETTE[i % PALETTE.len()];
    Color::from_rgb(r, g, b)
}

/// A lighter shade of a run's colour, for its secondary series.
fn light(i: usize) -> Color {
    let (r, g, b) = PALETTE[i % PALETTE.len()];
    let l = |c: u8| (u16::from(c) + (255 - u16::from(c)) / 2) as u8;
    Color::from_rgb(l(r), l(g), l(b))
}

fn path(run: &str, parts: &[&str]) -> EntityPath {
    let mut v = vec![EntityPathPart::new(run)];
    v.extend(parts.iter().map(|p| EntityPathPart::new(*p)));
    EntityPath::new(v)
}

/// Whether log times look like wall-clock time (after 1971) rather than time since start.
fn wall_clock(ns: u64) -> bool {
    ns > 365 * 24 * 3600 * 1_000_000_000
}

/// How MCAP log times map onto the `log_time` timeline: wall-clock timestamps as they
/// are, or (when some log of the recording is not wall-clock) nanoseconds since the
/// log's first message, so that every run's `log_time` is a duration of the same kind.
#[derive(Debug, Clone, Copy)]
pub struct LogClock {
    /// Timestamps since the Unix epoch (else durations since `origin`).
    pub wall: bool,
    /// First log time of the log [ns].
    pub origin: u64,
}

impl LogClock {
    /// The timeline value of a log time.
    pub fn ns(&self, lt: u64) -> i64 {
        let x = if self.wall {
            lt
        } else {
            lt.saturating_sub(self.origin)
        };
        i64::try_from(x).unwrap_or(i64::MAX)
    }
}

/// The first log time of a log (ticks, frames, status), 0 when it has none.
fn log_origin(log: &schema::Log) -> u64 {
    [
        log.ticks().first().map(|(lt, _)| *lt),
        log.can_rx().first().map(|(lt, _)| *lt),
        log.can_tx().first().map(|(lt, _)| *lt),
        log.recorder_statuses().first().map(|(lt, _)| *lt),
        log.faults().first().map(|(lt, _)| *lt),
    ]
    .into_iter()
    .flatten()
    .min()
    .unwrap_or(0)
}

/// The three time columns of a set of samples.
struct Times {
    tick: Vec<i64>,
    time: Vec<f64>,
    log_time: Vec<i64>,
    wall: bool,
}

impl Times {
    fn columns(&self) -> Vec<TimeColumn> {
        let lt = if self.wall {
            TimeColumn::new_timestamp_nanos_since_epoch("log_time", self.log_time.iter().copied())
        } else {
            TimeColumn::new_duration_nanos("log_time", self.log_time.iter().copied())
        };
        vec![
            TimeColumn::new_sequence("tick", self.tick.iter().copied()),
            TimeColumn::new_duration_secs("time", self.time.iter().copied()),
            lt,
        ]
    }
}

/// Writes a scalar series with its style.
fn series(
    rec: &RecordingStream,
    times: &Times,
    entity: EntityPath,
    name: &str,
    color: Color,
    values: Vec<f64>,
) -> Result<()> {
    rec.log_static(
        entity.clone(),
        &SeriesLines::new()
            .with_names([name])
            .with_colors([color])
            .with_widths([1.5f32]),
    )
    .map_err(|e| rerr("logging a series style", e))?;
    let cols = Scalars::new(values)
        .columns_of_unit_batches()
        .map_err(|e| rerr("serialising scalars", e))?;
    rec.send_columns(entity, times.columns(), cols)
        .map_err(|e| rerr("sending a series", e))
}

/// Tick index of a log time: the last tick logged at or before it (0 before the first).
fn tick_at(tick_times: &[u64], ticks: &[i64], lt: u64) -> i64 {
    let i = tick_times.partition_point(|&x| x <= lt);
    if i == 0 {
        ticks.first().copied().unwrap_or(0)
    } else {
        ticks[i - 1]
    }
}

/// Logs one run under `/<label>`; `idx` picks its colours.
pub fn log_run(rec: &RecordingStream, run: &LoadedRun, idx: usize, wall: bool) -> Result<()> {
    let lc = LogClock {
        wall,
        origin: log_origin(&run.log),
    };
    let id = run.label.as_str();
    let log = &run.log;
    // Which log this is, as the dataset names it (the label is only this call's name).
    rec.log_static(
        path(id, &["run"]),
        &TextDocument::new(format!(
            "file: {}\nrun_id: {}\nsha256: {}",
            run.file(),
            run.run_id,
            run.content_sha256
        )),
    )
    .map_err(|e| rerr("logging the run's identity", e))?;
    let ticks = log.ticks();
    let tick_times: Vec<u64> = ticks.iter().map(|(lt, _)| *lt).collect();
    let tick_idx: Vec<i64> = ticks
        .iter()
        .map(|(_, m)| i64::try_from(m.tick).unwrap_or(i64::MAX))
        .collect();
    let clock = RunClock::of(log);
    let tt = Times {
        tick: tick_idx.clone(),
        time: ticks.iter().map(|(_, m)| m.t).collect(),
        log_time: tick_times.iter().map(|x| lc.ns(*x)).collect(),
        wall,
    };
    let (c, l) = (color(idx), light(idx));
    let col = |f: fn(&schema::pb::Tick) -> f64| ticks.iter().map(|(_, m)| f(m)).collect::<Vec<_>>();
    if !ticks.is_empty() {
        let label = |s: &str| format!("{s} ({id})");
        series(
            rec,
            &tt,
            path(id, &["angle", "p"]),
            &label("p"),
            c,
            col(|m| m.p),
        )?;
        series(
            rec,
            &tt,
            path(id, &["angle", "p_d"]),
            &label("p_d"),
            l,
            col(|m| m.p_d),
        )?;
        series(
            rec,
            &tt,
            path(id, &["velocity", "v"]),
            &label("v"),
            c,
            col(|m| m.v),
        )?;
        series(
            rec,
            &tt,
            path(id, &["input", "u"]),
            &label("u"),
            c,
            col(|m| m.u),
        )?;
        series(
            rec,
            &tt,
            path(id, &["input", "u_ctrl"]),
            &label("u_ctrl"),
            l,
            col(|m| m.u_ctrl),
        )?;
        series(
            rec,
            &tt,
            path(id, &["sigma", "sigma"]),
            &label("sigma"),
            c,
            col(|m| m.sigma),
        )?;
        series(
            rec,
            &tt,
            path(id, &["sigma", "sigma_hat"]),
            &label("sigma_hat"),
            l,
            col(|m| m.sigma_hat),
        )?;
        series(
            rec,
            &tt,
            path(id, &["force", "f"]),
            &label("f"),
            c,
            col(|m| m.f),
        )?;
        series(
            rec,
            &tt,
            path(id, &["force", "f_lo"]),
            &label("f_lo"),
            l,
            col(|m| m.f_lo),
        )?;
        series(
            rec,
            &tt,
            path(id, &["force", "f_hi"]),
            &label("f_hi"),
            l,
            col(|m| m.f_hi),
        )?;
        series(
            rec,
            &tt,
            path(id, &["recorder", "lateness"]),
            &label("tick lateness [s]"),
            c,
            col(|m| m.lateness),
        )?;
    }
    if let Some(r) = &run.run {
        // p_hat[k] against p[k+n], both at tick k, where k + n is in the run.
        let n = r.horizon;
        let k_max = r.p.len().saturating_sub(n);
        if k_max > 0 {
            let sub = Times {
                tick: tt.tick[..k_max].to_vec(),
                time: tt.time[..k_max].to_vec(),
                log_time: tt.log_time[..k_max].to_vec(),
                wall,
            };
            let label = |s: &str| format!("{s} ({id})");
            series(
                rec,
                &sub,
                path(id, &["predictor", "p_hat"]),
                &label("p_hat[k]"),
                c,
                r.p_hat[..k_max].to_vec(),
            )?;
            series(
                rec,
                &sub,
                path(id, &["predictor", "p_realised"]),
                &label("p[k+n]"),
                l,
                r.p[n..].to_vec(),
            )?;
            let err: Vec<f64> = (0..k_max).map(|k| r.p_hat[k] - r.p[k + n]).collect();
            series(
                rec,
                &sub,
                path(id, &["predictor", "error"]),
                &label("p_hat[k]-p[k+n]"),
                color(idx + 3),
                err,
            )?;
        }
        log_phase(rec, &tt, id, r, c)?;
    }
    // Recorder health.
    let st = log.recorder_statuses();
    if !st.is_empty() {
        let stt = Times {
            tick: st
                .iter()
                .map(|(lt, _)| tick_at(&tick_times, &tick_idx, *lt))
                .collect(),
            time: st.iter().map(|(lt, _)| clock.t(*lt)).collect(),
            log_time: st.iter().map(|(lt, _)| lc.ns(*lt)).collect(),
            wall,
        };
        let label = |s: &str| format!("{s} ({id})");
        let g = |f: fn(&schema::pb::RecorderStatus) -> f64| {
            st.iter().map(|(_, m)| f(m)).collect::<Vec<_>>()
        };
        series(
            rec,
            &stt,
            path(id, &["recorder", "lateness_max"]),
            &label("lateness_max [s]"),
            l,
            g(|m| m.lateness_max),
        )?;
        series(
            rec,
            &stt,
            path(id, &["recorder", "dropped"]),
            &label("dropped"),
            color(idx + 1),
            g(|m| m.dropped as f64),
        )?;
        series(
            rec,
            &stt,
            path(id, &["recorder", "deadline_misses"]),
            &label("deadline misses"),
            color(idx + 2),
            g(|m| m.deadline_misses as f64),
        )?;
        series(
            rec,
            &stt,
            path(id, &["recorder", "queue_depth"]),
            &label("queue depth"),
            color(idx + 4),
            g(|m| f64::from(m.queue_depth)),
        )?;
    }
    log_can_rates(rec, run, idx, &tick_times, &tick_idx, lc)?;
    // Faults.
    for (lt, f) in log.faults() {
        let lt_i = lc.ns(*lt);
        rec.set_time_sequence("tick", i64::try_from(f.tick).unwrap_or(i64::MAX));
        rec.set_duration_secs("time", clock.t(*lt));
        if wall {
            rec.set_timestamp_nanos_since_epoch("log_time", lt_i);
        } else {
            rec.set_time(
                "log_time",
                std::time::Duration::from_nanos(lt_i.max(0) as u64),
            );
        }
        let text = if f.code == 0 {
            format!("fault cleared: {}", f.cause)
        } else {
            format!("{}: {}", fault_names(f.code), f.cause)
        };
        let level = if f.code == 0 {
            TextLogLevel::INFO
        } else {
            TextLogLevel::ERROR
        };
        rec.log(path(id, &["faults"]), &TextLog::new(text).with_level(level))
            .map_err(|e| rerr("logging a fault", e))?;
    }
    rec.reset_time();
    Ok(())
}

/// The phase plane of a run: trajectory, switching line, axes and the moving state.
fn log_phase(
    rec: &RecordingStream,
    tt: &Times,
    id: &str,
    r: &runlog::LogRun,
    c: Color,
) -> Result<()> {
    let pts: Vec<[f32; 2]> = r
        .ticks
        .iter()
        .map(|m| [(m.p - m.p_d) as f32, m.v as f32])
        .collect();
    if pts.is_empty() {
        return Ok(());
    }
    let (mut x0, mut x1) = (0.0f32, 0.0f32);
    let (mut y0, mut y1) = (0.0f32, 0.0f32);
    for p in &pts {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    let pad_x = 0.1 * (x1 - x0).max(1e-3);
    let pad_y = 0.1 * (y1 - y0).max(1e-3);
    let (x0, x1) = (x0 - pad_x, x1 + pad_x);
    let h = r.h as f32;
    rec.log_static(
        path(id, &["phase", "trajectory"]),
        &LineStrips2D::new(
            // One strip per set-point segment: a set-point change is a jump, not a motion.
            scores::segments(&r.p_d)
                .into_iter()
                .map(|(a, b)| pts[a..=b.min(pts.len() - 1)].to_vec()),
        )
        .with_colors([c])
        .with_radii([0.002f32])
        .with_labels([format!("{id}: (p - p_d, v)")]),
    )
    .map_err(|e| rerr("logging the phase trajectory", e))?;
    if h > 0.0 {
        rec.log_static(
            path(id, &["phase", "switching_line"]),
            &LineStrips2D::new([[[x0, -x0 / h], [x1, -x1 / h]]])
                .with_colors([Color::from_rgb(120, 120, 120)])
                .with_radii([0.0015f32])
                .with_labels(["sigma = 0"]),
        )
        .map_err(|e| rerr("logging the switching line", e))?;
    }
    rec.log_static(
        path(id, &["phase", "axes"]),
        &LineStrips2D::new([
            vec![[x0, 0.0], [x1, 0.0]],
            vec![[0.0, y0 - pad_y], [0.0, y1 + pad_y]],
        ])
        .with_colors([Color::from_rgb(190, 190, 190)])
        .with_radii([0.001f32])
        .with_labels(["p - p_d [rad] →", "v [rad/s] (↓ positive)"]),
    )
    .map_err(|e| rerr("logging the phase axes", e))?;
    let cols = Points2D::new(pts)
        .columns_of_unit_batches()
        .map_err(|e| rerr("serialising the phase state", e))?;
    rec.send_columns(path(id, &["phase", "state"]), tt.columns(), cols)
        .map_err(|e| rerr("sending the phase state", e))?;
    Ok(())
}

/// Frame rate per CAN identifier and direction, over a trailing 1 s window every 0.1 s.
fn log_can_rates(
    rec: &RecordingStream,
    run: &LoadedRun,
    idx: usize,
    tick_times: &[u64],
    tick_idx: &[i64],
    lc: LogClock,
) -> Result<()> {
    const STEP: u64 = 100_000_000;
    const WINDOW: u64 = 1_000_000_000;
    let frames = all_frames(&run.log);
    let (Some(first), Some(last)) = (frames.first(), frames.last()) else {
        return Ok(());
    };
    let (t0, t1) = (first.1, last.1);
    let clock = RunClock::of(&run.log);
    let mut by_id: BTreeMap<(&str, u32, bool), Vec<u64>> = BTreeMap::new();
    for (dir, lt, f) in &frames {
        by_id.entry((dir, f.id, f.extended)).or_default().push(*lt);
    }
    let samples: Vec<u64> = (0..)
        .map(|i| t0 + WINDOW.min(t1 - t0) + i * STEP)
        .take_while(|&t| t <= t1.max(t0 + WINDOW.min(t1 - t0)))
        .collect();
    let times = Times {
        tick: samples
            .iter()
            .map(|&t| tick_at(tick_times, tick_idx, t))
            .collect(),
        time: samples.iter().map(|&t| clock.t(t)).collect(),
        log_time: samples.iter().map(|&t| lc.ns(t)).collect(),
        wall: lc.wall,
    };
    for (j, ((dir, id, ext), lts)) in by_id.iter().enumerate() {
        let window = WINDOW.min(t1 - t0).max(STEP) as f64 * 1e-9;
        let rates: Vec<f64> = samples
            .iter()
            .map(|&t| {
                let hi = lts.partition_point(|&x| x <= t);
                let lo = lts.partition_point(|&x| x + WINDOW <= t);
                (hi - lo) as f64 / window
            })
            .collect();
        let name = if *ext {
            format!("{dir}_{id:08X}")
        } else {
            format!("{dir}_{id:03X}")
        };
        series(
            rec,
            &times,
            path(&run.label, &["can", &name]),
            &format!("{name} [Hz] ({})", run.label),
            color(idx + j),
            rates,
        )?;
    }
    Ok(())
}

/// The blueprint: one view per quantity with every run overlaid, the phase plane, recorder
/// health and CAN rates, and the fault log.
pub fn blueprint(runs: &[LoadedRun]) -> Blueprint {
    let q = |sub: &str| -> Vec<String> {
        runs.iter()
            .map(|r| format!("+ /{}/{sub}/**", r.label))
            .collect()
    };
    let ts = |name: &str, subs: &[&str]| -> ContainerLike {
        let contents: Vec<String> = subs.iter().flat_map(|s| q(s)).collect();
        TimeSeriesView::new(name).with_contents(contents).into()
    };
    let phase: ContainerLike = Spatial2DView::new("phase plane (p - p_d, v), sigma = 0")
        .with_contents(q("phase"))
        .into();
    let faults: ContainerLike = TextLogView::new("faults")
        .with_contents(runs.iter().map(|r| format!("+ /{}/faults", r.label)))
        .into();
    Blueprint::new(Vertical::new([
        Horizontal::new([
            ts("angle p, p_d [rad]", &["angle"]),
            ts("velocity v [rad/s]", &["velocity"]),
        ])
        .into(),
        Horizontal::new([ts("input u", &["input"]), ts("sigma [rad]", &["sigma"])]).into(),
        Horizontal::new([
            ts("force f, f_lo, f_hi [N m]", &["force"]),
            ts("predictor: p_hat[k] vs p[k+n] [rad]", &["predictor"]),
        ])
        .into(),
        Horizontal::new([
            phase,
            ts("recorder and CAN rates", &["recorder", "can"]),
            faults,
        ])
        .into(),
    ]))
    .with_auto_views(false)
}

/// Logs every run into one recording and sends it to `sink`.
pub fn view(runs: &[LoadedRun], sink: &Sink) -> Result<()> {
    let wall = runs.iter().all(|r| {
        r.log
            .ticks()
            .first()
            .map(|(lt, _)| *lt)
            .or_else(|| all_frames(&r.log).first().map(|(_, lt, _)| *lt))
            .is_some_and(wall_clock)
    }) && !runs.is_empty();
    let builder = RecordingStreamBuilder::new(APPLICATION_ID)
        .default_enabled(true)
        .with_blueprint(blueprint(runs));
    match sink {
        Sink::Save(out) => {
            let dir = out
                .parent()
                .filter(|d| !d.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            std::fs::create_dir_all(dir)
                .map_err(|e| AnalysisError::io(dir, "creating the output directory", e))?;
            let name = out
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "recording.rrd".into());
            let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
            let result = (|| {
                let rec = builder
                    .save(&tmp)
                    .map_err(|e| rerr(&format!("creating {}", tmp.display()), e))?;
                log_all(&rec, runs, wall)?;
                rec.flush_blocking()
                    .map_err(|e| rerr(&format!("writing {}", out.display()), e))?;
                drop(rec);
                std::fs::rename(&tmp, out).map_err(|e| {
                    AnalysisError::io(out, "renaming the finished recording into place", e)
                })
            })();
            if result.is_err() {
                let _ = std::fs::remove_file(&tmp);
            }
            result
        }
        Sink::Spawn => {
            let rec = builder.spawn().map_err(|e| {
                rerr(
                    "spawning the viewer (is `rerun` on PATH? `pip install rerun-sdk==0.36.3`, or use --save)",
                    e,
                )
            })?;
            log_all(&rec, runs, wall)?;
            rec.flush_blocking()
                .map_err(|e| rerr("sending the recording to the viewer", e))
        }
    }
}

fn log_all(rec: &RecordingStream, runs: &[LoadedRun], wall: bool) -> Result<()> {
    // Our `log_time` is the log's own time; the SDK's default one (the wall clock of this
    // process, a timestamp) would clash with it, and `log_tick` means nothing here.
    rec.set_log_time_enabled(false);
    rec.set_log_tick_enabled(false);
    let names: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
    rec.send_recording_name(names.join(" + "))
        .map_err(|e| rerr("naming the recording", e))?;
    for (i, r) in runs.iter().enumerate() {
        log_run(rec, r, i, wall)?;
    }
    Ok(())
}
