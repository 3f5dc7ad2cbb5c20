//! Per-joint unit conversion between drive units (counts, per mille of rated current) and SI.

use crate::{Error, Result};
use std::f64::consts::TAU;

/// How a joint's drive units map to SI.
///
/// - Position: the encoder sits on the motor, `counts_per_rev` per motor revolution;
///   q = direction · 2π · counts / (counts_per_rev · gear_ratio) + offset_rad.
/// - Current: 0x6078 is per mille of the rated current 0x6075 (mA); I = c/1000 · rated_mA/1000 A.
/// - Joint torque: τ = direction · I · torque_constant · gear_ratio · efficiency.
#[derive(Debug, Clone, PartialEq)]
pub struct JointUnits {
    /// Encoder counts per motor revolution (> 0).
    pub counts_per_rev: u32,
    /// Gear ratio motor:joint (> 0, finite).
    pub gear_ratio: f64,
    /// +1 or −1: sign between drive counts and the joint's positive direction.
    pub direction: i8,
    /// Joint angle at 0 counts, rad (finite).
    pub offset_rad: f64,
    /// Rated current 0x6075 in mA (> 0).
    pub rated_current_ma: u32,
    /// Motor torque constant, N·m/A (> 0, finite).
    pub torque_constant: f64,
    /// Gear efficiency, (0, 1].
    pub efficiency: f64,
}

impl Default for JointUnits {
    /// A 17-bit encoder (131072 counts/rev), 100:1 gear, direction +1, no offset, 5 A rated,
    /// 0.1 N·m/A, 80 % efficiency.
    fn default() -> Self {
        Self {
            counts_per_rev: 131_072,
            gear_ratio: 100.0,
            direction: 1,
            offset_rad: 0.0,
            rated_current_ma: 5000,
            torque_constant: 0.1,
            efficiency: 0.8,
        }
    }
}

