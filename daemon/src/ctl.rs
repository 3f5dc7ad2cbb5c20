//! The operator interface: a Unix domain socket speaking line-delimited JSON, and the `clampd ctl`
//! client.
