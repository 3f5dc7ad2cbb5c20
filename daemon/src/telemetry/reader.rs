//! Reading a telemetry file back: metadata, events and columns by name.

use std::io::Read;
use std::path::{Path, PathBuf};

use super::error::{ParseErrorKind, Result, TelemetryError};
use super::format::{
    Event, FORMAT_MAGIC, FORMAT_VERSION, LEGACY_FORMAT_VERSION, Metadata, Source, is_reserved_key,
    parse_utc, sidecar_path,
};
use super::schema::{Column, Schema};

/// One telemetry file, read back: metadata (with the header's and the inline events, sorted by
/// start time), the schema, and the values column by column.
#[derive(Debug, Clone)]
pub struct Telemetry {
    file: PathBuf,
    metadata: Metadata,
    part: u32,
    schema: Schema,
    data: Vec<Vec<f64>>,
    dropped_rows: u64,
    complete: bool,
}

impl Telemetry {
    /// Assembles a read file (the MCAP reader's result).
    pub(crate) fn from_parts(
        file: PathBuf,
        metadata: Metadata,
        part: u32,
        schema: Schema,
        data: Vec<Vec<f64>>,
        dropped_rows: u64,
        complete: bool,
    ) -> Self {
        Self {
            file,
            metadata,
            part,
            schema,
            data,
            dropped_rows,
            complete,
        }
    }

    /// The file this was read from (or the name given to [`read`]).
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// Metadata; `events` holds the header's events and those written inline, sorted by start.
    pub fn metadata(&self) -> &Metadata {
        &self.metadata
    }

    /// The events, sorted by start time.
    pub fn events(&self) -> &[Event] {
        &self.metadata.events
    }

    /// Rotation index of this file within its recording (0 for the first file).
    pub fn part(&self) -> u32 {
        self.part
    }

    /// The columns.
    pub fn schema(&self) -> &Schema {
        &self.schema
    }

    /// Number of data rows.
    pub fn rows(&self) -> usize {
        self.data.first().map_or(0, Vec::len)
    }

    /// A column by bare name (`squeeze`) or header (`squeeze[N]`).
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.schema.index_of(name).map(|i| self.data[i].as_slice())
    }

    /// A column by name, or [`TelemetryError::MissingColumn`] naming the file and the column.
    pub fn require(&self, name: &str) -> Result<&[f64]> {
        self.column(name)
            .ok_or_else(|| TelemetryError::MissingColumn {
                file: self.file.clone(),
                column: name.to_owned(),
            })
    }

    /// The time column `t[s]` (always the first).
    pub fn time(&self) -> &[f64] {
        &self.data[0]
    }

    /// Rows the recorder dropped because its queue was full (sum of the `# dropped:` notes).
    pub fn dropped_rows(&self) -> u64 {
        self.dropped_rows
    }

    /// Whether the file ends with the writer's `# end:` line (a cleanly closed file; a file still
    /// being written or cut at a row boundary by a crash has none).
    pub fn is_complete(&self) -> bool {
        self.complete
    }
}

