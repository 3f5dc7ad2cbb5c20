//! Logging set-up: `tracing` to journald under systemd, to stderr otherwise; the candump-format bus
//! log.
//!
//! - [`init`]: installs the global subscriber. Under systemd (`JOURNAL_STREAM` names our stderr)
//!   events go to the journal through [`JournalLayer`] (the native protocol, field names without
//!   prefix: `FAULT=`, `BUS=`, `NODE=`, `JOINT=`, `EMCY_CODE=`, `STATE=`, `MESSAGE_ID=` …, the
//!   table in docs/daemon.md); if the journal socket cannot be reached the daemon falls back to
//!   stderr and says so. [`journal_subscriber`] is the same subscriber for any socket path.
//! - [`log_event`]: turns an [`EventRecord`] from the real-time thread into a `tracing` event with
//!   the names looked up here ([`EventFields`]) and the event kind's fixed [`MESSAGE_IDS`] entry,
//!   off the real-time thread.
//! - [`FrameTap`] / [`CandumpWriter`]: the engine pushes every frame it sends or receives (error
//!   frames and extended ids included, with the kernel's receive time) into a preallocated SPSC
//!   queue (no allocation, never blocks, a full queue drops and counts); a writer thread appends
//!   candump log lines `(sec.usec) iface ID#DATA` to a size-rotated file and/or keeps the last
//!   seconds in a ring that a fault dumps to a file ([`DumpTrigger`]).

mod candump;
mod journal;

pub use candump::{
    CandumpOptions, CandumpSource, CandumpSummary, CandumpWriter, DumpTrigger, FrameTap,
    RingOptions, TappedFrame, candump_channel, format_candump_line, utc_stamp,
};
pub use journal::{
    JOURNAL_SOCKET, JournalLayer, journal_field_name, parse_entry, priority, put_field,
};

use std::path::Path;

use tracing_subscriber::EnvFilter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

use crate::config::NodeRef;
use crate::rt::{Event, EventRecord, Severity};

/// Where the logs go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LogTarget {
    /// The systemd journal, with structured fields.
    Journald,
    /// Standard error (not under systemd, or the journald layer failed: the reason).
    Stderr {
        /// Why not journald, if journald was wanted.
        fallback_reason: Option<String>,
    },
}

/// Logging could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LoggingError {
    /// `logging.level` (or `RUST_LOG`) is not a filter.
    #[error("logging.level = {level:?}: {message}")]
    BadFilter {
        /// The filter text.
        level: String,
        /// The parser's message.
        message: String,
    },
    /// A global subscriber is already installed.
    #[error("a tracing subscriber is already installed")]
    AlreadyInstalled,
    /// The journal socket cannot be reached.
    #[error("journal socket {path}: {source}")]
    Journal {
        /// The socket path.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// True if stderr is the journal stream systemd set up (`JOURNAL_STREAM=<dev>:<ino>` of our fd 2).
pub fn stderr_is_journal() -> bool {
    use std::os::unix::fs::MetadataExt;
    let Some(v) = std::env::var_os("JOURNAL_STREAM") else {
        return false;
    };
    let Some((dev, ino)) = v.to_str().and_then(|s| s.split_once(':')) else {
        return false;
    };
    let (Ok(dev), Ok(ino)) = (dev.parse::<u64>(), ino.parse::<u64>()) else {
        return false;
    };
    std::fs::metadata("/proc/self/fd/2").is_ok_and(|m| m.dev() == dev && m.ino() == ino)
}

fn env_filter(level: &str) -> Result<EnvFilter, LoggingError> {
    let filter_text = std::env::var("RUST_LOG").unwrap_or_else(|_| level.to_owned());
    EnvFilter::try_new(&filter_text).map_err(|e| LoggingError::BadFilter {
        level: filter_text.clone(),
        message: e.to_string(),
    })
}

/// The daemon's journal subscriber: the filter `level` (`RUST_LOG` overrides it) and a
/// [`JournalLayer`] sending to `socket` with `SYSLOG_IDENTIFIER=clampd`. [`init`] installs it
/// with [`JOURNAL_SOCKET`]; tests point it at their own socket.
pub fn journal_subscriber(
    level: &str,
    socket: &Path,
) -> Result<impl tracing::Subscriber + Send + Sync + 'static, LoggingError> {
    let filter = env_filter(level)?;
    let layer =
        JournalLayer::connect(socket, "clampd").map_err(|source| LoggingError::Journal {
            path: socket.display().to_string(),
            source,
        })?;
    Ok(tracing_subscriber::registry().with(filter).with(layer))
}

