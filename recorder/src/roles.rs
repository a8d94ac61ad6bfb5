//! Which DBC message and signal plays which part in the control loop.
//!
//! SPEC §8 roles: the swing gyro (yaw rate, status, rolling counter, CRC), the
//! spool-valve command (`u`, enable bit, counter, CRC), the operator frame
//! (enable, dead-man, set-point, counter, CRC) and the recorder's status
//! heartbeat. [`Roles`] names them (TOML, defaults = the shipped
//! `dbc/excavator.dbc`); [`RoleCodecs::new`] resolves the names against a
//! [`Dbc`] once, at start-up, and checks them, so the real-time loop works
//! with ready [`SignalDef`]s and never looks a name up.
//!
//! ```toml
//! [gyro]
//! message = "SwingGyro"
//! yaw_rate = "YawRate"
//! status = "GyroStatus"     # optional
//! counter = "GyroCounter"
//! crc = "GyroCrc"
//! crc_kind = "j1850"        # or "autosar"
//!
//! [spool]
//! message = "SpoolCommand"
//! u = "SpoolU"
//! enable = "SpoolEnable"
//! counter = "SpoolCounter"
//! crc = "SpoolCrc"
//!
//! [operator]
//! message = "Operator"
//! enable = "Enable"
//! dead_man = "DeadMan"
//! set_point = "SetPoint"
//! counter = "OpCounter"     # optional
//! crc = "OpCrc"             # optional
//!
//! [status]
//! message = "RecorderStatus"
//! state = "RecState"
//! fault = "FaultCode"
//! tick = "TickCounter"
//! drops = "Drops"
//! ```
//!
//! Decoding a role frame checks, in this order, length, CRC, finiteness,
//! `[min|max]` range and (gyro) the sensor status, and reports the first
//! problem as a [`RoleFault`] (a `Copy` value: the fault path allocates
//! nothing). Rolling-counter continuity needs state across frames and is
//! checked by the caller with [`crate::integrity::CounterCheck`].

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::dbc::{CodecError, Dbc, MessageDef, SignalDef, ValueKind};
use crate::frame::{Frame, CANFD_MAX_LEN};
use crate::integrity::CrcKind;

/// The gyro frame's role names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GyroRole {
    /// Message name. Default `SwingGyro`.
    pub message: String,
    /// Yaw rate [rad/s]. Default `YawRate`.
    pub yaw_rate: String,
    /// Sensor status (0 = OK), optional. Default `GyroStatus`.
    pub status: Option<String>,
    /// Rolling counter. Default `GyroCounter`.
    pub counter: String,
    /// CRC-8 byte. Default `GyroCrc`.
    pub crc: String,
    /// CRC algorithm. Default J1850.
    pub crc_kind: CrcKind,
}

impl Default for GyroRole {
    fn default() -> Self {
        GyroRole {
            message: "SwingGyro".into(),
            yaw_rate: "YawRate".into(),
            status: Some("GyroStatus".into()),
            counter: "GyroCounter".into(),
            crc: "GyroCrc".into(),
            crc_kind: CrcKind::J1850,
        }
    }
}

/// The spool command frame's role names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SpoolRole {
    /// Message name. Default `SpoolCommand`.
    pub message: String,
    /// Control input u in [-1, 1]. Default `SpoolU`.
    pub u: String,
    /// Enable bit. Default `SpoolEnable`.
    pub enable: String,
    /// Rolling counter. Default `SpoolCounter`.
    pub counter: String,
    /// CRC-8 byte. Default `SpoolCrc`.
    pub crc: String,
    /// CRC algorithm. Default J1850.
    pub crc_kind: CrcKind,
}

impl Default for SpoolRole {
    fn default() -> Self {
        SpoolRole {
            message: "SpoolCommand".into(),
            u: "SpoolU".into(),
            enable: "SpoolEnable".into(),
            counter: "SpoolCounter".into(),
            crc: "SpoolCrc".into(),
            crc_kind: CrcKind::J1850,
        }
    }
}

