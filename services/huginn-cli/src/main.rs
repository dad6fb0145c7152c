//! `huginn`: parse the command line, set up logging, hand over to the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = huginn::Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("HUGINN_LOG").unwrap_or_else(|_| "warn,ort=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    huginn_mine::keep_freed_memory();
    match huginn::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("huginn: {}", huginn_service::error_line(&*e));
            std::process::ExitCode::FAILURE
        }
    }
}
