//! NMT (network management): commands, node states, heartbeat/boot-up frames, and the master's
//! per-node state tracking with a heartbeat consumer.

use crate::counters::{RxCounters, bump};
use crate::frame::Frame;
use crate::node::{CobKind, NMT_ID, NodeId, classify, heartbeat_id};
use crate::time::Instant;
use std::time::Duration;

/// An NMT command (byte 0 of the NMT frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtCommand {
    /// 0x01: go to Operational.
    Start,
    /// 0x02: go to Stopped.
    Stop,
    /// 0x80: go to Pre-operational.
    EnterPreOperational,
    /// 0x81: reset the application (and communication), then boot up.
    ResetNode,
    /// 0x82: reset communication, then boot up.
    ResetCommunication,
}

impl NmtCommand {
    /// The command byte.
    pub const fn byte(self) -> u8 {
        match self {
            NmtCommand::Start => 0x01,
            NmtCommand::Stop => 0x02,
            NmtCommand::EnterPreOperational => 0x80,
            NmtCommand::ResetNode => 0x81,
            NmtCommand::ResetCommunication => 0x82,
        }
    }

    /// The command for a byte, if known.
    pub const fn from_byte(b: u8) -> Option<Self> {
        match b {
            0x01 => Some(NmtCommand::Start),
            0x02 => Some(NmtCommand::Stop),
            0x80 => Some(NmtCommand::EnterPreOperational),
            0x81 => Some(NmtCommand::ResetNode),
            0x82 => Some(NmtCommand::ResetCommunication),
            _ => None,
        }
    }
}

/// The NMT frame commanding `target` (`None`: all nodes).
pub fn nmt_frame(cmd: NmtCommand, target: Option<NodeId>) -> Frame {
    let node = target.map_or(0, NodeId::raw);
    Frame::from_parts(NMT_ID, [cmd.byte(), node, 0, 0, 0, 0, 0, 0], 2)
        .unwrap_or(Frame::empty(NMT_ID))
}

/// Decodes an NMT frame into (command, addressed node; 0 = all). `None` if it is not a
/// well-formed NMT frame.
pub fn decode_nmt(frame: &Frame) -> Option<(NmtCommand, u8)> {
    if frame.id() != NMT_ID || frame.dlc() != 2 {
        return None;
    }
    let d = frame.data();
    let target = d[1];
    if target > 127 {
        return None;
    }
    Some((NmtCommand::from_byte(d[0])?, target))
}

/// NMT state of a node, as reported in its heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtState {
    /// 0x00: boot-up message (sent once after initialisation).
    BootUp,
    /// 0x04: stopped.
    Stopped,
    /// 0x05: operational (PDOs active).
    Operational,
    /// 0x7F: pre-operational (SDO, no PDOs).
    PreOperational,
}

impl NmtState {
    /// The heartbeat byte.
    pub const fn byte(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }

    /// The state for a heartbeat byte (bit 7, the toggle bit of node guarding, is ignored).
    pub const fn from_byte(b: u8) -> Option<Self> {
        match b & 0x7F {
            0x00 => Some(NmtState::BootUp),
            0x04 => Some(NmtState::Stopped),
            0x05 => Some(NmtState::Operational),
            0x7F => Some(NmtState::PreOperational),
            _ => None,
        }
    }
}

/// The heartbeat (or, with [`NmtState::BootUp`], boot-up) frame of `node`.
pub fn heartbeat_frame(node: NodeId, state: NmtState) -> Frame {
    let id = heartbeat_id(node);
    Frame::from_parts(id, [state.byte(), 0, 0, 0, 0, 0, 0, 0], 1).unwrap_or(Frame::empty(id))
}

/// The master's own heartbeat producer (CiA 301: the master is a node too, COB-ID 0x700 + its
/// node id, here with the state byte Operational 0x05): what a drive's heartbeat consumer 0x1016
/// watches. `poll(now)` returns the frame when it is due (the first poll at once); polled late by
/// more than a period, one heartbeat goes out and the next is a period later (no burst).
/// Allocation-free.
#[derive(Debug, Clone)]
pub struct HeartbeatProducer {
    frame: Frame,
    period: Duration,
    next: Option<Instant>,
    sent: u64,
}

