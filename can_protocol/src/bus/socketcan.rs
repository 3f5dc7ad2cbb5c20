//! The Linux SocketCAN transport (classic CAN) on the `socketcan` 4.0 crate.
//!
//! The socket is opened non-blocking with the error mask enabled, so controller problems arrive
//! as error frames and are decoded into [`BusEvent`]s ([`decode_error_frame`]). A full transmit
//! queue (ENOBUFS, or EAGAIN on the non-blocking socket) is reported at once as
//! [`Error::TxQueueFull`] plus a [`BusEvent::TxQueueFull`] event; it is never retried in a loop.
//! Received frames carry the kernel's receive time: the socket is opened with `SO_TIMESTAMPNS`,
//! each frame is read with `recvmsg` and its timestamp control message, and the frame's
//! monotonic [`Instant`](crate::time::Instant) is the bus clock's reading moved back by the time
//! the frame waited in the socket (wall clock now − kernel stamp, both `CLOCK_REALTIME`). If
//! the option cannot be set, or a frame comes without a stamp, the bus clock's reading on
//! receipt is used. [`SocketCanBus::recv_observed`] also hands every frame read, as it was on
//! the wire ([`WireFrame`]: extended ids, remote and error frames included), with the kernel's
//! wall-clock stamp to an observer: that is what the daemon's bus log records.
//!
//! **System calls.** Frames are read in batches: one `recvmmsg` call takes up to
//! [`RX_BATCH`] frames with their kernel stamps (the bus clock and the wall
//! clock are read once per batch, not per frame), and a batch shorter than that means the queue
//! was empty, so the next non-blocking receive after it reports "nothing" without another call.
//! [`CanBus::send_batch`] writes a cycle's frames with one `sendmmsg`. A bus joined to a
//! [`SocketSet`] reads its socket only when the set's last `ppoll` saw it readable, so one
//! `ppoll` on all buses replaces a receive call per bus and round. [`SocketCanBus::io_counters`]
//! counts the calls (send, receive, poll) for the field and the HIL figures.
//!
//! The kernel of the development machine has no CAN support, so only the pure parts (error
//! frame decoding, frame conversion, errno mapping) are unit-tested here; the HIL suite runs the
//! socket on vcan in a VM.

use super::sys::{self, RX_BATCH, RxBatch, TX_BATCH};
use super::{BusEvent, CanBus, Received, WireFrame, WireKind};
use crate::BusName;
use crate::counters::RxCounters;
use crate::frame::{CanId, Frame};
use crate::time::{Clock, MonotonicClock};
use crate::{Error, Result};
use socketcan::{CanFrame, CanSocket, EmbeddedFrame, Frame as _, Socket, SocketOptions};
use std::io;
use std::os::fd::{AsFd, AsRawFd, RawFd};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime};

// Error class bits of the CAN id of an error frame (linux/can/error.h).
const ERR_TX_TIMEOUT: u32 = 0x0001;
const ERR_LOSTARB: u32 = 0x0002;
const ERR_CRTL: u32 = 0x0004;
const ERR_PROT: u32 = 0x0008;
const ERR_TRX: u32 = 0x0010;
const ERR_ACK: u32 = 0x0020;
const ERR_BUSOFF: u32 = 0x0040;
const ERR_BUSERROR: u32 = 0x0080;
const ERR_RESTARTED: u32 = 0x0100;
const ERR_CNT: u32 = 0x0200;
const KNOWN_CLASSES: u32 = 0x03FF;
// Controller problem bits in data[1].
const CRTL_RX_OVERFLOW: u8 = 0x01;
const CRTL_TX_OVERFLOW: u8 = 0x02;
const CRTL_RX_WARNING: u8 = 0x04;
const CRTL_TX_WARNING: u8 = 0x08;
const CRTL_RX_PASSIVE: u8 = 0x10;
const CRTL_TX_PASSIVE: u8 = 0x20;
const CRTL_ACTIVE: u8 = 0x40;

/// At most this many events come out of one error frame.
pub const MAX_EVENTS_PER_ERROR_FRAME: usize = 12;

/// The events decoded from one error frame, in a fixed-size buffer (no allocation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ErrorFrameEvents {
    events: [BusEvent; MAX_EVENTS_PER_ERROR_FRAME],
    len: usize,
}

impl ErrorFrameEvents {
    fn push(&mut self, e: BusEvent) {
        if self.len < MAX_EVENTS_PER_ERROR_FRAME {
            self.events[self.len] = e;
            self.len += 1;
        }
    }

    /// The decoded events.
    pub fn as_slice(&self) -> &[BusEvent] {
        &self.events[..self.len]
    }
}

