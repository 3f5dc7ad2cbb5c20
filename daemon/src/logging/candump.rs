//! The candump-format bus log: a frame tap for the engine (real-time side) and a writer thread.
//!
//! Line format, as `candump -l` writes and `canplayer` reads: `(1436509052.249713) can0 123#DEADBEEF`
//! — wall-clock seconds and microseconds, interface, 3-hex-digit standard id, data bytes in hex.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use rtrb::{Consumer, Producer, RingBuffer};

use crate::rt::BusIndex;

/// One frame seen on a bus, as the tap stores it (`Copy`, 24 bytes of payload and header).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TappedFrame {
    /// Wall-clock time since the Unix epoch.
    pub at: Duration,
    /// The bus (index into `[[bus]]`).
    pub bus: BusIndex,
    /// 11-bit identifier.
    pub id: u16,
    /// Data length, 0..=8.
    pub len: u8,
    /// Data (the first `len` bytes are valid).
    pub data: [u8; 8],
}

/// The engine's end: push frames without allocating; a full queue drops and counts.
#[derive(Debug)]
pub struct FrameTap {
    tx: Producer<TappedFrame>,
    dropped: Arc<AtomicU64>,
}

impl FrameTap {
    /// Records a frame seen now (wall clock). Data beyond 8 bytes is cut. Returns false if the
    /// queue was full (the frame is counted as dropped).
    pub fn record(&mut self, bus: BusIndex, id: u16, data: &[u8]) -> bool {
        let at = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or(Duration::ZERO);
        self.record_at(at, bus, id, data)
    }

    /// Records a frame with an explicit timestamp (e.g. the socket's receive timestamp).
    pub fn record_at(&mut self, at: Duration, bus: BusIndex, id: u16, data: &[u8]) -> bool {
        let len = data.len().min(8);
        let mut d = [0u8; 8];
        d[..len].copy_from_slice(&data[..len]);
        let f = TappedFrame {
            at,
            bus,
            id: id & 0x7FF,
            len: len as u8,
            data: d,
        };
        if self.tx.push(f).is_ok() {
            true
        } else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    /// Records a `can_protocol` frame seen now (wall clock).
    pub fn record_frame(&mut self, bus: BusIndex, frame: &can_protocol::Frame) -> bool {
        self.record(bus, frame.id().raw(), frame.data())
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
        "({}.{:06}) {} {:03X}#",
        f.at.as_secs(),
        f.at.subsec_micros(),
        iface,
        f.id
    );
    for b in &f.data[..usize::from(f.len.min(8))] {
        let _ = write!(out, "{b:02X}");
    }
    out.push('\n');
}

/// What the writer wrote when it stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CandumpSummary {
    /// Lines written.
    pub frames_written: u64,
    /// Frames the tap dropped (queue full).
    pub dropped: u64,
}

/// The writer thread.
#[derive(Debug)]
pub struct CandumpWriter {
    stop: Arc<AtomicBool>,
    join: JoinHandle<std::io::Result<CandumpSummary>>,
    path: PathBuf,
}

impl CandumpWriter {
    /// Creates (truncates) `path` and starts writing frames from `source`; `interfaces[i]` names
    /// bus i.
    pub fn spawn(
        path: &Path,
        interfaces: Vec<String>,
        source: CandumpSource,
    ) -> std::io::Result<CandumpWriter> {
        let file = File::create(path)?;
        let stop = Arc::new(AtomicBool::new(false));
        let thread_stop = Arc::clone(&stop);
        let join = std::thread::Builder::new()
            .name("clampd-candump".to_owned())
            .spawn(move || write_loop(file, interfaces, source, thread_stop))?;
        Ok(CandumpWriter {
            stop,
            join,
            path: path.to_owned(),
        })
    }

    /// The log file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes what is queued, flushes, closes the file.
    pub fn finish(self) -> std::io::Result<CandumpSummary> {
        self.stop.store(true, Ordering::Release);
        self.join
            .join()
            .map_err(|_| std::io::Error::other("the candump writer thread panicked"))?
    }
}

fn write_loop(
    file: File,
    interfaces: Vec<String>,
    mut source: CandumpSource,
    stop: Arc<AtomicBool>,
) -> std::io::Result<CandumpSummary> {
    let mut out = BufWriter::with_capacity(1 << 16, file);
    let mut line = String::with_capacity(64);
    let mut written = 0u64;
    loop {
        // Read the flag before draining, so frames pushed before `finish` are all written.
        let stopping = stop.load(Ordering::Acquire);
        let mut any = false;
        while let Ok(f) = source.rx.pop() {
            line.clear();
            let iface = interfaces
                .get(usize::from(f.bus.0))
                .map_or("can?", String::as_str);
            format_candump_line(&f, iface, &mut line);
            out.write_all(line.as_bytes())?;
            written += 1;
            any = true;
        }
        if stopping {
            break;
        }
        if !any {
            out.flush()?;
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    out.flush()?;
    out.get_ref().sync_data()?;
    Ok(CandumpSummary {
        frames_written: written,
        dropped: source.dropped.load(Ordering::Relaxed),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candump_lines_have_the_candump_log_format() {
        let f = TappedFrame {
            at: Duration::new(1_436_509_052, 249_713_000),
            bus: BusIndex(0),
            id: 0x123,
            len: 4,
            data: [0xDE, 0xAD, 0xBE, 0xEF, 0, 0, 0, 0],
        };
        let mut s = String::new();
        format_candump_line(&f, "can0", &mut s);
        assert_eq!(s, "(1436509052.249713) can0 123#DEADBEEF\n");
        let sync = TappedFrame {
            id: 0x80,
            len: 0,
            ..f
        };
        s.clear();
        format_candump_line(&sync, "can3", &mut s);
        assert_eq!(s, "(1436509052.249713) can3 080#\n");
    }

    #[test]
    fn protocol_frames_are_tapped_with_their_id_and_data() {
        let (mut tap, mut source) = candump_channel(4);
        let id = can_protocol::CanId::new(0x181).expect("id");
        let frame = can_protocol::Frame::new(id, &[0x37, 0x06, 1, 2, 3, 4, 5, 6]).expect("frame");
        assert!(tap.record_frame(BusIndex(2), &frame));
        let f = source.rx.pop().expect("queued");
        assert_eq!((f.bus, f.id, f.len), (BusIndex(2), 0x181, 8));
        let mut s = String::new();
        format_candump_line(&f, "can2", &mut s);
        assert!(s.ends_with(") can2 181#3706010203040506\n"), "{s}");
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
}
