//! HIL: facts about real SocketCAN on the harness's vcan buses, through the `socketcan` crate
//! and can-utils. Run with `scripts/hil.sh` (builds with `--features hil`, provides vcan0..vcan7,
//! runs with `--test-threads=1`: the tests share the buses).
//!
//! Buses used: vcan0/vcan1 exchange and isolation, vcan2/vcan3 candump and canplayer, vcan6 error
//! frames, vcan7 the burst. (vcan4/vcan5: `hil_canopen.rs`.)

mod hil_support;

use hil_support::{
    FRAME_DEADLINE, MARKER_ID, assert_next_is_marker, ext_frame, key, open, parse_log_line, recv,
    recv_until, std_frame,
};
use socketcan::{
    CanErrorFrame, CanFrame, CanSocket, EmbeddedFrame, Socket, SocketOptions, StandardId,
    errors::ControllerProblems, id::ERR_MASK_ALL,
};
use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// ARPHRD_CAN, the link type of a CAN netdev in /sys/class/net/*/type.
const ARPHRD_CAN: &str = "280";
/// CANFD_MTU: vcan accepts CAN FD frames.
const CANFD_MTU: &str = "72";
/// IFF_UP in /sys/class/net/*/flags.
const IFF_UP: u32 = 0x1;

fn sys_attr(iface: &str, attr: &str) -> String {
    let path = format!("/sys/class/net/{iface}/{attr}");
    std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{path}: {e} (is {iface} set up? run scripts/hil.sh)"))
        .trim()
        .to_owned()
}

#[test]
fn harness_provides_eight_can_buses_up_with_txqueuelen_1000() {
    for bus in 0..8 {
        let iface = format!("vcan{bus}");
        assert_eq!(
            sys_attr(&iface, "type"),
            ARPHRD_CAN,
            "{iface} is not a CAN netdev"
        );
        assert_eq!(sys_attr(&iface, "mtu"), CANFD_MTU, "{iface} MTU");
        assert_eq!(
            sys_attr(&iface, "tx_queue_len"),
            "1000",
            "{iface} txqueuelen"
        );
        let flags = sys_attr(&iface, "flags");
        let flags = u32::from_str_radix(flags.trim_start_matches("0x"), 16)
            .unwrap_or_else(|_| panic!("{iface} flags {flags:?} are not hex"));
        assert_eq!(flags & IFF_UP, IFF_UP, "{iface} is not up");
        // A socket can actually bind to it.
        drop(open(&iface));
    }
}

/// The frames of the exchange test: standard and extended ids, every length 0..=8, the extreme
/// identifiers, and payloads that encode their position.
fn exchange_frames() -> Vec<CanFrame> {
    let mut frames = Vec::new();
    for i in 0..120u32 {
        let len = (i % 9) as usize;
        let data: Vec<u8> = (0..len)
            .map(|k| (i as u8).wrapping_mul(31).wrapping_add(k as u8))
            .collect();
        let frame = match i % 4 {
            0 | 1 => std_frame((0x100 + i * 13 % 0x600) as u16, &data),
            2 => ext_frame(0x1000_0000 | (i * 0x1_2345 % 0x0FFF_FFFF), &data),
            _ => std_frame((0x7FE - i) as u16, &data),
        };
        frames.push(frame);
    }
    frames.push(std_frame(0x000, &[]));
    frames.push(ext_frame(0x1FFF_FFFF, &[0xFF; 8]));
    frames
        .push(CanFrame::new_remote(StandardId::new(0x123).expect("id"), 5).expect("remote frame"));
    frames
}

#[test]
fn two_sockets_on_vcan0_exchange_frames_with_ids_payloads_and_order_preserved() {
    let tx = open("vcan0");
    let rx = open("vcan0");
    let frames = exchange_frames();
    // Batches keep the receive queue well below its default buffer size.
    for batch in frames.chunks(25) {
        for f in batch {
            tx.write_frame(f).expect("write frame on vcan0");
        }
        for (k, f) in batch.iter().enumerate() {
            let got = recv(&rx, "exchanged frame");
            assert_eq!(
                key(&got),
                key(f),
                "frame {k} of the batch differs or is out of order"
            );
        }
    }
    // The sender does not receive its own frames (CAN_RAW_RECV_OWN_MSGS defaults to off) ...
    assert_next_is_marker(&tx, &rx, "the sender received its own frames");
    // ... and the receiver got nothing beyond what was sent.
    assert_next_is_marker(&rx, &tx, "the receiver got extra frames");
}

