//! The master's SDO start-up sequence for a sensor (pre-operational, before cyclic traffic; never
//! in the cyclic path):
//!
//! 1. read 0x1018:02 and check the product code (a drive or another device at the sensor's node
//!    id is caught here, not as nonsense wrenches later);
//! 2. write the producer heartbeat time 0x1017;
//! 3. remap TPDO1 and TPDO2 to the profile (COB-ID invalid, count 0, entries, count, transmission
//!    type 1, COB-ID valid — `can_protocol`'s `PdoConfig::setup_sequence`);
//! 4. clear any device bias (0x2020 = 2): one set before the master came up holds the tool weight
//!    at an orientation the driver never saw, so it could not be compensated;
//! 5. read the mapping back (0x1A00/0x1A01:00..05) and compare;
//! 6. read counts-per-N 0x2000, counts-per-N·m 0x2001 and the 36 calibration entries 0x2002.
//!
//! [`setup_ops`] gives the operations for `can_protocol`'s non-blocking `SdoSequence`;
//! [`calibration_from_reads`] turns the sequence's reads into a validated [`Calibration`];
//! [`configure_blocking`] does both over a `BlockingSdo`.

use crate::calibration::Calibration;
use crate::canopen::tpdo_mappings;
use crate::error::{Error, Result};
use crate::ids::SensorId;
use crate::profile::*;
use can_protocol::bus::CanBus;
use can_protocol::node::tpdo_id;
use can_protocol::pdo::{PdoConfig, PdoDirection};
use can_protocol::sdo::{BlockingSdo, SdoOp, SdoSequence};

/// The profile's TPDO1 and TPDO2 configurations for `sensor`'s node.
pub fn tpdo_configs(sensor: SensorId) -> [PdoConfig; 2] {
    let [m1, m2] = tpdo_mappings();
    [(1u16, m1), (2u16, m2)].map(|(n, mapping)| PdoConfig {
        number: n,
        direction: PdoDirection::Tpdo,
        cob_id: tpdo_id(n as u8, sensor.node),
        transmission_type: TRANSMISSION_SYNC_EVERY,
        mapping,
    })
}

/// The complete start-up sequence (see the module documentation), heartbeat `heartbeat_ms`.
pub fn setup_ops(sensor: SensorId, heartbeat_ms: u16) -> Vec<SdoOp> {
    let mut ops = vec![
        SdoOp::Read {
            index: OD_IDENTITY,
            sub: 2,
        },
        SdoOp::write_u16(OD_HEARTBEAT_TIME, 0, heartbeat_ms),
    ];
    for cfg in tpdo_configs(sensor) {
        ops.extend(cfg.setup_sequence());
    }
    // A bias the device holds from before (tared at an orientation the master never saw) would
    // leave an unknown tool weight in every reading: start from a cleared device bias.
    ops.push(device_clear_bias_op());
    for map in [OD_TPDO1_MAP, OD_TPDO2_MAP] {
        for sub in 0..=5 {
            ops.push(SdoOp::Read { index: map, sub });
        }
    }
    ops.push(SdoOp::Read {
        index: OD_COUNTS_PER_NEWTON,
        sub: 0,
    });
    ops.push(SdoOp::Read {
        index: OD_COUNTS_PER_NEWTON_METRE,
        sub: 0,
    });
    for sub in 1..=CALIBRATION_ENTRIES {
        ops.push(SdoOp::Read {
            index: OD_CALIBRATION_MATRIX,
            sub,
        });
    }
    ops
}

/// The SDO write that makes the device tare (0x2020 = 1); the driver follows the device's flags.
pub fn device_tare_op() -> SdoOp {
    SdoOp::write_u8(OD_BIAS_COMMAND, 0, BIAS_CMD_TARE)
}

/// The SDO write that clears the device bias (0x2020 = 2).
pub fn device_clear_bias_op() -> SdoOp {
    SdoOp::write_u8(OD_BIAS_COMMAND, 0, BIAS_CMD_CLEAR)
}

fn find(reads: &[(u16, u8, Vec<u8>)], sensor: SensorId, index: u16, sub: u8) -> Result<&[u8]> {
    reads
        .iter()
        .find(|(i, s, _)| *i == index && *s == sub)
        .map(|(_, _, d)| d.as_slice())
        .ok_or_else(|| Error::Sdo {
            sensor,
            addr: ObjectAddr::new(index, sub),
            reason: "object was not read by the set-up sequence".into(),
        })
}

fn word<const N: usize>(
    reads: &[(u16, u8, Vec<u8>)],
    sensor: SensorId,
    index: u16,
    sub: u8,
) -> Result<[u8; N]> {
    let d = find(reads, sensor, index, sub)?;
    d.try_into().map_err(|_| Error::SdoSize {
        sensor,
        addr: ObjectAddr::new(index, sub),
        expected: N,
        actual: d.len(),
    })
}

