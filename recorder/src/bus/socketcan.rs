//! Linux SocketCAN backend (`socketcan://IFACE`) on the `socketcan` crate.
//!
//! One `CAN_RAW` socket with `CAN_RAW_FD_FRAMES` on, so it sends and receives
//! classic and CAN FD frames; error frames are received (all error classes
//! enabled) but never sent. With [`SocketCanConfig::confirm_tx`] (the default)
//! `CAN_RAW_RECV_OWN_MSGS` is on: every frame this socket sent comes back once
//! it has gone out (for a real adapter, when the controller reports the
//! transmission done; for `vcan`, when the kernel looped it back to every
//! listener), marked [`Frame::is_echo`] by the kernel's `MSG_CONFIRM` and
//! stamped like a received frame. That is the proof a sent frame reached the
//! bus, and when.
//!
//! Timestamps ([`TimestampMode`]): by default every received frame carries the
//! kernel's receive time from `SO_TIMESTAMPNS` (wall clock, ns since the Unix
//! epoch), delivered with the frame itself through `recvmsg` control messages
//! (our own `recvmsg`, which also reads the message flags), so there is no
//! second syscall and no race. `Hardware` additionally asks for
//! `SO_TIMESTAMPING` raw hardware stamps and uses them when the driver gives
//! them; these are in the adapter's own clock, not wall-clock time.
//!
//! [`Bus::recv`] waits with `poll(2)` and then reads one frame, so a timeout
//! costs no socket-option changes.
//!
//! The socket is non-blocking, so [`Bus::send`] never waits: when the
//! socket's send buffer or the device queue is full the kernel answers
//! `EAGAIN` or `ENOBUFS`, and the send fails with [`BusError::TxOverflow`]
//! (a bus fault for the caller) instead of blocking the control loop.

use std::os::fd::AsRawFd;
use std::time::Duration;

use socketcan::{
    id::FdFlags, CanAnyFrame, CanDataFrame, CanErrorFrame, CanFdFrame, CanFdSocket, CanRemoteFrame,
    EmbeddedFrame, ExtendedId, Id, Socket, SocketOptions, StandardId,
};

use crate::bus::{Bus, BusError};
use crate::frame::{Frame, FrameError, Iface};

/// Which receive timestamp frames get.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TimestampMode {
    /// No timestamp (`Frame::timestamp_ns` is `None`).
    None,
    /// Kernel software receive time, `SO_TIMESTAMPNS` (wall clock). Default.
    #[default]
    Kernel,
    /// Raw hardware receive time (adapter clock) when the driver provides it,
    /// else the kernel time.
    Hardware,
}

/// Settings of a [`SocketCanBus`].
#[derive(Debug, Clone, Copy)]
pub struct SocketCanConfig {
    /// Receive timestamps. Default [`TimestampMode::Kernel`].
    pub timestamps: TimestampMode,
    /// Receive error frames. Default `true`.
    pub error_frames: bool,
    /// Receive this socket's own frames back once sent, as echoes
    /// ([`Frame::is_echo`]; see [`Bus::confirms_tx`]). Default `true`.
    pub confirm_tx: bool,
}

impl Default for SocketCanConfig {
    fn default() -> Self {
        SocketCanConfig {
            timestamps: TimestampMode::Kernel,
            error_frames: true,
            confirm_tx: true,
        }
    }
}

/// A SocketCAN raw socket as a [`Bus`].
pub struct SocketCanBus {
    sock: CanFdSocket,
    /// The interface, as frames carry it.
    name: Iface,
    iface: String,
    config: SocketCanConfig,
    /// The kernel's count of frames dropped on this socket (`SO_RXQ_OVFL`), as last seen.
    dropped: u32,
}

