//! Speed of the closed loop: the daemon's engine and CANopen master against the emulated robot over
//! the in-memory bus, clamped, in simulated time (`push_box` after the clamp, the support removal and
//! the weight tare, box pushes included).
//!
//! One iteration is 100 control cycles (0.1 s simulated). Criterion's throughput is in cycles per
//! second, so **K elem/s = simulated seconds per wall second** (the real-time factor). Two
//! variants: the default pipelined loop (the physics of cycle k+1 on a second thread while the
//! engine computes cycle k) and the sequential loop. After the criterion runs, the bench prints a
//! breakdown of where a cycle's wall time goes (engine step, emulator side, physics, waiting).

use clampd::rt::EngineState;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::path::Path;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{Simulation, shipped_config};

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
/// Cycles per criterion iteration.
const CYCLES: u64 = 100;
/// Scenario cycles run before measuring: clamp, support removed (1.5 s), tare (2.5 s), first push
/// starts at 4 s.
const SETTLE: u64 = 3500;

fn clamped_sim(pipelined: bool) -> Simulation {
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_file(Path::new(REPO).join("config/scenarios/push_box.toml"))
        .expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    sim.set_pipelined(pipelined).expect("physics thread");
    sim.run_cycles(SETTLE).expect("settle");
    assert_eq!(
        sim.engine().state(),
        EngineState::Clamped,
        "clamped before measuring"
    );
    sim
}

fn print_breakdown(name: &str, sim: &Simulation, before: vcan_tests::sim::SimProfile) {
    let d = sim.profile().since(&before);
    if d.cycles == 0 {
        // this variant was filtered out on the command line
        return;
    }
    let [total, emu, step, rest, physics, wait] = d.per_cycle_us();
    // The breakdown covers criterion's warm-up and measurement of this variant.
    println!(
        "{name}: {:.1}x real time over {} cycles; per cycle {total:.1} us = engine step {step:.1} \
         + engine SYNC/PDO receive and scenario {rest:.1} + emulator side {emu:.1} \
         (physics {physics:.1} us per cycle on {}, waited for {wait:.1}; {} of {} steps ahead, \
         {} withdrawn, {} not started: waiting cost more than stepping)",
        d.speed(0.001),
        d.cycles,
        if d.timing.pipelined_steps > 0 {
            "the second thread"
        } else {
            "this thread, inside the emulator side"
        },
        d.timing.pipelined_steps,
        d.timing.steps,
        d.timing.withdrawn_steps,
        d.timing.suspended_steps,
    );
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("closed_loop_push_box_clamped");
    g.throughput(Throughput::Elements(CYCLES));
    for (name, pipelined) in [("pipelined", true), ("sequential", false)] {
        let mut sim = clamped_sim(pipelined);
        let before = sim.profile();
        g.bench_function(name, |b| {
            b.iter(|| sim.run_cycles(CYCLES).expect("closed loop"))
        });
        assert_eq!(sim.engine().state(), EngineState::Clamped, "still clamped");
        print_breakdown(name, &sim, before);
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
