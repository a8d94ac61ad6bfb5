//! The socketcand ASCII protocol, as python-can 4.6's `socketcand` interface
//! speaks it (SPEC §8): splitting a TCP byte stream into `< … >` segments,
//! parsing them, and formatting the ones we send.
//!
//! | direction | text |
//! |---|---|
//! | server → client | `< hi >`, `< ok >`, `< echo >`, `< error TEXT >` |
//! | client → server | `< open CHANNEL >`, `< rawmode >`, `< echo >` |
//! | server → client | `< frame ID SEC.USEC DATA >`: ID hex, 3 digits for 11-bit, 8 for 29-bit; DATA the payload as one run of hex digits (`DEADBEEF`, empty for no data) |
//! | client → server | `< send ID DLC B0 B1 … >`: ID as above, DLC hex, each byte hex without zero padding (`a`, not `0a`) |
//!
//! An identifier of at most 3 hex digits is a standard (11-bit) one, a longer
//! one extended (python-can: `is_extended = len(id) != 3`). Parsing is
//! lenient where python-can is (upper/lower case, padded or unpadded bytes,
//! DATA as one run or as separate bytes) and strict about everything else;
//! every error carries the segment's text.
//!
//! Nothing here allocates on the success path: [`Segmenter`] hands out
//! slices of its own buffer and [`LineBuf`] formats on the stack.

use std::fmt::{self, Write as _};

use crate::frame::{Frame, CAN_MAX_LEN, EXTENDED_ID_MAX, STANDARD_ID_MAX};

/// Longest segment accepted (python-can itself gives up at 200 characters).
pub const MAX_SEGMENT: usize = 512;

/// A malformed or unexpected socketcand segment.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{reason} in socketcand segment {text:?}")]
pub struct ProtoError {
    /// What is wrong.
    pub reason: String,
    /// The segment (or stray bytes) as received, cut to [`MAX_SEGMENT`] bytes.
    pub text: String,
}

impl ProtoError {
    fn new(reason: impl Into<String>, text: &str) -> Self {
        let mut end = text.len().min(MAX_SEGMENT);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        ProtoError {
            reason: reason.into(),
            text: text[..end].to_string(),
        }
    }
}

/// Splits a byte stream into `< … >` segments, however the bytes were cut
/// into reads. Bytes outside segments that are not whitespace are reported
/// once as an error and skipped.
#[derive(Debug)]
pub struct Segmenter {
    buf: Vec<u8>,
    start: usize,
}

impl Default for Segmenter {
    fn default() -> Self {
        Self::new()
    }
}

