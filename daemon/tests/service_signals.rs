//! The whole service in-process with a mock engine: start-up, READY, ctl commands through the real
//! socket, the watchdog only petted while the loop advances, SIGHUP reload validation, and SIGTERM
//! shutdown (hold, safe stop, flush, exit 0 within the bound).
//!
//! Signals are process-wide, so this file holds a single test.

mod mock_engine;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clampd::config::{Config, LiveGains};
use clampd::ctl::{self, ErrorKind, RecordAction, Reply, Request};
use clampd::service::{self, Notifier, RecordingControl, ServiceOptions, Started};
use mock_engine::MockEngine;
use sd_notify::NotifyState;
use signal_hook::consts::{SIGHUP, SIGTERM};

type Log = Arc<Mutex<Vec<(Instant, String)>>>;

struct RecordingNotifier {
    log: Log,
    watchdog: Duration,
}

impl Notifier for RecordingNotifier {
    fn notify(&mut self, state: &[NotifyState<'_>]) {
        let mut log = self.log.lock().unwrap_or_else(|e| e.into_inner());
        for s in state {
            log.push((Instant::now(), s.to_string()));
        }
    }
    fn watchdog(&self) -> Option<Duration> {
        Some(self.watchdog)
    }
}

#[derive(Default)]
struct FakeRecorder {
    calls: Mutex<Vec<&'static str>>,
}

/// The service owns its recorder; the test keeps a handle on the same call log.
struct SharedRecorder(Arc<FakeRecorder>);

impl RecordingControl for SharedRecorder {
    fn start(&self) -> Result<PathBuf, String> {
        self.0
            .calls
            .lock()
            .map_err(|e| e.to_string())?
            .push("start");
        Ok(PathBuf::from("/tmp/telemetry-test.csv"))
    }
    fn stop(&self) -> Result<String, String> {
        self.0.calls.lock().map_err(|e| e.to_string())?.push("stop");
        Ok("0 rows".to_owned())
    }
    fn shutdown(&self) -> Result<String, String> {
        self.0
            .calls
            .lock()
            .map_err(|e| e.to_string())?
            .push("shutdown");
        Ok("closed".to_owned())
    }
}

fn count(log: &Log, what: &str) -> usize {
    log.lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .filter(|(_, s)| s == what)
        .count()
}

fn wait_for(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let t = Instant::now();
    while !cond() {
        assert!(t.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn ctl(socket: &Path, req: Request) -> Reply {
    ctl::request(socket, &req, Duration::from_secs(5)).expect("ctl exchange")
}

fn write_config(path: &Path, c: &Config) {
    let mut f = std::fs::File::create(path).expect("config file");
    f.write_all(c.to_toml_string().as_bytes())
        .expect("write config");
}

#[test]
fn the_service_serves_commands_reloads_valid_gains_and_stops_cleanly_on_sigterm() {
    let dir = std::env::temp_dir().join(format!("clampd-service-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let socket = dir.join("ctl.sock");
    let candump = dir.join("bus.log");
    let config_path = dir.join("clampd.toml");

    let mut config = Config::default();
    config.ctl.socket = socket.clone();
    config.ctl.group = "root".to_owned();
    config.rt.mlockall = false;
    config.rt.priority = 50;
    config.logging.candump = Some(candump.clone());
    config.logging.health_interval_s = 0.2;
    config.validate().expect("test config is valid");
    write_config(&config_path, &config);

    let log: Log = Arc::default();
    let recorder = Arc::new(FakeRecorder::default());
    let (engine, probe) = MockEngine::new(LiveGains::of(&config.controller));
    let opts = ServiceOptions {
        config_path: config_path.clone(),
        pace: 1.0,
        notifier: Box::new(RecordingNotifier {
            log: Arc::clone(&log),
            watchdog: Duration::from_millis(100),
        }),
    };
    let rec_for_engine = Arc::clone(&recorder);
    let service_config = config.clone();
    let service = std::thread::spawn(move || {
        service::run(service_config, opts, move |ctx| {
            let mut engine = engine;
            engine.tap = ctx.frame_tap;
            Ok(Started {
                engine,
                recorder: Some(Box::new(SharedRecorder(rec_for_engine))),
            })
        })
    });

    // Start-up: READY, and the engine holds.
    wait_for("READY=1", Duration::from_secs(10), || {
        count(&log, "READY=1") == 1
    });
    wait_for("first status", Duration::from_secs(2), || {
        ctl(&socket, Request::Status).ok
    });
    let st = ctl(&socket, Request::Status).status.expect("status");
    assert_eq!(st.state, "hold");
    assert_eq!(st.nodes.len(), 16);
    assert_eq!(st.nodes[15].name, "right_ft");

    // Commands through the socket reach the engine.
    assert!(ctl(&socket, Request::Clamp).ok);
    assert!(probe.clamped.load(Ordering::Acquire));
    let refused = ctl(&socket, Request::Clamp);
    assert_eq!(refused.error.map(|e| e.kind), Some(ErrorKind::Refused));

    // A move beyond ctl.max_move_m is refused by the service, a small one is applied.
    let far = ctl(
        &socket,
        Request::MoveObject {
            position: [0.7, 0.0, 0.3],
            rpy: None,
        },
    );
    let e = far.error.expect("refused");
    assert_eq!(e.kind, ErrorKind::OutOfRange);
    assert!(e.message.contains("ctl.max_move_m"), "{}", e.message);
    assert!(
        ctl(
            &socket,
            Request::MoveObject {
                position: [0.52, 0.0, 0.3],
                rpy: None
            }
        )
        .ok
    );
    wait_for("desired pose in status", Duration::from_secs(2), || {
        ctl(&socket, Request::Status)
            .status
            .is_some_and(|s| s.object_pose_desired.position == [0.52, 0.0, 0.3])
    });

    // Recording: the non-RT recorder opens, then the engine is told.
    assert!(
        ctl(
            &socket,
            Request::Record {
                action: RecordAction::Start
            }
        )
        .ok
    );
    assert_eq!(*recorder.calls.lock().expect("lock"), vec!["start"]);
    wait_for("recording in status", Duration::from_secs(2), || {
        ctl(&socket, Request::Status)
            .status
            .is_some_and(|s| s.recording)
    });

    // Watchdog: petted while the loop advances, never while it is stalled.
    wait_for("watchdog pets", Duration::from_secs(2), || {
        count(&log, "WATCHDOG=1") >= 3
    });
    let stall_start = Instant::now();
    probe.stall_ms.store(600, Ordering::Release);
    std::thread::sleep(Duration::from_millis(650));
    let pets_in_stall = log
        .lock()
        .expect("lock")
        .iter()
        .filter(|(t, s)| {
            s == "WATCHDOG=1"
                && *t > stall_start + Duration::from_millis(120)
                && *t < stall_start + Duration::from_millis(580)
        })
        .count();
    assert_eq!(
        pets_in_stall, 0,
        "the watchdog was petted while the loop stalled"
    );
    let pets_before = count(&log, "WATCHDOG=1");
    wait_for("pets after the stall", Duration::from_secs(2), || {
        count(&log, "WATCHDOG=1") > pets_before
    });
    assert!(
        log.lock()
            .expect("lock")
            .iter()
            .any(|(_, s)| s.starts_with("STATUS=clamped")),
        "health STATUS lines name the state"
    );

    // SIGHUP with an invalid gain: nothing changes.
    let mut bad = config.clone();
    bad.controller.internal_force.kp = -1.0;
    write_config(&dir.join("clampd.toml"), &bad);
    signal_hook::low_level::raise(SIGHUP).expect("raise SIGHUP");
    wait_for("reload 1 done", Duration::from_secs(5), || {
        count(&log, "RELOADING=1") == 1 && count(&log, "READY=1") == 2
    });
    assert_eq!(probe.reloads.load(Ordering::Acquire), 0);
    assert_eq!(probe.force_kp(), LiveGains::default().force_kp);

    // SIGHUP with a valid new gain: the engine gets it.
    let mut good = config.clone();
    good.controller.internal_force.kp = 0.9;
    write_config(&dir.join("clampd.toml"), &good);
    signal_hook::low_level::raise(SIGHUP).expect("raise SIGHUP");
    wait_for("reload 2 done", Duration::from_secs(5), || {
        count(&log, "RELOADING=1") == 2 && count(&log, "READY=1") == 3
    });
    assert_eq!(probe.reloads.load(Ordering::Acquire), 1);
    assert_eq!(probe.force_kp(), 0.9);

    // Issue 21: SIGHUP with the start-up file again reverts the gain (the reload diffs against
    // the applied gains, not the start-up ones, which it used to call "unchanged").
    let reload = |n: usize| {
        signal_hook::low_level::raise(SIGHUP).expect("raise SIGHUP");
        wait_for("reload done", Duration::from_secs(5), || {
            count(&log, "RELOADING=1") == n && count(&log, "READY=1") == n + 1
        });
    };
    write_config(&dir.join("clampd.toml"), &config);
    reload(3);
    assert_eq!(
        probe.reloads.load(Ordering::Acquire),
        2,
        "the revert was applied"
    );
    assert_eq!(probe.force_kp(), config.controller.internal_force.kp);

    // Issue 21: an empty file, or one without [controller], is refused and the tuned gain stays
    // (an empty file used to be applied as "the defaults").
    write_config(&dir.join("clampd.toml"), &good);
    reload(4);
    assert_eq!(probe.force_kp(), 0.9);
    std::fs::write(dir.join("clampd.toml"), "").expect("empty file");
    reload(5);
    assert_eq!(probe.force_kp(), 0.9, "an empty file changed the gains");
    let no_controller: String = {
        let mut t: toml::Table = toml::from_str(&good.to_toml_string()).expect("toml");
        t.remove("controller");
        toml::to_string(&t).expect("toml")
    };
    std::fs::write(dir.join("clampd.toml"), no_controller).expect("write");
    reload(6);
    assert_eq!(
        probe.force_kp(),
        0.9,
        "a file without [controller] changed the gains"
    );
    assert_eq!(probe.reloads.load(Ordering::Acquire), 3);

    // SIGTERM: hold, safe stop, flush, clean exit within the bound.
    let t_term = Instant::now();
    signal_hook::low_level::raise(SIGTERM).expect("raise SIGTERM");
    wait_for("service exit", Duration::from_secs(10), || {
        service.is_finished()
    });
    let took = t_term.elapsed();
    let exit = service
        .join()
        .expect("service thread")
        .expect("clean shutdown");
    println!(
        "shutdown took {:?} (service-measured {:?}); {}",
        took,
        exit.shutdown_time,
        exit.stats.summary()
    );
    assert!(exit.shutdown_time < Duration::from_secs_f64(config.rt.shutdown_timeout_s));
    assert_eq!(exit.reloads_applied, 3);
    assert_eq!(exit.reloads_refused, 3);
    assert_eq!(probe.safe_stops.load(Ordering::Acquire), 1);
    assert!(probe.hold_before_safe_stop.load(Ordering::Acquire));
    assert!(
        probe.clamped.load(Ordering::Acquire),
        "a clamped object stays clamped"
    );
    assert_eq!(count(&log, "STOPPING=1"), 1);
    assert_eq!(
        *recorder.calls.lock().expect("lock"),
        vec!["start", "shutdown"]
    );
    assert!(!socket.exists(), "the ctl socket is removed");

    // The candump log was flushed: one SYNC line per cycle, in candump format.
    let text = std::fs::read_to_string(&candump).expect("candump log");
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines.len() as u64 >= exit.stats.cycles.saturating_sub(1));
    for l in lines.iter().take(50) {
        let (ts, rest) = l.split_once(") ").expect("timestamp");
        let (sec, usec) = ts
            .trim_start_matches('(')
            .split_once('.')
            .expect("sec.usec");
        assert!(sec.parse::<u64>().is_ok() && usec.len() == 6, "{l}");
        assert_eq!(rest, "can0 080#", "{l}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
