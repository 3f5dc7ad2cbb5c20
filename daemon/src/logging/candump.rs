//! The candump-format bus log: a frame tap for the engine (real-time side) and a writer thread
//! that appends to a size-rotated file and/or keeps a ring of the last seconds in memory, dumped
//! to a file when a fault is logged.
//!
//! Line format, as `candump -l` writes and `canplayer` / `log2asc` read:
//! `(1436509052.249713) can0 123#DEADBEEF` — wall-clock seconds and microseconds, interface, id
//! (3 hex digits standard, 8 extended), `#`, data in hex. Remote frames `123#R` (`R` and the
//! requested length if not 0), error frames with their class bits and `CAN_ERR_FLAG` as an
//! 8-digit id and their 8 data bytes (`20000040#0000000000000000`, bus-off).
//!
//! Time stamps: received frames carry the kernel's receive time (`SO_TIMESTAMPNS`, see
//! `can_protocol::bus::socketcan`) when the socket has it; sent frames, and frames of buses
//! without kernel stamps, the wall clock when the tap saw them. The written times never go
//! backwards: a kernel stamp earlier than the line before it is raised to that line's.
//!
//! Nothing here blocks the real-time thread: the tap is a preallocated SPSC queue (a full queue
//! drops and counts); files are opened, written, rotated and dumped on the writer thread only.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use can_protocol::bus::{WireFrame, WireKind};
use rtrb::{Consumer, Producer, RingBuffer};

use crate::rt::BusIndex;

/// SocketCAN's error-frame flag in a `can_id`, as candump prints it.
const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// One frame seen on a bus, as the tap stores it (`Copy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TappedFrame {
    /// Wall-clock time since the Unix epoch (the kernel's receive time where there is one).
    pub at: Duration,
    /// The bus (index into `[[bus]]`).
    pub bus: BusIndex,
    /// The frame as it was on the wire.
    pub frame: WireFrame,
}

fn wall_now() -> Duration {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or(Duration::ZERO)
}

/// The engine's end: push frames without allocating; a full queue drops and counts.
#[derive(Debug)]
pub struct FrameTap {
    tx: Producer<TappedFrame>,
    dropped: Arc<AtomicU64>,
}

impl FrameTap {
    /// Records a data frame seen now (wall clock): `id` ≤ 0x7FF is a standard id, a larger one
    /// an extended (29-bit) id. Data beyond 8 bytes is cut. Returns false if the queue was full
    /// (the frame is counted as dropped).
    pub fn record(&mut self, bus: BusIndex, id: u32, data: &[u8]) -> bool {
        self.record_at(wall_now(), bus, id, data)
    }

    /// [`record`](Self::record) with an explicit timestamp (wall clock since the Unix epoch).
    pub fn record_at(&mut self, at: Duration, bus: BusIndex, id: u32, data: &[u8]) -> bool {
        let len = data.len().min(8);
        let mut d = [0u8; 8];
        d[..len].copy_from_slice(&data[..len]);
        let frame = WireFrame {
            kind: WireKind::Data,
            extended: id > 0x7FF,
            id: id & 0x1FFF_FFFF,
            len: len as u8,
            data: d,
        };
        self.push(TappedFrame { at, bus, frame })
    }

    /// Records a frame as it was on the wire, stamped `at` (the kernel's receive time) or, if
    /// `None`, now (wall clock).
    pub fn record_wire(
        &mut self,
        bus: BusIndex,
        frame: &WireFrame,
        at: Option<SystemTime>,
    ) -> bool {
        let at = at
            .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
            .unwrap_or_else(wall_now);
        self.push(TappedFrame {
            at,
            bus,
            frame: *frame,
        })
    }

    /// Records a `can_protocol` frame (sent by the engine) seen now (wall clock).
    pub fn record_frame(&mut self, bus: BusIndex, frame: &can_protocol::Frame) -> bool {
        self.push(TappedFrame {
            at: wall_now(),
            bus,
            frame: WireFrame::from_frame(frame),
        })
    }

