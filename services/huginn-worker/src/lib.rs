//! The worker: leases videos from the coordinator, fetches and mines them, commits the
//! results to Postgres with the lease's epoch, and reports Complete or Fail.
//!
//! * Each of `--concurrency` slots runs one video at a time; mining runs on a blocking
//!   thread, and each slot keeps its `Miner` (with its model sessions) across videos of the
//!   same parameters.
//! * While a video is mined its lease is renewed every third of the lease, with progress. On
//!   LOST or CANCELLED the run is stopped and nothing is committed.
//! * The commit is the store's fenced commit: a worker whose lease was taken over writes
//!   nothing. A commit that fails for want of the database is retried with backoff for as
//!   long as the lease lives.
//! * SIGTERM drains: no new leases, health says NOT_SERVING, in-flight videos get
//!   `--drain-seconds` to finish, then they are stopped and their leases released (which
//!   does not count as an attempt).
//! * Scratch space is a temporary folder per video, removed whatever happens.

pub mod fetch;

use huginn_mine::{MineConfig, MineError, Miner};
use huginn_proto::v1 as pb;
use pb::work_client::WorkClient;
use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

#[derive(Debug, Clone, clap::Parser)]
#[command(name = "huginn-worker", version, about = "Huginn's worker.")]
pub struct Config {
    /// The coordinator's gRPC address (https:// for TLS).
    #[arg(long, env = "HUGINN_COORDINATOR", default_value = "http://127.0.0.1:50051")]
    pub coordinator: String,
    /// The worker token, if the coordinator requires one.
    #[arg(long, env = "HUGINN_WORKER_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// A CA certificate (PEM) to trust for https://, besides the system's roots.
    #[arg(long, env = "HUGINN_CA_CERT")]
    pub ca_cert: Option<PathBuf>,
    /// Where results are committed (postgres://…); needed unless --check.
    #[arg(long, env = "HUGINN_DATABASE_URL")]
    pub database_url: Option<String>,
    /// How this worker is named in attempts and logs (default: host name and process id).
    #[arg(long, env = "HUGINN_WORKER_ID")]
    pub worker_id: Option<String>,
    /// Videos mined at once (at least 1).
    #[arg(long, env = "HUGINN_CONCURRENCY", default_value_t = 1, value_parser = huginn_service::at_least_one::<usize>)]
    pub concurrency: usize,
    /// Folders file:// sources may be read from, separated by ':'.
    #[arg(long, env = "HUGINN_ALLOW_ROOTS", value_delimiter = ':')]
    pub allow_roots: Vec<PathBuf>,
    /// Where downloads go (a folder per video, removed afterwards).
    #[arg(long, env = "HUGINN_SCRATCH")]
    pub scratch: Option<PathBuf>,
    /// Largest download accepted, in MiB.
    #[arg(long, env = "HUGINN_MAX_DOWNLOAD_MIB", default_value_t = 16384, value_parser = huginn_service::at_least_one::<u64>)]
    pub max_download_mib: u64,
    /// Longest a download may take, in seconds.
    #[arg(long, env = "HUGINN_FETCH_TIMEOUT_SECONDS", default_value_t = 1800, value_parser = huginn_service::at_least_one::<u64>)]
    pub fetch_timeout_seconds: u64,
    /// The yt-dlp program for youtube: sources.
    #[arg(long, env = "HUGINN_YT_DLP", default_value = "yt-dlp")]
    pub yt_dlp: String,
    /// Serve grpc.health.v1 here (SERVING while leasing, NOT_SERVING while draining).
    #[arg(long, env = "HUGINN_HEALTH_LISTEN")]
    pub health_listen: Option<SocketAddr>,
    /// Serve Prometheus metrics here (`/metrics`).
    #[arg(long, env = "HUGINN_METRICS_LISTEN")]
    pub metrics_listen: Option<SocketAddr>,
    /// On SIGTERM, how long in-flight videos get to finish before their leases are released.
    #[arg(long, env = "HUGINN_DRAIN_SECONDS", default_value_t = 30.0, value_parser = seconds)]
    pub drain_seconds: f64,
    /// Give up if the coordinator is not serving within this many seconds.
    #[arg(long, default_value_t = 60.0, value_parser = seconds)]
    pub connect_timeout: f64,
    /// Exit as soon as the coordinator is found serving (a readiness check).
    #[arg(long)]
    pub check: bool,
    /// Fault injection for tests: before each commit, stop renewing and stall this long,
    /// as a worker stuck at the worst moment would (a GC pause, a partition).
    #[arg(long, hide = true, env = "HUGINN_FAULT_STALL_BEFORE_COMMIT_S", default_value_t = 0.0, value_parser = seconds)]
    pub fault_stall_before_commit_s: f64,
}

