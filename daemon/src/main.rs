//! `clampd`: the dual-arm clamping daemon.

fn main() -> std::process::ExitCode {
    eprintln!(
        "clampd: the daemon is not implemented yet (see the daemon issue); nothing was started"
    );
    std::process::ExitCode::FAILURE
}
