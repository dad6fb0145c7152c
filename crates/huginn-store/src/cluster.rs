//! What the coordinator records in Postgres: jobs, leases (epochs) and how attempts end.
//!
//! Postgres only: a cluster has one system of record that every coordinator shares, and
//! SQLite (one machine, one process) never runs a coordinator. The operations are batched
//! (`UNNEST` over arrays) because the coordinator coalesces concurrent requests: one
//! transaction records the epochs of many leases, which is what lets a lease cost far less
//! than one Postgres commit.

use crate::model::NewVideo;
use crate::{Outcome, StoreError};
use huginn_core::lease::VideoState;
use sqlx::postgres::{PgArguments, PgRow};
use sqlx::{PgConnection, PgPool, Row};
use std::collections::HashMap;
use std::sync::{Arc, LazyLock, Mutex};

/// The coordinator's view of the store (see the module docs).
#[derive(Debug, Clone)]
pub struct Cluster {
    pool: PgPool,
    /// Parameter sets by id, as JSON text. A parameter set is written once (by digest) and
    /// never changed, so this never goes stale. Why keep them: every lease hands its job's
    /// parameters (the whole mining config `huginn submit` sends) to the worker, and turning
    /// the JSONB back into text for each leased row cost 58 µs a row for a 3 KB set here,
    /// where a whole lease-and-complete cycle costs Postgres about 150 µs.
    parameter_sets: Arc<Mutex<ParameterSetCache>>,
}

/// The parameter sets a [`Cluster`] has read, at most [`ParameterSetCache::CAPACITY`] of them.
#[derive(Debug, Default)]
struct ParameterSetCache {
    sets: HashMap<i64, Arc<str>>,
}

impl ParameterSetCache {
    /// How many sets it keeps. Without a bound, a coordinator that runs for months, leasing
    /// for jobs with parameters of their own, would keep every set it ever read (a few KB
    /// each). Workers lease from the few jobs queued now, so this many is far more than a
    /// lease batch needs.
    const CAPACITY: usize = 1024;

    fn get(&self, id: i64) -> Option<&Arc<str>> {
        self.sets.get(&id)
    }

    /// Keeps a set, first forgetting the oldest (the lowest id: ids come from a sequence, and
    /// new jobs are the ones leasing) when full. A set forgotten too soon is only read again.
    fn insert(&mut self, id: i64, json: Arc<str>) {
        if !self.sets.contains_key(&id)
            && self.sets.len() >= Self::CAPACITY
            && let Some(&oldest) = self.sets.keys().min()
        {
            self.sets.remove(&oldest);
        }
        self.sets.insert(id, json);
    }
}

/// What Submit did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Submitted {
    pub job_id: i64,
    /// False when the idempotency key named an existing job (nothing was added).
    pub created: bool,
    pub videos_added: u64,
    /// Videos the store already knew, left as they were.
    pub videos_known: u64,
}

/// A lease recorded in Postgres: the epoch is the fence the worker's commit must carry.
#[derive(Debug, Clone, PartialEq)]
pub struct Granted {
    pub video: NewVideo,
    pub job_id: i64,
    pub epoch: i64,
    pub attempts: i32,
    pub parameters_json: String,
    pub parameter_set_id: i64,
}

/// How one attempt ended, and what the video becomes.
#[derive(Debug, Clone, PartialEq)]
pub struct AttemptEnd {
    pub video_id: String,
    pub epoch: i64,
    pub outcome: Outcome,
    pub error: Option<String>,
    pub next: VideoState,
}

/// An unfinished video as Redis needs it (reconcile, retry).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QueueEntry {
    pub video_id: String,
    pub job_id: i64,
    pub priority: i32,
    pub enqueued_unix_ms: i64,
    pub attempts: i32,
    pub epoch: i64,
    pub state: VideoState,
}

/// Counts of a job's videos by state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StateCounts {
    pub queued: u64,
    pub leased: u64,
    pub done: u64,
    pub failed: u64,
    pub dead: u64,
    pub cancelled: u64,
}

impl StateCounts {
    pub fn total(&self) -> u64 {
        self.queued + self.leased + self.done + self.failed + self.dead + self.cancelled
    }

    pub fn unfinished(&self) -> u64 {
        self.queued + self.leased
    }