/// Installs the global subscriber with the filter `level` (`RUST_LOG` overrides it), to journald
/// when running under systemd and to stderr otherwise.
pub fn init(level: &str) -> Result<LogTarget, LoggingError> {
    let filter = env_filter(level)?;
    if stderr_is_journal() {
        match journal_subscriber(level, Path::new(JOURNAL_SOCKET)) {
            Ok(subscriber) => {
                subscriber
                    .try_init()
                    .map_err(|_| LoggingError::AlreadyInstalled)?;
                return Ok(LogTarget::Journald);
            }
            Err(e) => {
                let reason = format!("journald layer failed: {e}");
                stderr_registry(tracing_subscriber::registry().with(filter))?;
                tracing::warn!(reason = %reason, "logging to stderr instead of journald");
                return Ok(LogTarget::Stderr {
                    fallback_reason: Some(reason),
                });
            }
        }
    }
    stderr_registry(tracing_subscriber::registry().with(filter))?;
    Ok(LogTarget::Stderr {
        fallback_reason: None,
    })
}

fn stderr_registry<S>(registry: S) -> Result<(), LoggingError>
where
    S: tracing::Subscriber
        + for<'a> tracing_subscriber::registry::LookupSpan<'a>
        + Send
        + Sync
        + 'static,
{
    // Under systemd (journal unavailable) the journal adds its own timestamps: leave them out.
    let under_systemd = std::env::var_os("INVOCATION_ID").is_some();
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false);
    let result = if under_systemd {
        registry.with(fmt.without_time()).try_init()
    } else {
        registry.with(fmt).try_init()
    };
    result.map_err(|_| LoggingError::AlreadyInstalled)
}

fn node_name(nodes: &[NodeRef], i: usize) -> (&str, &str, u8) {
    nodes
        .get(i)
        .map_or(("?", "?", 0), |n| (n.name.as_str(), n.bus.as_str(), n.node))
}

fn bus_name(buses: &[String], i: u8) -> &str {
    buses.get(usize::from(i)).map_or("?", String::as_str)
}

/// A one-line description of an event with names (`heartbeat lost: left_j3 (can1 node 3)`).
pub fn describe_event(e: &Event, nodes: &[NodeRef], buses: &[String]) -> String {
    let node = |slot: &crate::rt::NodeSlot| {
        let (name, bus, id) = node_name(nodes, slot.index());
        format!("{name} ({bus} node {id})")
    };
    match e {
        Event::BusOff { bus } => format!("bus-off on {}", bus_name(buses, bus.0)),
        Event::BusErrorPassive { bus } => format!("{} is error-passive", bus_name(buses, bus.0)),
        Event::BusRecovered { bus } => format!("{} recovered", bus_name(buses, bus.0)),
        Event::TxQueueFull { bus } => {
            format!(
                "{}: transmit queue full, frames lost",
                bus_name(buses, bus.0)
            )
        }
        Event::HeartbeatLost { node: n } => format!("heartbeat lost: {}", node(n)),
        Event::HeartbeatRestored { node: n } => format!("heartbeat restored: {}", node(n)),
        Event::NodeRebooted { node: n } => format!("node rebooted: {}", node(n)),
        Event::PdoMissing { node: n, cycles } => {
            format!("TPDO missing for {cycles} cycles: {}", node(n))
        }
        Event::PdoRestored { node: n } => format!("TPDO restored: {}", node(n)),
        Event::Emergency {
            node: n,
            error_code,
            error_register,
        } => format!(
            "EMCY from {}: error code {error_code:#06x}, register {error_register:#04x}",
            node(n)
        ),
        Event::DriveFault { joint, statusword } => {
            format!(
                "drive fault: {} (statusword {statusword:#06x})",
                joint.name()
            )
        }
        Event::NodeError {
            node: n,
            kind,
            stuck,
        } => match stuck {
            Some(can_protocol::cia402::DriveState::QuickStopActive) => format!(
                "CANopen master error on {}: {kind}, stuck in quick stop active: the drive's own \
                 quick stop (0x6007), e.g. it lost the master heartbeat while its bus was down; \
                 it holds its position, reset-fault enables it again",
                node(n)
            ),
            Some(state) => format!(
                "CANopen master error on {}: {kind}, stuck in {}",
                node(n),
                state.name()
            ),
            None => format!("CANopen master error on {}: {kind}", node(n)),
        },
        Event::MasterError { bus, kind } => {
            format!("CANopen master error on {}: {kind}", bus_name(buses, bus.0))
        }
        Event::FtStale { node: n, cycles } => {
            format!("F/T sensor stale for {cycles} cycles: {}", node(n))
        }
        Event::FtSaturated { node: n } => {
            format!("F/T sensor saturated or non-finite: {}", node(n))
        }
        Event::FtRestored { node: n } => format!("F/T sensor fresh again: {}", node(n)),
        Event::JointNearLimit {
            joint,
            position,
            limit,
        } => format!(
            "{} near its limit: {position:.4} rad (limit {limit:.4} rad)",
            joint.name()
        ),
        Event::ContactLost { arm } => {
            format!(
                "{} pad lost contact",
                if *arm == 0 { "left" } else { "right" }
            )
        }
        Event::Slip {
            arm,
            distance,
            speed,
            squeeze,
        } => format!(
            "slip: the object slid in the grip ({} pad), estimated {:.1} mm at {:.0} mm/s, squeeze {squeeze:.1} N",
            if *arm == 0 { "left" } else { "right" },
            distance * 1e3,
            speed * 1e3
        ),
        Event::ObjectLost { distance } => format!(
            "object lost: still sliding with the squeeze at contact.f_max (estimated {:.1} mm); holding",
            distance * 1e3
        ),
        Event::GraspInvalid => "grasp invalid: Q (eq. 5) is ill-conditioned".to_owned(),
        Event::SqueezeLimited {
            limit,
            beyond_capacity,
        } => {
            if *beyond_capacity {
                format!(
                    "squeezing at the {limit:.1} N limit: eq. (9) has no solution within it \
                     (load beyond the modelled friction capacity)"
                )
            } else {
                format!("squeezing at the {limit:.1} N limit: eq. (9)'s optimum lies above it")
            }
        }
        Event::SqueezeWithinLimit => "squeeze target below its limit again".to_owned(),
        Event::ControllerHold { flags } => {
            let names: Vec<&str> = control::Flags::ALL
                .iter()
                .filter(|(_, f)| control::Flags(*flags).contains(*f))
                .map(|(n, _)| *n)
                .collect();
            format!("controller dropped to hold: {}", names.join(", "))
        }
        Event::SolverFailed { stage, status } => {
            format!("solver failed: {stage:?} status {status}")
        }
        Event::StateChanged { from, to } => format!("state {} -> {}", from.name(), to.name()),
        Event::FaultCleared => "faults cleared".to_owned(),
        Event::Overrun { late_us, skipped } => {
            format!("cycle overrun by {late_us} µs, {skipped} cycle(s) skipped")
        }
        Event::DeadlineMissed { late_us } => {
            format!("targets sent {late_us} µs after the deadline")
        }
    }
}