    fn push(&mut self, f: TappedFrame) -> bool {
        if self.tx.push(f).is_ok() {
            true
        } else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    /// Frames dropped so far because the writer fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The writer's end of a tap.
#[derive(Debug)]
pub struct CandumpSource {
    rx: Consumer<TappedFrame>,
    dropped: Arc<AtomicU64>,
}

/// A tap and its source, with room for `capacity` frames.
pub fn candump_channel(capacity: usize) -> (FrameTap, CandumpSource) {
    let (tx, rx) = RingBuffer::new(capacity.max(1));
    let dropped = Arc::new(AtomicU64::new(0));
    (
        FrameTap {
            tx,
            dropped: Arc::clone(&dropped),
        },
        CandumpSource { rx, dropped },
    )
}

/// Appends one candump log line (with newline) for `f` on interface `iface` to `out`.
pub fn format_candump_line(f: &TappedFrame, iface: &str, out: &mut String) {
    let _ = write!(
        out,
        "({:010}.{:06}) {} ",
        f.at.as_secs(),
        f.at.subsec_micros(),
        iface
    );
    let w = &f.frame;
    match w.kind {
        WireKind::Error => {
            let _ = write!(out, "{:08X}#", CAN_ERR_FLAG | (w.id & 0x1FFF_FFFF));
        }
        _ if w.extended => {
            let _ = write!(out, "{:08X}#", w.id & 0x1FFF_FFFF);
        }
        _ => {
            let _ = write!(out, "{:03X}#", w.id & 0x7FF);
        }
    }
    if w.kind == WireKind::Remote {
        out.push('R');
        if (1..=8).contains(&w.len) {
            let _ = write!(out, "{}", w.len);
        }
    } else {
        for b in &w.data[..usize::from(w.len.min(8))] {
            let _ = write!(out, "{b:02X}");
        }
    }
    out.push('\n');
}

/// What the writer keeps and where (`[logging]` `candump*` keys).
#[derive(Debug, Clone, PartialEq)]
pub struct CandumpOptions {
    /// The continuous log (appended; rotated), if any.
    pub path: Option<PathBuf>,
    /// Rotate when the file would grow past this many bytes (≥ 1).
    pub max_file_bytes: u64,
    /// Files kept, the current one included (≥ 1).
    pub max_files: u32,
    /// The in-memory ring dumped on a fault, if any.
    pub ring: Option<RingOptions>,
}

/// The ring of the last seconds of traffic.
#[derive(Debug, Clone, PartialEq)]
pub struct RingOptions {
    /// How much traffic it keeps (by frame time stamps).
    pub window: Duration,
    /// Where dumps go.
    pub dir: PathBuf,
    /// Dumps kept in `dir` (≥ 1); the oldest are deleted.
    pub max_dumps: u32,
}

impl CandumpOptions {
    /// The options of `config.logging`; `None` if neither the log nor the ring is configured.
    pub fn from_config(l: &crate::config::LoggingConfig) -> Option<CandumpOptions> {
        let ring = (l.candump_ring_s > 0.0)
            .then(|| {
                l.candump_ring_dir.as_ref().map(|dir| RingOptions {
                    window: Duration::from_secs_f64(l.candump_ring_s),
                    dir: dir.clone(),
                    max_dumps: l.candump_ring_dumps,
                })
            })
            .flatten();
        (l.candump.is_some() || ring.is_some()).then(|| CandumpOptions {
            path: l.candump.clone(),
            max_file_bytes: l.candump_max_file_bytes,
            max_files: l.candump_max_files,
            ring,
        })
    }
}

/// What the writer wrote when it stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CandumpSummary {
    /// Lines written to the continuous log.
    pub frames_written: u64,
    /// Frames the tap dropped (queue full).
    pub dropped: u64,
    /// Rotations of the continuous log.
    pub rotations: u64,
    /// Ring dumps written.
    pub dumps: u64,
}

/// Asks the writer to dump its ring (cheap to clone; a send is a small allocation, made by the
/// supervisor, never the real-time thread).
#[derive(Debug, Clone)]
pub struct DumpTrigger {
    tx: mpsc::Sender<&'static str>,
}

impl DumpTrigger {
    /// A fault named `fault` was logged: dump the ring (or, within one window of the last dump,
    /// as soon as that window has passed, so that a burst of faults gives consecutive files).
    pub fn fault(&self, fault: &'static str) {
        let _ = self.tx.send(fault);
    }
}

/// The writer thread.
#[derive(Debug)]
pub struct CandumpWriter {
    stop: Arc<AtomicBool>,
    join: JoinHandle<std::io::Result<CandumpSummary>>,
    path: Option<PathBuf>,
    trigger: Option<DumpTrigger>,
}

impl CandumpWriter {
    /// Opens the continuous log for appending (rotating it first if it is already full) and
    /// starts writing frames from `source`; `interfaces[i]` names bus i.
    pub fn spawn(
        opts: CandumpOptions,
        interfaces: Vec<String>,
        source: CandumpSource,
    ) -> std::io::Result<CandumpWriter> {
        let log = match &opts.path {
            Some(p) => Some(RotatingLog::open(p, opts.max_file_bytes, opts.max_files)?),
            None => None,
        };
        let (trigger, requests) = match &opts.ring {
            Some(r) => {
                if !r.dir.is_dir() {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::NotFound,
                        format!("ring dump directory {} does not exist", r.dir.display()),
                    ));
                }
                let (tx, rx) = mpsc::channel();
                (Some(DumpTrigger { tx }), Some(rx))
            }
            None => (None, None),
        };
        let ring = opts
            .ring
            .clone()
            .zip(requests)
            .map(|(o, rx)| Ring::new(o, rx, interfaces.len()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread_stop = Arc::clone(&stop);
        let join = std::thread::Builder::new()
            .name("clampd-candump".to_owned())
            .spawn(move || write_loop(log, ring, interfaces, source, thread_stop))?;
        Ok(CandumpWriter {
            stop,
            join,
            path: opts.path,
            trigger,
        })
    }

    /// The continuous log file, if there is one.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// The ring's dump trigger, if a ring is kept.
    pub fn dump_trigger(&self) -> Option<DumpTrigger> {
        self.trigger.clone()
    }

    /// Writes what is queued (and a pending dump), flushes, closes the files.
    pub fn finish(self) -> std::io::Result<CandumpSummary> {
        self.stop.store(true, Ordering::Release);
        self.join
            .join()
            .map_err(|_| std::io::Error::other("the candump writer thread panicked"))?
    }
}

/// `path`, `path.1` … `path.<max_files-1>`: appended, rotated before a line would pass
/// `max_bytes`.
struct RotatingLog {
    path: PathBuf,
    max_bytes: u64,
    max_files: u32,
    out: BufWriter<File>,
    size: u64,
    rotations: u64,
}

fn numbered(path: &Path, i: u32) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(format!(".{i}"));
    PathBuf::from(s)
}