fn open_err(iface: &str, e: std::io::Error) -> BusError {
    if e.raw_os_error() == Some(libc::EAFNOSUPPORT) {
        BusError::Unsupported(format!(
            "socketcan://{iface}: this kernel or sandbox has no AF_CAN sockets ({e})"
        ))
    } else if e.raw_os_error() == Some(libc::ENODEV) {
        BusError::io(
            format!("opening socketcan://{iface}: no such CAN interface (try `ip link`)"),
            e,
        )
    } else {
        BusError::io(format!("opening socketcan://{iface}"), e)
    }
}

impl SocketCanBus {
    /// Opens `iface` (e.g. `can0`, `vcan0`) with the default configuration.
    pub fn open(iface: &str) -> Result<Self, BusError> {
        Self::open_with(iface, SocketCanConfig::default())
    }

    /// Opens `iface` with the given configuration.
    pub fn open_with(iface: &str, config: SocketCanConfig) -> Result<Self, BusError> {
        let sock = CanFdSocket::open(iface).map_err(|e| open_err(iface, e))?;
        let cfg_err = |what: &str, e| BusError::io(format!("socketcan://{iface}: {what}"), e);
        if config.error_frames {
            sock.set_error_filter_accept_all()
                .map_err(|e| cfg_err("enabling error frames", e))?;
        }
        if config.confirm_tx {
            sock.set_recv_own_msgs(true)
                .map_err(|e| cfg_err("enabling CAN_RAW_RECV_OWN_MSGS", e))?;
        }
        match config.timestamps {
            TimestampMode::None => {}
            TimestampMode::Kernel => sock
                .set_recv_timestamp(true)
                .map_err(|e| cfg_err("enabling SO_TIMESTAMPNS", e))?,
            TimestampMode::Hardware => {
                sock.set_recv_timestamp(true)
                    .map_err(|e| cfg_err("enabling SO_TIMESTAMPNS", e))?;
                use socketcan::timestamp::{
                    SOF_TIMESTAMPING_OPT_CMSG, SOF_TIMESTAMPING_RAW_HARDWARE,
                    SOF_TIMESTAMPING_RX_HARDWARE,
                };
                sock.set_timestamping(
                    SOF_TIMESTAMPING_RX_HARDWARE
                        | SOF_TIMESTAMPING_RAW_HARDWARE
                        | SOF_TIMESTAMPING_OPT_CMSG,
                )
                .map_err(|e| cfg_err("enabling SO_TIMESTAMPING", e))?;
            }
        }
        sock.set_nonblocking(true)
            .map_err(|e| cfg_err("making the socket non-blocking", e))?;
        let fd = sock.as_raw_fd();
        // The kernel counts frames it drops because our receive queue is full and says so
        // with every frame read: a loss is then known, never silent.
        set_int_opt(fd, libc::SO_RXQ_OVFL, 1).map_err(|e| cfg_err("enabling SO_RXQ_OVFL", e))?;
        // Room for bursts while the loop sleeps to a deadline (the kernel caps it at
        // `net.core.rmem_max`; best effort).
        let _ = set_int_opt(fd, libc::SO_RCVBUF, RCVBUF_BYTES);
        Ok(SocketCanBus {
            sock,
            // Linux interface names fit a frame's (IFNAMSIZ).
            name: Iface::new(iface).unwrap_or_default(),
            iface: iface.to_string(),
            config,
            dropped: 0,
        })
    }

    /// The interface name.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    fn read_one(&mut self) -> Result<Frame, BusError> {
        let io = |e| BusError::io(format!("reading socketcan://{}", self.iface), e);
        let raw = recv_frame(self.sock.as_raw_fd()).map_err(io)?;
        if let Some(d) = raw.dropped {
            self.dropped = d;
        }
        let hw = match self.config.timestamps {
            TimestampMode::Hardware => raw.hw_ns,
            _ => None,
        };
        Ok(from_socketcan(&raw.frame)?
            .with_timestamp_ns(raw.kernel_ns)
            .with_hw_timestamp_ns(hw)
            .with_echo(raw.confirm)
            .with_iface(self.name))
    }
}

