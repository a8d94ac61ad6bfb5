//! The DBC codec: a DBC file parsed by [`can_dbc`], compiled into validated
//! [`MessageDef`]s and [`SignalDef`]s that encode and decode payloads.
//!
//! This is the one codec of the workspace: the recorder loads its DBC
//! [strictly](LoadMode::Strict) (anything it cannot use is an error before the
//! machine moves), analysis [leniently](LoadMode::Lenient) (what it cannot use is
//! dropped with a [`DbcWarning`] and the rest still decodes). No frame of the
//! machine is coded by hand: another machine needs only another DBC (SPEC §8).
//!
//! Signal kinds, as cantools reads them: Intel (`@1`, little endian: the start
//! bit is the LSB) and Motorola (`@0`, big endian: the start bit is the MSB in
//! the DBC's sawtooth numbering) layouts; unsigned (`+`) and two's-complement
//! signed (`-`) integers of 1..=64 bits; IEEE float32/64 (`SIG_VALTYPE_` 1/2);
//! `physical = raw * factor + offset`; `[min|max]` (no range when both are 0);
//! value tables (`VAL_`); simple multiplexing (`M` / `mN`) and extended
//! multiplexing (`SG_MUL_VAL_` ranges, multiplexors that are themselves
//! multiplexed, `mNM`): a multiplexed signal is present when its multiplexor is
//! present and the multiplexor's raw value lies in one of its ranges.
//!
//! Text: UTF-8 (a byte-order mark is skipped); anything that is not valid UTF-8
//! is read as Windows-1252, the encoding cantools uses for DBC files by default
//! ([`decode_text`]). The parser is third-party code run on outside input: a panic
//! in it is caught and reported as [`DbcError::ParserPanic`], never a crash.
//!
//! Bits are moved a window at a time (the bytes a signal spans, as one integer),
//! not bit by bit; decoding never allocates ([`Decoded`] reads signals lazily).

use std::borrow::Cow;
use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use can_dbc::{
    ByteOrder as DbcByteOrder, MessageId, MultiplexIndicator, NumericValue,
    SignalExtendedValueType, ValueType,
};

use crate::frame::{is_valid_fd_len, Frame, FrameError, CANFD_MAX_LEN, STANDARD_ID_MAX};

/// Errors loading a DBC file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DbcError {
    /// The file could not be read.
    #[error("cannot read DBC file {path}: {cause}")]
    Io {
        /// The path as given.
        path: String,
        /// The OS error (in the message, so not also a `source()`).
        cause: std::io::Error,
    },
    /// The DBC parser rejected the text.
    #[error("cannot parse DBC {origin}: {message}")]
    Parse {
        /// The file path, or "text" for in-memory text.
        origin: String,
        /// The parser's message (with line and column where it gives them).
        message: String,
    },
    /// The DBC parser panicked on the text (reported, not propagated).
    #[error("cannot parse DBC {origin}: the DBC parser failed on this text (internal panic)")]
    ParserPanic {
        /// The file path, or "text".
        origin: String,
    },
    /// The DBC parses but describes something this codec cannot use.
    #[error("DBC {origin}: message {message}: {reason}")]
    Invalid {
        /// The file path, or "text".
        origin: String,
        /// The message (and signal) concerned.
        message: String,
        /// What is wrong.
        reason: String,
    },
}

/// Something a [lenient](LoadMode::Lenient) load dropped, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DbcWarning {
    /// The message (and signal) concerned.
    pub message: String,
    /// What is wrong, and what was dropped.
    pub reason: String,
}

impl fmt::Display for DbcWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "message {}: {}", self.message, self.reason)
    }
}

/// How strictly a DBC is checked when loaded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoadMode {
    /// Every message and signal must be usable; the first that is not is an
    /// error (the recorder).
    Strict,
    /// Messages and signals that cannot be used are dropped, each with a
    /// [`DbcWarning`] (analysis of logs whose DBC came from elsewhere).
    Lenient,
}

/// A signal definition that cannot be used (see [`SignalDef::new`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("signal {signal}: {reason}")]
pub struct LayoutError {
    /// The signal.
    pub signal: String,
    /// What is wrong.
    pub reason: String,
}

/// Errors encoding or decoding a payload.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CodecError {
    /// No message with this name in the DBC.
    #[error("no message named {0:?} in the DBC")]
    UnknownMessage(String),
    /// No signal with this name in the message.
    #[error("message {message} has no signal named {signal:?}")]
    UnknownSignal {
        /// The message.
        message: String,
        /// The signal asked for.
        signal: String,
    },
    /// The payload is shorter than the DBC's message size.
    #[error("message {message} needs {need} data bytes, the frame has {got}")]
    ShortFrame {
        /// The message.
        message: String,
        /// Bytes the DBC declares.
        need: usize,
        /// Bytes received.
        got: usize,
    },
    /// A value to encode is NaN or infinite.
    #[error("signal {signal}: value {value} is not finite")]
    NonFinite {
        /// The signal.
        signal: String,
        /// The value.
        value: f64,
    },
    /// A value to encode lies outside the signal's `[min|max]`.
    #[error("signal {signal}: value {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// The signal.
        signal: String,
        /// The value.
        value: f64,
        /// DBC minimum.
        min: f64,
        /// DBC maximum.
        max: f64,
    },
    /// A value's raw encoding does not fit in the signal's bits.
    #[error("signal {signal}: value {value} does not fit in {bits} bits")]
    Overflow {
        /// The signal.
        signal: String,
        /// The value.
        value: f64,
        /// Signal width.
        bits: u16,
    },
    /// The output buffer is too small for the message.
    #[error("message {message}: output buffer of {got} bytes, need {need}")]
    BufferTooSmall {
        /// The message.
        message: String,
        /// Bytes needed.
        need: usize,
        /// Bytes given.
        got: usize,
    },
    /// The encoded payload could not become a frame.
    #[error(transparent)]
    Frame(#[from] FrameError),
}

/// The text encoding a DBC file was read in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextEncoding {
    /// UTF-8 (or plain ASCII), with or without a byte-order mark.
    Utf8,
    /// Windows-1252 (a superset of Latin-1's printable range), cantools' default
    /// for DBC files.
    Windows1252,
}

/// DBC bytes as text: UTF-8 when they are valid UTF-8 (a leading byte-order
/// mark removed), else Windows-1252. Every byte sequence decodes.
pub fn decode_text(bytes: &[u8]) -> (Cow<'_, str>, TextEncoding) {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    match std::str::from_utf8(bytes) {
        Ok(s) => (Cow::Borrowed(s), TextEncoding::Utf8),
        Err(_) => {
            let (text, _, _) = encoding_rs::WINDOWS_1252.decode(bytes);
            (text, TextEncoding::Windows1252)
        }
    }
}

/// Bit layout of a signal in the payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    /// Intel, `@1`: start bit is the LSB, bits ascend.
    LittleEndian,
    /// Motorola, `@0`: start bit is the MSB (sawtooth numbering).
    BigEndian,
}

