//! Where the first implementation disagreed with SPEC §8.1 (or with the DBC it cites), found
//! while writing the reference model: one minimal reproduction each, kept as regression
//! tests now that the implementation follows the SPEC.

use controller::faults;
use safety::{Config, FrameFault, GyroSample, GyroUse, OperatorSample, Safety, State};

const MS: u64 = 1_000_000;

fn gyro(counter: u8, yaw_rate: f64) -> Result<GyroSample, FrameFault> {
    Ok(GyroSample {
        yaw_rate,
        status: 0,
        counter,
    })
}

fn op(counter: u8, enable: bool, set_point: f64) -> Result<OperatorSample, FrameFault> {
    Ok(OperatorSample {
        enable,
        dead_man: true,
        set_point,
        counter: Some(counter),
    })
}

/// Engaged at 12 ms (gyro at 1 and 11 ms, Enable 0 then 1 with the dead-man held).
fn engaged() -> Safety {
    let mut s = Safety::new(Config::for_period(10 * MS));
    s.on_gyro(MS, gyro(0, 0.0));
    s.on_operator(2 * MS, op(0, false, 1.0));
    s.on_gyro(11 * MS, gyro(1, 0.0));
    s.on_operator(12 * MS, op(1, true, 1.0));
    assert_eq!(s.evaluate(15 * MS).state, State::Engaged);
    s
}

/// SPEC §8.1: "on either frame ... a non-finite or out-of-range value" disarms. The DBC
/// range of YawRate is [-4, 4] rad/s; the first `Safety` accepted a decoded 100 rad/s (and
/// 1e300) and stayed engaged, the controller acting on it (the range was left to the frame
/// decoder alone).
#[test]
fn out_of_range_yaw_rate_disarms() {
    let mut s = engaged();
    let used = s.on_gyro(21 * MS, gyro(2, 100.0));
    assert_eq!(used, GyroUse::Refused);
    assert_eq!(s.evaluate(25 * MS).state, State::Disarmed);
}

/// The same for the set-point (DBC range [-20, 20] rad): 1e6 rad was taken as the target.
#[test]
fn out_of_range_set_point_disarms() {
    let mut s = engaged();
    s.on_gyro(21 * MS, gyro(2, 0.0));
    s.on_operator(22 * MS, op(2, true, 1e6));
    let v = s.evaluate(25 * MS);
    assert_eq!(v.state, State::Disarmed, "{v:?}");
}

/// `heartbeat_state` 3 means "disarmed with a latched fault". Listen-only with nothing
/// latched reported 3 (the `LISTEN_ONLY` bit was taken for a fault), so the panel showed
/// "Faulted" for the whole of a listen-only trial.
#[test]
fn listen_only_is_not_a_latched_fault_on_the_heartbeat() {
    let mut cfg = Config::for_period(10 * MS);
    cfg.listen_only = true;
    let mut s = Safety::new(cfg);
    let v = s.evaluate(0);
    assert_eq!(v.fault, faults::LISTEN_ONLY);
    assert_eq!(s.latched(), None);
    assert_eq!(v.heartbeat_state(), 0, "{v:?}");
}

/// `Cause::heartbeat_code` is "the DBC's FaultCode value table": operator staleness (12) and
/// a controller fault (13) must be codes the DBC (recorder/dbc/excavator.dbc,
/// `VAL_ 1952 FaultCode`) defines, or the panel cannot name them.
#[test]
fn heartbeat_codes_are_in_the_dbc() {
    let dbc = include_str!("../../recorder/dbc/excavator.dbc");
    let table = dbc
        .lines()
        .find(|l| l.starts_with("VAL_ 1952 FaultCode"))
        .expect("FaultCode table");
    let defined = |code: u8| table.contains(&format!(" {code} \""));
    // Operator frames stop: OperatorStale.
    let mut s = engaged();
    s.on_gyro(21 * MS, gyro(2, 0.0));
    s.on_gyro(31 * MS, gyro(3, 0.0));
    s.on_gyro(41 * MS, gyro(4, 0.0));
    s.on_gyro(51 * MS, gyro(5, 0.0));
    s.on_gyro(61 * MS, gyro(6, 0.0));
    let v = s.evaluate(63 * MS);
    assert!(defined(v.code), "operator stale: code {} ({v:?})", v.code);
    // The controller's output is NaN.
    let mut s = engaged();
    s.command(f64::NAN, 0);
    let v = s.current();
    assert!(defined(v.code), "controller: code {} ({v:?})", v.code);
}
