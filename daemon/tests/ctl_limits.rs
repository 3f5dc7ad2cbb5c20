//! The ctl socket's connection limits and timeouts over real Unix sockets: silent and half-written
//! connections lose their slots within the idle and request timeouts, a refused client always reads
//! its `busy` reply, and one process cannot take every slot.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use clampd::config::CtlConfig;
use clampd::ctl::{
    AccessPolicy, CtlHandler, CtlServer, ErrorCode, ErrorKind, Reply, Request, ServerLimits,
};

struct Always;

impl CtlHandler for Always {
    fn handle(&self, _request: Request) -> Reply {
        Reply::ok()
    }
}

struct Server {
    dir: PathBuf,
    socket: PathBuf,
    stop: Arc<AtomicBool>,
    join: Option<JoinHandle<()>>,
}

impl Server {
    fn start(tag: &str, limits: ServerLimits) -> Server {
        Server::start_with(tag, CtlConfig::default(), Some(limits))
    }

    /// The server with `base`'s `[ctl]` keys (socket replaced), and `limits` over them if given.
    fn start_with(tag: &str, base: CtlConfig, limits: Option<ServerLimits>) -> Server {
        let dir = std::env::temp_dir().join(format!("clampd-limits-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        let socket = dir.join("ctl.sock");
        let cfg = CtlConfig {
            socket: socket.clone(),
            ..base
        };
        let policy = AccessPolicy {
            group: "test".to_owned(),
            gid: nix::unistd::getgid().as_raw(),
            always: vec![0, nix::unistd::getuid().as_raw()],
        };
        let mut server = CtlServer::bind_with_policy(&cfg, policy).expect("bind");
        if let Some(l) = limits {
            server = server.with_limits(l);
        }
        let stop = Arc::new(AtomicBool::new(false));
        let join = server
            .spawn(Arc::new(Always), Arc::clone(&stop))
            .expect("spawn");
        Server {
            dir,
            socket,
            stop,
            join: Some(join),
        }
    }

    fn connect(&self) -> UnixStream {
        let s = UnixStream::connect(&self.socket).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(10)))
            .expect("timeout");
        s
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn read_reply(s: &UnixStream) -> std::io::Result<Option<Reply>> {
    let mut line = String::new();
    let n = BufReader::new(s).read_line(&mut line)?;
    Ok((n > 0).then(|| serde_json::from_str(line.trim()).expect("reply is JSON")))
}

fn status(s: &Server) -> std::io::Result<Option<Reply>> {
    let mut c = s.connect();
    c.write_all(b"{\"cmd\":\"status\"}\n")?;
    read_reply(&c)
}

/// Short timeouts so the test runs in a few seconds; limits wide enough that this one process
/// could hold every slot. Upper bounds below leave 2 s for scheduling on a loaded machine: they
/// tell "closed by the timeout" from "held until the peer goes" (the 60 s of issue 21).
const SLACK: Duration = Duration::from_secs(2);

fn short(max_per_pid: usize) -> ServerLimits {
    ServerLimits {
        max_per_pid,
        max_per_uid: 64,
        idle_timeout: Duration::from_millis(600),
        request_timeout: Duration::from_millis(300),
        linger: Duration::from_millis(300),
        ..ServerLimits::default()
    }
}

#[test]
fn an_idle_connection_is_closed_after_the_idle_timeout_and_a_half_request_gets_a_timeout_reply() {
    let s = Server::start("timeouts", short(16));
    let limits = short(16);
    let t0 = Instant::now();
    let idle = s.connect();
    let mut half = s.connect();
    half.write_all(br#"{"cmd":"sta"#).expect("write");
    let reply = read_reply(&half).expect("read").expect("a reply");
    let t_half = t0.elapsed();
    let e = reply.error.expect("an error");
    assert_eq!(
        (e.kind, e.code),
        (ErrorKind::Timeout, Some(ErrorCode::RequestTimeout))
    );
    println!("half request answered `timeout` after {t_half:?}");
    assert!(t_half >= limits.request_timeout, "{t_half:?}");
    assert!(t_half < limits.request_timeout + SLACK, "{t_half:?}");

    let mut buf = [0u8; 16];
    let n = (&idle).read(&mut buf).expect("EOF, not a reset");
    let t_idle = t0.elapsed();
    println!("idle connection closed after {t_idle:?}");
    assert_eq!(n, 0, "closed without an unsolicited reply");
    assert!(t_idle >= limits.idle_timeout, "{t_idle:?}");
    assert!(t_idle < limits.idle_timeout + SLACK, "{t_idle:?}");

    // A slow writer (a byte every 100 ms) cannot keep a line open past the request timeout.
    let mut slow = s.connect();
    let t1 = Instant::now();
    let mut answered = None;
    for b in br#"{"cmd":"status"}"#.iter() {
        if slow.write_all(&[*b]).is_err() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
        slow.set_nonblocking(true).expect("nb");
        let mut line = [0u8; 512];
        if let Ok(n) = (&slow).read(&mut line)
            && n > 0
        {
            answered = Some((
                t1.elapsed(),
                String::from_utf8_lossy(&line[..n]).into_owned(),
            ));
            break;
        }
        slow.set_nonblocking(false).expect("blocking");
    }
    let (t_slow, text) = answered.expect("the slow line was cut off");
    println!("slow writer cut off after {t_slow:?}");
    assert!(text.contains("request_timeout"), "{text}");
    assert!(t_slow < limits.request_timeout + SLACK, "{t_slow:?}");
}

#[test]
fn every_slot_held_by_silent_clients_frees_within_the_idle_timeout() {
    // 15 silent clients and one half request hold all 16 slots (this process is root or the
    // service user, so the 16th takes the admin slot): a client retrying every 50 ms is refused
    // with `busy` until the timeouts free the slots, and is served within idle_timeout + 1 s
    // (issue 21: 62 s, with the old 60 s idle timeout and no request timeout).
    let limits = short(16);
    let s = Server::start("hogs", limits);
    let mut hogs: Vec<UnixStream> = (0..15).map(|_| s.connect()).collect();
    let mut half = s.connect();
    half.write_all(br#"{"cmd":"sta"#).expect("write");
    hogs.push(half);
    std::thread::sleep(Duration::from_millis(100));
    let t0 = Instant::now();
    let mut busy = 0;
    let served = loop {
        match status(&s).expect("every attempt reads a reply") {
            Some(r) if r.ok => break t0.elapsed(),
            Some(r) => {
                assert_eq!(r.error.map(|e| e.kind), Some(ErrorKind::Busy));
                busy += 1;
            }
            None => panic!("closed without a reply"),
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "never served");
        std::thread::sleep(Duration::from_millis(50));
    };
    println!("served after {served:?} ({busy} busy replies first)");
    assert!(busy > 0, "the slots were full at first");
    assert!(served < limits.idle_timeout + SLACK, "{served:?}");
    drop(hogs);
}

#[test]
fn one_process_holds_at_most_its_share_and_every_refused_client_reads_busy() {
    // Default limits: 4 shared slots per process, then the admin slot (this process is root or
    // the service user), then `busy` naming the process.
    let s = Server::start("share", ServerLimits::default());
    let conns: Vec<UnixStream> = (0..20).map(|_| s.connect()).collect();
    std::thread::sleep(Duration::from_millis(100));
    let (mut ok, mut from_peer) = (0, 0);
    for (i, c) in conns.iter().enumerate() {
        // Written after the server refused: the write succeeds (the socket is still open, being
        // drained) and the reply is there to read: never EPIPE or ECONNRESET.
        (&*c)
            .write_all(b"{\"cmd\":\"status\"}\n")
            .unwrap_or_else(|e| panic!("client {i}: write: {e}"));
    }
    for (i, c) in conns.iter().enumerate() {
        let r = read_reply(c)
            .unwrap_or_else(|e| panic!("client {i}: read: {e}"))
            .unwrap_or_else(|| panic!("client {i}: no reply"));
        if r.ok {
            ok += 1;
            continue;
        }
        let e = r.error.expect("error");
        assert_eq!(e.kind, ErrorKind::Busy, "client {i}: {}", e.message);
        assert_eq!(
            e.code,
            Some(ErrorCode::TooManyFromPeer),
            "client {i}: {}",
            e.message
        );
        assert!(
            e.message.contains(&format!("pid {}", std::process::id())),
            "{}",
            e.message
        );
        from_peer += 1;
    }
    println!("{ok} served, {from_peer} refused as too many from this process");
    assert_eq!((ok, from_peer), (5, 15), "4 shared slots + the admin slot");
}

#[test]
fn the_connection_limits_are_the_ctl_keys_of_the_configuration() {
    // ctl.max_per_pid = 2 (and max_per_uid 2, max_connections 4) instead of the default 4: this
    // process gets 2 shared slots and the admin slot, the other 17 of 20 read `busy`.
    let cfg = CtlConfig {
        max_connections: 4,
        max_per_uid: 2,
        max_per_pid: 2,
        ..CtlConfig::default()
    };
    let s = Server::start_with("keys", cfg, None);
    let conns: Vec<UnixStream> = (0..20).map(|_| s.connect()).collect();
    std::thread::sleep(Duration::from_millis(100));
    for c in &conns {
        (&*c).write_all(b"{\"cmd\":\"status\"}\n").expect("write");
    }
    let (mut ok, mut busy) = (0, 0);
    for (i, c) in conns.iter().enumerate() {
        let r = read_reply(c)
            .unwrap_or_else(|e| panic!("client {i}: read: {e}"))
            .unwrap_or_else(|| panic!("client {i}: no reply"));
        if r.ok {
            ok += 1;
        } else {
            assert_eq!(r.error.expect("error").kind, ErrorKind::Busy, "client {i}");
            busy += 1;
        }
    }
    assert_eq!(
        (ok, busy),
        (3, 17),
        "2 shared slots per process + the admin slot"
    );
}

#[test]
fn clampd_ctl_reports_busy_as_the_daemon_s_reply() {
    // `ctl::request` (the `clampd ctl` client) gets the `busy` reply, not an I/O error.
    let limits = ServerLimits {
        linger: Duration::from_millis(50),
        ..ServerLimits::default()
    };
    let s = Server::start("late", limits);
    let held: Vec<UnixStream> = (0..5).map(|_| s.connect()).collect();
    std::thread::sleep(Duration::from_millis(100));
    let r = clampd::ctl::request(&s.socket, &Request::Status, Duration::from_secs(2))
        .expect("a reply, not an I/O error");
    assert_eq!(r.error.map(|e| e.kind), Some(ErrorKind::Busy));
    drop(held);
}
