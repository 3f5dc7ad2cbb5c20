//! The capacity map's machinery (`vcan_tests::sweep`, `clampd-sim sweep`) in closed loop: the
//! classification against the emulator's ground truth, the failure list, the exit status, and
//! results that do not depend on the number of jobs.
//!
//! The cells run with the paper's constant 12 N squeeze (Fig. 5a) at μ_true = 0.4: friction holds
//! 2 · 0.4 · 12 N = 9.6 N, so a 0.4 kg box (3.9 N) is held and a 1.6 kg box (15.7 N) falls out, though
//! at f_max = 80 N it is holdable (capacity 6.5 kg) — a failure the sweep must name. A 6.4 kg box is
//! beyond 0.9 of the capacity: lost too, but not a failure.

use std::process::Command;

use vcan_tests::sim::shipped_config;
use vcan_tests::sweep::{self, Grid, Loading, Outcome, Settings, Squeeze};

fn grid() -> Grid {
    Grid {
        masses: vec![0.4, 1.6, 6.4],
        mus: vec![0.4],
        loadings: vec![Loading::Lifted],
        prior: Some(1.0),
        load_delays: vec![0.0],
    }
}

fn run(jobs: usize) -> sweep::SweepReport {
    let cfg = shipped_config().expect("shipped configuration");
    let settings = Settings {
        jobs,
        squeeze: Squeeze::Constant(12.0),
    };
    sweep::run(
        &cfg,
        std::path::Path::new("config/clampd.toml"),
        &grid(),
        &settings,
        |_| {},
    )
    .expect("sweep runs")
}

#[test]
fn a_constant_12_n_squeeze_holds_the_light_box_loses_the_heavy_one_and_the_holdable_loss_is_named()
{
    let r = run(3);
    assert_eq!(r.cells.len(), 3);
    let light = &r.cells[0];
    let heavy = &r.cells[1];
    let beyond = &r.cells[2];
    assert_eq!(light.name, "lifted_mu0p40_m0p40");
    assert_eq!(light.outcome, Outcome::Held, "{light:?}");
    assert!(light.max_slip_mm <= 5.0, "{light:?}");
    assert!(light.holdable && !light.failed());
    // The squeeze the cell ran with is the constant one (measured, within 1 N).
    assert!((light.squeeze_final_n - 12.0).abs() < 1.0, "{light:?}");

    assert_eq!(heavy.outcome, Outcome::Lost, "{heavy:?}");
    assert!(heavy.holdable && heavy.failed());
    assert!(
        heavy.true_normal_final_n < 0.5,
        "out of the grip: {heavy:?}"
    );
    assert!(
        heavy.faults.iter().any(|f| f == "contact_lost"),
        "the loss is a named fault: {heavy:?}"
    );

    assert!(!beyond.holdable, "6.4 kg > 0.9 · 2 · 0.4 · 80 N / g");
    assert_ne!(beyond.outcome, Outcome::Held, "{beyond:?}");
    assert!(!beyond.failed());

    assert_eq!(r.failures.len(), 1, "{:?}", r.failures);
    assert!(
        r.failures[0].starts_with("lifted_mu0p40_m1p60"),
        "{:?}",
        r.failures
    );
    assert!((r.modelled_capacity_kg - 2.0 * 0.15 * 80.0 / 9.81).abs() < 1e-9);
}

#[test]
fn the_results_do_not_depend_on_the_number_of_jobs() {
    let one = run(1);
    let three = run(3);
    let rows = |r: &sweep::SweepReport| serde_json::to_string(&r.cells).expect("json");
    assert_eq!(rows(&one), rows(&three));
}

#[test]
fn clampd_sim_sweep_exits_non_zero_naming_the_holdable_cell_that_was_lost() {
    let out = std::env::temp_dir().join(format!("clampd_sweep_test_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = |masses: &str| {
        Command::new(env!("CARGO_BIN_EXE_clampd-sim"))
            .args([
                "sweep",
                "--masses",
                masses,
                "--mu",
                "0.4",
                "--loadings",
                "lifted",
            ])
            .args([
                "--constant-squeeze",
                "12",
                "--no-plots",
                "--jobs",
                "1",
                "--out",
            ])
            .arg(&out)
            .output()
            .expect("clampd-sim runs")
    };
    let lost = run("1.6");
    let stderr = String::from_utf8_lossy(&lost.stderr);
    assert_eq!(lost.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("lifted_mu0p40_m1p60") && stderr.contains("lost"),
        "{stderr}"
    );
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("sweep/sweep.json")).expect("sweep.json"),
    )
    .expect("valid JSON");
    assert_eq!(json["cells"][0]["outcome"], "lost");
    assert_eq!(json["config"]["f_max_n"], 80.0);
    // The cell's scenario is written for re-running it.
    assert!(
        out.join("sweep/scenarios/lifted_mu0p40_m1p60.toml")
            .is_file()
    );

    let held = run("0.4");
    assert_eq!(
        held.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&held.stderr)
    );
    let bad = Command::new(env!("CARGO_BIN_EXE_clampd-sim"))
        .args(["sweep", "--mu", "0.1,abc"])
        .output()
        .expect("clampd-sim runs");
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--mu"));
    let _ = std::fs::remove_dir_all(&out);
}

/// The capacity map of CI (`clampd-sim sweep --grid small`: 0.8 and 2.4 kg at true μ 0.1 and 0.3,
/// lifted at once, lifted gradually and stacked, the optimized squeeze of the shipped
/// configuration), told the mass and blind: every holdable cell is held (slip ≤ 5 mm), and every
/// cell beyond the capacity that slid is named (`slip`, `contact_lost` or `object_lost`).
#[test]
fn the_small_capacity_map_holds_every_holdable_cell_told_and_blind() {
    let cfg = shipped_config().expect("shipped configuration");
    for prior in [Some(1.0), None] {
        let mut grid = Grid::small();
        grid.prior = prior;
        let r = sweep::run(
            &cfg,
            std::path::Path::new("config/clampd.toml"),
            &grid,
            &Settings {
                jobs: 2,
                squeeze: Squeeze::Optimized,
            },
            |_| {},
        )
        .expect("sweep runs");
        assert_eq!(r.cells.len(), 12);
        assert!(r.failures.is_empty(), "prior {prior:?}: {:#?}", r.failures);
        assert!(r.cells.iter().any(|c| c.holdable) && r.cells.iter().any(|c| !c.holdable));
        for c in r
            .cells
            .iter()
            .filter(|c| !c.holdable && c.max_slip_mm > 5.0)
        {
            let named = c.slip_named();
            assert!(
                named,
                "prior {prior:?}: {} slid {:.1} mm unnamed",
                c.name, c.max_slip_mm
            );
        }
    }
}