/// How the raw bits of a signal are read as a number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValueKind {
    /// Unsigned integer (`+`).
    Unsigned,
    /// Two's-complement signed integer (`-`).
    Signed,
    /// IEEE 754 binary32 (`SIG_VALTYPE_ … : 1`), 32 bits.
    Float32,
    /// IEEE 754 binary64 (`SIG_VALTYPE_ … : 2`), 64 bits.
    Float64,
}

/// Multiplexing role of a signal, as its DBC indicator says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Multiplex {
    /// Always present (no indicator).
    Plain,
    /// A multiplexor switch present in every frame (`M`).
    Multiplexor,
    /// Present when its multiplexor's raw value is this (`mN`), or in its
    /// `SG_MUL_VAL_` ranges when the DBC gives them.
    Multiplexed(u64),
    /// A multiplexor that is itself multiplexed (`mNM`, extended multiplexing).
    MultiplexedMultiplexor(u64),
}

/// When a multiplexed signal is present: its multiplexor (an index into the
/// message's signals) has a raw value in one of `ranges` (inclusive).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MuxCondition {
    /// Index of the multiplexor signal in [`MessageDef::signals`].
    pub multiplexor: usize,
    /// Inclusive ranges of the multiplexor's raw value.
    pub ranges: Vec<(u64, u64)>,
}

/// One signal of a message, validated against the message size.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalDef {
    name: String,
    start_bit: u16,
    size: u16,
    byte_order: ByteOrder,
    kind: ValueKind,
    factor: f64,
    offset: f64,
    min: f64,
    max: f64,
    unit: String,
    mux: Multiplex,
    condition: Option<MuxCondition>,
    values: Vec<(i64, String)>,
    /// Linear position of the LSB (little endian) or of the MSB (big endian,
    /// counted MSB-first through the payload).
    pos: u16,
}

