//! `clampd-sim`: the daemon's control loop and CANopen master against the emulated robot over the
//! in-memory bus, in simulated time.
//!
//! ```text
//! clampd-sim                         # the paper's experiments → out/ (reports, telemetry, figures)
//! clampd-sim SCENARIO.toml [--report R.json] [--telemetry T.csv] [--pace X]
//! options: --config FILE (default config/clampd.toml)   --urdf FILE   --out DIR   --decimate N
//! clampd-sim sweep [--grid small|full] [--masses ..] [--mu ..] [--loadings ..] [--jobs N] [--out DIR]
//! clampd-sim --completions SHELL | --man DIR
//! ```
//!
//! The command line is `vcan_tests::cli::SimCli` (clap; usage errors exit 2).
//!
//! `sweep` is the capacity map (`vcan_tests::sweep`, `docs/capacity.md`): box mass × true μ ×
//! loading, each cell a closed-loop run, held / slipped / lost against the friction capacity; it
//! writes `DIR/sweep/{sweep.json, capacity_map.png, scenarios/}` and exits 1 if a holdable cell was
//! not held.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clampd::cli::Pace;
use clampd::config::Config;
use clap::Parser;
use vcan_tests::cli::{SimCli, SimCommand, SweepCli};
use vcan_tests::sim::{self, Report, SimOptions};
use vcan_tests::sweep;

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The paper's experiments, in the order of the paper.
const PAPER: &[&str] = &[
    "stacked_loads_constant",
    "stacked_loads_optimized",
    "push_box",
    "pull_arms",
    "push_and_pull",
    "left_arm_push",
];

/// Scenarios run once per strategy for the HQP vs baselines comparison.
const COMPARISON: &[&str] = &["pull_arms", "left_arm_push"];

/// The paper's Fig. 9: the left joint 6 reaches its upper limit (rad) in `left_arm_push`...
const J6_LIMIT: f64 = 0.8;
/// ...within the drive's static following error (true position; the target reaches it exactly)...
const J6_TOL_REACH: f64 = 2e-3;
/// ...and never exceeds it by more than this (true position, every cycle).
const J6_TOL_EXCEED: f64 = 1e-4;

fn load_config(a: &SimCli) -> Result<Config, String> {
    load_config_from(&a.setup.config, a.setup.urdf.as_deref())
}

fn load_config_from(config: &Path, urdf: Option<&Path>) -> Result<Config, String> {
    let mut cfg = Config::load(config).map_err(|e| e.to_string())?;
    cfg.urdf = match urdf {
        Some(u) => u.to_path_buf(),
        // The shipped configuration names the installed path; in the repository use the repo's URDF.
        None if !cfg.urdf.exists() => Path::new(REPO).join("config/robot/dual_arm.urdf"),
        None => cfg.urdf.clone(),
    };
    Ok(cfg)
}

fn run_one(
    cfg: &Config,
    scenario: &Path,
    report: Option<&Path>,
    opts: &SimOptions,
) -> Result<Report, String> {
    let r = sim::run_file(cfg, scenario, report, opts)
        .map_err(|e| format!("{}: {e}", scenario.display()))?;
    println!("{}", r.summary());
    Ok(r)
}

