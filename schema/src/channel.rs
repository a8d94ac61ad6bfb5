//! The channels of an excavlog log: topic names, message types and the protobuf schema that
//! each MCAP schema record carries.
//!
//! The topic names and schema names are part of the format: tools in any language find
//! data by them, so they never change within a schema version.

use crate::pb;

/// Topic names, as constants for code that matches on them.
pub mod topics {
    /// Topic of [`crate::pb::Tick`]: one message per controller tick.
    pub const TICK: &str = "/controller/tick";
    /// Topic of [`crate::pb::PlantState`]: the simulated plant's true state.
    pub const PLANT_STATE: &str = "/plant/state";
    /// Topic of [`crate::pb::Setpoint`]: set-point changes.
    pub const SETPOINT: &str = "/setpoint";
    /// Topic of [`crate::pb::Fault`]: faults raised (and cleared) by the safety layer.
    pub const FAULT: &str = "/fault";
    /// Topic of [`crate::pb::CanFrame`]: every frame received from the bus.
    pub const CAN_RX: &str = "/can/rx";
    /// Topic of [`crate::pb::CanFrame`]: every frame sent on the bus.
    pub const CAN_TX: &str = "/can/tx";
    /// Topic of [`crate::pb::RecorderStatus`]: periodic recorder health.
    pub const RECORDER_STATUS: &str = "/recorder/status";
    /// Topic of [`crate::pb::OperatorEvent`]: operator input changes.
    pub const OPERATOR_EVENT: &str = "/operator/event";
}

/// Schema encoding of every schema record: the data is a protobuf `FileDescriptorSet`.
pub const SCHEMA_ENCODING: &str = "protobuf";
/// Message encoding of every channel: protobuf binary.
pub const MESSAGE_ENCODING: &str = "protobuf";

/// `FileDescriptorSet` (protobuf binary) of the whole `excavlog.v1` package, with comments.
pub const DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/excavlog.v1.fds.bin"));

macro_rules! fds {
    ($stem:literal) => {
        include_bytes!(concat!(env!("OUT_DIR"), "/fds/", $stem, ".bin"))
    };
}

/// One channel of the format. Each has a fixed topic and a fixed message type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Channel {
    /// `/controller/tick`, [`pb::Tick`].
    Tick,
    /// `/plant/state`, [`pb::PlantState`].
    PlantState,
    /// `/setpoint`, [`pb::Setpoint`].
    Setpoint,
    /// `/fault`, [`pb::Fault`].
    Fault,
    /// `/can/rx`, [`pb::CanFrame`].
    CanRx,
    /// `/can/tx`, [`pb::CanFrame`].
    CanTx,
    /// `/recorder/status`, [`pb::RecorderStatus`].
    RecorderStatus,
    /// `/operator/event`, [`pb::OperatorEvent`].
    OperatorEvent,
}

impl Channel {
    /// Every channel, in the order the writer registers them.
    pub const ALL: [Channel; 8] = [
        Channel::Tick,
        Channel::PlantState,
        Channel::Setpoint,
        Channel::Fault,
        Channel::CanRx,
        Channel::CanTx,
        Channel::RecorderStatus,
        Channel::OperatorEvent,
    ];

    /// The MCAP topic name, e.g. `/controller/tick`.
    pub const fn topic(self) -> &'static str {
        match self {
            Channel::Tick => topics::TICK,
            Channel::PlantState => topics::PLANT_STATE,
            Channel::Setpoint => topics::SETPOINT,
            Channel::Fault => topics::FAULT,
            Channel::CanRx => topics::CAN_RX,
            Channel::CanTx => topics::CAN_TX,
            Channel::RecorderStatus => topics::RECORDER_STATUS,
            Channel::OperatorEvent => topics::OPERATOR_EVENT,
        }
    }

    /// The fully qualified protobuf message name, which is also the MCAP schema name,
    /// e.g. `excavlog.v1.Tick`.
    pub const fn schema_name(self) -> &'static str {
        match self {
            Channel::Tick => "excavlog.v1.Tick",
            Channel::PlantState => "excavlog.v1.PlantState",
            Channel::Setpoint => "excavlog.v1.Setpoint",
            Channel::Fault => "excavlog.v1.Fault",
            Channel::CanRx | Channel::CanTx => "excavlog.v1.CanFrame",
            Channel::RecorderStatus => "excavlog.v1.RecorderStatus",
            Channel::OperatorEvent => "excavlog.v1.OperatorEvent",
        }
    }

    /// The MCAP schema data: a `FileDescriptorSet` holding the `.proto` file that defines
    /// [`Self::schema_name`] and its imports, comments included.
    pub const fn schema_data(self) -> &'static [u8] {
        match self {
            Channel::Tick => fds!("tick"),
            Channel::PlantState => fds!("plant_state"),
            Channel::Setpoint => fds!("setpoint"),
            Channel::Fault => fds!("fault"),
            Channel::CanRx | Channel::CanTx => fds!("can_frame"),
            Channel::RecorderStatus => fds!("recorder_status"),
            Channel::OperatorEvent => fds!("operator_event"),
        }
    }

    /// The channel with this topic, if it is one of the format's.
    pub fn from_topic(topic: &str) -> Option<Channel> {
        Channel::ALL.into_iter().find(|c| c.topic() == topic)
    }

    /// Position in [`Channel::ALL`].
    pub(crate) const fn index(self) -> usize {
        self as usize
    }
}

impl std::fmt::Display for Channel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.topic())
    }
}

/// A message type of the format, with the name of its schema.
pub trait LogMessage: prost::Message + Default {
    /// Fully qualified protobuf name, e.g. `excavlog.v1.Tick`.
    const SCHEMA_NAME: &'static str;
}

macro_rules! log_message {
    ($($ty:ident => $name:literal),* $(,)?) => {
        $(impl LogMessage for pb::$ty {
            const SCHEMA_NAME: &'static str = $name;
        })*
    };
}

log_message! {
    Tick => "excavlog.v1.Tick",
    PlantState => "excavlog.v1.PlantState",
    Setpoint => "excavlog.v1.Setpoint",
    Fault => "excavlog.v1.Fault",
    CanFrame => "excavlog.v1.CanFrame",
    RecorderStatus => "excavlog.v1.RecorderStatus",
    OperatorEvent => "excavlog.v1.OperatorEvent",
}
