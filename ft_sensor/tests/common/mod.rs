//! Shared helpers: a sensor at rest or in contact, generated from physics, and the device/driver pair.
#![allow(dead_code)]

use ft_sensor::compensation::skew;
use ft_sensor::{
    Calibration, DriverConfig, FtDriver, NodeId, Reading, SensorDevice, SensorId, Side,
};
use nalgebra::{Isometry3, Matrix6, Rotation3, Vector3, Vector6};

pub fn left() -> SensorId {
    SensorId::new(Side::Left, NodeId::new(40).expect("node 40"))
}

pub fn config() -> DriverConfig {
    DriverConfig::urdf_default(left())
}

/// A sensor-specific offset (what a tare must find), [m; f].
pub fn offset() -> Vector6<f64> {
    Vector6::new(0.031, -0.047, 0.012, 1.7, -2.3, 0.9)
}

/// Sensor orientations in the base frame: upright, upside down, sideways, and two oblique ones.
pub fn orientations() -> Vec<Rotation3<f64>> {
    vec![
        Rotation3::identity(),
        Rotation3::from_euler_angles(core::f64::consts::PI, 0.0, 0.0),
        Rotation3::from_euler_angles(0.0, core::f64::consts::FRAC_PI_2, 0.0),
        Rotation3::from_euler_angles(-core::f64::consts::FRAC_PI_2, 0.0, 0.3),
        Rotation3::from_euler_angles(0.7, -1.1, 2.4),
        Rotation3::from_euler_angles(-2.0, 0.4, -0.9),
    ]
}

/// The wrench the tool side exerts on the sensor when the object applies `object_on_pad`
/// (pad frame, about the pad origin, [m; f]) to the pad: moved to the sensor frame and origin.
pub fn object_wrench_in_sensor(
    sensor_to_pad: &Isometry3<f64>,
    object_on_pad: &Vector6<f64>,
) -> Vector6<f64> {
    let r = sensor_to_pad.rotation.to_rotation_matrix().into_inner();
    let p = sensor_to_pad.translation.vector;
    let f = r * object_on_pad.fixed_rows::<3>(3);
    let m = r * object_on_pad.fixed_rows::<3>(0) + p.cross(&f);
    Vector6::new(m.x, m.y, m.z, f.x, f.y, f.z)
}

/// The true reading: offset + pad weight at `r` + object's wrench (pad frame) moved to the sensor.
pub fn true_reading(
    cfg: &DriverConfig,
    r: &Rotation3<f64>,
    object_on_pad: &Vector6<f64>,
) -> Vector6<f64> {
    offset()
        + cfg.tool.gravity_wrench(r, &cfg.gravity)
        + object_wrench_in_sensor(&cfg.sensor_to_pad, object_on_pad)
}

/// A calibration with cross-talk, made of f32 values as the device stores them.
pub fn coupled_calibration() -> Calibration {
    let mut e = [0f32; 36];
    for i in 0..6 {
        for j in 0..6 {
            e[6 * i + j] = if i == j {
                1.0 + 0.01 * i as f32
            } else {
                0.004 * (i as f32 - j as f32)
            };
        }
    }
    Calibration::from_device(48.0, 2100.0, &e).expect("valid calibration")
}

/// One SYNC: the device samples `wrench`, the driver gets both frames and finishes the cycle.
pub fn cycle(
    dev: &mut SensorDevice,
    drv: &mut FtDriver,
    wrench: &Vector6<f64>,
    r: &Rotation3<f64>,
) -> Reading {
    let f = dev.sample(wrench).expect("finite wrench");
    assert!(drv.accept(f.tpdo1.0, &f.tpdo1.1));
    assert!(drv.accept(f.tpdo2.0, &f.tpdo2.1));
    *drv.finish_cycle(r)
}

/// Error bound of a wrench in [m; f] from rounding each raw count, through the calibration.
pub fn quantization(cal: &Calibration) -> Vector6<f64> {
    let mut q = Vector6::zeros();
    for ch in ft_sensor::Channel::ALL {
        q[ch.si_index()] = cal.quantization_bound(ch);
    }
    q
}

/// Bound on W_i's error given a bound `e` per [m; f] component of the sensor-frame wrench.
pub fn pad_bound(cfg: &DriverConfig, e: &Vector6<f64>) -> Vector6<f64> {
    let x = ft_sensor::compensation::object_on_pad_to_wi(&cfg.sensor_to_pad);
    let abs: Matrix6<f64> = x.abs();
    abs * e
}

pub fn within(a: &Vector6<f64>, b: &Vector6<f64>, tol: &Vector6<f64>) -> bool {
    (0..6).all(|i| (a[i] - b[i]).abs() <= tol[i])
}

pub fn skew_check(p: &Vector3<f64>, v: &Vector3<f64>) -> Vector3<f64> {
    skew(p) * v
}
