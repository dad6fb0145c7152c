//! The whole cluster as real processes on 127.0.0.1: a private Redis, a fresh Postgres
//! database, a coordinator and workers mining synthetic 360° videos — and what happens when
//! workers are killed, paused, or told to stop.

use huginn_tests::{PostgresDatabase, RedisServer, Running, binary, http_get, start, start_coordinator};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// Fast mining parameters: few frames, small views, no refinement or propagation.
const FAST: &str =
    "rate_fps = 2.0\nsize_px = 256\nwindow = 4\n[refine]\nenabled = false\n[propagation]\nenabled = false\n";

fn huginn(args: &[&str]) -> String {
    let out = Command::new(binary("huginn")).args(args).output().expect("run huginn");
    assert!(
        out.status.success(),
        "huginn {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `n` synthetic street videos of `seconds` each, named v00.mp4, v01.mp4, …
fn synth_videos(dir: &Path, n: usize, seconds: f64) -> Vec<PathBuf> {
    (0..n)
        .map(|i| {
            let out = dir.join(format!("synth{i}"));
            huginn(&[
                "synth",
                "--out",
                out.to_str().unwrap(),
                "--seconds",
                &seconds.to_string(),
                "--fps",
                "10",
                "--width",
                "512",
                "--seed",
                &(i as u64 + 3).to_string(),
                "--scene",
                "street",
            ]);
            let path = dir.join(format!("v{i:02}.mp4"));
            std::fs::rename(out.join("video.mp4"), &path).unwrap();
            path
        })
        .collect()
}

/// The database a cluster test uses: a fresh database on the shared server, or a private
/// server that the test may restart.
enum Db {
    Shared(PostgresDatabase),
    Private(huginn_tests::PrivatePostgres),
}

impl Db {
    fn url(&self) -> String {
        match self {
            Db::Shared(d) => d.url(),
            Db::Private(p) => p.url(),
        }
    }

    fn query(&self, sql: &str) -> String {
        match self {
            Db::Shared(d) => d.query(sql),
            Db::Private(p) => p.query(sql),
        }
    }
}

struct Cluster {
    redis: RedisServer,
    db: Db,
    coordinator: Running,
    url: String,
    dir: tempfile::TempDir,
    workers: Vec<(String, Running)>,
}

impl Cluster {
    fn start(coordinator_flags: &[&str]) -> Self {
        Self::start_on(Db::Shared(PostgresDatabase::create("cluster")), coordinator_flags)
    }

    fn start_on(db: Db, coordinator_flags: &[&str]) -> Self {
        let redis = RedisServer::start();
        let (coordinator, url) = start_coordinator(&db.url(), &redis.url(), coordinator_flags);
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("fast.toml"), FAST).unwrap();
        Cluster {
            redis,
            db,
            coordinator,
            url,
            dir,
            workers: Vec::new(),
        }
    }

    fn add_worker(&mut self, name: &str, extra: &[&str]) {
        let mut cmd = Command::new(binary("huginn-worker"));
        cmd.args([
            "--coordinator",
            &self.url,
            "--database-url",
            &self.db.url(),
            "--worker-id",
            name,
        ])
        .arg("--allow-roots")
        .arg(self.dir.path())
        .args(extra)
        .env(
            "HUGINN_LOG",
            std::env::var("HUGINN_TEST_LOG").unwrap_or_else(|_| "warn".into()),
        );
        let running = start(cmd);
        assert!(running.first_line.contains("is serving"), "{:?}", running.first_line);
        self.workers.push((name.to_owned(), running));
    }

    fn worker(&mut self, name: &str) -> &mut Running {
        &mut self
            .workers
            .iter_mut()
            .find(|(n, _)| n == name)
            .expect("a worker of that name")
            .1
    }

    fn submit(&self, videos: &[PathBuf]) {
        let mut args = vec!["submit".to_owned()];
        args.extend(videos.iter().map(|v| v.display().to_string()));
        args.extend([
            "--config".into(),
            self.dir.path().join("fast.toml").display().to_string(),
        ]);
        args.extend([
            "--coordinator".into(),
            self.url.clone(),
            "--key".into(),
            "cluster-test".into(),
        ]);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        huginn(&refs);
    }

    /// Waits until `sql` answers `expected`.
    fn wait_for(&self, sql: &str, expected: &str, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        loop {
            let got = self.db.query(sql);
            if got == expected {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "after {timeout:?}, {sql:?} gives {got:?}, not {expected:?}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// The worker holding a running attempt, once there is one.
    fn wait_for_running_attempt(&self) -> (String, String) {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let got = self.db.query(
                "SELECT video_id || ' ' || worker FROM attempts WHERE outcome = 'running' ORDER BY started_at LIMIT 1",
            );
            if let Some((v, w)) = got.split_once(' ') {
                return (v.to_owned(), w.to_owned());
            }
            assert!(Instant::now() < deadline, "no video was leased within 60 s");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Runs `submit` and waits for the first lease.
    fn wait_for_running_attempt_after(&self, submit: impl FnOnce()) -> (String, String) {
        submit();
        self.wait_for_running_attempt()
    }

    /// Checks the tables after every video is done: once each, pairs present, no duplicates.
    fn assert_done_once_with_pairs(&self, n: usize) {
        assert_eq!(
            self.db.query("SELECT count(*) FROM videos WHERE state = 'done'"),
            n.to_string()
        );
        assert_eq!(
            self.db.query(
                "SELECT count(*) FROM videos WHERE committed_epoch IS NOT NULL AND committed_epoch = current_epoch"
            ),
            n.to_string(),
            "every video's stored results are its latest lease's"
        );
        assert_eq!(
            self.db.query("SELECT count(*) FROM (SELECT video_id FROM attempts WHERE outcome = 'completed' GROUP BY video_id HAVING count(*) > 1) d"),
            "0",
            "no video completed twice"
        );
        assert_eq!(
            self.db.query(
                "SELECT count(*) FROM videos v WHERE NOT EXISTS (SELECT 1 FROM pairs p WHERE p.video_id = v.id)"
            ),
            "0",
            "every video has pairs"
        );
        assert_eq!(
            self.db
                .query("SELECT count(*) - count(DISTINCT (video_id, frame_a, frame_b, view_a, view_b)) FROM pairs"),
            "0"
        );
        assert_eq!(
            self.db.query("SELECT count(*) FROM videos WHERE pair_count <> (SELECT count(*) FROM pairs p WHERE p.video_id = videos.id)"),
            "0",
            "pair counts agree with the rows"
        );
    }
}

fn signal(running: &Running, sig: &str) {
    let status = Command::new("kill")
        .args([sig, &running.child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

#[test]
fn twelve_videos_over_three_workers_are_each_done_exactly_once() {
    let mut c = Cluster::start(&[]);
    let videos = synth_videos(c.dir.path(), 12, 3.0);
    for name in ["w1", "w2", "w3"] {
        c.add_worker(name, &[]);
    }
    c.submit(&videos);
    c.wait_for(
        "SELECT count(*) FROM videos WHERE state = 'done'",
        "12",
        Duration::from_secs(240),
    );
    c.assert_done_once_with_pairs(12);
    let workers = c.db.query("SELECT count(DISTINCT worker) FROM attempts");
    let pairs = c.db.query("SELECT count(*) FROM pairs");
    println!("12 videos, 3 workers: all done once, {pairs} pairs, {workers} workers took part");
    // The job is finished as clients see it.
    let status = huginn(&["status", "1", "--coordinator", &c.url, "--json"]);
    assert!(status.contains("\"state\":\"finished\""), "{status}");
}

#[test]
fn a_worker_killed_mid_video_loses_nothing() {
    let mut c = Cluster::start(&["--lease-seconds", "2", "--backoff-base-seconds", "0.2"]);
    let videos = synth_videos(c.dir.path(), 2, 16.0);
    c.add_worker("w1", &[]);
    c.add_worker("w2", &[]);
    c.submit(&videos);
    let (video, worker) = c.wait_for_running_attempt();
    std::thread::sleep(Duration::from_millis(300));
    let victim = c.worker(&worker);
    victim.child.kill().unwrap();
    victim.child.wait().unwrap();
    c.wait_for(
        "SELECT count(*) FROM videos WHERE state = 'done'",
        "2",
        Duration::from_secs(240),
    );
    c.assert_done_once_with_pairs(2);
    let history = c.db.query(&format!(
        "SELECT string_agg(outcome, ',' ORDER BY epoch) FROM attempts WHERE video_id = '{video}'"
    ));
    let lost = c.db.query("SELECT count(*) FROM attempts WHERE outcome = 'lost'");
    println!(
        "kill -9 of {worker} on {video}: attempts {history}; 0 videos lost, 0 duplicated, {lost} leases reclaimed"
    );
    assert!(
        history.starts_with("lost") && history.ends_with("completed"),
        "{history}"
    );
}

#[test]
fn a_paused_worker_is_fenced_out_and_the_newer_result_stands() {
    let mut c = Cluster::start(&["--lease-seconds", "2", "--backoff-base-seconds", "0.2"]);
    let videos = synth_videos(c.dir.path(), 1, 16.0);
    c.add_worker("w1", &[]);
    c.add_worker("w2", &[]);
    c.submit(&videos);
    let (video, worker) = c.wait_for_running_attempt();
    signal(c.worker(&worker), "-STOP");
    c.wait_for(
        "SELECT count(*) FROM videos WHERE state = 'done'",
        "1",
        Duration::from_secs(240),
    );
    let winner = c.db.query(&format!(
        "SELECT worker FROM attempts WHERE video_id = '{video}' AND outcome = 'completed'"
    ));
    assert_ne!(winner, worker);
    signal(c.worker(&worker), "-CONT");
    // Give the paused worker time to wake, hear LOST or try its commit.
    std::thread::sleep(Duration::from_secs(4));
    c.assert_done_once_with_pairs(1);
    let stale = c.db.query("SELECT stale_commits FROM videos");
    println!(
        "SIGSTOP of {worker} past its lease: {winner} finished; stale commits rejected: {stale}; stored results are the newer lease's"
    );
    assert_eq!(
        c.db.query(&format!(
            "SELECT outcome FROM attempts WHERE video_id = '{video}' AND worker = '{worker}'"
        )),
        "lost"
    );
    assert!(
        c.worker(&worker).child.try_wait().unwrap().is_none(),
        "the paused worker carries on"
    );
}

#[test]
fn a_corrupt_video_dead_letters_after_its_attempts_while_the_others_finish() {
    let mut c = Cluster::start(&["--max-attempts", "2", "--backoff-base-seconds", "0.2"]);
    let mut videos = synth_videos(c.dir.path(), 3, 3.0);
    // Cut short in transfer: may come right on another try, so it is retried until the
    // attempts run out, then dead-lettered with its error.
    let truncated = c.dir.path().join("truncated.webm");
    let whole = std::fs::read(huginn_tests::shared_media("lhc_tunnel_pano.webm")).unwrap();
    std::fs::write(&truncated, &whole[..whole.len() / 2]).unwrap();
    // Not a video at all: no retry can help, so it fails at once.
    let garbage = c.dir.path().join("garbage.mp4");
    std::fs::write(&garbage, b"\x00\x00\x00\x18ftypmp42 this is not a video at all").unwrap();
    videos.extend([truncated, garbage]);
    c.add_worker("w1", &[]);
    c.add_worker("w2", &[]);
    c.submit(&videos);
    c.wait_for(
        "SELECT count(*) FROM videos WHERE state IN ('done', 'dead', 'failed')",
        "5",
        Duration::from_secs(240),
    );
    assert_eq!(c.db.query("SELECT count(*) FROM videos WHERE state = 'done'"), "3");
    assert_eq!(
        c.db.query("SELECT state, attempts FROM videos WHERE id = 'truncated.webm'"),
        "dead|2"
    );
    assert_eq!(
        c.db.query("SELECT state, attempts FROM videos WHERE id = 'garbage.mp4'"),
        "failed|1"
    );
    let dead = huginn(&["dead", "--coordinator", &c.url]);
    println!("bad videos, 3 good ones done:\n{}", dead.trim());
    assert!(dead.contains("truncated.webm") && dead.contains("truncated"), "{dead}");
    assert!(dead.contains("garbage.mp4") && dead.contains("damaged"), "{dead}");
}

fn worker_health(port: u16) -> Option<i32> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let channel = tonic::transport::Channel::from_shared(format!("http://127.0.0.1:{port}"))
            .ok()?
            .connect()
            .await
            .ok()?;
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
        let r = health
            .check(tonic_health::pb::HealthCheckRequest { service: String::new() })
            .await
            .ok()?;
        Some(r.into_inner().status)
    })
}

#[test]
fn sigterm_drains_in_flight_work() {
    use tonic_health::pb::health_check_response::ServingStatus;
    let mut c = Cluster::start(&[]);
    let videos = synth_videos(c.dir.path(), 1, 8.0);
    let health = huginn_tests::free_port();
    c.add_worker(
        "w1",
        &[
            "--drain-seconds",
            "120",
            "--health-listen",
            &format!("127.0.0.1:{health}"),
        ],
    );
    // The health listener comes up right after the worker finds its coordinator.
    let deadline = Instant::now() + Duration::from_secs(20);
    while worker_health(health).is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(worker_health(health), Some(ServingStatus::Serving as i32));
    c.submit(&videos);
    c.wait_for_running_attempt();
    signal(c.worker("w1"), "-TERM");
    // While it drains, its health says so.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut draining_seen = false;
    while Instant::now() < deadline && c.worker("w1").child.try_wait().unwrap().is_none() {
        if worker_health(health) == Some(ServingStatus::NotServing as i32) {
            draining_seen = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let status = c
        .worker("w1")
        .terminate(Duration::from_secs(150))
        .expect("the worker exits after draining");
    assert!(status.success(), "{status:?}");
    assert!(draining_seen, "health never said NOT_SERVING while draining");
    // It finished the video before exiting.
    assert_eq!(c.db.query("SELECT state FROM videos"), "done");
    c.assert_done_once_with_pairs(1);
    println!("SIGTERM during a video: NOT_SERVING, finished it, then exited");
}

/// Serves one file over HTTP/1.0 from a thread, for as many requests as come.
fn serve_file(path: PathBuf) -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        use std::io::{Read, Write};
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let mut request = [0u8; 2048];
            let n = stream.read(&mut request).unwrap_or(0);
            let line = String::from_utf8_lossy(&request[..n])
                .lines()
                .next()
                .unwrap_or_default()
                .to_owned();
            let body = std::fs::read(&path).unwrap();
            let reply = if line.contains("/missing") {
                b"HTTP/1.0 404 Not Found\r\nContent-Length: 0\r\n\r\n".to_vec()
            } else {
                let mut r = format!("HTTP/1.0 200 OK\r\nContent-Length: {}\r\n\r\n", body.len()).into_bytes();
                r.extend(body);
                r
            };
            let _ = stream.write_all(&reply);
        }
    });
    port
}

#[test]
fn http_sources_are_downloaded_and_a_missing_one_fails_for_good() {
    let mut c = Cluster::start(&[]);
    let video = synth_videos(c.dir.path(), 1, 3.0).remove(0);
    let port = serve_file(video);
    let scratch = c.dir.path().join("scratch");
    std::fs::create_dir_all(&scratch).unwrap();
    c.add_worker("w1", &["--scratch", scratch.to_str().unwrap()]);
    huginn(&[
        "submit",
        &format!("http://127.0.0.1:{port}/videos/remote.mp4"),
        // Signed, as a bucket's URLs are: the signature must not reach the stored error.
        &format!("http://127.0.0.1:{port}/missing/gone.mp4?X-Amz-Signature=s3cr3t"),
        "--config",
        c.dir.path().join("fast.toml").to_str().unwrap(),
        "--coordinator",
        &c.url,
    ]);
    c.wait_for(
        "SELECT string_agg(id || '=' || state, ' ' ORDER BY id) FROM videos",
        "gone.mp4=failed remote.mp4=done",
        Duration::from_secs(120),
    );
    let error = c.db.query("SELECT last_error FROM videos WHERE id = 'gone.mp4'");
    assert!(
        error.contains("/missing/gone.mp4?…: HTTP 404") && !error.contains("s3cr3t"),
        "{error}"
    );
    assert!(
        c.db.query("SELECT pair_count FROM videos WHERE id = 'remote.mp4'")
            .parse::<u32>()
            .unwrap()
            > 0
    );
    // Nothing of either attempt is left in the scratch space.
    let leftovers = std::fs::read_dir(&scratch).unwrap().count();
    println!("http source downloaded and mined; 404 failed at once; {leftovers} entries left in scratch");
    assert_eq!(leftovers, 0);
}

#[test]
fn a_drain_past_its_grace_hands_the_lease_back_uncounted() {
    let mut c = Cluster::start(&[]);
    let videos = synth_videos(c.dir.path(), 1, 30.0);
    c.add_worker("w1", &["--drain-seconds", "0.5"]);
    c.submit(&videos);
    c.wait_for_running_attempt();
    std::thread::sleep(Duration::from_millis(500));
    let status = c.worker("w1").terminate(Duration::from_secs(60)).expect("exits");
    assert!(status.success(), "{status:?}");
    assert_eq!(c.db.query("SELECT state, attempts FROM videos"), "queued|0");
    assert_eq!(c.db.query("SELECT outcome FROM attempts"), "released");
    // Another worker takes it up from the queue.
    c.add_worker("w2", &[]);
    c.wait_for("SELECT state FROM videos", "done", Duration::from_secs(240));
    c.assert_done_once_with_pairs(1);
    let _ = (&c.redis, &c.coordinator);
}

#[test]
fn the_tunnel_video_mined_through_the_cluster_gives_the_pairs_of_huginn_mine() {
    let mut c = Cluster::start(&[]);
    let tunnel = c.dir.path().join("lhc_tunnel_pano.webm");
    std::fs::copy(huginn_tests::shared_media("lhc_tunnel_pano.webm"), &tunnel).unwrap();
    let metrics_port = huginn_tests::free_port();
    c.add_worker("w1", &["--metrics-listen", &format!("127.0.0.1:{metrics_port}")]);
    c.submit(std::slice::from_ref(&tunnel));
    c.wait_for("SELECT state FROM videos", "done", Duration::from_secs(240));
    // The worker's metrics count what it did.
    let metrics = http_get(metrics_port, "/metrics");
    let frames = c.db.query("SELECT frame_count FROM videos");
    let calls = c.db.query("SELECT summary->>'model_calls' FROM videos");
    for expected in [
        "huginn_worker_videos_done_total 1".to_string(),
        format!("huginn_worker_frames_decoded_total {frames}"),
        format!("huginn_worker_model_calls_total {calls}"),
        "huginn_worker_video_seconds".to_string(),
    ] {
        assert!(metrics.contains(&expected), "{expected} missing from:\n{metrics}");
    }
    // The same parameters in one process, into a second database.
    let local = PostgresDatabase::create("local");
    huginn(&[
        "mine",
        tunnel.to_str().unwrap(),
        "--db",
        &local.url(),
        "--config",
        c.dir.path().join("fast.toml").to_str().unwrap(),
    ]);
    let pairs = "SELECT frame_a, frame_b, view_a, view_b, round(rotation_deg::numeric, 2), found_by FROM pairs ORDER BY 1, 2, 3, 4";
    let (cluster, alone) = (c.db.query(pairs), local.query(pairs));
    println!(
        "lhc tunnel: {} pairs through the cluster, {} with huginn mine",
        cluster.lines().count(),
        alone.lines().count()
    );
    assert!(cluster.lines().count() > 20);
    assert_eq!(cluster, alone, "the same pairs with the same rotations");
}

#[test]
fn a_redis_restart_mid_run_loses_nothing() {
    let mut c = Cluster::start(&["--reconcile-interval-s", "1", "--lease-seconds", "3"]);
    let videos = synth_videos(c.dir.path(), 6, 6.0);
    c.add_worker("w1", &[]);
    c.add_worker("w2", &[]);
    c.submit(&videos);
    c.wait_for_running_attempt();
    // Everything Redis held is gone: queue, leases, scripts.
    c.redis.restart();
    c.wait_for(
        "SELECT count(*) FROM videos WHERE state = 'done'",
        "6",
        Duration::from_secs(240),
    );
    c.assert_done_once_with_pairs(6);
    let lost = c.db.query("SELECT count(*) FROM attempts WHERE outcome = 'lost'");
    println!("Redis restarted mid-run: 6 of 6 videos done, 0 lost, {lost} leases re-made after the restart");
}

#[test]
fn a_postgres_restart_mid_run_makes_workers_back_off_and_finish() {
    let pg = huginn_tests::PrivatePostgres::start();
    let mut c = Cluster::start_on(Db::Private(pg), &["--lease-seconds", "20"]);
    let videos = synth_videos(c.dir.path(), 4, 6.0);
    c.add_worker("w1", &[]);
    c.add_worker("w2", &[]);
    c.submit(&videos);
    c.wait_for_running_attempt();
    let Db::Private(pg) = &c.db else { unreachable!() };
    pg.restart(Duration::from_secs(2));
    c.wait_for(
        "SELECT count(*) FROM videos WHERE state = 'done'",
        "4",
        Duration::from_secs(240),
    );
    c.assert_done_once_with_pairs(4);
    let attempts = c.db.query("SELECT count(*) FROM attempts");
    println!("Postgres restarted mid-run: 4 of 4 videos done once, {attempts} attempts in all");
}

#[test]
fn a_worker_stalled_at_its_commit_is_refused_and_counted() {
    let mut c = Cluster::start(&["--lease-seconds", "2", "--backoff-base-seconds", "0.2"]);
    let videos = synth_videos(c.dir.path(), 1, 3.0);
    // w1 mines the video, then stalls before committing (no renewals) past its lease.
    c.add_worker("w1", &["--fault-stall-before-commit-s", "8"]);
    c.wait_for_running_attempt_after(|| c.submit(&videos));
    c.add_worker("w2", &[]);
    c.wait_for(
        "SELECT count(*) FROM videos WHERE state = 'done'",
        "1",
        Duration::from_secs(120),
    );
    // w1 wakes and commits with its old epoch: refused and counted.
    c.wait_for("SELECT stale_commits FROM videos", "1", Duration::from_secs(30));
    c.assert_done_once_with_pairs(1);
    assert_eq!(
        c.db.query("SELECT string_agg(worker || ':' || outcome, ',' ORDER BY epoch) FROM attempts"),
        "w1:lost,w2:completed"
    );
    println!(
        "a worker stalled at its commit past its lease: its commit was rejected and counted (stale_commits = 1); w2's result stands"
    );
}
