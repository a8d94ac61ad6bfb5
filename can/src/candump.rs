//! `candump -L` log files (can-utils' log format), read and written, as
//! can-utils' `lib.h` documents the frame text and as python-can's
//! `CanutilsLogWriter` writes it.
//!
//! ```text
//! (1700000000.123456) can0 123#DEADBEEF        classic, 11-bit id (3 hex digits)
//! (1700000000.123457) can0 12345678#00         classic, 29-bit id (8 hex digits)
//! (1700000000.123458) can0 123#1122334455667788_E   8 bytes, raw DLC 14 (len8_dlc)
//! (1700000000.123459) can0 123##1DEADBEEF      CAN FD: flags nibble (1 = BRS, 2 = ESI), data
//! (1700000000.123460) can0 123#R               remote frame, DLC 0
//! (1700000000.123461) can0 123#R7              remote frame, DLC 7
//! (1700000000.123462) can0 123#R8_9            remote frame, length 8, raw DLC 9
//! (1700000000.123463) can0 20000004#0008000000000000   error frame (CAN_ERR_FLAG set)
//! (1700000000.123464) can0 20000080##0         error frame as python-can writes an FD one
//! (1700000000.123465) can0 123#DEADBEEF R      direction suffix: R received, T sent
//! ```
//!
//! The direction suffix is what `candump -L -x` and python-can write; data bytes
//! may be separated by `.` (as `cansend` accepts). Blank lines are skipped;
//! errors name the line number, the text and what is wrong. Written lines use
//! upper-case hex and 6 fraction digits, as candump does, and each frame's own
//! interface. CAN XL frames (`<vcid><prio>#<flags>:<sdt>:<af>#<data>`) are refused.

use std::fmt;
use std::io::BufRead;

use crate::frame::{Frame, FrameError, Iface, CANFD_MAX_LEN, CAN_MAX_LEN};

/// `CAN_ERR_FLAG`: bit 29 of an 8-digit identifier marks an error frame.
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
const CAN_ERR_MASK: u32 = 0x1FFF_FFFF;
/// Longest line read; a longer one is an error, not an allocation.
pub const MAX_LINE_LEN: usize = 512;

/// Which way a frame went, as the ` R` / ` T` suffix of `candump -L -x` says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Received (` R`).
    Rx,
    /// Sent (` T`).
    Tx,
}

/// One log line: the frame (with its interface and timestamp) and the
/// direction, when the line gives one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CandumpRecord {
    /// The frame; `timestamp_ns` is the line's time, `iface` its interface.
    pub frame: Frame,
    /// The direction suffix, if any.
    pub direction: Option<Direction>,
}

/// A line that is not a valid `candump -L` record.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("candump line {line_no}: {reason}: {text:?}")]
pub struct CandumpError {
    /// 1-based line number.
    pub line_no: usize,
    /// The line as read (cut to [`MAX_LINE_LEN`] bytes).
    pub text: String,
    /// What is wrong.
    pub reason: String,
}

