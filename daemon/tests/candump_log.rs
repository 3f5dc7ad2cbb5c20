//! The candump bus log as files on disk: appended across restarts, rotated by size with a
//! bounded number of files, extended ids and error frames in the format can-utils reads
//! (checked with `log2asc`, an independent reader), and the in-memory ring dumped to a file
//! when a fault is logged.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use can_protocol::bus::{WireFrame, WireKind};
use clampd::logging::{
    CandumpOptions, CandumpWriter, FrameTap, RingOptions, candump_channel, utc_stamp,
};
use clampd::rt::BusIndex;

fn ifaces() -> Vec<String> {
    vec!["can0".into(), "can1".into()]
}

fn log_only(path: &Path, max_file_bytes: u64, max_files: u32) -> CandumpOptions {
    CandumpOptions {
        path: Some(path.to_owned()),
        max_file_bytes,
        max_files,
        ring: None,
    }
}

fn spawn(opts: CandumpOptions, capacity: usize) -> (FrameTap, CandumpWriter) {
    let (tap, source) = candump_channel(capacity);
    let w = CandumpWriter::spawn(opts, ifaces(), source).expect("writer");
    (tap, w)
}

fn lines(p: &Path) -> Vec<String> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .map(str::to_owned)
        .collect()
}

/// The data bytes of a line `(…) canX ID#DATA` as a sequence number (the tests put one there).
fn seq(line: &str) -> u32 {
    let data = line.rsplit_once('#').expect("ID#DATA").1;
    u32::from_str_radix(data, 16).expect("hex data")
}

fn numbered(p: &Path, i: u32) -> PathBuf {
    PathBuf::from(format!("{}.{i}", p.display()))
}

