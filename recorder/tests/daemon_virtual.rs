//! The recorder's loop against the simulated machine in virtual time: a whole trial, its
//! scores against `excavlog sim`'s, the safety layer on injected faults, the allow-list,
//! listen-only, and a failing disk.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use recorder::control::{record_virtual, RecordOptions};
use recorder::trial::LoadedTrial;
use runlog::LogRun;

fn opts(dir: &std::path::Path, duration: f64) -> RecordOptions {
    RecordOptions {
        out_dir: dir.to_path_buf(),
        listen_only: false,
        duration: Some(duration),
        bus_name: "sim (virtual)".into(),
        fail_after_bytes: None,
        first_deadline_ns: 0,
    }
}

#[test]
fn virtual_trial_matches_the_simulation() {
    let trial = LoadedTrial::example().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (summary, machine) = record_virtual(&trial, &opts(dir.path(), 12.5)).unwrap();
    assert_eq!(summary.writer.files.len(), 1, "{:?}", summary.writer);
    assert_eq!(summary.dropped, 0);
    let run = LogRun::open(&summary.writer.files[0]).unwrap();
    let scores = run.scores().unwrap();
    let seg = scores
        .iter()
        .find(|s| (s.p_d - std::f64::consts::FRAC_PI_2).abs() < 1e-4)
        .unwrap();
    let sim = plant::simulate(&trial.config.model).unwrap();
    let reference = runlog::score_trace(&sim, 1.5)[0];
    println!(
        "recorded {seg:?}\nsim      {reference:?}\nmachine {:?}",
        machine.state()
    );
    let (a, b) = (seg.sigma_rms.unwrap(), reference.sigma_rms.unwrap());
    assert!((a - b).abs() / b < 0.05, "sigma_rms {a} vs {b}");
    assert!((seg.t_reach.unwrap() - reference.t_reach.unwrap()).abs() <= 0.05);
    assert!((seg.u_tv - reference.u_tv).abs() / reference.u_tv < 0.05);
    assert!(seg.final_error < 0.5f64.to_radians());
}

/// Records the example trial with one injected fault; returns the log.
fn record_with(injection: &str, duration: f64) -> (schema::Log, tempfile::TempDir) {
    let mut trial = LoadedTrial::example().unwrap();
    trial.injections = vec![recorder::sim_machine::Injection::parse(injection).unwrap()];
    let dir = tempfile::tempdir().unwrap();
    let (summary, _) = record_virtual(&trial, &opts(dir.path(), duration)).unwrap();
    let log = schema::Log::open(&summary.writer.files[0]).unwrap();
    (log, dir)
}

