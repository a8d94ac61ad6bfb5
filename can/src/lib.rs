//! The CAN layer of excavlog, one implementation of each part, used by the
//! recorder, replay and analysis:
//!
//! - [`frame`]: the [`Frame`] value: typed identifiers (standard/extended),
//!   classic/FD (BRS, ESI), remote with its DLC, error frames, raw DLC, the
//!   interface it came from; inline payload, `Copy`.
//! - [`dbc`]: the DBC codec on `can-dbc`: strict load for the recorder, lenient
//!   with warnings for analysis, UTF-8 or Windows-1252 text; encode and decode of
//!   every signal kind cantools supports, simple and extended multiplexing.
//! - [`integrity`]: CRC-8 (SAE J1850, AUTOSAR) on the `crc` crate and rolling
//!   counters; [`counter`]: the receiver's rolling-counter check.
//! - [`candump`]: `candump -L` files as can-utils and python-can write them.
//! - `record` (feature `schema`): a frame as the log format's frame record.
//!
//! Nothing here panics on outside input: errors are `thiserror` values that name
//! the file, line or frame.

#![warn(missing_docs)]

pub mod candump;
pub mod counter;
pub mod dbc;
pub mod frame;
pub mod integrity;
#[cfg(feature = "schema")]
pub mod record;

pub use dbc::{CodecError, Dbc, DbcError, DbcWarning, LoadMode, MessageDef, SignalDef};
pub use frame::{Frame, FrameError, Iface};

#[allow(dead_code)]
fn _assert_send() {
    fn is_send<T: Send + Sync>() {}
    is_send::<Frame>();
    is_send::<Dbc>();
}
