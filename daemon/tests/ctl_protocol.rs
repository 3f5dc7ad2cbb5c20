//! The ctl socket: line-delimited JSON request/reply, bad requests, oversized lines, the socket
//! file's group and mode, and peers outside the group (file mode and SO_PEERCRED).

use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::net::UnixStream;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use clampd::config::CtlConfig;
use clampd::ctl::{AccessPolicy, CtlHandler, CtlServer, ErrorKind, Reply, Request};

/// Records what reached it; refuses `hold` to show engine errors pass through.
#[derive(Default)]
struct Recording {
    seen: Mutex<Vec<Request>>,
}

impl CtlHandler for Recording {
    fn handle(&self, request: Request) -> Reply {
        let reply = match request {
            Request::Hold => Reply::error(ErrorKind::Refused, "hold refused by the test"),
            _ => Reply::ok(),
        };
        self.seen
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(request);
        reply
    }
}

impl Recording {
    fn count(&self) -> usize {
        self.seen.lock().unwrap_or_else(|e| e.into_inner()).len()
    }
}

/// A group other than the test's own (root), so the chown is visible: `daemon` on Debian.
fn socket_group() -> (String, u32) {
    for g in ["daemon", "bin", "root"] {
        if let Ok(p) = AccessPolicy::for_group(g) {
            return (g.to_owned(), p.gid);
        }
    }
    panic!("no usable group");
}

struct Server {
    dir: PathBuf,
    socket: PathBuf,
    handler: Arc<Recording>,
    stop: Arc<AtomicBool>,
    join: Option<std::thread::JoinHandle<()>>,
    gid: u32,
}