/// Decodes a SocketCAN error frame (its error class bits and 8 data bytes) into bus events.
///
/// Controller state changes carry the error counters when `CAN_ERR_CNT` is set. Pure function:
/// any input gives a (possibly `Other`) event list, never a panic.
pub fn decode_error_frame(class_bits: u32, data: &[u8; 8]) -> ErrorFrameEvents {
    let mut out = ErrorFrameEvents {
        events: [BusEvent::ErrorActive; MAX_EVENTS_PER_ERROR_FRAME],
        len: 0,
    };
    let (tx_errors, rx_errors) = if class_bits & ERR_CNT != 0 {
        (Some(data[6]), Some(data[7]))
    } else {
        (None, None)
    };
    if class_bits & ERR_TX_TIMEOUT != 0 {
        out.push(BusEvent::TxTimeout);
    }
    if class_bits & ERR_LOSTARB != 0 {
        out.push(BusEvent::LostArbitration);
    }
    if class_bits & ERR_CRTL != 0 {
        let c = data[1];
        if c & (CRTL_RX_OVERFLOW | CRTL_TX_OVERFLOW) != 0 {
            out.push(BusEvent::RxOverflow);
        }
        if c & (CRTL_RX_WARNING | CRTL_TX_WARNING) != 0 {
            out.push(BusEvent::ErrorWarning {
                tx_errors,
                rx_errors,
            });
        }
        if c & (CRTL_RX_PASSIVE | CRTL_TX_PASSIVE) != 0 {
            out.push(BusEvent::ErrorPassive {
                tx_errors,
                rx_errors,
            });
        }
        if c & CRTL_ACTIVE != 0 {
            out.push(BusEvent::ErrorActive);
        }
    }
    if class_bits & ERR_PROT != 0 {
        out.push(BusEvent::ProtocolViolation);
    }
    if class_bits & ERR_TRX != 0 {
        out.push(BusEvent::TransceiverFault);
    }
    if class_bits & ERR_ACK != 0 {
        out.push(BusEvent::NoAck);
    }
    if class_bits & ERR_BUSOFF != 0 {
        out.push(BusEvent::BusOff);
    }
    if class_bits & ERR_BUSERROR != 0 {
        out.push(BusEvent::ProtocolViolation);
    }
    if class_bits & ERR_RESTARTED != 0 {
        out.push(BusEvent::Restarted);
    }
    let unknown = class_bits & !KNOWN_CLASSES;
    if unknown != 0 || out.len == 0 {
        out.push(BusEvent::Other {
            class_bits: if unknown != 0 { unknown } else { class_bits },
        });
    }
    out
}

/// Converts a received `socketcan` frame: a standard data frame becomes a [`Frame`]; error
/// frames become events; remote and extended-id frames are not used by CANopen here (`None`).
pub fn convert_frame(frame: &CanFrame) -> Option<std::result::Result<Frame, ErrorFrameEvents>> {
    match frame {
        CanFrame::Data(d) => {
            if d.is_extended() {
                return None;
            }
            let id = CanId::new(u16::try_from(d.raw_id()).ok()?)?;
            Frame::new(id, d.data()).map(Ok)
        }
        CanFrame::Error(e) => {
            let mut data = [0u8; 8];
            let src = e.data();
            let n = src.len().min(8);
            data[..n].copy_from_slice(&src[..n]);
            Some(Err(decode_error_frame(e.error_bits(), &data)))
        }
        CanFrame::Remote(_) => None,
    }
}

/// The frame as it was on the wire: id (11 or 29 bits, or the error class bits), kind, length
/// and data. Pure; never panics.
pub fn wire_frame(frame: &CanFrame) -> WireFrame {
    let mut data = [0u8; 8];
    let (kind, extended, id, len) = match frame {
        CanFrame::Data(d) => {
            let n = d.data().len().min(8);
            data[..n].copy_from_slice(&d.data()[..n]);
            (WireKind::Data, d.is_extended(), d.raw_id(), n)
        }
        CanFrame::Remote(r) => (
            WireKind::Remote,
            r.is_extended(),
            r.raw_id(),
            r.dlc().min(8),
        ),
        CanFrame::Error(e) => {
            let n = e.data().len().min(8);
            data[..n].copy_from_slice(&e.data()[..n]);
            (WireKind::Error, false, e.error_bits(), 8)
        }
    };
    WireFrame {
        kind,
        extended,
        id,
        len: len as u8,
        data,
    }
}

/// The frame's monotonic stamp from the kernel's receive time: `now` (the bus clock) moved back
/// by how long the frame waited (`wall_now − kernel`, zero if the kernel stamp is later).
pub fn stamp_from_kernel(
    now: crate::time::Instant,
    wall_now: SystemTime,
    kernel: SystemTime,
) -> crate::time::Instant {
    now.saturating_sub(wall_now.duration_since(kernel).unwrap_or(Duration::ZERO))
}

/// Converts a [`Frame`] to the `socketcan` data frame it is sent as.
pub fn to_socketcan(frame: &Frame) -> Option<CanFrame> {
    let id = socketcan::StandardId::new(frame.id().raw())?;
    CanFrame::new(id, frame.data())
}

/// Maps an OS error of `write()` to the crate error: ENOBUFS and EAGAIN are a full queue.
pub fn map_send_error(bus: &BusName, frame: &Frame, e: &io::Error) -> Error {
    let errno = e.raw_os_error();
    if errno == Some(libc_enobufs()) || e.kind() == io::ErrorKind::WouldBlock {
        Error::TxQueueFull {
            bus: bus.clone(),
            frame_id: frame.id().raw(),
        }
    } else if errno == Some(libc_enetdown()) {
        Error::BusOff { bus: bus.clone() }
    } else {
        io_error(bus, "send", e)
    }
}

const fn libc_enobufs() -> i32 {
    libc::ENOBUFS
}
const fn libc_enetdown() -> i32 {
    libc::ENETDOWN
}

fn io_error(bus: &BusName, op: &'static str, e: &io::Error) -> Error {
    Error::Io {
        bus: bus.clone(),
        op,
        errno: e.raw_os_error(),
        message: e.to_string(),
    }
}

/// Options for [`SocketCanBus::open`].
#[derive(Debug, Clone)]
pub struct SocketCanConfig {
    /// Interface name, e.g. `can0` or `vcan0`.
    pub interface: String,
    /// Error classes to receive as error frames (default: all).
    pub error_mask: u32,
    /// Receive the frames this socket sends (default false: a bus endpoint never sees its own).
    pub receive_own: bool,
}

