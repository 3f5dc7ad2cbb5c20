//! Bias, tool gravity and the sensor → pad transform, in exact arithmetic (no counts) and through
//! the full device → bus payload → driver chain.

mod common;

use common::*;
use ft_sensor::profile::BIAS_CMD_TARE;
use ft_sensor::{BiasSource, Calibration, Compensator, FtDriver, SensorDevice, TareState};
use nalgebra::{Rotation3, Vector3, Vector6};

const EXACT: f64 = 1e-9;

fn compensator() -> Compensator {
    let c = config();
    Compensator::new(c.tool, c.gravity, &c.sensor_to_pad).expect("valid")
}

#[test]
fn pad_at_rest_compensates_to_zero_in_every_orientation_after_taring_in_each_other_one() {
    let cfg = config();
    let rest = Vector6::zeros();
    for tare_r in orientations() {
        let mut comp = compensator();
        comp.start_tare(left(), 10).expect("tare");
        for _ in 0..10 {
            comp.process(&true_reading(&cfg, &tare_r, &rest), &tare_r);
        }
        assert_eq!(comp.tare_state(), TareState::Done { samples: 10 });
        // The stored bias is the sensor's own offset, not offset + pad weight at the tare pose.
        assert!(
            (comp.bias() - offset()).norm() < EXACT,
            "bias {:?}",
            comp.bias()
        );
        for r in orientations() {
            let c = comp.process(&true_reading(&cfg, &r, &rest), &r);
            assert!(
                c.contact_in_sensor.norm() < EXACT,
                "W_o = {:?}",
                c.contact_in_sensor
            );
            assert!(c.wrench.norm() < EXACT, "W_i = {:?}", c.wrench);
        }
    }
}

#[test]
fn taring_on_the_raw_average_would_double_count_the_pad_weight() {
    // The naive tare (bias = mean reading) puts the pad weight at the tare pose into the bias, and
    // the gravity compensation removes the weight again: −W_g(R_tare) is left over in every pose,
    // |f| = m g = 1.47 N for the 0.15 kg pad. This is what the gravity-aware tare above avoids.
    let cfg = config();
    let up = Rotation3::identity();
    let down = Rotation3::from_euler_angles(core::f64::consts::PI, 0.0, 0.0);
    let mut comp = compensator();
    comp.set_bias(true_reading(&cfg, &up, &Vector6::zeros()))
        .expect("finite bias");
    let c = comp.process(&true_reading(&cfg, &down, &Vector6::zeros()), &down);
    let residual = c.contact_in_sensor.fixed_rows::<3>(3).norm();
    assert!((residual - 0.15 * 9.81).abs() < 1e-9, "residual {residual}");
}

#[test]
fn tare_over_varying_orientations_still_finds_the_offset() {
    let cfg = config();
    let mut comp = compensator();
    let rs = orientations();
    comp.start_tare(left(), rs.len() as u32).expect("tare");
    for r in &rs {
        comp.process(&true_reading(&cfg, r, &Vector6::zeros()), r);
    }
    assert!((comp.bias() - offset()).norm() < EXACT);
}

#[test]
fn object_pushing_back_along_pad_minus_x_gives_positive_normal_force_in_w_i() {
    // The pad pushes the object with 12 N (the paper's constant squeeze): the object pushes back on
    // the pad with 12 N along the pad's −x, at the pad origin. W_i must be [0, 0, 0, 12, 0, 0].
    let cfg = config();
    let push_back = Vector6::new(0.0, 0.0, 0.0, -12.0, 0.0, 0.0);
    for r in orientations() {
        let mut comp = compensator();
        comp.set_bias(offset()).expect("finite bias");
        let c = comp.process(&true_reading(&cfg, &r, &push_back), &r);
        let want = Vector6::new(0.0, 0.0, 0.0, 12.0, 0.0, 0.0);
        assert!((c.wrench - want).norm() < EXACT, "W_i = {:?}", c.wrench);
        // In the sensor frame the object's push on the pad points along sensor +z (towards the
        // wrist, pad x = sensor −z): f_z = +12 N, and it acts 2 cm below the sensor origin on axis.
        assert!((c.contact_in_sensor - Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 12.0)).norm() < EXACT);
    }
}

