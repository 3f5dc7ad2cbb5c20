//! The SDO client: a non-blocking state machine, fed frames and polled with the time.

use super::{AbortCode, abort_frame, data8, mux, sdo_frame};
use crate::counters::{RxCounters, bump};
use crate::frame::Frame;
use crate::node::{NodeId, sdo_rx_id, sdo_tx_id};
use crate::time::Instant;
use crate::{Error, Result};
use std::time::Duration;

/// Default maximum SDO transfer size of a client (bytes).
pub const DEFAULT_MAX_TRANSFER: usize = 4096;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    /// Waiting for the initiate-download response.
    DownloadInit {
        segmented: bool,
    },
    /// Waiting for the response to a download segment.
    DownloadSegment {
        toggle: bool,
        last: bool,
    },
    /// Waiting for the initiate-upload response.
    UploadInit,
    /// Waiting for an upload segment.
    UploadSegment {
        toggle: bool,
        size: Option<usize>,
    },
}

/// What a finished transfer was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoDoneKind {
    /// A download (write) completed.
    Downloaded,
    /// An upload (read) completed; the data is in [`SdoClient::data`].
    Uploaded {
        /// Number of bytes read.
        len: usize,
    },
}

/// A finished SDO transfer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SdoDone {
    /// Object index.
    pub index: u16,
    /// Subindex.
    pub sub: u8,
    /// Upload or download.
    pub kind: SdoDoneKind,
}

/// An SDO client for one server node (expedited and segmented upload and download).
///
/// Start a transfer with [`start_upload`](Self::start_upload) or
/// [`start_download`](Self::start_download), send what [`poll_transmit`](Self::poll_transmit)
/// gives, feed every received frame to [`on_frame`](Self::on_frame), call
/// [`poll`](Self::poll) with the time for the timeout, and collect the outcome with
/// [`take_result`](Self::take_result). No frame makes it panic; frames that don't fit the
/// transfer are counted in [`counters`](Self::counters).
#[derive(Debug, Clone)]
pub struct SdoClient {
    node: NodeId,
    timeout: Duration,
    max_transfer: usize,
    state: State,
    index: u16,
    sub: u8,
    deadline: Instant,
    buf: Vec<u8>,
    pos: usize,
    outbox: Option<Frame>,
    result: Option<Result<SdoDone>>,
    counters: RxCounters,
}

impl SdoClient {
    /// A client for `node`'s default SDO channel (0x600+node / 0x580+node).
    pub fn new(node: NodeId, timeout: Duration) -> Self {
        Self::with_max_transfer(node, timeout, DEFAULT_MAX_TRANSFER)
    }

    /// A client whose transfers are limited to `max_transfer` bytes (its buffer is allocated
    /// once, here).
    pub fn with_max_transfer(node: NodeId, timeout: Duration, max_transfer: usize) -> Self {
        Self {
            node,
            timeout,
            max_transfer,
            state: State::Idle,
            index: 0,
            sub: 0,
            deadline: Instant::ZERO,
            buf: Vec::with_capacity(max_transfer),
            pos: 0,
            outbox: None,
            result: None,
            counters: RxCounters::default(),
        }
    }

    /// The server node.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The response timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Whether a transfer is running.
    pub fn is_busy(&self) -> bool {
        self.state != State::Idle
    }

    /// Counters of frames that did not fit.
    pub fn counters(&self) -> &RxCounters {
        &self.counters
    }

    /// The data of the last completed upload.
    pub fn data(&self) -> &[u8] {
        &self.buf
    }

    fn check_idle(&self) -> Result<()> {
        if self.is_busy() {
            return Err(Error::SdoBusy {
                node: self.node,
                index: self.index,
                sub: self.sub,
            });
        }
        Ok(())
    }

    fn req(&self, data: [u8; 8]) -> Frame {
        sdo_frame(sdo_rx_id(self.node), data)
    }

    fn req_mux(&self, cs: u8, tail: [u8; 4]) -> Frame {
        let i = self.index.to_le_bytes();
        self.req([cs, i[0], i[1], self.sub, tail[0], tail[1], tail[2], tail[3]])
    }