impl SocketCanConfig {
    /// Defaults for `interface`: all error classes, own frames not received.
    pub fn new(interface: &str) -> Self {
        Self {
            interface: interface.to_owned(),
            error_mask: socketcan::id::ERR_MASK_ALL,
            receive_own: false,
        }
    }
}

/// A classic-CAN SocketCAN endpoint.
#[derive(Debug)]
pub struct SocketCanBus {
    name: BusName,
    socket: CanSocket,
    clock: MonotonicClock,
    pending_events: ErrorFrameEvents,
    pending_pos: usize,
    counters: RxCounters,
    kernel_timestamps: bool,
    /// The frames of the last `recvmmsg`; `rx_pos` is the next one to hand out.
    rx: Box<RxBatch>,
    rx_pos: usize,
    /// Bus clock and wall clock read right after the last `recvmmsg` (stamping its frames).
    rx_now: crate::time::Instant,
    rx_wall: SystemTime,
    /// The last batch was short (the queue was empty then): the next non-blocking receive that
    /// finds the batch used up reports nothing without a system call (once).
    rx_drained: bool,
    /// Readiness bit in a [`SocketSet`], when the bus joined one.
    ready: Option<(Arc<AtomicU64>, u64)>,
    io: IoCounters,
}

/// System calls a [`SocketCanBus`] made, and the frames they moved (counters since open).
/// `poll_calls` counts the waits of [`SocketCanBus::recv`] with a timeout; the `ppoll` calls of
/// a [`SocketSet`] are counted by the set.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IoCounters {
    /// `recvmmsg` calls (each reads up to a batch of frames).
    pub recv_calls: u64,
    /// `write` and `sendmmsg` calls.
    pub send_calls: u64,
    /// `poll` calls made while waiting in [`CanBus::recv`] with a timeout.
    pub poll_calls: u64,
    /// Frames read (data, remote and error frames).
    pub frames_received: u64,
    /// Frames queued for transmission.
    pub frames_sent: u64,
}

impl IoCounters {
    /// All system calls counted.
    pub fn calls(&self) -> u64 {
        self.recv_calls + self.send_calls + self.poll_calls
    }

    /// The sum of two counters (e.g. over the buses).
    pub fn add(&self, o: &IoCounters) -> IoCounters {
        IoCounters {
            recv_calls: self.recv_calls + o.recv_calls,
            send_calls: self.send_calls + o.send_calls,
            poll_calls: self.poll_calls + o.poll_calls,
            frames_received: self.frames_received + o.frames_received,
            frames_sent: self.frames_sent + o.frames_sent,
        }
    }
}

/// Most sockets one [`SocketSet`] waits on.
pub const MAX_SET_SOCKETS: usize = 64;

/// Waits on the sockets of several buses with one `ppoll` and tells each bus whether it is
/// worth reading: a joined bus reads its socket only when the last wait (or
/// [`SocketSet::mark_all`]) found it readable, and stops when a read finds the queue empty.
/// Error conditions (an interface going down) make a socket readable too, so they still reach
/// the bus's receive. The set is `Send`; built at start-up, then allocation-free.
#[derive(Debug)]
pub struct SocketSet {
    fds: Vec<libc::pollfd>,
    raw: Vec<RawFd>,
    ready: Arc<AtomicU64>,
    polls: u64,
}

impl Default for SocketSet {
    fn default() -> Self {
        Self::new()
    }
}

impl SocketSet {
    /// An empty set.
    pub fn new() -> Self {
        SocketSet {
            fds: Vec::with_capacity(8),
            raw: Vec::with_capacity(8),
            ready: Arc::new(AtomicU64::new(0)),
            polls: 0,
        }
    }

    /// Joins `bus` to the set (index = the order of joining); `None` past [`MAX_SET_SOCKETS`].
    /// The bus starts marked readable.
    pub fn join(&mut self, bus: &mut SocketCanBus) -> Option<usize> {
        let i = self.fds.len();
        if i >= MAX_SET_SOCKETS {
            return None;
        }
        self.fds.push(sys::pollfd(bus.socket.as_raw_fd()));
        self.raw.push(bus.socket.as_raw_fd());
        let bit = 1u64 << i;
        self.ready.fetch_or(bit, Ordering::Relaxed);
        bus.ready = Some((Arc::clone(&self.ready), bit));
        Some(i)
    }

    /// Sockets in the set.
    pub fn len(&self) -> usize {
        self.fds.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.fds.is_empty()
    }

    /// Waits until a socket of the set is readable (or has an error) or `timeout` passes
    /// (`Duration::ZERO`: just look), with one `ppoll`, and marks the readable ones; `only`
    /// limits the wait to the sockets whose bit is set (`u64::MAX`: all). Returns whether one
    /// was. A signal ends the wait early (false).
    pub fn wait(&mut self, timeout: Duration, only: u64) -> io::Result<bool> {
        for (i, (p, &fd)) in self.fds.iter_mut().zip(&self.raw).enumerate() {
            p.revents = 0;
            // A negative fd is skipped by the kernel.
            p.fd = if only & (1u64 << i) != 0 { fd } else { -1 };
        }
        self.polls += 1;
        let n = sys::poll(&mut self.fds, timeout)?;
        if n == 0 {
            return Ok(false);
        }
        let mut bits = 0u64;
        for (i, p) in self.fds.iter().enumerate() {
            if p.fd >= 0 && p.revents != 0 {
                bits |= 1u64 << i;
            }
        }
        self.ready.fetch_or(bits, Ordering::Relaxed);
        Ok(bits != 0)
    }

