//! Typed errors of the telemetry format, writer and reader.

use std::path::PathBuf;

/// Result of the telemetry module.
pub type Result<T, E = TelemetryError> = std::result::Result<T, E>;

/// Everything that can go wrong while building a schema, writing or reading telemetry.
#[derive(Debug, thiserror::Error)]
pub enum TelemetryError {
    /// A column name is empty or has a character outside `[A-Za-z0-9_]`.
    #[error("telemetry column name `{name}` is invalid: {reason}")]
    InvalidColumnName {
        /// The offending name.
        name: String,
        /// Why it was rejected.
        reason: &'static str,
    },
    /// A column unit is empty or has a character that would break the `name[unit]` header cell.
    #[error("unit `{unit}` of telemetry column `{name}` is invalid: {reason}")]
    InvalidUnit {
        /// The column.
        name: String,
        /// The offending unit.
        unit: String,
        /// Why it was rejected.
        reason: &'static str,
    },
    /// Two columns share a name.
    #[error("telemetry column `{name}` appears twice (columns {first} and {second}, 1-based)")]
    DuplicateColumn {
        /// The repeated name.
        name: String,
        /// 1-based position of the first occurrence.
        first: usize,
        /// 1-based position of the second occurrence.
        second: usize,
    },
    /// The first column of every schema is the time `t[s]`.
    #[error("the first telemetry column must be `t[s]`, found `{found}`")]
    FirstColumnNotTime {
        /// Header of the column found first (empty if the schema has no column).
        found: String,
    },
    /// A metadata value cannot be written (it would break the `# key: value` line) or is out of range.
    #[error("telemetry metadata `{key}` = `{value}` is invalid: {reason}")]
    InvalidMetadata {
        /// The metadata key.
        key: String,
        /// The offending value, as text.
        value: String,
        /// Why it was rejected.
        reason: &'static str,
    },
    /// A row does not have one value per schema column.
    #[error("telemetry row has {found} values, the schema has {expected} columns")]
    RowWidth {
        /// Number of schema columns.
        expected: usize,
        /// Number of values given.
        found: usize,
    },
    /// An MCAP file could not be written or read (the `mcap` crate's error).
    #[error("MCAP telemetry {}: {message}", file.display())]
    Mcap {
        /// The file.
        file: PathBuf,
        /// What the `mcap` crate or the telemetry reader reported.
        message: String,
    },
    /// A file could not be parsed; `line` and `column` are 1-based (`column` counts CSV fields, or
    /// is 1 for a whole-line problem).
    #[error("{}:{line}:{column}: {kind}", file.display())]
    Parse {
        /// The file (or the name given to [`read`](super::read)).
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// 1-based CSV field number.
        column: usize,
        /// What is wrong there.
        kind: ParseErrorKind,
    },
    /// A column asked for by name is not in the file.
    #[error("{}: no telemetry column `{column}`", file.display())]
    MissingColumn {
        /// The file.
        file: PathBuf,
        /// The requested column name.
        column: String,
    },
    /// An I/O operation failed.
    #[error("telemetry I/O error on {}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A recorder setting is out of range.
    #[error("telemetry recorder setting `{key}` = {value} is invalid: {reason}")]
    InvalidConfig {
        /// The configuration key.
        key: &'static str,
        /// The offending value, as text.
        value: String,
        /// Why it was rejected.
        reason: &'static str,
    },
    /// `max_bytes_per_file` is too small to hold the header and one row of the schema.
    #[error(
        "telemetry max_bytes_per_file = {max_bytes} cannot hold the header ({header_bytes} bytes) plus one row (up to {row_bytes} bytes) and the end line"
    )]
    FileBoundTooSmall {
        /// The configured bound.
        max_bytes: u64,
        /// Size of the metadata and header lines.
        header_bytes: u64,
        /// Worst-case size of one row.
        row_bytes: u64,
    },
    /// `start` was called while a recording is running.
    #[error("telemetry is already being recorded to {}", path.display())]
    AlreadyRecording {
        /// The file currently written.
        path: PathBuf,
    },
    /// `stop` was called while no recording is running.
    #[error("telemetry is not being recorded")]
    NotRecording,
    /// The writer thread has exited (after an earlier panic or shutdown).
    #[error("the telemetry writer thread is gone")]
    WriterGone,
}

/// What is wrong at a given line and column of a telemetry file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParseErrorKind {
    /// The file does not start with `# format: clampd-telemetry` (a foreign CSV, or not a CSV).
    #[error(
        "not a clampd telemetry file: the first line is `{found}`, expected `# format: clampd-telemetry`"
    )]
    NotTelemetry {
        /// The first line (cut to 80 characters).
        found: String,
    },
    /// The format version is not one this reader understands.
    #[error("unsupported telemetry format_version {found} (this reader reads {supported})")]
    UnsupportedVersion {
        /// The version in the file.
        found: String,
        /// The version this reader reads.
        supported: u32,
    },
    /// A `# key: value` line is malformed or its value does not parse.
    #[error("bad metadata `{key}`: `{value}` ({reason})")]
    BadMetadata {
        /// The key.
        key: String,
        /// The value.
        value: String,
        /// Why it was rejected.
        reason: String,
    },
    /// A required metadata key is missing before the header row.
    #[error("metadata `{key}` is missing before the header row")]
    MissingMetadata {
        /// The key.
        key: &'static str,
    },
    /// A header cell is not of the form `name[unit]`, or the header is not a valid schema.
    #[error("bad header cell `{cell}`: {reason}")]
    BadHeader {
        /// The cell text.
        cell: String,
        /// Why it was rejected.
        reason: String,
    },
    /// The header has a different number of columns than the `columns` metadata announces.
    #[error("the header has {found} columns, the metadata announces {expected}")]
    ColumnCount {
        /// Announced by `# columns:`.
        expected: usize,
        /// Cells in the header row.
        found: usize,
    },
    /// The file ends before the header row.
    #[error("the file ends before the header row")]
    NoHeader,
    /// A data row has too few or too many fields.
    #[error("row has {found} fields, the header has {expected}")]
    FieldCount {
        /// Header width.
        expected: usize,
        /// Fields found.
        found: usize,
    },
    /// A field is not a number.
    #[error("value `{text}` of column `{column}` is not a number")]
    BadNumber {
        /// The field text (cut to 40 characters).
        text: String,
        /// The column name.
        column: String,
    },
    /// The last line has no line terminator: the file was cut while being written.
    #[error("the file is truncated: the last line has no line terminator")]
    TruncatedLine,
    /// The `# end:` line announces a different number of rows than the file holds.
    #[error("the end line announces {announced} rows, the file holds {found}: rows are missing")]
    RowCountMismatch {
        /// Rows announced by `# end: rows=`.
        announced: u64,
        /// Rows read.
        found: u64,
    },
    /// The file is not valid UTF-8.
    #[error("the file is not UTF-8 text")]
    NotUtf8,
    /// A CSV with the header on its first line (format version 2) keeps its metadata in a
    /// sidecar `<file>.meta.json`, which is missing.
    #[error("no metadata sidecar `{sidecar}` (the CSV's metadata, events and end are kept there)")]
    NoSidecar {
        /// The sidecar's path.
        sidecar: String,
    },
    /// The sidecar is not the JSON object the writer writes.
    #[error("metadata sidecar `{sidecar}`: {reason}")]
    BadSidecar {
        /// The sidecar's path.
        sidecar: String,
        /// What is wrong.
        reason: String,
    },
}