/// The operator frame's role names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorRole {
    /// Message name. Default `Operator`.
    pub message: String,
    /// Enable switch. Default `Enable`.
    pub enable: String,
    /// Dead-man button. Default `DeadMan`.
    pub dead_man: String,
    /// Set-point p_d [rad]. Default `SetPoint`.
    pub set_point: String,
    /// Rolling counter, optional. Default `OpCounter`.
    pub counter: Option<String>,
    /// CRC-8 byte, optional. Default `OpCrc`.
    pub crc: Option<String>,
    /// CRC algorithm. Default J1850.
    pub crc_kind: CrcKind,
}

impl Default for OperatorRole {
    fn default() -> Self {
        OperatorRole {
            message: "Operator".into(),
            enable: "Enable".into(),
            dead_man: "DeadMan".into(),
            set_point: "SetPoint".into(),
            counter: Some("OpCounter".into()),
            crc: Some("OpCrc".into()),
            crc_kind: CrcKind::J1850,
        }
    }
}

/// The recorder status frame's role names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StatusRole {
    /// Message name. Default `RecorderStatus`.
    pub message: String,
    /// Recorder state. Default `RecState`.
    pub state: String,
    /// Fault code. Default `FaultCode`.
    pub fault: String,
    /// Tick counter. Default `TickCounter`.
    pub tick: String,
    /// Dropped log records. Default `Drops`.
    pub drops: String,
}

impl Default for StatusRole {
    fn default() -> Self {
        StatusRole {
            message: "RecorderStatus".into(),
            state: "RecState".into(),
            fault: "FaultCode".into(),
            tick: "TickCounter".into(),
            drops: "Drops".into(),
        }
    }
}

/// The complete role table. Every field defaults to the shipped DBC's names.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Roles {
    /// Swing gyro, received.
    pub gyro: GyroRole,
    /// Spool command, sent.
    pub spool: SpoolRole,
    /// Operator panel, received.
    pub operator: OperatorRole,
    /// Recorder heartbeat, sent.
    pub status: StatusRole,
}

/// Errors loading or resolving a role table.
#[derive(Debug, thiserror::Error)]
pub enum RoleError {
    /// The TOML file could not be read.
    #[error("cannot read roles file {path}: {cause}")]
    Io {
        /// Path as given.
        path: String,
        /// OS error (in the message, so not also a `source()`).
        cause: std::io::Error,
    },
    /// The TOML is malformed or has unknown keys.
    #[error("invalid roles TOML: {0}")]
    Toml(String),
    /// A named message or signal is missing from the DBC or unusable.
    #[error("role {role}: {reason}")]
    Resolve {
        /// The role, e.g. `gyro.crc`.
        role: &'static str,
        /// What is wrong and which DBC name was looked for.
        reason: String,
    },
}

impl Roles {
    /// Parses a TOML role table (missing keys take the defaults).
    pub fn from_toml_str(text: &str) -> Result<Self, RoleError> {
        toml::from_str(text).map_err(|e| RoleError::Toml(e.to_string()))
    }

    /// Reads a TOML role table.
    #[allow(
        clippy::disallowed_methods,
        reason = "configuration is read at start, before the control loop"
    )]
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, RoleError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|cause| RoleError::Io {
            path: path.display().to_string(),
            cause,
        })?;
        Self::from_toml_str(&text)
    }

    /// The table as TOML text.
    pub fn to_toml_string(&self) -> String {
        // Serialising plain strings and enums cannot fail.
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

/// A problem with one received role frame. `Copy`, allocation-free.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RoleFault {
    /// The frame's identifier is not this role's message.
    WrongId {
        /// Received identifier.
        id: u32,
    },
    /// A remote, error or wrongly-typed frame.
    WrongKind,
    /// Fewer payload bytes than the DBC declares.
    Short {
        /// Needed.
        need: usize,
        /// Received.
        got: usize,
    },
    /// CRC mismatch.
    BadCrc {
        /// CRC computed over the payload.
        computed: u8,
        /// CRC carried in the frame.
        received: u8,
    },
    /// A decoded value is NaN or infinite (float signals).
    NonFinite {
        /// Role name of the signal, e.g. `yaw_rate`.
        signal: &'static str,
    },
    /// A decoded value is outside its DBC `[min|max]`.
    OutOfRange {
        /// Role name of the signal.
        signal: &'static str,
        /// The value.
        value: f64,
    },
    /// The gyro reports a non-OK status.
    SensorStatus {
        /// The status value.
        status: u8,
    },
}

