//! Load benchmark (not a test): 10,000 videos leased and completed over gRPC by simulated
//! workers against a coordinator process, a private redis-server and a fresh Postgres
//! database, all on this machine. Prints lease-and-complete cycles per second, the same
//! number of claim-script EVALSHA calls by `redis-benchmark` in the same run (each leasing
//! a video from a ready queue in Redis alone, and again on an empty queue), the ratios,
//! Postgres transactions per cycle and the coordinator's peak memory. It runs `--rounds`
//! (default 3) rounds of huginn and then the peers, each round on a job of its own, and
//! reports their medians.
//!
//! `cargo bench -p huginn-coordinator --bench lease [-- VIDEOS WORKERS] [--rounds N] [--two-calls] [--postgres-rtt-ms R] [--redis-rtt-ms R]`
//!
//! VIDEOS and WORKERS default to 10000 and 256.
//!
//! Each simulated worker completes a video and leases its next in one call
//! (`CompleteRequest.next`), as the worker does; `--two-calls` makes them separate calls.

use huginn_proto::v1 as pb;
use huginn_tests::{
    DelayProxy, PostgresDatabase, RedisServer, cpu_seconds, cpu_seconds_of, machine_cpu_seconds, start,
};
use pb::jobs_client::JobsClient;
use pb::work_client::WorkClient;
use std::process::Command;
use std::time::{Duration, Instant};
use tonic::transport::Channel;

