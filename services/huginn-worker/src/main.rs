//! `huginn-worker`: configuration, logging and signals; the loop is in the library.

use clap::Parser;

#[tokio::main]
async fn main() -> std::process::ExitCode {
    let config = huginn_worker::Config::parse();
    huginn_service::init_tracing("info");
    huginn_mine::keep_freed_memory();
    match huginn_worker::run(config, huginn_service::shutdown_signal()).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("huginn-worker: {}", huginn_service::error_line(&*e));
            std::process::ExitCode::FAILURE
        }
    }
}
