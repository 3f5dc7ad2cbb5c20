//! The ctl socket server: bind with owner group and mode, check peer credentials, read request
//! lines, hand them to a [`CtlHandler`], write reply lines.

use std::collections::{HashMap, VecDeque};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::Shutdown;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nix::sys::socket::{getsockopt, sockopt::PeerCredentials};

use super::protocol::{ErrorCode, Reply, Request};
use crate::config::CtlConfig;

/// Most connections served at once, the admin slot included; more get a `busy` reply.
pub const MAX_CONNECTIONS: usize = 16;

/// How the server shares its connections and how long it waits for a peer: the `[ctl]` keys
/// ([`ServerLimits::from_config`], what [`CtlServer::bind`] uses); tests shorten or widen them.
///
/// A peer is identified by its `SO_PEERCRED` credentials at connect time. A new connection is
/// admitted to a shared slot if fewer than `max_connections − 1` shared slots are taken, its
/// process holds fewer than `max_per_pid` and its user fewer than `max_per_uid`. The last slot
/// is kept for a local admin (root or the daemon's own user), so an admin's `status` gets through
/// whatever the other peers hold. A refused connection gets its `busy` reply at once, then its
/// input is read and discarded for `linger` before the socket closes, so the client's request
/// write succeeds and the reply is there to read (closing on unread data would reset the
/// connection, and a write after the close would fail with EPIPE).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServerLimits {
    /// All connections at once, the admin slot included. Default [`MAX_CONNECTIONS`].
    pub max_connections: usize,
    /// Connections of one user (uid) in the shared slots. Default 8.
    pub max_per_uid: usize,
    /// Connections of one process (pid) in the shared slots. Default 4.
    pub max_per_pid: usize,
    /// A connection with no request line under way is closed after this. Default 5 s.
    pub idle_timeout: Duration,
    /// A started request line must end (newline) within this, else a `timeout` reply and the
    /// connection is closed. Default 1 s.
    pub request_timeout: Duration,
    /// How long a refused or closing connection's input is drained. Default 500 ms.
    pub linger: Duration,
}

impl Default for ServerLimits {
    fn default() -> Self {
        ServerLimits {
            max_connections: MAX_CONNECTIONS,
            max_per_uid: 8,
            max_per_pid: 4,
            idle_timeout: Duration::from_secs(5),
            request_timeout: Duration::from_secs(1),
            linger: Duration::from_millis(500),
        }
    }
}

impl ServerLimits {
    /// The limits of a validated `[ctl]` section (`ctl.max_connections`, `max_per_uid`,
    /// `max_per_pid`, `idle_timeout_s`, `request_timeout_s`, `linger_ms`).
    pub fn from_config(c: &CtlConfig) -> ServerLimits {
        let secs = |s: f64, fallback: Duration| Duration::try_from_secs_f64(s).unwrap_or(fallback);
        let d = ServerLimits::default();
        ServerLimits {
            max_connections: c.max_connections,
            max_per_uid: c.max_per_uid,
            max_per_pid: c.max_per_pid,
            idle_timeout: secs(c.idle_timeout_s, d.idle_timeout),
            request_timeout: secs(c.request_timeout_s, d.request_timeout),
            linger: Duration::from_millis(u64::from(c.linger_ms)),
        }
    }
}

/// Refused connections drained at once; beyond, the oldest is closed.
const MAX_LINGERING: usize = 64;

/// How often a connection thread wakes to check its timeouts and the stop flag.
const POLL: Duration = Duration::from_millis(50);

/// Serves requests. Implemented by the service (commands go to the real-time loop) and by tests.
pub trait CtlHandler: Send + Sync + 'static {
    /// Carries out one well-formed request from an authorized peer.
    fn handle(&self, request: Request) -> Reply;
}

