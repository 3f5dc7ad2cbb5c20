//! The shipped description of the emulated drive, `config/devices/clampd-emu-drive.eds`, is the
//! emulator's object dictionary: every object of every emulated drive is in the file with the
//! same access, data type, PDO mapping, limits and default, and the file has no object the
//! drives lack. The defaults that are the emulator's per-joint settings (0x1008 the joint's name,
//! 0x1017 its heartbeat, 0x6075 the joint's rated current) are compared with those settings.

use std::path::Path;

use can_protocol::eds::{DeviceDescription, EdsValue};
use can_protocol::od::{ObjectDictionary, Value};
use vcan_tests::emulator::{DriveVariant, Emulator, EmulatorConfig, Topology};
use vcan_tests::physics::setup::{DEFAULT_URDF, default_box_pose, load_robot, world_at_box};
use vcan_tests::physics::{NJ, WorldParams};

const EDS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../config/devices/clampd-emu-drive.eds"
);

/// The differences between a drive's dictionary on `node` and a description; `instance` gives
/// the expected value of the per-joint defaults (0x1008, 0x1017, 0x6075).
fn differences(
    od: &ObjectDictionary,
    node: u8,
    d: &DeviceDescription,
    instance: &dyn Fn(u16, u8) -> Option<Value>,
) -> Vec<String> {
    let mut out = Vec::new();
    for ((index, sub), e) in od.iter() {
        let at = format!("{index:04X}:{sub:02X}");
        let Some(s) = d.sub(index, sub) else {
            out.push(format!("{at}: in the emulator, not in the description"));
            continue;
        };
        if s.access.od_access() != e.access {
            out.push(format!(
                "{at}: access {:?} in the emulator, AccessType={} in the description",
                e.access,
                s.access.name()
            ));
        }
        if s.data_type.od_type() != Some(e.value.data_type()) {
            out.push(format!(
                "{at}: {} in the emulator, DataType {} in the description",
                e.value.data_type().name(),
                s.data_type.name()
            ));
        }
        if s.pdo_mapping != e.pdo_mappable {
            out.push(format!(
                "{at}: mappable {} in the emulator, PDOMapping={} in the description",
                e.pdo_mappable,
                u8::from(s.pdo_mapping)
            ));
        }
        // A per-joint default: the emulator's value must be the joint's setting; the
        // description's default is the unconfigured one.
        if let Some(v) = instance(index, sub) {
            if e.value != v {
                out.push(format!(
                    "{at}: {:?} in the emulator, {v:?} from the joint's setting",
                    e.value
                ));
            }
        } else {
            let default = s.default.as_ref();
            let same = match (&e.value, default) {
                (Value::Str(a), Some(EdsValue::Text(b))) => a == b,
                (v, Some(dv)) => v.as_i64().map(i128::from) == dv.int_for(node),
                (_, None) => false,
            };
            if !same {
                out.push(format!(
                    "{at}: default {:?} in the emulator, DefaultValue {default:?} in the description",
                    e.value
                ));
            }
        }
        let limits = (
            s.low_limit.as_ref().and_then(|v| v.int()),
            s.high_limit.as_ref().and_then(|v| v.int()),
        );
        // The values an SDO write may set: a range, or an allowed set without gaps (0x6007
        // 0..=3, 0x605A 0..=8; 0x6060's {0, 8} is no range and has no limits).
        let contiguous = e.allowed.and_then(|a| {
            let (lo, hi) = (*a.iter().min()?, *a.iter().max()?);
            (a.len() as i64 == hi - lo + 1).then_some((lo, hi))
        });
        let range = e
            .range
            .or(contiguous)
            .map(|(lo, hi)| (Some(i128::from(lo)), Some(i128::from(hi))));
        if limits != range.unwrap_or((None, None)) {
            out.push(format!(
                "{at}: range {:?} in the emulator, LowLimit/HighLimit {limits:?} in the description",
                e.range
            ));
        }
    }
    for (&index, o) in &d.objects {
        for &sub in o.subs.keys() {
            if od.entry(index, sub).is_none() {
                out.push(format!(
                    "{index:04X}:{sub:02X}: in the description, not in the emulator"
                ));
            }
        }
    }
    out
}

fn emulator() -> Emulator<can_protocol::MemoryPort> {
    emulator_with(EmulatorConfig::default())
}

fn emulator_with(config: EmulatorConfig) -> Emulator<can_protocol::MemoryPort> {
    let robot = load_robot(DEFAULT_URDF).expect("robot");
    let world =
        world_at_box(&robot, WorldParams::default(), &default_box_pose(), 0.05).expect("world");
    let topo = Topology::default();
    let buses: Vec<can_protocol::MemoryBus> = (0..topo.bus_count)
        .map(|i| can_protocol::MemoryBus::new(&format!("can{i}")))
        .collect();
    Emulator::new(buses.iter().map(|b| b.attach()).collect(), world, config).expect("emulator")
}

