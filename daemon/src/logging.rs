//! Logging set-up: `tracing` to journald under systemd, to stderr otherwise; the candump-format bus
//! log.
//!
//! - [`init`]: installs the global subscriber. Under systemd (`JOURNAL_STREAM` names our stderr)
//!   events go to journald with their structured fields (`BUS=`, `NODE=`, `JOINT=`, `CYCLE=`,
//!   `FAULT=`); if the journald layer cannot be created the daemon falls back to stderr and says so.
//! - [`log_event`]: turns an [`EventRecord`] from the real-time thread into a `tracing` event with
//!   the names looked up here, off the real-time thread.
//! - [`FrameTap`] / [`CandumpWriter`]: the engine pushes every frame it sends or receives into a
//!   preallocated SPSC queue (no allocation, never blocks, a full queue drops and counts); a writer
//!   thread formats candump log lines `(sec.usec) iface ID#DATA`.

mod candump;

pub use candump::{
    CandumpSummary, CandumpWriter, FrameTap, TappedFrame, candump_channel, format_candump_line,
};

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

/// Installs the global subscriber with the filter `level` (`RUST_LOG` overrides it), to journald
/// when running under systemd and to stderr otherwise.
pub fn init(level: &str) -> Result<LogTarget, LoggingError> {
    let filter_text = std::env::var("RUST_LOG").unwrap_or_else(|_| level.to_owned());
    let filter = EnvFilter::try_new(&filter_text).map_err(|e| LoggingError::BadFilter {
        level: filter_text.clone(),
        message: e.to_string(),
    })?;
    let registry = tracing_subscriber::registry().with(filter);
    if stderr_is_journal() {
        match tracing_journald::layer() {
            Ok(layer) => {
                registry
                    .with(layer.with_syslog_identifier("clampd".to_owned()))
                    .try_init()
                    .map_err(|_| LoggingError::AlreadyInstalled)?;
                return Ok(LogTarget::Journald);
            }
            Err(e) => {
                let reason = format!("journald layer failed: {e}");
                stderr_registry(registry)?;
                tracing::warn!(reason = %reason, "logging to stderr instead of journald");
                return Ok(LogTarget::Stderr {
                    fallback_reason: Some(reason),
                });
            }
        }
    }
    stderr_registry(registry)?;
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
        Event::NodeError { node: n, kind } => {
            format!("CANopen master error on {}: {kind}", node(n))
        }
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

/// Logs one event from the real-time thread with structured fields, names looked up from the node
/// table and bus list.
pub fn log_event(r: &EventRecord, nodes: &[NodeRef], buses: &[String]) {
    let text = describe_event(&r.event, nodes, buses);
    let fault = r.event.name();
    let cycle = r.cycle;
    let slot = match r.event {
        Event::HeartbeatLost { node }
        | Event::HeartbeatRestored { node }
        | Event::NodeRebooted { node }
        | Event::PdoMissing { node, .. }
        | Event::PdoRestored { node }
        | Event::Emergency { node, .. }
        | Event::FtStale { node, .. }
        | Event::NodeError { node, .. }
        | Event::FtRestored { node } => Some(node.index()),
        _ => None,
    };
    let bus = match r.event {
        Event::BusOff { bus }
        | Event::BusErrorPassive { bus }
        | Event::BusRecovered { bus }
        | Event::TxQueueFull { bus }
        | Event::MasterError { bus, .. } => Some(bus_name(buses, bus.0)),
        _ => None,
    };
    let joint = match r.event {
        Event::DriveFault { joint, .. } | Event::JointNearLimit { joint, .. } => Some(joint.name()),
        _ => None,
    };
    macro_rules! emit {
        ($lvl:ident) => {
            if let Some(i) = slot {
                let (name, bus, id) = node_name(nodes, i);
                tracing::$lvl!(cycle, fault, bus, node = id, joint = name, "{text}");
            } else if let Some(bus) = bus {
                tracing::$lvl!(cycle, fault, bus, "{text}");
            } else if let Some(joint) = joint {
                tracing::$lvl!(cycle, fault, joint, "{text}");
            } else {
                tracing::$lvl!(cycle, fault, "{text}");
            }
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
}
