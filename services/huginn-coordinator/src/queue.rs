//! The ready queue and the leases, in Redis, through Lua scripts (`lua/`): each step is one
//! atomic script, so two coordinators sharing a Redis can never lease a video twice.
//!
//! Redis holds only what Postgres can rebuild (reconcile): per video a hash (state, job,
//! score, attempts, epoch, holder, deadline, progress) and three sorted sets — ready (by
//! priority, then age), delayed (retries, by when they are due) and leased (by deadline).
//! All keys share one prefix; the default `{huginn}` is a Redis Cluster hash tag.

use huginn_core::lease::{RetryPolicy, ready_score};
use huginn_store::cluster::QueueEntry;
use redis::aio::ConnectionManager;
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};

macro_rules! script {
    ($file:literal) => {
        redis::Script::new(concat!(
            include_str!("../lua/common.lua"),
            include_str!(concat!("../lua/", $file))
        ))
    };
}

struct Scripts {
    claim: redis::Script,
    bind: redis::Script,
    unclaim: redis::Script,
    renew: redis::Script,
    complete: redis::Script,
    fail: redis::Script,
    release: redis::Script,
    reap: redis::Script,
    cancel: redis::Script,
    restore: redis::Script,
    progress: redis::Script,
}

impl Scripts {
    fn load() -> Self {
        Self {
            claim: script!("claim.lua"),
            bind: script!("bind.lua"),
            unclaim: script!("unclaim.lua"),
            renew: script!("renew.lua"),
            complete: script!("complete.lua"),
            fail: script!("fail.lua"),
            release: script!("release.lua"),
            reap: script!("reap.lua"),
            cancel: script!("cancel.lua"),
            restore: script!("restore.lua"),
            progress: script!("progress.lua"),
        }
    }
}

/// A lease as the holder names it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LeaseRef {
    pub video_id: String,
    pub epoch: i64,
    pub worker: String,
}

/// A video claimed in Redis, before Postgres records the lease.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Claimed {
    pub video_id: String,
    /// Redis's guess of the epoch (Postgres's is the one that counts).
    pub epoch: i64,
    pub attempts: i64,
    pub worker: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Renewed {
    /// Extended; the new deadline in Redis time (ms).
    Ok {
        deadline_ms: i64,
    },
    Lost,
    Cancelled,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Completed {
    Ok,
    Cancelled,
    Lost,
}

/// What became of a failed attempt (or an expired lease).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Failed {
    Retry { delay_ms: i64, attempts: i64 },
    Dead { attempts: i64 },
    Failed,
    Cancelled,
    Lost,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reaped {
    pub video_id: String,
    pub epoch: i64,
    pub outcome: Failed,
}

/// Sizes of the queue, for metrics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Depths {
    pub ready: u64,
    pub delayed: u64,
    pub leased: u64,
    /// Age of the oldest ready video of the highest priority waiting, in ms.
    pub oldest_ready_age_ms: i64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct JobProgress {
    pub leased: u64,
    pub frames: u64,
    pub evaluated: u64,
    pub kept: u64,
}

/// The queue (see the module docs). Cheap to clone; clones share the connection.
#[derive(Clone)]
pub struct Queue {
    conn: ConnectionManager,
    prefix: String,
    keys: Arc<[String; 3]>,
    scripts: Arc<Scripts>,
    /// Added to Redis TIME in every script: 0, except where a test moves time forward.
    clock_offset_ms: Arc<AtomicI64>,
}

impl std::fmt::Debug for Queue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Queue").field("prefix", &self.prefix).finish()
    }
}

type Result<T> = std::result::Result<T, redis::RedisError>;

/// ZCARD ×3, the first ready entry with its score, and Redis TIME.
type DepthsReply = (u64, u64, u64, Vec<(String, f64)>, (i64, i64));

fn parse_i64(s: &str) -> i64 {
    s.parse::<f64>().map(|v| v as i64).unwrap_or(0)
}

/// The claims a script answered as (id, epoch, attempts) triples, one for each worker that
/// asked, in order (fewer when the queue ran dry).
fn claims_from(triples: &[String], workers: impl Iterator<Item = String>) -> Vec<Claimed> {
    triples
        .chunks_exact(3)
        .zip(workers)
        .map(|(c, worker)| Claimed {
            video_id: c[0].clone(),
            epoch: parse_i64(&c[1]),
            attempts: parse_i64(&c[2]),
            worker,
        })
        .collect()
}

