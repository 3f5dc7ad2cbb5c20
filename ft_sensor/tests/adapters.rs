//! The ATI-style and Robotous-style adapters, master side against their device models, through
//! the same driver chain as the CANopen profile: device bias, saturation, a stalled sensor and a
//! sample-counter jump, each asserted on the frames and the driver's typed conditions.

use ft_sensor::ati::{AtiConfig, AtiDevice, AtiProtocol};
use ft_sensor::robotous::{RobotousConfig, RobotousDevice, RobotousProtocol};
use ft_sensor::{
    BringUp, Channel, Condition, DriverConfig, FtDriver, NodeId, Protocol, Reading, SensorId,
    SensorProtocol, Side, ToolLoad,
};
use nalgebra::{Rotation3, Vector6};

fn driver_config(stale_after_cycles: u32, hold: bool) -> DriverConfig {
    let mut c =
        DriverConfig::urdf_default(SensorId::new(Side::Left, NodeId::new(40).expect("node")));
    c.tool = ToolLoad::NONE;
    c.stale_after_cycles = stale_after_cycles;
    c.hold_last_sample = hold;
    c
}

fn ati_config() -> AtiConfig {
    AtiConfig {
        base_id: 0x020,
        counts_per_force: 50.0,
        counts_per_torque: 2000.0,
        big_endian: false,
    }
}

fn ati() -> (AtiDevice, FtDriver) {
    let p = AtiProtocol::new(ati_config()).expect("valid");
    let cal = p.calibration().expect("valid");
    (
        AtiDevice::new(ati_config()).expect("valid"),
        FtDriver::with_protocol(driver_config(3, true), cal, Protocol::Ati(p)).expect("valid"),
    )
}

/// One ATI cycle: the driver's request to the device, the device's replies to the driver.
fn ati_cycle<'a>(dev: &mut AtiDevice, drv: &'a mut FtDriver, w: &Vector6<f64>) -> &'a Reading {
    let req = drv.protocol().cyclic_request().expect("ATI is polled");
    assert_eq!((req.id().raw(), req.data()), (0x020, &[0x02][..]));
    dev.on_frame(req.id().raw(), req.data());
    if let Some(frames) = dev.sample(w).expect("finite") {
        for f in frames {
            assert!(drv.accept_frame(&f));
        }
    }
    drv.finish_cycle(&Rotation3::identity())
}

fn robotous() -> (RobotousDevice, FtDriver) {
    let c = RobotousConfig::new(1000.0);
    let p = RobotousProtocol::new(c).expect("valid");
    let cal = p.calibration().expect("valid");
    let mut dev = RobotousDevice::new(c).expect("valid");
    let BringUp::Plain(frames) = p.bring_up() else {
        unreachable!("Robotous is plain CAN")
    };
    for f in &frames {
        dev.on_frame(f.id().raw(), f.data());
    }
    assert!(dev.streaming() && dev.rate_hz() == 200);
    // 5 sample periods of 5 cycles (the daemon's default age limit).
    let drv = FtDriver::with_protocol(driver_config(25, true), cal, Protocol::Robotous(p))
        .expect("valid");
    (dev, drv)
}

fn robotous_cycle<'a>(
    dev: &mut RobotousDevice,
    drv: &'a mut FtDriver,
    w: &Vector6<f64>,
) -> &'a Reading {
    if let Some(frames) = dev.sample(w).expect("finite") {
        for f in frames {
            assert!(drv.accept_frame(&f));
        }
    }
    drv.finish_cycle(&Rotation3::identity())
}

/// `[m; f]`: 0.2 N·m about x, 10 N along z.
fn load() -> Vector6<f64> {
    Vector6::new(0.2, 0.0, 0.0, 0.0, 0.0, 10.0)
}

fn saturated_channels(r: &Reading) -> Vec<Channel> {
    r.conditions
        .iter()
        .filter_map(|c| match c {
            Condition::Saturated { channel, .. } => Some(*channel),
            _ => None,
        })
        .collect()
}

#[test]
fn ati_bias_command_zeroes_the_reading_at_the_current_load() {
    let (mut dev, mut drv) = ati();
    let r = ati_cycle(&mut dev, &mut drv, &load());
    assert!(
        (r.raw - load()).norm() < 1e-3,
        "before the bias: {:?}",
        r.raw
    );
    let bias = drv
        .protocol()
        .bias_command()
        .expect("ATI has a bias command");
    assert_eq!((bias.id().raw(), bias.data()), (0x020, &[0x04][..]));
    dev.on_frame(bias.id().raw(), bias.data());
    let r = ati_cycle(&mut dev, &mut drv, &load());
    assert!(r.raw.norm() < 1e-9, "after the bias: {:?}", r.raw);
    assert!(dev.bias_active());
    // A change of load reads as the change only.
    let r = ati_cycle(&mut dev, &mut drv, &(load() * 2.0));
    assert!((r.raw - load()).norm() < 1e-3, "{:?}", r.raw);
}