    fn add(&mut self, state: &str, n: i64) {
        let n = n.max(0) as u64;
        match VideoState::parse(state) {
            Some(VideoState::Queued) => self.queued += n,
            Some(VideoState::Leased) => self.leased += n,
            Some(VideoState::Done) => self.done += n,
            Some(VideoState::Failed) => self.failed += n,
            Some(VideoState::Dead) => self.dead += n,
            Some(VideoState::Cancelled) => self.cancelled += n,
            None => {}
        }
    }
}

/// A job as clients see it.
#[derive(Debug, Clone, PartialEq)]
pub struct JobStatus {
    pub job_id: i64,
    pub cancelled: bool,
    pub priority: i32,
    pub idempotency_key: Option<String>,
    pub created_unix_ms: i64,
    pub videos: StateCounts,
    pub pairs_stored: u64,
}

/// A video that will not be retried unless asked to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeadLetter {
    pub video_id: String,
    pub job_id: i64,
    pub state: VideoState,
    pub attempts: i32,
    pub last_error: Option<String>,
}

/// Which dead or failed videos to retry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RetrySelection {
    Videos(Vec<String>),
    Job(i64),
    All,
}

const QUEUE_ENTRY_SELECT: &str = "SELECT v.id, v.job_id, j.priority,
        (extract(epoch FROM v.created_at) * 1000)::bigint, v.attempts, v.current_epoch, v.state
     FROM videos v JOIN jobs j ON j.id = v.job_id";

fn queue_entry(row: &sqlx::postgres::PgRow) -> Result<QueueEntry, StoreError> {
    let state: String = row.try_get(6)?;
    Ok(QueueEntry {
        video_id: row.try_get(0)?,
        job_id: row.try_get(1)?,
        priority: row.try_get(2)?,
        enqueued_unix_ms: row.try_get(3)?,
        attempts: row.try_get(4)?,
        epoch: row.try_get(5)?,
        state: VideoState::parse(&state).unwrap_or(VideoState::Queued),
    })
}

/// The CTEs that record leases, named `wanted`, `leased`, `superseded` and `opened`, reading
/// (id, worker) rows from a CTE named `requested`; `leased` returns the leased videos' rows.
/// Sorted ids take row locks in one order, so concurrent batches cannot deadlock. The CTEs
/// all see one snapshot, so closing the previous holder's attempt and opening the new one
/// touch different rows.
const LEASE_CTES: &str = "wanted AS (
         SELECT DISTINCT ON (r.id) r.id, r.worker FROM requested r ORDER BY r.id
     ), leased AS (
         UPDATE videos v SET current_epoch = v.current_epoch + 1, attempts = v.attempts + 1,
                state = 'leased', updated_at = now()
         FROM wanted w
         WHERE v.id = w.id AND v.state IN ('queued', 'leased')
         RETURNING v.id, w.worker, v.job_id, v.current_epoch, v.attempts, v.source_uri, v.title, v.duration_s,
                   v.category, v.width, v.height, v.fps, v.metadata::text AS metadata, v.projection
     ), superseded AS (
         -- Whoever held these videos before has lost them.
         UPDATE attempts a SET outcome = 'lost', ended_at = now(),
                error = coalesce(a.error, 'the video was leased again')
         FROM leased l
         WHERE a.video_id = l.id AND a.epoch < l.current_epoch AND a.outcome = 'running' AND l.attempts > 1
     ), opened AS (
         INSERT INTO attempts (video_id, epoch, worker) SELECT id, current_epoch, worker FROM leased
     )";

/// The CTEs that end attempts, named `ends`, `applied` and `closed`, reading ids, epochs,
/// outcomes, errors and next states from five parameters starting at `$first`; `applied`
/// returns the ends that applied. The attempt row is closed only where the video's update
/// applied, i.e. while the epoch is still current.
fn end_ctes(first: usize) -> String {
    let p = |k: usize| format!("${}", first + k);
    format!(
        "ends AS (
             SELECT DISTINCT ON (id) * FROM UNNEST({}::text[], {}::bigint[], {}::text[], {}::text[], {}::text[])
                 AS u(id, epoch, outcome, error, next)
             ORDER BY id
         ), applied AS (
             UPDATE videos v SET state = e.next,
                    attempts = CASE WHEN e.outcome = 'released' THEN greatest(v.attempts - 1, 0) ELSE v.attempts END,
                    last_error = coalesce(e.error, v.last_error), updated_at = now()
             FROM ends e
             WHERE v.id = e.id AND v.current_epoch = e.epoch AND v.state = 'leased'
             RETURNING e.id, e.epoch, e.outcome, e.error
         ), closed AS (
             UPDATE attempts a SET outcome = x.outcome, error = coalesce(x.error, a.error), ended_at = now()
             FROM applied x
             WHERE a.video_id = x.id AND a.epoch = x.epoch AND a.outcome = 'running'
         )",
        p(0),
        p(1),
        p(2),
        p(3),
        p(4)
    )
}

