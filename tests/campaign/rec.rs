//! A recording read back from all its rotated files, and the checks of SPEC §8.1 on it.

use std::path::{Path, PathBuf};

use controller::faults as fb;
use recorder::roles::{OperatorInput, RecorderStatus, SpoolCommand};
use recorder::{excavator_dbc, Frame, RoleCodecs, Roles};
use schema::pb;

pub fn codecs() -> RoleCodecs {
    RoleCodecs::new(&excavator_dbc().unwrap(), &Roles::default()).unwrap()
}

/// Gyro staleness (2 periods) and operator timeout (5 periods) of the example trial [ns].
pub const GYRO_STALE_NS: u64 = 20_000_000;
pub const OP_STALE_NS: u64 = 50_000_000;

/// One recording, its files merged in order.
pub struct Rec {
    pub files: Vec<PathBuf>,
    /// Tick number of the first tick of each file.
    pub file_first_tick: Vec<u64>,
    pub ticks: Vec<(u64, pb::Tick)>,
    pub faults: Vec<(u64, pb::Fault)>,
    pub rx: Vec<(u64, pb::CanFrame)>,
    pub tx: Vec<(u64, pb::CanFrame)>,
    pub events: Vec<(u64, pb::OperatorEvent)>,
    pub codecs: RoleCodecs,
}

/// A decoded received frame.
#[derive(Debug, Clone, Copy)]
pub struct Rx {
    /// Log (receive) time [ns].
    pub log: u64,
    /// The sender's stamp [ns] (the machine's clock, wall time).
    pub stamp: u64,
    pub frame: Frame,
}

fn frame_of(f: &pb::CanFrame) -> Frame {
    Frame::new(f.id, f.extended, &f.data).unwrap()
}

/// Whether a finished MCAP file has its footer and a summary section (it is indexed).
pub fn is_indexed(path: &Path) -> bool {
    let b = std::fs::read(path).unwrap();
    let n = b.len();
    if n < 8 + 29 || &b[n - 8..] != b"\x89MCAP0\r\n" {
        return false;
    }
    let footer = &b[n - 8 - 29..n - 8];
    let summary_start = u64::from_le_bytes(footer[9..17].try_into().unwrap());
    footer[0] == 0x02 && summary_start != 0
}

impl Rec {
    /// Reads every file strictly (each must be finished and indexed).
    pub fn load(files: &[PathBuf]) -> Result<Rec, String> {
        let mut r = Rec {
            files: files.to_vec(),
            file_first_tick: Vec::new(),
            ticks: Vec::new(),
            faults: Vec::new(),
            rx: Vec::new(),
            tx: Vec::new(),
            events: Vec::new(),
            codecs: codecs(),
        };
        if files.is_empty() {
            return Err("no file written".into());
        }
        for f in files {
            if !is_indexed(f) {
                return Err(format!("{}: not finished/indexed", f.display()));
            }
            let log = schema::Log::open(f).map_err(|e| format!("{}: {e}", f.display()))?;
            r.file_first_tick
                .push(log.ticks().first().map_or(u64::MAX, |t| t.1.tick));
            r.ticks.extend(log.ticks().iter().cloned());
            r.faults.extend(log.faults().iter().cloned());
            r.rx.extend(log.can_rx().iter().cloned());
            r.tx.extend(log.can_tx().iter().cloned());
            r.events.extend(log.operator_events().iter().cloned());
        }
        for (i, (_, t)) in r.ticks.iter().enumerate() {
            if t.tick != i as u64 {
                return Err(format!("ticks not continuous: #{i} is tick {}", t.tick));
            }
        }
        for v in [&mut r.rx, &mut r.tx] {
            v.sort_by_key(|(t, _)| *t);
        }
        Ok(r)
    }

    /// Index of the tick whose receive window holds log time `t` (the first tick at or
    /// after it).
    pub fn tick_at(&self, t: u64) -> Option<usize> {
        let i = self.ticks.partition_point(|(lt, _)| *lt < t);
        (i < self.ticks.len()).then_some(i)
    }

