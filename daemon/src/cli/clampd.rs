//! The command line of `clampd`: `run` (the default), `check-config`, and `ctl` with one
//! subcommand per operator command.

use std::path::PathBuf;

use clap::error::ErrorKind;
use clap::{Args, CommandFactory, Parser, Subcommand, ValueEnum};

use super::{Finite, Generate, Pace};
use crate::ctl::{RecordAction, Request};

/// Exit codes, shown below every `--help`.
const EXIT_CODES: &str = "\
Exit codes: 0 success, 1 runtime failure (including a refused ctl command), 2 usage or \
configuration error, 3 a clamped object whose drives cannot be enabled (clampd run; systemd \
does not restart it).";

/// The dual-arm clamping daemon (14 CiA 402 drives and 2 F/T sensors over SocketCAN).
///
/// Without a command it runs the daemon (`clampd run`).
#[derive(Debug, Clone, Parser)]
#[command(name = "clampd", version, propagate_version = true, after_help = EXIT_CODES)]
pub struct Cli {
    /// The configuration file [default: /etc/clampd/clampd.toml]
    #[arg(short, long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// `run`'s options, for `clampd` without a command.
    #[command(flatten)]
    pub run: RunArgs,
    /// Completions and man pages.
    #[command(flatten)]
    pub generate: Generate,
    /// What to do (default: run).
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// A `clampd` command.
#[derive(Debug, Clone, Subcommand)]
pub enum Command {
    /// Run the daemon (the default; systemd: Type=notify)
    ///
    /// Runs every check of `check-config` before the first CAN frame, then brings the buses up
    /// (NMT, SDO set-up, CiA 402 enable with target = actual, F/T tare) and runs the cyclic loop
    /// until SIGTERM.
    #[command(after_help = EXIT_CODES)]
    Run(RunArgs),
    /// Validate the configuration, print it resolved and the bus-load table
    ///
    /// Runs every check `clampd run` runs before its first CAN frame (the file, the URDF loaded
    /// and the model built, frames, ctl.group, directories, rt.cpu), prints the configuration
    /// with every default filled in and the worst-case bus-load table; exits 2 on any error,
    /// listing all.
    #[command(after_help = EXIT_CODES)]
    CheckConfig(CheckConfigArgs),
    /// Send one operator command to the running daemon over its ctl socket
    #[command(after_help = EXIT_CODES)]
    Ctl(CtlArgs),
}

/// `clampd run`'s options.
#[derive(Debug, Clone, Default, Args)]
pub struct RunArgs {
    /// Run the loop at X × cycle_rate_hz wall clock, X in (0, 1] (e.g. 0.1: a 1 kHz
    /// configuration at 100 Hz), for tests on loaded machines
    #[arg(long, value_name = "X", value_parser = Pace::daemon, allow_hyphen_values = true)]
    pub pace: Option<Pace>,
}

/// `clampd check-config`'s options.
#[derive(Debug, Clone, Default, Args)]
pub struct CheckConfigArgs {
    /// Check the file alone (not the URDF, groups, directories or CPUs of this machine)
    #[arg(long)]
    pub skip_files: bool,
}

/// `clampd ctl`'s options and command.
#[derive(Debug, Clone, Args)]
pub struct CtlArgs {
    /// The ctl socket [default: ctl.socket of the configuration]
    #[arg(long, value_name = "PATH")]
    pub socket: Option<PathBuf>,
    /// The operator command.
    #[command(subcommand)]
    pub command: CtlCommand,
}

/// An operator command (one request of the ctl protocol).
#[derive(Debug, Clone, PartialEq, Subcommand)]
pub enum CtlCommand {
    /// Print the engine's status and the loop's statistics (JSON)
    Status,
    /// Approach, squeeze and hold the object
    Clamp,
    /// Release the object
    Release,
    /// Hold the current position
    Hold,
    /// Move the desired object pose (base frame `torso`)
    #[command(allow_negative_numbers = true)]
    MoveObject {
        /// x (m)
        #[arg(value_name = "X", value_parser = Finite::parse)]
        x: Finite,
        /// y (m)
        #[arg(value_name = "Y", value_parser = Finite::parse)]
        y: Finite,
        /// z (m)
        #[arg(value_name = "Z", value_parser = Finite::parse)]
        z: Finite,
        /// Roll (rad); without ROLL PITCH YAW the desired orientation is kept
        #[arg(value_name = "ROLL", value_parser = Finite::parse, requires = "yaw")]
        roll: Option<Finite>,
        /// Pitch (rad)
        #[arg(value_name = "PITCH", value_parser = Finite::parse)]
        pitch: Option<Finite>,
        /// Yaw (rad)
        #[arg(value_name = "YAW", value_parser = Finite::parse)]
        yaw: Option<Finite>,
    },
    /// Re-latch the object's weight estimate (Clamped only)
    TareObject,
    /// Tell the slip guard the object weighs about KG (0 clears it), for the clamp in progress or
    /// the next
    #[command(allow_negative_numbers = true)]
    ExpectLoad {
        /// The mass in kg, within [0, 100]
        #[arg(value_name = "KG", value_parser = Finite::parse)]
        mass_kg: Finite,
    },
    /// Switch the squeeze: eq. (9)'s optimum or the constant `constant_force` (Fig. 5)
    Squeeze {
        /// The squeeze
        #[arg(value_enum)]
        mode: SqueezeMode,
    },
    /// Clear latched faults
    ResetFault,
    /// Start or stop telemetry recording
    Record {
        /// Start or stop
        #[arg(value_enum)]
        action: RecordArg,
    },
}

/// `clampd ctl squeeze MODE`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SqueezeMode {
    /// The optimized internal wrench of eq. (9)
    Optimized,
    /// The constant `internal_force.constant_force`
    Constant,
}