/// The lease requests of [`LEASE_CTES`] from the binds $1 (video ids) and $2 (worker ids).
const REQUESTED: &str = "requested AS (SELECT * FROM UNNEST($1::text[], $2::text[]) AS u(id, worker))";

/// [`REQUESTED`] less the videos that [`end_ctes`]' `ends` names.
const REQUESTED_UNLESS_ENDED: &str = "requested AS (
         SELECT * FROM UNNEST($1::text[], $2::text[]) AS u(id, worker) WHERE u.id NOT IN (SELECT id FROM ends)
     )";

/// The rows of [`LEASE_CTES`]' `leased`, each with its job's parameter set id: what
/// [`Cluster::granted_from`] reads.
const LEASED_WITH_PARAMETER_SET: &str = "SELECT l.*, j.parameter_set_id FROM leased l JOIN jobs j ON j.id = l.job_id";

/// Records leases ([`Cluster::lease`]).
static LEASE_SQL: LazyLock<String> =
    LazyLock::new(|| format!("WITH {REQUESTED}, {LEASE_CTES} {LEASED_WITH_PARAMETER_SET}"));

/// Ends attempts ([`Cluster::end_attempts`]).
static END_SQL: LazyLock<String> = LazyLock::new(|| format!("WITH {} SELECT count(*) FROM applied", end_ctes(1)));

/// Ends attempts and records leases ([`Cluster::end_attempts_and_lease`]): the lease requests
/// are $1 and $2, the ends $3 to $7. A video the statement ends is not also leased by it (in
/// one statement, two updates of one row would leave only one standing, which one unsaid).
/// Redis should never ask for that, having forgotten every video it completes (only a
/// reconcile between the two steps could put one back); such a claim is dropped like any
/// the store refuses. One row always comes back, carrying the count of
/// ends applied, with no lease in it when none was granted.
static END_AND_LEASE_SQL: LazyLock<String> = LazyLock::new(|| {
    format!(
        "WITH {}, {REQUESTED_UNLESS_ENDED}, {LEASE_CTES}
         SELECT c.ended, g.* FROM (SELECT count(*) AS ended FROM applied) c
         LEFT JOIN ({LEASED_WITH_PARAMETER_SET}) g ON true",
        end_ctes(3)
    )
});

/// The binds of [`LEASE_CTES`]: video ids and worker ids.
fn lease_binds(requests: &[(String, String)]) -> (Vec<&str>, Vec<&str>) {
    requests.iter().map(|(v, w)| (v.as_str(), w.as_str())).unzip()
}

/// A Postgres query with its binds so far.
type PgQuery<'q> = sqlx::query::Query<'q, sqlx::Postgres, PgArguments>;

/// The binds of [`end_ctes`], one array per column.
struct EndBinds<'a> {
    ids: Vec<&'a str>,
    epochs: Vec<i64>,
    outcomes: Vec<&'a str>,
    errors: Vec<Option<&'a str>>,
    next: Vec<&'a str>,
}

impl<'a> EndBinds<'a> {
    fn of(ends: &'a [AttemptEnd]) -> Self {
        Self {
            ids: ends.iter().map(|e| e.video_id.as_str()).collect(),
            epochs: ends.iter().map(|e| e.epoch).collect(),
            outcomes: ends.iter().map(|e| e.outcome.as_str()).collect(),
            errors: ends.iter().map(|e| e.error.as_deref()).collect(),
            next: ends.iter().map(|e| e.next.as_str()).collect(),
        }
    }

    /// `query` with these binds added, in [`end_ctes`]' order.
    fn bound<'q>(&'q self, query: PgQuery<'q>) -> PgQuery<'q> {
        query
            .bind(&self.ids)
            .bind(&self.epochs)
            .bind(&self.outcomes)
            .bind(&self.errors)
            .bind(&self.next)
    }
}

impl Cluster {
    pub(crate) fn new(pool: PgPool) -> Self {
        Self {
            pool,
            parameter_sets: Arc::default(),
        }
    }