#[test]
fn the_log_is_rotated_by_size_and_never_keeps_more_than_max_files() {
    let dir = common::temp_dir("candump", "rotate");
    let path = dir.join("bus.log");
    let (mut tap, w) = spawn(log_only(&path, 4096, 3), 8192);
    let n = 3000u32;
    for i in 0..n {
        assert!(tap.record(BusIndex(0), 0x181, &i.to_be_bytes()));
    }
    let s = w.finish().expect("finish");
    assert_eq!(s.frames_written, u64::from(n));
    assert!(s.rotations >= 20, "{} rotations", s.rotations);
    // Exactly three files: bus.log, bus.log.1, bus.log.2.
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["bus.log", "bus.log.1", "bus.log.2"]);
    let mut kept = Vec::new();
    for p in [numbered(&path, 2), numbered(&path, 1), path.clone()] {
        let len = std::fs::metadata(&p).expect("metadata").len();
        assert!(len <= 4096, "{} has {len} bytes", p.display());
        kept.extend(lines(&p));
    }
    // Oldest to newest without a gap, ending with the last frame: only whole old files went.
    let seqs: Vec<u32> = kept.iter().map(|l| seq(l)).collect();
    assert_eq!(*seqs.last().expect("lines"), n - 1);
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "a gap or reorder"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_restart_appends_to_the_log_instead_of_truncating_it() {
    let dir = common::temp_dir("candump", "append");
    let path = dir.join("bus.log");
    std::fs::write(&path, "(1766630000.000001) can0 080#\n").expect("earlier log");
    for run in 0..2u32 {
        let (mut tap, w) = spawn(log_only(&path, 1 << 20, 4), 64);
        for i in 0..3u32 {
            tap.record(BusIndex(1), 0x701, &[(run * 3 + i) as u8]);
        }
        assert_eq!(w.finish().expect("finish").rotations, 0);
    }
    let l = lines(&path);
    assert_eq!(l.len(), 7, "{l:?}");
    assert_eq!(l[0], "(1766630000.000001) can0 080#");
    let data: Vec<u32> = l[1..].iter().map(|x| seq(x)).collect();
    assert_eq!(data, [0, 1, 2, 3, 4, 5]);
    assert!(l[1..].iter().all(|x| x.contains(" can1 701#")));
    // A log already at its size limit is rotated at start, not appended past it.
    let full = dir.join("full.log");
    std::fs::write(&full, "x".repeat(5000)).expect("oversized");
    let (mut tap, w) = spawn(log_only(&full, 4096, 2), 64);
    tap.record(BusIndex(0), 0x080, &[]);
    assert_eq!(w.finish().expect("finish").rotations, 1);
    assert_eq!(lines(&full).len(), 1);
    assert_eq!(
        std::fs::metadata(numbered(&full, 1)).expect(".1").len(),
        5000
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn extended_ids_and_error_frames_are_read_back_by_log2asc() {
    let dir = common::temp_dir("candump", "log2asc");
    let path = dir.join("bus.log");
    let (mut tap, w) = spawn(log_only(&path, 1 << 20, 2), 64);
    let k = std::time::UNIX_EPOCH + Duration::new(1_766_630_000, 500_000);
    let ext = WireFrame {
        kind: WireKind::Data,
        extended: true,
        id: 0x1ABC_DEF0,
        len: 2,
        data: [1, 2, 0, 0, 0, 0, 0, 0],
    };
    let err = WireFrame {
        kind: WireKind::Error,
        extended: false,
        id: 0x40, // CAN_ERR_BUSOFF
        len: 8,
        data: [0; 8],
    };
    tap.record_wire(BusIndex(0), &ext, Some(k));
    tap.record_wire(BusIndex(1), &err, Some(k + Duration::from_micros(1)));
    tap.record_at(
        Duration::new(1_766_630_000, 502_000),
        BusIndex(0),
        0x123,
        &[0xDE, 0xAD],
    );
    w.finish().expect("finish");
    let l = lines(&path);
    assert_eq!(
        l,
        [
            "(1766630000.000500) can0 1ABCDEF0#0102",
            "(1766630000.000501) can1 20000040#0000000000000000",
            "(1766630000.000502) can0 123#DEAD",
        ]
    );
    let asc = dir.join("bus.asc");
    let out = Command::new("log2asc")
        .arg("-I")
        .arg(&path)
        .arg("-O")
        .arg(&asc)
        .args(["can0", "can1"])
        .output()
        .expect("log2asc (can-utils) on PATH");
    assert!(out.status.success(), "log2asc: {out:?}");
    let text = std::fs::read_to_string(&asc).expect("asc written");
    let body: Vec<Vec<&str>> = text
        .lines()
        .filter(|l| l.starts_with(' '))
        .map(|l| l.split_whitespace().collect())
        .collect();
    assert_eq!(body.len(), 3, "{text}");
    // ASC marks extended ids with a trailing x; channel numbers count from 1.
    assert_eq!(
        &body[0][1..],
        ["1", "1ABCDEF0x", "Rx", "d", "2", "01", "02"]
    );
    assert_eq!(&body[1][1..], ["2", "ErrorFrame"]);
    assert_eq!(&body[2][1..], ["1", "123", "Rx", "d", "2", "DE", "AD"]);
    let _ = std::fs::remove_dir_all(&dir);
}

fn dumps(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("dir")
        .map(|e| e.expect("entry").path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("candump-"))
        })
        .collect();
    v.sort();
    v
}