fn open_append(path: &Path) -> std::io::Result<(BufWriter<File>, u64)> {
    let f = OpenOptions::new().create(true).append(true).open(path)?;
    let size = f.metadata()?.len();
    Ok((BufWriter::with_capacity(1 << 16, f), size))
}

impl RotatingLog {
    fn open(path: &Path, max_bytes: u64, max_files: u32) -> std::io::Result<RotatingLog> {
        let (out, size) = open_append(path)?;
        let mut log = RotatingLog {
            path: path.to_owned(),
            max_bytes: max_bytes.max(1),
            max_files: max_files.max(1),
            out,
            size,
            rotations: 0,
        };
        if log.size >= log.max_bytes {
            log.rotate()?;
        }
        Ok(log)
    }

    fn write_line(&mut self, line: &[u8]) -> std::io::Result<()> {
        if self.size > 0 && self.size + line.len() as u64 > self.max_bytes {
            self.rotate()?;
        }
        self.out.write_all(line)?;
        self.size += line.len() as u64;
        Ok(())
    }

    fn rotate(&mut self) -> std::io::Result<()> {
        self.out.flush()?;
        if self.max_files == 1 {
            std::fs::remove_file(&self.path)?;
        } else {
            let oldest = numbered(&self.path, self.max_files - 1);
            match std::fs::remove_file(&oldest) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
                _ => {}
            }
            for i in (1..self.max_files - 1).rev() {
                match std::fs::rename(numbered(&self.path, i), numbered(&self.path, i + 1)) {
                    Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
                    _ => {}
                }
            }
            std::fs::rename(&self.path, numbered(&self.path, 1))?;
        }
        let (out, size) = open_append(&self.path)?;
        self.out = out;
        self.size = size;
        self.rotations += 1;
        Ok(())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    fn close(mut self) -> std::io::Result<u64> {
        self.out.flush()?;
        self.out.get_ref().sync_data()?;
        Ok(self.rotations)
    }
}

