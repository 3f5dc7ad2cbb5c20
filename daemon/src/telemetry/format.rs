//! The telemetry CSV format: metadata lines, header row, value formatting and the writer.

use std::fmt::{self, Write as _};
use std::io::Write;
use std::path::PathBuf;
use std::str::FromStr;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use super::error::{Result, TelemetryError};
use super::schema::Schema;

/// Value of the first metadata line, `# format: clampd-telemetry`, that identifies the format.
pub const FORMAT_MAGIC: &str = "clampd-telemetry";

/// Version of the format this code writes: 2, the CSV header on the first line and the metadata in
/// a sidecar `<file>.meta.json` (and the same `format_version` in an MCAP file's metadata). The
/// reader also reads version 1 ([`LEGACY_FORMAT_VERSION`]).
pub const FORMAT_VERSION: u32 = 2;

/// Version 1: the metadata as `# key: value` lines before the CSV header (still read).
pub const LEGACY_FORMAT_VERSION: u32 = 1;

/// The sidecar of a CSV telemetry file: `run.csv` → `run.csv.meta.json`.
pub fn sidecar_path(csv: &std::path::Path) -> PathBuf {
    let mut s = csv.as_os_str().to_owned();
    s.push(".meta.json");
    PathBuf::from(s)
}

/// Upper bound on the characters [`write_value`] emits for one value (`-2.2250738585072014e-308`).
pub const MAX_VALUE_CHARS: usize = 24;

/// Capacity of an [`EventLabel`] in bytes of UTF-8.
pub const EVENT_LABEL_CAPACITY: usize = 63;

/// Upper bound on the bytes of an `# event:` or `# dropped:` line, line terminator included.
pub(crate) const MAX_AUX_LINE_BYTES: u64 =
    (9 + 2 * MAX_VALUE_CHARS + 2 + 1 + EVENT_LABEL_CAPACITY + 1) as u64;

/// Run-time events one CSV's sidecar keeps; later ones are only counted (`events_dropped`), so an
/// event storm cannot grow the sidecar, and its rewrite at every flush, without bound.
pub const MAX_SIDECAR_EVENTS: usize = 10_000;

/// Upper bound on the bytes of the `# end: rows=… dropped=…` line.
pub(crate) const MAX_END_LINE_BYTES: u64 = 64;

/// Appends `x` to `out` so that parsing the text with `str::parse::<f64>` gives back the same bits
/// (NaN payloads aside: every NaN is written `NaN`): Rust's shortest round-trip representation,
/// in plain decimal for 1e-5 ≤ |x| < 1e16 and zero, in `e` notation otherwise; `inf`/`-inf` for
/// infinities. At most [`MAX_VALUE_CHARS`] characters.
pub fn write_value(out: &mut String, x: f64) {
    // Writing into a String cannot fail.
    let _ = if x.is_nan() {
        out.write_str("NaN")
    } else if x.is_infinite() {
        out.write_str(if x > 0.0 { "inf" } else { "-inf" })
    } else if x == 0.0 || (1e-5..1e16).contains(&x.abs()) {
        write!(out, "{x}")
    } else {
        write!(out, "{x:e}")
    };
}

/// Where a telemetry file comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The simulation (the emulator's ground truth may be present).
    Sim,
    /// The real robot.
    Robot,
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Source::Sim => "sim",
            Source::Robot => "robot",
        })
    }
}

impl FromStr for Source {
    type Err = TelemetryError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "sim" => Ok(Source::Sim),
            "robot" => Ok(Source::Robot),
            _ => Err(TelemetryError::InvalidMetadata {
                key: "source".into(),
                value: s.into(),
                reason: "expected `sim` or `robot`",
            }),
        }
    }
}

/// A short event label (at most [`EVENT_LABEL_CAPACITY`] bytes of UTF-8, printable, no leading or
/// trailing whitespace), stored inline so an [`Event`] is `Copy` and travels through the real-time
/// queue without allocating.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct EventLabel {
    bytes: [u8; EVENT_LABEL_CAPACITY],
    len: u8,
}

