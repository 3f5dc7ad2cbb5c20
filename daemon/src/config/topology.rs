//! The bus topology: which bus is which interface, which joint or sensor is which node on which
//! bus, and each joint's unit conversion. Defaults follow `docs/CONVENTIONS.md`.

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};

use can_protocol::NodeId;
use can_protocol::busload::{BusSpec, Topology, TopologyNode};
use can_protocol::cia402::JointUnits;

use super::{BITRATES, Config, Issues};

/// The 14 joints in the project-wide order (indices 0..=13).
pub const JOINT_NAMES: [&str; 14] = [
    "left_j1", "left_j2", "left_j3", "left_j4", "left_j5", "left_j6", "left_j7", "right_j1",
    "right_j2", "right_j3", "right_j4", "right_j5", "right_j6", "right_j7",
];

/// A CAN bus (`[[bus]]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// The name joints and sensors refer to (`bus = "can0"`).
    pub name: String,
    /// The SocketCAN network interface (`can0`; at most 15 bytes).
    pub interface: String,
    /// Bit rate in bit/s, one of the CiA 301 rates. Default 1 000 000. The daemon does not set it
    /// (systemd-networkd does, see `systemd/`); it is used for the bus-load budget.
    #[serde(default = "default_bitrate")]
    pub bitrate: u32,
}

fn default_bitrate() -> u32 {
    1_000_000
}

/// One joint drive (`[[joint]]`): a CiA 402 node, and the conversion of its units to SI.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    /// Joint name as in the URDF and CONVENTIONS.md (`left_j1` … `right_j7`).
    pub name: String,
    /// Bus name (a `[[bus]]` `name`).
    pub bus: String,
    /// CANopen node id, 1..=127.
    pub node: u8,
    /// Encoder resolution at the motor, counts per motor revolution. Default 524 288 (19 bit).
    #[serde(default = "default_counts_per_rev")]
    pub counts_per_rev: u32,
    /// Gear ratio motor turns per joint turn (> 0). Default 100.
    #[serde(default = "default_gear_ratio")]
    pub gear_ratio: f64,
    /// +1 if a positive count is a positive joint angle (URDF axis), −1 otherwise. Default +1.
    #[serde(default = "default_direction")]
    pub direction: i8,
    /// Joint angle at count 0, in rad (|offset| ≤ 2π). Default 0.
    #[serde(default)]
    pub offset_rad: f64,
    /// Rated motor current (0x6075) in mA: the unit of current actual 0x6078 is 1/1000 of it.
    /// Default 3000.
    #[serde(default = "default_rated_current")]
    pub rated_current_ma: u32,
    /// Motor torque constant in N·m/A. Default 0.11.
    #[serde(default = "default_torque_constant")]
    pub torque_constant_nm_per_a: f64,
    /// Gear efficiency in (0, 1]: joint torque = current × torque constant × gear ratio ×
    /// efficiency. Default 0.85.
    #[serde(default = "default_efficiency")]
    pub efficiency: f64,
}

fn default_counts_per_rev() -> u32 {
    1 << 19
}
fn default_gear_ratio() -> f64 {
    100.0
}
fn default_direction() -> i8 {
    1
}
fn default_rated_current() -> u32 {
    3000
}
fn default_torque_constant() -> f64 {
    0.11
}
fn default_efficiency() -> f64 {
    0.85
}

impl JointConfig {
    /// The drive's unit conversion for `can_protocol`'s CiA 402 master (counts ↔ rad, per mille
    /// of rated current → A → N·m).
    pub fn units(&self) -> JointUnits {
        JointUnits {
            counts_per_rev: self.counts_per_rev,
            gear_ratio: self.gear_ratio,
            direction: self.direction,
            offset_rad: self.offset_rad,
            rated_current_ma: self.rated_current_ma,
            torque_constant: self.torque_constant_nm_per_a,
            efficiency: self.efficiency,
        }
    }
}

/// Which arm a sensor is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Arm {
    /// Arm 1, Σ1, joints 0..=6.
    Left,
    /// Arm 2, Σ2, joints 7..=13.
    Right,
}

/// One wrist F/T sensor (`[[sensor]]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Name used in logs (`left_ft`).
    pub name: String,
    /// The arm it is mounted on (`left` or `right`); exactly one per arm.
    pub arm: Arm,
    /// Bus name.
    pub bus: String,
    /// CANopen node id, 1..=127.
    pub node: u8,
}

/// A node as the logs name it: the joint or sensor name, its bus and node id.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeRef {
    /// Joint or sensor name.
    pub name: String,
    /// Bus name.
    pub bus: String,
    /// Node id.
    pub node: u8,
    /// An F/T sensor (else a joint's drive).
    pub sensor: bool,
}

