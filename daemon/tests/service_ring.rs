//! The CAN ring through the whole service: the mock engine's bus traffic goes into the frame
//! tap, a fault it raises on the real-time thread (`pdo_missing`) reaches the supervisor, which
//! logs it and has the candump thread dump the last `logging.candump_ring_s` seconds to a file
//! in `logging.candump_ring_dir`; SIGTERM then stops the service cleanly.

mod common;
mod mock_engine;

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use clampd::config::{Config, LiveGains};
use clampd::service::{self, Notifier, ServiceOptions, Started};
use mock_engine::MockEngine;
use sd_notify::NotifyState;
use signal_hook::consts::SIGTERM;

struct QuietNotifier;

impl Notifier for QuietNotifier {
    fn notify(&mut self, _state: &[NotifyState<'_>]) {}
    fn watchdog(&self) -> Option<Duration> {
        None
    }
}

fn wait_for(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let t = Instant::now();
    while !cond() {
        assert!(t.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn dumps(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .expect("ring dir")
        .map(|e| e.expect("entry").path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("candump-"))
        })
        .collect();
    v.sort();
    v
}

#[test]
fn a_fault_on_the_real_time_thread_dumps_the_can_ring_to_a_file() {
    let dir = common::temp_dir("service", "ring");
    let mut config = Config::default();
    config.ctl.socket = dir.join("ctl.sock");
    config.ctl.group = "root".to_owned();
    config.rt.mlockall = false;
    config.rt.priority = 50;
    config.logging.candump_ring_s = 0.5;
    config.logging.candump_ring_dir = Some(dir.clone());
    config.validate().expect("test config is valid");

    let (engine, probe) = MockEngine::new(LiveGains::of(&config.controller));
    let opts = ServiceOptions {
        config_path: dir.join("clampd.toml"),
        pace: 1.0,
        notifier: Box::new(QuietNotifier),
    };
    let service_config = config.clone();
    let service = std::thread::spawn(move || {
        service::run(service_config, opts, move |ctx| {
            assert!(ctx.frame_tap.is_some(), "the ring needs the frame tap");
            let mut engine = engine;
            engine.tap = ctx.frame_tap;
            Ok(Started {
                engine,
                recorder: None,
            })
        })
    });

    // A second of SYNC traffic (the mock sends one per cycle), then faults.
    wait_for("1000 cycles", Duration::from_secs(20), || {
        probe.cycles.load(Ordering::Acquire) >= 1000
    });
    assert!(dumps(&dir).is_empty(), "a dump before any fault");
    probe.missing_every.store(1, Ordering::Release);
    wait_for("a fault", Duration::from_secs(5), || {
        probe.missing_reported.load(Ordering::Acquire) > 0
    });
    probe.missing_every.store(0, Ordering::Release);
    let t_fault = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock");
    wait_for("the ring dump", Duration::from_secs(5), || {
        !dumps(&dir).is_empty()
    });
    let first = dumps(&dir).remove(0);
    let name = first
        .file_name()
        .and_then(|n| n.to_str())
        .expect("name")
        .to_owned();
    assert!(name.ends_with("-pdo_missing.log"), "{name}");
    let text = std::fs::read_to_string(&first).expect("dump");
    let lines: Vec<&str> = text.lines().collect();
    // About half a second of 1 kHz SYNC on can0 (a loaded machine runs fewer cycles).
    assert!(
        (50..=600).contains(&lines.len()),
        "{} lines in a 0.5 s ring",
        lines.len()
    );
    let stamp = |l: &str| -> f64 {
        l.strip_prefix('(')
            .and_then(|r| r.split_once(')'))
            .and_then(|(t, _)| t.parse().ok())
            .unwrap_or_else(|| panic!("not a candump line: {l:?}"))
    };
    for l in &lines {
        assert!(l.ends_with(" can0 080#"), "{l:?}");
    }
    let (t0, t1) = (stamp(lines[0]), stamp(lines[lines.len() - 1]));
    assert!(t1 - t0 <= 0.5 + 1e-6, "the dump spans {} s", t1 - t0);
    assert!(
        (t_fault.as_secs_f64() - t1).abs() < 1.0,
        "the dump ends {} s from the fault",
        t_fault.as_secs_f64() - t1
    );

    signal_hook::low_level::raise(SIGTERM).expect("raise SIGTERM");
    wait_for("service exit", Duration::from_secs(10), || {
        service.is_finished()
    });
    service
        .join()
        .expect("service thread")
        .expect("clean shutdown");
    // The faults after the first were merged into one dump, written at shutdown at the latest.
    let all = dumps(&dir);
    assert!((1..=2).contains(&all.len()), "{all:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