#[test]
fn ati_saturation_is_reported_per_channel_and_never_used() {
    let (mut dev, mut drv) = ati();
    ati_cycle(&mut dev, &mut drv, &load());
    // 1000 N on Fz is 50 000 counts: past the INT16 rail.
    let r = ati_cycle(
        &mut dev,
        &mut drv,
        &Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 1000.0),
    );
    assert_eq!(saturated_channels(r), vec![Channel::Fz]);
    assert!(r.fresh && !r.valid && !r.usable);
    assert!(
        (r.raw - load()).norm() < 1e-3,
        "the last usable reading is held"
    );
}

#[test]
fn a_stalled_ati_sensor_repeating_its_sample_number_goes_stale() {
    let (mut dev, mut drv) = ati();
    ati_cycle(&mut dev, &mut drv, &load());
    dev.set_frozen(true);
    let ages: Vec<(bool, u32)> = (0..4)
        .map(|_| {
            let r = ati_cycle(&mut dev, &mut drv, &load());
            (r.usable, r.cycles_since_sample)
        })
        .collect();
    // Held (usable) for 2 cycles, stale from the 3rd (stale_after_cycles = 3).
    assert_eq!(ages, vec![(true, 1), (true, 2), (false, 3), (false, 4)]);
    assert!(drv.reading().conditions.iter().any(|c| matches!(
        c,
        Condition::Stale {
            cycles: 4,
            last_counter: Some(1),
            ..
        }
    )));
    dev.set_frozen(false);
    let r = ati_cycle(&mut dev, &mut drv, &load());
    assert!(r.fresh && r.usable, "a new sample number revives it");
}

#[test]
fn an_ati_sample_number_jump_reports_the_missed_samples() {
    let (mut dev, mut drv) = ati();
    ati_cycle(&mut dev, &mut drv, &load());
    dev.jump_counter(3);
    let r = ati_cycle(&mut dev, &mut drv, &load());
    assert_eq!(r.counter, Some(5));
    assert!(r.usable);
    assert!(
        r.conditions
            .iter()
            .any(|c| matches!(c, Condition::SamplesSkipped { missed: 3, .. }))
    );
}

#[test]
fn an_ati_reply_missing_or_malformed_is_named_by_its_can_id() {
    let (mut dev, mut drv) = ati();
    dev.on_frame(0x020, &[0x02]);
    let [a, _] = dev.sample(&load()).expect("finite").expect("requested");
    assert!(drv.accept_frame(&a));
    assert!(
        drv.accept(0x026, &[0; 5]),
        "a short base+6 reply is consumed"
    );
    let r = drv.finish_cycle(&Rotation3::identity());
    assert!(!r.fresh);
    let c: Vec<Condition> = r.conditions.iter().copied().collect();
    assert!(c.iter().any(|c| matches!(
        c,
        Condition::MalformedFrame {
            id: 0x026,
            len: 5,
            ..
        }
    )));
    assert!(
        c.iter()
            .any(|c| matches!(c, Condition::MissingFrame { id: 0x026, .. }))
    );
    assert_eq!(drv.malformed_tpdos(), 1);
    assert!(!drv.accept(0x027, &[0; 8]), "not this sensor's id");
}

#[test]
fn robotous_bias_command_zeroes_the_reading_at_the_current_load() {
    let (mut dev, mut drv) = robotous();
    for _ in 0..5 {
        robotous_cycle(&mut dev, &mut drv, &load());
    }
    assert!((drv.reading().raw - load()).norm() < 1e-3);
    let bias = drv
        .protocol()
        .bias_command()
        .expect("Robotous has a bias command");
    assert_eq!(bias.id().raw(), 0x64);
    assert_eq!(bias.data(), &[0x11, 1, 0, 0, 0, 0, 0, 0]);
    dev.on_frame(bias.id().raw(), bias.data());
    for _ in 0..5 {
        robotous_cycle(&mut dev, &mut drv, &load());
    }
    assert!(drv.reading().raw.norm() < 1e-9, "{:?}", drv.reading().raw);
}

#[test]
fn robotous_saturation_is_reported_by_the_overload_byte_and_the_rail() {
    let (mut dev, mut drv) = robotous();
    for _ in 0..5 {
        robotous_cycle(&mut dev, &mut drv, &load());
    }
    let big = Vector6::new(0.0, 0.0, 0.0, 1000.0, 0.0, 0.0);
    let mut sat = Vec::new();
    for _ in 0..5 {
        let r = robotous_cycle(&mut dev, &mut drv, &big);
        sat.extend(r.conditions.iter().filter_map(|c| match c {
            Condition::Saturated {
                channel,
                by_status,
                at_rail,
                ..
            } => Some((*channel, *by_status, *at_rail)),
            _ => None,
        }));
    }
    assert_eq!(sat, vec![(Channel::Fx, true, true)]);
    assert!(!drv.reading().usable);
}

