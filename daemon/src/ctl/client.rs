//! The `clampd ctl` client: argument parsing and one request/reply exchange.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use super::protocol::{RecordAction, Reply, Request};

/// Why a ctl exchange failed on the client side.
#[derive(Debug, thiserror::Error)]
pub enum CtlClientError {
    /// The command line is not a ctl command.
    #[error("{0}")]
    Usage(String),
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

/// Usage text of `clampd ctl`.
pub const CTL_USAGE: &str = "usage: clampd ctl [--config F | --socket S] \
<status | clamp | release | hold | move-object X Y Z [ROLL PITCH YAW] | tare-object | expect-load KG | squeeze optimized|constant | reset-fault | record start|stop>";

fn number(s: &str, what: &str) -> Result<f64, CtlClientError> {
    let v: f64 = s
        .parse()
        .map_err(|_| CtlClientError::Usage(format!("{what} = {s:?} is not a number")))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(CtlClientError::Usage(format!(
            "{what} = {s:?} is not finite"
        )))
    }
}

/// Parses the words after `clampd ctl` (without the options) into a request.
pub fn parse_ctl_args(words: &[String]) -> Result<Request, CtlClientError> {
    let w: Vec<&str> = words.iter().map(String::as_str).collect();
    let usage = |msg: &str| CtlClientError::Usage(format!("{msg}\n{CTL_USAGE}"));
    match w.as_slice() {
        ["status"] => Ok(Request::Status),
        ["clamp"] => Ok(Request::Clamp),
        ["release"] => Ok(Request::Release),
        ["hold"] => Ok(Request::Hold),
        ["reset-fault"] => Ok(Request::ResetFault),
        ["tare-object"] => Ok(Request::TareObject),
        ["expect-load", kg] => Ok(Request::ExpectLoad {
            mass_kg: number(kg, "expect-load KG")?,
        }),
        ["expect-load", ..] => Err(usage(
            "expect-load takes the object's mass in kg (0 clears it)",
        )),
        ["squeeze", "optimized"] => Ok(Request::SetSqueeze {
            mode: control::config::ForceMode::Optimized,
        }),
        ["squeeze", "constant"] => Ok(Request::SetSqueeze {
            mode: control::config::ForceMode::Constant,
        }),
        ["squeeze", ..] => Err(usage("squeeze takes optimized (eq. 9) or constant")),
        ["record", "start"] => Ok(Request::Record {
            action: RecordAction::Start,
        }),
        ["record", "stop"] => Ok(Request::Record {
            action: RecordAction::Stop,
        }),
        ["move-object", rest @ ..] if rest.len() == 3 || rest.len() == 6 => {
            let names = ["x", "y", "z", "roll", "pitch", "yaw"];
            let mut v = [0.0; 6];
            for (i, s) in rest.iter().enumerate() {
                v[i] = number(s, names[i])?;
            }
            Ok(Request::MoveObject {
                position: [v[0], v[1], v[2]],
                rpy: (rest.len() == 6).then_some([v[3], v[4], v[5]]),
            })
        }
        ["move-object", ..] => Err(usage(
            "move-object takes X Y Z (m) and optionally ROLL PITCH YAW (rad)",
        )),
        ["record", ..] => Err(usage("record takes start or stop")),
        [] => Err(usage("missing ctl command")),
        [other, ..] => Err(usage(&format!("unknown ctl command {other:?}"))),
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn words(s: &str) -> Vec<String> {
        s.split_whitespace().map(str::to_owned).collect()
    }

    #[test]
    fn command_lines_map_to_requests() {
        assert_eq!(parse_ctl_args(&words("status")).ok(), Some(Request::Status));
        assert_eq!(
            parse_ctl_args(&words("move-object 0.5 0 0.3")).ok(),
            Some(Request::MoveObject {
                position: [0.5, 0.0, 0.3],
                rpy: None
            })
        );
        assert_eq!(
            parse_ctl_args(&words("move-object 0.5 0 0.3 0 0 0.1")).ok(),
            Some(Request::MoveObject {
                position: [0.5, 0.0, 0.3],
                rpy: Some([0.0, 0.0, 0.1])
            })
        );
        assert_eq!(
            parse_ctl_args(&words("squeeze constant")).ok(),
            Some(Request::SetSqueeze {
                mode: control::config::ForceMode::Constant
            })
        );
        assert_eq!(
            parse_ctl_args(&words("record stop")).ok(),
            Some(Request::Record {
                action: RecordAction::Stop
            })
        );
    }

    #[test]
    fn bad_command_lines_are_usage_errors_naming_the_problem() {
        for (line, needle) in [
            ("", "missing"),
            ("fly", "\"fly\""),
            ("move-object 1 2", "X Y Z"),
            ("move-object 1 2 nan", "not finite"),
            ("move-object 1 2 abc", "z = \"abc\""),
            ("record pause", "start or stop"),
            ("squeeze hard", "optimized (eq. 9) or constant"),
        ] {
            let e = parse_ctl_args(&words(line)).expect_err(line);
            assert!(e.to_string().contains(needle), "{line}: {e}");
        }
    }
}