    /// Starts reading `index:sub`.
    pub fn start_upload(&mut self, index: u16, sub: u8, now: Instant) -> Result<()> {
        self.check_idle()?;
        self.index = index;
        self.sub = sub;
        self.buf.clear();
        self.result = None;
        self.state = State::UploadInit;
        self.deadline = now + self.timeout;
        self.outbox = Some(self.req_mux(0x40, [0; 4]));
        Ok(())
    }

    /// Starts writing `data` to `index:sub` (expedited up to 4 bytes, segmented above).
    pub fn start_download(&mut self, index: u16, sub: u8, data: &[u8], now: Instant) -> Result<()> {
        self.check_idle()?;
        if data.len() > self.max_transfer {
            return Err(Error::SdoTooLarge {
                node: self.node,
                index,
                sub,
                len: data.len(),
                max: self.max_transfer,
            });
        }
        self.index = index;
        self.sub = sub;
        self.result = None;
        self.buf.clear();
        self.buf.extend_from_slice(data);
        self.pos = 0;
        self.deadline = now + self.timeout;
        let n = data.len();
        if (1..=4).contains(&n) {
            let cs = 0x23 | (((4 - n) as u8) << 2);
            let mut tail = [0u8; 4];
            tail[..n].copy_from_slice(data);
            self.outbox = Some(self.req_mux(cs, tail));
            self.state = State::DownloadInit { segmented: false };
        } else {
            let size = u32::try_from(n).unwrap_or(u32::MAX).to_le_bytes();
            self.outbox = Some(self.req_mux(0x21, size));
            self.state = State::DownloadInit { segmented: true };
        }
        Ok(())
    }

