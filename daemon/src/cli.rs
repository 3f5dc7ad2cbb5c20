//! The command lines of the project's binaries, with clap (derive): the validated value types they
//! share ([`Pace`], [`Finite`], [`Seconds`], the figure size), the packaging options every binary
//! has ([`Generate`]: `--completions SHELL`, `--man DIR`), and the command lines of `clampd`
//! ([`clampd::Cli`]) and `clampd-plot` ([`plot::PlotCli`]). `clampd-sim` and `clampd-emu` (crate
//! `vcan_tests`) build theirs from the same pieces.
//!
//! A bad value is a clap error naming the option and the value (`invalid value '2' for
//! '--pace <X>': …`), and every usage error exits 2, `--help` and `--version` exit 0.

use std::fmt;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, CommandFactory};

pub mod clampd;
pub mod plot;

/// Why a command-line value was refused; clap prefixes it with the option and the value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ValueError {
    /// Not a number at all.
    #[error("not a number")]
    NotANumber,
    /// NaN or infinite.
    #[error("not finite")]
    NotFinite,
    /// A number outside the accepted range.
    #[error("must be a number in {range}{meaning}")]
    OutOfRange {
        /// The range, as written in the docs (`(0, 1]`).
        range: &'static str,
        /// What the value means, prefixed with " (" and closed, or empty.
        meaning: &'static str,
    },
    /// Not `WxH` with both in range.
    #[error("expected WxH, each 200..=8000 pixels")]
    FigureSize,
}

/// Parses a finite `f64`.
fn finite(s: &str) -> Result<f64, ValueError> {
    let v: f64 = s.parse().map_err(|_| ValueError::NotANumber)?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(ValueError::NotFinite)
    }
}

/// How fast the engine's time runs against the wall clock: engine seconds per wall-clock second
/// (1 = real time). Checked against the range of the binary that takes it ([`Pace::daemon`],
/// [`Pace::simulation`]); always finite and positive.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Pace(f64);

impl Pace {
    /// Real time.
    pub const REAL_TIME: Pace = Pace(1.0);

    /// `clampd run --pace X`: X in (0, 1], the loop at X × `cycle_rate_hz` wall clock (the robot's
    /// loop can be slowed for tests on loaded machines, never hurried). Whether the slowed period
    /// stays within 10 s depends on the configuration: `rt::LoopSettings::from_config` checks it.
    pub fn daemon(s: &str) -> Result<Pace, ValueError> {
        let x = finite(s)?;
        if x > 0.0 && x <= 1.0 {
            Ok(Pace(x))
        } else {
            Err(ValueError::OutOfRange {
                range: "(0, 1]",
                meaning: " (a fraction of cycle_rate_hz)",
            })
        }
    }

    /// `clampd-sim --pace X`: X in [0.001, 1000] × real time. Below 1e-3 a 10 s scenario takes
    /// hours of wall clock (and the pacing clamps at 1e-6 anyway); above 1e3 pacing is
    /// indistinguishable from none.
    pub fn simulation(s: &str) -> Result<Pace, ValueError> {
        let x = finite(s)?;
        if (1e-3..=1e3).contains(&x) {
            Ok(Pace(x))
        } else {
            Err(ValueError::OutOfRange {
                range: "[0.001, 1000]",
                meaning: " (1 = real time)",
            })
        }
    }

    /// The factor.
    pub fn get(self) -> f64 {
        self.0
    }
}

impl fmt::Display for Pace {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

/// A finite number (a coordinate, a mass: the daemon checks the range of each).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Finite(pub f64);

impl Finite {
    /// Parses a finite number.
    pub fn parse(s: &str) -> Result<Finite, ValueError> {
        finite(s).map(Finite)
    }
}

/// A time in seconds, finite and `>= 0`.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Seconds(pub f64);

impl Seconds {
    /// Parses a time `>= 0` s.
    pub fn parse(s: &str) -> Result<Seconds, ValueError> {
        let t = finite(s)?;
        if t >= 0.0 {
            Ok(Seconds(t))
        } else {
            Err(ValueError::OutOfRange {
                range: "[0, ∞)",
                meaning: " (s)",
            })
        }
    }
}

/// Parses a figure size `WxH` (each 200..=8000 pixels) into the plotting options.
pub fn figure_size(s: &str) -> Result<crate::plot::PlotOptions, ValueError> {
    let (w, h) = s.split_once(['x', 'X']).ok_or(ValueError::FigureSize)?;
    let px = |v: &str| {
        v.parse::<u32>()
            .ok()
            .filter(|n| (200..=8000).contains(n))
            .ok_or(ValueError::FigureSize)
    };
    Ok(crate::plot::PlotOptions {
        width: px(w)?,
        height: px(h)?,
    })
}

/// The packaging options of every binary: a completion script or the man pages, generated from
/// the binary's own command-line definition (no build step). Each is exclusive: given with any
/// other argument it is a usage error.
#[derive(Debug, Clone, Default, Args)]
pub struct Generate {
    /// Print the completion script for SHELL on stdout and exit
    #[arg(
        long,
        value_name = "SHELL",
        exclusive = true,
        help_heading = "Packaging"
    )]
    pub completions: Option<clap_complete::Shell>,
    /// Write the man pages (this program's and one per subcommand) into DIR and exit.
    #[arg(long, value_name = "DIR", exclusive = true, help_heading = "Packaging")]
    pub man: Option<PathBuf>,
}

