//! Byte-level interop with a third-party CANopen stack: frames recorded from the Python
//! `canopen` 2.4.1 package (its SDO client and server on a python-can virtual bus, see
//! `tests/interop/record_sdo.py`) replayed against this crate's SDO server and client.

use can_protocol::node::{sdo_rx_id, sdo_tx_id};
use can_protocol::od::{Entry, ObjectDictionary, Value};
use can_protocol::sdo::{SdoDoneKind, SdoServer};
use can_protocol::{AbortCode, CanId, Error, Frame, Instant, NodeId, SdoClient};
use std::time::Duration;

const VECTORS: &str = include_str!("interop/sdo_vectors.txt");

#[derive(Debug)]
struct Case {
    name: String,
    upload: bool,
    index: u16,
    sub: u8,
    value: Vec<u8>,
    frames: Vec<Frame>,
    outcome: Result<Vec<u8>, u32>,
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len() / 2)
        .map(|i| u8::from_str_radix(&s[2 * i..2 * i + 2], 16).unwrap())
        .collect()
}

fn parse() -> Vec<Case> {
    let mut cases: Vec<Case> = Vec::new();
    for line in VECTORS.lines() {
        if let Some(h) = line.strip_prefix("# ") {
            let p: Vec<&str> = h.split_whitespace().collect();
            cases.push(Case {
                name: p[0].into(),
                upload: p[1] == "upload",
                index: u16::from_str_radix(p[2], 16).unwrap(),
                sub: u8::from_str_radix(p[3], 16).unwrap(),
                value: p.get(4).map(|v| hex(v)).unwrap_or_default(),
                frames: Vec::new(),
                outcome: Ok(Vec::new()),
            });
        } else if let Some(r) = line.strip_prefix("= ") {
            let c = cases.last_mut().unwrap();
            let mut it = r.split_whitespace();
            c.outcome = match it.next() {
                Some("ok") => Ok(it.next().map(hex).unwrap_or_default()),
                _ => Err(u32::from_str_radix(it.next().unwrap(), 16).unwrap()),
            };
        } else if let Some((id, data)) = line.split_once('#') {
            let id = u16::from_str_radix(id, 16).unwrap();
            // Only the SDO channel of node 5 (the Python LocalNode also sends heartbeats).
            if id == 0x605 || id == 0x585 {
                let f = Frame::new(CanId::new(id).unwrap(), &hex(data)).unwrap();
                cases.last_mut().unwrap().frames.push(f);
            }
        }
    }
    cases
}

fn node() -> NodeId {
    NodeId::new(5).unwrap()
}

/// The same dictionary as `build_od()` in record_sdo.py.
fn od() -> ObjectDictionary {
    let mut od = ObjectDictionary::new();
    od.insert(0x1000, 0, Entry::ro(Value::U32(0x0002_0192)));
    od.insert(
        0x1008,
        0,
        Entry::constant(Value::Str("clampd interop drive".into())),
    );
    od.insert(0x1017, 0, Entry::rw(Value::U16(100)));
    od.insert(0x6060, 0, Entry::rw(Value::I8(0)));
    od.insert(0x607A, 0, Entry::rw(Value::I32(0)));
    od.insert(0x2001, 0, Entry::rw(Value::Str(String::new())));
    od
}

#[test]
fn vectors_cover_expedited_segmented_and_abort_in_both_directions() {
    let cases = parse();
    assert_eq!(cases.len(), 10);
    let seg_up = cases
        .iter()
        .find(|c| c.name == "segmented_upload_string")
        .unwrap();
    assert_eq!(seg_up.frames.len(), 8);
    assert!(cases.iter().any(|c| c.outcome == Err(0x0602_0000)));
    assert!(cases.iter().any(|c| !c.upload && c.value.len() > 4));
}

#[test]
fn our_server_answers_python_canopen_client_requests_byte_for_byte() {
    let mut server = SdoServer::new(node(), Duration::from_secs(1));
    let mut od = od();
    for c in parse() {
        let mut expected = None;
        for f in &c.frames {
            if f.id() == sdo_rx_id(node()) {
                assert!(expected.is_none(), "{}: request without response", c.name);
                server.on_frame(f, &mut od, Instant::ZERO);
                expected = Some(server.poll_transmit());
            } else {
                assert_eq!(f.id(), sdo_tx_id(node()));
                let ours = expected.take().flatten();
                assert_eq!(ours.as_ref(), Some(f), "{}: response differs", c.name);
            }
        }
    }
    assert_eq!(od.get(0x607A, 0), Some(&Value::I32(-123456)));
    assert_eq!(
        od.get(0x2001, 0),
        Some(&Value::Str("hello clampd, segmented!".into()))
    );
}

#[test]
fn our_client_sends_python_canopen_requests_byte_for_byte_and_reads_its_responses() {
    for c in parse() {
        let mut client = SdoClient::new(node(), Duration::from_secs(1));
        if c.upload {
            client.start_upload(c.index, c.sub, Instant::ZERO).unwrap();
        } else {
            client
                .start_download(c.index, c.sub, &c.value, Instant::ZERO)
                .unwrap();
        }
        for f in &c.frames {
            if f.id() == sdo_rx_id(node()) {
                let ours = client.poll_transmit();
                assert_eq!(ours.as_ref(), Some(f), "{}: request differs", c.name);
            } else {
                client.on_frame(f, Instant::ZERO);
            }
        }
        assert_eq!(client.poll_transmit(), None, "{}: extra request", c.name);
        let r = client.take_result().expect("transfer finished");
        match (&c.outcome, r) {
            (Ok(data), Ok(done)) => {
                if c.upload {
                    assert_eq!(done.kind, SdoDoneKind::Uploaded { len: data.len() });
                    assert_eq!(client.data(), &data[..], "{}", c.name);
                } else {
                    assert_eq!(done.kind, SdoDoneKind::Downloaded);
                }
            }
            (
                Err(code),
                Err(Error::SdoAbort {
                    code: got, index, ..
                }),
            ) => {
                assert_eq!(got, AbortCode(*code), "{}", c.name);
                assert_eq!(index, c.index);
            }
            (want, got) => panic!("{}: expected {want:?}, got {got:?}", c.name),
        }
    }
}
