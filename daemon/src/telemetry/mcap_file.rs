//! Telemetry as MCAP: JSON-schema channels (see [`ChannelLayout`]), LZ4-compressed chunks, the
//! run's metadata as MCAP metadata records. Foxglove Studio, PlotJuggler's MCAP loader and the
//! `mcap` readers open it; [`read_mcap`](super::read_mcap) reads it back into a
//! [`Telemetry`](super::Telemetry).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::{Seek, SeekFrom, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use super::channels::{
    ChannelLayout, DROPPED_TOPIC, EVENTS_SCHEMA_NAME, EVENTS_TOPIC, dropped_schema, events_schema,
    time_ns,
};
use super::error::{Result, TelemetryError};
use super::format::{Event, FORMAT_MAGIC, FORMAT_VERSION, Metadata, format_utc, write_value};
use super::schema::Schema;

/// Name of the MCAP metadata record with the run's metadata (`format`, `format_version`,
/// `source`, `scenario`, `cycle_rate_hz`, `start_time`, `part`, `columns` — the CSV header
/// line — and the extra keys).
pub const METADATA_NAME: &str = "clampd";
/// Name of the metadata record written when a file is closed cleanly (`rows`, `dropped`).
pub const END_METADATA_NAME: &str = "clampd_end";
/// The MCAP profile field (no ROS profile: the messages are JSON).
pub const PROFILE: &str = "";

/// Bytes of chunk framing, message-index and summary records budgeted per chunk on top of its
/// data (chunk header, one message index per channel, a chunk index entry).
const PER_CHUNK_OVERHEAD: u64 = 256;
/// Bytes of one message record besides its data (opcode, length, channel, sequence, two stamps).
const MESSAGE_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;
/// Bytes of one message-index entry (time, offset).
const INDEX_ENTRY: u64 = 16;

/// A `Write + Seek` that records the furthest byte written, shared with the writer.
#[derive(Debug)]
struct Tracked<W> {
    inner: W,
    pos: u64,
    end: Arc<AtomicU64>,
}

impl<W: Write> Write for Tracked<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.end.fetch_max(self.pos, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl<W: Seek> Seek for Tracked<W> {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(pos)?;
        Ok(self.pos)
    }
}

/// Writes one telemetry file as MCAP to any `Write + Seek`. The messages of a row (one per
/// channel of the [`ChannelLayout`]) carry the row's time `t` as `log_time` and `publish_time`
/// (ns of the robot clock) and the row index as `sequence`. Chunks are closed by this writer every
/// `chunk_bytes` of message data, so [`worst_case_bytes`](Self::worst_case_bytes) bounds the
/// size of the file if it were closed now.
pub struct McapWriter<W: Write + Seek> {
    out: mcap::Writer<Tracked<W>>,
    name: PathBuf,
    layout: ChannelLayout,
    width: usize,
    channel_ids: Vec<u16>,
    event_channel: u16,
    dropped_channel: u16,
    end: Arc<AtomicU64>,
    message: String,
    chunk_bytes: u64,
    open_chunk_bytes: u64,
    open_chunk_messages: u64,
    chunks: u64,
    summary_bytes: u64,
    row_bytes_max: u64,
    rows: u64,
    dropped: u64,
    last_t: f64,
}

impl<W: Write + Seek> std::fmt::Debug for McapWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapWriter")
            .field("name", &self.name)
            .field("rows", &self.rows)
            .field("bytes", &self.worst_case_bytes())
            .finish_non_exhaustive()
    }
}

fn mcap_err(file: &std::path::Path, e: impl std::fmt::Display) -> TelemetryError {
    TelemetryError::Mcap {
        file: file.to_owned(),
        message: e.to_string(),
    }
}

/// The run metadata as an MCAP metadata map.
pub(crate) fn metadata_map(
    meta: &Metadata,
    schema: &Schema,
    part: u32,
) -> Result<BTreeMap<String, String>> {
    meta.validate()?;
    let mut m = BTreeMap::new();
    m.insert("format".into(), FORMAT_MAGIC.into());
    m.insert("format_version".into(), FORMAT_VERSION.to_string());
    m.insert("source".into(), meta.source.to_string());
    m.insert("scenario".into(), meta.scenario.clone());
    let mut rate = String::new();
    write_value(&mut rate, meta.cycle_rate_hz);
    m.insert("cycle_rate_hz".into(), rate);
    m.insert("start_time".into(), format_utc(meta.start_time)?);
    m.insert("part".into(), part.to_string());
    m.insert("columns".into(), schema.header_line());
    for (k, v) in &meta.extra {
        m.insert(k.clone(), v.clone());
    }
    Ok(m)
}