fn main() -> anyhow::Result<()> {
    let mut positional = Vec::new();
    // `--two-calls`: Lease and Complete as separate calls, as before Complete could lease the next.
    let mut two_calls = false;
    // `--postgres-rtt-ms R`: the coordinator reaches Postgres through a relay that adds R ms
    // to every round trip, as a Postgres on another machine would.
    let mut postgres_rtt_ms = 0.0f64;
    // `--redis-rtt-ms R`: the same for the coordinator's Redis (redis-benchmark stays direct).
    let mut redis_rtt_ms = 0.0f64;
    // `--rounds N`: how many (huginn, redis-benchmark) pairs to run; the ratio is their median.
    let mut rounds_wanted = 3usize;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut milliseconds = || {
            let value = args.next().unwrap_or_default();
            value
                .parse()
                .ok()
                .filter(|r: &f64| r.is_finite() && *r >= 0.0)
                .ok_or_else(|| anyhow::anyhow!("{arg} {value:?}: expected milliseconds, 0 or more"))
        };
        match arg.as_str() {
            "--two-calls" => two_calls = true,
            "--postgres-rtt-ms" => postgres_rtt_ms = milliseconds()?,
            "--redis-rtt-ms" => redis_rtt_ms = milliseconds()?,
            "--rounds" => {
                let value = args.next().unwrap_or_default();
                rounds_wanted = value
                    .parse()
                    .ok()
                    .filter(|n: &usize| *n >= 1)
                    .ok_or_else(|| anyhow::anyhow!("--rounds {value:?}: expected a whole number, 1 or more"))?;
            }
            "--bench" => {}
            other if other.starts_with('-') => anyhow::bail!("{other}: unknown flag"),
            other => positional.push(other.parse::<usize>().map_err(|e| anyhow::anyhow!("{other}: {e}"))?),
        }
    }
    let videos = positional.first().copied().unwrap_or(10_000);
    // 256 by default: operators run hundreds of workers against one coordinator, and
    // the batches (one Redis script and one Postgres statement for the requests that waited
    // together) grow with them. Pass 64 or 1024 to see either side: at 64 the batches hold
    // about 17 videos and each pays the statement's and the commit's fixed cost.
    let workers = positional.get(1).copied().unwrap_or(256);
    let redis = RedisServer::start();
    let db = PostgresDatabase::create("bench");
    let mut database_url = db.url();
    if postgres_rtt_ms > 0.0 {
        let server = huginn_tests::postgres_server();
        let host_port = server.rsplit('@').next().unwrap_or("127.0.0.1:5432").to_owned();
        let proxy = DelayProxy::start(&host_port, Duration::from_secs_f64(postgres_rtt_ms / 2000.0));
        database_url = database_url.replacen(&host_port, &format!("127.0.0.1:{}", proxy.port), 1);
    }
    let mut redis_url = redis.url();
    if redis_rtt_ms > 0.0 {
        let proxy = DelayProxy::start(
            &format!("127.0.0.1:{}", redis.port),
            Duration::from_secs_f64(redis_rtt_ms / 2000.0),
        );
        redis_url = format!("redis://127.0.0.1:{}", proxy.port);
    }
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_huginn-coordinator"));
    cmd.args([
        "--listen",
        "127.0.0.1:0",
        "--database-url",
        &database_url,
        "--redis-url",
        &redis_url,
    ])
    .env("HUGINN_LOG", "warn");
    let coordinator = start(cmd);
    let addr = coordinator
        .first_line
        .trim()
        .strip_prefix("huginn-coordinator listening on ")
        .expect("the coordinator announces its address")
        .to_owned();
    let url = format!("http://{addr}");
    let pid = coordinator.child.id();

    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let redis_pid = redis.pid().unwrap_or(0);
    // A few connections, many streams each, as a fleet of workers would open.
    let channels = runtime.block_on(async {
        let mut channels = Vec::new();
        for _ in 0..4 {
            channels.push(Channel::from_shared(url.clone())?.connect().await?);
        }
        anyhow::Ok(channels)
    })?;
    // The peer: redis-benchmark calling the claim script as many times as a round has
    // cycles, with as many clients, in two forms. Leasing: each call leases one video of a
    // ready queue filled beforehand (the Redis half of a lease, with no Postgres and no gRPC:
    // what a queue in Redis alone does per lease); the goal's ratio is against this one.
    // Empty: the same script on an empty queue, which returns after reading the clock and
    // the retry set (about the cost of any EVALSHA round trip; the figure earlier versions
    // of this bench compared against, still printed).
    let script = concat!(include_str!("../lua/common.lua"), include_str!("../lua/claim.lua"));
    let sha = redis.cli(&["SCRIPT", "LOAD", script]);

    // Rounds of (huginn, then redis-benchmark), each on a job of its own: this machine's
    // speed swings within seconds (redis-benchmark alone ranged 27k–63k calls/s in one
    // session), and one pair of sub-second runs can land on either side of a swing.
    let mut rounds = Vec::new();
    for round in 0..rounds_wanted {
        let (elapsed, cycles, used) = runtime.block_on(cycle_round(
            &channels,
            round,
            videos,
            workers,
            two_calls,
            (pid, redis_pid),
        ))?;
        anyhow::ensure!(
            cycles == videos,
            "round {}: {cycles} cycles for {videos} videos",
            round + 1
        );
        let rb_rate = redis_benchmark(&redis, &sha, cycles, workers, Peer::Leasing)?;
        let rb_empty_rate = redis_benchmark(&redis, &sha, cycles, workers, Peer::Empty)?;
        rounds.push(Round {
            rate: cycles as f64 / elapsed.as_secs_f64(),
            rb_rate,
            rb_empty_rate,
            elapsed,
            used,
        });
    }

    // The ceiling gRPC alone sets on this machine: the same clients making as many calls
    // (one or two per cycle, and each worker's first lease) to the coordinator's health
    // check, which does no I/O at all.
    let calls = if two_calls {
        2 * videos + workers
    } else {
        videos + workers
    };
    let ceiling = runtime.block_on(async {
        let next = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let started = Instant::now();
        let mut tasks = Vec::new();
        for w in 0..workers {
            let mut health = tonic_health::pb::health_client::HealthClient::new(channels[w % channels.len()].clone());
            let next = next.clone();
            tasks.push(tokio::spawn(async move {
                while next.fetch_add(1, std::sync::atomic::Ordering::Relaxed) < calls {
                    health
                        .check(tonic_health::pb::HealthCheckRequest { service: String::new() })
                        .await?;
                }
                anyhow::Ok(())
            }));
        }
        for t in tasks {
            t.await??;
        }
        anyhow::Ok(calls as f64 / started.elapsed().as_secs_f64())
    })?;
    let peak_mib = huginn_tests::peak_rss_mib(pid);
    let done = db.query("SELECT count(*) FROM videos WHERE state = 'done'");
    // Postgres backends publish their transaction counts at most once a second, and an idle
    // one only after several: read the count once the coordinator's sessions have ended
    // (each flushes as it exits), or it misses most of a short run's transactions.
    drop(coordinator);
    let mut sessions_left = String::new();
    for _ in 0..100 {
        sessions_left = db.query(
            "SELECT count(*) FROM pg_stat_activity WHERE datname = current_database() AND pid <> pg_backend_pid()",
        );
        if sessions_left == "0" {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let commits: f64 = db
        .query("SELECT xact_commit FROM pg_stat_database WHERE datname = current_database()")
        .parse()
        .unwrap_or(0.0);
    // Row updates that Postgres made heap-only (HOT: no index touched), per table.
    let hot = db.query(
        "SELECT string_agg(format('%s %s of %s', relname, n_tup_hot_upd, n_tup_upd), ', ' ORDER BY relname)
         FROM pg_stat_user_tables WHERE relname IN ('videos', 'attempts')",
    );

    let per_cycle = if two_calls {
        "Lease, then Complete"
    } else {
        "Complete with the next lease"
    };
    println!(
        "lease-and-complete over gRPC: {videos} videos a round, {workers} simulated workers, 1 coordinator process, {per_cycle} per cycle{}",
        match (postgres_rtt_ms > 0.0, redis_rtt_ms > 0.0) {
            (false, false) => String::new(),
            _ => format!(
                ", round trips from the coordinator lengthened by {postgres_rtt_ms} ms to Postgres and {redis_rtt_ms} ms to Redis (a relay in this process)"
            ),
        }
    );
    for (k, r) in rounds.iter().enumerate() {
        println!(
            "  round {}: huginn {videos} cycles in {:.2} s = {:.0} cycles/s; redis-benchmark {videos} EVALSHA (claim script) with {workers} clients: leasing {:.0} calls/s (ratio {:.3}), empty queue {:.0} calls/s (ratio {:.3}); cores {:.0}% busy",
            k + 1,
            r.elapsed.as_secs_f64(),
            r.rate,
            r.rb_rate,
            r.rate / r.rb_rate,
            r.rb_empty_rate,
            r.rate / r.rb_empty_rate,
            100.0 * r.used[4] / (r.used[4] + r.used[5]).max(1e-9)
        );
    }
    let rates: Vec<f64> = rounds.iter().map(|r| r.rate).collect();
    let rb_rates: Vec<f64> = rounds.iter().map(|r| r.rb_rate).collect();
    let ratios: Vec<f64> = rounds.iter().map(|r| r.rate / r.rb_rate).collect();
    let rb_empty_rates: Vec<f64> = rounds.iter().map(|r| r.rb_empty_rate).collect();
    let empty_ratios: Vec<f64> = rounds.iter().map(|r| r.rate / r.rb_empty_rate).collect();
    let n = rounds.len();
    println!(
        "  huginn:          {}; {done} videos done",
        spread(&rates, 0, " cycles/s")
    );
    println!(
        "  redis-benchmark: {} leasing a video a call",
        spread(&rb_rates, 0, " calls/s")
    );
    println!(
        "  ratio:           {} (each round against its own redis-benchmark; goal ≥ 0.3; and ≥ 5000 cycles/s)",
        spread(&ratios, 3, "")
    );
    println!(
        "  redis-benchmark: {} on an empty queue (no lease; the script's round trip alone), ratio {}",
        spread(&rb_empty_rates, 0, " calls/s"),
        spread(&empty_ratios, 3, "")
    );
    let cycles_in_all = (videos * n) as f64;
    println!(
        "  postgres:        {:.3} transactions per cycle (batched lease and attempt records){}",
        commits / cycles_in_all,
        if sessions_left == "0" {
            ""
        } else {
            "; the coordinator's sessions had not all ended, so this may count too few"
        }
    );
    println!("  postgres HOT updates (heap-only, no index entries): {hot}");
    let rb_median = median(&rb_rates);
    println!(
        "  gRPC alone:      {ceiling:.0} no-op calls/s (health checks, same clients) = at most {:.0} cycles/s, {:.3} of the leasing redis-benchmark's median: the ceiling any coordinator behind {} unary RPC(s) per cycle has on this machine",
        ceiling * videos as f64 / calls as f64,
        ceiling * videos as f64 / calls as f64 / rb_median,
        if two_calls { 2 } else { 1 }
    );
    println!("  coordinator peak memory (VmHWM): {peak_mib:.1} MiB");
    let total = |k: usize| rounds.iter().map(|r| r.used[k]).sum::<f64>();
    println!(
        "  CPU per cycle, all rounds: coordinator {:.0} µs, postgres {:.0} µs, redis {:.0} µs, simulated workers {:.0} µs",
        1e6 * total(0) / cycles_in_all,
        1e6 * total(1) / cycles_in_all,
        1e6 * total(2) / cycles_in_all,
        1e6 * total(3) / cycles_in_all,
    );
    println!(
        "  the machine's cores while huginn ran: busy {:.2} s, idle {:.2} s ({:.0}% busy; busy also counts the kernel's network work)",
        total(4),
        total(5),
        100.0 * total(4) / (total(4) + total(5)).max(1e-9)
    );
    Ok(())
}

/// One round's figures.
struct Round {
    rate: f64,
    /// redis-benchmark's calls/s, leasing a video a call, and on an empty queue.
    rb_rate: f64,
    rb_empty_rate: f64,
    elapsed: Duration,
    /// CPU seconds: coordinator, Postgres, Redis, this process, then the machine's busy and
    /// idle core-seconds.
    used: Vec<f64>,
}

/// Submits a job of `videos` videos of its own and has `workers` simulated workers lease and
/// complete them all. Returns the time it took, the cycles done and the CPU it used.
async fn cycle_round(
    channels: &[Channel],
    round: usize,
    videos: usize,
    workers: usize,
    two_calls: bool,
    (pid, redis_pid): (u32, u32),
) -> anyhow::Result<(Duration, usize, Vec<f64>)> {
    let specs: Vec<pb::VideoSpec> = (0..videos)
        .map(|i| pb::VideoSpec {
            id: format!("bench-{round}-{i:06}"),
            source_uri: format!("youtube:bench-{round}-{i:06}"),
            ..Default::default()
        })
        .collect();
    JobsClient::new(channels[0].clone())
        .submit(pb::SubmitRequest {
            idempotency_key: format!("bench-{round}"),
            videos: specs,
            ..Default::default()
        })
        .await?;
    let before = cpu_split(pid, redis_pid);
    let machine_before = machine_cpu_seconds();
    let started = Instant::now();
    let mut tasks = Vec::new();
    for w in 0..workers {
        let mut work = WorkClient::new(channels[w % channels.len()].clone());
        tasks.push(tokio::spawn(async move {
            let worker = format!("sim-{w}");
            let next = pb::LeaseRequest {
                worker_id: worker.clone(),
                wait_ms: 0,
            };
            let mut done = 0usize;
            let mut assignment = work.lease(next.clone()).await?.into_inner().assignment;
            while let Some(a) = assignment {
                let lease = Some(pb::LeaseRef {
                    video_id: a.video_id,
                    epoch: a.epoch,
                    worker_id: worker.clone(),
                });
                assignment = if two_calls {
                    work.complete(pb::CompleteRequest { lease, next: None }).await?;
                    work.lease(next.clone()).await?.into_inner().assignment
                } else {
                    // The worker's own loop: complete and lease the next in one call.
                    work.complete(pb::CompleteRequest {
                        lease,
                        next: Some(next.clone()),
                    })
                    .await?
                    .into_inner()
                    .next
                };
                done += 1;
            }
            anyhow::Ok(done)
        }));
    }
    let mut cycles = 0;
    for t in tasks {
        cycles += t.await??;
    }
    let elapsed = started.elapsed();
    let after = cpu_split(pid, redis_pid);
    let machine_after = machine_cpu_seconds();
    let mut used: Vec<f64> = after.iter().zip(&before).map(|(a, b)| a - b).collect();
    used.push(machine_after.0 - machine_before.0);
    used.push(machine_after.1 - machine_before.1);
    Ok((elapsed, cycles, used))
}

/// What the peer's claim script finds.
#[derive(Clone, Copy, PartialEq)]
enum Peer {
    /// A ready queue with a video for every call: each call leases one.
    Leasing,
    /// Nothing ready: each call reads the clock and the retry set and returns.
    Empty,
}

/// The peer's own Redis database, apart from the coordinator's (database 0).
const PEER_DB: &str = "1";

/// Fills the peer's database with `videos` ready videos, as the coordinator's queue holds
/// them (a hash with job, attempts and epoch per video, scored in the ready set), under
/// the key names the peer's EVALSHA passes: ready `r`, delayed `d`, leased `l`, prefix `{b}`.
const FILL_PEER_QUEUE: &str = "for i = 1, tonumber(ARGV[1]) do
  local id = 'bench-' .. i
  redis.call('HSET', '{b}:v:' .. id, 'job', '1', 'attempts', '0', 'epoch', '0', 'score', tostring(i))
  redis.call('ZADD', 'r', i, id)
end
return redis.call('ZCARD', 'r')";

/// Calls per second of `calls` EVALSHA of the claim script `sha` by `clients`
/// redis-benchmark clients, each call asking for one lease (`Peer::Leasing`, on a queue of
/// `calls` ready videos) or none (`Peer::Empty`).
fn redis_benchmark(redis: &RedisServer, sha: &str, calls: usize, clients: usize, peer: Peer) -> anyhow::Result<f64> {
    let port = redis.port.to_string();
    let (n, clients) = (calls.to_string(), clients.to_string());
    redis.cli(&["-n", PEER_DB, "FLUSHDB"]);
    let mut args = vec![
        "-p", &port, "--dbnum", PEER_DB, "-n", &n, "-c", &clients, "-q", "EVALSHA", sha, "3", "r", "d", "l", "0",
        "{b}", "60000",
    ];
    if peer == Peer::Leasing {
        let filled = redis.cli(&["-n", PEER_DB, "EVAL", FILL_PEER_QUEUE, "0", &n]);
        anyhow::ensure!(filled == n, "the peer's queue holds {filled:?} videos, not {n}");
        // One worker id: the script leases one video for it.
        args.push("peer");
    }
    let started = Instant::now();
    let out = Command::new("redis-benchmark").args(&args).output()?;
    let seconds = started.elapsed().as_secs_f64();
    anyhow::ensure!(
        out.status.success(),
        "redis-benchmark: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    if peer == Peer::Leasing {
        // Every video leased, none twice: the calls did the work counted.
        let (ready, leased) = (
            redis.cli(&["-n", PEER_DB, "ZCARD", "r"]),
            redis.cli(&["-n", PEER_DB, "ZCARD", "l"]),
        );
        anyhow::ensure!(
            ready == "0" && leased == n,
            "redis-benchmark left {ready} videos ready and {leased} leased of {n}"
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    // `-q` prints "EVALSHA ...: 81234.55 requests per second, p50=..."; fall back to wall time.
    Ok(text
        .rsplit(": ")
        .next()
        .and_then(|t| t.split_whitespace().next())
        .and_then(|v| v.parse::<f64>().ok())
        .unwrap_or(calls as f64 / seconds))
}

fn median(xs: &[f64]) -> f64 {
    let mut sorted = xs.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
    }
}

/// "median M UNIT (lowest–highest over N rounds)", with `digits` decimals.
fn spread(xs: &[f64], digits: usize, unit: &str) -> String {
    let lowest = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let highest = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    format!(
        "median {:.digits$}{unit} ({lowest:.digits$}–{highest:.digits$} over {} rounds)",
        median(xs),
        xs.len()
    )
}

/// CPU seconds so far of: the coordinator, every Postgres process, Redis, this process.
fn cpu_split(coordinator: u32, redis: u32) -> [f64; 4] {
    [
        cpu_seconds(coordinator),
        cpu_seconds_of("postgres"),
        cpu_seconds(redis),
        cpu_seconds(std::process::id()),
    ]
}
