//! The `lcbc` binary: everything lives in the `lcbc_cli` library so that the
//! wheel's `lcbc` console script runs the very same code.

fn main() -> std::process::ExitCode {
    std::process::ExitCode::from(lcbc_cli::run(std::env::args_os()))
}