impl<W: Write + Seek> McapWriter<W> {
    /// The default uncompressed chunk size (1 MiB, the `mcap` crate's default).
    pub const DEFAULT_CHUNK_BYTES: u64 = 1 << 20;

    /// Starts part `part` of a recording on `out`: header, schemas, channels, the metadata record
    /// and the metadata's events. `name` names the destination in errors. Chunks hold about
    /// `chunk_bytes` of uncompressed messages (at least 4 KiB).
    pub fn new(
        out: W,
        name: impl Into<PathBuf>,
        schema: &Schema,
        meta: &Metadata,
        part: u32,
        chunk_bytes: u64,
    ) -> Result<Self> {
        let name = name.into();
        let map = metadata_map(meta, schema, part)?;
        let end = Arc::new(AtomicU64::new(0));
        let tracked = Tracked {
            inner: out,
            pos: 0,
            end: Arc::clone(&end),
        };
        let mut out = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .profile(PROFILE)
            .library(concat!("clampd ", env!("CARGO_PKG_VERSION")))
            // This writer closes the chunks itself (see `write_row`), so it can bound the size.
            .chunk_size(None)
            .create(tracked)
            .map_err(|e| mcap_err(&name, e))?;
        let layout = ChannelLayout::new(schema);
        let mut summary_bytes = 0u64;
        let mut add = |out: &mut mcap::Writer<Tracked<W>>,
                       schema_name: &str,
                       topic: &str,
                       json: serde_json::Value|
         -> Result<u16> {
            let data = json.to_string();
            let sid = out
                .add_schema(schema_name, "jsonschema", data.as_bytes())
                .map_err(|e| mcap_err(&name, e))?;
            let cid = out
                .add_channel(sid, topic, "json", &BTreeMap::new())
                .map_err(|e| mcap_err(&name, e))?;
            // Schema and channel records are repeated in the summary.
            summary_bytes += 64 + (schema_name.len() + data.len() + topic.len()) as u64;
            Ok(cid)
        };
        let mut channel_ids = Vec::with_capacity(layout.channels().len());
        for (k, ch) in layout.channels().iter().enumerate() {
            channel_ids.push(add(
                &mut out,
                ch.schema_name(),
                ch.topic(),
                layout.json_schema(schema, k),
            )?);
        }
        let event_channel = add(&mut out, EVENTS_SCHEMA_NAME, EVENTS_TOPIC, events_schema())?;
        let dropped_channel = add(&mut out, "clampd.Dropped", DROPPED_TOPIC, dropped_schema())?;
        let meta_len: u64 = map
            .iter()
            .map(|(k, v)| 8 + (k.len() + v.len()) as u64)
            .sum();
        out.write_metadata(&mcap::records::Metadata {
            name: METADATA_NAME.into(),
            metadata: map,
        })
        .map_err(|e| mcap_err(&name, e))?;
        // Statistics, metadata indexes, summary offsets, footer, magic; the end metadata record.
        summary_bytes += 1024 + meta_len.min(1 << 16);
        // The longest row: every value at the longest text (24 characters), the time at the
        // longest stamp; measured once on the real layout, keys and all.
        let mut worst = vec![-2.225_073_858_507_201_4e-308; schema.len()];
        if let Some(t) = worst.first_mut() {
            *t = f64::MAX;
        }
        let mut message = String::with_capacity(schema.len() * 48 + 512);
        let mut row_bytes_max = 64;
        for k in 0..layout.channels().len() {
            layout.write_message(k, &worst, &mut message);
            row_bytes_max += message.len() as u64 + MESSAGE_OVERHEAD + INDEX_ENTRY;
        }
        let mut w = Self {
            out,
            name,
            width: schema.len(),
            channel_ids,
            event_channel,
            dropped_channel,
            end,
            message,
            row_bytes_max,
            chunk_bytes: chunk_bytes.max(4096),
            open_chunk_bytes: 0,
            open_chunk_messages: 0,
            chunks: 0,
            summary_bytes,
            rows: 0,
            dropped: 0,
            last_t: 0.0,
            layout,
        };
        for e in &meta.events {
            w.write_event(e)?;
        }
        Ok(w)
    }

    /// The channel layout of this file.
    pub fn layout(&self) -> &ChannelLayout {
        &self.layout
    }

    /// Upper bound on the uncompressed bytes one row adds (all its messages with their record
    /// and index overhead, every value at its longest text), used to check a size bound before
    /// writing.
    pub fn row_bytes_max(&self) -> u64 {
        self.row_bytes_max
    }