/// The last `window` of traffic and the dump logic.
struct Ring {
    opts: RingOptions,
    requests: mpsc::Receiver<&'static str>,
    frames: VecDeque<TappedFrame>,
    cap: usize,
    /// When the last dump was written (writer's monotonic clock) and the newest frame in it.
    last_dump: Option<(std::time::Instant, Duration)>,
    pending: Option<&'static str>,
    dumps: u64,
}

impl Ring {
    fn new(opts: RingOptions, requests: mpsc::Receiver<&'static str>, buses: usize) -> Ring {
        // Memory bound whatever the time stamps do: a 1 Mbit/s bus carries at most ≈ 21 000
        // frames a second (0-byte frames).
        let cap = ((opts.window.as_secs_f64() * 21_000.0) as usize).max(64) * buses.max(1);
        Ring {
            opts,
            requests,
            frames: VecDeque::new(),
            cap,
            last_dump: None,
            pending: None,
            dumps: 0,
        }
    }

    fn push(&mut self, f: TappedFrame) {
        self.frames.push_back(f);
        while self.frames.len() > self.cap
            || self
                .frames
                .front()
                .is_some_and(|old| old.at + self.opts.window < f.at)
        {
            self.frames.pop_front();
        }
    }

    /// Takes new requests; dumps if one is pending and due (or `force`, at shutdown).
    fn service(&mut self, interfaces: &[String], force: bool) -> std::io::Result<()> {
        while let Ok(name) = self.requests.try_recv() {
            self.pending.get_or_insert(name);
        }
        let Some(name) = self.pending else {
            return Ok(());
        };
        let due = self
            .last_dump
            .is_none_or(|(t, _)| t.elapsed() >= self.opts.window);
        if due || force {
            self.pending = None;
            self.dump(name, interfaces)?;
        }
        Ok(())
    }

    fn dump(&mut self, fault: &str, interfaces: &[String]) -> std::io::Result<()> {
        let after = self.last_dump.map(|(_, at)| at);
        let stamp = utc_stamp(wall_now());
        let mut path = self.opts.dir.join(format!("candump-{stamp}-{fault}.log"));
        let mut n = 1;
        while path.exists() {
            path = self
                .opts
                .dir
                .join(format!("candump-{stamp}-{fault}-{n}.log"));
            n += 1;
        }
        // Written under a hidden name and renamed when complete: a reader never sees half a dump.
        let tmp = self.opts.dir.join(".candump-dump.partial");
        let mut out = BufWriter::new(File::create(&tmp)?);
        let mut line = String::with_capacity(64);
        let mut newest = after.unwrap_or(Duration::ZERO);
        for f in &self.frames {
            if after.is_some_and(|a| f.at <= a) {
                continue;
            }
            line.clear();
            format_candump_line(f, iface_name(interfaces, f.bus), &mut line);
            out.write_all(line.as_bytes())?;
            newest = newest.max(f.at);
        }
        out.flush()?;
        out.get_ref().sync_data()?;
        drop(out);
        std::fs::rename(&tmp, &path)?;
        self.last_dump = Some((std::time::Instant::now(), newest));
        self.dumps += 1;
        tracing::warn!(path = %path.display(), fault, "CAN ring dumped");
        self.prune()
    }