impl JointUnits {
    /// Checks every field; the error names the joint and the key.
    pub fn validate(&self, joint: &str) -> Result<()> {
        let bad = |key: &str, value: String, reason: &'static str| Error::InvalidConfig {
            key: format!("joint {joint} {key}"),
            value,
            reason,
        };
        if self.counts_per_rev == 0 {
            return Err(bad("counts_per_rev", "0".into(), "must be positive"));
        }
        if !(self.gear_ratio.is_finite() && self.gear_ratio > 0.0) {
            return Err(bad(
                "gear_ratio",
                self.gear_ratio.to_string(),
                "must be positive and finite",
            ));
        }
        if self.direction != 1 && self.direction != -1 {
            return Err(bad(
                "direction",
                self.direction.to_string(),
                "must be +1 or -1",
            ));
        }
        if !self.offset_rad.is_finite() {
            return Err(bad(
                "offset_rad",
                self.offset_rad.to_string(),
                "must be finite",
            ));
        }
        if self.rated_current_ma == 0 {
            return Err(bad("rated_current_ma", "0".into(), "must be positive"));
        }
        if !(self.torque_constant.is_finite() && self.torque_constant > 0.0) {
            return Err(bad(
                "torque_constant",
                self.torque_constant.to_string(),
                "must be positive and finite",
            ));
        }
        if !(self.efficiency.is_finite() && self.efficiency > 0.0 && self.efficiency <= 1.0) {
            return Err(bad(
                "efficiency",
                self.efficiency.to_string(),
                "must be in (0, 1]",
            ));
        }
        Ok(())
    }

    fn counts_per_rad(&self) -> f64 {
        f64::from(self.counts_per_rev) * self.gear_ratio / TAU
    }

    /// Joint angle (rad) of a position in counts.
    pub fn counts_to_rad(&self, counts: i32) -> f64 {
        f64::from(self.direction) * f64::from(counts) / self.counts_per_rad() + self.offset_rad
    }

    /// Counts for a joint angle (rounded to nearest); an error naming `joint` if the angle is
    /// not finite or outside the i32 count range.
    pub fn rad_to_counts(&self, joint: &str, q: f64) -> Result<i32> {
        let c = f64::from(self.direction) * (q - self.offset_rad) * self.counts_per_rad();
        let r = c.round();
        if !r.is_finite() || r < f64::from(i32::MIN) || r > f64::from(i32::MAX) {
            return Err(Error::PositionOutOfRange {
                joint: joint.to_owned(),
                position_rad: q,
            });
        }
        Ok(r as i32)
    }

    /// Motor current (A) of a 0x6078 value (per mille of rated current).
    pub fn current_to_amps(&self, per_mille: i16) -> f64 {
        f64::from(per_mille) * f64::from(self.rated_current_ma) * 1e-6
    }

    /// 0x6078 per-mille value of a motor current (A), rounded and saturated to i16.
    pub fn amps_to_current(&self, amps: f64) -> i16 {
        let pm = amps * 1e6 / f64::from(self.rated_current_ma);
        if pm.is_nan() {
            return 0;
        }
        pm.round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }

    /// Joint torque (N·m) produced by a motor current (A): direction · I · k_t · gear · η.
    pub fn amps_to_torque(&self, amps: f64) -> f64 {
        f64::from(self.direction) * amps * self.torque_constant * self.gear_ratio * self.efficiency
    }

    /// Motor current (A) needed for a joint torque (N·m) (inverse of [`amps_to_torque`](Self::amps_to_torque)).
    pub fn torque_to_amps(&self, torque: f64) -> f64 {
        f64::from(self.direction) * torque
            / (self.torque_constant * self.gear_ratio * self.efficiency)
    }

    /// Joint torque (N·m) of a 0x6078 value.
    pub fn current_to_torque(&self, per_mille: i16) -> f64 {
        self.amps_to_torque(self.current_to_amps(per_mille))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_joint_revolution_is_counts_per_rev_times_gear_ratio_counts() {
        let u = JointUnits {
            counts_per_rev: 4096,
            gear_ratio: 50.0,
            ..JointUnits::default()
        };
        assert_eq!(u.rad_to_counts("j", TAU).unwrap(), 4096 * 50);
        assert!((u.counts_to_rad(4096 * 50) - TAU).abs() < 1e-12);
    }

    #[test]
    fn direction_and_offset_invert_exactly() {
        let u = JointUnits {
            direction: -1,
            offset_rad: 0.3,
            ..JointUnits::default()
        };
        let q = 1.234;
        let c = u.rad_to_counts("j", q).unwrap();
        assert!(c < 0);
        assert!((u.counts_to_rad(c) - q).abs() < TAU / (131_072.0 * 100.0));
        assert_eq!(u.rad_to_counts("j", 0.3).unwrap(), 0);
    }

    #[test]
    fn rated_current_per_mille_converts_to_amps_and_joint_torque() {
        let u = JointUnits::default(); // 5 A rated, 0.1 N·m/A, 100:1, 80 %
        assert!((u.current_to_amps(1000) - 5.0).abs() < 1e-12);
        assert!((u.current_to_amps(-200) + 1.0).abs() < 1e-12);
        // 1 A → 0.1 · 100 · 0.8 = 8 N·m.
        assert!((u.current_to_torque(200) - 8.0).abs() < 1e-12);
        assert_eq!(u.amps_to_current(u.torque_to_amps(8.0)), 200);
        assert_eq!(u.amps_to_current(1e9), i16::MAX);
        assert_eq!(u.amps_to_current(f64::NAN), 0);
    }

    #[test]
    fn out_of_range_and_nan_positions_are_errors_naming_the_joint() {
        let u = JointUnits::default();
        for q in [f64::NAN, f64::INFINITY, 1e6] {
            match u.rad_to_counts("left_j3", q) {
                Err(Error::PositionOutOfRange { joint, .. }) => assert_eq!(joint, "left_j3"),
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn invalid_units_name_the_joint_and_key() {
        let u = JointUnits {
            efficiency: 1.5,
            ..JointUnits::default()
        };
        match u.validate("right_j7") {
            Err(Error::InvalidConfig { key, .. }) => assert_eq!(key, "joint right_j7 efficiency"),
            other => panic!("{other:?}"),
        }
        assert!(JointUnits::default().validate("x").is_ok());
    }
}
