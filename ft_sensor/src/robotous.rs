//! Robotous RFT-style F/T sensor on plain CAN (1 Mbit/s, no CANopen): commands to one id, a
//! 16-byte reply split over two 8-byte frames, continuous output at a selectable rate.
//!
//! | direction | CAN id (default) | bytes | content                                              |
//! |-----------|------------------|-------|------------------------------------------------------|
//! | → sensor  | 0x64             | 8     | command byte, parameter, 6 × 0                        |
//! | ← sensor  | 0x01             | 8     | packet bytes 0..8: 0x0B (echo), Fx, Fy, Fz, Tx high   |
//! | ← sensor  | 0x02             | 8     | packet bytes 8..16: Tx low, Ty, Tz, overload, error, 0 |
//!
//! In the 16-byte packet: byte 0 the command echo (0x0B for a force/torque sample), bytes 1..13
//! Fx, Fy, Fz, Tx, Ty, Tz as **big-endian** i16 (Robotous' sample code and the CANopen Robot
//! Controller's `RobotousRFT.cpp` read them high byte first), force = raw / 50 N and torque =
//! raw / 2000 N·m (the divisors are configuration values), byte 13 overload flags (bit k =
//! channel k in Fx..Tz order), byte 14 an error byte (0 = healthy). Commands: 0x0B start
//! continuous output, 0x0C stop, 0x11 bias (parameter 1 set, 0 clear), 0x0F output rate
//! (parameter: rate code, [`rate_code`]). There is **no sample counter**: every complete packet is
//! a new sample, and a hung sensor is seen when it stops sending (stale past the configured age).
//! The overload byte, the error byte and the rate codes are from the RFT manual as far as it
//! could be checked; they are documented as uncertain in `docs/ft_sensor.md`.

use crate::calibration::Calibration;
use crate::condition::{Condition, Conditions};
use crate::error::{Error, Result};
use crate::ids::SensorId;
use crate::profile::{COUNT_RAIL, FaultFlags, RawCounts, StateFlags};
use crate::protocol::{
    BringUp, CalibrationSource, IdText, Identity, IdentityField, IdentityQuery, Liveness,
    ProtocolKind, ProtocolSample, SensorProtocol, frame, i16_at, put_i16,
};
use can_protocol::Frame;
use can_protocol::busload::CyclicFrame;
use nalgebra::Vector6;

/// Command: start continuous force/torque output (also the echo in byte 0 of each sample).
pub const CMD_START: u8 = 0x0B;
/// Command: stop continuous output.
pub const CMD_STOP: u8 = 0x0C;
/// Command: set the output rate (parameter: [`rate_code`]).
pub const CMD_SET_RATE: u8 = 0x0F;
/// Command: bias (parameter 1 set, 0 clear).
pub const CMD_BIAS: u8 = 0x11;
/// Commands: read the model (product) name, the serial number, the firmware version. Each is
/// answered with a 16-byte packet on the reply ids: byte 0 the command echo, bytes 1..16 the text
/// (15 ASCII bytes; Robotous' RFT packet code: `CMD_GET_PRODUCT_NAME` 1, `CMD_GET_SERIAL_NUMBER`
/// 2, `CMD_GET_FIRMWARE_VER` 3, 15-byte fields).
pub const CMD_READ_MODEL: u8 = 0x01;
/// See [`CMD_READ_MODEL`].
pub const CMD_READ_SERIAL: u8 = 0x02;
/// See [`CMD_READ_MODEL`].
pub const CMD_READ_FIRMWARE: u8 = 0x03;
/// The identity command of each field.
const IDENTITY_COMMANDS: [(IdentityField, u8); 3] = [
    (IdentityField::Model, CMD_READ_MODEL),
    (IdentityField::Serial, CMD_READ_SERIAL),
    (IdentityField::Firmware, CMD_READ_FIRMWARE),
];
/// Default command id.
pub const DEFAULT_COMMAND_ID: u16 = 0x64;
/// Default reply ids (first and second half of the packet).
pub const DEFAULT_REPLY_IDS: [u16; 2] = [0x01, 0x02];
/// Default output rate, Hz.
pub const DEFAULT_RATE_HZ: u32 = 200;
/// Default force divisor: raw / 50 = N.
pub const DEFAULT_FORCE_DIVIDER: f64 = 50.0;
/// Default torque divisor: raw / 2000 = N·m.
pub const DEFAULT_TORQUE_DIVIDER: f64 = 2000.0;
/// The output rates the sensor offers (Hz), index = rate code + 1 (code 0 = the 200 Hz default).
pub const RATES_HZ: [u32; 8] = [10, 20, 50, 100, 200, 333, 500, 1000];