#[test]
fn own_frames_come_back_only_when_receive_own_is_enabled() {
    let tx = open("vcan0");
    let other = open("vcan0");
    tx.set_recv_own_msgs(true)
        .expect("enable CAN_RAW_RECV_OWN_MSGS");
    let f = std_frame(0x321, &[1, 2, 3]);
    tx.write_frame(&f).expect("write");
    assert_eq!(key(&recv(&tx, "own frame")), key(&f));
    assert_eq!(key(&recv(&other, "frame on the other socket")), key(&f));
}

#[test]
fn a_frame_on_vcan1_is_not_seen_on_vcan0() {
    let rx0 = open("vcan0");
    let marker0 = open("vcan0");
    let tx1 = open("vcan1");
    let rx1 = open("vcan1");
    let f = std_frame(0x181, &[0xDE, 0xAD, 0xBE, 0xEF]);
    tx1.write_frame(&f).expect("write on vcan1");
    // It was really sent: a socket on vcan1 has it.
    assert_eq!(key(&recv(&rx1, "frame on vcan1")), key(&f));
    // vcan0 got nothing ahead of a marker sent after it.
    assert_next_is_marker(&rx0, &marker0, "vcan1's frame leaked onto vcan0");
}

#[test]
fn error_frames_arrive_only_on_sockets_with_a_matching_error_mask() {
    // CAN_ERR_BUSOFF and CAN_ERR_CRTL (controller problems, data[1] = CAN_ERR_CRTL_RX_PASSIVE).
    const CAN_ERR_CRTL: u32 = 0x0000_0004;
    const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
    const CAN_ERR_CRTL_RX_PASSIVE: u8 = 0x10;

    let no_mask = open("vcan6");
    let all = open("vcan6");
    let busoff_only = open("vcan6");
    let injector = open("vcan6");
    assert_eq!(
        no_mask.error_filter().expect("read error mask"),
        0,
        "default error mask"
    );
    all.set_error_filter(ERR_MASK_ALL).expect("set error mask");
    assert_eq!(all.error_filter().expect("read error mask"), ERR_MASK_ALL);
    busoff_only
        .set_error_filter(CAN_ERR_BUSOFF)
        .expect("set error mask");
    assert_eq!(
        busoff_only.error_filter().expect("read error mask"),
        CAN_ERR_BUSOFF
    );

    // vcan has no controller, so error frames are injected the way a driver would emit them.
    let passive = CanErrorFrame::new_error(
        CAN_ERR_CRTL,
        &[0, CAN_ERR_CRTL_RX_PASSIVE, 0, 0, 0, 0, 0, 0],
    )
    .expect("error frame");
    let busoff = CanErrorFrame::new_error(CAN_ERR_BUSOFF, &[0; 8]).expect("error frame");
    injector
        .write_frame(&CanFrame::Error(passive))
        .expect("inject controller error frame");
    injector
        .write_frame(&CanFrame::Error(busoff))
        .expect("inject bus-off error frame");

    // The all-classes socket decodes both, in order.
    let CanFrame::Error(first) = recv(&all, "controller error frame") else {
        panic!("expected an error frame first");
    };
    let first = first.into_error();
    assert!(
        first
            .controller()
            .is_some_and(|p| p.contains(ControllerProblems::RX_PASSIVE)),
        "first error frame decodes as receive error-passive: {first}"
    );
    let CanFrame::Error(second) = recv(&all, "bus-off error frame") else {
        panic!("expected a second error frame");
    };
    assert!(
        second.into_error().is_bus_off(),
        "second error frame decodes as bus-off"
    );

    // The bus-off-only socket gets exactly the bus-off frame.
    let CanFrame::Error(only) = recv(&busoff_only, "bus-off error frame") else {
        panic!("expected an error frame");
    };
    assert!(only.into_error().is_bus_off());
    assert_next_is_marker(
        &busoff_only,
        &injector,
        "the controller error frame passed a bus-off mask",
    );
    // Without a mask, no error frame is delivered at all.
    assert_next_is_marker(
        &no_mask,
        &injector,
        "an error frame reached a socket without error mask",
    );
}

/// What happened to a burst of frames written without waiting.
#[derive(Debug, Default)]
struct BurstOutcome {
    written: usize,
    enobufs: usize,
}

