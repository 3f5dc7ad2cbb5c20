//! The operator interface: a Unix domain socket speaking line-delimited JSON, and the `clampd ctl`
//! client.
//!
//! One request per line, one reply per line, any number of requests per connection:
//!
//! ```text
//! → {"cmd":"status"}
//! ← {"ok":true,"status":{"state":"hold","cycle":81234,...}}
//! → {"cmd":"move_object","position":[0.5,0.0,0.3]}
//! ← {"ok":false,"error":{"kind":"out_of_range","message":"move of 0.212 m exceeds ctl.max_move_m = 0.05 m"}}
//! ```
//!
//! Requests: `status`, `clamp`, `release`, `hold`, `move_object` (`position` in m, optional `rpy`
//! in rad), `reset_fault`, `record` (`action`: `start` | `stop`). A malformed, unknown, oversized or
//! unauthorized request gets an error reply and changes nothing. Parsing is strict (`strict.rs`):
//! a repeated key, a key the command does not take, a missing key or a value of the wrong type is
//! refused with an [`ErrorCode`] naming the reason and a message naming the key.
//!
//! Access control is twofold: the socket file is owned by the configured group with the configured
//! mode (no access for others), and every connection's peer credentials (`SO_PEERCRED`) are checked
//! against the group (primary or supplementary), so a socket made reachable by mistake still only
//! serves the group. Root and the daemon's own user are always allowed.
//!
//! Connections are shared out per peer, with short idle and request timeouts and one slot kept for
//! a local admin; a refused client always reads its `busy` reply ([`ServerLimits`]).

mod client;
mod protocol;
mod server;
mod strict;

pub use client::{CtlClientError, request};
pub use protocol::{
    ErrorCode, ErrorKind, ErrorView, LoopView, NodeView, PoseView, RecordAction, Reply, Request,
    RtView, StatusView,
};
pub use server::{
    AccessPolicy, CtlError, CtlHandler, CtlServer, MAX_CONNECTIONS, PeerCred, ServerLimits,
    Unauthorized,
};
pub use strict::{COMMANDS, MAX_DEPTH};
