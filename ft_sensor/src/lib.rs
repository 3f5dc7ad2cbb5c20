//! Driver for the 6-axis wrist force/torque sensors on CAN (CiA 301 device profile, master and
//! device side): conversion to SI, bias (tare), tool gravity compensation, transformation to the
//! pad's contact frame, low-pass filtering, and stale/saturated/NaN/missing-frame detection as
//! typed [`Condition`]s.
//!
//! Output: W_i, the wrench the pad applies to the object, in the pad frame, about the pad origin,
//! `[m; f]` (CONVENTIONS.md; the W_i of W_c = [W_1; W_2] in the paper's eq. (2), (9), (12)).
//!
//! - [`protocol`]: the sensor-profile boundary ([`SensorProtocol`], [`Protocol`]): what differs
//!   between sensors (bring-up, polling, frame decoding, counter, bias command, calibration
//!   source, liveness, sample rate, bus load); the rest of the crate and the daemon use only it.
//! - [`ati`], [`robotous`]: plain-CAN adapters (master and device side) for ATI-style and
//!   Robotous RFT-style sensors.
//! - [`profile`]: the clampd CANopen profile: object dictionary, PDO layout, status bits, pure
//!   encode/decode of payloads.
//! - [`calibration`]: counts ↔ SI with counts-per-unit and the 6×6 calibration matrix.
//! - [`compensation`]: tool gravity wrench and the sensor → pad wrench map.
//! - [`filter`]: first-order low-pass, exact discretization.
//! - [`driver`]: the master-side per-cycle driver [`FtDriver`].
//! - [`device`]: the device-side model and object dictionary table for the emulator.
//! - [`canopen`]: the sensor as a complete `can_protocol` CANopen device (for the emulator).
//! - [`setup`]: the master's SDO start-up sequence (check identity, map the TPDOs, read scales and
//!   calibration).

#![deny(missing_docs)]

pub mod ati;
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
pub mod protocol;
pub mod robotous;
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
pub use protocol::{
    BringUp, CalibrationSource, CanopenProtocol, IdText, Identity, IdentityField, IdentityQuery,
    Liveness, Protocol, ProtocolKind, ProtocolSample, SensorProtocol,
};