impl Queue {
    pub async fn connect(url: &str, prefix: &str) -> anyhow::Result<Self> {
        // Named without its password (`redis://:…@host`): this reaches logs.
        let shown = huginn_store::shown_database_url(url);
        let client = redis::Client::open(url).map_err(|e| anyhow::anyhow!("Redis URL {shown:?} is not valid: {e}"))?;
        let config = redis::aio::ConnectionManagerConfig::new()
            .set_connection_timeout(Some(std::time::Duration::from_secs(5)))
            .set_response_timeout(Some(std::time::Duration::from_secs(10)))
            .set_number_of_retries(2);
        let conn = ConnectionManager::new_with_config(client, config)
            .await
            .map_err(|e| anyhow::anyhow!("cannot connect to Redis at {shown}: {e}"))?;
        let keys = ["ready", "delayed", "leased"].map(|k| format!("{prefix}:{k}"));
        Ok(Self {
            conn,
            prefix: prefix.to_owned(),
            keys: Arc::new(keys),
            scripts: Arc::new(Scripts::load()),
            clock_offset_ms: Arc::new(AtomicI64::new(0)),
        })
    }

    /// Moves this queue's clock forward (tests of expiry and backoff).
    #[doc(hidden)]
    pub fn advance_clock(&self, ms: i64) {
        self.clock_offset_ms.fetch_add(ms, Ordering::SeqCst);
    }

