//! The two gRPC services over the queue (Redis) and the system of record (Postgres).
//!
//! Order of writes, and why:
//! * Lease: claim in Redis (atomic, so one holder), then record the epoch in Postgres, and
//!   only then answer the worker. If Postgres fails the claim is undone; if the coordinator
//!   dies in between, the claim expires and is reaped like any lost lease.
//! * Complete, Fail, Release: the holder check in Redis first (it decides, atomically, who
//!   holds the lease), then Postgres. If the coordinator dies in between, Postgres still
//!   says leased and reconcile queues the video again: work may be repeated, never lost.
//!   Concurrent Completes go as one batch (one script checks every holder, one statement
//!   records them), each answered by its own lease's outcome.

use crate::batch::{Batcher, FirstStage};
use crate::queue::{Claimed, Completed, Failed, LeaseRef, Queue, Renewed};
use crate::validate;
use huginn_core::lease::{RetryPolicy, VideoState};
use huginn_proto::v1 as pb;
use huginn_store::Outcome;
use huginn_store::cluster::{AttemptEnd, Cluster, Granted, JobStatus, RetrySelection};
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tonic::{Request, Response, Status};

/// Settings of the lease protocol.
#[derive(Debug, Clone)]
pub struct LeaseSettings {
    pub lease: Duration,
    pub retry: RetryPolicy,
}

struct Inner {
    cluster: Cluster,
    store: huginn_store::Store,
    queue: Queue,
    settings: LeaseSettings,
    leaser: Batcher<String, Result<Option<Granted>, Status>>,
    ender: Batcher<AttemptEnd, Result<(), Status>>,
    /// Completes, each with the worker that wants its next video leased too
    /// (`CompleteRequest.next`), if any.
    completer: Batcher<(LeaseRef, Option<String>), Result<Option<Granted>, Status>>,
}

/// The coordinator's state, shared by both services. Cheap to clone.
#[derive(Clone)]
pub struct Coordinator {
    inner: Arc<Inner>,
}

pub(crate) fn unavailable(what: &str, e: impl std::fmt::Display) -> Status {
    Status::unavailable(format!("{what}: {e}"))
}

fn store_status(e: huginn_store::StoreError) -> Status {
    use huginn_store::StoreError as E;
    match e {
        E::UnknownJob(_) | E::UnknownVideo(_) | E::UnknownVideos(_) => Status::not_found(e.to_string()),
        E::JobCancelled(_) => Status::failed_precondition(e.to_string()),
        E::KeyReused { .. } => Status::already_exists(e.to_string()),
        E::InvalidRow { .. } => Status::invalid_argument(e.to_string()),
        E::SourceConflict { .. } => Status::already_exists(e.to_string()),
        other => unavailable("the store", other),
    }
}

fn redis_status(e: redis::RedisError) -> Status {
    unavailable("Redis", e)
}

/// Times an RPC into `huginn_rpc_duration_seconds{method, code}`.
async fn observed<T>(method: &'static str, work: impl Future<Output = Result<T, Status>>) -> Result<T, Status> {
    let started = Instant::now();
    let result = work.await;
    let code = match &result {
        Ok(_) => "ok".to_string(),
        Err(s) => format!("{:?}", s.code()).to_lowercase(),
    };
    metrics::histogram!("huginn_rpc_duration_seconds", "method" => method, "code" => code)
        .record(started.elapsed().as_secs_f64());
    result
}

