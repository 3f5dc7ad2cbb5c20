//! Worst-case bus load of the cyclic traffic, per interface, and the default topology of
//! docs/CONVENTIONS.md.
//!
//! A classic CAN data frame with an 11-bit id and n data bytes is 47 + 8n bits including the
//! 3-bit interframe space, before stuffing; worst-case bit stuffing adds ⌊(34 + 8n − 1)/4⌋ bits
//! (REFERENCE.md §2). The load of a bus is the sum over its cyclic frames (and SYNC) of the
//! worst-case bits, times the cycle rate, over the bitrate.

use crate::node::NodeId;
use crate::{Error, Result};
use std::fmt::Write as _;

/// Default load budget: 70 %.
pub const DEFAULT_BUDGET: f64 = 0.70;

/// Worst-case length in bits of a classic frame (11-bit id) with `n` data bytes, including the
/// interframe space and the worst-case stuff bits.
pub const fn frame_bits_worst_case(n: u32) -> u32 {
    47 + 8 * n + (34 + 8 * n - 1) / 4
}

/// Length in bits of the same frame without stuff bits (best case).
pub const fn frame_bits_unstuffed(n: u32) -> u32 {
    47 + 8 * n
}

/// One frame a node contributes every cycle.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CyclicFrame {
    /// Name (e.g. `RPDO1`).
    pub name: String,
    /// Data bytes, 0..=8.
    pub bytes: u8,
}

impl CyclicFrame {
    /// A frame named `name` with `bytes` data bytes.
    pub fn new(name: &str, bytes: u8) -> Self {
        Self {
            name: name.to_owned(),
            bytes,
        }
    }
}

/// A node on a bus with its cyclic frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopologyNode {
    /// Name (joint or sensor).
    pub name: String,
    /// Node id.
    pub node: NodeId,
    /// Frames per cycle (both directions).
    pub frames: Vec<CyclicFrame>,
}

impl TopologyNode {
    /// A CiA 402 drive with the compact mapping: RPDO1 (controlword + target, 6 bytes) and TPDO1
    /// (statusword + position actual + current actual, 8 bytes).
    pub fn drive(name: &str, node: NodeId) -> Self {
        Self {
            name: name.to_owned(),
            node,
            frames: vec![CyclicFrame::new("RPDO1", 6), CyclicFrame::new("TPDO1", 8)],
        }
    }

    /// A wrist F/T sensor as `ft_sensor` defines it: TPDO1 and TPDO2 of 8 bytes each.
    pub fn ft_sensor(name: &str, node: NodeId) -> Self {
        Self {
            name: name.to_owned(),
            node,
            frames: vec![CyclicFrame::new("TPDO1", 8), CyclicFrame::new("TPDO2", 8)],
        }
    }
}

/// One CAN interface.
#[derive(Debug, Clone, PartialEq)]
pub struct BusSpec {
    /// Interface name.
    pub name: String,
    /// Bitrate, bit/s.
    pub bitrate: u32,
    /// Cycle rate, Hz.
    pub cycle_hz: f64,
    /// Whether the master sends a SYNC (0 bytes) every cycle on this bus.
    pub sync: bool,
    /// The nodes.
    pub nodes: Vec<TopologyNode>,
}

/// The computed load of one bus.
#[derive(Debug, Clone, PartialEq)]
pub struct BusLoad {
    /// Interface name.
    pub bus: String,
    /// Frames per cycle (SYNC included).
    pub frames: usize,
    /// Worst-case bits per cycle.
    pub bits_per_cycle: u64,
    /// Worst-case bus time per cycle, µs.
    pub busy_us: f64,
    /// Cycle period, µs.
    pub cycle_us: f64,
    /// Worst-case load, 0..(1+).
    pub load: f64,
}

/// The CAN topology: buses with their nodes.
#[derive(Debug, Clone, PartialEq)]
pub struct Topology {
    /// The buses.
    pub buses: Vec<BusSpec>,
}

