//! Issue 15 item 1: a drive brought up from its device description (EDS). The set-up first
//! reads 0x1000, 0x1018:1..3 and 0x6502 and compares them with the description — a mismatch
//! fails the node before its first SDO write, and it is never started — and it never writes an
//! object the description marks read-only (0x60C2:2 on Elmo-like drives): that sub is read and
//! compared instead. One memory bus, simulated time; the frames on the bus are the evidence.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use can_protocol::cia402::{DriveDevice, JointUnits, obj};
use can_protocol::device::{DeviceConfig, DeviceEvent};
use can_protocol::eds::{AccessType, DeviceDescription, EdsType, ObjectType, ObjectUse};
use can_protocol::master::{
    BusMaster, DriveSpec, MasterConfig, MasterEvent, NodePhase, drive_object_uses,
};
use can_protocol::od::{Entry, Value};
use can_protocol::{CanBus, Error, Frame, Instant, MemoryBus, NodeId};

const EMU_EDS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../config/devices/clampd-emu-drive.eds"
);
const VENDOR_EDS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/vendor-servo.eds");

/// The emulated drive's identity, as `config/devices/clampd-emu-drive.eds` names it.
const EMU_IDENTITY: [u32; 4] = [0x0000_0C1A, 0x0000_0402, 1, 0];

fn emu_eds_text() -> String {
    std::fs::read_to_string(EMU_EDS).expect("the shipped EDS")
}

fn description(text: &str) -> Arc<DeviceDescription> {
    Arc::new(DeviceDescription::parse(text, "test.eds").expect("parses"))
}

/// What one bring-up showed.
struct Outcome {
    errors: Vec<Error>,
    phase: NodePhase,
    /// Every frame the master sent (SDO requests, NMT), in order.
    sent: Vec<Frame>,
    /// The ids the drive sent on one SYNC after the bring-up.
    after_sync: Vec<u16>,
}

impl Outcome {
    /// The SDO download requests (client → server, ccs 1) to `index:sub`.
    fn downloads_to(&self, index: u16, sub: u8) -> usize {
        self.sdo_requests(0x20, index, sub)
    }

    /// The SDO upload requests (ccs 2) of `index:sub`.
    fn uploads_of(&self, index: u16, sub: u8) -> usize {
        self.sdo_requests(0x40, index, sub)
    }

    fn sdo_requests(&self, ccs: u8, index: u16, sub: u8) -> usize {
        let [lo, hi] = index.to_le_bytes();
        self.sent
            .iter()
            .filter(|f| f.id().raw() == 0x603 && f.data().len() == 8)
            .filter(|f| f.data()[0] & 0xE0 == ccs && f.data()[1..4] == [lo, hi, sub])
            .count()
    }

    fn any_download(&self) -> bool {
        self.sent
            .iter()
            .any(|f| f.id().raw() == 0x603 && f.data().first().is_some_and(|b| b & 0xE0 == 0x20))
    }

    /// Whether NMT start or an RPDO reached the drive.
    fn started(&self) -> bool {
        self.sent
            .iter()
            .any(|f| (f.id().raw() == 0 && f.data() == [0x01, 3]) || f.id().raw() == 0x203)
    }
}