/// Reads the parts of one rotated recording (`<prefix>-<start>-0000.csv`, `-0001.csv`, … in
/// order; a bounded recorder may have deleted the first ones) as one run: the schemas must be
/// equal, the rows are concatenated, the events merged (the schedule repeated in every part's
/// header counted once), the drops summed; complete if the last part is. A part with another
/// schema is a [`ParseErrorKind::BadHeader`] error naming that part.
pub fn read_parts<P: AsRef<Path>>(paths: &[P]) -> Result<Telemetry> {
    let mut iter = paths.iter();
    let Some(first) = iter.next() else {
        return Err(TelemetryError::Parse {
            file: PathBuf::from("<no file>"),
            line: 1,
            column: 1,
            kind: ParseErrorKind::NoHeader,
        });
    };
    let mut run = read_path(first)?;
    for path in iter {
        let part = read_path(path)?;
        if part.schema != run.schema {
            let header = part.schema.header_line();
            return Err(TelemetryError::Parse {
                file: part.file,
                line: 1,
                column: 1,
                kind: ParseErrorKind::BadHeader {
                    cell: header.chars().take(80).collect(),
                    reason: format!("the columns differ from those of {}", run.file.display()),
                },
            });
        }
        for (all, more) in run.data.iter_mut().zip(&part.data) {
            all.extend_from_slice(more);
        }
        run.metadata.events.extend_from_slice(&part.metadata.events);
        run.dropped_rows += part.dropped_rows;
        run.complete = part.complete;
    }
    run.metadata.events.sort_by(|a, b| {
        a.start_s
            .total_cmp(&b.start_s)
            .then(
                a.end_s
                    .unwrap_or(f64::NEG_INFINITY)
                    .total_cmp(&b.end_s.unwrap_or(f64::NEG_INFINITY)),
            )
            .then(a.label.as_str().cmp(b.label.as_str()))
    });
    run.metadata.events.dedup();
    Ok(run)
}

/// Reads the telemetry file at `path`: CSV, or MCAP (recognised by its magic bytes).
pub fn read_path(path: impl AsRef<Path>) -> Result<Telemetry> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| TelemetryError::Io {
        path: path.to_owned(),
        source,
    })?;
    if super::mcap_file::is_mcap(&bytes) {
        return super::mcap_file::read_mcap(&bytes, path);
    }
    if !bytes.starts_with(b"t[s]") {
        return read(bytes.as_slice(), path);
    }
    let side = sidecar_path(path);
    let sidecar = match std::fs::read_to_string(&side) {
        Ok(text) => Some(text),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(source) => return Err(TelemetryError::Io { path: side, source }),
    };
    read_csv(bytes.as_slice(), sidecar.as_deref(), path)
}

/// Reads a CSV of format version 2 (the header row first) from `input` with its sidecar's text
/// (`None`: no sidecar, a [`ParseErrorKind::NoSidecar`] error); `name` names the CSV in errors, the
/// sidecar is `name.meta.json`. A version 1 text (metadata lines first) is read as by [`read`].
pub fn read_csv(
    mut input: impl Read,
    sidecar: Option<&str>,
    name: impl Into<PathBuf>,
) -> Result<Telemetry> {
    let file = name.into();
    let text = read_text(&mut input, &file)?;
    let parser = Parser::new(file);
    if !looks_like_header(&text) {
        // Version 1, or a foreign file (rejected as `NotTelemetry` by the version 1 parser).
        return parser.parse(&text);
    }
    parser.parse_v2(&text, sidecar)
}

fn read_text(input: &mut impl Read, file: &Path) -> Result<String> {
    let mut bytes = Vec::new();
    input
        .read_to_end(&mut bytes)
        .map_err(|source| TelemetryError::Io {
            path: file.to_owned(),
            source,
        })?;
    match String::from_utf8(bytes) {
        Ok(t) => Ok(t),
        Err(e) => {
            let at = e.utf8_error().valid_up_to();
            let line = e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1;
            Err(TelemetryError::Parse {
                file: file.to_owned(),
                line,
                column: 1,
                kind: ParseErrorKind::NotUtf8,
            })
        }
    }
}

/// Reads a version 1 telemetry CSV (metadata lines first) from `input`; `name` names the source
/// in errors. A version 2 CSV (header row first) needs its sidecar: [`read_csv`] or [`read_path`].
pub fn read(mut input: impl Read, name: impl Into<PathBuf>) -> Result<Telemetry> {
    let file = name.into();
    let text = read_text(&mut input, &file)?;
    let parser = Parser::new(file);
    if looks_like_header(&text) {
        return parser.parse_v2(&text, None);
    }
    parser.parse(&text)
}

/// Whether the first line is a `t[s],…` header row (a version 2 CSV).
fn looks_like_header(text: &str) -> bool {
    text.starts_with("t[s],") || text.starts_with("t[s]\n") || text == "t[s]"
}