fn numeric(v: &NumericValue) -> f64 {
    match *v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

impl SignalDef {
    /// Builds a signal definition by hand (tests, tools): unscaled (factor 1,
    /// offset 0), no range; checks that it fits in `message_size` bytes. See
    /// [`SignalDef::with_scaling`] and [`SignalDef::with_range`].
    pub fn new(
        name: &str,
        start_bit: u16,
        size: u16,
        byte_order: ByteOrder,
        kind: ValueKind,
        message_size: usize,
    ) -> Result<Self, LayoutError> {
        let err = |reason: String| LayoutError {
            signal: name.to_string(),
            reason,
        };
        if !(1..=64).contains(&size) {
            return Err(err(format!("size {size} is not 1..=64 bits")));
        }
        match kind {
            ValueKind::Float32 if size != 32 => {
                return Err(err(format!("float32 signal of {size} bits")))
            }
            ValueKind::Float64 if size != 64 => {
                return Err(err(format!("float64 signal of {size} bits")))
            }
            _ => {}
        }
        let pos = match byte_order {
            ByteOrder::LittleEndian => start_bit,
            ByteOrder::BigEndian => (start_bit / 8) * 8 + (7 - start_bit % 8),
        };
        if usize::from(pos) + usize::from(size) > message_size * 8 {
            return Err(err(format!(
                "bits {start_bit}|{size}@{} do not fit in {message_size} bytes",
                match byte_order {
                    ByteOrder::LittleEndian => 1,
                    ByteOrder::BigEndian => 0,
                }
            )));
        }
        Ok(SignalDef {
            name: name.to_string(),
            start_bit,
            size,
            byte_order,
            kind,
            factor: 1.0,
            offset: 0.0,
            min: 0.0,
            max: 0.0,
            unit: String::new(),
            mux: Multiplex::Plain,
            condition: None,
            values: Vec::new(),
            pos,
        })
    }

    fn layout_error(&self, reason: String) -> LayoutError {
        LayoutError {
            signal: self.name.clone(),
            reason,
        }
    }

    /// The same signal with `physical = raw * factor + offset` (finite, factor non-zero).
    pub fn with_scaling(mut self, factor: f64, offset: f64) -> Result<Self, LayoutError> {
        if !factor.is_finite() || factor == 0.0 || !offset.is_finite() {
            return Err(self.layout_error(format!(
                "factor {factor} / offset {offset} must be finite, factor non-zero"
            )));
        }
        (self.factor, self.offset) = (factor, offset);
        Ok(self)
    }

    /// The same signal with the physical range `[min|max]` (`[0|0]`: none).
    pub fn with_range(mut self, min: f64, max: f64) -> Result<Self, LayoutError> {
        if !min.is_finite() || !max.is_finite() || min > max {
            return Err(self.layout_error(format!("bad range [{min}|{max}]")));
        }
        (self.min, self.max) = (min, max);
        Ok(self)
    }

    /// Signal name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Start bit as written in the DBC.
    pub fn start_bit(&self) -> u16 {
        self.start_bit
    }
    /// Width in bits.
    pub fn size(&self) -> u16 {
        self.size
    }
    /// Bit layout.
    pub fn byte_order(&self) -> ByteOrder {
        self.byte_order
    }
    /// Number representation of the raw bits.
    pub fn kind(&self) -> ValueKind {
        self.kind
    }
    /// Scale: `physical = raw * factor + offset`.
    pub fn factor(&self) -> f64 {
        self.factor
    }
    /// Offset: `physical = raw * factor + offset`.
    pub fn offset(&self) -> f64 {
        self.offset
    }
    /// DBC minimum (physical).
    pub fn min(&self) -> f64 {
        self.min
    }
    /// DBC maximum (physical).
    pub fn max(&self) -> f64 {
        self.max
    }
    /// Whether `[min|max]` is a real range (DBC writes `[0|0]` for "none").
    pub fn has_range(&self) -> bool {
        self.min != 0.0 || self.max != 0.0
    }
    /// Unit string.
    pub fn unit(&self) -> &str {
        &self.unit
    }
    /// Multiplexing role.
    pub fn multiplex(&self) -> Multiplex {
        self.mux
    }
    /// Whether the signal is a multiplexor (`M` or `mNM`).
    pub fn is_multiplexor(&self) -> bool {
        matches!(
            self.mux,
            Multiplex::Multiplexor | Multiplex::MultiplexedMultiplexor(_)
        )
    }
    /// When the signal is present, if it is multiplexed.
    pub fn condition(&self) -> Option<&MuxCondition> {
        self.condition.as_ref()
    }
    /// Value table (`VAL_`): raw value and its description.
    pub fn value_table(&self) -> &[(i64, String)] {
        &self.values
    }
    /// The description of a raw value in the value table, if any.
    pub fn describe(&self, raw: i64) -> Option<&str> {
        self.values
            .iter()
            .find(|(v, _)| *v == raw)
            .map(|(_, s)| s.as_str())
    }

    /// The payload byte index if the signal is exactly one aligned byte
    /// (what a CRC-8 signal must be), else `None`.
    pub fn byte_index(&self) -> Option<usize> {
        if self.size != 8 {
            return None;
        }
        match self.byte_order {
            ByteOrder::LittleEndian if self.start_bit.is_multiple_of(8) => {
                Some(usize::from(self.start_bit / 8))
            }
            ByteOrder::BigEndian if self.start_bit % 8 == 7 => {
                Some(usize::from(self.start_bit / 8))
            }
            _ => None,
        }
    }

    /// Payload bytes the signal needs (`data.len()` must be at least this).
    pub fn min_len(&self) -> usize {
        (usize::from(self.pos) + usize::from(self.size)).div_ceil(8)
    }

    /// Whether every bit of the signal lies within a payload of `len` bytes.
    pub fn fits(&self, len: usize) -> bool {
        self.min_len() <= len
    }

    fn mask(&self) -> u64 {
        if self.size >= 64 {
            u64::MAX
        } else {
            (1u64 << self.size) - 1
        }
    }

    /// The bytes the signal spans (first index, count, at most 9) and, for the
    /// window read as one integer (little endian for Intel, big endian for
    /// Motorola), the shift of the value's LSB in it.
    #[inline]
    fn window(&self) -> (usize, usize, u32) {
        let pos = usize::from(self.pos);
        let size = usize::from(self.size);
        let first = pos / 8;
        let n = (pos + size).div_ceil(8) - first;
        let shift = match self.byte_order {
            ByteOrder::LittleEndian => pos % 8,
            ByteOrder::BigEndian => 8 * n - pos % 8 - size,
        };
        // n <= 9 and shift < 8: both fit.
        (first, n, shift as u32)
    }

    /// The raw bits of the signal (right-aligned, not sign-extended).
    /// `data` shorter than [`SignalDef::min_len`] reads the missing bits as 0.
    pub fn raw_bits(&self, data: &[u8]) -> u64 {
        let (first, n, shift) = self.window();
        let mut w = 0u128;
        for k in 0..n {
            let b = u128::from(data.get(first + k).copied().unwrap_or(0));
            match self.byte_order {
                ByteOrder::LittleEndian => w |= b << (8 * k),
                ByteOrder::BigEndian => w = (w << 8) | b,
            }
        }
        // The mask keeps the low 64 bits at most.
        ((w >> shift) as u64) & self.mask()
    }

    /// The raw integer value: [`SignalDef::raw_bits`] sign-extended for a
    /// signed signal (floats: the bits as an integer).
    pub fn raw_value(&self, data: &[u8]) -> i128 {
        let bits = self.raw_bits(data);
        match self.kind {
            ValueKind::Signed => i128::from(self.sign_extend(bits)),
            _ => i128::from(bits),
        }
    }

    /// Raw bits as a 64-bit integer: sign-extended for a signed signal, the
    /// bits reinterpreted otherwise (an unsigned 64-bit value above `i64::MAX`
    /// wraps; floats give their bits).
    pub fn raw_i64(&self, bits: u64) -> i64 {
        match self.kind {
            ValueKind::Signed => self.sign_extend(bits),
            _ => bits as i64,
        }
    }

    fn sign_extend(&self, bits: u64) -> i64 {
        if self.size < 64 {
            let shift = 64 - u32::from(self.size);
            ((bits << shift) as i64) >> shift
        } else {
            bits as i64
        }
    }

    /// The physical value of raw bits.
    pub fn physical(&self, bits: u64) -> f64 {
        let raw = match self.kind {
            ValueKind::Unsigned => bits as f64,
            ValueKind::Signed => self.sign_extend(bits) as f64,
            ValueKind::Float32 => f64::from(f32::from_bits(bits as u32)),
            ValueKind::Float64 => f64::from_bits(bits),
        };
        raw * self.factor + self.offset
    }

    /// Decodes the physical value from a payload.
    pub fn decode(&self, data: &[u8]) -> f64 {
        self.physical(self.raw_bits(data))
    }

    /// Whether a physical value lies within `[min|max]` (always true without
    /// a range; false for NaN).
    pub fn in_range(&self, value: f64) -> bool {
        if value.is_nan() {
            return false;
        }
        if !self.has_range() {
            return true;
        }
        let eps = self.factor.abs() * 1e-6;
        value >= self.min - eps && value <= self.max + eps
    }

    /// The resolution of the signal (one raw step), `|factor|`.
    pub fn resolution(&self) -> f64 {
        self.factor.abs()
    }

    /// Converts a physical value to the signal's raw bits, checking that it
    /// is finite, within `[min|max]` and representable in the bits. Integers
    /// round half to even, as cantools (Python's `round`) does.
    pub fn to_raw(&self, value: f64) -> Result<u64, CodecError> {
        if !value.is_finite() {
            return Err(CodecError::NonFinite {
                signal: self.name.clone(),
                value,
            });
        }
        if !self.in_range(value) {
            return Err(CodecError::OutOfRange {
                signal: self.name.clone(),
                value,
                min: self.min,
                max: self.max,
            });
        }
        let scaled = (value - self.offset) / self.factor;
        let overflow = || CodecError::Overflow {
            signal: self.name.clone(),
            value,
            bits: self.size,
        };
        match self.kind {
            ValueKind::Float32 => {
                let f = scaled as f32;
                if !f.is_finite() {
                    return Err(overflow());
                }
                Ok(u64::from(f.to_bits()))
            }
            ValueKind::Float64 => Ok(scaled.to_bits()),
            ValueKind::Unsigned => {
                let r = scaled.round_ties_even();
                // 2^size as f64 is exact; `r` must be below it.
                if r < 0.0 || r >= 2f64.powi(i32::from(self.size)) {
                    return Err(overflow());
                }
                Ok((r as u64) & self.mask())
            }
            ValueKind::Signed => {
                let r = scaled.round_ties_even();
                let half = 2f64.powi(i32::from(self.size) - 1);
                if r < -half || r >= half {
                    return Err(overflow());
                }
                Ok((r as i64 as u64) & self.mask())
            }
        }
    }

    /// Writes raw bits (right-aligned; extra high bits ignored) into a payload.
    /// Bits beyond `data.len()` are not written.
    pub fn insert_raw(&self, bits: u64, data: &mut [u8]) {
        let (first, n, shift) = self.window();
        let w = u128::from(bits & self.mask()) << shift;
        let m = u128::from(self.mask()) << shift;
        for k in 0..n {
            let at = match self.byte_order {
                ByteOrder::LittleEndian => 8 * k,
                ByteOrder::BigEndian => 8 * (n - 1 - k),
            };
            if let Some(b) = data.get_mut(first + k) {
                // Truncation to the byte at `at` is the point.
                let (wb, mb) = ((w >> at) as u8, (m >> at) as u8);
                *b = (*b & !mb) | (wb & mb);
            }
        }
    }

    /// Encodes a physical value into a payload (see [`SignalDef::to_raw`]).
    pub fn encode(&self, value: f64, data: &mut [u8]) -> Result<(), CodecError> {
        let raw = self.to_raw(value)?;
        self.insert_raw(raw, data);
        Ok(())
    }
}

/// One message (frame layout) of the DBC.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageDef {
    name: String,
    id: u32,
    extended: bool,
    size: usize,
    transmitter: Option<String>,
    signals: Vec<SignalDef>,
    multiplexor: Option<usize>,
    cycle_time_ms: Option<u32>,
}

