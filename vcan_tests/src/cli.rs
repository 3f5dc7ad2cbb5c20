//! The command lines of `clampd-sim` ([`SimCli`], its `sweep` [`SweepCli`]) and `clampd-emu`
//! ([`EmuCli`]), with clap (derive) and the value types of `clampd::cli` (the pace, times, the
//! packaging options `--completions SHELL` and `--man DIR`). Usage errors exit 2, naming the
//! option and the value.

use std::collections::BTreeMap;
use std::path::PathBuf;

use clampd::cli::{Generate, Pace, Seconds};
use clap::{Args, Parser, Subcommand};

use crate::sweep::{self, Grid, Loading, SweepError};

/// The repository's example configuration, the default of `--config`.
pub const DEFAULT_CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/clampd.toml");

/// `--config` and `--urdf`, as `clampd-sim`, its sweep and `clampd-emu` take them.
#[derive(Debug, Clone, Args)]
pub struct Setup {
    /// The daemon configuration: buses, nodes, CAN-level joint units, the controller
    /// [default: config/clampd.toml of the repository]
    #[arg(long, value_name = "FILE", default_value = DEFAULT_CONFIG, hide_default_value = true)]
    pub config: PathBuf,
    /// The robot's URDF [default: the configuration's, or the repository's if that is absent]
    #[arg(long, value_name = "FILE")]
    pub urdf: Option<PathBuf>,
}

/// The daemon's control loop and CANopen master against the emulated robot over the
/// in-memory bus, in simulated time.
///
/// With no scenario: runs the paper's experiments and the HQP-vs-baselines comparison into --out
/// (reports, telemetry, figures) and exits 1 if an outcome differs from the paper's.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "clampd-sim",
    version,
    propagate_version = true,
    args_conflicts_with_subcommands = true,
    after_help = "Exit codes: 0 success, 1 a failed run or an outcome unlike the paper's, 2 usage, \
                  configuration or scenario error."
)]
pub struct SimCli {
    /// Scenario files to run (none: the paper's experiments)
    #[arg(value_name = "SCENARIO.toml")]
    pub scenarios: Vec<PathBuf>,
    /// Configuration and URDF.
    #[command(flatten)]
    pub setup: Setup,
    /// Write each scenario's run report (JSON) here
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// Write each scenario's telemetry (CSV) here
    #[arg(long, value_name = "FILE")]
    pub telemetry: Option<PathBuf>,
    /// Output directory of the paper's experiments
    #[arg(long, value_name = "DIR", default_value = "out")]
    pub out: PathBuf,
    /// Pace the simulation to X × real time, X in [0.001, 1000] [default: as fast as possible]
    #[arg(long, value_name = "X", value_parser = Pace::simulation, allow_hyphen_values = true)]
    pub pace: Option<Pace>,
    /// Record every N-th cycle in the telemetry (N >= 1) [default: 1]
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..), allow_hyphen_values = true)]
    pub decimate: Option<u32>,
    /// Draw no figures
    #[arg(long)]
    pub no_plots: bool,
    /// Completions and man pages.
    #[command(flatten)]
    pub generate: Generate,
    /// A subcommand instead of scenarios.
    #[command(subcommand)]
    pub command: Option<SimCommand>,
}

/// `clampd-sim`'s subcommands.
#[derive(Debug, Clone, Subcommand)]
pub enum SimCommand {
    /// The capacity map: box mass × true μ × loading, each cell a closed-loop run
    ///
    /// Each cell is held, slipped or lost, against the friction capacity 2 μ f_max. Writes
    /// DIR/sweep/sweep.json, capacity_map.png and the cells' scenarios (re-run one with
    /// `clampd-sim DIR/sweep/scenarios/NAME.toml`); exits 1 if a holdable cell
    /// (m g <= 0.9 × 2 μ f_max) was not held. See docs/capacity.md.
    Sweep(SweepCli),
}

/// A list of numbers: `a,b,c` or `start:stop:step`.
#[derive(Debug, Clone, PartialEq)]
pub struct List(pub Vec<f64>);

/// A list of loadings: `lifted,gradual,stacked`.
#[derive(Debug, Clone, PartialEq)]
pub struct Loadings(pub Vec<Loading>);

/// One number within `[lo, hi]`, in the list syntax of the sweep (so the messages agree).
fn one(option: &'static str, s: &str, lo: f64, hi: f64, what: &str) -> Result<f64, SweepError> {
    let v = sweep::parse_values(option, s, lo, hi)?;
    match v.as_slice() {
        [x] => Ok(*x),
        _ => Err(SweepError::Option {
            option,
            value: s.to_string(),
            reason: what.to_string(),
        }),
    }
}