    fn put(&mut self, channel_id: u16, sequence: u32, t: f64) -> Result<()> {
        let ns = time_ns(t);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: ns,
            publish_time: ns,
        };
        self.out
            .write_to_known_channel(&header, self.message.as_bytes())
            .map_err(|e| mcap_err(&self.name, e))?;
        self.open_chunk_bytes += MESSAGE_OVERHEAD + self.message.len() as u64;
        self.open_chunk_messages += 1;
        Ok(())
    }

    fn close_chunk_if_full(&mut self) -> Result<()> {
        if self.open_chunk_bytes >= self.chunk_bytes {
            self.out.flush().map_err(|e| mcap_err(&self.name, e))?;
            self.chunks += 1;
            self.open_chunk_bytes = 0;
            self.open_chunk_messages = 0;
        }
        Ok(())
    }

    /// Writes one row: one message per channel, at the row's time `t` (its first value).
    pub fn write_row(&mut self, row: &[f64]) -> Result<()> {
        if row.len() != self.width {
            return Err(TelemetryError::RowWidth {
                expected: self.width,
                found: row.len(),
            });
        }
        let sequence = u32::try_from(self.rows).unwrap_or(u32::MAX);
        for k in 0..self.channel_ids.len() {
            self.layout.write_message(k, row, &mut self.message);
            self.put(self.channel_ids[k], sequence, row[0])?;
        }
        self.rows += 1;
        self.last_t = row[0];
        self.close_chunk_if_full()
    }

    /// Writes an event on `/events` at its start time.
    pub fn write_event(&mut self, event: &Event) -> Result<()> {
        let label = serde_json::Value::from(event.label.as_str()).to_string();
        let ns = time_ns(event.start_s);
        let level = match event.label.as_str() {
            l if l.starts_with("fault") => 4,
            l if l.starts_with("warning") => 3,
            _ => 2,
        };
        self.message.clear();
        // Shaped like foxglove.Log, then clampd's own fields.
        let _ = write!(
            self.message,
            "{{\"timestamp\":{{\"sec\":{},\"nsec\":{}}},\"level\":{level},\"message\":{label},\
             \"name\":\"clampd\",\"file\":\"\",\"line\":0,\"start_s\":",
            ns / 1_000_000_000,
            ns % 1_000_000_000
        );
        write_value(&mut self.message, event.start_s);
        self.message.push_str(",\"end_s\":");
        match event.end_s {
            Some(e) => write_value(&mut self.message, e),
            None => self.message.push_str("null"),
        }
        self.message.push_str(",\"label\":");
        self.message.push_str(&label);
        self.message.push('}');
        self.put(self.event_channel, 0, event.start_s)?;
        self.close_chunk_if_full()
    }

    /// Notes that `n` rows were dropped (by a full queue) here, on `/telemetry/dropped` at the
    /// time of the last row written.
    pub fn write_dropped(&mut self, n: u64) -> Result<()> {
        self.message.clear();
        self.message.push_str("{\"rows\":");
        self.message.push_str(&n.to_string());
        self.message.push('}');
        self.dropped += n;
        self.put(self.dropped_channel, 0, self.last_t)?;
        self.close_chunk_if_full()
    }

    /// An upper bound on the file's size if it were closed now: bytes written, the open chunk
    /// (LZ4 never grows data by more than 1/255 plus framing), its message index and the summary.
    pub fn worst_case_bytes(&self) -> u64 {
        let written = self.end.load(Ordering::Relaxed);
        let open = self.open_chunk_bytes + self.open_chunk_bytes / 200 + PER_CHUNK_OVERHEAD;
        let index =
            self.open_chunk_messages * INDEX_ENTRY + self.channel_ids.len() as u64 * 16 + 32;
        written + open + index + self.summary_bytes + (self.chunks + 1) * PER_CHUNK_OVERHEAD
    }

    /// Rows written so far.
    pub fn rows_written(&self) -> u64 {
        self.rows
    }

    /// Closes the open chunk and flushes the output (a reader sees every row written so far; the
    /// file has its summary only after [`finish`](Self::finish)).
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(|e| mcap_err(&self.name, e))?;
        if self.open_chunk_messages > 0 {
            self.chunks += 1;
        }
        self.open_chunk_bytes = 0;
        self.open_chunk_messages = 0;
        Ok(())
    }

    /// Writes the `clampd_end` metadata (`rows`, `dropped`), the summary and the footer; returns
    /// the bytes written.
    pub fn finish(mut self) -> Result<u64> {
        let mut end = BTreeMap::new();
        end.insert("rows".to_owned(), self.rows.to_string());
        end.insert("dropped".to_owned(), self.dropped.to_string());
        self.out
            .write_metadata(&mcap::records::Metadata {
                name: END_METADATA_NAME.into(),
                metadata: end,
            })
            .map_err(|e| mcap_err(&self.name, e))?;
        self.out.finish().map_err(|e| mcap_err(&self.name, e))?;
        let mut inner = self.out.into_inner();
        inner.flush().map_err(|source| TelemetryError::Io {
            path: self.name.clone(),
            source,
        })?;
        Ok(self.end.load(Ordering::Relaxed))
    }
}

