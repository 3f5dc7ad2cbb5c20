//! The ctl bad-input corpus (`tests/corpus/ctl/cases.toml`, issue 21): every case is sent on a
//! fresh connection to a real `CtlServer` over its Unix socket; the reply must be the one the case
//! names (`ok`, or kind + code + a piece of the message), and no refused case may reach the handler.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use clampd::config::CtlConfig;
use clampd::ctl::{AccessPolicy, CtlHandler, CtlServer, ErrorCode, ErrorKind, Reply, Request};
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Corpus {
    case: Vec<Case>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    name: String,
    request: Option<String>,
    request_hex: Option<String>,
    #[serde(default)]
    pad: usize,
    #[serde(default = "yes")]
    newline: bool,
    #[serde(default)]
    ok: bool,
    kind: Option<ErrorKind>,
    code: Option<ErrorCode>,
    message: Option<String>,
}

fn yes() -> bool {
    true
}

impl Case {
    fn bytes(&self) -> Vec<u8> {
        let mut b = match (&self.request, &self.request_hex) {
            (Some(text), None) => text.as_bytes().to_vec(),
            (None, Some(hex)) => (0..hex.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
                .collect(),
            _ => panic!("{}: exactly one of request, request_hex", self.name),
        };
        b.extend(std::iter::repeat_n(b' ', self.pad));
        if self.newline {
            b.push(b'\n');
        }
        b
    }
}

/// Says `ok` to everything and counts what reached it.
#[derive(Default)]
struct Counting {
    seen: AtomicUsize,
}

impl CtlHandler for Counting {
    fn handle(&self, _request: Request) -> Reply {
        self.seen.fetch_add(1, Ordering::AcqRel);
        Reply::ok()
    }
}

fn corpus_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/corpus/ctl/cases.toml")
}

#[test]
fn every_ctl_corpus_case_gets_its_named_reply_and_no_refused_case_reaches_the_engine() {
    let text = std::fs::read_to_string(corpus_path()).expect("corpus");
    let corpus: Corpus = toml::from_str(&text).expect("corpus parses");
    assert!(corpus.case.len() >= 30, "{} cases", corpus.case.len());

    let dir = std::env::temp_dir().join(format!("clampd-ctl-corpus-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    let socket = dir.join("ctl.sock");
    let me = nix::unistd::getgid().as_raw();
    let cfg = CtlConfig {
        socket: socket.clone(),
        max_request_bytes: 1024,
        ..CtlConfig::default()
    };
    let policy = AccessPolicy {
        group: "test".to_owned(),
        gid: me,
        always: vec![0, nix::unistd::getuid().as_raw()],
    };
    let server = CtlServer::bind_with_policy(&cfg, policy).expect("bind");
    let handler = Arc::new(Counting::default());
    let stop = Arc::new(AtomicBool::new(false));
    let h: Arc<dyn CtlHandler> = handler.clone();
    let join = server.spawn(h, Arc::clone(&stop)).expect("spawn");

    let mut failures = Vec::new();
    let mut expected_ok = 0;
    for case in &corpus.case {
        let mut s = UnixStream::connect(&socket).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(5)))
            .expect("timeout");
        s.write_all(&case.bytes()).expect("write");
        if !case.newline {
            s.shutdown(std::net::Shutdown::Write).expect("shutdown");
        }
        let mut line = String::new();
        if let Err(e) = BufReader::new(&s).read_line(&mut line) {
            failures.push(format!("{}: no reply: {e}", case.name));
            continue;
        }
        let reply: Reply = match serde_json::from_str(line.trim()) {
            Ok(r) => r,
            Err(e) => {
                failures.push(format!("{}: unreadable reply {line:?}: {e}", case.name));
                continue;
            }
        };
        if line.len() > 400 {
            failures.push(format!("{}: a {}-byte reply", case.name, line.len()));
        }
        if case.ok {
            expected_ok += 1;
            if !reply.ok {
                failures.push(format!("{}: expected ok, got {reply:?}", case.name));
            }
            continue;
        }
        let Some(e) = reply.error.as_ref().filter(|_| !reply.ok) else {
            failures.push(format!("{}: expected an error, got {reply:?}", case.name));
            continue;
        };
        let want_kind = case
            .kind
            .unwrap_or_else(|| panic!("{}: no kind", case.name));
        if e.kind != want_kind || e.code != case.code {
            failures.push(format!(
                "{}: expected {want_kind:?}/{:?}, got {:?}/{:?}: {}",
                case.name, case.code, e.kind, e.code, e.message
            ));
        } else if let Some(piece) = &case.message
            && !e.message.contains(piece.as_str())
        {
            failures.push(format!(
                "{}: message {:?} lacks {piece:?}",
                case.name, e.message
            ));
        }
    }
    stop.store(true, Ordering::Release);
    let _ = join.join();
    let _ = std::fs::remove_dir_all(&dir);
    println!(
        "{} ctl corpus cases, {} failures",
        corpus.case.len(),
        failures.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert_eq!(
        handler.seen.load(Ordering::Acquire),
        expected_ok,
        "only the ok cases reached the handler"
    );
}
