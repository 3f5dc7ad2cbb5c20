use super::*;
use crate::node::NodeId;
use crate::od::{Entry, ObjectDictionary, Value};
use crate::time::Instant;
use crate::{Error, Frame};
use std::time::Duration;

fn node() -> NodeId {
    NodeId::new(5).unwrap()
}

fn od() -> ObjectDictionary {
    let mut od = ObjectDictionary::new();
    od.insert(0x1000, 0, Entry::constant(Value::U32(0x0002_0192)));
    od.insert(
        0x1008,
        0,
        Entry::constant(Value::Str("clampd drive 5, rev A".into())),
    );
    od.insert(0x2000, 0, Entry::rw(Value::Domain(vec![0; 3])));
    od.insert(0x6060, 0, Entry::rw(Value::I8(0)));
    od.insert(0x607A, 0, Entry::rw(Value::I32(0)));
    od
}

/// Runs a transfer to completion, returning every frame exchanged (request, response, ...).
fn exchange(
    client: &mut SdoClient,
    server: &mut SdoServer,
    od: &mut ObjectDictionary,
) -> (Result<SdoDone, Error>, Vec<Frame>) {
    let mut log = Vec::new();
    let now = Instant::ZERO;
    for _ in 0..1000 {
        if let Some(r) = client.take_result() {
            // Let a final client abort go out.
            if let Some(f) = client.poll_transmit() {
                log.push(f);
                server.on_frame(&f, od, now);
            }
            return (r, log);
        }
        if let Some(req) = client.poll_transmit() {
            log.push(req);
            server.on_frame(&req, od, now);
            if let Some(resp) = server.poll_transmit() {
                log.push(resp);
                client.on_frame(&resp, now);
            }
        }
    }
    panic!("transfer did not finish");
}

#[test]
fn expedited_download_then_upload_round_trips_an_i32_in_two_frames_each() {
    let (mut c, mut s, mut od) = (
        SdoClient::new(node(), Duration::from_millis(100)),
        SdoServer::new(node(), Duration::from_millis(100)),
        od(),
    );
    c.start_download(0x607A, 0, &(-123456i32).to_le_bytes(), Instant::ZERO)
        .unwrap();
    let (r, log) = exchange(&mut c, &mut s, &mut od);
    assert_eq!(r.unwrap().kind, SdoDoneKind::Downloaded);
    assert_eq!(log.len(), 2);
    assert_eq!(log[0].id().raw(), 0x605);
    assert_eq!(log[0].data()[0], 0x23);
    assert_eq!(log[1].id().raw(), 0x585);
    assert_eq!(log[1].data(), &[0x60, 0x7A, 0x60, 0, 0, 0, 0, 0]);
    assert_eq!(od.get_i32(0x607A, 0), Some(-123456));
    c.start_upload(0x607A, 0, Instant::ZERO).unwrap();
    let (r, log) = exchange(&mut c, &mut s, &mut od);
    assert_eq!(r.unwrap().kind, SdoDoneKind::Uploaded { len: 4 });
    assert_eq!(log[1].data()[0], 0x43);
    assert_eq!(c.data(), &(-123456i32).to_le_bytes());
}

#[test]
fn one_byte_expedited_download_uses_command_0x2f() {
    let (mut c, mut s, mut od) = (
        SdoClient::new(node(), Duration::from_millis(100)),
        SdoServer::new(node(), Duration::from_millis(100)),
        od(),
    );
    c.start_download(0x6060, 0, &[8], Instant::ZERO).unwrap();
    let (r, log) = exchange(&mut c, &mut s, &mut od);
    assert!(r.is_ok());
    assert_eq!(log[0].data(), &[0x2F, 0x60, 0x60, 0, 8, 0, 0, 0]);
    assert_eq!(od.get_i8(0x6060, 0), Some(8));
}

#[test]
fn segmented_upload_of_a_string_alternates_the_toggle_and_ends_with_the_c_bit() {
    let (mut c, mut s, mut od) = (
        SdoClient::new(node(), Duration::from_millis(100)),
        SdoServer::new(node(), Duration::from_millis(100)),
        od(),
    );
    c.start_upload(0x1008, 0, Instant::ZERO).unwrap();
    let (r, log) = exchange(&mut c, &mut s, &mut od);
    let text = "clampd drive 5, rev A";
    assert_eq!(r.unwrap().kind, SdoDoneKind::Uploaded { len: text.len() });
    assert_eq!(c.data(), text.as_bytes());
    // Initiate response carries the size.
    assert_eq!(log[1].data()[0], 0x41);
    assert_eq!(log[1].data()[4], text.len() as u8);
    // 21 bytes = 3 segments of 7: requests 0x60, 0x70, 0x60; last response has c=1.
    let reqs: Vec<u8> = log.iter().skip(2).step_by(2).map(|f| f.data()[0]).collect();
    assert_eq!(reqs, vec![0x60, 0x70, 0x60]);
    let last = log.last().unwrap().data()[0];
    assert_eq!(last & 0x01, 1);
    assert_eq!(last & 0x10, 0);
}