#[test]
fn a_burst_beyond_the_tx_queue_is_delivered_completely_or_refused_with_enobufs() {
    // txqueuelen is 1000 (and 10 by default): 3000 frames in a row exceed it threefold.
    const BURST: u32 = 3000;
    let tx = open("vcan7");
    let rx = open("vcan7");
    // The receive queue must hold the whole burst, or the receiver (not the transmit queue) would
    // drop frames silently; SO_RCVBUFFORCE lifts the rmem_max cap (needs CAP_NET_ADMIN, which the
    // harness has).
    rx.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, 32 << 20)
        .expect("SO_RCVBUFFORCE (run as root through scripts/hil.sh)");
    tx.set_nonblocking(true).expect("non-blocking sender");

    let mut outcome = BurstOutcome::default();
    let mut delivered_ids = Vec::new();
    for i in 0..BURST {
        let mut data = [0u8; 8];
        data[..4].copy_from_slice(&i.to_le_bytes());
        data[4..].copy_from_slice(&(!i).to_le_bytes());
        match tx.write_frame(&std_frame(0x200, &data)) {
            Ok(()) => {
                outcome.written += 1;
                delivered_ids.push(i);
            }
            Err(e) if e.raw_os_error() == Some(libc::ENOBUFS) => outcome.enobufs += 1,
            Err(e) => panic!("frame {i} of the burst failed with {e} (only ENOBUFS is allowed)"),
        }
    }
    assert_eq!(outcome.written + outcome.enobufs, BURST as usize);
    // Every frame whose write succeeded arrives, in order, and nothing else.
    for (k, &i) in delivered_ids.iter().enumerate() {
        let got = recv(&rx, "burst frame");
        let data = got.data();
        let seq = u32::from_le_bytes(data[..4].try_into().expect("8 data bytes"));
        let inv = u32::from_le_bytes(data[4..].try_into().expect("8 data bytes"));
        assert_eq!(
            (seq, inv),
            (i, !i),
            "burst frame {k}: expected sequence {i}, got {seq} (lost or reordered); {outcome:?}"
        );
    }
    tx.set_nonblocking(false).expect("blocking");
    assert_next_is_marker(
        &rx,
        &tx,
        "the burst delivered more frames than were written",
    );
    // Observed on vcan (Debian 6.1, QEMU guest): all 3000 written and delivered, no ENOBUFS, since
    // vcan has no transmit queue (qdisc noqueue) and loops each frame back inside write().
    println!("vcan burst of {BURST}: {outcome:?}");
}

/// A `candump -L <iface>` child whose stdout lines arrive on a channel.
struct Candump {
    child: std::process::Child,
    lines: mpsc::Receiver<String>,
}

impl Candump {
    fn spawn(iface: &str) -> Self {
        let mut child = Command::new("candump")
            .args(["-L", iface])
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn candump (can-utils; scripts/hil.sh installs it)");
        let stdout = child.stdout.take().expect("candump stdout");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Self { child, lines }
    }

    /// Sends marker frames until candump logs one: candump is then bound and logging.
    fn wait_until_logging(&self, tx: &CanSocket) {
        let start = Instant::now();
        let probe = std_frame(MARKER_ID, b"PROBE");
        while start.elapsed() < Duration::from_secs(120) {
            tx.write_frame(&probe).expect("send probe");
            if let Ok(line) = self.lines.recv_timeout(Duration::from_millis(500)) {
                if line.contains("7FF#50524F4245") {
                    return;
                }
                panic!("candump logged {line:?} before any probe");
            }
        }
        panic!("candump did not log a probe frame within 120 s");
    }
}

impl Drop for Candump {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn candump_logs_frames_as_sec_usec_iface_id_data_and_canplayer_replays_them() {
    let tx2 = open("vcan2");
    let rx2 = open("vcan2");
    let rx3 = open("vcan3");
    let marker2 = open("vcan2");
    let dump = Candump::spawn("vcan2");
    dump.wait_until_logging(&tx2);

