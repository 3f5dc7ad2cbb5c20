//! A list of SDO operations run one after another on a [`SdoClient`], non-blocking.

use super::client::{SdoClient, SdoDoneKind};
use crate::time::Instant;
use crate::{Error, Result};

/// One SDO operation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SdoOp {
    /// Write `data` to `index:sub`.
    Write {
        /// Index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// Little-endian value bytes.
        data: Vec<u8>,
    },
    /// Read `index:sub`; the bytes are kept in [`SdoSequence::reads`].
    Read {
        /// Index.
        index: u16,
        /// Subindex.
        sub: u8,
    },
    /// Read `index:sub` of an object the device may not have: an abort from the device (e.g.
    /// 0x06020000, no such object) skips it with nothing kept; a timeout still fails.
    ReadOptional {
        /// Index.
        index: u16,
        /// Subindex.
        sub: u8,
    },
    /// Write `data` to `index:sub` of an object the device may not have (PDOs 2..4 of a drive
    /// with fewer): an abort skips it; a timeout still fails.
    WriteOptional {
        /// Index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// Little-endian value bytes.
        data: Vec<u8>,
    },
}

impl SdoOp {
    /// A write of a u8.
    pub fn write_u8(index: u16, sub: u8, v: u8) -> Self {
        Self::Write {
            index,
            sub,
            data: vec![v],
        }
    }
    /// A write of a u16 (LE).
    pub fn write_u16(index: u16, sub: u8, v: u16) -> Self {
        Self::Write {
            index,
            sub,
            data: v.to_le_bytes().to_vec(),
        }
    }
    /// A write of a u32 (LE).
    pub fn write_u32(index: u16, sub: u8, v: u32) -> Self {
        Self::Write {
            index,
            sub,
            data: v.to_le_bytes().to_vec(),
        }
    }
    /// An optional write of a u32 (LE): [`SdoOp::WriteOptional`].
    pub fn write_optional_u32(index: u16, sub: u8, v: u32) -> Self {
        Self::WriteOptional {
            index,
            sub,
            data: v.to_le_bytes().to_vec(),
        }
    }
    /// A write of an i8.
    pub fn write_i8(index: u16, sub: u8, v: i8) -> Self {
        Self::write_u8(index, sub, v as u8)
    }
    /// A write of an i16 (LE).
    pub fn write_i16(index: u16, sub: u8, v: i16) -> Self {
        Self::write_u16(index, sub, v as u16)
    }
    /// A write of an i32 (LE).
    pub fn write_i32(index: u16, sub: u8, v: i32) -> Self {
        Self::write_u32(index, sub, v as u32)
    }
}

/// Progress of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub enum SequenceStatus {
    /// Operations remain.
    Running,
    /// All operations succeeded.
    Done,
    /// An operation failed; the sequence stopped there.
    Failed(Error),
}

/// Runs [`SdoOp`]s in order on a client. Drive it with [`SdoSequence::step`] from any loop.
#[derive(Debug, Clone)]
pub struct SdoSequence {
    ops: Vec<SdoOp>,
    next: usize,
    started: bool,
    reads: Vec<(u16, u8, Vec<u8>)>,
    failed: Option<Error>,
}

impl SdoSequence {
    /// A sequence of `ops`.
    pub fn new(ops: Vec<SdoOp>) -> Self {
        Self {
            ops,
            next: 0,
            started: false,
            reads: Vec::new(),
            failed: None,
        }
    }

    /// The operations.
    pub fn ops(&self) -> &[SdoOp] {
        &self.ops
    }

    /// The results of the `Read`s done so far, in order: (index, sub, bytes).
    pub fn reads(&self) -> &[(u16, u8, Vec<u8>)] {
        &self.reads
    }

    /// The bytes read from `index:sub`, if that read has completed.
    pub fn read_value(&self, index: u16, sub: u8) -> Option<&[u8]> {
        self.reads
            .iter()
            .find(|(i, s, _)| *i == index && *s == sub)
            .map(|(_, _, d)| d.as_slice())
    }

    /// Advances: collects the client's result, starts the next operation. Call after feeding
    /// frames to the client and polling it; then send the client's `poll_transmit` frame.
    pub fn step(&mut self, client: &mut SdoClient, now: Instant) -> SequenceStatus {
        if let Some(e) = &self.failed {
            return SequenceStatus::Failed(e.clone());
        }
        if self.started {
            match client.take_result() {
                None => return SequenceStatus::Running,
                Some(Err(crate::Error::SdoAbort { .. }))
                    if matches!(
                        self.ops.get(self.next),
                        Some(SdoOp::ReadOptional { .. } | SdoOp::WriteOptional { .. })
                    ) =>
                {
                    self.started = false;
                    self.next += 1;
                }
                Some(Err(e)) => {
                    self.failed = Some(e.clone());
                    return SequenceStatus::Failed(e);
                }
                Some(Ok(done)) => {
                    if let SdoDoneKind::Uploaded { .. } = done.kind {
                        self.reads
                            .push((done.index, done.sub, client.data().to_vec()));
                    }
                    self.started = false;
                    self.next += 1;
                }
            }
        }
        let Some(op) = self.ops.get(self.next) else {
            return SequenceStatus::Done;
        };
        let r = match op {
            SdoOp::Write { index, sub, data } | SdoOp::WriteOptional { index, sub, data } => {
                client.start_download(*index, *sub, data, now)
            }
            SdoOp::Read { index, sub } | SdoOp::ReadOptional { index, sub } => {
                client.start_upload(*index, *sub, now)
            }
        };
        match r {
            Ok(()) => {
                self.started = true;
                SequenceStatus::Running
            }
            Err(e) => {
                self.failed = Some(e.clone());
                SequenceStatus::Failed(e)
            }
        }
    }

    /// Runs the whole sequence to completion with a blocking SDO wrapper.
    pub fn run_blocking<B: crate::bus::CanBus>(
        mut self,
        sdo: &mut super::BlockingSdo<'_, B>,
    ) -> Result<Self> {
        for op in &self.ops {
            match op {
                SdoOp::Write { index, sub, data } => sdo.download(*index, *sub, data)?,
                SdoOp::Read { index, sub } => {
                    let v = sdo.upload(*index, *sub)?;
                    self.reads.push((*index, *sub, v));
                }
                SdoOp::ReadOptional { index, sub } => match sdo.upload(*index, *sub) {
                    Ok(v) => self.reads.push((*index, *sub, v)),
                    Err(crate::Error::SdoAbort { .. }) => {}
                    Err(e) => return Err(e),
                },
                SdoOp::WriteOptional { index, sub, data } => {
                    match sdo.download(*index, *sub, data) {
                        Ok(()) | Err(crate::Error::SdoAbort { .. }) => {}
                        Err(e) => return Err(e),
                    }
                }
            }
        }
        self.next = self.ops.len();
        Ok(self)
    }
}
