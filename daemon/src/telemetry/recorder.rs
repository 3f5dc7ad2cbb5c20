//! The daemon's telemetry path: a real-time producer feeding a lock-free SPSC queue, and a writer
//! thread that formats rows into buffered, size-bounded, rotating files.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, UNIX_EPOCH};

use super::error::{Result, TelemetryError};
use super::format::{
    CsvWriter, Event, MAX_AUX_LINE_BYTES, MAX_END_LINE_BYTES, MAX_VALUE_CHARS, Metadata,
    sidecar_path,
};
use super::mcap_file::McapWriter;
use super::schema::Schema;

/// The file format of a recording: CSV (`.csv`, a text export PlotJuggler and pandas read) or MCAP
/// (`.mcap`, JSON-schema channels, LZ4-compressed chunks: Foxglove Studio, PlotJuggler's MCAP
/// loader). Config value `"csv"` / `"mcap"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FileFormat {
    /// `.csv`
    #[default]
    Csv,
    /// `.mcap`
    Mcap,
}

impl FileFormat {
    /// The file extension without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            FileFormat::Csv => "csv",
            FileFormat::Mcap => "mcap",
        }
    }

    /// The format of a path by its extension (`.mcap` → MCAP, anything else CSV).
    pub fn of_path(path: &Path) -> Self {
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
        {
            FileFormat::Mcap
        } else {
            FileFormat::Csv
        }
    }
}

/// Settings of the [`Recorder`]. Disk use is bounded by `max_bytes_per_file × max_files`.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderConfig {
    /// Directory of the telemetry files (created if missing). Default `/var/lib/clampd/telemetry`.
    pub dir: PathBuf,
    /// File name prefix: files are `<prefix>-<UTC start>-<part>.csv` (or `.mcap`). Default
    /// `clampd`.
    pub file_prefix: String,
    /// CSV or MCAP. Default CSV.
    pub format: FileFormat,
    /// A file is closed and the next part opened before it would exceed this size. Default 64 MiB.
    pub max_bytes_per_file: u64,
    /// At most this many `<prefix>-*.csv` / `<prefix>-*.mcap` files are kept in `dir`; the oldest
    /// is deleted when a new one is opened. Default 32.
    pub max_files: usize,
    /// Capacity of the row queue, in rows. Default 2000 (2 s at 1 kHz).
    pub queue_rows: usize,
    /// Capacity of the event queue. Default 256.
    pub queue_events: usize,
    /// The open file is flushed at least this often. Default 200 ms.
    pub flush_interval: Duration,
    /// The writer sleeps this long when the queue is empty. Default 2 ms.
    pub poll_interval: Duration,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("/var/lib/clampd/telemetry"),
            file_prefix: "clampd".into(),
            format: FileFormat::Csv,
            max_bytes_per_file: 64 << 20,
            max_files: 32,
            queue_rows: 2000,
            queue_events: 256,
            flush_interval: Duration::from_millis(200),
            poll_interval: Duration::from_millis(2),
        }
    }
}

impl RecorderConfig {
    /// Checks every setting; the error names the key and the value.
    pub fn validate(&self) -> Result<()> {
        let bad =
            |key, value: String, reason| Err(TelemetryError::InvalidConfig { key, value, reason });
        if self.file_prefix.is_empty()
            || !self
                .file_prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.')
        {
            return bad(
                "file_prefix",
                format!("{:?}", self.file_prefix),
                "must be non-empty ASCII letters, digits, `_`, `-` or `.`",
            );
        }
        if self.max_bytes_per_file == 0 {
            return bad("max_bytes_per_file", "0".into(), "must be positive");
        }
        if self.max_files == 0 {
            return bad("max_files", "0".into(), "must be at least 1");
        }
        if self.queue_rows == 0 {
            return bad("queue_rows", "0".into(), "must be at least 1");
        }
        if self.queue_events == 0 {
            return bad("queue_events", "0".into(), "must be at least 1");
        }
        if self.flush_interval.is_zero() {
            return bad("flush_interval", "0 s".into(), "must be positive");
        }
        if self.poll_interval.is_zero() || self.poll_interval > Duration::from_secs(1) {
            return bad(
                "poll_interval",
                format!("{:?}", self.poll_interval),
                "must be in (0, 1 s]",
            );
        }
        Ok(())
    }
}

