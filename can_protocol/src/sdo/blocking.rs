//! A blocking convenience wrapper over [`SdoClient`] and a bus, for start-up code.
//!
//! Never use it from the cyclic loop: it waits for the server.

use super::client::SdoClient;
use crate::bus::{CanBus, Received};
use crate::time::Clock;
use crate::{Error, Result};
use std::time::Duration;

/// Blocking SDO transfers to one node over a bus. Frames that arrive for others while waiting
/// are dropped (counted in [`BlockingSdo::dropped`]); use it before cyclic traffic starts.
/// The clock must advance by itself (e.g. [`MonotonicClock`](crate::MonotonicClock)); as a guard
/// a transfer also gives up after ten timeouts of wall time.
#[derive(Debug)]
pub struct BlockingSdo<'a, B: CanBus> {
    bus: &'a mut B,
    clock: &'a dyn Clock,
    client: SdoClient,
    dropped: u64,
    index: u16,
    sub: u8,
}

impl std::fmt::Debug for dyn Clock + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Clock({:?})", self.now())
    }
}

impl<'a, B: CanBus> BlockingSdo<'a, B> {
    /// Wraps `client` with `bus` and `clock`.
    pub fn new(bus: &'a mut B, clock: &'a dyn Clock, client: SdoClient) -> Self {
        Self {
            bus,
            clock,
            client,
            dropped: 0,
            index: 0,
            sub: 0,
        }
    }

    /// Frames received for other purposes while waiting.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The inner client.
    pub fn into_client(self) -> SdoClient {
        self.client
    }

    fn run(&mut self) -> Result<()> {
        // Guard against a clock that does not advance on its own (e.g. a `ManualClock` nobody
        // moves): give up after ten timeouts of wall time plus a second.
        let wall_start = std::time::Instant::now();
        let wall_limit = self.client.timeout() * 10 + Duration::from_secs(1);
        loop {
            if wall_start.elapsed() > wall_limit {
                self.client.abort(super::AbortCode::TIMEOUT);
                while let Some(f) = self.client.poll_transmit() {
                    self.bus.send(&f)?;
                }
                let _ = self.client.take_result();
                return Err(Error::SdoTimeout {
                    node: self.client.node(),
                    index: self.index,
                    sub: self.sub,
                    timeout: self.client.timeout(),
                });
            }
            while let Some(f) = self.client.poll_transmit() {
                self.bus.send(&f)?;
            }
            if let Some(r) = self.client.take_result() {
                return r.map(|_| ());
            }
            match self.bus.recv(Duration::from_millis(1))? {
                Some(Received::Frame(f)) => {
                    if f.id() == crate::node::sdo_tx_id(self.client.node()) {
                        self.client.on_frame(&f, self.clock.now());
                    } else {
                        self.dropped += 1;
                    }
                }
                Some(Received::Event(_)) | None => {}
            }
            self.client.poll(self.clock.now());
        }
    }

    /// Reads `index:sub`.
    pub fn upload(&mut self, index: u16, sub: u8) -> Result<Vec<u8>> {
        (self.index, self.sub) = (index, sub);
        self.client.start_upload(index, sub, self.clock.now())?;
        self.run()?;
        Ok(self.client.data().to_vec())
    }

    /// Writes `data` to `index:sub`.
    pub fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<()> {
        (self.index, self.sub) = (index, sub);
        self.client
            .start_download(index, sub, data, self.clock.now())?;
        self.run()
    }

    /// Reads a u32 (checks the size).
    pub fn upload_u32(&mut self, index: u16, sub: u8) -> Result<u32> {
        let v = self.upload(index, sub)?;
        let b: [u8; 4] = v
            .as_slice()
            .try_into()
            .map_err(|_| Error::SdoSizeMismatch {
                node: self.client.node(),
                index,
                sub,
                expected: 4,
                got: v.len(),
            })?;
        Ok(u32::from_le_bytes(b))
    }

    /// Reads a u16 (checks the size).
    pub fn upload_u16(&mut self, index: u16, sub: u8) -> Result<u16> {
        let v = self.upload(index, sub)?;
        let b: [u8; 2] = v
            .as_slice()
            .try_into()
            .map_err(|_| Error::SdoSizeMismatch {
                node: self.client.node(),
                index,
                sub,
                expected: 2,
                got: v.len(),
            })?;
        Ok(u16::from_le_bytes(b))
    }
}
