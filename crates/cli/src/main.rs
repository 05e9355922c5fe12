//! `voltile`: the one binary. It parses arguments, sets up logging and progress display, and calls
//! the libraries; every piece of real work lives in a library crate.

mod cli;
mod cmd_movie;
mod cmd_process;
mod cmd_render;
mod cmd_serve;
mod cmd_wall;
mod commands;
mod progress;
mod scene_socket;
mod wall_input;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    init_logging(args.verbose, args.quiet);
    match commands::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // A wall rank has logged its error already; otherwise one write, so that the
            // errors of MPI ranks sharing a terminal stay whole lines.
            let reported = e
                .downcast_ref::<voltile_cluster::WallError>()
                .is_some_and(|w| w.is_reported());
            if !reported {
                voltile_cluster::log_line(&format!("error: {e:#}"));
            }
            ExitCode::FAILURE
        }
    }
}

/// `RUST_LOG` wins; otherwise `-v` shows info, `-vv` debug, `-q` only errors.
fn init_logging(verbose: u8, quiet: bool) {
    use tracing_subscriber::EnvFilter;
    let default = match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "warn",
        (false, 1) => "info",
        (false, _) => "debug",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}