/// What happened to a pushed row or event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PushOutcome {
    /// In the queue; the writer will write it.
    Queued,
    /// No recording is running: nothing was queued.
    NotRecording,
    /// The queue was full: the item was dropped and counted.
    Dropped,
}

/// Counters of the recorder since it was spawned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderStats {
    /// Whether a recording is running.
    pub recording: bool,
    /// Rows queued by the producer.
    pub rows_queued: u64,
    /// Rows dropped because the queue was full.
    pub rows_dropped: u64,
    /// Events dropped because the event queue was full.
    pub events_dropped: u64,
    /// Rows written to files.
    pub rows_written: u64,
    /// Whether a write failed (the recording was then stopped; `stop` reports the error).
    pub write_failed: bool,
}

/// The outcome of one recording.
#[derive(Debug)]
pub struct RecordingSummary {
    /// Files of this recording still on disk, oldest first.
    pub files: Vec<PathBuf>,
    /// Files of this recording deleted by the `max_files` bound.
    pub deleted: Vec<PathBuf>,
    /// Rows written.
    pub rows_written: u64,
    /// Rows dropped by a full queue during the recording.
    pub rows_dropped: u64,
    /// Inline events written.
    pub events_written: u64,
    /// Bytes written over all parts.
    pub bytes_written: u64,
    /// The write error that ended the recording early, if any.
    pub failure: Option<TelemetryError>,
}

#[derive(Debug, Default)]
struct Shared {
    recording: AtomicBool,
    rows_queued: AtomicU64,
    rows_dropped: AtomicU64,
    events_dropped: AtomicU64,
    rows_written: AtomicU64,
    write_failed: AtomicBool,
}

/// The real-time side: owned by the control thread. Pushing is a bounded copy into a preallocated
/// ring buffer: no allocation, no lock, no system call, never blocks.
#[derive(Debug)]
pub struct TelemetryProducer {
    rows: rtrb::Producer<f64>,
    events: rtrb::Producer<Event>,
    width: usize,
    shared: Arc<Shared>,
}

impl TelemetryProducer {
    /// Queues one row (one value per schema column). A full queue drops the row and counts it;
    /// without a running recording nothing is queued. Errors only on a row of the wrong width.
    pub fn push_row(&mut self, row: &[f64]) -> Result<PushOutcome> {
        if row.len() != self.width {
            return Err(TelemetryError::RowWidth {
                expected: self.width,
                found: row.len(),
            });
        }
        if !self.shared.recording.load(Ordering::Acquire) {
            return Ok(PushOutcome::NotRecording);
        }
        match self.rows.push_entire_slice(row) {
            Ok(()) => {
                self.shared.rows_queued.fetch_add(1, Ordering::Relaxed);
                Ok(PushOutcome::Queued)
            }
            Err(_) => {
                self.shared.rows_dropped.fetch_add(1, Ordering::Relaxed);
                Ok(PushOutcome::Dropped)
            }
        }
    }

    /// Queues an event raised while recording (written inline at the current position).
    pub fn push_event(&mut self, event: Event) -> PushOutcome {
        if !self.shared.recording.load(Ordering::Acquire) {
            return PushOutcome::NotRecording;
        }
        match self.events.push(event) {
            Ok(()) => PushOutcome::Queued,
            Err(_) => {
                self.shared.events_dropped.fetch_add(1, Ordering::Relaxed);
                PushOutcome::Dropped
            }
        }
    }

    /// Values per row (the schema's column count).
    pub fn width(&self) -> usize {
        self.width
    }

    /// Whether a recording is running (rows pushed now are kept).
    pub fn is_recording(&self) -> bool {
        self.shared.recording.load(Ordering::Acquire)
    }

