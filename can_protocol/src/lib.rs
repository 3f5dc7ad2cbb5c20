//! CANopen (CiA 301) master and device side, the CiA 402 drive profile, and the CAN transports
//! (SocketCAN and an in-memory bus) that clampd talks to its 14 joint drives and two F/T sensors over.
//!
//! Not yet implemented: see the project's CANopen issue.