#[test]
fn injected_faults_zero_the_command_on_the_same_tick_and_are_logged() {
    use controller::faults as f;
    // (injection, fault bit, tick that must see it, whether the simulated operator's own
    // switching re-engages afterwards). Gyro frames come every 10 ms and are seen 2 ms
    // later by the tick; operator frames every 20 ms. The last column is the heartbeat's
    // fault code.
    let cases = [
        ("bad-crc@3.0", f::BAD_CRC, 300, false, 3),
        ("nan@3.0", f::NON_FINITE_INPUT, 300, false, 4),
        ("counter-jump@3.0", f::COUNTER_JUMP, 300, false, 2),
        ("sensor-status@3.0", f::SENSOR_STATUS, 300, false, 5),
        ("gyro-range@3.0", f::OUT_OF_RANGE, 300, false, 4),
        // Last gyro sample at 2.99 s (tick 299); older than 2 periods at tick 301.
        ("gyro-dropout@3.0:0.1", f::STALE_SENSOR, 301, false, 1),
        ("gyro-freeze@3.0:0.1", f::STALE_SENSOR, 301, false, 1),
        ("operator-crc@3.0", f::OPERATOR_FRAME, 300, false, 8),
        (
            "operator-counter-jump@3.0",
            f::OPERATOR_FRAME,
            300,
            false,
            8,
        ),
        // Last operator frame at 2.98 s; older than 5 periods at tick 303 (3.032 s).
        (
            "operator-dropout@3.0:0.2",
            f::OPERATOR_STALE,
            303,
            false,
            12,
        ),
        // Enable 0 then 1 with the dead-man held: an engaging edge at 3.5 s.
        (
            "operator-release@3.0:0.5",
            f::OPERATOR_RELEASE,
            300,
            true,
            6,
        ),
        ("enable-off@3.0:0.5", f::OPERATOR_RELEASE, 300, true, 6),
        // The dead-man pressed again while Enable stays 1: no edge, stays disarmed.
        (
            "deadman-release@3.0:0.5",
            f::OPERATOR_RELEASE,
            300,
            false,
            7,
        ),
    ];
    for (inj, bit, tick, reengages, code) in cases {
        let (log, _dir) = record_with(inj, 5.0);
        let ticks: Vec<&schema::pb::Tick> = log.ticks().iter().map(|(_, t)| t).collect();
        let at = ticks[tick];
        assert_eq!(at.tick, tick as u64);
        let before = ticks[tick - 1];
        assert!(
            before.u != 0.0 && !before.overridden && before.fault == 0 && before.enabled,
            "{inj}: tick before {before:?}"
        );
        assert_eq!(at.u, 0.0, "{inj}");
        assert!(at.overridden && !at.enabled, "{inj}");
        assert_eq!(
            at.fault & (bit | f::LATCHED),
            bit | f::LATCHED,
            "{inj}: {:#x}",
            at.fault
        );
        // The fault is in the log with its cause, on that tick, latched.
        let fault = log
            .faults()
            .iter()
            .map(|(_, f)| f)
            .find(|f| f.code & bit != 0 && f.latched)
            .unwrap_or_else(|| panic!("{inj}: no fault record"));
        assert_eq!(fault.tick, tick as u64, "{inj}: {fault:?}");
        assert!(!fault.cause.is_empty());
        // The spool command frame on the bus: u = 0 with the enable bit clear from that
        // tick; the heartbeat says disarmed with the fault's code.
        let codecs = recorder::RoleCodecs::new(
            &recorder::excavator_dbc().unwrap(),
            &recorder::Roles::default(),
        )
        .unwrap();
        let t_fault = log.ticks()[tick].0;
        let first_cmd = log
            .can_tx()
            .iter()
            .find(|(t, fr)| *t >= t_fault && fr.id == 0x200)
            .map(|(_, fr)| {
                codecs
                    .spool
                    .decode(&recorder::Frame::new(fr.id, false, &fr.data).unwrap())
                    .unwrap()
            })
            .unwrap();
        assert!(
            first_cmd.u == 0.0 && !first_cmd.enable,
            "{inj}: {first_cmd:?}"
        );
        let hb = log
            .can_tx()
            .iter()
            .find(|(t, fr)| *t >= t_fault && fr.id == 0x7A0)
            .map(|(_, fr)| {
                codecs
                    .status
                    .decode(&recorder::Frame::new(fr.id, false, &fr.data).unwrap())
                    .unwrap()
            })
            .unwrap();
        // On the fault's own tick: disarmed with a latched fault, and the fault's own code
        // (the DBC's FaultCode table).
        assert_eq!((hb.state, hb.fault), (3, code), "{inj}: heartbeat {hb:?}");
        assert_eq!(hb.tick, tick as u64, "{inj}: heartbeat {hb:?}");
        let engages = log
            .operator_events()
            .iter()
            .filter(|(_, e)| e.what == "engage")
            .count();
        if reengages {
            assert!(
                ticks[360..].iter().any(|t| t.u != 0.0),
                "{inj}: never re-engaged"
            );
            assert_eq!(engages, 2, "{inj}");
        } else {
            assert!(
                ticks[tick..].iter().all(|t| t.u == 0.0),
                "{inj}: not latched"
            );
            assert_eq!(engages, 1, "{inj}");
        }
        // Every command ever sent is finite and within [-1, 1].
        assert!(ticks.iter().all(|t| t.u.is_finite() && t.u.abs() <= 1.0));
    }
}