impl MessageDef {
    /// Message name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// CAN identifier (without flag bits).
    pub fn id(&self) -> u32 {
        self.id
    }
    /// Whether the identifier is 29-bit.
    pub fn is_extended(&self) -> bool {
        self.extended
    }
    /// Payload size in bytes (a CAN FD frame when above 8).
    pub fn size(&self) -> usize {
        self.size
    }
    /// The sending node, if the DBC names one.
    pub fn transmitter(&self) -> Option<&str> {
        self.transmitter.as_deref()
    }
    /// The `GenMsgCycleTime` attribute (ms), if set.
    pub fn cycle_time_ms(&self) -> Option<u32> {
        self.cycle_time_ms
    }
    /// All signals in DBC order.
    pub fn signals(&self) -> &[SignalDef] {
        &self.signals
    }
    /// The top-level multiplexor (`M`), if the message has one.
    pub fn multiplexor(&self) -> Option<&SignalDef> {
        self.multiplexor.and_then(|i| self.signals.get(i))
    }
    /// A signal by name.
    pub fn signal(&self, name: &str) -> Option<&SignalDef> {
        self.signals.iter().find(|s| s.name == name)
    }
    /// A signal by name, or [`CodecError::UnknownSignal`].
    pub fn require_signal(&self, name: &str) -> Result<&SignalDef, CodecError> {
        self.signal(name).ok_or_else(|| CodecError::UnknownSignal {
            message: self.name.clone(),
            signal: name.to_string(),
        })
    }

    /// A view for decoding `data`, which must hold at least [`MessageDef::size`] bytes.
    pub fn decode<'a>(&'a self, data: &'a [u8]) -> Result<Decoded<'a>, CodecError> {
        if data.len() < self.size {
            return Err(CodecError::ShortFrame {
                message: self.name.clone(),
                need: self.size,
                got: data.len(),
            });
        }
        Ok(Decoded {
            message: self,
            data,
        })
    }

    /// A view for decoding a payload that may be shorter than the message:
    /// signals that do not lie wholly in `data` are absent (cantools'
    /// `allow_truncated`), never guessed.
    pub fn decode_truncated<'a>(&'a self, data: &'a [u8]) -> Decoded<'a> {
        Decoded {
            message: self,
            data,
        }
    }

    /// Encodes `values` (signal name, physical value) into `out[..size]`.
    /// Signals not listed are raw 0. Returns the payload length.
    pub fn encode_into(&self, values: &[(&str, f64)], out: &mut [u8]) -> Result<usize, CodecError> {
        if out.len() < self.size {
            return Err(CodecError::BufferTooSmall {
                message: self.name.clone(),
                need: self.size,
                got: out.len(),
            });
        }
        let out = &mut out[..self.size];
        out.fill(0);
        for (name, value) in values {
            self.require_signal(name)?.encode(*value, out)?;
        }
        Ok(self.size)
    }

    /// Encodes `values` into a frame with this message's identifier
    /// (a CAN FD frame with BRS when the message is longer than 8 bytes).
    pub fn encode(&self, values: &[(&str, f64)]) -> Result<Frame, CodecError> {
        let mut buf = [0u8; CANFD_MAX_LEN];
        let n = self.encode_into(values, &mut buf)?;
        self.frame(&buf[..n])
    }

    /// Wraps a payload in a frame with this message's identifier and kind.
    pub fn frame(&self, payload: &[u8]) -> Result<Frame, CodecError> {
        if self.size > 8 {
            Ok(Frame::new_fd(self.id, self.extended, payload, true, false)?)
        } else {
            Ok(Frame::new(self.id, self.extended, payload)?)
        }
    }

    /// Whether signal `s` is present in `data`: it lies in the payload and,
    /// if multiplexed, its multiplexor is present with a raw value in range
    /// (walked up the chain of multiplexors; the chain is acyclic by
    /// construction, and at most as long as the message has signals).
    fn active(&self, s: &SignalDef, data: &[u8]) -> bool {
        let mut cur = s;
        for _ in 0..=self.signals.len() {
            if !cur.fits(data.len()) {
                return false;
            }
            let Some(c) = &cur.condition else {
                return true;
            };
            let Some(m) = self.signals.get(c.multiplexor) else {
                return false;
            };
            let v = m.raw_bits(data);
            if !c.ranges.iter().any(|(lo, hi)| (*lo..=*hi).contains(&v)) {
                return false;
            }
            cur = m;
        }
        false
    }
}

/// A payload viewed through its message definition. Signals are decoded on
/// access; nothing is allocated.
#[derive(Debug, Clone, Copy)]
pub struct Decoded<'a> {
    message: &'a MessageDef,
    data: &'a [u8],
}

/// One decoded signal: its definition, raw bits and physical value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalValue<'a> {
    /// The signal.
    pub signal: &'a SignalDef,
    /// The raw bits, right-aligned (see [`SignalDef::raw_i64`] for the integer).
    pub bits: u64,
    /// The physical value `raw * factor + offset`.
    pub value: f64,
}

impl SignalValue<'_> {
    /// The raw integer (sign-extended; the bits for floats).
    pub fn raw(&self) -> i64 {
        self.signal.raw_i64(self.bits)
    }
    /// The value table's label for the raw value, if any.
    pub fn label(&self) -> Option<&str> {
        self.signal.describe(self.raw())
    }
}

impl<'a> Decoded<'a> {
    /// The message definition.
    pub fn message(&self) -> &'a MessageDef {
        self.message
    }
    /// The physical value of a signal; `None` for an unknown or absent
    /// (multiplexed-out, or truncated) signal.
    pub fn get(&self, name: &str) -> Option<f64> {
        let s = self.message.signal(name)?;
        self.message
            .active(s, self.data)
            .then(|| s.decode(self.data))
    }
    /// All present signals with their physical values, in DBC order.
    pub fn iter(&self) -> impl Iterator<Item = (&'a SignalDef, f64)> + 'a {
        self.values().map(|v| (v.signal, v.value))
    }
    /// All present signals with raw bits and physical values, in DBC order.
    pub fn values(&self) -> impl Iterator<Item = SignalValue<'a>> + 'a {
        let m = self.message;
        let d = self.data;
        m.signals
            .iter()
            .filter(move |s| m.active(s, d))
            .map(move |s| {
                let bits = s.raw_bits(d);
                SignalValue {
                    signal: s,
                    bits,
                    value: s.physical(bits),
                }
            })
    }
}

/// A loaded, validated DBC database.
#[derive(Debug, Clone)]
pub struct Dbc {
    messages: Vec<MessageDef>,
    by_id: HashMap<(u32, bool), usize>,
    source: String,
    encoding: TextEncoding,
}

impl Dbc {
    /// Reads and strictly parses a DBC file (see [`decode_text`] for encodings).
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, DbcError> {
        Self::load_file(path, LoadMode::Strict).map(|(d, _)| d)
    }