    /// Marks every socket readable (the next receive of each bus reads its socket): after a
    /// wait that did not poll, e.g. a plain sleep.
    pub fn mark_all(&self) {
        let bits = if self.fds.len() >= 64 {
            u64::MAX
        } else {
            (1u64 << self.fds.len()) - 1
        };
        self.ready.fetch_or(bits, Ordering::Relaxed);
    }

    /// `ppoll` calls made by [`SocketSet::wait`].
    pub fn polls(&self) -> u64 {
        self.polls
    }
}

impl SocketCanBus {
    /// Opens `config.interface`, non-blocking, with the error mask set.
    pub fn open(config: &SocketCanConfig) -> Result<Self> {
        let name: BusName = config.interface.as_str().into();
        let socket = CanSocket::open(&name).map_err(|e| io_error(&name, "open", &e))?;
        socket
            .set_nonblocking(true)
            .map_err(|e| io_error(&name, "set non-blocking", &e))?;
        socket
            .set_error_filter(config.error_mask)
            .map_err(|e| io_error(&name, "set error mask", &e))?;
        socket
            .set_recv_own_msgs(config.receive_own)
            .map_err(|e| io_error(&name, "set receive-own", &e))?;
        // Kernel receive timestamps where the socket supports them; the bus clock otherwise.
        let kernel_timestamps = socket.set_recv_timestamp(true).is_ok();
        Ok(Self::with_socket(name, socket, kernel_timestamps))
    }

    fn with_socket(name: BusName, socket: CanSocket, kernel_timestamps: bool) -> Self {
        Self {
            name,
            socket,
            clock: MonotonicClock::new(),
            pending_events: decode_error_frame(0, &[0; 8]),
            pending_pos: usize::MAX,
            counters: RxCounters::default(),
            kernel_timestamps,
            rx: Box::new(RxBatch::new()),
            rx_pos: 0,
            rx_now: crate::time::Instant::ZERO,
            rx_wall: SystemTime::UNIX_EPOCH,
            rx_drained: false,
            ready: None,
            io: IoCounters::default(),
        }
    }

    /// The system calls this bus made so far.
    pub fn io_counters(&self) -> IoCounters {
        self.io
    }

    /// The socket's file descriptor (e.g. for an event loop of the caller's own).
    pub fn raw_fd(&self) -> RawFd {
        self.socket.as_raw_fd()
    }

    /// Frames read from the socket and not handed out yet (a receive returns them without a
    /// system call).
    pub fn buffered(&self) -> usize {
        self.rx.len.saturating_sub(self.rx_pos)
    }

    /// Whether the bus joined a [`SocketSet`] whose last wait did not see it readable (and it
    /// has nothing buffered): a non-blocking receive then returns nothing without a call.
    fn known_idle(&self) -> bool {
        self.ready
            .as_ref()
            .is_some_and(|(set, bit)| set.load(Ordering::Relaxed) & bit == 0)
    }

    fn clear_ready(&self) {
        if let Some((set, bit)) = &self.ready {
            set.fetch_and(!bit, Ordering::Relaxed);
        }
    }

    /// One batch from the socket without waiting: `Ok(true)` if frames arrived.
    fn fill(&mut self) -> io::Result<bool> {
        self.rx_pos = 0;
        self.io.recv_calls += 1;
        match self.rx.recv(self.socket.as_raw_fd()) {
            Ok(n) => {
                self.io.frames_received += n as u64;
                self.rx_now = self.clock.now();
                if self.kernel_timestamps {
                    self.rx_wall = SystemTime::now();
                }
                self.rx_drained = n < RX_BATCH;
                if self.rx_drained {
                    self.clear_ready();
                }
                Ok(true)
            }
            Err(e) => {
                self.rx.len = 0;
                self.clear_ready();
                Err(e)
            }
        }
    }

    /// Installs acceptance filters `(id, mask)` (standard ids); empty accepts all.
    pub fn set_filters(&mut self, filters: &[(u16, u16)]) -> Result<()> {
        let f: Vec<socketcan::CanFilter> = filters
            .iter()
            .map(|&(id, mask)| socketcan::CanFilter::new(u32::from(id), u32::from(mask)))
            .collect();
        let r = if f.is_empty() {
            self.socket.set_filter_accept_all()
        } else {
            self.socket.set_filters(&f)
        };
        r.map_err(|e| io_error(&self.name, "set filters", &e))
    }

    /// The clock that stamps received frames (epoch: when the bus was opened).
    pub fn clock(&self) -> &MonotonicClock {
        &self.clock
    }

    /// Counts of received frames this transport could not use (extended, remote).
    pub fn counters(&self) -> &RxCounters {
        &self.counters
    }

    /// Whether received frames carry the kernel's receive time (`SO_TIMESTAMPNS` was accepted).
    pub fn kernel_timestamps(&self) -> bool {
        self.kernel_timestamps
    }

    /// Waits until the socket is readable or `timeout` passes; false on timeout.
    fn wait_readable(&mut self, timeout: Duration) -> io::Result<bool> {
        use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
        self.io.poll_calls += 1;
        let fd = self.socket.as_raw_socket().as_fd();
        let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
        let t = PollTimeout::try_from(timeout).unwrap_or(PollTimeout::MAX);
        match poll(&mut fds, t) {
            Ok(n) => Ok(n > 0),
            Err(nix::errno::Errno::EINTR) => Ok(false),
            Err(e) => Err(io::Error::from(e)),
        }
    }

    /// The next frame of the batch, with its monotonic stamp; `None` when the batch is used up.
    fn next_buffered(&mut self) -> Option<(CanFrame, Option<SystemTime>, bool)> {
        let (raw, classic, kernel) = self.rx.get(self.rx_pos)?;
        let (raw, kernel) = (*raw, if self.kernel_timestamps { kernel } else { None });
        self.rx_pos += 1;
        Some((CanFrame::from(raw), kernel, classic))
    }

