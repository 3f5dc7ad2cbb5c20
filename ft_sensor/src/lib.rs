//! Driver for the 6-axis wrist force/torque sensors on CAN: conversion to SI, bias, tool gravity
//! compensation, transformation to the pad's contact frame, and stale/saturated/NaN detection.
//!
//! Not yet implemented: see the project's CANopen and F/T sensor issue.
