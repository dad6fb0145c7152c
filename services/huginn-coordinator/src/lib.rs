//! The coordinator: takes jobs from clients (`huginn.v1.Jobs`) and leases their videos to
//! workers (`huginn.v1.Work`), with the leases in Redis and the record in Postgres.
//!
//! * [`queue`]: the Redis side — Lua scripts for claim, renew, complete, fail, release,
//!   reap, cancel and restore, each atomic, every deadline from Redis `TIME`.
//! * [`service`]: the two gRPC services and the order of their writes.
//! * [`batch`]: coalescing of concurrent requests into one Postgres transaction.
//! * [`validate`]: what clients send, checked with errors that name the field.
//!
//! Coordinators are stateless: any number of them may share one Redis and one Postgres.
//! Background loops in each: the reaper (expired leases, every `--reap-interval-ms`), the
//! reconcile loop (restores what Redis lost from Postgres, at start-up and every
//! `--reconcile-interval-s`), and the gauges behind `/metrics`.

pub mod batch;
pub mod queue;
pub mod service;
pub mod validate;

use huginn_core::lease::{PolicyError, RetryPolicy};
use huginn_proto::v1 as pb;
use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;

/// Coordinator settings: flags with environment fallbacks.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "huginn-coordinator", version, about = "Huginn's coordinator.")]
pub struct Config {
    /// Address to listen on for gRPC.
    #[arg(long, env = "HUGINN_LISTEN", default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// The system of record (postgres://…); its schema is migrated at start-up.
    #[arg(long, env = "HUGINN_DATABASE_URL")]
    pub database_url: String,
    /// The queue and the leases.
    #[arg(long, env = "HUGINN_REDIS_URL", default_value = "redis://127.0.0.1:6379")]
    pub redis_url: String,
    /// Prefix of every Redis key (a Redis Cluster hash tag by default). Coordinators of one
    /// cluster share it; separate clusters on one Redis need their own.
    #[arg(long, env = "HUGINN_REDIS_PREFIX", default_value = "{huginn}")]
    pub redis_prefix: String,
    /// Bearer token clients must send (Jobs service).
    #[arg(long, env = "HUGINN_CLIENT_TOKEN", hide_env_values = true)]
    pub client_token: Option<String>,
    /// Bearer token workers must send (Work service).
    #[arg(long, env = "HUGINN_WORKER_TOKEN", hide_env_values = true)]
    pub worker_token: Option<String>,
    /// Serve Prometheus metrics on this address (`/metrics`).
    #[arg(long, env = "HUGINN_METRICS_LISTEN")]
    pub metrics_listen: Option<SocketAddr>,
    /// TLS certificate chain (PEM); with --tls-key, the coordinator serves TLS only.
    #[arg(long, env = "HUGINN_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<std::path::PathBuf>,
    /// TLS private key (PEM).
    #[arg(long, env = "HUGINN_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<std::path::PathBuf>,
    /// Allow listening on a non-loopback address without both tokens (development only).
    #[arg(long, env = "HUGINN_ALLOW_INSECURE")]
    pub allow_insecure: bool,
    /// How long a lease lasts without renewal.
    #[arg(long, env = "HUGINN_LEASE_SECONDS", default_value_t = 60.0)]
    pub lease_seconds: f64,
    /// Attempts a video gets (crash reclaims included) before it is dead-lettered.
    #[arg(long, env = "HUGINN_MAX_ATTEMPTS", default_value_t = 5)]
    pub max_attempts: u32,
    /// Ceiling of the first retry's delay; doubled per attempt (full jitter).
    #[arg(long, env = "HUGINN_BACKOFF_BASE_SECONDS", default_value_t = 10.0)]
    pub backoff_base_seconds: f64,
    /// Longest retry delay.
    #[arg(long, env = "HUGINN_BACKOFF_CAP_SECONDS", default_value_t = 600.0)]
    pub backoff_cap_seconds: f64,
    /// How often expired leases are taken back.
    #[arg(long, default_value_t = 1000)]
    pub reap_interval_ms: u64,
    /// How often Redis is checked against Postgres (and at start-up).
    #[arg(long, default_value_t = 30.0)]
    pub reconcile_interval_s: f64,
    /// Largest request accepted, in MiB (a Submit of 100,000 videos is about 20 MiB).
    #[arg(long, default_value_t = 64)]
    pub max_message_mib: usize,
}

