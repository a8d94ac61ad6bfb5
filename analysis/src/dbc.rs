//! CAN signal decoding through the DBC a log carries as an attachment.
//!
//! The recorder attaches the DBC it ran with (an attachment whose name ends in `.dbc`), so
//! a log decodes years later with exactly the scalings that were in force. The text is
//! parsed by [`can_dbc`] (the same major version as the recorder's codec) and compiled
//! here into a small decoder: Intel and Motorola layouts, signed and unsigned integers of
//! 1..=64 bits, IEEE float32/64 (`SIG_VALTYPE_`), `raw * factor + offset`, value tables
//! (`VAL_`) and simple multiplexing (`M`/`mN`). A signal that does not fit in a frame's
//! payload is skipped for that frame, never guessed.

use can_dbc::{ByteOrder, Dbc, MessageId, MultiplexIndicator, SignalExtendedValueType, ValueType};
use std::collections::HashMap;

/// How the raw bits of a signal are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Unsigned integer.
    Unsigned,
    /// Two's-complement signed integer.
    Signed,
    /// IEEE 754 binary32.
    Float32,
    /// IEEE 754 binary64.
    Float64,
}

/// One signal, ready to decode.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalSpec {
    /// Signal name.
    pub name: String,
    /// Unit as the DBC gives it (may be empty).
    pub unit: String,
    /// Width [bits].
    pub size: u16,
    /// Intel (`true`) or Motorola layout.
    pub little_endian: bool,
    /// Start bit as written in the DBC.
    pub start_bit: u16,
    /// Number representation.
    pub kind: Kind,
    /// `physical = raw * factor + offset`.
    pub factor: f64,
    /// `physical = raw * factor + offset`.
    pub offset: f64,
    /// Present only when the message's multiplexor has this raw value.
    pub mux_value: Option<u64>,
    /// Whether this signal is the message's multiplexor.
    pub is_multiplexor: bool,
    /// Value table: raw value and description.
    pub values: Vec<(i64, String)>,
}

/// One message of the DBC.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageSpec {
    /// Message name.
    pub name: String,
    /// Declared payload size [bytes].
    pub size: usize,
    /// Its signals, in DBC order.
    pub signals: Vec<SignalSpec>,
}

/// A decoded signal value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decoded<'a> {
    /// The signal.
    pub signal: &'a SignalSpec,
    /// Raw integer (sign-extended for signed signals; the bits for floats).
    pub raw: i64,
    /// Physical value.
    pub value: f64,
}

/// A compiled DBC: messages by (identifier, extended).
#[derive(Debug, Clone, Default)]
pub struct DbcDecoder {
    messages: HashMap<(u32, bool), MessageSpec>,
}

impl SignalSpec {
    /// Value bit `i` (0 = LSB) as (byte, bit in byte).
    fn bit_at(&self, i: u16) -> (usize, u8) {
        if self.little_endian {
            let p = usize::from(self.start_bit) + usize::from(i);
            (p / 8, (p % 8) as u8)
        } else {
            // Motorola: the start bit is the MSB in the DBC's sawtooth numbering; walk
            // MSB-first through the payload in linear (byte-major, MSB-first) order.
            let msb = (usize::from(self.start_bit) / 8) * 8 + (7 - usize::from(self.start_bit) % 8);
            let p = msb + usize::from(self.size - 1 - i);
            (p / 8, 7 - (p % 8) as u8)
        }
    }

    /// Whether every bit of the signal lies within `len` payload bytes.
    pub fn fits(&self, len: usize) -> bool {
        if self.size == 0 || self.size > 64 {
            return false;
        }
        let (a, _) = self.bit_at(0);
        let (b, _) = self.bit_at(self.size - 1);
        a < len && b < len
    }

    /// The raw bits, right-aligned. Bits past the payload read as 0 (check [`Self::fits`]).
    pub fn raw_bits(&self, data: &[u8]) -> u64 {
        let mut v = 0u64;
        for i in 0..self.size {
            let (byte, bit) = self.bit_at(i);
            if let Some(b) = data.get(byte) {
                v |= u64::from((b >> bit) & 1) << i;
            }
        }
        v
    }