#[test]
fn zero_until_the_operator_enables() {
    let (log, _dir) = record_with("bad-crc@100", 1.0);
    let ticks: Vec<&schema::pb::Tick> = log.ticks().iter().map(|(_, t)| t).collect();
    // The simulated operator enables at 0.5 s: seen at tick 50 (0.502 s).
    assert!(ticks[..50]
        .iter()
        .all(|t| t.u == 0.0 && t.overridden && !t.enabled));
    assert!(ticks[50].enabled && ticks[50].u > 0.0);
}

#[test]
fn sends_only_allowed_ids_and_nothing_when_listen_only() {
    let trial = LoadedTrial::example().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = record_virtual(&trial, &opts(dir.path(), 1.0)).unwrap();
    let log = schema::Log::open(&s.writer.files[0]).unwrap();
    assert!(!log.can_tx().is_empty());
    assert!(log
        .can_tx()
        .iter()
        .all(|(_, f)| f.id == 0x200 || f.id == 0x7A0));
    assert!(!log.can_rx().is_empty());

    // An allow-list without the heartbeat (or the command) is refused before anything
    // runs: the recorder must send both every tick.
    for ids in [vec![0x200], vec![0x7A0], vec![]] {
        let mut t2 = trial.clone();
        t2.config.allowed_tx = Some(ids.clone());
        let dir2 = tempfile::tempdir().unwrap();
        let e = record_virtual(&t2, &opts(dir2.path(), 1.0))
            .unwrap_err()
            .to_string();
        assert!(e.contains("allow-list"), "{ids:?}: {e}");
        assert_eq!(
            std::fs::read_dir(dir2.path()).unwrap().count(),
            0,
            "no file"
        );
    }

    let dir3 = tempfile::tempdir().unwrap();
    let mut o = opts(dir3.path(), 1.0);
    o.listen_only = true;
    let (s3, machine) = record_virtual(&trial, &o).unwrap();
    assert_eq!(s3.frames_tx, 0);
    assert_eq!(machine.command_counts(), (0, 0));
    let log3 = schema::Log::open(&s3.writer.files[0]).unwrap();
    assert!(log3.can_tx().is_empty());
    assert_eq!(log3.ticks().len(), 101);
    // The log says what was sent: nothing, with the listen-only flag; the controller's own
    // output is kept as u_ctrl.
    let ticks = log3.ticks();
    assert!(ticks
        .iter()
        .all(|(_, t)| t.u == 0.0 && !t.enabled && t.fault & controller::faults::LISTEN_ONLY != 0));
}

#[test]
fn a_failing_disk_keeps_the_loop_running_and_counts_drops() {
    let trial = LoadedTrial::example().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut o = opts(dir.path(), 5.0);
    o.fail_after_bytes = Some(60_000);
    let (s, machine) = record_virtual(&trial, &o).unwrap();
    // Every tick ran and the machine was controlled to the end.
    assert_eq!(s.ticks, 501);
    assert!(machine.state().x_c > 0.3, "{:?}", machine.state());
    assert!(s.dropped > 300, "dropped {}", s.dropped);
    assert!(!s.writer.errors.is_empty());
    assert!(
        s.writer.errors[0].contains("injected write error"),
        "{:?}",
        s.writer.errors
    );
    // What was written before the failure is recoverable from the partial file.
    assert!(!s.writer.partial_files.is_empty());
    let out = dir.path().join("recovered.mcap");
    let report = schema::recover(&s.writer.partial_files[0], &out).unwrap();
    assert!(report.messages > 0);
    assert!(!schema::Log::open(&out).unwrap().ticks().is_empty());
}

#[test]
fn virtual_recordings_are_reproducible() {
    let trial = LoadedTrial::example().unwrap();
    let d1 = tempfile::tempdir().unwrap();
    let d2 = tempfile::tempdir().unwrap();
    let (a, _) = record_virtual(&trial, &opts(d1.path(), 2.0)).unwrap();
    let (b, _) = record_virtual(&trial, &opts(d2.path(), 2.0)).unwrap();
    let la = schema::Log::open(&a.writer.files[0]).unwrap();
    let lb = schema::Log::open(&b.writer.files[0]).unwrap();
    assert_eq!(la.ticks(), lb.ticks());
    assert_eq!(la.can_rx(), lb.can_rx());
}