/// `clampd-sim sweep`'s options.
#[derive(Debug, Clone, Args)]
pub struct SweepCli {
    /// The preset grid (small: 12 cells, full: 234); --masses, --mu and --loadings replace its
    /// axes
    #[arg(long, value_name = "small|full", value_parser = Grid::preset)]
    pub grid: Option<Grid>,
    /// Box masses (kg, each in [0.01, 50]): a,b,c or start:stop:step
    #[arg(long, value_name = "LIST", value_parser = |s: &str| sweep::parse_values("--masses", s, 0.01, 50.0).map(List))]
    pub masses: Option<List>,
    /// True friction coefficients μ (each in [0.01, 2]): a,b,c or start:stop:step
    #[arg(long, value_name = "LIST", value_parser = |s: &str| sweep::parse_values("--mu", s, 0.01, 2.0).map(List))]
    pub mu: Option<List>,
    /// Loadings: lifted, gradual, stacked, comma-separated
    #[arg(long, value_name = "LIST", value_parser = |s: &str| sweep::parse_loadings(s).map(Loadings))]
    pub loadings: Option<Loadings>,
    /// A constant squeeze of N newtons (in [0.1, 1000]) instead of eq. (9)'s optimum
    #[arg(long, value_name = "N", value_parser = |s: &str| one("--constant-squeeze", s, 0.1, 1000.0, "one force in N"))]
    pub constant_squeeze: Option<f64>,
    /// Before each clamp the operator tells the box's mass times S (expect_load; S in [0, 10])
    /// [default: 1]
    #[arg(long, value_name = "S", conflicts_with = "no_prior", value_parser = |s: &str| one("--prior", s, 0.0, 10.0, "one factor"))]
    pub prior: Option<f64>,
    /// Tell nothing before the clamps (the slip reflex alone)
    #[arg(long)]
    pub no_prior: bool,
    /// Delays of the first stacked load, s (each in [0, 30]): one stacked cell per delay, named
    /// ..._dD [default: 0]
    #[arg(long, value_name = "LIST", value_parser = |s: &str| sweep::parse_values("--load-delays", s, 0.0, 30.0).map(List))]
    pub load_delays: Option<List>,
    /// Configuration and URDF.
    #[command(flatten)]
    pub setup: Setup,
    /// Output directory (the map goes to DIR/sweep)
    #[arg(long, value_name = "DIR", default_value = "out")]
    pub out: PathBuf,
    /// Cells run at once, 1..=256 [default: the CPUs available]
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=256))]
    pub jobs: Option<u16>,
    /// Draw no capacity map
    #[arg(long)]
    pub no_plots: bool,
    /// Redraw the capacity_map.png and the table of an earlier DIR/sweep/sweep.json, run nothing
    #[arg(long, value_name = "SWEEP.json")]
    pub replot: Option<PathBuf>,
}

impl SweepCli {
    /// The grid: the preset (default small) with the axes and the prior given replaced.
    pub fn grid(&self) -> Grid {
        let mut g = self.grid.clone().unwrap_or_else(Grid::small);
        if let Some(List(m)) = &self.masses {
            g.masses = m.clone();
        }
        if let Some(List(m)) = &self.mu {
            g.mus = m.clone();
        }
        if let Some(Loadings(l)) = &self.loadings {
            g.loadings = l.clone();
        }
        if let Some(List(d)) = &self.load_delays {
            g.load_delays = d.clone();
        }
        if self.no_prior {
            g.prior = None;
        } else if let Some(p) = self.prior {
            g.prior = Some(p);
        }
        g
    }

    /// The squeeze of every cell.
    pub fn squeeze(&self) -> sweep::Squeeze {
        self.constant_squeeze
            .map_or(sweep::Squeeze::Optimized, sweep::Squeeze::Constant)
    }

    /// Cells run at once.
    pub fn jobs(&self) -> usize {
        self.jobs.map_or_else(sweep::default_jobs, usize::from)
    }
}

/// The emulated robot (14 CiA 402 drives, 2 F/T sensors, the physics of the arms and
/// the box) on the configuration's CAN interfaces, for hardware-in-the-loop runs of `clampd`.
///
/// Runs until SIGTERM or SIGINT, then writes the truth and exits. Times are simulated seconds from
/// the timeline start (the first physics cycle, or with --start-on-signal the first after
/// SIGUSR1). See docs/hil.md.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "clampd-emu",
    version,
    after_help = "\
SPEC: kind=heartbeat_stop,node=N,at=S[,until=S] | kind=drive_fault,node=N,code=0x2310,at=S[,until=S]
    | kind=ft_stale,sensor=0|1,at=S,until=S | kind=ft_saturate,sensor=0|1,force=N,at=S,until=S
    | kind=drop_frames|corrupt_frames,bus=NAME|INDEX,probability=P,at=S,until=S