/// Checks every emulated drive against the text of a description.
fn check_all(emu: &Emulator<can_protocol::MemoryPort>, text: &str) -> Vec<String> {
    let d = DeviceDescription::parse(text, EDS).expect("the description parses");
    let names = emu.world().model().joint_names().to_vec();
    let heartbeat = emu.config().heartbeat_ms;
    let mut out = Vec::new();
    assert_eq!(names.len(), NJ);
    for (j, name) in names.iter().enumerate() {
        let dev = emu.drive(j).expect("drive");
        let rated = emu.joint_units(j).expect("units").rated_current_ma;
        let instance = |index: u16, sub: u8| match (index, sub) {
            (0x1008, 0) => Some(Value::Str(format!("emulated drive {name}"))),
            (0x1017, 0) => Some(Value::U16(heartbeat)),
            (0x6075, 0) => Some(Value::U32(rated)),
            _ => None,
        };
        let node = dev.device().node().raw();
        let od = dev.device().od();
        out.extend(
            differences(od, node, &d, &instance)
                .into_iter()
                .map(|e| format!("joint {j} (node {node}): {e}")),
        );
    }
    out
}

#[test]
fn the_shipped_eds_is_the_emulated_drives_object_dictionary() {
    let emu = emulator();
    let text = std::fs::read_to_string(Path::new(EDS)).expect("read the EDS");
    let diffs = check_all(&emu, &text);
    assert!(diffs.is_empty(), "{}", diffs.join("\n"));
    // The file as `clampd check-config` reads it names the emulator's identity.
    let d = DeviceDescription::from_file(Path::new(EDS)).expect("from_file");
    let id = d.identity();
    let dev = emu.drive(0).expect("drive").device();
    let ident = &dev.config().identity;
    assert_eq!(
        (id.vendor, id.product, id.revision),
        (Some(ident[0]), Some(ident[1]), Some(ident[2]))
    );
    assert_eq!(id.device_type, Some(dev.config().device_type));
}

/// Issue 15 item 5: the Elmo-like drive model and its description `elmo-like-drive.eds` agree
/// the same way, on every joint, and the file names the variant's identity (so a joint whose
/// `device` names it gets that model in the simulation).
#[test]
fn the_elmo_like_eds_is_the_elmo_like_drives_object_dictionary() {
    const ELMO: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/devices/elmo-like-drive.eds"
    );
    let emu = emulator_with(EmulatorConfig {
        variants: [DriveVariant::ElmoLike; NJ],
        ..EmulatorConfig::default()
    });
    let text = std::fs::read_to_string(Path::new(ELMO)).expect("read the EDS");
    let diffs = check_all(&emu, &text);
    assert!(diffs.is_empty(), "{}", diffs.join("\n"));
    let d = DeviceDescription::from_file(Path::new(ELMO)).expect("from_file");
    let id = d.identity();
    assert_eq!(
        DriveVariant::from_identity(id.vendor, id.product),
        Some(DriveVariant::ElmoLike)
    );
    // What makes it another drive: no 0x6062, a fixed exponent, TPDO2 on.
    let od = emu.drive(0).expect("drive").device().od();
    assert!(od.entry(0x6062, 0).is_none());
    assert!(!od.entry(0x60C2, 2).expect("60C2:2").access.writable());
    assert_eq!(od.get_u32(0x1801, 1), Some(0x281));
    // And the clampd drive's file does not describe it.
    let clampd = std::fs::read_to_string(Path::new(EDS)).expect("read the EDS");
    assert!(!check_all(&emu, &clampd).is_empty());
}

/// The comparison finds each kind of difference (so the test above can fail).
#[test]
fn a_description_that_differs_from_the_emulator_is_told_apart() {
    let emu = emulator();
    let text = std::fs::read_to_string(Path::new(EDS)).expect("read the EDS");
    let swap = |from: &str, to: &str| {
        assert!(text.contains(from), "{from:?} not in the EDS");
        text.replacen(from, to, 1)
    };
    for (tampered, needle) in [
        (
            swap(
                "[6041]\r\nParameterName=Statusword\r\nObjectType=0x7\r\nDataType=0x0006\r\nAccessType=ro",
                "[6041]\r\nParameterName=Statusword\r\nObjectType=0x7\r\nDataType=0x0006\r\nAccessType=rw",
            ),
            "6041:00: access Ro in the emulator, AccessType=rw",
        ),
        (
            swap(
                "AccessType=ro\r\nDefaultValue=0x00000080",
                "AccessType=ro\r\nDefaultValue=0x00000088",
            ),
            "6502:00: default U32(128)",
        ),
        (
            swap(
                "[60C2sub2]\r\nParameterName=Interpolation time index\r\nDataType=0x0002",
                "[60C2sub2]\r\nParameterName=Interpolation time index\r\nDataType=0x0003",
            ),
            "60C2:02: INTEGER8 in the emulator, DataType INTEGER16",
        ),
        (
            swap("[6502]", "[6502]").replace(
                "[6502]",
                "[2000]\r\nDataType=0x0007\r\nAccessType=rw\r\nDefaultValue=0\r\n\r\n[6502]",
            ),
            "2000:00: in the description, not in the emulator",
        ),
    ] {
        let diffs = check_all(&emu, &tampered);
        assert!(
            diffs.iter().any(|d| d.contains(needle)),
            "{needle:?} not among {diffs:#?}"
        );
    }
}
