//! socketcand: CAN over TCP, in the dialect python-can 4.6 speaks (SPEC §8).
//!
//! - [`proto`]: stream segmentation, parsing and formatting of `< … >` segments.
//! - [`SocketcandClient`]: `socketcand://HOST:PORT/CHANNEL` as a [`crate::Bus`].
//! - [`SocketcandServer`]: a server that is itself a bus (every client's
//!   frames reach every other client and the in-process [`crate::Hub`]).

mod client;
pub mod proto;
mod server;

pub use client::{ClientConfig, SocketcandClient, TX_BUFFER_BYTES};
pub use server::{ServerConfig, ServerStats, ShutdownHandle, SocketcandServer};
