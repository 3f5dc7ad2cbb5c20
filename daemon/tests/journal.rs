//! What the daemon sends to the journal, read from the bytes: a datagram socket of this test
//! stands in for `/run/systemd/journal/socket`, the daemon's journal subscriber
//! (`clampd::logging::journal_subscriber`, the one `init` installs under systemd) sends the
//! loop's fault events to it, and the entries are checked field by field against the journal's
//! native protocol (`NAME=value\n`, or `NAME\n` + 64-bit little-endian length + bytes + `\n`)
//! with a parser written here, independent of the daemon's.

mod common;

use std::os::unix::net::UnixDatagram;
use std::time::Duration;

use clampd::config::Config;
use clampd::logging::{journal_subscriber, log_event};
use clampd::rt::{BusIndex, Event, EventRecord, NodeSlot};

/// Splits one native-protocol datagram into `(name, value)` pairs; panics on anything else.
fn fields(d: &[u8]) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut rest = d;
    while !rest.is_empty() {
        let nl = rest
            .iter()
            .position(|&b| b == b'\n')
            .expect("every field ends with a newline");
        let line = &rest[..nl];
        match line.iter().position(|&b| b == b'=') {
            Some(eq) => {
                out.push((
                    String::from_utf8(line[..eq].to_vec()).expect("utf-8 name"),
                    String::from_utf8(line[eq + 1..].to_vec()).expect("utf-8 value"),
                ));
                rest = &rest[nl + 1..];
            }
            None => {
                let body = &rest[nl + 1..];
                let len = u64::from_le_bytes(body[..8].try_into().expect("8 bytes")) as usize;
                assert_eq!(body[8 + len], b'\n', "binary field ends with a newline");
                out.push((
                    String::from_utf8(line.to_vec()).expect("utf-8 name"),
                    String::from_utf8(body[8..8 + len].to_vec()).expect("utf-8 value"),
                ));
                rest = &body[8 + len + 1..];
            }
        }
    }
    for (name, _) in &out {
        assert!(
            !name.is_empty()
                && !name.starts_with('_')
                && !name.starts_with(|c: char| c.is_ascii_digit())
                && name.len() <= 64
                && name
                    .bytes()
                    .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_'),
            "{name:?} is not a valid journal field name"
        );
    }
    out
}

fn value<'a>(entry: &'a [(String, String)], name: &str) -> Option<&'a str> {
    let mut it = entry.iter().filter(|(n, _)| n == name);
    let v = it.next().map(|(_, v)| v.as_str());
    assert!(it.next().is_none(), "{name} sent twice");
    v
}

#[test]
fn fault_events_reach_the_journal_socket_with_unprefixed_fields_and_their_message_id() {
    let dir = common::temp_dir("journal", "fault");
    let path = dir.join("socket");
    let sock = UnixDatagram::bind(&path).expect("bind a datagram socket");
    sock.set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");

    let config = Config::default();
    let nodes = config.node_table();
    let buses: Vec<String> = config.bus.iter().map(|b| b.name.clone()).collect();
    let subscriber = journal_subscriber("info", &path).expect("journal subscriber");
    // The empty datagram the layer sends to check that someone listens.
    let mut buf = vec![0u8; 1 << 16];
    assert_eq!(sock.recv(&mut buf).expect("probe"), 0);

    tracing::subscriber::with_default(subscriber, || {
        log_event(
            &EventRecord {
                cycle: 4711,
                event: Event::HeartbeatLost {
                    node: NodeSlot::new(2).expect("slot"),
                },
            },
            &nodes,
            &buses,
        );
        log_event(
            &EventRecord {
                cycle: 4712,
                event: Event::Emergency {
                    node: NodeSlot::new(15).expect("slot"),
                    error_code: 0x8130,
                    error_register: 0x11,
                },
            },
            &nodes,
            &buses,
        );
        log_event(
            &EventRecord {
                cycle: 4713,
                event: Event::BusOff { bus: BusIndex(3) },
            },
            &nodes,
            &buses,
        );
        // Below the filter: not sent.
        tracing::debug!(fault = "nothing", "filtered out");
    });

    let mut entries = Vec::new();
    for _ in 0..3 {
        let n = sock.recv(&mut buf).expect("an entry within 5 s");
        entries.push(fields(&buf[..n]));
    }
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    assert!(sock.recv(&mut buf).is_err(), "the debug event was sent");

    let hb = &entries[0];
    assert_eq!(value(hb, "FAULT"), Some("heartbeat_lost"));
    assert_eq!(
        value(hb, "MESSAGE_ID"),
        Some("d1b2eb30b447463e8263ed83ecaef1db")
    );
    assert_eq!(value(hb, "PRIORITY"), Some("3"));
    assert_eq!(value(hb, "SYSLOG_IDENTIFIER"), Some("clampd"));
    assert_eq!(value(hb, "CYCLE"), Some("4711"));
    assert_eq!(value(hb, "BUS"), Some("can1"));
    assert_eq!(value(hb, "NODE"), Some("3"));
    assert_eq!(value(hb, "JOINT"), Some("left_j3"));
    assert_eq!(
        value(hb, "MESSAGE"),
        Some("heartbeat lost: left_j3 (can1 node 3)")
    );
    assert!(value(hb, "SENSOR").is_none());

    let emcy = &entries[1];
    assert_eq!(value(emcy, "FAULT"), Some("emergency"));
    assert_eq!(
        value(emcy, "MESSAGE_ID"),
        Some("74dbd9293f304606912b0792e337e833")
    );
    assert_eq!(value(emcy, "EMCY_CODE"), Some("0x8130"));
    assert_eq!(value(emcy, "EMCY_REGISTER"), Some("0x11"));
    assert_eq!(value(emcy, "SENSOR"), Some("right_ft"));
    assert_eq!(value(emcy, "BUS"), Some("can7"));
    assert_eq!(value(emcy, "NODE"), Some("41"));
    assert!(value(emcy, "JOINT").is_none());

    let off = &entries[2];
    assert_eq!(value(off, "FAULT"), Some("bus_off"));
    assert_eq!(value(off, "BUS"), Some("can3"));
    assert_eq!(
        value(off, "MESSAGE_ID"),
        Some("81023e9c5fc445388d4df01fdfa9dd24")
    );

    // No field went out with tracing-journald's default prefix.
    for e in &entries {
        for (name, _) in e {
            assert!(!name.starts_with("F_"), "{name} carries a prefix");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_journal_socket_is_a_named_error() {
    let dir = common::temp_dir("journal", "missing");
    let path = dir.join("no-socket");
    let e = journal_subscriber("info", &path)
        .err()
        .expect("no socket, no subscriber");
    let text = e.to_string();
    assert!(text.contains("no-socket"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
