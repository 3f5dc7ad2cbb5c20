//! Count ↔ SI conversion: counts-per-unit scales and the 6×6 calibration matrix.
//!
//! Raw counts r (bus order) → calibrated counts c = C r → bus-order SI value c_i / s_i with
//! s = counts-per-N for Fx, Fy, Fz and counts-per-N·m for Mx, My, Mz → reordered to `[m; f]`.
//! The device side inverts the chain: r = round(C⁻¹ D w) clamped to ±32767.

use crate::error::{Error, Result};
use crate::ids::Channel;
use crate::profile::{COUNT_RAIL, RawCounts};
use nalgebra::{Matrix6, Vector6};

/// Default counts per newton: 50 (a ±655 N force range at 0.02 N resolution, the scale of a
/// Robotous-class wrist sensor, REFERENCE.md §4).
pub const DEFAULT_COUNTS_PER_NEWTON: f64 = 50.0;
/// Default counts per newton-metre: 2000 (±16.4 N·m range at 0.5 mN·m resolution).
pub const DEFAULT_COUNTS_PER_NEWTON_METRE: f64 = 2000.0;

/// A validated sensor calibration (scales and matrix), with the inverse the device side needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    counts_per_newton: f64,
    counts_per_newton_metre: f64,
    matrix: Matrix6<f64>,
    inverse: Matrix6<f64>,
    /// Per bus channel: counts → SI divisor.
    divisor: Vector6<f64>,
}

impl Calibration {
    /// A calibration from scales and the dimensionless matrix C (raw counts → calibrated counts,
    /// rows and columns in bus order). Rejects non-positive or non-finite scales, non-finite entries
    /// and a matrix without a finite inverse.
    pub fn new(
        counts_per_newton: f64,
        counts_per_newton_metre: f64,
        matrix: Matrix6<f64>,
    ) -> Result<Self> {
        for (key, value) in [
            ("counts_per_newton", counts_per_newton),
            ("counts_per_newton_metre", counts_per_newton_metre),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(Error::ScaleNotPositive { key, value });
            }
        }
        for row in 0..6 {
            for col in 0..6 {
                let value = matrix[(row, col)];
                if !value.is_finite() {
                    return Err(Error::CalibrationEntryNotFinite { row, col, value });
                }
            }
        }
        let inverse = matrix.try_inverse().ok_or(Error::CalibrationSingular)?;
        if inverse.iter().any(|x| !x.is_finite()) {
            return Err(Error::CalibrationSingular);
        }
        let (f, m) = (counts_per_newton, counts_per_newton_metre);
        Ok(Calibration {
            counts_per_newton,
            counts_per_newton_metre,
            matrix,
            inverse,
            divisor: Vector6::new(f, f, f, m, m, m),
        })
    }

    /// A calibration with C = I (an ideal, decoupled sensor).
    pub fn ideal(counts_per_newton: f64, counts_per_newton_metre: f64) -> Result<Self> {
        Self::new(
            counts_per_newton,
            counts_per_newton_metre,
            Matrix6::identity(),
        )
    }

    /// The profile's factory default: 50 counts/N, 2000 counts/N·m, C = I.
    pub fn factory_default() -> Self {
        let (f, m) = (DEFAULT_COUNTS_PER_NEWTON, DEFAULT_COUNTS_PER_NEWTON_METRE);
        Calibration {
            counts_per_newton: f,
            counts_per_newton_metre: m,
            matrix: Matrix6::identity(),
            inverse: Matrix6::identity(),
            divisor: Vector6::new(f, f, f, m, m, m),
        }
    }

    /// From the REAL32 values of 0x2000, 0x2001 and 0x2002:01..36 (row-major) as the device stores them.
    pub fn from_device(
        counts_per_newton: f32,
        counts_per_newton_metre: f32,
        entries: &[f32; 36],
    ) -> Result<Self> {
        let matrix = Matrix6::from_fn(|r, c| f64::from(entries[6 * r + c]));
        Self::new(
            f64::from(counts_per_newton),
            f64::from(counts_per_newton_metre),
            matrix,
        )
    }

    /// The REAL32 object values (0x2000, 0x2001, 0x2002:01..36 row-major) the device serves.
    /// Exact for calibrations built by [`Calibration::from_device`]; otherwise rounded to f32.
    pub fn to_device(&self) -> (f32, f32, [f32; 36]) {
        let mut e = [0f32; 36];
        for r in 0..6 {
            for c in 0..6 {
                e[6 * r + c] = self.matrix[(r, c)] as f32;
            }
        }
        (
            self.counts_per_newton as f32,
            self.counts_per_newton_metre as f32,
            e,
        )
    }

    /// Counts per newton (0x2000).
    pub fn counts_per_newton(&self) -> f64 {
        self.counts_per_newton
    }

    /// Counts per newton-metre (0x2001).
    pub fn counts_per_newton_metre(&self) -> f64 {
        self.counts_per_newton_metre
    }

    /// The calibration matrix C (bus order).
    pub fn matrix(&self) -> &Matrix6<f64> {
        &self.matrix
    }

    /// Counts-per-unit of one channel.
    pub fn scale(&self, channel: Channel) -> f64 {
        self.divisor[channel.index()]
    }

    /// Master side: raw counts → SI wrench `[m; f]` (N·m, N) in the sensor frame. Allocation-free.
    /// The result is not checked here; the driver reports non-finite channels.
    pub fn counts_to_si(&self, counts: &RawCounts) -> Vector6<f64> {
        let raw = Vector6::from_fn(|i, _| f64::from(counts.0[i]));
        let cal = self.matrix * raw;
        let bus = cal.component_div(&self.divisor);
        bus_to_si(&bus)
    }

    /// Device side: SI wrench `[m; f]` in the sensor frame → raw counts, rounded to nearest and
    /// clamped to ±32767. Returns the counts and the saturation bits (bit i = bus channel i clamped).
    /// A non-finite input channel is an error naming the channel.
    pub fn si_to_counts(&self, wrench: &Vector6<f64>) -> Result<(RawCounts, u8)> {
        for ch in Channel::ALL {
            if !wrench[ch.si_index()].is_finite() {
                return Err(Error::NonFiniteWrench { channel: ch });
            }
        }
        let raw = self.si_to_raw_unrounded(wrench);
        let mut out = [0i16; 6];
        let mut saturated = 0u8;
        let rail = f64::from(COUNT_RAIL);
        for i in 0..6 {
            let r = raw[i].round();
            if !(r.is_finite() && r.abs() < rail) {
                saturated |= 1 << i;
            }
            // `as` saturates; the clamp keeps the rails symmetric (−32767, never −32768).
            out[i] = r.clamp(-rail, rail) as i16;
        }
        Ok((RawCounts(out), saturated))
    }

    /// Device side: the exact (unrounded, unclamped) raw counts C⁻¹ D w of an SI wrench `[m; f]`,
    /// bus order. Non-finite input gives non-finite output; [`Calibration::si_to_counts`] checks.
    pub fn si_to_raw_unrounded(&self, wrench: &Vector6<f64>) -> Vector6<f64> {
        self.inverse * si_to_bus(wrench).component_mul(&self.divisor)
    }

    /// Largest conversion error of `channel` caused by rounding the raw counts (½ count each):
    /// ½ Σ_j |C_ij| / s_i, in N or N·m. An encode → decode round trip inside the range stays within it.
    pub fn quantization_bound(&self, channel: Channel) -> f64 {
        let i = channel.index();
        let row_sum: f64 = (0..6).map(|j| self.matrix[(i, j)].abs()).sum();
        0.5 * row_sum / self.divisor[i]
    }
}