    let frames = vec![
        std_frame(0x080, &[]),
        std_frame(0x201, &[0x0F, 0x00, 0x10, 0x27, 0x00, 0x00]),
        std_frame(0x181, &[0x37, 0x06, 0xA0, 0x86, 0x01, 0x00, 0xF4, 0x01]),
        ext_frame(0x18DA_F110, &[0x02, 0x10, 0x03]),
        std_frame(0x000, &[0x01, 0x00]),
        CanFrame::new_remote(StandardId::new(0x701).expect("id"), 1).expect("remote"),
        std_frame(0x7FE, b"END"),
    ];
    let t0 = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .expect("clock")
        .as_micros();
    for f in &frames {
        tx2.write_frame(f).expect("write on vcan2");
    }
    // Collect candump's lines up to the end frame (late probes are skipped).
    let mut logged = Vec::new();
    let start = Instant::now();
    while logged.len() < frames.len() {
        let left = Duration::from_secs(60).saturating_sub(start.elapsed());
        let line = dump.lines.recv_timeout(left).unwrap_or_else(|_| {
            panic!(
                "candump logged only {} of {} frames",
                logged.len(),
                frames.len()
            )
        });
        let parsed = parse_log_line(&line).unwrap_or_else(|e| panic!("candump line: {e}"));
        if parsed.frame.1 == u32::from(MARKER_ID) && !parsed.frame.2 {
            continue;
        }
        logged.push((line, parsed));
    }
    drop(dump);
    let t1 = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .expect("clock")
        .as_micros();

    let mut last = 0;
    for ((line, parsed), f) in logged.iter().zip(&frames) {
        assert_eq!(parsed.iface, "vcan2", "{line}");
        assert_eq!(
            parsed.frame,
            key(f),
            "candump line {line:?} does not match the frame sent"
        );
        assert!(
            parsed.micros >= last
                && parsed.micros + 1_000_000 >= t0
                && parsed.micros <= t1 + 1_000_000,
            "{line}: timestamp outside the sending window or decreasing"
        );
        last = parsed.micros;
    }
    // The sockets on vcan2 saw them too (drain rx2).
    for f in &frames {
        let got = recv_until(
            &rx2,
            FRAME_DEADLINE,
            "logged frame on vcan2",
            |g| !matches!(g.id(), socketcan::Id::Standard(id) if id.as_raw() == MARKER_ID),
        )
        .0;
        assert_eq!(key(&got), key(f));
    }

    // Replay the log onto vcan3 with canplayer (vcan3=vcan2 maps the log's interface).
    let log_path = std::env::temp_dir().join(format!("clampd-hil-{}.log", std::process::id()));
    {
        let mut file = std::fs::File::create(&log_path).expect("create log file");
        for (line, _) in &logged {
            writeln!(file, "{line}").expect("write log file");
        }
    }
    let status = Command::new("canplayer")
        .args(["-t", "-I"])
        .arg(&log_path)
        .arg("vcan3=vcan2")
        .status()
        .expect("run canplayer (can-utils)");
    let _ = std::fs::remove_file(&log_path);
    assert!(status.success(), "canplayer failed: {status}");
    for (k, f) in frames.iter().enumerate() {
        let got = recv(&rx3, "replayed frame on vcan3");
        assert_eq!(
            key(&got),
            key(f),
            "replayed frame {k} differs or is out of order"
        );
    }
    // Mapped onto vcan3 only: nothing was replayed onto vcan2.
    assert_next_is_marker(
        &rx2,
        &marker2,
        "canplayer replayed onto vcan2 although it was mapped to vcan3",
    );
}

#[test]
fn candump_log_parser_rejects_lines_outside_the_log_format() {
    // The parser the candump test relies on: it must not accept what candump -L never prints.
    assert!(parse_log_line("(1700000000.123456) vcan0 123#1122").is_ok());
    assert!(parse_log_line("(1700000000.123456) vcan0 12345678#").is_ok());
    assert!(parse_log_line("(1700000000.123456) vcan0 123#R").is_ok());
    assert!(
        parse_log_line("(1700000000.12345) vcan0 123#11").is_err(),
        "5-digit usec"
    );
    assert!(
        parse_log_line("(1700000000.123456) vcan0 1234#11").is_err(),
        "4-digit id"
    );
    assert!(
        parse_log_line("(1700000000.123456) vcan0 123#1").is_err(),
        "odd data digits"
    );
    assert!(
        parse_log_line("(1700000000.123456) vcan0 123#aa").is_err(),
        "lower-case hex"
    );
    assert!(
        parse_log_line("  vcan0  123   [2]  11 22").is_err(),
        "default candump format"
    );
}