    /// Deletes the oldest dumps beyond `max_dumps` (by modification time, then name: two
    /// dumps of one second differ only in the fault's name).
    fn prune(&self) -> std::io::Result<()> {
        let mut dumps: Vec<(SystemTime, PathBuf)> = std::fs::read_dir(&self.opts.dir)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(is_dump_name)
            })
            .map(|p| {
                let t = std::fs::metadata(&p)
                    .and_then(|m| m.modified())
                    .unwrap_or(UNIX_EPOCH);
                (t, p)
            })
            .collect();
        dumps.sort();
        let excess = dumps.len().saturating_sub(self.opts.max_dumps as usize);
        for (_, p) in &dumps[..excess] {
            std::fs::remove_file(p)?;
        }
        Ok(())
    }
}

/// `candump-YYYY-MM-DD_HHMMSS-<fault>[-n].log`.
fn is_dump_name(n: &str) -> bool {
    let b = n.as_bytes();
    n.starts_with("candump-")
        && n.ends_with(".log")
        && b.len() > 26
        && b[8..12].iter().all(u8::is_ascii_digit)
        && b[12] == b'-'
        && b[15] == b'-'
        && b[18] == b'_'
        && b[19..25].iter().all(u8::is_ascii_digit)
        && b[25] == b'-'
}

/// `YYYY-MM-DD_HHMMSS` (UTC) of a time since the Unix epoch, as `candump -l` names its files.
pub fn utc_stamp(t: Duration) -> String {
    let secs = t.as_secs();
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}_{:02}{:02}{:02}",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

fn iface_name(interfaces: &[String], bus: BusIndex) -> &str {
    interfaces
        .get(usize::from(bus.0))
        .map_or("can?", String::as_str)
}

