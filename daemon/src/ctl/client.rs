//! The `clampd ctl` client: one request/reply exchange (the command line is
//! `crate::cli::clampd::CtlCommand`).

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use super::protocol::{Reply, Request};

/// Why a ctl exchange failed on the client side.
#[derive(Debug, thiserror::Error)]
pub enum CtlClientError {
    /// Cannot connect to the socket.
    #[error("cannot connect to {path}: {source} (is clampd running, and are you in its group?)")]
    Connect {
        /// The socket path.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The exchange failed.
    #[error("ctl exchange with {path} failed: {source}")]
    Io {
        /// The socket path.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The daemon's reply is not a reply.
    #[error("unreadable reply from clampd: {0}")]
    BadReply(String),
}

/// Sends one request to the socket at `path` and reads the reply.
pub fn request(path: &Path, req: &Request, timeout: Duration) -> Result<Reply, CtlClientError> {
    let stream = UnixStream::connect(path).map_err(|source| CtlClientError::Connect {
        path: path.to_owned(),
        source,
    })?;
    let io = |source| CtlClientError::Io {
        path: path.to_owned(),
        source,
    };
    stream.set_read_timeout(Some(timeout)).map_err(io)?;
    stream.set_write_timeout(Some(timeout)).map_err(io)?;
    // A refused connection (busy, unauthorized) has its reply waiting even if the daemon closed
    // before our request went out: on a failed write, read the reply before giving up.
    let written = (&stream).write_all(req.to_line().as_bytes());
    let mut line = String::new();
    let read = BufReader::new(&stream).read_line(&mut line);
    match (written, read) {
        (_, Ok(n)) if n > 0 => {}
        (Err(e), _) | (Ok(()), Err(e)) => return Err(io(e)),
        (Ok(()), Ok(_)) => {
            return Err(CtlClientError::BadReply(
                "the daemon closed the connection without a reply".to_owned(),
            ));
        }
    }
    serde_json::from_str(line.trim())
        .map_err(|e| CtlClientError::BadReply(format!("{e}: {line:?}")))
}