    /// Reads and parses a DBC file, with the warnings of a lenient load.
    pub fn load_file(
        path: impl AsRef<Path>,
        mode: LoadMode,
    ) -> Result<(Self, Vec<DbcWarning>), DbcError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|cause| DbcError::Io {
            path: path.display().to_string(),
            cause,
        })?;
        Self::load_bytes(&bytes, &path.display().to_string(), mode)
    }

    /// Parses DBC bytes in any encoding [`decode_text`] reads; `origin` names
    /// them in errors (a path, an attachment name).
    pub fn load_bytes(
        bytes: &[u8],
        origin: &str,
        mode: LoadMode,
    ) -> Result<(Self, Vec<DbcWarning>), DbcError> {
        let (text, encoding) = decode_text(bytes);
        let (mut dbc, w) = Self::load_text(&text, origin, mode)?;
        dbc.encoding = encoding;
        Ok((dbc, w))
    }

    /// Strictly parses DBC text.
    pub fn parse(text: &str) -> Result<Self, DbcError> {
        Self::load_text(text, "text", LoadMode::Strict).map(|(d, _)| d)
    }

    /// Parses DBC text in the given mode; `origin` names it in errors.
    pub fn load_text(
        text: &str,
        origin: &str,
        mode: LoadMode,
    ) -> Result<(Self, Vec<DbcWarning>), DbcError> {
        // Third-party parser on outside input: a panic is a bad file, not a crash.
        let parsed = std::panic::catch_unwind(|| can_dbc::Dbc::try_from(text)).map_err(|_| {
            DbcError::ParserPanic {
                origin: origin.to_string(),
            }
        })?;
        let ast = parsed.map_err(|e| DbcError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let mut warnings = Vec::new();
        let mut messages = Vec::with_capacity(ast.messages.len());
        let mut by_id = HashMap::new();
        for m in &ast.messages {
            let def = match convert_message(&ast, m, origin, mode, &mut warnings) {
                Ok(d) => d,
                Err(e) => match (mode, e) {
                    (
                        LoadMode::Lenient,
                        DbcError::Invalid {
                            message, reason, ..
                        },
                    ) => {
                        warnings.push(DbcWarning {
                            message,
                            reason: format!("{reason}; message dropped"),
                        });
                        continue;
                    }
                    (_, e) => return Err(e),
                },
            };
            if by_id.contains_key(&(def.id, def.extended)) {
                let reason = format!("identifier 0x{:X} is used by two messages", def.id);
                if mode == LoadMode::Strict {
                    return Err(DbcError::Invalid {
                        origin: origin.to_string(),
                        message: def.name.clone(),
                        reason,
                    });
                }
                warnings.push(DbcWarning {
                    message: def.name.clone(),
                    reason: format!("{reason}; the later one dropped"),
                });
                continue;
            }
            by_id.insert((def.id, def.extended), messages.len());
            messages.push(def);
        }
        Ok((
            Dbc {
                messages,
                by_id,
                source: text.to_string(),
                encoding: TextEncoding::Utf8,
            },
            warnings,
        ))
    }

    /// The DBC text it was parsed from (for log attachments).
    pub fn source(&self) -> &str {
        &self.source
    }
    /// The encoding the bytes were read in ([`TextEncoding::Utf8`] for text).
    pub fn encoding(&self) -> TextEncoding {
        self.encoding
    }
    /// All messages in DBC order.
    pub fn messages(&self) -> &[MessageDef] {
        &self.messages
    }
    /// A message by name.
    pub fn message_by_name(&self, name: &str) -> Option<&MessageDef> {
        self.messages.iter().find(|m| m.name == name)
    }
    /// A message by identifier.
    pub fn message_by_id(&self, id: u32, extended: bool) -> Option<&MessageDef> {
        self.by_id
            .get(&(id, extended))
            .and_then(|i| self.messages.get(*i))
    }

    /// Decodes a payload: `Ok(None)` if the DBC does not know the identifier.
    pub fn decode<'a>(
        &'a self,
        id: u32,
        extended: bool,
        data: &'a [u8],
    ) -> Result<Option<Decoded<'a>>, CodecError> {
        match self.message_by_id(id, extended) {
            None => Ok(None),
            Some(m) => m.decode(data).map(Some),
        }
    }

    /// Decodes a frame (remote and error frames are not decoded: `Ok(None)`).
    pub fn decode_frame<'a>(&'a self, f: &'a Frame) -> Result<Option<Decoded<'a>>, CodecError> {
        if f.is_remote() || f.is_error() {
            return Ok(None);
        }
        self.decode(f.id(), f.is_extended(), f.data())
    }

    /// Encodes the named message from (signal, physical value) pairs.
    pub fn encode(&self, message: &str, values: &[(&str, f64)]) -> Result<Frame, CodecError> {
        self.message_by_name(message)
            .ok_or_else(|| CodecError::UnknownMessage(message.to_string()))?
            .encode(values)
    }
}