impl EventLabel {
    /// A validated label, e.g. `load +0.8 kg`, `push box x`, `pull arms`.
    pub fn new(label: &str) -> Result<Self> {
        let bad = |reason| TelemetryError::InvalidMetadata {
            key: "event".into(),
            value: label.into(),
            reason,
        };
        if label.is_empty() {
            return Err(bad("empty event label"));
        }
        if label.len() > EVENT_LABEL_CAPACITY {
            return Err(bad("event label longer than 63 bytes"));
        }
        if label.chars().any(char::is_control) {
            return Err(bad("control characters are not allowed in an event label"));
        }
        if label.trim() != label {
            return Err(bad("leading or trailing whitespace in an event label"));
        }
        let mut bytes = [0u8; EVENT_LABEL_CAPACITY];
        bytes[..label.len()].copy_from_slice(label.as_bytes());
        Ok(Self {
            bytes,
            // Bounded by EVENT_LABEL_CAPACITY (63) above.
            len: label.len() as u8,
        })
    }

    /// The label text.
    pub fn as_str(&self) -> &str {
        // Built from a &str in `new`, cut nowhere: always valid UTF-8.
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }
}

impl fmt::Debug for EventLabel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl fmt::Display for EventLabel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A timed event of a run, on the time axis of the `t[s]` column: an instant (`load +0.8 kg` at
/// 2.0 s) or a window (`push box x` from 4.0 s to 6.0 s). In the file:
/// `# event: 2 load +0.8 kg`, `# event: 4..6 push box x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    /// Start (or instant) in seconds on the `t[s]` axis.
    pub start_s: f64,
    /// End of a window, `None` for an instant.
    pub end_s: Option<f64>,
    /// What happened.
    pub label: EventLabel,
}

impl Event {
    /// An instantaneous event at `t_s`.
    pub fn at(t_s: f64, label: &str) -> Result<Self> {
        Self::checked(t_s, None, EventLabel::new(label)?)
    }

    /// An event window from `start_s` to `end_s` (`start_s ≤ end_s`).
    pub fn window(start_s: f64, end_s: f64, label: &str) -> Result<Self> {
        Self::checked(start_s, Some(end_s), EventLabel::new(label)?)
    }

    /// Builds from an already validated label (allocation-free; used on the real-time path).
    pub fn checked(start_s: f64, end_s: Option<f64>, label: EventLabel) -> Result<Self> {
        let finite = start_s.is_finite() && end_s.is_none_or(f64::is_finite);
        if !finite || end_s.is_some_and(|e| e < start_s) {
            return Err(TelemetryError::InvalidMetadata {
                key: "event".into(),
                value: format!("{start_s}..{end_s:?} {label}"),
                reason: "event times must be finite and the end not before the start",
            });
        }
        Ok(Self {
            start_s,
            end_s,
            label,
        })
    }

    /// Whether the event has a duration.
    pub fn is_window(&self) -> bool {
        self.end_s.is_some()
    }

    /// Parses the value of an `# event:` line: `<start>[..<end>] <label>`.
    pub fn parse(value: &str) -> std::result::Result<Self, String> {
        let (times, label) = value
            .split_once(' ')
            .ok_or_else(|| "expected `<time>[..<end>] <label>`".to_owned())?;
        let num = |s: &str| {
            s.parse::<f64>()
                .map_err(|_| format!("event time `{s}` is not a number"))
        };
        let (start, end) = match times.split_once("..") {
            Some((a, b)) => (num(a)?, Some(num(b)?)),
            None => (num(times)?, None),
        };
        let label = EventLabel::new(label.trim()).map_err(|e| e.to_string())?;
        Event::checked(start, end, label).map_err(|e| e.to_string())
    }