    /// The next frame to send, if any.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.outbox.take()
    }

    /// The outcome of the last transfer, once it has finished (taken once).
    pub fn take_result(&mut self) -> Option<Result<SdoDone>> {
        self.result.take()
    }

    /// Aborts the running transfer (sends an abort with `code`); no-op when idle.
    pub fn abort(&mut self, code: AbortCode) {
        if self.is_busy() {
            self.fail_local(code);
        }
    }

    /// Checks the response timeout at `now`.
    pub fn poll(&mut self, now: Instant) {
        if self.is_busy() && now >= self.deadline {
            self.outbox = Some(abort_frame(
                sdo_rx_id(self.node),
                self.index,
                self.sub,
                AbortCode::TIMEOUT,
            ));
            self.state = State::Idle;
            self.result = Some(Err(Error::SdoTimeout {
                node: self.node,
                index: self.index,
                sub: self.sub,
                timeout: self.timeout,
            }));
        }
    }

    fn fail_local(&mut self, code: AbortCode) {
        self.outbox = Some(abort_frame(
            sdo_rx_id(self.node),
            self.index,
            self.sub,
            code,
        ));
        self.finish_err(code);
    }

    fn finish_err(&mut self, code: AbortCode) {
        self.state = State::Idle;
        self.result = Some(Err(Error::SdoAbort {
            node: self.node,
            index: self.index,
            sub: self.sub,
            code,
        }));
    }

    fn finish_ok(&mut self, kind: SdoDoneKind) {
        self.state = State::Idle;
        self.result = Some(Ok(SdoDone {
            index: self.index,
            sub: self.sub,
            kind,
        }));
    }

    fn send_next_segment(&mut self, toggle: bool) {
        let rest = &self.buf[self.pos.min(self.buf.len())..];
        let n = rest.len().min(7);
        let last = self.pos + n >= self.buf.len();
        let mut d = [0u8; 8];
        d[0] = (u8::from(toggle) << 4) | (((7 - n) as u8) << 1) | u8::from(last);
        d[1..1 + n].copy_from_slice(&rest[..n]);
        self.pos += n;
        self.outbox = Some(self.req(d));
        self.state = State::DownloadSegment { toggle, last };
    }

    /// Processes a received frame (frames of other ids are ignored).
    pub fn on_frame(&mut self, frame: &Frame, now: Instant) {
        if frame.id() != sdo_tx_id(self.node) {
            return;
        }
        let Some(d) = data8(frame) else {
            bump(&mut self.counters.malformed_sdo);
            return;
        };
        if self.state == State::Idle {
            bump(&mut self.counters.unexpected_sdo);
            return;
        }
        let cs = d[0];
        if cs == 0x80 {
            let code = AbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]]));
            // An abort for another object is stale (e.g. after our timeout): ignore it.
            if mux(&d) == (self.index, self.sub) {
                self.finish_err(code);
            } else {
                bump(&mut self.counters.unexpected_sdo);
            }
            return;
        }
        // An initiate response (upload 0x4x, download 0x60) for another object is a stale answer
        // to an earlier request (one that timed out, or a probe before a node's reset), not a
        // malformed frame: counted as unexpected, like a stale abort.
        let initiate_response = cs & 0xE0 == 0x40 || cs == 0x60;
        if initiate_response
            && matches!(self.state, State::DownloadInit { .. } | State::UploadInit)
            && mux(&d) != (self.index, self.sub)
        {
            bump(&mut self.counters.unexpected_sdo);
            return;
        }
        // The timeout restarts only when the transfer progresses (a request goes out), so a
        // stream of malformed responses cannot keep it alive.
        let progress_deadline = now + self.timeout;
        match self.state {
            State::Idle => {}
            State::DownloadInit { segmented } => {
                if cs != 0x60 || mux(&d) != (self.index, self.sub) {
                    bump(&mut self.counters.malformed_sdo);
                    return;
                }
                if segmented {
                    self.deadline = progress_deadline;
                    self.send_next_segment(false);
                } else {
                    self.finish_ok(SdoDoneKind::Downloaded);
                }
            }
            State::DownloadSegment { toggle, last } => {
                if cs & 0xE0 != 0x20 {
                    bump(&mut self.counters.malformed_sdo);
                    return;
                }
                if (cs & 0x10 != 0) != toggle {
                    self.fail_local(AbortCode::TOGGLE_BIT);
                    return;
                }
                if last {
                    self.finish_ok(SdoDoneKind::Downloaded);
                } else {
                    self.deadline = progress_deadline;
                    self.send_next_segment(!toggle);
                }
            }
            State::UploadInit => {
                if cs & 0xE0 != 0x40 || mux(&d) != (self.index, self.sub) {
                    bump(&mut self.counters.malformed_sdo);
                    return;
                }
                let expedited = cs & 0x02 != 0;
                let sized = cs & 0x01 != 0;
                if expedited {
                    let n = if sized {
                        4 - usize::from((cs >> 2) & 0x03)
                    } else {
                        4
                    };
                    self.buf.clear();
                    self.buf.extend_from_slice(&d[4..4 + n]);
                    self.finish_ok(SdoDoneKind::Uploaded { len: n });
                } else {
                    let size = if sized {
                        let s = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
                        let s = usize::try_from(s).unwrap_or(usize::MAX);
                        if s > self.max_transfer {
                            self.fail_local(AbortCode::OUT_OF_MEMORY);
                            return;
                        }
                        Some(s)
                    } else {
                        None
                    };
                    self.buf.clear();
                    self.deadline = progress_deadline;
                    self.outbox = Some(self.req([0x60, 0, 0, 0, 0, 0, 0, 0]));
                    self.state = State::UploadSegment {
                        toggle: false,
                        size,
                    };
                }
            }
            State::UploadSegment { toggle, size } => {
                if cs & 0xE0 != 0x00 {
                    bump(&mut self.counters.malformed_sdo);
                    return;
                }
                if (cs & 0x10 != 0) != toggle {
                    self.fail_local(AbortCode::TOGGLE_BIT);
                    return;
                }
                let n = 7 - usize::from((cs >> 1) & 0x07);
                let last = cs & 0x01 != 0;
                if self.buf.len() + n > self.max_transfer {
                    self.fail_local(AbortCode::OUT_OF_MEMORY);
                    return;
                }
                self.buf.extend_from_slice(&d[1..1 + n]);
                if last {
                    let len = self.buf.len();
                    if size.is_some_and(|s| s != len) {
                        self.fail_local(AbortCode::LENGTH_MISMATCH);
                        return;
                    }
                    self.finish_ok(SdoDoneKind::Uploaded { len });
                } else {
                    let t = !toggle;
                    self.deadline = progress_deadline;
                    self.outbox = Some(self.req([0x60 | (u8::from(t) << 4), 0, 0, 0, 0, 0, 0, 0]));
                    self.state = State::UploadSegment { toggle: t, size };
                }
            }
        }
    }
}