    /// Rows dropped by a full queue since the recorder was spawned.
    pub fn dropped_rows(&self) -> u64 {
        self.shared.rows_dropped.load(Ordering::Relaxed)
    }
}

enum Command {
    Start {
        meta: Box<Metadata>,
        reply: mpsc::Sender<Result<PathBuf>>,
    },
    Stop {
        reply: mpsc::Sender<Result<RecordingSummary>>,
    },
    Shutdown {
        reply: mpsc::Sender<Option<RecordingSummary>>,
    },
}

/// The non-real-time side: owns the writer thread; `start`/`stop` a recording at run time (the
/// operator's `clampd ctl record start|stop`). Dropping it stops any recording and joins the thread.
#[derive(Debug)]
pub struct Recorder {
    commands: mpsc::Sender<Command>,
    thread: Option<JoinHandle<()>>,
    shared: Arc<Shared>,
    schema: Arc<Schema>,
}

impl Recorder {
    /// Validates `config`, preallocates the queues and spawns the writer thread. Returns the
    /// recorder and the producer for the real-time thread.
    pub fn spawn(config: RecorderConfig, schema: Schema) -> Result<(Self, TelemetryProducer)> {
        config.validate()?;
        let width = schema.len();
        let capacity =
            config
                .queue_rows
                .checked_mul(width)
                .ok_or_else(|| TelemetryError::InvalidConfig {
                    key: "queue_rows",
                    value: config.queue_rows.to_string(),
                    reason: "queue_rows × columns overflows",
                })?;
        let (rows_tx, rows_rx) = rtrb::RingBuffer::<f64>::new(capacity);
        let (events_tx, events_rx) = rtrb::RingBuffer::<Event>::new(config.queue_events);
        let shared = Arc::new(Shared::default());
        let schema = Arc::new(schema);
        let (commands, commands_rx) = mpsc::channel();
        let known_files = existing_files(&config.dir, &config.file_prefix);
        let writer = Writer {
            row: vec![0.0; width],
            row_bytes_max: (width * (MAX_VALUE_CHARS + 1)) as u64,
            config,
            schema: Arc::clone(&schema),
            rows: rows_rx,
            events: events_rx,
            shared: Arc::clone(&shared),
            commands: commands_rx,
            active: None,
            known_files,
        };
        let thread = std::thread::Builder::new()
            .name("clampd-telemetry".into())
            .spawn(move || writer.run())
            .map_err(|source| TelemetryError::Io {
                path: PathBuf::from("<telemetry writer thread>"),
                source,
            })?;
        let producer = TelemetryProducer {
            rows: rows_tx,
            events: events_tx,
            width,
            shared: Arc::clone(&shared),
        };
        Ok((
            Self {
                commands,
                thread: Some(thread),
                shared,
                schema,
            },
            producer,
        ))
    }

    /// Starts a recording described by `meta`; returns the path of its first file. Rows pushed
    /// from now on are written.
    pub fn start(&self, meta: Metadata) -> Result<PathBuf> {
        meta.validate()?;
        let (reply, rx) = mpsc::channel();
        self.commands
            .send(Command::Start {
                meta: Box::new(meta),
                reply,
            })
            .map_err(|_| TelemetryError::WriterGone)?;
        rx.recv().map_err(|_| TelemetryError::WriterGone)?
    }

    /// Stops the recording: rows queued before the call are written, the file gets its `# end:`
    /// line and is flushed.
    pub fn stop(&self) -> Result<RecordingSummary> {
        let (reply, rx) = mpsc::channel();
        self.commands
            .send(Command::Stop { reply })
            .map_err(|_| TelemetryError::WriterGone)?;
        rx.recv().map_err(|_| TelemetryError::WriterGone)?
    }

    /// Whether a recording is running.
    pub fn is_recording(&self) -> bool {
        self.shared.recording.load(Ordering::Acquire)
    }