#[test]
fn off_centre_contact_gives_the_centre_of_pressure_moment_about_the_pad_origin() {
    // The pad pushes with F along +x at the point (0, dy, dz) of its face: W_i's moment about the
    // pad origin is (0, dy, dz) × (F, 0, 0) = (0, dz F, −dy F). The object's push on the pad is the
    // opposite wrench.
    let cfg = config();
    let (f, dy, dz) = (8.0, 0.01, -0.015);
    let r_cop = Vector3::new(0.0, dy, dz);
    let m = skew_check(&r_cop, &Vector3::new(f, 0.0, 0.0));
    let w_i = Vector6::new(m.x, m.y, m.z, f, 0.0, 0.0);
    let r = Rotation3::from_euler_angles(0.2, 0.9, -0.4);
    let mut comp = compensator();
    comp.set_bias(offset()).expect("finite bias");
    let c = comp.process(&true_reading(&cfg, &r, &(-w_i)), &r);
    assert!((c.wrench - w_i).norm() < EXACT, "W_i = {:?}", c.wrench);
    assert!((c.wrench[1] - dz * f).abs() < EXACT && (c.wrench[2] + dy * f).abs() < EXACT);
}

#[test]
fn full_chain_driver_tare_then_contact_recovers_the_squeeze_within_quantization() {
    let cfg = config();
    let cal = coupled_calibration();
    let mut dev = SensorDevice::new(cfg.sensor.node, cal.clone());
    let mut drv = FtDriver::new(cfg.clone(), cal.clone()).expect("valid");
    let tare_r = Rotation3::from_euler_angles(0.0, core::f64::consts::FRAC_PI_2, 0.0);
    drv.start_tare(50).expect("tare");
    for _ in 0..50 {
        cycle(
            &mut dev,
            &mut drv,
            &true_reading(&cfg, &tare_r, &Vector6::zeros()),
            &tare_r,
        );
    }
    assert_eq!(drv.tare_state(), TareState::Done { samples: 50 });
    assert_eq!(drv.bias_source(), BiasSource::DriverTare);
    // Rounding the same reading 50 times gives the same counts, so the bias error is one
    // quantization step at most.
    let q = quantization(&cal);
    assert!(within(drv.bias(), &offset(), &q), "bias {:?}", drv.bias());
    let push_back = Vector6::new(0.0, 0.0, 0.0, -12.0, 0.0, 0.0);
    let want = Vector6::new(0.0, 0.0, 0.0, 12.0, 0.0, 0.0);
    let tol = pad_bound(&cfg, &(q * 2.0)) + Vector6::repeat(1e-12);
    for r in orientations() {
        let rest = cycle(
            &mut dev,
            &mut drv,
            &true_reading(&cfg, &r, &Vector6::zeros()),
            &r,
        );
        assert!(
            rest.valid && rest.conditions.is_empty(),
            "{:?}",
            rest.conditions
        );
        assert!(
            within(&rest.wrench, &Vector6::zeros(), &tol),
            "at rest W_i = {:?}",
            rest.wrench
        );
        let push = cycle(&mut dev, &mut drv, &true_reading(&cfg, &r, &push_back), &r);
        assert!(
            within(&push.wrench, &want, &tol),
            "W_i = {:?}, tol {:?}",
            push.wrench,
            tol
        );
        assert!(push.wrench[3] > 11.9);
    }
}

