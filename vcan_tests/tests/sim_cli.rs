//! `clampd-sim`'s numeric options: every out-of-range, non-finite or unparsable value is a usage
//! error (exit 2) naming the option, before anything runs; none panics or runs for ever.

use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn bad_pace_and_decimate_values_are_usage_errors() {
    for (opt, value) in [
        ("--pace", "0"),
        ("--pace", "-1"),
        ("--pace", "nan"),
        ("--pace", "inf"),
        ("--pace", "1e-300"),
        ("--pace", "1e-30"),
        ("--pace", "1e300"),
        ("--pace", ""),
        ("--decimate", "0"),
        ("--decimate", "-1"),
        ("--decimate", "1e9"),
        ("--decimate", "99999999999"),
    ] {
        let t = Instant::now();
        let out = Command::new(env!("CARGO_BIN_EXE_clampd-sim"))
            .args([opt, value, "--no-plots", "--out", "/nonexistent/out"])
            .output()
            .expect("run clampd-sim");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{opt} {value}: {stderr}");
        assert!(stderr.contains(opt), "{opt} {value}: {stderr}");
        assert!(!stderr.contains("panicked"), "{opt} {value}: {stderr}");
        assert!(t.elapsed() < Duration::from_secs(10), "{opt} {value}");
    }
}