    /// Counters since spawn.
    pub fn stats(&self) -> RecorderStats {
        RecorderStats {
            recording: self.shared.recording.load(Ordering::Acquire),
            rows_queued: self.shared.rows_queued.load(Ordering::Relaxed),
            rows_dropped: self.shared.rows_dropped.load(Ordering::Relaxed),
            events_dropped: self.shared.events_dropped.load(Ordering::Relaxed),
            rows_written: self.shared.rows_written.load(Ordering::Relaxed),
            write_failed: self.shared.write_failed.load(Ordering::Relaxed),
        }
    }

    /// The schema rows are written with.
    pub fn schema(&self) -> &Schema {
        &self.schema
    }

    /// Stops any running recording (returning its summary) and joins the writer thread.
    pub fn shutdown(mut self) -> Result<Option<RecordingSummary>> {
        self.shutdown_inner()
    }

    fn shutdown_inner(&mut self) -> Result<Option<RecordingSummary>> {
        let Some(thread) = self.thread.take() else {
            return Ok(None);
        };
        let (reply, rx) = mpsc::channel();
        let summary = if self.commands.send(Command::Shutdown { reply }).is_ok() {
            rx.recv().ok().flatten()
        } else {
            None
        };
        thread.join().map_err(|_| TelemetryError::WriterGone)?;
        Ok(summary)
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let _ = self.shutdown_inner();
    }
}

/// Files `<prefix>-*.csv` and `<prefix>-*.mcap` already in `dir`, oldest first (modification
/// time, then name).
fn existing_files(dir: &Path, prefix: &str) -> VecDeque<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return VecDeque::new();
    };
    let mut files: Vec<(std::time::SystemTime, PathBuf)> = entries
        .filter_map(|e| e.ok())
        .filter(|e| is_ours(&e.file_name().to_string_lossy(), prefix))
        .map(|e| {
            let mtime = e
                .metadata()
                .and_then(|m| m.modified())
                .unwrap_or(UNIX_EPOCH);
            (mtime, e.path())
        })
        .collect();
    files.sort();
    files.into_iter().map(|(_, p)| p).collect()
}

fn is_ours(name: &str, prefix: &str) -> bool {
    name.strip_prefix(prefix).is_some_and(|rest| {
        rest.starts_with('-') && (rest.ends_with(".csv") || rest.ends_with(".mcap"))
    })
}

struct Active {
    meta: Metadata,
    base: String,
    part: u32,
    path: PathBuf,
    writer: Option<PartWriter>,
    files: Vec<PathBuf>,
    deleted: Vec<PathBuf>,
    rows: u64,
    events: u64,
    bytes_closed: u64,
    dropped_seen: u64,
    dropped: u64,
    last_flush: Instant,
    failure: Option<TelemetryError>,
}

struct Writer {
    config: RecorderConfig,
    schema: Arc<Schema>,
    rows: rtrb::Consumer<f64>,
    events: rtrb::Consumer<Event>,
    shared: Arc<Shared>,
    commands: mpsc::Receiver<Command>,
    row: Vec<f64>,
    row_bytes_max: u64,
    active: Option<Active>,
    known_files: VecDeque<PathBuf>,
}

/// Rows formatted per pass before the writer looks at its commands again.
const ROWS_PER_PASS: usize = 512;

impl Writer {
    fn run(mut self) {
        loop {
            let moved = self.pump(ROWS_PER_PASS);
            let command = if moved == 0 {
                match self.commands.recv_timeout(self.config.poll_interval) {
                    Ok(c) => Some(c),
                    Err(mpsc::RecvTimeoutError::Timeout) => None,
                    Err(mpsc::RecvTimeoutError::Disconnected) => break,
                }
            } else {
                match self.commands.try_recv() {
                    Ok(c) => Some(c),
                    Err(mpsc::TryRecvError::Empty) => None,
                    Err(mpsc::TryRecvError::Disconnected) => break,
                }
            };
            match command {
                None => {}
                Some(Command::Start { meta, reply }) => {
                    let _ = reply.send(self.start(*meta));
                }
                Some(Command::Stop { reply }) => {
                    let _ = reply.send(self.stop().ok_or(TelemetryError::NotRecording));
                }
                Some(Command::Shutdown { reply }) => {
                    let _ = reply.send(self.stop());
                    return;
                }
            }
            self.flush_if_due();
        }
        let _ = self.stop();
    }