/// What is wrong with one line or frame text ([`parse_line`], [`parse_frame`]); the
/// `reason` of a [`CandumpError`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    /// The line is longer than [`MAX_LINE_LEN`].
    #[error("line longer than {MAX_LINE_LEN} bytes")]
    TooLong,
    /// Fewer than three fields.
    #[error("expected \"(SEC.USEC) IFACE ID#DATA [R|T]\"")]
    Fields,
    /// Text after the frame that is not a direction.
    #[error("unexpected text {0:?} after the frame (only a direction R or T may follow)")]
    AfterFrame(String),
    /// Text after the direction.
    #[error("unexpected text after the direction")]
    AfterDirection,
    /// The timestamp is not `(SEC.USEC)`.
    #[error("timestamp {0:?} is not (SEC.USEC)")]
    Timestamp(String),
    /// The timestamp does not fit in 64 bits of nanoseconds.
    #[error("timestamp {0:?} out of range")]
    TimestampRange(String),
    /// The data bytes are malformed.
    #[error("data {data:?}: {why}")]
    Data {
        /// The data text.
        data: String,
        /// What is wrong (`'.' splits a byte`, a non-hex digit, too many bytes...).
        why: String,
    },
    /// The frame has no `#`.
    #[error("frame {0:?} has no '#'")]
    NoHash(String),
    /// The identifier is not hex.
    #[error("identifier {0:?} is not hex")]
    IdNotHex(String),
    /// The identifier has neither 3 nor 8 digits.
    #[error("identifier {0:?} must have 3 (11-bit) or 8 (29-bit) hex digits")]
    IdLength(String),
    /// The identifier does not parse.
    #[error("identifier {id:?}: {cause}")]
    IdParse {
        /// The identifier text.
        id: String,
        /// The parse error (in the message, so not also a `source()`).
        cause: std::num::ParseIntError,
    },
    /// An error-frame identifier with other flag bits.
    #[error("identifier {0:?} mixes the error flag with others")]
    IdMixedFlags(String),
    /// A CAN FD (or FD-style error) frame without its flags digit after `##`.
    #[error("{kind} {frame:?} lacks its flags digit after '##'")]
    NoFlags {
        /// `CAN FD frame` or `error frame`.
        kind: &'static str,
        /// The frame text.
        frame: String,
    },
    /// Something else wrong with the frame text.
    #[error("{kind} {frame:?}: {why}")]
    Frame {
        /// `frame` or `remote frame`.
        kind: &'static str,
        /// The frame text.
        frame: String,
        /// What is wrong.
        why: String,
    },
    /// The frame (or interface name) is not a valid one.
    #[error(transparent)]
    Invalid(#[from] FrameError),
}

/// The value of one ASCII hex digit (either case).
pub fn hex_nibble(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'a'..=b'f' => Some(b - b'a' + 10),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

fn parse_timestamp(tok: &str) -> Result<u64, LineError> {
    let inner = tok
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| LineError::Timestamp(tok.into()))?;
    let (sec, frac) = inner.split_once('.').unwrap_or((inner, ""));
    if sec.is_empty()
        || sec.len() > 19
        || !sec.bytes().all(|b| b.is_ascii_digit())
        || !frac.bytes().all(|b| b.is_ascii_digit())
        || frac.len() > 9
    {
        return Err(LineError::Timestamp(tok.into()));
    }
    let sec: u64 = sec
        .parse()
        .map_err(|_| LineError::TimestampRange(tok.into()))?;
    let mut ns = 0u64;
    for (i, b) in frac.bytes().enumerate() {
        ns += u64::from(b - b'0') * 10u64.pow(8 - i as u32);
    }
    sec.checked_mul(1_000_000_000)
        .and_then(|s| s.checked_add(ns))
        .ok_or_else(|| LineError::TimestampRange(tok.into()))
}

fn parse_data(s: &str, max: usize, out: &mut [u8; CANFD_MAX_LEN]) -> Result<usize, LineError> {
    let bad = |why: String| LineError::Data {
        data: s.into(),
        why,
    };
    let mut n = 0usize;
    let mut hi: Option<u8> = None;
    for b in s.bytes() {
        if b == b'.' {
            if hi.is_some() {
                return Err(bad("'.' splits a byte".into()));
            }
            continue;
        }
        let v = hex_nibble(b).ok_or_else(|| bad(format!("{:?} is not hex", b as char)))?;
        match hi.take() {
            None => hi = Some(v),
            Some(h) => {
                if n >= max {
                    return Err(bad(format!("more than {max} bytes")));
                }
                out[n] = (h << 4) | v;
                n += 1;
            }
        }
    }
    if hi.is_some() {
        return Err(bad("odd number of hex digits".into()));
    }
    Ok(n)
}

/// A `_X` raw-DLC suffix: one hex digit 9..=F.
fn parse_len8_dlc(tok: &str, d: &str) -> Result<u8, LineError> {
    let mut b = d.bytes();
    match (b.next().and_then(hex_nibble), b.next()) {
        (Some(v), None) if v > 8 => Ok(v),
        _ => Err(LineError::Frame {
            kind: "frame",
            frame: tok.into(),
            why: format!("raw DLC suffix _{d} must be one hex digit 9..F"),
        }),
    }
}

