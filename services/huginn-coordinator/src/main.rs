//! `huginn-coordinator`: configuration, logging and signals; the service is in the library.

use clap::Parser;

#[tokio::main]
async fn main() -> std::process::ExitCode {
    let config = huginn_coordinator::Config::parse();
    huginn_service::init_tracing("info");
    let run = async {
        config.validate()?;
        huginn_coordinator::run(config, huginn_service::shutdown_signal()).await
    };
    match run.await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("huginn-coordinator: {}", huginn_service::error_line(&*e));
            std::process::ExitCode::FAILURE
        }
    }
}