    /// Moves up to `max_rows` rows and all pending events from the queues to the file; returns
    /// the number of items moved.
    fn pump(&mut self, max_rows: usize) -> usize {
        let width = self.row.len();
        let mut moved = 0;
        while moved < max_rows && self.rows.slots() >= width {
            if self.rows.pop_entire_slice(&mut self.row).is_err() {
                break;
            }
            moved += 1;
            self.note_drops();
            self.write_row();
        }
        while let Ok(event) = self.events.pop() {
            moved += 1;
            self.write_event(&event);
        }
        self.note_drops();
        moved
    }

    fn note_drops(&mut self) {
        let Some(active) = self.active.as_mut() else {
            return;
        };
        let now = self.shared.rows_dropped.load(Ordering::Relaxed);
        if now > active.dropped_seen {
            let n = now - active.dropped_seen;
            active.dropped_seen = now;
            if self.ensure_room(MAX_AUX_LINE_BYTES)
                && let Some(a) = self.active.as_mut()
                && let Some(w) = a.writer.as_mut()
            {
                a.dropped += n;
                if let Err(e) = w.write_dropped(n) {
                    self.fail(e);
                }
            }
        }
    }

    fn write_row(&mut self) {
        if self.active.is_none() || !self.ensure_room(self.row_bytes_max) {
            return;
        }
        let Some(active) = self.active.as_mut() else {
            return;
        };
        let Some(w) = active.writer.as_mut() else {
            return;
        };
        match w.write_row(&self.row) {
            Ok(()) => {
                active.rows += 1;
                self.shared.rows_written.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => self.fail(e),
        }
    }

    fn write_event(&mut self, event: &Event) {
        if self.active.is_none() || !self.ensure_room(MAX_AUX_LINE_BYTES) {
            return;
        }
        if let Some(a) = self.active.as_mut()
            && let Some(w) = a.writer.as_mut()
        {
            match w.write_event(event) {
                Ok(()) => a.events += 1,
                Err(e) => self.fail(e),
            }
        }
    }

    /// Rotates to the next part if `line_bytes` more (plus the end line) would exceed the bound.
    /// Returns whether the active file can take the line.
    fn ensure_room(&mut self, line_bytes: u64) -> bool {
        let max = self.config.max_bytes_per_file;
        let Some(active) = self.active.as_mut() else {
            return false;
        };
        let Some(w) = active.writer.as_ref() else {
            return false;
        };
        if w.size_if_closed() + w.room_for(line_bytes) <= max {
            return true;
        }
        if let Err(e) = self.rotate() {
            self.fail(e);
            return false;
        }
        true
    }

    fn rotate(&mut self) -> Result<()> {
        let Some(active) = self.active.as_mut() else {
            return Err(TelemetryError::NotRecording);
        };
        if let Some(w) = active.writer.take() {
            active.bytes_closed += w.finish()?;
        }
        active.part += 1;
        let part = active.part;
        let base = active.base.clone();
        self.open_part(&base, part)
    }

    /// Opens `<base>-<part>.csv` (or `.mcap`), deleting the oldest files first so at most
    /// `max_files` remain.
    fn open_part(&mut self, base: &str, part: u32) -> Result<()> {
        while self.known_files.len() >= self.config.max_files {
            let Some(old) = self.known_files.pop_front() else {
                break;
            };
            // A CSV goes with its metadata sidecar.
            for path in [sidecar_path(&old), old.clone()] {
                match std::fs::remove_file(&path) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(source) => return Err(TelemetryError::Io { path, source }),
                }
            }
            if let Some(active) = self.active.as_mut()
                && let Some(pos) = active.files.iter().position(|f| *f == old)
            {
                active.files.remove(pos);
                active.deleted.push(old);
            }
        }
        let ext = self.config.format.extension();
        let path = self.config.dir.join(format!("{base}-{part:04}.{ext}"));
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|source| TelemetryError::Io {
                path: path.clone(),
                source,
            })?;
        let Some(active) = self.active.as_mut() else {
            return Err(TelemetryError::NotRecording);
        };
        let out = BufWriter::with_capacity(256 * 1024, file);
        let writer = match self.config.format {
            FileFormat::Csv => PartWriter::Csv(
                CsvWriter::with_part(out, path.clone(), &self.schema, &active.meta, part)?
                    .with_sidecar(sidecar_path(&path))?,
            ),
            FileFormat::Mcap => PartWriter::Mcap(McapWriter::new(
                out,
                path.clone(),
                &self.schema,
                &active.meta,
                part,
                mcap_chunk_bytes(self.config.max_bytes_per_file),
            )?),
        };
        active.writer = Some(writer);
        active.path = path.clone();
        active.files.push(path.clone());
        self.known_files.push_back(path);
        Ok(())
    }

    fn start(&mut self, meta: Metadata) -> Result<PathBuf> {
        if let Some(active) = &self.active {
            return Err(TelemetryError::AlreadyRecording {
                path: active.path.clone(),
            });
        }
        // A fresh part must take the header, the largest line (a row or an event/drop note) and
        // the end; `ensure_room` relies on it after rotating.
        let (header_bytes, row_bytes) = match self.config.format {
            FileFormat::Csv => (
                self.schema.header_line().len() as u64 + 1 + MAX_END_LINE_BYTES,
                self.row_bytes_max.max(MAX_AUX_LINE_BYTES),
            ),
            FileFormat::Mcap => {
                let probe = McapWriter::new(
                    std::io::Cursor::new(Vec::new()),
                    "<size probe>",
                    &self.schema,
                    &meta,
                    u32::MAX,
                    mcap_chunk_bytes(self.config.max_bytes_per_file),
                )?;
                let w = PartWriter::Probe(probe);
                (w.size_if_closed(), w.room_for(self.row_bytes_max))
            }
        };
        if header_bytes + row_bytes > self.config.max_bytes_per_file {
            return Err(TelemetryError::FileBoundTooSmall {
                max_bytes: self.config.max_bytes_per_file,
                header_bytes,
                row_bytes,
            });
        }
        std::fs::create_dir_all(&self.config.dir).map_err(|source| TelemetryError::Io {
            path: self.config.dir.clone(),
            source,
        })?;
        let stamp = file_stamp(&meta);
        let mut base = format!("{}-{stamp}", self.config.file_prefix);
        let mut run = 1;
        let ext = self.config.format.extension();
        while self.config.dir.join(format!("{base}-0000.{ext}")).exists() {
            base = format!("{}-{stamp}-r{run}", self.config.file_prefix);
            run += 1;
        }
        // Rows left over from a push that raced with the last stop belong to no recording.
        let stale = self.rows.slots() / self.row.len().max(1);
        for _ in 0..stale {
            let _ = self.rows.pop_entire_slice(&mut self.row);
        }
        while self.events.pop().is_ok() {}
        self.active = Some(Active {
            meta,
            base: base.clone(),
            part: 0,
            path: PathBuf::new(),
            writer: None,
            files: Vec::new(),
            deleted: Vec::new(),
            rows: 0,
            events: 0,
            bytes_closed: 0,
            dropped_seen: self.shared.rows_dropped.load(Ordering::Relaxed),
            dropped: 0,
            last_flush: Instant::now(),
            failure: None,
        });
        if let Err(e) = self.open_part(&base, 0) {
            self.active = None;
            return Err(e);
        }
        self.shared.write_failed.store(false, Ordering::Relaxed);
        self.shared.recording.store(true, Ordering::Release);
        Ok(self
            .active
            .as_ref()
            .map(|a| a.path.clone())
            .unwrap_or_default())
    }

    fn stop(&mut self) -> Option<RecordingSummary> {
        self.active.as_ref()?;
        self.shared.recording.store(false, Ordering::Release);
        // Everything pushed before the flag dropped is in the queues now.
        while self.pump(usize::MAX) > 0 {}
        let mut active = self.active.take()?;
        let mut bytes = active.bytes_closed;
        if let Some(w) = active.writer.take() {
            match w.finish() {
                Ok(b) => bytes += b,
                Err(e) => {
                    active.failure.get_or_insert(e);
                }
            }
        }
        Some(RecordingSummary {
            files: active.files,
            deleted: active.deleted,
            rows_written: active.rows,
            rows_dropped: active.dropped,
            events_written: active.events,
            bytes_written: bytes,
            failure: active.failure,
        })
    }

    fn flush_if_due(&mut self) {
        let interval = self.config.flush_interval;
        let Some(active) = self.active.as_mut() else {
            return;
        };
        if active.last_flush.elapsed() < interval {
            return;
        }
        active.last_flush = Instant::now();
        if let Some(w) = active.writer.as_mut()
            && let Err(e) = w.flush()
        {
            self.fail(e);
        }
    }

    /// A write failed: keep the error for `stop`, stop accepting rows, close the file.
    fn fail(&mut self, e: TelemetryError) {
        self.shared.write_failed.store(true, Ordering::Relaxed);
        self.shared.recording.store(false, Ordering::Release);
        if let Some(active) = self.active.as_mut() {
            active.writer = None;
            active.failure.get_or_insert(e);
        }
    }
}