impl std::fmt::Display for RoleFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RoleFault::WrongId { id } => write!(f, "unexpected identifier 0x{id:X}"),
            RoleFault::WrongKind => write!(f, "remote, error or wrong-type frame"),
            RoleFault::Short { need, got } => write!(f, "{got} data bytes, need {need}"),
            RoleFault::BadCrc { computed, received } => {
                write!(
                    f,
                    "CRC 0x{received:02X} in frame, computed 0x{computed:02X}"
                )
            }
            RoleFault::NonFinite { signal } => write!(f, "{signal} is not finite"),
            RoleFault::OutOfRange { signal, value } => write!(f, "{signal} = {value} out of range"),
            RoleFault::SensorStatus { status } => write!(f, "sensor status {status} (not OK)"),
        }
    }
}

/// A message's identity, payload size and optional CRC, shared by the codecs.
#[derive(Debug, Clone)]
struct Envelope {
    message: MessageDef,
    crc: Option<(SignalDef, usize, CrcKind)>,
}

impl Envelope {
    fn check<'a>(&self, f: &'a Frame) -> Result<&'a [u8], RoleFault> {
        if f.is_remote() || f.is_error() {
            return Err(RoleFault::WrongKind);
        }
        if f.id() != self.message.id() || f.is_extended() != self.message.is_extended() {
            return Err(RoleFault::WrongId { id: f.id() });
        }
        let data = f.data();
        if data.len() < self.message.size() {
            return Err(RoleFault::Short {
                need: self.message.size(),
                got: data.len(),
            });
        }
        if let Some((_, byte, kind)) = &self.crc {
            let data = &data[..self.message.size()];
            let computed = kind.over_payload(data, *byte);
            let received = data.get(*byte).copied().unwrap_or(0);
            if computed != received {
                return Err(RoleFault::BadCrc { computed, received });
            }
        }
        Ok(data)
    }

    fn seal(&self, payload: &mut [u8]) {
        if let Some((_, byte, kind)) = &self.crc {
            let n = self.message.size().min(payload.len());
            let crc = kind.over_payload(&payload[..n], *byte);
            if let Some(b) = payload.get_mut(*byte) {
                *b = crc;
            }
        }
    }

    fn matches(&self, f: &Frame) -> bool {
        !f.is_remote()
            && !f.is_error()
            && f.id() == self.message.id()
            && f.is_extended() == self.message.is_extended()
    }
}

fn checked(signal: &'static str, s: &SignalDef, data: &[u8]) -> Result<f64, RoleFault> {
    let v = s.decode(data);
    if !v.is_finite() {
        return Err(RoleFault::NonFinite { signal });
    }
    if !s.in_range(v) {
        return Err(RoleFault::OutOfRange { signal, value: v });
    }
    Ok(v)
}

fn small_uint(s: &SignalDef, data: &[u8]) -> u8 {
    u8::try_from(s.raw_bits(data)).unwrap_or(u8::MAX)
}

struct Resolver<'a> {
    dbc: &'a Dbc,
}

