//! Huginn's system of record.
//!
//! # What is durable
//!
//! Everything in this store survives the loss of every other component: jobs and their
//! parameter sets, videos with their state, attempt count, last error and **fencing epochs**
//! (`current_epoch`, raised by every lease; `committed_epoch`, the lease whose results are
//! stored), one row per attempt, and a video's results (frames, view pairs, frame pairs, a
//! summary). Redis holds only what can be rebuilt from here: the ready queue, lease expiry
//! and backoff timers.
//!
//! # The fenced commit
//!
//! [`Store::commit`] writes a video's results in one transaction that first locks the video
//! row and checks that the caller's epoch is still the current one. A worker whose lease was
//! taken over gets [`StoreError::StaleEpoch`], writes nothing, and the rejection is counted in
//! `videos.stale_commits`. A commit replaces any previous results of the video atomically:
//! readers see the old rows or the new ones, never a mix, and never duplicates.
//!
//! The same schema exists for Postgres (the cluster) and SQLite (`huginn mine` on one
//! machine); [`Store`] is the one interface over both.

pub mod cluster;
mod common;
pub mod model;
mod postgres;
mod sqlite;

pub use model::*;

/// What the COPY benchmark needs to copy the very same rows into a bare table.
#[doc(hidden)]
pub mod bench_support {
    pub use crate::postgres::{PAIR_COLUMNS, pair_row};
}

use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error(
        "video {video_id}: lease epoch {epoch} is stale (the current lease is epoch {current}); nothing was written"
    )]
    StaleEpoch { video_id: String, epoch: i64, current: i64 },
    #[error("video {0} is not known to the store")]
    UnknownVideo(String),
    /// Two or more ids named together (a retry), none of which the store holds.
    #[error("videos {} are not known to the store", .0.join(", "))]
    UnknownVideos(Vec<String>),
    #[error("video {video_id}: {row} is refused: {problem}")]
    InvalidRow {
        video_id: String,
        row: String,
        problem: String,
    },
    /// `url` as [`shown_database_url`] shows it: without its password.
    #[error("database URL {url:?} is not supported (expected postgres://… or sqlite:…)")]
    UnsupportedUrl { url: String },
    #[error("no such database (a reader never creates one; mine into it first)")]
    NoDatabase { url: String },
    #[error("not a Huginn database (it has no pairs table; mine into it or run huginn migrate first)")]
    NoSchema { url: String },
    #[error("the folder {} does not exist (a SQLite file is created, its folder is not)", folder.display())]
    NoFolder { folder: std::path::PathBuf },
    // The wrapped errors are in the message, not also the error's source: sqlx's own messages
    // already repeat their source, and a reporter that prints the chain (`{:#}`) would say
    // the same sentence three times.
    #[error("cannot migrate the database: {0}")]
    Migrate(sqlx::migrate::MigrateError),
    #[error("database error: {0}")]
    Database(sqlx::Error),
    #[error(
        "video {video_id:?} is stored from {}, and this call names {}: an id names one video \
         across the store, so give this one another id{}; nothing was added",
        // The stored source may be another client's signed URL.
        redacted_source(stored),
        redacted_source(given),
        others_too(*others)
    )]
    SourceConflict {
        video_id: String,
        stored: String,
        given: String,
        /// How many more videos of the same call conflict the same way.
        others: usize,
    },
    #[error("job {0} does not exist")]
    UnknownJob(i64),
    #[error("job {0} is cancelled: it takes no more videos")]
    JobCancelled(i64),
    /// A submit repeated under an idempotency key whose job was submitted otherwise.
    #[error(
        "idempotency key {key:?} names job {job_id}, submitted with other settings ({differences}): \
         a repeat must send the same ones (another key makes another job)"
    )]
    KeyReused {
        key: String,
        job_id: i64,
        differences: String,
    },
    #[error("the coordinator needs Postgres (postgres://…); this store is {0}")]
    NeedsPostgres(&'static str),
    #[error("commit interrupted on purpose after writing {0} (test fault)")]
    Interrupted(&'static str),
}

impl From<sqlx::Error> for StoreError {
    fn from(e: sqlx::Error) -> Self {
        Self::Database(e)
    }
}

impl From<sqlx::migrate::MigrateError> for StoreError {
    fn from(e: sqlx::migrate::MigrateError) -> Self {
        Self::Migrate(e)
    }
}

fn others_too(others: usize) -> String {
    match others {
        0 => String::new(),
        1 => " (1 more video of this call has the same problem)".into(),
        n => format!(" ({n} more videos of this call have the same problem)"),
    }
}

/// Refuses a call whose videos include one the store already holds, under the same id, from
/// another source (see [`same_source`]). `stored` is each given id's row as the store holds
/// it after the insert, new or not.
pub(crate) fn refuse_other_sources(
    given: &[NewVideo],
    stored: impl IntoIterator<Item = (String, String)>,
) -> Result<(), StoreError> {
    let stored: std::collections::HashMap<String, String> = stored.into_iter().collect();
    let mut conflicts = given.iter().filter_map(|v| {
        stored
            .get(&v.id)
            .filter(|held| !same_source(held, &v.source_uri))
            .map(|held| (v, held))
    });
    let Some((first, held)) = conflicts.next() else {
        return Ok(());
    };
    Err(StoreError::SourceConflict {
        video_id: first.id.clone(),
        stored: held.clone(),
        given: first.source_uri.clone(),
        others: conflicts.count(),
    })
}

/// A lease on a video as the store sees it: the fencing epoch the commit must carry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lease {
    pub video_id: String,
    pub epoch: i64,
}