impl Generate {
    /// Does what was asked, for the command line of `C`: None if nothing was, else the exit code
    /// (0, or 1 if the man pages cannot be written).
    pub fn run<C: CommandFactory>(&self) -> Option<ExitCode> {
        if let Some(shell) = self.completions {
            let mut cmd = C::command();
            let name = cmd.get_name().to_owned();
            clap_complete::generate(shell, &mut cmd, name, &mut std::io::stdout());
            return Some(ExitCode::SUCCESS);
        }
        let dir = self.man.as_ref()?;
        match write_man_pages(C::command(), dir) {
            Ok(files) => {
                for f in files {
                    println!("wrote {}", f.display());
                }
                Some(ExitCode::SUCCESS)
            }
            Err(e) => {
                eprintln!(
                    "{}: man pages in {}: {e}",
                    C::command().get_name(),
                    dir.display()
                );
                Some(ExitCode::FAILURE)
            }
        }
    }
}

/// Writes `NAME.1` for `cmd` and `NAME-SUB.1` for each of its (visible) subcommands, nested, into
/// `dir` (created if missing); returns the files written.
pub fn write_man_pages(cmd: clap::Command, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    fn each(cmd: clap::Command, dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
        out.push(clap_mangen::Man::new(cmd.clone()).generate_to(dir)?);
        for sub in cmd.get_subcommands().filter(|s| !s.is_hide_set()).cloned() {
            each(sub, dir, out)?;
        }
        Ok(())
    }
    std::fs::create_dir_all(dir)?;
    let mut cmd = cmd.disable_help_subcommand(true);
    cmd.build();
    let mut out = Vec::new();
    each(cmd, dir, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_daemon_pace_is_a_fraction_in_0_1() {
        assert_eq!(Pace::daemon("0.02").map(Pace::get), Ok(0.02));
        assert_eq!(Pace::daemon("1").map(Pace::get), Ok(1.0));
        for bad in ["0", "-0", "1.0001", "2", "nan", "inf", "", "0x1", "1,5"] {
            assert!(Pace::daemon(bad).is_err(), "{bad:?} accepted");
        }
        assert_eq!(Pace::daemon("abc"), Err(ValueError::NotANumber));
        assert_eq!(Pace::daemon("nan"), Err(ValueError::NotFinite));
        assert!(
            Pace::daemon("2")
                .unwrap_err()
                .to_string()
                .contains("(0, 1]")
        );
    }

    #[test]
    fn the_simulation_pace_lies_in_a_thousandth_to_a_thousand() {
        assert_eq!(Pace::simulation("0.001").map(Pace::get), Ok(0.001));
        assert_eq!(Pace::simulation("1000").map(Pace::get), Ok(1000.0));
        for bad in ["0", "-1", "1e-30", "1e300", "1000.5", "nan", ""] {
            assert!(Pace::simulation(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn figure_sizes_are_wxh_within_200_to_8000() {
        let o = figure_size("640x480").expect("valid");
        assert_eq!((o.width, o.height), (640, 480));
        assert!(figure_size("640X480").is_ok());
        for bad in [
            "10x10",
            "640",
            "640x",
            "x480",
            "9000x480",
            "640x480x2",
            "-640x480",
        ] {
            assert_eq!(figure_size(bad), Err(ValueError::FigureSize), "{bad}");
        }
    }

    #[test]
    fn seconds_and_finite_numbers_refuse_what_they_should() {
        assert_eq!(Seconds::parse("1.1"), Ok(Seconds(1.1)));
        assert!(Seconds::parse("-0.5").is_err());
        assert!(Seconds::parse("inf").is_err());
        assert_eq!(Finite::parse("-0.25"), Ok(Finite(-0.25)));
        assert_eq!(Finite::parse("nan"), Err(ValueError::NotFinite));
    }
}
