//! An in-memory CAN bus with real bus semantics.
//!
//! A [`MemoryBus`] is a hub; each [`MemoryPort`] attached to it sees every frame sent by the
//! other ports, never its own, in global send order (one lock orders all sends, like bus
//! arbitration serialises frames on the wire). Delivery is immediate and deterministic: no thread
//! is required, a single-threaded test can drive a master and devices in turn. Ports are `Send`,
//! so a test may also run devices and the master on different threads; `recv` with a timeout then
//! waits on a condition variable.
//!
//! Each port has a bounded receive queue (preallocated: sending does not allocate); when it is
//! full the frame is dropped for that port and it receives a [`BusEvent::RxOverflow`], as a
//! SocketCAN socket drops frames when its receive buffer is full.
//!
//! **Fault injection.** Each port has a simulated controller error state ([`ControllerState`]),
//! set through a [`FaultInjector`] (from [`MemoryPort::fault_injector`], usable from any thread).
//! A state change is delivered to that port as the event a SocketCAN error frame would carry
//! (`ErrorPassive`, `ErrorActive`, `BusOff`, `Restarted`). While a port is bus-off it takes no part
//! in the bus: its sends fail with [`Error::BusOff`] and frames of the other ports are not
//! delivered to it; error-passive changes nothing else (frames still flow).

use super::{BusEvent, CanBus, Received};
use crate::BusName;
use crate::frame::Frame;
use crate::time::Clock;
use crate::{Error, Result};
use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;

/// Default receive-queue capacity of a port, in frames.
pub const DEFAULT_PORT_CAPACITY: usize = 4096;

/// Capacity of a port's queue of pending bus events (state changes not yet received).
const EVENT_CAPACITY: usize = 8;

/// The error state of a port's simulated CAN controller (ISO 11898-1 fault confinement).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ControllerState {
    /// Normal operation.
    #[default]
    ErrorActive,
    /// An error counter passed 127: the controller still sends and receives.
    ErrorPassive,
    /// The transmit error counter passed 255: the controller is off the bus until it restarts.
    BusOff,
}

#[derive(Debug)]
struct PortQueue {
    attached: bool,
    frames: VecDeque<Frame>,
    capacity: usize,
    overflowed: bool,
    state: ControllerState,
    /// Its transmit queue is full: every send fails with `TxQueueFull` (ENOBUFS on SocketCAN).
    tx_full: bool,
    events: VecDeque<BusEvent>,
}

impl PortQueue {
    /// Moves the controller to `to`, queueing the events a SocketCAN error frame would carry.
    fn set_state(&mut self, to: ControllerState) {
        let from = self.state;
        if from == to {
            return;
        }
        let passive = BusEvent::ErrorPassive {
            tx_errors: Some(128),
            rx_errors: None,
        };
        let events: &[BusEvent] = match (from, to) {
            (_, ControllerState::BusOff) => &[BusEvent::BusOff],
            (ControllerState::BusOff, ControllerState::ErrorActive) => &[BusEvent::Restarted],
            (ControllerState::BusOff, ControllerState::ErrorPassive) => {
                &[BusEvent::Restarted, passive]
            }
            (_, ControllerState::ErrorPassive) => &[passive],
            (_, ControllerState::ErrorActive) => &[BusEvent::ErrorActive],
        };
        for e in events {
            // A full event queue keeps the oldest events; the state itself is always current.
            if self.events.len() < EVENT_CAPACITY {
                self.events.push_back(*e);
            }
        }
        if to == ControllerState::BusOff {
            // Off the bus: what was queued for it is lost with the controller's reset.
            self.frames.clear();
            self.overflowed = false;
        }
        self.state = to;
    }
}

#[derive(Debug, Default)]
struct HubState {
    ports: Vec<PortQueue>,
    /// Frames sent on this bus since creation.
    sent: u64,
    /// Receivers blocked in `recv` with a timeout: a send wakes them only if there are any (a
    /// futex wake per frame would otherwise be a system call on every send).
    waiting: usize,
}

struct Hub {
    name: BusName,
    state: Mutex<HubState>,
    arrived: Condvar,
    clock: Option<Arc<dyn Clock>>,
}

impl std::fmt::Debug for Hub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hub").field("name", &self.name).finish()
    }
}

