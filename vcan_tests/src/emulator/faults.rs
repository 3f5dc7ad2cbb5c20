//! Fault injection: what goes wrong, on which node or bus, and when (simulated time, s).

/// A fault of one device or bus, active from `at` (simulated seconds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// The node stops producing heartbeats (it keeps working otherwise), from `at` until `until`.
    HeartbeatStop {
        /// Node id.
        node: u8,
        /// Start (s).
        at: f64,
        /// End (s); `f64::INFINITY` = for ever.
        until: f64,
    },
    /// The drive of `node` sends an EMCY with `code` and goes to Fault at `at`; the cause clears at
    /// `clears` (a fault reset succeeds from then on).
    DriveFault {
        /// Node id of a drive.
        node: u8,
        /// EMCY error code, e.g. 0x2310 (over-current), 0x8611 (following error).
        code: u16,
        /// When (s).
        at: f64,
        /// When the cause goes away (s); `f64::INFINITY` = never.
        clears: f64,
    },
    /// F/T sensor `sensor` (0 left, 1 right) freezes its output (same payload, same counter: stale).
    FtStale {
        /// Sensor index.
        sensor: usize,
        /// Start (s).
        at: f64,
        /// End (s).
        until: f64,
    },
    /// F/T sensor `sensor` sees `force` N added on its z channel (enough drives the counts to the rails).
    FtSaturate {
        /// Sensor index.
        sensor: usize,
        /// Added force (N) on Fz of the sensor frame.
        force: f64,
        /// Start (s).
        at: f64,
        /// End (s).
        until: f64,
    },
    /// Frames on `bus` (both directions, as the emulator sees them) are dropped with `probability`.
    DropFrames {
        /// Bus index.
        bus: usize,
        /// Probability per frame (1 = all).
        probability: f64,
        /// Start (s).
        at: f64,
        /// End (s).
        until: f64,
    },
    /// Frames on `bus` get one random data bit flipped with `probability` (frames without data get
    /// their length changed to 1 instead).
    CorruptFrames {
        /// Bus index.
        bus: usize,
        /// Probability per frame.
        probability: f64,
        /// Start (s).
        at: f64,
        /// End (s).
        until: f64,
    },
}

impl Fault {
    /// Whether the fault's window contains simulated time `t`.
    pub fn active(&self, t: f64) -> bool {
        let (at, until) = match *self {
            Fault::HeartbeatStop { at, until, .. }
            | Fault::FtStale { at, until, .. }
            | Fault::FtSaturate { at, until, .. }
            | Fault::DropFrames { at, until, .. }
            | Fault::CorruptFrames { at, until, .. } => (at, until),
            Fault::DriveFault { at, clears, .. } => (at, clears),
        };
        t >= at && t < until
    }
}
