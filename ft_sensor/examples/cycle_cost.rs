//! Measures the master-side cost of one cycle (accept both TPDOs + finish_cycle, with the
//! low-pass on) and the device-side cost of one sample. Run with
//! `cargo run --release -p ft_sensor --example cycle_cost`.

use ft_sensor::{Calibration, DriverConfig, FtDriver, SensorDevice, SensorId, Side};
use nalgebra::{Rotation3, Vector6};
use std::hint::black_box;
use std::time::Instant;

fn main() -> Result<(), ft_sensor::Error> {
    let sensor = SensorId::default_for(Side::Left);
    let mut cfg = DriverConfig::urdf_default(sensor);
    cfg.filter_cutoff_hz = Some(50.0);
    let cal = Calibration::factory_default();
    let mut dev = SensorDevice::new(sensor.node, cal.clone());
    let mut drv = FtDriver::new(cfg, cal)?;
    let n = 200_000;
    let rs: Vec<Rotation3<f64>> = (0..64)
        .map(|k| Rotation3::from_euler_angles(0.01 * k as f64, 0.3, -0.2))
        .collect();
    let frames: Vec<_> = (0..n)
        .map(|k| {
            dev.sample(&Vector6::new(
                0.0,
                0.1,
                0.0,
                1.0 + (k % 7) as f64,
                2.0,
                -3.0,
            ))
        })
        .collect::<Result<_, _>>()?;

    let t0 = Instant::now();
    for (k, f) in frames.iter().enumerate() {
        drv.accept(f.tpdo1.0, &f.tpdo1.1);
        drv.accept(f.tpdo2.0, &f.tpdo2.1);
        black_box(drv.finish_cycle(&rs[k % rs.len()]));
    }
    let master = t0.elapsed().as_secs_f64() / n as f64;

    let t1 = Instant::now();
    for k in 0..n {
        black_box(dev.sample(&Vector6::new(
            0.0,
            0.1,
            0.0,
            1.0 + (k % 7) as f64,
            2.0,
            -3.0,
        ))?);
    }
    let device = t1.elapsed().as_secs_f64() / n as f64;
    println!(
        "master cycle (2 × accept + finish_cycle, filter on): {:.0} ns",
        master * 1e9
    );
    println!(
        "device sample (SensorDevice::sample):               {:.0} ns",
        device * 1e9
    );
    Ok(())
}