impl Hub {
    fn lock(&self) -> MutexGuard<'_, HubState> {
        // A panic while holding the lock leaves plain queues behind: still consistent.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// An in-memory bus (the hub). Cheap to clone; clones are the same bus.
#[derive(Debug, Clone)]
pub struct MemoryBus {
    hub: Arc<Hub>,
}

impl MemoryBus {
    /// A new, empty bus called `name` (e.g. `can0`). Frames carry no timestamp.
    pub fn new(name: &str) -> Self {
        Self::build(name, None)
    }

    /// A new bus whose ports stamp received frames with `clock`'s time of sending.
    pub fn with_clock(name: &str, clock: Arc<dyn Clock>) -> Self {
        Self::build(name, Some(clock))
    }

    fn build(name: &str, clock: Option<Arc<dyn Clock>>) -> Self {
        Self {
            hub: Arc::new(Hub {
                name: name.into(),
                state: Mutex::new(HubState::default()),
                arrived: Condvar::new(),
                clock,
            }),
        }
    }

    /// The bus name.
    pub fn name(&self) -> &str {
        &self.hub.name
    }

    /// Attaches a new port with the default receive capacity.
    pub fn attach(&self) -> MemoryPort {
        self.attach_with_capacity(DEFAULT_PORT_CAPACITY)
    }

    /// Attaches a new port whose receive queue holds `capacity` frames (at least 1).
    pub fn attach_with_capacity(&self, capacity: usize) -> MemoryPort {
        let capacity = capacity.max(1);
        let mut st = self.hub.lock();
        let index = st.ports.len();
        st.ports.push(PortQueue {
            attached: true,
            frames: VecDeque::with_capacity(capacity),
            capacity,
            overflowed: false,
            state: ControllerState::ErrorActive,
            tx_full: false,
            events: VecDeque::with_capacity(EVENT_CAPACITY),
        });
        MemoryPort {
            hub: Arc::clone(&self.hub),
            index,
        }
    }

    /// Number of frames sent on this bus so far (by any port).
    pub fn frames_sent(&self) -> u64 {
        self.hub.lock().sent
    }
}

/// One endpoint on a [`MemoryBus`].
#[derive(Debug)]
pub struct MemoryPort {
    hub: Arc<Hub>,
    index: usize,
}

impl MemoryPort {
    /// Number of frames waiting in this port's receive queue.
    pub fn pending(&self) -> usize {
        let st = self.hub.lock();
        st.ports.get(self.index).map_or(0, |p| p.frames.len())
    }

    /// This port's index on its bus (the order of attachment, from 0).
    pub fn index(&self) -> usize {
        self.index
    }

    /// The error state of this port's controller.
    pub fn controller_state(&self) -> ControllerState {
        let st = self.hub.lock();
        st.ports
            .get(self.index)
            .map_or_else(ControllerState::default, |p| p.state)
    }

    /// A handle that injects controller faults on this port's bus (see the module docs).
    pub fn fault_injector(&self) -> FaultInjector {
        FaultInjector {
            hub: Arc::clone(&self.hub),
            origin: self.index,
        }
    }
}

/// Injects controller error states on the ports of one [`MemoryBus`] (cloneable, `Send`). Made by
/// [`MemoryPort::fault_injector`]; the port it was made from is its *origin*.
#[derive(Debug, Clone)]
pub struct FaultInjector {
    hub: Arc<Hub>,
    origin: usize,
}

impl FaultInjector {
    /// Sets the controller state of port `index` (its attachment order); an unknown index is
    /// ignored (returns false).
    pub fn set_port(&self, index: usize, state: ControllerState) -> bool {
        let mut st = self.hub.lock();
        let found = match st.ports.get_mut(index) {
            Some(p) => {
                p.set_state(state);
                true
            }
            None => false,
        };
        drop(st);
        self.hub.arrived.notify_all();
        found
    }

    /// Fills (`true`) or drains the transmit queue of every attached port except the origin:
    /// their sends fail with [`Error::TxQueueFull`] meanwhile, as SocketCAN's do with ENOBUFS
    /// when the interface's queue is full. Returns the number of ports changed.
    pub fn set_peers_tx_full(&self, full: bool) -> usize {
        let mut st = self.hub.lock();
        let mut n = 0;
        for (i, p) in st.ports.iter_mut().enumerate() {
            if i != self.origin && p.attached {
                p.tx_full = full;
                n += 1;
            }
        }
        n
    }

    /// Sets the controller state of every attached port except the origin: e.g. the emulated
    /// devices' port puts the master's controller bus-off. Returns the number of ports changed.
    pub fn set_peers(&self, state: ControllerState) -> usize {
        let mut st = self.hub.lock();
        let mut n = 0;
        for (i, p) in st.ports.iter_mut().enumerate() {
            if i != self.origin && p.attached {
                p.set_state(state);
                n += 1;
            }
        }
        drop(st);
        self.hub.arrived.notify_all();
        n
    }

