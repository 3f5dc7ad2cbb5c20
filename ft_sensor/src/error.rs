//! The crate's error type.

use crate::ids::{Channel, SensorId};
use crate::profile::{ObjectAddr, PayloadError};
use thiserror::Error;

/// Errors of the `ft_sensor` crate. Every variant names the thing that is wrong.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Error {
    /// A counts-per-unit scale (0x2000 / 0x2001) is not a positive finite number.
    #[error("scale {key} = {value} must be positive and finite")]
    ScaleNotPositive {
        /// `"counts_per_newton"` or `"counts_per_newton_metre"`.
        key: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A calibration matrix entry (0x2002) is NaN or infinite.
    #[error("calibration matrix entry C[{row}][{col}] = {value} is not finite")]
    CalibrationEntryNotFinite {
        /// Row (calibrated channel), bus order.
        row: usize,
        /// Column (raw channel), bus order.
        col: usize,
        /// The rejected value.
        value: f64,
    },
    /// The calibration matrix has no (finite) inverse: some wrench direction would be unobservable.
    #[error("calibration matrix is singular")]
    CalibrationSingular,
    /// A configuration value is out of its valid range.
    #[error("config {key} = {value}: {reason}")]
    InvalidConfig {
        /// Config key, e.g. `"filter_cutoff_hz"`.
        key: &'static str,
        /// The rejected value.
        value: f64,
        /// What the valid range is.
        reason: &'static str,
    },
    /// A tare was requested with zero samples.
    #[error("{sensor}: a tare needs at least one sample, got {samples}")]
    TareSampleCount {
        /// The sensor.
        sensor: SensorId,
        /// The requested count.
        samples: u32,
    },
    /// A tare was requested while one is already running.
    #[error("{sensor}: a tare is already in progress")]
    TareInProgress {
        /// The sensor.
        sensor: SensorId,
    },
    /// An object the set-up needs is missing from the set-up results.
    #[error("{sensor}: object {:#06x}:{:02x}: {reason}", addr.index, addr.sub)]
    Sdo {
        /// The sensor.
        sensor: SensorId,
        /// The object accessed.
        addr: ObjectAddr,
        /// What is wrong.
        reason: String,
    },
    /// The device at the sensor's node id is not this profile's sensor (0x1018:02 differs).
    #[error(
        "{sensor}: node reports product code {product_code:#010x}, not an F/T sensor of this profile"
    )]
    WrongDevice {
        /// The sensor.
        sensor: SensorId,
        /// The product code read from 0x1018:02.
        product_code: u32,
    },
    /// A `can_protocol` operation (SDO transfer, bus) failed during set-up.
    #[error("{sensor}: {source}")]
    Can {
        /// The sensor.
        sensor: SensorId,
        /// The protocol error (names node, object and abort code or timeout).
        source: can_protocol::Error,
    },
    /// An SDO upload returned a different number of bytes than the object's type has.
    #[error("{sensor}: object {:#06x}:{:02x} returned {actual} bytes, expected {expected}", addr.index, addr.sub)]
    SdoSize {
        /// The sensor.
        sensor: SensorId,
        /// The object read.
        addr: ObjectAddr,
        /// Bytes of the object's data type.
        expected: usize,
        /// Bytes received.
        actual: usize,
    },
    /// The device's mapping read back after set-up differs from the profile.
    #[error("{sensor}: mapping object {:#06x}:{:02x} reads {actual:#010x}, profile wants {expected:#010x}", addr.index, addr.sub)]
    MappingMismatch {
        /// The sensor.
        sensor: SensorId,
        /// Mapping object.
        addr: ObjectAddr,
        /// Profile value.
        expected: u32,
        /// Device value.
        actual: u32,
    },
    /// A payload does not match the profile (see [`PayloadError`]).
    #[error("{sensor}: {source}")]
    Payload {
        /// The sensor.
        sensor: SensorId,
        /// What is wrong with the payload.
        source: PayloadError,
    },
    /// A wrench given to the device-side encoder has a non-finite channel.
    #[error("wrench channel {channel} is not finite")]
    NonFiniteWrench {
        /// The channel.
        channel: Channel,
    },
}

/// The crate's result type.
pub type Result<T> = core::result::Result<T, Error>;