/// The shortest loops [`Config::validate`] accepts.
const MIN_REAP_INTERVAL_MS: u64 = 10;
const MIN_RECONCILE_INTERVAL_S: f64 = 1.0;

impl Config {
    /// Settings for tests and benchmarks: everything on 127.0.0.1, an ephemeral port.
    pub fn local(database_url: &str, redis_url: &str, redis_prefix: &str) -> Self {
        use clap::Parser;
        let mut c = Config::parse_from(["huginn-coordinator", "--database-url", database_url]);
        c.listen = "127.0.0.1:0".parse().expect("literal address");
        c.redis_url = redis_url.into();
        c.redis_prefix = redis_prefix.into();
        c
    }

    /// Refuses unsafe or meaningless settings, naming the flag.
    pub fn validate(&self) -> anyhow::Result<()> {
        let authenticated = self.client_token.is_some() && self.worker_token.is_some();
        if !self.listen.ip().is_loopback() && !authenticated && !self.allow_insecure {
            anyhow::bail!(
                "refusing to listen on {} without authentication: set HUGINN_CLIENT_TOKEN and HUGINN_WORKER_TOKEN, listen on 127.0.0.1, or pass --allow-insecure (development only)",
                self.listen
            );
        }
        for (name, token) in [("client", &self.client_token), ("worker", &self.worker_token)] {
            if let Some(t) = token
                && t.len() < 16
            {
                anyhow::bail!("the {name} token is {} characters long; use at least 16", t.len());
            }
        }
        // Checked before any is made a Duration: a NaN or a huge one would panic there.
        let most = huginn_service::MAX_FLAG_SECONDS;
        for (flag, v) in [
            ("--lease-seconds", self.lease_seconds),
            ("--backoff-base-seconds", self.backoff_base_seconds),
            ("--backoff-cap-seconds", self.backoff_cap_seconds),
            ("--reconcile-interval-s", self.reconcile_interval_s),
        ] {
            if huginn_service::flag_seconds(v).is_none() {
                anyhow::bail!("{flag} {v} must be a number of seconds from 0 to {most:.0}");
            }
        }
        if self.lease_seconds < 0.05 {
            anyhow::bail!("--lease-seconds {} must be at least 0.05", self.lease_seconds);
        }
        // Shorter loops would spin: the reaper and the reconciler each run a Redis script
        // (and the reconciler a Postgres page) per round.
        if self.reap_interval_ms < MIN_REAP_INTERVAL_MS {
            anyhow::bail!(
                "--reap-interval-ms {} must be at least {MIN_REAP_INTERVAL_MS}",
                self.reap_interval_ms
            );
        }
        if self.reconcile_interval_s < MIN_RECONCILE_INTERVAL_S {
            anyhow::bail!(
                "--reconcile-interval-s {} must be at least {MIN_RECONCILE_INTERVAL_S}",
                self.reconcile_interval_s
            );
        }
        // A gRPC message's length prefix is 32 bits: 4 GiB at most.
        if !(1..=4096).contains(&self.max_message_mib) {
            anyhow::bail!("--max-message-mib {} must be 1 to 4096", self.max_message_mib);
        }
        // The policy decides what it refuses; this names the flags that set it.
        self.retry_policy().validate().map_err(|e| match e {
            PolicyError::NoAttempts => anyhow::anyhow!("--max-attempts {} must be at least 1", self.max_attempts),
            PolicyError::BaseOverCap { .. } => anyhow::anyhow!(
                "--backoff-base-seconds {} is longer than --backoff-cap-seconds {}",
                self.backoff_base_seconds,
                self.backoff_cap_seconds
            ),
        })?;
        Ok(())
    }

