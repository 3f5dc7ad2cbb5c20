//! CANopen (CiA 301) master and device side, the CiA 402 drive profile, and the CAN transports
//! (SocketCAN and an in-memory bus) that clampd talks to its 14 joint drives and two F/T sensors
//! over.
//!
//! Layers, bottom up:
//! - [`frame`]: the `Copy` classic-CAN [`Frame`] with a validated 11-bit [`CanId`].
//! - [`bus`]: the [`CanBus`] trait, [`MemoryBus`] (in-memory hub) and [`SocketCanBus`].
//! - [`node`], [`nmt`], [`sync`], [`emcy`]: CiA 301 ids, NMT and heartbeat, SYNC, EMCY.
//! - [`sdo`]: abort codes, the non-blocking [`SdoClient`], the [`SdoServer`], sequences and a
//!   blocking wrapper for start-up code.
//! - [`od`], [`pdo`], [`device`]: object dictionary, PDO mapping and codec, the device side.
//! - [`cia402`]: drive states, the master's enable state machine, the device-side drive, units.
//! - [`master`]: a per-bus master that brings nodes up and runs the cyclic exchange.
//! - [`eds`]: CiA 306 device descriptions (EDS/DCF) and the checks of a drive against one.
//! - [`busload`]: worst-case bus-load calculation for a topology.
//!
//! Time is injected everywhere ([`Instant`], [`Clock`]), so tests run in simulated time.
#![warn(missing_docs)]

pub mod bus;
pub mod busload;
pub mod cia402;
pub mod counters;
pub mod device;
pub mod eds;
pub mod emcy;
mod error;
pub mod frame;
pub mod master;
pub mod nmt;
pub mod node;
pub mod od;
pub mod pdo;
pub mod sdo;
pub mod sync;
pub mod time;

pub use bus::{BusEvent, CanBus, MemoryBus, MemoryPort, Received, SocketCanBus};
pub use error::{BusName, Error, Result};
pub use frame::{CanId, Frame};
pub use node::NodeId;
pub use sdo::{AbortCode, SdoClient, SdoServer};
pub use time::{Clock, Instant, ManualClock, MonotonicClock};
