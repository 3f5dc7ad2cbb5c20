//! The checks `clampd check-config` and `clampd run` share: everything `clampd run` would
//! refuse before its first CAN frame, run before any frame is sent (so a bad file never gets as
//! far as NMT, SDO, enable and tare).
//!
//! [`check_file`] reads and validates the file ([`Config::load`]: bounded read, unknown keys,
//! every value against its range and the cross-checks), then [`check_machine`]:
//! - the URDF is loaded with the real loader (`dynamics`, with its size and depth bounds) and the
//!   dual-arm model built; the engine is then built on it exactly as `clampd run` builds it, over
//!   buses that carry no frame: every `[[joint]]` matched to a URDF joint, the units converted,
//!   the F/T sensor and pad frames and `controller.frames` resolved, the controller and its
//!   solvers set up;
//! - `ctl.group` resolved to a group id, the directories of `ctl.socket`, `telemetry.dir` and
//!   `logging.candump` checked;
//! - `rt.cpu` below the number of CPUs online;
//! - each `[[joint]] device` description read, parsed and checked for what the bring-up does
//!   with the drive (`check_devices`; docs/deploying.md).
//!
//! Every problem is reported (not the first), each as a [`ConfigIssue`] naming the key.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use can_protocol::{CanBus, Frame, Received};
use control::model::DualArmModel;

use crate::config::{Config, ConfigError, ConfigIssue, Issues};
use crate::engine::{Engine, WallPump};

/// A bus for the pre-flight engine: it counts what would have been sent and receives nothing.
#[derive(Debug)]
struct NoFrames {
    name: String,
    sent: Arc<AtomicUsize>,
}

impl CanBus for NoFrames {
    fn name(&self) -> &str {
        &self.name
    }