/// Brings a drive on node 3 (rated current 5000 mA, as `JointUnits::default()`) up with
/// `description`, after `prepare` ran on the device; `cycle` is the master's.
fn bring_up(
    identity: [u32; 4],
    description: Option<Arc<DeviceDescription>>,
    cycle: Duration,
    prepare: impl Fn(&mut DriveDevice),
) -> Outcome {
    let bus = MemoryBus::new("can1");
    let node = NodeId::new(3).unwrap();
    let mut dport = bus.attach();
    let mut dev = DriveDevice::new(
        node,
        DeviceConfig {
            identity,
            ..DeviceConfig::default()
        },
        5000,
    );
    prepare(&mut dev);
    dev.device_mut().mark_defaults();
    let mut m = BusMaster::new(
        bus.attach(),
        MasterConfig {
            cycle,
            ..MasterConfig::default()
        },
    );
    m.add_described_drive(
        DriveSpec {
            joint: "left_j3".into(),
            node,
            units: JointUnits::default(),
        },
        description,
    )
    .expect("the description allows the bring-up");
    let mut t = Instant::ZERO;
    dev.start(t);
    m.start(t).unwrap();
    let mut sent = Vec::new();
    let mut errors = Vec::new();
    for _ in 0..3000 {
        while let Some(r) = dport.try_recv().unwrap() {
            let Some(f) = r.frame() else { continue };
            sent.push(f);
            if dev.on_frame(&f, t) == Some(DeviceEvent::Sync) {
                dev.process_sync();
            }
        }
        dev.poll(t);
        while let Some(f) = dev.poll_transmit() {
            dport.send(&f).unwrap();
        }
        m.receive(t, &mut |_| {}).unwrap();
        while let Some(e) = m.next_event() {
            if let MasterEvent::Error(e) = e {
                errors.push(e);
            }
        }
        if matches!(
            m.phase(node).unwrap(),
            NodePhase::Failed | NodePhase::Operational
        ) {
            break;
        }
        t = t + Duration::from_millis(1);
    }
    // Whatever the master sent last (NMT start), to the drive too.
    while let Some(r) = dport.try_recv().unwrap() {
        if let Some(f) = r.frame() {
            let _ = dev.on_frame(&f, t);
            sent.push(f);
        }
    }
    while dev.poll_transmit().is_some() {}
    dev.process_sync();
    let mut after_sync = Vec::new();
    while let Some(f) = dev.poll_transmit() {
        after_sync.push(f.id().raw());
    }
    Outcome {
        errors,
        phase: m.phase(node).unwrap(),
        sent,
        after_sync,
    }
}

/// A drive whose 0x60C2:2 is fixed (const) at `exp`, as on an Elmo drive.
fn fixed_exponent(exp: i8) -> impl Fn(&mut DriveDevice) {
    move |d: &mut DriveDevice| {
        d.device_mut().od_mut().insert(
            obj::INTERPOLATION_PERIOD,
            2,
            Entry::constant(Value::I8(exp)),
        );
    }
}

/// The shipped EDS with 0x60C2sub2 read-only at `default`.
fn eds_with_read_only_exponent(default: i8) -> String {
    let from = "[60C2sub2]\r\nParameterName=Interpolation time index\r\nDataType=0x0002\r\nAccessType=rw\r\nDefaultValue=-3\r\n";
    let text = emu_eds_text();
    assert!(text.contains(from));
    text.replace(
        from,
        &format!("[60C2sub2]\r\nParameterName=Interpolation time index\r\nDataType=0x0002\r\nAccessType=ro\r\nDefaultValue={default}\r\n"),
    )
}

#[test]
fn a_vendor_style_eds_parses_with_identity_objects_types_and_limits() {
    let d = DeviceDescription::from_file(Path::new(VENDOR_EDS)).expect("parses");
    let id = d.identity();
    assert_eq!(id.vendor, Some(0x9A));
    assert_eq!(id.product, Some(0x0003_0924));
    assert_eq!(id.revision, Some(0x0002_0011));
    assert_eq!(id.device_type, Some(0x0002_0192));
    assert_eq!(id.supported_modes, Some(0x3ED));
    assert_eq!(d.device_info.product_name, "EXD-402 servo");
    assert_eq!(
        d.device_info.baud_rates_kbit,
        [50, 125, 250, 500, 800, 1000]
    );
    assert_eq!(
        d.objects.len(),
        26,
        "3 mandatory + 22 optional + 1 manufacturer"
    );
    let cur = d.sub(0x30D1, 1).expect("manufacturer current object");
    assert_eq!((cur.data_type, cur.pdo_mapping), (EdsType::I32, true));
    assert_eq!(d.objects[&0x1016].object_type, ObjectType::Array);
    assert_eq!(d.sub(0x60C2, 2).map(|s| s.access), Some(AccessType::Ro));
    assert_eq!(d.sub(0x6040, 0).map(|s| s.access), Some(AccessType::Rww));
    assert_eq!(d.int_value(0x60C2, 2, 1), Some(-3));
    assert_eq!(d.int_value(0x6075, 0, 1), Some(4096), "010000 is octal");
    assert_eq!(d.int_value(0x1800, 1, 9), Some(0x189));
    assert_eq!(d.int_value(0x6064, 0, 1), None, "no DefaultValue");
    assert!(d.sub(0x6062, 0).is_none());
    let s = d.sub(0x1017, 0).expect("1017");
    assert_eq!(
        (
            s.low_limit.as_ref().and_then(|v| v.int()),
            s.high_limit.as_ref().and_then(|v| v.int())
        ),
        (Some(0), Some(0xFFFF))
    );
    // What clampd needs of a drive, against this one (with the daemon's master heartbeat, so
    // 0x1016, 0x6007 and 0x605A are written too): everything is there, writable, in range.
    let config = MasterConfig {
        master_heartbeat: Some(can_protocol::master::MasterHeartbeat {
            node: NodeId::new(127).unwrap(),
            period: Duration::from_millis(20),
            consumer_time: Duration::from_millis(200),
            abort_connection_option: 3,
            quick_stop_option: 6,
        }),
        ..MasterConfig::default()
    };
    let issues = can_protocol::master::description_issues(&config, &d, NodeId::new(3).unwrap());
    assert!(issues.is_empty(), "{issues:?}");
    assert_eq!(
        d.check_drive(&drive_object_uses(&config)),
        Vec::new(),
        "and its objects for the uses alone"
    );
}

