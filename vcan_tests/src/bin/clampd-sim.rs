//! `clampd-sim`: the daemon's control loop and CANopen master against the emulated robot over the
//! in-memory bus, in simulated time.
//!
//! ```text
//! clampd-sim                         # the paper's experiments → out/ (reports, telemetry, figures)
//! clampd-sim SCENARIO.toml [--report R.json] [--telemetry T.csv] [--pace X]
//! options: --config FILE (default config/clampd.toml)   --urdf FILE   --out DIR   --decimate N
//! clampd-sim sweep [--grid small|full] [--masses ..] [--mu ..] [--loadings ..] [--jobs N] [--out DIR]
//! ```
//!
//! `sweep` is the capacity map (`vcan_tests::sweep`, `docs/capacity.md`): box mass × true μ ×
//! loading, each cell a closed-loop run, held / slipped / lost against the friction capacity; it
//! writes `DIR/sweep/{sweep.json, capacity_map.png, scenarios/}` and exits 1 if a holdable cell was
//! not held.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clampd::config::Config;
use vcan_tests::sim::{self, Report, SimOptions};
use vcan_tests::sweep::{self, Grid, Squeeze};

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

struct Args {
    scenarios: Vec<PathBuf>,
    config: PathBuf,
    urdf: Option<PathBuf>,
    report: Option<PathBuf>,
    telemetry: Option<PathBuf>,
    out: PathBuf,
    pace: Option<f64>,
    decimate: Option<u32>,
    no_plots: bool,
}

fn usage() -> &'static str {
    "usage: clampd-sim [SCENARIO.toml ...] [--config FILE] [--urdf FILE] [--report FILE] \
     [--telemetry FILE] [--out DIR] [--pace X] [--decimate N] [--no-plots]\n\
     With no scenario: runs the paper's experiments and the HQP-vs-baselines comparison into --out (default out/).\n\
     clampd-sim sweep --help: the capacity map."
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        scenarios: Vec::new(),
        config: Path::new(REPO).join("config/clampd.toml"),
        urdf: None,
        report: None,
        telemetry: None,
        out: PathBuf::from("out"),
        pace: None,
        decimate: None,
        no_plots: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = |name: &str| {
            it.next()
                .ok_or_else(|| format!("{name} needs a value\n{}", usage()))
        };
        match arg.as_str() {
            "--config" => a.config = PathBuf::from(value("--config")?),
            "--urdf" => a.urdf = Some(PathBuf::from(value("--urdf")?)),
            "--report" => a.report = Some(PathBuf::from(value("--report")?)),
            "--telemetry" => a.telemetry = Some(PathBuf::from(value("--telemetry")?)),
            "--out" => a.out = PathBuf::from(value("--out")?),
            "--pace" => {
                let v = value("--pace")?;
                let x: f64 = v
                    .parse()
                    .map_err(|_| format!("--pace: `{v}` is not a number"))?;
                // Below 1e-3 a 10 s scenario takes hours of wall clock (and the pacing clamps
                // at 1e-6 anyway); above 1e3 pacing is indistinguishable from none.
                if !(x.is_finite() && (1e-3..=1e3).contains(&x)) {
                    return Err(format!(
                        "--pace: `{v}` must be a number in [0.001, 1000] (1 = real time)"
                    ));
                }
                a.pace = Some(x);
            }
            "--decimate" => {
                let v = value("--decimate")?;
                a.decimate = Some(
                    v.parse()
                        .ok()
                        .filter(|&n: &u32| n >= 1)
                        .ok_or_else(|| format!("--decimate: `{v}` is not a positive integer"))?,
                );
            }
            "--no-plots" => a.no_plots = true,
            "-h" | "--help" => return Err(usage().to_string()),
            s if s.starts_with("--") => return Err(format!("unknown option `{s}`\n{}", usage())),
            s => a.scenarios.push(PathBuf::from(s)),
        }
    }
    Ok(a)
}