#[derive(Default)]
struct Pending {
    version_seen: bool,
    source: Option<Source>,
    scenario: Option<String>,
    cycle_rate_hz: Option<f64>,
    start_time: Option<std::time::SystemTime>,
    part: u32,
    columns: Option<usize>,
    events: Vec<Event>,
    extra: Vec<(String, String)>,
}

struct Parser {
    file: PathBuf,
}

impl Parser {
    fn new(file: PathBuf) -> Self {
        Self { file }
    }

    fn err(&self, line: usize, column: usize, kind: ParseErrorKind) -> TelemetryError {
        TelemetryError::Parse {
            file: self.file.clone(),
            line,
            column,
            kind,
        }
    }

    fn bad_meta(
        &self,
        line: usize,
        key: &str,
        value: &str,
        reason: impl Into<String>,
    ) -> TelemetryError {
        self.err(
            line,
            1,
            ParseErrorKind::BadMetadata {
                key: key.to_owned(),
                value: value.chars().take(80).collect(),
                reason: reason.into(),
            },
        )
    }

    fn parse(self, text: &str) -> Result<Telemetry> {
        let terminated = text.ends_with('\n');
        let mut lines: Vec<&str> = text.split('\n').collect();
        if terminated {
            lines.pop();
        }
        let n_lines = lines.len();
        let first = lines.first().map_or("", |l| l.trim_end_matches('\r'));
        if first != format!("# format: {FORMAT_MAGIC}") {
            return Err(self.err(
                1,
                1,
                ParseErrorKind::NotTelemetry {
                    found: first.chars().take(80).collect(),
                },
            ));
        }
        let truncated_at = |i: usize| !terminated && i + 1 == n_lines;

        let mut meta = Pending::default();
        let mut header: Option<Schema> = None;
        let mut data: Vec<Vec<f64>> = Vec::new();
        let mut rows: u64 = 0;
        let mut dropped: u64 = 0;
        let mut complete = false;

        for (i, raw) in lines.iter().enumerate().skip(1) {
            let lineno = i + 1;
            if truncated_at(i) {
                return Err(self.err(lineno, 1, ParseErrorKind::TruncatedLine));
            }
            let line = raw.trim_end_matches('\r');
            if let Some(comment) = line.strip_prefix('#') {
                let Some((key, value)) = comment.trim_start().split_once(':') else {
                    continue; // a free comment
                };
                let value = value.trim();
                match (header.is_some(), key) {
                    (_, "event") => {
                        let e = Event::parse(value)
                            .map_err(|r| self.bad_meta(lineno, key, value, r))?;
                        meta.events.push(e);
                    }
                    (true, "dropped") => {
                        dropped += value
                            .parse::<u64>()
                            .map_err(|_| self.bad_meta(lineno, key, value, "not a count"))?;
                    }
                    (true, "end") => {
                        let announced = parse_end(value).ok_or_else(|| {
                            self.bad_meta(lineno, key, value, "expected `rows=N dropped=M`")
                        })?;
                        if announced != rows {
                            return Err(self.err(
                                lineno,
                                1,
                                ParseErrorKind::RowCountMismatch {
                                    announced,
                                    found: rows,
                                },
                            ));
                        }
                        complete = true;
                    }
                    (true, _) => {} // other notes after the header are ignored
                    (false, _) => self.meta_line(&mut meta, lineno, key, value)?,
                }
                continue;
            }
            if line.is_empty() {
                continue;
            }
            match &header {
                None => {
                    let schema = self.header_line(&meta, lineno, line)?;
                    data = (0..schema.len())
                        .map(|_| Vec::with_capacity(1024))
                        .collect();
                    header = Some(schema);
                }
                Some(schema) => {
                    self.data_row(schema, lineno, line, &mut data)?;
                    rows += 1;
                }
            }
        }
        let Some(schema) = header else {
            return Err(self.err(n_lines.max(1), 1, ParseErrorKind::NoHeader));
        };
        let mut events = meta.events;
        events.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        let metadata = Metadata {
            // Checked present by `header_line`.
            source: meta.source.unwrap_or(Source::Sim),
            scenario: meta.scenario.unwrap_or_default(),
            cycle_rate_hz: meta.cycle_rate_hz.unwrap_or(f64::NAN),
            start_time: meta.start_time.unwrap_or(std::time::UNIX_EPOCH),
            events,
            extra: meta.extra,
        };
        Ok(Telemetry {
            file: self.file,
            metadata,
            part: meta.part,
            schema,
            data,
            dropped_rows: dropped,
            complete,
        })
    }

