//! The recorder daemon's CAN layer: everything between the excavator's bus
//! and the control loop.
//!
//! - [`frame`], [`dbc`], [`integrity`], [`candump`]: re-exported from the `can`
//!   crate (the one frame type, DBC codec, CRC/counters and candump format of
//!   the workspace).
//! - [`bus`]: the [`Bus`] trait, [`BusError`], `scheme://` addresses
//!   ([`BusUrl`]) and the send allow-list [`AllowedIds`].
//! - Backends: [`socketcan_bus`] (Linux SocketCAN), [`socketcand`] (TCP
//!   client *and* a server that behaves as a bus), [`hub`] (in-process bus
//!   for the simulated machine).
//! - The trial machine's DBC is `dbc/excavator.dbc` ([`EXCAVATOR_DBC`]).
//! - [`roles`]: which DBC signals are the gyro, spool command, operator and
//!   heartbeat, configurable from TOML, resolved into allocation-free codecs.
//! - [`machine`]: the simulated machine (the reference plant behind CAN frames).
//! - [`trial`]: the trial configuration; the safety state machine is the `safety` crate
//!   (SPEC §8.1), run by
//!   [`daemon`]: the real-time control loop; [`logging`]: the queue and writer thread;
//!   [`rt`]: clocks, absolute-deadline sleep, SCHED_FIFO, mlockall.

pub mod bus;
pub mod cli;
pub mod daemon;
pub mod hub;
pub mod logging;
pub mod machine;
pub mod roles;
pub mod rt;
#[cfg(target_os = "linux")]
pub mod socketcan_bus;
pub mod socketcand;
mod sys;
pub mod trial;

pub use can::{candump, dbc, frame, integrity};

pub use bus::{AllowedIds, Bus, BusError, BusUrl};
pub use dbc::{CodecError, Dbc, DbcError, MessageDef, SignalDef};
pub use frame::{Frame, FrameError};
pub use hub::{Hub, HubEndpoint};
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
    is_send::<socketcand::SocketcandClient>();
    is_send::<Box<dyn Bus>>();
    #[cfg(target_os = "linux")]
    is_send::<socketcan_bus::SocketCanBus>();
}