impl Coordinator {
    pub fn new(
        store: huginn_store::Store,
        queue: Queue,
        settings: LeaseSettings,
    ) -> Result<Self, huginn_store::StoreError> {
        let cluster = store.cluster()?;
        let lease_ms = settings.lease.as_millis() as i64;
        // One lane for plain leases and one for ends: under load the requests that wait
        // while a batch is in Postgres all go in the next one. Measured (benches/lease.rs, 64
        // workers, 2 cores, before completions leased the next video): one lane gave 0.08
        // transactions per cycle and 5.5k cycles/s, two lanes taking their batches at once
        // 0.23 and 4.5k, four 0.31 and 3.6k: Postgres's CPU per transaction is what a cycle
        // costs. (Completions, the hot path, use staged lanes instead: below.)
        let leaser = {
            let (cluster, queue) = (cluster.clone(), queue.clone());
            Batcher::spawn(1, 512, move |workers: Vec<String>| {
                let (cluster, queue) = (cluster.clone(), queue.clone());
                async move { lease_batch(&cluster, &queue, lease_ms, workers).await }
            })
        };
        let ender = {
            let cluster = cluster.clone();
            Batcher::spawn(1, 512, move |ends: Vec<AttemptEnd>| {
                let cluster = cluster.clone();
                async move {
                    let n = ends.len();
                    match cluster.end_attempts(&ends).await {
                        Ok(_) => (0..n).map(|_| Ok(())).collect(),
                        Err(e) => {
                            let status = store_status(e);
                            (0..n).map(|_| Err(status.clone())).collect()
                        }
                    }
                }
            })
        };
        // Completions take every step in one batch: one script that completes them and claims
        // the next videos asked for, and one Postgres statement for every Complete that
        // waited, so a worker going straight on waits for one commit per video rather than two.
        // Two lanes in stages: one batch's script runs while the previous batch is in
        // Postgres (the script is the first stage, so each batch still takes every Complete
        // that waited for Redis). Measured (benches/lease.rs, 2 cores, alternating runs):
        // with one lane the cores sat a third idle, each batch waiting on Redis and then on
        // Postgres; two lanes gave about +6% cycles/s at 64 workers and +8% at 256 (medians of
        // three-round runs) and +8–24% at 1,024 (single runs), for more Postgres CPU per cycle.
        let completer = {
            let (cluster, queue) = (cluster.clone(), queue.clone());
            Batcher::spawn_staged(2, 512, move |items: Vec<(LeaseRef, Option<String>)>, redis_stage| {
                let (cluster, queue) = (cluster.clone(), queue.clone());
                async move { complete_batch(&cluster, &queue, lease_ms, items, redis_stage).await }
            })
        };
        Ok(Self {
            inner: Arc::new(Inner {
                cluster,
                store,
                queue,
                settings,
                leaser,
                ender,
                completer,
            }),
        })
    }