/// Parses the `ID#DATA` part (no timestamp, no interface).
pub fn parse_frame(tok: &str) -> Result<Frame, LineError> {
    let (id_s, rest) = tok
        .split_once('#')
        .ok_or_else(|| LineError::NoHash(tok.into()))?;
    if id_s.is_empty() || !id_s.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(LineError::IdNotHex(id_s.into()));
    }
    if rest.contains('#') && !rest.starts_with('#') || rest.contains(':') {
        return Err(LineError::Frame {
            kind: "frame",
            frame: tok.into(),
            why: "CAN XL frames are not supported".into(),
        });
    }
    let raw = match id_s.len() {
        3 | 8 => u32::from_str_radix(id_s, 16).map_err(|cause| LineError::IdParse {
            id: id_s.into(),
            cause,
        })?,
        _ => return Err(LineError::IdLength(id_s.into())),
    };
    let extended = id_s.len() == 8;
    let mut data = [0u8; CANFD_MAX_LEN];
    if extended && raw & CAN_ERR_FLAG != 0 {
        if raw & !(CAN_ERR_FLAG | CAN_ERR_MASK) != 0 {
            return Err(LineError::IdMixedFlags(id_s.into()));
        }
        // python-can writes an FD error frame as `20000080##0…`: the flags
        // nibble is dropped (an error frame is a classic frame in SocketCAN).
        let payload = match rest.strip_prefix('#') {
            Some(fd) => {
                let mut b = fd.bytes();
                b.next()
                    .and_then(hex_nibble)
                    .ok_or_else(|| LineError::NoFlags {
                        kind: "error frame",
                        frame: tok.into(),
                    })?;
                &fd[1..]
            }
            None => rest,
        };
        let n = parse_data(payload, CAN_MAX_LEN, &mut data)?;
        return Ok(Frame::new_error(raw & CAN_ERR_MASK, &data[..n])?);
    }
    if let Some(fd) = rest.strip_prefix('#') {
        let flags = fd
            .bytes()
            .next()
            .and_then(hex_nibble)
            .ok_or_else(|| LineError::NoFlags {
                kind: "CAN FD frame",
                frame: tok.into(),
            })?;
        let n = parse_data(&fd[1..], CANFD_MAX_LEN, &mut data)?;
        return Ok(Frame::new_fd(
            raw,
            extended,
            &data[..n],
            flags & 1 != 0,
            flags & 2 != 0,
        )?);
    }
    if let Some(r) = rest.strip_prefix(['R', 'r']) {
        let (len_s, dlc_s) = match r.split_once('_') {
            Some((l, d)) => (l, Some(d)),
            None => (r, None),
        };
        let mut b = len_s.bytes();
        let bad_len = || LineError::Frame {
            kind: "remote frame",
            frame: tok.into(),
            why: format!("length {len_s:?} is not 0..8"),
        };
        let len = match (b.next(), b.next()) {
            (None, _) => 0,
            (Some(c), None) => hex_nibble(c)
                .map(usize::from)
                .filter(|v| *v <= CAN_MAX_LEN)
                .ok_or_else(bad_len)?,
            _ => return Err(bad_len()),
        };
        let f = Frame::new_remote(raw, extended, len)?;
        return match dlc_s {
            None => Ok(f),
            Some(d) if len == CAN_MAX_LEN => Ok(f.with_raw_dlc(parse_len8_dlc(tok, d)?)?),
            Some(d) => Err(LineError::Frame {
                kind: "remote frame",
                frame: tok.into(),
                why: format!("raw DLC suffix _{d} needs length 8"),
            }),
        };
    }
    let (payload, dlc_s) = match rest.split_once('_') {
        Some((p, d)) => (p, Some(d)),
        None => (rest, None),
    };
    let n = parse_data(payload, CAN_MAX_LEN, &mut data)?;
    let f = Frame::new(raw, extended, &data[..n])?;
    match dlc_s {
        None => Ok(f),
        Some(d) if n == CAN_MAX_LEN => Ok(f.with_raw_dlc(parse_len8_dlc(tok, d)?)?),
        Some(d) => Err(LineError::Frame {
            kind: "frame",
            frame: tok.into(),
            why: format!("raw DLC suffix _{d} needs 8 data bytes"),
        }),
    }
}