    /// The event as the sidecar's and MCAP's JSON object `{start_s, end_s, label}`.
    pub(crate) fn to_json(self) -> serde_json::Value {
        serde_json::json!({
            "start_s": self.start_s,
            "end_s": self.end_s,
            "label": self.label.as_str(),
        })
    }

    fn write_line(&self, out: &mut String) {
        out.push_str("# event: ");
        write_value(out, self.start_s);
        if let Some(end) = self.end_s {
            out.push_str("..");
            write_value(out, end);
        }
        out.push(' ');
        out.push_str(self.label.as_str());
        out.push('\n');
    }
}

/// File metadata, written as `# key: value` lines before the header row.
#[derive(Debug, Clone, PartialEq)]
pub struct Metadata {
    /// Simulation or robot.
    pub source: Source,
    /// Scenario name (printable, no line break), e.g. `fig5_load_steps` or `operator`.
    pub scenario: String,
    /// Controller cycle rate in Hz.
    pub cycle_rate_hz: f64,
    /// Wall-clock time of `t = 0` (written as UTC, RFC 3339 with nanoseconds).
    pub start_time: SystemTime,
    /// Events known when the file starts (a scenario's schedule). Events raised while recording
    /// are written inline as they happen; the reader merges both.
    pub events: Vec<Event>,
    /// Further `key: value` pairs (keys `[a-z0-9_]+`, not one of the format's own keys).
    pub extra: Vec<(String, String)>,
}

const RESERVED_KEYS: [&str; 11] = [
    "format",
    "format_version",
    "source",
    "scenario",
    "cycle_rate_hz",
    "start_time",
    "part",
    "columns",
    "event",
    "dropped",
    "end",
];

pub(crate) fn is_reserved_key(key: &str) -> bool {
    RESERVED_KEYS.contains(&key)
}

fn printable_one_line(s: &str) -> bool {
    !s.is_empty() && !s.chars().any(char::is_control) && s.trim() == s
}

impl Metadata {
    /// Metadata without events or extra keys.
    pub fn new(
        source: Source,
        scenario: impl Into<String>,
        cycle_rate_hz: f64,
        start_time: SystemTime,
    ) -> Self {
        Self {
            source,
            scenario: scenario.into(),
            cycle_rate_hz,
            start_time,
            events: Vec::new(),
            extra: Vec::new(),
        }
    }

    /// Adds an event (builder style).
    pub fn with_event(mut self, event: Event) -> Self {
        self.events.push(event);
        self
    }

    /// Checks that every value can be written and read back.
    pub fn validate(&self) -> Result<()> {
        let bad = |key: &str, value: String, reason| {
            Err(TelemetryError::InvalidMetadata {
                key: key.into(),
                value,
                reason,
            })
        };
        if !printable_one_line(&self.scenario) {
            return bad(
                "scenario",
                self.scenario.clone(),
                "must be non-empty printable text on one line without surrounding whitespace",
            );
        }
        if !(self.cycle_rate_hz.is_finite() && self.cycle_rate_hz > 0.0) {
            return bad(
                "cycle_rate_hz",
                self.cycle_rate_hz.to_string(),
                "must be finite and positive",
            );
        }
        format_utc(self.start_time)?;
        for (key, value) in &self.extra {
            if key.is_empty()
                || !key
                    .bytes()
                    .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
            {
                return bad(key, value.clone(), "extra keys are `[a-z0-9_]+`");
            }
            if is_reserved_key(key) {
                return bad(key, value.clone(), "this key is reserved by the format");
            }
            if !printable_one_line(value) {
                return bad(
                    key,
                    value.clone(),
                    "must be non-empty printable text on one line without surrounding whitespace",
                );
            }
        }
        Ok(())
    }

