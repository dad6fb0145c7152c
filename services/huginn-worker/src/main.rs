//! `huginn-worker`: configuration, logging and signals; the loop is in the library.

use clap::Parser;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let config = huginn_worker::Config::parse();
    huginn_mine::keep_freed_memory();
    huginn_service::init_tracing("info");
    huginn_worker::run(config, huginn_service::shutdown_signal()).await
}