#[test]
fn the_master_uses_list_names_the_objects_written_read_and_mapped() {
    let uses = drive_object_uses(&MasterConfig::default());
    let how = |i, s| uses.iter().find(|u| u.0 == i && u.1 == s).map(|u| u.2);
    assert_eq!(how(0x6060, 0), Some(ObjectUse::Write));
    assert_eq!(how(0x60C2, 2), Some(ObjectUse::WriteIfWritable));
    assert_eq!(how(0x1600, 1), Some(ObjectUse::Write));
    assert_eq!(how(0x6075, 0), Some(ObjectUse::Read));
    assert_eq!(how(0x1018, 2), Some(ObjectUse::Read));
    assert_eq!(how(0x6078, 0), Some(ObjectUse::Tpdo));
    assert_eq!(how(0x6040, 0), Some(ObjectUse::Rpdo));
    assert_eq!(how(0x607A, 0), Some(ObjectUse::Rpdo), "probed, then mapped");
    assert_eq!(how(0x6062, 0), None, "probed only where present");
}

#[test]
fn a_drive_whose_product_code_differs_fails_before_any_write_and_is_never_started() {
    let wrong = [EMU_IDENTITY[0], 0x0000_0403, 1, 0];
    let o = bring_up(
        wrong,
        Some(description(&emu_eds_text())),
        Duration::from_millis(1),
        |_| {},
    );
    assert_eq!(o.phase, NodePhase::Failed);
    assert_eq!(
        o.errors,
        vec![Error::DeviceMismatch {
            node: NodeId::new(3).unwrap(),
            joint: "left_j3".into(),
            index: 0x1018,
            sub: 2,
            object: "product code",
            expected: 0x402,
            actual: 0x403,
            file: "test.eds".into(),
        }]
    );
    assert_eq!(
        o.errors[0].to_string(),
        "node 3 (joint left_j3): 1018:02 (product code) reads 0x00000403, expected 0x00000402 by test.eds"
    );
    assert_eq!(o.errors[0].joint(), Some("left_j3"));
    assert!(!o.any_download(), "no SDO write reached the wrong device");
    assert!(!o.started(), "never started, never sent an RPDO");
    assert_eq!(o.uploads_of(0x1018, 2), 1);
    // The same device without a description is brought up: the identity check refused it.
    let plain = bring_up(wrong, None, Duration::from_millis(1), |_| {});
    assert_eq!(plain.phase, NodePhase::Operational, "{:?}", plain.errors);
}

#[test]
fn a_major_revision_other_than_the_described_one_is_refused_a_minor_one_is_not() {
    let eds = description(
        &emu_eds_text().replace("RevisionNumber=0x00000001", "RevisionNumber=0x00010001"),
    );
    let minor = bring_up(
        [0xC1A, 0x402, 0x0001_0007, 0],
        Some(eds.clone()),
        Duration::from_millis(1),
        |_| {},
    );
    let major = bring_up(
        [0xC1A, 0x402, 0x0002_0001, 0],
        Some(eds),
        Duration::from_millis(1),
        |_| {},
    );
    // The revision read is 0x1018:3 of the device, which the description's 0x1018sub3 still
    // names 0x00000001: the DeviceInfo RevisionNumber is what counts.
    assert_eq!(minor.phase, NodePhase::Operational, "{:?}", minor.errors);
    assert_eq!(major.phase, NodePhase::Failed);
    assert!(
        matches!(
            &major.errors[..],
            [Error::DeviceMismatch {
                index: 0x1018,
                sub: 3,
                expected: 0x0001_0001,
                actual: 0x0002_0001,
                ..
            }]
        ),
        "{:?}",
        major.errors
    );
}