/// The journal's `MESSAGE_ID` of each event kind (`FAULT=` value → a fixed 128-bit id, as
/// systemd catalog ids are written: 32 lower-case hex digits). Never change an id: field
/// engineers' filters (`journalctl MESSAGE_ID=…`) depend on them. docs/daemon.md lists them.
pub const MESSAGE_IDS: [(&str, &str); 29] = [
    ("bus_off", "81023e9c5fc445388d4df01fdfa9dd24"),
    ("bus_error_passive", "6e34406c0729458b82c8e569dec85cfa"),
    ("bus_recovered", "7e3eb48030d047cb81812eeea5b9a82f"),
    ("tx_queue_full", "65a8ef42969a4fd7ac33ec6ad14324bf"),
    ("heartbeat_lost", "d1b2eb30b447463e8263ed83ecaef1db"),
    ("heartbeat_restored", "379a118be99849049050a158498bfe06"),
    ("node_rebooted", "033cdc3eb76148e6858a2bb27042d689"),
    ("pdo_missing", "413a23deb695494cb545deb294a1de53"),
    ("pdo_restored", "fc1ddde12c7a4d078267a88c4834bd5a"),
    ("emergency", "74dbd9293f304606912b0792e337e833"),
    ("drive_fault", "143663a3093e4c83a13dede19b8e433e"),
    ("node_error", "9d188ac72583472a96600b26885a2661"),
    ("master_error", "76e2e124474e4d1a87fb0c5a174930d6"),
    ("ft_stale", "8eb352f395464a2fa3f6cd8b806ea4d1"),
    ("ft_saturated", "e5ea0c870c6f42db9211d45afca42f77"),
    ("ft_restored", "24f6afc530e0489ca6764650882fd12f"),
    ("joint_near_limit", "29470b1009f447e78cc8dd74bc1511a3"),
    ("contact_lost", "3b2f92fad5294fa0992ccc9e37819dee"),
    ("slip", "4c34dc99d4cb4cc3b6738d5b89368d7a"),
    ("object_lost", "252bd15e510c4b3e8d7d51cd8b38b375"),
    ("grasp_invalid", "91f2b838715949b5bd2102a307137cf7"),
    ("squeeze_limited", "f8b6b0bec4164775a3cced57209663a5"),
    ("squeeze_within_limit", "87ba9f2d5b1e4757b56717ea7ecd2117"),
    ("solver_failed", "d05750e394bd47639f15b5d19b8902da"),
    ("controller_hold", "9be01d38394c44709d75bd2b56e3b29a"),
    ("state_changed", "83b1dafa4ae1417c849ba376cc62456c"),
    ("fault_cleared", "efcf4682911a424f9a03e927e7deed2a"),
    ("overrun", "1b699638a2864dffbce52030bfd96b9f"),
    ("deadline_missed", "92b845155fa94ffd9ae50d7472076631"),
];

/// The `MESSAGE_ID`s of the faults the service itself reports about the real-time loop (the
/// supervisor's watchdog check), with `FAULT=` and `CYCLE=` like the loop's events.
pub const SERVICE_MESSAGE_IDS: [(&str, &str); 3] = [
    ("loop_stalled", "0579664d0f3240168ea14a3108b30182"),
    ("loop_resumed", "4e6c46a41a154e8892d37b6990771311"),
    ("loop_died", "00c17a3488bf4836b1fe21c075b449b1"),
];