    /// The bus name.
    pub fn bus_name(&self) -> &str {
        &self.hub.name
    }
}

impl Drop for MemoryPort {
    fn drop(&mut self) {
        let mut st = self.hub.lock();
        if let Some(p) = st.ports.get_mut(self.index) {
            p.attached = false;
            p.frames.clear();
        }
    }
}

impl CanBus for MemoryPort {
    fn name(&self) -> &str {
        &self.hub.name
    }

    fn send(&mut self, frame: &Frame) -> Result<()> {
        let stamped = match &self.hub.clock {
            Some(c) => frame.with_timestamp(c.now()),
            None => *frame,
        };
        let mut st = self.hub.lock();
        if st
            .ports
            .get(self.index)
            .is_some_and(|p| p.state == ControllerState::BusOff)
        {
            return Err(Error::BusOff {
                bus: self.hub.name.clone(),
            });
        }
        if st.ports.get(self.index).is_some_and(|p| p.tx_full) {
            return Err(Error::TxQueueFull {
                bus: self.hub.name.clone(),
                frame_id: frame.id().raw(),
            });
        }
        st.sent += 1;
        for (i, p) in st.ports.iter_mut().enumerate() {
            if i == self.index || !p.attached || p.state == ControllerState::BusOff {
                continue;
            }
            if p.frames.len() >= p.capacity {
                p.overflowed = true;
            } else {
                p.frames.push_back(stamped);
            }
        }
        let wake = st.waiting > 0;
        drop(st);
        if wake {
            self.hub.arrived.notify_all();
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>> {
        let mut st = self.hub.lock();
        // Read the clock only if this call may wait (not for `try_recv`).
        let mut deadline = None;
        loop {
            let Some(p) = st.ports.get_mut(self.index) else {
                return Err(Error::Disconnected {
                    bus: self.hub.name.clone(),
                });
            };
            if let Some(e) = p.events.pop_front() {
                return Ok(Some(Received::Event(e)));
            }
            if p.overflowed {
                p.overflowed = false;
                return Ok(Some(Received::Event(BusEvent::RxOverflow)));
            }
            if let Some(f) = p.frames.pop_front() {
                return Ok(Some(Received::Frame(f)));
            }
            if timeout.is_zero() {
                return Ok(None);
            }
            let now = std::time::Instant::now();
            let remaining = match *deadline.get_or_insert_with(|| now.checked_add(timeout)) {
                Some(d) if d > now => d - now,
                Some(_) => return Ok(None),
                None => Duration::from_secs(3600),
            };
            // Registered under the lock, which the wait releases atomically: a send after this
            // sees the waiter and wakes it.
            st.waiting += 1;
            let (mut guard, _) = self
                .hub
                .arrived
                .wait_timeout(st, remaining)
                .unwrap_or_else(|p| p.into_inner());
            guard.waiting -= 1;
            st = guard;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::CanId;

    fn f(id: u16, b: u8) -> Frame {
        Frame::new(CanId::new(id).unwrap(), &[b]).unwrap()
    }

    fn drain(p: &mut MemoryPort) -> Vec<Frame> {
        let mut v = Vec::new();
        while let Some(r) = p.try_recv().unwrap() {
            v.extend(r.frame());
        }
        v
    }

    #[test]
    fn every_port_sees_others_frames_in_global_send_order_but_not_its_own() {
        let bus = MemoryBus::new("can0");
        let mut a = bus.attach();
        let mut b = bus.attach();
        let mut c = bus.attach();
        a.send(&f(0x100, 1)).unwrap();
        b.send(&f(0x200, 2)).unwrap();
        a.send(&f(0x101, 3)).unwrap();
        c.send(&f(0x300, 4)).unwrap();
        assert_eq!(drain(&mut a), vec![f(0x200, 2), f(0x300, 4)]);
        assert_eq!(drain(&mut b), vec![f(0x100, 1), f(0x101, 3), f(0x300, 4)]);
        assert_eq!(drain(&mut c), vec![f(0x100, 1), f(0x200, 2), f(0x101, 3)]);
        assert_eq!(bus.frames_sent(), 4);
    }

    #[test]
    fn separate_buses_do_not_share_frames() {
        let b0 = MemoryBus::new("can0");
        let b1 = MemoryBus::new("can1");
        let mut a0 = b0.attach();
        let mut x0 = b0.attach();
        let mut x1 = b1.attach();
        a0.send(&f(0x80, 0)).unwrap();
        assert_eq!(drain(&mut x0).len(), 1);
        assert!(drain(&mut x1).is_empty());
        assert_eq!(x1.name(), "can1");
    }

    #[test]
    fn full_receive_queue_drops_frames_and_reports_overflow() {
        let bus = MemoryBus::new("can0");
        let mut tx = bus.attach();
        let mut rx = bus.attach_with_capacity(2);
        for i in 0..5 {
            tx.send(&f(0x100, i)).unwrap();
        }
        assert_eq!(
            rx.try_recv().unwrap(),
            Some(Received::Event(BusEvent::RxOverflow))
        );
        assert_eq!(drain(&mut rx), vec![f(0x100, 0), f(0x100, 1)]);
    }

    #[test]
    fn recv_with_timeout_wakes_up_when_another_thread_sends() {
        let bus = MemoryBus::new("can0");
        let mut rx = bus.attach();
        let mut tx = bus.attach();
        let h = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            tx.send(&f(0x123, 9)).unwrap();
        });
        let got = rx.recv(Duration::from_secs(5)).unwrap();
        assert_eq!(got, Some(Received::Frame(f(0x123, 9))));
        h.join().unwrap();
        assert_eq!(rx.recv(Duration::from_millis(5)).unwrap(), None);
    }

    fn drain_all(p: &mut MemoryPort) -> Vec<Received> {
        let mut v = Vec::new();
        while let Some(r) = p.try_recv().unwrap() {
            v.push(r);
        }
        v
    }

    #[test]
    fn a_bus_off_port_gets_the_event_cannot_send_and_hears_nothing_until_restarted() {
        let bus = MemoryBus::new("can4");
        let mut master = bus.attach();
        let mut device = bus.attach();
        device.send(&f(0x181, 1)).unwrap();
        let inj = device.fault_injector();
        assert_eq!(inj.set_peers(ControllerState::BusOff), 1);
        assert_eq!(master.controller_state(), ControllerState::BusOff);
        // the frame queued before the bus-off is lost with the controller's reset
        assert_eq!(
            drain_all(&mut master),
            vec![Received::Event(BusEvent::BusOff)]
        );
        assert_eq!(
            master.send(&f(0x080, 0)),
            Err(Error::BusOff { bus: "can4".into() })
        );
        assert!(drain(&mut device).is_empty(), "nothing reached the bus");
        device.send(&f(0x181, 2)).unwrap();
        assert!(
            drain_all(&mut master).is_empty(),
            "a bus-off port hears nothing"
        );
        assert!(inj.set_port(master.index(), ControllerState::ErrorActive));
        device.send(&f(0x181, 3)).unwrap();
        assert_eq!(
            drain_all(&mut master),
            vec![
                Received::Event(BusEvent::Restarted),
                Received::Frame(f(0x181, 3))
            ]
        );
        master.send(&f(0x080, 0)).unwrap();
        assert_eq!(drain(&mut device), vec![f(0x080, 0)]);
    }

    #[test]
    fn an_error_passive_port_is_told_and_keeps_sending_and_receiving() {
        let bus = MemoryBus::new("can0");
        let mut master = bus.attach();
        let mut device = bus.attach();
        let inj = device.fault_injector();
        inj.set_peers(ControllerState::ErrorPassive);
        device.send(&f(0x181, 1)).unwrap();
        master.send(&f(0x080, 0)).unwrap();
        assert_eq!(
            drain_all(&mut master),
            vec![
                Received::Event(BusEvent::ErrorPassive {
                    tx_errors: Some(128),
                    rx_errors: None
                }),
                Received::Frame(f(0x181, 1))
            ]
        );
        assert_eq!(drain(&mut device), vec![f(0x080, 0)]);
        inj.set_peers(ControllerState::ErrorActive);
        assert_eq!(
            drain_all(&mut master),
            vec![Received::Event(BusEvent::ErrorActive)]
        );
        assert!(!inj.set_port(7, ControllerState::BusOff), "no port 7");
    }

    #[test]
    fn detached_ports_receive_nothing_and_cost_nothing() {
        let bus = MemoryBus::new("can0");
        let mut tx = bus.attach();
        let gone = bus.attach();
        drop(gone);
        tx.send(&f(0x1, 1)).unwrap();
        let mut late = bus.attach();
        assert!(drain(&mut late).is_empty());
    }
}