/// Converts one message of the syntax tree; [`DbcError::Invalid`] when the message
/// as a whole cannot be used (`origin` names the DBC). In lenient mode a bad signal is
/// dropped with a warning instead (and so are the signals it multiplexes).
fn convert_message(
    ast: &can_dbc::Dbc,
    m: &can_dbc::Message,
    origin: &str,
    mode: LoadMode,
    warnings: &mut Vec<DbcWarning>,
) -> Result<MessageDef, DbcError> {
    let invalid = |reason: String| DbcError::Invalid {
        origin: origin.to_string(),
        message: m.name.clone(),
        reason,
    };
    let (id, extended) = match m.id {
        MessageId::Standard(id) => (u32::from(id), false),
        MessageId::Extended(id) => (id, true),
    };
    if !extended && id > STANDARD_ID_MAX {
        return Err(invalid(format!(
            "standard identifier {id} (0x{id:X}) does not fit in 11 bits; \
             extended identifiers are written with bit 31 set"
        )));
    }
    let size = usize::try_from(m.size).unwrap_or(usize::MAX);
    if size > CANFD_MAX_LEN || !is_valid_fd_len(size) {
        return Err(invalid(format!(
            "size of {size} bytes is not a CAN / CAN FD payload length"
        )));
    }
    // A bad signal: an error (strict) or dropped with a warning (lenient).
    let mut bad = |signal: &str, reason: String| -> Result<(), DbcError> {
        match mode {
            LoadMode::Strict => Err(invalid(format!("signal {signal}: {reason}"))),
            LoadMode::Lenient => {
                warnings.push(DbcWarning {
                    message: m.name.clone(),
                    reason: format!("signal {signal}: {reason}; signal dropped"),
                });
                Ok(())
            }
        }
    };
    let mut signals: Vec<SignalDef> = Vec::with_capacity(m.signals.len());
    for s in &m.signals {
        let kind = match ast.extended_value_type_for_signal(m.id, &s.name) {
            Some(SignalExtendedValueType::IEEEfloat32Bit) => ValueKind::Float32,
            Some(SignalExtendedValueType::IEEEdouble64bit) => ValueKind::Float64,
            _ => match s.value_type {
                ValueType::Signed => ValueKind::Signed,
                ValueType::Unsigned => ValueKind::Unsigned,
            },
        };
        let byte_order = match s.byte_order {
            DbcByteOrder::LittleEndian => ByteOrder::LittleEndian,
            DbcByteOrder::BigEndian => ByteOrder::BigEndian,
        };
        let (Ok(start), Ok(bits)) = (u16::try_from(s.start_bit), u16::try_from(s.size)) else {
            bad(
                &s.name,
                format!("start bit {} / size {}", s.start_bit, s.size),
            )?;
            continue;
        };
        let def = SignalDef::new(&s.name, start, bits, byte_order, kind, size)
            .and_then(|d| d.with_scaling(s.factor, s.offset))
            .and_then(|d| d.with_range(numeric(&s.min), numeric(&s.max)));
        let mut def = match def {
            Ok(d) => d,
            Err(e) => {
                bad(&s.name, e.reason)?;
                continue;
            }
        };
        if signals.iter().any(|o| o.name == def.name) {
            bad(&s.name, "defined twice".into())?;
            continue;
        }
        def.unit = s.unit.clone();
        def.mux = match s.multiplexer_indicator {
            MultiplexIndicator::Plain => Multiplex::Plain,
            MultiplexIndicator::Multiplexor => Multiplex::Multiplexor,
            MultiplexIndicator::MultiplexedSignal(v) => Multiplex::Multiplexed(v),
            MultiplexIndicator::MultiplexorAndMultiplexedSignal(v) => {
                Multiplex::MultiplexedMultiplexor(v)
            }
        };
        if let Some(vals) = ast.value_descriptions_for_signal(m.id, &s.name) {
            def.values = vals.iter().map(|v| (v.id, v.description.clone())).collect();
        }
        signals.push(def);
    }

    // Multiplexing: which multiplexor, and which of its values, each signal needs.
    let ext: Vec<&can_dbc::ExtendedMultiplex> = ast
        .extended_multiplex
        .iter()
        .filter(|e| e.message_id == m.id)
        .collect();
    // Top-level multiplexors: `M` without an SG_MUL_VAL_ line of their own (cantools
    // writes a multiplexed multiplexor as `M` with an SG_MUL_VAL_ line).
    let plain_muxes: Vec<usize> = signals
        .iter()
        .enumerate()
        .filter(|(_, s)| {
            s.mux == Multiplex::Multiplexor && !ext.iter().any(|e| e.signal_name == s.name)
        })
        .map(|(i, _)| i)
        .collect();
    let multiplexor = plain_muxes.first().copied();
    let mut conditions: Vec<Option<MuxCondition>> = vec![None; signals.len()];
    let mut drop = vec![false; signals.len()];
    for (i, s) in signals.iter().enumerate() {
        let mut mine = ext.iter().filter(|e| e.signal_name == s.name);
        let v = match s.mux {
            Multiplex::Multiplexed(v) | Multiplex::MultiplexedMultiplexor(v) => v,
            // An `M` with an SG_MUL_VAL_ line is a multiplexed multiplexor.
            Multiplex::Multiplexor if mine.clone().next().is_some() => 0,
            Multiplex::Plain | Multiplex::Multiplexor => continue,
        };
        let cond = match (mine.next(), mine.next()) {
            (Some(_), Some(_)) => Err("more than one SG_MUL_VAL_ line".to_string()),
            (Some(e), None) => {
                match signals
                    .iter()
                    .position(|o| o.name == e.multiplexor_signal_name)
                {
                    Some(p) if signals[p].is_multiplexor() && p != i => Ok(MuxCondition {
                        multiplexor: p,
                        ranges: e
                            .mappings
                            .iter()
                            .map(|r| (r.min_value, r.max_value))
                            .collect(),
                    }),
                    Some(_) => Err(format!(
                        "SG_MUL_VAL_ names {} which is not a multiplexor (M) of this message",
                        e.multiplexor_signal_name
                    )),
                    None => Err(format!(
                        "SG_MUL_VAL_ names multiplexor {} which this message lacks",
                        e.multiplexor_signal_name
                    )),
                }
            }
            (None, _) => match plain_muxes.as_slice() {
                [p] => Ok(MuxCondition {
                    multiplexor: *p,
                    ranges: vec![(v, v)],
                }),
                [] => Err("multiplexed (m) but the message has no multiplexor (M)".to_string()),
                _ => Err(
                    "multiplexed (m) without SG_MUL_VAL_, and the message has several multiplexors"
                        .to_string(),
                ),
            },
        };
        match cond {
            Ok(c) => conditions[i] = Some(c),
            Err(reason) => {
                bad(&s.name, reason)?;
                drop[i] = true;
            }
        }
    }
    if plain_muxes.len() > 1 && ext.is_empty() {
        for &p in &plain_muxes[1..] {
            bad(
                &signals[p].name,
                "a second multiplexor (M) without SG_MUL_VAL_".into(),
            )?;
            drop[p] = true;
        }
    }
    // A condition chain must end at a signal without one (no cycle).
    for i in 0..signals.len() {
        let mut cur = i;
        let mut steps = 0;
        while let Some(c) = &conditions[cur] {
            cur = c.multiplexor;
            steps += 1;
            if steps > signals.len() {
                bad(&signals[i].name, "its multiplexors form a cycle".into())?;
                drop[i] = true;
                break;
            }
        }
    }
    // Signals whose multiplexor was dropped go too (lenient mode only gets here
    // with drops), repeated until nothing changes.
    loop {
        let mut changed = false;
        for i in 0..signals.len() {
            if drop[i] {
                continue;
            }
            if let Some(c) = &conditions[i] {
                if drop[c.multiplexor] {
                    bad(
                        &signals[i].name,
                        format!(
                            "its multiplexor {} was dropped",
                            signals[c.multiplexor].name
                        ),
                    )?;
                    drop[i] = true;
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }
    // Renumber: keep the signals not dropped, with their conditions' indices remapped.
    let mut new_index = vec![usize::MAX; signals.len()];
    let mut kept = Vec::with_capacity(signals.len());
    for (i, (mut s, c)) in signals.into_iter().zip(conditions).enumerate() {
        if drop[i] {
            continue;
        }
        new_index[i] = kept.len();
        s.condition = c;
        kept.push(s);
    }
    for s in &mut kept {
        if let Some(c) = &mut s.condition {
            c.multiplexor = new_index[c.multiplexor];
        }
    }
    let multiplexor = multiplexor
        .and_then(|i| new_index.get(i).copied())
        .filter(|i| *i != usize::MAX);
    let cycle_time_ms = match ast.resolved_message_attribute(m.id, "GenMsgCycleTime") {
        Some(can_dbc::AttributeValue::Uint(v)) => u32::try_from(*v).ok(),
        Some(can_dbc::AttributeValue::Int(v)) => u32::try_from(*v).ok(),
        Some(can_dbc::AttributeValue::Double(v)) if *v >= 0.0 && v.is_finite() => {
            Some(v.round() as u32)
        }
        _ => None,
    }
    .filter(|v| *v > 0);
    Ok(MessageDef {
        name: m.name.clone(),
        id,
        extended,
        size,
        transmitter: m.transmitter.clone(),
        signals: kept,
        multiplexor,
        cycle_time_ms,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    const TEST_DBC: &str = r#"VERSION ""

NS_ :

BS_:

BU_: A B

BO_ 100 Mixed: 8 A
 SG_ LeU12 : 0|12@1+ (1,0) [0|0] "" B
 SG_ LeS12 : 12|12@1- (0.5,-1) [-1025|1024] "x" B
 SG_ BeU16 : 31|16@0+ (1,0) [0|65535] "" B
 SG_ BeS10 : 47|10@0- (1,0) [0|0] "" B
 SG_ Bit : 53|1@1+ (1,0) [0|1] "" B

BO_ 2147484160 Ext: 8 B
 SG_ F32 : 0|32@1- (1,0) [0|0] "" A
 SG_ Be32 : 39|32@0+ (1,0) [0|0] "" A

BO_ 101 Muxed: 4 A
 SG_ Sel M : 0|8@1+ (1,0) [0|0] "" B
 SG_ ValA m0 : 8|16@1+ (1,0) [0|0] "" B
 SG_ ValB m1 : 8|16@1- (1,0) [0|0] "" B

BO_ 102 Fd: 16 A
 SG_ Tail : 120|8@1+ (1,0) [0|0] "" B

SIG_VALTYPE_ 2147484160 F32 : 1;
"#;

    fn dbc() -> Dbc {
        Dbc::parse(TEST_DBC).unwrap()
    }

    #[test]
    fn little_endian_known_bits() {
        let d = dbc();
        let m = d.message_by_name("Mixed").unwrap();
        let mut data = [0u8; 8];
        m.require_signal("LeU12")
            .unwrap()
            .encode(0xABC as f64, &mut data)
            .unwrap();
        assert_eq!(data[..2], [0xBC, 0x0A]);
        // LeS12 raw -3 -> physical -3*0.5-1 = -2.5
        m.require_signal("LeS12")
            .unwrap()
            .encode(-2.5, &mut data)
            .unwrap();
        assert_eq!(data[1] >> 4, 0xD);
        assert_eq!(data[2], 0xFF);
        let dec = m.decode(&data).unwrap();
        assert_eq!(dec.get("LeU12"), Some(0xABC as f64));
        assert_eq!(dec.get("LeS12"), Some(-2.5));
    }

    #[test]
    fn big_endian_known_bits() {
        let d = dbc();
        let m = d.message_by_name("Mixed").unwrap();
        let mut data = [0u8; 8];
        let s = m.require_signal("BeU16").unwrap();
        s.encode(0x1234 as f64, &mut data).unwrap();
        // start bit 31 = MSB of byte 3: big-endian u16 in bytes 3..5.
        assert_eq!(data[3..5], [0x12, 0x34]);
        assert_eq!(s.decode(&data), 0x1234 as f64);
        let s10 = m.require_signal("BeS10").unwrap();
        s10.encode(-2.0, &mut data).unwrap();
        // 10 bits from bit 47 (MSB of byte 5) down: byte 5 all 8 bits + top 2 of byte 6.
        assert_eq!(data[5], 0xFF);
        assert_eq!(data[6] & 0xC0, 0x80);
        assert_eq!(s10.decode(&data), -2.0);
        assert_eq!(s10.min_len(), 7);
    }

    #[test]
    fn float_and_extended() {
        let d = dbc();
        let m = d.message_by_id(0x200, true).unwrap();
        assert!(m.is_extended());
        assert!(d.message_by_id(0x200, false).is_none());
        let f = m.encode(&[("F32", 1.5), ("Be32", 7.0)]).unwrap();
        assert!(f.is_extended());
        assert_eq!(f.data()[..4], 1.5f32.to_le_bytes());
        let dec = d.decode_frame(&f).unwrap().unwrap();
        assert_eq!(dec.get("F32"), Some(1.5));
        assert_eq!(dec.get("Be32"), Some(7.0));
        assert_eq!(m.signal("F32").unwrap().kind(), ValueKind::Float32);
    }

    #[test]
    fn multiplexing() {
        let d = dbc();
        let m = d.message_by_name("Muxed").unwrap();
        let f = m.encode(&[("Sel", 1.0), ("ValB", -5.0)]).unwrap();
        let dec = d.decode_frame(&f).unwrap().unwrap();
        assert_eq!(dec.get("ValA"), None);
        assert_eq!(dec.get("ValB"), Some(-5.0));
        assert_eq!(dec.iter().count(), 2);
    }

    #[test]
    fn fd_message() {
        let d = dbc();
        let f = d.encode("Fd", &[("Tail", 9.0)]).unwrap();
        assert!(f.is_fd() && f.brs());
        assert_eq!(f.len(), 16);
        assert_eq!(f.data()[15], 9);
    }

    #[test]
    fn errors() {
        let d = dbc();
        let m = d.message_by_name("Mixed").unwrap();
        assert!(matches!(
            m.encode(&[("Bit", 2.0)]),
            Err(CodecError::OutOfRange { .. })
        ));
        assert!(matches!(
            m.encode(&[("LeU12", 5000.0)]),
            Err(CodecError::Overflow { .. })
        ));
        assert!(matches!(
            m.encode(&[("LeU12", f64::NAN)]),
            Err(CodecError::NonFinite { .. })
        ));
        assert!(matches!(
            m.encode(&[("Nope", 1.0)]),
            Err(CodecError::UnknownSignal { .. })
        ));
        assert!(matches!(
            d.encode("Nope", &[]),
            Err(CodecError::UnknownMessage(_))
        ));
        assert!(matches!(
            d.decode(100, false, &[0; 7]),
            Err(CodecError::ShortFrame {
                need: 8,
                got: 7,
                ..
            })
        ));
        assert!(d.decode(999, false, &[0; 8]).unwrap().is_none());
    }

    #[test]
    fn bad_dbcs_are_errors() {
        let bad_layout =
            "VERSION \"\"\n\nBU_: A\n\nBO_ 1 M: 2 A\n SG_ S : 10|8@1+ (1,0) [0|0] \"\" A\n";
        let e = Dbc::parse(bad_layout).unwrap_err();
        assert!(e.to_string().contains("do not fit"), "{e}");
        let dup = "VERSION \"\"\n\nBU_: A\n\nBO_ 1 M: 2 A\n\nBO_ 1 N: 2 A\n";
        assert!(Dbc::parse(dup).is_err());
        let garbage = "VERSION \"\"\n\nBO_ x y z";
        assert!(matches!(Dbc::parse(garbage), Err(DbcError::Parse { .. })));
        let big = "VERSION \"\"\n\nBU_: A\n\nBO_ 4000 M: 2 A\n";
        assert!(Dbc::parse(big).is_err());
        assert!(matches!(
            Dbc::from_file("/nonexistent/x.dbc"),
            Err(DbcError::Io { .. })
        ));
    }

    #[test]
    fn byte_index() {
        let sig =
            |start, order| SignalDef::new("C", start, 8, order, ValueKind::Unsigned, 8).unwrap();
        assert_eq!(sig(56, ByteOrder::LittleEndian).byte_index(), Some(7));
        assert_eq!(sig(63, ByteOrder::BigEndian).byte_index(), Some(7));
        assert_eq!(sig(4, ByteOrder::LittleEndian).byte_index(), None);
    }
    /// Extended multiplexing as cantools writes it: `MUX2` is itself multiplexed
    /// (on `MUX` = 1, written `M` with an SG_MUL_VAL_ line), `B` needs `MUX2` in 0..=2.
    const EXT_MUX: &str = r#"VERSION ""

BU_: A

BO_ 291 M1: 8 A
 SG_ B m0 : 31|8@0+ (1,0) [0|0] "" A
 SG_ MUX2 M : 16|4@1+ (1,0) [0|0] "" A
 SG_ A m0 : 8|8@1+ (0.5,1) [0|0] "" A
 SG_ C m3 : 40|8@1+ (1,0) [0|0] "" A
 SG_ MUX M : 0|4@1+ (1,0) [0|0] "" A

SG_MUL_VAL_ 291 A MUX 0-0;
SG_MUL_VAL_ 291 MUX2 MUX 1-1;
SG_MUL_VAL_ 291 B MUX2 0-2;
SG_MUL_VAL_ 291 C MUX 3-3, 5-7;
"#;

    fn names(d: &Decoded<'_>) -> Vec<String> {
        d.iter().map(|(s, _)| s.name().to_string()).collect()
    }

    #[test]
    fn extended_multiplexing() {
        let d = Dbc::parse(EXT_MUX).unwrap();
        let m = d.message_by_id(291, false).unwrap();
        assert_eq!(m.multiplexor().unwrap().name(), "MUX");
        // MUX = 0: only A.
        let dec = m.decode(&[0, 6, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(names(&dec), ["A", "MUX"]);
        assert_eq!(dec.get("A"), Some(4.0));
        // MUX = 1, MUX2 = 2: MUX2 and B (the first multiplexor declared does not win).
        let dec = m.decode(&[1, 0, 2, 0x80, 0, 0, 0, 0]).unwrap();
        assert_eq!(names(&dec), ["B", "MUX2", "MUX"]);
        assert_eq!(dec.get("B"), Some(128.0));
        // MUX = 1, MUX2 = 3: B absent.
        let dec = m.decode(&[1, 0, 3, 0x80, 0, 0, 0, 0]).unwrap();
        assert_eq!(names(&dec), ["MUX2", "MUX"]);
        // MUX = 6: C by its second range; MUX2 absent, so B too.
        let dec = m.decode(&[6, 0, 2, 0x80, 0, 9, 0, 0]).unwrap();
        assert_eq!(names(&dec), ["C", "MUX"]);
        assert_eq!(dec.get("B"), None);
    }

    #[test]
    fn windows_1252_text_loads_as_cantools_reads_it() {
        let text = "VERSION \"\"\n\nBU_: A\n\nBO_ 1 M: 1 A\n SG_ T : 0|8@1+ (1,0) [0|0] \"\u{B0}C\" A\n\nCM_ SG_ 1 T \"Temp\u{E9}rature \u{20AC}\";\n";
        let (cp1252, _, _) = encoding_rs::WINDOWS_1252.encode(text);
        assert!(std::str::from_utf8(&cp1252).is_err());
        let (d, w) = Dbc::load_bytes(&cp1252, "x.dbc", LoadMode::Strict).unwrap();
        assert!(w.is_empty());
        assert_eq!(d.encoding(), TextEncoding::Windows1252);
        assert_eq!(
            d.message_by_id(1, false).unwrap().signals()[0].unit(),
            "\u{B0}C"
        );
        // The same text in UTF-8 (with a BOM) reads the same.
        let mut utf8 = b"\xEF\xBB\xBF".to_vec();
        utf8.extend_from_slice(text.as_bytes());
        let (d2, _) = Dbc::load_bytes(&utf8, "y.dbc", LoadMode::Strict).unwrap();
        assert_eq!(d2.encoding(), TextEncoding::Utf8);
        assert_eq!(d2.messages(), d.messages());
    }

    #[test]
    fn lenient_load_drops_with_warnings() {
        let text = "VERSION \"\"\n\nBU_: A\n\nBO_ 1 M: 2 A\n SG_ Ok : 0|8@1+ (1,0) [0|0] \"\" A\n SG_ Wide : 10|8@1+ (1,0) [0|0] \"\" A\n SG_ Orphan m1 : 8|2@1+ (1,0) [0|0] \"\" A\n\nBO_ 4000 Big: 2 A\n";
        assert!(Dbc::parse(text).is_err());
        let (d, w) = Dbc::load_text(text, "t.dbc", LoadMode::Lenient).unwrap();
        assert_eq!(d.messages().len(), 1);
        let m = d.message_by_id(1, false).unwrap();
        assert_eq!(m.signals().len(), 1);
        assert_eq!(w.len(), 3, "{w:?}");
        assert!(w[0].to_string().contains("Wide"), "{}", w[0]);
        assert!(w[2].to_string().contains("Big"), "{}", w[2]);
        // A truncated payload decodes what lies in it.
        assert_eq!(m.decode_truncated(&[7]).get("Ok"), Some(7.0));
        assert_eq!(m.decode_truncated(&[]).get("Ok"), None);
    }

    #[test]
    fn bit_windows_match_bit_by_bit() {
        // Every Intel/Motorola layout of every width in 9 bytes: window codec vs a
        // per-bit reference.
        let data: Vec<u8> = (0..16u8).map(|i| i.wrapping_mul(37) ^ 0x5A).collect();
        for order in [ByteOrder::LittleEndian, ByteOrder::BigEndian] {
            for size in 1..=64u16 {
                for start in 0..128u16 {
                    let Ok(s) = SignalDef::new("S", start, size, order, ValueKind::Unsigned, 16)
                    else {
                        continue;
                    };
                    let mut want = 0u64;
                    for i in 0..size {
                        let p = match order {
                            ByteOrder::LittleEndian => usize::from(s.pos + i),
                            ByteOrder::BigEndian => usize::from(s.pos + size - 1 - i),
                        };
                        let bit = match order {
                            ByteOrder::LittleEndian => p % 8,
                            ByteOrder::BigEndian => 7 - p % 8,
                        };
                        want |= u64::from((data[p / 8] >> bit) & 1) << i;
                    }
                    assert_eq!(s.raw_bits(&data), want, "{order:?} {start}|{size}");
                    let mut buf = data.clone();
                    s.insert_raw(!want, &mut buf);
                    assert_eq!(s.raw_bits(&buf), !want & s.mask());
                    s.insert_raw(want, &mut buf);
                    assert_eq!(buf, data, "{order:?} {start}|{size}");
                }
            }
        }
    }
}