    /// Raw integer and physical value of raw bits.
    pub fn convert(&self, bits: u64) -> (i64, f64) {
        let raw = match self.kind {
            Kind::Signed if self.size < 64 => {
                let shift = 64 - u32::from(self.size);
                ((bits << shift) as i64) >> shift
            }
            _ => bits as i64,
        };
        let x = match self.kind {
            Kind::Unsigned => bits as f64,
            Kind::Signed => raw as f64,
            Kind::Float32 => f64::from(f32::from_bits(bits as u32)),
            Kind::Float64 => f64::from_bits(bits),
        };
        (raw, x * self.factor + self.offset)
    }

    /// The value table's description of a raw value.
    pub fn describe(&self, raw: i64) -> Option<&str> {
        self.values
            .iter()
            .find(|(v, _)| *v == raw)
            .map(|(_, s)| s.as_str())
    }
}

impl DbcDecoder {
    /// Parses DBC bytes (UTF-8, or Windows-1252 as many DBC editors write).
    pub fn parse(bytes: &[u8]) -> Result<Self, String> {
        let text = match std::str::from_utf8(bytes) {
            Ok(s) => std::borrow::Cow::Borrowed(s),
            // Not UTF-8: DBC editors often write Windows-1252; names are ASCII either way,
            // so read the bytes as Latin-1 (identical outside comments' 0x80..0x9F).
            Err(_) => std::borrow::Cow::Owned(bytes.iter().map(|&b| char::from(b)).collect()),
        };
        // The parser is third-party code run on outside input: a panic there is reported
        // as a bad file, not a crash.
        let parsed = std::panic::catch_unwind(|| Dbc::try_from(text.as_ref()))
            .map_err(|_| "the DBC parser failed on this text".to_string())?;
        let dbc = parsed.map_err(|e| e.to_string())?;
        Self::from_dbc(&dbc)
    }

    /// Compiles a parsed DBC.
    pub fn from_dbc(dbc: &Dbc) -> Result<Self, String> {
        let mut messages = HashMap::new();
        for m in &dbc.messages {
            let (id, extended) = match m.id {
                MessageId::Standard(id) => (u32::from(id), false),
                MessageId::Extended(id) => (id, true),
            };
            let size = usize::try_from(m.size).map_err(|_| format!("message {}: size", m.name))?;
            let mut signals = Vec::with_capacity(m.signals.len());
            for s in &m.signals {
                let kind = match dbc.extended_value_type_for_signal(m.id, &s.name) {
                    Some(SignalExtendedValueType::IEEEfloat32Bit) => Kind::Float32,
                    Some(SignalExtendedValueType::IEEEdouble64bit) => Kind::Float64,
                    _ => match s.value_type {
                        ValueType::Signed => Kind::Signed,
                        ValueType::Unsigned => Kind::Unsigned,
                    },
                };
                let size_bits = u16::try_from(s.size)
                    .ok()
                    .filter(|b| (1..=64).contains(b))
                    .ok_or_else(|| {
                        format!("message {} signal {}: size {} bits", m.name, s.name, s.size)
                    })?;
                let start_bit = u16::try_from(s.start_bit).map_err(|_| {
                    format!(
                        "message {} signal {}: start bit {}",
                        m.name, s.name, s.start_bit
                    )
                })?;
                let (mux_value, is_multiplexor) = match s.multiplexer_indicator {
                    MultiplexIndicator::Plain => (None, false),
                    MultiplexIndicator::Multiplexor => (None, true),
                    MultiplexIndicator::MultiplexedSignal(v) => (Some(v), false),
                    MultiplexIndicator::MultiplexorAndMultiplexedSignal(v) => (Some(v), true),
                };
                let values = dbc
                    .value_descriptions_for_signal(m.id, &s.name)
                    .map(|v| v.iter().map(|d| (d.id, d.description.clone())).collect())
                    .unwrap_or_default();
                signals.push(SignalSpec {
                    name: s.name.clone(),
                    unit: s.unit.clone(),
                    size: size_bits,
                    little_endian: s.byte_order == ByteOrder::LittleEndian,
                    start_bit,
                    kind,
                    factor: s.factor,
                    offset: s.offset,
                    mux_value,
                    is_multiplexor,
                    values,
                });
            }
            messages.insert(
                (id, extended),
                MessageSpec {
                    name: m.name.clone(),
                    size,
                    signals,
                },
            );
        }
        Ok(Self { messages })
    }