/// Why the server could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum CtlError {
    /// The configured group does not exist.
    #[error("ctl.group = {group:?}: no such group")]
    NoSuchGroup {
        /// The group name.
        group: String,
    },
    /// Group lookup failed.
    #[error("ctl.group = {group:?}: cannot look it up: {source}")]
    GroupLookup {
        /// The group name.
        group: String,
        /// The error.
        source: nix::Error,
    },
    /// Something exists at the socket path that is not a socket.
    #[error("ctl.socket = {path}: exists and is not a socket; refusing to remove it")]
    NotASocket {
        /// The path.
        path: PathBuf,
    },
    /// A file system or socket operation failed.
    #[error("ctl.socket = {path}: cannot {what}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// What was attempted.
        what: &'static str,
        /// The error.
        source: std::io::Error,
    },
}

/// The credentials of a connected peer (`SO_PEERCRED`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PeerCred {
    /// Process id.
    pub pid: i32,
    /// User id.
    pub uid: u32,
    /// Primary group id.
    pub gid: u32,
}

impl PeerCred {
    /// The credentials of the process at the other end of `stream`.
    pub fn of(stream: &UnixStream) -> std::io::Result<PeerCred> {
        let c = getsockopt(stream, PeerCredentials).map_err(std::io::Error::from)?;
        Ok(PeerCred {
            pid: c.pid(),
            uid: c.uid(),
            gid: c.gid(),
        })
    }
}

/// A refused peer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("uid {uid} (gid {gid}, pid {pid}) is not in group {group} (gid {required_gid})")]
pub struct Unauthorized {
    /// Peer uid.
    pub uid: u32,
    /// Peer gid.
    pub gid: u32,
    /// Peer pid.
    pub pid: i32,
    /// The required group's name.
    pub group: String,
    /// The required group's id.
    pub required_gid: u32,
}

/// Who may connect: members of one group (primary or supplementary), root, and the daemon's
/// own user.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AccessPolicy {
    /// Group name (for messages).
    pub group: String,
    /// Group id.
    pub gid: u32,
    /// Users always allowed (root and the daemon's uid).
    pub always: Vec<u32>,
}

impl AccessPolicy {
    /// The policy for a group name, looked up in the group database.
    pub fn for_group(group: &str) -> Result<AccessPolicy, CtlError> {
        let g = nix::unistd::Group::from_name(group)
            .map_err(|source| CtlError::GroupLookup {
                group: group.to_owned(),
                source,
            })?
            .ok_or_else(|| CtlError::NoSuchGroup {
                group: group.to_owned(),
            })?;
        let me = nix::unistd::getuid().as_raw();
        Ok(AccessPolicy {
            group: group.to_owned(),
            gid: g.gid.as_raw(),
            always: if me == 0 { vec![0] } else { vec![0, me] },
        })
    }

    /// Checks a peer. `supplementary` gives the peer's supplementary groups (read from
    /// `/proc/<pid>/status` by [`AccessPolicy::check_peer`]).
    pub fn check(&self, cred: PeerCred, supplementary: &[u32]) -> Result<(), Unauthorized> {
        if self.always.contains(&cred.uid)
            || cred.gid == self.gid
            || supplementary.contains(&self.gid)
        {
            Ok(())
        } else {
            Err(Unauthorized {
                uid: cred.uid,
                gid: cred.gid,
                pid: cred.pid,
                group: self.group.clone(),
                required_gid: self.gid,
            })
        }
    }

    /// Checks a connected peer, including its supplementary groups.
    pub fn check_peer(&self, cred: PeerCred) -> Result<(), Unauthorized> {
        let groups = supplementary_groups(cred.pid);
        self.check(cred, &groups)
    }
}

/// The supplementary groups of a process (`Groups:` in `/proc/<pid>/status`); empty if unknown.
fn supplementary_groups(pid: i32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| l.strip_prefix("Groups:")).map(|g| {
                g.split_whitespace()
                    .filter_map(|x| x.parse().ok())
                    .collect()
            })
        })
        .unwrap_or_default()
}

/// The bound socket, before it serves.
#[derive(Debug)]
pub struct CtlServer {
    listener: UnixListener,
    path: PathBuf,
    policy: AccessPolicy,
    max_request_bytes: usize,
    limits: ServerLimits,
}

impl CtlServer {
    /// Binds the socket of `config`: removes a stale socket at the path, binds, sets the owner
    /// group and the mode. The directory must exist (systemd's `RuntimeDirectory=` or tmpfiles).
    pub fn bind(config: &CtlConfig) -> Result<CtlServer, CtlError> {
        let policy = AccessPolicy::for_group(&config.group)?;
        CtlServer::bind_with_policy(config, policy)
    }

