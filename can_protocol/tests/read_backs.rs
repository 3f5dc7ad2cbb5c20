//! Issue 15 item 3: a drive's set-up reads back the mode of operation display (0x6061), the
//! rated current (0x6075) and the interpolation period (0x60C2:1/2) before it is started and
//! enabled; a mismatch fails the node with an error naming the node, the object and both values,
//! and the drive is never started (no NMT start, no RPDO). One memory bus, simulated time.

use can_protocol::cia402::{DriveDevice, JointUnits, obj};
use can_protocol::device::{DeviceConfig, DeviceEvent};
use can_protocol::master::{BusMaster, DriveSpec, MasterConfig, MasterEvent, NodePhase};
use can_protocol::od::Value;
use can_protocol::{CanBus, Error, Instant, MemoryBus, NodeId};
use std::time::Duration;

/// Brings one drive (node 3, 0x6075 = `rated_ma`) up under a master configured for 5000 mA
/// (`JointUnits::default()`); `tamper` runs on the device after each of its turns (a drive that
/// does not take a value it acknowledged). Returns the master's errors, the node's phase, and
/// whether any NMT start or RPDO reached the drive.
fn bring_up(rated_ma: u32, tamper: impl Fn(&mut DriveDevice)) -> (Vec<Error>, NodePhase, bool) {
    let bus = MemoryBus::new("can1");
    let node = NodeId::new(3).unwrap();
    let mut dport = bus.attach();
    let mut dev = DriveDevice::new(node, DeviceConfig::default(), rated_ma);
    let mut m = BusMaster::new(bus.attach(), MasterConfig::default());
    m.add_drive(DriveSpec {
        joint: "left_j3".into(),
        node,
        units: JointUnits::default(),
    })
    .unwrap();
    let mut t = Instant::ZERO;
    dev.start(t);
    m.start(t).unwrap();
    let mut started = false;
    let mut errors = Vec::new();
    for _ in 0..2000 {
        while let Some(r) = dport.try_recv().unwrap() {
            let Some(f) = r.frame() else { continue };
            let raw = f.id().raw();
            started |= (raw == 0 && f.data() == [0x01, 3]) || raw == 0x203;
            if dev.on_frame(&f, t) == Some(DeviceEvent::Sync) {
                dev.process_sync();
            }
        }
        dev.poll(t);
        tamper(&mut dev);
        while let Some(f) = dev.poll_transmit() {
            dport.send(&f).unwrap();
        }
        m.receive(t, &mut |_| {}).unwrap();
        while let Some(e) = m.next_event() {
            if let MasterEvent::Error(e) = e {
                errors.push(e);
            }
        }
        let phase = m.phase(node).unwrap();
        if matches!(phase, NodePhase::Failed | NodePhase::Operational) {
            break;
        }
        t = t + Duration::from_millis(1);
    }
    (errors, m.phase(node).unwrap(), started)
}

#[test]
fn a_drive_that_reads_back_what_was_configured_is_started() {
    let (errors, phase, started) = bring_up(5000, |_| {});
    assert!(errors.is_empty(), "{errors:?}");
    assert_eq!(phase, NodePhase::Operational);
    assert!(started);
}

#[test]
fn a_rated_current_other_than_the_configured_one_fails_the_node_naming_both_values() {
    let (errors, phase, started) = bring_up(4000, |_| {});
    assert_eq!(phase, NodePhase::Failed);
    assert!(
        !started,
        "a drive that failed its read-back is never started"
    );
    assert_eq!(
        errors,
        vec![Error::ReadBackMismatch {
            node: NodeId::new(3).unwrap(),
            index: 0x6075,
            sub: 0,
            object: "rated current, mA; the configured rated_current_ma",
            expected: 5000,
            actual: 4000,
        }]
    );
    let text = errors[0].to_string();
    assert_eq!(
        text,
        "node 3: 6075:00 (rated current, mA; the configured rated_current_ma) reads 4000, expected 5000"
    );
    assert_eq!(errors[0].kind(), "read_back_mismatch");
    assert_eq!(errors[0].node(), NodeId::new(3).ok());
}

#[test]
fn a_drive_that_stays_in_another_mode_fails_before_it_is_enabled() {
    // The drive acknowledges 0x6060 = 8 but keeps showing profile velocity (3) in 0x6061.
    let (errors, phase, started) = bring_up(5000, |d| {
        let _ = d
            .device_mut()
            .od_mut()
            .set(obj::MODES_OF_OPERATION_DISPLAY, 0, Value::I8(3));
    });
    assert_eq!(phase, NodePhase::Failed);
    assert!(!started);
    match &errors[..] {
        [
            Error::ReadBackMismatch {
                index: 0x6061,
                sub: 0,
                expected: 8,
                actual: 3,
                ..
            },
        ] => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn an_interpolation_period_the_drive_did_not_take_fails_the_node() {
    // The drive acknowledges 0x60C2:1 = 1 (1 ms) but runs at 2 × 10^-3 s.
    let (errors, phase, _) = bring_up(5000, |d| {
        let _ = d
            .device_mut()
            .od_mut()
            .set(obj::INTERPOLATION_PERIOD, 1, Value::U8(2));
    });
    assert_eq!(phase, NodePhase::Failed);
    match &errors[..] {
        [
            Error::ReadBackMismatch {
                index: 0x60C2,
                sub: 1,
                expected: 1,
                actual: 2,
                ..
            },
        ] => {}
        other => panic!("{other:?}"),
    }
}