/// One frame as `recvmsg(2)` gave it.
struct RawRecv {
    frame: CanAnyFrame,
    /// `SO_TIMESTAMPNS` (wall clock) [ns since the Unix epoch].
    kernel_ns: Option<u64>,
    /// `SO_TIMESTAMPING` raw hardware stamp (adapter clock) [ns].
    hw_ns: Option<u64>,
    /// `MSG_CONFIRM`: this socket's own frame, handed back once sent.
    confirm: bool,
    /// `SO_RXQ_OVFL`: frames the kernel dropped on this socket so far (wrapping u32).
    dropped: Option<u32>,
}

/// Receive buffer asked for [bytes]: about 30 000 classic frames, 2.5 s of a saturated
/// 1 Mbit/s bus.
const RCVBUF_BYTES: libc::c_int = 4 << 20;

fn set_int_opt(fd: std::os::fd::RawFd, opt: libc::c_int, v: libc::c_int) -> std::io::Result<()> {
    // SAFETY: setsockopt reads one c_int through the valid pointer for the given length.
    let r = unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            opt,
            (&v as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Reads one frame with `recvmsg(2)`: the frame, its timestamps from the control
/// messages and the `MSG_CONFIRM` flag (which `socketcan`'s own reads do not expose).
fn recv_frame(fd: std::os::fd::RawFd) -> std::io::Result<RawRecv> {
    use std::io::{Error, ErrorKind};
    // SAFETY: all-zero bytes are a valid `canfd_frame` (plain integers and bytes).
    let mut buf: libc::canfd_frame = unsafe { std::mem::zeroed() };
    let mut iov = libc::iovec {
        iov_base: (&mut buf as *mut libc::canfd_frame).cast(),
        iov_len: std::mem::size_of::<libc::canfd_frame>(),
    };
    // Room for SO_TIMESTAMPNS (one timespec) and SO_TIMESTAMPING (three), aligned.
    #[repr(C, align(8))]
    struct Ctrl([u8; 256]);
    let mut ctrl = Ctrl([0; 256]);
    // SAFETY: all-zero is a valid `msghdr` (null pointers, zero lengths).
    let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
    msg.msg_iov = &mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = ctrl.0.as_mut_ptr().cast();
    msg.msg_controllen = ctrl.0.len() as _;
    // SAFETY: `msg` points at `iov` (into `buf`) and `ctrl`, both live and writable for
    // the lengths given; MSG_TRUNC only changes the returned length.
    let n = unsafe { libc::recvmsg(fd, &mut msg, libc::MSG_TRUNC) };
    if n < 0 {
        return Err(Error::last_os_error());
    }
    let frame = match n as usize {
        CAN_MTU => {
            // SAFETY: the first CAN_MTU bytes of a `canfd_frame` lay out a `can_frame`
            // (same id, length and data offsets); both are plain old data.
            let classic: libc::can_frame =
                unsafe { std::ptr::read_unaligned((&buf as *const libc::canfd_frame).cast()) };
            CanAnyFrame::from(classic)
        }
        CANFD_MTU => CanAnyFrame::from(buf),
        other => {
            return Err(Error::new(
                ErrorKind::InvalidData,
                format!("a read of {other} bytes is neither a CAN ({CAN_MTU}) nor a CAN FD ({CANFD_MTU}) frame"),
            ))
        }
    };
    if msg.msg_flags & libc::MSG_CTRUNC != 0 {
        return Err(Error::new(
            ErrorKind::InvalidData,
            "recvmsg control messages truncated (MSG_CTRUNC)",
        ));
    }
    let ts_ns = |t: libc::timespec| -> Option<u64> {
        let s = u64::try_from(t.tv_sec).ok()?;
        let ns = u64::try_from(t.tv_nsec).ok()?;
        s.checked_mul(1_000_000_000)?
            .checked_add(ns)
            .filter(|&v| v != 0)
    };
    let (mut kernel_ns, mut hw_ns, mut dropped) = (None, None, None);
    // SAFETY: CMSG_* walk the control buffer the kernel filled, within
    // `msg_controllen`; each payload is read unaligned and only when its length covers it.
    unsafe {
        let mut c = libc::CMSG_FIRSTHDR(&msg);
        while !c.is_null() {
            let len = (*c).cmsg_len as usize;
            let data = libc::CMSG_DATA(c);
            let one = libc::CMSG_LEN(std::mem::size_of::<libc::timespec>() as u32) as usize;
            let three = libc::CMSG_LEN(3 * std::mem::size_of::<libc::timespec>() as u32) as usize;
            match ((*c).cmsg_level, (*c).cmsg_type) {
                (libc::SOL_SOCKET, libc::SO_TIMESTAMPNS) if len >= one => {
                    kernel_ns = ts_ns(std::ptr::read_unaligned(data.cast::<libc::timespec>()));
                }
                (libc::SOL_SOCKET, libc::SO_RXQ_OVFL)
                    if len >= libc::CMSG_LEN(std::mem::size_of::<u32>() as u32) as usize =>
                {
                    dropped = Some(std::ptr::read_unaligned(data.cast::<u32>()));
                }
                (libc::SOL_SOCKET, libc::SO_TIMESTAMPING) if len >= three => {
                    let t = std::ptr::read_unaligned(data.cast::<[libc::timespec; 3]>());
                    hw_ns = ts_ns(t[2]);
                }
                _ => {}
            }
            c = libc::CMSG_NXTHDR(&msg, c);
        }
    }
    Ok(RawRecv {
        frame,
        kernel_ns,
        hw_ns,
        confirm: msg.msg_flags & libc::MSG_CONFIRM != 0,
        dropped,
    })
}

/// Bytes of a classic and of a CAN FD frame as the socket reads them.
const CAN_MTU: usize = std::mem::size_of::<libc::can_frame>();
/// See [`CAN_MTU`].
const CANFD_MTU: usize = std::mem::size_of::<libc::canfd_frame>();

impl Bus for SocketCanBus {
    /// The kernel's software timestamps (taken in both `Kernel` and `Hardware` modes)
    /// are this host's wall clock; the hardware ones ride along in their own field.
    fn local_timestamps(&self) -> bool {
        self.config.timestamps != TimestampMode::None
    }
    fn confirms_tx(&self) -> bool {
        self.config.confirm_tx
    }
    fn rx_dropped(&self) -> u64 {
        u64::from(self.dropped)
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        if f.is_error() {
            return Err(BusError::Unsupported(format!(
                "socketcan://{}: error frames cannot be sent",
                self.iface
            )));
        }
        let any = to_socketcan(f)?;
        loop {
            match self.sock.write_frame(&any) {
                Ok(()) => return Ok(()),
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) if is_tx_full(&e) => {
                    return Err(BusError::TxOverflow {
                        queued_bytes: outq(self.sock.as_raw_fd()),
                    })
                }
                Err(e) => {
                    return Err(BusError::io(
                        format!("writing {f} to socketcan://{}", self.iface),
                        e,
                    ))
                }
            }
        }
    }

    fn iface(&self) -> Iface {
        self.name
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let ready = crate::sys::wait_readable(self.sock.as_raw_fd(), timeout)
            .map_err(|e| BusError::io(format!("waiting on socketcan://{}", self.iface), e))?;
        if !ready {
            return Ok(None);
        }
        self.read_one().map(Some)
    }
}

/// Whether a failed write means "queue full, try later" (`EAGAIN`,
/// `EWOULDBLOCK`, `ENOBUFS`) rather than a broken bus.
fn is_tx_full(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::WouldBlock
        || matches!(e.raw_os_error(), Some(libc::EAGAIN | libc::ENOBUFS))
}

/// Bytes waiting in the socket's send queue (`SIOCOUTQ`), 0 if unknown.
fn outq(fd: std::os::fd::RawFd) -> usize {
    let mut n: libc::c_int = 0;
    // SAFETY: TIOCOUTQ (= SIOCOUTQ) writes one c_int through the valid,
    // exclusively borrowed pointer; `fd` is an open socket.
    let r = unsafe { libc::ioctl(fd, libc::TIOCOUTQ, &mut n as *mut libc::c_int) };
    if r == 0 {
        usize::try_from(n).unwrap_or(0)
    } else {
        0
    }
}

fn hal_id(id: u32, extended: bool) -> Result<Id, FrameError> {
    let bad = FrameError::IdOutOfRange { id, extended };
    if extended {
        ExtendedId::new(id).map(Id::Extended).ok_or(bad)
    } else {
        u16::try_from(id)
            .ok()
            .and_then(StandardId::new)
            .map(Id::Standard)
            .ok_or(bad)
    }
}

fn raw_id(id: Id) -> (u32, bool) {
    match id {
        Id::Standard(s) => (u32::from(s.as_raw()), false),
        Id::Extended(e) => (e.as_raw(), true),
    }
}

/// Converts a [`Frame`] into the `socketcan` crate's frame.
pub fn to_socketcan(f: &Frame) -> Result<CanAnyFrame, FrameError> {
    let kind_err = |kind| FrameError::BadLength { len: f.len(), kind };
    if f.is_error() {
        return CanErrorFrame::new_error(f.id(), f.data())
            .map(CanAnyFrame::Error)
            .map_err(|_| kind_err("error"));
    }
    let id = hal_id(f.id(), f.is_extended())?;
    if f.is_remote() {
        return CanRemoteFrame::new_remote(id, f.len())
            .map(CanAnyFrame::Remote)
            .ok_or_else(|| kind_err("remote"));
    }
    if f.is_fd() {
        let mut flags = FdFlags::empty();
        if f.brs() {
            flags |= FdFlags::BRS;
        }
        if f.esi() {
            flags |= FdFlags::ESI;
        }
        return CanFdFrame::with_flags(id, f.data(), flags)
            .map(CanAnyFrame::Fd)
            .ok_or_else(|| kind_err("CAN FD"));
    }
    if let Some(dlc) = f.len8_dlc() {
        // A classic 8-byte frame with a raw DLC 9..15: the kernel's `len8_dlc`.
        // SAFETY: all-zero bytes are a valid `can_frame` (plain integers and bytes).
        let mut raw: libc::can_frame = unsafe { std::mem::zeroed() };
        raw.can_id = f.id()
            | if f.is_extended() {
                libc::CAN_EFF_FLAG
            } else {
                0
            };
        raw.can_dlc = 8;
        raw.len8_dlc = dlc;
        raw.data.copy_from_slice(f.data());
        return Ok(CanAnyFrame::from(raw));
    }
    CanDataFrame::new(id, f.data())
        .map(CanAnyFrame::Normal)
        .ok_or_else(|| kind_err("classic"))
}

/// Converts the `socketcan` crate's frame into a [`Frame`] (no timestamp).
pub fn from_socketcan(f: &CanAnyFrame) -> Result<Frame, FrameError> {
    match f {
        CanAnyFrame::Normal(d) => {
            let (id, ext) = raw_id(d.id());
            let frame = Frame::new(id, ext, d.data())?;
            let raw: &libc::can_frame = d.as_ref();
            if (9..=15).contains(&raw.len8_dlc) && frame.len() == 8 {
                // The raw DLC 9..15 of a classic 8-byte frame, as the kernel gave it.
                frame.with_raw_dlc(raw.len8_dlc)
            } else {
                Ok(frame)
            }
        }
        CanAnyFrame::Remote(r) => {
            let (id, ext) = raw_id(r.id());
            Frame::new_remote(id, ext, r.dlc())
        }
        CanAnyFrame::Error(e) => Frame::new_error(e.error_bits(), e.data()),
        CanAnyFrame::Fd(fd) => {
            let (id, ext) = raw_id(fd.id());
            Frame::new_fd(id, ext, fd.data(), fd.is_brs(), fd.is_esi())
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;
    use socketcan::Frame as _;

    fn round_trip(f: Frame) {
        let s = to_socketcan(&f).unwrap();
        let back = from_socketcan(&s).unwrap();
        assert_eq!(back, f, "{f} -> {s:?}");
    }

    #[test]
    fn classic_frames() {
        round_trip(Frame::new(0x123, false, &[0xDE, 0xAD, 0xBE, 0xEF]).unwrap());
        round_trip(Frame::new(0x7FF, false, &[]).unwrap());
        round_trip(Frame::new(0x1FFF_FFFF, true, &[1; 8]).unwrap());
        round_trip(Frame::new(0x5, true, &[9]).unwrap());
        round_trip(
            Frame::new(0x123, false, &[0x11; 8])
                .unwrap()
                .with_raw_dlc(14)
                .unwrap(),
        );
        round_trip(
            Frame::new(0x1234, true, &[0x22; 8])
                .unwrap()
                .with_raw_dlc(9)
                .unwrap(),
        );
        let s = to_socketcan(&Frame::new(0x120, false, &[1, 2]).unwrap()).unwrap();
        assert!(matches!(s, CanAnyFrame::Normal(_)));
        assert_eq!(s.id_word(), 0x120);
        let s = to_socketcan(&Frame::new(0x120, true, &[]).unwrap()).unwrap();
        assert_eq!(s.id_word(), 0x120 | libc::CAN_EFF_FLAG);
    }

    #[test]
    fn fd_frames() {
        for len in [0usize, 8, 12, 32, 64] {
            let data: Vec<u8> = (0..len as u8).collect();
            round_trip(Frame::new_fd(0x200, false, &data, true, false).unwrap());
            round_trip(Frame::new_fd(0x1234567, true, &data, false, true).unwrap());
        }
        let s = to_socketcan(&Frame::new_fd(0x200, false, &[0; 16], true, true).unwrap()).unwrap();
        let CanAnyFrame::Fd(fd) = s else {
            panic!("{s:?}")
        };
        assert!(fd.is_brs() && fd.is_esi());
        assert_eq!(fd.data().len(), 16);
    }

    #[test]
    fn remote_and_error_frames() {
        round_trip(Frame::new_remote(0x300, false, 4).unwrap());
        round_trip(Frame::new_remote(0x300, true, 0).unwrap());
        let e = Frame::new_error(0x0000_0004, &[0, 0x08, 0, 0, 0, 0, 0, 0]).unwrap();
        let s = to_socketcan(&e).unwrap();
        assert!(s.is_error_frame());
        let back = from_socketcan(&s).unwrap();
        assert!(back.is_error());
        assert_eq!(back.id(), 4);
        assert_eq!(back.data(), e.data());
    }

    #[test]
    fn full_queue_errors_are_overflow() {
        use std::io::{Error, ErrorKind};
        assert!(is_tx_full(&Error::from_raw_os_error(libc::EAGAIN)));
        assert!(is_tx_full(&Error::from_raw_os_error(libc::ENOBUFS)));
        assert!(is_tx_full(&Error::from(ErrorKind::WouldBlock)));
        assert!(!is_tx_full(&Error::from_raw_os_error(libc::ENETDOWN)));
        assert!(!is_tx_full(&Error::from_raw_os_error(libc::EINTR)));
        assert!(!is_tx_full(&Error::from(ErrorKind::BrokenPipe)));
    }

    #[test]
    fn outq_of_a_non_socket_is_zero() {
        assert_eq!(outq(-1), 0);
    }

    #[test]
    fn open_reports_a_clear_error() {
        // Either AF_CAN is missing (sandbox) or the interface does not exist.
        match SocketCanBus::open("nosuchcan9") {
            Err(e) => {
                let msg = e.to_string();
                assert!(msg.contains("nosuchcan9"), "{msg}");
            }
            Ok(_) => panic!("an interface named nosuchcan9 exists"),
        }
    }
}