Exit codes: 0 stopped by a signal, 1 runtime error, 2 usage, configuration, scenario or fault \
error."
)]
pub struct EmuCli {
    /// Configuration and URDF.
    #[command(flatten)]
    pub setup: Setup,
    /// Map every bus interface canN to vcanN
    #[arg(long)]
    pub vcan: bool,
    /// A scenario file (vcan_tests::scenario): the box, the model mismatch and the timeline
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Write the ground truth (JSON) here, every 2 s and on exit
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// A fault to inject (repeatable; see SPEC below; checked against the configuration)
    #[arg(long = "fault", value_name = "SPEC", value_parser = KeyValues::parse)]
    pub faults: Vec<KeyValues>,
    /// Start the timeline at SIGUSR1, not at the first physics cycle
    #[arg(long)]
    pub start_on_signal: bool,
    /// From timeline time S on, the truth file keeps the smallest pad normal forces and the
    /// largest joint-target step of a cycle (`watch`)
    #[arg(long, value_name = "S", value_parser = Seconds::parse, allow_hyphen_values = true)]
    pub watch_from: Option<Seconds>,
    /// The drive with node id N is another device on the bus (e.g. a third-party drive): the
    /// emulator's drive of that joint stays silent and its joint rests on its brake (repeatable)
    #[arg(long = "external-node", value_name = "N")]
    pub external_nodes: Vec<u8>,
    /// Completions and man pages.
    #[command(flatten)]
    pub generate: Generate,
}

/// `key=value,…` pairs, each key once (`clampd-emu --fault SPEC`; what the keys mean is checked
/// against the configuration once it is read).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyValues(pub BTreeMap<String, String>);

impl KeyValues {
    /// Parses `k=v,k=v`; blanks around keys and values and empty parts are ignored.
    pub fn parse(s: &str) -> Result<KeyValues, String> {
        let mut kv = BTreeMap::new();
        for part in s.split(',').filter(|p| !p.trim().is_empty()) {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| format!("`{part}` is not key=value"))?;
            if kv
                .insert(k.trim().to_string(), v.trim().to_string())
                .is_some()
            {
                return Err(format!("key `{}` given twice", k.trim()));
            }
        }
        if kv.is_empty() {
            return Err("no key=value pair".into());
        }
        Ok(KeyValues(kv))
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    use super::*;

    #[test]
    fn the_definitions_are_consistent() {
        SimCli::command().debug_assert();
        EmuCli::command().debug_assert();
    }

    #[test]
    fn fault_specs_are_key_value_pairs_each_key_once() {
        let kv = KeyValues::parse("kind=heartbeat_stop, node=4,at=1,until=3").expect("valid");
        assert_eq!(kv.0.get("node").map(String::as_str), Some("4"));
        assert_eq!(kv.0.len(), 4);
        assert!(
            KeyValues::parse("kind=a,kind=b")
                .unwrap_err()
                .contains("twice")
        );
        assert!(KeyValues::parse("kind").unwrap_err().contains("key=value"));
        assert!(KeyValues::parse("").is_err());
        let e = EmuCli::try_parse_from(["clampd-emu", "--fault", "node4"]).expect_err("bad");
        assert!(
            e.to_string()
                .contains("invalid value 'node4' for '--fault <SPEC>'"),
            "{e}"
        );
    }

    #[test]
    fn sweep_options_replace_the_presets_axes() {
        let cli = SimCli::try_parse_from([
            "clampd-sim",
            "sweep",
            "--grid",
            "full",
            "--masses",
            "1,2",
            "--no-prior",
            "--constant-squeeze",
            "12",
            "--jobs",
            "3",
        ])
        .expect("valid");
        let Some(SimCommand::Sweep(s)) = cli.command else {
            panic!("not a sweep");
        };
        let g = s.grid();
        assert_eq!(g.masses, [1.0, 2.0]);
        assert_eq!(g.mus, Grid::full().mus);
        assert_eq!(g.prior, None);
        assert_eq!(s.squeeze(), sweep::Squeeze::Constant(12.0));
        assert_eq!(s.jobs(), 3);
        let s = SimCli::try_parse_from(["clampd-sim", "sweep"]).expect("valid");
        let Some(SimCommand::Sweep(s)) = s.command else {
            panic!("not a sweep");
        };
        assert_eq!(s.grid(), Grid::small());
        for bad in [
            vec!["sweep", "--prior", "1", "--no-prior"],
            vec!["sweep", "--jobs", "0"],
            vec!["sweep", "--jobs", "257"],
            vec!["sweep", "--grid", "huge"],
            vec!["sweep", "--prior", "1,2"],
        ] {
            let e = SimCli::try_parse_from(std::iter::once("clampd-sim").chain(bad.clone()))
                .expect_err(&format!("{bad:?}"));
            assert_eq!(e.exit_code(), 2, "{bad:?}");
        }
    }
}
