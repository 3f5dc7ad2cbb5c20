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
//! The kernel of the development machine has no CAN support, so only the pure parts (error
//! frame decoding, frame conversion, errno mapping) are unit-tested here; the HIL suite runs the
//! socket on vcan in a VM.

use super::{BusEvent, CanBus, Received, WireFrame, WireKind};
use crate::BusName;
use crate::counters::RxCounters;
use crate::frame::{CanId, Frame};
use crate::time::{Clock, MonotonicClock};
use crate::{Error, Result};
use socketcan::{CanFrame, CanSocket, EmbeddedFrame, Frame as _, Socket, SocketOptions};
use std::io;
use std::os::fd::AsFd;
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
        Ok(Self {
            name,
            socket,
            clock: MonotonicClock::new(),
            pending_events: decode_error_frame(0, &[0; 8]),
            pending_pos: usize::MAX,
            counters: RxCounters::default(),
            kernel_timestamps,
        })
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

    /// One frame from the socket without waiting, with the kernel's receive time if there is one.
    fn read_one(&self) -> io::Result<(CanFrame, Option<SystemTime>)> {
        if self.kernel_timestamps {
            let (f, ts) = self.socket.read_frame_with_timestamps()?;
            Ok((f, ts.socket))
        } else {
            Ok((self.socket.read_frame()?, None))
        }
    }

    /// Waits until the socket is readable or `timeout` passes; false on timeout.
    fn wait_readable(&self, timeout: Duration) -> io::Result<bool> {
        use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
        let fd = self.socket.as_raw_socket().as_fd();
        let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
        let t = PollTimeout::try_from(timeout).unwrap_or(PollTimeout::MAX);
        match poll(&mut fds, t) {
            Ok(n) => Ok(n > 0),
            Err(nix::errno::Errno::EINTR) => Ok(false),
            Err(e) => Err(io::Error::from(e)),
        }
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
        let start = std::time::Instant::now();
        loop {
            let r = match self.read_one() {
                Err(e) if e.kind() == io::ErrorKind::WouldBlock && !timeout.is_zero() => {
                    let left = timeout.saturating_sub(start.elapsed());
                    if left.is_zero() {
                        return Ok(None);
                    }
                    match self.wait_readable(left) {
                        Ok(_) => continue,
                        Err(e) => return Err(io_error(&self.name, "recv", &e)),
                    }
                }
                r => r,
            };
            let (raw, kernel) = match r {
                Ok(f) => f,
                Err(e)
                    if e.kind() == io::ErrorKind::WouldBlock
                        || e.kind() == io::ErrorKind::TimedOut =>
                {
                    return Ok(None);
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(io_error(&self.name, "recv", &e)),
            };
            observe(&wire_frame(&raw), kernel);
            match convert_frame(&raw) {
                Some(Ok(f)) => {
                    let now = self.clock.now();
                    let at = match kernel {
                        Some(k) => stamp_from_kernel(now, SystemTime::now(), k),
                        None => now,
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
        match self.socket.write_frame(&out) {
            Ok(()) => Ok(()),
            Err(e) => {
                let err = map_send_error(&self.name, frame, &e);
                if matches!(err, Error::TxQueueFull { .. }) {
                    // Also surface it as an event for the bus monitor.
                    let mut ev = decode_error_frame(0, &[0; 8]);
                    ev.len = 0;
                    ev.push(BusEvent::TxQueueFull);
                    self.pending_events = ev;
                    self.pending_pos = 0;
                }
                Err(err)
            }
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>> {
        self.recv_observed(timeout, &mut |_, _| {})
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