/// `20261214T105606Z` from the recording's start time.
fn file_stamp(meta: &Metadata) -> String {
    let utc = super::format::format_utc(meta.start_time).unwrap_or_default();
    // 2026-12-14T10:56:06.123456789Z -> 20261214T105606Z
    let compact: String = utc
        .chars()
        .take(19)
        .filter(|c| c.is_ascii_digit() || *c == 'T')
        .collect();
    format!("{compact}Z")
}

/// The uncompressed chunk size of MCAP parts: 1 MiB, or an eighth of a small file bound (4 KiB at
/// least), so an open chunk never dominates the size bound.
fn mcap_chunk_bytes(max_bytes_per_file: u64) -> u64 {
    (max_bytes_per_file / 8).clamp(
        4096,
        McapWriter::<std::io::Cursor<Vec<u8>>>::DEFAULT_CHUNK_BYTES,
    )
}

/// The open part of a recording, in its format.
enum PartWriter {
    Csv(CsvWriter<BufWriter<File>>),
    Mcap(McapWriter<BufWriter<File>>),
    /// Only to size a fresh MCAP part before the first is opened.
    Probe(McapWriter<std::io::Cursor<Vec<u8>>>),
}

impl PartWriter {
    /// The file's size if it were closed now (an upper bound for MCAP).
    fn size_if_closed(&self) -> u64 {
        match self {
            PartWriter::Csv(w) => w.bytes_written() + MAX_END_LINE_BYTES,
            PartWriter::Mcap(w) => w.worst_case_bytes(),
            PartWriter::Probe(w) => w.worst_case_bytes(),
        }
    }

