//! A `tracing` layer that speaks the journal's native protocol
//! (<https://systemd.io/JOURNAL_NATIVE_PROTOCOL/>) to a datagram socket whose path is given:
//! `/run/systemd/journal/socket` in the daemon ([`JOURNAL_SOCKET`]), any path in tests.
//!
//! Why not `tracing-journald` (0.3.2): its socket path is a constant, so no test can see what the
//! daemon sends; and it prefixes every custom field with `F_` unless told otherwise, which is how
//! `journalctl -u clampd FAULT=heartbeat_lost` came to match nothing. Here field names go out as
//! the daemon names them, upper-cased (`fault` → `FAULT`, `emcy_code` → `EMCY_CODE`,
//! `message_id` → `MESSAGE_ID`); only a field that would collide with one this layer sets itself
//! (`MESSAGE`, `PRIORITY`, `SYSLOG_IDENTIFIER`, `CODE_FILE`, `CODE_LINE`, `TARGET`) is renamed
//! `F_<NAME>`.
//!
//! Each entry is one datagram of `NAME=value\n` fields; a value containing a newline is sent in
//! the protocol's binary form (`NAME\n`, 64-bit little-endian length, bytes, `\n`). An entry too
//! large for one datagram (EMSGSIZE) is sent again with `MESSAGE` cut to 4 KiB and
//! `MESSAGE_TRUNCATED=<original bytes>`. Each event allocates its buffer: logging runs on the
//! supervisor and start-up threads, never on the real-time thread.

use std::fmt::{self, Write as _};
use std::io;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};

use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::Context;

/// journald's native-protocol socket.
pub const JOURNAL_SOCKET: &str = "/run/systemd/journal/socket";

/// Field names this layer sets itself; an event field that sanitizes to one is sent as `F_<NAME>`.
const OWN_FIELDS: [&str; 6] = [
    "MESSAGE",
    "PRIORITY",
    "SYSLOG_IDENTIFIER",
    "CODE_FILE",
    "CODE_LINE",
    "TARGET",
];

/// `MESSAGE` is cut to this many bytes when an entry does not fit one datagram.
const TRUNCATED_MESSAGE: usize = 4096;

/// Sends events to the journal (see the module docs).
#[derive(Debug)]
pub struct JournalLayer {
    socket: UnixDatagram,
    path: PathBuf,
    identifier: String,
}

impl JournalLayer {
    /// A layer sending to `path` with `SYSLOG_IDENTIFIER=identifier`. Fails if nothing listens
    /// there (an empty datagram, which journald discards, is sent to find out).
    pub fn connect(path: &Path, identifier: &str) -> io::Result<JournalLayer> {
        let socket = UnixDatagram::unbound()?;
        socket.send_to(&[], path)?;
        Ok(JournalLayer {
            socket,
            path: path.to_owned(),
            identifier: identifier.to_owned(),
        })
    }

    /// The socket path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn send(&self, entry: &[u8]) -> io::Result<()> {
        self.socket.send_to(entry, &self.path).map(|_| ())
    }
}

/// journald's priority for a `tracing` level (syslog levels: 3 err, 4 warning, 5 notice,
/// 6 info, 7 debug).
pub const fn priority(level: &Level) -> u8 {
    match *level {
        Level::ERROR => 3,
        Level::WARN => 4,
        Level::INFO => 5,
        Level::DEBUG => 6,
        Level::TRACE => 7,
    }
}

/// A `tracing` field name as a journal field name: ASCII letters upper-cased, digits kept, `.`
/// and `-` become `_`, anything else dropped; no leading `_` (those are journald's trusted
/// fields) or digit; at most 64 characters. `None` if nothing is left.
pub fn journal_field_name(name: &str) -> Option<String> {
    let mut out = String::with_capacity(name.len());
    for c in name.chars() {
        match c {
            'a'..='z' | 'A'..='Z' | '0'..='9' => out.push(c.to_ascii_uppercase()),
            '_' | '.' | '-' if !out.is_empty() => out.push('_'),
            _ => {}
        }
    }
    if out.starts_with(|c: char| c.is_ascii_digit()) {
        out.insert_str(0, "F_");
    }
    out.truncate(64);
    (!out.is_empty()).then_some(out)
}

/// Appends one field in the native protocol's framing.
pub fn put_field(buf: &mut Vec<u8>, name: &str, value: &[u8]) {
    buf.extend_from_slice(name.as_bytes());
    if value.contains(&b'\n') {
        buf.push(b'\n');
        buf.extend_from_slice(&(value.len() as u64).to_le_bytes());
    } else {
        buf.push(b'=');
    }
    buf.extend_from_slice(value);
    buf.push(b'\n');
}

struct Fields<'a> {
    buf: &'a mut Vec<u8>,
    message: String,
    scratch: String,
}

impl Fields<'_> {
    fn put(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.message.push_str(value);
            return;
        }
        let Some(mut name) = journal_field_name(field.name()) else {
            return;
        };
        if OWN_FIELDS.contains(&name.as_str()) {
            name.insert_str(0, "F_");
        }
        put_field(self.buf, &name, value.as_bytes());
    }
}