    /// The JSON text of these parameter sets, from the cache, reading the ones it lacks in
    /// one query on `conn`.
    async fn parameter_sets_on(
        &self,
        conn: &mut PgConnection,
        ids: impl IntoIterator<Item = i64>,
    ) -> Result<HashMap<i64, Arc<str>>, StoreError> {
        let mut found = HashMap::new();
        let mut missing = Vec::new();
        {
            let cache = self
                .parameter_sets
                .lock()
                .expect("the parameter-set cache is never poisoned");
            for id in ids {
                match cache.get(id) {
                    Some(json) => {
                        found.insert(id, json.clone());
                    }
                    None if !missing.contains(&id) => missing.push(id),
                    None => {}
                }
            }
        }
        if !missing.is_empty() {
            let rows: Vec<(i64, String)> =
                sqlx::query_as("SELECT id, parameters::text FROM parameter_sets WHERE id = ANY($1)")
                    .bind(&missing)
                    .fetch_all(&mut *conn)
                    .await?;
            let mut cache = self
                .parameter_sets
                .lock()
                .expect("the parameter-set cache is never poisoned");
            for (id, json) in rows {
                let json: Arc<str> = json.into();
                cache.insert(id, json.clone());
                found.insert(id, json);
            }
        }
        Ok(found)
    }

    /// Creates a job with its videos in one transaction, or, where an idempotency key names a
    /// job already, adds to that job those of the videos it lacks: a submit cut off part-way
    /// (a client sends a long list in parts) is completed by repeating it, and a repeat of a
    /// whole one adds nothing. A repeat with other mining parameters or priority than the
    /// job's is [`StoreError::KeyReused`], one of a cancelled job [`StoreError::JobCancelled`].
    /// An id the store holds from another source is [`StoreError::SourceConflict`], and then
    /// nothing is created or added.
    pub async fn submit(
        &self,
        idempotency_key: Option<&str>,
        parameter_set_id: i64,
        priority: i32,
        videos: &[NewVideo],
    ) -> Result<Submitted, StoreError> {
        let mut tx = self.pool.begin().await?;
        const KEYED_JOB: &str =
            "SELECT id, parameter_set_id, priority, state FROM jobs WHERE idempotency_key = $1 FOR UPDATE";
        // A repeat is looked up before any insert: an insert that meets the key draws a job id
        // from the sequence all the same, and the next new job's id would skip it.
        let repeated: Option<(i64, i64, i32, String)> = match idempotency_key {
            Some(key) => sqlx::query_as(KEYED_JOB).bind(key).fetch_optional(&mut *tx).await?,
            None => None,
        };
        let inserted: Option<(i64,)> = match repeated {
            Some(_) => None,
            None => {
                sqlx::query_as(
                    "INSERT INTO jobs (idempotency_key, parameter_set_id, priority) VALUES ($1, $2, $3)
                     ON CONFLICT (idempotency_key) DO NOTHING RETURNING id",
                )
                .bind(idempotency_key)
                .bind(parameter_set_id)
                .bind(priority)
                .fetch_optional(&mut *tx)
                .await?
            }
        };
        let Some((job_id,)) = inserted else {
            let (job_id, stored_set, stored_priority, state) = match repeated {
                Some(job) => job,
                // A submit under the same key committed between the lookup and the insert.
                None => {
                    sqlx::query_as(KEYED_JOB)
                        .bind(idempotency_key)
                        .fetch_one(&mut *tx)
                        .await?
                }
            };
            let mut differences = Vec::new();
            if stored_set != parameter_set_id {
                let sets: Vec<(i64, String)> =
                    sqlx::query_as("SELECT id, parameters::text FROM parameter_sets WHERE id = ANY($1)")
                        .bind(vec![stored_set, parameter_set_id])
                        .fetch_all(&mut *tx)
                        .await?;
                let of = |id: i64| {
                    sets.iter()
                        .find(|(i, _)| *i == id)
                        .and_then(|(_, text)| serde_json::from_str(text).ok())
                        .unwrap_or_default()
                };
                let listed = crate::setting_differences(&of(stored_set), &of(parameter_set_id), ("in the job", "here"));
                if listed.is_empty() {
                    differences.push("other mining parameters".to_owned());
                }
                differences.extend(listed);
            }
            if stored_priority != priority {
                differences.push(format!("priority {stored_priority} in the job, {priority} here"));
            }
            if !differences.is_empty() {
                return Err(StoreError::KeyReused {
                    key: idempotency_key.unwrap_or_default().to_owned(),
                    job_id,
                    differences: differences.join(", "),
                });
            }
            if state == "cancelled" {
                return Err(StoreError::JobCancelled(job_id));
            }
            let added = crate::postgres::insert_videos(&mut tx, job_id, videos).await?;
            tx.commit().await?;
            return Ok(Submitted {
                job_id,
                created: false,
                videos_added: added,
                videos_known: videos.len() as u64 - added,
            });
        };
        let added = crate::postgres::insert_videos(&mut tx, job_id, videos).await?;
        tx.commit().await?;
        Ok(Submitted {
            job_id,
            created: true,
            videos_added: added,
            videos_known: videos.len() as u64 - added,
        })
    }

