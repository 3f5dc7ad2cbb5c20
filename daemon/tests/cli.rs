//! The `clampd` and `clampd-plot` command lines: check-config, run (a missing CAN interface and
//! bad options fail clearly, naming them), ctl errors, usage errors exit 2, `--version`,
//! per-subcommand help, the completion scripts and man pages.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn clampd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_clampd"))
        .args(args)
        .env_remove("NOTIFY_SOCKET")
        .env_remove("JOURNAL_STREAM")
        .output()
        .expect("run clampd")
}

/// The example configuration with the repository's URDF and a socket in `dir`.
fn local_config(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(common::repo_root().join("config/clampd.toml"))
        .expect("example")
        .replace(
            "urdf = \"/etc/clampd/robot/dual_arm.urdf\"",
            &format!(
                "urdf = \"{}\"",
                common::repo_root()
                    .join("config/robot/dual_arm.urdf")
                    .display()
            ),
        )
        .replace(
            "socket = \"/run/clampd/ctl.sock\"",
            &format!("socket = \"{}\"", dir.join("ctl.sock").display()),
        )
        .replace("group = \"clampd\"", "group = \"root\"")
        .replace(
            "dir = \"/var/lib/clampd/telemetry\"",
            &format!("dir = \"{}\"", dir.join("telemetry").display()),
        )
        .replacen("interface = \"can0\"", "interface = \"can9\"", 1)
        .replace(
            "device = \"devices/",
            &format!(
                "device = \"{}/",
                common::repo_root().join("config/devices").display()
            ),
        );
    let p = dir.join("clampd.toml");
    std::fs::write(&p, text).expect("write config");
    p
}