impl HeartbeatProducer {
    /// A producer for `node` every `period` (zero is treated as 1 ms).
    pub fn new(node: NodeId, period: Duration) -> Self {
        Self {
            frame: heartbeat_frame(node, NmtState::Operational),
            period: period.max(Duration::from_millis(1)),
            next: None,
            sent: 0,
        }
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// Sets the period (e.g. scaled for a slowed loop); the next heartbeat is due one new period
    /// after the last one sent.
    pub fn set_period(&mut self, period: Duration) {
        let old = self.period;
        self.period = period.max(Duration::from_millis(1));
        if let Some(n) = self.next {
            let last = n.saturating_sub(old);
            self.next = Some(last + self.period);
        }
    }

    /// The heartbeat frame if one is due at `now`.
    pub fn poll(&mut self, now: Instant) -> Option<Frame> {
        if self.next.is_some_and(|due| now < due) {
            return None;
        }
        self.next = Some(now + self.period);
        self.sent += 1;
        Some(self.frame)
    }

    /// Heartbeats produced.
    pub fn sent(&self) -> u64 {
        self.sent
    }
}

/// An event of the master's node tracking.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeEvent {
    /// The node sent its boot-up message (it reset: its configuration is lost).
    BootUp {
        /// The node.
        node: NodeId,
    },
    /// The node's reported NMT state changed.
    StateChanged {
        /// The node.
        node: NodeId,
        /// Previous state (`None` if never seen).
        from: Option<NmtState>,
        /// New state.
        to: NmtState,
    },
    /// No heartbeat within the consumer time.
    HeartbeatLost {
        /// The node.
        node: NodeId,
        /// Last heartbeat seen.
        last_seen: Instant,
        /// The consumer timeout.
        timeout: Duration,
    },
    /// Heartbeats arrive again after a loss.
    HeartbeatResumed {
        /// The node.
        node: NodeId,
        /// Its state.
        state: NmtState,
    },
}

#[derive(Debug, Clone, Copy)]
struct Tracked {
    timeout: Option<Duration>,
    state: Option<NmtState>,
    last_seen: Option<Instant>,
    lost: bool,
}

const UNTRACKED: Option<Tracked> = None;

/// The master's per-node NMT state tracking and heartbeat consumer (0x1016 behaviour).
///
/// Feed it every received frame ([`NodeMonitor::on_frame`]) and poll it with the time
/// ([`NodeMonitor::poll`]). A node's heartbeat timer is armed by its first heartbeat or boot-up
/// (CiA 301); waiting for a node that never appears is the start-up code's job. Fixed-size tables:
/// no allocation.
#[derive(Debug, Clone)]
pub struct NodeMonitor {
    nodes: [Option<Tracked>; 127],
    /// Indices of the tracked nodes, in the order they were tracked (`poll` visits only these:
    /// scanning all 127 slots on every bus every cycle was 4 % of a closed-loop run's time).
    order: [u8; 127],
    count: usize,
    counters: RxCounters,
    scan: usize,
}

impl Default for NodeMonitor {
    fn default() -> Self {
        Self::new()
    }
}

impl NodeMonitor {
    /// A monitor tracking no node.
    pub fn new() -> Self {
        Self {
            nodes: [UNTRACKED; 127],
            order: [0; 127],
            count: 0,
            counters: RxCounters::default(),
            scan: 0,
        }
    }

    /// Tracks `node`; with `heartbeat_timeout`, a missing heartbeat raises
    /// [`NodeEvent::HeartbeatLost`].
    pub fn track(&mut self, node: NodeId, heartbeat_timeout: Option<Duration>) {
        let slot = &mut self.nodes[node.index()];
        match slot {
            Some(t) => t.timeout = heartbeat_timeout,
            None => {
                *slot = Some(Tracked {
                    timeout: heartbeat_timeout,
                    state: None,
                    last_seen: None,
                    lost: false,
                });
                if let Some(o) = self.order.get_mut(self.count) {
                    *o = node.index() as u8;
                    self.count += 1;
                }
            }
        }
    }