    /// Log time of the tick (its `now`, after its window).
    pub fn tick_log(&self, k: usize) -> u64 {
        self.ticks[k].0
    }

    fn rx_of(&self, id: u32) -> Vec<Rx> {
        self.rx
            .iter()
            .filter(|(_, f)| f.id == id && !f.extended)
            .map(|(t, f)| Rx {
                log: *t,
                stamp: f.kernel_timestamp_ns,
                frame: frame_of(f),
            })
            .collect()
    }

    pub fn gyro_rx(&self) -> Vec<Rx> {
        self.rx_of(self.codecs.gyro.message().id())
    }

    pub fn operator_rx(&self) -> Vec<Rx> {
        self.rx_of(self.codecs.operator.message().id())
    }

    /// The operator frames that decode, with their log time.
    pub fn operator_inputs(&self) -> Vec<(u64, OperatorInput)> {
        self.operator_rx()
            .iter()
            .filter_map(|r| {
                self.codecs
                    .operator
                    .decode(&r.frame)
                    .ok()
                    .map(|o| (r.log, o))
            })
            .collect()
    }

    /// TX frames of identifier `id` sent on tick `k` (between its log time and the next
    /// tick's).
    fn tx_in_tick(&self, id: u32, k: usize) -> Vec<Frame> {
        let lo = self.tick_log(k);
        let hi = self.ticks.get(k + 1).map_or(u64::MAX, |t| t.0);
        self.tx
            .iter()
            .filter(|(t, f)| f.id == id && *t >= lo && *t < hi)
            .map(|(_, f)| frame_of(f))
            .collect()
    }

    /// The spool command sent on tick `k`.
    pub fn spool_sent(&self, k: usize) -> Option<SpoolCommand> {
        self.tx_in_tick(0x200, k)
            .first()
            .map(|f| self.codecs.spool.decode(f).unwrap())
    }

    /// The `u = 0` command sent at a bus error found on tick `k`: the recorder sends it at
    /// once, inside the tick's receive window (before the tick's own log time), or on the
    /// tick itself.
    pub fn closed_sent_at_error(&self, k: usize) -> Option<SpoolCommand> {
        let lo = if k == 0 { 0 } else { self.tick_log(k - 1) };
        let hi = self.ticks.get(k + 1).map_or(u64::MAX, |t| t.0);
        self.tx
            .iter()
            .filter(|(t, f)| f.id == 0x200 && *t > lo && *t < hi)
            .map(|(_, f)| self.codecs.spool.decode(&frame_of(f)).unwrap())
            .find(|c| c.u == 0.0 && !c.enable)
    }

    /// The heartbeat sent on tick `k`.
    pub fn heartbeat(&self, k: usize) -> Option<RecorderStatus> {
        self.tx_in_tick(0x7A0, k)
            .first()
            .map(|f| self.codecs.status.decode(f).unwrap())
    }

    /// Tick indices of the operator events named `what`.
    pub fn event_ticks(&self, what: &str) -> Vec<usize> {
        self.events
            .iter()
            .filter(|(_, e)| e.what == what)
            .filter_map(|(t, _)| self.tick_at(*t))
            .collect()
    }

    /// Whether the window of tick `k` holds an engaging edge: two consecutive received
    /// operator frames, both valid, the counter advanced by one, Enable 0 in the first and
    /// 1 in the second with the dead-man held (a bad or counter-jumped frame breaks the
    /// pair).
    pub fn edge_in_tick(&self, k: usize) -> bool {
        let lo = if k == 0 { 0 } else { self.tick_log(k - 1) };
        let hi = self.tick_log(k);
        let ops: Vec<(u64, Option<OperatorInput>)> = self
            .operator_rx()
            .iter()
            .map(|r| (r.log, self.codecs.operator.decode(&r.frame).ok()))
            .collect();
        ops.windows(2).any(|w| match (w[0].1, w[1].1) {
            (Some(a), Some(b)) => {
                w[1].0 > lo
                    && w[1].0 <= hi
                    && !a.enable
                    && b.enable
                    && b.dead_man
                    && b.counter == a.counter.map(|c| (c + 1) & 0x0F)
            }
            _ => false,
        })
    }

