//! The command line of `clampd-plot`.

use std::path::PathBuf;

use clap::Parser;

use super::{Generate, figure_size};
use crate::plot::{PlotArgs, PlotOptions};

/// The paper's figures from a telemetry recording, a comparison chart from run
/// reports.
///
/// A telemetry file (`.mcap`, or `.csv` with its `.csv.meta.json` sidecar), or the parts of one
/// rotated recording in order, gives
/// fig5_internal_force.png, fig7_disturbances.png and fig9_joint6_limit.png (a figure whose
/// columns are missing is skipped and named). Run reports (`*.json`: fields `strategy`, `held`,
/// numeric metrics such as `max_box_displacement_arm_only_m`, `max_joint_limit_violation_rad`)
/// give comparison.png. With `--export FILE` the recording is instead converted into FILE, in
/// the format its extension names (`.csv` with its sidecar, or `.mcap`).
#[derive(Debug, Clone, Parser)]
#[command(
    name = "clampd-plot",
    version,
    after_help = "Exit codes: 0 success, 1 an unreadable input or unwritable output, 2 usage error."
)]
pub struct PlotCli {
    /// Telemetry files (.mcap or .csv; the parts of one recording, in order) and run reports
    /// (names ending in .json)
    #[arg(value_name = "FILE", required = true)]
    pub files: Vec<PathBuf>,
    /// Output directory (created if missing)
    #[arg(short, long, value_name = "DIR", required_unless_present = "export")]
    pub out: Option<PathBuf>,
    /// Convert the recording (its parts, in order) into FILE instead of plotting: `.csv` (with its
    /// `.csv.meta.json` sidecar) or `.mcap`, by the extension
    #[arg(long, value_name = "FILE", conflicts_with_all = ["out", "size"])]
    pub export: Option<PathBuf>,
    /// Figure size in pixels, each 200..=8000
    #[arg(
        long,
        value_name = "WxH",
        value_parser = figure_size,
        default_value = "1600x900",
        allow_hyphen_values = true
    )]
    pub size: PlotOptions,
    /// Completions and man pages.
    #[command(flatten)]
    pub generate: Generate,
}

impl PlotCli {
    /// The parsed command: files ending in `.json` (any case) are run reports, the others are
    /// telemetry files.
    pub fn plot_args(&self) -> PlotArgs {
        let (reports, telemetry): (Vec<PathBuf>, Vec<PathBuf>) = self
            .files
            .iter()
            .cloned()
            .partition(|p| p.to_string_lossy().to_ascii_lowercase().ends_with(".json"));
        PlotArgs {
            telemetry,
            reports,
            out: self.out.clone().unwrap_or_default(),
            options: self.size,
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    use super::*;

    #[test]
    fn the_definition_is_consistent() {
        PlotCli::command().debug_assert();
    }

    #[test]
    fn files_are_classified_and_the_size_defaults() {
        let cli = PlotCli::try_parse_from(["clampd-plot", "a.csv", "r.JSON", "-o", "figs"])
            .expect("valid");
        let a = cli.plot_args();
        assert_eq!(a.telemetry, [PathBuf::from("a.csv")]);
        assert_eq!(a.reports, [PathBuf::from("r.JSON")]);
        assert_eq!(a.out, PathBuf::from("figs"));
        assert_eq!(a.options, PlotOptions::default());
        // The library parser has no use for the packaging options.
        for line in [&["--man", "d"][..], &["--completions", "bash"]] {
            assert!(matches!(
                PlotArgs::parse(line.iter().map(|s| s.to_string())),
                Err(crate::plot::PlotError::Usage(_))
            ));
        }
    }
}