#[test]
fn segmented_download_of_a_domain_stores_every_byte() {
    let (mut c, mut s, mut od) = (
        SdoClient::new(node(), Duration::from_millis(100)),
        SdoServer::new(node(), Duration::from_millis(100)),
        od(),
    );
    let payload: Vec<u8> = (0..30u8).collect();
    c.start_download(0x2000, 0, &payload, Instant::ZERO)
        .unwrap();
    let (r, log) = exchange(&mut c, &mut s, &mut od);
    assert!(r.is_ok(), "{r:?}");
    assert_eq!(od.get(0x2000, 0), Some(&Value::Domain(payload)));
    // init + 5 segments (7,7,7,7,2), each answered.
    assert_eq!(log.len(), 12);
    assert_eq!(log[0].data()[0], 0x21);
    assert_eq!(
        log[10].data()[0],
        (5 << 1) | 1,
        "last segment: n=5 unused, c=1"
    );
}

#[test]
fn reading_a_missing_object_gives_a_typed_abort_with_code_and_meaning() {
    let (mut c, mut s, mut od) = (
        SdoClient::new(node(), Duration::from_millis(100)),
        SdoServer::new(node(), Duration::from_millis(100)),
        od(),
    );
    c.start_upload(0x5555, 3, Instant::ZERO).unwrap();
    let (r, log) = exchange(&mut c, &mut s, &mut od);
    let e = r.unwrap_err();
    assert_eq!(
        e,
        Error::SdoAbort {
            node: node(),
            index: 0x5555,
            sub: 3,
            code: AbortCode::NO_OBJECT
        }
    );
    assert!(e.to_string().contains("0x06020000"));
    assert!(e.to_string().contains("object does not exist"));
    assert_eq!(log[1].data(), &[0x80, 0x55, 0x55, 3, 0, 0, 2, 6]);
}

#[test]
fn writing_a_constant_aborts_with_read_only() {
    let (mut c, mut s, mut od) = (
        SdoClient::new(node(), Duration::from_millis(100)),
        SdoServer::new(node(), Duration::from_millis(100)),
        od(),
    );
    c.start_download(0x1000, 0, &[1, 2, 3, 4], Instant::ZERO)
        .unwrap();
    let (r, _) = exchange(&mut c, &mut s, &mut od);
    assert!(matches!(
        r,
        Err(Error::SdoAbort {
            code: AbortCode::READ_ONLY,
            ..
        })
    ));
}

#[test]
fn silent_server_times_out_after_the_timeout_and_the_client_sends_an_abort() {
    let mut c = SdoClient::new(node(), Duration::from_millis(50));
    c.start_upload(0x1000, 0, Instant::from_millis(10)).unwrap();
    assert!(c.poll_transmit().is_some());
    c.poll(Instant::from_millis(59));
    assert!(c.take_result().is_none());
    c.poll(Instant::from_millis(60));
    assert_eq!(
        c.take_result(),
        Some(Err(Error::SdoTimeout {
            node: node(),
            index: 0x1000,
            sub: 0,
            timeout: Duration::from_millis(50)
        }))
    );
    let abort = c.poll_transmit().unwrap();
    assert_eq!(abort.data(), &[0x80, 0x00, 0x10, 0, 0, 0, 4, 5]);
    assert!(!c.is_busy());
}

#[test]
fn wrong_toggle_from_the_server_aborts_the_upload() {
    let mut c = SdoClient::new(node(), Duration::from_millis(50));
    c.start_upload(0x1008, 0, Instant::ZERO).unwrap();
    c.poll_transmit();
    let resp = |d: [u8; 8]| crate::Frame::new(crate::node::sdo_tx_id(node()), &d).unwrap();
    c.on_frame(&resp([0x41, 0x08, 0x10, 0, 20, 0, 0, 0]), Instant::ZERO);
    assert_eq!(c.poll_transmit().unwrap().data()[0], 0x60);
    // toggle bit set on the first segment: wrong.
    c.on_frame(&resp([0x10, 1, 2, 3, 4, 5, 6, 7]), Instant::ZERO);
    assert!(matches!(
        c.take_result(),
        Some(Err(Error::SdoAbort {
            code: AbortCode::TOGGLE_BIT,
            ..
        }))
    ));
    let abort = c.poll_transmit().unwrap();
    assert_eq!(abort.data()[0], 0x80);
}

