//! Tool gravity compensation and the change of frame from the sensor to the pad's contact frame.
//!
//! # Sign chain (CONVENTIONS.md)
//!
//! The sensor reads W_s = [m_s; f_s], the wrench the tool side exerts on the sensor, in the sensor
//! frame, moments about the sensor origin. Quasi-statically the pad is in equilibrium under three
//! wrenches: its weight, the object's push W_o (on the pad) and the sensor's hold, which is −W_s
//! (Newton's third law). So W_s = W_g + W_o: the reading is the pad's weight plus the object's push,
//! both moved to the sensor origin. Gravity compensation removes W_g (this module), the bias
//! removes the sensor's own offset, leaving W_o. The pad pushes the object with −W_o, so the
//! wrench the pad applies to the object, W_i (eq. (2), (9) and (12) of the paper use W_c = [W_1; W_2]),
//! in the pad frame about the pad origin is W_i = −(W_o moved to the pad frame).

use crate::error::{Error, Result};
use nalgebra::{Isometry3, Matrix3, Matrix6, Rotation3, Vector3, Vector6};

/// Standard gravity in the base frame `torso` (CONVENTIONS.md): (0, 0, −9.81) m/s².
pub const GRAVITY_BASE: Vector3<f64> = Vector3::new(0.0, 0.0, -9.81);

/// Mass and centre of mass of everything rigidly attached on the tool side of the sensor (the pad),
/// as `control::model`'s `tool_inertial` returns them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolLoad {
    /// Mass, kg (≥ 0).
    pub mass: f64,
    /// Centre of mass in the sensor frame, m.
    pub com: Vector3<f64>,
}

impl ToolLoad {
    /// No tool: nothing to compensate.
    pub const NONE: ToolLoad = ToolLoad {
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
    };

    /// A validated tool load (as `control::model`'s `tool_inertial` returns mass and COM).
    pub fn new(mass: f64, com: Vector3<f64>) -> Result<Self> {
        let t = ToolLoad { mass, com };
        t.validate()?;
        Ok(t)
    }

    /// Checks mass ≥ 0 and every value finite; errors name the key.
    pub fn validate(&self) -> Result<()> {
        if !(self.mass.is_finite() && self.mass >= 0.0) {
            return Err(Error::InvalidConfig {
                key: "tool.mass",
                value: self.mass,
                reason: "must be finite and >= 0 kg",
            });
        }
        for (key, value) in [
            ("tool.com.x", self.com.x),
            ("tool.com.y", self.com.y),
            ("tool.com.z", self.com.z),
        ] {
            if !value.is_finite() {
                return Err(Error::InvalidConfig {
                    key,
                    value,
                    reason: "must be finite (m)",
                });
            }
        }
        Ok(())
    }

    /// The wrench the tool's weight exerts on the sensor, `[m; f]` in the sensor frame about the
    /// sensor origin, for the sensor orientation `base_r_sensor` (maps sensor-frame vectors to the
    /// base frame) and gravity `g_base` in the base frame: f = m Rᵀ g, m = c × f.
    pub fn gravity_wrench(
        &self,
        base_r_sensor: &Rotation3<f64>,
        g_base: &Vector3<f64>,
    ) -> Vector6<f64> {
        let f = base_r_sensor.inverse_transform_vector(g_base) * self.mass;
        let m = self.com.cross(&f);
        Vector6::new(m.x, m.y, m.z, f.x, f.y, f.z)
    }
}

/// Skew-symmetric matrix `[p]×` with `[p]× v = p × v`.
pub fn skew(p: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -p.z, p.y, p.z, 0.0, -p.x, -p.y, p.x, 0.0)
}

