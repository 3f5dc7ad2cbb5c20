//! The real-time loop: a dedicated thread on absolute deadlines, scheduling set-up, cycle statistics,
//! and the lock-free queues that carry events and telemetry off the real-time thread.
