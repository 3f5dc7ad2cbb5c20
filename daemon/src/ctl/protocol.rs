//! The JSON messages of the ctl socket.

use serde::{Deserialize, Serialize};

use crate::config::NodeRef;
use crate::rt::{Event, LoopReport, ObjectPose, RtSetup};

/// What `clampd ctl record` does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordAction {
    /// Start recording telemetry.
    Start,
    /// Stop recording.
    Stop,
}

/// One request line. Written with serde ([`Request::to_line`]); read only by the strict parser
/// ([`Request::parse`], see `strict.rs`), which refuses repeated, unknown and missing keys.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "cmd", rename_all = "snake_case")]
pub enum Request {
    /// The engine's status and the loop's statistics.
    Status,
    /// Approach, squeeze, hold the object.
    Clamp,
    /// Release the object.
    Release,
    /// Hold the current position.
    Hold,
    /// Move the desired object pose (base frame `torso`).
    MoveObject {
        /// x, y, z in m.
        position: [f64; 3],
        /// Roll, pitch, yaw in rad; absent keeps the current desired orientation.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        rpy: Option<[f64; 3]>,
    },
    /// Re-latch the object's weight estimate (Clamped only).
    TareObject,
    /// A weight prior for the slip guard: the object weighs about `mass_kg` (0 clears it); for
    /// the clamp in progress, else for the next clamp.
    ExpectLoad {
        /// kg, within [0, 100].
        mass_kg: f64,
    },
    /// Switch the squeeze: eq. (9)'s optimum or the constant `constant_force` (Fig. 5).
    SetSqueeze {
        /// `optimized` or `constant`.
        mode: control::config::ForceMode,
    },
    /// Clear latched faults.
    ResetFault,
    /// Start or stop telemetry recording.
    Record {
        /// Start or stop.
        action: RecordAction,
    },
}

/// Error classes of a reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// Not JSON, unknown command, missing or extra field, wrong type.
    BadRequest,
    /// A value is out of the allowed range (non-finite, a move too large).
    OutOfRange,
    /// The peer is not in the configured group.
    Unauthorized,
    /// The request line exceeds `ctl.max_request_bytes`.
    TooLarge,
    /// The engine refused the command in its current state.
    Refused,
    /// The real-time loop is not running or not answering (starting, stopping, stalled).
    Unavailable,
    /// Too many connections at once (in all, or from this peer).
    Busy,
    /// A request line did not complete within the request timeout.
    Timeout,
}

/// Why a request was refused, by name: the `code` of an error reply. Every refusal of the
/// protocol layer (before a request reaches the engine) has one; engine refusals have none.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The line is empty or only whitespace.
    EmptyRequest,
    /// The line is not UTF-8.
    NotUtf8,
    /// The line is not JSON (syntax, `NaN`, single quotes, a lone surrogate...).
    MalformedJson,
    /// Text follows the request object on the same line.
    TrailingData,
    /// Arrays or objects nested deeper than the protocol needs.
    TooDeep,
    /// The JSON value is not an object.
    NotAnObject,
    /// A key appears twice in one object (serde_json would silently keep the last).
    DuplicateKey,
    /// A key the command does not take.
    UnknownKey,
    /// A key the command needs is absent (`cmd` included).
    MissingKey,
    /// A value of the wrong JSON type or shape.
    WrongType,
    /// `cmd` names no command.
    UnknownCommand,
    /// A string value outside its allowed set (`record.action`, `set_squeeze.mode`).
    BadValue,
    /// A number JSON cannot carry as a finite f64 (`1e400`).
    NumberOutOfRange,
    /// The line exceeds `ctl.max_request_bytes`.
    LineTooLong,
    /// A started line did not end within the request timeout.
    RequestTimeout,
    /// All connection slots are taken.
    TooManyConnections,
    /// This peer (process or user) already holds its share of the connections.
    TooManyFromPeer,
    /// The peer is not in the configured group.
    NotInGroup,
}