    /// Adds videos to an existing, uncancelled job. Returns (added, already known). An id the
    /// store holds from another source is [`StoreError::SourceConflict`], and then nothing
    /// is added.
    pub async fn append_videos(&self, job_id: i64, videos: &[NewVideo]) -> Result<(u64, u64), StoreError> {
        let mut tx = self.pool.begin().await?;
        let job: Option<(String,)> = sqlx::query_as("SELECT state FROM jobs WHERE id = $1 FOR UPDATE")
            .bind(job_id)
            .fetch_optional(&mut *tx)
            .await?;
        match job {
            None => return Err(StoreError::UnknownJob(job_id)),
            Some((state,)) if state == "cancelled" => {
                return Err(StoreError::JobCancelled(job_id));
            }
            Some(_) => {}
        }
        let added = crate::postgres::insert_videos(&mut tx, job_id, videos).await?;
        tx.commit().await?;
        Ok((added, videos.len() as u64 - added))
    }

    /// Records leases: for each video still queued or leased, raises its epoch and attempt
    /// count and opens an attempt row (closing the previous holder's as lost). Videos that
    /// are finished, cancelled or unknown get no lease and are left out of the answer.
    pub async fn lease(&self, requests: &[(String, String)]) -> Result<Vec<Granted>, StoreError> {
        if requests.is_empty() {
            return Ok(Vec::new());
        }
        let mut conn = self.pool.acquire().await?;
        let (ids, workers) = lease_binds(requests);
        // One statement (data-modifying CTEs are atomic together): no BEGIN/COMMIT round
        // trips, one parse and plan per batch.
        let rows = sqlx::query(sqlx::AssertSqlSafe(LEASE_SQL.as_str()))
            .bind(&ids)
            .bind(&workers)
            .fetch_all(&mut *conn)
            .await?;
        self.granted_from(&mut conn, &rows).await
    }

    /// Ends attempts ([`Cluster::end_attempts`]) and records leases ([`Cluster::lease`]) in
    /// one statement: one commit, so one WAL flush, for a worker that completes a video and
    /// leases its next one, and one round trip for the batch (no BEGIN and COMMIT). Both or
    /// neither apply. Returns how many ends applied, and the leases granted.
    pub async fn end_attempts_and_lease(
        &self,
        ends: &[AttemptEnd],
        requests: &[(String, String)],
    ) -> Result<(u64, Vec<Granted>), StoreError> {
        if requests.is_empty() {
            return Ok((self.end_attempts(ends).await?, Vec::new()));
        }
        if ends.is_empty() {
            return Ok((0, self.lease(requests).await?));
        }
        let mut conn = self.pool.acquire().await?;
        let (ids, workers) = lease_binds(requests);
        let end = EndBinds::of(ends);
        let query = sqlx::query(sqlx::AssertSqlSafe(END_AND_LEASE_SQL.as_str()))
            .bind(&ids)
            .bind(&workers);
        let rows = end.bound(query).fetch_all(&mut *conn).await?;
        let ended: i64 = match rows.first() {
            Some(row) => row.try_get("ended")?,
            None => 0,
        };
        let mut leased = Vec::with_capacity(rows.len());
        for row in rows {
            if row.try_get::<Option<String>, _>("id")?.is_some() {
                leased.push(row);
            }
        }
        let granted = self.granted_from(&mut conn, &leased).await?;
        Ok((ended.max(0) as u64, granted))
    }

