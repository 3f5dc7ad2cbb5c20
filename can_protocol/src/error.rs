//! The crate's error type. Every variant names the thing it is about (bus, node, object, joint).

use crate::cia402::DriveState;
use crate::node::NodeId;
use crate::sdo::AbortCode;
use std::time::Duration;

/// The crate-wide result type.
pub type Result<T> = std::result::Result<T, Error>;

/// A bus (interface) name in an error: shared, so that an error raised every cycle (a send to a
/// bus that is off, a full transmit queue) clones a reference count instead of allocating.
pub type BusName = std::sync::Arc<str>;

/// Errors of the CAN transports, the CANopen master and device sides and the CiA 402 profile.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// The transmit queue of the interface is full (ENOBUFS on SocketCAN). A bus problem: the
    /// bus is overloaded, disconnected or not acknowledged; not retried here.
    #[error("bus {bus}: transmit queue full (ENOBUFS); frame {frame_id:03X} not sent")]
    TxQueueFull {
        /// Interface name.
        bus: BusName,
        /// Id of the frame that could not be queued.
        frame_id: u16,
    },
    /// The controller is bus-off; nothing can be sent until it restarts.
    #[error("bus {bus}: controller is bus-off")]
    BusOff {
        /// Interface name.
        bus: BusName,
    },
    /// An I/O error of the transport.
    #[error("bus {bus}: I/O error during {op}: {message} (errno {errno:?})")]
    Io {
        /// Interface name.
        bus: BusName,
        /// What was being done ("open", "send", "recv", "set error mask", ...).
        op: &'static str,
        /// The OS error number, if any.
        errno: Option<i32>,
        /// The OS error message.
        message: String,
    },
    /// The memory bus hub was dropped or the endpoint was detached.
    #[error("bus {bus}: endpoint disconnected")]
    Disconnected {
        /// Bus name.
        bus: BusName,
    },
    /// A node id outside 1..=127.
    #[error("invalid CANopen node id {value} (valid: 1..=127)")]
    InvalidNodeId {
        /// The rejected value.
        value: u32,
    },
    /// The SDO server answered with an abort, or the client aborted.
    #[error("SDO {index:04X}:{sub:02X} on node {node}: aborted with {code}")]
    SdoAbort {
        /// The server node.
        node: NodeId,
        /// Object index.
        index: u16,
        /// Object subindex.
        sub: u8,
        /// The abort code and its meaning.
        code: AbortCode,
    },
    /// No SDO response within the timeout (retryable).
    #[error("SDO {index:04X}:{sub:02X} on node {node}: no response within {timeout:?}")]
    SdoTimeout {
        /// The server node.
        node: NodeId,
        /// Object index.
        index: u16,
        /// Object subindex.
        sub: u8,
        /// The configured timeout.
        timeout: Duration,
    },
    /// A new SDO transfer was requested while one is running.
    #[error("SDO client for node {node} is busy with {index:04X}:{sub:02X}")]
    SdoBusy {
        /// The server node.
        node: NodeId,
        /// Index of the transfer in progress.
        index: u16,
        /// Subindex of the transfer in progress.
        sub: u8,
    },
    /// An SDO upload returned a size other than the one the caller expected.
    #[error("SDO {index:04X}:{sub:02X} on node {node}: expected {expected} bytes, got {got}")]
    SdoSizeMismatch {
        /// The server node.
        node: NodeId,
        /// Object index.
        index: u16,
        /// Object subindex.
        sub: u8,
        /// Expected size in bytes.
        expected: usize,
        /// Received size in bytes.
        got: usize,
    },
    /// An SDO download payload larger than the client's configured limit.
    #[error("SDO {index:04X}:{sub:02X} on node {node}: {len} bytes exceed the limit of {max}")]
    SdoTooLarge {
        /// The server node.
        node: NodeId,
        /// Object index.
        index: u16,
        /// Object subindex.
        sub: u8,
        /// Payload length.
        len: usize,
        /// Limit.
        max: usize,
    },
    /// A PDO mapping that does not fit in a frame or has an unsupported entry.
    #[error("PDO mapping {pdo}: {reason}")]
    InvalidPdoMapping {
        /// Which PDO ("TPDO1 of node 3", ...).
        pdo: String,
        /// What is wrong.
        reason: String,
    },
    /// A received PDO whose length does not match its mapping.
    #[error("PDO {cob_id:03X}: {got} bytes received, mapping needs {expected}")]
    PdoLength {
        /// COB-ID of the PDO.
        cob_id: u16,
        /// Length the mapping needs.
        expected: usize,
        /// Length received.
        got: usize,
    },
    /// A value that does not have the type a PDO field or object needs.
    #[error("{what}: value of type {got} where {expected} is needed")]
    TypeMismatch {
        /// The field or object.
        what: String,
        /// Needed type.
        expected: &'static str,
        /// Given type.
        got: &'static str,
    },
    /// The CiA 402 enable (or disable / quick stop) sequence did not reach its goal in time.
    #[error("joint {joint}: {goal} timed out after {waited:?}, stuck in state {state:?}")]
    DriveTimeout {
        /// Joint name.
        joint: String,
        /// What was being reached ("operation enabled", "switch on disabled", ...).
        goal: &'static str,
        /// The state the drive stayed in.
        state: DriveState,
        /// How long it was in that state.
        waited: Duration,
    },
    /// The drive went to Fault while being enabled or in operation.
    #[error("joint {joint}: drive in fault (statusword {statusword:#06X})")]
    DriveFault {
        /// Joint name.
        joint: String,
        /// The statusword seen.
        statusword: u16,
    },
    /// A position that cannot be represented in the drive's 32-bit counts.
    #[error("joint {joint}: position {position_rad} rad is outside the drive's count range")]
    PositionOutOfRange {
        /// Joint name.
        joint: String,
        /// The rejected position.
        position_rad: f64,
    },
    /// An invalid configuration value.
    #[error("config {key}: invalid value {value}: {reason}")]
    InvalidConfig {
        /// The key (e.g. `joint left_j3 gear_ratio`).
        key: String,
        /// The rejected value, printed.
        value: String,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// A bus whose cyclic load exceeds the budget.
    #[error(
        "bus {bus}: cyclic load {load_percent:.1} % exceeds the budget of {budget_percent:.1} %"
    )]
    BusLoadExceeded {
        /// Bus name.
        bus: String,
        /// Computed worst-case load in percent.
        load_percent: f64,
        /// Budget in percent.
        budget_percent: f64,
    },
    /// A node did not answer (boot-up or heartbeat) in time during start-up.
    #[error("node {node}: {what} not seen within {timeout:?}")]
    NodeTimeout {
        /// The node.
        node: NodeId,
        /// What was awaited.
        what: &'static str,
        /// The timeout.
        timeout: Duration,
    },
    /// A value a drive's set-up read back differs from what the master configured or expects
    /// (mode of operation display, rated current, interpolation period): the node is not used.
    #[error("node {node}: {index:04X}:{sub:02X} ({object}) reads {actual}, expected {expected}")]
    ReadBackMismatch {
        /// The node.
        node: NodeId,
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// What the object is, with the unit or meaning of the values.
        object: &'static str,
        /// The value expected.
        expected: i64,
        /// The value read.
        actual: i64,
    },
    /// A device description (EDS/DCF) that cannot be read or parsed: names the file, the line
    /// (0: the file as a whole), the section and the key.
    #[error("{}", eds_message(file, *line, section, key, reason))]
    Eds {
        /// The file.
        file: String,
        /// Line number, 1-based (0: the file as a whole).
        line: usize,
        /// The section, as written (empty: none).
        section: String,
        /// The key, as written (empty: none).
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A device description that does not allow what the bring-up of the device needs (an
    /// object it writes marked read-only, or absent): the node is not added.
    #[error("{file}: object {index:04X}:{sub:02X}: {reason}")]
    DescribedObject {
        /// The description file.
        file: String,
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// What is wrong.
        reason: String,
    },
    /// A device whose identity (0x1000, 0x1018, 0x6502) read at bring-up is not the one its
    /// description names: the node is not configured, started or enabled.
    #[error(
        "node {node} (joint {joint}): {index:04X}:{sub:02X} ({object}) reads {actual:#010X}, expected {expected:#010X} by {file}"
    )]
    DeviceMismatch {
        /// The node.
        node: NodeId,
        /// The joint.
        joint: String,
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// What the object is and how it is compared.
        object: &'static str,
        /// The value the description names (for 0x6502: the bit that must be set; for the
        /// revision: the major revision in bits 16..31).
        expected: u32,
        /// The value read.
        actual: u32,
        /// The description file.
        file: String,
    },
}

