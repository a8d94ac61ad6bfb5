//! The CAN frame type every bus backend, codec, candump file and log shares.
//!
//! A [`Frame`] is a plain `Copy` value: the payload (up to 64 bytes, CAN FD) is
//! stored inline, so building, queueing and sending a frame never allocates. This
//! matters because frames are built on the real-time thread every tick.
//!
//! A frame is one of four kinds, told apart by its flags:
//! - a classic data frame (0..=8 bytes),
//! - a CAN FD data frame (0..=8, 12, 16, 20, 24, 32, 48 or 64 bytes; with the
//!   bit-rate-switch `brs` and error-state-indicator `esi` flags),
//! - a classic remote (RTR) frame, which carries a DLC but no data,
//! - an error frame as SocketCAN reports it: the identifier holds the error
//!   class bits (`CAN_ERR_*`, 29 bits) and the 8 data bytes the details.
//!
//! A frame also carries what can-utils and python-can keep about it: a remote
//! frame's DLC, the raw DLC 9..=15 of a classic 8-byte frame (`len8_dlc`, can-utils'
//! `123#1122334455667788_E`), and the interface ([`Iface`]) it came from.
//!
//! Constructors validate identifier range and payload length and return a
//! [`FrameError`] instead of panicking; [`Frame::from_id`] takes the typed
//! identifiers of `embedded-can` ([`StandardId`], [`ExtendedId`]) so an
//! out-of-range identifier cannot even be built.

use std::fmt;

pub use embedded_can::{ExtendedId, Id, StandardId};

/// Largest payload of a classic CAN frame.
pub const CAN_MAX_LEN: usize = 8;
/// Largest payload of a CAN FD frame.
pub const CANFD_MAX_LEN: usize = 64;
/// Largest 11-bit (standard) identifier.
pub const STANDARD_ID_MAX: u32 = 0x7FF;
/// Largest 29-bit (extended) identifier.
pub const EXTENDED_ID_MAX: u32 = 0x1FFF_FFFF;
/// Payload lengths a CAN FD frame may have above 8 bytes.
pub const FD_LENGTHS: [usize; 7] = [12, 16, 20, 24, 32, 48, 64];

const F_EXTENDED: u8 = 1 << 0;
const F_FD: u8 = 1 << 1;
const F_BRS: u8 = 1 << 2;
const F_ESI: u8 = 1 << 3;
const F_RTR: u8 = 1 << 4;
const F_ERROR: u8 = 1 << 5;

/// Why a [`Frame`] could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The identifier does not fit in 11 bits (standard) or 29 bits (extended).
    #[error("CAN identifier 0x{id:X} does not fit in {} bits", if *.extended { 29 } else { 11 })]
    IdOutOfRange {
        /// The rejected identifier.
        id: u32,
        /// Whether an extended (29-bit) identifier was asked for.
        extended: bool,
    },
    /// A raw DLC (`len8_dlc`) that is not 9..=15, or given for a frame that is not
    /// a classic frame of 8 bytes.
    #[error("raw DLC {dlc} is only valid (9..=15) on a classic frame of 8 bytes")]
    BadRawDlc {
        /// The rejected DLC.
        dlc: u8,
    },
    /// An interface name longer than [`IFACE_MAX_LEN`] bytes.
    #[error("interface name {name:?} is longer than {IFACE_MAX_LEN} bytes")]
    IfaceTooLong {
        /// The rejected name.
        name: String,
    },
    /// The payload is longer than the frame kind allows, or (CAN FD) is not one
    /// of the lengths a DLC can express.
    #[error("payload of {len} bytes is not valid for a {kind} frame")]
    BadLength {
        /// The rejected length.
        len: usize,
        /// "classic", "CAN FD", "remote" or "error".
        kind: &'static str,
    },
}

