//! The lease protocol against real Redis and Postgres, through the gRPC API: a coordinator
//! in this process (so the test can move its clock), a private redis-server and a fresh
//! Postgres database per test.

use huginn_coordinator::{Config, Running};
use huginn_proto::v1 as pb;
use huginn_tests::{PostgresDatabase, RedisServer};
use pb::jobs_client::JobsClient;
use pb::work_client::WorkClient;
use std::time::Duration;
use tonic::transport::Channel;

struct Cluster {
    running: Option<Running>,
    jobs: JobsClient<Channel>,
    work: WorkClient<Channel>,
    db: PostgresDatabase,
    _redis: RedisServer,
}

async fn cluster_with(configure: impl FnOnce(&mut Config)) -> Cluster {
    let redis = RedisServer::start();
    let db = PostgresDatabase::create("leases");
    let mut config = Config::local(&db.url(), &redis.url(), "{t}");
    config.lease_seconds = 30.0;
    config.max_attempts = 3;
    config.backoff_base_seconds = 2.0;
    config.backoff_cap_seconds = 5.0;
    // The tests reap and reconcile themselves, with time under their control.
    config.reap_interval_ms = 3_600_000;
    config.reconcile_interval_s = 3600.0;
    configure(&mut config);
    let running = huginn_coordinator::start(config).await.expect("coordinator starts");
    let channel = Channel::from_shared(format!("http://{}", running.addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    Cluster {
        running: Some(running),
        jobs: JobsClient::new(channel.clone()),
        work: WorkClient::new(channel),
        db,
        _redis: redis,
    }
}

async fn cluster() -> Cluster {
    cluster_with(|_| {}).await
}

impl Cluster {
    fn coordinator(&self) -> &huginn_coordinator::service::Coordinator {
        &self.running.as_ref().unwrap().coordinator
    }

    fn advance(&self, d: Duration) {
        self.coordinator().queue().advance_clock(d.as_millis() as i64);
    }

    async fn submit(&mut self, key: &str, ids: &[&str]) -> pb::SubmitResponse {
        self.submit_with(key, ids, r#"{"rate_fps": 1.0}"#).await
    }

    async fn submit_with(&mut self, key: &str, ids: &[&str], parameters_json: &str) -> pb::SubmitResponse {
        self.try_submit(key, ids, parameters_json, 0).await.unwrap()
    }

    /// A submit of `file:///videos/ID.mp4` for each id, as the coordinator answers it.
    async fn try_submit(
        &mut self,
        key: &str,
        ids: &[&str],
        parameters_json: &str,
        priority: i32,
    ) -> Result<pb::SubmitResponse, tonic::Status> {
        self.jobs
            .submit(pb::SubmitRequest {
                idempotency_key: key.into(),
                videos: ids
                    .iter()
                    .map(|id| pb::VideoSpec {
                        id: (*id).into(),
                        source_uri: format!("file:///videos/{id}.mp4"),
                        ..Default::default()
                    })
                    .collect(),
                parameters_json: parameters_json.into(),
                priority,
            })
            .await
            .map(tonic::Response::into_inner)
    }

    async fn lease(&mut self, worker: &str) -> Option<pb::Assignment> {
        self.work
            .lease(pb::LeaseRequest {
                worker_id: worker.into(),
                wait_ms: 0,
            })
            .await
            .unwrap()
            .into_inner()
            .assignment
    }

    async fn renew(&mut self, a: &pb::Assignment, worker: &str, epoch: i64) -> pb::RenewStatus {
        let r = self
            .work
            .renew(pb::RenewRequest {
                lease: Some(lease_of(a, worker, epoch)),
                progress: Some(pb::Progress {
                    frames_decoded: 7,
                    pairs_evaluated: 30,
                    pairs_kept: 4,
                }),
            })
            .await
            .unwrap()
            .into_inner();
        pb::RenewStatus::try_from(r.status).unwrap()
    }

    async fn complete(&mut self, a: &pb::Assignment, worker: &str) -> Result<(), tonic::Status> {
        self.work
            .complete(pb::CompleteRequest {
                lease: Some(lease_of(a, worker, a.epoch)),
                next: None,
            })
            .await
            .map(drop)
    }

    /// Completes `a` and asks for the worker's next video in the same call.
    async fn complete_and_lease(
        &mut self,
        a: &pb::Assignment,
        worker: &str,
    ) -> Result<Option<pb::Assignment>, tonic::Status> {
        self.work
            .complete(pb::CompleteRequest {
                lease: Some(lease_of(a, worker, a.epoch)),
                next: Some(pb::LeaseRequest {
                    worker_id: worker.into(),
                    wait_ms: 0,
                }),
            })
            .await
            .map(|r| r.into_inner().next)
    }

    async fn fail(&mut self, a: &pb::Assignment, worker: &str, retryable: bool, error: &str) -> pb::FailResponse {
        self.work
            .fail(pb::FailRequest {
                lease: Some(lease_of(a, worker, a.epoch)),
                retryable,
                error: error.into(),
            })
            .await
            .unwrap()
            .into_inner()
    }

    async fn retry(&mut self, ids: &[&str]) -> pb::RetryResponse {
        self.jobs
            .retry(pb::RetryRequest {
                video_ids: ids.iter().map(|id| (*id).to_owned()).collect(),
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner()
    }

    /// A job as `Jobs.Get` reports it.
    async fn job(&mut self, job_id: i64) -> pb::Job {
        self.jobs.get(pb::GetJobRequest { job_id }).await.unwrap().into_inner()
    }

    /// `Jobs.Cancel`, as the coordinator answers it.
    async fn cancel(&mut self, job_id: i64) -> Result<pb::Job, tonic::Status> {
        self.jobs
            .cancel(pb::CancelJobRequest { job_id })
            .await
            .map(tonic::Response::into_inner)
    }

    async fn reap(&self) -> usize {
        self.coordinator().reap_once().await.unwrap()
    }

    async fn stop(mut self) {
        self.running.take().unwrap().stop().await.unwrap();
    }
}

fn lease_of(a: &pb::Assignment, worker: &str, epoch: i64) -> pb::LeaseRef {
    pb::LeaseRef {
        video_id: a.video_id.clone(),
        epoch,
        worker_id: worker.into(),
    }
}

#[tokio::test]
async fn a_lease_carries_the_video_its_epoch_and_the_job_parameters() {
    let mut c = cluster().await;
    let job = c.submit("k1", &["v1"]).await;
    let a = c.lease("w1").await.expect("a video is ready");
    assert_eq!(
        (a.video_id.as_str(), a.job_id, a.epoch, a.attempt),
        ("v1", job.job_id, 1, 1)
    );
    assert_eq!(a.source_uri, "file:///videos/v1.mp4");
    assert!(a.parameters_json.contains("rate_fps"));
    assert_eq!(a.lease_ms, 30_000);
    assert!(c.lease("w2").await.is_none(), "one video, one holder");
    // The epoch is in Postgres before the worker sees it.
    assert_eq!(
        c.db.query("SELECT current_epoch, state FROM videos WHERE id = 'v1'"),
        "1|leased"
    );
    assert_eq!(c.renew(&a, "w1", a.epoch).await, pb::RenewStatus::Ok);
    let j = c.job(job.job_id).await;
    assert_eq!(j.in_flight.unwrap().pairs_evaluated, 30);
    c.complete(&a, "w1").await.unwrap();
    let j = c.job(job.job_id).await;
    assert_eq!(j.state, pb::JobState::Finished as i32);
    assert_eq!(j.videos.unwrap().done, 1);
    assert_eq!(
        c.db.query("SELECT outcome FROM attempts WHERE video_id = 'v1'"),
        "completed"
    );
    c.stop().await;
}

#[tokio::test]
async fn every_lease_carries_its_own_jobs_parameters() {
    // The coordinator keeps parameter sets it has read: a job submitted after that cache is
    // warm, with other parameters, must still hand out its own.
    let mut c = cluster().await;
    c.submit_with("slow", &["s1", "s2"], r#"{"rate_fps": 1.5}"#).await;
    let first = c.lease("w1").await.unwrap();
    assert!(first.parameters_json.contains("1.5"), "{}", first.parameters_json);
    c.submit_with("fast", &["f1"], r#"{"rate_fps": 4.5}"#).await;
    let mut seen = Vec::new();
    for worker in ["w2", "w3"] {
        let a = c.lease(worker).await.unwrap();
        seen.push((a.video_id.clone(), a.parameters_json.clone()));
    }
    seen.sort();
    assert_eq!(seen[0].0, "f1");
    assert!(seen[0].1.contains("4.5"), "{}", seen[0].1);
    assert_eq!(seen[1].0, "s2");
    assert!(seen[1].1.contains("1.5"), "{}", seen[1].1);
    // And a completion that leases the next video carries that video's job's parameters.
    c.submit("third", &["t1"]).await;
    let next = c.complete_and_lease(&first, "w1").await.unwrap().unwrap();
    assert_eq!(next.video_id, "t1");
    assert_eq!(next.parameters_json, r#"{"rate_fps": 1.0}"#);
    c.stop().await;
}

#[tokio::test]
async fn an_expired_lease_is_requeued_and_its_holder_fenced_out() {
    let mut c = cluster().await;
    c.submit("k", &["v1"]).await;
    let first = c.lease("w1").await.unwrap();
    c.advance(Duration::from_secs(29));
    assert_eq!(c.reap().await, 0, "not expired yet");
    c.advance(Duration::from_secs(2));
    assert_eq!(c.reap().await, 1);
    // Requeued with backoff (attempt 1 of 3): due within the first backoff ceiling of 2 s.
    c.advance(Duration::from_secs(2));
    let second = c.lease("w2").await.expect("the expired video is leased again");
    assert_eq!((second.video_id.as_str(), second.epoch, second.attempt), ("v1", 2, 2));
    assert_eq!(c.renew(&first, "w1", first.epoch).await, pb::RenewStatus::Lost);
    let e = c.complete(&first, "w1").await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::FailedPrecondition);
    assert!(e.message().contains("do not commit"), "{}", e.message());
    assert_eq!(
        c.db.query("SELECT epoch, outcome FROM attempts WHERE video_id = 'v1' ORDER BY epoch"),
        "1|lost\n2|running"
    );
    // The stale worker's commit is refused by the store's fence.
    let store = huginn_store::Store::connect(&c.db.url()).await.unwrap();
    let parameter_set = store
        .parameter_set(&serde_json::json!({"rate_fps": 1.0}))
        .await
        .unwrap();
    let results = huginn_store::VideoResults {
        parameter_set_id: parameter_set,
        frames: Vec::new(),
        pairs: Vec::new(),
        frame_pairs: Vec::new(),
        summary: serde_json::json!({}),
    };
    let stale = huginn_store::Lease {
        video_id: "v1".into(),
        epoch: first.epoch,
    };
    assert!(matches!(
        store.commit(&stale, &results).await,
        Err(huginn_store::StoreError::StaleEpoch { current: 2, .. })
    ));
    c.complete(&second, "w2").await.unwrap();
    c.stop().await;
}

#[tokio::test]
async fn renewal_by_anyone_but_the_holder_is_refused() {
    let mut c = cluster().await;
    c.submit("k", &["v1"]).await;
    let a = c.lease("w1").await.unwrap();
    assert_eq!(c.renew(&a, "w2", a.epoch).await, pb::RenewStatus::Lost);
    assert_eq!(c.renew(&a, "w1", a.epoch + 1).await, pb::RenewStatus::Lost);
    assert_eq!(c.renew(&a, "w1", a.epoch).await, pb::RenewStatus::Ok);
    // Renewing moves the deadline: 20 s + 20 s is past the first deadline, not the second.
    c.advance(Duration::from_secs(20));
    assert_eq!(c.renew(&a, "w1", a.epoch).await, pb::RenewStatus::Ok);
    c.advance(Duration::from_secs(20));
    assert_eq!(c.reap().await, 0);
    assert_eq!(
        c.complete(&a, "w2").await.unwrap_err().code(),
        tonic::Code::FailedPrecondition
    );
    c.complete(&a, "w1").await.unwrap();
    c.stop().await;
}

#[tokio::test]
async fn completion_after_expiry_is_refused_even_before_the_reaper_runs() {
    let mut c = cluster().await;
    c.submit("k", &["v1"]).await;
    let a = c.lease("w1").await.unwrap();
    c.advance(Duration::from_secs(31));
    assert_eq!(
        c.complete(&a, "w1").await.unwrap_err().code(),
        tonic::Code::FailedPrecondition
    );
    assert_eq!(c.renew(&a, "w1", a.epoch).await, pb::RenewStatus::Lost);
    assert_eq!(c.db.query("SELECT state FROM videos WHERE id = 'v1'"), "leased");
    c.stop().await;
}

#[tokio::test]
async fn a_completion_can_lease_the_next_video_in_the_same_call() {
    let mut c = cluster().await;
    c.submit("k", &["v1", "v2", "v3"]).await;
    let mut a = c.lease("w1").await.unwrap();
    let mut seen = vec![a.video_id.clone()];
    while let Some(next) = c.complete_and_lease(&a, "w1").await.unwrap() {
        // The completed video is recorded before the next lease is answered.
        let state =
            c.db.query(&format!("SELECT state FROM videos WHERE id = '{}'", a.video_id));
        assert_eq!(state, "done", "{}", a.video_id);
        assert!(next.epoch >= 1 && !seen.contains(&next.video_id), "{next:?}");
        assert_eq!(
            c.db.query(&format!(
                "SELECT worker || ' ' || outcome FROM attempts WHERE video_id = '{}' AND epoch = {}",
                next.video_id, next.epoch
            )),
            "w1 running"
        );
        seen.push(next.video_id.clone());
        a = next;
    }
    seen.sort();
    assert_eq!(seen, ["v1", "v2", "v3"]);
    assert_eq!(c.db.query("SELECT count(*) FROM videos WHERE state = 'done'"), "3");
    c.stop().await;
}

/// The batch script behind concurrent Completes: each completion is judged on its own, and
/// the next videos go to the completions that held and asked, in order, until the queue is dry.
#[tokio::test]
async fn one_script_completes_a_batch_and_claims_next_videos_for_those_that_held() {
    use huginn_coordinator::queue::{Completed, LeaseRef};
    let mut c = cluster().await;
    c.submit("k", &["v1", "v2", "v3", "v4", "v5", "v6"]).await;
    let held: Vec<pb::Assignment> = [c.lease("w1").await, c.lease("w2").await, c.lease("w3").await]
        .into_iter()
        .map(Option::unwrap)
        .collect();
    let as_ref = |a: &pb::Assignment, worker: &str| LeaseRef {
        video_id: a.video_id.clone(),
        epoch: a.epoch,
        worker: worker.into(),
    };
    let queue = c.coordinator().queue().clone();
    let batch = [
        (as_ref(&held[0], "w1"), Some("w1".to_string())),
        (as_ref(&held[1], "intruder"), Some("intruder".to_string())),
        (as_ref(&held[2], "w3"), None),
    ];
    let (completed, claimed) = queue.complete_and_claim(&batch, 30_000).await.unwrap();
    assert_eq!(completed, [Completed::Ok, Completed::Lost, Completed::Ok]);
    let claims: Vec<&str> = claimed.iter().map(|c| c.worker.as_str()).collect();
    assert_eq!(claims, ["w1"], "only w1 held its lease and asked for a next video");
    assert!(held.iter().all(|a| a.video_id != claimed[0].video_id));
    // Two ask with one video left (of six: three leased, one claimed, one more leased now):
    // the first asker gets it.
    let w2 = c.lease("w2b").await;
    assert!(w2.is_some());
    let (completed, claimed) = queue
        .complete_and_claim(
            &[
                (as_ref(&held[1], "w2"), Some("w2".to_string())),
                (as_ref(&w2.unwrap(), "w2b"), Some("w2b".to_string())),
            ],
            30_000,
        )
        .await
        .unwrap();
    assert_eq!(completed, [Completed::Ok, Completed::Ok]);
    let claims: Vec<&str> = claimed.iter().map(|c| c.worker.as_str()).collect();
    assert_eq!(claims, ["w2"]);
    c.stop().await;
}

#[tokio::test]
async fn a_completion_that_is_refused_leases_nothing() {
    let mut c = cluster().await;
    c.submit("k", &["v1", "v2"]).await;
    let a = c.lease("w1").await.unwrap();
    // Not the holder: refused, and v2 stays queued for whoever asks.
    assert_eq!(
        c.complete_and_lease(&a, "intruder").await.unwrap_err().code(),
        tonic::Code::FailedPrecondition
    );
    assert_eq!(c.db.query("SELECT count(*) FROM attempts"), "1");
    let b = c.lease("w2").await.unwrap();
    assert_ne!(b.video_id, a.video_id);
    // After expiry the holder's own completion is refused too, and leases nothing.
    c.advance(Duration::from_secs(31));
    assert_eq!(
        c.complete_and_lease(&a, "w1").await.unwrap_err().code(),
        tonic::Code::FailedPrecondition
    );
    assert_eq!(
        c.db.query(&format!("SELECT state FROM videos WHERE id = '{}'", a.video_id)),
        "leased"
    );
    // A next lease that asks too much is refused before anything is completed.
    let refused = c
        .work
        .complete(pb::CompleteRequest {
            lease: Some(lease_of(&b, "w2", b.epoch)),
            next: Some(pb::LeaseRequest {
                worker_id: "w2".into(),
                wait_ms: 40_000,
            }),
        })
        .await
        .unwrap_err();
    assert_eq!(refused.code(), tonic::Code::InvalidArgument);
    assert!(refused.message().contains("wait_ms"), "{}", refused.message());
    assert_eq!(
        c.db.query(&format!("SELECT state FROM videos WHERE id = '{}'", b.video_id)),
        "leased"
    );
    c.stop().await;
}

#[tokio::test]
async fn retries_wait_out_a_full_jitter_backoff_that_doubles_to_its_cap() {
    let mut c = cluster_with(|config| config.max_attempts = 10).await;
    c.submit("k", &["v1"]).await;
    let policy = c.coordinator().settings().retry;
    for attempt in 1..=5u32 {
        let a = c.lease("w1").await.expect("due");
        assert_eq!(a.attempt as u32, attempt);
        let r = c.fail(&a, "w1", true, "network hiccup").await;
        assert_eq!(r.outcome, pb::FailOutcome::RetryScheduled as i32);
        let ceiling = policy.backoff_ceiling_ms(attempt);
        assert!(
            (0..=ceiling).contains(&r.retry_in_ms),
            "attempt {attempt}: {} ms",
            r.retry_in_ms
        );
        // Real time passes too (a few ms per call): leave it a margin.
        if r.retry_in_ms > 250 {
            c.advance(Duration::from_millis(r.retry_in_ms as u64 - 200));
            assert!(
                c.lease("w1").await.is_none(),
                "attempt {attempt}: leased before its backoff ran out"
            );
        }
        c.advance(Duration::from_millis(250));
    }
    // The script's arithmetic is the pure policy's, for the same draw.
    let a = c.lease("w1").await.unwrap();
    let lease = huginn_coordinator::queue::LeaseRef {
        video_id: a.video_id.clone(),
        epoch: a.epoch,
        worker: "w1".into(),
    };
    let failed = c.coordinator().queue().fail(&lease, true, &policy, 0.37).await.unwrap();
    assert_eq!(
        failed,
        huginn_coordinator::queue::Failed::Retry {
            delay_ms: policy.backoff_ms(6, 0.37),
            attempts: 6
        }
    );
    assert_eq!(policy.backoff_ceiling_ms(6), 5000, "capped");
    c.stop().await;
}

#[tokio::test]
async fn a_video_dead_letters_after_its_attempts_crash_reclaims_included() {
    let mut c = cluster().await;
    let job = c.submit("k", &["poison", "fine"]).await;
    // Attempt 1: the worker reports a retryable failure.
    let a = c.lease("w1").await.unwrap();
    let poison_first = a.video_id == "poison";
    let (poison, fine) = if poison_first {
        (a, c.lease("w2").await.unwrap())
    } else {
        (c.lease("w2").await.unwrap(), a)
    };
    let (pw, fw) = if poison_first { ("w1", "w2") } else { ("w2", "w1") };
    c.complete(&fine, fw).await.unwrap();
    c.fail(&poison, pw, true, "decoder crashed").await;
    // Attempt 2: the worker dies (no renewal): the reaper counts it.
    c.advance(Duration::from_secs(6));
    let second = c.lease("w3").await.unwrap();
    assert_eq!((second.video_id.as_str(), second.attempt), ("poison", 2));
    c.advance(Duration::from_secs(31));
    assert_eq!(c.reap().await, 1);
    // Attempt 3: fails again, and that was the last.
    c.advance(Duration::from_secs(6));
    let third = c.lease("w4").await.unwrap();
    assert_eq!(third.attempt, 3);
    let r = c.fail(&third, "w4", true, "decoder crashed at frame 12").await;
    assert_eq!(r.outcome, pb::FailOutcome::DeadLettered as i32);
    c.advance(Duration::from_secs(600));
    assert!(c.lease("w5").await.is_none(), "dead letters are not leased");
    let dead = c
        .jobs
        .list_dead(pb::ListDeadRequest {
            job_id: job.job_id,
            limit: 0,
        })
        .await
        .unwrap()
        .into_inner()
        .videos;
    assert_eq!(dead.len(), 1);
    assert_eq!(
        (dead[0].video_id.as_str(), dead[0].state.as_str(), dead[0].attempts),
        ("poison", "dead", 3)
    );
    assert_eq!(dead[0].last_error, "decoder crashed at frame 12");
    assert_eq!(
        c.db.query("SELECT string_agg(outcome, ',' ORDER BY epoch) FROM attempts WHERE video_id = 'poison'"),
        "failed,lost,failed"
    );
    // A retry naming a video or job the store does not hold is refused, and queues nothing,
    // not even the dead video named beside the unknown one.
    for (request, says) in [
        (
            pb::RetryRequest {
                video_ids: vec!["poison".into(), "posion".into()],
                ..Default::default()
            },
            "video posion is not known to the store",
        ),
        (
            pb::RetryRequest {
                video_ids: vec!["posion".into(), "poison".into(), "piosn".into()],
                ..Default::default()
            },
            "videos posion, piosn are not known to the store",
        ),
        (
            pb::RetryRequest {
                job_id: 999,
                ..Default::default()
            },
            "job 999 does not exist",
        ),
    ] {
        let refused = c.jobs.retry(request).await.unwrap_err();
        assert_eq!((refused.code(), refused.message()), (tonic::Code::NotFound, says));
    }
    assert_eq!(c.db.query("SELECT state FROM videos WHERE id = 'poison'"), "dead");
    let refused = c
        .jobs
        .list_dead(pb::ListDeadRequest { job_id: 999, limit: 0 })
        .await
        .unwrap_err();
    assert_eq!(
        (refused.code(), refused.message()),
        (tonic::Code::NotFound, "job 999 does not exist")
    );
    // A retry gives it a fresh set of attempts.
    let retried = c.retry(&["poison"]).await;
    assert_eq!(retried.requeued, 1);
    let again = c.lease("w6").await.unwrap();
    assert_eq!((again.video_id.as_str(), again.attempt, again.epoch), ("poison", 1, 4));
    c.stop().await;
}

#[tokio::test]
async fn a_non_retryable_failure_fails_at_once() {
    let mut c = cluster().await;
    c.submit("k", &["cube"]).await;
    let a = c.lease("w1").await.unwrap();
    let r = c.fail(&a, "w1", false, "unsupported projection: cubemap 3x2").await;
    assert_eq!(r.outcome, pb::FailOutcome::Failed as i32);
    assert_eq!(
        c.db.query("SELECT state, attempts, last_error FROM videos"),
        "failed|1|unsupported projection: cubemap 3x2"
    );
    c.stop().await;
}

#[tokio::test]
async fn cancel_drops_queued_videos_and_stops_leased_ones() {
    let mut c = cluster().await;
    let job = c.submit("k", &["a", "b", "c"]).await;
    let leased = c.lease("w1").await.unwrap();
    let j = c.cancel(job.job_id).await.unwrap();
    assert_eq!(j.state, pb::JobState::Cancelled as i32);
    assert_eq!(j.videos.unwrap().cancelled, 3);
    assert!(
        c.lease("w2").await.is_none(),
        "queued videos of a cancelled job are gone"
    );
    assert_eq!(c.renew(&leased, "w1", leased.epoch).await, pb::RenewStatus::Cancelled);
    assert_eq!(
        c.complete(&leased, "w1").await.unwrap_err().code(),
        tonic::Code::FailedPrecondition
    );
    // Its epoch moved on: no commit of the cancelled lease can land.
    let epoch: i64 =
        c.db.query(&format!(
            "SELECT current_epoch FROM videos WHERE id = '{}'",
            leased.video_id
        ))
        .parse()
        .unwrap();
    assert_eq!(epoch, leased.epoch + 1);
    let e = c.cancel(999).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound);
    // A finished job has nothing to stop: it stays finished (and its dead videos retriable).
    let finished = c.submit("done", &["d"]).await;
    let a = c.lease("w3").await.unwrap();
    c.complete(&a, "w3").await.unwrap();
    let j = c.cancel(finished.job_id).await.unwrap();
    assert_eq!(j.state, pb::JobState::Finished as i32);
    assert_eq!(j.videos.unwrap().done, 1);
    // One with a video failed for good is cancelled, so that no retry takes that video up.
    let failing = c.submit("failing", &["f"]).await;
    let a = c.lease("w3").await.unwrap();
    c.fail(&a, "w3", false, "not a video").await;
    let j = c.cancel(failing.job_id).await.unwrap();
    assert_eq!(j.state, pb::JobState::Cancelled as i32);
    let retried = c.retry(&["f"]).await;
    assert_eq!(retried.requeued, 0);
    c.stop().await;
}

#[tokio::test]
async fn a_repeated_submit_with_the_same_key_creates_no_job_and_adds_only_what_it_lacks() {
    let mut c = cluster().await;
    let first = c.submit("same-key", &["a", "b"]).await;
    assert!(first.created && first.videos_added == 2);
    // The same submit again adds nothing.
    let again = c.submit("same-key", &["a", "b"]).await;
    assert_eq!(
        (again.job_id, again.created, again.videos_added, again.videos_known),
        (first.job_id, false, 0, 2)
    );
    // One with a video the job lacks (a submit cut off part-way, sent again) adds it.
    let completed = c.submit("same-key", &["a", "b", "c"]).await;
    assert_eq!(
        (
            completed.job_id,
            completed.created,
            completed.videos_added,
            completed.videos_known
        ),
        (first.job_id, false, 1, 2)
    );
    assert_eq!(c.db.query("SELECT count(*) FROM jobs"), "1");
    assert_eq!(c.db.query("SELECT video_count FROM jobs"), "3");
    // Three leases, then nothing: the repeats queued a and b no second time, and c once.
    let mut leased = Vec::new();
    for _ in 0..3 {
        leased.push(c.lease("w").await.expect("a lease").video_id);
    }
    leased.sort();
    assert_eq!(leased, ["a", "b", "c"]);
    assert!(c.lease("w").await.is_none());
    // Other settings under the same key are refused by name: they would be dropped unseen.
    let e = c
        .try_submit("same-key", &["f"], r#"{"rate_fps": 2.0}"#, 5)
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::AlreadyExists, "{}", e.message());
    assert!(
        e.message().contains(&format!("names job {}", first.job_id))
            && e.message().contains("rate_fps 1.0 in the job, 2.0 here")
            && e.message().contains("priority 0 in the job, 5 here"),
        "{}",
        e.message()
    );
    assert_eq!(c.db.query("SELECT count(*) FROM videos WHERE id = 'f'"), "0");
    // A new key with a known video: a new job, the known video left as it is. Its id is the
    // next: the repeats and the refused one drew none.
    let other = c.submit("other", &["b", "d"]).await;
    assert_eq!((other.created, other.videos_added, other.videos_known), (true, 1, 1));
    assert_eq!(other.job_id, first.job_id + 1);
    // A cancelled job's key takes nothing more.
    c.cancel(other.job_id).await.unwrap();
    let e = c
        .try_submit("other", &["e"], r#"{"rate_fps": 1.0}"#, 0)
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{}", e.message());
    assert_eq!(c.db.query("SELECT count(*) FROM videos WHERE id = 'e'"), "0");
    c.stop().await;
}

#[tokio::test]
async fn an_id_known_from_another_source_is_refused_and_nothing_is_added() {
    let mut c = cluster().await;
    let first = c.submit("first", &["a", "b"]).await;
    let spec = |id: &str, source: &str| pb::VideoSpec {
        id: id.into(),
        source_uri: source.into(),
        ..Default::default()
    };
    let e = c
        .jobs
        .submit(pb::SubmitRequest {
            idempotency_key: "second".into(),
            videos: vec![spec("c", "file:///videos/c.mp4"), spec("a", "file:///other/a.mp4")],
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::AlreadyExists, "{}", e.message());
    assert!(
        e.message().contains("file:///videos/a.mp4") && e.message().contains("file:///other/a.mp4"),
        "{}",
        e.message()
    );
    // No job, no video: the client can fix its manifest and submit again with the same key.
    assert_eq!(c.db.query("SELECT count(*) FROM jobs"), "1");
    assert_eq!(c.db.query("SELECT string_agg(id, ',' ORDER BY id) FROM videos"), "a,b");
    let e = c
        .jobs
        .append_videos(pb::AppendVideosRequest {
            job_id: first.job_id,
            videos: vec![spec("c", "file:///videos/c.mp4"), spec("b", "file:///other/b.mp4")],
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::AlreadyExists, "{}", e.message());
    assert_eq!(c.db.query("SELECT count(*) FROM videos"), "2");
    // A signed URL signed again names the video already held: known, not a conflict.
    let signed = |sig: &str| spec("s", &format!("https://bucket.example/s.mp4?X-Signature={sig}"));
    let append = |sig: &str| pb::AppendVideosRequest {
        job_id: first.job_id,
        videos: vec![signed(sig)],
    };
    let r = c.jobs.append_videos(append("1")).await.unwrap().into_inner();
    assert_eq!((r.videos_added, r.videos_known), (1, 0));
    let r = c.jobs.append_videos(append("2")).await.unwrap().into_inner();
    assert_eq!((r.videos_added, r.videos_known), (0, 1));
    // Only the three queued videos are leased: the refused calls queued nothing.
    for _ in 0..3 {
        assert!(c.lease("w").await.is_some());
    }
    assert!(c.lease("w").await.is_none());
    c.stop().await;
}

#[tokio::test]
async fn bad_requests_are_refused_with_what_is_wrong() {
    let mut c = cluster().await;
    let e = c
        .jobs
        .submit(pb::SubmitRequest {
            videos: vec![pb::VideoSpec {
                id: "x".into(),
                source_uri: "gopher://old".into(),
                ..Default::default()
            }],
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(
        e.message().contains("videos[0]") && e.message().contains("gopher://old"),
        "{}",
        e.message()
    );
    let e = c
        .jobs
        .submit(pb::SubmitRequest {
            videos: vec![pb::VideoSpec {
                id: "x".into(),
                source_uri: "youtube:x".into(),
                ..Default::default()
            }],
            priority: 1000,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert!(e.message().contains("priority 1000"), "{}", e.message());
    let e = c
        .work
        .lease(pb::LeaseRequest {
            worker_id: String::new(),
            wait_ms: 0,
        })
        .await
        .unwrap_err();
    assert!(e.message().contains("worker_id"), "{}", e.message());
    assert_eq!(c.db.query("SELECT count(*) FROM jobs"), "0", "nothing stored");
    c.stop().await;
}

#[tokio::test]
async fn priority_goes_first_then_age() {
    let mut c = cluster().await;
    c.submit("low", &["old-low"]).await;
    c.jobs
        .submit(pb::SubmitRequest {
            idempotency_key: "high".into(),
            videos: vec![pb::VideoSpec {
                id: "new-high".into(),
                source_uri: "youtube:abc".into(),
                ..Default::default()
            }],
            priority: 10,
            ..Default::default()
        })
        .await
        .unwrap();
    assert_eq!(c.lease("w").await.unwrap().video_id, "new-high");
    assert_eq!(c.lease("w").await.unwrap().video_id, "old-low");
    c.stop().await;
}

#[tokio::test]
async fn a_released_lease_is_not_counted_as_an_attempt() {
    let mut c = cluster().await;
    c.submit("k", &["v"]).await;
    let a = c.lease("w1").await.unwrap();
    c.work
        .release(pb::ReleaseRequest {
            lease: Some(lease_of(&a, "w1", a.epoch)),
        })
        .await
        .unwrap();
    let b = c.lease("w2").await.unwrap();
    assert_eq!((b.attempt, b.epoch), (1, 2));
    assert_eq!(c.db.query("SELECT attempts FROM videos"), "1");
    c.stop().await;
}

#[tokio::test]
async fn tokens_guard_each_service_separately() {
    let mut c = cluster_with(|config| {
        config.client_token = Some("client-secret-0123".into());
        config.worker_token = Some("worker-secret-0123".into());
    })
    .await;
    let e = c
        .work
        .lease(pb::LeaseRequest {
            worker_id: "w".into(),
            wait_ms: 0,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);
    let mut request = tonic::Request::new(pb::LeaseRequest {
        worker_id: "w".into(),
        wait_ms: 0,
    });
    // The client's token does not open the workers' service.
    request
        .metadata_mut()
        .insert("authorization", "Bearer client-secret-0123".parse().unwrap());
    assert_eq!(
        c.work.lease(request).await.unwrap_err().code(),
        tonic::Code::Unauthenticated
    );
    let mut request = tonic::Request::new(pb::LeaseRequest {
        worker_id: "w".into(),
        wait_ms: 0,
    });
    request
        .metadata_mut()
        .insert("authorization", "Bearer worker-secret-0123".parse().unwrap());
    assert!(c.work.lease(request).await.unwrap().into_inner().assignment.is_none());
    c.stop().await;
}

#[tokio::test]
async fn concurrent_completions_are_answered_each_by_its_own_lease() {
    // Completions that arrive together share one Redis script and one Postgres transaction;
    // each must still get its own answer: a non-holder is refused, the holders are not.
    let mut c = cluster().await;
    let ids: Vec<String> = (0..24).map(|i| format!("v{i:02}")).collect();
    let refs: Vec<&str> = ids.iter().map(String::as_str).collect();
    c.submit("k-many", &refs).await;
    let mut leased = Vec::new();
    for i in 0..ids.len() {
        leased.push(c.lease(&format!("w{i}")).await.expect("a video for each worker"));
    }
    let calls: Vec<_> = leased
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let mut work = c.work.clone();
            // Every third completion names the wrong worker.
            let worker = if i % 3 == 0 {
                "intruder".to_string()
            } else {
                format!("w{i}")
            };
            let lease = lease_of(a, &worker, a.epoch);
            tokio::spawn(async move {
                work.complete(pb::CompleteRequest {
                    lease: Some(lease),
                    next: None,
                })
                .await
                .map(drop)
            })
        })
        .collect();
    let mut answers = Vec::new();
    for call in calls {
        answers.push(call.await.unwrap());
    }
    for (i, (answer, a)) in answers.iter().zip(&leased).enumerate() {
        match answer {
            Ok(()) => assert_ne!(i % 3, 0, "{}: a non-holder completed", a.video_id),
            Err(e) => {
                assert_eq!(i % 3, 0, "{}: the holder was refused: {e}", a.video_id);
                assert_eq!(e.code(), tonic::Code::FailedPrecondition);
            }
        }
    }
    let done = c.db.query("SELECT count(*) FROM videos WHERE state = 'done'");
    let leased_still = c.db.query("SELECT count(*) FROM videos WHERE state = 'leased'");
    assert_eq!((done.as_str(), leased_still.as_str()), ("16", "8"));
    // The refused ones are still held by their real workers, who can finish them.
    for (i, a) in leased.iter().enumerate().filter(|(i, _)| i % 3 == 0) {
        c.complete(a, &format!("w{i}")).await.unwrap();
    }
    assert_eq!(c.db.query("SELECT count(*) FROM videos WHERE state = 'done'"), "24");
    c.stop().await;
}