/// How an attempt ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Completed,
    Failed,
    Lost,
    Released,
}

impl Outcome {
    fn as_str(self) -> &'static str {
        match self {
            Outcome::Completed => "completed",
            Outcome::Failed => "failed",
            Outcome::Lost => "lost",
            Outcome::Released => "released",
        }
    }
}

/// What a successful commit wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CommitReceipt {
    pub frames: u64,
    pub pairs: u64,
    pub frame_pairs: u64,
    /// The epoch whose results were replaced, if the video had been committed before.
    pub replaced_epoch: Option<i64>,
}

/// A video's bookkeeping as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoRecord {
    pub id: String,
    pub job_id: i64,
    pub state: String,
    pub attempts: i32,
    pub last_error: Option<String>,
    pub current_epoch: i64,
    pub committed_epoch: Option<i64>,
    pub stale_commits: i32,
    pub frame_count: Option<i32>,
    pub pair_count: Option<i32>,
    /// Where the video came from (`file://…`, `https://…`, `youtube:…`).
    pub source_uri: String,
    /// The panorama's size, frame rate and length as submitted or probed, where known.
    pub width: Option<i32>,
    pub height: Option<i32>,
    pub fps: Option<f64>,
    pub duration_s: Option<f64>,
}

/// The columns both backends select for a [`VideoRecord`], in this order.
pub(crate) const VIDEO_COLUMNS: &str = "id, job_id, state, attempts, last_error, current_epoch, committed_epoch, stale_commits, frame_count, pair_count, source_uri, width, height, fps, duration_s";

pub(crate) type VideoRow = (
    String,
    i64,
    String,
    i32,
    Option<String>,
    i64,
    Option<i64>,
    i32,
    Option<i32>,
    Option<i32>,
    String,
    Option<i32>,
    Option<i32>,
    Option<f64>,
    Option<f64>,
);

impl From<VideoRow> for VideoRecord {
    fn from(r: VideoRow) -> Self {
        VideoRecord {
            id: r.0,
            job_id: r.1,
            state: r.2,
            attempts: r.3,
            last_error: r.4,
            current_epoch: r.5,
            committed_epoch: r.6,
            stale_commits: r.7,
            frame_count: r.8,
            pair_count: r.9,
            source_uri: r.10,
            width: r.11,
            height: r.12,
            fps: r.13,
            duration_s: r.14,
        }
    }
}

