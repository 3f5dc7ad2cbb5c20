//! HIL: `can_protocol`'s SocketCAN transport ([`SocketCanBus`]) on real vcan, and its CiA 301
//! client and device side against python-canopen as the third-party peer, on vcan5.
//! Run with `scripts/hil.sh`.

mod hil_support;

use can_protocol::bus::SocketCanConfig;
use can_protocol::device::{Device, DeviceConfig};
use can_protocol::nmt::NmtState;
use can_protocol::od::{Entry, Value};
use can_protocol::sdo::BlockingSdo;
use can_protocol::{
    AbortCode, BusEvent, CanBus, CanId, Clock, Error, Frame, MonotonicClock, NodeId, Received,
    SdoClient, SocketCanBus,
};
use hil_support::{FRAME_DEADLINE, ext_frame, key, open, recv, std_frame};
use socketcan::{CanErrorFrame, CanFrame, EmbeddedFrame, Socket, StandardId};
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const BUS: &str = "vcan5";

/// Python's start and imports take seconds under TCG: a failure bound.
const STARTUP_DEADLINE: Duration = Duration::from_secs(180);

fn bus(iface: &str) -> SocketCanBus {
    SocketCanBus::open(&SocketCanConfig::new(iface))
        .unwrap_or_else(|e| panic!("SocketCanBus::open({iface}): {e}; run through scripts/hil.sh"))
}

fn frame(id: u16, data: &[u8]) -> Frame {
    let id = CanId::new(id).unwrap_or_else(|| panic!("0x{id:X} is not an 11-bit id"));
    Frame::new(id, data).unwrap_or_else(|| panic!("{} bytes do not fit a frame", data.len()))
}

/// Receives the next data frame from `bus`, skipping nothing, failing after `FRAME_DEADLINE`.
fn recv_frame(bus: &mut SocketCanBus) -> Frame {
    let start = Instant::now();
    loop {
        let left = FRAME_DEADLINE.saturating_sub(start.elapsed());
        assert!(
            !left.is_zero(),
            "no frame on {} within {FRAME_DEADLINE:?}",
            bus.name()
        );
        match bus.recv(left).expect("SocketCanBus::recv") {
            Some(Received::Frame(f)) => return f,
            Some(Received::Event(ev)) => panic!("unexpected bus event {ev:?}"),
            None => {}
        }
    }
}

fn recv_event(bus: &mut SocketCanBus) -> BusEvent {
    match bus.recv(FRAME_DEADLINE).expect("SocketCanBus::recv") {
        Some(Received::Event(ev)) => ev,
        other => panic!("expected a bus event, got {other:?}"),
    }
}

#[test]
fn socketcan_bus_exchanges_frames_with_raw_sockets_in_both_directions() {
    let mut bus = bus(BUS);
    let raw = open(BUS);
    // Transport → raw socket: id, length and payload survive, in order.
    let sent: Vec<Frame> = (0..40u16)
        .map(|i| {
            let data: Vec<u8> = (0..(i % 9) as u8).map(|k| k ^ (i as u8)).collect();
            frame(0x180 + i, &data)
        })
        .collect();
    for f in &sent {
        bus.send(f).expect("SocketCanBus::send");
    }
    for f in &sent {
        let got = recv(&raw, "frame from SocketCanBus");
        assert_eq!(key(&got), key(&std_frame(f.id().raw(), f.data())), "{f}");
    }
    // Raw socket → transport.
    for f in &sent {
        raw.write_frame(&std_frame(f.id().raw(), f.data()))
            .expect("raw write");
    }
    for f in &sent {
        let got = recv_frame(&mut bus);
        assert!(got.same_content(f), "received {got}, sent {f}");
    }
    // The transport did not receive its own 40 frames: the next frame is the raw socket's.
    raw.write_frame(&std_frame(0x7FF, b"LAST"))
        .expect("raw write");
    let got = recv_frame(&mut bus);
    assert!(
        got.same_content(&frame(0x7FF, b"LAST")),
        "own frame came back: {got}"
    );
}

#[test]
fn socketcan_bus_counts_extended_and_remote_frames_instead_of_returning_them() {
    let mut bus = bus(BUS);
    let raw = open(BUS);
    raw.write_frame(&ext_frame(0x1234_5678, &[1, 2]))
        .expect("raw write");
    raw.write_frame(
        &CanFrame::new_remote(StandardId::new(0x701).expect("id"), 1).expect("remote frame"),
    )
    .expect("raw write");
    raw.write_frame(&std_frame(0x123, &[9])).expect("raw write");
    let got = recv_frame(&mut bus);
    assert!(got.same_content(&frame(0x123, &[9])), "got {got}");
    assert_eq!(
        bus.counters().unsupported_frame,
        2,
        "extended + remote frame counted"
    );
}