/// Whether `bytes` start with the MCAP magic.
pub fn is_mcap(bytes: &[u8]) -> bool {
    bytes.starts_with(mcap::MAGIC)
}

/// Reads an MCAP telemetry file written by [`McapWriter`] from its bytes; `file` names it in
/// errors. The columns come back from the `clampd` metadata record's `columns` (the CSV header
/// line) and the channels of that schema's [`ChannelLayout`]; non-finite values (JSON `null`)
/// read as NaN. A file without its end (the recorder was killed) reads up to the last complete
/// row with `is_complete() == false`.
pub fn read_mcap(bytes: &[u8], file: impl Into<PathBuf>) -> Result<super::Telemetry> {
    use super::error::ParseErrorKind;
    use super::format::{Source, is_reserved_key, parse_utc};
    use super::schema::Column;

    let file = file.into();
    let bad = |m: String| TelemetryError::Mcap {
        file: file.clone(),
        message: m,
    };
    let mut map: Option<BTreeMap<String, String>> = None;
    let mut end: Option<BTreeMap<String, String>> = None;
    if !is_mcap(bytes) {
        return Err(bad("not an MCAP file (no MCAP magic)".into()));
    }
    let mut cut = for_each_record(bytes, |r| {
        if let mcap::records::Record::Metadata(m) = r {
            if m.name == METADATA_NAME {
                map.get_or_insert(m.metadata);
            } else if m.name == END_METADATA_NAME {
                end = Some(m.metadata);
            }
        }
        Ok(())
    })?;
    let Some(map) = map else {
        return Err(bad(format!(
            "no `{METADATA_NAME}` metadata record: not a clampd telemetry file"
        )));
    };
    let get = |k: &str| {
        map.get(k).ok_or_else(|| {
            bad(format!(
                "metadata `{k}` is missing from the `{METADATA_NAME}` record"
            ))
        })
    };
    let bad_value = |k: &str, v: &str, why: &str| bad(format!("metadata `{k}` = `{v}`: {why}"));
    if get("format")? != FORMAT_MAGIC {
        return Err(bad(format!(
            "metadata `format` is `{}`, not `{FORMAT_MAGIC}`",
            get("format")?
        )));
    }
    let version = get("format_version")?;
    if version.parse::<u32>().ok() != Some(FORMAT_VERSION) {
        return Err(bad(format!(
            "unsupported telemetry format_version {version} (this reader reads {FORMAT_VERSION})"
        )));
    }
    let source: Source = get("source")?
        .parse()
        .map_err(|e: TelemetryError| bad(format!("metadata `source`: {e}")))?;
    let rate = get("cycle_rate_hz")?;
    let cycle_rate_hz = rate
        .parse::<f64>()
        .map_err(|_| bad_value("cycle_rate_hz", rate, "not a number"))?;
    let start = get("start_time")?;
    let start_time = parse_utc(start).map_err(|e| bad_value("start_time", start, &e))?;
    let part_text = get("part")?;
    let part = part_text
        .parse::<u32>()
        .map_err(|_| bad_value("part", part_text, "not an integer"))?;
    let columns = get("columns")?
        .split(',')
        .map(Column::parse_header)
        .collect::<std::result::Result<Vec<_>, ParseErrorKind>>()
        .map_err(|e| bad(format!("metadata `columns`: {e}")))?;
    let schema = Schema::new(columns).map_err(|e| bad(format!("metadata `columns`: {e}")))?;
    let mut meta = Metadata::new(source, get("scenario")?.clone(), cycle_rate_hz, start_time);
    meta.extra = map
        .iter()
        .filter(|(k, _)| !is_reserved_key(k))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();

    let layout = ChannelLayout::new(&schema);
    let topics: BTreeMap<&str, usize> = layout
        .channels()
        .iter()
        .enumerate()
        .map(|(k, c)| (c.topic(), k))
        .collect();
    // Per channel, its columns and their pointers.
    let mut per_channel: Vec<Vec<(usize, &str)>> = vec![Vec::new(); layout.channels().len()];
    for c in 0..schema.len() {
        if let Some((k, p)) = layout.pointer(c) {
            per_channel[k].push((c, p));
        }
    }
    let mut data: Vec<Vec<f64>> = vec![Vec::new(); schema.len()];
    let mut dropped = 0u64;
    let mut channel_topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut events = Vec::new();
    cut |= for_each_record(bytes, |r| {
        let (header, payload) = match r {
            mcap::records::Record::Channel(c) => {
                channel_topics.insert(c.id, c.topic);
                return Ok(());
            }
            mcap::records::Record::Message { header, data } => (header, data),
            _ => return Ok(()),
        };
        let Some(topic) = channel_topics.get(&header.channel_id) else {
            return Err(bad(format!(
                "message {} on channel {} that was not defined",
                header.sequence, header.channel_id
            )));
        };
        let topic = topic.as_str();
        let parse = |data: &[u8]| {
            serde_json::from_slice::<serde_json::Value>(data).map_err(|e| {
                bad(format!(
                    "message {} on {topic} is not JSON: {e}",
                    header.sequence
                ))
            })
        };
        if let Some(&k) = topics.get(topic) {
            let v = parse(&payload)?;
            for &(c, p) in &per_channel[k] {
                let x = match v.pointer(p) {
                    Some(serde_json::Value::Null) => f64::NAN,
                    Some(x) => x.as_f64().ok_or_else(|| {
                        bad(format!(
                            "message {} on {topic}: `{p}` is not a number",
                            header.sequence
                        ))
                    })?,
                    None => {
                        return Err(bad(format!(
                            "message {} on {topic} has no `{p}` (column {})",
                            header.sequence,
                            schema.columns()[c].header()
                        )));
                    }
                };
                data[c].push(x);
            }
        } else if topic == EVENTS_TOPIC {
            let v = parse(&payload)?;
            let label = v.get("label").and_then(|l| l.as_str()).unwrap_or("");
            let start_s = v.get("start_s").and_then(serde_json::Value::as_f64);
            let end_s = v.get("end_s").and_then(serde_json::Value::as_f64);
            let event = match start_s {
                Some(s) => match end_s {
                    Some(e) => Event::window(s, e, label),
                    None => Event::at(s, label),
                },
                None => return Err(bad(format!("event {v} has no `start_s`"))),
            }
            .map_err(|e| bad(format!("event {v}: {e}")))?;
            events.push(event);
        } else if topic == DROPPED_TOPIC {
            dropped += parse(&payload)?
                .get("rows")
                .and_then(serde_json::Value::as_u64)
                .unwrap_or(0);
        }
        Ok(())
    })?;
    meta.events = events;
    let rows = data.iter().map(Vec::len).min().unwrap_or(0);
    let longest = data.iter().map(Vec::len).max().unwrap_or(0);
    let complete = end.is_some() && !cut;
    if complete && rows != longest {
        return Err(bad(format!(
            "the channels hold different numbers of rows ({rows} to {longest})"
        )));
    }
    // A cut file can end inside a row: keep the rows every channel has.
    for d in &mut data {
        d.truncate(rows);
    }
    if let Some(end) = &end
        && let Some(n) = end.get("rows").and_then(|r| r.parse::<usize>().ok())
        && n != rows
    {
        return Err(bad(format!(
            "the end record announces {n} rows, the file holds {rows}: rows are missing"
        )));
    }
    meta.events.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
    Ok(super::Telemetry::from_parts(
        file, meta, part, schema, data, dropped, complete,
    ))
}

/// The largest record (or decompressed chunk) the reader accepts: far above the writer's 1 MiB
/// chunks. The `mcap` crate's flattening readers set no such limit, and a corrupt length inside a
/// decompressed chunk would then make them reserve that many bytes, which aborts the process
/// instead of returning an error.
const RECORD_LIMIT: usize = 64 << 20;

/// Calls `f` with every record of `bytes`, chunks unpacked (CRCs checked, records bounded by
/// [`RECORD_LIMIT`], the end magic optional). Returns whether the file ended early or in a
/// corrupt record (the records before were all given to `f`); an error of `f` is returned as is.
fn for_each_record(
    bytes: &[u8],
    mut f: impl FnMut(mcap::records::Record<'_>) -> Result<()>,
) -> Result<bool> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(RECORD_LIMIT)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true),
    );
    let mut rest = bytes;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            Ok(LinearReadEvent::Record { data, opcode }) => {
                match mcap::parse_record(opcode, data) {
                    Ok(record) => f(record)?,
                    Err(_) => return Ok(true),
                }
            }
            Err(_) => return Ok(true),
        }
    }
    Ok(false)
}