    /// As [`CtlServer::bind`] with an explicit policy.
    pub fn bind_with_policy(
        config: &CtlConfig,
        policy: AccessPolicy,
    ) -> Result<CtlServer, CtlError> {
        let path = config.socket.clone();
        let io = |what: &'static str| {
            let path = path.clone();
            move |source| CtlError::Io { path, what, source }
        };
        match std::fs::symlink_metadata(&path) {
            Ok(m) if m.file_type().is_socket() => {
                std::fs::remove_file(&path).map_err(io("remove the stale socket"))?;
            }
            Ok(_) => return Err(CtlError::NotASocket { path }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io("inspect")(e)),
        }
        let listener = UnixListener::bind(&path).map_err(io("bind"))?;
        // Until chown/chmod are done the socket has the umask's mode; narrow it first.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(config.mode & 0o770))
            .map_err(io("chmod"))?;
        std::os::unix::fs::chown(&path, None, Some(policy.gid)).map_err(io("chown"))?;
        listener
            .set_nonblocking(true)
            .map_err(io("set non-blocking"))?;
        Ok(CtlServer {
            listener,
            path,
            policy,
            max_request_bytes: config.max_request_bytes,
            limits: ServerLimits::from_config(config),
        })
    }

    /// Replaces the connection limits and timeouts.
    pub fn with_limits(mut self, limits: ServerLimits) -> CtlServer {
        self.limits = limits;
        self
    }

    /// The socket path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Serves on a thread until `stop` is set; then removes the socket file. Each admitted
    /// connection gets its own thread (at most `max_connections`, see [`ServerLimits`]).
    pub fn spawn(
        self,
        handler: Arc<dyn CtlHandler>,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<JoinHandle<()>> {
        std::thread::Builder::new()
            .name("clampd-ctl".to_owned())
            .spawn(move || self.serve(handler, stop))
    }

    fn serve(self, handler: Arc<dyn CtlHandler>, stop: Arc<AtomicBool>) {
        let slots = Arc::new(Slots {
            limits: self.limits,
            admins: self.policy.always.clone(),
            table: Mutex::new(SlotTable::default()),
        });
        let policy = Arc::new(self.policy.clone());
        let mut lingering: VecDeque<Lingering> = VecDeque::new();
        while !stop.load(Ordering::Acquire) {
            let accepted = match self.listener.accept() {
                Ok((stream, _)) => {
                    self.admit(stream, &slots, &policy, &handler, &stop, &mut lingering);
                    true
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => false,
                Err(e) => {
                    tracing::warn!(error = %e, "ctl accept failed");
                    std::thread::sleep(Duration::from_millis(100));
                    false
                }
            };
            let now = Instant::now();
            lingering.retain_mut(|l| l.drain(now));
            if !accepted {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let _ = std::fs::remove_file(&self.path);
    }

    /// Checks the peer and its share of the slots; serves it on a thread or refuses it.
    fn admit(
        &self,
        stream: UnixStream,
        slots: &Arc<Slots>,
        policy: &Arc<AccessPolicy>,
        handler: &Arc<dyn CtlHandler>,
        stop: &Arc<AtomicBool>,
        lingering: &mut VecDeque<Lingering>,
    ) {
        let mut refuse = |stream: UnixStream, reply: Reply| {
            if lingering.len() >= MAX_LINGERING {
                lingering.pop_front();
            }
            if let Some(l) = Lingering::new(stream, &reply, self.limits.linger) {
                lingering.push_back(l);
            }
        };
        let cred = match PeerCred::of(&stream) {
            Ok(c) => c,
            Err(e) => {
                tracing::debug!(error = %e, "ctl: no peer credentials; closing");
                return;
            }
        };
        if let Err(u) = policy.check_peer(cred) {
            tracing::warn!(
                uid = u.uid,
                gid = u.gid,
                pid = u.pid,
                "ctl: refused an unauthorized peer"
            );
            refuse(stream, Reply::refusal(ErrorCode::NotInGroup, u.to_string()));
            return;
        }
        let slot = match Slots::take(slots, cred) {
            Ok(s) => s,
            Err(reply) => {
                tracing::debug!(
                    uid = cred.uid,
                    pid = cred.pid,
                    "ctl: busy, connection refused"
                );
                refuse(stream, reply);
                return;
            }
        };
        let conn = Connection {
            handler: Arc::clone(handler),
            stop: Arc::clone(stop),
            max_request_bytes: self.max_request_bytes,
            limits: self.limits,
            _slot: slot,
        };
        let spawned = std::thread::Builder::new()
            .name("clampd-ctl-conn".to_owned())
            .spawn(move || conn.run(stream));
        if let Err(e) = spawned {
            // The closure, its connection and its slot were dropped with the error.
            tracing::warn!(error = %e, "cannot spawn a ctl connection thread");
        }
    }
}

/// Who holds the connection slots.
#[derive(Debug, Default)]
struct SlotTable {
    shared: usize,
    admin_in_use: bool,
    per_uid: HashMap<u32, usize>,
    per_pid: HashMap<i32, usize>,
}

#[derive(Debug)]
struct Slots {
    limits: ServerLimits,
    admins: Vec<u32>,
    table: Mutex<SlotTable>,
}

/// A taken slot; dropping it frees the slot.
struct Slot {
    slots: Arc<Slots>,
    cred: PeerCred,
    admin: bool,
}

impl Slots {
    fn take(slots: &Arc<Slots>, cred: PeerCred) -> Result<Slot, Reply> {
        let l = slots.limits;
        let mut t = slots.table.lock().unwrap_or_else(PoisonError::into_inner);
        let by_uid = t.per_uid.get(&cred.uid).copied().unwrap_or(0);
        let by_pid = t.per_pid.get(&cred.pid).copied().unwrap_or(0);
        let peer_fits = by_uid < l.max_per_uid && by_pid < l.max_per_pid;
        let shared_free = t.shared < l.max_connections.saturating_sub(1);
        let admin = slots.admins.contains(&cred.uid);
        let use_admin_slot = if shared_free && peer_fits {
            false
        } else if admin && !t.admin_in_use && l.max_connections > 0 {
            true
        } else if !peer_fits {
            return Err(Reply::refusal(
                ErrorCode::TooManyFromPeer,
                format!(
                    "busy: pid {} has {by_pid} and uid {} has {by_uid} ctl connections open \
                     (at most {} per process, {} per user); close one and retry",
                    cred.pid, cred.uid, l.max_per_pid, l.max_per_uid
                ),
            ));
        } else {
            return Err(Reply::refusal(
                ErrorCode::TooManyConnections,
                format!(
                    "busy: all {} ctl connections are in use; retry shortly",
                    l.max_connections
                ),
            ));
        };
        if use_admin_slot {
            t.admin_in_use = true;
        } else {
            t.shared += 1;
            *t.per_uid.entry(cred.uid).or_default() += 1;
            *t.per_pid.entry(cred.pid).or_default() += 1;
        }
        Ok(Slot {
            slots: Arc::clone(slots),
            cred,
            admin: use_admin_slot,
        })
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut t = self
            .slots
            .table
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        if self.admin {
            t.admin_in_use = false;
            return;
        }
        t.shared = t.shared.saturating_sub(1);
        release(&mut t.per_uid, self.cred.uid);
        release(&mut t.per_pid, self.cred.pid);
    }
}

fn release<K: std::hash::Hash + Eq>(map: &mut HashMap<K, usize>, key: K) {
    if let Some(n) = map.get_mut(&key) {
        *n = n.saturating_sub(1);
        if *n == 0 {
            map.remove(&key);
        }
    }
}

/// A refused connection: its reply is written, its write side shut, and its input read and
/// thrown away until the client closes or the linger time is over.
struct Lingering {
    stream: UnixStream,
    until: Instant,
}

impl Lingering {
    fn new(stream: UnixStream, reply: &Reply, linger: Duration) -> Option<Lingering> {
        stream.set_nonblocking(true).ok()?;
        // A fresh socket's send buffer takes a reply line whole; a failure means the peer is gone.
        (&stream).write_all(reply.to_line().as_bytes()).ok()?;
        let _ = stream.shutdown(Shutdown::Write);
        Some(Lingering {
            stream,
            until: Instant::now() + linger,
        })
    }

    /// Reads what is there; false once the connection can be closed.
    fn drain(&mut self, now: Instant) -> bool {
        let mut buf = [0u8; 1024];
        loop {
            match (&self.stream).read(&mut buf) {
                Ok(0) => return false,
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return now < self.until,
                Err(_) => return false,
            }
        }
    }
}

/// Shuts the write side and drains the input for at most `linger` before the socket closes,
/// so a final reply is not lost to a connection reset.
fn close_gently(stream: &UnixStream, linger: Duration) {
    let _ = stream.shutdown(Shutdown::Write);
    let until = Instant::now() + linger;
    let mut buf = [0u8; 1024];
    while Instant::now() < until {
        match (&*stream).read(&mut buf) {
            Ok(0) => return,
            Ok(_) => {}
            Err(e)
                if e.kind() == std::io::ErrorKind::WouldBlock
                    || e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(_) => return,
        }
    }
}

struct Connection {
    handler: Arc<dyn CtlHandler>,
    stop: Arc<AtomicBool>,
    max_request_bytes: usize,
    limits: ServerLimits,
    _slot: Slot,
}

impl Connection {
    fn run(self, stream: UnixStream) {
        if let Err(e) = self.serve(&stream) {
            tracing::debug!(error = %e, "ctl connection ended with an error");
        }
    }

    fn serve(&self, stream: &UnixStream) -> std::io::Result<()> {
        stream.set_nonblocking(false)?;
        stream.set_read_timeout(Some(POLL))?;
        stream.set_write_timeout(Some(
            self.limits.request_timeout.max(Duration::from_secs(1)),
        ))?;
        let mut writer = stream;
        let mut reader = BufReader::new(stream);
        let mut line = Vec::with_capacity(256);
        let mut idle_since = Instant::now();
        let mut line_started: Option<Instant> = None;
        let limit = self.max_request_bytes as u64 + 1;
        loop {
            if self.stop.load(Ordering::Acquire) {
                return Ok(());
            }
            let read = (&mut reader)
                .take(limit - line.len() as u64)
                .read_until(b'\n', &mut line);
            let now = Instant::now();
            if !line.is_empty() && line_started.is_none() {
                line_started = Some(now);
            }
            match read {
                Ok(0) if line.is_empty() => return Ok(()), // peer closed
                Ok(_) => {}
                Err(e)
                    if e.kind() == std::io::ErrorKind::WouldBlock
                        || e.kind() == std::io::ErrorKind::TimedOut =>
                {
                    if let Some(t0) = line_started {
                        if now.duration_since(t0) >= self.limits.request_timeout {
                            let reply = Reply::refusal(
                                ErrorCode::RequestTimeout,
                                format!(
                                    "request line not complete {} ms after its first byte; closing",
                                    self.limits.request_timeout.as_millis()
                                ),
                            );
                            writer.write_all(reply.to_line().as_bytes())?;
                            close_gently(stream, self.limits.linger);
                            return Ok(());
                        }
                    } else if now.duration_since(idle_since) >= self.limits.idle_timeout {
                        return Ok(());
                    }
                    continue;
                }
                Err(e) => return Err(e),
            }
            let complete = line.last() == Some(&b'\n');
            if !complete && line.len() as u64 >= limit {
                let reply = Reply::refusal(
                    ErrorCode::LineTooLong,
                    format!(
                        "request longer than ctl.max_request_bytes = {}",
                        self.max_request_bytes
                    ),
                );
                writer.write_all(reply.to_line().as_bytes())?;
                close_gently(stream, self.limits.linger);
                return Ok(()); // the rest of the line cannot be resynchronised
            }
            let reply = match Request::parse_bytes(&line) {
                Ok(req) => self.handler.handle(req),
                Err(reply) => reply,
            };
            writer.write_all(reply.to_line().as_bytes())?;
            if !complete {
                // EOF in the middle of a line: what we had was the last request.
                return Ok(());
            }
            line.clear();
            line_started = None;
            idle_since = Instant::now();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy() -> AccessPolicy {
        AccessPolicy {
            group: "clampd".to_owned(),
            gid: 990,
            always: vec![0],
        }
    }

    #[test]
    fn only_group_members_and_root_are_authorized() {
        let p = policy();
        let cred = |uid, gid| PeerCred { pid: 1, uid, gid };
        assert!(p.check(cred(1000, 990), &[]).is_ok(), "primary group");
        assert!(
            p.check(cred(1000, 100), &[27, 990]).is_ok(),
            "supplementary"
        );
        assert!(p.check(cred(0, 0), &[]).is_ok(), "root");
        let err = p.check(cred(1000, 100), &[27]).expect_err("stranger");
        assert_eq!((err.uid, err.required_gid), (1000, 990));
        assert!(err.to_string().contains("not in group clampd"));
    }

    fn slots(limits: ServerLimits) -> Arc<Slots> {
        Arc::new(Slots {
            limits,
            admins: vec![0, 990],
            table: Mutex::new(SlotTable::default()),
        })
    }

    fn code(r: Result<Slot, Reply>) -> Option<ErrorCode> {
        r.err().and_then(|r| r.error).and_then(|e| e.code)
    }

    #[test]
    fn the_last_slot_is_kept_for_an_admin_and_freed_slots_are_reused() {
        let wide = ServerLimits {
            max_per_pid: 16,
            max_per_uid: 16,
            ..ServerLimits::default()
        };
        let s = slots(wide);
        let user = |pid| PeerCred {
            pid,
            uid: 1000,
            gid: 1000,
        };
        let mut held: Vec<Slot> = (1..=15)
            .map(|p| Slots::take(&s, user(p)).expect("shared"))
            .collect();
        assert_eq!(
            code(Slots::take(&s, user(99))),
            Some(ErrorCode::TooManyConnections)
        );
        let root = Slots::take(
            &s,
            PeerCred {
                pid: 50,
                uid: 0,
                gid: 0,
            },
        )
        .expect("the admin slot");
        assert!(root.admin);
        assert_eq!(
            code(Slots::take(
                &s,
                PeerCred {
                    pid: 51,
                    uid: 990,
                    gid: 990
                }
            )),
            Some(ErrorCode::TooManyConnections),
            "one admin slot"
        );
        held.pop();
        assert!(
            Slots::take(&s, user(99)).is_ok(),
            "a freed shared slot is reused"
        );
        drop(root);
        assert!(
            Slots::take(
                &s,
                PeerCred {
                    pid: 51,
                    uid: 990,
                    gid: 990
                }
            )
            .is_ok()
        );
    }

    #[test]
    fn one_process_and_one_user_get_only_their_share() {
        let s = slots(ServerLimits::default());
        let cred = |pid, uid| PeerCred {
            pid,
            uid,
            gid: 1000,
        };
        let _a: Vec<Slot> = (0..4)
            .map(|_| Slots::take(&s, cred(7, 1000)).expect("pid 7"))
            .collect();
        assert_eq!(
            code(Slots::take(&s, cred(7, 1000))),
            Some(ErrorCode::TooManyFromPeer)
        );
        let _b: Vec<Slot> = (8..12)
            .map(|p| Slots::take(&s, cred(p, 1000)).expect("uid 1000"))
            .collect();
        let refused = Slots::take(&s, cred(12, 1000))
            .err()
            .and_then(|r| r.error)
            .expect("refused");
        assert_eq!(refused.code, Some(ErrorCode::TooManyFromPeer));
        assert!(
            refused.message.contains("uid 1000 has 8"),
            "{}",
            refused.message
        );
        assert!(
            Slots::take(&s, cred(13, 1001)).is_ok(),
            "another user still gets in"
        );
        assert!(
            Slots::take(&s, cred(14, 0)).is_ok_and(|s| !s.admin),
            "root: a shared slot while one is free"
        );
    }

    #[test]
    fn supplementary_groups_of_this_process_are_readable() {
        // Every process has a Groups: line (possibly empty); parsing it must not fail.
        let _ = supplementary_groups(std::process::id() as i32);
        assert!(supplementary_groups(-1).is_empty());
    }
}