    pub fn retry_policy(&self) -> RetryPolicy {
        RetryPolicy {
            max_attempts: self.max_attempts,
            // Zero for a setting `validate` refuses, rather than a panic before it can.
            backoff_base: huginn_service::flag_seconds(self.backoff_base_seconds).unwrap_or_default(),
            backoff_cap: huginn_service::flag_seconds(self.backoff_cap_seconds).unwrap_or_default(),
        }
    }
}

/// Checks `authorization: Bearer <token>` when a token is configured.
#[derive(Clone)]
struct Bearer {
    token: Option<std::sync::Arc<str>>,
    who: &'static str,
}

impl tonic::service::Interceptor for Bearer {
    fn call(&mut self, request: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        let Some(expected) = &self.token else {
            return Ok(request);
        };
        let given = request
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        match given {
            Some(t) if constant_time_eq(t.as_bytes(), expected.as_bytes()) => Ok(request),
            Some(_) => Err(tonic::Status::unauthenticated(format!("wrong {} token", self.who))),
            None => Err(tonic::Status::unauthenticated(format!(
                "this service needs the {} token: send `authorization: Bearer <token>`",
                self.who
            ))),
        }
    }
}

/// Compares without an early exit, so response times do not reveal a token's prefix.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A coordinator serving in this process (tests, benchmarks).
pub struct Running {
    pub addr: SocketAddr,
    pub coordinator: service::Coordinator,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl Running {
    /// Stops serving and waits for the server to finish.
    pub async fn stop(mut self) -> anyhow::Result<()> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        self.task.await?
    }
}

/// Starts a coordinator in this process; it runs until [`Running::stop`].
pub async fn start(config: Config) -> anyhow::Result<Running> {
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
    let task = tokio::spawn(serve(
        config,
        async move {
            let _ = stopped.await;
        },
        Some(ready_tx),
    ));
    match ready_rx.await {
        Ok((addr, coordinator)) => Ok(Running {
            addr,
            coordinator,
            stop: Some(stop),
            task,
        }),
        Err(_) => Err(task
            .await?
            .err()
            .unwrap_or_else(|| anyhow::anyhow!("the coordinator stopped at start-up"))),
    }
}

/// Runs the coordinator until `shutdown` resolves.
pub async fn run(config: Config, shutdown: impl Future<Output = ()> + Send + 'static) -> anyhow::Result<()> {
    serve(config, shutdown, None).await
}

type Ready = tokio::sync::oneshot::Sender<(SocketAddr, service::Coordinator)>;