impl Segmenter {
    /// An empty segmenter.
    pub fn new() -> Self {
        Segmenter {
            buf: Vec::with_capacity(4 * MAX_SEGMENT),
            start: 0,
        }
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 && (self.start == self.buf.len() || self.start >= self.buf.len() / 2) {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes waiting that are not yet a complete segment.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.start
    }

    /// The next complete segment (`< … >` inclusive), an error for stray or
    /// overlong data, or `None` when more bytes are needed.
    pub fn next_segment(&mut self) -> Option<Result<&str, ProtoError>> {
        let rest = &self.buf[self.start..];
        // Skip whitespace between segments.
        let skip = rest
            .iter()
            .position(|b| !b.is_ascii_whitespace())
            .unwrap_or(rest.len());
        self.start += skip;
        let rest = &self.buf[self.start..];
        if rest.is_empty() {
            return None;
        }
        if rest[0] != b'<' {
            // Stray bytes up to the next '<' (or all of them).
            let n = rest.iter().position(|b| *b == b'<').unwrap_or(rest.len());
            let text = String::from_utf8_lossy(&rest[..n]).into_owned();
            self.start += n;
            return Some(Err(ProtoError::new("data outside < > (discarded)", &text)));
        }
        // rest[0] == '<': find the closing '>' (or a new '<' first).
        let close = rest[1..].iter().position(|b| *b == b'>' || *b == b'<');
        match close {
            None => {
                if rest.len() > MAX_SEGMENT {
                    let text = String::from_utf8_lossy(rest).into_owned();
                    self.start = self.buf.len();
                    return Some(Err(ProtoError::new(
                        format!("no closing > within {MAX_SEGMENT} bytes (discarded)"),
                        &text,
                    )));
                }
                None
            }
            Some(i) => {
                let end = i + 1; // index of '>' or '<' in rest
                if rest[end] == b'<' {
                    let text = String::from_utf8_lossy(&rest[..end]).into_owned();
                    self.start += end;
                    return Some(Err(ProtoError::new(
                        "segment not closed before the next < (discarded)",
                        &text,
                    )));
                }
                let s = self.start;
                self.start += end + 1;
                let seg = &self.buf[s..s + end + 1];
                Some(std::str::from_utf8(seg).map_err(|_| {
                    ProtoError::new("segment is not ASCII", &String::from_utf8_lossy(seg))
                }))
            }
        }
    }
}

/// One parsed segment.
#[derive(Debug, Clone, PartialEq)]
pub enum Message<'a> {
    /// `< hi >`: the server's greeting.
    Hi,
    /// `< ok >`
    Ok,
    /// `< echo >`
    Echo,
    /// `< open CHANNEL >`
    Open(&'a str),
    /// `< rawmode >`
    RawMode,
    /// `< frame … >` (server → client), timestamp set from `SEC.USEC`.
    Frame(Frame),
    /// `< send … >` (client → server), no timestamp.
    Send(Frame),
    /// `< error ID SEC.USEC … >`: an error frame.
    ErrorFrame(Frame),
    /// `< error TEXT >`: the server refused something.
    Error(&'a str),
    /// Any other command word, with the whole inner text.
    Other(&'a str),
}

/// Parses one segment (`< … >` inclusive, as [`Segmenter`] returns it).
pub fn parse(segment: &str) -> Result<Message<'_>, ProtoError> {
    let inner = segment
        .strip_prefix('<')
        .and_then(|s| s.strip_suffix('>'))
        .ok_or_else(|| ProtoError::new("not enclosed in < >", segment))?
        .trim();
    let mut tokens = inner.split_ascii_whitespace();
    let cmd = tokens
        .next()
        .ok_or_else(|| ProtoError::new("empty segment", segment))?;
    let after_cmd = inner[cmd.len()..].trim_start();
    match cmd {
        "hi" => Ok(Message::Hi),
        "ok" => Ok(Message::Ok),
        "echo" => Ok(Message::Echo),
        "rawmode" => Ok(Message::RawMode),
        "open" => {
            let ch = tokens
                .next()
                .ok_or_else(|| ProtoError::new("open without a channel name", segment))?;
            if tokens.next().is_some() {
                return Err(ProtoError::new("open takes one channel name", segment));
            }
            Ok(Message::Open(ch))
        }
        "frame" => parse_frame(tokens, segment).map(Message::Frame),
        "send" => parse_send(tokens, segment).map(Message::Send),
        "error" => {
            let mut t = after_cmd.split_ascii_whitespace();
            let id = t.next().and_then(|s| parse_id(s).ok());
            let ts = t.next().and_then(parse_timestamp);
            match (id, ts) {
                (Some((id, _)), Some(ts)) if !after_cmd.is_empty() => {
                    let f = Frame::new_error(id & EXTENDED_ID_MAX, &[])
                        .map_err(|e| ProtoError::new(e.to_string(), segment))?
                        .with_timestamp_ns(Some(ts));
                    Ok(Message::ErrorFrame(f))
                }
                _ => Ok(Message::Error(after_cmd)),
            }
        }
        _ => Ok(Message::Other(inner)),
    }
}

/// Why an identifier token is not a CAN identifier.
#[derive(Debug, thiserror::Error)]
enum IdError {
    #[error("bad identifier {0:?} (expected 3 or 8 hex digits)")]
    Form(String),
    #[error("identifier {tok} does not fit in {bits} bits")]
    Range { tok: String, bits: u32 },
}

fn parse_id(tok: &str) -> Result<(u32, bool), IdError> {
    if tok.is_empty() || tok.len() > 8 || !tok.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(IdError::Form(tok.to_string()));
    }
    // At most 8 hex digits: always fits in a u32.
    let id = u32::from_str_radix(tok, 16).map_err(|_| IdError::Form(tok.to_string()))?;
    let extended = tok.len() > 3;
    let max = if extended {
        EXTENDED_ID_MAX
    } else {
        STANDARD_ID_MAX
    };
    if id > max {
        return Err(IdError::Range {
            tok: tok.to_string(),
            bits: if extended { 29 } else { 11 },
        });
    }
    Ok((id, extended))
}

/// `SEC.USEC` (any number of fraction digits, at most 9 used) → ns.
fn parse_timestamp(tok: &str) -> Option<u64> {
    let (sec, frac) = tok.split_once('.').unwrap_or((tok, ""));
    if sec.is_empty() || !sec.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    if !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let sec: u64 = sec.parse().ok()?;
    let mut ns: u64 = 0;
    for (i, b) in frac.bytes().take(9).enumerate() {
        ns += u64::from(b - b'0') * 10u64.pow(8 - i as u32);
    }
    sec.checked_mul(1_000_000_000)?.checked_add(ns)
}

use crate::candump::hex_nibble;

/// The identifier token that opens a `< frame … >` or `< send … >` (`what`), parsed.
fn take_id<'a>(
    tokens: &mut impl Iterator<Item = &'a str>,
    what: &str,
    segment: &str,
) -> Result<(u32, bool), ProtoError> {
    let tok = tokens
        .next()
        .ok_or_else(|| ProtoError::new(format!("{what} without an identifier"), segment))?;
    parse_id(tok).map_err(|e| ProtoError::new(e.to_string(), segment))
}

