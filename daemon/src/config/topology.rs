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
    /// The drive's CiA 306 device description (EDS or DCF), relative to the configuration
    /// file's directory (`devices/clampd-emu-drive.eds`). The bring-up checks the device's
    /// identity against it and writes only what it allows; `clampd check-config` refuses a
    /// description the bring-up could not use (docs/deploying.md). Default none: the built-in
    /// CiA 402 profile, with a warning naming the joint at start-up.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<std::path::PathBuf>,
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

/// Which protocol a wrist F/T sensor speaks (`[[sensor]]` key `profile`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SensorProfile {
    /// The clampd CiA 301 profile (NMT, SDO set-up, heartbeat, two synchronous TPDOs). Default.
    #[default]
    Canopen,
    /// ATI-style plain CAN: polled short data at `base_id` (`ft_sensor::ati`).
    Ati,
    /// Robotous RFT-style plain CAN: continuous output on 0x01/0x02 (`ft_sensor::robotous`).
    Robotous,
}

impl SensorProfile {
    /// The configuration spelling.
    pub const fn name(self) -> &'static str {
        match self {
            SensorProfile::Canopen => "canopen",
            SensorProfile::Ati => "ati",
            SensorProfile::Robotous => "robotous",
        }
    }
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
    /// CANopen node id, 1..=127. For a plain-CAN profile (`ati`, `robotous`) a label 1..=127
    /// that names the sensor in events and logs; nothing is sent to it as a node.
    pub node: u8,
    /// Protocol: `"canopen"` (default), `"ati"` or `"robotous"` (`docs/ft_sensor.md`).
    #[serde(default)]
    pub profile: SensorProfile,
    /// `ati` only, required: the sensor's base CAN id (DIP switches), 0..=0x7F9. Requests go to
    /// it, replies come on base + 5 and base + 6.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_id: Option<u16>,
    /// `ati` (required) and `robotous` (default 50): counts per newton.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counts_per_force: Option<f64>,
    /// `ati` (required) and `robotous` (default 2000): counts per newton-metre.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counts_per_torque: Option<f64>,
    /// `ati` only: replies are big-endian. Default false (little-endian).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub big_endian: Option<bool>,
    /// `robotous` only: output rate in Hz, one of 10, 20, 50, 100, 200, 333, 500, 1000.
    /// Default 200.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample_rate_hz: Option<u32>,
    /// `robotous` only: command CAN id. Default 0x64.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command_id: Option<u16>,
    /// `robotous` only: the two reply CAN ids. Default [0x01, 0x02].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reply_ids: Option<[u16; 2]>,
    /// `ati` and `robotous`: the oldest sample (ms) the controller may still use; past it the
    /// sensor is stale (a fault). Default `faults.ft_stale_cycles` sample periods (ATI polled
    /// every cycle: 5 ms at 1 kHz; Robotous at 200 Hz: 25 ms). At least one sample period.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_sample_age_ms: Option<f64>,
    /// `robotous` and `ati`: the model name the sensor must report (printable ASCII, at most 15
    /// characters). A `robotous` sensor is asked at start-up (command 0x01) and a different or
    /// missing answer refuses the start-up; the `ati` layout has no identity command, so there
    /// it is a statement the start-up log reports, not a check. Default: not checked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expected_model: Option<String>,
    /// As `expected_model`, for the serial number (Robotous command 0x02).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expected_serial: Option<String>,
    /// As `expected_model`, for the firmware version (Robotous command 0x03).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expected_firmware: Option<String>,
    /// `robotous` only: how long the start-up waits for the answers to the identity query, ms
    /// (1..=10000, default 500; divided by `--pace`). No answer in time refuses the start-up.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub identity_timeout_ms: Option<u64>,
}

/// Default of `[[sensor]] identity_timeout_ms`.
pub const DEFAULT_IDENTITY_TIMEOUT_MS: u64 = 500;

/// A sensor's configured identity check (`[[sensor]] expected_*`, `identity_timeout_ms`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IdentityCheck {
    /// Expected model, serial, firmware (`None`: not checked).
    pub expected: [Option<String>; 3],
    /// How long the start-up waits for the answers (robot time).
    pub timeout: std::time::Duration,
}

/// A `[[sensor]]` entry that does not make a protocol: the key, the value and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SensorKeyError {
    /// The key (`sensor[1].base_id`).
    pub key: String,
    /// The value as written.
    pub value: String,
    /// Why it is refused.
    pub reason: String,
}