/// The parameter of [`CMD_SET_RATE`] for `hz`, `None` if the sensor has no such rate.
pub fn rate_code(hz: u32) -> Option<u8> {
    RATES_HZ.iter().position(|&r| r == hz).map(|i| i as u8 + 1)
}

/// Configuration of a Robotous-style sensor (`[[sensor]]` keys `sample_rate_hz`,
/// `counts_per_force`, `counts_per_torque`, `command_id`, `reply_ids`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotousConfig {
    /// Command id (default 0x64).
    pub command_id: u16,
    /// Reply ids (default 0x01, 0x02).
    pub reply_ids: [u16; 2],
    /// Output rate, Hz, one of [`RATES_HZ`] (default 200).
    pub rate_hz: u32,
    /// Raw counts per newton (default 50).
    pub force_divider: f64,
    /// Raw counts per newton-metre (default 2000).
    pub torque_divider: f64,
    /// The control loop's rate, Hz (to express the sample period in cycles).
    pub cycle_hz: f64,
}

impl RobotousConfig {
    /// The defaults at loop rate `cycle_hz`.
    pub fn new(cycle_hz: f64) -> Self {
        RobotousConfig {
            command_id: DEFAULT_COMMAND_ID,
            reply_ids: DEFAULT_REPLY_IDS,
            rate_hz: DEFAULT_RATE_HZ,
            force_divider: DEFAULT_FORCE_DIVIDER,
            torque_divider: DEFAULT_TORQUE_DIVIDER,
            cycle_hz,
        }
    }

    /// Checks ids, rate and divisors; the error names the key and the value.
    pub fn validate(&self) -> Result<()> {
        for (key, id) in [
            ("command_id", self.command_id),
            ("reply_ids[0]", self.reply_ids[0]),
            ("reply_ids[1]", self.reply_ids[1]),
        ] {
            if id > 0x7FF {
                return Err(Error::InvalidConfig {
                    key,
                    value: f64::from(id),
                    reason: "must be an 11-bit CAN id (<= 0x7FF)",
                });
            }
        }
        if self.reply_ids[0] == self.reply_ids[1] || self.reply_ids.contains(&self.command_id) {
            return Err(Error::InvalidConfig {
                key: "reply_ids",
                value: f64::from(self.reply_ids[1]),
                reason: "the two reply ids and the command id must differ",
            });
        }
        if rate_code(self.rate_hz).is_none() {
            return Err(Error::InvalidConfig {
                key: "sample_rate_hz",
                value: f64::from(self.rate_hz),
                reason: "must be one of 10, 20, 50, 100, 200, 333, 500, 1000",
            });
        }
        if !(self.cycle_hz.is_finite() && self.cycle_hz > 0.0) {
            return Err(Error::InvalidConfig {
                key: "cycle_rate_hz",
                value: self.cycle_hz,
                reason: "must be finite and > 0",
            });
        }
        Calibration::ideal(self.force_divider, self.torque_divider).map(|_| ())
    }

    /// Control cycles per sample: the loop rate over the output rate, at least 1.
    pub fn period_cycles(&self) -> u32 {
        (self.cycle_hz / f64::from(self.rate_hz)).round().max(1.0) as u32
    }

    /// The conversion: the divisors, identity matrix.
    pub fn calibration(&self) -> Result<Calibration> {
        Calibration::ideal(self.force_divider, self.torque_divider)
    }

    fn command(&self, cmd: u8, param: u8) -> Option<Frame> {
        frame(self.command_id, &[cmd, param, 0, 0, 0, 0, 0, 0])
    }
}

/// The master side of a Robotous-style sensor.
#[derive(Debug, Clone)]
pub struct RobotousProtocol {
    config: RobotousConfig,
    tx: [u16; 1],
    /// First half of the packet and the cycles it has waited for the second.
    first: Option<([u8; 8], u8)>,
    complete: Option<ProtocolSample>,
    orphan_second: bool,
    malformed: [Option<usize>; 2],
    malformed_count: u64,
    /// Answers to the identity query (fixed-size: a reply is stored without allocating).
    identity: Identity,
}