    /// Version 2: the header row on line 1, one row per further line; metadata, events, drops and
    /// the end in the sidecar JSON.
    fn parse_v2(self, text: &str, sidecar: Option<&str>) -> Result<Telemetry> {
        let side = sidecar_path(&self.file).display().to_string();
        let Some(sidecar) = sidecar else {
            return Err(self.err(1, 1, ParseErrorKind::NoSidecar { sidecar: side }));
        };
        let bad = |reason: String| {
            self.err(
                1,
                1,
                ParseErrorKind::BadSidecar {
                    sidecar: side.clone(),
                    reason,
                },
            )
        };
        let v: serde_json::Value =
            serde_json::from_str(sidecar).map_err(|e| bad(format!("not JSON: {e}")))?;
        let str_of = |k: &str| {
            v.get(k)
                .and_then(serde_json::Value::as_str)
                .ok_or_else(|| bad(format!("`{k}` is missing or not a string")))
        };
        let num_of = |k: &str| {
            v.get(k)
                .and_then(serde_json::Value::as_f64)
                .ok_or_else(|| bad(format!("`{k}` is missing or not a number")))
        };
        if str_of("format")? != FORMAT_MAGIC {
            return Err(bad(format!("`format` is not `{FORMAT_MAGIC}`")));
        }
        let version = num_of("format_version")?;
        if version != f64::from(FORMAT_VERSION) {
            return Err(self.err(
                1,
                1,
                ParseErrorKind::UnsupportedVersion {
                    found: version.to_string(),
                    supported: FORMAT_VERSION,
                },
            ));
        }
        let source: Source = str_of("source")?
            .parse()
            .map_err(|_| bad("`source` is not `sim` or `robot`".into()))?;
        let scenario = str_of("scenario")?.to_owned();
        let cycle_rate_hz = num_of("cycle_rate_hz")?;
        let start_time =
            parse_utc(str_of("start_time")?).map_err(|e| bad(format!("`start_time`: {e}")))?;
        let part = u32::try_from(
            v.get("part")
                .and_then(serde_json::Value::as_u64)
                .unwrap_or(0),
        )
        .map_err(|_| bad("`part` is out of range".into()))?;
        let mut extra = Vec::new();
        if let Some(map) = v.get("extra").and_then(serde_json::Value::as_object) {
            for (k, x) in map {
                let x = x
                    .as_str()
                    .ok_or_else(|| bad(format!("`extra.{k}` is not a string")))?;
                extra.push((k.clone(), x.to_owned()));
            }
        }
        let mut events = Vec::new();
        for e in v
            .get("events")
            .and_then(serde_json::Value::as_array)
            .into_iter()
            .flatten()
        {
            let start = e.get("start_s").and_then(serde_json::Value::as_f64);
            let end = e.get("end_s").and_then(serde_json::Value::as_f64);
            let label = e.get("label").and_then(serde_json::Value::as_str);
            let (Some(start), Some(label)) = (start, label) else {
                return Err(bad(format!("event {e} lacks `start_s` or `label`")));
            };
            let ev = match end {
                Some(end) => Event::window(start, end, label),
                None => Event::at(start, label),
            }
            .map_err(|err| bad(err.to_string()))?;
            events.push(ev);
        }
        events.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        let dropped: u64 = v
            .get("dropped")
            .and_then(serde_json::Value::as_array)
            .into_iter()
            .flatten()
            .filter_map(|d| d.get("rows").and_then(serde_json::Value::as_u64))
            .sum();
        let end_rows = match v.get("end") {
            None | Some(serde_json::Value::Null) => None,
            Some(e) => Some(
                e.get("rows")
                    .and_then(serde_json::Value::as_u64)
                    .ok_or_else(|| bad("`end.rows` is not a count".into()))?,
            ),
        };
        let announced: Vec<&str> = v
            .get("columns")
            .and_then(serde_json::Value::as_array)
            .ok_or_else(|| bad("`columns` is missing".into()))?
            .iter()
            .map(|c| c.as_str().unwrap_or(""))
            .collect();

        let terminated = text.ends_with('\n');
        let mut lines: Vec<&str> = text.split('\n').collect();
        if terminated {
            lines.pop();
        }
        let n_lines = lines.len();
        if n_lines == 0 || (n_lines == 1 && !terminated) {
            return Err(self.err(1, 1, ParseErrorKind::NoHeader));
        }
        let header = lines[0].trim_end_matches('\r');
        let mut columns = Vec::new();
        for (j, cell) in header.split(',').enumerate() {
            columns.push(
                super::schema::Column::parse_header(cell).map_err(|k| self.err(1, j + 1, k))?,
            );
        }
        if columns.len() != announced.len() {
            return Err(self.err(
                1,
                1,
                ParseErrorKind::ColumnCount {
                    expected: announced.len(),
                    found: columns.len(),
                },
            ));
        }
        if let Some((j, c)) = columns
            .iter()
            .enumerate()
            .find(|(j, c)| c.header() != announced[*j])
        {
            return Err(self.err(
                1,
                j + 1,
                ParseErrorKind::BadHeader {
                    cell: c.header(),
                    reason: format!("the sidecar announces `{}` here", announced[j]),
                },
            ));
        }
        let schema = Schema::new(columns).map_err(|e| {
            self.err(
                1,
                1,
                ParseErrorKind::BadHeader {
                    cell: header.chars().take(80).collect(),
                    reason: e.to_string(),
                },
            )
        })?;
        let width = schema.len();
        let mut data: Vec<Vec<f64>> = (0..width).map(|_| Vec::with_capacity(1024)).collect();
        let mut rows: u64 = 0;
        for (i, raw) in lines.iter().enumerate().skip(1) {
            let lineno = i + 1;
            if !terminated && i + 1 == n_lines {
                return Err(self.err(lineno, 1, ParseErrorKind::TruncatedLine));
            }
            let line = raw.trim_end_matches('\r');
            if line.is_empty() {
                continue;
            }
            self.data_row(&schema, lineno, line, &mut data)?;
            rows += 1;
        }
        if let Some(announced) = end_rows
            && announced != rows
        {
            return Err(self.err(
                n_lines,
                1,
                ParseErrorKind::RowCountMismatch {
                    announced,
                    found: rows,
                },
            ));
        }
        let metadata = Metadata {
            source,
            scenario,
            cycle_rate_hz,
            start_time,
            events,
            extra,
        };
        Ok(Telemetry {
            file: self.file,
            metadata,
            part,
            schema,
            data,
            dropped_rows: dropped,
            complete: end_rows.is_some(),
        })
    }

