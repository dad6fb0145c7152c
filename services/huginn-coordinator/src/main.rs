//! `huginn-coordinator`: configuration, logging and signals; the service is in the library.

use clap::Parser;

// Each RPC allocates and frees many small buffers; glibc's free path was the top of the
// coordinator's profile under load (ARCHITECTURE.md, "Choices of crates").
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let config = huginn_coordinator::Config::parse();
    huginn_service::init_tracing("info");
    config.validate()?;
    huginn_coordinator::run(config, huginn_service::shutdown_signal()).await
}
