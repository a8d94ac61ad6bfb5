//! The recorder daemon: everything between the excavator's bus and the log, laid out as
//! the data flows.
//!
//! - [`frame`], [`dbc`], [`integrity`], [`candump`]: re-exported from the `can`
//!   crate (the one frame type, DBC codec, CRC/counters and candump format of
//!   the workspace). The trial machine's DBC is `dbc/excavator.dbc` ([`EXCAVATOR_DBC`]).
//! - [`bus`]: the [`Bus`] trait, [`BusError`], `scheme://` addresses ([`BusUrl`]), the
//!   send allow-list [`AllowedIds`], and the backends: [`bus::socketcan`] (Linux
//!   SocketCAN), [`bus::socketcand`] (TCP client *and* a server that behaves as a bus),
//!   [`bus::hub`] (in-process bus for the simulated machine).
//! - [`roles`]: which DBC signals are the gyro, spool command, operator and
//!   heartbeat, configurable from TOML, resolved into allocation-free codecs.
//! - [`trial`]: the trial configuration.
//! - [`control`]: the real-time control loop (frames in, the safety state machine of the
//!   `safety` crate, SPEC §8.1, the controller, frames out, records to the log), the links
//!   it runs on (real time, virtual time) and [`control::rt`] (clocks, absolute-deadline
//!   sleep, SCHED_FIFO, mlockall).
//! - [`log_writer`]: the bounded queue from the loop and the MCAP writer thread.
//! - [`sim_machine`]: the simulated machine (the reference plant behind CAN frames).
//!
//! The command lines of `record`, `machine`, `recover`, the candump and dbc commands are in
//! the `excavlog` binary (`src/cli/record.rs`).

pub mod bus;
pub mod control;
pub mod error;
pub mod log_writer;
pub mod roles;
pub mod sim_machine;
mod sys;
pub mod trial;

pub use can::{candump, dbc, frame, integrity};

pub use bus::hub::{Hub, HubEndpoint};
pub use bus::{AllowedIds, Bus, BusError, BusUrl};
pub use dbc::{CodecError, Dbc, DbcError, MessageDef, SignalDef};
pub use frame::{Frame, FrameError};
pub use roles::{RoleCodecs, Roles};

/// The trial machine's DBC (`recorder/dbc/excavator.dbc`), built in.
pub const EXCAVATOR_DBC: &str = include_str!("../dbc/excavator.dbc");

/// The built-in [`EXCAVATOR_DBC`], parsed.
pub fn excavator_dbc() -> Result<Dbc, DbcError> {
    Dbc::parse(EXCAVATOR_DBC)
}

#[allow(dead_code)]
fn _assert_send() {
    fn is_send<T: Send>() {}
    is_send::<Frame>();
    is_send::<HubEndpoint>();
    is_send::<bus::socketcand::SocketcandClient>();
    is_send::<Box<dyn Bus>>();
    #[cfg(target_os = "linux")]
    is_send::<bus::socketcan::SocketCanBus>();
}