    /// [`CanBus::recv`], handing every frame read from the socket — whether it becomes a
    /// [`Frame`], events or is dropped as unusable (extended, remote) — to `observe` first, as it
    /// was on the wire, with the kernel's receive time (`None` without `SO_TIMESTAMPNS`). Does
    /// not allocate.
    pub fn recv_observed(
        &mut self,
        timeout: Duration,
        observe: &mut dyn FnMut(&WireFrame, Option<SystemTime>),
    ) -> Result<Option<Received>> {
        if let Some(ev) = self.next_pending_event() {
            return Ok(Some(Received::Event(ev)));
        }
        // Read only when a wait is needed: a non-blocking receive reads no clock.
        let mut start: Option<std::time::Instant> = None;
        loop {
            let Some((raw, kernel, classic)) = self.next_buffered() else {
                // The batch is used up: another call only if the queue may hold more.
                if timeout.is_zero() && (self.rx_drained || self.known_idle()) {
                    self.rx_drained = false;
                    return Ok(None);
                }
                self.rx_drained = false;
                match self.fill() {
                    Ok(_) => continue,
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                        if timeout.is_zero() {
                            return Ok(None);
                        }
                        let start = *start.get_or_insert_with(std::time::Instant::now);
                        let left = timeout.saturating_sub(start.elapsed());
                        if left.is_zero() {
                            return Ok(None);
                        }
                        match self.wait_readable(left) {
                            Ok(_) => continue,
                            Err(e) => return Err(io_error(&self.name, "recv", &e)),
                        }
                    }
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                    Err(e) => return Err(io_error(&self.name, "recv", &e)),
                }
            };
            if !classic {
                // Not a classic frame's length (cannot happen without CAN_RAW_FD_FRAMES).
                crate::counters::bump(&mut self.counters.unsupported_frame);
                continue;
            }
            observe(&wire_frame(&raw), kernel);
            match convert_frame(&raw) {
                Some(Ok(f)) => {
                    let at = match kernel {
                        Some(k) => stamp_from_kernel(self.rx_now, self.rx_wall, k),
                        None => self.rx_now,
                    };
                    return Ok(Some(Received::Frame(f.with_timestamp(at))));
                }
                Some(Err(events)) => {
                    self.pending_events = events;
                    self.pending_pos = 0;
                    if let Some(ev) = self.next_pending_event() {
                        return Ok(Some(Received::Event(ev)));
                    }
                }
                None => {
                    crate::counters::bump(&mut self.counters.unsupported_frame);
                }
            }
        }
    }

    fn tx_full(&mut self) {
        // Also surface it as an event for the bus monitor.
        let mut ev = decode_error_frame(0, &[0; 8]);
        ev.len = 0;
        ev.push(BusEvent::TxQueueFull);
        self.pending_events = ev;
        self.pending_pos = 0;
    }

    fn next_pending_event(&mut self) -> Option<BusEvent> {
        let ev = self
            .pending_events
            .as_slice()
            .get(self.pending_pos)
            .copied();
        if ev.is_some() {
            self.pending_pos += 1;
        }
        ev
    }
}

impl CanBus for SocketCanBus {
    fn name(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &Frame) -> Result<()> {
        let Some(out) = to_socketcan(frame) else {
            return Err(Error::Io {
                bus: self.name.clone(),
                op: "send",
                errno: None,
                message: format!("frame {frame} cannot be represented"),
            });
        };
        self.io.send_calls += 1;
        match self.socket.write_frame(&out) {
            Ok(()) => {
                self.io.frames_sent += 1;
                Ok(())
            }
            Err(e) => {
                let err = map_send_error(&self.name, frame, &e);
                if matches!(err, Error::TxQueueFull { .. }) {
                    self.tx_full();
                }
                Err(err)
            }
        }
    }