fn paper(cfg: &Config, a: &SimCli) -> Result<(), String> {
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let dir = Path::new(REPO).join("config/scenarios");
    let mut failures = Vec::new();
    let mut reports = Vec::new();
    for name in PAPER {
        let run_dir = a.out.join(name);
        std::fs::create_dir_all(&run_dir).map_err(|e| format!("{}: {e}", run_dir.display()))?;
        let opts = SimOptions {
            telemetry: Some(run_dir.join("telemetry.csv")),
            telemetry_decimation: a.decimate,
            pace: a.pace.map(Pace::get),
            stop_when_lost: false,
        };
        let report_path = run_dir.join("report.json");
        let r = run_one(
            cfg,
            &dir.join(format!("{name}.toml")),
            Some(&report_path),
            &opts,
        )?;
        if !a.no_plots {
            plot(&run_dir.join("telemetry.csv"), &run_dir)?;
        }
        reports.push((name.to_string(), r, report_path));
    }
    // HQP vs baselines on the same scenarios.
    let mut comparison = Vec::new();
    for name in COMPARISON {
        let base = vcan_tests::scenario::Scenario::from_file(dir.join(format!("{name}.toml")))
            .map_err(|e| e.to_string())?;
        for strategy in [
            vcan_tests::scenario::Strategy::Hqp,
            vcan_tests::scenario::Strategy::NullSpace,
            vcan_tests::scenario::Strategy::WeightedQp,
        ] {
            let mut s = base.clone();
            s.controller.strategy = strategy;
            let tag = format!("{name}_{}", format!("{strategy:?}").to_lowercase());
            let run_dir = a.out.join("comparison");
            std::fs::create_dir_all(&run_dir).map_err(|e| format!("{}: {e}", run_dir.display()))?;
            let mut simulation =
                sim::Simulation::new(cfg, &s).map_err(|e| format!("{tag}: {e}"))?;
            let opts = SimOptions {
                telemetry: None,
                telemetry_decimation: None,
                pace: a.pace.map(Pace::get),
                stop_when_lost: false,
            };
            let r = simulation.run(&opts).map_err(|e| format!("{tag}: {e}"))?;
            println!("{}", r.summary());
            let path = run_dir.join(format!("{tag}.json"));
            sim::write_json(&path, &r).map_err(|e| e.to_string())?;
            comparison.push((tag, r, path));
        }
    }
    if !a.no_plots {
        let paths: Vec<PathBuf> = comparison.iter().map(|c| c.2.clone()).collect();
        plot_comparison(&paths, &a.out.join("comparison"))?;
    }
    println!(
        "\n{:<28} {:>6} {:>10} {:>10} {:>12} {:>12} {:>12} {:>10}",
        "scenario",
        "held",
        "slip mm",
        "drop mm",
        "arm-disp mm",
        "limit rad",
        "left j6 max",
        "F_fin N"
    );
    for (name, r, _) in reports.iter().chain(comparison.iter()) {
        println!(
            "{:<28} {:>6} {:>10.2} {:>10.2} {:>12.2} {:>12.4} {:>12.5} {:>10.1}",
            name,
            if r.held { "yes" } else { "no" },
            r.max_slip_m * 1e3,
            r.box_drop_m * 1e3,
            r.max_box_displacement_arm_only_m * 1e3,
            r.max_joint_limit_violation_rad,
            r.max_left_j6_rad,
            r.internal_force_final_n
        );
    }
    // The paper's outcomes, checked.
    let get = |n: &str| {
        reports
            .iter()
            .find(|(name, _, _)| name == n)
            .map(|(_, r, _)| r)
    };
    if let Some(r) = get("stacked_loads_constant")
        && r.held
        && r.max_slip_m < 0.005
    {
        failures.push("stacked_loads_constant: the 12 N squeeze was expected to let the box slip (paper Fig. 5a)".to_string());
    }
    for n in [
        "stacked_loads_optimized",
        "push_box",
        "pull_arms",
        "push_and_pull",
        "left_arm_push",
    ] {
        if let Some(r) = get(n)
            && !r.held
        {
            failures.push(format!("{n}: the box was not held"));
        }
    }
    for (name, r, _) in &reports {
        if r.max_joint_limit_violation_rad > 1e-3 {
            failures.push(format!(
                "{name}: a joint exceeded its limit by {:.4} rad",
                r.max_joint_limit_violation_rad
            ));
        }
    }
    // Fig. 9: joint 6 reaches its limit and does not exceed it, with every strategy.
    for (name, r, _) in reports.iter().chain(comparison.iter()) {
        if !name.starts_with("left_arm_push") {
            continue;
        }
        if r.max_left_j6_rad < J6_LIMIT - J6_TOL_REACH {
            failures.push(format!(
                "{name}: left j6 reached {:.4} rad, short of its {J6_LIMIT} rad limit (paper Fig. 9)",
                r.max_left_j6_rad
            ));
        }
        if r.max_left_j6_rad > J6_LIMIT + J6_TOL_EXCEED {
            failures.push(format!(
                "{name}: left j6 reached {:.5} rad, beyond its {J6_LIMIT} rad limit",
                r.max_left_j6_rad
            ));
        }
    }
    for n in ["pull_arms", "left_arm_push"] {
        if let Some(r) = get(n)
            && r.max_box_displacement_arm_only_m > 0.005
        {
            failures.push(format!(
                "{n}: the box moved {:.1} mm under forces on the arms only (bound 5 mm)",
                r.max_box_displacement_arm_only_m * 1e3
            ));
        }
    }
    println!("\noutputs in {}", a.out.display());
    if failures.is_empty() {
        println!("the paper's outcomes were reproduced");
        Ok(())
    } else {
        Err(format!(
            "outcomes differ from the paper:\n  {}",
            failures.join("\n  ")
        ))
    }
}

fn plot(telemetry: &Path, out: &Path) -> Result<(), String> {
    let opts = clampd::plot::PlotOptions::default();
    clampd::plot::plot_file(telemetry, out, &opts)
        .map(|_| ())
        .map_err(|e| format!("plot {}: {e}", telemetry.display()))
}