fn parse_frame<'a>(
    mut tokens: impl Iterator<Item = &'a str>,
    segment: &str,
) -> Result<Frame, ProtoError> {
    let err = |r: String| ProtoError::new(r, segment);
    let (id, extended) = take_id(&mut tokens, "frame", segment)?;
    let ts_tok = tokens
        .next()
        .ok_or_else(|| err("frame without a timestamp".into()))?;
    let ts = parse_timestamp(ts_tok)
        .ok_or_else(|| err(format!("bad timestamp {ts_tok:?} (expected SEC.USEC)")))?;
    let mut data = [0u8; CAN_MAX_LEN];
    let mut n = 0usize;
    for tok in tokens {
        let bytes = tok.as_bytes();
        if !bytes.len().is_multiple_of(2) {
            return Err(err(format!("odd number of hex digits in data {tok:?}")));
        }
        for pair in bytes.chunks_exact(2) {
            let (Some(h), Some(l)) = (hex_nibble(pair[0]), hex_nibble(pair[1])) else {
                return Err(err(format!("bad hex data {tok:?}")));
            };
            if n >= CAN_MAX_LEN {
                return Err(err("more than 8 data bytes".into()));
            }
            data[n] = (h << 4) | l;
            n += 1;
        }
    }
    Frame::new(id, extended, &data[..n])
        .map(|f| f.with_timestamp_ns(Some(ts)))
        .map_err(|e| err(e.to_string()))
}

fn parse_send<'a>(
    mut tokens: impl Iterator<Item = &'a str>,
    segment: &str,
) -> Result<Frame, ProtoError> {
    let err = |r: String| ProtoError::new(r, segment);
    let (id, extended) = take_id(&mut tokens, "send", segment)?;
    let dlc_tok = tokens
        .next()
        .ok_or_else(|| err("send without a DLC".into()))?;
    let dlc = if dlc_tok.len() <= 2 && dlc_tok.bytes().all(|b| b.is_ascii_hexdigit()) {
        usize::from_str_radix(dlc_tok, 16).map_err(|e| err(format!("bad DLC {dlc_tok:?}: {e}")))?
    } else {
        return Err(err(format!("bad DLC {dlc_tok:?} (expected hex 0..8)")));
    };
    if dlc > CAN_MAX_LEN {
        return Err(err(format!("DLC {dlc} is more than 8")));
    }
    let mut data = [0u8; CAN_MAX_LEN];
    let mut n = 0usize;
    for tok in tokens {
        let v = if tok.len() <= 2 {
            tok.bytes()
                .try_fold(0u8, |acc, b| hex_nibble(b).map(|x| (acc << 4) | x))
        } else {
            None
        };
        let Some(v) = v else {
            return Err(err(format!(
                "bad data byte {tok:?} (expected 1 or 2 hex digits)"
            )));
        };
        if n >= dlc {
            return Err(err(format!("more data bytes than DLC {dlc}")));
        }
        data[n] = v;
        n += 1;
    }
    if n != dlc {
        return Err(err(format!("DLC {dlc} but {n} data bytes")));
    }
    Frame::new(id, extended, &data[..n]).map_err(|e| err(e.to_string()))
}

