//! ATI-style F/T sensor on plain CAN (no CANopen): polled "short data" at a configured base id.
//!
//! | direction | CAN id     | bytes | content                                                      |
//! |-----------|------------|-------|--------------------------------------------------------------|
//! | → sensor  | base       | 1     | command: 0x02 request short data, 0x04 bias                   |
//! | ← sensor  | base + 5   | 8     | Fx, Tx, Fy, Ty (i16 each)                                     |
//! | ← sensor  | base + 6   | 8     | Fz, Tz (i16), status (u16, 0 = healthy), sample number (u16)  |
//!
//! Values are calibrated counts (the sensor applies its own matrix); counts per force and per
//! torque come from the configuration (ATI does not send them in this exchange). The byte order
//! is a configuration value ([`AtiConfig::big_endian`], default little-endian as issue 16
//! describes the interface): ATI's Net CANOEM manual (9610-05-1030) describes big-endian
//! replies at id `base << 4 | opcode`, so a real unit must be checked against its manual before
//! use (`docs/ft_sensor.md`).
//!
//! The master sends the request before each SYNC ([`crate::SensorProtocol::cyclic_request`]);
//! both replies of one request make a sample, paired by arrival (the sample number travels only
//! in base + 6). A repeated sample number is not a new sample (a hung sensor), a jump reports the
//! missed samples.

use crate::calibration::Calibration;
use crate::condition::{Condition, Conditions};
use crate::error::{Error, Result};
use crate::ids::SensorId;
use crate::profile::{COUNT_RAIL, FaultFlags, RawCounts, StateFlags};
use crate::protocol::{
    BringUp, CalibrationSource, IdentityQuery, Liveness, ProtocolKind, ProtocolSample,
    SensorProtocol, frame, i16_at, put_i16,
};
use can_protocol::Frame;
use can_protocol::busload::CyclicFrame;
use nalgebra::Vector6;

/// Command byte: request one short-data sample (answered on base + 5 and base + 6).
pub const CMD_REQUEST_SHORT_DATA: u8 = 0x02;
/// Command byte: bias (tare) the sensor at its current load.
pub const CMD_BIAS: u8 = 0x04;
/// Offset of the first reply (Fx, Tx, Fy, Ty) from the base id.
pub const REPLY1_OFFSET: u16 = 5;
/// Offset of the second reply (Fz, Tz, status, sample number) from the base id.
pub const REPLY2_OFFSET: u16 = 6;
/// Highest base id: base + 6 must be an 11-bit id.
pub const MAX_BASE_ID: u16 = 0x7FF - REPLY2_OFFSET;

/// Configuration of an ATI-style sensor (`[[sensor]]` keys `base_id`, `counts_per_force`,
/// `counts_per_torque`, `big_endian`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AtiConfig {
    /// The base id set on the sensor (DIP switches), 0..=0x7F9.
    pub base_id: u16,
    /// Counts per newton (from the sensor's calibration sheet).
    pub counts_per_force: f64,
    /// Counts per newton-metre.
    pub counts_per_torque: f64,
    /// Replies big-endian (default false: little-endian).
    pub big_endian: bool,
}

impl AtiConfig {
    /// Checks the base id and the scales; the error names the key and the value.
    pub fn validate(&self) -> Result<()> {
        if self.base_id > MAX_BASE_ID {
            return Err(Error::InvalidConfig {
                key: "base_id",
                value: f64::from(self.base_id),
                reason: "must be at most 0x7F9 (base + 6 is an 11-bit CAN id)",
            });
        }
        Calibration::ideal(self.counts_per_force, self.counts_per_torque).map(|_| ())
    }