/// The `MESSAGE_ID` of an event kind by its name ([`Event::name`], or one of
/// [`SERVICE_MESSAGE_IDS`]), if it has one.
pub fn message_id(name: &str) -> Option<&'static str> {
    MESSAGE_IDS
        .iter()
        .chain(SERVICE_MESSAGE_IDS.iter())
        .find(|(n, _)| *n == name)
        .map(|(_, id)| *id)
}

/// The structured fields of one logged event (absent fields are not sent). Field names in the
/// journal are these names upper-cased (docs/daemon.md, "Journal fields").
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EventFields<'a> {
    /// Cycle counter of the loop.
    pub cycle: u64,
    /// The event's name ([`Event::name`]).
    pub fault: &'static str,
    /// The event kind's fixed id ([`MESSAGE_IDS`]).
    pub message_id: Option<&'static str>,
    /// Bus name (`[[bus]] name`).
    pub bus: Option<&'a str>,
    /// CANopen node id.
    pub node: Option<u8>,
    /// Joint name, for a drive's events.
    pub joint: Option<&'a str>,
    /// Sensor name, for an F/T sensor's events.
    pub sensor: Option<&'a str>,
    /// EMCY error code, `0x` and 4 hex digits.
    pub emcy_code: Option<String>,
    /// EMCY error register (0x1001), `0x` and 2 hex digits.
    pub emcy_register: Option<String>,
    /// CiA 402 statusword, `0x` and 4 hex digits.
    pub statusword: Option<String>,
    /// The new engine state.
    pub state: Option<&'static str>,
    /// The engine state before.
    pub from_state: Option<&'static str>,
    /// `left` or `right`.
    pub arm: Option<&'static str>,
    /// Consecutive cycles without a PDO or a fresh sample.
    pub cycles: Option<u32>,
    /// Joint position, rad.
    pub position_rad: Option<f64>,
    /// The joint limit it is near, rad.
    pub limit_rad: Option<f64>,
    /// Estimated slip distance, mm.
    pub distance_mm: Option<f64>,
    /// Estimated slip speed, mm/s.
    pub speed_mm_s: Option<f64>,
    /// Measured squeeze, N.
    pub squeeze_n: Option<f64>,
    /// `contact.f_max`, N.
    pub limit_n: Option<f64>,
    /// Eq. (9) infeasible within the limit.
    pub beyond_capacity: Option<bool>,
    /// Controller flags (`control::Flags` names, comma-separated).
    pub flags: Option<String>,
    /// The solver stage that failed.
    pub stage: Option<&'static str>,
    /// The solver's status code.
    pub status: Option<u8>,
    /// The CANopen master error's kind (`can_protocol::Error::kind`: `drive_timeout`, ...).
    pub error_kind: Option<&'static str>,
    /// How late, µs.
    pub late_us: Option<u32>,
    /// Cycles skipped.
    pub skipped: Option<u32>,
}

fn arm_name(arm: u8) -> &'static str {
    if arm == 0 { "left" } else { "right" }
}