#[test]
fn device_tare_at_one_orientation_compensates_at_others_without_double_counting() {
    let cfg = config();
    let cal = Calibration::factory_default();
    let mut dev = SensorDevice::new(cfg.sensor.node, cal.clone());
    let mut drv = FtDriver::new(cfg.clone(), cal.clone()).expect("valid");
    let tare_r = Rotation3::from_euler_angles(-core::f64::consts::FRAC_PI_2, 0.0, 0.3);
    let at_rest = |r: &Rotation3<f64>| true_reading(&cfg, r, &Vector6::zeros());
    cycle(&mut dev, &mut drv, &at_rest(&tare_r), &tare_r);
    dev.write_tare_samples(20).expect("in range");
    dev.write_bias_command(BIAS_CMD_TARE).expect("tare command");
    for _ in 0..21 {
        cycle(&mut dev, &mut drv, &at_rest(&tare_r), &tare_r);
    }
    assert_eq!(drv.bias_source(), BiasSource::DeviceTare);
    // The device removed offset + pad weight at the tare pose; the driver's bias is minus that weight.
    let g = drv.predicted_tool_gravity(&tare_r);
    assert!((drv.bias() + g).norm() < 1e-12);
    let tol = pad_bound(&cfg, &(quantization(&cal) * 2.0)) + Vector6::repeat(1e-12);
    for r in orientations() {
        let out = cycle(&mut dev, &mut drv, &at_rest(&r), &r);
        assert!(out.valid && out.device_state.device_bias_active());
        assert!(
            within(&out.wrench, &Vector6::zeros(), &tol),
            "W_i = {:?}",
            out.wrench
        );
    }
}

#[test]
fn clearing_the_device_bias_drops_the_bias_derived_from_it() {
    let cfg = config();
    let cal = Calibration::factory_default();
    let mut dev = SensorDevice::new(cfg.sensor.node, cal.clone());
    let mut drv = FtDriver::new(cfg.clone(), cal).expect("valid");
    let r = Rotation3::identity();
    let w = true_reading(&cfg, &r, &Vector6::zeros());
    cycle(&mut dev, &mut drv, &w, &r);
    dev.write_tare_samples(3).expect("in range");
    dev.write_bias_command(BIAS_CMD_TARE).expect("tare");
    for _ in 0..4 {
        cycle(&mut dev, &mut drv, &w, &r);
    }
    assert_eq!(drv.bias_source(), BiasSource::DeviceTare);
    dev.write_bias_command(ft_sensor::profile::BIAS_CMD_CLEAR)
        .expect("clear");
    cycle(&mut dev, &mut drv, &w, &r);
    assert_eq!(drv.bias_source(), BiasSource::Manual);
    assert_eq!(drv.bias(), &Vector6::zeros());
}

#[test]
fn tare_error_with_noise_shrinks_as_one_over_sqrt_n() {
    // Uniform noise of ±a on every channel (σ = a/√3): the tare average's error stays within
    // 4σ/√N per channel, and 400 samples beat 4 samples.
    use rand::{Rng, SeedableRng, rngs::SmallRng};
    let cfg = config();
    let r = Rotation3::from_euler_angles(0.4, 0.2, -0.3);
    let a = Vector6::new(0.004, 0.004, 0.004, 0.2, 0.2, 0.2);
    let mut rng = SmallRng::seed_from_u64(0x5EED);
    let mut errors = Vec::new();
    for n in [4u32, 400] {
        let mut comp = compensator();
        comp.start_tare(left(), n).expect("tare");
        for _ in 0..n {
            let noise = Vector6::from_fn(|i, _| rng.gen_range(-a[i]..a[i]));
            comp.process(&(true_reading(&cfg, &r, &Vector6::zeros()) + noise), &r);
        }
        let e = comp.bias() - offset();
        for i in 0..6 {
            let sigma = a[i] / 3f64.sqrt();
            assert!(
                e[i].abs() <= 4.0 * sigma / f64::from(n).sqrt(),
                "N = {n}, channel {i}: {}",
                e[i]
            );
        }
        errors.push(e.fixed_rows::<3>(3).norm());
    }
    assert!(errors[1] < errors[0], "{errors:?}");
}
