//! Driver for the 6-axis wrist force/torque sensors on CAN (CiA 301 device profile, master and
//! device side): conversion to SI, bias (tare), tool gravity compensation, transformation to the
//! pad's contact frame, low-pass filtering, and stale/saturated/NaN/missing-frame detection as
//! typed [`Condition`]s.
//!
//! Output: W_i, the wrench the pad applies to the object, in the pad frame, about the pad origin,
//! `[m; f]` (CONVENTIONS.md; the W_i of W_c = [W_1; W_2] in the paper's eq. (2), (9), (12)).
//!
//! - [`profile`]: object dictionary, PDO layout, status bits, pure encode/decode of payloads.
//! - [`calibration`]: counts ↔ SI with counts-per-unit and the 6×6 calibration matrix.
//! - [`compensation`]: tool gravity wrench and the sensor → pad wrench map.
//! - [`filter`]: first-order low-pass, exact discretization.
//! - [`driver`]: the master-side per-cycle driver [`FtDriver`].
//! - [`device`]: the device-side model and object dictionary table for the emulator.
//! - [`canopen`]: the sensor as a complete `can_protocol` CANopen device (for the emulator).
//! - [`setup`]: the master's SDO start-up sequence (check identity, map the TPDOs, read scales and
//!   calibration).

#![deny(missing_docs)]

pub mod calibration;
pub mod canopen;
pub mod compensation;
pub mod condition;
pub mod device;
pub mod driver;
mod error;
pub mod filter;
pub mod ids;
pub mod profile;
pub mod setup;

pub use calibration::Calibration;
pub use canopen::CanopenSensor;
pub use compensation::{BiasSource, Compensated, Compensator, TareState, ToolLoad};
pub use condition::{Condition, Conditions};
pub use device::SensorDevice;
pub use driver::{DriverConfig, FtDriver, Reading};
pub use error::{Error, Result};
pub use filter::LowPass;
pub use ids::{Channel, NodeId, SensorId, Side, Tpdo};