    fn invocation<'a>(&self, script: &'a redis::Script) -> redis::ScriptInvocation<'a> {
        let mut inv = script.prepare_invoke();
        for k in self.keys.iter() {
            inv.key(k);
        }
        inv.arg(self.clock_offset_ms.load(Ordering::SeqCst)).arg(&self.prefix);
        inv
    }

    /// Claims one video for each worker named (fewer if fewer are ready).
    pub async fn claim(&self, workers: &[String], lease_ms: i64) -> Result<Vec<Claimed>> {
        let mut inv = self.invocation(&self.scripts.claim);
        inv.arg(lease_ms);
        for w in workers {
            inv.arg(w);
        }
        let out: Vec<String> = inv.invoke_async(&mut self.conn.clone()).await?;
        Ok(claims_from(&out, workers.iter().cloned()))
    }

    /// Records Postgres's epoch for a fresh lease whose provisional epoch differed.
    pub async fn bind_epoch(&self, claimed: &Claimed, epoch: i64) -> Result<bool> {
        let mut inv = self.invocation(&self.scripts.bind);
        inv.arg(&claimed.video_id)
            .arg(claimed.epoch)
            .arg(epoch)
            .arg(&claimed.worker);
        let n: i64 = inv.invoke_async(&mut self.conn.clone()).await?;
        Ok(n == 1)
    }

    /// Undoes a claim: `requeue` puts it back uncounted, otherwise the video is forgotten.
    pub async fn unclaim(&self, claimed: &Claimed, requeue: bool) -> Result<()> {
        let mut inv = self.invocation(&self.scripts.unclaim);
        inv.arg(&claimed.video_id)
            .arg(claimed.epoch)
            .arg(&claimed.worker)
            .arg(if requeue { "requeue" } else { "drop" });
        let _: i64 = inv.invoke_async(&mut self.conn.clone()).await?;
        Ok(())
    }

    pub async fn renew(&self, lease: &LeaseRef, lease_ms: i64, progress: [u64; 3]) -> Result<Renewed> {
        let mut inv = self.invocation(&self.scripts.renew);
        inv.arg(&lease.video_id)
            .arg(lease.epoch)
            .arg(&lease.worker)
            .arg(lease_ms)
            .arg(progress[0])
            .arg(progress[1])
            .arg(progress[2]);
        let out: Vec<String> = inv.invoke_async(&mut self.conn.clone()).await?;
        Ok(match out.first().map(String::as_str) {
            Some("ok") => Renewed::Ok {
                deadline_ms: out.get(1).map(|d| parse_i64(d)).unwrap_or(0),
            },
            Some("cancelled") => Renewed::Cancelled,
            _ => Renewed::Lost,
        })
    }

    /// Completes a batch of leases, each by its holder only, and claims a next video for
    /// each completion that held and names a worker for it (`next`), in one script. Returns
    /// Redis's verdict on each lease, in order, and the next videos claimed, in the order of
    /// the completions that asked (fewer when the queue ran dry).
    pub async fn complete_and_claim(
        &self,
        completions: &[(LeaseRef, Option<String>)],
        lease_ms: i64,
    ) -> Result<(Vec<Completed>, Vec<Claimed>)> {
        let mut inv = self.invocation(&self.scripts.complete);
        inv.arg(lease_ms);
        for (lease, next) in completions {
            inv.arg(&lease.video_id)
                .arg(lease.epoch)
                .arg(&lease.worker)
                .arg(next.as_deref().unwrap_or(""));
        }
        let out: Vec<String> = inv.invoke_async(&mut self.conn.clone()).await?;
        let n = completions.len().min(out.len());
        // One verdict per lease; a missing one (never expected) reads as lost, which is safe:
        // the worker stops and the lease expires into a retry.
        let completed: Vec<Completed> = (0..completions.len())
            .map(|k| match out.get(k).map(String::as_str) {
                Some("ok") => Completed::Ok,
                Some("cancelled") => Completed::Cancelled,
                _ => Completed::Lost,
            })
            .collect();
        let askers = completions
            .iter()
            .zip(&completed)
            .filter(|(_, c)| matches!(c, Completed::Ok))
            .filter_map(|((_, next), _)| next.clone());
        let claimed = claims_from(&out[n..], askers);
        Ok((completed, claimed))
    }

    /// A failed attempt; `unit` is the backoff's jitter draw in [0, 1).
    pub async fn fail(&self, lease: &LeaseRef, retryable: bool, policy: &RetryPolicy, unit: f64) -> Result<Failed> {
        let mut inv = self.invocation(&self.scripts.fail);
        inv.arg(&lease.video_id)
            .arg(lease.epoch)
            .arg(&lease.worker)
            .arg(if retryable { 1 } else { 0 })
            .arg(policy.max_attempts)
            .arg(policy.backoff_base.as_millis() as i64)
            .arg(policy.backoff_cap.as_millis() as i64)
            .arg(unit);
        let out: Vec<String> = inv.invoke_async(&mut self.conn.clone()).await?;
        Ok(failed_from(&out[0], parse_i64(&out[1]), parse_i64(&out[2])))
    }

    pub async fn release(&self, lease: &LeaseRef) -> Result<bool> {
        let mut inv = self.invocation(&self.scripts.release);
        inv.arg(&lease.video_id).arg(lease.epoch).arg(&lease.worker);
        let n: i64 = inv.invoke_async(&mut self.conn.clone()).await?;
        Ok(n == 1)
    }

    /// Takes back expired leases, one jitter draw each (at most `units.len()` of them).
    pub async fn reap(&self, policy: &RetryPolicy, units: &[f64]) -> Result<Vec<Reaped>> {
        let mut inv = self.invocation(&self.scripts.reap);
        inv.arg(policy.max_attempts)
            .arg(policy.backoff_base.as_millis() as i64)
            .arg(policy.backoff_cap.as_millis() as i64);
        for u in units {
            inv.arg(*u);
        }
        let out: Vec<String> = inv.invoke_async(&mut self.conn.clone()).await?;
        Ok(out
            .chunks_exact(4)
            .map(|c| Reaped {
                video_id: c[0].clone(),
                epoch: parse_i64(&c[1]),
                // The attempt count is not needed by the caller of reap.
                outcome: failed_from(&c[2], parse_i64(&c[3]), 0),
            })
            .collect())
    }

    /// Cancels videos (see `lua/cancel.lua`). Returns how many Redis held.
    pub async fn cancel(&self, video_ids: &[String]) -> Result<u64> {
        let mut found = 0;
        for chunk in video_ids.chunks(1000) {
            let mut inv = self.invocation(&self.scripts.cancel);
            for id in chunk {
                inv.arg(id);
            }
            let n: u64 = inv.invoke_async(&mut self.conn.clone()).await?;
            found += n;
        }
        Ok(found)
    }

    /// Puts back the videos Redis lacks. Returns how many it lacked.
    pub async fn restore(&self, entries: &[QueueEntry]) -> Result<u64> {
        let mut restored = 0;
        for chunk in entries.chunks(500) {
            let mut inv = self.invocation(&self.scripts.restore);
            for e in chunk {
                inv.arg(&e.video_id)
                    .arg(e.job_id)
                    .arg(ready_score(e.priority, e.enqueued_unix_ms))
                    .arg(e.attempts)
                    .arg(e.epoch);
            }
            let n: u64 = inv.invoke_async(&mut self.conn.clone()).await?;
            restored += n;
        }
        Ok(restored)
    }

    pub async fn progress(&self, job_id: i64) -> Result<JobProgress> {
        let mut inv = self.invocation(&self.scripts.progress);
        inv.arg(job_id);
        let out: Vec<u64> = inv.invoke_async(&mut self.conn.clone()).await?;
        Ok(JobProgress {
            leased: out[0],
            frames: out[1],
            evaluated: out[2],
            kept: out[3],
        })
    }

    pub async fn depths(&self) -> Result<Depths> {
        let (ready, delayed, leased, oldest, time): DepthsReply = redis::pipe()
            .zcard(&self.keys[0])
            .zcard(&self.keys[1])
            .zcard(&self.keys[2])
            .zrange_withscores(&self.keys[0], 0, 0)
            .cmd("TIME")
            .query_async(&mut self.conn.clone())
            .await?;
        let now = time.0 * 1000 + time.1 / 1000 + self.clock_offset_ms.load(Ordering::SeqCst);
        let oldest_ready_age_ms = oldest
            .first()
            .map(|(_, score)| (now - huginn_core::lease::ready_score_parts(*score as i64).1).max(0))
            .unwrap_or(0);
        Ok(Depths {
            ready,
            delayed,
            leased,
            oldest_ready_age_ms,
        })
    }
}

fn failed_from(outcome: &str, delay_ms: i64, attempts: i64) -> Failed {
    match outcome {
        "retry" => Failed::Retry { delay_ms, attempts },
        "dead" => Failed::Dead { attempts },
        "failed" => Failed::Failed,
        "cancelled" => Failed::Cancelled,
        _ => Failed::Lost,
    }
}