    /// The leases that rows of [`LEASE_CTES`]' `leased`, with their job's parameter set id,
    /// describe.
    async fn granted_from(&self, conn: &mut PgConnection, rows: &[PgRow]) -> Result<Vec<Granted>, StoreError> {
        let set_ids: Vec<i64> = rows
            .iter()
            .map(|row| row.try_get("parameter_set_id"))
            .collect::<Result<_, _>>()?;
        let parameter_sets = self.parameter_sets_on(conn, set_ids.iter().copied()).await?;
        rows.iter()
            .zip(set_ids)
            .map(|(row, parameter_set_id)| {
                let metadata: String = row.try_get("metadata")?;
                // jobs.parameter_set_id references parameter_sets, which are never deleted.
                let parameters = parameter_sets
                    .get(&parameter_set_id)
                    .ok_or_else(|| StoreError::InvalidRow {
                        video_id: row.get("id"),
                        row: "job".into(),
                        problem: format!("parameter set {parameter_set_id} does not exist"),
                    })?;
                Ok(Granted {
                    video: NewVideo {
                        id: row.try_get("id")?,
                        source_uri: row.try_get("source_uri")?,
                        title: row.try_get("title")?,
                        duration_s: row.try_get("duration_s")?,
                        category: row.try_get("category")?,
                        width: row.try_get("width")?,
                        height: row.try_get("height")?,
                        fps: row.try_get("fps")?,
                        metadata: serde_json::from_str(&metadata).unwrap_or_default(),
                        projection: row.try_get("projection")?,
                    },
                    job_id: row.try_get("job_id")?,
                    epoch: row.try_get("current_epoch")?,
                    attempts: row.try_get("attempts")?,
                    parameters_json: parameters.to_string(),
                    parameter_set_id,
                })
            })
            .collect()
    }

    /// Ends attempts. Each applies only while its epoch is the video's current one, so a
    /// late report from a superseded worker changes nothing. A released attempt is not
    /// counted. Returns how many applied.
    pub async fn end_attempts(&self, ends: &[AttemptEnd]) -> Result<u64, StoreError> {
        if ends.is_empty() {
            return Ok(0);
        }
        let mut conn = self.pool.acquire().await?;
        let end = EndBinds::of(ends);
        // One statement, as for leases.
        let applied = end
            .bound(sqlx::query(sqlx::AssertSqlSafe(END_SQL.as_str())))
            .fetch_one(&mut *conn)
            .await?;
        let n: i64 = applied.try_get(0)?;
        Ok(n.max(0) as u64)
    }

    /// Cancels a job: its queued and leased videos become cancelled, and leased ones get a
    /// new epoch so that no commit of their lease can land; a cancelled job's dead and failed
    /// videos are never retried. Returns the videos cancelled, or `None` for an unknown job.
    /// A job whose every video is done is left as it is: there is nothing to stop or keep
    /// from a retry, and "cancelled" would misreport it.
    pub async fn cancel_job(&self, job_id: i64) -> Result<Option<Vec<String>>, StoreError> {
        let mut tx = self.pool.begin().await?;
        let job: Option<(String,)> = sqlx::query_as("SELECT state FROM jobs WHERE id = $1 FOR UPDATE")
            .bind(job_id)
            .fetch_optional(&mut *tx)
            .await?;
        if job.is_none() {
            return Ok(None);
        }
        let rows: Vec<(String,)> = sqlx::query_as(
            "UPDATE videos SET state = 'cancelled', updated_at = now(),
                    current_epoch = current_epoch + CASE WHEN state = 'leased' THEN 1 ELSE 0 END
             WHERE job_id = $1 AND state IN ('queued', 'leased') RETURNING id",
        )
        .bind(job_id)
        .fetch_all(&mut *tx)
        .await?;
        let ids: Vec<String> = rows.into_iter().map(|(id,)| id).collect();
        // Done, every one of them (no video is queued or leased now, after the update above,
        // nor dead or failed): nothing to cancel.
        let all_done: (bool,) = sqlx::query_as(
            "SELECT NOT EXISTS (SELECT 1 FROM videos WHERE job_id = $1 AND state IN ('dead', 'failed', 'cancelled'))",
        )
        .bind(job_id)
        .fetch_one(&mut *tx)
        .await?;
        if ids.is_empty() && all_done.0 {
            tx.commit().await?;
            return Ok(Some(ids));
        }
        sqlx::query("UPDATE jobs SET state = 'cancelled', updated_at = now() WHERE id = $1")
            .bind(job_id)
            .execute(&mut *tx)
            .await?;
        sqlx::query(
            "UPDATE attempts SET outcome = 'lost', error = 'the job was cancelled', ended_at = now()
             WHERE video_id = ANY($1) AND outcome = 'running'",
        )
        .bind(&ids)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(Some(ids))
    }