#[test]
fn a_read_only_interpolation_exponent_is_never_written_and_the_drive_comes_up() {
    let o = bring_up(
        EMU_IDENTITY,
        Some(description(&eds_with_read_only_exponent(-3))),
        Duration::from_millis(1),
        fixed_exponent(-3),
    );
    assert!(o.errors.is_empty(), "{:?}", o.errors);
    assert_eq!(o.phase, NodePhase::Operational);
    assert_eq!(o.downloads_to(0x60C2, 2), 0, "0x60C2:2 is read-only");
    assert_eq!(o.uploads_of(0x60C2, 2), 1, "read and compared instead");
    assert_eq!(o.downloads_to(0x60C2, 1), 1, "the writable sub is written");
    assert_eq!(o.uploads_of(0x1000, 0), 1);
    assert_eq!(o.uploads_of(0x6502, 0), 1);
    // The same drive under the built-in profile: the write is sent and refused.
    let plain = bring_up(
        EMU_IDENTITY,
        None,
        Duration::from_millis(1),
        fixed_exponent(-3),
    );
    assert_eq!(plain.downloads_to(0x60C2, 2), 1);
    assert_eq!(plain.phase, NodePhase::Failed);
    assert!(
        matches!(
            &plain.errors[..],
            [Error::SdoAbort {
                index: 0x60C2,
                sub: 2,
                ..
            }]
        ),
        "{:?}",
        plain.errors
    );
}

#[test]
fn the_free_interpolation_sub_is_chosen_around_a_fixed_exponent_and_a_wrong_one_is_refused() {
    // Fixed at 10^-4 s: a 1 ms cycle is 10 × 10^-4 s, written to sub1 only.
    let o = bring_up(
        EMU_IDENTITY,
        Some(description(&eds_with_read_only_exponent(-4))),
        Duration::from_millis(1),
        fixed_exponent(-4),
    );
    assert!(o.errors.is_empty(), "{:?}", o.errors);
    assert_eq!(o.phase, NodePhase::Operational);
    assert_eq!(o.downloads_to(0x60C2, 2), 0);
    let sub1: Vec<u8> = o
        .sent
        .iter()
        .filter(|f| f.id().raw() == 0x603 && f.data()[0] & 0xE0 == 0x20)
        .filter(|f| f.data()[1..4] == [0xC2, 0x60, 1])
        .map(|f| f.data()[4])
        .collect();
    assert_eq!(sub1, [10]);
    // The description says 10^-3 s but the drive runs 10^-4 s: the read-back names both.
    let o = bring_up(
        EMU_IDENTITY,
        Some(description(&eds_with_read_only_exponent(-3))),
        Duration::from_millis(1),
        fixed_exponent(-4),
    );
    assert_eq!(o.phase, NodePhase::Failed);
    assert!(
        matches!(
            &o.errors[..],
            [Error::ReadBackMismatch {
                index: 0x60C2,
                sub: 2,
                expected: -3,
                actual: -4,
                ..
            }]
        ),
        "{:?}",
        o.errors
    );
    assert_eq!(o.downloads_to(0x60C2, 2), 0);
}

#[test]
fn a_description_that_forbids_a_needed_write_refuses_the_drive_before_the_bring_up() {
    let text = emu_eds_text().replace(
        "[6060]\r\nParameterName=Modes of operation\r\nObjectType=0x7\r\nDataType=0x0002\r\nAccessType=rw",
        "[6060]\r\nParameterName=Modes of operation\r\nObjectType=0x7\r\nDataType=0x0002\r\nAccessType=ro",
    );
    let bus = MemoryBus::new("can1");
    let mut m = BusMaster::new(bus.attach(), MasterConfig::default());
    let e = m
        .add_described_drive(
            DriveSpec {
                joint: "left_j3".into(),
                node: NodeId::new(3).unwrap(),
                units: JointUnits::default(),
            },
            Some(description(&text)),
        )
        .expect_err("0x6060 read-only");
    assert_eq!(
        e.to_string(),
        "test.eds: object 6060:00: modes of operation: written at bring-up but AccessType=ro"
    );
    assert_eq!(m.drive_count(), 0);
}

