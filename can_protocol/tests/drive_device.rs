//! A CiA 402 drive device against the master-side components on one memory bus, single thread,
//! simulated time.

use can_protocol::cia402::{
    DriveCommand, DriveDevice, DriveFeedback, DriveMaster, DriveState, JointUnits, MODE_CSP,
    csp_setup_sequence,
};
use can_protocol::device::{DeviceConfig, DeviceEvent};
use can_protocol::nmt::{NmtCommand, NmtState, NodeEvent, NodeMonitor, nmt_frame};
use can_protocol::node::{rpdo_id, tpdo_id};
use can_protocol::sdo::{SdoSequence, SequenceStatus};
use can_protocol::sync::sync_frame;
use can_protocol::{CanBus, Instant, MemoryBus, MemoryPort, NodeId, SdoClient};
use std::time::Duration;

fn pump_device(port: &mut MemoryPort, dev: &mut DriveDevice, now: Instant) -> Vec<DeviceEvent> {
    let mut evs = Vec::new();
    while let Some(r) = port.try_recv().unwrap() {
        if let Some(f) = r.frame()
            && let Some(e) = dev.on_frame(&f, now)
        {
            evs.push(e);
        }
    }
    dev.poll(now);
    while let Some(f) = dev.poll_transmit() {
        port.send(&f).unwrap();
    }
    evs
}

#[test]
fn drive_boots_is_remapped_to_csp_over_sdo_and_enables_without_a_jump() {
    let bus = MemoryBus::new("can0");
    let mut mport = bus.attach();
    let mut dport = bus.attach();
    let node = NodeId::new(1).unwrap();
    let mut dev = DriveDevice::new(node, DeviceConfig::default(), 4000);
    let mut t = Instant::ZERO;
    dev.start(t);
    pump_device(&mut dport, &mut dev, t);

    let mut mon = NodeMonitor::new();
    mon.track(node, Some(Duration::from_millis(300)));
    let f = mport.try_recv().unwrap().unwrap().frame().unwrap();
    assert_eq!(mon.on_frame(&f, t), Some(NodeEvent::BootUp { node }));

    // SDO set-up in pre-operational.
    let mut client = SdoClient::new(node, Duration::from_millis(100));
    let mut seq = SdoSequence::new(csp_setup_sequence(node, Duration::from_millis(1)).unwrap());
    let status = loop {
        let st = seq.step(&mut client, t);
        if st != SequenceStatus::Running {
            break st;
        }
        while let Some(f) = client.poll_transmit() {
            mport.send(&f).unwrap();
        }
        pump_device(&mut dport, &mut dev, t);
        while let Some(r) = mport.try_recv().unwrap() {
            if let Some(f) = r.frame() {
                client.on_frame(&f, t);
            }
        }
        client.poll(t);
        t = t + Duration::from_micros(100);
    };
    assert_eq!(status, SequenceStatus::Done);
    assert_eq!(seq.read_value(0x6061, 0), Some(&[MODE_CSP as u8][..]));
    assert_eq!(seq.read_value(0x6075, 0), Some(&4000u32.to_le_bytes()[..]));
    assert_eq!(dev.mode_of_operation(), MODE_CSP);
    assert!((dev.interpolation_period_s() - 1e-3).abs() < 1e-12);

    mport
        .send(&nmt_frame(NmtCommand::Start, Some(node)))
        .unwrap();
    pump_device(&mut dport, &mut dev, t);
    assert_eq!(dev.device().nmt_state(), NmtState::Operational);

    // Cyclic: SYNC, device answers TPDO1, master sends RPDO1.
    let start_pos = 777_000;
    dev.set_position_actual(start_pos);
    let mut m =
        DriveMaster::new("left_j1", JointUnits::default(), Duration::from_millis(50)).unwrap();
    m.enable();
    let mut enabled_at = None;
    for cycle in 0..40u64 {
        t = Instant::from_millis(1000 + cycle);
        mport.send(&sync_frame()).unwrap();
        let evs = pump_device(&mut dport, &mut dev, t);
        assert!(evs.contains(&DeviceEvent::Sync));
        // Emulator: the servo follows the target while enabled.
        if dev.operation_enabled() {
            dev.set_position_actual(dev.target_position());
        }
        dev.process_sync();
        pump_device(&mut dport, &mut dev, t);
        let mut fb = None;
        while let Some(r) = mport.try_recv().unwrap() {
            let f = r.frame().unwrap();
            if f.id() == tpdo_id(1, node) {
                fb = Some(DriveFeedback::decode(&f).unwrap());
            }
        }
        let fb = fb.expect("TPDO1 every SYNC");
        assert_eq!(fb.position, dev.device().od().get_i32(0x6064, 0).unwrap());
        let c = m.cycle(&fb, t).unwrap();
        if m.is_enabled() && enabled_at.is_none() {
            enabled_at = Some(cycle);
        }
        if enabled_at.is_some_and(|e| cycle > e + 2) {
            m.set_target_rad(m.position_rad(&fb) + 1e-4).unwrap();
        }
        let cmd = DriveCommand {
            controlword: c.command.controlword,
            target: m.target_counts(),
        };
        mport.send(&cmd.encode(rpdo_id(1, node)).unwrap()).unwrap();
        if enabled_at.is_none() {
            // Never a jump: the target handed to the drive is its actual position.
            assert_eq!(cmd.target, fb.position);
        }
    }
    assert_eq!(dev.drive().state(), DriveState::OperationEnabled);
    let e = enabled_at.expect("enabled");
    assert!(e < 15, "enabled after {e} cycles");
    assert!(
        dev.target_position() > start_pos,
        "targets are followed after enable"
    );
}