    /// Leases a video for `worker`, waiting up to `wait_ms` for one to be ready; `first` is
    /// the answer of a lease already tried (by a Complete that asked for the next video).
    async fn lease_waiting(
        &self,
        worker: &str,
        wait_ms: u32,
        mut first: Option<Option<Granted>>,
    ) -> Result<Option<pb::Assignment>, Status> {
        let deadline = Instant::now() + Duration::from_millis(u64::from(wait_ms));
        loop {
            let granted = match first.take() {
                Some(granted) => granted,
                None => self
                    .inner
                    .leaser
                    .call(worker.to_owned())
                    .await
                    .unwrap_or_else(|| Err(Status::unavailable("the coordinator is stopping")))?,
            };
            if let Some(g) = granted {
                tracing::debug!(video_id = %g.video.id, epoch = g.epoch, job_id = g.job_id, attempt = g.attempts, "leased");
                return Ok(Some(self.assignment(&g)));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            tokio::time::sleep((deadline - now).min(Duration::from_millis(200))).await;
        }
    }

    fn assignment(&self, g: &Granted) -> pb::Assignment {
        pb::Assignment {
            video_id: g.video.id.clone(),
            job_id: g.job_id,
            source_uri: g.video.source_uri.clone(),
            epoch: g.epoch,
            attempt: g.attempts,
            lease_ms: self.inner.settings.lease.as_millis() as i64,
            parameters_json: g.parameters_json.clone(),
            video: Some(validate::spec_of(&g.video)),
            parameter_set_id: g.parameter_set_id,
        }
    }

    pub fn queue(&self) -> &Queue {
        &self.inner.queue
    }

    pub fn cluster(&self) -> &Cluster {
        &self.inner.cluster
    }

    pub fn settings(&self) -> &LeaseSettings {
        &self.inner.settings
    }

    async fn end_attempt(&self, end: AttemptEnd) -> Result<(), Status> {
        self.inner
            .ender
            .call(end)
            .await
            .unwrap_or_else(|| Err(Status::unavailable("the coordinator is stopping")))
    }

    async fn job_message(&self, status: JobStatus) -> Result<pb::Job, Status> {
        let progress = self.inner.queue.progress(status.job_id).await.map_err(redis_status)?;
        let v = status.videos;
        let state = if status.cancelled {
            pb::JobState::Cancelled
        } else if v.unfinished() == 0 {
            pb::JobState::Finished
        } else {
            pb::JobState::Active
        };
        Ok(pb::Job {
            job_id: status.job_id,
            state: state as i32,
            priority: status.priority,
            idempotency_key: status.idempotency_key.unwrap_or_default(),
            created_unix_ms: status.created_unix_ms,
            videos: Some(pb::VideoCounts {
                queued: v.queued,
                leased: v.leased,
                done: v.done,
                failed: v.failed,
                dead: v.dead,
                cancelled: v.cancelled,
                total: v.total(),
            }),
            in_flight: Some(pb::Progress {
                frames_decoded: progress.frames,
                pairs_evaluated: progress.evaluated,
                pairs_kept: progress.kept,
            }),
            pairs_stored: status.pairs_stored,
        })
    }

    async fn job(&self, job_id: i64) -> Result<pb::Job, Status> {
        let status = self
            .inner
            .cluster
            .job(job_id)
            .await
            .map_err(store_status)?
            .ok_or_else(|| Status::not_found(format!("job {job_id} does not exist")))?;
        self.job_message(status).await
    }

    /// Takes back expired leases and records how their attempts ended. Returns how many.
    pub async fn reap_once(&self) -> anyhow::Result<usize> {
        let mut total = 0;
        loop {
            let units: Vec<f64> = (0..256).map(|_| rand::random::<f64>()).collect();
            let reaped = self.inner.queue.reap(&self.inner.settings.retry, &units).await?;
            let lease_s = self.inner.settings.lease.as_secs_f64();
            let ends: Vec<AttemptEnd> = reaped
                .iter()
                .filter_map(|r| {
                    let (next, error) = match r.outcome {
                        Failed::Retry { delay_ms, .. } => {
                            metrics::counter!("huginn_retries_total").increment(1);
                            (
                                VideoState::Queued,
                                format!("the lease expired (no renewal within {lease_s} s); retry in {delay_ms} ms"),
                            )
                        }
                        Failed::Dead { .. } => {
                            metrics::counter!("huginn_dead_letters_total").increment(1);
                            (
                                VideoState::Dead,
                                "the lease expired (no renewal within the lease) and the attempts are used up".into(),
                            )
                        }
                        _ => return None,
                    };
                    Some(AttemptEnd {
                        video_id: r.video_id.clone(),
                        epoch: r.epoch,
                        outcome: Outcome::Lost,
                        error: Some(error),
                        next,
                    })
                })
                .collect();
            metrics::counter!("huginn_leases_expired_total").increment(reaped.len() as u64);
            for r in &reaped {
                tracing::info!(video_id = %r.video_id, epoch = r.epoch, outcome = ?r.outcome, "lease expired");
            }
            self.inner.cluster.end_attempts(&ends).await?;
            total += reaped.len();
            if reaped.len() < units.len() {
                return Ok(total);
            }
        }
    }

    /// Puts every queued or leased video that Redis lacks back into the ready queue.
    /// Returns how many were restored.
    pub async fn reconcile_once(&self) -> anyhow::Result<u64> {
        let restored = self
            .restore_unfinished(None)
            .await
            .map_err(|s| anyhow::anyhow!("{}", s.message()))?;
        if restored > 0 {
            tracing::warn!(restored, "reconcile restored videos that Redis had lost");
        }
        metrics::counter!("huginn_reconcile_restored_total").increment(restored);
        Ok(restored)
    }

    /// Refreshes the gauges scraped from `/metrics`.
    pub async fn measure(&self) -> anyhow::Result<()> {
        let d = self.inner.queue.depths().await?;
        metrics::gauge!("huginn_queue_videos", "state" => "ready").set(d.ready as f64);
        metrics::gauge!("huginn_queue_videos", "state" => "delayed").set(d.delayed as f64);
        metrics::gauge!("huginn_queue_videos", "state" => "leased").set(d.leased as f64);
        metrics::gauge!("huginn_queue_oldest_ready_age_seconds").set(d.oldest_ready_age_ms as f64 / 1000.0);
        let stale = self.inner.cluster.stale_commits().await?;
        metrics::counter!("huginn_stale_commits_rejected_total").absolute(stale.max(0) as u64);
        Ok(())
    }
}

/// One batch of Lease requests: claim in Redis, record in Postgres, fix up the differences.
async fn lease_batch(
    cluster: &Cluster,
    queue: &Queue,
    lease_ms: i64,
    workers: Vec<String>,
) -> Vec<Result<Option<Granted>, Status>> {
    let n = workers.len();
    let claimed = match queue.claim(&workers, lease_ms).await {
        Ok(c) => c,
        Err(e) => {
            let status = redis_status(e);
            return (0..n).map(|_| Err(status.clone())).collect();
        }
    };
    let mut answers: Vec<Result<Option<Granted>, Status>> = match cluster.lease(&claim_requests(&claimed)).await {
        Ok(granted) => settle_claims(queue, &claimed, granted)
            .await
            .into_iter()
            .map(Ok)
            .collect(),
        Err(e) => {
            undo_claims(queue, &claimed).await;
            let status = store_status(e);
            return (0..n).map(|_| Err(status.clone())).collect();
        }
    };
    answers.resize_with(n, || Ok(None));
    answers
}

/// What the store is asked to record of Redis's claims: (video, worker).
fn claim_requests(claimed: &[Claimed]) -> Vec<(String, String)> {
    claimed.iter().map(|c| (c.video_id.clone(), c.worker.clone())).collect()
}

/// Nothing of these claims was recorded: give them back uncounted.
async fn undo_claims(queue: &Queue, claimed: &[Claimed]) {
    for c in claimed {
        if let Err(e) = queue.unclaim(c, true).await {
            tracing::warn!(video_id = %c.video_id, "cannot undo a claim ({e}); it will expire");
        }
    }
}

/// The lease each claim became, in the claims' order, from what the store recorded
/// (`granted`): Redis takes Postgres's epoch where they differ, and a claim the store refused
/// (the video is finished, cancelled or unknown there: Redis was stale) is dropped.
async fn settle_claims(queue: &Queue, claimed: &[Claimed], granted: Vec<Granted>) -> Vec<Option<Granted>> {
    let mut by_id: std::collections::HashMap<String, Granted> =
        granted.into_iter().map(|g| (g.video.id.clone(), g)).collect();
    let mut answers = Vec::with_capacity(claimed.len());
    for c in claimed {
        match by_id.remove(&c.video_id) {
            Some(g) => {
                if g.epoch != c.epoch {
                    fix_epoch(queue, c, g.epoch).await;
                }
                metrics::counter!("huginn_leases_granted_total").increment(1);
                answers.push(Some(g));
            }
            None => {
                tracing::debug!(video_id = %c.video_id, "dropping a queue entry the store has finished");
                let _ = queue.unclaim(c, false).await;
                answers.push(None);
            }
        }
    }
    answers
}

/// One batch of Complete requests: end the leases in Redis (only live holders) and claim a
/// next video for each worker that asked for one and whose completion held, in one script,
/// then record the completed attempts (fenced by epoch) and the new leases in one Postgres
/// statement. A completion that fails leases nothing; an empty queue leaves the completion
/// standing with no next video (the worker leases as usual).
async fn complete_batch(
    cluster: &Cluster,
    queue: &Queue,
    lease_ms: i64,
    items: Vec<(LeaseRef, Option<String>)>,
    redis_stage: FirstStage,
) -> Vec<Result<Option<Granted>, Status>> {
    let leases: Vec<LeaseRef> = items.iter().map(|(lease, _)| lease.clone()).collect();
    let answer = queue.complete_and_claim(&items, lease_ms).await;
    drop(redis_stage);
    let (completed, claimed) = match answer {
        Ok(answer) => answer,
        Err(e) => {
            let status = redis_status(e);
            return leases.iter().map(|_| Err(status.clone())).collect();
        }
    };
    let ends = completed_ends(&leases, &completed);
    match cluster.end_attempts_and_lease(&ends, &claim_requests(&claimed)).await {
        Ok((_, granted)) => {
            // The claims are in the order of the workers that asked; fewer when the queue ran dry.
            let mut grants = settle_claims(queue, &claimed, granted).await.into_iter();
            items
                .iter()
                .zip(completed)
                .map(|((lease, next), c)| match (c, next) {
                    (Completed::Ok, Some(_)) => Ok(grants.next().flatten()),
                    (c, _) => completion_answer(lease, c, &Ok(())).map(|_| None),
                })
                .collect()
        }
        Err(e) => {
            undo_claims(queue, &claimed).await;
            let recorded = Err(store_status(e));
            leases
                .iter()
                .zip(completed)
                .map(|(lease, c)| completion_answer(lease, c, &recorded).map(|_| None))
                .collect()
        }
    }
}

/// The attempt ends to record for the completions Redis accepted.
fn completed_ends(leases: &[LeaseRef], completed: &[Completed]) -> Vec<AttemptEnd> {
    leases
        .iter()
        .zip(completed)
        .filter(|(_, c)| matches!(c, Completed::Ok))
        .map(|(lease, _)| AttemptEnd {
            video_id: lease.video_id.clone(),
            epoch: lease.epoch,
            outcome: Outcome::Completed,
            error: None,
            next: VideoState::Done,
        })
        .collect()
}

/// What one Complete answers: Redis's verdict, and for an accepted one whether Postgres
/// recorded it.
fn completion_answer(lease: &LeaseRef, completed: Completed, recorded: &Result<(), Status>) -> Result<(), Status> {
    match completed {
        Completed::Ok => recorded.clone(),
        Completed::Cancelled => Err(Status::failed_precondition(format!(
            "video {}: its job was cancelled",
            lease.video_id
        ))),
        Completed::Lost => Err(lost(lease)),
    }
}

async fn fix_epoch(queue: &Queue, claimed: &Claimed, epoch: i64) {
    match queue.bind_epoch(claimed, epoch).await {
        Ok(true) => {}
        Ok(false) => tracing::warn!(video_id = %claimed.video_id, "lease vanished before its epoch was bound"),
        Err(e) => tracing::warn!(video_id = %claimed.video_id, "cannot bind the lease epoch: {e}"),
    }
}

fn check_lease_request(r: &pb::LeaseRequest) -> Result<(), Status> {
    validate::worker_id(&r.worker_id).map_err(Status::invalid_argument)?;
    if r.wait_ms > 30_000 {
        return Err(Status::invalid_argument(format!(
            "wait_ms {} is above 30000",
            r.wait_ms
        )));
    }
    Ok(())
}

fn lease_ref(lease: Option<pb::LeaseRef>) -> Result<LeaseRef, Status> {
    let l = lease.ok_or_else(|| Status::invalid_argument("lease is missing"))?;
    validate::worker_id(&l.worker_id).map_err(Status::invalid_argument)?;
    if l.video_id.is_empty() || l.epoch <= 0 {
        return Err(Status::invalid_argument(
            "lease must name the video_id and the epoch (> 0) of the assignment",
        ));
    }
    Ok(LeaseRef {
        video_id: l.video_id,
        epoch: l.epoch,
        worker: l.worker_id,
    })
}

fn lost(lease: &LeaseRef) -> Status {
    Status::failed_precondition(format!(
        "video {}: lease epoch {} of worker {} is not live (it expired or was taken over); do not commit",
        lease.video_id, lease.epoch, lease.worker
    ))
}

type JobStream = Pin<Box<dyn tokio_stream::Stream<Item = Result<pb::Job, Status>> + Send>>;

#[tonic::async_trait]
impl pb::jobs_server::Jobs for Coordinator {
    #[tracing::instrument(skip_all, fields(job_id))]
    async fn submit(&self, request: Request<pb::SubmitRequest>) -> Result<Response<pb::SubmitResponse>, Status> {
        observed("Submit", async {
            let r = request.into_inner();
            let key = validate::idempotency_key(&r.idempotency_key).map_err(Status::invalid_argument)?;
            let priority = validate::priority(r.priority).map_err(Status::invalid_argument)?;
            let parameters = validate::parameters(&r.parameters_json).map_err(Status::invalid_argument)?;
            let videos = validate::videos(&r.videos).map_err(Status::invalid_argument)?;
            let parameter_set = self
                .inner
                .store
                .parameter_set(&parameters)
                .await
                .map_err(store_status)?;
            let s = self
                .inner
                .cluster
                .submit(key, parameter_set, priority, &videos)
                .await
                .map_err(store_status)?;
            tracing::Span::current().record("job_id", s.job_id);
            // A repeat that added videos (its first try was cut off) queues them too.
            if s.created || s.videos_added > 0 {
                self.restore_unfinished(Some(s.job_id)).await?;
            }
            tracing::info!(
                job_id = s.job_id,
                created = s.created,
                added = s.videos_added,
                "job submitted"
            );
            Ok(Response::new(pb::SubmitResponse {
                job_id: s.job_id,
                created: s.created,
                videos_added: s.videos_added,
                videos_known: s.videos_known,
            }))
        })
        .await
    }