impl ErrorCode {
    /// The reply class this code belongs to.
    pub fn kind(self) -> ErrorKind {
        match self {
            ErrorCode::NumberOutOfRange => ErrorKind::OutOfRange,
            ErrorCode::LineTooLong => ErrorKind::TooLarge,
            ErrorCode::RequestTimeout => ErrorKind::Timeout,
            ErrorCode::TooManyConnections | ErrorCode::TooManyFromPeer => ErrorKind::Busy,
            ErrorCode::NotInGroup => ErrorKind::Unauthorized,
            _ => ErrorKind::BadRequest,
        }
    }
}

/// The error part of a reply.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorView {
    /// The class.
    pub kind: ErrorKind,
    /// The precise reason, for refusals of the protocol layer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub code: Option<ErrorCode>,
    /// What went wrong, for people.
    pub message: String,
}

/// A pose for people: position m, roll/pitch/yaw rad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseView {
    /// x, y, z, m.
    pub position: [f64; 3],
    /// Roll, pitch, yaw, rad.
    pub rpy: [f64; 3],
}

impl From<ObjectPose> for PoseView {
    fn from(p: ObjectPose) -> Self {
        PoseView {
            position: p.position,
            rpy: p.rpy,
        }
    }
}

/// One node's health, named.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NodeView {
    /// Joint or sensor name.
    pub name: String,
    /// Bus name.
    pub bus: String,
    /// Node id.
    pub node: u8,
    /// NMT state.
    pub nmt: String,
    /// Heartbeat within its timeout.
    pub heartbeat_ok: bool,
    /// Cyclic PDOs arrive.
    pub pdo_ok: bool,
    /// Fault flag.
    pub fault: bool,
    /// Late TPDOs since start.
    pub pdo_late: u64,
    /// Missing TPDOs since start.
    pub pdo_missing: u64,
}

/// Loop statistics for people.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopView {
    /// Period, ms.
    pub period_ms: f64,
    /// Cycles run.
    pub cycles: u64,
    /// Overruns.
    pub overruns: u64,
    /// Deadline misses.
    pub deadline_misses: u64,
    /// Jitter min/max, µs (signed).
    pub jitter_min_us: f64,
    /// Jitter max, µs.
    pub jitter_max_us: f64,
    /// Jitter p99 (absolute), µs.
    pub jitter_p99_us: f64,
    /// Step time p99, µs.
    pub step_p99_us: f64,
    /// Step time max, µs.
    pub step_max_us: f64,
    /// Events dropped (queue full).
    pub events_dropped: u64,
}

/// The real-time set-up obtained.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtView {
    /// SCHED_FIFO priority, if obtained.
    pub fifo_priority: Option<i32>,
    /// Pinned CPU.
    pub cpu: Option<usize>,
    /// mlockall succeeded.
    pub memory_locked: bool,
    /// What could not be set up.
    pub problems: Vec<String>,
}

impl From<&RtSetup> for RtView {
    fn from(s: &RtSetup) -> Self {
        RtView {
            fifo_priority: s.fifo_priority,
            cpu: s.cpu,
            memory_locked: s.memory_locked,
            problems: s.problems.clone(),
        }
    }
}

