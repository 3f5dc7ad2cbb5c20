//! The cyclic engine: brings the drives and sensors to operation (NMT, SDO set-up of mappings and
//! mode, CiA 402 enable, sensor bias), then each cycle sends SYNC, gathers the PDOs until the
//! cycle's deadline, runs the controller step and sends the targets. The same code runs on the robot
//! (SocketCAN) and in the simulation (in-memory bus).