impl Resolver<'_> {
    fn message(&self, role: &'static str, name: &str) -> Result<MessageDef, RoleError> {
        self.dbc
            .message_by_name(name)
            .cloned()
            .ok_or_else(|| RoleError::Resolve {
                role,
                reason: format!("no message named {name:?} in the DBC"),
            })
    }

    fn signal(
        &self,
        role: &'static str,
        m: &MessageDef,
        name: &str,
    ) -> Result<SignalDef, RoleError> {
        m.signal(name).cloned().ok_or_else(|| RoleError::Resolve {
            role,
            reason: format!("message {} has no signal named {name:?}", m.name()),
        })
    }

    fn small_uint(
        &self,
        role: &'static str,
        m: &MessageDef,
        name: &str,
    ) -> Result<SignalDef, RoleError> {
        let s = self.signal(role, m, name)?;
        if s.kind() != ValueKind::Unsigned || s.size() > 8 {
            return Err(RoleError::Resolve {
                role,
                reason: format!(
                    "signal {name} must be an unsigned integer of at most 8 bits, is {:?} of {} bits",
                    s.kind(),
                    s.size()
                ),
            });
        }
        Ok(s)
    }

    fn envelope(
        &self,
        role: &'static str,
        crc_role: &'static str,
        m: MessageDef,
        crc: Option<&str>,
        kind: CrcKind,
    ) -> Result<Envelope, RoleError> {
        let crc = match crc {
            None => None,
            Some(name) => {
                let s = self.signal(crc_role, &m, name)?;
                let byte = s.byte_index().ok_or_else(|| RoleError::Resolve {
                    role: crc_role,
                    reason: format!(
                        "CRC signal {name} must be one whole byte (8 bits, byte-aligned)"
                    ),
                })?;
                Some((s, byte, kind))
            }
        };
        if m.size() > CANFD_MAX_LEN {
            return Err(RoleError::Resolve {
                role,
                reason: format!("message {} is longer than 64 bytes", m.name()),
            });
        }
        Ok(Envelope { message: m, crc })
    }
}

/// One gyro sample as received (after CRC, range and status checks).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroReading {
    /// Yaw rate v [rad/s].
    pub yaw_rate: f64,
    /// Sensor status (0 when the role has no status signal).
    pub status: u8,
    /// Rolling counter value.
    pub counter: u8,
}

/// Decoder (and, for simulation, encoder) of the gyro frame.
#[derive(Debug, Clone)]
pub struct GyroCodec {
    env: Envelope,
    yaw_rate: SignalDef,
    status: Option<SignalDef>,
    counter: SignalDef,
}

impl GyroCodec {
    /// The message definition.
    pub fn message(&self) -> &MessageDef {
        &self.env.message
    }
    /// The yaw-rate signal (its resolution is the gyro's quantisation).
    pub fn yaw_rate_signal(&self) -> &SignalDef {
        &self.yaw_rate
    }
    /// Bit width of the rolling counter.
    pub fn counter_bits(&self) -> u8 {
        self.counter.size() as u8
    }
    /// Whether a frame has this role's identifier.
    pub fn matches(&self, f: &Frame) -> bool {
        self.env.matches(f)
    }

    /// Decodes and checks a gyro frame. A non-zero status is a
    /// [`RoleFault::SensorStatus`].
    pub fn decode(&self, f: &Frame) -> Result<GyroReading, RoleFault> {
        let data = self.env.check(f)?;
        let yaw_rate = checked("yaw_rate", &self.yaw_rate, data)?;
        let status = self.status.as_ref().map_or(0, |s| small_uint(s, data));
        if status != 0 {
            return Err(RoleFault::SensorStatus { status });
        }
        Ok(GyroReading {
            yaw_rate,
            status,
            counter: small_uint(&self.counter, data),
        })
    }

