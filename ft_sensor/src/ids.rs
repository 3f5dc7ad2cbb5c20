//! Identifiers: which sensor (arm side and CANopen node) and which channel a value or condition belongs to.

use core::fmt;

/// The arm a sensor is mounted on (CONVENTIONS.md: arm 1 / Σ1 is the left arm, arm 2 / Σ2 the right).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    /// Left arm, Σ1, default node 40 on `can3`.
    Left,
    /// Right arm, Σ2, default node 41 on `can7`.
    Right,
}

impl Side {
    /// Lower-case name as used in frame names (`left_ft_sensor`) and config keys.
    pub const fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    /// Default CANopen node id of this side's sensor (CONVENTIONS.md: 40 left, 41 right).
    pub const fn default_node_raw(self) -> u8 {
        match self {
            Side::Left => 40,
            Side::Right => 41,
        }
    }
}

impl fmt::Display for Side {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The CANopen node id type shared with `can_protocol` (validated to 1..=127).
pub use can_protocol::NodeId;

/// Names one physical sensor: the arm it sits on and its node id. Every condition carries one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SensorId {
    /// Arm side.
    pub side: Side,
    /// CANopen node id on that arm's bus.
    pub node: NodeId,
}

impl SensorId {
    /// A sensor id from its parts.
    pub const fn new(side: Side, node: NodeId) -> Self {
        SensorId { side, node }
    }

    /// The default id of a side (CONVENTIONS.md topology: left node 40, right node 41).
    pub fn default_for(side: Side) -> Self {
        let node = match NodeId::new(side.default_node_raw()) {
            Ok(n) => n,
            Err(_) => unreachable!("40 and 41 are CANopen node ids"),
        };
        SensorId { side, node }
    }
}

impl fmt::Display for SensorId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} F/T sensor (node {})", self.side, self.node)
    }
}

/// One of the six measurement channels, in **bus order** (Fx, Fy, Fz, Mx, My, Mz; `index()` 0..=5).
///
/// The SI API uses `[m; f]` order; [`Channel::si_index`] gives a channel's row in that order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    /// Force along the sensor x axis.
    Fx,
    /// Force along the sensor y axis.
    Fy,
    /// Force along the sensor z axis.
    Fz,
    /// Moment about the sensor x axis.
    Mx,
    /// Moment about the sensor y axis.
    My,
    /// Moment about the sensor z axis.
    Mz,
}

impl Channel {
    /// All channels in bus order.
    pub const ALL: [Channel; 6] = [
        Channel::Fx,
        Channel::Fy,
        Channel::Fz,
        Channel::Mx,
        Channel::My,
        Channel::Mz,
    ];

    /// Position in bus order (Fx = 0 … Mz = 5); also the bit number of the channel's saturation flag.
    pub const fn index(self) -> usize {
        match self {
            Channel::Fx => 0,
            Channel::Fy => 1,
            Channel::Fz => 2,
            Channel::Mx => 3,
            Channel::My => 4,
            Channel::Mz => 5,
        }
    }

    /// Row of this channel in an SI wrench `[m; f]` = [Mx, My, Mz, Fx, Fy, Fz].
    pub const fn si_index(self) -> usize {
        (self.index() + 3) % 6
    }

    /// `true` for the three force channels.
    pub const fn is_force(self) -> bool {
        self.index() < 3
    }

    /// The channel at bus position `i`, `None` for `i > 5`.
    pub const fn from_index(i: usize) -> Option<Channel> {
        if i < 6 { Some(Self::ALL[i]) } else { None }
    }

    /// Short name ("Fx" … "Mz").
    pub const fn name(self) -> &'static str {
        match self {
            Channel::Fx => "Fx",
            Channel::Fy => "Fy",
            Channel::Fz => "Fz",
            Channel::Mx => "Mx",
            Channel::My => "My",
            Channel::Mz => "Mz",
        }
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Which of the sensor's two cyclic TPDOs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Tpdo {
    /// TPDO1 (COB-ID 0x180 + node): Fx, Fy, Fz, sample counter, state/saturation byte.
    First,
    /// TPDO2 (COB-ID 0x280 + node): Mx, My, Mz, sample counter, fault byte.
    Second,
}

impl Tpdo {
    /// 1 or 2, as in "TPDO1".
    pub const fn number(self) -> u8 {
        match self {
            Tpdo::First => 1,
            Tpdo::Second => 2,
        }
    }
}

impl fmt::Display for Tpdo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "TPDO{}", self.number())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_sensor_nodes_follow_the_conventions_topology() {
        assert_eq!(SensorId::default_for(Side::Left).node.raw(), 40);
        assert_eq!(SensorId::default_for(Side::Right).node.raw(), 41);
    }

    #[test]
    fn si_index_puts_moments_first() {
        assert_eq!(Channel::Mx.si_index(), 0);
        assert_eq!(Channel::Mz.si_index(), 2);
        assert_eq!(Channel::Fx.si_index(), 3);
        assert_eq!(Channel::Fz.si_index(), 5);
        for (i, c) in Channel::ALL.iter().enumerate() {
            assert_eq!(Channel::from_index(i), Some(*c));
        }
        assert_eq!(Channel::from_index(6), None);
    }
}
