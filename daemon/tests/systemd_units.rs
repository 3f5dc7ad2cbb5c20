//! The shipped systemd files (systemd/), parsed as systemd reads them: sections, `KEY=value`
//! lines, `#`/`;` comments, repeated keys. Checks the settings the robot depends on: every bus
//! of the example configuration is brought up by a `.network` file with a bit rate and a
//! restart after bus-off, its transmit queue is lengthened by a `.link` file that wins over
//! systemd's `99-default.link`, and the unit does not restart on the exit codes that a restart
//! cannot fix.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use clampd::config::Config;

/// One unit-style file: section → key → values (in file order; a key may repeat).
type Ini = BTreeMap<String, BTreeMap<String, Vec<String>>>;

/// Parses a systemd unit-style file strictly: every non-blank, non-comment line is a
/// `[Section]` header or a `KEY=value` inside a section; anything else is an error naming the line.
fn parse_ini(path: &Path) -> Result<Ini, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut ini = Ini::new();
    let mut section: Option<String> = None;
    for (n, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            ini.entry(name.to_owned()).or_default();
            section = Some(name.to_owned());
            continue;
        }
        let Some((key, value)) = line.split_once('=') else {
            return Err(format!(
                "{}:{}: not KEY=value: {raw:?}",
                path.display(),
                n + 1
            ));
        };
        let Some(s) = &section else {
            return Err(format!(
                "{}:{}: key outside a section",
                path.display(),
                n + 1
            ));
        };
        ini.entry(s.clone())
            .or_default()
            .entry(key.trim().to_owned())
            .or_default()
            .push(value.trim().to_owned());
    }
    Ok(ini)
}

/// The last value of `section.key` (systemd: the last assignment wins for single-valued keys).
fn get<'a>(ini: &'a Ini, section: &str, key: &str) -> Option<&'a str> {
    ini.get(section)?.get(key)?.last().map(String::as_str)
}

/// A systemd time span as the shipped files write it (`100ms`, `2s`, `1min`).
fn parse_timespan(v: &str) -> Option<Duration> {
    let split = v.find(|c: char| !c.is_ascii_digit())?;
    let (num, unit) = v.split_at(split);
    let n: u64 = num.parse().ok()?;
    match unit {
        "us" | "usec" => Some(Duration::from_micros(n)),
        "ms" | "msec" => Some(Duration::from_millis(n)),
        "s" | "sec" => Some(Duration::from_secs(n)),
        "min" => Some(Duration::from_secs(60 * n)),
        _ => None,
    }
}

fn example_interfaces() -> Vec<String> {
    let path = common::repo_root().join("config/clampd.toml");
    let text = std::fs::read_to_string(&path).expect("config/clampd.toml");
    let c = Config::parse_and_validate(&text, &path).expect("example config valid");
    c.bus.iter().map(|b| b.interface.clone()).collect()
}

/// systemd's glob match for `[Match]` lists (`*`, `?`; enough for the names used here).
fn glob(pattern: &str, name: &str) -> bool {
    fn m(p: &[u8], n: &[u8]) -> bool {
        match (p.first(), n.first()) {
            (None, None) => true,
            (Some(b'*'), _) => m(&p[1..], n) || (!n.is_empty() && m(p, &n[1..])),
            (Some(b'?'), Some(_)) => m(&p[1..], &n[1..]),
            (Some(a), Some(b)) if a == b => m(&p[1..], &n[1..]),
            _ => false,
        }
    }
    m(pattern.as_bytes(), name.as_bytes())
}

#[test]
fn every_bus_has_a_network_file_with_bit_rate_and_restart_after_bus_off() {
    let dir = common::repo_root().join("systemd/network");
    for iface in example_interfaces() {
        let path = dir.join(format!("80-clampd-{iface}.network"));
        let ini = parse_ini(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            get(&ini, "Match", "Name"),
            Some(iface.as_str()),
            "{}",
            path.display()
        );
        assert_eq!(
            get(&ini, "CAN", "BitRate"),
            Some("1M"),
            "{}: CONVENTIONS.md's 1 Mbit/s",
            path.display()
        );
        // The controller restarts itself after bus-off only with a restart delay
        // (`ip link set … type can restart-ms`); without it the bus stays off until someone
        // brings the interface down and up.
        let restart = get(&ini, "CAN", "RestartSec")
            .unwrap_or_else(|| panic!("{}: no [CAN] RestartSec=", path.display()));
        let d = parse_timespan(restart)
            .unwrap_or_else(|| panic!("{}: RestartSec={restart:?}", path.display()));
        assert!(
            d > Duration::ZERO && d <= Duration::from_secs(1),
            "{}: RestartSec={restart}",
            path.display()
        );
        // The transmit queue is not a .network setting (systemd moved it to .link files).
        assert!(
            get(&ini, "Link", "TransmitQueueLength").is_none(),
            "{}: TransmitQueueLength belongs in the .link file",
            path.display()
        );
    }
}