/// Parses one line (without the line number; see [`parse_log`]).
pub fn parse_line(line: &str) -> Result<CandumpRecord, LineError> {
    if line.len() > MAX_LINE_LEN {
        return Err(LineError::TooLong);
    }
    let mut t = line.split_ascii_whitespace();
    let (Some(ts), Some(iface), Some(frame)) = (t.next(), t.next(), t.next()) else {
        return Err(LineError::Fields);
    };
    let direction = match t.next() {
        None => None,
        Some("R" | "r") => Some(Direction::Rx),
        Some("T" | "t") => Some(Direction::Tx),
        Some(x) => return Err(LineError::AfterFrame(x.into())),
    };
    if t.next().is_some() {
        return Err(LineError::AfterDirection);
    }
    let ts = parse_timestamp(ts)?;
    let iface = Iface::new(iface)?;
    let frame = parse_frame(frame)?
        .with_timestamp_ns(Some(ts))
        .with_iface(iface);
    Ok(CandumpRecord { frame, direction })
}

fn cut(line: &str) -> String {
    let mut end = line.len().min(MAX_LINE_LEN);
    while !line.is_char_boundary(end) {
        end -= 1;
    }
    line[..end].to_string()
}

/// Parses a whole log; stops at the first bad line.
pub fn parse_log(text: &str) -> Result<Vec<CandumpRecord>, CandumpError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        out.push(parse_line(line).map_err(|reason| CandumpError {
            line_no: i + 1,
            text: cut(line),
            reason: reason.to_string(),
        })?);
    }
    Ok(out)
}

/// Reads records from a buffered reader, one per call; a bad line gives an
/// error and reading goes on with the next line.
pub struct CandumpReader<R> {
    inner: R,
    line_no: usize,
    buf: String,
}

impl<R: BufRead> CandumpReader<R> {
    /// Wraps a reader.
    pub fn new(inner: R) -> Self {
        CandumpReader {
            inner,
            line_no: 0,
            buf: String::new(),
        }
    }
}

impl<R: BufRead> Iterator for CandumpReader<R> {
    type Item = Result<CandumpRecord, CandumpError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            self.buf.clear();
            self.line_no += 1;
            match self.inner.read_line(&mut self.buf) {
                Ok(0) => return None,
                Ok(_) => {}
                Err(e) => {
                    return Some(Err(CandumpError {
                        line_no: self.line_no,
                        text: String::new(),
                        reason: format!("read error: {e}"),
                    }))
                }
            }
            let line = self.buf.trim_end_matches(['\n', '\r']);
            if line.trim().is_empty() {
                continue;
            }
            return Some(parse_line(line).map_err(|reason| CandumpError {
                line_no: self.line_no,
                text: cut(line),
                reason: reason.to_string(),
            }));
        }
    }
}

/// Writes `ID#DATA` as candump does (with `_X` for a raw DLC).
pub fn write_frame(out: &mut impl fmt::Write, f: &Frame) -> fmt::Result {
    if f.is_error() {
        write!(out, "{:08X}#", f.id() | CAN_ERR_FLAG)?;
    } else if f.is_extended() {
        write!(out, "{:08X}#", f.id())?;
    } else {
        write!(out, "{:03X}#", f.id())?;
    }
    if f.is_remote() {
        out.write_char('R')?;
        if !f.is_empty() {
            write!(out, "{:X}", f.len())?;
        }
    } else {
        if f.is_fd() {
            let flags = u8::from(f.brs()) | (u8::from(f.esi()) << 1);
            write!(out, "#{flags:X}")?;
        }
        for b in f.data() {
            write!(out, "{b:02X}")?;
        }
    }
    if let Some(d) = f.len8_dlc() {
        write!(out, "_{d:X}")?;
    }
    Ok(())
}

