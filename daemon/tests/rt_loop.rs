//! The real-time loop with a mock engine at 1 kHz wall clock: schedule, statistics, commands,
//! shutdown, and no allocation on the real-time thread.
//!
//! Timing on a shared, noisy machine is reported, not asserted; what is asserted holds on any
//! machine (an absolute sleep never wakes early, the schedule stays on its grid, an overlong cycle
//! is an overrun, counters count what was injected, the hot path does not allocate).

mod mock_engine;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use clampd::config::{Config, LiveGains};
use clampd::rt::{self, Command, CommandError, EngineState, LoopSettings};
use mock_engine::MockEngine;

// A counting allocator: counts allocations made by threads that marked themselves.
struct Counting;

thread_local! {
    static COUNT_THIS_THREAD: Cell<bool> = const { Cell::new(false) };
}
static RT_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY (of the impl as a whole): it forwards every call unchanged to the system allocator and
// only adds a counter; the thread-local is const-initialised and never allocates.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNT_THIS_THREAD.try_with(Cell::get).unwrap_or(false) {
            RT_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if COUNT_THIS_THREAD.try_with(Cell::get).unwrap_or(false) {
            RT_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNT_THIS_THREAD.try_with(Cell::get).unwrap_or(false) {
            RT_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

fn mark_rt_thread() {
    COUNT_THIS_THREAD.with(|c| c.set(true));
}
fn unmark_rt_thread() {
    COUNT_THIS_THREAD.with(|c| c.set(false));
}

/// The tests in this file share the counter: run them one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn settings_1khz() -> LoopSettings {
    let mut s = LoopSettings::from_config(&Config::default(), 1.0).expect("settings");
    // As much real time as the machine allows, without locking the test process's memory.
    s.fifo_priority = Some(50);
    s.lock_memory = false;
    s
}

#[test]
fn thousands_of_cycles_at_1khz_stay_on_the_schedule_and_count_what_was_injected() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut engine, probe) = MockEngine::new(LiveGains::default());
    engine.work = Duration::from_micros(50);
    // Every 500th cycle takes 2.5 periods: each of those must be an overrun.
    probe.slow_every.store(500, Ordering::Release);
    probe.slow_cycle_us.store(2500, Ordering::Release);
    // Every 7th cycle node slot 3's TPDO is missing.
    probe.missing_every.store(7, Ordering::Release);

    let settings = settings_1khz();
    let period = settings.period;
    let t_start = Instant::now();
    let mut lp = rt::spawn(engine, settings).expect("spawn");
    println!("rt set-up: {:?}", lp.setup);
    assert_eq!(lp.setup.initial_hold, Some(Ok(())));

    let target_cycles = 5000;
    while lp.monitor.cycles() < target_cycles {
        std::thread::sleep(Duration::from_millis(20));
        while lp.events.pop().is_ok() {}
        while lp.reports.pop().is_ok() {}
    }
    let exit = lp.stopper.stop(Duration::from_secs(2)).expect("stops");
    let elapsed = t_start.elapsed();
    let s = &exit.stats;
    let summary = s.summary();
    println!(
        "--- 1 kHz mock run: {} cycles in {:.3} s ---",
        s.cycles,
        elapsed.as_secs_f64()
    );
    println!("{summary}");
    println!(
        "jitter: min {:+.1} µs, max {:+.1} µs, p99 {:.0} µs, p99.9 {:.0} µs, mean |j| {:.1} µs",
        s.jitter.min_ns().unwrap_or(0) as f64 / 1e3,
        s.jitter.max_ns().unwrap_or(0) as f64 / 1e3,
        s.jitter.percentile_abs_ns(0.99).unwrap_or(0) as f64 / 1e3,
        s.jitter.percentile_abs_ns(0.999).unwrap_or(0) as f64 / 1e3,
        s.jitter.mean_abs_ns().unwrap_or(0.0) / 1e3
    );
    println!(
        "wake latency: p99 {:.0} µs, max {:.1} µs; busy p99 {:.0} µs; overruns {} (injected {}), skipped {}",
        s.wake_latency.percentile_abs_ns(0.99).unwrap_or(0) as f64 / 1e3,
        s.wake_latency.max_ns().unwrap_or(0) as f64 / 1e3,
        s.busy.percentile_abs_ns(0.99).unwrap_or(0) as f64 / 1e3,
        s.overruns,
        probe.slow_cycles.load(Ordering::Acquire),
        s.skipped_cycles
    );

    // An absolute sleep never returns before its time: no negative wake latency.
    assert!(s.wake_latency.min_ns().unwrap_or(-1) >= 0);
    // Every cycle is counted once, and the engine saw each.
    assert!(s.cycles >= target_cycles);
    assert_eq!(s.cycles, probe.cycles.load(Ordering::Acquire));
    // The schedule stays on the t0 + n·T grid: cycles run + cycles skipped fill the elapsed time
    // (never more cycles than periods elapsed).
    let periods_elapsed = elapsed.as_nanos() / period.as_nanos();
    assert!(
        u128::from(s.cycles + s.skipped_cycles) <= periods_elapsed + 1,
        "{} cycles + {} skipped in {} periods",
        s.cycles,
        s.skipped_cycles,
        periods_elapsed
    );
    // A cycle that takes 2.5 periods always ends after the next cycle's start.
    let slow = probe.slow_cycles.load(Ordering::Acquire);
    assert!(slow >= 9, "{slow} slow cycles");
    assert!(
        s.overruns >= slow,
        "{} overruns < {slow} slow cycles",
        s.overruns
    );
    assert!(s.skipped_cycles >= 2 * slow);
    // Missing PDOs are counted per node, exactly.
    assert_eq!(
        s.pdo_missing[3],
        probe.missing_reported.load(Ordering::Acquire)
    );
    assert_eq!(s.pdo_missing.iter().sum::<u64>(), s.pdo_missing[3]);
    // Shutdown held, then safe-stopped, once.
    assert_eq!(probe.safe_stops.load(Ordering::Acquire), 1);
    assert!(probe.hold_before_safe_stop.load(Ordering::Acquire));
    assert_eq!(exit.engine.state(), EngineState::Stopped);
}