#[test]
fn the_link_file_sets_a_long_transmit_queue_for_every_bus_and_wins_over_the_default_link() {
    let dir = common::repo_root().join("systemd/network");
    let links: Vec<_> = std::fs::read_dir(&dir)
        .expect("systemd/network")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "link"))
        .collect();
    assert_eq!(links.len(), 1, "one .link file: {links:?}");
    let path = &links[0];
    let name = path.file_name().and_then(|n| n.to_str()).expect("name");
    // udev applies the first matching .link file in lexical order.
    assert!(
        name < "99-default.link",
        "{name} must sort before systemd's 99-default.link"
    );
    let ini = parse_ini(path).unwrap_or_else(|e| panic!("{e}"));
    // .link files match on the kernel's name; a Name= match is not a .link key.
    assert!(
        get(&ini, "Match", "Name").is_none(),
        "{name}: Name= is not a .link match"
    );
    let patterns: Vec<&str> = get(&ini, "Match", "OriginalName")
        .unwrap_or_else(|| panic!("{name}: no [Match] OriginalName="))
        .split_whitespace()
        .collect();
    for iface in example_interfaces() {
        assert!(
            patterns.iter().any(|p| glob(p, &iface)),
            "{name} does not match {iface}: {patterns:?}"
        );
    }
    assert!(
        !patterns.iter().any(|p| glob(p, "eth0")),
        "{name} matches eth0"
    );
    let qlen: u32 = get(&ini, "Link", "TransmitQueueLength")
        .unwrap_or_else(|| panic!("{name}: no [Link] TransmitQueueLength="))
        .parse()
        .expect("TransmitQueueLength is a number");
    assert!(
        (500..=2000).contains(&qlen),
        "TransmitQueueLength={qlen}: about 1000 frames wanted (the kernel's default is 10)"
    );
}

#[test]
fn the_unit_restarts_on_failure_but_not_on_configuration_errors() {
    let path = common::repo_root().join("systemd/clampd.service");
    let ini = parse_ini(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(get(&ini, "Service", "Restart"), Some("on-failure"));
    let prevent: Vec<u8> = ini["Service"]
        .get("RestartPreventExitStatus")
        .expect("RestartPreventExitStatus=")
        .iter()
        .flat_map(|v| v.split_whitespace())
        .map(|s| s.parse().expect("numeric exit status"))
        .collect();
    // 2: usage or configuration error (clampd run / check-config); 3: a clamped object with a
    // drive that holds no torque. A restart finds the same; 1 (a runtime failure) is restarted.
    for code in [2, clampd::engine::EXIT_CLAMPED_WITHOUT_TORQUE] {
        assert!(prevent.contains(&code), "exit {code} not in {prevent:?}");
    }
    assert!(
        !prevent.contains(&1),
        "exit 1 must be restarted: {prevent:?}"
    );
    // The unit starts after networkd brought the buses up.
    assert!(
        get(&ini, "Unit", "After").is_some_and(|a| a.contains("systemd-networkd.service")),
        "After=systemd-networkd.service"
    );
}

#[test]
fn the_parser_refuses_what_systemd_would_not_read() {
    let dir = common::temp_dir("units", "parser");
    let bad = dir.join("bad.network");
    std::fs::write(&bad, "[Match]\nName can0\n").expect("write");
    assert!(parse_ini(&bad).unwrap_err().contains("not KEY=value"));
    std::fs::write(&bad, "Name=can0\n").expect("write");
    assert!(parse_ini(&bad).unwrap_err().contains("outside a section"));
    assert_eq!(parse_timespan("100ms"), Some(Duration::from_millis(100)));
    assert_eq!(parse_timespan("100"), None);
    assert!(glob("can*", "can7") && !glob("can?", "can10"));
    let _ = std::fs::remove_dir_all(&dir);
}