/// Writes one line `(SEC.USEC) IFACE ID#DATA` (no newline), the interface the
/// frame's own, or `default_iface` when it has none. A frame without a
/// timestamp is written at time 0.
pub fn write_line(out: &mut impl fmt::Write, default_iface: &str, f: &Frame) -> fmt::Result {
    let ts = f.timestamp_ns().unwrap_or(0);
    let iface = if f.iface().is_empty() {
        default_iface
    } else {
        f.iface().as_str()
    };
    write!(
        out,
        "({}.{:06}) {iface} ",
        ts / 1_000_000_000,
        (ts % 1_000_000_000) / 1000
    )?;
    write_frame(out, f)
}

/// One line as a `String` (no newline), with the direction suffix when given.
pub fn format_line(default_iface: &str, f: &Frame, direction: Option<Direction>) -> String {
    let mut s = String::with_capacity(48 + 2 * f.len());
    // Writing to a String cannot fail.
    let _ = write_line(&mut s, default_iface, f);
    match direction {
        Some(Direction::Rx) => s.push_str(" R"),
        Some(Direction::Tx) => s.push_str(" T"),
        None => {}
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    const LOG: &str = "\
(1700000000.123456) can0 123#DEADBEEF
(1700000000.123457) can0 12345678#00
(1700000000.123458) can0 123##1DEADBEEF
(1700000000.123459) vcan1 123#R
(1700000000.123460) can0 123#R4
(1700000000.123461) can0 20000004#0008000000000000
(1700000000.123462) can0 7FF#
(1700000000.123463) can0 00000001##3
(1700000000.123464) can0 120##0000102030405060708090A0B
(1700000000.123465) can0 123#R7 R
(1700000000.123466) vcan2 123#R8_9 T
(1700000000.123467) can0 123#1122334455667788_E
(1700000000.123468) can1 12345678#DEADBEEF T
";

    #[test]
    fn parse_known_lines() {
        let r = parse_log(LOG).unwrap();
        assert_eq!(r.len(), 13);
        assert_eq!(r[0].frame.iface().as_str(), "can0");
        assert_eq!(
            r[0].frame,
            Frame::new(0x123, false, &[0xDE, 0xAD, 0xBE, 0xEF]).unwrap()
        );
        assert_eq!(r[0].frame.timestamp_ns(), Some(1_700_000_000_123_456_000));
        assert_eq!(r[1].frame, Frame::new(0x1234_5678, true, &[0]).unwrap());
        assert_eq!(
            r[2].frame,
            Frame::new_fd(0x123, false, &[0xDE, 0xAD, 0xBE, 0xEF], true, false).unwrap()
        );
        assert_eq!(r[3].frame.iface().as_str(), "vcan1");
        assert_eq!(r[3].frame, Frame::new_remote(0x123, false, 0).unwrap());
        assert_eq!(r[4].frame, Frame::new_remote(0x123, false, 4).unwrap());
        assert!(r[5].frame.is_error());
        assert_eq!(r[5].frame.id(), 4);
        assert!(r[6].frame.data().is_empty());
        assert!(r[7].frame.brs() && r[7].frame.esi() && r[7].frame.is_fd());
        assert_eq!(r[8].frame.len(), 12);
    }

    #[test]
    fn format_round_trip() {
        for (i, line) in LOG.lines().enumerate() {
            let rec = parse_line(line).unwrap();
            assert_eq!(
                format_line("x", &rec.frame, rec.direction),
                line,
                "line {}",
                i + 1
            );
        }
    }

    /// The defects of issue 8, each a line another tool writes.
    #[test]
    fn lines_other_tools_write() {
        // candump -L -x and python-can's CanutilsLogWriter: direction suffix.
        let r = parse_line("(1700000000.000001) can0 123#DEADBEEF R").unwrap();
        assert_eq!(r.direction, Some(Direction::Rx));
        assert_eq!(r.frame.data(), &[0xDE, 0xAD, 0xBE, 0xEF]);
        let r = parse_line("(1.000000) vcan0 123#R T").unwrap();
        assert_eq!(r.direction, Some(Direction::Tx));
        assert!(r.frame.is_remote());
        // A remote frame keeps its DLC.
        let r = parse_line("(1.0) can0 123#R7").unwrap();
        assert_eq!((r.frame.len(), r.frame.dlc()), (7, 7));
        assert_eq!(
            format_line("can0", &r.frame, None),
            "(1.000000) can0 123#R7"
        );
        // Raw DLC (lib.h): remote and data.
        let r = parse_line("(1.0) can0 123#R8_9").unwrap();
        assert_eq!((r.frame.len(), r.frame.dlc()), (8, 9));
        let r = parse_line("(1.0) can0 123#1122334455667788_E").unwrap();
        assert_eq!((r.frame.len(), r.frame.dlc()), (8, 14));
        // python-can's FD error frame.
        let r = parse_line("(1.0) can0 20000080##0").unwrap();
        assert!(r.frame.is_error());
        assert_eq!(r.frame.id(), 0x80);
        // lib.h's error frame example: CAN_ERR_FLAG with other class bits.
        let r = parse_line("(1.0) can0 32345678#112233").unwrap();
        assert!(r.frame.is_error());
        assert_eq!(r.frame.id(), 0x1234_5678);
        // lib.h's lower-case remote and dotted data.
        assert!(parse_line("(1.0) can0 7A1#r").unwrap().frame.is_remote());
        let r = parse_line("(1.0) can0 123#11.2233.44556677.88").unwrap();
        assert_eq!(r.frame.len(), 8);
        // Each frame keeps its interface.
        let r = parse_line("(1.0) vcan7 123#00").unwrap();
        assert_eq!(
            format_line("can0", &r.frame, None),
            "(1.000000) vcan7 123#00"
        );
    }

    #[test]
    fn lenient_inputs() {
        let r = parse_line("(1.5) can0 123#11.22.33").unwrap();
        assert_eq!(r.frame.data(), &[0x11, 0x22, 0x33]);
        assert_eq!(r.frame.timestamp_ns(), Some(1_500_000_000));
        let r = parse_line("(2.000001) can0 123#0102030405060708_C").unwrap();
        assert_eq!(r.frame.len(), 8);
        let r = parse_line("(3) can0 7bc#ff").unwrap();
        assert_eq!(r.frame.id(), 0x7BC);
    }

    #[test]
    fn errors_name_line_and_text() {
        let text = "(1.0) can0 123#00\n\n(x) can0 123#00\n";
        let e = parse_log(text).unwrap_err();
        assert_eq!(e.line_no, 3);
        assert_eq!(e.text, "(x) can0 123#00");
        assert!(e.to_string().contains("line 3"));
        for bad in [
            "(1.0) can0",
            "(1.0) can0 123",
            "(1.0) can0 12#00",
            "(1.0) can0 123#0",
            "(1.0) can0 123#GG",
            "(1.0) can0 123#000102030405060708",
            "(1.0) can0 123##",
            "(1.0) can0 123##1000102030405060708090A",
            "(1.0) can0 123#R9",
            "(1.0) can0 123#0102_C",
            "(1.0) can0 123#00 extra",
            "(1.0) can0 123#00 R R",
            "(1.0) can0 123#R8_8",
            "(1.0) can0 123#R7_9",
            "(1.0) can0 123##1R",
            "(1.0) can0 123#0102030405060708_G",
            "(1.0) a-very-long-interface 123#00",
            "(1.0) can0 123#0102030405060708_9A",
            "1.0 can0 123#00",
            "(1.0.0) can0 123#00",
            "(1.0) can0 800#00",
            "(1.0) can0 4FFFFFFF#00",
        ] {
            let e = parse_log(bad).unwrap_err();
            assert_eq!((e.line_no, e.text.as_str()), (1, bad), "{e}");
        }
    }

    #[test]
    fn reader_continues_after_errors() {
        let text = "(1.0) can0 123#00\nbad\n(2.0) can0 124#01\n";
        let items: Vec<_> = CandumpReader::new(text.as_bytes()).collect();
        assert_eq!(items.len(), 3);
        assert!(items[0].is_ok());
        assert_eq!(items[1].as_ref().unwrap_err().line_no, 2);
        assert_eq!(items[2].as_ref().unwrap().frame.id(), 0x124);
    }
}