/// The 6×6 map from the object's wrench on the pad (sensor frame, about the sensor origin) to
/// W_i, the wrench the pad applies to the object (pad frame, about the pad origin).
///
/// `sensor_to_pad` is the pose of the pad frame in the sensor frame (p_sensor = T · p_pad), exactly
/// the `<origin>` of the URDF's fixed joint `*_pad_mount`. With T = (R, p):
/// moment about the pad origin m' = m − p × f, in pad coordinates Rᵀ m', Rᵀ f; then the minus sign:
///
/// ```text
/// W_i = −[ Rᵀ   −Rᵀ[p]× ] [m_o]
///        [ 0      Rᵀ    ] [f_o]
/// ```
pub fn object_on_pad_to_wi(sensor_to_pad: &Isometry3<f64>) -> Matrix6<f64> {
    let rt = sensor_to_pad
        .rotation
        .to_rotation_matrix()
        .into_inner()
        .transpose();
    let p = sensor_to_pad.translation.vector;
    let mut x = Matrix6::zeros();
    x.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-rt));
    x.fixed_view_mut::<3, 3>(0, 3).copy_from(&(rt * skew(&p)));
    x.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-rt));
    x
}

/// Checks that an isometry is finite (config validation); names the key.
pub fn validate_isometry(key: &'static str, iso: &Isometry3<f64>) -> Result<()> {
    let q = iso.rotation.coords;
    let t = iso.translation.vector;
    for value in q.iter().chain(t.iter()) {
        if !value.is_finite() {
            return Err(Error::InvalidConfig {
                key,
                value: *value,
                reason: "must be finite",
            });
        }
    }
    Ok(())
}

/// Progress of a driver-side tare.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TareState {
    /// No tare requested since start-up (the bias is whatever was set, initially zero).
    #[default]
    Idle,
    /// Averaging: `collected` of `target` usable samples so far.
    Collecting {
        /// Usable samples averaged so far.
        collected: u32,
        /// Samples requested.
        target: u32,
    },
    /// The last tare finished with `samples` samples; the bias is their average.
    Done {
        /// Samples averaged.
        samples: u32,
    },
}

/// Where the current bias came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BiasSource {
    /// Zero or set explicitly with [`Compensator::set_bias`].
    #[default]
    Manual,
    /// A driver-side tare ([`Compensator::start_tare`]).
    DriverTare,
    /// Derived from a device tare (0x2020 = 1): minus the tool weight at the tare orientations.
    DeviceTare,
}

/// Result of compensating one SI reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compensated {
    /// W_o = W_s − b − W_g(R): the object's wrench on the pad, sensor frame, about the sensor origin.
    pub contact_in_sensor: Vector6<f64>,
    /// W_i = X W_o: the wrench the pad applies to the object, pad frame, about the pad origin.
    pub wrench: Vector6<f64>,
    /// This sample completed a tare (the bias changed just now).
    pub retared: bool,
}

/// The SI part of the chain: bias (with the tare state machine), tool gravity and the change of
/// frame to the pad. Allocation-free; [`crate::FtDriver`] runs one per sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Compensator {
    tool: ToolLoad,
    gravity: Vector3<f64>,
    to_pad: Matrix6<f64>,
    bias: Vector6<f64>,
    bias_source: BiasSource,
    tare: TareState,
    tare_sum: Vector6<f64>,
    device_tare_sum: Vector6<f64>,
    device_tare_count: u32,
}

impl Compensator {
    /// A compensator for `tool` (pad mass and COM in the sensor frame), gravity `gravity` in the base
    /// frame and the pad pose `sensor_to_pad` in the sensor frame. Zero bias.
    pub fn new(
        tool: ToolLoad,
        gravity: Vector3<f64>,
        sensor_to_pad: &Isometry3<f64>,
    ) -> Result<Self> {
        tool.validate()?;
        validate_isometry("sensor_to_pad", sensor_to_pad)?;
        for (key, value) in [
            ("gravity.x", gravity.x),
            ("gravity.y", gravity.y),
            ("gravity.z", gravity.z),
        ] {
            if !value.is_finite() {
                return Err(Error::InvalidConfig {
                    key,
                    value,
                    reason: "must be finite (m/s^2)",
                });
            }
        }
        Ok(Compensator {
            tool,
            gravity,
            to_pad: object_on_pad_to_wi(sensor_to_pad),
            bias: Vector6::zeros(),
            bias_source: BiasSource::Manual,
            tare: TareState::Idle,
            tare_sum: Vector6::zeros(),
            device_tare_sum: Vector6::zeros(),
            device_tare_count: 0,
        })
    }