#[test]
fn commands_are_applied_between_cycles_and_refusals_come_back_typed() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (engine, probe) = MockEngine::new(LiveGains::default());
    let mut lp = rt::spawn(engine, settings_1khz()).expect("spawn");
    let t = Duration::from_millis(500);
    // After the initial hold, release is refused with the state named.
    assert_eq!(
        lp.commands.send(Command::Release, t),
        Err(CommandError::NotAllowed {
            command: "release",
            state: EngineState::Hold
        })
    );
    assert_eq!(lp.commands.send(Command::Clamp, t), Ok(()));
    assert!(probe.clamped.load(Ordering::Acquire));
    let g = LiveGains {
        force_kp: 0.75,
        ..LiveGains::default()
    };
    assert_eq!(lp.commands.send(Command::ReloadGains(g), t), Ok(()));
    assert_eq!(probe.force_kp(), 0.75);
    // The latest report reflects the applied command.
    std::thread::sleep(Duration::from_millis(30));
    let mut last = None;
    while let Ok(r) = lp.reports.pop() {
        last = Some(r);
    }
    let last = last.expect("reports arrive");
    assert_eq!(last.snapshot.state, EngineState::Clamped);
    assert_eq!(last.stats.commands_refused, 1);
    // clamp and gains (the initial hold is applied before the loop and not counted)
    assert_eq!(last.stats.commands_applied, 2);
    // A stalled loop makes a command time out instead of blocking the caller.
    probe.stall_ms.store(300, Ordering::Release);
    std::thread::sleep(Duration::from_millis(20));
    let r = lp.commands.send(Command::Hold, Duration::from_millis(50));
    assert_eq!(r, Err(CommandError::Timeout { timeout_ms: 50 }));
    let exit = lp.stopper.stop(Duration::from_secs(2)).expect("stops");
    // The object stayed clamped through hold and safe stop.
    assert!(probe.clamped.load(Ordering::Acquire));
    assert_eq!(exit.engine.state(), EngineState::Stopped);
}

#[test]
fn the_real_time_thread_does_not_allocate_while_cycling_commanding_and_reporting() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (mut engine, probe) = MockEngine::new(LiveGains::default());
    engine.on_cycle = Some(mark_rt_thread);
    engine.on_stop = Some(unmark_rt_thread);
    probe.missing_every.store(3, Ordering::Release); // events flow too
    let mut lp = rt::spawn(engine, settings_1khz()).expect("spawn");
    let t = Duration::from_millis(500);
    while lp.monitor.cycles() < 50 {
        std::thread::sleep(Duration::from_millis(5));
    }
    RT_ALLOCATIONS.store(0, Ordering::Release);
    let before = lp.monitor.cycles();
    for i in 0..20 {
        let _ = lp.commands.send(
            if i % 2 == 0 {
                Command::Clamp
            } else {
                Command::Release
            },
            t,
        );
        let _ = lp.commands.send(Command::Hold, t);
        std::thread::sleep(Duration::from_millis(10));
        while lp.events.pop().is_ok() {}
        while lp.reports.pop().is_ok() {}
    }
    let cycles = lp.monitor.cycles() - before;
    let allocations = RT_ALLOCATIONS.load(Ordering::Acquire);
    let exit = lp.stopper.stop(Duration::from_secs(2)).expect("stops");
    println!(
        "{cycles} cycles, {} commands, {} events: {allocations} allocations on the RT thread",
        exit.stats.commands_applied + exit.stats.commands_refused,
        exit.stats.pdo_missing[3]
    );
    assert!(cycles >= 150, "{cycles}");
    assert_eq!(allocations, 0);
}

#[test]
fn a_pace_below_one_slows_the_loop_and_bad_paces_are_refused() {
    let c = Config::default();
    let s = LoopSettings::from_config(&c, 0.1).expect("pace 0.1");
    assert_eq!(s.period, Duration::from_millis(10));
    let slow = LoopSettings::from_config(&c, 2e-4).expect("pace 2e-4: a 5 s period");
    assert!(
        (slow.period.as_secs_f64() - 5.0).abs() < 1e-6,
        "{:?}",
        slow.period
    );
    // 1e-30 used to panic in `Duration::from_secs_f64` (issue 21); 1e-5 slows 1 kHz to 100 s.
    for bad in [
        0.0,
        -1.0,
        1.5,
        f64::NAN,
        f64::INFINITY,
        1e-30,
        1e-300,
        f64::MIN_POSITIVE,
        5e-324,
        1e-5,
    ] {
        let e = LoopSettings::from_config(&c, bad).expect_err("bad pace");
        assert!(e.to_string().contains("--pace"), "{e}");
    }
}