#[test]
fn a_busy_client_refuses_a_second_transfer() {
    let mut c = SdoClient::new(node(), Duration::from_millis(50));
    c.start_upload(0x1000, 0, Instant::ZERO).unwrap();
    assert!(matches!(
        c.start_download(0x6060, 0, &[1], Instant::ZERO),
        Err(Error::SdoBusy { index: 0x1000, .. })
    ));
}

#[test]
fn server_aborts_unknown_command_specifiers_and_block_transfers() {
    let mut s = SdoServer::new(node(), Duration::from_millis(50));
    let mut od = od();
    let req = crate::Frame::new(
        crate::node::sdo_rx_id(node()),
        &[0xC0, 0, 0x10, 0, 0, 0, 0, 0],
    )
    .unwrap();
    s.on_frame(&req, &mut od, Instant::ZERO);
    let r = s.poll_transmit().unwrap();
    assert_eq!(r.data(), &[0x80, 0, 0x10, 0, 1, 0, 4, 5]);
}

#[test]
fn malformed_responses_do_not_keep_a_transfer_alive_past_its_timeout() {
    let mut c = SdoClient::new(node(), Duration::from_millis(20));
    c.start_upload(0x1008, 0, Instant::ZERO).unwrap();
    c.poll_transmit();
    let junk =
        crate::Frame::new(crate::node::sdo_tx_id(node()), &[0xE0, 1, 2, 3, 4, 5, 6, 7]).unwrap();
    for t in 0..20 {
        c.on_frame(&junk, Instant::from_millis(t));
        c.poll(Instant::from_millis(t));
    }
    c.poll(Instant::from_millis(20));
    assert!(matches!(
        c.take_result(),
        Some(Err(Error::SdoTimeout { .. }))
    ));
    assert_eq!(c.counters().malformed_sdo, 20);
}

#[test]
fn a_stale_initiate_response_for_another_object_is_unexpected_not_malformed() {
    let mut c = SdoClient::new(node(), Duration::from_millis(100));
    c.start_download(0x1800, 1, &[1, 2, 3, 4], Instant::ZERO)
        .unwrap();
    c.poll_transmit();
    // The answer to an earlier upload of 0x6041 (a start-up probe) arrives late.
    let stale = crate::Frame::new(
        crate::node::sdo_tx_id(node()),
        &[0x4B, 0x41, 0x60, 0, 0x37, 0x02, 0, 0],
    )
    .unwrap();
    c.on_frame(&stale, Instant::from_millis(1));
    assert_eq!(c.counters().unexpected_sdo, 1);
    assert_eq!(c.counters().malformed_sdo, 0);
    // The transfer in progress still completes with its own response.
    let ok = crate::Frame::new(
        crate::node::sdo_tx_id(node()),
        &[0x60, 0x00, 0x18, 1, 0, 0, 0, 0],
    )
    .unwrap();
    c.on_frame(&ok, Instant::from_millis(2));
    assert!(matches!(c.take_result(), Some(Ok(_))));
}

#[test]
fn an_optional_read_of_a_missing_object_is_skipped_and_a_plain_read_of_it_fails() {
    // A drive without 0x6062 answers the start-up probe's optional read with an abort: the
    // probe goes on (it used to be a plain read, whose abort fails the whole sequence).
    let run = |ops: Vec<SdoOp>| {
        let (mut c, mut s, mut od) = (
            SdoClient::new(node(), Duration::from_millis(100)),
            SdoServer::new(node(), Duration::from_millis(100)),
            od(),
        );
        let mut seq = SdoSequence::new(ops);
        for _ in 0..100 {
            match seq.step(&mut c, Instant::ZERO) {
                SequenceStatus::Running => {}
                done => return (done, seq),
            }
            while let Some(req) = c.poll_transmit() {
                s.on_frame(&req, &mut od, Instant::ZERO);
                while let Some(resp) = s.poll_transmit() {
                    c.on_frame(&resp, Instant::ZERO);
                }
            }
        }
        panic!("sequence did not finish");
    };
    let (st, seq) = run(vec![
        SdoOp::ReadOptional {
            index: 0x6062,
            sub: 0,
        },
        SdoOp::Read {
            index: 0x607A,
            sub: 0,
        },
    ]);
    assert!(matches!(st, SequenceStatus::Done), "{st:?}");
    assert_eq!(seq.read_value(0x6062, 0), None);
    assert_eq!(seq.read_value(0x607A, 0), Some(&[0u8, 0, 0, 0][..]));
    let (st, _) = run(vec![SdoOp::Read {
        index: 0x6062,
        sub: 0,
    }]);
    assert!(
        matches!(st, SequenceStatus::Failed(Error::SdoAbort { .. })),
        "{st:?}"
    );
}
