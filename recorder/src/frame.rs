//! The CAN frame type every bus backend, codec and log in the recorder shares.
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
//! Constructors validate identifier range and payload length and return a
//! [`FrameError`] instead of panicking.

use std::fmt;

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

/// One CAN or CAN FD frame, payload stored inline (no allocation), `Copy`.
///
/// Equality compares identifier, flags and payload, and ignores the timestamp.
#[derive(Clone, Copy)]
pub struct Frame {
    id: u32,
    flags: u8,
    /// Payload length; for a remote frame the requested DLC.
    len: u8,
    data: [u8; CANFD_MAX_LEN],
    timestamp_ns: Option<u64>,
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
            data: buf,
            timestamp_ns: None,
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

    /// Whether the identifier is a 29-bit extended one.
    pub fn is_extended(&self) -> bool {
        self.flags & F_EXTENDED != 0
    }

    /// Whether this is a CAN FD frame.
    pub fn is_fd(&self) -> bool {
        self.flags & F_FD != 0
    }

    /// CAN FD bit rate switch: the data phase used the faster bit rate.
    pub fn brs(&self) -> bool {
        self.flags & F_BRS != 0
    }

    /// CAN FD error state indicator: the sender was error passive.
    pub fn esi(&self) -> bool {
        self.flags & F_ESI != 0
    }

    /// Whether this is a remote (RTR) frame.
    pub fn is_remote(&self) -> bool {
        self.flags & F_RTR != 0
    }

    /// Whether this is an error frame (the identifier holds the error class).
    pub fn is_error(&self) -> bool {
        self.flags & F_ERROR != 0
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

    /// The 4-bit data length code the payload length encodes as on the wire.
    pub fn dlc(&self) -> u8 {
        len_to_dlc(usize::from(self.len))
    }

    /// Receive timestamp in nanoseconds since the Unix epoch (wall clock), as
    /// the source reported it: the kernel's `SO_TIMESTAMPNS` for SocketCAN,
    /// the server's `SEC.USEC` for socketcand, the sender's clock for the
    /// in-process hub, the log's time for candump. `None` for a frame built
    /// locally and not yet sent.
    pub fn timestamp_ns(&self) -> Option<u64> {
        self.timestamp_ns
    }
}

impl PartialEq for Frame {
    fn eq(&self, other: &Self) -> bool {
        self.id == other.id
            && self.flags == other.flags
            && self.len == other.len
            && self.data() == other.data()
    }
}

impl Eq for Frame {}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Frame({self})")?;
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
        assert!(std::mem::size_of::<Frame>() <= 96);
    }
}