impl SensorConfig {
    /// A CANopen-profile sensor.
    pub fn canopen(name: &str, arm: Arm, bus: &str, node: u8) -> Self {
        SensorConfig {
            name: name.to_owned(),
            arm,
            bus: bus.to_owned(),
            node,
            profile: SensorProfile::Canopen,
            base_id: None,
            counts_per_force: None,
            counts_per_torque: None,
            big_endian: None,
            sample_rate_hz: None,
            command_id: None,
            reply_ids: None,
            max_sample_age_ms: None,
            expected_model: None,
            expected_serial: None,
            expected_firmware: None,
            identity_timeout_ms: None,
        }
    }

    /// The keys set that `profile` does not use (each a named error).
    fn foreign_keys(&self) -> Vec<&'static str> {
        let set = [
            ("base_id", self.base_id.is_some()),
            ("counts_per_force", self.counts_per_force.is_some()),
            ("counts_per_torque", self.counts_per_torque.is_some()),
            ("big_endian", self.big_endian.is_some()),
            ("sample_rate_hz", self.sample_rate_hz.is_some()),
            ("command_id", self.command_id.is_some()),
            ("reply_ids", self.reply_ids.is_some()),
            ("max_sample_age_ms", self.max_sample_age_ms.is_some()),
            ("expected_model", self.expected_model.is_some()),
            ("expected_serial", self.expected_serial.is_some()),
            ("expected_firmware", self.expected_firmware.is_some()),
            ("identity_timeout_ms", self.identity_timeout_ms.is_some()),
        ];
        let allowed: &[&str] = match self.profile {
            SensorProfile::Canopen => &[],
            SensorProfile::Ati => &[
                "base_id",
                "counts_per_force",
                "counts_per_torque",
                "big_endian",
                "max_sample_age_ms",
                "expected_model",
                "expected_serial",
                "expected_firmware",
            ],
            SensorProfile::Robotous => &[
                "counts_per_force",
                "counts_per_torque",
                "sample_rate_hz",
                "command_id",
                "reply_ids",
                "max_sample_age_ms",
                "expected_model",
                "expected_serial",
                "expected_firmware",
                "identity_timeout_ms",
            ],
        };
        set.iter()
            .filter(|(k, on)| *on && !allowed.contains(k))
            .map(|(k, _)| *k)
            .collect()
    }

    /// The configured identity: the expected model, serial and firmware (in
    /// [`ft_sensor::IdentityField::ALL`] order) and the answer timeout. Errors name the key.
    pub fn identity_check(&self, i: usize) -> Result<IdentityCheck, SensorKeyError> {
        let mut expected: [Option<String>; 3] = [None, None, None];
        for (k, (key, v)) in [
            ("expected_model", &self.expected_model),
            ("expected_serial", &self.expected_serial),
            ("expected_firmware", &self.expected_firmware),
        ]
        .into_iter()
        .enumerate()
        {
            let Some(v) = v else { continue };
            let bad = v.is_empty()
                || v.len() > ft_sensor::IdText::CAPACITY
                || !v.bytes().all(|b| b.is_ascii_graphic() || b == b' ')
                || v.ends_with(' ');
            if bad {
                return Err(SensorKeyError {
                    key: format!("sensor[{i}].{key}"),
                    value: format!("{v:?}"),
                    reason: format!(
                        "must be 1..={} printable ASCII characters without trailing spaces (what the sensor reports)",
                        ft_sensor::IdText::CAPACITY
                    ),
                });
            }
            expected[k] = Some(v.clone());
        }
        let ms = self
            .identity_timeout_ms
            .unwrap_or(DEFAULT_IDENTITY_TIMEOUT_MS);
        if !(1..=10_000).contains(&ms) {
            return Err(SensorKeyError {
                key: format!("sensor[{i}].identity_timeout_ms"),
                value: ms.to_string(),
                reason: "must be 1..=10000 (ms)".to_owned(),
            });
        }
        Ok(IdentityCheck {
            expected,
            timeout: std::time::Duration::from_millis(ms),
        })
    }

    /// The sensor's protocol at loop rate `cycle_hz` (`i`: its index, for the error's key).
    /// Errors name the key and the value.
    pub fn protocol(&self, i: usize, cycle_hz: f64) -> Result<ft_sensor::Protocol, SensorKeyError> {
        let err = |k: &str, v: String, r: String| SensorKeyError {
            key: format!("sensor[{i}].{k}"),
            value: v,
            reason: r,
        };
        if let Some(k) = self.foreign_keys().first() {
            return Err(err(
                k,
                "(set)".to_owned(),
                format!(
                    "is not a key of profile = \"{}\" (see docs/configuration.md)",
                    self.profile.name()
                ),
            ));
        }
        self.identity_check(i)?;
        let side = match self.arm {
            Arm::Left => ft_sensor::Side::Left,
            Arm::Right => ft_sensor::Side::Right,
        };
        let node = ft_sensor::NodeId::new(self.node)
            .map_err(|_| err("node", self.node.to_string(), "must be 1..=127".to_owned()))?;
        let from_ft = |e: ft_sensor::Error| {
            let (k, v) = match &e {
                ft_sensor::Error::InvalidConfig { key, value, .. } => {
                    ((*key).to_owned(), control::error::short_number(*value))
                }
                ft_sensor::Error::ScaleNotPositive { key, value } => (
                    if key.ends_with("metre") {
                        "counts_per_torque".to_owned()
                    } else {
                        "counts_per_force".to_owned()
                    },
                    control::error::short_number(*value),
                ),
                _ => ("profile".to_owned(), self.profile.name().to_owned()),
            };
            err(&k, v, e.to_string())
        };
        Ok(match self.profile {
            SensorProfile::Canopen => ft_sensor::Protocol::Canopen(
                ft_sensor::CanopenProtocol::new(ft_sensor::SensorId::new(side, node)),
            ),
            SensorProfile::Ati => {
                let required = |k: &str, v: Option<f64>| {
                    v.ok_or_else(|| {
                        err(
                            k,
                            "(missing)".to_owned(),
                            "is required for profile = \"ati\" (from the sensor's calibration sheet)"
                                .to_owned(),
                        )
                    })
                };
                let base_id = self.base_id.ok_or_else(|| {
                    err(
                        "base_id",
                        "(missing)".to_owned(),
                        "is required for profile = \"ati\" (the DIP-switch base id)".to_owned(),
                    )
                })?;
                let cfg = ft_sensor::ati::AtiConfig {
                    base_id,
                    counts_per_force: required("counts_per_force", self.counts_per_force)?,
                    counts_per_torque: required("counts_per_torque", self.counts_per_torque)?,
                    big_endian: self.big_endian.unwrap_or(false),
                };
                ft_sensor::Protocol::Ati(ft_sensor::ati::AtiProtocol::new(cfg).map_err(from_ft)?)
            }
            SensorProfile::Robotous => {
                let mut cfg = ft_sensor::robotous::RobotousConfig::new(cycle_hz);
                if let Some(v) = self.sample_rate_hz {
                    cfg.rate_hz = v;
                }
                if let Some(v) = self.counts_per_force {
                    cfg.force_divider = v;
                }
                if let Some(v) = self.counts_per_torque {
                    cfg.torque_divider = v;
                }
                if let Some(v) = self.command_id {
                    cfg.command_id = v;
                }
                if let Some(v) = self.reply_ids {
                    cfg.reply_ids = v;
                }
                ft_sensor::Protocol::Robotous(
                    ft_sensor::robotous::RobotousProtocol::new(cfg).map_err(from_ft)?,
                )
            }
        })
    }

    /// Cycles without a new sample after which the sensor is stale (a fault): CANopen
    /// `ft_stale_cycles`; a plain-CAN profile `max_sample_age_ms` in cycles, by default
    /// `ft_stale_cycles` sample periods. At least one sample period, at least 1.
    pub fn stale_cycles(
        &self,
        protocol: &ft_sensor::Protocol,
        cycle_hz: f64,
        ft_stale_cycles: u32,
    ) -> u32 {
        use ft_sensor::SensorProtocol;
        let period = protocol.sample_period_cycles().max(1);
        match (self.profile, self.max_sample_age_ms) {
            (SensorProfile::Canopen, _) => ft_stale_cycles.max(1),
            (_, Some(ms)) => {
                let cycles = (ms * 1e-3 * cycle_hz).ceil();
                if cycles.is_finite() && cycles >= 1.0 {
                    (cycles.min(f64::from(u32::MAX)) as u32).max(period)
                } else {
                    period
                }
            }
            (_, None) => ft_stale_cycles.max(1).saturating_mul(period),
        }
    }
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
                device: None,
            }
        })
        .collect()
}

