//! The coordinator service.
//!
//! Today it migrates the database schema at start-up (when `--database-url` is given) and
//! serves the standard `grpc.health.v1` health service, so that load balancers,
//! Kubernetes probes and workers can see it, and shuts down in order on SIGTERM: it reports
//! NOT_SERVING first, then stops accepting connections. The job and work APIs, Redis leases
//! and Postgres recovery are built on this skeleton.

use std::future::Future;
use std::net::SocketAddr;

/// Coordinator settings: flags with environment fallbacks.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "huginn-coordinator", version, about = "Huginn's coordinator.")]
pub struct Config {
    /// Address to listen on for gRPC.
    #[arg(long, env = "HUGINN_LISTEN", default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// The system of record; its schema is migrated at start-up.
    #[arg(long, env = "HUGINN_DATABASE_URL")]
    pub database_url: Option<String>,
    /// Allow listening on a non-loopback address with no authentication (development only).
    #[arg(long, env = "HUGINN_ALLOW_INSECURE")]
    pub allow_insecure: bool,
}

impl Config {
    /// Refuses unsafe settings. Until bearer tokens exist, every non-loopback listener is
    /// unauthenticated, so it needs the explicit development flag.
    pub fn validate(&self) -> anyhow::Result<()> {
        if !self.listen.ip().is_loopback() && !self.allow_insecure {
            anyhow::bail!(
                "refusing to listen on {} without authentication; listen on 127.0.0.1 or pass --allow-insecure (development only)",
                self.listen
            );
        }
        Ok(())
    }
}

/// Runs the coordinator until `shutdown` resolves.
pub async fn run(config: Config, shutdown: impl Future<Output = ()> + Send + 'static) -> anyhow::Result<()> {
    if let Some(url) = &config.database_url {
        // Migrations first: a coordinator never serves against an old schema.
        let store = huginn_store::Store::connect(url)
            .await
            .map_err(|e| anyhow::anyhow!("cannot connect to the database: {e}"))?;
        store.migrate().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        tracing::info!(backend = store.backend_name(), "database schema up to date");
    }
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e}", config.listen))?;
    let addr = listener.local_addr()?;
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter
        .set_service_status("", tonic_health::ServingStatus::Serving)
        .await;
    // Printed on stdout so scripts and tests can find an ephemeral port.
    println!("huginn-coordinator listening on {addr}");
    tracing::info!(%addr, "listening");
    let stopping = {
        let reporter = reporter.clone();
        async move {
            shutdown.await;
            tracing::info!("shutting down: reporting not serving");
            reporter
                .set_service_status("", tonic_health::ServingStatus::NotServing)
                .await;
        }
    };
    tonic::transport::Server::builder()
        .add_service(health)
        .serve_with_incoming_shutdown(tokio_stream::wrappers::TcpListenerStream::new(listener), stopping)
        .await?;
    tracing::info!("stopped");
    Ok(())
}