    /// The conversion: the configured scales, identity matrix (the sensor applies its own).
    pub fn calibration(&self) -> Result<Calibration> {
        Calibration::ideal(self.counts_per_force, self.counts_per_torque)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Half1 {
    fx: i16,
    tx: i16,
    fy: i16,
    ty: i16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Half2 {
    fz: i16,
    tz: i16,
    status: u16,
    sample: u16,
}

fn decode1(p: &[u8; 8], be: bool) -> Half1 {
    Half1 {
        fx: i16_at(p, 0, be),
        tx: i16_at(p, 2, be),
        fy: i16_at(p, 4, be),
        ty: i16_at(p, 6, be),
    }
}

fn decode2(p: &[u8; 8], be: bool) -> Half2 {
    Half2 {
        fz: i16_at(p, 0, be),
        tz: i16_at(p, 2, be),
        status: i16_at(p, 4, be) as u16,
        sample: i16_at(p, 6, be) as u16,
    }
}

/// The master side of an ATI-style sensor.
#[derive(Debug, Clone)]
pub struct AtiProtocol {
    config: AtiConfig,
    tx: [u16; 1],
    half1: Option<Half1>,
    half2: Option<Half2>,
    malformed: [Option<usize>; 2],
    malformed_count: u64,
}

impl AtiProtocol {
    /// The master side for `config` (validated).
    pub fn new(config: AtiConfig) -> Result<Self> {
        config.validate()?;
        Ok(AtiProtocol {
            config,
            tx: [config.base_id],
            half1: None,
            half2: None,
            malformed: [None; 2],
            malformed_count: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &AtiConfig {
        &self.config
    }

    /// The configured conversion.
    pub fn calibration(&self) -> Result<Calibration> {
        self.config.calibration()
    }

    fn reply_ids(&self) -> [u16; 2] {
        [
            self.config.base_id + REPLY1_OFFSET,
            self.config.base_id + REPLY2_OFFSET,
        ]
    }
}

impl SensorProtocol for AtiProtocol {
    fn kind(&self) -> ProtocolKind {
        ProtocolKind::Ati
    }

    fn bring_up(&self) -> BringUp {
        // Polled: nothing to start; the first request is the first cycle's.
        BringUp::Plain(Vec::new())
    }

    fn cyclic_request(&self) -> Option<Frame> {
        frame(self.config.base_id, &[CMD_REQUEST_SHORT_DATA])
    }

    fn accept(&mut self, id: u16, payload: &[u8]) -> bool {
        let [r1, r2] = self.reply_ids();
        let slot = if id == r1 {
            0
        } else if id == r2 {
            1
        } else {
            return false;
        };
        let Ok(p) = <&[u8; 8]>::try_from(payload) else {
            self.malformed[slot] = Some(payload.len());
            self.malformed_count = self.malformed_count.saturating_add(1);
            return true;
        };
        let be = self.config.big_endian;
        if slot == 0 {
            self.half1 = Some(decode1(p, be));
        } else {
            self.half2 = Some(decode2(p, be));
        }
        true
    }

    fn has_complete_sample(&self) -> bool {
        self.half1.is_some() && self.half2.is_some()
    }

    fn end_cycle(&mut self, sensor: SensorId, out: &mut Conditions) -> Option<ProtocolSample> {
        let ids = self.reply_ids();
        for (slot, id) in self.malformed.iter_mut().zip(ids) {
            if let Some(len) = slot.take() {
                out.push(Condition::MalformedFrame { sensor, id, len });
            }
        }
        match (self.half1.take(), self.half2.take()) {
            (Some(a), Some(b)) => Some(ProtocolSample {
                counts: RawCounts([a.fx, a.fy, b.fz, a.tx, a.ty, b.tz]),
                counter: Some(b.sample),
                state: StateFlags::default(),
                faults: FaultFlags::default(),
                vendor_status: (b.status != 0).then_some(b.status),
            }),
            (a, b) => {
                // Polled every cycle: a cycle without both replies is a missing frame.
                if a.is_none() {
                    out.push(Condition::MissingFrame { sensor, id: ids[0] });
                }
                if b.is_none() {
                    out.push(Condition::MissingFrame { sensor, id: ids[1] });
                }
                None
            }
        }
    }

    fn malformed_frames(&self) -> u64 {
        self.malformed_count
    }

    fn counter_modulus(&self) -> Option<u32> {
        Some(1 << 16)
    }

    fn bias_command(&self) -> Option<Frame> {
        frame(self.config.base_id, &[CMD_BIAS])
    }

    fn calibration_source(&self) -> CalibrationSource {
        CalibrationSource::Configured
    }

    fn liveness(&self) -> Liveness {
        Liveness::FreshSamples
    }

    fn sample_period_cycles(&self) -> u32 {
        1
    }

    fn rx_ids(&self) -> [u16; 2] {
        self.reply_ids()
    }

    fn tx_ids(&self) -> &[u16] {
        &self.tx
    }

    fn bus_load(&self) -> Vec<CyclicFrame> {
        vec![
            CyclicFrame::new("request", 1),
            CyclicFrame::new("reply base+5", 8),
            CyclicFrame::new("reply base+6", 8),
        ]
    }
    fn identity_query(&self) -> IdentityQuery {
        // ATI's Net CANOEM has serial-number (opcode 0x5, 8 ASCII bytes) and firmware (opcode
        // 0xF) requests, but in its `base << 4 | opcode` id scheme, which this profile's layout
        // (requests at `base`, replies at base + 5 / base + 6) does not have: no query here.
        IdentityQuery::None(
            "the ATI-style layout has no identity command (ATI Net CANOEM's opcodes 0x5/0xF belong to its base << 4 | opcode id scheme)",
        )
    }
}

// ---- Device side (the emulator's sensor) ------------------------------------------------------

/// The device side of an ATI-style sensor: answers each request with one sample of the wrench it
/// is given. Lockstep use in the emulator: [`AtiDevice::on_frame`] for every received frame; at
/// each physics step [`AtiDevice::sample`] with the wrench on the sensor returns the two replies
/// if a request is pending.
#[derive(Debug, Clone)]
pub struct AtiDevice {
    config: AtiConfig,
    calibration: Calibration,
    request_pending: bool,
    bias_pending: bool,
    bias: [i32; 6],
    sample: u16,
    status: u16,
    frozen: bool,
    counter_jump: u16,
    last: Option<[Frame; 2]>,
}

impl AtiDevice {
    /// A sensor with `config` (validated).
    pub fn new(config: AtiConfig) -> Result<Self> {
        let calibration = config.calibration()?;
        config.validate()?;
        Ok(AtiDevice {
            config,
            calibration,
            request_pending: false,
            bias_pending: false,
            bias: [0; 6],
            sample: 0,
            status: 0,
            frozen: false,
            counter_jump: 0,
            last: None,
        })
    }

    /// A received frame: a request or bias command at the base id (others are ignored).
    pub fn on_frame(&mut self, id: u16, data: &[u8]) {
        if id != self.config.base_id {
            return;
        }
        match data.first() {
            Some(&CMD_REQUEST_SHORT_DATA) => self.request_pending = true,
            Some(&CMD_BIAS) => self.bias_pending = true,
            _ => {}
        }
    }

    /// Whether a request waits for the next sample.
    pub fn request_pending(&self) -> bool {
        self.request_pending
    }

    /// Samples `wrench` (SI, sensor frame, `[m; f]`) if a request is pending and returns the two
    /// replies. A pending bias command takes this sample's counts as the new bias. A saturated
    /// channel reads at the rail whatever the bias. Frozen: the last replies again.
    pub fn sample(&mut self, wrench: &Vector6<f64>) -> Result<Option<[Frame; 2]>> {
        if !core::mem::take(&mut self.request_pending) {
            return Ok(None);
        }
        if self.frozen
            && let Some(last) = self.last
        {
            return Ok(Some(last));
        }
        let (counts, saturated) = self.calibration.si_to_counts(wrench)?;
        if core::mem::take(&mut self.bias_pending) {
            for (b, c) in self.bias.iter_mut().zip(counts.0) {
                *b = i32::from(c);
            }
        }
        let mut out = [0i16; 6];
        let rail = i32::from(COUNT_RAIL);
        for (k, o) in out.iter_mut().enumerate() {
            *o = if saturated & (1 << k) != 0 {
                counts.0[k]
            } else {
                (i32::from(counts.0[k]) - self.bias[k]).clamp(-rail, rail) as i16
            };
        }
        self.sample = self
            .sample
            .wrapping_add(1)
            .wrapping_add(core::mem::take(&mut self.counter_jump));
        let be = self.config.big_endian;
        let mut p1 = [0u8; 8];
        put_i16(&mut p1, 0, out[0], be);
        put_i16(&mut p1, 2, out[3], be);
        put_i16(&mut p1, 4, out[1], be);
        put_i16(&mut p1, 6, out[4], be);
        let mut p2 = [0u8; 8];
        put_i16(&mut p2, 0, out[2], be);
        put_i16(&mut p2, 2, out[5], be);
        put_i16(&mut p2, 4, self.status as i16, be);
        put_i16(&mut p2, 6, self.sample as i16, be);
        let base = self.config.base_id;
        let (Some(f1), Some(f2)) = (
            frame(base + REPLY1_OFFSET, &p1),
            frame(base + REPLY2_OFFSET, &p2),
        ) else {
            // The base id was validated: both ids are 11-bit.
            return Ok(None);
        };
        self.last = Some([f1, f2]);
        Ok(self.last)
    }

    /// Freezes the output: every later request is answered with the last replies, sample
    /// number included (a hung sensor). `false` resumes sampling.
    pub fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// Sets the status word sent in base + 6 (0 = healthy).
    pub fn set_status(&mut self, status: u16) {
        self.status = status;
    }

    /// Makes the next sample number jump by `extra` beyond the usual +1 (lost samples).
    pub fn jump_counter(&mut self, extra: u16) {
        self.counter_jump = extra;
    }

    /// Whether a bias is held.
    pub fn bias_active(&self) -> bool {
        self.bias != [0; 6]
    }

    /// The sample number of the last reply.
    pub fn sample_number(&self) -> u16 {
        self.sample
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> AtiConfig {
        AtiConfig {
            base_id: 0x100,
            counts_per_force: 50.0,
            counts_per_torque: 2000.0,
            big_endian: false,
        }
    }

    #[test]
    fn replies_carry_fx_tx_fy_ty_then_fz_tz_status_sample_little_endian() {
        let mut d = AtiDevice::new(cfg()).expect("valid");
        d.on_frame(0x100, &[CMD_REQUEST_SHORT_DATA]);
        // [m; f]: Mx = 0.001 N·m (2 counts), Fx = 1 N (50 counts), Fz = -2 N (-100 counts).
        let w = Vector6::new(0.001, 0.0, 0.0, 1.0, 0.0, -2.0);
        let [f1, f2] = d.sample(&w).expect("finite").expect("requested");
        assert_eq!(f1.id().raw(), 0x105);
        assert_eq!(f2.id().raw(), 0x106);
        assert_eq!(f1.data(), &[50, 0, 2, 0, 0, 0, 0, 0]);
        assert_eq!(f2.data(), &[0x9C, 0xFF, 0, 0, 0, 0, 1, 0]);
        assert_eq!(d.sample(&w).expect("finite"), None, "one reply per request");
    }

    #[test]
    fn base_id_past_0x7f9_is_refused_by_key() {
        let c = AtiConfig {
            base_id: 0x7FA,
            ..cfg()
        };
        assert!(matches!(
            c.validate(),
            Err(Error::InvalidConfig { key: "base_id", .. })
        ));
    }
}