#[test]
fn socketcan_bus_hands_every_wire_frame_with_its_kernel_receive_time_to_the_observer() {
    use can_protocol::bus::WireKind;
    use std::time::SystemTime;
    let mut bus = bus(BUS);
    assert!(bus.kernel_timestamps(), "SO_TIMESTAMPNS refused on {BUS}");
    let raw = open(BUS);
    let before = SystemTime::now();
    raw.write_frame(&ext_frame(0x1ABC_DEF0, &[1, 2]))
        .expect("raw write");
    raw.write_frame(&std_frame(0x181, &[7])).expect("raw write");
    let mut seen = Vec::new();
    let deadline = Instant::now() + FRAME_DEADLINE;
    let got = loop {
        assert!(
            Instant::now() < deadline,
            "no frame within {FRAME_DEADLINE:?}"
        );
        match bus
            .recv_observed(Duration::from_millis(100), &mut |w, at| seen.push((*w, at)))
            .expect("recv")
        {
            Some(Received::Frame(f)) => break f,
            _ => continue,
        }
    };
    let after = SystemTime::now();
    assert!(got.same_content(&frame(0x181, &[7])), "got {got}");
    assert_eq!(seen.len(), 2, "{seen:?}");
    let (ext, ext_at) = seen[0];
    assert_eq!(
        (ext.kind, ext.extended, ext.id, ext.len),
        (WireKind::Data, true, 0x1ABC_DEF0, 2),
        "the extended frame is observed with all 29 bits"
    );
    for (_, at) in &seen {
        let at = at.expect("a kernel time stamp");
        assert!(
            before <= at && at <= after,
            "{at:?} outside [{before:?}, {after:?}]"
        );
    }
    assert!(ext_at <= seen[1].1, "stamps in receive order");
}

#[test]
fn socketcan_bus_turns_injected_error_frames_into_typed_bus_events() {
    const CAN_ERR_CRTL: u32 = 0x0000_0004;
    const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
    const CAN_ERR_CNT: u32 = 0x0000_0200;
    const CAN_ERR_CRTL_TX_PASSIVE: u8 = 0x20;
    let mut bus = bus(BUS);
    let raw = open(BUS);
    // Error-passive on transmit with counters tx 130 / rx 5, then bus-off, as a driver reports.
    let passive = CanErrorFrame::new_error(
        CAN_ERR_CRTL | CAN_ERR_CNT,
        &[0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 130, 5],
    )
    .expect("error frame");
    let busoff = CanErrorFrame::new_error(CAN_ERR_BUSOFF, &[0; 8]).expect("error frame");
    raw.write_frame(&CanFrame::Error(passive)).expect("inject");
    raw.write_frame(&CanFrame::Error(busoff)).expect("inject");
    assert_eq!(
        recv_event(&mut bus),
        BusEvent::ErrorPassive {
            tx_errors: Some(130),
            rx_errors: Some(5)
        }
    );
    assert_eq!(recv_event(&mut bus), BusEvent::BusOff);
}

/// A python-canopen process (`vcan_tests/hil/<script>`), killed on drop.
struct Python {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: mpsc::Receiver<String>,
}