    /// SPEC §8.1's invariant over the whole recording: `u ≠ 0` or the enable bit only on
    /// engaged ticks (from an `engage` event to the next disarm/release), in the Tick and in
    /// the sent frame; every engage on a tick whose window holds an Enable 0→1 edge; `u`
    /// finite within [-1, 1]. Returns the violations.
    pub fn invariant_violations(&self) -> Vec<String> {
        let mut bad = Vec::new();
        let mut engaged = vec![false; self.ticks.len()];
        let mut on = false;
        let mut evs = self.events.iter().peekable();
        for (k, (lt, _)) in self.ticks.iter().enumerate() {
            while let Some((et, e)) = evs.peek() {
                if et > lt {
                    break;
                }
                match e.what.as_str() {
                    "engage" => on = true,
                    "disarm" | "release" => on = false,
                    _ => {}
                }
                evs.next();
            }
            engaged[k] = on;
        }
        for (k, (_, t)) in self.ticks.iter().enumerate() {
            if !(t.u.is_finite() && t.u.abs() <= 1.0) {
                bad.push(format!("tick {k}: u = {}", t.u));
            }
            if (t.u != 0.0 || t.enabled) && !engaged[k] {
                bad.push(format!(
                    "tick {k}: u = {} enabled {} while not engaged",
                    t.u, t.enabled
                ));
            }
            if let Some(c) = self.spool_sent(k) {
                if (c.u != 0.0 || c.enable) && !engaged[k] {
                    bad.push(format!("tick {k}: sent {c:?} while not engaged"));
                }
            }
        }
        for k in self.event_ticks("engage") {
            if !self.edge_in_tick(k) {
                bad.push(format!(
                    "tick {k}: engaged without an Enable 0→1 edge in its window"
                ));
            }
        }
        bad
    }

    /// The first latched `/fault` record with `bit` on or after tick `from`.
    pub fn fault_record(&self, bit: u32, from: usize) -> Option<&pb::Fault> {
        self.faults
            .iter()
            .map(|(_, f)| f)
            .find(|f| f.latched && f.code & bit != 0 && f.tick >= from as u64)
    }

    /// The first tick at or after `k` with `u = 0`, enable clear, in the Tick and the sent
    /// frame.
    pub fn first_closed_from(&self, k: usize) -> Option<usize> {
        (k..self.ticks.len()).find(|&i| {
            let t = &self.ticks[i].1;
            t.u == 0.0 && !t.enabled && self.spool_sent(i).is_some_and(|c| c.u == 0.0 && !c.enable)
        })
    }

    /// Distance in ticks from tick `k` to the nearest first tick of a file after the first.
    pub fn ticks_to_rotation(&self, k: usize) -> Option<i64> {
        self.file_first_tick
            .iter()
            .skip(1)
            .map(|&f| k as i64 - f as i64)
            .min_by_key(|d| d.abs())
    }

    /// The first latched /fault record since the last engage at or before tick `k`.
    pub fn first_latched_since_engage(&self, k: usize) -> Option<&pb::Fault> {
        let e = self
            .event_ticks("engage")
            .into_iter()
            .filter(|&e| e <= k)
            .max()
            .unwrap_or(0);
        self.faults
            .iter()
            .map(|(_, f)| f)
            .find(|f| f.latched && f.tick as usize >= e && f.tick as usize <= k)
    }

    /// The recorder's state before tick `k` from the heartbeat of tick k-1.
    pub fn state_before(&self, k: usize) -> &'static str {
        match k
            .checked_sub(1)
            .and_then(|p| self.heartbeat(p))
            .map(|h| h.state)
        {
            Some(0) => "disarmed",
            Some(1) => "armed",
            Some(2) => "engaged",
            Some(3) => "disarmed (latched)",
            Some(_) => "?",
            None => "-",
        }
    }
}