    /// Bytes to keep free for a line of at most `csv_line_bytes` as CSV (a row, an event or a drop
    /// note); for MCAP the worst case of one row's messages or an event.
    fn room_for(&self, csv_line_bytes: u64) -> u64 {
        let mcap = |row_max: u64| {
            let m = row_max.max(MAX_AUX_LINE_BYTES + 256);
            m + m / 200 + 64
        };
        match self {
            PartWriter::Csv(_) => csv_line_bytes,
            PartWriter::Mcap(w) => mcap(w.row_bytes_max()),
            PartWriter::Probe(w) => mcap(w.row_bytes_max()),
        }
    }

    fn write_row(&mut self, row: &[f64]) -> Result<()> {
        match self {
            PartWriter::Csv(w) => w.write_row(row),
            PartWriter::Mcap(w) => w.write_row(row),
            PartWriter::Probe(w) => w.write_row(row),
        }
    }

    fn write_event(&mut self, e: &Event) -> Result<()> {
        match self {
            PartWriter::Csv(w) => w.write_event(e),
            PartWriter::Mcap(w) => w.write_event(e),
            PartWriter::Probe(w) => w.write_event(e),
        }
    }

    fn write_dropped(&mut self, n: u64) -> Result<()> {
        match self {
            PartWriter::Csv(w) => w.write_dropped(n),
            PartWriter::Mcap(w) => w.write_dropped(n),
            PartWriter::Probe(w) => w.write_dropped(n),
        }
    }

