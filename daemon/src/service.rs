//! The service around the engine: start-up, signals, supervisor thread, sd_notify, shutdown.
