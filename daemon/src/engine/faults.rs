//! Fault detection of the cyclic engine: counters and thresholds that turn per-cycle observations
//! (PDO arrival, F/T sample freshness and conditions, solver flags, joint positions, transport
//! errors) into [`Event`]s, and the health table behind `clampd ctl status`. Allocation-free.

use crate::rt::NmtState;
use control::Flags;
use control::model::DualArmModel;
use ft_sensor::{Condition, Reading};
use nalgebra::SVector;

use crate::config::Config;
use crate::rt::{Event, EventBuf, JointIndex, MAX_NODES, NodeHealth, NodeSlot, SolverStage};

use super::NJ;

/// Cycles below the squeeze limit that end a squeeze-limited episode.
const SQUEEZE_CLEAR_CYCLES: u32 = 500;

/// Fault thresholds (from `[faults]` of the configuration).
#[derive(Debug, Clone, Copy)]
pub struct FaultPolicy {
    /// Consecutive cycles without a node's TPDO before [`Event::PdoMissing`] ("k").
    pub pdo_missing_cycles: u32,
    /// Consecutive cycles without a fresh F/T sample before [`Event::FtStale`].
    pub ft_stale_cycles: u32,
    /// Distance to a position limit that raises [`Event::JointNearLimit`] (rad).
    pub joint_limit_margin: f64,
    /// Consecutive cycles a solver may fail (the controller holds its last safe command meanwhile)
    /// before it becomes a fault.
    pub solver_fail_cycles: u32,
}

