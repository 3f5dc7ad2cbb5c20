//! Counters of unknown or malformed frames, per kind. Decoders count instead of logging.

/// Counts of received frames that could not be used, by kind. Plain integers, saturating.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RxCounters {
    /// Frames whose id is not expected by this receiver.
    pub unknown_id: u64,
    /// NMT frames that are not 2 bytes or carry an unknown command.
    pub malformed_nmt: u64,
    /// Heartbeat frames that are not 1 byte or carry an unknown state.
    pub malformed_heartbeat: u64,
    /// EMCY frames that are not 8 bytes.
    pub malformed_emcy: u64,
    /// SDO frames that are not 8 bytes, have an unknown command specifier or do not fit the
    /// transfer in progress.
    pub malformed_sdo: u64,
    /// SDO responses that arrived while no transfer was in progress.
    pub unexpected_sdo: u64,
    /// PDOs whose length does not match their mapping.
    pub malformed_pdo: u64,
    /// SYNC frames with a length other than 0 or 1.
    pub malformed_sync: u64,
    /// Frames the transport cannot represent (extended ids, remote frames).
    pub unsupported_frame: u64,
}

impl RxCounters {
    /// Sum of all counters.
    pub fn total(&self) -> u64 {
        self.unknown_id
            .saturating_add(self.malformed_nmt)
            .saturating_add(self.malformed_heartbeat)
            .saturating_add(self.malformed_emcy)
            .saturating_add(self.malformed_sdo)
            .saturating_add(self.unexpected_sdo)
            .saturating_add(self.malformed_pdo)
            .saturating_add(self.malformed_sync)
            .saturating_add(self.unsupported_frame)
    }
}

impl RxCounters {
    /// Adds every counter of `other` into `self`, saturating (e.g. the counts of a receiver about
    /// to be replaced, so totals never go down).
    pub fn absorb(&mut self, other: &RxCounters) {
        let pairs = [
            (&mut self.unknown_id, other.unknown_id),
            (&mut self.malformed_nmt, other.malformed_nmt),
            (&mut self.malformed_heartbeat, other.malformed_heartbeat),
            (&mut self.malformed_emcy, other.malformed_emcy),
            (&mut self.malformed_sdo, other.malformed_sdo),
            (&mut self.unexpected_sdo, other.unexpected_sdo),
            (&mut self.malformed_pdo, other.malformed_pdo),
            (&mut self.malformed_sync, other.malformed_sync),
            (&mut self.unsupported_frame, other.unsupported_frame),
        ];
        for (mine, theirs) in pairs {
            *mine = mine.saturating_add(theirs);
        }
    }
}

/// Increments a counter, saturating.
pub(crate) fn bump(c: &mut u64) {
    *c = c.saturating_add(1);
}