/// `can0` … `can7` at 1 Mbit/s.
pub fn default_buses() -> Vec<BusConfig> {
    (0..8)
        .map(|i| BusConfig {
            name: format!("can{i}"),
            interface: format!("can{i}"),
            bitrate: 1_000_000,
        })
        .collect()
}

/// The 14 drives of CONVENTIONS.md: two per bus, left on can0..can3 (nodes 1..7), right on
/// can4..can7 (nodes 11..17). Shoulder and elbow joints (j1..j4) have gear ratio 160 and a
/// 3 A rated current, the wrist joints 100 and 1.5 A.
pub fn default_joints() -> Vec<JointConfig> {
    JOINT_NAMES
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let arm = i / 7;
            let k = i % 7;
            let wrist = k >= 4;
            JointConfig {
                name: (*name).to_owned(),
                bus: format!("can{}", arm * 4 + k / 2),
                node: u8::try_from(arm * 10 + k + 1).unwrap_or(1),
                counts_per_rev: default_counts_per_rev(),
                gear_ratio: if wrist { 100.0 } else { 160.0 },
                direction: 1,
                offset_rad: 0.0,
                rated_current_ma: if wrist { 1500 } else { 3000 },
                torque_constant_nm_per_a: default_torque_constant(),
                efficiency: default_efficiency(),
            }
        })
        .collect()
}

/// The two F/T sensors: left on can3 node 40, right on can7 node 41.
pub fn default_sensors() -> Vec<SensorConfig> {
    vec![
        SensorConfig {
            name: "left_ft".to_owned(),
            arm: Arm::Left,
            bus: "can3".to_owned(),
            node: 40,
        },
        SensorConfig {
            name: "right_ft".to_owned(),
            arm: Arm::Right,
            bus: "can7".to_owned(),
            node: 41,
        },
    ]
}

/// The cyclic-traffic topology of a configuration for `can_protocol`'s bus-load calculator: per
/// bus its drives (RPDO1 6 B + TPDO1 8 B) and F/T sensors (TPDO1 + TPDO2, 8 B each) and its SYNC,
/// at `cycle_rate_hz`. Fails (naming the node) only for node ids outside 1..=127.
pub fn topology(c: &Config) -> can_protocol::Result<Topology> {
    let mut buses = Vec::with_capacity(c.bus.len());
    for b in &c.bus {
        let mut nodes = Vec::new();
        for j in c.joint.iter().filter(|j| j.bus == b.name) {
            nodes.push(TopologyNode::drive(&j.name, NodeId::new(j.node)?));
        }
        for s in c.sensor.iter().filter(|s| s.bus == b.name) {
            nodes.push(TopologyNode::ft_sensor(&s.name, NodeId::new(s.node)?));
        }
        buses.push(BusSpec {
            name: b.name.clone(),
            bitrate: b.bitrate,
            cycle_hz: c.cycle_rate_hz,
            sync: true,
            nodes,
        });
    }
    Ok(Topology { buses })
}

/// The bus-load budget: the worst-case cyclic load of every bus must stay below 70 %.
pub const BUS_LOAD_BUDGET: f64 = can_protocol::busload::DEFAULT_BUDGET;

/// Checks each bus's worst-case load against [`BUS_LOAD_BUDGET`] (only called once the topology
/// itself is valid).
pub(super) fn validate_bus_load(c: &Config, is: &mut Issues) {
    let Ok(loads) = topology(c).and_then(|t| t.loads()) else {
        return;
    };
    for (i, l) in loads.iter().enumerate() {
        if l.load > BUS_LOAD_BUDGET {
            is.push(
                format!("bus[{i}]"),
                format!("{:?} at {:.1} % load", l.bus, l.load * 100.0),
                format!(
                    "worst-case cyclic load exceeds the {:.0} % budget ({:.0} µs of {:.0} µs per \
                     cycle): move a node to another bus, raise the bitrate or lower cycle_rate_hz",
                    BUS_LOAD_BUDGET * 100.0,
                    l.busy_us,
                    l.cycle_us
                ),
            );
        }
    }
}

