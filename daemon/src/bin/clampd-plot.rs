//! `clampd-plot <telemetry> [report.json ...] --out DIR`: the paper's figures from a telemetry
//! file and a comparison chart from run reports, or with `--export FILE` the recording converted
//! into the other format (see `clampd::plot`; the command line is
//! `clampd::cli::plot::PlotCli`).

use std::process::ExitCode;

use std::path::{Path, PathBuf};

use clampd::cli::plot::PlotCli;
use clampd::{plot, telemetry};
use clap::Parser;

fn main() -> ExitCode {
    // Usage errors exit 2, --help and --version 0 (clap).
    let cli = PlotCli::parse();
    if let Some(code) = cli.generate.run::<PlotCli>() {
        return code;
    }
    let args = cli.plot_args();
    if let Some(dst) = &cli.export {
        return export(&args.telemetry, &args.reports, dst);
    }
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

/// `--export FILE`: the recording's parts read as one run and written in FILE's format.
fn export(parts: &[PathBuf], reports: &[PathBuf], dst: &Path) -> ExitCode {
    if let Some(r) = reports.first() {
        eprintln!(
            "clampd-plot: --export converts a telemetry recording; {} is a run report",
            r.display()
        );
        return ExitCode::from(2);
    }
    let result = telemetry::read_parts(parts).and_then(|run| {
        let rows = run.rows();
        telemetry::export(&run, dst).map(|_| rows)
    });
    match result {
        Ok(rows) => {
            println!("wrote {} ({rows} rows)", dst.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("clampd-plot: {e}");
            ExitCode::FAILURE
        }
    }
}