/// YouTube ids as yt-dlp takes them (letters, digits, '-' and '_').
pub fn youtube_id_ok(id: &str) -> bool {
    !id.is_empty() && id.len() <= 64 && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

fn channel(config: &Config) -> anyhow::Result<tonic::transport::Channel> {
    Ok(
        huginn_proto::client::endpoint(&config.coordinator, config.ca_cert.as_deref())
            .map_err(anyhow::Error::msg)?
            .connect_timeout(Duration::from_secs(5))
            .timeout(Duration::from_secs(60))
            .connect_lazy(),
    )
}

/// A length of time in seconds, as [`huginn_service::flag_seconds`] takes it. Why: a negative,
/// NaN or infinite one would panic where it is turned into a `Duration`, which for
/// `--drain-seconds` is at SIGTERM, in the middle of a drain.
fn seconds(text: &str) -> Result<f64, String> {
    let v: f64 = text.parse().map_err(|e| format!("{e}"))?;
    match huginn_service::flag_seconds(v) {
        Some(_) => Ok(v),
        None => Err(format!(
            "must be a number of seconds from 0 to {:.0}",
            huginn_service::MAX_FLAG_SECONDS
        )),
    }
}

/// One health check of the coordinator.
pub async fn coordinator_status(config: &Config) -> anyhow::Result<ServingStatus> {
    let channel = channel(config)?;
    let mut client = HealthClient::new(channel);
    let response = tokio::time::timeout(
        Duration::from_secs(5),
        client.check(HealthCheckRequest { service: String::new() }),
    )
    .await
    .map_err(|_| anyhow::anyhow!("no answer within 5 s"))?
    .map_err(|status| anyhow::anyhow!(huginn_service::status_line(&status)))?
    .into_inner();
    Ok(ServingStatus::try_from(response.status).unwrap_or(ServingStatus::Unknown))
}

/// Waits until the coordinator serves, backing off from 100 ms to 5 s between tries.
async fn wait_until_serving(config: &Config) -> anyhow::Result<()> {
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(config.connect_timeout);
    let mut delay = Duration::from_millis(100);
    loop {
        let last = match coordinator_status(config).await {
            Ok(ServingStatus::Serving) => return Ok(()),
            Ok(status) => format!("status {status:?}"),
            Err(e) => huginn_service::error_line(&*e),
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

type Work = WorkClient<huginn_proto::client::Authorized>;

/// What every slot shares.
struct Shared {
    work: Work,
    store: huginn_store::Store,
    worker_id: String,
    fetch: fetch::FetchSettings,
    scratch: PathBuf,
    /// Set on SIGTERM: lease no more.
    draining: AtomicBool,
    /// Set when the drain's grace period is over: stop and release what is in flight.
    abandon: AtomicBool,
    stall_before_commit: Duration,
}

pub async fn run(config: Config, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    wait_until_serving(&config).await?;
    println!("huginn-worker: coordinator {} is serving", config.coordinator);
    if config.check {
        return Ok(());
    }
    let url = config.database_url.clone().ok_or_else(|| {
        anyhow::anyhow!("set HUGINN_DATABASE_URL (or --database-url): the worker commits results there")
    })?;
    let store = huginn_store::Store::connect_waiting(&url, huginn_store::WAIT_FOR_DATABASE)
        .await
        .map_err(|e| {
            // Named without its password: this reaches logs.
            let at = huginn_store::shown_database_url(&url);
            anyhow::anyhow!("cannot connect to the database at {at}: {e}")
        })?;
    let token =
        huginn_proto::client::BearerToken::new(config.token.as_deref(), "worker").map_err(anyhow::Error::msg)?;
    let work = WorkClient::with_interceptor(channel(&config)?, token);
    let worker_id = config.worker_id.clone().unwrap_or_else(|| {
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_owned())
            .unwrap_or_else(|_| "worker".into());
        format!("{host}-{}", std::process::id())
    });
    let scratch = config.scratch.clone().unwrap_or_else(std::env::temp_dir);
    std::fs::create_dir_all(&scratch).map_err(|e| anyhow::anyhow!("scratch folder {}: {e}", scratch.display()))?;
    if let Some(addr) = config.metrics_listen {
        metrics_exporter_prometheus::PrometheusBuilder::new()
            .with_http_listener(addr)
            .install()
            .map_err(|e| anyhow::anyhow!("cannot serve metrics on {addr}: {e}"))?;
    }
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter
        .set_service_status("", tonic_health::ServingStatus::Serving)
        .await;
    if let Some(addr) = config.health_listen {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen on {addr}: {e}"))?;
        tokio::spawn(
            tonic::transport::Server::builder()
                .add_service(health)
                .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
        );
    }
    let shared = Arc::new(Shared {
        work,
        store,
        worker_id: worker_id.clone(),
        fetch: fetch::FetchSettings {
            allow_roots: config.allow_roots.clone(),
            max_bytes: config.max_download_mib.saturating_mul(1024 * 1024),
            timeout: Duration::from_secs(config.fetch_timeout_seconds),
            yt_dlp: config.yt_dlp.clone(),
        },
        scratch,
        draining: AtomicBool::new(false),
        abandon: AtomicBool::new(false),
        stall_before_commit: Duration::from_secs_f64(config.fault_stall_before_commit_s),
    });
    tracing::info!(worker = %worker_id, concurrency = config.concurrency, "leasing");
    let mut slots = tokio::task::JoinSet::new();
    for slot in 0..config.concurrency.max(1) {
        slots.spawn(slot_loop(shared.clone(), slot));
    }
    tokio::pin!(shutdown);
    tokio::select! {
        _ = &mut shutdown => {}
        _ = async { while slots.join_next().await.is_some() {} } => {
            anyhow::bail!("every slot stopped");
        }
    }
    tracing::info!(grace_s = config.drain_seconds, "draining: no new leases");
    reporter
        .set_service_status("", tonic_health::ServingStatus::NotServing)
        .await;
    shared.draining.store(true, Ordering::SeqCst);
    let grace = Duration::from_secs_f64(config.drain_seconds);
    let finished = tokio::time::timeout(grace, async { while slots.join_next().await.is_some() {} }).await;
    if finished.is_err() {
        tracing::warn!("grace period over: stopping in-flight videos and releasing their leases");
        shared.abandon.store(true, Ordering::SeqCst);
        while slots.join_next().await.is_some() {}
    }
    tracing::info!("drained");
    Ok(())
}

/// One slot: lease, mine, report, until draining. A completed video's Complete also leases
/// the slot's next one (`CompleteRequest.next`), so a busy slot makes one call per video.
async fn slot_loop(shared: Arc<Shared>, slot: usize) {
    let mut miner: Option<(MineConfig, Miner)> = None;
    let mut next: Option<pb::Assignment> = None;
    let mut backoff = Duration::from_millis(200);
    while !shared.draining.load(Ordering::SeqCst) {
        let assignment = match next.take() {
            Some(a) => Some(a),
            None => match shared.work.clone().lease(next_lease(&shared)).await {
                Ok(r) => {
                    backoff = Duration::from_millis(200);
                    r.into_inner().assignment
                }
                Err(e) => {
                    tracing::warn!(
                        slot,
                        "lease: {}; retrying in {backoff:?}",
                        huginn_service::status_line(&e)
                    );
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(Duration::from_secs(10));
                    continue;
                }
            },
        };
        let Some(a) = assignment else { continue };
        // Every log line of the attempt carries its video, epoch and job.
        let span = tracing::info_span!("video", video_id = %a.video_id, epoch = a.epoch, job_id = a.job_id);
        (miner, next) = tracing::Instrument::instrument(process(&shared, a, miner), span).await;
    }
    // Leased by the last Complete as the drain began: hand it back untouched.
    if let Some(a) = next {
        let lease = lease_of(&shared, &a);
        if let Err(e) = shared
            .work
            .clone()
            .release(pb::ReleaseRequest { lease: Some(lease) })
            .await
        {
            tracing::warn!(video_id = %a.video_id, "release: {}", huginn_service::status_line(&e));
        }
    }
}

/// This worker's lease of an assignment, as Renew, Complete, Fail and Release name it.
fn lease_of(shared: &Shared, a: &pb::Assignment) -> pb::LeaseRef {
    pb::LeaseRef {
        video_id: a.video_id.clone(),
        epoch: a.epoch,
        worker_id: shared.worker_id.clone(),
    }
}

fn next_lease(shared: &Shared) -> pb::LeaseRequest {
    pb::LeaseRequest {
        worker_id: shared.worker_id.clone(),
        wait_ms: 2000,
    }
}

/// How one attempt ended, as far as the worker is concerned.
enum Ending {
    Committed,
    Failed {
        retryable: bool,
        error: String,
    },
    /// The lease was lost or the job cancelled: report nothing.
    Gone,
    /// Stopped by the drain: hand the lease back.
    Released,
}

/// Mines one assignment and reports how it ended; returns the miner for reuse and, when the
/// Complete leased one, the slot's next assignment.
async fn process(
    shared: &Arc<Shared>,
    a: pb::Assignment,
    miner: Option<(MineConfig, Miner)>,
) -> (Option<(MineConfig, Miner)>, Option<pb::Assignment>) {
    let started = Instant::now();
    let lease = lease_of(shared, &a);
    tracing::info!(video_id = %a.video_id, epoch = a.epoch, attempt = a.attempt, "leased");
    let stop = Arc::new(AtomicBool::new(false));
    let lost = Arc::new(AtomicBool::new(false));
    let progress = Arc::new([AtomicU64::new(0), AtomicU64::new(0), AtomicU64::new(0)]);
    let renewer = tokio::spawn(renew_loop(
        shared.clone(),
        lease.clone(),
        Duration::from_millis((a.lease_ms.max(300) / 3) as u64),
        stop.clone(),
        lost.clone(),
        progress.clone(),
    ));
    let (ending, miner) = attempt(shared, &a, miner, &stop, &lost, &progress, &renewer).await;
    renewer.abort();
    let mut work = shared.work.clone();
    match ending {
        Ending::Committed => {
            metrics::counter!("huginn_worker_videos_done_total").increment(1);
            metrics::histogram!("huginn_worker_video_seconds").record(started.elapsed().as_secs_f64());
            let request = pb::CompleteRequest {
                lease: Some(lease),
                next: (!shared.draining.load(Ordering::SeqCst)).then(|| next_lease(shared)),
            };
            match work.complete(request).await {
                Err(e) => tracing::warn!(video_id = %a.video_id, "complete: {}", huginn_service::status_line(&e)),
                Ok(r) => {
                    tracing::info!(video_id = %a.video_id, seconds = started.elapsed().as_secs_f64(), "done");
                    return (miner, r.into_inner().next);
                }
            }
        }
        Ending::Failed { retryable, error } => {
            metrics::counter!("huginn_worker_videos_failed_total", "retryable" => retryable.to_string()).increment(1);
            tracing::warn!(video_id = %a.video_id, retryable, %error, "failed");
            let request = pb::FailRequest {
                lease: Some(lease),
                retryable,
                error,
            };
            if let Err(e) = work.fail(request).await {
                tracing::warn!(video_id = %a.video_id, "fail: {}", huginn_service::status_line(&e));
            }
        }
        Ending::Released => {
            if let Err(e) = work.release(pb::ReleaseRequest { lease: Some(lease) }).await {
                tracing::warn!(video_id = %a.video_id, "release: {}", huginn_service::status_line(&e));
            } else {
                tracing::info!(video_id = %a.video_id, "released unfinished");
            }
        }
        Ending::Gone => tracing::warn!(video_id = %a.video_id, "lease lost or job cancelled: nothing committed"),
    }
    (miner, None)
}

async fn attempt(
    shared: &Arc<Shared>,
    a: &pb::Assignment,
    miner: Option<(MineConfig, Miner)>,
    stop: &Arc<AtomicBool>,
    lost: &Arc<AtomicBool>,
    progress: &Arc<[AtomicU64; 3]>,
    renewer: &tokio::task::JoinHandle<()>,
) -> (Ending, Option<(MineConfig, Miner)>) {
    let config: MineConfig = match serde_json::from_str(&a.parameters_json) {
        Ok(c) => c,
        Err(e) => {
            return (
                Ending::Failed {
                    retryable: false,
                    error: format!("the job's parameters are not a mining configuration this worker knows: {e}"),
                },
                miner,
            );
        }
    };
    // Removed when this function returns, whatever happened.
    let scratch = match tempfile::Builder::new()
        .prefix("huginn-video-")
        .tempdir_in(&shared.scratch)
    {
        Ok(d) => d,
        Err(e) => {
            return (
                Ending::Failed {
                    retryable: true,
                    error: format!("no scratch space in {}: {e}", shared.scratch.display()),
                },
                miner,
            );
        }
    };
    let fetched = match fetch::fetch(&a.source_uri, &a.video_id, scratch.path(), &shared.fetch).await {
        Ok(f) => f,
        Err(e) => {
            metrics::counter!("huginn_worker_fetch_errors_total").increment(1);
            return (
                Ending::Failed {
                    retryable: e.retryable,
                    error: e.message,
                },
                miner,
            );
        }
    };
    tracing::debug!(video_id = %a.video_id, bytes = fetched.downloaded_bytes, "fetched");

    // Mining is CPU work: on a blocking thread, with the slot's miner moved in and out.
    let (path, stop_flag, counters) = (fetched.path.clone(), stop.clone(), progress.clone());
    let result = tokio::task::spawn_blocking(move || {
        let mut miner = match miner {
            Some((c, m)) if c == config => m,
            _ => match Miner::new(config.clone()) {
                Ok(m) => m,
                Err(e) => return (Err(e), None),
            },
        };
        let mut seen = huginn_mine::Progress::default();
        let result = miner.mine_until(
            &path,
            |p| {
                metrics::counter!("huginn_worker_frames_decoded_total")
                    .increment((p.frames_decoded - seen.frames_decoded) as u64);
                metrics::counter!("huginn_worker_model_calls_total")
                    .increment((p.pairs_evaluated - seen.pairs_evaluated) as u64);
                seen = *p;
                counters[0].store(p.frames_decoded as u64, Ordering::Relaxed);
                counters[1].store(p.pairs_evaluated as u64, Ordering::Relaxed);
                counters[2].store(p.pairs_kept as u64, Ordering::Relaxed);
            },
            &stop_flag,
        );
        (result, Some((config, miner)))
    });
    let abandon = async {
        while !shared.abandon.load(Ordering::SeqCst) {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        stop.store(true, Ordering::SeqCst);
    };
    tokio::pin!(result);
    let joined = tokio::select! {
        r = &mut result => r,
        _ = abandon => result.await,
    };
    let (mined, miner) = match joined {
        Ok(pair) => pair,
        Err(e) => {
            return (
                Ending::Failed {
                    retryable: true,
                    error: format!("the mining thread died: {e}"),
                },
                None,
            );
        }
    };
    let mined = match mined {
        Ok(m) => m,
        Err(MineError::Stopped) => {
            let ending = if lost.load(Ordering::SeqCst) {
                Ending::Gone
            } else {
                Ending::Released
            };
            return (ending, miner);
        }
        Err(e) => {
            let retryable = match &e {
                MineError::Media(m) => m.is_retryable(),
                MineError::Io { .. } => true,
                _ => false,
            };
            return (
                Ending::Failed {
                    retryable,
                    error: e.to_string(),
                },
                miner,
            );
        }
    };
    if let Some(warning) = &mined.summary.layout_warning {
        tracing::warn!(video_id = %a.video_id, "{warning}");
    }
    // No check of `lost` here on purpose: the store's fence is the one that decides, and a
    // refused commit is counted where operators look (videos.stale_commits).
    metrics::counter!("huginn_worker_pairs_kept_total").increment(mined.pairs.len() as u64);
    let results = huginn_store::VideoResults {
        parameter_set_id: a.parameter_set_id,
        frames: mined.frames,
        pairs: mined.pairs,
        frame_pairs: mined.frame_pairs,
        summary: serde_json::to_value(&mined.summary).unwrap_or_default(),
    };
    let fence = huginn_store::Lease {
        video_id: a.video_id.clone(),
        epoch: a.epoch,
    };
    if !shared.stall_before_commit.is_zero() {
        renewer.abort();
        tracing::warn!(video_id = %a.video_id, stall = ?shared.stall_before_commit, "fault injection: stalling before the commit");
        tokio::time::sleep(shared.stall_before_commit).await;
    }
    // The database may be restarting: retry while the lease lives.
    let mut delay = Duration::from_millis(250);
    loop {
        match shared.store.commit(&fence, &results).await {
            Ok(receipt) => {
                tracing::info!(video_id = %a.video_id, pairs = receipt.pairs, frames = receipt.frames, "committed");
                return (Ending::Committed, miner);
            }
            Err(huginn_store::StoreError::StaleEpoch { current, .. }) => {
                metrics::counter!("huginn_worker_stale_commits_total").increment(1);
                tracing::warn!(video_id = %a.video_id, epoch = a.epoch, current, "commit refused: a newer lease holds the video");
                return (Ending::Gone, miner);
            }
            Err(e @ huginn_store::StoreError::InvalidRow { .. }) => {
                return (
                    Ending::Failed {
                        retryable: false,
                        error: e.to_string(),
                    },
                    miner,
                );
            }
            Err(e) => {
                if lost.load(Ordering::SeqCst) || shared.abandon.load(Ordering::SeqCst) {
                    return (Ending::Gone, miner);
                }
                tracing::warn!(video_id = %a.video_id, "commit failed ({e}); retrying in {delay:?}");
                tokio::time::sleep(delay).await;
                delay = (delay * 2).min(Duration::from_secs(5));
            }
        }
    }
}

/// Renews the lease with progress until aborted; on LOST or CANCELLED, stops the run.
async fn renew_loop(
    shared: Arc<Shared>,
    lease: pb::LeaseRef,
    every: Duration,
    stop: Arc<AtomicBool>,
    lost: Arc<AtomicBool>,
    progress: Arc<[AtomicU64; 3]>,
) {
    let mut work = shared.work.clone();
    loop {
        tokio::time::sleep(every).await;
        let request = pb::RenewRequest {
            lease: Some(lease.clone()),
            progress: Some(pb::Progress {
                frames_decoded: progress[0].load(Ordering::Relaxed),
                pairs_evaluated: progress[1].load(Ordering::Relaxed),
                pairs_kept: progress[2].load(Ordering::Relaxed),
            }),
        };
        match work.renew(request).await {
            Ok(r) => match pb::RenewStatus::try_from(r.into_inner().status) {
                Ok(pb::RenewStatus::Ok) => {}
                status => {
                    tracing::warn!(video_id = %lease.video_id, ?status, "lease gone: stopping");
                    lost.store(true, Ordering::SeqCst);
                    stop.store(true, Ordering::SeqCst);
                    return;
                }
            },
            // The coordinator may be restarting; the lease lives until its deadline.
            Err(e) => tracing::warn!(video_id = %lease.video_id, "renew: {}", huginn_service::status_line(&e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Config;
    use clap::Parser;

    #[test]
    fn no_slots_is_refused_by_the_flag() {
        let refused = Config::try_parse_from(["huginn-worker", "--concurrency", "0"]).unwrap_err();
        let said = refused.to_string();
        assert!(
            said.contains("--concurrency") && said.contains("must be at least 1"),
            "{said}"
        );
        let config = Config::try_parse_from(["huginn-worker", "--concurrency", "3"]).unwrap();
        assert_eq!(config.concurrency, 3);
    }

    /// These used to panic (`--connect-timeout -1` at start-up, `--drain-seconds inf` at
    /// SIGTERM) or to refuse every video (a download limit or fetch timeout of 0).
    #[test]
    fn times_and_limits_a_worker_cannot_use_are_refused_by_their_flag() {
        for (flag, value) in [
            ("--connect-timeout", "-1"),
            ("--connect-timeout", "NaN"),
            ("--drain-seconds", "inf"),
            ("--drain-seconds", "1e300"),
            ("--max-download-mib", "0"),
            ("--fetch-timeout-seconds", "0"),
        ] {
            let arg = format!("{flag}={value}");
            let said = Config::try_parse_from(["huginn-worker", arg.as_str()])
                .unwrap_err()
                .to_string();
            assert!(said.contains(flag), "{arg}: {said}");
        }
        let config =
            Config::try_parse_from(["huginn-worker", "--drain-seconds", "0", "--connect-timeout", "0.5"]).unwrap();
        assert_eq!((config.drain_seconds, config.connect_timeout), (0.0, 0.5));
    }
}