    /// One `sendmmsg` per [`TX_BATCH`] frames. A frame the kernel refuses (ENOBUFS = queue
    /// full, ENETDOWN = interface down) ends the batch with its error, exactly as a `send` of
    /// that frame would have; the frames before it are queued, those after it not attempted.
    fn send_batch(&mut self, frames: &[Frame]) -> (usize, Result<()>) {
        let mut raw = [sys::zero_frame(); TX_BATCH];
        let mut done = 0;
        while done < frames.len() {
            let chunk = &frames[done..frames.len().min(done + TX_BATCH)];
            for (r, f) in raw.iter_mut().zip(chunk) {
                r.can_id = u32::from(f.id().raw());
                r.can_dlc = f.dlc() as u8;
                r.data = [0; 8];
                r.data[..f.dlc()].copy_from_slice(f.data());
            }
            self.io.send_calls += 1;
            match sys::send_frames(self.socket.as_raw_fd(), &raw[..chunk.len()]) {
                // Stopped early: the next call starts at the frame that did not go, which
                // then reports its error (or goes).
                Ok(n) if n > 0 => {
                    self.io.frames_sent += n as u64;
                    done += n;
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                // None queued and no error: as a full queue (never retried in a loop).
                Ok(_) => {
                    let err = map_send_error(
                        &self.name,
                        &frames[done],
                        &io::Error::from(io::ErrorKind::WouldBlock),
                    );
                    self.tx_full();
                    return (done, Err(err));
                }
                Err(e) => {
                    let frame = &frames[done];
                    let err = map_send_error(&self.name, frame, &e);
                    if matches!(err, Error::TxQueueFull { .. }) {
                        self.tx_full();
                    }
                    return (done, Err(err));
                }
            }
        }
        (done, Ok(()))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>> {
        self.recv_observed(timeout, &mut |_, _| {})
    }

    fn io_counters(&self) -> Option<IoCounters> {
        Some(self.io)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use socketcan::{CanErrorFrame, EmbeddedFrame};

    #[test]
    fn controller_error_passive_with_counters_decodes_to_error_passive_event() {
        let mut data = [0u8; 8];
        data[1] = CRTL_TX_PASSIVE;
        data[6] = 130;
        data[7] = 5;
        let ev = decode_error_frame(ERR_CRTL | ERR_CNT, &data);
        assert_eq!(
            ev.as_slice(),
            &[BusEvent::ErrorPassive {
                tx_errors: Some(130),
                rx_errors: Some(5)
            }]
        );
    }

    #[test]
    fn bus_off_restart_warning_and_ack_classes_each_become_their_event() {
        let mut data = [0u8; 8];
        data[1] = CRTL_RX_WARNING;
        let ev = decode_error_frame(ERR_BUSOFF | ERR_RESTARTED | ERR_ACK | ERR_CRTL, &data);
        assert_eq!(
            ev.as_slice(),
            &[
                BusEvent::ErrorWarning {
                    tx_errors: None,
                    rx_errors: None
                },
                BusEvent::NoAck,
                BusEvent::BusOff,
                BusEvent::Restarted
            ]
        );
    }

    #[test]
    fn unknown_error_class_bits_are_reported_not_dropped() {
        let ev = decode_error_frame(0x0800, &[0; 8]);
        assert_eq!(ev.as_slice(), &[BusEvent::Other { class_bits: 0x0800 }]);
        let ev = decode_error_frame(0, &[0; 8]);
        assert_eq!(ev.as_slice(), &[BusEvent::Other { class_bits: 0 }]);
    }

    #[test]
    fn socketcan_error_frames_convert_to_the_same_events_as_raw_decoding() {
        let data = [0, CRTL_RX_OVERFLOW, 0, 0, 0, 0, 0, 0];
        let ef = CanErrorFrame::new_error(ERR_CRTL | ERR_BUSOFF, &data).unwrap();
        let Some(Err(ev)) = convert_frame(&CanFrame::Error(ef)) else {
            panic!("error frame not decoded as events");
        };
        assert_eq!(ev.as_slice(), &[BusEvent::RxOverflow, BusEvent::BusOff]);
    }

    #[test]
    fn standard_data_frames_round_trip_and_extended_ones_are_rejected() {
        let f = Frame::new(
            CanId::new(0x581).unwrap(),
            &[0x43, 0x00, 0x10, 0, 1, 2, 3, 4],
        )
        .unwrap();
        let sc = to_socketcan(&f).unwrap();
        assert_eq!(convert_frame(&sc), Some(Ok(f)));
        let ext = CanFrame::new(socketcan::ExtendedId::new(0x1234).unwrap(), &[1]).unwrap();
        assert_eq!(convert_frame(&ext), None);
    }

    #[test]
    fn wire_frames_keep_extended_ids_remote_lengths_and_error_bits() {
        let ext = CanFrame::new(socketcan::ExtendedId::new(0x1ABC_DEF0).unwrap(), &[1, 2]).unwrap();
        let w = wire_frame(&ext);
        assert_eq!(
            (w.kind, w.extended, w.id, w.len, &w.data[..2]),
            (WireKind::Data, true, 0x1ABC_DEF0, 2, &[1u8, 2][..])
        );
        let std = to_socketcan(&Frame::new(CanId::new(0x7FF).unwrap(), &[9]).unwrap()).unwrap();
        let w = wire_frame(&std);
        assert_eq!((w.extended, w.id, w.len), (false, 0x7FF, 1));
        assert_eq!(
            w,
            WireFrame::from_frame(&Frame::new(CanId::new(0x7FF).unwrap(), &[9]).unwrap())
        );
        let rtr = CanFrame::new_remote(socketcan::StandardId::new(0x123).unwrap(), 4).unwrap();
        let w = wire_frame(&rtr);
        assert_eq!((w.kind, w.id, w.len), (WireKind::Remote, 0x123, 4));
        let data = [0, CRTL_RX_OVERFLOW, 0, 0, 0, 0, 7, 9];
        let ef = CanErrorFrame::new_error(ERR_CRTL | ERR_BUSOFF, &data).unwrap();
        let w = wire_frame(&CanFrame::Error(ef));
        assert_eq!((w.kind, w.extended, w.len), (WireKind::Error, false, 8));
        assert_eq!(w.id & 0x1FFF_FFFF, ERR_CRTL | ERR_BUSOFF);
        assert_eq!(w.data, data);
    }

    #[test]
    fn the_kernel_stamp_moves_the_frame_back_by_its_wait_in_the_socket() {
        use crate::time::Instant;
        let wall = SystemTime::UNIX_EPOCH + Duration::from_secs(1_766_000_000);
        let now = Instant::from_micros(5_000_000);
        let k = wall - Duration::from_micros(1_250);
        assert_eq!(
            stamp_from_kernel(now, wall, k),
            Instant::from_micros(4_998_750)
        );
        // A kernel stamp after "now" (clock stepped) does not move the frame forward.
        assert_eq!(
            stamp_from_kernel(now, wall, wall + Duration::from_secs(3)),
            now
        );
        // Saturates at the bus clock's epoch.
        assert_eq!(
            stamp_from_kernel(Instant::from_micros(10), wall, k),
            Instant::ZERO
        );
    }

    #[test]
    fn enobufs_and_eagain_on_send_are_a_full_queue_not_an_io_error() {
        let f = Frame::empty(CanId::new(0x80).unwrap());
        let e = map_send_error(&"can2".into(), &f, &io::Error::from_raw_os_error(105));
        assert_eq!(
            e,
            Error::TxQueueFull {
                bus: "can2".into(),
                frame_id: 0x80
            }
        );
        let e = map_send_error(
            &"can2".into(),
            &f,
            &io::Error::from(io::ErrorKind::WouldBlock),
        );
        assert!(matches!(e, Error::TxQueueFull { .. }));
        let e = map_send_error(&"can2".into(), &f, &io::Error::from_raw_os_error(100));
        assert_eq!(e, Error::BusOff { bus: "can2".into() });
    }

    /// A bus over one end of a non-blocking UNIX datagram pair (this kernel has no CAN): the
    /// batching, readiness and error paths are the socket calls SocketCAN uses; the peer end
    /// plays the other nodes. Datagrams of `CAN_MTU` bytes are classic frames.
    fn unix_bus() -> (SocketCanBus, std::os::unix::net::UnixDatagram) {
        let (a, b) = std::os::unix::net::UnixDatagram::pair().unwrap();
        a.set_nonblocking(true).unwrap();
        b.set_nonblocking(true).unwrap();
        let socket = CanSocket::from(std::os::fd::OwnedFd::from(a));
        let ts = socket.set_recv_timestamp(true).is_ok();
        (SocketCanBus::with_socket("can9".into(), socket, ts), b)
    }

    fn raw(id: u16, data: &[u8]) -> [u8; super::sys::CAN_MTU] {
        let mut b = [0u8; super::sys::CAN_MTU];
        b[..4].copy_from_slice(&u32::from(id).to_ne_bytes());
        b[4] = data.len() as u8;
        b[8..8 + data.len()].copy_from_slice(data);
        b
    }

    fn frame(id: u16, data: &[u8]) -> Frame {
        Frame::new(CanId::new(id).unwrap(), data).unwrap()
    }

    #[test]
    fn a_burst_is_read_with_one_recvmmsg_and_the_empty_queue_costs_no_further_call() {
        let (mut bus, peer) = unix_bus();
        let before = SystemTime::now();
        for i in 0..5u16 {
            peer.send(&raw(0x181 + i, &[i as u8, 2, 3])).unwrap();
        }
        let mut got = Vec::new();
        while let Some(r) = bus.try_recv().unwrap() {
            got.push(r.frame().unwrap());
        }
        let ids: Vec<u16> = got.iter().map(|f| f.id().raw()).collect();
        assert_eq!(ids, [0x181, 0x182, 0x183, 0x184, 0x185]);
        assert_eq!(got[3].data(), &[3, 2, 3]);
        // Five frames and the "nothing more" answer: one call (the batch was short).
        assert_eq!(bus.io_counters().recv_calls, 1);
        assert_eq!(bus.io_counters().frames_received, 5);
        // Stamped from the kernel's receive time, not later than now.
        assert!(bus.kernel_timestamps());
        let at = got[0].timestamp().unwrap();
        assert!(at <= bus.clock().now());
        assert!(SystemTime::now() >= before);
        // The next receive asks the socket again (new frames may have come): EAGAIN, one call.
        assert_eq!(bus.try_recv().unwrap(), None);
        assert_eq!(bus.io_counters().recv_calls, 2);
    }

    #[test]
    fn more_frames_than_a_batch_take_one_call_per_batch_in_order() {
        let (mut bus, peer) = unix_bus();
        // A UNIX datagram socket queues few datagrams (net.unix.max_dgram_qlen): send and
        // receive in rounds, each round larger than a batch.
        let n = RX_BATCH + 8;
        let mut sent = 0usize;
        let mut got = Vec::new();
        while got.len() < n {
            while sent < n && peer.send(&raw(0x200 + sent as u16, &[1])).is_ok() {
                sent += 1;
            }
            while let Some(r) = bus.try_recv().unwrap() {
                got.push(r.frame().unwrap().id().raw() - 0x200);
            }
        }
        assert_eq!(got, (0..n as u16).collect::<Vec<_>>());
        assert_eq!(bus.io_counters().frames_received, n as u64);
    }

    #[test]
    fn a_batch_goes_out_with_one_sendmmsg_and_arrives_whole_and_in_order() {
        let (mut bus, peer) = unix_bus();
        let frames = [
            frame(0x201, &[1, 2, 3, 4, 5, 6]),
            frame(0x202, &[7]),
            frame(0x080, &[]),
        ];
        let (n, r) = bus.send_batch(&frames);
        assert_eq!((n, r), (3, Ok(())));
        assert_eq!(bus.io_counters().send_calls, 1);
        assert_eq!(bus.io_counters().frames_sent, 3);
        let mut buf = [0u8; 64];
        for f in &frames {
            let len = peer.recv(&mut buf).unwrap();
            assert_eq!(&buf[..len], &raw(f.id().raw(), f.data())[..]);
        }
        assert!(peer.recv(&mut buf).is_err(), "nothing more was sent");
    }

    #[test]
    fn a_full_transmit_queue_ends_the_batch_with_tx_queue_full_naming_the_refused_frame() {
        let (mut bus, peer) = unix_bus();
        // The peer never reads: its queue fills, as a CAN netdev's transmit queue does, and the
        // kernel refuses the rest (EAGAIN here, ENOBUFS on CAN: both are a full queue).
        let frames: Vec<Frame> = (0..20_000u32)
            .map(|i| frame(0x100 + (i % 0x600) as u16, &[0; 8]))
            .collect();
        let (n, r) = bus.send_batch(&frames);
        assert!(n > 0 && n < frames.len(), "queued {n} of {}", frames.len());
        assert_eq!(
            r,
            Err(Error::TxQueueFull {
                bus: "can9".into(),
                frame_id: 0x100 + (n % 0x600) as u16
            })
        );
        // Not retried in a loop: at most one call per batch and the refused one.
        assert!(bus.io_counters().send_calls <= (n / TX_BATCH + 2) as u64);
        // The bus monitor sees it as a bus event.
        assert_eq!(
            bus.try_recv().unwrap(),
            Some(Received::Event(BusEvent::TxQueueFull))
        );
        drop(peer);
    }

    #[test]
    fn a_bus_in_a_socket_set_reads_only_when_the_set_saw_it_readable() {
        let (mut a, peer_a) = unix_bus();
        let (mut b, peer_b) = unix_bus();
        let mut set = SocketSet::new();
        assert_eq!(set.join(&mut a), Some(0));
        assert_eq!(set.join(&mut b), Some(1));
        // Joined buses start marked: the first receive of each asks its socket.
        assert_eq!(a.try_recv().unwrap(), None);
        assert_eq!(b.try_recv().unwrap(), None);
        assert_eq!((a.io.recv_calls, b.io.recv_calls), (1, 1));
        // Not readable since: no call at all.
        assert_eq!(a.try_recv().unwrap(), None);
        assert_eq!((a.io.recv_calls, b.io.recv_calls), (1, 1));
        // A frame on b: one ppoll wakes at once and marks only b.
        peer_b.send(&raw(0x181, &[9])).unwrap();
        let t = std::time::Instant::now();
        assert!(set.wait(Duration::from_secs(5), u64::MAX).unwrap());
        assert!(t.elapsed() < Duration::from_secs(1));
        assert_eq!(a.try_recv().unwrap(), None);
        assert_eq!(
            b.try_recv()
                .unwrap()
                .and_then(Received::frame)
                .map(|f| f.id().raw()),
            Some(0x181)
        );
        assert_eq!(b.try_recv().unwrap(), None);
        assert_eq!((a.io.recv_calls, b.io.recv_calls), (1, 2));
        // Nothing readable: the wait times out; a bus left out of `only` is not waited on.
        peer_a.send(&raw(0x182, &[1])).unwrap();
        assert!(!set.wait(Duration::from_millis(20), 0b10).unwrap());
        assert_eq!(a.try_recv().unwrap(), None, "a was left out of the wait");
        assert!(set.wait(Duration::ZERO, u64::MAX).unwrap());
        assert_eq!(
            a.try_recv()
                .unwrap()
                .and_then(Received::frame)
                .map(|f| f.id().raw()),
            Some(0x182)
        );
        // The batch was short: "nothing more" without a call.
        assert_eq!(a.try_recv().unwrap(), None);
        assert_eq!(a.io.recv_calls, 2);
        assert_eq!(set.polls(), 3);
        // mark_all: every bus asks its socket once more.
        set.mark_all();
        assert_eq!(a.try_recv().unwrap(), None);
        assert_eq!(b.try_recv().unwrap(), None);
        assert_eq!((a.io.recv_calls, b.io.recv_calls), (3, 3));
    }

    #[test]
    fn receiving_sending_and_waiting_allocate_nothing_after_open() {
        let (mut bus, peer) = unix_bus();
        let mut set = SocketSet::new();
        set.join(&mut bus);
        let frames = [frame(0x201, &[1, 2, 3, 4, 5, 6]), frame(0x080, &[])];
        let mut buf = [0u8; 64];
        let mut cycle = |bus: &mut SocketCanBus, set: &mut SocketSet| {
            for i in 0..3u16 {
                peer.send(&raw(0x181 + i, &[1, 2])).unwrap();
            }
            assert!(set.wait(Duration::from_secs(1), u64::MAX).unwrap());
            let mut n = 0;
            while let Some(r) = bus.try_recv().unwrap() {
                assert!(r.frame().is_some());
                n += 1;
            }
            assert_eq!(n, 3);
            assert_eq!(bus.send_batch(&frames), (2, Ok(())));
            assert!(bus.send(&frames[0]).is_ok());
            while peer.recv(&mut buf).is_ok() {}
        };
        cycle(&mut bus, &mut set);
        let before = super::super::sys::tests::allocations();
        for _ in 0..50 {
            cycle(&mut bus, &mut set);
        }
        let after = super::super::sys::tests::allocations();
        assert_eq!(after - before, 0);
        // The counter counts: one allocation shows.
        let v = std::hint::black_box(vec![1u8; 3]);
        assert_eq!(super::super::sys::tests::allocations() - after, 1);
        drop(v);
    }

    #[test]
    fn a_datagram_that_is_not_a_classic_frame_is_counted_not_handed_out() {
        let (mut bus, peer) = unix_bus();
        peer.send(&[1, 2, 3]).unwrap();
        peer.send(&raw(0x181, &[4])).unwrap();
        let r = bus.try_recv().unwrap().and_then(Received::frame);
        assert_eq!(r.map(|f| f.id().raw()), Some(0x181));
        assert_eq!(bus.counters().unsupported_frame, 1);
    }

    #[test]
    fn opening_a_missing_interface_is_a_typed_error_naming_the_bus() {
        let e = SocketCanBus::open(&SocketCanConfig::new("nosuchcan9")).unwrap_err();
        match e {
            Error::Io { bus, op, .. } => {
                assert_eq!(&*bus, "nosuchcan9");
                assert_eq!(op, "open");
            }
            other => panic!("unexpected error {other:?}"),
        }
    }
}