    /// Encodes a gyro frame (the simulated machine's side) with its CRC.
    pub fn encode(&self, yaw_rate: f64, status: u8, counter: u8) -> Result<Frame, CodecError> {
        let mut buf = [0u8; CANFD_MAX_LEN];
        let n = self.env.message.size();
        self.yaw_rate.encode(yaw_rate, &mut buf[..n])?;
        if let Some(s) = &self.status {
            s.encode(f64::from(status), &mut buf[..n])?;
        }
        self.counter.encode(f64::from(counter), &mut buf[..n])?;
        self.env.seal(&mut buf[..n]);
        self.env.message.frame(&buf[..n])
    }

    /// Recomputes the CRC of a hand-edited payload (fault injection).
    pub fn seal(&self, payload: &mut [u8]) {
        self.env.seal(payload);
    }
}

/// One spool command as sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpoolCommand {
    /// Control input u in [-1, 1].
    pub u: f64,
    /// Enable bit.
    pub enable: bool,
    /// Rolling counter value.
    pub counter: u8,
}

/// Encoder (and, for the simulated valve, decoder) of the spool command.
#[derive(Debug, Clone)]
pub struct SpoolCodec {
    env: Envelope,
    u: SignalDef,
    enable: SignalDef,
    counter: SignalDef,
}

impl SpoolCodec {
    /// The message definition.
    pub fn message(&self) -> &MessageDef {
        &self.env.message
    }
    /// The u signal (its resolution is the command's quantisation).
    pub fn u_signal(&self) -> &SignalDef {
        &self.u
    }
    /// Bit width of the rolling counter.
    pub fn counter_bits(&self) -> u8 {
        self.counter.size() as u8
    }
    /// Whether a frame has this role's identifier.
    pub fn matches(&self, f: &Frame) -> bool {
        self.env.matches(f)
    }

    /// Encodes a command with its CRC. `u` must be finite and within the
    /// signal's range (the caller's safety layer sends `u = 0` otherwise).
    pub fn encode(&self, u: f64, enable: bool, counter: u8) -> Result<Frame, CodecError> {
        let mut buf = [0u8; CANFD_MAX_LEN];
        let n = self.env.message.size();
        self.u.encode(u, &mut buf[..n])?;
        self.enable
            .encode(f64::from(u8::from(enable)), &mut buf[..n])?;
        self.counter.encode(f64::from(counter), &mut buf[..n])?;
        self.env.seal(&mut buf[..n]);
        self.env.message.frame(&buf[..n])
    }

    /// Decodes and checks a command frame.
    pub fn decode(&self, f: &Frame) -> Result<SpoolCommand, RoleFault> {
        let data = self.env.check(f)?;
        Ok(SpoolCommand {
            u: checked("u", &self.u, data)?,
            enable: self.enable.raw_bits(data) != 0,
            counter: small_uint(&self.counter, data),
        })
    }
}

/// One operator panel frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorInput {
    /// Enable switch.
    pub enable: bool,
    /// Dead-man button held.
    pub dead_man: bool,
    /// Set-point p_d [rad].
    pub set_point: f64,
    /// Rolling counter, if the role has one.
    pub counter: Option<u8>,
}

/// Decoder (and, for the simulated panel, encoder) of the operator frame.
#[derive(Debug, Clone)]
pub struct OperatorCodec {
    env: Envelope,
    enable: SignalDef,
    dead_man: SignalDef,
    set_point: SignalDef,
    counter: Option<SignalDef>,
}

impl OperatorCodec {
    /// The message definition.
    pub fn message(&self) -> &MessageDef {
        &self.env.message
    }
    /// The set-point signal.
    pub fn set_point_signal(&self) -> &SignalDef {
        &self.set_point
    }
    /// Bit width of the rolling counter, if any.
    pub fn counter_bits(&self) -> Option<u8> {
        self.counter.as_ref().map(|c| c.size() as u8)
    }
    /// Whether a frame has this role's identifier.
    pub fn matches(&self, f: &Frame) -> bool {
        self.env.matches(f)
    }

