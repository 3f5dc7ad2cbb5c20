//! The SDO client state machine fed arbitrary responses. The first input byte picks the transfer
//! (upload, or a download of 0..=255 bytes); after each finished transfer a new one starts.
//! Invariants: a finished transfer leaves the client idle; a successful upload never exceeds the
//! client's limit; every transfer ends by its timeout.
#![no_main]

use can_protocol::{Instant, NodeId, SdoClient};
use libfuzzer_sys::fuzz_target;
use std::time::Duration;

mod common;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let node = NodeId::new(sel % 127 + 1).expect("1..=127");
    let mut c = SdoClient::with_max_transfer(node, Duration::from_millis(5), 128);
    let payload = vec![0xA5u8; usize::from(sel)];
    let start = |c: &mut SdoClient, t: Instant, k: usize| {
        let r = if (sel as usize + k) % 2 == 0 {
            c.start_upload(0x2000, k as u8, t)
        } else {
            c.start_download(0x2000, k as u8, &payload[..payload.len().min(128)], t)
        };
        assert!(r.is_ok(), "an idle client accepts a transfer");
    };
    let mut t = Instant::ZERO;
    let mut started = 0;
    start(&mut c, t, started);
    for f in common::frames(rest) {
        // Frames on the server's id of the chosen node reach the state machine.
        let f = can_protocol::Frame::new(can_protocol::node::sdo_tx_id(node), f.data())
            .unwrap_or(f);
        c.on_frame(&f, t);
        c.poll(t);
        while c.poll_transmit().is_some() {}
        if let Some(r) = c.take_result() {
            assert!(!c.is_busy());
            if r.is_ok() {
                assert!(c.data().len() <= 128);
            }
            started += 1;
            start(&mut c, t, started);
        }
        t = t + Duration::from_millis(1);
    }
    c.poll(t + Duration::from_millis(6));
    assert!(!c.is_busy(), "every transfer ends by its timeout");
});