impl<'a> EventFields<'a> {
    /// The fields of `r`, names looked up in the node table and bus list.
    pub fn of(r: &EventRecord, nodes: &'a [NodeRef], buses: &'a [String]) -> EventFields<'a> {
        let name = r.event.name();
        let mut f = EventFields {
            cycle: r.cycle,
            fault: name,
            message_id: message_id(name),
            ..EventFields::default()
        };
        let node = |f: &mut EventFields<'a>, i: usize| {
            if let Some(n) = nodes.get(i) {
                f.bus = Some(n.bus.as_str());
                f.node = Some(n.node);
                if n.sensor {
                    f.sensor = Some(n.name.as_str());
                } else {
                    f.joint = Some(n.name.as_str());
                }
            }
        };
        match r.event {
            Event::BusOff { bus }
            | Event::BusErrorPassive { bus }
            | Event::BusRecovered { bus }
            | Event::TxQueueFull { bus } => f.bus = Some(bus_name(buses, bus.0)),
            Event::HeartbeatLost { node: n }
            | Event::HeartbeatRestored { node: n }
            | Event::NodeRebooted { node: n }
            | Event::PdoRestored { node: n }
            | Event::FtSaturated { node: n }
            | Event::FtRestored { node: n } => node(&mut f, n.index()),
            Event::PdoMissing { node: n, cycles } | Event::FtStale { node: n, cycles } => {
                node(&mut f, n.index());
                f.cycles = Some(cycles);
            }
            Event::Emergency {
                node: n,
                error_code,
                error_register,
            } => {
                node(&mut f, n.index());
                f.emcy_code = Some(format!("{error_code:#06x}"));
                f.emcy_register = Some(format!("{error_register:#04x}"));
            }
            Event::NodeError { node: n, kind, .. } => {
                node(&mut f, n.index());
                f.error_kind = Some(kind);
            }
            Event::MasterError { bus, kind } => {
                f.bus = Some(bus_name(buses, bus.0));
                f.error_kind = Some(kind);
            }
            Event::DriveFault { joint, statusword } => {
                match nodes
                    .iter()
                    .position(|n| !n.sensor && n.name == joint.name())
                {
                    Some(i) => node(&mut f, i),
                    None => f.joint = Some(joint.name()),
                }
                f.statusword = Some(format!("{statusword:#06x}"));
            }
            Event::JointNearLimit {
                joint,
                position,
                limit,
            } => {
                f.joint = Some(joint.name());
                f.position_rad = Some(position);
                f.limit_rad = Some(limit);
            }
            Event::ContactLost { arm } => f.arm = Some(arm_name(arm)),
            Event::Slip {
                arm,
                distance,
                speed,
                squeeze,
            } => {
                f.arm = Some(arm_name(arm));
                f.distance_mm = Some(distance * 1e3);
                f.speed_mm_s = Some(speed * 1e3);
                f.squeeze_n = Some(squeeze);
            }
            Event::ObjectLost { distance } => f.distance_mm = Some(distance * 1e3),
            Event::SqueezeLimited {
                limit,
                beyond_capacity,
            } => {
                f.limit_n = Some(limit);
                f.beyond_capacity = Some(beyond_capacity);
            }
            Event::ControllerHold { flags } => {
                let names: Vec<&str> = control::Flags::ALL
                    .iter()
                    .filter(|(_, fl)| control::Flags(flags).contains(*fl))
                    .map(|(n, _)| *n)
                    .collect();
                f.flags = Some(names.join(","));
            }
            Event::SolverFailed { stage, status } => {
                f.stage = Some(match stage {
                    crate::rt::SolverStage::InternalForce => "internal_force",
                    crate::rt::SolverStage::HqpLevel1 => "hqp_level1",
                    crate::rt::SolverStage::HqpLevel2 => "hqp_level2",
                });
                f.status = Some(status);
            }
            Event::StateChanged { from, to } => {
                f.state = Some(to.name());
                f.from_state = Some(from.name());
            }
            Event::Overrun { late_us, skipped } => {
                f.late_us = Some(late_us);
                f.skipped = Some(skipped);
            }
            Event::DeadlineMissed { late_us } => f.late_us = Some(late_us),
            Event::GraspInvalid | Event::SqueezeWithinLimit | Event::FaultCleared => {}
        }
        f
    }
}