    fn send(&mut self, _frame: &Frame) -> can_protocol::Result<()> {
        self.sent.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    fn recv(&mut self, _timeout: Duration) -> can_protocol::Result<Option<Received>> {
        Ok(None)
    }
}

/// A configuration that passed every check, and the robot model built from its URDF.
#[derive(Debug)]
pub struct Checked {
    /// The validated configuration.
    pub config: Config,
    /// The dual-arm model of `config.urdf`.
    pub model: DualArmModel,
}

/// Reads, validates and checks `path` against this machine (see the module docs). The one
/// function `clampd check-config` and `clampd run` call.
pub fn check_file(path: &Path) -> Result<Checked, ConfigError> {
    let config = Config::load(path)?;
    check_machine(config, path)
}

/// The checks of a valid configuration against the files and the machine (see the module docs).
pub fn check_machine(config: Config, path: &Path) -> Result<Checked, ConfigError> {
    let mut is = Issues::default();
    let model = match DualArmModel::dual_arm_from_urdf_file(&config.urdf) {
        Ok(m) => Some(m),
        Err(e) => {
            is.push("urdf", config.urdf.display(), e.to_string());
            None
        }
    };
    check_devices(&config, &mut is);
    if let Some(m) = &model
        && is.0.is_empty()
    {
        check_engine(&config, m, &mut is);
    }
    check_ctl(&config, &mut is);
    check_dirs(&config, &mut is);
    check_cpu(&config, &mut is);
    match model {
        Some(model) if is.0.is_empty() => Ok(Checked { config, model }),
        _ => Err(ConfigError::Invalid {
            path: path.to_owned(),
            issues: is.0,
        }),
    }
}

/// Builds the engine as `clampd run` does, on buses that carry no frame.
fn check_engine(config: &Config, model: &DualArmModel, is: &mut Issues) {
    // Joints first, each by its key: the engine stops at the first.
    let names = model.joint_names();
    for (i, j) in config.joint.iter().enumerate() {
        if !names.iter().any(|n| n == &j.name) {
            is.push(
                format!("joint[{i}].name"),
                format!("{:?}", j.name),
                format!("no such joint in {}", config.urdf.display()),
            );
        }
    }
    for (key, frame) in [
        (
            "controller.frames.left_pad",
            &config.controller.frames.left_pad,
        ),
        (
            "controller.frames.right_pad",
            &config.controller.frames.right_pad,
        ),
    ] {
        if model.frame(frame).is_err() {
            is.push(
                key,
                format!("{frame:?}"),
                format!("no such link in {}", config.urdf.display()),
            );
        }
    }
    if !is.0.is_empty() {
        return;
    }
    let sent = Arc::new(AtomicUsize::new(0));
    let buses = config
        .bus
        .iter()
        .map(|b| NoFrames {
            name: b.name.clone(),
            sent: Arc::clone(&sent),
        })
        .collect();
    let built = Engine::new(
        config,
        config.controller.clone(),
        model.clone(),
        buses,
        WallPump::new(std::time::Instant::now()),
    );
    if let Err(e) = built {
        is.push(
            "urdf",
            config.urdf.display(),
            format!("the engine refuses it: {e}"),
        );
    }
    debug_assert_eq!(sent.load(Ordering::Relaxed), 0, "pre-flight sent a frame");
}

/// Each `[[joint]] device`: the file is read and parsed (CiA 306), then checked for what the
/// bring-up does with the drive ([`can_protocol::master::description_issues`]: every object it
/// writes present and writable, every object it reads or probes present and readable, the
/// PDO-mapped ones `PDOMapping=1`, 0x1000 a CiA 402 device, 0x6502 with cyclic synchronous
/// position, a vendor and product to check the device against, a fixed 0x60C2 that can make the
/// cycle), and a DCF's `[DeviceComissioning]` against the joint's node and bus, and the
/// description's bit rates against the bus's. Every problem is an issue of `joint[i].device`
/// naming the joint, the file and the object.
fn check_devices(config: &Config, is: &mut Issues) {
    let mcfg = crate::engine::EngineParams::from_config(config).master_config();
    // One file often serves many joints: read and check it once, naming all of them.
    let mut files: Vec<(&Path, Vec<usize>)> = Vec::new();
    for (i, j) in config.joint.iter().enumerate() {
        let Some(path) = j.device.as_deref() else {
            continue;
        };
        match files.iter_mut().find(|(p, _)| *p == path) {
            Some((_, js)) => js.push(i),
            None => files.push((path, vec![i])),
        }
    }
    for (path, joints) in files {
        let key = format!("joint[{}].device", joints[0]);
        let names: Vec<&str> = joints
            .iter()
            .map(|&i| config.joint[i].name.as_str())
            .collect();
        let who = if names.len() == 1 {
            format!("joint {}", names[0])
        } else {
            format!("joints {}", names.join(", "))
        };
        let d = match can_protocol::eds::DeviceDescription::from_file(path) {
            Ok(d) => d,
            Err(e) => {
                is.push(&key, path.display(), format!("{who}: {}", eds_reason(&e)));
                continue;
            }
        };
        let Ok(node) = can_protocol::NodeId::new(config.joint[joints[0]].node) else {
            continue;
        };
        for issue in can_protocol::master::description_issues(&mcfg, &d, node) {
            is.push(&key, path.display(), format!("{who}: {issue}"));
        }
        for &i in &joints {
            check_device_network(config, i, &d, path, is);
        }
    }
}

/// A description's read or parse error without the file, which the issue's value names:
/// `line 25: [DeviceInfo] VendorNumber: …`.
fn eds_reason(e: &can_protocol::Error) -> String {
    match e {
        can_protocol::Error::Eds {
            line,
            section,
            key,
            reason,
            ..
        } => {
            let mut s = String::new();
            if *line > 0 {
                s.push_str(&format!("line {line}: "));
            }
            if !section.is_empty() {
                s.push_str(&format!("[{section}] "));
            }
            if !key.is_empty() {
                s.push_str(&format!("{key}: "));
            }
            s.push_str(reason);
            s
        }
        other => other.to_string(),
    }
}

/// A description's network data against joint `i`'s: a DCF's `[DeviceComissioning]` node id
/// and bit rate, and the bit rates `[DeviceInfo]` marks supported.
fn check_device_network(
    config: &Config,
    i: usize,
    d: &can_protocol::eds::DeviceDescription,
    path: &Path,
    is: &mut Issues,
) {
    let j = &config.joint[i];
    let key = format!("joint[{i}].device");
    let bitrate_kbit = config
        .bus
        .iter()
        .find(|b| b.name == j.bus)
        .map(|b| b.bitrate / 1000);
    if let Some(c) = d.commissioning {
        if let Some(n) = c.node_id.filter(|&n| n != j.node) {
            is.push(
                &key,
                path.display(),
                format!(
                    "joint {}: the DCF's [DeviceComissioning] NodeID is {n}, the joint's node is {}",
                    j.name, j.node
                ),
            );
        }
        if let (Some(b), Some(want)) = (c.baudrate_kbit, bitrate_kbit)
            && b != want
        {
            is.push(
                &key,
                path.display(),
                format!(
                    "joint {}: the DCF's [DeviceComissioning] Baudrate is {b} kbit/s, bus {} runs {want} kbit/s",
                    j.name, j.bus
                ),
            );
        }
    }
    let rates = &d.device_info.baud_rates_kbit;
    if let Some(want) = bitrate_kbit
        && !rates.is_empty()
        && !rates.contains(&want)
    {
        is.push(
            &key,
            path.display(),
            format!(
                "joint {}: [DeviceInfo] marks {rates:?} kbit/s supported, not the {want} kbit/s of bus {}",
                j.name, j.bus
            ),
        );
    }
}

fn check_ctl(config: &Config, is: &mut Issues) {
    if let Err(e) = crate::ctl::AccessPolicy::for_group(&config.ctl.group) {
        is.push(
            "ctl.group",
            format!("{:?}", config.ctl.group),
            e.to_string(),
        );
    }
    dir_of("ctl.socket", &config.ctl.socket, is);
}

/// The directory a file will be created in must exist.
fn dir_of(key: &str, file: &Path, is: &mut Issues) {
    let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) else {
        return;
    };
    if !dir.is_dir() {
        is.push(
            key,
            file.display(),
            format!("the directory {} does not exist", dir.display()),
        );
    }
}

