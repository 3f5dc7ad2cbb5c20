//! HIL interop: a third-party CANopen device (python-canopen's `LocalNode`, started from
//! `vcan_tests/hil/canopen_node.py`) on vcan4, driven over real SocketCAN with CiA 301 frames
//! built here byte by byte, so both sides' framing is checked against each other.
//! Run with `scripts/hil.sh` (it installs `canopen` and `python-can` when missing).

mod hil_support;

use hil_support::{FRAME_DEADLINE, key, open, recv_until, std_frame};
use socketcan::{CanFrame, CanSocket, EmbeddedFrame, Id, Socket};
use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

const BUS: &str = "vcan4";
const NODE: u16 = 0x21;
const SDO_REQUEST: u16 = 0x600 + NODE;
const SDO_RESPONSE: u16 = 0x580 + NODE;
const HEARTBEAT: u16 = 0x700 + NODE;

/// Python's interpreter start and `import canopen` take seconds under TCG: a failure bound.
const STARTUP_DEADLINE: Duration = Duration::from_secs(180);

/// The python device, killed on drop.
struct PythonNode {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: mpsc::Receiver<String>,
}

impl PythonNode {
    fn start(iface: &str, node: u16) -> Self {
        let python = std::env::var("CLAMPD_HIL_PYTHON").unwrap_or_else(|_| "python3".to_owned());
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/hil/canopen_node.py");
        let mut child = Command::new(&python)
            .arg(script)
            .arg(iface)
            .arg(node.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {python} {script}: {e}"));
        let stdout = child.stdout.take().expect("python stdout");
        let stdin = child.stdin.take();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let node = Self {
            child,
            stdin,
            lines,
        };
        let first = node.line(STARTUP_DEADLINE, "ready");
        assert_eq!(
            first, "ready",
            "python canopen node did not start (is `canopen` installed? scripts/hil.sh installs it)"
        );
        node
    }

    fn line(&self, deadline: Duration, what: &str) -> String {
        self.lines.recv_timeout(deadline).unwrap_or_else(|_| {
            panic!("python canopen node printed no {what:?} line within {deadline:?}")
        })
    }

    /// Closes stdin (the script's signal to stop) and waits for a clean exit.
    fn stop(mut self) {
        drop(self.stdin.take());
        let status = self.child.wait().expect("wait for python");
        assert!(status.success(), "python canopen node exited with {status}");
    }
}

impl Drop for PythonNode {
    fn drop(&mut self) {
        if self.stdin.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn is_id(frame: &CanFrame, id: u16) -> bool {
    matches!(frame.id(), Id::Standard(s) if s.as_raw() == id)
}

/// Sends an 8-byte SDO request and returns the node's 8-byte response.
fn sdo(sock: &CanSocket, request: [u8; 8]) -> [u8; 8] {
    sock.write_frame(&std_frame(SDO_REQUEST, &request))
        .expect("send SDO request");
    let (resp, _) = recv_until(sock, FRAME_DEADLINE, "SDO response", |f| {
        is_id(f, SDO_RESPONSE)
    });
    let data = resp.data();
    assert_eq!(data.len(), 8, "SDO responses are 8 bytes (CiA 301)");
    data.try_into().expect("8 bytes")
}

fn upload_request(index: u16, sub: u8) -> [u8; 8] {
    let [lo, hi] = index.to_le_bytes();
    [0x40, lo, hi, sub, 0, 0, 0, 0]
}

fn abort_code(resp: &[u8; 8]) -> Option<u32> {
    (resp[0] == 0x80).then(|| u32::from_le_bytes([resp[4], resp[5], resp[6], resp[7]]))
}

#[test]
fn python_canopen_node_answers_expedited_and_segmented_sdo_and_runs_nmt_and_heartbeat() {
    let sock = open(BUS);
    let node = PythonNode::start(BUS, NODE);

    // Boot-up: 0x700+node with the single byte 0x00, sent once when the node started.
    let (boot, _) = recv_until(&sock, FRAME_DEADLINE, "boot-up", |f| is_id(f, HEARTBEAT));
    assert_eq!(
        key(&boot),
        key(&std_frame(HEARTBEAT, &[0x00])),
        "boot-up message"
    );

    // Expedited upload of the 4-byte device type: 0x43 = expedited, size indicated, 4 bytes.
    let r = sdo(&sock, upload_request(0x1000, 0));
    assert_eq!(
        r,
        [0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00],
        "upload 0x1000"
    );

    // Expedited upload of a 2-byte value: 0x4B = 2 bytes, the other two undefined.
    let r = sdo(&sock, upload_request(0x2000, 0));
    assert_eq!(
        &r[..6],
        &[0x4B, 0x00, 0x20, 0x00, 0x34, 0x12],
        "upload 0x2000 default"
    );

    // Expedited download of 2 bytes (0x2B), confirmed with 0x60, then read back.
    let r = sdo(&sock, [0x2B, 0x00, 0x20, 0x00, 0xEF, 0xBE, 0, 0]);
    assert_eq!(
        &r[..4],
        &[0x60, 0x00, 0x20, 0x00],
        "download 0x2000 confirmed"
    );
    assert_eq!(node.line(FRAME_DEADLINE, "write"), "write 2000:00 efbe");
    let r = sdo(&sock, upload_request(0x2000, 0));
    assert_eq!(
        &r[..6],
        &[0x4B, 0x00, 0x20, 0x00, 0xEF, 0xBE],
        "0x2000 after download"
    );

    // A signed 4-byte value round-trips (0x23 = 4 bytes): -123456.
    let v = (-123_456i32).to_le_bytes();
    let r = sdo(&sock, [0x23, 0x01, 0x20, 0x00, v[0], v[1], v[2], v[3]]);
    assert_eq!(
        &r[..4],
        &[0x60, 0x01, 0x20, 0x00],
        "download 0x2001 confirmed"
    );
    assert_eq!(node.line(FRAME_DEADLINE, "write"), "write 2001:00 c01dfeff");
    let r = sdo(&sock, upload_request(0x2001, 0));
    assert_eq!(r[0], 0x43, "4-byte expedited upload");
    assert_eq!(i32::from_le_bytes([r[4], r[5], r[6], r[7]]), -123_456);

    // Aborts, with CiA 301 codes: object does not exist; write to a constant; wrong length.
    let r = sdo(&sock, upload_request(0x3000, 0));
    assert_eq!(&r[1..4], &[0x00, 0x30, 0x00], "abort names the object");
    assert_eq!(abort_code(&r), Some(0x0602_0000), "nonexistent object");
    let r = sdo(&sock, [0x23, 0x00, 0x10, 0x00, 1, 2, 3, 4]);
    assert_eq!(abort_code(&r), Some(0x0601_0002), "write to a const object");
    let r = sdo(&sock, [0x23, 0x00, 0x20, 0x00, 1, 2, 3, 4]);
    assert_eq!(
        abort_code(&r),
        Some(0x0607_0010),
        "4 bytes into an UNSIGNED16"
    );

    // Segmented upload of the 15-byte device name: initiate (0x41, size 15), then segments of
    // 7 bytes with alternating toggle bits; the last has c = 1 and n = unused bytes.
    let r = sdo(&sock, upload_request(0x1008, 0));
    assert_eq!(
        &r[..4],
        &[0x41, 0x08, 0x10, 0x00],
        "segmented upload initiated"
    );
    let size = u32::from_le_bytes([r[4], r[5], r[6], r[7]]) as usize;
    assert_eq!(size, "clampd-hil-node".len());
    let mut name = Vec::new();
    let mut toggle = 0u8;
    loop {
        let r = sdo(&sock, [0x60 | (toggle << 4), 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(
            r[0] & 0xE0,
            0x00,
            "upload segment response command (scs = 0)"
        );
        assert_eq!((r[0] >> 4) & 1, toggle, "toggle bit echoes the request");
        let unused = usize::from((r[0] >> 1) & 0x07);
        name.extend_from_slice(&r[1..8 - unused]);
        if r[0] & 1 == 1 {
            break;
        }
        toggle ^= 1;
        assert!(name.len() <= size, "more segments than the indicated size");
    }
    assert_eq!(String::from_utf8_lossy(&name), "clampd-hil-node");

    // Heartbeat: writing 0x1017 = 50 ms starts it in pre-operational (0x7F) ...
    let r = sdo(&sock, [0x2B, 0x17, 0x10, 0x00, 50, 0, 0, 0]);
    assert_eq!(
        &r[..4],
        &[0x60, 0x17, 0x10, 0x00],
        "download 0x1017 confirmed"
    );
    assert_eq!(node.line(FRAME_DEADLINE, "write"), "write 1017:00 3200");
    let (hb, _) = recv_until(&sock, FRAME_DEADLINE, "heartbeat", |f| is_id(f, HEARTBEAT));
    assert_eq!(hb.data(), &[0x7F], "heartbeat in pre-operational");
    // ... NMT start (0x000: [0x01, node]) makes it operational (0x05) ...
    sock.write_frame(&std_frame(0x000, &[0x01, NODE as u8]))
        .expect("send NMT start");
    recv_until(&sock, FRAME_DEADLINE, "operational heartbeat", |f| {
        is_id(f, HEARTBEAT) && f.data() == [0x05]
    });
    // ... an NMT stop addressed to another node changes nothing: after an SDO exchange (a barrier:
    // the node handles frames in arrival order and answers after it handled the NMT command),
    // the next heartbeat still says operational ...
    sock.write_frame(&std_frame(0x000, &[0x02, (NODE + 1) as u8]))
        .expect("send NMT stop to another node");
    sdo(&sock, upload_request(0x1000, 0));
    let (hb, _) = recv_until(&sock, FRAME_DEADLINE, "heartbeat", |f| is_id(f, HEARTBEAT));
    assert_eq!(
        hb.data(),
        &[0x05],
        "a stop for node {} stopped node {NODE}",
        NODE + 1
    );
    // ... and a broadcast stop (node 0) stops it (0x04).
    sock.write_frame(&std_frame(0x000, &[0x02, 0x00]))
        .expect("send NMT stop to all");
    let (stopped, _) = recv_until(&sock, FRAME_DEADLINE, "stopped heartbeat", |f| {
        is_id(f, HEARTBEAT) && f.data() != [0x05]
    });
    assert_eq!(stopped.data(), &[0x04], "heartbeat after broadcast stop");
    node.stop();
}

/// Issue 22 item 4: a third-party master accepts the emulator. python-canopen's `RemoteNode`,
/// its dictionary from the drive's EDS (`config/devices/clampd-emu-drive.eds`), brings
/// `clampd-emu`'s left_j2 (vcan0, node 2) up by SDO as a generic master does, with no SYNC on the
/// bus: boot-up after an NMT reset node, the identity, Switch on disabled from boot-up (0x0240:
/// transition 1 needs no SYNC), 0x6064 the joint's true position in counts (not 0: a master
/// setting target = actual by SDO would otherwise command a jump of the whole angle), 0x6060 = 1
/// aborted with 0x06090030 (0x6502 lists CSP only), 0x6060 = 8 shown in 0x6061, each controlword
/// taking effect on receipt (Ready to switch on, Switched on, Operation enabled, Switch on
/// disabled), and the emulated F/T sensor (vcan3, node 40) aborting a bias command outside its
/// documented range (0x2020 = 7) with 0x06090031; after NMT start the drive's heartbeat says
/// Operational.
#[test]
fn a_python_canopen_master_brings_an_emulated_drive_up_from_its_eds_and_gets_the_documented_answers()
 {
    use hil_support::daemon::{emu_config, write_config};
    let dir = std::env::temp_dir().join(format!("clampd-hil-pymaster-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let config = write_config(&dir, None, false);
    let truth = dir.join("truth.json");
    let emu_log = std::fs::File::create(dir.join("emu.log")).expect("emu log");
    let mut emu = Command::new(env!("CARGO_BIN_EXE_clampd-emu"))
        .arg("--config")
        .arg(emu_config(&dir))
        .arg("--truth")
        .arg(&truth)
        .stdout(Stdio::piped())
        .stderr(emu_log)
        .spawn()
        .expect("spawn clampd-emu");
    struct Kill(Child);
    impl Drop for Kill {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let mut ready = String::new();
    let mut stdout = BufReader::new(emu.stdout.take().expect("emu stdout"));
    stdout.read_line(&mut ready).expect("clampd-emu stdout");
    // Keep reading its stdout: a closed pipe would fail its next line.
    std::thread::spawn(move || for _ in stdout.lines() {});
    let _emu = Kill(emu);
    assert!(
        ready.starts_with("clampd-emu: ready"),
        "clampd-emu: {ready:?}"
    );

    let cfg = clampd::config::Config::load(&config).expect("the rig's configuration");
    let joint = cfg
        .joint
        .iter()
        .find(|j| j.name == "left_j2")
        .expect("left_j2");
    let eds = joint.device.clone().expect("left_j2 names its EDS");
    // The joint's true angle from the emulator's truth (written within 2 s), in counts.
    let t0 = std::time::Instant::now();
    let q = loop {
        let v: Option<serde_json::Value> = std::fs::read_to_string(&truth)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        if let Some(q) = v.and_then(|v| v["joint_positions_rad"][1].as_f64()) {
            break q;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no truth file");
        std::thread::sleep(Duration::from_millis(200));
    };
    let want = joint.units().rad_to_counts("left_j2", q).expect("counts");
    assert_ne!(want, 0, "left_j2 stands away from 0 rad");

    let python = std::env::var("CLAMPD_HIL_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/hil/canopen_drive_master.py");
    let out = Command::new(&python)
        .arg(script)
        .args(["vcan0", "2"])
        .arg(&eds)
        .args(["vcan3", "40"])
        .stderr(Stdio::inherit())
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python} {script}: {e}"));
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    eprintln!("python master:\n{text}");
    assert!(
        out.status.success(),
        "the python master failed: {}",
        out.status
    );
    let value = |key: &str| -> String {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{key} ")))
            .unwrap_or_else(|| panic!("no `{key}` from the python master:\n{text}"))
            .to_string()
    };
    assert_eq!(value("bootup"), "1");
    assert_eq!(value("device_type"), "0x00020192", "a CiA 402 servo drive");
    assert_eq!(
        value("identity"),
        "0xc1a 0x402",
        "vendor and product of the EDS"
    );
    assert_eq!(
        value("statusword"),
        "0x0240",
        "Switch on disabled from boot-up"
    );
    assert_eq!(
        value("position").parse::<i32>().ok(),
        Some(want),
        "0x6064 before any SYNC: left_j2 at {q} rad"
    );
    assert_eq!(value("mode_abort"), "0x06090030");
    assert_eq!(value("mode_display"), "8");
    let cws: Vec<&str> = text.lines().filter_map(|l| l.strip_prefix("cw ")).collect();
    assert_eq!(
        cws,
        ["0x06 0x0231", "0x07 0x0233", "0x0f 0x1237", "0x00 0x0240"],
        "each controlword takes effect on receipt"
    );
    assert_eq!(
        value("ft_abort"),
        "0x06090031",
        "0x2020 = 7 is outside tare/clear"
    );
    assert_eq!(value("heartbeat"), "OPERATIONAL");
    assert!(text.lines().any(|l| l == "done 1"), "{text}");
}