/// A fixed-capacity text buffer for one segment (no allocation).
#[derive(Clone)]
pub struct LineBuf {
    buf: [u8; 256],
    len: usize,
}

impl Default for LineBuf {
    fn default() -> Self {
        LineBuf {
            buf: [0; 256],
            len: 0,
        }
    }
}

impl LineBuf {
    /// An empty buffer.
    pub fn new() -> Self {
        Self::default()
    }
    /// The text written so far.
    pub fn as_str(&self) -> &str {
        // Only `write_str` fills the buffer, with whole `&str`s.
        std::str::from_utf8(&self.buf[..self.len]).unwrap_or("")
    }
    /// The bytes written so far.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }
    /// Empties the buffer.
    pub fn clear(&mut self) {
        self.len = 0;
    }
}

impl fmt::Write for LineBuf {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let end = self.len + s.len();
        if end > self.buf.len() {
            return Err(fmt::Error);
        }
        self.buf[self.len..end].copy_from_slice(s.as_bytes());
        self.len = end;
        Ok(())
    }
}

/// Why a frame cannot be said in socketcand's raw mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FormatError {
    /// CAN FD, remote and error frames have no `< send >` / `< frame >` form.
    #[error("socketcand raw mode carries only classic data frames")]
    Unsupported,
    /// Out of buffer space (cannot happen for valid frames).
    #[error("segment does not fit in the buffer")]
    Overflow,
}

fn write_id(out: &mut LineBuf, f: &Frame) -> fmt::Result {
    if f.is_extended() {
        write!(out, "{:08X}", f.id())
    } else {
        write!(out, "{:03X}", f.id())
    }
}

/// Formats `< send ID DLC B0 … >` exactly as python-can does: ID upper-case
/// hex (3 or 8 digits), DLC upper-case hex, bytes lower-case hex unpadded,
/// one space between tokens (and two before `>` for an empty payload).
pub fn format_send(f: &Frame, out: &mut LineBuf) -> Result<(), FormatError> {
    if f.is_fd() || f.is_remote() || f.is_error() {
        return Err(FormatError::Unsupported);
    }
    out.clear();
    (|| -> fmt::Result {
        out.write_str("< send ")?;
        write_id(out, f)?;
        write!(out, " {:X} ", f.len())?;
        for (i, b) in f.data().iter().enumerate() {
            if i > 0 {
                out.write_char(' ')?;
            }
            write!(out, "{b:x}")?;
        }
        out.write_str(" >")
    })()
    .map_err(|_| FormatError::Overflow)
}