#[test]
fn check_config_accepts_the_example_and_prints_the_resolved_configuration() {
    let dir = common::temp_dir("cli", "check-ok");
    let cfg = local_config(&dir);
    let out = clampd(&["check-config", "--config", cfg.to_str().expect("utf-8")]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("valid"), "{stdout}");
    assert_eq!(stdout.matches("[[joint]]").count(), 14);
    assert!(stdout.contains("heartbeat_timeout_ms = 100"));
    // The bus-load table of can_protocol's calculator: all 8 buses, each under the budget.
    assert!(
        stdout.contains("Worst-case bus load at 1000 Hz (budget 70 %)"),
        "{stdout}"
    );
    for i in 0..8 {
        assert!(
            stdout.contains(&format!("# | can{i} | 1000 kbit/s")),
            "{stdout}"
        );
    }
    // The example itself (URDF under /etc) passes with --skip-files.
    let example = common::repo_root().join("config/clampd.toml");
    let out = clampd(&[
        "check-config",
        "--config",
        example.to_str().expect("utf-8"),
        "--skip-files",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Every joint of the example names its EDS: no warning. Without one, the joint is named.
    let warning = "names no device description";
    assert!(!String::from_utf8_lossy(&out.stderr).contains(warning));
    let text = std::fs::read_to_string(&cfg).expect("read");
    let i = text.find("device = ").expect("a device key");
    let end = i + text[i..].find('\n').expect("line end") + 1;
    std::fs::write(&cfg, format!("{}{}", &text[..i], &text[end..])).expect("write");
    let out = clampd(&["check-config", "--config", cfg.to_str().expect("utf-8")]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert_eq!(stderr.matches(warning).count(), 1, "{stderr}");
    assert!(
        stderr.contains("warning: joint left_j1 names no device description"),
        "{stderr}"
    );
}

#[test]
fn check_config_exits_2_and_names_the_key_of_a_bad_value() {
    let dir = common::temp_dir("cli", "check-bad");
    let cfg = local_config(&dir);
    let text =
        std::fs::read_to_string(&cfg)
            .expect("read")
            .replacen("priority = 80", "priority = 0", 1);
    std::fs::write(&cfg, text).expect("write");
    let out = clampd(&["check-config", "--config", cfg.to_str().expect("utf-8")]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("rt.priority = 0"), "{stderr}");
    let out = clampd(&["check-config", "--config", "/nonexistent/clampd.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/clampd.toml"));
}

#[test]
fn run_fails_clearly_naming_the_bus_when_a_can_interface_is_missing() {
    let dir = common::temp_dir("cli", "run");
    let cfg = local_config(&dir);
    let t = Instant::now();
    let out = clampd(&[
        "run",
        "--config",
        cfg.to_str().expect("utf-8"),
        "--pace",
        "0.1",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    // No interface `can9` exists on any test machine: start-up stops at the first bus and names it.
    assert!(stderr.contains("bus can0 (interface can9)"), "{stderr}");
    assert!(t.elapsed() < Duration::from_secs(20));
    // Nothing was left behind: no socket was opened.
    assert!(!dir.join("ctl.sock").exists());
}

#[test]
fn run_refuses_a_bad_pace_and_unknown_options() {
    let dir = common::temp_dir("cli", "pace");
    let cfg = local_config(&dir);
    let out = clampd(&[
        "run",
        "--config",
        cfg.to_str().expect("utf-8"),
        "--pace",
        "2",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2));
    // clap names the option and the value, the value type the range.
    assert!(
        stderr.contains("invalid value '2' for '--pace <X>'") && stderr.contains("(0, 1]"),
        "{stderr}"
    );
    // Issue 21: `--pace 1e-30` panicked (exit 101) converting the period. Every out-of-range,
    // non-finite or unparsable pace is a usage error naming the option, before any bus is touched.
    for pace in [
        "1e-30", "1e-300", "1e-5", "0", "-0", "-1", "nan", "inf", "-inf", "1e308", "1.0001", "",
        "0x1", "1,5",
    ] {
        let out = clampd(&[
            "run",
            "--config",
            cfg.to_str().expect("utf-8"),
            "--pace",
            pace,
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "--pace {pace}: {stderr}");
        assert!(stderr.contains("--pace"), "--pace {pace}: {stderr}");
        assert!(!stderr.contains("panicked"), "--pace {pace}: {stderr}");
    }
    for args in [
        &["run", "--turbo"][..],
        &["--turbo"],
        &["check-config", "--turbo"],
        &["ctl", "--turbo", "status"],
        &["ctl", "status", "--turbo"],
    ] {
        let out = clampd(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.contains("unexpected argument '--turbo'"),
            "{args:?}: {stderr}"
        );
    }
    // --pace belongs to run.
    let out = clampd(&["--pace", "0.5", "check-config"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--pace is an option of `clampd run`"));
}

#[test]
fn ctl_reports_usage_errors_and_an_absent_daemon() {
    let out = clampd(&["ctl", "--socket", "/nonexistent/ctl.sock", "fly"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unrecognized subcommand 'fly'"));
    let out = clampd(&["ctl", "--socket", "/nonexistent/ctl.sock", "status"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("cannot connect to /nonexistent/ctl.sock"),
        "{stderr}"
    );
}

#[test]
fn logs_go_to_stderr_with_the_start_up_sequence_and_fall_back_from_an_absent_journal() {
    use std::os::unix::fs::MetadataExt;
    let dir = common::temp_dir("cli", "journal");
    let cfg = local_config(&dir);
    // Plain stderr: the start-up sequence is logged before the engine refuses.
    let out = clampd(&["run", "--config", cfg.to_str().expect("utf-8")]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    for line in ["clampd starting", "engine start-up"] {
        assert!(stderr.contains(line), "{line:?} not in {stderr}");
    }
    // Under systemd (JOURNAL_STREAM names our stderr) without a journal: warn and use stderr.
    let log = dir.join("stderr.log");
    let file = std::fs::File::create(&log).expect("stderr file");
    let m = file.metadata().expect("metadata");
    let status = Command::new(env!("CARGO_BIN_EXE_clampd"))
        .args(["run", "--config", cfg.to_str().expect("utf-8")])
        .env("JOURNAL_STREAM", format!("{}:{}", m.dev(), m.ino()))
        .env_remove("NOTIFY_SOCKET")
        .stderr(file)
        .status()
        .expect("run clampd");
    assert_eq!(status.code(), Some(1));
    let text = std::fs::read_to_string(&log).expect("read stderr");
    if Path::new("/run/systemd/journal/socket").exists() {
        println!("journald present: the logs went to the journal");
    } else {
        assert!(
            text.contains("logging to stderr instead of journald"),
            "{text}"
        );
        assert!(text.contains("engine start-up"), "{text}");
    }
    assert!(text.contains("interface can9"), "{text}");
}

/// Issue 21 item 7: a missing `ctl.group` made `clampd run` fail 13 s in, after NMT, SDO, enable
/// and tare (then a restart loop). `clampd run` now runs check-config's checks first: it exits 2
/// naming the key before the engine start-up, and check-config refuses the same file.
#[test]
fn run_and_check_config_refuse_a_missing_group_before_the_engine_starts() {
    let dir = common::temp_dir("cli", "group");
    let cfg = local_config(&dir);
    let text = std::fs::read_to_string(&cfg)
        .expect("read")
        .replace("group = \"root\"", "group = \"no_such_group_clampd\"");
    std::fs::write(&cfg, text).expect("write");
    let out = clampd(&["check-config", "--config", cfg.to_str().expect("utf-8")]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("ctl.group = \"no_such_group_clampd\""),
        "{stderr}"
    );
    let t = Instant::now();
    let out = clampd(&[
        "run",
        "--config",
        cfg.to_str().expect("utf-8"),
        "--pace",
        "0.1",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("ctl.group = \"no_such_group_clampd\""),
        "{stderr}"
    );
    assert!(!stderr.contains("engine start-up"), "{stderr}");
    assert!(t.elapsed() < Duration::from_secs(5));
}

/// Issue 21 item 5: `logging.level = "inof"` passed check-config and silenced every log line.
#[test]
fn a_misspelt_log_level_is_refused_naming_the_key() {
    let dir = common::temp_dir("cli", "level");
    let cfg = local_config(&dir);
    let text = std::fs::read_to_string(&cfg)
        .expect("read")
        .replace("level = \"info\"", "level = \"inof\"");
    std::fs::write(&cfg, text).expect("write");
    for cmd in ["check-config", "run"] {
        let out = clampd(&[cmd, "--config", cfg.to_str().expect("utf-8")]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd}: {stderr}");
        assert!(
            stderr.contains("logging.level = \"inof\""),
            "{cmd}: {stderr}"
        );
    }
}

/// Issue 21 item 12: a 50 MB junk line gave a 100 MB error message; the file is refused by its
/// size, and a junk line within the size bound is quoted truncated.
#[test]
fn a_huge_junk_file_gets_a_short_error() {
    let dir = common::temp_dir("cli", "junk");
    let big = dir.join("big.toml");
    std::fs::write(&big, "x".repeat(50 << 20)).expect("write");
    let small = dir.join("small.toml");
    std::fs::write(&small, format!("urdf = \"{}\"\n", "y".repeat(500_000))).expect("write");
    let junk = dir.join("junk.toml");
    std::fs::write(&junk, "z".repeat(900_000)).expect("write");
    for (file, needle) in [
        (&big, "larger than the 1048576 bytes"),
        (&small, "truncated"),
        (&junk, "truncated"),
    ] {
        let out = clampd(&["check-config", "--config", file.to_str().expect("utf-8")]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{stderr:.300}");
        assert!(stderr.len() < 8192, "{} bytes of error", stderr.len());
        assert!(stderr.contains(needle), "{stderr}");
    }
}

fn plot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_clampd-plot"))
        .args(args)
        .output()
        .expect("run clampd-plot")
}

#[test]
fn clampd_plot_usage_errors_exit_2_naming_the_option_and_the_value() {
    for (args, needle) in [
        (
            &["run.csv", "--out", "x", "--size", "10x10"][..],
            "invalid value '10x10' for '--size <WxH>'",
        ),
        (
            &["run.csv", "--out", "x", "--size", "-640x480"],
            "'-640x480'",
        ),
        (
            &["run.csv", "--out", "x", "--bogus"],
            "unexpected argument '--bogus'",
        ),
        // clampd-plot has no pace.
        (
            &["run.csv", "--out", "x", "--pace", "0.5"],
            "unexpected argument '--pace'",
        ),
        (&["run.csv"], "--out <DIR>"),
        (&["--out", "figs"], "<FILE>..."),
    ] {
        let out = plot(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
}

#[test]
fn every_command_has_its_help_and_the_version() {
    let version = format!("{}\n", env!("CARGO_PKG_VERSION"));
    for (args, name) in [
        (&["--version"][..], "clampd"),
        (&["run", "--version"], "clampd-run"),
        (&["ctl", "status", "-V"], "clampd-ctl-status"),
    ] {
        let out = clampd(args);
        assert!(out.status.success(), "{args:?}");
        assert_eq!(
            String::from_utf8_lossy(&out.stdout),
            format!("{name} {version}")
        );
    }
    let out = plot(&["--version"]);
    assert_eq!(
        String::from_utf8_lossy(&out.stdout),
        format!("clampd-plot {version}")
    );
    for (args, needles) in [
        (
            &["--help"][..],
            &[
                "run",
                "check-config",
                "ctl",
                "--config",
                "--pace",
                "Exit codes",
            ][..],
        ),
        (&["run", "--help"], &["--pace <X>", "(0, 1]", "SIGTERM"]),
        (&["check-config", "--help"], &["--skip-files", "bus-load"]),
        (
            &["ctl", "--help"],
            &["--socket <PATH>", "move-object", "expect-load", "record"],
        ),
        (
            &["ctl", "move-object", "--help"],
            &["<X> <Y> <Z> [ROLL] [PITCH] [YAW]"],
        ),
        (
            &["ctl", "squeeze", "--help"],
            &["optimized", "constant", "eq. (9)"],
        ),
        (&["help", "ctl", "record"], &["start", "stop"]),
    ] {
        let out = clampd(args);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{args:?}");
        for n in needles {
            assert!(stdout.contains(n), "{args:?}: {n:?} not in {stdout}");
        }
    }
    let out = plot(&["--help"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    for n in ["--out <DIR>", "--size <WxH>", "1600x900", ".json"] {
        assert!(stdout.contains(n), "{n:?} not in {stdout}");
    }
}

/// Every visible subcommand (nested) and long option of a command line, as `(path, name)`.
fn names(cmd: &clap::Command, path: &str, out: &mut Vec<(String, String)>) {
    for a in cmd.get_arguments().filter(|a| !a.is_hide_set()) {
        if let Some(l) = a.get_long() {
            out.push((path.to_owned(), format!("--{l}")));
        }
    }
    for sub in cmd.get_subcommands().filter(|s| !s.is_hide_set()) {
        if sub.get_name() == "help" {
            continue;
        }
        out.push((path.to_owned(), sub.get_name().to_owned()));
        names(sub, &format!("{path}-{}", sub.get_name()), out);
    }
}

/// `NAME --completions bash` and `NAME --man DIR`, run as a packager would, name every
/// subcommand and long option of the binary's definition, and each page opens as a man page.
fn check_generated(bin: &str, cmd: clap::Command, expected_pages: &[&str], must: &[&str]) {
    let name = cmd.get_name().to_owned();
    let out = Command::new(bin)
        .args(["--completions", "bash"])
        .output()
        .expect("completions");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bash = String::from_utf8_lossy(&out.stdout);
    assert!(
        bash.contains(&format!("complete -F _{}", name.replace('-', "__")))
            || bash.contains(&format!("_{name}()")),
        "{bash:.400}"
    );
    let mut all = Vec::new();
    names(&cmd, &name, &mut all);
    assert!(all.len() >= must.len());
    for (_, n) in &all {
        assert!(
            bash.contains(n.as_str()),
            "{name}: bash completion lacks {n}"
        );
    }
    for n in must {
        assert!(bash.contains(n), "{name}: bash completion lacks {n}");
    }
    let dir = common::temp_dir("cli", &format!("man-{name}"));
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
    for page in expected_pages {
        let text = std::fs::read_to_string(dir.join(format!("{page}.1")))
            .unwrap_or_else(|e| panic!("{page}.1: {e}"));
        assert!(
            text.contains(&format!(".TH {page} 1 ")),
            "{page}: {text:.300}"
        );
        assert!(
            text.contains(".SH SYNOPSIS") && text.contains(".SH OPTIONS"),
            "{page}"
        );
    }
    // Each option appears on the page of its command (roff escapes `-` as `\-`).
    for (page, n) in &all {
        let text = std::fs::read_to_string(dir.join(format!("{page}.1")))
            .unwrap_or_else(|e| panic!("{page}.1: {e}"));
        assert!(text.contains(&n.replace('-', "\\-")), "{page}.1 lacks {n}");
    }
    // man(1) renders the page when it is installed.
    let top = dir.join(format!("{name}.1"));
    if let Ok(out) = Command::new("man")
        .arg("-l")
        .arg(&top)
        .env("MANPAGER", "cat")
        .output()
        && out.status.success()
    {
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("SYNOPSIS"), "{text:.400}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn completions_and_man_pages_name_every_subcommand_and_option() {
    use clap::CommandFactory;
    check_generated(
        env!("CARGO_BIN_EXE_clampd"),
        clampd::cli::clampd::Cli::command(),
        &[
            "clampd",
            "clampd-run",
            "clampd-check-config",
            "clampd-ctl",
            "clampd-ctl-move-object",
            "clampd-ctl-record",
        ],
        &[
            "check-config",
            "move-object",
            "--skip-files",
            "--pace",
            "--socket",
            "optimized",
        ],
    );
    check_generated(
        env!("CARGO_BIN_EXE_clampd-plot"),
        clampd::cli::plot::PlotCli::command(),
        &["clampd-plot"],
        &["--out", "--size"],
    );
    // Generation is exclusive: with another argument it is a usage error.
    let out = clampd(&["--completions", "bash", "--config", "x.toml"]);
    assert_eq!(out.status.code(), Some(2));
    let out = clampd(&["--completions", "tcsh"]);
    assert_eq!(out.status.code(), Some(2));
}