impl FaultPolicy {
    /// The policy of a configuration.
    pub fn from_config(cfg: &Config) -> Self {
        FaultPolicy {
            pdo_missing_cycles: cfg.faults.pdo_missing_cycles.max(1),
            ft_stale_cycles: cfg.faults.ft_stale_cycles.max(1),
            joint_limit_margin: cfg.faults.joint_limit_margin_rad,
            solver_fail_cycles: 20,
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct NodeState {
    missing: u32,
    missing_reported: bool,
    heartbeat_lost: bool,
    fault: bool,
}

/// Per-node and per-joint fault state.
#[derive(Debug)]
pub(super) struct FaultTracker {
    policy: FaultPolicy,
    nodes: [NodeState; MAX_NODES],
    node_count: usize,
    near_limit: [bool; NJ],
    solver_streak: [u32; 3],
    solver_reported: [bool; 3],
    squeeze_limited: bool,
    /// Consecutive cycles without `FORCE_LIMITED` during a squeeze-limited episode.
    squeeze_clear: u32,
    ft_flagged: [bool; MAX_NODES],
    /// Bit per bus: a TX queue full since the last flush.
    tx_full_pending: u32,
    /// Bit per bus: a bus-off (or interface down) since the last flush.
    bus_off_pending: u32,
    /// Bit per bus: bus-off reported and not yet recovered (reported once per outage).
    bus_off_reported: u32,
    /// Bit per bus: the CAN driver reported its controller bus-off (error frame `CAN_ERR_BUSOFF`)
    /// and not yet back (`CAN_ERR_RESTARTED` or error-active). On a real controller the sends
    /// also fail then (`bus_off_reported`); the error frame alone (a driver that still queues,
    /// vcan) must refuse `reset-fault` too.
    controller_off: u32,
    protocol_errors: u64,
}

impl FaultTracker {
    pub(super) fn new(node_count: usize, policy: FaultPolicy) -> Self {
        FaultTracker {
            policy,
            nodes: [NodeState::default(); MAX_NODES],
            node_count: node_count.min(MAX_NODES),
            near_limit: [false; NJ],
            solver_streak: [0; 3],
            solver_reported: [false; 3],
            squeeze_limited: false,
            squeeze_clear: 0,
            ft_flagged: [false; MAX_NODES],
            tx_full_pending: 0,
            bus_off_pending: 0,
            bus_off_reported: 0,
            controller_off: 0,
            protocol_errors: 0,
        }
    }

    fn policy(&self) -> FaultPolicy {
        self.policy
    }

    /// A drive's TPDO arrived (`fresh`) or not this cycle.
    pub(super) fn pdo(&mut self, slot: NodeSlot, fresh: bool, events: &mut EventBuf) {
        let k = self.policy().pdo_missing_cycles;
        let n = &mut self.nodes[slot.index()];
        if fresh {
            if n.missing_reported {
                events.push(Event::PdoRestored { node: slot });
            }
            n.missing = 0;
            n.missing_reported = false;
        } else {
            n.missing = n.missing.saturating_add(1);
            if n.missing >= k && !n.missing_reported {
                n.missing_reported = true;
                events.push(Event::PdoMissing {
                    node: slot,
                    cycles: n.missing,
                });
            }
        }
    }

    /// An F/T sensor's freshness and conditions this cycle: `stale` cycles since its last new
    /// sample, stale (a fault) from `limit` cycles on (the sensor's own limit: `ft_stale_cycles`
    /// for a sensor sampled every cycle, its maximum sample age for a slower one).
    pub(super) fn ft(
        &mut self,
        slot: NodeSlot,
        stale: u32,
        limit: u32,
        reading: &Reading,
        events: &mut EventBuf,
    ) {
        let k = limit.max(1);
        let i = slot.index();
        let bad_condition = reading.conditions.iter().any(|c| {
            matches!(
                c,
                Condition::Saturated { .. }
                    | Condition::NonFinite { .. }
                    | Condition::NonFiniteOrientation { .. }
            )
        });
        let n = &mut self.nodes[i];
        if stale >= k {
            n.missing = stale;
            if !n.missing_reported {
                n.missing_reported = true;
                events.push(Event::FtStale {
                    node: slot,
                    cycles: stale,
                });
            }
        } else if stale == 0 && n.missing_reported {
            n.missing_reported = false;
            n.missing = 0;
            events.push(Event::FtRestored { node: slot });
        }
        if bad_condition && !self.ft_flagged[i] {
            self.ft_flagged[i] = true;
            self.nodes[i].fault = true;
            events.push(Event::FtSaturated { node: slot });
        } else if !bad_condition {
            self.ft_flagged[i] = false;
        }
    }

    /// A transport error on bus `bus` (TX queue full, bus-off or interface down, I/O).
    pub(super) fn protocol_error(&mut self, bus: usize, e: &can_protocol::Error) {
        self.protocol_errors = self.protocol_errors.saturating_add(1);
        let bit = bus_bit(bus);
        match e {
            can_protocol::Error::TxQueueFull { .. } => self.tx_full_pending |= bit,
            can_protocol::Error::BusOff { .. } => self.bus_off_pending |= bit,
            _ => {}
        }
    }

    /// A SYNC went out on bus `bus`: if that bus was reported off, it is back
    /// ([`Event::BusRecovered`], once per outage).
    pub(super) fn bus_ok(&mut self, bus: usize, events: &mut EventBuf) {
        let bit = bus_bit(bus);
        if self.bus_off_reported & bit != 0 && self.bus_off_pending & bit == 0 {
            self.bus_off_reported &= !bit;
            events.push(Event::BusRecovered {
                bus: crate::rt::BusIndex(bus as u8),
            });
        }
    }

    /// Transport errors since the last flush as events naming their bus; a bus-off is reported
    /// once per outage (until [`FaultTracker::bus_ok`]).
    pub(super) fn flush_protocol_errors(&mut self, events: &mut EventBuf) {
        for bus in 0..32usize {
            let bit = bus_bit(bus);
            if self.tx_full_pending & bit != 0 {
                events.push(Event::TxQueueFull {
                    bus: crate::rt::BusIndex(bus as u8),
                });
            }
            if self.bus_off_pending & bit != 0 && self.bus_off_reported & bit == 0 {
                self.bus_off_reported |= bit;
                events.push(Event::BusOff {
                    bus: crate::rt::BusIndex(bus as u8),
                });
            }
        }
        self.tx_full_pending = 0;
        self.bus_off_pending = 0;
    }

    /// Solver failures: the controller already held its last safe command; a failure that lasts
    /// `solver_fail_cycles` becomes a fault (returned).
    pub(super) fn solver(&mut self, flags: Flags, events: &mut EventBuf) -> Option<Event> {
        let limit = self.policy().solver_fail_cycles;
        let stages = [
            (Flags::QP_FORCE, SolverStage::InternalForce),
            (Flags::QP_LEVEL1, SolverStage::HqpLevel1),
            (Flags::QP_LEVEL2, SolverStage::HqpLevel2),
        ];
        let mut fault = None;
        for (i, (flag, stage)) in stages.into_iter().enumerate() {
            if flags.contains(flag) {
                self.solver_streak[i] = self.solver_streak[i].saturating_add(1);
                if self.solver_streak[i] >= limit && !self.solver_reported[i] {
                    self.solver_reported[i] = true;
                    let e = Event::SolverFailed { stage, status: 0 };
                    events.push(e);
                    fault = fault.or(Some(e));
                }
            } else {
                self.solver_streak[i] = 0;
                self.solver_reported[i] = false;
            }
        }
        fault
    }

    /// The squeeze target at `contact.f_max`: a warning when an episode starts, an info when the
    /// target has stayed below the limit for [`SQUEEZE_CLEAR_CYCLES`] (an optimum hovering at the
    /// limit does not chatter).
    pub(super) fn squeeze(&mut self, flags: Flags, limit: f64, events: &mut EventBuf) {
        if flags.contains(Flags::FORCE_LIMITED) {
            if !self.squeeze_limited {
                events.push(Event::SqueezeLimited {
                    limit,
                    beyond_capacity: flags.contains(Flags::FORCE_INFEASIBLE),
                });
            }
            self.squeeze_limited = true;
            self.squeeze_clear = 0;
        } else if self.squeeze_limited {
            self.squeeze_clear += 1;
            if self.squeeze_clear >= SQUEEZE_CLEAR_CYCLES {
                self.squeeze_limited = false;
                events.push(Event::SqueezeWithinLimit);
            }
        }
    }

    /// Joints within the margin of a limit (a warning, raised once per approach).
    pub(super) fn limits(
        &mut self,
        q: &SVector<f64, NJ>,
        model: &DualArmModel,
        events: &mut EventBuf,
    ) -> bool {
        let margin = self.policy().joint_limit_margin;
        let lim = model.limits();
        let mut any = false;
        for j in 0..NJ {
            let near_hi = q[j] > lim.upper[j] - margin;
            let near_lo = q[j] < lim.lower[j] + margin;
            let near = near_hi || near_lo;
            if near
                && !self.near_limit[j]
                && let Some(joint) = JointIndex::new(j)
            {
                let limit = if near_hi { lim.upper[j] } else { lim.lower[j] };
                events.push(Event::JointNearLimit {
                    joint,
                    position: q[j],
                    limit,
                });
            }
            // Hysteresis of a quarter margin so a joint resting at the limit does not chatter.
            if near {
                self.near_limit[j] = true;
            } else if q[j] < lim.upper[j] - 1.25 * margin && q[j] > lim.lower[j] + 1.25 * margin {
                self.near_limit[j] = false;
            }
            any |= near;
        }
        any
    }

    /// Notes heartbeat loss or recovery, EMCY, drive faults and the driver's bus-off / restart
    /// seen in the master's events.
    pub(super) fn note(&mut self, e: &Event) {
        match *e {
            Event::BusOff { bus } => self.controller_off |= bus_bit(usize::from(bus.0)),
            Event::BusRecovered { bus } => self.controller_off &= !bus_bit(usize::from(bus.0)),
            Event::HeartbeatLost { node } => self.nodes[node.index()].heartbeat_lost = true,
            Event::HeartbeatRestored { node } => self.nodes[node.index()].heartbeat_lost = false,
            Event::Emergency { node, .. } => self.nodes[node.index()].fault = true,
            Event::NodeRebooted { node } => self.nodes[node.index()].fault = true,
            _ => {}
        }
    }

    /// Marks a drive's node as faulted.
    pub(super) fn drive_fault(&mut self, slot: NodeSlot) {
        self.nodes[slot.index()].fault = true;
    }

    /// The name of a cause that is still present, if any (refuses `reset-fault`).
    pub(super) fn active_cause(&self, node_count: usize) -> Option<&'static str> {
        for n in &self.nodes[..node_count.min(MAX_NODES)] {
            if n.heartbeat_lost {
                return Some("heartbeat_lost");
            }
            if n.missing_reported {
                return Some("pdo_missing");
            }
        }
        for (i, f) in self.ft_flagged.iter().enumerate() {
            if *f && i < node_count {
                return Some("ft_saturated");
            }
        }
        if self.bus_off_reported | self.controller_off != 0 {
            return Some("bus_off");
        }
        None
    }

    /// Clears the latched per-node fault flags after a successful `reset-fault`.
    pub(super) fn reset(&mut self) {
        for n in &mut self.nodes {
            n.fault = false;
        }
        self.solver_streak = [0; 3];
        self.solver_reported = [false; 3];
    }

    /// Health table for the status snapshot.
    pub(super) fn fill_health(&self, out: &mut [NodeHealth]) {
        for (h, n) in out.iter_mut().zip(self.nodes.iter()).take(self.node_count) {
            h.nmt = if n.heartbeat_lost {
                NmtState::Stopped
            } else {
                NmtState::Operational
            };
            h.heartbeat_ok = !n.heartbeat_lost;
            h.pdo_ok = !n.missing_reported;
            h.fault = n.fault;
            h.missing_streak = n.missing;
        }
    }

    /// Transport errors counted since start.
    pub(super) fn protocol_error_count(&self) -> u64 {
        self.protocol_errors
    }
}

/// The bit of bus `bus` in the per-bus masks (buses beyond 31 share the last bit).
fn bus_bit(bus: usize) -> u32 {
    1u32 << bus.min(31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rt::Severity;

    fn policy() -> FaultPolicy {
        FaultPolicy {
            pdo_missing_cycles: 3,
            ft_stale_cycles: 5,
            joint_limit_margin: 0.05,
            solver_fail_cycles: 20,
        }
    }

    #[test]
    fn a_qp_failure_lasting_solver_fail_cycles_becomes_one_fault_and_a_success_rearms_it() {
        let mut t = FaultTracker::new(16, policy());
        let mut level1 = Flags::empty();
        level1.insert(Flags::QP_LEVEL1);
        for cycle in 1..20 {
            let mut ev = EventBuf::default();
            assert_eq!(
                t.solver(level1, &mut ev),
                None,
                "cycle {cycle}: held, not yet a fault"
            );
            assert!(ev.is_empty());
        }
        let mut ev = EventBuf::default();
        let f = t
            .solver(level1, &mut ev)
            .expect("the 20th failing cycle is a fault");
        assert_eq!(
            f,
            Event::SolverFailed {
                stage: SolverStage::HqpLevel1,
                status: 0
            }
        );
        assert_eq!(f.severity(), Severity::Fault);
        assert_eq!(ev.len(), 1);
        let mut ev = EventBuf::default();
        assert_eq!(t.solver(level1, &mut ev), None, "reported once per streak");
        assert!(ev.is_empty());
        // A solved cycle ends the streak; a new streak needs 20 cycles again.
        let _ = t.solver(Flags::empty(), &mut EventBuf::default());
        for _ in 1..20 {
            assert_eq!(t.solver(level1, &mut EventBuf::default()), None);
        }
        assert!(t.solver(level1, &mut EventBuf::default()).is_some());
    }

    /// A sensor slower than the loop (Robotous at 200 Hz: limit 25 cycles, not `ft_stale_cycles`
    /// = 5) is stale only past its own limit, reported once, and restored by a fresh sample.
    #[test]
    fn an_ft_sensor_is_stale_only_past_its_own_limit() {
        let mut t = FaultTracker::new(18, policy());
        let slot = NodeSlot::new(16).expect("slot");
        let reading = *ft_sensor::FtDriver::new(
            ft_sensor::DriverConfig::urdf_default(ft_sensor::SensorId::default_for(
                ft_sensor::Side::Left,
            )),
            ft_sensor::Calibration::factory_default(),
        )
        .expect("driver")
        .reading();
        for age in 1..25 {
            let mut ev = EventBuf::default();
            t.ft(slot, age, 25, &reading, &mut ev);
            assert!(ev.is_empty(), "age {age}: held, not stale");
        }
        let mut ev = EventBuf::default();
        t.ft(slot, 25, 25, &reading, &mut ev);
        assert_eq!(
            ev.iter().copied().collect::<Vec<_>>(),
            vec![Event::FtStale {
                node: slot,
                cycles: 25
            }]
        );
        let mut ev = EventBuf::default();
        t.ft(slot, 26, 25, &reading, &mut ev);
        assert!(ev.is_empty(), "reported once");
        let mut ev = EventBuf::default();
        t.ft(slot, 0, 25, &reading, &mut ev);
        assert_eq!(
            ev.iter().copied().collect::<Vec<_>>(),
            vec![Event::FtRestored { node: slot }]
        );
    }

    #[test]
    fn a_failure_of_another_stage_is_counted_on_its_own() {
        let mut t = FaultTracker::new(16, policy());
        let mut both = Flags::empty();
        both.insert(Flags::QP_FORCE);
        let mut level2 = Flags::empty();
        level2.insert(Flags::QP_LEVEL2);
        // Alternating stages never reach 20 consecutive failures of one stage.
        for k in 0..100 {
            let f = if k % 2 == 0 { both } else { level2 };
            assert_eq!(t.solver(f, &mut EventBuf::default()), None, "cycle {k}");
        }
    }

    #[test]
    fn a_squeeze_at_its_limit_is_one_warning_per_episode_without_chatter() {
        let mut t = FaultTracker::new(16, policy());
        let limited = Flags::FORCE_LIMITED | Flags::FORCE_INFEASIBLE;
        let mut ev = EventBuf::default();
        t.squeeze(limited, 80.0, &mut ev);
        let e = ev.iter().next().copied().expect("a warning");
        assert_eq!(
            e,
            Event::SqueezeLimited {
                limit: 80.0,
                beyond_capacity: true
            }
        );
        assert_eq!(e.severity(), Severity::Warning);
        // An optimum hovering at the limit (flag on and off) stays one episode.
        for k in 0..2000 {
            let f = if k % 7 == 0 { Flags::empty() } else { limited };
            let mut ev = EventBuf::default();
            t.squeeze(f, 80.0, &mut ev);
            assert!(ev.is_empty(), "cycle {k}: {ev:?}");
        }
        // Below the limit for SQUEEZE_CLEAR_CYCLES: the episode ends once.
        let mut ended = 0;
        for _ in 0..2 * SQUEEZE_CLEAR_CYCLES {
            let mut ev = EventBuf::default();
            t.squeeze(Flags::empty(), 80.0, &mut ev);
            ended += ev
                .iter()
                .filter(|e| **e == Event::SqueezeWithinLimit)
                .count();
        }
        assert_eq!(ended, 1);
        // The optimum above f_max (feasible): a new episode, not beyond capacity.
        let mut ev = EventBuf::default();
        t.squeeze(Flags::FORCE_LIMITED, 80.0, &mut ev);
        assert!(matches!(
            ev.iter().next(),
            Some(Event::SqueezeLimited {
                beyond_capacity: false,
                ..
            })
        ));
    }

    /// A bus-off the CAN driver reports by error frame refuses `reset-fault` until the driver's
    /// restart (or error-active) frame, on that bus only; a send failure's bus-off is separate.
    #[test]
    fn a_driver_reported_bus_off_refuses_reset_until_the_driver_restarts_the_controller() {
        let mut t = FaultTracker::new(16, policy());
        assert_eq!(t.active_cause(16), None);
        t.note(&Event::BusOff {
            bus: crate::rt::BusIndex(6),
        });
        assert_eq!(t.active_cause(16), Some("bus_off"));
        t.note(&Event::BusRecovered {
            bus: crate::rt::BusIndex(5),
        });
        assert_eq!(t.active_cause(16), Some("bus_off"), "another bus recovered");
        t.note(&Event::BusRecovered {
            bus: crate::rt::BusIndex(6),
        });
        assert_eq!(t.active_cause(16), None);
    }
}