#[test]
fn files_rotate_by_duration_and_stay_continuous() {
    let mut trial = LoadedTrial::example().unwrap();
    trial.config.log.rotate_s = 1.0;
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = record_virtual(&trial, &opts(dir.path(), 3.5)).unwrap();
    assert!(s.writer.files.len() >= 3, "{:?}", s.writer.files);
    let mut next = 0u64;
    for (i, f) in s.writer.files.iter().enumerate() {
        let log = schema::Log::open(f).unwrap();
        assert_eq!(
            log.metadata().get("file_index").map(String::as_str),
            Some(i.to_string().as_str())
        );
        assert!(
            log.attachment("trial.toml").is_some(),
            "every file is self-describing"
        );
        for (_, t) in log.ticks() {
            assert_eq!(t.tick, next, "{}", f.display());
            next += 1;
        }
    }
    assert_eq!(next, s.ticks);
}

#[test]
fn a_gyro_dropout_is_integrated_and_its_error_bound_logged() {
    // 0.5 s without gyro frames while the swing moves fast (SPEC §8.1: each sample is
    // integrated over its own interval; the gap is a fault, logged with gap × max |v|).
    let mut trial = LoadedTrial::example().unwrap();
    trial.injections =
        vec![recorder::sim_machine::Injection::parse("gyro-dropout@1.2:0.5").unwrap()];
    let dir = tempfile::tempdir().unwrap();
    let (s, machine) = record_virtual(&trial, &opts(dir.path(), 4.0)).unwrap();
    let log = schema::Log::open(&s.writer.files[0]).unwrap();
    let note = log
        .faults()
        .iter()
        .map(|(_, f)| f)
        .find(|f| !f.latched && f.cause.starts_with("gyro gap"))
        .expect("the gap is logged");
    let bound: f64 = note
        .cause
        .rsplit("bound ")
        .next()
        .and_then(|x| x.trim_end_matches(" rad").parse().ok())
        .unwrap();
    assert!(note.cause.contains("0.510 s"), "{}", note.cause);
    assert!((bound - s.position_error_bound).abs() < 1e-4);
    // The machine is at rest by the end (disarmed since the dropout): compare positions.
    let p_rec = log.ticks().last().unwrap().1.p;
    let p_true = machine.state().x_c;
    let err = (p_rec - p_true).abs();
    println!("recorder {p_rec:.5} machine {p_true:.5} error {err:.5} bound {bound:.5}");
    assert!(machine.state().w_c.abs() < 1e-2, "{:?}", machine.state());
    assert!(err <= bound, "error {err} beyond the logged bound {bound}");
    // The bound is the SPEC's gap × max |v|, with max |v| the fastest sample so far.
    let v_max = log
        .ticks()
        .iter()
        .map(|(_, t)| t.v.abs())
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    assert!(
        (bound - 0.51 * v_max).abs() < 1e-3,
        "bound {bound}, v_max {v_max}"
    );
}

#[test]
fn a_switch_held_from_power_up_never_engages() {
    // SPEC §8.1: the recorder never engages on the first frames it sees; a switch already
    // held at start (or stuck) must not move the machine. The simulated operator holds
    // Enable and the dead-man from its first frame.
    let mut trial = LoadedTrial::example().unwrap();
    trial.config.sim.enable_at = 0.0;
    let dir = tempfile::tempdir().unwrap();
    let (s, machine) = record_virtual(&trial, &opts(dir.path(), 3.0)).unwrap();
    let log = schema::Log::open(&s.writer.files[0]).unwrap();
    assert!(log.ticks().iter().all(|(_, t)| t.u == 0.0 && !t.enabled));
    assert_eq!(machine.state().x_c, 0.0, "the machine never moved");
    assert!(log
        .operator_events()
        .iter()
        .all(|(_, e)| e.what != "engage"));
}