fn plot_comparison(reports: &[PathBuf], out: &Path) -> Result<(), String> {
    let mut rs = Vec::new();
    for p in reports {
        rs.push(clampd::plot::read_report(p).map_err(|e| format!("{}: {e}", p.display()))?);
    }
    let opts = clampd::plot::PlotOptions::default();
    clampd::plot::plot_comparison(&rs, &out.join("comparison.png"), &opts)
        .map_err(|e| format!("comparison plot: {e}"))
}

/// `clampd-sim sweep`: Ok(true) if every holdable cell was held.
fn sweep_main(a: &SweepCli) -> Result<bool, String> {
    if let Some(json) = &a.replot {
        let report = sweep::SweepReport::read_json(json).map_err(|e| e.to_string())?;
        let png = json.with_file_name("capacity_map.png");
        report.plot(&png).map_err(|e| e.to_string())?;
        println!("{}\n{}", report.table(), png.display());
        return Ok(report.failures.is_empty());
    }
    let cfg = load_config_from(&a.setup.config, a.setup.urdf.as_deref())?;
    let dir = a.out.join("sweep");
    let scenarios = dir.join("scenarios");
    std::fs::create_dir_all(&scenarios).map_err(|e| format!("{}: {e}", scenarios.display()))?;
    let grid = a.grid();
    let squeeze = a.squeeze();
    let jobs = a.jobs();
    let cells = grid.cells();
    println!(
        "sweep: {} cells ({} masses × {} μ × {} loadings), {} jobs, {:?} squeeze",
        cells.len(),
        grid.masses.len(),
        grid.mus.len(),
        grid.loadings.len(),
        jobs.min(cells.len()),
        squeeze
    );
    // Each cell's scenario, so that any cell can be re-run: clampd-sim DIR/sweep/scenarios/NAME.toml
    for spec in &cells {
        let toml = spec.scenario_toml(squeeze, cfg.controller.object_admittance.max_pose_speed);
        let path = scenarios.join(format!("{}.toml", spec.name()));
        std::fs::write(&path, toml).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let done = std::sync::atomic::AtomicUsize::new(0);
    let n = cells.len();
    let settings = sweep::Settings { jobs, squeeze };
    let report = sweep::run(&cfg, &a.setup.config, &grid, &settings, |c| {
        let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        eprintln!(
            "[{k:>3}/{n}] {:<28} {:<8} slip {:>7.1} mm  squeeze final {:>5.1} N peak {:>5.1} N  {}",
            c.name,
            c.outcome.name(),
            c.max_slip_mm,
            c.squeeze_final_n,
            c.squeeze_peak_n,
            c.warnings
                .iter()
                .chain(&c.faults)
                .cloned()
                .collect::<Vec<_>>()
                .join(",")
        );
    })
    .map_err(|e| e.to_string())?;
    let json = dir.join("sweep.json");
    report.write_json(&json).map_err(|e| e.to_string())?;
    if !a.no_plots {
        report
            .plot(&dir.join("capacity_map.png"))
            .map_err(|e| e.to_string())?;
    }
    println!("{}", report.table());
    println!("outputs in {}", dir.display());
    if report.failures.is_empty() {
        println!("every holdable cell was held");
        Ok(true)
    } else {
        eprintln!(
            "clampd-sim sweep: {} holdable cell(s) not held:\n  {}",
            report.failures.len(),
            report.failures.join("\n  ")
        );
        Ok(false)
    }
}

fn main() -> ExitCode {
    // Usage errors exit 2, --help and --version 0 (clap).
    let a = SimCli::parse();
    if let Some(code) = a.generate.run::<SimCli>() {
        return code;
    }
    if let Some(SimCommand::Sweep(sweep)) = &a.command {
        return match sweep_main(sweep) {
            Ok(true) => ExitCode::SUCCESS,
            Ok(false) => ExitCode::FAILURE,
            Err(e) => {
                eprintln!("clampd-sim sweep: {e}");
                ExitCode::from(2)
            }
        };
    }
    let cfg = match load_config(&a) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("clampd-sim: configuration: {e}");
            return ExitCode::from(2);
        }
    };
    let result = if a.scenarios.is_empty() {
        paper(&cfg, &a)
    } else {
        let opts = SimOptions {
            telemetry: a.telemetry.clone(),
            telemetry_decimation: a.decimate,
            pace: a.pace.map(Pace::get),
            stop_when_lost: false,
        };
        a.scenarios
            .iter()
            .try_for_each(|s| run_one(&cfg, s, a.report.as_deref(), &opts).map(|_| ()))
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("clampd-sim: {e}");
            ExitCode::FAILURE
        }
    }
}
