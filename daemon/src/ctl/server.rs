//! The ctl socket server: bind with owner group and mode, check peer credentials, read request
//! lines, hand them to a [`CtlHandler`], write reply lines.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use nix::sys::socket::{getsockopt, sockopt::PeerCredentials};

use super::protocol::{ErrorKind, Reply, Request};
use crate::config::CtlConfig;

/// Most connections served at once; more get a `busy` reply.
pub const MAX_CONNECTIONS: usize = 16;

/// A connection idle this long is closed.
const IDLE_TIMEOUT: Duration = Duration::from_secs(60);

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
        })
    }

    /// The socket path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Serves on a thread until `stop` is set; then removes the socket file. Each connection gets
    /// its own thread (at most [`MAX_CONNECTIONS`]).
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
        let active = Arc::new(AtomicUsize::new(0));
        let policy = Arc::new(self.policy.clone());
        while !stop.load(Ordering::Acquire) {
            match self.listener.accept() {
                Ok((stream, _)) => {
                    if active.load(Ordering::Acquire) >= MAX_CONNECTIONS {
                        let _ = refuse(
                            stream,
                            Reply::error(ErrorKind::Busy, "too many ctl connections"),
                        );
                        continue;
                    }
                    active.fetch_add(1, Ordering::AcqRel);
                    let conn = Connection {
                        handler: Arc::clone(&handler),
                        policy: Arc::clone(&policy),
                        stop: Arc::clone(&stop),
                        active: Arc::clone(&active),
                        max_request_bytes: self.max_request_bytes,
                    };
                    let spawned = std::thread::Builder::new()
                        .name("clampd-ctl-conn".to_owned())
                        .spawn(move || conn.run(stream));
                    if let Err(e) = spawned {
                        tracing::warn!(error = %e, "cannot spawn a ctl connection thread");
                        active.fetch_sub(1, Ordering::AcqRel);
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => {
                    tracing::warn!(error = %e, "ctl accept failed");
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        }
        let _ = std::fs::remove_file(&self.path);
    }
}

fn refuse(mut stream: UnixStream, reply: Reply) -> std::io::Result<()> {
    stream.set_write_timeout(Some(Duration::from_secs(1)))?;
    stream.write_all(reply.to_line().as_bytes())
}

struct Connection {
    handler: Arc<dyn CtlHandler>,
    policy: Arc<AccessPolicy>,
    stop: Arc<AtomicBool>,
    active: Arc<AtomicUsize>,
    max_request_bytes: usize,
}

impl Connection {
    fn run(self, stream: UnixStream) {
        if let Err(e) = self.serve(stream) {
            tracing::debug!(error = %e, "ctl connection ended with an error");
        }
        self.active.fetch_sub(1, Ordering::AcqRel);
    }

    fn serve(&self, stream: UnixStream) -> std::io::Result<()> {
        stream.set_nonblocking(false)?;
        let cred = PeerCred::of(&stream)?;
        if let Err(u) = self.policy.check_peer(cred) {
            tracing::warn!(
                uid = u.uid,
                gid = u.gid,
                pid = u.pid,
                "ctl: refused an unauthorized peer"
            );
            return refuse(stream, Reply::error(ErrorKind::Unauthorized, u.to_string()));
        }
        stream.set_read_timeout(Some(Duration::from_millis(250)))?;
        stream.set_write_timeout(Some(Duration::from_secs(5)))?;
        let mut writer = stream.try_clone()?;
        let mut reader = BufReader::new(stream);
        let mut line = Vec::with_capacity(256);
        let mut idle = Duration::ZERO;
        loop {
            if self.stop.load(Ordering::Acquire) {
                return Ok(());
            }
            let limit = self.max_request_bytes as u64 + 1;
            match (&mut reader)
                .take(limit - line.len() as u64)
                .read_until(b'\n', &mut line)
            {
                Ok(0) if line.is_empty() => return Ok(()), // peer closed
                Ok(_) => {}
                Err(e)
                    if e.kind() == std::io::ErrorKind::WouldBlock
                        || e.kind() == std::io::ErrorKind::TimedOut =>
                {
                    idle += Duration::from_millis(250);
                    if idle >= IDLE_TIMEOUT {
                        return Ok(());
                    }
                    continue;
                }
                Err(e) => return Err(e),
            }
            idle = Duration::ZERO;
            let complete = line.last() == Some(&b'\n');
            if !complete && line.len() as u64 >= limit {
                let reply = Reply::error(
                    ErrorKind::TooLarge,
                    format!(
                        "request longer than ctl.max_request_bytes = {}",
                        self.max_request_bytes
                    ),
                );
                writer.write_all(reply.to_line().as_bytes())?;
                return Ok(()); // the rest of the line cannot be resynchronised
            }
            if !complete {
                // EOF in the middle of a line: treat what we have as the last request.
                let eof_reply = self.reply_to(&line);
                writer.write_all(eof_reply.to_line().as_bytes())?;
                return Ok(());
            }
            let reply = self.reply_to(&line);
            writer.write_all(reply.to_line().as_bytes())?;
            line.clear();
        }
    }

    fn reply_to(&self, line: &[u8]) -> Reply {
        let Ok(text) = std::str::from_utf8(line) else {
            return Reply::error(ErrorKind::BadRequest, "request is not UTF-8");
        };
        match Request::parse(text) {
            Ok(req) => self.handler.handle(req),
            Err(reply) => reply,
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

    #[test]
    fn supplementary_groups_of_this_process_are_readable() {
        // Every process has a Groups: line (possibly empty); parsing it must not fail.
        let _ = supplementary_groups(std::process::id() as i32);
        assert!(supplementary_groups(-1).is_empty());
    }
}