    /// The message with this identifier, if the DBC has it.
    pub fn message(&self, id: u32, extended: bool) -> Option<&MessageSpec> {
        self.messages.get(&(id, extended))
    }

    /// Number of messages.
    pub fn len(&self) -> usize {
        self.messages.len()
    }

    /// Whether the DBC has no message.
    pub fn is_empty(&self) -> bool {
        self.messages.is_empty()
    }

    /// Decodes a payload: every signal present in it (multiplexing honoured, signals that
    /// do not fit in `data` skipped), calling `out` for each.
    pub fn decode<'a>(
        &'a self,
        msg: &'a MessageSpec,
        data: &[u8],
        mut out: impl FnMut(Decoded<'a>),
    ) {
        let mux = msg
            .signals
            .iter()
            .find(|s| s.is_multiplexor)
            .filter(|s| s.fits(data.len()))
            .map(|s| s.raw_bits(data));
        for s in &msg.signals {
            if let Some(v) = s.mux_value {
                if mux != Some(v) {
                    continue;
                }
            }
            if !s.fits(data.len()) {
                continue;
            }
            let (raw, value) = s.convert(s.raw_bits(data));
            out(Decoded {
                signal: s,
                raw,
                value,
            });
        }
    }
}

/// The first attachment of `log` whose name ends in `.dbc` (case-insensitive).
pub fn dbc_attachment(log: &schema::Log) -> Option<&schema::LogAttachment> {
    log.attachments()
        .iter()
        .find(|a| a.name.to_ascii_lowercase().ends_with(".dbc"))
}

#[cfg(test)]
mod tests {
    use super::*;

    const DBC: &str = r#"VERSION ""

NS_ :

BS_:

BU_: A B

BO_ 288 Gyro: 8 A
 SG_ YawRate : 0|24@1- (1e-06,0) [-4|4] "rad/s" B
 SG_ Status : 24|8@1+ (1,0) [0|3] "" B

BO_ 300 Moto: 8 A
 SG_ Big : 7|16@0+ (0.5,1) [0|0] "m" B
 SG_ Mux M : 16|8@1+ (1,0) [0|0] "" B
 SG_ A m1 : 24|8@1+ (1,0) [0|0] "" B
 SG_ Bb m2 : 24|8@1- (1,0) [0|0] "" B

VAL_ 288 Status 0 "OK" 3 "Fault" ;
"#;

    #[test]
    fn decodes_intel_motorola_mux_and_tables() {
        let d = DbcDecoder::parse(DBC.as_bytes()).expect("parses");
        assert_eq!(d.len(), 2);
        let g = d.message(288, false).expect("gyro");
        // YawRate = -0.5 rad/s -> raw -500000 in 24 bits two's complement.
        let raw = (-500_000i32 as u32) & 0x00FF_FFFF;
        let mut data = [0u8; 8];
        data[0] = raw as u8;
        data[1] = (raw >> 8) as u8;
        data[2] = (raw >> 16) as u8;
        data[3] = 3;
        let mut got = Vec::new();
        d.decode(g, &data, |x| {
            got.push((x.signal.name.clone(), x.raw, x.value))
        });
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].1, -500_000);
        assert!((got[0].2 + 0.5).abs() < 1e-12);
        assert_eq!(g.signals[1].describe(got[1].1), Some("Fault"));

        let m = d.message(300, false).expect("moto");
        // Big: Motorola 16 bits starting at bit 7 -> bytes 0 (MSB) and 1.
        let data = [0x01, 0x02, 2, 0xFF, 0, 0, 0, 0];
        let mut got = Vec::new();
        d.decode(m, &data, |x| {
            got.push((x.signal.name.clone(), x.raw, x.value))
        });
        assert_eq!(got[0], ("Big".into(), 0x0102, 0x0102 as f64 * 0.5 + 1.0));
        assert_eq!(got[1].0, "Mux");
        // Mux = 2 selects Bb (signed): 0xFF = -1.
        assert_eq!(got[2], ("Bb".into(), -1, -1.0));
        assert_eq!(got.len(), 3);
        // A short payload skips what does not fit.
        let mut n = 0;
        d.decode(m, &[0x01, 0x02], |_| n += 1);
        assert_eq!(n, 1);
    }

    #[test]
    fn bad_text_is_an_error() {
        assert!(DbcDecoder::parse(b"BO_ this is not a dbc").is_err());
    }
}