    fn flush(&mut self) -> Result<()> {
        match self {
            PartWriter::Csv(w) => w.flush(),
            PartWriter::Mcap(w) => w.flush(),
            PartWriter::Probe(w) => w.flush(),
        }
    }

    /// Closes the part (CSV: the `# end:` line; MCAP: the end record, summary and footer);
    /// returns its bytes.
    fn finish(self) -> Result<u64> {
        match self {
            PartWriter::Csv(w) => w.finish().map(|(_, b)| b),
            PartWriter::Mcap(w) => w.finish(),
            PartWriter::Probe(w) => w.finish(),
        }
    }
}

/// A telemetry file in the format its extension names (`.mcap` → MCAP, otherwise CSV), for
/// writers that are not the recorder (the simulation's `--telemetry FILE`).
pub struct FileWriter(PartWriter);

impl std::fmt::Debug for FileWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = match &self.0 {
            PartWriter::Csv(_) => "csv",
            _ => "mcap",
        };
        f.debug_tuple("FileWriter").field(&kind).finish()
    }
}

impl FileWriter {
    /// Creates `path` and writes its header (CSV) or header, schemas, channels and metadata (MCAP).
    pub fn create(path: &Path, schema: &Schema, meta: &Metadata) -> Result<Self> {
        let file = File::create(path).map_err(|source| TelemetryError::Io {
            path: path.to_owned(),
            source,
        })?;
        let out = BufWriter::with_capacity(256 * 1024, file);
        Ok(Self(match FileFormat::of_path(path) {
            FileFormat::Csv => PartWriter::Csv(
                CsvWriter::new(out, path, schema, meta)?.with_sidecar(sidecar_path(path))?,
            ),
            FileFormat::Mcap => PartWriter::Mcap(McapWriter::new(
                out,
                path,
                schema,
                meta,
                0,
                McapWriter::<BufWriter<File>>::DEFAULT_CHUNK_BYTES,
            )?),
        }))
    }

    /// Writes one row.
    pub fn write_row(&mut self, row: &[f64]) -> Result<()> {
        self.0.write_row(row)
    }

    /// Writes an event at the current position.
    pub fn write_event(&mut self, event: &Event) -> Result<()> {
        self.0.write_event(event)
    }

    /// Closes the file; returns its bytes.
    pub fn finish(self) -> Result<u64> {
        self.0.finish()
    }
}

/// Writes a read run to `path` in the format its extension names: an MCAP recording exported as
/// CSV (with its sidecar) for pandas or a spreadsheet, or a CSV converted to MCAP for Foxglove.
/// The rows, schema, metadata and events are kept (the events as the new file's schedule); the
/// run's dropped rows are noted once at the end. Returns the bytes written.
pub fn export(run: &super::Telemetry, path: &Path) -> Result<u64> {
    let mut w = FileWriter::create(path, run.schema(), run.metadata())?;
    let columns: Vec<&[f64]> = (0..run.schema().len())
        .map(|c| run.require(run.schema().columns()[c].name()))
        .collect::<Result<_>>()?;
    let mut row = vec![0.0; columns.len()];
    for r in 0..run.rows() {
        for (v, col) in row.iter_mut().zip(&columns) {
            *v = col[r];
        }
        w.write_row(&row)?;
    }
    if run.dropped_rows() > 0 {
        w.0.write_dropped(run.dropped_rows())?;
    }
    w.finish()
}