    /// Decodes and checks an operator frame.
    pub fn decode(&self, f: &Frame) -> Result<OperatorInput, RoleFault> {
        let data = self.env.check(f)?;
        Ok(OperatorInput {
            enable: self.enable.raw_bits(data) != 0,
            dead_man: self.dead_man.raw_bits(data) != 0,
            set_point: checked("set_point", &self.set_point, data)?,
            counter: self.counter.as_ref().map(|c| small_uint(c, data)),
        })
    }

    /// Encodes an operator frame (`input.counter` ignored when the role has
    /// no counter) with its CRC.
    pub fn encode(&self, input: &OperatorInput) -> Result<Frame, CodecError> {
        let mut buf = [0u8; CANFD_MAX_LEN];
        let n = self.env.message.size();
        let p = &mut buf[..n];
        self.enable.encode(f64::from(u8::from(input.enable)), p)?;
        self.dead_man
            .encode(f64::from(u8::from(input.dead_man)), p)?;
        self.set_point.encode(input.set_point, p)?;
        if let Some(c) = &self.counter {
            c.encode(f64::from(input.counter.unwrap_or(0)), p)?;
        }
        self.env.seal(p);
        self.env.message.frame(p)
    }
}

/// The recorder heartbeat's content.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderStatus {
    /// State code (see the DBC's value table).
    pub state: u8,
    /// Latched fault code (0 = none).
    pub fault: u8,
    /// Controller ticks since start (wraps at the signal width).
    pub tick: u64,
    /// Dropped log records (saturates at the signal's maximum).
    pub drops: u64,
}

/// Encoder of the recorder heartbeat.
#[derive(Debug, Clone)]
pub struct StatusCodec {
    env: Envelope,
    state: SignalDef,
    fault: SignalDef,
    tick: SignalDef,
    drops: SignalDef,
}

impl StatusCodec {
    /// The message definition.
    pub fn message(&self) -> &MessageDef {
        &self.env.message
    }
    /// Whether a frame has this role's identifier.
    pub fn matches(&self, f: &Frame) -> bool {
        self.env.matches(f)
    }

    /// Encodes a heartbeat. The tick wraps and the drop count saturates at
    /// their signals' widths; it cannot fail for in-range state/fault codes.
    pub fn encode(&self, s: &RecorderStatus) -> Result<Frame, CodecError> {
        let mut buf = [0u8; CANFD_MAX_LEN];
        let n = self.env.message.size();
        let p = &mut buf[..n];
        self.state.encode(f64::from(s.state), p)?;
        self.fault.encode(f64::from(s.fault), p)?;
        self.tick.insert_raw(s.tick, p);
        let max = if self.drops.size() >= 64 {
            u64::MAX
        } else {
            (1u64 << self.drops.size()) - 1
        };
        self.drops.insert_raw(s.drops.min(max), p);
        self.env.message.frame(p)
    }

    /// Decodes a heartbeat.
    pub fn decode(&self, f: &Frame) -> Result<RecorderStatus, RoleFault> {
        let data = self.env.check(f)?;
        Ok(RecorderStatus {
            state: small_uint(&self.state, data),
            fault: small_uint(&self.fault, data),
            tick: self.tick.raw_bits(data),
            drops: self.drops.raw_bits(data),
        })
    }
}

/// All four role codecs, resolved against one DBC.
#[derive(Debug, Clone)]
pub struct RoleCodecs {
    /// Swing gyro (received).
    pub gyro: GyroCodec,
    /// Spool command (sent).
    pub spool: SpoolCodec,
    /// Operator panel (received).
    pub operator: OperatorCodec,
    /// Recorder heartbeat (sent).
    pub status: StatusCodec,
}