impl RobotousProtocol {
    /// The master side for `config` (validated).
    pub fn new(config: RobotousConfig) -> Result<Self> {
        config.validate()?;
        Ok(RobotousProtocol {
            config,
            tx: [config.command_id],
            first: None,
            complete: None,
            orphan_second: false,
            malformed: [None; 2],
            malformed_count: 0,
            identity: Identity::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &RobotousConfig {
        &self.config
    }

    /// The configured conversion.
    pub fn calibration(&self) -> Result<Calibration> {
        self.config.calibration()
    }

    /// The command frame that stops continuous output (for a clean shutdown).
    pub fn stop_command(&self) -> Option<Frame> {
        self.config.command(CMD_STOP, 0)
    }
}

/// Decodes a 16-byte packet; `None` if byte 0 is not the sample echo (a reply to another command).
fn decode_packet(p: &[u8; 16]) -> Option<ProtocolSample> {
    if p[0] != CMD_START {
        return None;
    }
    let mut c = [0i16; 6];
    for (k, v) in c.iter_mut().enumerate() {
        *v = i16_at(p, 1 + 2 * k, true);
    }
    let error = p[14];
    Some(ProtocolSample {
        counts: RawCounts(c),
        counter: None,
        state: StateFlags(p[13] & StateFlags::SATURATION_MASK),
        faults: FaultFlags::default(),
        vendor_status: (error != 0).then_some(u16::from(error)),
    })
}

impl SensorProtocol for RobotousProtocol {
    fn kind(&self) -> ProtocolKind {
        ProtocolKind::Robotous
    }

    fn bring_up(&self) -> BringUp {
        // Stop a stream a previous run left going, set the rate, start.
        let code = rate_code(self.config.rate_hz).unwrap_or(0);
        BringUp::Plain(
            [
                self.config.command(CMD_STOP, 0),
                self.config.command(CMD_SET_RATE, code),
                self.config.command(CMD_START, 0),
            ]
            .into_iter()
            .flatten()
            .collect(),
        )
    }

    fn cyclic_request(&self) -> Option<Frame> {
        None
    }

    fn identity_query(&self) -> IdentityQuery {
        // Stop a stream first: its packets would interleave with the answers.
        IdentityQuery::Frames(
            std::iter::once(self.config.command(CMD_STOP, 0))
                .chain(
                    IDENTITY_COMMANDS
                        .iter()
                        .map(|&(_, c)| self.config.command(c, 0)),
                )
                .flatten()
                .collect(),
        )
    }

    fn identity(&self) -> Identity {
        self.identity
    }

    fn accept(&mut self, id: u16, payload: &[u8]) -> bool {
        let slot = if id == self.config.reply_ids[0] {
            0
        } else if id == self.config.reply_ids[1] {
            1
        } else {
            return false;
        };
        let Ok(p) = <&[u8; 8]>::try_from(payload) else {
            self.malformed[slot] = Some(payload.len());
            self.malformed_count = self.malformed_count.saturating_add(1);
            return true;
        };
        if slot == 0 {
            self.first = Some((*p, 0));
        } else if let Some((a, _)) = self.first.take() {
            let mut packet = [0u8; 16];
            packet[..8].copy_from_slice(&a);
            packet[8..].copy_from_slice(p);
            if let Some(s) = decode_packet(&packet) {
                self.complete = Some(s);
            } else {
                let text = IdText::from_bytes(&packet[1..]);
                match packet[0] {
                    CMD_READ_MODEL => self.identity.model = Some(text),
                    CMD_READ_SERIAL => self.identity.serial = Some(text),
                    CMD_READ_FIRMWARE => self.identity.firmware = Some(text),
                    _ => {}
                }
            }
        } else {
            self.orphan_second = true;
        }
        true
    }

    fn has_complete_sample(&self) -> bool {
        self.complete.is_some()
    }

    fn end_cycle(&mut self, sensor: SensorId, out: &mut Conditions) -> Option<ProtocolSample> {
        let ids = self.config.reply_ids;
        for (slot, id) in self.malformed.iter_mut().zip(ids) {
            if let Some(len) = slot.take() {
                out.push(Condition::MalformedFrame { sensor, id, len });
            }
        }
        if core::mem::take(&mut self.orphan_second) {
            out.push(Condition::MissingFrame { sensor, id: ids[0] });
        }
        // The first half may arrive at the very end of a cycle: it waits one cycle for the
        // second, then is dropped as incomplete.
        if let Some((a, waited)) = self.first {
            if waited >= 1 {
                self.first = None;
                out.push(Condition::MissingFrame { sensor, id: ids[1] });
            } else {
                self.first = Some((a, waited + 1));
            }
        }
        // Streaming at its own rate: a cycle without a sample is normal, not a missing frame.
        self.complete.take()
    }

    fn malformed_frames(&self) -> u64 {
        self.malformed_count
    }

    fn counter_modulus(&self) -> Option<u32> {
        None
    }

    fn bias_command(&self) -> Option<Frame> {
        self.config.command(CMD_BIAS, 1)
    }

    fn calibration_source(&self) -> CalibrationSource {
        CalibrationSource::Configured
    }

    fn liveness(&self) -> Liveness {
        Liveness::FreshSamples
    }

    fn sample_period_cycles(&self) -> u32 {
        self.config.period_cycles()
    }

    fn rx_ids(&self) -> [u16; 2] {
        self.config.reply_ids
    }

    fn tx_ids(&self) -> &[u16] {
        &self.tx
    }

    fn bus_load(&self) -> Vec<CyclicFrame> {
        // Worst-case cycle: both halves of a packet fall in it.
        vec![
            CyclicFrame::new("reply 1", 8),
            CyclicFrame::new("reply 2", 8),
        ]
    }
}

// ---- Device side (the emulator's sensor) ------------------------------------------------------

/// The device side of a Robotous-style sensor: streams samples every `period` physics cycles
/// after a start command. Lockstep use: [`RobotousDevice::on_frame`] for every received frame,
/// [`RobotousDevice::sample`] once per physics cycle.
#[derive(Debug, Clone)]
pub struct RobotousDevice {
    config: RobotousConfig,
    calibration: Calibration,
    streaming: bool,
    phase: u32,
    bias: [i32; 6],
    bias_pending: bool,
    stalled: bool,
    error: u8,
    /// Model, serial and firmware it answers with (None: it does not answer the identity
    /// commands), and the answers it owes.
    identity: Option<[IdText; 3]>,
    replies: [Option<u8>; 3],
}

/// The identity an emulated RFT answers with unless told otherwise.
pub const EMULATED_IDENTITY: [&str; 3] = ["RFT64-SB01", "EMU-000001", "1.0-emulator"];

impl RobotousDevice {
    /// A sensor with `config` (validated), not streaming.
    pub fn new(config: RobotousConfig) -> Result<Self> {
        config.validate()?;
        Ok(RobotousDevice {
            calibration: config.calibration()?,
            config,
            streaming: false,
            phase: 0,
            bias: [0; 6],
            bias_pending: false,
            stalled: false,
            error: 0,
            identity: Some(EMULATED_IDENTITY.map(|t| IdText::from_bytes(t.as_bytes()))),
            replies: [None; 3],
        })
    }

    /// The model, serial and firmware texts it answers with; `None`: it ignores the identity
    /// commands (a sensor that does not answer).
    pub fn set_identity(&mut self, identity: Option<[&str; 3]>) {
        self.identity = identity.map(|t| t.map(|x| IdText::from_bytes(x.as_bytes())));
    }

    /// The next identity answer it owes (two frames), if any: the emulator sends it in the
    /// cycle after the command.
    pub fn poll_reply(&mut self) -> Option<[Frame; 2]> {
        let ids = self.identity?;
        let slot = self.replies.iter().position(Option::is_some)?;
        let cmd = self.replies[slot].take()?;
        let k = IDENTITY_COMMANDS.iter().position(|&(_, c)| c == cmd)?;
        let text = ids[k].as_str().as_bytes();
        let mut packet = [0u8; 16];
        packet[0] = cmd;
        packet[1..1 + text.len()].copy_from_slice(text);
        let a = frame(self.config.reply_ids[0], &packet[..8])?;
        let b = frame(self.config.reply_ids[1], &packet[8..])?;
        Some([a, b])
    }

    /// A received frame: commands at the command id (others ignored).
    pub fn on_frame(&mut self, id: u16, data: &[u8]) {
        if id != self.config.command_id {
            return;
        }
        match (data.first().copied(), data.get(1).copied()) {
            (Some(CMD_START), _) => {
                self.streaming = true;
                self.phase = 0;
            }
            (Some(CMD_STOP), _) => self.streaming = false,
            (Some(CMD_SET_RATE), Some(code)) => {
                if let Some(&hz) = RATES_HZ.get(usize::from(code).wrapping_sub(1)) {
                    self.config.rate_hz = hz;
                }
            }
            (Some(CMD_BIAS), Some(1)) => self.bias_pending = true,
            (Some(CMD_BIAS), Some(0)) => self.bias = [0; 6],
            (Some(c @ (CMD_READ_MODEL | CMD_READ_SERIAL | CMD_READ_FIRMWARE)), _) => {
                if let Some(free) = self.replies.iter_mut().find(|r| r.is_none()) {
                    *free = Some(c);
                }
            }
            _ => {}
        }
    }

    /// Whether the sensor streams.
    pub fn streaming(&self) -> bool {
        self.streaming
    }

    /// The output rate in use, Hz.
    pub fn rate_hz(&self) -> u32 {
        self.config.rate_hz
    }

    /// One physics cycle with `wrench` (SI, sensor frame, `[m; f]`): the two reply frames on the
    /// cycles a sample is due (every [`RobotousConfig::period_cycles`] while streaming and not
    /// stalled).
    pub fn sample(&mut self, wrench: &Vector6<f64>) -> Result<Option<[Frame; 2]>> {
        if !self.streaming || self.stalled {
            return Ok(None);
        }
        let period = self.config.period_cycles();
        self.phase = (self.phase + 1) % period;
        if self.phase != 0 {
            return Ok(None);
        }
        let (counts, saturated) = self.calibration.si_to_counts(wrench)?;
        if core::mem::take(&mut self.bias_pending) {
            for (b, c) in self.bias.iter_mut().zip(counts.0) {
                *b = i32::from(c);
            }
        }
        let rail = i32::from(COUNT_RAIL);
        let mut p = [0u8; 16];
        p[0] = CMD_START;
        for k in 0..6 {
            let v = if saturated & (1 << k) != 0 {
                counts.0[k]
            } else {
                (i32::from(counts.0[k]) - self.bias[k]).clamp(-rail, rail) as i16
            };
            put_i16(&mut p, 1 + 2 * k, v, true);
        }
        p[13] = saturated & StateFlags::SATURATION_MASK;
        p[14] = self.error;
        let (Some(a), Some(b)) = (
            frame(self.config.reply_ids[0], &p[..8]),
            frame(self.config.reply_ids[1], &p[8..]),
        ) else {
            return Ok(None);
        };
        Ok(Some([a, b]))
    }

    /// Stalls the output (a hung sensor sends nothing); `false` resumes.
    pub fn set_stalled(&mut self, stalled: bool) {
        self.stalled = stalled;
    }

    /// Sets the error byte (byte 14, 0 = healthy).
    pub fn set_error(&mut self, error: u8) {
        self.error = error;
    }

    /// Whether a bias is held.
    pub fn bias_active(&self) -> bool {
        self.bias != [0; 6]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packet_is_echo_then_big_endian_channels_split_over_two_frames() {
        let mut c = RobotousConfig::new(1000.0);
        c.rate_hz = 1000;
        let mut d = RobotousDevice::new(c).expect("valid");
        d.on_frame(0x64, &[CMD_START, 0, 0, 0, 0, 0, 0, 0]);
        // Fx = 1 N → 50 = 0x0032; Mz = -0.001 N·m → -2 = 0xFFFE.
        let w = Vector6::new(0.0, 0.0, -0.001, 1.0, 0.0, 0.0);
        let [a, b] = d.sample(&w).expect("finite").expect("due");
        assert_eq!((a.id().raw(), b.id().raw()), (0x01, 0x02));
        assert_eq!(a.data(), &[0x0B, 0x00, 0x32, 0, 0, 0, 0, 0]);
        assert_eq!(
            b.data(),
            &[0, 0, 0, 0xFF, 0xFE, 0, 0, 0],
            "Tz in packet bytes 11, 12"
        );
    }

    #[test]
    fn bring_up_stops_sets_the_rate_code_and_starts() {
        let p = RobotousProtocol::new(RobotousConfig::new(1000.0)).expect("valid");
        let BringUp::Plain(frames) = p.bring_up() else {
            panic!("plain CAN")
        };
        let cmds: Vec<(u16, u8, u8)> = frames
            .iter()
            .map(|f| (f.id().raw(), f.data()[0], f.data()[1]))
            .collect();
        assert_eq!(
            cmds,
            vec![(0x64, 0x0C, 0), (0x64, 0x0F, 5), (0x64, 0x0B, 0)]
        );
        assert_eq!(p.sample_period_cycles(), 5, "200 Hz in a 1 kHz loop");
    }

    #[test]
    fn unknown_rate_is_refused_by_key() {
        let mut c = RobotousConfig::new(1000.0);
        c.rate_hz = 250;
        assert!(matches!(
            c.validate(),
            Err(Error::InvalidConfig {
                key: "sample_rate_hz",
                ..
            })
        ));
    }
}
