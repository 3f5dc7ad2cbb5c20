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

/// `clampd-sim SCENARIO --telemetry t.mcap` writes MCAP (by the extension), `t.csv` writes the CSV
/// with its sidecar; the simulation is deterministic, so both recordings of the same scenario hold
/// the same values column by column (non-finite values are `null`, read back as NaN, in MCAP).
#[test]
fn the_telemetry_format_follows_the_extension_and_both_hold_the_same_run() {
    let dir = std::env::temp_dir().join(format!("clampd-sim-cli-mcap-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let scenario = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/scenarios/push_box.toml"
    );
    let mut runs = Vec::new();
    for ext in ["csv", "mcap"] {
        let t = dir.join(format!("t.{ext}"));
        let out = Command::new(env!("CARGO_BIN_EXE_clampd-sim"))
            .arg(scenario)
            .arg("--telemetry")
            .arg(&t)
            .arg("--report")
            .arg(dir.join(format!("r_{ext}.json")))
            .args(["--decimate", "10"])
            .output()
            .expect("run clampd-sim");
        assert!(
            out.status.success(),
            "{ext}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        runs.push(clampd::telemetry::read_path(&t).expect("reads back"));
    }
    let bytes = std::fs::read(dir.join("t.mcap")).expect("mcap");
    assert!(clampd::telemetry::is_mcap(&bytes));
    assert!(
        clampd::telemetry::sidecar_path(&dir.join("t.csv")).is_file(),
        "the CSV has its sidecar"
    );
    let (csv, mcap) = (&runs[0], &runs[1]);
    assert!(csv.is_complete() && mcap.is_complete());
    assert_eq!(csv.schema(), mcap.schema());
    assert_eq!(csv.rows(), 1200, "12 s at 1 kHz, every 10th cycle");
    assert_eq!(mcap.rows(), csv.rows());
    assert_eq!(csv.metadata().extra, mcap.metadata().extra);
    assert_eq!(csv.events(), mcap.events());
    // `step_us` is the wall-clock step time: the one column that is not deterministic.
    for c in csv
        .schema()
        .columns()
        .iter()
        .filter(|c| c.name() != "step_us")
    {
        let (a, b) = (
            csv.require(c.name()).unwrap(),
            mcap.require(c.name()).unwrap(),
        );
        for (r, (x, y)) in a.iter().zip(b).enumerate() {
            let same = if x.is_finite() {
                // JSON numbers are read by serde_json: within an ulp of the CSV's exact parse.
                (x - y).abs() <= f64::EPSILON * x.abs()
            } else {
                y.is_nan()
            };
            assert!(same, "{} row {r}: csv {x}, mcap {y}", c.header());
        }
    }
    // The new columns carry the clamp: a pad force of the squeeze on both pads at the end.
    let fz = |run: &clampd::telemetry::Telemetry, side: &str| {
        let last = run.rows() - 1;
        ["fx", "fy", "fz"]
            .iter()
            .map(|a| run.require(&format!("wrench_{side}_{a}")).unwrap()[last].powi(2))
            .sum::<f64>()
            .sqrt()
    };
    assert!(fz(mcap, "left") > 5.0 && fz(mcap, "right") > 5.0);
    let _ = std::fs::remove_dir_all(&dir);
}