impl Server {
    fn start(tag: &str) -> Server {
        let dir = std::env::temp_dir().join(format!("clampd-ctl-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        let socket = dir.join("ctl.sock");
        let (group, gid) = socket_group();
        let cfg = CtlConfig {
            socket: socket.clone(),
            group,
            mode: 0o660,
            max_request_bytes: 1024,
            ..CtlConfig::default()
        };
        let server = CtlServer::bind(&cfg).expect("bind");
        let handler = Arc::new(Recording::default());
        let stop = Arc::new(AtomicBool::new(false));
        let h: Arc<dyn CtlHandler> = handler.clone();
        let join = server.spawn(h, Arc::clone(&stop)).expect("spawn");
        Server {
            dir,
            socket,
            handler,
            stop,
            join: Some(join),
            gid,
        }
    }

    fn connect(&self) -> (UnixStream, BufReader<UnixStream>) {
        let s = UnixStream::connect(&self.socket).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(5)))
            .expect("timeout");
        let r = BufReader::new(s.try_clone().expect("clone"));
        (s, r)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Release);
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn exchange(w: &mut UnixStream, r: &mut BufReader<UnixStream>, line: &str) -> Reply {
    w.write_all(line.as_bytes()).expect("write");
    w.write_all(b"\n").expect("write");
    let mut reply = String::new();
    r.read_line(&mut reply).expect("read reply");
    serde_json::from_str(reply.trim()).expect("reply is JSON")
}

fn kind(r: &Reply) -> Option<ErrorKind> {
    r.error.as_ref().map(|e| e.kind)
}

#[test]
fn the_socket_file_belongs_to_the_configured_group_with_the_configured_mode() {
    let s = Server::start("mode");
    let m = std::fs::metadata(&s.socket).expect("socket exists");
    assert_eq!(m.mode() & 0o777, 0o660);
    assert_eq!(m.gid(), s.gid);
    let path = s.socket.clone();
    drop(s);
    assert!(
        !path.exists(),
        "the socket is removed when the server stops"
    );
}

#[test]
fn requests_on_one_connection_get_one_reply_each_in_order() {
    let s = Server::start("order");
    let (mut w, mut r) = s.connect();
    assert!(exchange(&mut w, &mut r, r#"{"cmd":"clamp"}"#).ok);
    let refused = exchange(&mut w, &mut r, r#"{"cmd":"hold"}"#);
    assert!(!refused.ok);
    assert_eq!(kind(&refused), Some(ErrorKind::Refused));
    assert!(
        exchange(
            &mut w,
            &mut r,
            r#"{"cmd":"move_object","position":[0.5,0,0.3]}"#
        )
        .ok
    );
    assert!(exchange(&mut w, &mut r, r#"{"cmd":"record","action":"stop"}"#).ok);
    let seen = s.handler.seen.lock().expect("lock").clone();
    assert_eq!(
        seen,
        vec![
            Request::Clamp,
            Request::Hold,
            Request::MoveObject {
                position: [0.5, 0.0, 0.3],
                rpy: None
            },
            Request::Record {
                action: clampd::ctl::RecordAction::Stop
            },
        ]
    );
}

#[test]
fn malformed_requests_get_an_error_reply_and_reach_no_handler() {
    let s = Server::start("bad");
    let (mut w, mut r) = s.connect();
    for (line, expect) in [
        ("hello", ErrorKind::BadRequest),
        ("{}", ErrorKind::BadRequest),
        (r#"{"cmd":"self_destruct"}"#, ErrorKind::BadRequest),
        (r#"{"cmd":"clamp","force":1e3}"#, ErrorKind::BadRequest),
        (
            r#"{"cmd":"move_object","position":[1,2]}"#,
            ErrorKind::BadRequest,
        ),
        (
            r#"{"cmd":"move_object","position":[1,2,1e400]}"#,
            ErrorKind::OutOfRange,
        ),
        (r#"[1,2,3]"#, ErrorKind::BadRequest),
    ] {
        let reply = exchange(&mut w, &mut r, line);
        assert!(!reply.ok, "{line}");
        assert_eq!(kind(&reply), Some(expect), "{line}: {reply:?}");
    }
    // The connection survives bad requests.
    assert!(exchange(&mut w, &mut r, r#"{"cmd":"status"}"#).ok);
    assert_eq!(s.handler.count(), 1);
}

#[test]
fn an_oversized_request_is_refused_and_the_connection_closed() {
    let s = Server::start("big");
    let (mut w, mut r) = s.connect();
    let long = format!(r#"{{"cmd":"clamp","pad":"{}"}}"#, "x".repeat(4000));
    let reply = exchange(&mut w, &mut r, &long);
    assert_eq!(kind(&reply), Some(ErrorKind::TooLarge));
    let mut rest = String::new();
    let n = r.read_line(&mut rest).unwrap_or(0);
    assert_eq!(n, 0, "connection closed after an oversized line");
    assert_eq!(s.handler.count(), 0);
}

/// A copy of the `clampd` binary that any user can execute (the build directory may sit below a
/// directory other users cannot traverse).
fn public_clampd(dir: &std::path::Path) -> PathBuf {
    let p = dir.join("clampd");
    std::fs::copy(env!("CARGO_BIN_EXE_clampd"), &p).expect("copy clampd");
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    p
}

/// Runs `clampd ctl status` against the socket as another user.
fn ctl_as(
    bin: &std::path::Path,
    socket: &std::path::Path,
    uid: u32,
    gid: u32,
) -> std::process::Output {
    std::process::Command::new(bin)
        .args(["ctl", "--socket", socket.to_str().expect("utf-8"), "status"])
        .uid(uid)
        .gid(gid)
        .output()
        .expect("spawn clampd ctl as another user")
}

#[test]
fn peers_outside_the_group_are_refused_by_file_mode_and_by_peer_credentials() {
    if !nix::unistd::getuid().is_root() {
        println!("skipped: needs root to run a client as another user");
        return;
    }
    let s = Server::start("peer");
    let bin = public_clampd(&s.dir);
    const NOBODY: u32 = 65534;

    // 1. Mode 0660, owner root, group `daemon`: nobody cannot even connect.
    let out = ctl_as(&bin, &s.socket, NOBODY, NOBODY);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("Permission denied"), "{stderr}");

    // 2. A misconfigured, world-writable socket: nobody connects, but SO_PEERCRED refuses it.
    std::fs::set_permissions(&s.socket, std::fs::Permissions::from_mode(0o666)).expect("chmod");
    let out = ctl_as(&bin, &s.socket, NOBODY, NOBODY);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("Unauthorized"), "{stderr}");
    assert!(stderr.contains(&format!("uid {NOBODY}")), "{stderr}");
    assert_eq!(
        s.handler.count(),
        0,
        "no request of a stranger reached the handler"
    );

    // 3. A member of the group (primary gid) is served.
    let out = ctl_as(&bin, &s.socket, NOBODY, s.gid);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(s.handler.count(), 1);
}

#[test]
fn a_request_with_a_repeated_key_is_refused_and_reaches_no_handler() {
    // Issue 21: `{"cmd":"status","cmd":"clamp"}` executed the last value (hold → approach).
    let s = Server::start("dup");
    let (mut w, mut r) = s.connect();
    for line in [
        r#"{"cmd":"status","cmd":"clamp"}"#,
        r#"{"cmd":"hold","c\u006dd":"clamp"}"#,
    ] {
        let reply = exchange(&mut w, &mut r, line);
        assert_eq!(
            kind(&reply),
            Some(ErrorKind::BadRequest),
            "{line}: {reply:?}"
        );
        let msg = reply.error.map(|e| e.message).unwrap_or_default();
        assert!(msg.contains("\"cmd\""), "the message names the key: {msg}");
    }
    assert_eq!(s.handler.count(), 0, "nothing reached the engine");
}

/// `clampd ctl status` run as its own process (another pid; uid/gid as given, or the test's own).
fn ctl_status(
    bin: &std::path::Path,
    socket: &std::path::Path,
    as_user: Option<(u32, u32)>,
) -> (std::process::Output, Duration) {
    let mut cmd = std::process::Command::new(bin);
    cmd.args(["ctl", "--socket", socket.to_str().expect("utf-8"), "status"]);
    if let Some((uid, gid)) = as_user {
        cmd.uid(uid).gid(gid);
    }
    // Another test's copy of the binary may still be open for writing in a child forked
    // meanwhile (ETXTBSY): retry the spawn.
    for _ in 0..100 {
        let t0 = std::time::Instant::now();
        match cmd.output() {
            Ok(out) => return (out, t0.elapsed()),
            Err(e) if e.kind() == std::io::ErrorKind::ExecutableFileBusy => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => panic!("spawn clampd ctl: {e}"),
        }
    }
    panic!("clampd ctl: executable busy for 2 s")
}

#[test]
fn fifteen_silent_clients_and_a_half_request_do_not_lock_the_operator_out() {
    // Issue 21: with 15 silent connections and one half-written request the operator's
    // `clampd ctl status` was first served after 62 s.
    let s = Server::start("lockout");
    let mut hogs = Vec::new();
    for _ in 0..15 {
        hogs.push(UnixStream::connect(&s.socket).expect("connect"));
    }
    let mut half = UnixStream::connect(&s.socket).expect("connect");
    half.write_all(br#"{"cmd":"sta"#).expect("half a request");
    hogs.push(half);
    std::thread::sleep(Duration::from_millis(200));
    let bin = public_clampd(&s.dir);
    let (out, took) = ctl_status(&bin, &s.socket, None);
    println!("root operator served after {took:?}");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(took < Duration::from_secs(3), "served after {took:?}");
    if nix::unistd::getuid().is_root() {
        // A group member who is not an admin (nobody, primary group = the socket's group).
        let (out, took) = ctl_status(&bin, &s.socket, Some((65534, s.gid)));
        println!("group member served after {took:?}");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(took < Duration::from_secs(3), "served after {took:?}");
    }
    assert_eq!(
        s.handler.count(),
        if nix::unistd::getuid().is_root() {
            2
        } else {
            1
        }
    );
    drop(hogs);
}

#[test]
fn clients_beyond_the_limit_read_a_busy_reply_never_a_broken_pipe() {
    // Issue 21: beyond 16 connections clients got EPIPE instead of `busy`. Each of 20 clients
    // connects, waits 100 ms (the server has accepted and refused it by then), writes a request
    // and reads a reply; all stay connected until every one has its reply.
    let s = Server::start("busy");
    let mut clients = Vec::new();
    for _ in 0..20 {
        let c = UnixStream::connect(&s.socket).expect("connect");
        c.set_read_timeout(Some(Duration::from_secs(5)))
            .expect("timeout");
        clients.push(c);
    }
    std::thread::sleep(Duration::from_millis(100));
    let (mut ok, mut busy) = (0, 0);
    for (i, c) in clients.iter_mut().enumerate() {
        c.write_all(b"{\"cmd\":\"status\"}\n")
            .unwrap_or_else(|e| panic!("client {i}: write failed: {e}"));
    }
    for (i, c) in clients.iter().enumerate() {
        let mut line = String::new();
        BufReader::new(c)
            .read_line(&mut line)
            .unwrap_or_else(|e| panic!("client {i}: read failed: {e}"));
        let reply: Reply = serde_json::from_str(line.trim())
            .unwrap_or_else(|e| panic!("client {i}: {e}: {line:?}"));
        match kind(&reply) {
            None => ok += 1,
            Some(ErrorKind::Busy) => busy += 1,
            other => panic!("client {i}: {other:?}"),
        }
    }
    println!("{ok} served, {busy} busy");
    assert_eq!(ok + busy, 20);
    assert!(busy >= 4, "20 connections at once exceed the limit");
    assert!(ok >= 1);
}