    /// The metadata and header lines of part `part` in the legacy layout (format version 1, the
    /// metadata as `# key: value` lines before the header row; with line terminators). The reader
    /// still reads it; the writers write version 2.
    pub fn header_text(&self, schema: &Schema, part: u32) -> Result<String> {
        self.validate()?;
        let mut s = String::with_capacity(256 + schema.len() * 24);
        let _ = writeln!(s, "# format: {FORMAT_MAGIC}");
        let _ = writeln!(s, "# format_version: {LEGACY_FORMAT_VERSION}");
        let _ = writeln!(s, "# source: {}", self.source);
        let _ = writeln!(s, "# scenario: {}", self.scenario);
        s.push_str("# cycle_rate_hz: ");
        write_value(&mut s, self.cycle_rate_hz);
        s.push('\n');
        let _ = writeln!(s, "# start_time: {}", format_utc(self.start_time)?);
        let _ = writeln!(s, "# part: {part}");
        let _ = writeln!(s, "# columns: {}", schema.len());
        for (k, v) in &self.extra {
            let _ = writeln!(s, "# {k}: {v}");
        }
        for e in &self.events {
            e.write_line(&mut s);
        }
        s.push_str(&schema.header_line());
        s.push('\n');
        Ok(s)
    }
}

/// Formats a time as UTC RFC 3339 with nanoseconds: `2026-12-14T10:56:06.123456789Z`.
/// Times before 1970 are rejected.
pub fn format_utc(t: SystemTime) -> Result<String> {
    let d = t
        .duration_since(UNIX_EPOCH)
        .map_err(|_| TelemetryError::InvalidMetadata {
            key: "start_time".into(),
            value: format!("{t:?}"),
            reason: "before 1970-01-01",
        })?;
    let secs = d.as_secs();
    let days = secs / 86_400;
    let rem = secs % 86_400;
    let (y, m, day) = civil_from_days(days as i64);
    Ok(format!(
        "{y:04}-{m:02}-{day:02}T{:02}:{:02}:{:02}.{:09}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60,
        d.subsec_nanos()
    ))
}

/// Parses `YYYY-MM-DDTHH:MM:SS[.fraction]Z` (UTC) as written by [`format_utc`].
pub fn parse_utc(s: &str) -> std::result::Result<SystemTime, String> {
    let err = || format!("`{s}` is not a UTC time `YYYY-MM-DDTHH:MM:SS[.fff]Z`");
    let body = s.strip_suffix('Z').ok_or_else(err)?;
    let (date, time) = body.split_once('T').ok_or_else(err)?;
    let mut dp = date.split('-');
    let (Some(y), Some(mo), Some(d), None) = (dp.next(), dp.next(), dp.next(), dp.next()) else {
        return Err(err());
    };
    let (hms, frac) = match time.split_once('.') {
        Some((a, b)) => (a, Some(b)),
        None => (time, None),
    };
    let mut tp = hms.split(':');
    let (Some(h), Some(mi), Some(se), None) = (tp.next(), tp.next(), tp.next(), tp.next()) else {
        return Err(err());
    };
    let num = |t: &str, max: u64| -> std::result::Result<u64, String> {
        if t.is_empty() || !t.bytes().all(|b| b.is_ascii_digit()) {
            return Err(err());
        }
        t.parse::<u64>().ok().filter(|v| *v <= max).ok_or_else(err)
    };
    let (y, mo, d) = (num(y, 9999)?, num(mo, 12)?, num(d, 31)?);
    let (h, mi, se) = (num(h, 23)?, num(mi, 59)?, num(se, 60)?);
    if y < 1970 || mo == 0 || d == 0 {
        return Err(err());
    }
    let nanos = match frac {
        None => 0,
        Some(f) if !f.is_empty() && f.len() <= 9 && f.bytes().all(|b| b.is_ascii_digit()) => {
            num(f, 999_999_999)? * 10u64.pow(9 - f.len() as u32)
        }
        Some(_) => return Err(err()),
    };
    let days = days_from_civil(y as i64, mo as i64, d as i64);
    if days < 0 {
        return Err(err());
    }
    let secs = days as u64 * 86_400 + h * 3600 + mi * 60 + se;
    Ok(UNIX_EPOCH + Duration::new(secs, nanos as u32))
}