    /// The last reported state of `node` (`None`: not tracked or not seen).
    pub fn state(&self, node: NodeId) -> Option<NmtState> {
        self.nodes[node.index()].and_then(|t| t.state)
    }

    /// Whether `node`'s heartbeat is currently considered lost.
    pub fn is_lost(&self, node: NodeId) -> bool {
        self.nodes[node.index()].is_some_and(|t| t.lost)
    }

    /// When `node` was last heard.
    pub fn last_seen(&self, node: NodeId) -> Option<Instant> {
        self.nodes[node.index()].and_then(|t| t.last_seen)
    }

    /// Counts of malformed heartbeat frames seen.
    pub fn counters(&self) -> &RxCounters {
        &self.counters
    }

    /// Processes a received frame; returns an event for heartbeats of tracked nodes.
    pub fn on_frame(&mut self, frame: &Frame, now: Instant) -> Option<NodeEvent> {
        let CobKind::Heartbeat(node) = classify(frame.id()) else {
            return None;
        };
        let t = self.nodes[node.index()].as_mut()?;
        let state = match frame.data() {
            [b] => NmtState::from_byte(*b),
            _ => None,
        };
        let Some(state) = state else {
            bump(&mut self.counters.malformed_heartbeat);
            return None;
        };
        t.last_seen = Some(now);
        let prev = t.state;
        t.state = Some(state);
        if state == NmtState::BootUp {
            t.lost = false;
            return Some(NodeEvent::BootUp { node });
        }
        if t.lost {
            t.lost = false;
            return Some(NodeEvent::HeartbeatResumed { node, state });
        }
        if prev != Some(state) {
            return Some(NodeEvent::StateChanged {
                node,
                from: prev,
                to: state,
            });
        }
        None
    }