/// Formats `< frame ID SEC.USEC DATA >` as socketcand does: ID upper-case
/// hex (3 or 8 digits), time with 6 fraction digits, DATA upper-case hex
/// bytes run together (empty for no data). Error frames become
/// `< error ID SEC.USEC >`.
pub fn format_frame(f: &Frame, timestamp_ns: u64, out: &mut LineBuf) -> Result<(), FormatError> {
    if f.is_fd() || f.is_remote() {
        return Err(FormatError::Unsupported);
    }
    out.clear();
    let sec = timestamp_ns / 1_000_000_000;
    let usec = (timestamp_ns % 1_000_000_000) / 1000;
    (|| -> fmt::Result {
        if f.is_error() {
            write!(out, "< error {:08X} {sec}.{usec:06} >", f.id())?;
            return Ok(());
        }
        out.write_str("< frame ")?;
        write_id(out, f)?;
        write!(out, " {sec}.{usec:06} ")?;
        for b in f.data() {
            write!(out, "{b:02X}")?;
        }
        out.write_str(" >")
    })()
    .map_err(|_| FormatError::Overflow)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    fn segs(s: &mut Segmenter) -> Vec<Result<String, ProtoError>> {
        let mut v = vec![];
        while let Some(r) = s.next_segment() {
            v.push(r.map(str::to_string));
        }
        v
    }

    #[test]
    fn segments_split_across_reads() {
        let stream = b"< hi >< ok >\n< frame 123 1.000001 DEAD >  < frame 12345678 2.5  >";
        for cut in 0..stream.len() {
            let mut s = Segmenter::new();
            let mut out = vec![];
            s.push(&stream[..cut]);
            out.extend(segs(&mut s));
            s.push(&stream[cut..]);
            out.extend(segs(&mut s));
            let out: Vec<String> = out.into_iter().map(Result::unwrap).collect();
            assert_eq!(
                out,
                [
                    "< hi >",
                    "< ok >",
                    "< frame 123 1.000001 DEAD >",
                    "< frame 12345678 2.5  >"
                ],
                "cut at {cut}"
            );
            assert_eq!(s.pending(), 0);
        }
    }

    #[test]
    fn byte_by_byte() {
        let stream = b"< send 123 2 a ff >< send 1FFFFFFF 0  >";
        let mut s = Segmenter::new();
        let mut out = vec![];
        for b in stream {
            s.push(std::slice::from_ref(b));
            out.extend(segs(&mut s));
        }
        assert_eq!(out.len(), 2);
        let f = match parse(out[0].as_ref().unwrap()).unwrap() {
            Message::Send(f) => f,
            m => panic!("{m:?}"),
        };
        assert_eq!(f, Frame::new(0x123, false, &[0x0a, 0xff]).unwrap());
        let f = match parse(out[1].as_ref().unwrap()).unwrap() {
            Message::Send(f) => f,
            m => panic!("{m:?}"),
        };
        assert_eq!(f, Frame::new(0x1FFF_FFFF, true, &[]).unwrap());
    }

    #[test]
    fn garbage_and_overlong_are_errors_not_panics() {
        let mut s = Segmenter::new();
        s.push(b"junk< ok >< half < hi >");
        let out = segs(&mut s);
        assert_eq!(out.len(), 4);
        assert!(out[0].as_ref().unwrap_err().text.contains("junk"));
        assert_eq!(out[1].as_ref().unwrap(), "< ok >");
        assert!(out[2].as_ref().unwrap_err().text.contains("half"));
        assert_eq!(out[3].as_ref().unwrap(), "< hi >");
        let mut s = Segmenter::new();
        s.push(b"<");
        s.push(&[b'x'; MAX_SEGMENT + 10]);
        let out = segs(&mut s);
        assert_eq!(out.len(), 1);
        assert!(out[0].is_err());
        s.push(b"< ok >");
        assert_eq!(segs(&mut s)[0].as_ref().unwrap(), "< ok >");
        let mut s = Segmenter::new();
        s.push(b"< \xff\xfe >");
        assert!(segs(&mut s)[0].is_err());
    }

    #[test]
    fn parse_messages() {
        assert_eq!(parse("< hi >").unwrap(), Message::Hi);
        assert_eq!(parse("< ok >").unwrap(), Message::Ok);
        assert_eq!(parse("< open can0 >").unwrap(), Message::Open("can0"));
        assert_eq!(parse("< rawmode >").unwrap(), Message::RawMode);
        assert_eq!(
            parse("< error could not open bus >").unwrap(),
            Message::Error("could not open bus")
        );
        assert!(matches!(
            parse("< error 00000004 12.5 >").unwrap(),
            Message::ErrorFrame(f) if f.is_error() && f.id() == 4
        ));
        assert_eq!(parse("< bcmmode >").unwrap(), Message::Other("bcmmode"));
        let Message::Frame(f) = parse("< frame 7A0 1700000000.123456 0102030405060708 >").unwrap()
        else {
            panic!()
        };
        assert_eq!(f.id(), 0x7A0);
        assert!(!f.is_extended());
        assert_eq!(f.data(), &[1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!(f.timestamp_ns(), Some(1_700_000_000_123_456_000));
        let Message::Frame(f) = parse("< frame 00000123 0.5 aa bb >").unwrap() else {
            panic!()
        };
        assert!(f.is_extended());
        assert_eq!(f.data(), &[0xaa, 0xbb]);
        let Message::Frame(f) = parse("< frame 123 3.000000  >").unwrap() else {
            panic!()
        };
        assert!(f.data().is_empty());
    }

    #[test]
    fn bad_tokens_name_the_segment() {
        for bad in [
            "< frame >",
            "< frame XYZ 1.0 00 >",
            "< frame 800 1.0 00 >",
            "< frame 123 abc 00 >",
            "< frame 123 1.0 0 >",
            "< frame 123 1.0 zz >",
            "< frame 123 1.0 000102030405060708 >",
            "< frame 123456789 1.0 >",
            "< send 123 >",
            "< send 123 2 1 >",
            "< send 123 1 1 2 >",
            "< send 123 9 1 2 3 4 5 6 7 8 9 >",
            "< send 123 x >",
            "< send 123 1 100 >",
            "< send 123 1 g >",
            "< send 20000000 0 >",
            "< open >",
            "< open a b >",
            "<  >",
            "< hi",
        ] {
            let e = parse(bad).unwrap_err();
            assert_eq!(e.text, bad, "{e}");
            assert!(e.to_string().contains(bad));
        }
    }

    #[test]
    fn format_like_python_can() {
        let mut b = LineBuf::new();
        format_send(
            &Frame::new(0x123, false, &[0xDE, 0x0A, 0x00]).unwrap(),
            &mut b,
        )
        .unwrap();
        assert_eq!(b.as_str(), "< send 123 3 de a 0 >");
        format_send(&Frame::new(0x1ABCDEF, true, &[]).unwrap(), &mut b).unwrap();
        assert_eq!(b.as_str(), "< send 01ABCDEF 0  >");
        format_send(&Frame::new(0x1, false, &[0xff; 8]).unwrap(), &mut b).unwrap();
        assert_eq!(b.as_str(), "< send 001 8 ff ff ff ff ff ff ff ff >");
        assert_eq!(
            format_send(
                &Frame::new_fd(1, false, &[0; 12], true, false).unwrap(),
                &mut b
            ),
            Err(FormatError::Unsupported)
        );
        format_frame(
            &Frame::new(0x120, false, &[0xDE, 0xAD]).unwrap(),
            1_700_000_000_123_456_789,
            &mut b,
        )
        .unwrap();
        assert_eq!(b.as_str(), "< frame 120 1700000000.123456 DEAD >");
        format_frame(
            &Frame::new(0x12345, true, &[]).unwrap(),
            5_000_001_000,
            &mut b,
        )
        .unwrap();
        assert_eq!(b.as_str(), "< frame 00012345 5.000001  >");
    }

    #[test]
    fn format_parse_round_trip() {
        let mut b = LineBuf::new();
        for (id, ext) in [
            (0u32, false),
            (0x7FF, false),
            (0, true),
            (0x1FFF_FFFF, true),
        ] {
            for len in 0..=8usize {
                let data: Vec<u8> = (0..len as u8).map(|i| i.wrapping_mul(37)).collect();
                let f = Frame::new(id, ext, &data).unwrap();
                format_send(&f, &mut b).unwrap();
                assert_eq!(parse(b.as_str()).unwrap(), Message::Send(f));
                format_frame(&f, 42_000_001_000, &mut b).unwrap();
                let Message::Frame(g) = parse(b.as_str()).unwrap() else {
                    panic!()
                };
                assert_eq!(g, f);
                assert_eq!(g.timestamp_ns(), Some(42_000_001_000));
            }
        }
    }
}