fn eds_message(file: &str, line: usize, section: &str, key: &str, reason: &str) -> String {
    let mut s = file.to_owned();
    if line > 0 {
        s.push_str(&format!(":{line}"));
    }
    s.push(':');
    if !section.is_empty() {
        s.push_str(&format!(" [{section}]"));
    }
    if !key.is_empty() {
        s.push_str(&format!(" {key}"));
    }
    if !section.is_empty() || !key.is_empty() {
        s.push(':');
    }
    s.push(' ');
    s.push_str(reason);
    s
}

impl Error {
    /// Stable snake-case name of the error's kind (the `kind` of the daemon's `node_error` and
    /// `bus_error` events: a name the real-time thread can pass on without formatting).
    pub const fn kind(&self) -> &'static str {
        match self {
            Error::TxQueueFull { .. } => "tx_queue_full",
            Error::BusOff { .. } => "bus_off",
            Error::Io { .. } => "io",
            Error::Disconnected { .. } => "disconnected",
            Error::InvalidNodeId { .. } => "invalid_node_id",
            Error::SdoAbort { .. } => "sdo_abort",
            Error::SdoTimeout { .. } => "sdo_timeout",
            Error::SdoBusy { .. } => "sdo_busy",
            Error::SdoSizeMismatch { .. } => "sdo_size_mismatch",
            Error::SdoTooLarge { .. } => "sdo_too_large",
            Error::InvalidPdoMapping { .. } => "invalid_pdo_mapping",
            Error::PdoLength { .. } => "pdo_length",
            Error::TypeMismatch { .. } => "type_mismatch",
            Error::DriveTimeout { .. } => "drive_timeout",
            Error::DriveFault { .. } => "drive_fault",
            Error::PositionOutOfRange { .. } => "position_out_of_range",
            Error::InvalidConfig { .. } => "invalid_config",
            Error::BusLoadExceeded { .. } => "bus_load_exceeded",
            Error::NodeTimeout { .. } => "node_timeout",
            Error::ReadBackMismatch { .. } => "read_back_mismatch",
            Error::Eds { .. } => "eds",
            Error::DescribedObject { .. } => "described_object",
            Error::DeviceMismatch { .. } => "device_mismatch",
        }
    }

    /// The node the error is about, if it names one by id.
    pub const fn node(&self) -> Option<NodeId> {
        match self {
            Error::SdoAbort { node, .. }
            | Error::SdoTimeout { node, .. }
            | Error::SdoBusy { node, .. }
            | Error::SdoSizeMismatch { node, .. }
            | Error::SdoTooLarge { node, .. }
            | Error::NodeTimeout { node, .. }
            | Error::ReadBackMismatch { node, .. }
            | Error::DeviceMismatch { node, .. } => Some(*node),
            _ => None,
        }
    }

    /// The joint the error is about, if it names one (drive errors).
    pub fn joint(&self) -> Option<&str> {
        match self {
            Error::DriveTimeout { joint, .. }
            | Error::DriveFault { joint, .. }
            | Error::PositionOutOfRange { joint, .. }
            | Error::DeviceMismatch { joint, .. } => Some(joint),
            _ => None,
        }
    }
}