    /// One data line of either CSV version: a number per column of `schema`, appended to `data`
    /// (one vector per column); a bad number or a wrong field count is an error at line `lineno`.
    fn data_row(
        &self,
        schema: &Schema,
        lineno: usize,
        line: &str,
        data: &mut [Vec<f64>],
    ) -> Result<()> {
        let width = schema.len();
        let mut found = 0;
        for (j, field) in line.split(',').enumerate() {
            found = j + 1;
            if j >= width {
                continue;
            }
            let x = field.trim().parse::<f64>().map_err(|_| {
                self.err(
                    lineno,
                    j + 1,
                    ParseErrorKind::BadNumber {
                        text: field.chars().take(40).collect(),
                        column: schema.columns()[j].header(),
                    },
                )
            })?;
            data[j].push(x);
        }
        if found != width {
            return Err(self.err(
                lineno,
                found.min(width) + 1,
                ParseErrorKind::FieldCount {
                    expected: width,
                    found,
                },
            ));
        }
        Ok(())
    }

    fn meta_line(&self, meta: &mut Pending, line: usize, key: &str, value: &str) -> Result<()> {
        match key {
            "format" => return Err(self.bad_meta(line, key, value, "repeated `format` line")),
            "format_version" => {
                if value.parse::<u32>().ok() != Some(LEGACY_FORMAT_VERSION) {
                    return Err(self.err(
                        line,
                        1,
                        ParseErrorKind::UnsupportedVersion {
                            found: value.chars().take(20).collect(),
                            supported: LEGACY_FORMAT_VERSION,
                        },
                    ));
                }
                meta.version_seen = true;
            }
            "source" => {
                meta.source =
                    Some(value.parse().map_err(|_| {
                        self.bad_meta(line, key, value, "expected `sim` or `robot`")
                    })?)
            }
            "scenario" => meta.scenario = Some(value.to_owned()),
            "cycle_rate_hz" => {
                let hz = value
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite() && *v > 0.0)
                    .ok_or_else(|| {
                        self.bad_meta(line, key, value, "expected a positive rate in Hz")
                    })?;
                meta.cycle_rate_hz = Some(hz);
            }
            "start_time" => {
                meta.start_time =
                    Some(parse_utc(value).map_err(|r| self.bad_meta(line, key, value, r))?)
            }
            "part" => {
                meta.part = value
                    .parse()
                    .map_err(|_| self.bad_meta(line, key, value, "expected a file index"))?
            }
            "columns" => {
                meta.columns = Some(
                    value
                        .parse()
                        .map_err(|_| self.bad_meta(line, key, value, "expected a column count"))?,
                )
            }
            "dropped" | "end" => {
                return Err(self.bad_meta(line, key, value, "only allowed after the header row"));
            }
            _ => {
                debug_assert!(!is_reserved_key(key) || key == "event");
                meta.extra.push((key.to_owned(), value.to_owned()));
            }
        }
        Ok(())
    }

    fn header_line(&self, meta: &Pending, line: usize, text: &str) -> Result<Schema> {
        let missing = |key| Err(self.err(line, 1, ParseErrorKind::MissingMetadata { key }));
        if !meta.version_seen {
            return missing("format_version");
        }
        if meta.source.is_none() {
            return missing("source");
        }
        if meta.scenario.is_none() {
            return missing("scenario");
        }
        if meta.cycle_rate_hz.is_none() {
            return missing("cycle_rate_hz");
        }
        if meta.start_time.is_none() {
            return missing("start_time");
        }
        let columns = text
            .split(',')
            .enumerate()
            .map(|(j, cell)| {
                Column::parse_header(cell.trim()).map_err(|kind| self.err(line, j + 1, kind))
            })
            .collect::<Result<Vec<_>>>()?;
        if let Some(expected) = meta.columns
            && expected != columns.len()
        {
            return Err(self.err(
                line,
                1,
                ParseErrorKind::ColumnCount {
                    expected,
                    found: columns.len(),
                },
            ));
        }
        let first_cell = text.split(',').next().unwrap_or("").to_owned();
        Schema::new(columns).map_err(|e| {
            let column = match &e {
                TelemetryError::DuplicateColumn { second, .. } => *second,
                _ => 1,
            };
            self.err(
                line,
                column,
                ParseErrorKind::BadHeader {
                    cell: first_cell.chars().take(80).collect(),
                    reason: e.to_string(),
                },
            )
        })
    }
}

/// Parses `rows=N dropped=M`, returning N.
fn parse_end(value: &str) -> Option<u64> {
    let mut rows = None;
    for part in value.split_whitespace() {
        match part.split_once('=') {
            Some(("rows", n)) => rows = Some(n.parse().ok()?),
            Some(("dropped", n)) => {
                n.parse::<u64>().ok()?;
            }
            _ => return None,
        }
    }
    rows
}