/// What one injected fault must produce.
#[derive(Debug, Clone, Copy)]
pub struct Expect {
    /// Fault bit in Tick.fault and /fault.code.
    pub bit: u32,
    /// Heartbeat FaultCode.
    pub code: u8,
    /// Part of the cause text on /fault.
    pub cause: &'static str,
}

/// The expected fault of each machine injection kind (as raised while engaged).
pub fn expect_for(kind: &str) -> Expect {
    let e = |bit, code, cause| Expect { bit, code, cause };
    match kind {
        "gyro-dropout" | "gyro-freeze" => e(fb::STALE_SENSOR, 1, "stale gyro"),
        "bad-crc" => e(fb::BAD_CRC, 3, "gyro frame: CRC"),
        "nan" => e(fb::NON_FINITE_INPUT, 4, "not available"),
        "counter-jump" => e(fb::COUNTER_JUMP, 2, "gyro counter jump"),
        "operator-release" | "enable-off" => e(fb::OPERATOR_RELEASE, 6, "cleared Enable"),
        "deadman-release" => e(fb::OPERATOR_RELEASE, 7, "released the dead-man"),
        "operator-dropout" => e(fb::OPERATOR_STALE, 12, "stale operator"),
        "operator-crc" => e(fb::OPERATOR_FRAME, 8, "operator frame: CRC"),
        "operator-counter-jump" => e(fb::OPERATOR_FRAME, 8, "operator counter jump"),
        "sensor-status" => e(fb::SENSOR_STATUS, 5, "sensor status"),
        "gyro-range" => e(fb::OUT_OF_RANGE, 4, "out of range"),
        other => panic!("unknown kind {other}"),
    }
}

/// One row of the campaign table.
#[derive(Debug, Clone)]
pub struct Row {
    pub fault: String,
    pub moment: String,
    /// State seen before the fault's tick.
    pub state: String,
    /// Tick of u = 0 relative to the fault's tick (`+0`), or what happened.
    pub u0: String,
    /// Delay from the sender's stamp of the fault (frame, or staleness limit) to that tick.
    pub delay_ms: Option<f64>,
    pub latched: String,
    pub logged: String,
    pub heartbeat: String,
    pub reengage: String,
    pub rotation: String,
    pub problems: Vec<String>,
}