/// Days since 1970-01-01 to (year, month, day), proleptic Gregorian (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

/// (year, month, day) to days since 1970-01-01 (inverse of [`civil_from_days`]).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y.rem_euclid(400);
    let mp = if m > 2 { m - 3 } else { m + 9 };
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Writes one telemetry CSV to any `io::Write`: the header row on construction (the first line,
/// as PlotJuggler's and every CSV loader expect), then one line per row. The metadata, the events
/// and drop notes raised while writing and the end (`rows`, `dropped`) go to a JSON sidecar,
/// [`sidecar_text`](Self::sidecar_text), written to `<file>.meta.json` by
/// [`with_sidecar`](Self::with_sidecar), on every [`flush`](Self::flush) that has news and on
/// [`finish`](Self::finish). Not buffered itself: wrap files in a `BufWriter`.
#[derive(Debug)]
pub struct CsvWriter<W: Write> {
    out: W,
    name: PathBuf,
    width: usize,
    line: String,
    bytes: u64,
    rows: u64,
    dropped: u64,
    meta: Metadata,
    columns: Vec<String>,
    part: u32,
    events: Vec<Event>,
    drops: Vec<(u64, u64)>,
    events_dropped: u64,
    sidecar: Option<PathBuf>,
    sidecar_stale: bool,
}

impl<W: Write> CsvWriter<W> {
    /// Writes the header row of part 0 to `out`; `name` names the destination in errors.
    pub fn new(out: W, name: impl Into<PathBuf>, schema: &Schema, meta: &Metadata) -> Result<Self> {
        Self::with_part(out, name, schema, meta, 0)
    }

    /// Writes the header row of part `part` (rotation index) to `out`.
    pub fn with_part(
        out: W,
        name: impl Into<PathBuf>,
        schema: &Schema,
        meta: &Metadata,
        part: u32,
    ) -> Result<Self> {
        meta.validate()?;
        let mut w = Self {
            out,
            name: name.into(),
            width: schema.len(),
            line: String::with_capacity(schema.len() * (MAX_VALUE_CHARS + 1) + 1),
            bytes: 0,
            rows: 0,
            dropped: 0,
            meta: meta.clone(),
            columns: schema.columns().iter().map(|c| c.header()).collect(),
            part,
            events: Vec::new(),
            drops: Vec::new(),
            events_dropped: 0,
            sidecar: None,
            sidecar_stale: true,
        };
        w.line.push_str(&schema.header_line());
        w.line.push('\n');
        w.emit()?;
        Ok(w)
    }

    /// Keeps the sidecar at `path` (normally [`sidecar_path`] of the CSV) and writes it now.
    pub fn with_sidecar(mut self, path: impl Into<PathBuf>) -> Result<Self> {
        self.sidecar = Some(path.into());
        self.write_sidecar(false)?;
        Ok(self)
    }

    /// The sidecar JSON: `format`, `format_version`, `source`, `scenario`, `cycle_rate_hz`,
    /// `start_time`, `part`, `columns` (the header cells), `extra`, `events` (the schedule, then
    /// those written), `dropped` (`[{after_row, rows}]`) and `end` (`{rows, dropped}` once
    /// `closed`, else null).
    pub fn sidecar_text(&self, closed: bool) -> String {
        let mut extra = serde_json::Map::new();
        for (k, v) in &self.meta.extra {
            extra.insert(k.clone(), serde_json::Value::from(v.as_str()));
        }
        let events: Vec<serde_json::Value> = self
            .meta
            .events
            .iter()
            .chain(&self.events)
            .map(|e| e.to_json())
            .collect();
        let drops: Vec<serde_json::Value> = self
            .drops
            .iter()
            .map(|(after, n)| serde_json::json!({"after_row": after, "rows": n}))
            .collect();
        let end = closed.then(|| serde_json::json!({"rows": self.rows, "dropped": self.dropped}));
        let v = serde_json::json!({
            "format": FORMAT_MAGIC,
            "format_version": FORMAT_VERSION,
            "source": self.meta.source.to_string(),
            "scenario": self.meta.scenario,
            "cycle_rate_hz": self.meta.cycle_rate_hz,
            "start_time": format_utc(self.meta.start_time).unwrap_or_default(),
            "part": self.part,
            "columns": self.columns,
            "extra": extra,
            "events": events,
            "dropped": drops,
            "events_dropped": self.events_dropped,
            "end": end,
        });
        let mut text = serde_json::to_string_pretty(&v).unwrap_or_default();
        text.push('\n');
        text
    }

    /// Writes the sidecar (to a temporary file renamed over it, so a reader never sees half).
    fn write_sidecar(&mut self, closed: bool) -> Result<()> {
        let Some(path) = self.sidecar.clone() else {
            return Ok(());
        };
        let mut tmp = path.clone().into_os_string();
        tmp.push(".tmp");
        let tmp = PathBuf::from(tmp);
        let io = |source| TelemetryError::Io {
            path: path.clone(),
            source,
        };
        std::fs::write(&tmp, self.sidecar_text(closed)).map_err(io)?;
        std::fs::rename(&tmp, &path).map_err(io)?;
        self.sidecar_stale = false;
        Ok(())
    }

    fn emit(&mut self) -> Result<()> {
        self.out
            .write_all(self.line.as_bytes())
            .map_err(|source| TelemetryError::Io {
                path: self.name.clone(),
                source,
            })?;
        self.bytes += self.line.len() as u64;
        self.line.clear();
        Ok(())
    }

    /// Writes one row (one value per schema column, see [`write_value`]).
    pub fn write_row(&mut self, row: &[f64]) -> Result<()> {
        if row.len() != self.width {
            return Err(TelemetryError::RowWidth {
                expected: self.width,
                found: row.len(),
            });
        }
        self.line.clear();
        for (i, &x) in row.iter().enumerate() {
            if i > 0 {
                self.line.push(',');
            }
            write_value(&mut self.line, x);
        }
        self.line.push('\n');
        self.emit()?;
        self.rows += 1;
        Ok(())
    }

    /// Records an event raised while writing (kept in the sidecar's `events`; beyond
    /// [`MAX_SIDECAR_EVENTS`] only counted in `events_dropped`).
    pub fn write_event(&mut self, event: &Event) -> Result<()> {
        if self.events.len() < MAX_SIDECAR_EVENTS {
            self.events.push(*event);
        } else {
            self.events_dropped += 1;
        }
        self.sidecar_stale = true;
        Ok(())
    }

    /// Notes that `n` rows were dropped (by a full queue) after the rows written so far (kept in
    /// the sidecar's `dropped`).
    pub fn write_dropped(&mut self, n: u64) -> Result<()> {
        self.drops.push((self.rows, n));
        self.dropped += n;
        self.sidecar_stale = true;
        Ok(())
    }

    /// Bytes of CSV written so far (header row included; the sidecar is separate).
    pub fn bytes_written(&self) -> u64 {
        self.bytes
    }

    /// Rows written so far.
    pub fn rows_written(&self) -> u64 {
        self.rows
    }

    /// Flushes the underlying writer, and rewrites the sidecar if events or drops were noted.
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(|source| TelemetryError::Io {
            path: self.name.clone(),
            source,
        })?;
        if self.sidecar_stale {
            self.write_sidecar(false)?;
        }
        Ok(())
    }

    /// Flushes, writes the sidecar with its `end` (which lets the reader detect missing rows) and
    /// returns the underlying writer and the CSV bytes written.
    pub fn finish(mut self) -> Result<(W, u64)> {
        self.out.flush().map_err(|source| TelemetryError::Io {
            path: self.name.clone(),
            source,
        })?;
        self.write_sidecar(true)?;
        Ok((self.out, self.bytes))
    }
}