/// Checks the reads of [`setup_ops`] (product code, mapping read back) and builds the calibration
/// from 0x2000, 0x2001 and 0x2002. Errors name the sensor and the object.
pub fn calibration_from_reads(
    sensor: SensorId,
    reads: &[(u16, u8, Vec<u8>)],
) -> Result<Calibration> {
    let product = u32::from_le_bytes(word::<4>(reads, sensor, OD_IDENTITY, 2)?);
    if product != PRODUCT_CODE {
        return Err(Error::WrongDevice {
            sensor,
            product_code: product,
        });
    }
    for (map, entries) in [(OD_TPDO1_MAP, TPDO1_MAPPING), (OD_TPDO2_MAP, TPDO2_MAPPING)] {
        let count = word::<1>(reads, sensor, map, 0)?[0];
        if usize::from(count) != entries.len() {
            return Err(Error::MappingMismatch {
                sensor,
                addr: ObjectAddr::new(map, 0),
                expected: entries.len() as u32,
                actual: u32::from(count),
            });
        }
        for (k, expected) in entries.iter().enumerate() {
            let sub = k as u8 + 1;
            let actual = u32::from_le_bytes(word::<4>(reads, sensor, map, sub)?);
            if actual != *expected {
                return Err(Error::MappingMismatch {
                    sensor,
                    addr: ObjectAddr::new(map, sub),
                    expected: *expected,
                    actual,
                });
            }
        }
    }
    let real = |index: u16, sub: u8| -> Result<f32> {
        Ok(f32::from_le_bytes(word::<4>(reads, sensor, index, sub)?))
    };
    let cpf = real(OD_COUNTS_PER_NEWTON, 0)?;
    let cpt = real(OD_COUNTS_PER_NEWTON_METRE, 0)?;
    let mut entries = [0f32; 36];
    for (k, e) in entries.iter_mut().enumerate() {
        *e = real(OD_CALIBRATION_MATRIX, k as u8 + 1)?;
    }
    Calibration::from_device(cpf, cpt, &entries)
}

/// Runs the set-up sequence with a blocking SDO wrapper (start-up code only) and returns the
/// device's calibration.
pub fn configure_blocking<B: CanBus>(
    sdo: &mut BlockingSdo<'_, B>,
    sensor: SensorId,
    heartbeat_ms: u16,
) -> Result<Calibration> {
    let seq = SdoSequence::new(setup_ops(sensor, heartbeat_ms))
        .run_blocking(sdo)
        .map_err(|source| Error::Can { sensor, source })?;
    calibration_from_reads(sensor, seq.reads())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ids::Side;

    #[test]
    fn setup_remaps_both_tpdos_with_the_profile_entries_and_sync_transmission() {
        let sensor = SensorId::default_for(Side::Right);
        let ops = setup_ops(sensor, 100);
        let writes: Vec<(u16, u8, Vec<u8>)> = ops
            .iter()
            .filter_map(|o| match o {
                SdoOp::Write { index, sub, data } | SdoOp::WriteOptional { index, sub, data } => {
                    Some((*index, *sub, data.clone()))
                }
                SdoOp::Read { .. } | SdoOp::ReadOptional { .. } => None,
            })
            .collect();
        // TPDO1 disabled first (bit 31), re-enabled last with the node's COB-ID 0x180 + 41.
        assert!(writes.contains(&(0x1800, 1, (0x8000_0000u32 | 0x1A9).to_le_bytes().to_vec())));
        assert!(writes.contains(&(0x1801, 1, 0x2A9u32.to_le_bytes().to_vec())));
        assert!(writes.contains(&(0x1A00, 1, TPDO1_MAPPING[0].to_le_bytes().to_vec())));
        assert!(writes.contains(&(0x1A01, 5, TPDO2_MAPPING[4].to_le_bytes().to_vec())));
        assert!(writes.contains(&(0x1800, 2, vec![1])));
        assert!(writes.contains(&(0x1017, 0, 100u16.to_le_bytes().to_vec())));
        assert!(writes.contains(&(0x2020, 0, vec![BIAS_CMD_CLEAR])));
        let reads = ops
            .iter()
            .filter(|o| matches!(o, SdoOp::Read { index: 0x2002, .. }))
            .count();
        assert_eq!(reads, 36);
    }

    #[test]
    fn missing_and_short_reads_name_the_object() {
        let sensor = SensorId::default_for(Side::Left);
        let err = calibration_from_reads(sensor, &[]).expect_err("nothing read");
        assert!(
            matches!(
                err,
                Error::Sdo {
                    addr: ObjectAddr {
                        index: 0x1018,
                        sub: 2
                    },
                    ..
                }
            ),
            "{err}"
        );
        let err = calibration_from_reads(sensor, &[(0x1018, 2, vec![1, 2])]).expect_err("short");
        assert!(
            matches!(
                err,
                Error::SdoSize {
                    expected: 4,
                    actual: 2,
                    ..
                }
            ),
            "{err}"
        );
        let err = calibration_from_reads(sensor, &[(0x1018, 2, vec![0x92, 0x01, 0x02, 0x00])])
            .expect_err("a drive");
        assert_eq!(
            err,
            Error::WrongDevice {
                sensor,
                product_code: 0x0002_0192
            }
        );
    }
}