async fn serve(
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
    ready: Option<Ready>,
) -> anyhow::Result<()> {
    config.validate()?;
    // Migrations first: a coordinator never serves against an old schema.
    let store = huginn_store::Store::connect_waiting(&config.database_url, huginn_store::WAIT_FOR_DATABASE)
        .await
        .map_err(|e| {
            // Named without its password: this reaches logs.
            let at = huginn_store::shown_database_url(&config.database_url);
            anyhow::anyhow!("cannot connect to the database at {at}: {e}")
        })?;
    store.migrate().await?;
    let queue = queue::Queue::connect(&config.redis_url, &config.redis_prefix).await?;
    let settings = service::LeaseSettings {
        lease: Duration::from_secs_f64(config.lease_seconds),
        retry: config.retry_policy(),
    };
    let coordinator = service::Coordinator::new(store, queue, settings)?;
    // Whatever Redis lost while no coordinator ran is back before the first lease.
    coordinator.reconcile_once().await?;

    if let Some(addr) = config.metrics_listen {
        metrics_exporter_prometheus::PrometheusBuilder::new()
            .with_http_listener(addr)
            .set_buckets_for_metric(
                metrics_exporter_prometheus::Matcher::Suffix("seconds".into()),
                &[
                    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0,
                ],
            )?
            .install()
            .map_err(|e| anyhow::anyhow!("cannot serve metrics on {addr}: {e}"))?;
        tracing::info!(%addr, "metrics on /metrics");
    }

    let background = spawn_loops(&coordinator, &config);

    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e}", config.listen))?;
    let addr = listener.local_addr()?;
    let (reporter, health) = tonic_health::server::health_reporter();
    for name in ["", "huginn.v1.Jobs", "huginn.v1.Work"] {
        reporter
            .set_service_status(name, tonic_health::ServingStatus::Serving)
            .await;
    }
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let max = config.max_message_mib * 1024 * 1024;
    let jobs = pb::jobs_server::JobsServer::new(coordinator.clone())
        .max_decoding_message_size(max)
        .max_encoding_message_size(max);
    let work = pb::work_server::WorkServer::new(coordinator.clone())
        .max_decoding_message_size(1024 * 1024)
        .max_encoding_message_size(max);
    let client_auth = Bearer {
        token: config.client_token.as_deref().map(Into::into),
        who: "client",
    };
    let worker_auth = Bearer {
        token: config.worker_token.as_deref().map(Into::into),
        who: "worker",
    };

    let mut server = tonic::transport::Server::builder();
    if let (Some(cert), Some(key)) = (&config.tls_cert, &config.tls_key) {
        let read =
            |p: &std::path::Path| std::fs::read(p).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", p.display()));
        let identity = tonic::transport::Identity::from_pem(read(cert)?, read(key)?);
        server = server
            .tls_config(tonic::transport::ServerTlsConfig::new().identity(identity))
            .map_err(|e| anyhow::anyhow!("TLS certificate {} or key {}: {e}", cert.display(), key.display()))?;
    }
    // Printed on stdout so scripts and tests can find an ephemeral port.
    println!("huginn-coordinator listening on {addr}");
    tracing::info!(%addr, tls = config.tls_cert.is_some(), "listening");
    if let Some(ready) = ready {
        let _ = ready.send((addr, coordinator.clone()));
    }
    let stopping = {
        let reporter = reporter.clone();
        async move {
            shutdown.await;
            tracing::info!("shutting down: reporting not serving");
            for name in ["", "huginn.v1.Jobs", "huginn.v1.Work"] {
                reporter
                    .set_service_status(name, tonic_health::ServingStatus::NotServing)
                    .await;
            }
        }
    };
    // TCP_NODELAY on every accepted connection, as tonic sets when it binds the port itself:
    // an answer is one small write, and Nagle's algorithm would hold it back while an earlier
    // one waits for its ACK.
    let incoming = tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true));
    let result = server
        .add_service(health)
        .add_service(reflection)
        .add_service(tonic::service::interceptor::InterceptedService::new(jobs, client_auth))
        .add_service(tonic::service::interceptor::InterceptedService::new(work, worker_auth))
        .serve_with_incoming_shutdown(incoming, stopping)
        .await;
    for task in background {
        task.abort();
    }
    result?;
    tracing::info!("stopped");
    Ok(())
}

/// The reaper, reconcile and metrics loops. Each logs its errors and carries on: a Redis or
/// Postgres outage pauses them, it does not stop the coordinator.
fn spawn_loops(coordinator: &service::Coordinator, config: &Config) -> Vec<tokio::task::JoinHandle<()>> {
    let every =
        |period: Duration, name: &'static str, c: service::Coordinator, f: fn(service::Coordinator) -> LoopFuture| {
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(period);
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                loop {
                    tick.tick().await;
                    if let Err(e) = f(c.clone()).await {
                        tracing::warn!("{name}: {e:#}");
                    }
                }
            })
        };
    vec![
        every(
            Duration::from_millis(config.reap_interval_ms),
            "reaper",
            coordinator.clone(),
            |c| Box::pin(async move { c.reap_once().await.map(drop) }),
        ),
        every(
            Duration::from_secs_f64(config.reconcile_interval_s),
            "reconcile",
            coordinator.clone(),
            |c| Box::pin(async move { c.reconcile_once().await.map(drop) }),
        ),
        every(Duration::from_secs(2), "metrics", coordinator.clone(), |c| {
            Box::pin(async move { c.measure().await })
        }),
    ]
}