/// One `pub fn NAME(&self) -> bool` per flag bit of [`Frame`], with its doc comment.
macro_rules! flag_accessors {
    ($($(#[$doc:meta])* $name:ident => $bit:ident;)*) => {
        $(
            $(#[$doc])*
            pub fn $name(&self) -> bool {
                self.flags & $bit != 0
            }
        )*
    };
}

/// Longest interface name a frame carries (Linux `IFNAMSIZ` less its NUL).
pub const IFACE_MAX_LEN: usize = 15;

/// The name of the interface (bus) a frame came from or goes to, e.g. `can0`;
/// stored inline, `Copy`, at most [`IFACE_MAX_LEN`] bytes. Empty when unknown.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Iface {
    len: u8,
    name: [u8; IFACE_MAX_LEN],
}

impl Iface {
    /// The interface called `name`; an error when longer than [`IFACE_MAX_LEN`] bytes.
    pub fn new(name: &str) -> Result<Self, FrameError> {
        let b = name.as_bytes();
        if b.len() > IFACE_MAX_LEN {
            return Err(FrameError::IfaceTooLong {
                name: name.to_string(),
            });
        }
        let mut out = Iface::default();
        out.name[..b.len()].copy_from_slice(b);
        // b.len() <= 15 was checked above.
        out.len = b.len() as u8;
        Ok(out)
    }

    /// The name (empty when unknown).
    pub fn as_str(&self) -> &str {
        // Built from a `&str` whole: always valid UTF-8.
        std::str::from_utf8(&self.name[..usize::from(self.len)]).unwrap_or("")
    }

    /// Whether no interface is known.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl fmt::Debug for Iface {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl fmt::Display for Iface {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One CAN or CAN FD frame, payload stored inline (no allocation), `Copy`.
///
/// Equality compares identifier, flags, DLC and payload, and ignores the
/// timestamp and the interface.
#[derive(Clone, Copy)]
pub struct Frame {
    id: u32,
    flags: u8,
    /// Payload length; for a remote frame the requested length.
    len: u8,
    /// can-utils' `len8_dlc`: a raw DLC 9..=15 on a classic 8-byte frame, else 0.
    len8_dlc: u8,
    iface: Iface,
    data: [u8; CANFD_MAX_LEN],
    timestamp_ns: Option<u64>,
    /// 0 for none (as in the log record): 8 bytes, not an `Option`'s 16.
    hw_timestamp_ns: u64,
    /// The interface's confirmation of a frame this program sent (see [`Frame::is_echo`]).
    echo: bool,
}

impl Frame {
    fn check_id(id: u32, extended: bool) -> Result<(), FrameError> {
        let max = if extended {
            EXTENDED_ID_MAX
        } else {
            STANDARD_ID_MAX
        };
        if id > max {
            return Err(FrameError::IdOutOfRange { id, extended });
        }
        Ok(())
    }

    fn build(id: u32, flags: u8, data: &[u8]) -> Self {
        let mut buf = [0u8; CANFD_MAX_LEN];
        buf[..data.len()].copy_from_slice(data);
        Frame {
            id,
            flags,
            // data.len() <= 64 is checked by every caller.
            len: data.len() as u8,
            len8_dlc: 0,
            iface: Iface::default(),
            data: buf,
            timestamp_ns: None,
            hw_timestamp_ns: 0,
            echo: false,
        }
    }

    /// A classic data frame with `data.len() <= 8`.
    pub fn new(id: u32, extended: bool, data: &[u8]) -> Result<Self, FrameError> {
        Self::check_id(id, extended)?;
        if data.len() > CAN_MAX_LEN {
            return Err(FrameError::BadLength {
                len: data.len(),
                kind: "classic",
            });
        }
        let flags = if extended { F_EXTENDED } else { 0 };
        Ok(Self::build(id, flags, data))
    }

    /// A classic data frame from a typed identifier (which cannot be out of range).
    pub fn from_id(id: impl Into<Id>, data: &[u8]) -> Result<Self, FrameError> {
        match id.into() {
            Id::Standard(s) => Self::new(u32::from(s.as_raw()), false, data),
            Id::Extended(e) => Self::new(e.as_raw(), true, data),
        }
    }

    /// The identifier as a typed `embedded-can` [`Id`] (for an error frame, the
    /// error class as an extended identifier).
    pub fn typed_id(&self) -> Id {
        if self.is_extended() {
            ExtendedId::new(self.id).map_or(Id::Extended(ExtendedId::ZERO), Id::Extended)
        } else {
            // `id` was checked to fit in 11 bits when the frame was built.
            StandardId::new(self.id as u16).map_or(Id::Standard(StandardId::ZERO), Id::Standard)
        }
    }

    /// A classic data frame with an 11-bit identifier.
    pub fn new_standard(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        Self::new(id, false, data)
    }

    /// A classic data frame with a 29-bit identifier.
    pub fn new_extended(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        Self::new(id, true, data)
    }

    /// A CAN FD data frame. The length must be one a DLC can express
    /// (0..=8, 12, 16, 20, 24, 32, 48, 64); pad the payload yourself otherwise.
    pub fn new_fd(
        id: u32,
        extended: bool,
        data: &[u8],
        brs: bool,
        esi: bool,
    ) -> Result<Self, FrameError> {
        Self::check_id(id, extended)?;
        if !is_valid_fd_len(data.len()) {
            return Err(FrameError::BadLength {
                len: data.len(),
                kind: "CAN FD",
            });
        }
        let mut flags = F_FD;
        if extended {
            flags |= F_EXTENDED;
        }
        if brs {
            flags |= F_BRS;
        }
        if esi {
            flags |= F_ESI;
        }
        Ok(Self::build(id, flags, data))
    }

    /// A classic remote (RTR) frame requesting `dlc <= 8` bytes.
    pub fn new_remote(id: u32, extended: bool, dlc: usize) -> Result<Self, FrameError> {
        Self::check_id(id, extended)?;
        if dlc > CAN_MAX_LEN {
            return Err(FrameError::BadLength {
                len: dlc,
                kind: "remote",
            });
        }
        let mut flags = F_RTR;
        if extended {
            flags |= F_EXTENDED;
        }
        let mut f = Self::build(id, flags, &[]);
        f.len = dlc as u8;
        Ok(f)
    }

    /// An error frame: `class` is the SocketCAN error class mask (`CAN_ERR_*`
    /// bits, at most 29 bits), `data` (at most 8 bytes) the error details.
    pub fn new_error(class: u32, data: &[u8]) -> Result<Self, FrameError> {
        Self::check_id(class, true)?;
        if data.len() > CAN_MAX_LEN {
            return Err(FrameError::BadLength {
                len: data.len(),
                kind: "error",
            });
        }
        Ok(Self::build(class, F_ERROR | F_EXTENDED, data))
    }

    /// The same frame with a raw DLC: `dlc` 9..=15 on a classic data or remote
    /// frame of length 8 (can-utils' `len8_dlc`: the wire DLC above 8 that still
    /// means 8 bytes), or the DLC the length already gives (no change).
    pub fn with_raw_dlc(mut self, dlc: u8) -> Result<Self, FrameError> {
        if dlc == len_to_dlc(usize::from(self.len)) && !self.is_fd() {
            self.len8_dlc = 0;
            return Ok(self);
        }
        if !(9..=15).contains(&dlc) || self.is_fd() || self.is_error() || self.len != 8 {
            return Err(FrameError::BadRawDlc { dlc });
        }
        self.len8_dlc = dlc;
        Ok(self)
    }

    /// The same frame marked as coming from (or going to) interface `iface`.
    #[must_use]
    pub fn with_iface(mut self, iface: Iface) -> Self {
        self.iface = iface;
        self
    }

    /// The interface the frame came from (empty when unknown).
    pub fn iface(&self) -> &Iface {
        &self.iface
    }

    /// The same frame with a receive timestamp in nanoseconds (see
    /// [`Frame::timestamp_ns`]).
    #[must_use]
    pub fn with_timestamp_ns(mut self, ts: Option<u64>) -> Self {
        self.timestamp_ns = ts;
        self
    }

    /// Sets the receive timestamp in nanoseconds.
    pub fn set_timestamp_ns(&mut self, ts: Option<u64>) {
        self.timestamp_ns = ts;
    }

    /// The identifier (11 or 29 bits, without any flag bits). For an error
    /// frame, the error class mask.
    pub fn id(&self) -> u32 {
        self.id
    }

    flag_accessors! {
        /// Whether the identifier is a 29-bit extended one.
        is_extended => F_EXTENDED;
        /// Whether this is a CAN FD frame.
        is_fd => F_FD;
        /// CAN FD bit rate switch: the data phase used the faster bit rate.
        brs => F_BRS;
        /// CAN FD error state indicator: the sender was error passive.
        esi => F_ESI;
        /// Whether this is a remote (RTR) frame.
        is_remote => F_RTR;
        /// Whether this is an error frame (the identifier holds the error class).
        is_error => F_ERROR;
    }

    /// The payload. Empty for a remote frame.
    pub fn data(&self) -> &[u8] {
        if self.is_remote() {
            &[]
        } else {
            &self.data[..usize::from(self.len)]
        }
    }

    /// The payload length in bytes; for a remote frame the requested length.
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// Whether the payload (or for a remote frame the requested length) is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The 4-bit data length code as on the wire: the raw DLC when one was
    /// given ([`Frame::with_raw_dlc`]), else the one the length encodes.
    pub fn dlc(&self) -> u8 {
        if self.len8_dlc != 0 {
            self.len8_dlc
        } else {
            len_to_dlc(usize::from(self.len))
        }
    }

    /// The raw DLC 9..=15 of a classic 8-byte frame, if one was given.
    pub fn len8_dlc(&self) -> Option<u8> {
        (self.len8_dlc != 0).then_some(self.len8_dlc)
    }

    /// Receive timestamp in nanoseconds since the Unix epoch (wall clock), as
    /// the source reported it: the kernel's `SO_TIMESTAMPNS` for SocketCAN,
    /// the server's `SEC.USEC` for socketcand, the sender's clock for the
    /// in-process hub, the log's time for candump. `None` for a frame built
    /// locally and not yet sent.
    pub fn timestamp_ns(&self) -> Option<u64> {
        self.timestamp_ns
    }

    /// The same frame with the adapter's hardware receive timestamp [ns] (see
    /// [`Frame::hw_timestamp_ns`]).
    #[must_use]
    pub fn with_hw_timestamp_ns(mut self, ts: Option<u64>) -> Self {
        self.hw_timestamp_ns = ts.unwrap_or(0);
        self
    }

    /// The same frame marked as (or not as) the echo of a frame this program sent.
    #[must_use]
    pub fn with_echo(mut self, echo: bool) -> Self {
        self.echo = echo;
        self
    }

    /// Whether this received frame is the interface handing back a frame this program
    /// sent (SocketCAN `CAN_RAW_RECV_OWN_MSGS`, `MSG_CONFIRM`): the confirmation that it
    /// went out, stamped when it did; not a frame from another node. Not compared by
    /// equality, like the timestamps and the interface.
    pub fn is_echo(&self) -> bool {
        self.echo
    }

    /// The CAN adapter's own receive timestamp in nanoseconds, in the adapter's clock (not
    /// the wall clock), when the interface has hardware timestamps and they were asked
    /// for (SocketCAN `SO_TIMESTAMPING` raw hardware); `None` otherwise (a stamp of
    /// exactly 0 reads as none, as in the log record).
    pub fn hw_timestamp_ns(&self) -> Option<u64> {
        (self.hw_timestamp_ns != 0).then_some(self.hw_timestamp_ns)
    }
}

impl PartialEq for Frame {
    fn eq(&self, other: &Self) -> bool {
        self.id == other.id
            && self.flags == other.flags
            && self.len == other.len
            && self.len8_dlc == other.len8_dlc
            && self.data() == other.data()
    }
}

impl Eq for Frame {}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Frame({self})")?;
        if !self.iface.is_empty() {
            write!(f, " on {}", self.iface)?;
        }
        if let Some(ts) = self.timestamp_ns {
            write!(f, " @{ts}ns")?;
        }
        Ok(())
    }
}

impl fmt::Display for Frame {
    /// candump-like text: `123#DEADBEEF`, `12345678#`, `123##1DEAD`, `123#R4`,
    /// error frames as `ERR 00000004#...`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_error() {
            write!(f, "ERR ")?;
        }
        if self.is_extended() {
            write!(f, "{:08X}", self.id)?;
        } else {
            write!(f, "{:03X}", self.id)?;
        }
        if self.is_remote() {
            return write!(f, "#R{}", self.len);
        }
        if self.is_fd() {
            let fl = u8::from(self.brs()) | (u8::from(self.esi()) << 1);
            write!(f, "##{fl:X}")?;
        } else {
            write!(f, "#")?;
        }
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// Whether `len` is a payload length a CAN FD DLC can express.
pub fn is_valid_fd_len(len: usize) -> bool {
    len <= CAN_MAX_LEN || FD_LENGTHS.contains(&len)
}

/// The DLC for a payload length (classic 0..=8 map to themselves; CAN FD
/// lengths 12..=64 to 9..=15). A length that is not exact is rounded up to the
/// next FD length; anything above 64 gives 15.
pub fn len_to_dlc(len: usize) -> u8 {
    if len <= CAN_MAX_LEN {
        return len as u8;
    }
    for (i, l) in FD_LENGTHS.iter().enumerate() {
        if len <= *l {
            return 9 + i as u8;
        }
    }
    15
}

/// The payload length a DLC stands for in a CAN FD frame (`0..=8` → itself,
/// `9..=15` → 12..64). Values above 15 give `None`.
pub fn dlc_to_fd_len(dlc: u8) -> Option<usize> {
    match dlc {
        0..=8 => Some(usize::from(dlc)),
        9..=15 => FD_LENGTHS.get(usize::from(dlc - 9)).copied(),
        _ => None,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    #[test]
    fn constructors_validate() {
        assert!(Frame::new(0x7FF, false, &[1, 2, 3]).is_ok());
        assert_eq!(
            Frame::new(0x800, false, &[]),
            Err(FrameError::IdOutOfRange {
                id: 0x800,
                extended: false
            })
        );
        assert!(Frame::new(0x1FFF_FFFF, true, &[]).is_ok());
        assert!(Frame::new(0x2000_0000, true, &[]).is_err());
        assert!(Frame::new(1, false, &[0; 9]).is_err());
        assert!(Frame::new_fd(1, false, &[0; 12], true, false).is_ok());
        assert!(Frame::new_fd(1, false, &[0; 13], true, false).is_err());
        assert!(Frame::new_fd(1, false, &[0; 65], true, false).is_err());
        assert!(Frame::new_remote(1, false, 9).is_err());
        assert!(Frame::new_error(0x4, &[0; 9]).is_err());
    }

    #[test]
    fn accessors() {
        let f = Frame::new_fd(0x123, true, &[0xAA; 16], true, true).unwrap();
        assert!(f.is_fd() && f.brs() && f.esi() && f.is_extended());
        assert!(!f.is_remote() && !f.is_error());
        assert_eq!(f.len(), 16);
        assert_eq!(f.dlc(), 10);
        let r = Frame::new_remote(0x10, false, 4).unwrap();
        assert!(r.is_remote());
        assert_eq!(r.data(), &[] as &[u8]);
        assert_eq!(r.len(), 4);
        assert_eq!(r.to_string(), "010#R4");
        let e = Frame::new_error(0x4, &[0, 8, 0, 0, 0, 0, 0, 0]).unwrap();
        assert!(e.is_error());
        assert_eq!(e.to_string(), "ERR 00000004#0008000000000000");
    }

    #[test]
    fn equality_ignores_timestamp() {
        let a = Frame::new(1, false, &[1]).unwrap();
        let b = a.with_timestamp_ns(Some(5));
        assert_eq!(a, b);
        assert_ne!(a, Frame::new(1, true, &[1]).unwrap());
    }

    #[test]
    fn dlc_mapping() {
        for len in 0..=8 {
            assert_eq!(usize::from(len_to_dlc(len)), len);
        }
        for (i, l) in FD_LENGTHS.iter().enumerate() {
            let dlc = len_to_dlc(*l);
            assert_eq!(usize::from(dlc), 9 + i);
            assert_eq!(dlc_to_fd_len(dlc), Some(*l));
        }
        assert_eq!(dlc_to_fd_len(16), None);
        assert_eq!(len_to_dlc(13), 10);
    }

    #[test]
    fn frame_is_small_and_copy() {
        fn assert_copy<T: Copy + Send + Sync>() {}
        assert_copy::<Frame>();
        assert!(std::mem::size_of::<Frame>() <= 112);
    }

    #[test]
    fn raw_dlc_and_iface() {
        let f = Frame::new(0x123, false, &[0; 8]).unwrap();
        let e = f.with_raw_dlc(14).unwrap();
        assert_eq!(e.dlc(), 14);
        assert_eq!(e.len8_dlc(), Some(14));
        assert_ne!(e, f);
        assert_eq!(f.with_raw_dlc(8).unwrap(), f);
        assert!(Frame::new(1, false, &[0; 7])
            .unwrap()
            .with_raw_dlc(9)
            .is_err());
        assert!(f.with_raw_dlc(16).is_err());
        let r = Frame::new_remote(1, false, 8)
            .unwrap()
            .with_raw_dlc(9)
            .unwrap();
        assert_eq!(r.dlc(), 9);
        let i = Iface::new("vcan1").unwrap();
        let g = f.with_iface(i);
        assert_eq!(g.iface().as_str(), "vcan1");
        assert_eq!(g, f);
        assert!(Iface::new("a-very-long-interface").is_err());
        assert_eq!(
            Frame::from_id(StandardId::new(0x7FF).unwrap(), &[1]).unwrap(),
            Frame::new(0x7FF, false, &[1]).unwrap()
        );
        assert_eq!(
            Frame::new(0x1234, true, &[]).unwrap().typed_id(),
            Id::Extended(ExtendedId::new(0x1234).unwrap())
        );
    }
}