/// The two F/T sensors: left on can3 node 40, right on can7 node 41, both of the CANopen profile.
pub fn default_sensors() -> Vec<SensorConfig> {
    vec![
        SensorConfig::canopen("left_ft", Arm::Left, "can3", 40),
        SensorConfig::canopen("right_ft", Arm::Right, "can7", 41),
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
        for (i, s) in c.sensor.iter().enumerate().filter(|(_, s)| s.bus == b.name) {
            let node = NodeId::new(s.node)?;
            // The profile's worst-case cycle (an invalid entry is reported by `validate`).
            let frames = match s.protocol(i, c.cycle_rate_hz) {
                Ok(p) => ft_sensor::SensorProtocol::bus_load(&p),
                Err(_) => TopologyNode::ft_sensor(&s.name, node).frames,
            };
            nodes.push(TopologyNode {
                name: s.name.clone(),
                node,
                frames,
            });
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
    validate_sensor_protocols(c, is);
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

/// The CAN ids a CANopen node `n` uses in the predefined connection set (EMCY, PDOs, SDO,
/// heartbeat), and the bus-wide NMT (0x000) and SYNC (0x080).
fn canopen_ids(n: u8) -> impl Iterator<Item = u16> {
    let n = u16::from(n);
    [
        0x080, 0x180, 0x200, 0x280, 0x300, 0x380, 0x400, 0x480, 0x500, 0x580, 0x600, 0x700,
    ]
    .into_iter()
    .map(move |base| base + n)
}

/// Each sensor's profile keys make a protocol, and a plain-CAN sensor's ids collide with no
/// CANopen id and no other plain sensor's on its bus.
fn validate_sensor_protocols(c: &Config, is: &mut Issues) {
    use ft_sensor::SensorProtocol;
    // (bus, id) → who uses it.
    let mut ids: BTreeMap<(&str, u16), String> = BTreeMap::new();
    for (bus, who) in c
        .joint
        .iter()
        .map(|j| (j.bus.as_str(), j.node, j.name.clone()))
        .chain(
            c.sensor
                .iter()
                .filter(|s| s.profile == SensorProfile::Canopen)
                .map(|s| (s.bus.as_str(), s.node, s.name.clone())),
        )
        .flat_map(|(bus, node, name)| {
            let fixed = [(0x000u16, "NMT".to_owned()), (0x080, "SYNC".to_owned())];
            canopen_ids(node)
                .map(move |id| (id, format!("{name} (CANopen node {node})")))
                .chain(fixed)
                .map(move |(id, who)| ((bus, id), who))
        })
    {
        ids.entry(bus).or_insert(who);
    }
    for (i, s) in c.sensor.iter().enumerate() {
        let p = match s.protocol(i, c.cycle_rate_hz) {
            Ok(p) => p,
            Err(e) => {
                is.push(e.key, e.value, e.reason);
                continue;
            }
        };
        if s.profile == SensorProfile::Canopen {
            continue;
        }
        if let Some(ms) = s.max_sample_age_ms {
            is.range(
                format!("sensor[{i}].max_sample_age_ms"),
                ms,
                0.0,
                60_000.0,
                "ms",
            );
        }
        let rx = p.rx_ids();
        for id in rx.iter().chain(p.tx_ids()) {
            if let Some(first) = ids.insert((s.bus.as_str(), *id), s.name.clone()) {
                is.push(
                    format!("sensor[{i}].profile"),
                    format!("{:?} (CAN id {id:#05x})", s.profile.name()),
                    format!(
                        "CAN id {id:#05x} on bus {:?} is already used by {first}",
                        s.bus
                    ),
                );
            }
        }
    }
}

/// The master's node id (`faults.master_node_id`) is no joint's or sensor's node on any bus,
/// and its heartbeat id 0x700 + id is no plain-CAN sensor's CAN id.
pub(super) fn validate_master_node(c: &Config, is: &mut Issues) {
    use ft_sensor::SensorProtocol;
    let m = c.faults.master_node_id;
    let nodes = c
        .joint
        .iter()
        .map(|j| (j.name.as_str(), j.bus.as_str(), j.node))
        .chain(
            c.sensor
                .iter()
                .filter(|s| s.profile == SensorProfile::Canopen)
                .map(|s| (s.name.as_str(), s.bus.as_str(), s.node)),
        );
    for (name, bus, node) in nodes {
        if node == m {
            is.push(
                "faults.master_node_id",
                m,
                format!(
                    "node {m} on bus {bus:?} is {name}: the master's heartbeat would use its heartbeat id 0x{:03X}",
                    0x700 + u16::from(m)
                ),
            );
        }
    }
    let hb = 0x700 + u16::from(m);
    for (i, s) in c.sensor.iter().enumerate() {
        if s.profile == SensorProfile::Canopen {
            continue;
        }
        let Ok(p) = s.protocol(i, c.cycle_rate_hz) else {
            continue;
        };
        if p.rx_ids()
            .iter()
            .chain(p.tx_ids().iter())
            .any(|&id| id == hb)
        {
            is.push(
                "faults.master_node_id",
                m,
                format!(
                    "the master's heartbeat id 0x{hb:03X} on bus {:?} is a CAN id of {} ({})",
                    s.bus,
                    s.name,
                    s.profile.name()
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