fn write_loop(
    mut log: Option<RotatingLog>,
    mut ring: Option<Ring>,
    interfaces: Vec<String>,
    mut source: CandumpSource,
    stop: Arc<AtomicBool>,
) -> std::io::Result<CandumpSummary> {
    let mut line = String::with_capacity(64);
    let mut written = 0u64;
    let mut last = Duration::ZERO;
    loop {
        // Read the flag before draining, so frames pushed before `finish` are all written.
        let stopping = stop.load(Ordering::Acquire);
        let mut any = false;
        while let Ok(mut f) = source.rx.pop() {
            // The log's time never goes backwards (`canplayer` and `log2asc` need it): a
            // received frame's kernel stamp can lie before the wall-clock stamp of a frame the
            // tap saw sent just before it (measured over vcan: the HIL replay check failed on
            // "timestamps go backwards"); it is raised to that stamp, losing at most the time
            // the frame waited in the socket.
            f.at = f.at.max(last);
            last = f.at;
            if let Some(log) = &mut log {
                line.clear();
                format_candump_line(&f, iface_name(&interfaces, f.bus), &mut line);
                log.write_line(line.as_bytes())?;
                written += 1;
            }
            if let Some(r) = &mut ring {
                r.push(f);
            }
            any = true;
        }
        // Dumps after the drain: the frames up to the fault are in the ring.
        if let Some(r) = &mut ring {
            r.service(&interfaces, stopping)?;
        }
        if stopping {
            break;
        }
        if !any {
            if let Some(log) = &mut log {
                log.flush()?;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let rotations = match log {
        Some(l) => l.close()?,
        None => 0,
    };
    Ok(CandumpSummary {
        frames_written: written,
        dropped: source.dropped.load(Ordering::Relaxed),
        rotations,
        dumps: ring.map_or(0, |r| r.dumps),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(id: u32, bytes: &[u8]) -> WireFrame {
        let mut d = [0u8; 8];
        d[..bytes.len()].copy_from_slice(bytes);
        WireFrame {
            kind: WireKind::Data,
            extended: id > 0x7FF,
            id,
            len: bytes.len() as u8,
            data: d,
        }
    }

    #[test]
    fn candump_lines_have_the_candump_log_format() {
        let at = Duration::new(1_436_509_052, 249_713_000);
        let f = TappedFrame {
            at,
            bus: BusIndex(0),
            frame: data(0x123, &[0xDE, 0xAD, 0xBE, 0xEF]),
        };
        let mut s = String::new();
        format_candump_line(&f, "can0", &mut s);
        assert_eq!(s, "(1436509052.249713) can0 123#DEADBEEF\n");
        let sync = TappedFrame {
            frame: data(0x80, &[]),
            ..f
        };
        s.clear();
        format_candump_line(&sync, "can3", &mut s);
        assert_eq!(s, "(1436509052.249713) can3 080#\n");
    }

    #[test]
    fn extended_ids_remote_and_error_frames_are_written_as_candump_writes_them() {
        let at = Duration::new(1_766_630_000, 1_000);
        let line = |frame| {
            let mut s = String::new();
            format_candump_line(
                &TappedFrame {
                    at,
                    bus: BusIndex(1),
                    frame,
                },
                "can1",
                &mut s,
            );
            s
        };
        // 29-bit ids keep all their bits (they were masked to 11 before).
        assert_eq!(
            line(data(0x1ABC_DEF0, &[1, 2])),
            "(1766630000.000001) can1 1ABCDEF0#0102\n"
        );
        // A small extended id is still 8 digits: the length tells candump it is extended.
        let mut small = data(0x123, &[]);
        small.extended = true;
        assert_eq!(line(small), "(1766630000.000001) can1 00000123#\n");
        // Bus-off (CAN_ERR_BUSOFF 0x40) with the error flag, and its 8 data bytes.
        let err = WireFrame {
            kind: WireKind::Error,
            extended: false,
            id: 0x40,
            len: 8,
            data: [0, 0x10, 0, 0, 0, 0, 0x80, 0x05],
        };
        assert_eq!(
            line(err),
            "(1766630000.000001) can1 20000040#0010000000008005\n"
        );
        let rtr = WireFrame {
            kind: WireKind::Remote,
            extended: false,
            id: 0x701,
            len: 1,
            data: [0; 8],
        };
        assert_eq!(line(rtr), "(1766630000.000001) can1 701#R1\n");
        let rtr0 = WireFrame { len: 0, ..rtr };
        assert_eq!(line(rtr0), "(1766630000.000001) can1 701#R\n");
    }

    #[test]
    fn protocol_frames_are_tapped_with_their_id_and_data() {
        let (mut tap, mut source) = candump_channel(4);
        let id = can_protocol::CanId::new(0x181).expect("id");
        let frame = can_protocol::Frame::new(id, &[0x37, 0x06, 1, 2, 3, 4, 5, 6]).expect("frame");
        assert!(tap.record_frame(BusIndex(2), &frame));
        let f = source.rx.pop().expect("queued");
        assert_eq!((f.bus, f.frame.id, f.frame.len), (BusIndex(2), 0x181, 8));
        let mut s = String::new();
        format_candump_line(&f, "can2", &mut s);
        assert!(s.ends_with(") can2 181#3706010203040506\n"), "{s}");
        // A kernel stamp is kept as it came.
        let k = UNIX_EPOCH + Duration::new(1_766_630_000, 123_456_000);
        assert!(tap.record_wire(BusIndex(0), &data(0x701, &[5]), Some(k)));
        let f = source.rx.pop().expect("queued");
        assert_eq!(f.at, Duration::new(1_766_630_000, 123_456_000));
    }

    #[test]
    fn a_full_tap_drops_and_counts_without_blocking() {
        let (mut tap, _source) = candump_channel(4);
        let accepted = (0..10)
            .filter(|i| tap.record(BusIndex(0), 0x180 + i, &[1, 2]))
            .count();
        assert_eq!(accepted, 4);
        assert_eq!(tap.dropped(), 6);
    }

    #[test]
    fn utc_stamps_name_files_as_candump_does() {
        assert_eq!(utc_stamp(Duration::ZERO), "1970-01-01_000000");
        // 2026-12-25 01:40:54 UTC.
        assert_eq!(
            utc_stamp(Duration::from_secs(1_798_162_854)),
            "2026-12-25_014054"
        );
        // 2024-02-29 23:59:59 UTC (leap day).
        assert_eq!(
            utc_stamp(Duration::from_secs(1_709_251_199)),
            "2024-02-29_235959"
        );
        assert!(is_dump_name("candump-2026-12-25_014054-heartbeat_lost.log"));
        assert!(!is_dump_name("bus.log"));
        assert!(!is_dump_name("candump-2026-12-25.log"));
    }
}