    /// W_g(R): the tool weight's wrench on the sensor at orientation `base_r_sensor`.
    pub fn tool_gravity(&self, base_r_sensor: &Rotation3<f64>) -> Vector6<f64> {
        self.tool.gravity_wrench(base_r_sensor, &self.gravity)
    }

    /// Compensates one usable reading W_s (SI, sensor frame, `[m; f]`) taken at orientation
    /// `base_r_sensor`, and advances a running tare with it. During a tare each sample
    /// contributes W_s − W_g(R) at its own orientation, so the bias becomes the sensor's true
    /// offset and the tool weight is never counted twice, whatever orientation the tare ran at.
    pub fn process(&mut self, raw: &Vector6<f64>, base_r_sensor: &Rotation3<f64>) -> Compensated {
        let gravity = self.tool_gravity(base_r_sensor);
        let mut retared = false;
        if let TareState::Collecting { collected, target } = self.tare {
            self.tare_sum += raw - gravity;
            let collected = collected + 1;
            if collected >= target {
                self.bias = self.tare_sum / f64::from(collected);
                self.bias_source = BiasSource::DriverTare;
                self.tare = TareState::Done { samples: collected };
                retared = true;
            } else {
                self.tare = TareState::Collecting { collected, target };
            }
        }
        let contact_in_sensor = raw - self.bias - gravity;
        Compensated {
            contact_in_sensor,
            wrench: self.to_pad * contact_in_sensor,
            retared,
        }
    }

    /// W_i for an object wrench on the pad given in the sensor frame about the sensor origin.
    pub fn to_pad(&self, contact_in_sensor: &Vector6<f64>) -> Vector6<f64> {
        self.to_pad * contact_in_sensor
    }

    /// Starts a tare over the next `samples` usable samples (arms at rest). Errors for 0 samples or
    /// while a tare runs; they name the sensor given.
    pub fn start_tare(&mut self, sensor: crate::SensorId, samples: u32) -> Result<()> {
        if samples == 0 {
            return Err(Error::TareSampleCount { sensor, samples });
        }
        if matches!(self.tare, TareState::Collecting { .. }) {
            return Err(Error::TareInProgress { sensor });
        }
        self.tare_sum = Vector6::zeros();
        self.tare = TareState::Collecting {
            collected: 0,
            target: samples,
        };
        Ok(())
    }

    /// Abandons a running tare; the previous bias stays.
    pub fn cancel_tare(&mut self) {
        if matches!(self.tare, TareState::Collecting { .. }) {
            self.tare = TareState::Idle;
        }
    }

    /// Tare progress.
    pub fn tare_state(&self) -> TareState {
        self.tare
    }

    /// The bias b (sensor frame, `[m; f]`, SI).
    pub fn bias(&self) -> &Vector6<f64> {
        &self.bias
    }

    /// Where the bias came from.
    pub fn bias_source(&self) -> BiasSource {
        self.bias_source
    }

    /// Sets the bias explicitly. A non-finite component is rejected (key `bias`), the bias unchanged.
    pub fn set_bias(&mut self, bias: Vector6<f64>) -> Result<()> {
        if let Some(value) = bias.iter().copied().find(|x| !x.is_finite()) {
            return Err(Error::InvalidConfig {
                key: "bias",
                value,
                reason: "must be finite",
            });
        }
        self.bias = bias;
        self.bias_source = BiasSource::Manual;
        Ok(())
    }

