//! The SDO server (device side): expedited and segmented upload and download over an object
//! dictionary, with aborts on bad access.

use super::{AbortCode, abort_frame, data8, mux, sdo_frame};
use crate::counters::{RxCounters, bump};
use crate::frame::Frame;
use crate::node::{NodeId, sdo_rx_id, sdo_tx_id};
use crate::time::Instant;
use std::time::Duration;

/// What the SDO server reads from and writes to (the object dictionary, possibly wrapped by
/// device logic that validates PDO configuration writes).
pub trait ObjectAccess {
    /// Appends the bytes of `index:sub` to `out` (cleared by the caller), or aborts.
    fn read(&mut self, index: u16, sub: u8, out: &mut Vec<u8>) -> Result<(), AbortCode>;
    /// Checks whether `index:sub` can be written (called before a segmented download starts).
    fn check_write(&self, index: u16, sub: u8) -> Result<(), AbortCode>;
    /// Writes `data` to `index:sub`, or aborts.
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode>;
}

/// A completed server-side operation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServerEvent {
    /// A download wrote `index:sub` (the device may need to reconfigure).
    Written {
        /// Index.
        index: u16,
        /// Subindex.
        sub: u8,
    },
    /// A transfer was aborted (by the client, or by the server with `code`).
    Aborted {
        /// Index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// Abort code.
        code: AbortCode,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    Downloading { toggle: bool, size: Option<usize> },
    Uploading { toggle: bool },
}

/// Default limit of one segmented download, bytes.
pub const DEFAULT_SERVER_MAX_TRANSFER: usize = 4096;

/// An SDO server for one node.
#[derive(Debug, Clone)]
pub struct SdoServer {
    node: NodeId,
    state: State,
    index: u16,
    sub: u8,
    buf: Vec<u8>,
    pos: usize,
    max_transfer: usize,
    timeout: Duration,
    deadline: Instant,
    outbox: Option<Frame>,
    counters: RxCounters,
}

impl SdoServer {
    /// A server for `node` on the default channel; a segmented transfer idle for `timeout` is
    /// aborted with 0x05040000.
    pub fn new(node: NodeId, timeout: Duration) -> Self {
        Self {
            node,
            state: State::Idle,
            index: 0,
            sub: 0,
            buf: Vec::with_capacity(DEFAULT_SERVER_MAX_TRANSFER),
            pos: 0,
            max_transfer: DEFAULT_SERVER_MAX_TRANSFER,
            timeout,
            deadline: Instant::ZERO,
            outbox: None,
            counters: RxCounters::default(),
        }
    }

    /// The node.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// Counters of frames that did not fit.
    pub fn counters(&self) -> &RxCounters {
        &self.counters
    }

