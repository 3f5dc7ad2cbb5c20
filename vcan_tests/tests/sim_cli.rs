//! The command lines of `clampd-sim` and `clampd-emu`: every out-of-range, non-finite or
//! unparsable value and every unknown option is a usage error (exit 2) naming the option, before
//! anything runs; none panics or runs for ever. `--version`, help, completions and man pages.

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

fn run(bin: &str, args: &[&str]) -> std::process::Output {
    Command::new(bin).args(args).output().expect("run")
}

#[test]
fn unknown_options_and_bad_values_exit_2_on_every_simulation_binary() {
    let sim = env!("CARGO_BIN_EXE_clampd-sim");
    let emu = env!("CARGO_BIN_EXE_clampd-emu");
    for (bin, args, needle) in [
        (sim, &["--turbo"][..], "unexpected argument '--turbo'"),
        (sim, &["sweep", "--turbo"], "unexpected argument '--turbo'"),
        (sim, &["--pace", "0"], "invalid value '0' for '--pace <X>'"),
        (sim, &["--pace", "2000"], "[0.001, 1000]"),
        (sim, &["sweep", "--jobs", "0"], "'--jobs <N>'"),
        (sim, &["sweep", "--prior", "1", "--no-prior"], "--no-prior"),
        (sim, &["sweep", "--grid", "huge"], "unknown preset"),
        (emu, &["--turbo"], "unexpected argument '--turbo'"),
        (emu, &["--pace", "0.5"], "unexpected argument '--pace'"),
        (
            emu,
            &["--watch-from", "-1"],
            "invalid value '-1' for '--watch-from <S>'",
        ),
        (
            emu,
            &["--fault", "node4"],
            "invalid value 'node4' for '--fault <SPEC>'",
        ),
        // A fault is checked against the configuration once it is read: still exit 2.
        (
            emu,
            &["--fault", "kind=heartbeat_stop,node=99,at=1"],
            "--fault 1: node = 99",
        ),
        (emu, &["--watch-from", "nan"], "not finite"),
        (
            emu,
            &["--completions", "bash", "--vcan"],
            "cannot be used with",
        ),
    ] {
        let out = run(bin, args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bin} {args:?}: {stderr}");
        assert!(stderr.contains(needle), "{bin} {args:?}: {stderr}");
    }
}

#[test]
fn help_version_completions_and_man_pages_of_the_simulation_binaries() {
    let sim = env!("CARGO_BIN_EXE_clampd-sim");
    let emu = env!("CARGO_BIN_EXE_clampd-emu");
    let version = env!("CARGO_PKG_VERSION");
    for (bin, name) in [(sim, "clampd-sim"), (emu, "clampd-emu")] {
        let out = run(bin, &["--version"]);
        assert!(out.status.success());
        assert_eq!(
            String::from_utf8_lossy(&out.stdout),
            format!("{name} {version}\n")
        );
    }
    for (bin, args, needles) in [
        (
            sim,
            &["--help"][..],
            &["sweep", "--pace <X>", "--decimate <N>", "SCENARIO.toml"][..],
        ),
        (
            sim,
            &["sweep", "--help"],
            &[
                "--grid <small|full>",
                "--masses <LIST>",
                "--replot",
                "capacity",
            ],
        ),
        (
            emu,
            &["--help"],
            &["--fault <SPEC>", "--watch-from <S>", "kind=heartbeat_stop"],
        ),
    ] {
        let out = run(bin, args);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{args:?}");
        for n in needles {
            assert!(stdout.contains(n), "{args:?}: {n:?} not in {stdout}");
        }
    }
    // The completion scripts and man pages name the real subcommands and options.
    for (bin, names, pages) in [
        (
            sim,
            &[
                "sweep",
                "--pace",
                "--decimate",
                "--no-plots",
                "--masses",
                "--replot",
            ][..],
            &["clampd-sim", "clampd-sim-sweep"][..],
        ),
        (
            emu,
            &[
                "--vcan",
                "--fault",
                "--start-on-signal",
                "--watch-from",
                "--truth",
            ],
            &["clampd-emu"],
        ),
    ] {
        let out = run(bin, &["--completions", "bash"]);
        assert!(out.status.success());
        let bash = String::from_utf8_lossy(&out.stdout);
        for n in names {
            assert!(bash.contains(n), "{bin}: completion lacks {n}");
        }
        let dir = std::env::temp_dir().join(format!(
            "clampd_sim_cli_man_{}_{}",
            pages[0],
            std::process::id()
        ));
        let out = Command::new(bin)
            .arg("--man")
            .arg(&dir)
            .output()
            .expect("man");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let all: String = pages
            .iter()
            .map(|p| {
                let text = std::fs::read_to_string(dir.join(format!("{p}.1")))
                    .unwrap_or_else(|e| panic!("{p}.1: {e}"));
                assert!(text.contains(&format!(".TH {p} 1 ")), "{p}");
                text
            })
            .collect();
        for n in names.iter().filter(|n| n.starts_with("--")) {
            assert!(
                all.contains(&n.replace('-', "\\-")),
                "{bin}: man pages lack {n}"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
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
