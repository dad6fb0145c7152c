//! `huginn-coordinator`: configuration, logging and signals; the service is in the library.

use clap::Parser;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let config = huginn_coordinator::Config::parse();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("HUGINN_LOG").unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    config.validate()?;
    huginn_coordinator::run(config, huginn_coordinator::shutdown_signal()).await
}
