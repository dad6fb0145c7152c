//! `huginn-coordinator`: configuration, logging and signals; the service is in the library.

use clap::Parser;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let config = huginn_coordinator::Config::parse();
    huginn_service::init_tracing("info");
    config.validate()?;
    huginn_coordinator::run(config, huginn_service::shutdown_signal()).await
}