/// `clampd ctl record ACTION`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RecordArg {
    /// Start recording
    Start,
    /// Stop recording
    Stop,
}

impl CtlCommand {
    /// The ctl request this command sends.
    pub fn request(&self) -> Request {
        match *self {
            CtlCommand::Status => Request::Status,
            CtlCommand::Clamp => Request::Clamp,
            CtlCommand::Release => Request::Release,
            CtlCommand::Hold => Request::Hold,
            CtlCommand::MoveObject {
                x,
                y,
                z,
                roll,
                pitch,
                yaw,
            } => Request::MoveObject {
                position: [x.0, y.0, z.0],
                rpy: match (roll, pitch, yaw) {
                    (Some(r), Some(p), Some(y)) => Some([r.0, p.0, y.0]),
                    _ => None,
                },
            },
            CtlCommand::TareObject => Request::TareObject,
            CtlCommand::ExpectLoad { mass_kg } => Request::ExpectLoad { mass_kg: mass_kg.0 },
            CtlCommand::Squeeze { mode } => Request::SetSqueeze {
                mode: match mode {
                    SqueezeMode::Optimized => control::config::ForceMode::Optimized,
                    SqueezeMode::Constant => control::config::ForceMode::Constant,
                },
            },
            CtlCommand::ResetFault => Request::ResetFault,
            CtlCommand::Record { action } => Request::Record {
                action: match action {
                    RecordArg::Start => RecordAction::Start,
                    RecordArg::Stop => RecordAction::Stop,
                },
            },
        }
    }
}

impl Cli {
    /// The command to run: `run` when none was given (with the options given before it). A
    /// `--pace` before another command is a usage error.
    pub fn resolve(&self) -> Result<Command, clap::Error> {
        match (&self.command, self.run.pace) {
            (None, _) => Ok(Command::Run(self.run.clone())),
            (Some(Command::Run(r)), outer) => Ok(Command::Run(RunArgs {
                pace: r.pace.or(outer),
            })),
            (Some(_), Some(_)) => Err(Cli::command().error(
                ErrorKind::ArgumentConflict,
                "--pace is an option of `clampd run`",
            )),
            (Some(c), None) => Ok(c.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(line: &str) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("clampd").chain(line.split_whitespace()))
    }

    fn ctl(line: &str) -> Result<Request, clap::Error> {
        match parse(&format!("ctl {line}"))?.resolve()? {
            Command::Ctl(c) => Ok(c.command.request()),
            other => panic!("{line}: {other:?}"),
        }
    }

    #[test]
    fn the_definition_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn no_command_is_run_and_options_go_before_or_after_the_command() {
        for line in [
            "",
            "--config /etc/clampd/clampd.toml",
            "run --config c.toml --pace 0.02",
            "--config c.toml run --pace 0.02",
            "--pace 0.02 run -c c.toml",
            "--pace 0.02",
        ] {
            let cli = parse(line).unwrap_or_else(|e| panic!("{line:?}: {e}"));
            let Ok(Command::Run(r)) = cli.resolve() else {
                panic!("{line:?} is not run");
            };
            assert_eq!(r.pace.is_some(), line.contains("--pace"), "{line:?}");
        }
        let cli = parse("--config a.toml check-config --skip-files").expect("valid");
        assert_eq!(cli.config, Some(PathBuf::from("a.toml")));
        assert!(matches!(
            cli.resolve(),
            Ok(Command::CheckConfig(CheckConfigArgs { skip_files: true }))
        ));
        let cli = parse("--pace 0.5 check-config").expect("parses");
        assert_eq!(
            cli.resolve().map_err(|e| e.kind()).err(),
            Some(ErrorKind::ArgumentConflict)
        );
    }

    #[test]
    fn command_lines_map_to_requests() {
        assert_eq!(ctl("status").ok(), Some(Request::Status));
        assert_eq!(
            ctl("--socket /run/x.sock move-object 0.5 -0.1 0.3").ok(),
            Some(Request::MoveObject {
                position: [0.5, -0.1, 0.3],
                rpy: None
            })
        );
        assert_eq!(
            ctl("move-object 0.5 0 0.3 0 0 -0.1").ok(),
            Some(Request::MoveObject {
                position: [0.5, 0.0, 0.3],
                rpy: Some([0.0, 0.0, -0.1])
            })
        );
        assert_eq!(
            ctl("squeeze constant").ok(),
            Some(Request::SetSqueeze {
                mode: control::config::ForceMode::Constant
            })
        );
        assert_eq!(
            ctl("record stop").ok(),
            Some(Request::Record {
                action: RecordAction::Stop
            })
        );
        assert_eq!(
            ctl("expect-load 2.5").ok(),
            Some(Request::ExpectLoad { mass_kg: 2.5 })
        );
    }

    #[test]
    fn bad_command_lines_are_usage_errors_naming_the_problem() {
        for (line, needle) in [
            ("", "Usage"),
            ("fly", "'fly'"),
            ("move-object 1 2", "<Z>"),
            ("move-object 1 2 3 0 0", "<YAW>"),
            ("move-object 1 2 nan", "not finite"),
            ("move-object 1 2 abc", "'abc' for '<Z>'"),
            ("record pause", "'pause'"),
            ("squeeze hard", "optimized"),
            ("expect-load", "<KG>"),
            ("status --turbo", "--turbo"),
        ] {
            let e = ctl(line).expect_err(line);
            assert_eq!(e.exit_code(), 2, "{line}");
            assert!(e.to_string().contains(needle), "{line}: {e}");
        }
    }
}
