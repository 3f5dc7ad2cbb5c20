//! `clampd-plot <telemetry.csv> [report.json ...] --out DIR`: the paper's figures from a telemetry
//! file and a comparison chart from run reports (see `clampd::plot`; the command line is
//! `clampd::cli::plot::PlotCli`).

use std::process::ExitCode;

use clampd::cli::plot::PlotCli;
use clampd::plot;
use clap::Parser;

fn main() -> ExitCode {
    // Usage errors exit 2, --help and --version 0 (clap).
    let cli = PlotCli::parse();
    if let Some(code) = cli.generate.run::<PlotCli>() {
        return code;
    }
    match plot::run(&cli.plot_args()) {
        Ok(report) => {
            for path in &report.written {
                println!("wrote {}", path.display());
            }
            for s in &report.skipped {
                println!(
                    "skipped {}: no column `{}`",
                    s.figure.file_name(),
                    s.missing_column
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("clampd-plot: {e}");
            ExitCode::FAILURE
        }
    }
}
