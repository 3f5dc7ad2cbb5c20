//! The bad-input corpus of configurations and URDFs (`tests/corpus/config/`, `tests/corpus/urdf/`):
//! every case is refused by the one check `clampd check-config` and `clampd run` call
//! ([`clampd::preflight::check_file`]), with exactly the named errors of its `.expect` file.
//!
//! A `.expect` line is `KEY` or `KEY ~ TEXT`: an issue with that key (`(file)` for a file that
//! does not read or parse), whose message contains TEXT. The issues must be exactly the lines
//! (no more, no fewer), and the whole error text stays short whatever the input.
//!
//! Configuration cases set only the keys they break; the runner fills in what this machine
//! needs to pass the other checks (the repository's URDF, the group `root`, the socket and
//! telemetry in a temporary directory) unless the case sets it. `@REPO@` is the repository root.

mod common;

use std::path::{Path, PathBuf};

use clampd::config::ConfigIssue;
use clampd::preflight;

/// The cases of a corpus directory: (name, case file, expected lines).
fn cases(kind: &str, ext: &str) -> Vec<(String, PathBuf, Vec<String>)> {
    let dir = common::repo_root().join("tests/corpus").join(kind);
    let mut v = Vec::new();
    for entry in std::fs::read_dir(&dir).expect("corpus directory") {
        let path = entry.expect("entry").path();
        if path.extension().and_then(|e| e.to_str()) != Some(ext) {
            continue;
        }
        let expect = path.with_extension("expect");
        let lines = std::fs::read_to_string(&expect)
            .unwrap_or_else(|e| panic!("{}: {e}", expect.display()))
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .map(str::to_owned)
            .collect();
        let name = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default()
            .to_owned();
        v.push((name, path, lines));
    }
    v.sort();
    v
}

/// The case as a file this machine can check: `@REPO@` replaced, and the machine keys the case
/// does not set filled in (a case that does not parse is used as it is).
fn prepared(case: &Path, tmp: &Path, urdf: Option<&Path>) -> PathBuf {
    let text = std::fs::read_to_string(case)
        .unwrap_or_default()
        .replace("@REPO@", &common::repo_root().display().to_string());
    let out = tmp.join(case.file_name().expect("file name"));
    let text = match text.parse::<toml::Table>() {
        Err(_) => text,
        Ok(mut t) => {
            let default_urdf = common::repo_root().join("config/robot/dual_arm.urdf");
            let urdf = urdf.unwrap_or(&default_urdf);
            t.entry("urdf")
                .or_insert(toml::Value::String(urdf.display().to_string()));
            let mut table = |name: &str, key: &str, value: String| {
                if let toml::Value::Table(s) = t
                    .entry(name)
                    .or_insert(toml::Value::Table(toml::Table::new()))
                {
                    s.entry(key).or_insert(toml::Value::String(value));
                }
            };
            table("ctl", "group", "root".to_owned());
            table("ctl", "socket", tmp.join("ctl.sock").display().to_string());
            table(
                "telemetry",
                "dir",
                tmp.join("telemetry").display().to_string(),
            );
            toml::to_string(&t).expect("serializable")
        }
    };
    std::fs::write(&out, text).expect("write case");
    out
}

/// Checks one case; returns what is wrong with the outcome, if anything.
fn verdict(file: &Path, expect: &[String]) -> Result<(), String> {
    let err = match preflight::check_file(file) {
        Ok(_) => return Err("accepted".to_owned()),
        Err(e) => e,
    };
    let text = format!("{err}");
    let issues: Vec<ConfigIssue> = preflight::issues_of(&err);
    let shown: Vec<String> = issues.iter().map(ToString::to_string).collect();
    if text.len() > 8192 {
        return Err(format!("error text of {} bytes", text.len()));
    }
    let mut keys: Vec<&str> = issues.iter().map(|i| i.key.as_str()).collect();
    let mut want: Vec<&str> = expect
        .iter()
        .map(|l| l.split(" ~ ").next().unwrap_or(l).trim())
        .collect();
    keys.sort_unstable();
    want.sort_unstable();
    if keys != want {
        return Err(format!("keys {keys:?}, expected {want:?}: {shown:?}"));
    }
    for line in expect {
        if let Some((key, needle)) = line.split_once(" ~ ") {
            let hit = issues
                .iter()
                .any(|i| i.key == key.trim() && i.to_string().contains(needle.trim()));
            if !hit {
                return Err(format!("no issue {key} containing {needle:?}: {shown:?}"));
            }
        }
    }
    Ok(())
}

fn run(kind: &str, cases: Vec<(String, PathBuf, Vec<String>)>, prepare: impl Fn(&Path) -> PathBuf) {
    assert!(!cases.is_empty(), "no {kind} cases");
    let mut failures = Vec::new();
    for (name, path, expect) in &cases {
        let file = prepare(path);
        match verdict(&file, expect) {
            Ok(()) => println!("{kind}/{name}: refused as expected"),
            Err(why) => failures.push(format!("{kind}/{name}: {why}")),
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} {kind} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

#[test]
fn every_bad_configuration_of_the_corpus_is_refused_with_its_named_errors() {
    let tmp = common::temp_dir("corpus", "config");
    let cases = cases("config", "toml");
    assert!(cases.len() >= 50, "{} config cases", cases.len());
    run("config", cases, |p| prepared(p, &tmp, None));
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn every_bad_urdf_of_the_corpus_is_refused_with_its_named_error() {
    let tmp = common::temp_dir("corpus", "urdf");
    let empty = tmp.join("empty.toml");
    std::fs::write(&empty, "").expect("write");
    let cases = cases("urdf", "urdf");
    assert!(cases.len() >= 15, "{} urdf cases", cases.len());
    run("urdf", cases, |urdf| {
        let dir = tmp.join(urdf.file_stem().expect("stem"));
        std::fs::create_dir_all(&dir).expect("dir");
        prepared(&empty, &dir, Some(urdf))
    });
    let _ = std::fs::remove_dir_all(&tmp);
}

/// The runner itself: the repository's configuration and URDF pass the same check, so a case is
/// refused for its own fault, not the runner's.
#[test]
fn the_shipped_configuration_passes_the_corpus_check() {
    let tmp = common::temp_dir("corpus", "good");
    let file = prepared(&common::repo_root().join("config/clampd.toml"), &tmp, None);
    // The example's machine keys are /etc, /run and the group clampd: replace them.
    let text = std::fs::read_to_string(&file)
        .expect("read")
        .replace(
            "/etc/clampd/robot/dual_arm.urdf",
            &common::repo_root()
                .join("config/robot/dual_arm.urdf")
                .display()
                .to_string(),
        )
        .replace(
            "\"/run/clampd/ctl.sock\"",
            &format!("{:?}", tmp.join("ctl.sock").display().to_string()),
        )
        .replace("\"clampd\"", "\"root\"")
        .replace(
            "\"/var/lib/clampd/telemetry\"",
            &format!("{:?}", tmp.join("telemetry").display().to_string()),
        );
    std::fs::write(&file, text).expect("write");
    // The device descriptions it names, relative to the file, as installed beside it.
    let devices = tmp.join("devices");
    std::fs::create_dir_all(&devices).expect("devices dir");
    for e in std::fs::read_dir(common::repo_root().join("config/devices")).expect("config/devices")
    {
        let p = e.expect("entry").path();
        std::fs::copy(&p, devices.join(p.file_name().expect("name"))).expect("copy");
    }
    if let Err(e) = preflight::check_file(&file) {
        panic!("{e}");
    }
    let _ = std::fs::remove_dir_all(&tmp);
}
