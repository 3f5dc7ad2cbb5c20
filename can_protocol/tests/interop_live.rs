//! Live interop: the Python `canopen` package (2.4.1) as the master of our `Device`, bridged
//! frame by frame over the peer's stdin/stdout (`tests/interop/live_master.py`). It boots the
//! device, reads objects over SDO, remaps TPDO1 with its own PDO API, starts the node, sends
//! SYNCs and decodes our TPDO.
//!
//! Needs `python3` with `canopen` installed, so it is ignored by default:
//! `cargo test -p can_protocol --test interop_live -- --ignored`.

use can_protocol::device::{Device, DeviceConfig, DeviceEvent};
use can_protocol::nmt::NmtState;
use can_protocol::od::{Entry, Value};
use can_protocol::{CanId, Clock, Frame, MonotonicClock, NodeId};
use std::collections::HashMap;
use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

fn parse_frame(s: &str) -> Frame {
    let (id, data) = s.split_once('#').expect("ID#DATA");
    let bytes: Vec<u8> = (0..data.len() / 2)
        .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16).expect("hex"))
        .collect();
    Frame::new(
        CanId::new(u16::from_str_radix(id, 16).expect("hex id")).expect("11-bit"),
        &bytes,
    )
    .expect("at most 8 bytes")
}

#[test]
#[ignore = "needs python3 with the canopen package (pip install canopen==2.4.1)"]
fn python_canopen_master_boots_remaps_starts_and_reads_our_device() {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/interop/live_master.py");
    let mut child = Command::new("python3")
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    let mut stdin = child.stdin.take().expect("stdin");
    let stdout = child.stdout.take().expect("stdout");
    let (tx, rx) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });

    let node = NodeId::new(9).unwrap();
    let mut dev = Device::new(
        node,
        DeviceConfig {
            device_type: 0x0002_0192,
            name: "clampd live interop".into(),
            ..DeviceConfig::default()
        },
    );
    dev.od_mut()
        .insert(0x2000, 0, Entry::rw(Value::U16(0x1234)).mappable());
    dev.od_mut()
        .insert(0x2001, 0, Entry::rw(Value::I32(0)).mappable());
    dev.mark_defaults();
    let clock = MonotonicClock::new();
    // Boot once the peer is listening for the boot-up.
    loop {
        let line = rx
            .recv_timeout(Duration::from_secs(30))
            .expect("peer says ready");
        if line == "ready" {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(300));
    dev.start(clock.now());
    let mut results = HashMap::new();
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    'run: while std::time::Instant::now() < deadline {
        while let Some(f) = dev.poll_transmit() {
            let data: String = f.data().iter().map(|b| format!("{b:02X}")).collect();
            writeln!(stdin, "{:03X}#{data}", f.id().raw()).expect("peer stdin");
        }
        stdin.flush().expect("flush");
        match rx.recv_timeout(Duration::from_millis(2)) {
            Ok(line) => {
                if let Some(f) = line.strip_prefix("F ") {
                    let f = parse_frame(f);
                    if dev.on_frame(&f, clock.now()) == Some(DeviceEvent::Sync) {
                        dev.process_sync();
                    }
                } else if let Some(r) = line.strip_prefix("R ") {
                    let (k, v) = r.split_once(' ').unwrap_or((r, ""));
                    results.insert(k.to_owned(), v.to_owned());
                } else if line == "done" {
                    break 'run;
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        dev.poll(clock.now());
    }
    drop(stdin);
    let status = child.wait().expect("peer exits");
    assert!(status.success(), "peer failed: {results:?}");
    assert_eq!(results.get("bootup").map(String::as_str), Some("ok"));
    assert_eq!(results.get("devtype").map(String::as_str), Some("92010200"));
    assert_eq!(
        results.get("name").map(String::as_str),
        Some("clampd live interop")
    );
    assert_eq!(results.get("tpdo_saved").map(String::as_str), Some("ok"));
    assert_eq!(
        results.get("tpdo").map(String::as_str),
        Some("4660 -123456"),
        "TPDO1 decoded by python: {results:?}"
    );
    assert_eq!(
        results.get("readonly").map(String::as_str),
        Some("06010002")
    );
    assert_eq!(dev.nmt_state(), NmtState::Operational);
    assert_eq!(dev.od().get_u32(0x1A00, 1), Some(0x2000_0010));
    assert_eq!(dev.od().get_u32(0x1A00, 2), Some(0x2001_0020));
    assert_eq!(dev.od().get_u8(0x1A00, 0), Some(2));
}
