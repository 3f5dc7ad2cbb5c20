//! Logging set-up: `tracing` to journald under systemd, to stderr otherwise; the candump-format bus
//! log.