type LoopFuture = std::pin::Pin<Box<dyn Future<Output = anyhow::Result<()>> + Send>>;

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::service::Interceptor;

    #[test]
    fn tokens_are_checked_and_missing_ones_explained() {
        let mut auth = Bearer {
            token: Some("a-long-enough-token".into()),
            who: "client",
        };
        let mut ok = tonic::Request::new(());
        ok.metadata_mut()
            .insert("authorization", "Bearer a-long-enough-token".parse().unwrap());
        assert!(auth.call(ok).is_ok());
        let mut wrong = tonic::Request::new(());
        wrong
            .metadata_mut()
            .insert("authorization", "Bearer nope".parse().unwrap());
        assert_eq!(auth.call(wrong).unwrap_err().code(), tonic::Code::Unauthenticated);
        let e = auth.call(tonic::Request::new(())).unwrap_err();
        assert!(e.message().contains("client token"), "{}", e.message());
    }

    #[test]
    fn an_open_address_needs_both_tokens() {
        let mut c = Config::local("postgres://x", "redis://x", "p");
        c.listen = "0.0.0.0:50051".parse().unwrap();
        assert!(c.validate().unwrap_err().to_string().contains("HUGINN_CLIENT_TOKEN"));
        c.client_token = Some("0123456789abcdef".into());
        c.worker_token = Some("fedcba9876543210".into());
        c.validate().unwrap();
        c.worker_token = Some("short".into());
        assert!(c.validate().unwrap_err().to_string().contains("at least 16"));
    }

    #[test]
    fn a_bad_retry_setting_is_named_by_its_flag() {
        let said = |change: &dyn Fn(&mut Config)| {
            let mut c = Config::local("postgres://x", "redis://x", "p");
            change(&mut c);
            c.validate().unwrap_err().to_string()
        };
        assert_eq!(said(&|c| c.max_attempts = 0), "--max-attempts 0 must be at least 1");
        assert_eq!(
            said(&|c| (c.backoff_base_seconds, c.backoff_cap_seconds) = (10.0, 5.0)),
            "--backoff-base-seconds 10 is longer than --backoff-cap-seconds 5"
        );
        assert_eq!(
            said(&|c| c.lease_seconds = 0.0),
            "--lease-seconds 0 must be at least 0.05"
        );
    }

    /// These were taken silently (as 10 ms, as 1 s, as a limit that refuses every request) or
    /// panicked where they became a `Duration` (a NaN or a huge number of seconds).
    #[test]
    fn times_and_limits_a_coordinator_cannot_use_are_named_by_their_flag() {
        let said = |change: &dyn Fn(&mut Config)| {
            let mut c = Config::local("postgres://x", "redis://x", "p");
            change(&mut c);
            c.validate().err().map(|e| e.to_string())
        };
        let most = "must be a number of seconds from 0 to 1000000000";
        type Change<'a> = &'a dyn Fn(&mut Config);
        let refused: [(Change, String); 5] = [
            (
                &|c| c.reap_interval_ms = 0,
                "--reap-interval-ms 0 must be at least 10".into(),
            ),
            (
                &|c| c.reconcile_interval_s = 0.5,
                "--reconcile-interval-s 0.5 must be at least 1".into(),
            ),
            (
                &|c| c.max_message_mib = 0,
                "--max-message-mib 0 must be 1 to 4096".into(),
            ),
            (
                &|c| c.backoff_cap_seconds = 2e9,
                format!("--backoff-cap-seconds 2000000000 {most}"),
            ),
            (&|c| c.lease_seconds = f64::NAN, format!("--lease-seconds NaN {most}")),
        ];
        for (change, expected) in refused {
            assert_eq!(said(change), Some(expected));
        }
        assert_eq!(said(&|c| c.reap_interval_ms = 10), None);
        assert_eq!(said(&|c| c.reconcile_interval_s = 1.0), None);
    }
}