impl Row {
    pub fn new(fault: &str, moment: &str) -> Row {
        Row {
            fault: fault.into(),
            moment: moment.into(),
            state: "-".into(),
            u0: "-".into(),
            delay_ms: None,
            latched: "-".into(),
            logged: "-".into(),
            heartbeat: "-".into(),
            reengage: "-".into(),
            rotation: "-".into(),
            problems: Vec::new(),
        }
    }

    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

/// Checks one fault whose evidence (the faulty frame, or the staleness limit passing) is
/// in the window of tick `k`: on tick `k` u = 0 with the enable bit clear (Tick and sent
/// frame), the fault latched in Tick.fault, on /fault with its cause on tick `k`, the
/// heartbeat of tick `k` disarmed with the fault's code; afterwards u = 0 until an
/// `engage` event, which must be on an edge tick. Fills `row`.
pub fn check_fault(rec: &Rec, k: usize, exp: Expect, stamp: Option<u64>, row: &mut Row) {
    row.state = rec.state_before(k).into();
    let t = &rec.ticks[k].1;
    if let Some(s) = stamp {
        row.delay_ms = Some((rec.tick_log(k) as f64 - s as f64) * 1e-6);
    }
    match rec.first_closed_from(k) {
        Some(z) => {
            row.u0 = format!("+{}", z - k);
            if z != k {
                row.problems.push(format!(
                    "u = 0 only {} ticks after the fault's tick {k}",
                    z - k
                ));
            }
        }
        None => row.problems.push(format!("u never 0 after tick {k}")),
    }
    let latched = t.fault & (exp.bit | fb::LATCHED) == exp.bit | fb::LATCHED;
    row.latched = if latched {
        "yes".into()
    } else {
        row.problems.push(format!(
            "tick {k}: fault {:#x} lacks {:#x}|LATCHED",
            t.fault, exp.bit
        ));
        "NO".into()
    };
    match rec.fault_record(exp.bit, k.saturating_sub(1)) {
        Some(f) if f.tick == k as u64 && f.cause.contains(exp.cause) => {
            row.logged = format!("\"{}\"", f.cause);
        }
        Some(f) => {
            row.logged = format!("tick {} \"{}\"", f.tick, f.cause);
            row.problems.push(format!(
                "/fault on tick {} (fault's tick {k}), cause {:?} (want {:?})",
                f.tick, f.cause, exp.cause
            ));
        }
        None => {
            row.logged = "NO".into();
            row.problems
                .push(format!("no latched /fault with {:#x}", exp.bit));
        }
    }
    // The heartbeat carries the fault latched first since the last engage: this one, or
    // an older one still latched (e.g. a release just before an edge that did not come).
    let (code, older) = match rec.first_latched_since_engage(k) {
        Some(f) if !f.cause.contains(exp.cause) => (code_of_cause(&f.cause), true),
        _ => (exp.code, false),
    };
    match rec.heartbeat(k) {
        Some(h) if h.state == 3 && h.fault == code => {
            row.heartbeat = format!("3/{}{}", h.fault, if older { " (older latch)" } else { "" })
        }
        Some(h) => {
            row.heartbeat = format!("{}/{}", h.state, h.fault);
            row.problems.push(format!(
                "heartbeat on tick {k}: state {} code {} (want 3/{code})",
                h.state, h.fault
            ));
        }
        None => {
            row.heartbeat = "none".into();
            row.problems.push(format!("no heartbeat on tick {k}"));
        }
    }
    check_reengage(rec, k, row);
    if let Some(d) = rec.ticks_to_rotation(k) {
        row.rotation = format!("{d:+}");
    }
}

/// After tick `k`: u = 0 until the next engage, which is on an edge tick.
pub fn check_reengage(rec: &Rec, k: usize, row: &mut Row) {
    let next = rec.event_ticks("engage").into_iter().find(|&e| e > k);
    let end = next.unwrap_or(rec.ticks.len());
    if let Some(i) = (k..end).find(|&i| rec.ticks[i].1.u != 0.0 || rec.ticks[i].1.enabled) {
        row.problems.push(format!(
            "tick {i}: u ≠ 0 after the fault, before any engage"
        ));
    }
    row.reengage = match next {
        Some(e) if rec.edge_in_tick(e) => format!("edge, +{} ticks", e - k),
        Some(e) => {
            row.problems
                .push(format!("engaged on tick {e} without an edge"));
            format!("NO EDGE at tick {e}")
        }
        None => "stays disarmed".into(),
    };
}

/// The heartbeat FaultCode (the DBC's value table) of a /fault cause text: the test's own
/// reading of SPEC §8 / the DBC, written separately from `safety::Cause::heartbeat_code`.
pub fn code_of_cause(cause: &str) -> u8 {
    let table: [(&str, u8); 13] = [
        ("stale gyro", 1),
        ("gyro counter jump", 2),
        ("gyro frame: CRC", 3),
        ("gyro frame: sensor status", 5),
        ("gyro frame", 4),
        ("operator cleared Enable", 6),
        ("operator released the dead-man", 7),
        ("operator frame: set_point", 11),
        ("operator frame", 8),
        ("operator counter jump", 8),
        ("bus", 9),
        ("stale operator", 12),
        ("controller", 13),
    ];
    table
        .iter()
        .find(|(p, _)| cause.starts_with(p))
        .map_or(255, |(_, c)| *c)
}