impl Default for Calibration {
    fn default() -> Self {
        Self::factory_default()
    }
}

/// Bus order [Fx, Fy, Fz, Mx, My, Mz] → SI order [Mx, My, Mz, Fx, Fy, Fz].
pub fn bus_to_si(bus: &Vector6<f64>) -> Vector6<f64> {
    Vector6::new(bus[3], bus[4], bus[5], bus[0], bus[1], bus[2])
}

/// SI order [Mx, My, Mz, Fx, Fy, Fz] → bus order [Fx, Fy, Fz, Mx, My, Mz].
pub fn si_to_bus(si: &Vector6<f64>) -> Vector6<f64> {
    Vector6::new(si[3], si[4], si[5], si[0], si[1], si[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_newton_along_x_is_fifty_counts_on_fx() {
        let cal = Calibration::factory_default();
        let w = Vector6::new(0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let (c, sat) = cal.si_to_counts(&w).expect("finite");
        assert_eq!(c.0, [50, 0, 0, 0, 0, 0]);
        assert_eq!(sat, 0);
        let back = cal.counts_to_si(&RawCounts([0, 0, 0, 2000, 0, 0]));
        assert_eq!(back, Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0));
    }

    #[test]
    fn out_of_range_wrench_saturates_symmetrically_and_flags_the_channel() {
        let cal = Calibration::factory_default();
        // 700 N on Fz exceeds 32767 / 50 = 655.34 N; −20 N·m on My exceeds 16.4 N·m.
        let w = Vector6::new(0.0, -20.0, 0.0, 0.0, 0.0, 700.0);
        let (c, sat) = cal.si_to_counts(&w).expect("finite");
        assert_eq!(c.get(Channel::Fz), 32767);
        assert_eq!(c.get(Channel::My), -32767);
        assert_eq!(sat, (1 << Channel::Fz.index()) | (1 << Channel::My.index()));
    }

    #[test]
    fn invalid_calibrations_are_rejected_naming_the_value() {
        assert!(matches!(
            Calibration::ideal(0.0, 1.0),
            Err(Error::ScaleNotPositive {
                key: "counts_per_newton",
                ..
            })
        ));
        assert!(matches!(
            Calibration::ideal(1.0, f64::INFINITY),
            Err(Error::ScaleNotPositive {
                key: "counts_per_newton_metre",
                ..
            })
        ));
        let mut m = Matrix6::identity();
        m[(2, 4)] = f64::NAN;
        assert!(matches!(
            Calibration::new(1.0, 1.0, m),
            Err(Error::CalibrationEntryNotFinite { row: 2, col: 4, .. })
        ));
        let mut s = Matrix6::identity();
        s[(5, 5)] = 0.0;
        assert_eq!(
            Calibration::new(1.0, 1.0, s),
            Err(Error::CalibrationSingular)
        );
    }

    #[test]
    fn device_representation_round_trips_exactly() {
        let mut e = [0f32; 36];
        for (k, x) in e.iter_mut().enumerate() {
            *x = if k % 7 == 0 { 1.0 } else { 0.001 * k as f32 };
        }
        let cal = Calibration::from_device(51.5, 1987.25, &e).expect("valid");
        assert_eq!(cal.to_device(), (51.5, 1987.25, e));
    }

    #[test]
    fn non_finite_wrench_is_an_error_naming_the_channel() {
        let cal = Calibration::factory_default();
        let w = Vector6::new(0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0);
        assert_eq!(
            cal.si_to_counts(&w),
            Err(Error::NonFiniteWrench {
                channel: Channel::Mz
            })
        );
    }
}