    pub async fn job(&self, job_id: i64) -> Result<Option<JobStatus>, StoreError> {
        Ok(self.jobs_where(Some(job_id), i64::MAX, 1).await?.into_iter().next())
    }

    /// Jobs with ids below `before`, newest first.
    pub async fn jobs(&self, before: i64, limit: u32) -> Result<Vec<JobStatus>, StoreError> {
        self.jobs_where(None, before, limit).await
    }

    async fn jobs_where(&self, only: Option<i64>, before: i64, limit: u32) -> Result<Vec<JobStatus>, StoreError> {
        let rows = sqlx::query(
            "SELECT j.id, j.state, j.priority, j.idempotency_key, (extract(epoch FROM j.created_at) * 1000)::bigint AS created,
                    coalesce(c.counts, '{}') AS counts, coalesce(c.pairs, 0)::bigint AS pairs
             FROM jobs j
             LEFT JOIN LATERAL (
                 SELECT jsonb_object_agg(s.state, s.n)::text AS counts, sum(s.pairs) AS pairs
                 FROM (SELECT state, count(*) AS n, sum(coalesce(pair_count, 0)) AS pairs
                       FROM videos WHERE job_id = j.id GROUP BY state) s
             ) c ON true
             WHERE ($1::bigint IS NULL OR j.id = $1) AND j.id < $2
             ORDER BY j.id DESC LIMIT $3",
        )
        .bind(only)
        .bind(before)
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                let counts_text: String = r.try_get("counts")?;
                let counts: serde_json::Map<String, serde_json::Value> =
                    serde_json::from_str(&counts_text).unwrap_or_default();
                let mut videos = StateCounts::default();
                for (state, n) in &counts {
                    videos.add(state, n.as_i64().unwrap_or(0));
                }
                let state: String = r.try_get("state")?;
                Ok(JobStatus {
                    job_id: r.try_get("id")?,
                    cancelled: state == "cancelled",
                    priority: r.try_get("priority")?,
                    idempotency_key: r.try_get("idempotency_key")?,
                    created_unix_ms: r.try_get("created")?,
                    videos,
                    pairs_stored: r.try_get::<i64, _>("pairs")?.max(0) as u64,
                })
            })
            .collect()
    }

    /// Queued and leased videos with ids after `after`, in id order, of one job or of
    /// every job (reconcile pages through them).
    pub async fn unfinished(
        &self,
        job_id: Option<i64>,
        after: &str,
        limit: u32,
    ) -> Result<Vec<QueueEntry>, StoreError> {
        let sql = format!(
            "{QUEUE_ENTRY_SELECT} WHERE ($3::bigint IS NULL OR v.job_id = $3) AND v.unfinished AND v.id > $1
             ORDER BY v.id LIMIT $2"
        );
        let rows = sqlx::query(sqlx::AssertSqlSafe(sql))
            .bind(after)
            .bind(i64::from(limit))
            .bind(job_id)
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(queue_entry).collect()
    }

    /// Dead and failed videos, oldest change first; `job_id` 0 means every job, and one the
    /// store does not hold is [`StoreError::UnknownJob`].
    pub async fn dead_letters(&self, job_id: i64, limit: u32) -> Result<Vec<DeadLetter>, StoreError> {
        // A job that does not exist is not one with no dead letters.
        if job_id > 0 {
            self.require_job(job_id).await?;
        }
        let rows: Vec<(String, i64, String, i32, Option<String>)> = sqlx::query_as(
            "SELECT id, job_id, state, attempts, last_error FROM videos
             WHERE state IN ('dead', 'failed') AND ($1 = 0 OR job_id = $1)
             ORDER BY updated_at, id LIMIT $2",
        )
        .bind(job_id)
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .into_iter()
            .map(|(video_id, job_id, state, attempts, last_error)| DeadLetter {
                video_id,
                job_id,
                state: VideoState::parse(&state).unwrap_or(VideoState::Dead),
                attempts,
                last_error,
            })
            .collect())
    }

    /// [`StoreError::UnknownJob`] unless the store holds job `job_id`: for the readers and
    /// writers that take a job id where 0 means every job, so a mistyped id is not read as a
    /// job with nothing in it.
    async fn require_job(&self, job_id: i64) -> Result<(), StoreError> {
        let (exists,): (bool,) = sqlx::query_as("SELECT EXISTS (SELECT 1 FROM jobs WHERE id = $1)")
            .bind(job_id)
            .fetch_one(&self.pool)
            .await?;
        if exists {
            Ok(())
        } else {
            Err(StoreError::UnknownJob(job_id))
        }
    }

    /// Queues dead and failed videos again with no attempts used (their last error stays
    /// until they next fail or succeed). Videos of cancelled jobs stay dead. Returns what
    /// Redis must now hold. A video or job named that the store does not hold is an error
    /// ([`StoreError::UnknownVideo`] or [`StoreError::UnknownVideos`], [`StoreError::UnknownJob`]) and nothing is queued: a
    /// mistyped id should not read as "nothing to retry".
    pub async fn retry(&self, selection: &RetrySelection) -> Result<Vec<QueueEntry>, StoreError> {
        let (ids, job_id, all): (Vec<String>, i64, bool) = match selection {
            RetrySelection::Videos(ids) => (ids.clone(), 0, false),
            RetrySelection::Job(job) => (Vec::new(), *job, false),
            RetrySelection::All => (Vec::new(), 0, true),
        };
        if !ids.is_empty() {
            let known: Vec<(String,)> = sqlx::query_as("SELECT id FROM videos WHERE id = ANY($1)")
                .bind(&ids)
                .fetch_all(&self.pool)
                .await?;
            let known: std::collections::HashSet<String> = known.into_iter().map(|(id,)| id).collect();
            let mut unknown: Vec<String> = ids.iter().filter(|id| !known.contains(*id)).cloned().collect();
            match unknown.len() {
                0 => {}
                1 => return Err(StoreError::UnknownVideo(unknown.remove(0))),
                _ => return Err(StoreError::UnknownVideos(unknown)),
            }
        }
        if job_id > 0 {
            self.require_job(job_id).await?;
        }
        // RETURNING gives what Redis needs directly (the same columns as QUEUE_ENTRY_SELECT).
        let rows = sqlx::query(
            "UPDATE videos v SET state = 'queued', attempts = 0, updated_at = now()
             FROM jobs j
             WHERE j.id = v.job_id AND j.state <> 'cancelled' AND v.state IN ('dead', 'failed')
               AND ($3 OR v.id = ANY($1) OR v.job_id = $2)
             RETURNING v.id, v.job_id, j.priority, (extract(epoch FROM v.created_at) * 1000)::bigint,
                       v.attempts, v.current_epoch, v.state",
        )
        .bind(&ids)
        .bind(job_id)
        .bind(all)
        .fetch_all(&self.pool)
        .await?;
        let mut entries = rows.iter().map(queue_entry).collect::<Result<Vec<_>, _>>()?;
        entries.sort_by(|a, b| a.video_id.cmp(&b.video_id));
        Ok(entries)
    }

    /// Commits refused for a stale epoch, over every video (a counter for metrics).
    pub async fn stale_commits(&self) -> Result<i64, StoreError> {
        let (n,): (Option<i64>,) = sqlx::query_as("SELECT sum(stale_commits)::bigint FROM videos")
            .fetch_one(&self.pool)
            .await?;
        Ok(n.unwrap_or(0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parameter_set_cache_keeps_the_newest_sets_up_to_its_capacity() {
        let mut cache = ParameterSetCache::default();
        let extra = 10;
        for id in 1..=(ParameterSetCache::CAPACITY + extra) as i64 {
            cache.insert(id, format!("{{\"set\": {id}}}").into());
        }
        assert_eq!(cache.sets.len(), ParameterSetCache::CAPACITY);
        for id in 1..=extra as i64 {
            assert!(cache.get(id).is_none(), "set {id}, among the oldest, is still kept");
        }
        let newest = (ParameterSetCache::CAPACITY + extra) as i64;
        assert_eq!(
            cache.get(newest).map(|j| j.as_ref()),
            Some(format!("{{\"set\": {newest}}}").as_str())
        );
        // Keeping a set it already holds evicts nothing.
        cache.insert(newest, "{}".into());
        assert_eq!(cache.sets.len(), ParameterSetCache::CAPACITY);
        assert!(cache.get(extra as i64 + 1).is_some());
    }
}