    /// A device tare is averaging; `base_r_sensor` is the orientation of one of its samples.
    pub fn device_tare_sample(&mut self, first: bool, base_r_sensor: &Rotation3<f64>) {
        if first {
            self.device_tare_sum = Vector6::zeros();
            self.device_tare_count = 0;
        }
        self.device_tare_sum += self.tool_gravity(base_r_sensor);
        self.device_tare_count += 1;
    }

    /// The device finished its tare: its counts now lack the offset *and* the tool weight at the
    /// tare orientations, W_s' = W_g(R) − W_g(R_tare) + W_o. Since W_g(R) is subtracted every
    /// cycle, the bias becomes b = −mean W_g(R_tare). Returns `false` (bias unchanged) if no
    /// device-tare sample was seen.
    pub fn device_tare_finished(&mut self) -> bool {
        if self.device_tare_count == 0 {
            return false;
        }
        self.bias = -self.device_tare_sum / f64::from(self.device_tare_count);
        self.bias_source = BiasSource::DeviceTare;
        self.device_tare_count = 0;
        true
    }

    /// The device cleared its bias: a bias derived from a device tare no longer applies and is reset
    /// to zero (a new tare is needed). Other biases stay.
    pub fn device_bias_cleared(&mut self) {
        if self.bias_source == BiasSource::DeviceTare {
            self.bias = Vector6::zeros();
            self.bias_source = BiasSource::Manual;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn upright_sensor_feels_the_pad_weight_along_minus_z() {
        let tool = ToolLoad {
            mass: 0.15,
            com: Vector3::new(0.0, 0.0, -0.01),
        };
        let w = tool.gravity_wrench(&Rotation3::identity(), &GRAVITY_BASE);
        assert!((w[5] + 0.15 * 9.81).abs() < 1e-12);
        // COM on the z axis: the weight has no lever arm.
        assert!(w.fixed_rows::<3>(0).norm() < 1e-15);
    }

    #[test]
    fn horizontal_sensor_feels_the_weight_moment_of_an_offset_com() {
        // Sensor rotated +90° about base y: R maps sensor x to base −z, so gravity (−z_base)
        // lies along sensor +x.
        let r = Rotation3::from_axis_angle(&Vector3::y_axis(), core::f64::consts::FRAC_PI_2);
        let tool = ToolLoad {
            mass: 1.0,
            com: Vector3::new(0.0, 0.0, -0.1),
        };
        let w = tool.gravity_wrench(&r, &Vector3::new(0.0, 0.0, -10.0));
        // Gravity in the sensor frame: Rᵀ(0,0,−10) = (10, 0, 0).
        assert!((w.fixed_rows::<3>(3) - Vector3::new(10.0, 0.0, 0.0)).norm() < 1e-12);
        // m = c × f = (0,0,−0.1) × (10,0,0) = (0, −1, 0).
        assert!((w.fixed_rows::<3>(0) - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn pad_map_of_a_pure_translation_adds_the_lever_arm_and_negates() {
        let iso = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, -0.02),
            UnitQuaternion::identity(),
        );
        let x = object_on_pad_to_wi(&iso);
        // Object pushes on the pad origin with f = (1, 0, 0): about the sensor origin that is
        // m = p × f = (0,0,−0.02) × (1,0,0) = (0, −0.02, 0).
        let w_o = Vector6::new(0.0, -0.02, 0.0, 1.0, 0.0, 0.0);
        let wi = x * w_o;
        assert!((wi - Vector6::new(0.0, 0.0, 0.0, -1.0, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn negative_mass_is_rejected_by_key() {
        let t = ToolLoad {
            mass: -0.1,
            com: Vector3::zeros(),
        };
        assert!(matches!(
            t.validate(),
            Err(Error::InvalidConfig {
                key: "tool.mass",
                ..
            })
        ));
    }
}