/// Validates buses, joints and sensors, and that no two nodes share an id on one bus.
pub(super) fn validate(c: &Config, is: &mut Issues) {
    let mut bus_names = BTreeSet::new();
    let mut interfaces = BTreeSet::new();
    if c.bus.is_empty() {
        is.push("bus", "[]", "at least one [[bus]] is needed");
    }
    for (i, b) in c.bus.iter().enumerate() {
        if b.name.is_empty() {
            is.push(format!("bus[{i}].name"), "\"\"", "must not be empty");
        } else if !bus_names.insert(b.name.as_str()) {
            is.push(
                format!("bus[{i}].name"),
                format!("{:?}", b.name),
                "is used by an earlier [[bus]]",
            );
        }
        if b.interface.is_empty()
            || b.interface.len() > 15
            || b.interface.contains(['/', ' ', '\0', ':'])
        {
            is.push(
                format!("bus[{i}].interface"),
                format!("{:?}", b.interface),
                "must be a network interface name of 1..=15 bytes",
            );
        } else if !interfaces.insert(b.interface.as_str()) {
            is.push(
                format!("bus[{i}].interface"),
                format!("{:?}", b.interface),
                "is used by an earlier [[bus]]",
            );
        }
        if !BITRATES.contains(&b.bitrate) {
            is.push(
                format!("bus[{i}].bitrate"),
                b.bitrate,
                format!("must be one of the CiA 301 bit rates {BITRATES:?}"),
            );
        }
    }

    // (bus, node) → who uses it, for the uniqueness check.
    let mut used: BTreeMap<(&str, u8), String> = BTreeMap::new();
    let mut seen_joints: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, j) in c.joint.iter().enumerate() {
        let k = |f: &str| format!("joint[{i}].{f}");
        if !JOINT_NAMES.contains(&j.name.as_str()) {
            is.push(
                k("name"),
                format!("{:?}", j.name),
                "must be one of left_j1..left_j7, right_j1..right_j7",
            );
        } else if let Some(first) = seen_joints.insert(j.name.as_str(), i) {
            is.push(
                k("name"),
                format!("{:?}", j.name),
                format!("is already configured by joint[{first}]"),
            );
        }
        node_ref(
            is,
            &bus_names,
            &mut used,
            format!("joint[{i}]"),
            &j.bus,
            j.node,
        );
        if j.counts_per_rev < 4 {
            is.push(k("counts_per_rev"), j.counts_per_rev, "must be at least 4");
        }
        is.range(k("gear_ratio"), j.gear_ratio, 0.1, 10_000.0, "");
        // One joint turn must fit the drive's 32-bit position (0x607A / 0x6064).
        let counts_per_turn = f64::from(j.counts_per_rev) * j.gear_ratio;
        let gear_in_range =
            j.gear_ratio.is_finite() && j.gear_ratio > 0.1 && j.gear_ratio <= 10_000.0;
        if gear_in_range && counts_per_turn > f64::from(i32::MAX) {
            is.push(
                k("gear_ratio"),
                j.gear_ratio,
                format!(
                    "one joint turn is {counts_per_turn:e} counts with counts_per_rev = {}: more than a 32-bit position holds",
                    j.counts_per_rev
                ),
            );
        }
        if j.direction != 1 && j.direction != -1 {
            is.push(k("direction"), j.direction, "must be 1 or -1");
        }
        if !(j.offset_rad.is_finite() && j.offset_rad.abs() <= std::f64::consts::TAU) {
            is.push(
                k("offset_rad"),
                j.offset_rad,
                "must be finite with |offset| <= 2π",
            );
        }
        if !(1..=200_000).contains(&j.rated_current_ma) {
            is.push(
                k("rated_current_ma"),
                j.rated_current_ma,
                "must be in 1..=200000 mA",
            );
        }
        is.range(
            k("torque_constant_nm_per_a"),
            j.torque_constant_nm_per_a,
            0.0,
            10.0,
            "N·m/A",
        );
        if !(j.efficiency.is_finite() && j.efficiency > 0.0 && j.efficiency <= 1.0) {
            is.push(k("efficiency"), j.efficiency, "must be in (0, 1]");
        }
    }
    let missing: Vec<&str> = JOINT_NAMES
        .iter()
        .copied()
        .filter(|n| !seen_joints.contains_key(n))
        .collect();
    if !missing.is_empty() {
        is.push(
            "joint",
            format!("{} joints", c.joint.len()),
            format!(
                "every joint needs a [[joint]] entry; missing: {}",
                missing.join(", ")
            ),
        );
    }

    let mut arms = BTreeMap::new();
    let mut sensor_names = BTreeSet::new();
    for (i, s) in c.sensor.iter().enumerate() {
        if s.name.is_empty() {
            is.push(format!("sensor[{i}].name"), "\"\"", "must not be empty");
        } else if !sensor_names.insert(s.name.as_str()) || JOINT_NAMES.contains(&s.name.as_str()) {
            is.push(
                format!("sensor[{i}].name"),
                format!("{:?}", s.name),
                "must be unique among joints and sensors",
            );
        }
        if let Some(first) = arms.insert(s.arm, i) {
            is.push(
                format!("sensor[{i}].arm"),
                format!("{:?}", s.arm).to_lowercase(),
                format!("sensor[{first}] is already on that arm"),
            );
        }
        node_ref(
            is,
            &bus_names,
            &mut used,
            format!("sensor[{i}]"),
            &s.bus,
            s.node,
        );
    }
    for arm in [Arm::Left, Arm::Right] {
        if !arms.contains_key(&arm) {
            is.push(
                "sensor",
                format!("{} sensors", c.sensor.len()),
                format!(
                    "the {} arm needs a [[sensor]]",
                    format!("{arm:?}").to_lowercase()
                ),
            );
        }
    }
}