/// A view pair as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredPair {
    pub frame_a: u32,
    pub frame_b: u32,
    pub view_a: u16,
    pub view_b: u16,
    pub time_a_s: f64,
    pub time_b_s: f64,
    pub a: Angles,
    pub b: Angles,
    pub fov_deg: f64,
    pub size_px: u32,
    pub mu: f64,
    pub rotation: Quaternion,
    pub translation_m: Option<[f64; 3]>,
    /// Unit direction of the translation ([`PairRow::translation_direction`]); for rows stored
    /// before the column existed, the metric translation's direction, or `None` without one.
    pub translation_direction: Option<[f64; 3]>,
    pub scale_source: String,
    /// The scale came from neighbouring frame pairs ([`PairRow::scale_borrowed`]).
    pub scale_borrowed: bool,
    pub found_by: String,
    pub refined: bool,
    /// As [`PairRow::agrees_with_frame_pair`]; `None` for rows stored before the column
    /// existed (nobody compared them).
    pub agrees_with_frame_pair: Option<bool>,
}

/// A frame pair's panorama-to-panorama pose as stored, with its frames' times.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredFramePair {
    pub frame_a: u32,
    pub frame_b: u32,
    pub time_a_s: f64,
    pub time_b_s: f64,
    pub rotation: Quaternion,
    pub translation_m: Option<[f64; 3]>,
    /// As [`FramePairRow::translation_direction`]; `None` for SQLite rows stored before the
    /// column existed (see migrations/README.md).
    pub translation_direction: Option<[f64; 3]>,
    pub scale_source: String,
    pub scale_borrowed: bool,
    pub view_pairs: u32,
}

impl StoredFramePair {
    /// What storing `row` gives back, its frames' times read from `frames`; `None` when
    /// `frames` lacks one of them (the store refuses such a row).
    pub fn from_row(row: &FramePairRow, frames: &[FrameRow]) -> Option<Self> {
        let time = |index: u32| frames.iter().find(|f| f.index == index).map(|f| f.time_s);
        Some(StoredFramePair {
            frame_a: row.frame_a,
            frame_b: row.frame_b,
            time_a_s: time(row.frame_a)?,
            time_b_s: time(row.frame_b)?,
            rotation: row.rotation,
            translation_m: row.translation_m,
            translation_direction: row.translation_direction,
            scale_source: row.scale_source.as_str().into(),
            scale_borrowed: row.scale_borrowed,
            view_pairs: row.view_pairs,
        })
    }
}

impl From<&PairRow> for StoredPair {
    /// What storing `row` gives back.
    fn from(row: &PairRow) -> Self {
        StoredPair {
            frame_a: row.frame_a,
            frame_b: row.frame_b,
            view_a: row.view_a,
            view_b: row.view_b,
            time_a_s: row.time_a_s,
            time_b_s: row.time_b_s,
            a: row.a,
            b: row.b,
            fov_deg: row.fov_deg,
            size_px: row.size_px,
            mu: row.mu,
            rotation: row.rotation,
            translation_m: row.translation_m,
            translation_direction: row.translation_direction,
            scale_source: row.scale_source.as_str().into(),
            scale_borrowed: row.scale_borrowed,
            found_by: row.found_by.as_str().into(),
            refined: row.refined,
            agrees_with_frame_pair: Some(row.agrees_with_frame_pair),
        }
    }
}

/// Row counts of one video's results.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResultCounts {
    pub frames: i64,
    pub pairs: i64,
    pub frame_pairs: i64,
}

/// Where a commit stops on purpose, for testing that a commit dying half-way changes nothing.
#[doc(hidden)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    AfterPairs,
}

#[derive(Debug, Clone)]
enum Backend {
    Postgres(sqlx::PgPool),
    Sqlite(sqlx::SqlitePool),
}

/// The store, over Postgres or SQLite.
#[derive(Debug, Clone)]
pub struct Store {
    backend: Backend,
}

macro_rules! dispatch {
    ($self:ident, $pool:ident => $body:expr) => {
        match &$self.backend {
            Backend::Postgres($pool) => {
                use postgres as backend;
                $body
            }
            Backend::Sqlite($pool) => {
                use sqlite as backend;
                $body
            }
        }
    };
}