#[test]
fn a_written_value_outside_the_described_limits_or_of_another_size_is_refused() {
    let eds = emu_eds_text();
    let config = MasterConfig {
        master_heartbeat: Some(can_protocol::master::MasterHeartbeat {
            node: NodeId::new(127).unwrap(),
            period: Duration::from_millis(20),
            consumer_time: Duration::from_millis(200),
            abort_connection_option: 3,
            quick_stop_option: 6,
        }),
        ..MasterConfig::default()
    };
    let node = NodeId::new(3).unwrap();
    let issues = |text: &str| {
        can_protocol::master::description_issues(&config, &description(text), node)
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
    };
    assert_eq!(
        issues(&eds),
        Vec::<String>::new(),
        "the shipped EDS allows 3 and 6"
    );
    // A drive whose quick stop option codes end at 4 (no "stay in quick stop").
    let low = eds.replace(
        "DefaultValue=6\r\nPDOMapping=0\r\nLowLimit=0\r\nHighLimit=8",
        "DefaultValue=2\r\nPDOMapping=0\r\nLowLimit=-1\r\nHighLimit=4",
    );
    assert_ne!(low, eds);
    assert_eq!(
        issues(&low),
        [
            "object 605A:00: quick stop option code: bring-up writes 6, outside LowLimit..HighLimit -1..4"
        ]
    );
    // A vendor whose producer heartbeat time is UNSIGNED32: the 2-byte write would be aborted.
    let wide = eds.replace(
        "[1017]\r\nParameterName=Producer heartbeat time\r\nObjectType=0x7\r\nDataType=0x0006",
        "[1017]\r\nParameterName=Producer heartbeat time\r\nObjectType=0x7\r\nDataType=0x0007",
    );
    assert_ne!(wide, eds);
    assert_eq!(
        issues(&wide),
        [
            "object 1017:00: producer heartbeat time: written as 2 bytes at bring-up but DataType=UNSIGNED32"
        ]
    );
}

/// A drive whose TPDO2 is on out of the box (as EPOS4 ships TPDO2..4: here TPDO2 = 0x283, every
/// SYNC, velocity actual 0x606C), and a device that has no PDO 4 at all.
fn vendor_default_tpdo2(with_pdo4: bool) -> impl Fn(&mut DriveDevice) {
    move |d: &mut DriveDevice| {
        let od = d.device_mut().od_mut();
        od.set(0x1801, 1, Value::U32(0x283)).expect("0x1801:1");
        od.set(0x1801, 2, Value::U8(1)).expect("0x1801:2");
        od.set(0x1A01, 0, Value::U8(0)).expect("0x1A01:0");
        od.set(0x1A01, 1, Value::U32(0x606C_0020))
            .expect("0x1A01:1");
        od.set(0x1A01, 0, Value::U8(1)).expect("0x1A01:0");
        if !with_pdo4 {
            for index in [0x1403u16, 0x1603, 0x1803, 0x1A03] {
                let subs: Vec<u8> = od
                    .iter()
                    .filter(|((i, _), _)| *i == index)
                    .map(|((_, s), _)| s)
                    .collect();
                for s in subs {
                    let _ = od.remove(index, s);
                }
            }
        }
    }
}

