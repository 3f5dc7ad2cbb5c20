//! The emulated robot (arm and contact physics behind 14 CiA 402 drives and two F/T sensors) and the
//! vcan hardware-in-the-loop harness.
//!
//! Not yet implemented: see the project's emulator and HIL issues.
