//! clampd, the daemon: the cyclic engine (start-up, SYNC, PDO exchange, controller step) and the
//! real-time service around it (configuration, real-time loop, operator interface, faults, logs,
//! telemetry).

pub mod cli;
pub mod config;
pub mod ctl;
pub mod engine;
pub mod logging;
pub mod plot;
pub mod preflight;
pub mod rt;
pub mod service;
pub mod state;
pub mod telemetry;
