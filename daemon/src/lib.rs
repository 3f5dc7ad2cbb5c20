//! clampd, the daemon: the cyclic engine (start-up, SYNC, PDO exchange, controller step) and the
//! real-time service around it.
//!
//! Not yet implemented: see the project's simulation and daemon issues.