fn wait_for(mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < Duration::from_secs(10), "timed out");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_fault_dumps_the_last_seconds_of_the_ring_and_a_burst_of_faults_gives_consecutive_files() {
    let dir = common::temp_dir("candump", "ring");
    let window = Duration::from_millis(300);
    let opts = CandumpOptions {
        path: None,
        max_file_bytes: 1 << 20,
        max_files: 1,
        ring: Some(RingOptions {
            window,
            dir: dir.clone(),
            max_dumps: 2,
        }),
    };
    let (mut tap, w) = spawn(opts, 8192);
    let trigger = w.dump_trigger().expect("a ring has a trigger");
    // 2 s of traffic at 1 frame per ms, stamped by "the kernel".
    let t0 = Duration::new(1_766_630_000, 0);
    let at = |i: u32| t0 + Duration::from_millis(u64::from(i));
    for i in 0..2000u32 {
        tap.record_at(at(i), BusIndex((i % 2) as u8), 0x181, &i.to_be_bytes());
    }
    // Let the writer take them in, then report the fault.
    std::thread::sleep(Duration::from_millis(100));
    trigger.fault("heartbeat_lost");
    wait_for(|| dumps(&dir).len() == 1);
    let first = dumps(&dir).remove(0);
    let name = first
        .file_name()
        .and_then(|n| n.to_str())
        .expect("name")
        .to_owned();
    assert!(name.ends_with("-heartbeat_lost.log"), "{name}");
    let day = &utc_stamp(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .expect("clock"),
    )[..10];
    assert!(name.starts_with(&format!("candump-{day}_")), "{name}");
    // Only the last 300 ms of frame time: frames 1699..=1999 (the window is inclusive).
    let l = lines(&first);
    let seqs: Vec<u32> = l.iter().map(|x| seq(x)).collect();
    assert_eq!(seqs.first(), Some(&1699));
    assert_eq!(seqs.last(), Some(&1999));
    assert_eq!(seqs.len(), 301);
    assert!(
        l[0].starts_with("(1766630001.699000) can1 181#"),
        "{}",
        l[0]
    );

    // A second fault at once: held until a window after the first dump, and it holds only
    // frames the first did not.
    for i in 2000..2100u32 {
        tap.record_at(at(i), BusIndex(0), 0x181, &i.to_be_bytes());
    }
    let t_fault = Instant::now();
    trigger.fault("bus_off");
    trigger.fault("emergency"); // merged into the pending dump
    wait_for(|| dumps(&dir).len() == 2);
    assert!(
        t_fault.elapsed() >= window - Duration::from_millis(150),
        "second dump after {:?}",
        t_fault.elapsed()
    );
    let second = dumps(&dir)
        .into_iter()
        .find(|p| p != &first)
        .expect("second dump");
    assert!(second.to_string_lossy().contains("-bus_off"), "{second:?}");
    let seqs: Vec<u32> = lines(&second).iter().map(|x| seq(x)).collect();
    assert_eq!(seqs, (2000..2100).collect::<Vec<_>>());

    // A third dump deletes the oldest (max_dumps = 2); a pending dump is written at shutdown.
    std::thread::sleep(window);
    for i in 2100..2110u32 {
        tap.record_at(at(i), BusIndex(0), 0x181, &i.to_be_bytes());
    }
    trigger.fault("drive_fault");
    let s = w.finish().expect("finish");
    assert_eq!(s.dumps, 3);
    assert_eq!(s.frames_written, 0, "no continuous log configured");
    let left = dumps(&dir);
    assert_eq!(left.len(), 2, "{left:?}");
    assert!(!left.contains(&first), "the oldest dump was not deleted");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_ring_directory_is_an_error_at_start() {
    let dir = common::temp_dir("candump", "noring");
    let opts = CandumpOptions {
        path: None,
        max_file_bytes: 4096,
        max_files: 1,
        ring: Some(RingOptions {
            window: Duration::from_secs(1),
            dir: dir.join("absent"),
            max_dumps: 1,
        }),
    };
    let (_tap, source) = candump_channel(8);
    let e = CandumpWriter::spawn(opts, ifaces(), source).expect_err("no directory");
    assert!(e.to_string().contains("absent"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A received frame whose kernel stamp lies before the line written just before it (a frame
/// sent later was tapped first) is written at that line's time: the log's time never goes
/// backwards, which `canplayer` and `log2asc` need (the HIL replay check failed on "timestamps
/// go backwards" over vcan with the kernel stamps).
#[test]
fn the_log_time_never_goes_backwards_when_a_kernel_stamp_is_older() {
    let dir = common::temp_dir("candump", "monotonic");
    let path = dir.join("bus.log");
    let (mut tap, w) = spawn(log_only(&path, 1 << 20, 2), 64);
    let t0 = Duration::from_secs(1_798_166_304);
    tap.record_at(t0 + Duration::from_micros(500), BusIndex(0), 0x080, &[1]);
    tap.record_at(t0 + Duration::from_micros(200), BusIndex(0), 0x58B, &[2]);
    tap.record_at(t0 + Duration::from_micros(900), BusIndex(1), 0x701, &[3]);
    w.finish().expect("finish");
    let l = lines(&path);
    assert_eq!(l.len(), 3, "{l:?}");
    let t = |x: &str| -> String { x[1..x.find(')').expect(")")].to_owned() };
    assert_eq!(t(&l[0]), "1798166304.000500");
    assert_eq!(t(&l[1]), "1798166304.000500", "raised to the line before");
    assert_eq!(t(&l[2]), "1798166304.000900");
    assert_eq!(seq(&l[1]), 2, "the frame itself is kept");
    let _ = std::fs::remove_dir_all(&dir);
}