impl Topology {
    /// The default topology of docs/CONVENTIONS.md: 8 buses at 1 Mbit/s, 1 kHz, two drives per
    /// bus, the F/T sensors (nodes 40, 41) with left_j7 on can3 and right_j7 on can7.
    pub fn default_robot() -> Result<Self> {
        let n = NodeId::new;
        let mut buses = Vec::new();
        /// (name, node id, is an F/T sensor)
        type Slot = (&'static str, u8, bool);
        let layout: [(&str, &[Slot]); 8] = [
            ("can0", &[("left_j1", 1, false), ("left_j2", 2, false)]),
            ("can1", &[("left_j3", 3, false), ("left_j4", 4, false)]),
            ("can2", &[("left_j5", 5, false), ("left_j6", 6, false)]),
            ("can3", &[("left_j7", 7, false), ("left_ft", 40, true)]),
            ("can4", &[("right_j1", 11, false), ("right_j2", 12, false)]),
            ("can5", &[("right_j3", 13, false), ("right_j4", 14, false)]),
            ("can6", &[("right_j5", 15, false), ("right_j6", 16, false)]),
            ("can7", &[("right_j7", 17, false), ("right_ft", 41, true)]),
        ];
        for (bus, nodes) in layout {
            let mut v = Vec::new();
            for &(name, id, ft) in nodes {
                v.push(if ft {
                    TopologyNode::ft_sensor(name, n(id)?)
                } else {
                    TopologyNode::drive(name, n(id)?)
                });
            }
            buses.push(BusSpec {
                name: bus.to_owned(),
                bitrate: 1_000_000,
                cycle_hz: 1000.0,
                sync: true,
                nodes: v,
            });
        }
        Ok(Self { buses })
    }

    /// The worst-case load of every bus; an error names a bus with an invalid bitrate, cycle
    /// rate or frame length.
    pub fn loads(&self) -> Result<Vec<BusLoad>> {
        self.buses.iter().map(bus_load).collect()
    }

    /// The loads, or [`Error::BusLoadExceeded`] for the first bus above `budget` (0..1).
    pub fn check(&self, budget: f64) -> Result<Vec<BusLoad>> {
        if !(budget.is_finite() && budget > 0.0) {
            return Err(Error::InvalidConfig {
                key: "bus load budget".into(),
                value: budget.to_string(),
                reason: "must be positive and finite",
            });
        }
        let loads = self.loads()?;
        if let Some(l) = loads.iter().find(|l| l.load > budget) {
            return Err(Error::BusLoadExceeded {
                bus: l.bus.clone(),
                load_percent: l.load * 100.0,
                budget_percent: budget * 100.0,
            });
        }
        Ok(loads)
    }

    /// A printable table: per bus, its nodes and frames, worst-case busy time per cycle and load.
    pub fn table(&self) -> Result<String> {
        let loads = self.loads()?;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "| bus | bitrate | cycle | nodes | frames/cycle | worst-case busy | load |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|");
        for (b, l) in self.buses.iter().zip(&loads) {
            let nodes: Vec<String> = b
                .nodes
                .iter()
                .map(|n| {
                    let f: Vec<String> = n
                        .frames
                        .iter()
                        .map(|f| format!("{} {}B", f.name, f.bytes))
                        .collect();
                    format!("{} (node {}: {})", n.name, n.node, f.join(", "))
                })
                .collect();
            let _ = writeln!(
                s,
                "| {} | {} kbit/s | {:.0} Hz | {}{} | {} | {:.0} µs of {:.0} µs | {:.1} % |",
                b.name,
                b.bitrate / 1000,
                b.cycle_hz,
                nodes.join("; "),
                if b.sync { "; SYNC 0B" } else { "" },
                l.frames,
                l.busy_us,
                l.cycle_us,
                l.load * 100.0
            );
        }
        Ok(s)
    }
}