    /// Checks heartbeat timeouts at `now`; returns one event per call (call until `None`).
    pub fn poll(&mut self, now: Instant) -> Option<NodeEvent> {
        let n = self.count;
        for k in 0..n {
            // Round-robin from the node after the last one reported.
            let pos = (self.scan + k) % n;
            let i = usize::from(self.order[pos]);
            let Some(t) = self.nodes[i].as_mut() else {
                continue;
            };
            let (Some(timeout), Some(last)) = (t.timeout, t.last_seen) else {
                continue;
            };
            if !t.lost && now.saturating_duration_since(last) > timeout {
                t.lost = true;
                self.scan = (pos + 1) % n;
                let node = NodeId::new(i as u8 + 1).ok()?;
                return Some(NodeEvent::HeartbeatLost {
                    node,
                    last_seen: last,
                    timeout,
                });
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn n(x: u8) -> NodeId {
        NodeId::new(x).unwrap()
    }

    #[test]
    fn nmt_frames_encode_command_then_node_and_decode_back() {
        let f = nmt_frame(NmtCommand::Start, Some(n(12)));
        assert_eq!(f.id().raw(), 0);
        assert_eq!(f.data(), &[0x01, 12]);
        assert_eq!(decode_nmt(&f), Some((NmtCommand::Start, 12)));
        let all = nmt_frame(NmtCommand::ResetCommunication, None);
        assert_eq!(all.data(), &[0x82, 0]);
        let bad = Frame::new(NMT_ID, &[0x03, 1]).unwrap();
        assert_eq!(decode_nmt(&bad), None);
    }

    #[test]
    fn heartbeat_loss_is_reported_once_after_the_consumer_time_and_resumption_after() {
        let mut m = NodeMonitor::new();
        m.track(n(3), Some(Duration::from_millis(100)));
        let t0 = Instant::from_millis(0);
        assert_eq!(
            m.on_frame(&heartbeat_frame(n(3), NmtState::BootUp), t0),
            Some(NodeEvent::BootUp { node: n(3) })
        );
        let t1 = Instant::from_millis(50);
        assert_eq!(
            m.on_frame(&heartbeat_frame(n(3), NmtState::PreOperational), t1),
            Some(NodeEvent::StateChanged {
                node: n(3),
                from: Some(NmtState::BootUp),
                to: NmtState::PreOperational
            })
        );
        assert_eq!(m.poll(Instant::from_millis(150)), None);
        let ev = m.poll(Instant::from_millis(151));
        assert_eq!(
            ev,
            Some(NodeEvent::HeartbeatLost {
                node: n(3),
                last_seen: t1,
                timeout: Duration::from_millis(100)
            })
        );
        assert!(m.is_lost(n(3)));
        assert_eq!(m.poll(Instant::from_millis(500)), None);
        assert_eq!(
            m.on_frame(
                &heartbeat_frame(n(3), NmtState::PreOperational),
                Instant::from_millis(600)
            ),
            Some(NodeEvent::HeartbeatResumed {
                node: n(3),
                state: NmtState::PreOperational
            })
        );
    }

    #[test]
    fn several_lost_nodes_are_each_reported_once_untimed_ones_never() {
        let mut m = NodeMonitor::new();
        let timeout = Some(Duration::from_millis(50));
        // Tracked out of id order; node 9 has no consumer timeout.
        for (id, t) in [(40, timeout), (3, timeout), (9, None), (127, timeout)] {
            m.track(n(id), t);
            m.on_frame(
                &heartbeat_frame(n(id), NmtState::Operational),
                Instant::from_millis(0),
            );
        }
        let mut lost = Vec::new();
        while let Some(ev) = m.poll(Instant::from_millis(100)) {
            match ev {
                NodeEvent::HeartbeatLost { node, .. } => lost.push(node.raw()),
                other => panic!("{other:?}"),
            }
        }
        lost.sort_unstable();
        assert_eq!(lost, vec![3, 40, 127]);
        assert!(m.is_lost(n(3)) && !m.is_lost(n(9)));
        assert_eq!(m.poll(Instant::from_millis(200)), None, "reported once");
    }

    #[test]
    fn malformed_heartbeats_are_counted_and_do_not_refresh_the_timer() {
        let mut m = NodeMonitor::new();
        m.track(n(7), Some(Duration::from_millis(10)));
        m.on_frame(&heartbeat_frame(n(7), NmtState::Operational), Instant::ZERO);
        let bad = Frame::new(heartbeat_id(n(7)), &[0x05, 0]).unwrap();
        assert_eq!(m.on_frame(&bad, Instant::from_millis(9)), None);
        let bad2 = Frame::new(heartbeat_id(n(7)), &[0x33]).unwrap();
        assert_eq!(m.on_frame(&bad2, Instant::from_millis(9)), None);
        assert_eq!(m.counters().malformed_heartbeat, 2);
        assert!(matches!(
            m.poll(Instant::from_millis(11)),
            Some(NodeEvent::HeartbeatLost { .. })
        ));
    }

    #[test]
    fn the_master_heartbeat_is_0x700_plus_its_node_with_operational_once_per_period() {
        let node = NodeId::new(127).unwrap();
        let mut p = HeartbeatProducer::new(node, Duration::from_millis(20));
        let f = p.poll(Instant::ZERO).expect("the first poll sends");
        assert_eq!(f.id().raw(), 0x77F);
        assert_eq!(f.data(), &[0x05]);
        assert_eq!(p.poll(Instant::from_millis(19)), None);
        assert!(p.poll(Instant::from_millis(20)).is_some());
        // 75 ms late: one heartbeat, the next a period after it (no burst).
        assert!(p.poll(Instant::from_millis(95)).is_some());
        assert_eq!(p.poll(Instant::from_millis(114)), None);
        assert!(p.poll(Instant::from_millis(115)).is_some());
        assert_eq!(p.sent(), 4);
        // A new period counts from the last heartbeat sent (at 115 ms).
        p.set_period(Duration::from_millis(100));
        assert_eq!(p.poll(Instant::from_millis(214)), None);
        assert!(p.poll(Instant::from_millis(215)).is_some());
    }
}