/// The `status` reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusView {
    /// Engine state (`hold`, `clamped`, …).
    pub state: String,
    /// Cycle counter of the snapshot.
    pub cycle: u64,
    /// The latched fault, described with names.
    pub fault: Option<String>,
    /// Faults since start.
    pub fault_count: u32,
    /// Actual internal normal force, N.
    pub internal_force_n: f64,
    /// Its target, N.
    pub internal_force_target_n: f64,
    /// How the squeeze target is chosen (`optimized`: eq. (9); `constant`).
    pub squeeze_mode: control::config::ForceMode,
    /// Friction estimate μ̂ per pad `[left, right]` (the slip guard; the prior until a slip onset).
    #[serde(default)]
    pub mu_hat: [f64; 2],
    /// The μ eq. (9) uses per pad: min(configured μ, s μ̂).
    #[serde(default)]
    pub mu_used: [f64; 2],
    /// Slide estimate of the current or last slip episode, m.
    #[serde(default)]
    pub slip_distance_m: f64,
    /// The weight prior still in force (`expect_load`), kg; 0 when none or already carried.
    #[serde(default)]
    pub expected_load_kg: f64,
    /// Object pose estimate.
    pub object_pose: PoseView,
    /// Desired object pose.
    pub object_pose_desired: PoseView,
    /// Telemetry recording on.
    pub recording: bool,
    /// Received frames the engine could not use since start (malformed, unexpected, unknown id).
    #[serde(default)]
    pub frames_rejected: u64,
    /// Bus condition events (error frames, TX queue full) since start.
    #[serde(default)]
    pub bus_events: u64,
    /// Per node.
    pub nodes: Vec<NodeView>,
    /// Loop statistics.
    #[serde(rename = "loop")]
    pub loop_stats: LoopView,
    /// Real-time set-up.
    pub rt: RtView,
}

impl StatusView {
    /// Builds the view from a report, naming nodes from the node table and buses from `buses`.
    pub fn from_report(
        r: &LoopReport,
        nodes: &[NodeRef],
        buses: &[String],
        setup: &RtSetup,
    ) -> StatusView {
        let s = &r.snapshot;
        let n = usize::from(s.node_count).min(nodes.len());
        let node_views = nodes
            .iter()
            .take(n)
            .enumerate()
            .map(|(i, nr)| {
                let h = s.nodes[i];
                NodeView {
                    name: nr.name.clone(),
                    bus: nr.bus.clone(),
                    node: nr.node,
                    nmt: h.nmt.name().to_owned(),
                    heartbeat_ok: h.heartbeat_ok,
                    pdo_ok: h.pdo_ok,
                    fault: h.fault,
                    pdo_late: r.stats.pdo_late[i],
                    pdo_missing: r.stats.pdo_missing[i],
                }
            })
            .collect();
        StatusView {
            state: s.state.name().to_owned(),
            cycle: s.cycle,
            fault: s
                .fault
                .map(|e: Event| crate::logging::describe_event(&e, nodes, buses)),
            fault_count: s.fault_count,
            internal_force_n: s.internal_force_n,
            internal_force_target_n: s.internal_force_target_n,
            squeeze_mode: s.squeeze_mode,
            mu_hat: s.mu_hat,
            mu_used: s.mu_used,
            slip_distance_m: s.slip_distance_m,
            expected_load_kg: s.expected_load_kg,
            object_pose: s.object_pose.into(),
            object_pose_desired: s.object_pose_desired.into(),
            recording: s.recording,
            frames_rejected: s.frames_rejected,
            bus_events: s.bus_events,
            nodes: node_views,
            loop_stats: LoopView {
                period_ms: r.stats.period.as_secs_f64() * 1e3,
                cycles: r.stats.cycles,
                overruns: r.stats.overruns,
                deadline_misses: r.stats.deadline_misses,
                jitter_min_us: r.stats.jitter_min_ns as f64 / 1e3,
                jitter_max_us: r.stats.jitter_max_ns as f64 / 1e3,
                jitter_p99_us: r.stats.jitter_p99_ns as f64 / 1e3,
                step_p99_us: r.stats.step_p99_ns as f64 / 1e3,
                step_max_us: r.stats.step_max_ns as f64 / 1e3,
                events_dropped: r.stats.events_dropped,
            },
            rt: setup.into(),
        }
    }
}

/// One reply line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reply {
    /// The request was carried out.
    pub ok: bool,
    /// For `status`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<Box<StatusView>>,
    /// For failures.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<ErrorView>,
}

impl Reply {
    /// Success without data.
    pub fn ok() -> Reply {
        Reply {
            ok: true,
            status: None,
            error: None,
        }
    }

    /// A failure.
    pub fn error(kind: ErrorKind, message: impl Into<String>) -> Reply {
        Reply {
            ok: false,
            status: None,
            error: Some(ErrorView {
                kind,
                code: None,
                message: message.into(),
            }),
        }
    }