/// Logs one event from the real-time thread with structured fields ([`EventFields`]), names
/// looked up from the node table and bus list: faults at error, warnings at warn, the rest at
/// info.
pub fn log_event(r: &EventRecord, nodes: &[NodeRef], buses: &[String]) {
    let text = describe_event(&r.event, nodes, buses);
    let f = EventFields::of(r, nodes, buses);
    macro_rules! emit {
        ($lvl:ident) => {
            tracing::$lvl!(
                cycle = f.cycle,
                fault = f.fault,
                message_id = f.message_id,
                bus = f.bus,
                node = f.node,
                joint = f.joint,
                sensor = f.sensor,
                emcy_code = f.emcy_code.as_deref(),
                emcy_register = f.emcy_register.as_deref(),
                statusword = f.statusword.as_deref(),
                state = f.state,
                from_state = f.from_state,
                arm = f.arm,
                cycles = f.cycles,
                position_rad = f.position_rad,
                limit_rad = f.limit_rad,
                distance_mm = f.distance_mm,
                speed_mm_s = f.speed_mm_s,
                squeeze_n = f.squeeze_n,
                limit_n = f.limit_n,
                beyond_capacity = f.beyond_capacity,
                flags = f.flags.as_deref(),
                stage = f.stage,
                status = f.status,
                error_kind = f.error_kind,
                late_us = f.late_us,
                skipped = f.skipped,
                "{text}"
            )
        };
    }
    match r.event.severity() {
        Severity::Fault => emit!(error),
        Severity::Warning => emit!(warn),
        Severity::Info => emit!(info),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::rt::{BusIndex, JointIndex, NodeSlot};

    #[test]
    fn events_are_described_with_the_configured_names() {
        let c = Config::default();
        let nodes = c.node_table();
        let buses: Vec<String> = c.bus.iter().map(|b| b.name.clone()).collect();
        let slot = NodeSlot::new(2).expect("slot");
        assert_eq!(
            describe_event(&Event::HeartbeatLost { node: slot }, &nodes, &buses),
            "heartbeat lost: left_j3 (can1 node 3)"
        );
        assert_eq!(
            describe_event(&Event::BusOff { bus: BusIndex(7) }, &nodes, &buses),
            "bus-off on can7"
        );
        // A drive the master could not enable: the state it stayed in is named, and Quick stop
        // active (the drive's own reaction to losing the master heartbeat) says what it means.
        let stuck = |state| {
            describe_event(
                &Event::NodeError {
                    node: slot,
                    kind: "drive_timeout",
                    stuck: Some(state),
                },
                &nodes,
                &buses,
            )
        };
        let q = stuck(can_protocol::cia402::DriveState::QuickStopActive);
        assert!(
            q.starts_with("CANopen master error on left_j3 (can1 node 3): drive_timeout, stuck in quick stop active")
                && q.contains("0x6007")
                && q.contains("master heartbeat"),
            "{q}"
        );
        assert_eq!(
            stuck(can_protocol::cia402::DriveState::Fault),
            "CANopen master error on left_j3 (can1 node 3): drive_timeout, stuck in fault"
        );
        let ft = NodeSlot::new(15).expect("slot");
        assert!(
            describe_event(
                &Event::FtStale {
                    node: ft,
                    cycles: 5
                },
                &nodes,
                &buses
            )
            .contains("right_ft (can7 node 41)")
        );
        let j6 = JointIndex::new(5).expect("joint");
        assert!(
            describe_event(
                &Event::JointNearLimit {
                    joint: j6,
                    position: 0.79,
                    limit: 0.8
                },
                &nodes,
                &buses
            )
            .starts_with("left_j6 near its limit")
        );
        let over = describe_event(
            &Event::SqueezeLimited {
                limit: 80.0,
                beyond_capacity: true,
            },
            &nodes,
            &buses,
        );
        assert!(
            over.contains("80.0 N limit") && over.contains("friction capacity"),
            "{over}"
        );
        let hold = describe_event(
            &Event::ControllerHold {
                flags: (control::Flags::TRACKING | control::Flags::FAULT_HOLD).0,
            },
            &nodes,
            &buses,
        );
        assert!(
            hold.contains("TRACKING") && hold.contains("FAULT_HOLD"),
            "{hold}"
        );
        // Out-of-table indices do not panic.
        let far = NodeSlot::new(31).expect("slot");
        assert!(describe_event(&Event::PdoRestored { node: far }, &nodes, &buses).contains('?'));
    }

    #[derive(Clone, Default)]
    struct Buf(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

    impl std::io::Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0
                .lock()
                .map_err(|_| std::io::Error::other("poisoned"))?
                .extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn logged_events_carry_cycle_fault_bus_node_and_joint_fields() {
        let c = Config::default();
        let nodes = c.node_table();
        let buses: Vec<String> = c.bus.iter().map(|b| b.name.clone()).collect();
        let buf = Buf::default();
        let writer = buf.clone();
        let subscriber = tracing_subscriber::fmt()
            .with_writer(move || writer.clone())
            .with_ansi(false)
            .without_time()
            .finish();
        tracing::subscriber::with_default(subscriber, || {
            let rec = |cycle, event| EventRecord { cycle, event };
            log_event(
                &rec(
                    17,
                    Event::HeartbeatLost {
                        node: NodeSlot::new(2).expect("slot"),
                    },
                ),
                &nodes,
                &buses,
            );
            log_event(&rec(18, Event::BusOff { bus: BusIndex(5) }), &nodes, &buses);
            log_event(
                &rec(
                    19,
                    Event::DriveFault {
                        joint: JointIndex::new(12).expect("joint"),
                        statusword: 0x0218,
                    },
                ),
                &nodes,
                &buses,
            );
            log_event(
                &rec(
                    20,
                    Event::HeartbeatRestored {
                        node: NodeSlot::new(2).expect("slot"),
                    },
                ),
                &nodes,
                &buses,
            );
        });
        let text = String::from_utf8(buf.0.lock().expect("lock").clone()).expect("utf-8");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4, "{text}");
        assert!(lines[0].starts_with("ERROR"), "{}", lines[0]);
        for f in [
            "cycle=17",
            "fault=\"heartbeat_lost\"",
            "bus=\"can1\"",
            "node=3",
            "joint=\"left_j3\"",
        ] {
            assert!(lines[0].contains(f), "{f} not in {}", lines[0]);
        }
        assert!(lines[1].contains("bus=\"can5\"") && lines[1].contains("fault=\"bus_off\""));
        assert!(lines[2].contains("joint=\"right_j6\"") && lines[2].contains("statusword 0x0218"));
        assert!(
            lines[3].starts_with(" INFO") || lines[3].starts_with("INFO"),
            "{}",
            lines[3]
        );
    }

    #[test]
    fn a_foreign_journal_stream_is_not_our_stderr() {
        // The test's stderr is not a journal stream with inode 1 on device 1.
        assert!(
            std::env::var_os("JOURNAL_STREAM").is_some() || !stderr_is_journal(),
            "no JOURNAL_STREAM means not the journal"
        );
    }

    /// One event of every kind (node events twice: a drive's node and a sensor's).
    fn sample_events() -> Vec<Event> {
        use crate::rt::{EngineState, SolverStage};
        let drive = NodeSlot::new(2).expect("slot");
        let ft = NodeSlot::new(15).expect("slot");
        let joint = JointIndex::new(12).expect("joint");
        let bus = BusIndex(5);
        let all = vec![
            Event::BusOff { bus },
            Event::BusErrorPassive { bus },
            Event::BusRecovered { bus },
            Event::TxQueueFull { bus },
            Event::HeartbeatLost { node: drive },
            Event::HeartbeatLost { node: ft },
            Event::HeartbeatRestored { node: drive },
            Event::HeartbeatRestored { node: ft },
            Event::NodeRebooted { node: drive },
            Event::NodeRebooted { node: ft },
            Event::PdoMissing {
                node: drive,
                cycles: 3,
            },
            Event::PdoMissing {
                node: ft,
                cycles: 3,
            },
            Event::PdoRestored { node: drive },
            Event::PdoRestored { node: ft },
            Event::Emergency {
                node: drive,
                error_code: 0x8130,
                error_register: 0x11,
            },
            Event::Emergency {
                node: ft,
                error_code: 0xff00,
                error_register: 0x01,
            },
            Event::DriveFault {
                joint,
                statusword: 0x0218,
            },
            Event::NodeError {
                node: drive,
                kind: "drive_timeout",
                stuck: Some(can_protocol::cia402::DriveState::QuickStopActive),
            },
            Event::NodeError {
                node: ft,
                kind: "sdo_timeout",
                stuck: None,
            },
            Event::MasterError { bus, kind: "io" },
            Event::FtStale {
                node: ft,
                cycles: 5,
            },
            Event::FtSaturated { node: ft },
            Event::FtRestored { node: ft },
            Event::JointNearLimit {
                joint,
                position: 0.79,
                limit: 0.8,
            },
            Event::ContactLost { arm: 1 },
            Event::Slip {
                arm: 0,
                distance: 0.0012,
                speed: 0.004,
                squeeze: 42.0,
            },
            Event::ObjectLost { distance: 0.02 },
            Event::GraspInvalid,
            Event::SqueezeLimited {
                limit: 80.0,
                beyond_capacity: true,
            },
            Event::SqueezeWithinLimit,
            Event::SolverFailed {
                stage: SolverStage::HqpLevel1,
                status: 4,
            },
            Event::ControllerHold {
                flags: control::Flags::TRACKING.0,
            },
            Event::StateChanged {
                from: EngineState::Clamped,
                to: EngineState::Fault,
            },
            Event::FaultCleared,
            Event::Overrun {
                late_us: 250,
                skipped: 1,
            },
            Event::DeadlineMissed { late_us: 120 },
        ];
        // A new event kind fails to compile here until it is added above (and to MESSAGE_IDS and
        // the table in docs/daemon.md).
        for e in &all {
            match e {
                Event::BusOff { .. }
                | Event::BusErrorPassive { .. }
                | Event::BusRecovered { .. }
                | Event::TxQueueFull { .. }
                | Event::HeartbeatLost { .. }
                | Event::HeartbeatRestored { .. }
                | Event::NodeRebooted { .. }
                | Event::PdoMissing { .. }
                | Event::PdoRestored { .. }
                | Event::Emergency { .. }
                | Event::DriveFault { .. }
                | Event::NodeError { .. }
                | Event::MasterError { .. }
                | Event::FtStale { .. }
                | Event::FtSaturated { .. }
                | Event::FtRestored { .. }
                | Event::JointNearLimit { .. }
                | Event::ContactLost { .. }
                | Event::Slip { .. }
                | Event::ObjectLost { .. }
                | Event::GraspInvalid
                | Event::SqueezeLimited { .. }
                | Event::SqueezeWithinLimit
                | Event::SolverFailed { .. }
                | Event::ControllerHold { .. }
                | Event::StateChanged { .. }
                | Event::FaultCleared
                | Event::Overrun { .. }
                | Event::DeadlineMissed { .. } => {}
            }
        }
        all
    }

    #[test]
    fn every_event_kind_has_its_own_message_id_in_systemd_id128_form() {
        let kinds: std::collections::BTreeSet<&str> =
            sample_events().iter().map(Event::name).collect();
        assert_eq!(kinds.len(), MESSAGE_IDS.len(), "one id per event kind");
        for k in &kinds {
            assert!(message_id(k).is_some(), "{k} has no MESSAGE_ID");
        }
        let ids: std::collections::BTreeSet<&str> = MESSAGE_IDS
            .iter()
            .chain(SERVICE_MESSAGE_IDS.iter())
            .map(|(_, id)| *id)
            .collect();
        assert_eq!(
            ids.len(),
            MESSAGE_IDS.len() + SERVICE_MESSAGE_IDS.len(),
            "ids are distinct"
        );
        for (name, _) in SERVICE_MESSAGE_IDS {
            assert!(!kinds.contains(name), "{name} is also an event kind");
        }
        for id in ids {
            assert!(
                id.len() == 32
                    && id
                        .bytes()
                        .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)),
                "{id} is not 32 lower-case hex digits"
            );
        }
    }

    /// The entries a journal socket received while `f` ran, parsed. A reader thread drains the
    /// socket meanwhile: a datagram socket queues only a few entries (`net.unix.max_dgram_qlen`),
    /// and the layer's send blocks when the queue is full, as with journald.
    fn journal_entries(tag: &str, f: impl FnOnce()) -> Vec<Vec<(String, Vec<u8>)>> {
        let dir = std::env::temp_dir().join(format!("clampd-journal-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("socket");
        let sock = std::os::unix::net::UnixDatagram::bind(&path).expect("bind");
        sock.set_read_timeout(Some(std::time::Duration::from_millis(200)))
            .expect("timeout");
        let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let reader_done = std::sync::Arc::clone(&done);
        let reader = std::thread::spawn(move || {
            let mut out = Vec::new();
            let mut buf = vec![0u8; 1 << 16];
            loop {
                match sock.recv(&mut buf) {
                    Ok(0) => {}
                    Ok(n) => out.push(parse_entry(&buf[..n]).expect("well-formed entry")),
                    Err(_) if reader_done.load(std::sync::atomic::Ordering::Acquire) => break,
                    Err(_) => {}
                }
            }
            out
        });
        let sub = journal_subscriber("info", &path).expect("subscriber");
        tracing::subscriber::with_default(sub, f);
        done.store(true, std::sync::atomic::Ordering::Release);
        let out = reader.join().expect("reader");
        let _ = std::fs::remove_dir_all(&dir);
        out
    }

    #[test]
    fn the_journal_field_table_in_the_docs_is_what_the_daemon_sends() {
        let c = Config::default();
        let nodes = c.node_table();
        let buses: Vec<String> = c.bus.iter().map(|b| b.name.clone()).collect();
        let samples = sample_events();
        let entries = journal_entries("doc", || {
            for (i, e) in samples.iter().enumerate() {
                let r = EventRecord {
                    cycle: i as u64,
                    event: *e,
                };
                log_event(&r, &nodes, &buses);
            }
        });
        assert_eq!(entries.len(), samples.len());
        // The documented table: | `name` | `id` | priority | fields | when |
        let doc = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/daemon.md"),
        )
        .expect("docs/daemon.md");
        let mut documented = std::collections::BTreeMap::new();
        for line in doc.lines() {
            let cells: Vec<&str> = line.split('|').map(str::trim).collect();
            if cells.len() == 7
                && let Some(name) = cells[1].strip_prefix('`').and_then(|c| c.strip_suffix('`'))
                && let Some(id) = cells[2].strip_prefix('`').and_then(|c| c.strip_suffix('`'))
                && message_id(name).is_some()
            {
                let fields: std::collections::BTreeSet<String> = cells[4]
                    .split('`')
                    .skip(1)
                    .step_by(2)
                    .map(str::to_owned)
                    .collect();
                documented.insert(
                    name.to_owned(),
                    (id.to_owned(), cells[3].to_owned(), fields),
                );
            }
        }
        assert_eq!(
            documented.len(),
            MESSAGE_IDS.len() + SERVICE_MESSAGE_IDS.len(),
            "one row per event kind"
        );
        for (name, id) in SERVICE_MESSAGE_IDS {
            let (doc_id, _, fields) = &documented[name];
            assert_eq!(doc_id, id, "{name}");
            assert!(fields.is_empty(), "{name}: {fields:?}");
        }
        let common = [
            "PRIORITY",
            "SYSLOG_IDENTIFIER",
            "TARGET",
            "CODE_FILE",
            "CODE_LINE",
            "MESSAGE",
            "CYCLE",
            "FAULT",
            "MESSAGE_ID",
        ];
        let mut seen: std::collections::BTreeMap<String, std::collections::BTreeSet<String>> =
            Default::default();
        for (e, entry) in samples.iter().zip(&entries) {
            let value = |k: &str| {
                entry
                    .iter()
                    .find(|(n, _)| n == k)
                    .map(|(_, v)| String::from_utf8_lossy(v).into_owned())
            };
            let (id, prio, fields) = &documented[e.name()];
            assert_eq!(value("FAULT").as_deref(), Some(e.name()));
            assert_eq!(value("MESSAGE_ID").as_ref(), Some(id), "{}", e.name());
            assert_eq!(value("SYSLOG_IDENTIFIER").as_deref(), Some("clampd"));
            assert!(
                prio.starts_with(&value("PRIORITY").expect("PRIORITY")),
                "{}: {prio}",
                e.name()
            );
            let names: std::collections::BTreeSet<String> = entry
                .iter()
                .map(|(n, _)| n.clone())
                .filter(|n| !common.contains(&n.as_str()))
                .collect();
            assert!(
                names.is_subset(fields),
                "{}: sent {names:?}, documented {fields:?}",
                e.name()
            );
            seen.entry(e.name().to_owned()).or_default().extend(names);
        }
        for (name, (_, _, fields)) in &documented {
            if let Some(sent) = seen.get(name) {
                assert_eq!(sent, fields, "{name}: documented fields never sent");
            }
        }
    }
}
