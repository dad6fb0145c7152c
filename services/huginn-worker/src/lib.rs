//! The worker service.
//!
//! Today it finds its coordinator and follows its health: it waits (with capped exponential
//! backoff) until the coordinator reports SERVING, then keeps checking until asked to stop.
//! Leasing and mining videos are built on this loop.

use std::future::Future;
use std::time::Duration;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

#[derive(Debug, Clone, clap::Parser)]
#[command(name = "huginn-worker", version, about = "Huginn's worker.")]
pub struct Config {
    /// The coordinator's gRPC address.
    #[arg(long, env = "HUGINN_COORDINATOR", default_value = "http://127.0.0.1:50051")]
    pub coordinator: String,
    /// Give up if the coordinator is not serving within this many seconds.
    #[arg(long, default_value_t = 60.0)]
    pub connect_timeout: f64,
    /// Exit as soon as the coordinator is found serving (a readiness check).
    #[arg(long)]
    pub check: bool,
}

/// One health check of the coordinator.
pub async fn coordinator_status(coordinator: &str) -> anyhow::Result<ServingStatus> {
    let endpoint = tonic::transport::Endpoint::from_shared(coordinator.to_owned())
        .map_err(|e| anyhow::anyhow!("coordinator address {coordinator:?} is not a URL: {e}"))?
        .connect_timeout(Duration::from_secs(5))
        .timeout(Duration::from_secs(5));
    let mut client = HealthClient::new(endpoint.connect().await?);
    let response = client
        .check(HealthCheckRequest { service: String::new() })
        .await?
        .into_inner();
    Ok(ServingStatus::try_from(response.status).unwrap_or(ServingStatus::Unknown))
}

/// Waits until the coordinator serves, backing off from 100 ms to 5 s between tries.
async fn wait_until_serving(config: &Config) -> anyhow::Result<()> {
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(config.connect_timeout);
    let mut delay = Duration::from_millis(100);
    loop {
        let last = match coordinator_status(&config.coordinator).await {
            Ok(ServingStatus::Serving) => return Ok(()),
            Ok(status) => format!("status {status:?}"),
            Err(e) => format!("{e}"),
        };
        if tokio::time::Instant::now() + delay > deadline {
            anyhow::bail!(
                "coordinator {} not serving after {:.0} s (last: {last})",
                config.coordinator,
                config.connect_timeout
            );
        }
        tracing::debug!(coordinator = %config.coordinator, %last, "coordinator not ready");
        tokio::time::sleep(delay).await;
        delay = (delay * 2).min(Duration::from_secs(5));
    }
}

pub async fn run(config: Config, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    wait_until_serving(&config).await?;
    println!("huginn-worker: coordinator {} is serving", config.coordinator);
    if config.check {
        return Ok(());
    }
    tokio::pin!(shutdown);
    let mut tick = tokio::time::interval(Duration::from_secs(10));
    loop {
        tokio::select! {
            _ = &mut shutdown => {
                tracing::info!("stopping");
                return Ok(());
            }
            _ = tick.tick() => {
                match coordinator_status(&config.coordinator).await {
                    Ok(ServingStatus::Serving) => {}
                    Ok(status) => tracing::warn!(?status, "coordinator is not serving"),
                    Err(e) => tracing::warn!(error = %e, "coordinator unreachable"),
                }
            }
        }
    }
}