/// How long the coordinator and the workers wait at start for a database that is not up yet
/// ([`Store::connect_waiting`]): long enough for a Postgres started beside them to come up.
pub const WAIT_FOR_DATABASE: Duration = Duration::from_secs(30);

/// Longest one connection attempt may take: a host that drops packets never refuses.
const CONNECT_ATTEMPT: Duration = Duration::from_secs(10);

/// One connection to Postgres before the pool is built, so that a server that cannot be
/// reached is reported with its cause (the pool retries until its acquire timeout and then
/// says only "pool timed out"), retrying for `wait` what a server not yet up gives: a refused
/// or failed connection, or SQLSTATE 57P03 (the database system is starting up).
async fn reach_postgres(options: &sqlx::postgres::PgConnectOptions, wait: Duration) -> Result<(), StoreError> {
    use sqlx::{ConnectOptions, Connection};
    let deadline = tokio::time::Instant::now() + wait;
    loop {
        let error = match tokio::time::timeout(CONNECT_ATTEMPT, options.connect()).await {
            Ok(Ok(connection)) => {
                // Only the answer mattered; the pool opens its own connections.
                let _ = connection.close().await;
                return Ok(());
            }
            Ok(Err(e)) => e,
            Err(_) => sqlx::Error::Io(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                format!("no answer within {} s", CONNECT_ATTEMPT.as_secs()),
            )),
        };
        let not_up_yet = match &error {
            sqlx::Error::Io(_) => true,
            sqlx::Error::Database(e) => e.code().as_deref() == Some("57P03"),
            _ => false,
        };
        if !not_up_yet || tokio::time::Instant::now() >= deadline {
            return Err(error.into());
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

impl Store {
    /// Connects to `postgres://…` or `sqlite:PATH` (created if missing) / `sqlite::memory:`.
    /// A Postgres server that cannot be reached is an error at once, with its cause.
    pub async fn connect(url: &str) -> Result<Self, StoreError> {
        Self::open(url, true, Duration::ZERO).await
    }

    /// [`Store::connect`] for a service that may start before its database: a Postgres server
    /// that refuses connections, or says it is still starting, is tried again for up to
    /// `wait`; the error then is the last attempt's. An error no retry can mend (a wrong
    /// password, a database that does not exist) is returned at once.
    pub async fn connect_waiting(url: &str, wait: Duration) -> Result<Self, StoreError> {
        Self::open(url, true, wait).await
    }

    /// [`Store::connect_waiting`], creating a missing SQLite file only when `create`
    /// (otherwise it is [`StoreError::NoDatabase`]).
    async fn open(url: &str, create: bool, wait: Duration) -> Result<Self, StoreError> {
        let backend = if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            use std::str::FromStr;
            let options = sqlx::postgres::PgConnectOptions::from_str(url)?;
            reach_postgres(&options, wait).await?;
            let pool = sqlx::postgres::PgPoolOptions::new()
                .max_connections(16)
                .acquire_timeout(Duration::from_secs(30))
                .connect_with(options)
                .await?;
            Backend::Postgres(pool)
        } else if url.starts_with("sqlite:") {
            use std::str::FromStr;
            let options = sqlx::sqlite::SqliteConnectOptions::from_str(url)?;
            if !url.contains(":memory:") {
                let file = options.get_filename();
                if !create && !file.exists() {
                    return Err(StoreError::NoDatabase { url: url.to_owned() });
                }
                // SQLite's own error for this is "unable to open database file".
                match file.parent() {
                    Some(folder) if !folder.as_os_str().is_empty() && !folder.is_dir() => {
                        return Err(StoreError::NoFolder {
                            folder: folder.to_owned(),
                        });
                    }
                    _ => {}
                }
            }
            let options = options
                .create_if_missing(create)
                .foreign_keys(true)
                .journal_mode(sqlx::sqlite::SqliteJournalMode::Wal)
                .busy_timeout(Duration::from_secs(30));
            // An in-memory database exists once per connection: keep exactly one.
            let max = if url.contains(":memory:") { 1 } else { 4 };
            let pool = sqlx::sqlite::SqlitePoolOptions::new()
                .max_connections(max)
                .connect_with(options)
                .await?;
            Backend::Sqlite(pool)
        } else {
            return Err(StoreError::UnsupportedUrl {
                url: shown_database_url(url),
            });
        };
        Ok(Self { backend })
    }

    /// Opens a database that must already hold Huginn's schema, for readers (`huginn eval`):
    /// a SQLite file that does not exist is [`StoreError::NoDatabase`] and is not created, and
    /// a database without the schema is [`StoreError::NoSchema`], rather than a missing
    /// table's SQL error halfway through a read.
    pub async fn open_existing(url: &str) -> Result<Self, StoreError> {
        let store = Self::open(url, false, Duration::ZERO).await?;
        let has_schema: bool = match &store.backend {
            Backend::Postgres(pool) => {
                sqlx::query_scalar("SELECT to_regclass('pairs') IS NOT NULL")
                    .fetch_one(pool)
                    .await?
            }
            Backend::Sqlite(pool) => {
                sqlx::query_scalar(
                    "SELECT EXISTS (SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'pairs')",
                )
                .fetch_one(pool)
                .await?
            }
        };
        if !has_schema {
            return Err(StoreError::NoSchema { url: url.to_owned() });
        }
        Ok(store)
    }

    /// Applies the embedded migrations (idempotent).
    pub async fn migrate(&self) -> Result<(), StoreError> {
        match &self.backend {
            Backend::Postgres(pool) => sqlx::migrate!("../../migrations/postgres").run(pool).await?,
            Backend::Sqlite(pool) => sqlx::migrate!("../../migrations/sqlite").run(pool).await?,
        }
        Ok(())
    }

    /// The coordinator's operations (Postgres only, see [`cluster`]).
    pub fn cluster(&self) -> Result<cluster::Cluster, StoreError> {
        match &self.backend {
            Backend::Postgres(pool) => Ok(cluster::Cluster::new(pool.clone())),
            Backend::Sqlite(_) => Err(StoreError::NeedsPostgres("SQLite")),
        }
    }

    pub fn backend_name(&self) -> &'static str {
        match self.backend {
            Backend::Postgres(_) => "postgres",
            Backend::Sqlite(_) => "sqlite",
        }
    }

    /// The id of a parameter set, stored once: the same parameters always get the same id.
    pub async fn parameter_set(&self, parameters: &serde_json::Value) -> Result<i64, StoreError> {
        // serde_json's maps are ordered by key, so this text is canonical.
        let canonical = serde_json::to_string(parameters).expect("JSON values serialise");
        let digest = sha256_hex(canonical.as_bytes());
        dispatch!(self, pool => backend::parameter_set(pool, &digest, &canonical).await)
    }

    /// Creates a job, or returns the existing one with the same idempotency key.
    pub async fn create_job(&self, job: &NewJob) -> Result<i64, StoreError> {
        dispatch!(self, pool => backend::create_job(pool, job).await)
    }

    /// Adds videos to a job. A video already known keeps its state and results. An id the
    /// store holds from another source ([`same_source`]) is [`StoreError::SourceConflict`],
    /// and then none of the call's videos is added.
    pub async fn add_videos(&self, job_id: i64, videos: &[NewVideo]) -> Result<u64, StoreError> {
        dispatch!(self, pool => backend::add_videos(pool, job_id, videos).await)
    }

    /// Starts an attempt: raises the video's epoch, marks it leased, and records the attempt.
    /// The returned epoch is the fence every later write of this attempt must carry.
    pub async fn lease(&self, video_id: &str, worker: &str) -> Result<Lease, StoreError> {
        dispatch!(self, pool => backend::lease(pool, video_id, worker).await)
    }

    /// Records how an attempt ended (no-op if a newer lease exists for the video).
    pub async fn finish_attempt(&self, lease: &Lease, outcome: Outcome, error: Option<&str>) -> Result<(), StoreError> {
        dispatch!(self, pool => backend::finish_attempt(pool, lease, outcome.as_str(), error).await)
    }

    /// The fenced commit (see the crate docs).
    pub async fn commit(&self, lease: &Lease, results: &VideoResults) -> Result<CommitReceipt, StoreError> {
        self.commit_with_fault(lease, results, None).await
    }

    #[doc(hidden)]
    pub async fn commit_with_fault(
        &self,
        lease: &Lease,
        results: &VideoResults,
        fault: Option<Fault>,
    ) -> Result<CommitReceipt, StoreError> {
        results.validate().map_err(|p| StoreError::InvalidRow {
            video_id: lease.video_id.clone(),
            row: p.row,
            problem: p.problem,
        })?;
        let outcome = dispatch!(self, pool => backend::commit(pool, lease, results, fault).await);
        if let Err(StoreError::StaleEpoch { .. }) = &outcome {
            // Counted outside the rolled-back transaction, so the count survives.
            dispatch!(self, pool => backend::count_stale(pool, &lease.video_id).await)?;
            tracing::warn!(video_id = %lease.video_id, epoch = lease.epoch, "stale commit rejected");
        }
        outcome
    }

    /// One numeric column of a query, in order (tests of the analyst views).
    #[doc(hidden)]
    pub async fn numbers_for_tests(&self, sql: &'static str) -> Result<Vec<Option<f64>>, StoreError> {
        let rows: Vec<(Option<f64>,)> = match &self.backend {
            Backend::Postgres(pool) => sqlx::query_as(sql).fetch_all(pool).await?,
            Backend::Sqlite(pool) => sqlx::query_as(sql).fetch_all(pool).await?,
        };
        Ok(rows.into_iter().map(|(v,)| v).collect())
    }

    /// Runs one statement as is, bypassing validation (tests of the schema's constraints).
    #[doc(hidden)]
    pub async fn execute_raw_for_tests(&self, sql: &'static str) -> Result<(), StoreError> {
        match &self.backend {
            Backend::Postgres(pool) => sqlx::query(sql).execute(pool).await.map(drop)?,
            Backend::Sqlite(pool) => sqlx::query(sql).execute(pool).await.map(drop)?,
        }
        Ok(())
    }

    pub async fn video(&self, video_id: &str) -> Result<VideoRecord, StoreError> {
        dispatch!(self, pool => backend::video(pool, video_id).await)
    }

    pub async fn result_counts(&self, video_id: &str) -> Result<ResultCounts, StoreError> {
        dispatch!(self, pool => backend::result_counts(pool, video_id).await)
    }

    /// A video's stored view pairs, in key order (what `huginn eval` reads).
    pub async fn stored_pairs(&self, video_id: &str) -> Result<Vec<StoredPair>, StoreError> {
        dispatch!(self, pool => backend::stored_pairs(pool, video_id).await)
    }

    /// A video's frame pairs, in frame order; empty for an unknown video.
    pub async fn stored_frame_pairs(&self, video_id: &str) -> Result<Vec<StoredFramePair>, StoreError> {
        dispatch!(self, pool => backend::stored_frame_pairs(pool, video_id).await)
    }

    /// The ids of up to `limit` videos with stored results (committed, whatever their state now),
    /// in id order: what a reader that was given an unknown id can offer instead.
    pub async fn mined_video_ids(&self, limit: usize) -> Result<Vec<String>, StoreError> {
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        dispatch!(self, pool => backend::mined_video_ids(pool, limit).await)
    }

    /// The times of a video's stored frames, in frame order.
    pub async fn frame_times(&self, video_id: &str) -> Result<Vec<f64>, StoreError> {
        dispatch!(self, pool => backend::frame_times(pool, video_id).await)
    }

    /// The summary its last commit stored, if any.
    pub async fn summary(&self, video_id: &str) -> Result<Option<serde_json::Value>, StoreError> {
        dispatch!(self, pool => backend::summary(pool, video_id).await)
    }

    /// The parameter set the video's stored results were mined with: its pairs' (all of one
    /// commit share it), or its job's when it has no pairs.
    pub async fn mined_parameters(&self, video_id: &str) -> Result<serde_json::Value, StoreError> {
        dispatch!(self, pool => backend::mined_parameters(pool, video_id).await)
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}