#[test]
fn a_stalled_robotous_sensor_is_held_with_its_age_then_stale_past_the_limit() {
    let (mut dev, mut drv) = robotous();
    for _ in 0..10 {
        robotous_cycle(&mut dev, &mut drv, &load());
    }
    assert!(
        drv.reading().fresh,
        "a sample every 5th cycle, the 10th among them"
    );
    dev.set_stalled(true);
    let mut last_usable = 0;
    for k in 1..=30 {
        let r = robotous_cycle(&mut dev, &mut drv, &load());
        assert!(
            (r.age - f64::from(k) * 1e-3).abs() < 1e-12,
            "age {} at {k}",
            r.age
        );
        if r.usable {
            last_usable = k;
        }
    }
    // Held for 24 cycles (age < 25 ms), stale from 25 on.
    assert_eq!(last_usable, 24);
    assert!(drv.reading().conditions.iter().any(|c| matches!(
        c,
        Condition::Stale {
            cycles: 30,
            last_counter: None,
            ..
        }
    )));
}

/// Robotous packets carry no sample counter: the equivalent of a counter jump is a lost half,
/// reported by id, and never combined with the next packet's other half.
#[test]
fn a_lost_robotous_half_is_reported_and_never_paired_across_packets() {
    let c = RobotousConfig::new(1000.0);
    let p = RobotousProtocol::new(c).expect("valid");
    let cal = p.calibration().expect("valid");
    let mut drv =
        FtDriver::with_protocol(driver_config(25, true), cal, Protocol::Robotous(p)).expect("ok");
    let mut dev = RobotousDevice::new(RobotousConfig { rate_hz: 1000, ..c }).expect("valid");
    dev.on_frame(0x64, &[0x0B, 0, 0, 0, 0, 0, 0, 0]);
    let [a1, _] = dev.sample(&load()).expect("finite").expect("due");
    let [_, b2] = dev.sample(&(load() * 2.0)).expect("finite").expect("due");
    // Packet 1 loses its second half: the first waits one cycle, then is dropped by name.
    drv.accept_frame(&a1);
    assert!(!drv.finish_cycle(&Rotation3::identity()).fresh);
    let r = drv.finish_cycle(&Rotation3::identity());
    assert!(
        r.conditions
            .iter()
            .any(|c| matches!(c, Condition::MissingFrame { id: 0x02, .. }))
    );
    // Packet 2 loses its first half: its second is an orphan, reported, not paired with a1.
    drv.accept_frame(&b2);
    let r = drv.finish_cycle(&Rotation3::identity());
    assert!(!r.fresh && r.counter.is_none());
    assert!(
        r.conditions
            .iter()
            .any(|c| matches!(c, Condition::MissingFrame { id: 0x01, .. }))
    );
}

/// The Robotous identity query: a stop, then the model, serial and firmware commands (0x01,
/// 0x02, 0x03 at the command id); the device answers each with a 16-byte packet (echo + 15 ASCII
/// bytes) and the master reads the three texts. A device that does not answer leaves them empty;
/// the ATI-style and CANopen profiles name why they have no query.
#[test]
fn robotous_identity_query_reads_model_serial_and_firmware() {
    use ft_sensor::{IdentityField, IdentityQuery, SensorProtocol};
    let c = RobotousConfig::new(1000.0);
    let mut p = RobotousProtocol::new(c).expect("valid");
    let mut dev = RobotousDevice::new(c).expect("valid");
    dev.set_identity(Some(["RFT60-HA01", "SN12345", "V2.3"]));
    let IdentityQuery::Frames(frames) = p.identity_query() else {
        panic!("Robotous has an identity query")
    };
    let bytes: Vec<(u16, u8)> = frames.iter().map(|f| (f.id().raw(), f.data()[0])).collect();
    assert_eq!(
        bytes,
        vec![(0x64, 0x0C), (0x64, 0x01), (0x64, 0x02), (0x64, 0x03)]
    );
    for f in &frames {
        dev.on_frame(f.id().raw(), f.data());
    }
    while let Some(reply) = dev.poll_reply() {
        assert_eq!(reply[0].id().raw(), 0x01);
        assert_eq!(reply[1].id().raw(), 0x02);
        for f in &reply {
            assert!(p.accept(f.id().raw(), f.data()));
        }
    }
    let id = p.identity();
    assert_eq!(
        id.get(IdentityField::Model).map(|t| t.as_str()),
        Some("RFT60-HA01")
    );
    assert_eq!(
        id.get(IdentityField::Serial).map(|t| t.as_str()),
        Some("SN12345")
    );
    assert_eq!(
        id.get(IdentityField::Firmware).map(|t| t.as_str()),
        Some("V2.3")
    );
    assert!(id.complete());
    // No sample came of it.
    assert!(!p.has_complete_sample());

    let mut silent = RobotousDevice::new(c).expect("valid");
    silent.set_identity(None);
    let mut q = RobotousProtocol::new(c).expect("valid");
    for f in &frames {
        silent.on_frame(f.id().raw(), f.data());
    }
    assert!(silent.poll_reply().is_none());
    assert!(!q.identity().complete() && q.identity().model.is_none());
    let _ = q.accept(0x01, &[0; 8]);

    let ati = AtiProtocol::new(ati_config()).expect("valid");
    assert!(
        matches!(ati.identity_query(), IdentityQuery::None(why) if why.contains("no identity command"))
    );
}
