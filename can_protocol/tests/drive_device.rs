//! A CiA 402 drive device against the master-side components on one memory bus, single thread,
//! simulated time.

use can_protocol::cia402::{
    DriveCommand, DriveDevice, DriveFeedback, DriveMaster, DriveState, JointUnits, MODE_CSP,
    csp_setup_sequence,
};
use can_protocol::device::{DeviceConfig, DeviceEvent};
use can_protocol::nmt::{NmtCommand, NmtState, NodeEvent, NodeMonitor, nmt_frame};
use can_protocol::node::{rpdo_id, tpdo_id};
use can_protocol::sdo::{SdoOp, SdoSequence, SequenceStatus};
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

/// Runs `ops` by SDO against `dev` (no SYNC is ever sent); returns the bytes of every read, in
/// order, as u16 (the statuswords).
fn sdo_statuswords(
    mport: &mut MemoryPort,
    dport: &mut MemoryPort,
    dev: &mut DriveDevice,
    ops: Vec<SdoOp>,
    t: &mut Instant,
) -> Vec<u16> {
    let mut client = SdoClient::new(dev.device().node(), Duration::from_millis(100));
    let mut seq = SdoSequence::new(ops);
    loop {
        let st = seq.step(&mut client, *t);
        if st != SequenceStatus::Running {
            assert_eq!(st, SequenceStatus::Done);
            break;
        }
        while let Some(f) = client.poll_transmit() {
            mport.send(&f).unwrap();
        }
        let evs = pump_device(dport, dev, *t);
        assert!(!evs.contains(&DeviceEvent::Sync));
        while let Some(r) = mport.try_recv().unwrap() {
            if let Some(f) = r.frame() {
                client.on_frame(&f, *t);
            }
        }
        client.poll(*t);
        *t = *t + Duration::from_micros(100);
    }
    seq.reads()
        .iter()
        .map(|(i, s, d)| {
            assert_eq!((*i, *s), (0x6041, 0));
            u16::from_le_bytes([d[0], d[1]])
        })
        .collect()
}

#[test]
fn the_state_machine_runs_on_sdo_in_pre_operational_from_switch_on_disabled_at_boot() {
    let bus = MemoryBus::new("can0");
    let mut mport = bus.attach();
    let mut dport = bus.attach();
    let node = NodeId::new(3).unwrap();
    let mut dev = DriveDevice::new(node, DeviceConfig::default(), 4000);
    let mut t = Instant::ZERO;
    dev.start(t);
    pump_device(&mut dport, &mut dev, t);
    assert_eq!(dev.device().nmt_state(), NmtState::PreOperational);
    while mport.try_recv().unwrap().is_some() {}

    let read = || SdoOp::Read {
        index: 0x6041,
        sub: 0,
    };
    let cw = |v| SdoOp::write_u16(0x6040, 0, v);
    // Transition 1 is automatic: Switch on disabled (0x40) + remote (0x200), no SYNC sent.
    // Then shutdown, switch on, enable operation, each read back at once.
    let sws = sdo_statuswords(
        &mut mport,
        &mut dport,
        &mut dev,
        vec![read(), cw(0x06), read(), cw(0x07), read(), cw(0x0F), read()],
        &mut t,
    );
    assert_eq!(sws, vec![0x0240, 0x0231, 0x0233, 0x1237]);
    assert_eq!(dev.drive().state(), DriveState::OperationEnabled);

    // A fault (EMCY): Fault reaction active, Fault once a controlword is taken; a fault reset
    // while the cause persists does nothing, bit 7 held high is no edge, a rising edge after
    // the cause cleared → Switch on disabled.
    dev.raise_fault(0x2310, [0; 5]);
    let sws = sdo_statuswords(
        &mut mport,
        &mut dport,
        &mut dev,
        vec![read(), cw(0x00), read(), cw(0x80), read()],
        &mut t,
    );
    assert_eq!(sws, vec![0x020F, 0x0208, 0x0208]);
    dev.clear_fault();
    let sws = sdo_statuswords(
        &mut mport,
        &mut dport,
        &mut dev,
        vec![cw(0x80), read(), cw(0x00), read(), cw(0x80), read()],
        &mut t,
    );
    assert_eq!(sws, vec![0x0208, 0x0208, 0x0240]);

    // Disable voltage and quick stop by SDO too; and in Operational an SDO controlword takes
    // effect before any SYNC.
    let sws = sdo_statuswords(
        &mut mport,
        &mut dport,
        &mut dev,
        vec![
            cw(0x06),
            read(),
            cw(0x00),
            read(),
            cw(0x06),
            cw(0x02),
            read(),
        ],
        &mut t,
    );
    assert_eq!(sws, vec![0x0231, 0x0240, 0x0240]);
    mport
        .send(&nmt_frame(NmtCommand::Start, Some(node)))
        .unwrap();
    pump_device(&mut dport, &mut dev, t);
    assert_eq!(dev.device().nmt_state(), NmtState::Operational);
    let sws = sdo_statuswords(
        &mut mport,
        &mut dport,
        &mut dev,
        vec![cw(0x06), read(), cw(0x0F), read()],
        &mut t,
    );
    assert_eq!(sws, vec![0x0231, 0x1237]);
}

#[test]
fn reset_node_shows_switch_on_disabled_at_boot_up_and_reset_communication_keeps_the_state() {
    let bus = MemoryBus::new("can0");
    let mut mport = bus.attach();
    let mut dport = bus.attach();
    let node = NodeId::new(4).unwrap();
    let mut dev = DriveDevice::new(node, DeviceConfig::default(), 4000);
    let mut t = Instant::ZERO;
    dev.start(t);
    pump_device(&mut dport, &mut dev, t);
    let read = || SdoOp::Read {
        index: 0x6041,
        sub: 0,
    };
    let cw = |v| SdoOp::write_u16(0x6040, 0, v);
    let sws = sdo_statuswords(
        &mut mport,
        &mut dport,
        &mut dev,
        vec![cw(0x06), cw(0x0F), read()],
        &mut t,
    );
    assert_eq!(sws, vec![0x1237]);
    // Reset communication: the power stage is not the communication's; the state stays.
    mport
        .send(&nmt_frame(NmtCommand::ResetCommunication, Some(node)))
        .unwrap();
    pump_device(&mut dport, &mut dev, t);
    let sws = sdo_statuswords(&mut mport, &mut dport, &mut dev, vec![read()], &mut t);
    assert_eq!(sws, vec![0x1237]);
    // Reset node: the application restarts, self-test, Switch on disabled with no SYNC.
    mport
        .send(&nmt_frame(NmtCommand::ResetNode, Some(node)))
        .unwrap();
    pump_device(&mut dport, &mut dev, t);
    assert_eq!(dev.device().nmt_state(), NmtState::PreOperational);
    let sws = sdo_statuswords(&mut mport, &mut dport, &mut dev, vec![read()], &mut t);
    assert_eq!(sws, vec![0x0240]);
}
