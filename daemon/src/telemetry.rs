//! Telemetry: one format for the simulation and the daemon (schema with units), written at the full
//! cycle rate by a non-real-time thread from a preallocated queue.
