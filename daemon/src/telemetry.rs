//! Telemetry: one format for the simulation and the daemon (schema with units), written at the full
//! cycle rate by a non-real-time thread from a preallocated queue.
//!
//! - [`Schema`] / [`Column`]: the ordered, named, unit-carrying columns of a run. The first column is
//!   always `t[s]`. [`Schema::clampd`] builds the column-name contract the engine fills.
//! - [`Metadata`] / [`Event`]: file metadata (format version, source, scenario, cycle rate, start
//!   time, timed events such as `load +0.8 kg` or the window `push box x`).
//! - [`CsvWriter`]: writes the CSV (header row first, metadata in a `.meta.json` sidecar) to any
//!   `io::Write`; [`McapWriter`]: writes MCAP (JSON-schema channels derived from the schema by
//!   [`ChannelLayout`], LZ4 chunks) to any `Write + Seek`; [`FileWriter`] picks one by extension.
//! - [`Recorder`] / [`TelemetryProducer`]: the daemon's path. The real-time thread pushes rows into a
//!   preallocated lock-free SPSC queue (`rtrb`): a bounded copy, no allocation, never blocks; a full
//!   queue drops the row and counts it. A writer thread formats the rows into buffered, size-bounded,
//!   rotating files. Recording starts and stops at run time.
//! - [`read_path`] / [`Telemetry`]: reads a file back (CSV or MCAP), columns by name, with typed
//!   errors naming the file, line and column.
//!
//! The file format is described in `docs/telemetry.md`.

mod channels;
mod error;
mod format;
mod mcap_file;
mod reader;
mod recorder;
mod schema;

pub use channels::{
    ChannelLayout, ChannelSpec, DROPPED_TOPIC, EVENTS_SCHEMA_NAME, EVENTS_TOPIC, WRENCH_AXES,
    time_ns,
};
pub use error::{ParseErrorKind, Result, TelemetryError};
pub use format::{
    CsvWriter, EVENT_LABEL_CAPACITY, Event, EventLabel, FORMAT_MAGIC, FORMAT_VERSION,
    LEGACY_FORMAT_VERSION, MAX_SIDECAR_EVENTS, MAX_VALUE_CHARS, Metadata, Source, format_utc,
    parse_utc, sidecar_path, write_value,
};
pub use mcap_file::{END_METADATA_NAME, METADATA_NAME, McapWriter, is_mcap, read_mcap};
pub use reader::{Telemetry, read, read_csv, read_parts, read_path};
pub use recorder::{
    FileFormat, FileWriter, PushOutcome, Recorder, RecorderConfig, RecorderStats, RecordingSummary,
    TelemetryProducer, export,
};
pub use schema::{
    BlockShape, CLAMPD_ROW, Column, GROUND_TRUTH_ROW, JOINT_NAMES, Quantity, RowBlock, Schema,
    joint_column,
};
