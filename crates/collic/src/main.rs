//! The `collic` command line.
mod bench;
mod bench_calibrate;
mod campaign_cmd;
mod cli;
mod cluster_cmd;
mod control_cmd;
mod control_plot;
mod fit_cmd;
mod fit_plot;
mod fleet_cmd;
mod http;
mod inputs;
mod runner;
mod store_cmd;
mod validate_cmd;

fn main() -> std::process::ExitCode {
    cli::main()
}
