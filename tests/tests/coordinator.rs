//! Coordinators as real processes on 127.0.0.1, against a private Redis and a fresh
//! Postgres database: racing coordinators, Redis losing everything, reflection, health,
//! metrics and TLS.

use huginn_proto::v1 as pb;
use huginn_tests::{PostgresDatabase, RedisServer, free_port, http_get, start_coordinator};
use pb::jobs_client::JobsClient;
use pb::work_client::WorkClient;
use std::collections::HashMap;
use std::time::{Duration, Instant};
use tonic::transport::Channel;

async fn channel(url: &str) -> Channel {
    Channel::from_shared(url.to_owned()).unwrap().connect().await.unwrap()
}

fn videos(n: usize, prefix: &str) -> Vec<pb::VideoSpec> {
    (0..n)
        .map(|i| pb::VideoSpec {
            id: format!("{prefix}{i:04}"),
            source_uri: format!("youtube:{prefix}{i:04}"),
            ..Default::default()
        })
        .collect()
}

async fn submit(url: &str, key: &str, videos: Vec<pb::VideoSpec>) -> i64 {
    JobsClient::new(channel(url).await)
        .submit(pb::SubmitRequest {
            idempotency_key: key.into(),
            videos,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .job_id
}

async fn lease(work: &mut WorkClient<Channel>, worker: &str) -> Option<pb::Assignment> {
    work.lease(pb::LeaseRequest {
        worker_id: worker.into(),
        wait_ms: 0,
    })
    .await
    .unwrap()
    .into_inner()
    .assignment
}

fn lease_ref(a: &pb::Assignment, worker: &str) -> Option<pb::LeaseRef> {
    Some(pb::LeaseRef {
        video_id: a.video_id.clone(),
        epoch: a.epoch,
        worker_id: worker.into(),
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_coordinators_racing_lease_every_video_once() {
    let (redis, db) = (RedisServer::start(), PostgresDatabase::create("race"));
    let (_a, url_a) = start_coordinator(&db.url(), &redis.url(), &[]);
    let (_b, url_b) = start_coordinator(&db.url(), &redis.url(), &[]);
    const N: usize = 400;
    submit(&url_a, "race", videos(N, "v")).await;
    let (ch_a, ch_b) = (channel(&url_a).await, channel(&url_b).await);
    let mut tasks = Vec::new();
    for w in 0..16 {
        // Each worker alternates between the two coordinators.
        let channels = [ch_a.clone(), ch_b.clone()];
        tasks.push(tokio::spawn(async move {
            let worker = format!("w{w}");
            let mut leased = Vec::new();
            for turn in 0.. {
                let mut work = WorkClient::new(channels[(turn + w) % 2].clone());
                let Some(a) = lease(&mut work, &worker).await else {
                    break;
                };
                work.complete(pb::CompleteRequest {
                    lease: lease_ref(&a, &worker),
                    next: None,
                })
                .await
                .unwrap();
                leased.push(a.video_id);
            }
            leased
        }));
    }
    let mut times: HashMap<String, usize> = HashMap::new();
    for t in tasks {
        for id in t.await.unwrap() {
            *times.entry(id).or_default() += 1;
        }
    }
    let twice = times.values().filter(|&&n| n > 1).count();
    println!(
        "two coordinators, 16 workers: {} videos leased, {twice} more than once",
        times.len()
    );
    assert_eq!(times.len(), N);
    assert_eq!(twice, 0);
    assert_eq!(
        db.query("SELECT count(*), max(epoch) FROM attempts WHERE outcome = 'completed'"),
        format!("{N}|1")
    );
    assert_eq!(
        db.query("SELECT count(*) FROM videos WHERE state = 'done'"),
        N.to_string()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_flushall_reconcile_restores_every_unfinished_video() {
    let (redis, db) = (RedisServer::start(), PostgresDatabase::create("flush"));
    let (_c, url) = start_coordinator(&db.url(), &redis.url(), &["--reconcile-interval-s", "1"]);
    submit(&url, "flush", videos(30, "f")).await;
    let mut work = WorkClient::new(channel(&url).await);
    // 5 done, 5 leased (their holders still working), 20 queued.
    for _ in 0..5 {
        let a = lease(&mut work, "done-er").await.unwrap();
        work.complete(pb::CompleteRequest {
            lease: lease_ref(&a, "done-er"),
            next: None,
        })
        .await
        .unwrap();
    }
    let mut held = Vec::new();
    for _ in 0..5 {
        held.push(lease(&mut work, "holder").await.unwrap());
    }
    assert_eq!(redis.cli(&["FLUSHALL"]), "OK");
    assert!(lease(&mut work, "after").await.is_none(), "Redis is empty");
    // Reconcile runs every second: wait for it.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut leased = Vec::new();
    while leased.len() < 25 && Instant::now() < deadline {
        match lease(&mut work, "after").await {
            Some(a) => leased.push(a),
            None => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
    let ids: std::collections::BTreeSet<_> = leased.iter().map(|a| a.video_id.clone()).collect();
    println!("after FLUSHALL: {} of 25 unfinished videos restored", ids.len());
    assert_eq!(ids.len(), 25, "every queued and leased video is back, none twice");
    for h in &held {
        assert!(ids.contains(&h.video_id));
        let renewed = work
            .renew(pb::RenewRequest {
                lease: lease_ref(h, "holder"),
                progress: None,
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            renewed.status,
            pb::RenewStatus::Lost as i32,
            "the old holders are fenced out"
        );
    }
    assert!(lease(&mut work, "after").await.is_none(), "done videos stay done");
    assert_eq!(db.query("SELECT count(*) FROM videos WHERE state = 'done'"), "5");
}

#[tokio::test]
async fn reflection_lists_the_services_and_health_says_serving() {
    use tokio_stream::StreamExt;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    let (redis, db) = (RedisServer::start(), PostgresDatabase::create("reflect"));
    let (_c, url) = start_coordinator(&db.url(), &redis.url(), &[]);
    let mut reflection = ServerReflectionClient::new(channel(&url).await);
    let request = tonic_reflection::pb::v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut responses = reflection
        .server_reflection_info(tokio_stream::iter([request]))
        .await
        .unwrap()
        .into_inner();
    let response = responses.next().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = response.message_response else {
        panic!("not a service list: {response:?}")
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    for expected in ["huginn.v1.Jobs", "huginn.v1.Work", "grpc.health.v1.Health"] {
        assert!(names.iter().any(|n| n == expected), "{expected} missing from {names:?}");
    }
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel(&url).await);
    for service in ["", "huginn.v1.Jobs", "huginn.v1.Work"] {
        let status = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner()
            .status;
        assert_eq!(
            status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_count_leases_and_show_the_queue() {
    let (redis, db) = (RedisServer::start(), PostgresDatabase::create("metrics"));
    let port = free_port();
    let listen = format!("127.0.0.1:{port}");
    let (_c, url) = start_coordinator(&db.url(), &redis.url(), &["--metrics-listen", &listen]);
    submit(&url, "m", videos(3, "m")).await;
    let mut work = WorkClient::new(channel(&url).await);
    let a = lease(&mut work, "w").await.unwrap();
    work.renew(pb::RenewRequest {
        lease: lease_ref(&a, "w"),
        progress: None,
    })
    .await
    .unwrap();
    // Gauges refresh every 2 s.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut text = String::new();
    while Instant::now() < deadline {
        text = tokio::task::spawn_blocking(move || http_get(port, "/metrics"))
            .await
            .unwrap();
        if text.contains("huginn_queue_videos{state=\"ready\"} 2") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    for expected in [
        "huginn_queue_videos{state=\"ready\"} 2",
        "huginn_queue_videos{state=\"leased\"} 1",
        "huginn_leases_granted_total 1",
        "huginn_leases_renewed_total 1",
        "huginn_queue_oldest_ready_age_seconds",
        "huginn_stale_commits_rejected_total 0",
        "huginn_rpc_duration_seconds_bucket{method=\"Lease\",code=\"ok\"",
    ] {
        assert!(text.contains(expected), "{expected} missing from:\n{text}");
    }
}

#[tokio::test]
async fn tls_serves_only_tls_clients() {
    let dir = tempfile_dir();
    let (ca, cert, key) = (dir.join("ca.pem"), dir.join("cert.pem"), dir.join("key.pem"));
    let openssl = |args: &[&str]| {
        let status = std::process::Command::new("openssl")
            .current_dir(&dir)
            .args(args)
            .stderr(std::process::Stdio::null())
            .status()
            .expect("openssl");
        assert!(status.success(), "openssl {args:?}");
    };
    // A CA, and a server certificate for localhost signed by it.
    openssl(&[
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-days",
        "1",
        "-subj",
        "/CN=Huginn test CA",
        "-keyout",
        "ca-key.pem",
        "-out",
        "ca.pem",
    ]);
    openssl(&[
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-subj",
        "/CN=localhost",
        "-keyout",
        "key.pem",
        "-out",
        "cert.csr",
    ]);
    std::fs::write(
        dir.join("ext.cnf"),
        "subjectAltName=DNS:localhost\nbasicConstraints=CA:FALSE\n",
    )
    .unwrap();
    openssl(&[
        "x509",
        "-req",
        "-in",
        "cert.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca-key.pem",
        "-CAcreateserial",
        "-days",
        "1",
        "-extfile",
        "ext.cnf",
        "-out",
        "cert.pem",
    ]);
    let (redis, db) = (RedisServer::start(), PostgresDatabase::create("tls"));
    let (_c, url) = start_coordinator(
        &db.url(),
        &redis.url(),
        &["--tls-cert", cert.to_str().unwrap(), "--tls-key", key.to_str().unwrap()],
    );
    let port = url.rsplit(':').next().unwrap();
    let tls = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(std::fs::read(&ca).unwrap()))
        .domain_name("localhost");
    let secure = Channel::from_shared(format!("https://localhost:{port}"))
        .unwrap()
        .tls_config(tls)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(secure);
    let status = health
        .check(tonic_health::pb::HealthCheckRequest { service: String::new() })
        .await
        .unwrap()
        .into_inner()
        .status;
    assert_eq!(
        status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    // A plain-text client gets nowhere.
    let plain = Channel::from_shared(url.clone()).unwrap().connect().await;
    if let Ok(plain) = plain {
        let mut health = tonic_health::pb::health_client::HealthClient::new(plain);
        assert!(
            health
                .check(tonic_health::pb::HealthCheckRequest { service: String::new() })
                .await
                .is_err()
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

fn tempfile_dir() -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("huginn-tls-{}-{}", std::process::id(), free_port()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