    /// A refusal of the protocol layer: the class follows from the code.
    pub fn refusal(code: ErrorCode, message: impl Into<String>) -> Reply {
        Reply {
            ok: false,
            status: None,
            error: Some(ErrorView {
                kind: code.kind(),
                code: Some(code),
                message: message.into(),
            }),
        }
    }

    /// A status reply.
    pub fn status(view: StatusView) -> Reply {
        Reply {
            ok: true,
            status: Some(Box::new(view)),
            error: None,
        }
    }

    /// The reply as one JSON line (with the newline).
    pub fn to_line(&self) -> String {
        let mut s = serde_json::to_string(self).unwrap_or_else(|e| {
            format!(
                "{{\"ok\":false,\"error\":{{\"kind\":\"bad_request\",\"message\":\"cannot encode reply: {e}\"}}}}"
            )
        });
        s.push('\n');
        s
    }
}

impl Request {
    /// Parses one request line strictly (see `strict.rs`): a refusal names its [`ErrorCode`]
    /// and the key or value at fault.
    pub fn parse(line: &str) -> Result<Request, Reply> {
        super::strict::parse_request(line).map_err(|r| Reply::refusal(r.code, r.message))
    }

    /// As [`Request::parse`] for the raw bytes of a line (not UTF-8: [`ErrorCode::NotUtf8`]).
    pub fn parse_bytes(line: &[u8]) -> Result<Request, Reply> {
        match std::str::from_utf8(line) {
            Ok(text) => Request::parse(text),
            Err(e) => Err(Reply::refusal(
                ErrorCode::NotUtf8,
                format!(
                    "request is not UTF-8: invalid byte at offset {}",
                    e.valid_up_to()
                ),
            )),
        }
    }

    /// The request as one JSON line (with the newline).
    pub fn to_line(&self) -> String {
        let mut s = serde_json::to_string(self).unwrap_or_default();
        s.push('\n');
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_round_trip_through_their_json_lines() {
        let reqs = [
            Request::Status,
            Request::Clamp,
            Request::Release,
            Request::Hold,
            Request::MoveObject {
                position: [0.5, -0.1, 0.3],
                rpy: Some([0.0, 0.1, -0.2]),
            },
            Request::MoveObject {
                position: [0.5, -0.1, 0.3],
                rpy: None,
            },
            Request::ResetFault,
            Request::TareObject,
            Request::ExpectLoad { mass_kg: 2.5 },
            Request::SetSqueeze {
                mode: control::config::ForceMode::Constant,
            },
            Request::Record {
                action: RecordAction::Start,
            },
        ];
        for r in reqs {
            let line = r.to_line();
            assert!(line.ends_with('\n') && !line[..line.len() - 1].contains('\n'));
            assert_eq!(Request::parse(&line), Ok(r));
        }
        assert_eq!(Request::Status.to_line(), "{\"cmd\":\"status\"}\n");
    }

    #[test]
    fn unknown_commands_and_extra_fields_are_bad_requests() {
        for bad in [
            "",
            "status",
            "{\"cmd\":\"explode\"}",
            "{\"cmd\":\"clamp\",\"force\":100}",
            "{\"cmd\":\"move_object\",\"position\":[1,2]}",
            "{\"cmd\":\"record\",\"action\":\"pause\"}",
            "{\"cmd\":\"move_object\"}",
            "{\"cmd\":\"set_squeeze\"}",
            "{\"cmd\":\"set_squeeze\",\"mode\":\"hard\"}",
            "{\"cmd\":\"set_squeeze\",\"mode\":\"constant\",\"force\":50}",
        ] {
            let err = Request::parse(bad).expect_err(bad);
            assert_eq!(
                err.error.as_ref().map(|e| e.kind),
                Some(ErrorKind::BadRequest),
                "{bad}"
            );
            assert!(!err.ok);
        }
    }
}
