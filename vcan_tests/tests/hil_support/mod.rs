//! Helpers shared by the HIL tests (`tests/hil*.rs`): opening the harness's vcan buses and
//! receiving with a failure deadline.
//!
//! The tests run inside a QEMU guest under TCG (about 10× slower than the host), so no helper
//! measures speed: every wait is a generous upper bound after which the test fails, never a
//! delay that must elapse for the test to pass.

#![allow(dead_code)] // each test file uses its own subset

pub mod daemon;

use socketcan::{
    CanFrame, CanSocket, EmbeddedFrame, ExtendedId, Id, ShouldRetry, Socket, StandardId,
};
use std::time::{Duration, Instant};

/// Upper bound for one expected frame to arrive (a failure bound, not a speed requirement).
pub const FRAME_DEADLINE: Duration = Duration::from_secs(20);

/// Opens a raw CAN socket on `iface`, failing with instructions when the bus is missing.
pub fn open(iface: &str) -> CanSocket {
    match CanSocket::open(iface) {
        Ok(s) => s,
        Err(e) => panic!(
            "cannot open SocketCAN interface {iface}: {e}; run the HIL tests through \
             scripts/hil.sh, which creates vcan0..vcan7 (natively or in a QEMU guest)"
        ),
    }
}

/// A data frame with a standard (11-bit) identifier.
pub fn std_frame(id: u16, data: &[u8]) -> CanFrame {
    let id = StandardId::new(id).unwrap_or_else(|| panic!("0x{id:X} is not an 11-bit identifier"));
    CanFrame::new(id, data)
        .unwrap_or_else(|| panic!("{} data bytes do not fit a frame", data.len()))
}

/// A data frame with an extended (29-bit) identifier.
pub fn ext_frame(id: u32, data: &[u8]) -> CanFrame {
    let id = ExtendedId::new(id).unwrap_or_else(|| panic!("0x{id:X} is not a 29-bit identifier"));
    CanFrame::new(id, data)
        .unwrap_or_else(|| panic!("{} data bytes do not fit a frame", data.len()))
}

/// What a frame carries, comparable across sockets: (kind, raw identifier, extended, data).
/// Kind is `'D'` data, `'R'` remote (then `data` holds the DLC only), `'E'` error.
pub fn key(frame: &CanFrame) -> (char, u32, bool, Vec<u8>) {
    let raw = match frame.id() {
        Id::Standard(id) => u32::from(id.as_raw()),
        Id::Extended(id) => id.as_raw(),
    };
    match frame {
        CanFrame::Data(_) => ('D', raw, frame.is_extended(), frame.data().to_vec()),
        CanFrame::Remote(_) => ('R', raw, frame.is_extended(), vec![frame.dlc() as u8]),
        CanFrame::Error(_) => ('E', raw, frame.is_extended(), frame.data().to_vec()),
    }
}

/// Receives the next frame, failing the test after `FRAME_DEADLINE`.
pub fn recv(sock: &CanSocket, what: &str) -> CanFrame {
    match sock.read_frame_timeout(FRAME_DEADLINE) {
        Ok(f) => f,
        Err(e) => panic!("no frame ({what}) within {FRAME_DEADLINE:?}: {e}"),
    }
}

/// Receives frames until one satisfies `pred`, failing after `deadline`. Returns it and the
/// number of frames skipped before it.
pub fn recv_until(
    sock: &CanSocket,
    deadline: Duration,
    what: &str,
    mut pred: impl FnMut(&CanFrame) -> bool,
) -> (CanFrame, usize) {
    let start = Instant::now();
    let mut skipped = 0;
    loop {
        let left = deadline.saturating_sub(start.elapsed());
        if left.is_zero() {
            panic!("no frame matching {what} within {deadline:?} ({skipped} others seen)");
        }
        match sock.read_frame_timeout(left) {
            Ok(f) if pred(&f) => return (f, skipped),
            Ok(_) => skipped += 1,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut || e.should_retry() => {}
            Err(e) => panic!("receiving {what}: {e}"),
        }
    }
}

/// Identifier of the marker frames [`assert_next_is_marker`] sends; tests use other ids.
pub const MARKER_ID: u16 = 0x7FF;

