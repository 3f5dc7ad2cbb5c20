//! `clampd-plot <telemetry.csv> [report.json ...] --out DIR`: the paper's figures from a telemetry
//! file and a comparison chart from run reports (see `clampd::plot`).

use std::process::ExitCode;

use clampd::plot::{self, PlotArgs, PlotError};

fn main() -> ExitCode {
    if std::env::args().skip(1).any(|a| a == "-h" || a == "--help") {
        println!("{}", plot::USAGE);
        return ExitCode::SUCCESS;
    }
    let args = match PlotArgs::parse(std::env::args().skip(1)) {
        Ok(a) => a,
        Err(e @ PlotError::Usage(_)) => {
            eprintln!("clampd-plot: {e}");
            return ExitCode::from(2);
        }
        Err(e) => {
            eprintln!("clampd-plot: {e}");
            return ExitCode::FAILURE;
        }
    };
    match plot::run(&args) {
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