/// Issue 15 item 2 (unused PDOs disabled): the bring-up writes RPDO2..4 and TPDO2..4 not valid
/// (bit 31 of sub 1), so a vendor's default TPDO on SYNC does not load the bus; a drive that lacks
/// a PDO aborts that write and still comes up; a described drive is not sent a PDO its EDS lacks.
#[test]
fn a_vendors_default_tpdo2_is_disabled_at_bring_up_and_a_missing_pdo4_is_no_failure() {
    // The check can fail: this drive does send TPDO2 on SYNC before the bring-up touches it.
    let mut before = DriveDevice::new(NodeId::new(3).unwrap(), DeviceConfig::default(), 5000);
    vendor_default_tpdo2(true)(&mut before);
    before.device_mut().mark_defaults();
    before.start(Instant::ZERO);
    let _ = before.on_frame(
        &Frame::new(can_protocol::CanId::new(0).unwrap(), &[0x01, 3]).unwrap(),
        Instant::ZERO,
    );
    while before.poll_transmit().is_some() {}
    before.process_sync();
    let mut ids = Vec::new();
    while let Some(f) = before.poll_transmit() {
        ids.push(f.id().raw());
    }
    assert!(
        ids.contains(&0x283),
        "the vendor default sends TPDO2 on SYNC: {ids:03x?}"
    );

    for (with_pdo4, described) in [(true, false), (false, false), (true, true)] {
        let d = described.then(|| description(&emu_eds_text()));
        let o = bring_up(
            EMU_IDENTITY,
            d,
            Duration::from_millis(1),
            vendor_default_tpdo2(with_pdo4),
        );
        let what = format!("PDO 4 present {with_pdo4}, described {described}");
        assert!(o.errors.is_empty(), "{what}: {:?}", o.errors);
        assert_eq!(o.phase, NodePhase::Operational, "{what}");
        for index in [0x1401u16, 0x1402, 0x1403, 0x1801, 0x1802, 0x1803] {
            assert_eq!(
                o.downloads_to(index, 1),
                1,
                "{what}: {index:#06x}:01 written"
            );
        }
        // The disabling writes carry the default COB-ID with bit 31 set.
        let tpdo2 = o
            .sent
            .iter()
            .find(|f| {
                f.id().raw() == 0x603
                    && f.data()[0] & 0xE0 == 0x20
                    && f.data()[1..4] == [0x01, 0x18, 1]
            })
            .expect("the 0x1801:01 download");
        assert_eq!(
            u32::from_le_bytes([
                tpdo2.data()[4],
                tpdo2.data()[5],
                tpdo2.data()[6],
                tpdo2.data()[7]
            ]),
            0x8000_0283,
            "{what}"
        );
        // On a SYNC after the bring-up: TPDO1, and no TPDO2.
        assert!(
            o.after_sync.contains(&0x183),
            "{what}: {:03x?}",
            o.after_sync
        );
        assert!(
            !o.after_sync.contains(&0x283),
            "{what}: {:03x?}",
            o.after_sync
        );
    }
    // A description without PDO 4: its PDO 4 is not written at all.
    let text = emu_eds_text();
    let without = strip_objects(&text, &["1403", "1603", "1803", "1A03"]);
    let o = bring_up(
        EMU_IDENTITY,
        Some(description(&without)),
        Duration::from_millis(1),
        vendor_default_tpdo2(false),
    );
    assert!(o.errors.is_empty(), "{:?}", o.errors);
    assert_eq!(o.phase, NodePhase::Operational);
    assert_eq!(
        o.downloads_to(0x1803, 1),
        0,
        "not in the EDS: never written"
    );
    assert_eq!(
        o.downloads_to(0x1403, 1),
        0,
        "not in the EDS: never written"
    );
    assert_eq!(o.downloads_to(0x1802, 1), 1);
}

/// `text` without the object sections `names` (and their subs); the object lists renumbered
/// without them.
fn strip_objects(text: &str, names: &[&str]) -> String {
    let gone = |index: &str| {
        names.iter().any(|n| {
            index
                .trim()
                .trim_start_matches("0x")
                .trim_start_matches("0X")
                .eq_ignore_ascii_case(n)
        })
    };
    let mut out = String::new();
    let mut skip = false;
    let mut list: Option<Vec<String>> = None;
    let flush = |list: &mut Option<Vec<String>>, out: &mut String| {
        if let Some(items) = list.take() {
            out.push_str(&format!("SupportedObjects={}\r\n", items.len()));
            for (k, item) in items.iter().enumerate() {
                out.push_str(&format!("{}={item}\r\n", k + 1));
            }
            out.push_str("\r\n");
        }
    };
    for line in text.split_inclusive('\n') {
        let t = line.trim();
        if let Some(sec) = t.strip_prefix('[').and_then(|x| x.strip_suffix(']')) {
            flush(&mut list, &mut out);
            let lower = sec.to_ascii_lowercase();
            skip = gone(lower.split("sub").next().unwrap_or(&lower));
            if lower.ends_with("objects") && lower != "dummyobjects" {
                out.push_str(line);
                list = Some(Vec::new());
                continue;
            }
        }
        if let Some(items) = list.as_mut() {
            if let Some((k, v)) = t.split_once('=')
                && k.trim().parse::<u32>().is_ok()
                && !gone(v)
            {
                items.push(v.trim().to_string());
            }
            continue;
        }
        if !skip {
            out.push_str(line);
        }
    }
    flush(&mut list, &mut out);
    out
}