    #[tracing::instrument(skip_all, fields(job_id))]
    async fn append_videos(
        &self,
        request: Request<pb::AppendVideosRequest>,
    ) -> Result<Response<pb::AppendVideosResponse>, Status> {
        observed("AppendVideos", async {
            let r = request.into_inner();
            tracing::Span::current().record("job_id", r.job_id);
            let videos = validate::videos(&r.videos).map_err(Status::invalid_argument)?;
            let (added, known) = self
                .inner
                .cluster
                .append_videos(r.job_id, &videos)
                .await
                .map_err(store_status)?;
            self.restore_unfinished(Some(r.job_id)).await?;
            Ok(Response::new(pb::AppendVideosResponse {
                videos_added: added,
                videos_known: known,
            }))
        })
        .await
    }

    async fn get(&self, request: Request<pb::GetJobRequest>) -> Result<Response<pb::Job>, Status> {
        observed("Get", async {
            Ok(Response::new(self.job(request.into_inner().job_id).await?))
        })
        .await
    }

    type WatchStream = JobStream;

    async fn watch(&self, request: Request<pb::WatchJobRequest>) -> Result<Response<Self::WatchStream>, Status> {
        let job_id = request.into_inner().job_id;
        let first = self.job(job_id).await?;
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let this = self.clone();
        tokio::spawn(async move {
            let mut last = first;
            if tx.send(Ok(last.clone())).await.is_err() {
                return;
            }
            while last.state == pb::JobState::Active as i32 {
                tokio::time::sleep(Duration::from_millis(500)).await;
                match this.job(job_id).await {
                    Ok(now) if now != last => {
                        last = now;
                        if tx.send(Ok(last.clone())).await.is_err() {
                            return;
                        }
                    }
                    Ok(_) => {}
                    Err(e) if e.code() == tonic::Code::Unavailable => {
                        tracing::warn!(job_id, "watch: {}", e.message());
                    }
                    Err(e) => {
                        let _ = tx.send(Err(e)).await;
                        return;
                    }
                }
                if tx.is_closed() {
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(tokio_stream::wrappers::ReceiverStream::new(rx))))
    }

    #[tracing::instrument(skip_all, fields(job_id))]
    async fn cancel(&self, request: Request<pb::CancelJobRequest>) -> Result<Response<pb::Job>, Status> {
        observed("Cancel", async {
            let job_id = request.into_inner().job_id;
            tracing::Span::current().record("job_id", job_id);
            let ids = self
                .inner
                .cluster
                .cancel_job(job_id)
                .await
                .map_err(store_status)?
                .ok_or_else(|| Status::not_found(format!("job {job_id} does not exist")))?;
            self.inner.queue.cancel(&ids).await.map_err(redis_status)?;
            tracing::info!(job_id, videos = ids.len(), "job cancelled");
            Ok(Response::new(self.job(job_id).await?))
        })
        .await
    }

    async fn list(&self, request: Request<pb::ListJobsRequest>) -> Result<Response<pb::ListJobsResponse>, Status> {
        observed("List", async {
            let r = request.into_inner();
            let size = match r.page_size {
                0 => 100,
                n if n > 1000 => return Err(Status::invalid_argument(format!("page_size {n} is above 1000"))),
                n => n,
            };
            let before = if r.page_token.is_empty() {
                i64::MAX
            } else {
                r.page_token.parse::<i64>().map_err(|_| {
                    Status::invalid_argument(format!("page_token {:?} is not one we gave", r.page_token))
                })?
            };
            let statuses = self.inner.cluster.jobs(before, size).await.map_err(store_status)?;
            let next = if statuses.len() == size as usize {
                statuses.last().map(|s| s.job_id.to_string()).unwrap_or_default()
            } else {
                String::new()
            };
            let mut jobs = Vec::with_capacity(statuses.len());
            for s in statuses {
                jobs.push(self.job_message(s).await?);
            }
            Ok(Response::new(pb::ListJobsResponse {
                jobs,
                next_page_token: next,
            }))
        })
        .await
    }

    async fn list_dead(&self, request: Request<pb::ListDeadRequest>) -> Result<Response<pb::ListDeadResponse>, Status> {
        observed("ListDead", async {
            let r = request.into_inner();
            let limit = match r.limit {
                0 => 100,
                n if n > 10_000 => return Err(Status::invalid_argument(format!("limit {n} is above 10000"))),
                n => n,
            };
            let dead = self
                .inner
                .cluster
                .dead_letters(r.job_id, limit)
                .await
                .map_err(store_status)?;
            Ok(Response::new(pb::ListDeadResponse {
                videos: dead
                    .into_iter()
                    .map(|d| pb::DeadVideo {
                        video_id: d.video_id,
                        job_id: d.job_id,
                        state: d.state.as_str().into(),
                        attempts: d.attempts,
                        last_error: d.last_error.unwrap_or_default(),
                    })
                    .collect(),
            }))
        })
        .await
    }

    async fn retry(&self, request: Request<pb::RetryRequest>) -> Result<Response<pb::RetryResponse>, Status> {
        observed("Retry", async {
            let r = request.into_inner();
            let selection = match (r.video_ids.is_empty(), r.job_id, r.all) {
                (false, 0, false) => RetrySelection::Videos(r.video_ids),
                (true, job, false) if job > 0 => RetrySelection::Job(job),
                (true, 0, true) => RetrySelection::All,
                _ => {
                    return Err(Status::invalid_argument(
                        "name exactly one of: video_ids, a job_id, or all",
                    ));
                }
            };
            let entries = self.inner.cluster.retry(&selection).await.map_err(store_status)?;
            self.inner.queue.restore(&entries).await.map_err(redis_status)?;
            Ok(Response::new(pb::RetryResponse {
                requeued: entries.len() as u64,
                requeued_ids: entries.iter().map(|e| e.video_id.clone()).collect(),
            }))
        })
        .await
    }
}

impl Coordinator {
    /// Puts the queued and leased videos of `job` (or of every job) that Redis lacks into
    /// the ready queue, page by page; those Redis has stay put. Submit, AppendVideos and
    /// reconcile share it. Returns how many were put back.
    async fn restore_unfinished(&self, job: Option<i64>) -> Result<u64, Status> {
        let mut after = String::new();
        let mut restored = 0;
        loop {
            let page = self
                .inner
                .cluster
                .unfinished(job, &after, 5000)
                .await
                .map_err(store_status)?;
            let Some(last) = page.last() else { break };
            after = last.video_id.clone();
            restored += self.inner.queue.restore(&page).await.map_err(redis_status)?;
            if page.len() < 5000 {
                break;
            }
        }
        Ok(restored)
    }
}

#[tonic::async_trait]
impl pb::work_server::Work for Coordinator {
    #[tracing::instrument(skip_all, fields(worker, video_id, epoch))]
    async fn lease(&self, request: Request<pb::LeaseRequest>) -> Result<Response<pb::LeaseResponse>, Status> {
        observed("Lease", async {
            let r = request.into_inner();
            check_lease_request(&r)?;
            tracing::Span::current().record("worker", r.worker_id.as_str());
            let assignment = self.lease_waiting(&r.worker_id, r.wait_ms, None).await?;
            if let Some(a) = &assignment {
                let span = tracing::Span::current();
                span.record("video_id", a.video_id.as_str());
                span.record("epoch", a.epoch);
            }
            Ok(Response::new(pb::LeaseResponse { assignment }))
        })
        .await
    }

    #[tracing::instrument(skip_all, fields(video_id, epoch))]
    async fn renew(&self, request: Request<pb::RenewRequest>) -> Result<Response<pb::RenewResponse>, Status> {
        observed("Renew", async {
            let r = request.into_inner();
            let lease = lease_ref(r.lease)?;
            let span = tracing::Span::current();
            span.record("video_id", lease.video_id.as_str());
            span.record("epoch", lease.epoch);
            let p = r.progress.unwrap_or_default();
            let lease_ms = self.inner.settings.lease.as_millis() as i64;
            let renewed = self
                .inner
                .queue
                .renew(&lease, lease_ms, [p.frames_decoded, p.pairs_evaluated, p.pairs_kept])
                .await
                .map_err(redis_status)?;
            let status = match renewed {
                Renewed::Ok { .. } => {
                    metrics::counter!("huginn_leases_renewed_total").increment(1);
                    pb::RenewStatus::Ok
                }
                Renewed::Lost => pb::RenewStatus::Lost,
                Renewed::Cancelled => pb::RenewStatus::Cancelled,
            };
            Ok(Response::new(pb::RenewResponse {
                status: status as i32,
                lease_ms,
            }))
        })
        .await
    }

    #[tracing::instrument(skip_all, fields(video_id, epoch))]
    async fn complete(&self, request: Request<pb::CompleteRequest>) -> Result<Response<pb::CompleteResponse>, Status> {
        observed("Complete", async {
            let r = request.into_inner();
            let lease = lease_ref(r.lease)?;
            if let Some(next) = &r.next {
                check_lease_request(next)?;
            }
            let span = tracing::Span::current();
            span.record("video_id", lease.video_id.as_str());
            span.record("epoch", lease.epoch);
            let granted = self
                .inner
                .completer
                .call((lease, r.next.as_ref().map(|n| n.worker_id.clone())))
                .await
                .unwrap_or_else(|| Err(Status::unavailable("the coordinator is stopping")))?;
            let Some(next) = r.next else {
                return Ok(Response::new(pb::CompleteResponse { next: None }));
            };
            // The completion is recorded: from here an error only means no next video.
            let next = match self.lease_waiting(&next.worker_id, next.wait_ms, Some(granted)).await {
                Ok(next) => next,
                Err(e) => {
                    tracing::warn!("completed, but leasing the next video failed: {}", e.message());
                    None
                }
            };
            Ok(Response::new(pb::CompleteResponse { next }))
        })
        .await
    }

    #[tracing::instrument(skip_all, fields(video_id, epoch))]
    async fn fail(&self, request: Request<pb::FailRequest>) -> Result<Response<pb::FailResponse>, Status> {
        observed("Fail", async {
            let r = request.into_inner();
            let lease = lease_ref(r.lease)?;
            let span = tracing::Span::current();
            span.record("video_id", lease.video_id.as_str());
            span.record("epoch", lease.epoch);
            let error = if r.error.is_empty() {
                "the worker reported a failure without a message".to_string()
            } else {
                r.error.chars().take(4000).collect()
            };
            let failed = self
                .inner
                .queue
                .fail(&lease, r.retryable, &self.inner.settings.retry, rand::random::<f64>())
                .await
                .map_err(redis_status)?;
            let (next, outcome, retry_in_ms) = match failed {
                Failed::Retry { delay_ms, .. } => {
                    metrics::counter!("huginn_retries_total").increment(1);
                    (VideoState::Queued, pb::FailOutcome::RetryScheduled, delay_ms)
                }
                Failed::Dead { .. } => {
                    metrics::counter!("huginn_dead_letters_total").increment(1);
                    (VideoState::Dead, pb::FailOutcome::DeadLettered, 0)
                }
                Failed::Failed => {
                    metrics::counter!("huginn_failed_total").increment(1);
                    (VideoState::Failed, pb::FailOutcome::Failed, 0)
                }
                Failed::Cancelled => {
                    return Err(Status::failed_precondition(format!(
                        "video {}: its job was cancelled",
                        lease.video_id
                    )));
                }
                Failed::Lost => return Err(lost(&lease)),
            };
            tracing::info!(?outcome, retry_in_ms, %error, "attempt failed");
            self.end_attempt(AttemptEnd {
                video_id: lease.video_id,
                epoch: lease.epoch,
                outcome: Outcome::Failed,
                error: Some(error),
                next,
            })
            .await?;
            Ok(Response::new(pb::FailResponse {
                outcome: outcome as i32,
                retry_in_ms,
            }))
        })
        .await
    }

    #[tracing::instrument(skip_all, fields(video_id, epoch))]
    async fn release(&self, request: Request<pb::ReleaseRequest>) -> Result<Response<pb::ReleaseResponse>, Status> {
        observed("Release", async {
            let lease = lease_ref(request.into_inner().lease)?;
            if !self.inner.queue.release(&lease).await.map_err(redis_status)? {
                return Err(lost(&lease));
            }
            self.end_attempt(AttemptEnd {
                video_id: lease.video_id,
                epoch: lease.epoch,
                outcome: Outcome::Released,
                error: None,
                next: VideoState::Queued,
            })
            .await?;
            Ok(Response::new(pb::ReleaseResponse {}))
        })
        .await
    }
}