impl Python {
    fn start(script: &str, iface: &str, node: u8) -> Self {
        let python = std::env::var("CLAMPD_HIL_PYTHON").unwrap_or_else(|_| "python3".to_owned());
        let path = format!("{}/hil/{script}", env!("CARGO_MANIFEST_DIR"));
        let mut child = Command::new(&python)
            .arg(&path)
            .arg(iface)
            .arg(node.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {python} {path}: {e}"));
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
        let me = Self {
            child,
            stdin,
            lines,
        };
        assert_eq!(
            me.line(STARTUP_DEADLINE),
            "ready",
            "{script} did not start (python canopen installed? scripts/hil.sh installs it)"
        );
        me
    }

    fn line(&self, deadline: Duration) -> String {
        self.lines
            .recv_timeout(deadline)
            .unwrap_or_else(|_| panic!("python printed nothing within {deadline:?}"))
    }

    fn finish(mut self) {
        drop(self.stdin.take());
        let status = self.child.wait().expect("wait for python");
        assert!(status.success(), "python exited with {status}");
    }
}

impl Drop for Python {
    fn drop(&mut self) {
        if self.stdin.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[test]
fn can_protocol_sdo_client_reads_and_writes_a_python_canopen_node_over_socketcan() {
    const NODE: u8 = 0x22;
    let node = NodeId::new(NODE).expect("node id");
    let python = Python::start("canopen_node.py", BUS, NODE);
    let mut bus = bus(BUS);
    let clock = MonotonicClock::new();
    let client = SdoClient::new(node, Duration::from_secs(10));
    let mut sdo = BlockingSdo::new(&mut bus, &clock, client);

    assert_eq!(
        sdo.upload_u32(0x1000, 0).expect("upload 0x1000"),
        0x0002_0192
    );
    // 15 bytes: a segmented upload (two segments of 7 and one of 1).
    let name = sdo.upload(0x1008, 0).expect("segmented upload 0x1008");
    assert_eq!(String::from_utf8_lossy(&name), "clampd-hil-node");
    assert_eq!(sdo.upload_u16(0x2000, 0).expect("upload 0x2000"), 0x1234);
    sdo.download(0x2000, 0, &0xCAFEu16.to_le_bytes())
        .expect("download 0x2000");
    assert_eq!(python.line(FRAME_DEADLINE), "write 2000:00 feca");
    assert_eq!(sdo.upload_u16(0x2000, 0).expect("upload 0x2000"), 0xCAFE);
    // The python node's aborts become typed errors naming node, object and code.
    match sdo.upload(0x3000, 0) {
        Err(Error::SdoAbort {
            node: n,
            index: 0x3000,
            sub: 0,
            code,
        }) => {
            assert_eq!(n, node);
            assert_eq!(code, AbortCode(0x0602_0000), "object does not exist");
        }
        other => panic!("expected an SDO abort for 0x3000, got {other:?}"),
    }
    match sdo.download(0x1000, 0, &[1, 2, 3, 4]) {
        Err(Error::SdoAbort { code, .. }) => {
            assert_eq!(code, AbortCode(0x0601_0002), "write to a read-only object")
        }
        other => panic!("expected an SDO abort for writing 0x1000, got {other:?}"),
    }
    python.finish();
}

#[test]
fn python_canopen_master_configures_and_starts_a_can_protocol_device_over_socketcan() {
    const NODE: u8 = 0x23;
    let node = NodeId::new(NODE).expect("node id");
    let master = Python::start("canopen_master.py", BUS, NODE);

    let config = DeviceConfig {
        device_type: 0x0002_0192,
        name: "clampd-rust-device".into(),
        heartbeat_ms: 50,
        ..DeviceConfig::default()
    };
    let mut device = Device::new(node, config);
    device
        .od_mut()
        .insert(0x2000, 0, Entry::rw(Value::U16(0x1234)));
    let stop = Arc::new(AtomicBool::new(false));
    let stop_thread = Arc::clone(&stop);
    // The device runs in its own thread: receive, handle, poll, transmit.
    let runner = std::thread::spawn(move || {
        let mut bus = bus(BUS);
        let clock = MonotonicClock::new();
        device.start(clock.now());
        while !stop_thread.load(Ordering::Relaxed) {
            while let Some(f) = device.poll_transmit() {
                bus.send(&f).expect("device send");
            }
            if let Some(Received::Frame(f)) =
                bus.recv(Duration::from_millis(5)).expect("device recv")
            {
                device.on_frame(&f, clock.now());
            }
            device.poll(clock.now());
        }
        device
    });

    let mut results = HashMap::new();
    loop {
        let line = master.line(STARTUP_DEADLINE);
        if line == "done" {
            break;
        }
        let (k, v) = line
            .split_once(' ')
            .unwrap_or_else(|| panic!("master printed {line:?}"));
        results.insert(k.to_owned(), v.to_owned());
    }
    master.finish();
    stop.store(true, Ordering::Relaxed);
    let device = runner.join().expect("device thread");

    assert_eq!(results["bootup"], "1", "master saw the boot-up message");
    assert_eq!(results["device_type"], 0x0002_0192u32.to_string());
    assert_eq!(results["name"], "clampd-rust-device", "segmented upload");
    assert_eq!(
        results["readback"], "efbe",
        "download then upload of 0x2000"
    );
    assert_eq!(results["abort"], "06020000", "nonexistent object");
    assert_eq!(
        results["heartbeat"], "OPERATIONAL",
        "heartbeat after NMT start"
    );
    // The device's own view agrees with what the master did.
    assert_eq!(device.od().get_u16(0x2000, 0), Some(0xBEEF));
    assert_eq!(device.nmt_state(), NmtState::Operational);
}