    /// The next frame to send (a response), if any.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.outbox.take()
    }

    fn respond(&mut self, d: [u8; 8]) {
        self.outbox = Some(sdo_frame(sdo_tx_id(self.node), d));
    }

    fn respond_mux(&mut self, cs: u8, tail: [u8; 4]) {
        let i = self.index.to_le_bytes();
        self.respond([cs, i[0], i[1], self.sub, tail[0], tail[1], tail[2], tail[3]]);
    }

    fn abort(&mut self, code: AbortCode) -> Option<ServerEvent> {
        self.outbox = Some(abort_frame(
            sdo_tx_id(self.node),
            self.index,
            self.sub,
            code,
        ));
        self.state = State::Idle;
        Some(ServerEvent::Aborted {
            index: self.index,
            sub: self.sub,
            code,
        })
    }

    /// Aborts a stalled segmented transfer at `now`.
    pub fn poll(&mut self, now: Instant) -> Option<ServerEvent> {
        if self.state != State::Idle && now >= self.deadline {
            return self.abort(AbortCode::TIMEOUT);
        }
        None
    }

    /// Processes a received frame (other ids are ignored) against `od`.
    pub fn on_frame(
        &mut self,
        frame: &Frame,
        od: &mut dyn ObjectAccess,
        now: Instant,
    ) -> Option<ServerEvent> {
        if frame.id() != sdo_rx_id(self.node) {
            return None;
        }
        let Some(d) = data8(frame) else {
            bump(&mut self.counters.malformed_sdo);
            return None;
        };
        // Any 8-byte request on our id restarts the stall timeout of a segmented transfer.
        self.deadline = now + self.timeout;
        let cs = d[0];
        match cs >> 5 {
            // Initiate download.
            1 => {
                (self.index, self.sub) = mux(&d);
                let expedited = cs & 0x02 != 0;
                let sized = cs & 0x01 != 0;
                if expedited {
                    let n = if sized {
                        4 - usize::from((cs >> 2) & 0x03)
                    } else {
                        4
                    };
                    self.state = State::Idle;
                    match od.write(self.index, self.sub, &d[4..4 + n]) {
                        Ok(()) => {
                            self.respond_mux(0x60, [0; 4]);
                            Some(ServerEvent::Written {
                                index: self.index,
                                sub: self.sub,
                            })
                        }
                        Err(code) => self.abort(code),
                    }
                } else {
                    if let Err(code) = od.check_write(self.index, self.sub) {
                        return self.abort(code);
                    }
                    let size = if sized {
                        let s = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
                        let s = usize::try_from(s).unwrap_or(usize::MAX);
                        if s > self.max_transfer {
                            return self.abort(AbortCode::OUT_OF_MEMORY);
                        }
                        Some(s)
                    } else {
                        None
                    };
                    self.buf.clear();
                    self.state = State::Downloading {
                        toggle: false,
                        size,
                    };
                    self.respond_mux(0x60, [0; 4]);
                    None
                }
            }
            // Download segment.
            0 => {
                let State::Downloading { toggle, size } = self.state else {
                    return self.abort(AbortCode::INVALID_COMMAND);
                };
                if (cs & 0x10 != 0) != toggle {
                    return self.abort(AbortCode::TOGGLE_BIT);
                }
                let n = 7 - usize::from((cs >> 1) & 0x07);
                if self.buf.len() + n > self.max_transfer {
                    return self.abort(AbortCode::OUT_OF_MEMORY);
                }
                self.buf.extend_from_slice(&d[1..1 + n]);
                let last = cs & 0x01 != 0;
                if last {
                    if size.is_some_and(|s| s != self.buf.len()) {
                        return self.abort(AbortCode::LENGTH_MISMATCH);
                    }
                    let data = std::mem::take(&mut self.buf);
                    let r = od.write(self.index, self.sub, &data);
                    self.buf = data;
                    if let Err(code) = r {
                        return self.abort(code);
                    }
                    self.state = State::Idle;
                    self.respond([0x20 | (u8::from(toggle) << 4), 0, 0, 0, 0, 0, 0, 0]);
                    Some(ServerEvent::Written {
                        index: self.index,
                        sub: self.sub,
                    })
                } else {
                    self.state = State::Downloading {
                        toggle: !toggle,
                        size,
                    };
                    self.respond([0x20 | (u8::from(toggle) << 4), 0, 0, 0, 0, 0, 0, 0]);
                    None
                }
            }
            // Initiate upload.
            2 => {
                (self.index, self.sub) = mux(&d);
                self.buf.clear();
                let mut data = std::mem::take(&mut self.buf);
                let r = od.read(self.index, self.sub, &mut data);
                self.buf = data;
                if let Err(code) = r {
                    return self.abort(code);
                }
                let n = self.buf.len();
                if (1..=4).contains(&n) {
                    let mut tail = [0u8; 4];
                    tail[..n].copy_from_slice(&self.buf);
                    self.state = State::Idle;
                    self.respond_mux(0x43 | (((4 - n) as u8) << 2), tail);
                } else {
                    let size = u32::try_from(n).unwrap_or(u32::MAX).to_le_bytes();
                    self.pos = 0;
                    self.state = State::Uploading { toggle: false };
                    self.respond_mux(0x41, size);
                }
                None
            }
            // Upload segment.
            3 => {
                let State::Uploading { toggle } = self.state else {
                    return self.abort(AbortCode::INVALID_COMMAND);
                };
                if (cs & 0x10 != 0) != toggle {
                    return self.abort(AbortCode::TOGGLE_BIT);
                }
                let rest = &self.buf[self.pos.min(self.buf.len())..];
                let n = rest.len().min(7);
                let last = self.pos + n >= self.buf.len();
                let mut out = [0u8; 8];
                out[0] = (u8::from(toggle) << 4) | (((7 - n) as u8) << 1) | u8::from(last);
                out[1..1 + n].copy_from_slice(&rest[..n]);
                self.pos += n;
                self.state = if last {
                    State::Idle
                } else {
                    State::Uploading { toggle: !toggle }
                };
                self.respond(out);
                None
            }
            // Abort from the client.
            4 => {
                let (index, sub) = mux(&d);
                let code = AbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]]));
                self.state = State::Idle;
                Some(ServerEvent::Aborted { index, sub, code })
            }
            // Block transfers (5, 6) and reserved (7) are not supported.
            _ => {
                (self.index, self.sub) = mux(&d);
                self.abort(AbortCode::INVALID_COMMAND)
            }
        }
    }
}