fn node_ref<'a>(
    is: &mut Issues,
    buses: &BTreeSet<&str>,
    used: &mut BTreeMap<(&'a str, u8), String>,
    prefix: String,
    bus: &'a str,
    node: u8,
) {
    if !buses.contains(bus) {
        is.push(
            format!("{prefix}.bus"),
            format!("{bus:?}"),
            "is not the name of a [[bus]]",
        );
    }
    if !(1..=127).contains(&node) {
        is.push(
            format!("{prefix}.node"),
            node,
            "CANopen node ids are 1..=127",
        );
        return;
    }
    if let Some(first) = used.insert((bus, node), prefix.clone()) {
        is.push(
            format!("{prefix}.node"),
            node,
            format!("node {node} on bus {bus:?} is already used by {first}"),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_topology_matches_conventions() {
        let j = default_joints();
        let expect = [
            ("left_j1", "can0", 1),
            ("left_j2", "can0", 2),
            ("left_j3", "can1", 3),
            ("left_j4", "can1", 4),
            ("left_j5", "can2", 5),
            ("left_j6", "can2", 6),
            ("left_j7", "can3", 7),
            ("right_j1", "can4", 11),
            ("right_j2", "can4", 12),
            ("right_j3", "can5", 13),
            ("right_j4", "can5", 14),
            ("right_j5", "can6", 15),
            ("right_j6", "can6", 16),
            ("right_j7", "can7", 17),
        ];
        for (cfg, (name, bus, node)) in j.iter().zip(expect) {
            assert_eq!(
                (cfg.name.as_str(), cfg.bus.as_str(), cfg.node),
                (name, bus, node)
            );
        }
        let s = default_sensors();
        assert_eq!((s[0].bus.as_str(), s[0].node), ("can3", 40));
        assert_eq!((s[1].bus.as_str(), s[1].node), ("can7", 41));
    }

    #[test]
    fn default_topology_fits_the_bus_load_budget_and_three_drives_on_a_bus_do_not() {
        let c = Config::default();
        let loads = topology(&c).and_then(|t| t.loads()).expect("loads");
        assert_eq!(loads.len(), 8);
        for l in &loads {
            assert!(
                l.load < BUS_LOAD_BUDGET,
                "{} at {:.1} %",
                l.bus,
                l.load * 100.0
            );
        }
        let mut is = Issues::default();
        validate_bus_load(&c, &mut is);
        assert!(is.0.is_empty());

        // Move left_j3 (can1) onto can0 with left_j1 and left_j2 (node 3 is free there).
        let mut c = Config::default();
        c.joint[2].bus = "can0".to_owned();
        let mut is = Issues::default();
        validate_bus_load(&c, &mut is);
        assert_eq!(is.0.len(), 1, "{:?}", is.0);
        assert_eq!(is.0[0].key, "bus[0]");
        assert!(is.0[0].value.starts_with("\"can0\" at "));
    }

    #[test]
    fn one_joint_turn_is_counts_times_gear_ratio() {
        let mut j = default_joints().remove(0);
        j.counts_per_rev = 1000;
        j.gear_ratio = 10.0;
        j.offset_rad = 0.5;
        let full = j.units().counts_to_rad(10_000);
        assert!((full - (std::f64::consts::TAU + 0.5)).abs() < 1e-12);
        j.direction = -1;
        assert!((j.units().counts_to_rad(10_000) - (0.5 - std::f64::consts::TAU)).abs() < 1e-12);
    }

    #[test]
    fn rated_current_per_mille_becomes_joint_torque() {
        let mut j = default_joints().remove(0);
        j.rated_current_ma = 2000;
        j.torque_constant_nm_per_a = 0.1;
        j.gear_ratio = 100.0;
        j.efficiency = 0.5;
        // 500 ‰ of 2 A = 1 A → 0.1 N·m at the motor → ×100 ×0.5 = 5 N·m.
        assert!((j.units().current_to_torque(500) - 5.0).abs() < 1e-12);
        j.units()
            .validate(&j.name)
            .expect("can_protocol accepts the converted units");
    }
}
