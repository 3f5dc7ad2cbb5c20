//! Which device sits on which bus with which node id (docs/CONVENTIONS.md).

use crate::error::{EmulatorError, Result};

/// Number of CAN buses of the default topology.
pub const BUS_COUNT: usize = 8;

/// A device of the emulated robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceKind {
    /// The CiA 402 drive of joint `0..14` (CONVENTIONS.md order).
    Joint(usize),
    /// The F/T sensor of arm 0 (left) or 1 (right).
    ForceTorque(usize),
}

/// One device's place in the topology.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Placement {
    /// What it is.
    pub kind: DeviceKind,
    /// Bus index (0 = `can0`).
    pub bus: usize,
    /// CANopen node id.
    pub node: u8,
}

/// The emulated CAN topology: 16 devices on `bus_count` buses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topology {
    /// Number of buses.
    pub bus_count: usize,
    /// The 14 joints in joint order, then the two F/T sensors (left, right).
    pub devices: Vec<Placement>,
}

impl Default for Topology {
    /// CONVENTIONS.md: two drives per bus, joint 7 and the F/T sensor share the fourth bus of each arm;
    /// left joints nodes 1..7 on `can0..can3`, right joints 11..17 on `can4..can7`, F/T nodes 40 and 41.
    fn default() -> Self {
        let mut devices = Vec::with_capacity(16);
        for arm in 0..2 {
            for k in 0..7 {
                devices.push(Placement {
                    kind: DeviceKind::Joint(7 * arm + k),
                    bus: 4 * arm + k / 2,
                    node: (10 * arm + k + 1) as u8,
                });
            }
        }
        for arm in 0..2 {
            devices.push(Placement {
                kind: DeviceKind::ForceTorque(arm),
                bus: 4 * arm + 3,
                node: 40 + arm as u8,
            });
        }
        Self {
            bus_count: BUS_COUNT,
            devices,
        }
    }
}

impl Topology {
    /// Checks: every joint and both sensors exactly once, buses in range, node ids 1..=127 unique per bus.
    pub fn validate(&self) -> Result<()> {
        let mut joints = [false; 14];
        let mut fts = [false; 2];
        for (i, p) in self.devices.iter().enumerate() {
            if p.bus >= self.bus_count {
                return Err(EmulatorError::UnknownBus {
                    bus: p.bus,
                    count: self.bus_count,
                });
            }
            if p.node == 0 || p.node > 127 {
                return Err(EmulatorError::UnknownNode { node: p.node });
            }
            if self.devices[..i]
                .iter()
                .any(|q| q.bus == p.bus && q.node == p.node)
            {
                return Err(EmulatorError::InvalidParameter {
                    name: format!("topology bus {} node {}", p.bus, p.node),
                    value: f64::from(p.node),
                    reason: "node id used twice on one bus",
                });
            }
            let seen = match p.kind {
                DeviceKind::Joint(j) if j < 14 => &mut joints[j],
                DeviceKind::ForceTorque(s) if s < 2 => &mut fts[s],
                DeviceKind::Joint(j) => {
                    return Err(EmulatorError::JointIndex {
                        index: j,
                        count: 14,
                    });
                }
                DeviceKind::ForceTorque(s) => {
                    return Err(EmulatorError::InvalidParameter {
                        name: "topology F/T sensor".into(),
                        value: s as f64,
                        reason: "sensor index must be 0 or 1",
                    });
                }
            };
            if *seen {
                return Err(EmulatorError::InvalidParameter {
                    name: format!("topology device {:?}", p.kind),
                    value: i as f64,
                    reason: "listed twice",
                });
            }
            *seen = true;
        }
        if let Some(j) = joints.iter().position(|s| !s) {
            return Err(EmulatorError::InvalidParameter {
                name: format!("topology joint {j}"),
                value: j as f64,
                reason: "missing",
            });
        }
        if let Some(s) = fts.iter().position(|s| !s) {
            return Err(EmulatorError::InvalidParameter {
                name: format!("topology F/T sensor {s}"),
                value: s as f64,
                reason: "missing",
            });
        }
        Ok(())
    }

    /// The placement of joint `j`.
    pub fn joint(&self, j: usize) -> Option<&Placement> {
        self.devices.iter().find(|p| p.kind == DeviceKind::Joint(j))
    }

    /// The placement of F/T sensor `s`.
    pub fn force_torque(&self, s: usize) -> Option<&Placement> {
        self.devices
            .iter()
            .find(|p| p.kind == DeviceKind::ForceTorque(s))
    }
}