fn load_config(a: &Args) -> Result<Config, String> {
    load_config_from(&a.config, a.urdf.as_deref())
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

fn paper(cfg: &Config, a: &Args) -> Result<(), String> {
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
            pace: a.pace,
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
                pace: a.pace,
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

struct SweepArgs {
    grid: Grid,
    config: PathBuf,
    urdf: Option<PathBuf>,
    out: PathBuf,
    jobs: usize,
    squeeze: Squeeze,
    no_plots: bool,
    replot: Option<PathBuf>,
}

fn sweep_usage() -> &'static str {
    "usage: clampd-sim sweep [--grid small|full] [--masses LIST] [--mu LIST] \
     [--loadings lifted,gradual,stacked] [--constant-squeeze N] [--prior S | --no-prior] \
     [--config FILE] [--urdf FILE] [--out DIR] [--jobs N] [--no-plots]\n\
     --prior S: before each clamp the operator tells the box's mass times S (expect_load; default 1);\n\
     --no-prior: nothing is told (the reflex alone).\n\
     clampd-sim sweep --replot DIR/sweep/sweep.json: redraws its capacity_map.png and table.\n\
     LIST: a,b,c or start:stop:step. --masses, --mu and --loadings replace the preset's (default small).\n\
     Writes DIR/sweep/sweep.json, capacity_map.png and the cells' scenarios (DIR default out/);\n\
     exits 1 if a holdable cell (m g <= 0.9 * 2 mu f_max) was not held."
}

fn parse_sweep_args(args: impl Iterator<Item = String>) -> Result<SweepArgs, String> {
    let mut grid = None;
    let (mut masses, mut mus, mut loadings) = (None, None, None);
    let mut prior = None;
    let mut a = SweepArgs {
        grid: Grid::small(),
        config: Path::new(REPO).join("config/clampd.toml"),
        urdf: None,
        out: PathBuf::from("out"),
        jobs: sweep::default_jobs(),
        squeeze: Squeeze::Optimized,
        no_plots: false,
        replot: None,
    };
    let mut it = args;
    while let Some(arg) = it.next() {
        let mut value = |name: &str| {
            it.next()
                .ok_or_else(|| format!("{name} needs a value\n{}", sweep_usage()))
        };
        let e = |e: sweep::SweepError| e.to_string();
        match arg.as_str() {
            "--grid" => grid = Some(Grid::preset(&value("--grid")?).map_err(e)?),
            "--masses" => {
                masses = Some(
                    sweep::parse_values("--masses", &value("--masses")?, 0.01, 50.0).map_err(e)?,
                )
            }
            "--mu" => {
                mus = Some(sweep::parse_values("--mu", &value("--mu")?, 0.01, 2.0).map_err(e)?)
            }
            "--loadings" => {
                loadings = Some(sweep::parse_loadings(&value("--loadings")?).map_err(e)?)
            }
            "--constant-squeeze" => {
                let v = value("--constant-squeeze")?;
                let f = sweep::parse_values("--constant-squeeze", &v, 0.1, 1000.0).map_err(e)?;
                if f.len() != 1 {
                    return Err(format!("--constant-squeeze: `{v}`: one force in N"));
                }
                a.squeeze = Squeeze::Constant(f[0]);
            }
            "--prior" => {
                let v = value("--prior")?;
                let s = sweep::parse_values("--prior", &v, 0.0, 10.0).map_err(e)?;
                if s.len() != 1 {
                    return Err(format!("--prior: `{v}`: one factor"));
                }
                prior = Some(Some(s[0]));
            }
            "--no-prior" => prior = Some(None),
            "--config" => a.config = PathBuf::from(value("--config")?),
            "--urdf" => a.urdf = Some(PathBuf::from(value("--urdf")?)),
            "--out" => a.out = PathBuf::from(value("--out")?),
            "--jobs" => {
                let v = value("--jobs")?;
                a.jobs = match v.parse::<usize>() {
                    Ok(n) if (1..=256).contains(&n) => n,
                    _ => return Err(format!("--jobs: `{v}` is not a whole number in 1..=256")),
                };
            }
            "--no-plots" => a.no_plots = true,
            "--replot" => a.replot = Some(PathBuf::from(value("--replot")?)),
            "-h" | "--help" => return Err(sweep_usage().to_string()),
            s => return Err(format!("sweep: unknown argument `{s}`\n{}", sweep_usage())),
        }
    }
    if let Some(g) = grid {
        a.grid = g;
    }
    if let Some(m) = masses {
        a.grid.masses = m;
    }
    if let Some(m) = mus {
        a.grid.mus = m;
    }
    if let Some(l) = loadings {
        a.grid.loadings = l;
    }
    if let Some(p) = prior {
        a.grid.prior = p;
    }
    Ok(a)
}

/// `clampd-sim sweep`: Ok(true) if every holdable cell was held.
fn sweep_main(a: &SweepArgs) -> Result<bool, String> {
    if let Some(json) = &a.replot {
        let report = sweep::SweepReport::read_json(json).map_err(|e| e.to_string())?;
        let png = json.with_file_name("capacity_map.png");
        report.plot(&png).map_err(|e| e.to_string())?;
        println!("{}\n{}", report.table(), png.display());
        return Ok(report.failures.is_empty());
    }
    let cfg = load_config_from(&a.config, a.urdf.as_deref())?;
    let dir = a.out.join("sweep");
    let scenarios = dir.join("scenarios");
    std::fs::create_dir_all(&scenarios).map_err(|e| format!("{}: {e}", scenarios.display()))?;
    let cells = a.grid.cells();
    println!(
        "sweep: {} cells ({} masses × {} μ × {} loadings), {} jobs, {:?} squeeze",
        cells.len(),
        a.grid.masses.len(),
        a.grid.mus.len(),
        a.grid.loadings.len(),
        a.jobs.min(cells.len()),
        a.squeeze
    );
    // Each cell's scenario, so that any cell can be re-run: clampd-sim DIR/sweep/scenarios/NAME.toml
    for spec in &cells {
        let toml = spec.scenario_toml(a.squeeze, cfg.controller.object_admittance.max_pose_speed);
        let path = scenarios.join(format!("{}.toml", spec.name()));
        std::fs::write(&path, toml).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let done = std::sync::atomic::AtomicUsize::new(0);
    let n = cells.len();
    let settings = sweep::Settings {
        jobs: a.jobs,
        squeeze: a.squeeze,
    };
    let report = sweep::run(&cfg, &a.config, &a.grid, &settings, |c| {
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
    if std::env::args().nth(1).as_deref() == Some("sweep") {
        let a = match parse_sweep_args(std::env::args().skip(2)) {
            Ok(a) => a,
            Err(e) => {
                eprintln!("clampd-sim: {e}");
                return ExitCode::from(2);
            }
        };
        return match sweep_main(&a) {
            Ok(true) => ExitCode::SUCCESS,
            Ok(false) => ExitCode::FAILURE,
            Err(e) => {
                eprintln!("clampd-sim sweep: {e}");
                ExitCode::from(2)
            }
        };
    }
    let a = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("clampd-sim: {e}");
            return ExitCode::from(2);
        }
    };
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
            pace: a.pace,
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