fn bus_load(b: &BusSpec) -> Result<BusLoad> {
    if b.bitrate == 0 {
        return Err(Error::InvalidConfig {
            key: format!("bus {} bitrate", b.name),
            value: "0".into(),
            reason: "must be positive",
        });
    }
    if !(b.cycle_hz.is_finite() && b.cycle_hz > 0.0) {
        return Err(Error::InvalidConfig {
            key: format!("bus {} cycle_hz", b.name),
            value: b.cycle_hz.to_string(),
            reason: "must be positive and finite",
        });
    }
    let mut bits = 0u64;
    let mut frames = 0usize;
    if b.sync {
        bits += u64::from(frame_bits_worst_case(0));
        frames += 1;
    }
    for n in &b.nodes {
        for f in &n.frames {
            if f.bytes > 8 {
                return Err(Error::InvalidConfig {
                    key: format!("bus {} node {} frame {} bytes", b.name, n.name, f.name),
                    value: f.bytes.to_string(),
                    reason: "a classic CAN frame carries at most 8 bytes",
                });
            }
            bits += u64::from(frame_bits_worst_case(u32::from(f.bytes)));
            frames += 1;
        }
    }
    let busy_s = bits as f64 / f64::from(b.bitrate);
    Ok(BusLoad {
        bus: b.name.clone(),
        frames,
        bits_per_cycle: bits,
        busy_us: busy_s * 1e6,
        cycle_us: 1e6 / b.cycle_hz,
        load: busy_s * b.cycle_hz,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_case_frame_times_match_the_reference_figures_at_1_mbit() {
        // REFERENCE.md §2: 8 bytes 111–135 µs, 6 bytes 95–115 µs, 0 bytes 47–55 µs.
        assert_eq!(frame_bits_unstuffed(8), 111);
        assert_eq!(frame_bits_worst_case(8), 135);
        assert_eq!(frame_bits_unstuffed(6), 95);
        assert_eq!(frame_bits_worst_case(6), 115);
        assert_eq!(frame_bits_unstuffed(0), 47);
        assert_eq!(frame_bits_worst_case(0), 55);
    }

    #[test]
    fn default_topology_fits_the_70_percent_budget_on_every_bus() {
        let t = Topology::default_robot().unwrap();
        let loads = t.check(DEFAULT_BUDGET).unwrap();
        assert_eq!(loads.len(), 8);
        // Two drives: 2 × (115 + 135) + 55 = 555 bits per 1 ms at 1 Mbit/s.
        assert_eq!(loads[0].bits_per_cycle, 555);
        assert!((loads[0].load - 0.555).abs() < 1e-12);
        // Drive + F/T sensor (2 × 8 bytes): 250 + 270 + 55 = 575 bits.
        assert_eq!(loads[3].bits_per_cycle, 575);
        assert!((loads[7].load - 0.575).abs() < 1e-12);
        let table = t.table().unwrap();
        assert!(table.contains("| can3 |"));
        assert!(table.contains("57.5 %"));
    }

    #[test]
    fn three_drives_on_one_1_mbit_bus_at_1_khz_exceed_the_budget() {
        let mut t = Topology::default_robot().unwrap();
        let extra = t.buses[1].nodes[0].clone();
        t.buses[0].nodes.push(TopologyNode {
            name: "extra".into(),
            ..extra
        });
        match t.check(DEFAULT_BUDGET) {
            Err(Error::BusLoadExceeded {
                bus,
                load_percent,
                budget_percent,
            }) => {
                assert_eq!(bus, "can0");
                assert!((load_percent - 80.5).abs() < 1e-9);
                assert!((budget_percent - 70.0).abs() < 1e-9);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn invalid_topology_values_are_errors_naming_the_bus() {
        let mut t = Topology::default_robot().unwrap();
        t.buses[2].bitrate = 0;
        assert!(matches!(
            t.loads(),
            Err(Error::InvalidConfig { key, .. }) if key == "bus can2 bitrate"
        ));
        let mut t = Topology::default_robot().unwrap();
        t.buses[5].nodes[0].frames[0].bytes = 9;
        assert!(matches!(t.loads(), Err(Error::InvalidConfig { .. })));
    }
}