impl Visit for Fields<'_> {
    fn record_str(&mut self, field: &Field, value: &str) {
        self.put(field, value);
    }

    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        let mut s = std::mem::take(&mut self.scratch);
        s.clear();
        let _ = write!(s, "{value:?}");
        self.put(field, &s);
        self.scratch = s;
    }
}

impl<S: Subscriber> tracing_subscriber::Layer<S> for JournalLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        let mut fields = Vec::with_capacity(256);
        let mut v = Fields {
            buf: &mut fields,
            message: String::new(),
            scratch: String::new(),
        };
        event.record(&mut v);
        let message = v.message;
        let mut head = Vec::with_capacity(128 + message.len());
        put_field(&mut head, "PRIORITY", &[b'0' + priority(meta.level())]);
        put_field(&mut head, "SYSLOG_IDENTIFIER", self.identifier.as_bytes());
        put_field(&mut head, "TARGET", meta.target().as_bytes());
        if let Some(file) = meta.file() {
            put_field(&mut head, "CODE_FILE", file.as_bytes());
        }
        if let Some(line) = meta.line() {
            put_field(&mut head, "CODE_LINE", line.to_string().as_bytes());
        }
        let mut entry = head.clone();
        put_field(&mut entry, "MESSAGE", message.as_bytes());
        entry.extend_from_slice(&fields);
        match self.send(&entry) {
            Err(e) if e.raw_os_error() == Some(libc::EMSGSIZE) => {
                let mut cut = TRUNCATED_MESSAGE.min(message.len());
                while !message.is_char_boundary(cut) {
                    cut -= 1;
                }
                let mut short = head;
                put_field(&mut short, "MESSAGE", &message.as_bytes()[..cut]);
                put_field(
                    &mut short,
                    "MESSAGE_TRUNCATED",
                    message.len().to_string().as_bytes(),
                );
                short.extend_from_slice(&fields);
                // Nothing to report a failure to: the journal is where it would go.
                let _ = self.send(&short);
            }
            _ => {}
        }
    }
}

/// Parses one native-protocol datagram into `(name, value)` pairs, in order; `None` if it is
/// not well-formed. The inverse of [`put_field`]; for tests and tools reading what was sent.
pub fn parse_entry(mut d: &[u8]) -> Option<Vec<(String, Vec<u8>)>> {
    let mut out = Vec::new();
    while !d.is_empty() {
        let nl = d.iter().position(|&b| b == b'\n')?;
        let line = &d[..nl];
        if let Some(eq) = line.iter().position(|&b| b == b'=') {
            let name = std::str::from_utf8(&line[..eq]).ok()?;
            out.push((name.to_owned(), line[eq + 1..].to_vec()));
            d = &d[nl + 1..];
        } else {
            let name = std::str::from_utf8(line).ok()?;
            let rest = &d[nl + 1..];
            let len = u64::from_le_bytes(rest.get(..8)?.try_into().ok()?);
            let len = usize::try_from(len).ok()?;
            let value = rest.get(8..8 + len)?;
            if rest.get(8 + len) != Some(&b'\n') {
                return None;
            }
            out.push((name.to_owned(), value.to_vec()));
            d = &rest[8 + len + 1..];
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_names_are_upper_cased_without_prefix_and_never_start_like_trusted_fields() {
        assert_eq!(journal_field_name("fault").as_deref(), Some("FAULT"));
        assert_eq!(
            journal_field_name("emcy_code").as_deref(),
            Some("EMCY_CODE")
        );
        assert_eq!(
            journal_field_name("message_id").as_deref(),
            Some("MESSAGE_ID")
        );
        assert_eq!(journal_field_name("a.b-c").as_deref(), Some("A_B_C"));
        assert_eq!(journal_field_name("_pid").as_deref(), Some("PID"));
        assert_eq!(journal_field_name("9lives").as_deref(), Some("F_9LIVES"));
        assert_eq!(journal_field_name("µ"), None);
        assert_eq!(
            journal_field_name(&"x".repeat(80)).map(|s| s.len()),
            Some(64)
        );
    }

    #[test]
    fn values_with_newlines_use_the_binary_framing_and_parse_back() {
        let mut buf = Vec::new();
        put_field(&mut buf, "MESSAGE", b"two\nlines");
        put_field(&mut buf, "FAULT", b"bus_off");
        assert_eq!(&buf[..8], b"MESSAGE\n");
        assert_eq!(&buf[8..16], &9u64.to_le_bytes());
        let parsed = parse_entry(&buf).expect("well-formed");
        assert_eq!(
            parsed,
            vec![
                ("MESSAGE".to_owned(), b"two\nlines".to_vec()),
                ("FAULT".to_owned(), b"bus_off".to_vec())
            ]
        );
        assert!(parse_entry(b"MESSAGE\n\x05\0\0\0\0\0\0\0ab").is_none());
        assert!(parse_entry(b"NO_NEWLINE=x").is_none());
    }

    #[test]
    fn connecting_where_nothing_listens_is_an_error_not_a_panic() {
        let p = std::env::temp_dir().join(format!("clampd-nojournal-{}", std::process::id()));
        assert!(JournalLayer::connect(&p, "clampd").is_err());
    }
}