impl RoleCodecs {
    /// Resolves every role name against `dbc` and checks the signals' types.
    pub fn new(dbc: &Dbc, roles: &Roles) -> Result<Self, RoleError> {
        let r = Resolver { dbc };

        let g = &roles.gyro;
        let gm = r.message("gyro.message", &g.message)?;
        let gyro = GyroCodec {
            yaw_rate: r.signal("gyro.yaw_rate", &gm, &g.yaw_rate)?,
            status: match &g.status {
                Some(n) => Some(r.small_uint("gyro.status", &gm, n)?),
                None => None,
            },
            counter: r.small_uint("gyro.counter", &gm, &g.counter)?,
            env: r.envelope("gyro.message", "gyro.crc", gm, Some(&g.crc), g.crc_kind)?,
        };

        let s = &roles.spool;
        let sm = r.message("spool.message", &s.message)?;
        let spool = SpoolCodec {
            u: r.signal("spool.u", &sm, &s.u)?,
            enable: r.small_uint("spool.enable", &sm, &s.enable)?,
            counter: r.small_uint("spool.counter", &sm, &s.counter)?,
            env: r.envelope("spool.message", "spool.crc", sm, Some(&s.crc), s.crc_kind)?,
        };

        let o = &roles.operator;
        let om = r.message("operator.message", &o.message)?;
        let operator = OperatorCodec {
            enable: r.small_uint("operator.enable", &om, &o.enable)?,
            dead_man: r.small_uint("operator.dead_man", &om, &o.dead_man)?,
            set_point: r.signal("operator.set_point", &om, &o.set_point)?,
            counter: match &o.counter {
                Some(n) => Some(r.small_uint("operator.counter", &om, n)?),
                None => None,
            },
            env: r.envelope(
                "operator.message",
                "operator.crc",
                om,
                o.crc.as_deref(),
                o.crc_kind,
            )?,
        };

        let st = &roles.status;
        let stm = r.message("status.message", &st.message)?;
        let status = StatusCodec {
            state: r.small_uint("status.state", &stm, &st.state)?,
            fault: r.small_uint("status.fault", &stm, &st.fault)?,
            tick: r.signal("status.tick", &stm, &st.tick)?,
            drops: r.signal("status.drops", &stm, &st.drops)?,
            env: r.envelope("status.message", "status.crc", stm, None, CrcKind::J1850)?,
        };

        Ok(RoleCodecs {
            gyro,
            spool,
            operator,
            status,
        })
    }

    /// The `(identifier, extended)` pairs the recorder sends: the spool
    /// command and the heartbeat (for [`crate::bus::AllowedIds`]).
    pub fn sent_ids(&self) -> [(u32, bool); 2] {
        [
            (
                self.spool.message().id(),
                self.spool.message().is_extended(),
            ),
            (
                self.status.message().id(),
                self.status.message().is_extended(),
            ),
        ]
    }
}

impl From<RoleFault> for safety::FrameFault {
    fn from(e: RoleFault) -> Self {
        use safety::FrameFault as F;
        let small = |n: usize| u8::try_from(n).unwrap_or(u8::MAX);
        match e {
            RoleFault::WrongId { .. } | RoleFault::WrongKind => F::Malformed { need: 0, got: 0 },
            RoleFault::Short { need, got } => F::Malformed {
                need: small(need),
                got: small(got),
            },
            RoleFault::BadCrc { computed, received } => F::BadCrc { computed, received },
            RoleFault::NonFinite { signal } => F::NonFinite { signal },
            RoleFault::OutOfRange { signal, value } => F::OutOfRange { signal, value },
            RoleFault::SensorStatus { status } => F::SensorStatus { status },
        }
    }
}

impl From<GyroReading> for safety::GyroSample {
    fn from(r: GyroReading) -> Self {
        safety::GyroSample {
            yaw_rate: r.yaw_rate,
            status: r.status,
            counter: r.counter,
        }
    }
}

impl From<OperatorInput> for safety::OperatorSample {
    fn from(o: OperatorInput) -> Self {
        safety::OperatorSample {
            enable: o.enable,
            dead_man: o.dead_man,
            set_point: o.set_point,
            counter: o.counter,
        }
    }
}