fn check_dirs(config: &Config, is: &mut Issues) {
    let t = &config.telemetry.dir;
    if t.exists() && !t.is_dir() {
        is.push(
            "telemetry.dir",
            t.display(),
            "exists and is not a directory",
        );
    } else if !t.exists() {
        // The recorder creates the directory itself; its parent must exist.
        dir_of("telemetry.dir", t, is);
    }
    if let Some(c) = &config.logging.candump {
        dir_of("logging.candump", c, is);
    }
    if let Some(d) = &config.logging.candump_ring_dir
        && config.logging.candump_ring_s > 0.0
        && !d.is_dir()
    {
        is.push(
            "logging.candump_ring_dir",
            d.display(),
            "is not an existing directory",
        );
    }
}

/// The CPUs online (`/sys/devices/system/cpu/online`, e.g. `0-3,6`); `None` if unknown.
pub fn cpus_online() -> Option<Vec<usize>> {
    let text = std::fs::read_to_string("/sys/devices/system/cpu/online").ok()?;
    let mut cpus = Vec::new();
    for part in text.trim().split(',') {
        let (a, b) = part.split_once('-').unwrap_or((part, part));
        let (a, b): (usize, usize) = (a.parse().ok()?, b.parse().ok()?);
        if b < a || b > 1 << 16 {
            return None;
        }
        cpus.extend(a..=b);
    }
    Some(cpus)
}

fn check_cpu(config: &Config, is: &mut Issues) {
    if let Some(cpu) = config.rt.cpu {
        let online = cpus_online().unwrap_or_else(|| {
            (0..std::thread::available_parallelism().map_or(1, usize::from)).collect()
        });
        if !online.contains(&cpu) {
            is.push(
                "rt.cpu",
                cpu,
                format!(
                    "is not a CPU online on this machine ({} online, highest {})",
                    online.len(),
                    online.iter().max().copied().unwrap_or(0)
                ),
            );
        }
    }
}

/// The issues of an error, or the error itself as one issue (`key` `(file)`), for callers that
/// list them.
pub fn issues_of(e: &ConfigError) -> Vec<ConfigIssue> {
    if e.issues().is_empty() {
        vec![ConfigIssue {
            key: "(file)".to_owned(),
            value: String::new(),
            reason: e.to_string(),
        }]
    } else {
        e.issues().to_vec()
    }
}