/// Asserts that the next frame `sock` receives is a fresh marker frame that `marker_tx` (another
/// socket on the same bus) sends now: i.e. nothing else was queued on `sock` ahead of it. Frames on
/// one bus reach a socket in the order they were written, so a frame that would have been
/// delivered before the marker shows up here instead of being missed by a racy empty-queue check.
pub fn assert_next_is_marker(sock: &CanSocket, marker_tx: &CanSocket, why: &str) {
    static SEQ: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let seq = SEQ.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let mut data = *b"MARK\0\0\0\0";
    data[4..].copy_from_slice(&seq.to_le_bytes());
    let marker = std_frame(MARKER_ID, &data);
    marker_tx.write_frame(&marker).expect("send marker frame");
    loop {
        let got = recv(sock, "marker frame");
        // Earlier markers (sent for other sockets on this bus) are not unexpected frames.
        if let Some(earlier) = marker_seq(&got)
            && earlier < seq
        {
            continue;
        }
        assert_eq!(
            key(&got),
            key(&marker),
            "{why}: a frame was queued ahead of the marker"
        );
        return;
    }
}

/// The sequence number of a marker frame sent by [`assert_next_is_marker`], if `frame` is one.
pub fn marker_seq(frame: &CanFrame) -> Option<u32> {
    let is_marker_id = matches!(frame.id(), Id::Standard(id) if id.as_raw() == MARKER_ID);
    let data = frame.data();
    if matches!(frame, CanFrame::Data(_))
        && is_marker_id
        && data.len() == 8
        && &data[..4] == b"MARK"
    {
        Some(u32::from_le_bytes([data[4], data[5], data[6], data[7]]))
    } else {
        None
    }
}

/// One parsed line of `candump -L`: `(sec.usec) iface ID#DATA`.
#[derive(Debug, PartialEq)]
pub struct LogLine {
    /// Timestamp, µs.
    pub micros: u128,
    /// Interface name.
    pub iface: String,
    /// As [`key`]: kind (`D` data, `R` remote), id, extended, data (or `[dlc]` for `R`).
    pub frame: (char, u32, bool, Vec<u8>),
}

/// Parses a `candump -L` line strictly: 10+ digit seconds, exactly 6 digits of microseconds, 3 hex
/// digits for a standard id, 8 for an extended one, upper-case hex data (or `R` / `R<dlc>`).
pub fn parse_log_line(line: &str) -> Result<LogLine, String> {
    let bad = |why: &str| format!("{why}: {line:?}");
    let rest = line.strip_prefix('(').ok_or_else(|| bad("no '('"))?;
    let (ts, rest) = rest.split_once(") ").ok_or_else(|| bad("no ') '"))?;
    let (sec, usec) = ts
        .split_once('.')
        .ok_or_else(|| bad("no '.' in the timestamp"))?;
    if sec.is_empty() || !sec.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad("seconds are not digits"));
    }
    if usec.len() != 6 || !usec.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad("microseconds are not 6 digits"));
    }
    let micros = sec.parse::<u128>().map_err(|_| bad("seconds"))? * 1_000_000
        + usec.parse::<u128>().map_err(|_| bad("microseconds"))?;
    let (iface, frame) = rest
        .split_once(' ')
        .ok_or_else(|| bad("no space after iface"))?;
    let (id, data) = frame.split_once('#').ok_or_else(|| bad("no '#'"))?;
    let upper_hex = |s: &str| {
        s.bytes()
            .all(|b| b.is_ascii_digit() || (b'A'..=b'F').contains(&b))
    };
    if !upper_hex(id) || !(id.len() == 3 || id.len() == 8) {
        return Err(bad("id is not 3 or 8 upper-case hex digits"));
    }
    let raw = u32::from_str_radix(id, 16).map_err(|_| bad("id"))?;
    let extended = id.len() == 8;
    let frame = if let Some(dlc) = data.strip_prefix('R') {
        let dlc = if dlc.is_empty() {
            0
        } else {
            dlc.parse::<u8>().map_err(|_| bad("rtr dlc"))?
        };
        ('R', raw, extended, vec![dlc])
    } else {
        if data.len() % 2 != 0 || !upper_hex(data) {
            return Err(bad("data is not upper-case hex byte pairs"));
        }
        let bytes = (0..data.len() / 2)
            .map(|k| u8::from_str_radix(&data[2 * k..2 * k + 2], 16))
            .collect::<Result<Vec<u8>, _>>()
            .map_err(|_| bad("data"))?;
        ('D', raw, extended, bytes)
    };
    Ok(LogLine {
        micros,
        iface: iface.to_owned(),
        frame,
    })
}
