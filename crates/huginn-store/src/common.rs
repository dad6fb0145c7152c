//! Queries written once for both backends: the SQL below is valid in Postgres and SQLite
//! alike (`$n` placeholders, which sqlx binds by number on both; `CURRENT_TIMESTAMP`). A
//! macro rather than generic code, because sqlx's generic executor bounds would drown the
//! queries.

macro_rules! dialect_neutral_queries {
    ($pool:ty, $conn:ty) => {
        /// The fence of a commit, inside its transaction: `lock` takes the video row's write
        /// lock, then the epoch must still be the current one and the parameter set must
        /// exist; the previous run's rows are cleared. Returns the epoch they came from.
        async fn fence_and_clear(
            conn: &mut $conn,
            lease: &Lease,
            results: &VideoResults,
            lock: &'static str,
        ) -> Result<Option<i64>, StoreError> {
            sqlx::query(lock).bind(&lease.video_id).execute(&mut *conn).await?;
            let locked: Option<(i64, Option<i64>)> =
                sqlx::query_as("SELECT current_epoch, committed_epoch FROM videos WHERE id = $1")
                    .bind(&lease.video_id)
                    .fetch_optional(&mut *conn)
                    .await?;
            let (current, previous) = locked.ok_or_else(|| StoreError::UnknownVideo(lease.video_id.clone()))?;
            if current != lease.epoch {
                return Err(StoreError::StaleEpoch {
                    video_id: lease.video_id.clone(),
                    epoch: lease.epoch,
                    current,
                });
            }
            // Pairs carry no per-row foreign keys (see the schema): their references are
            // checked here, once — frames by validation, the parameter set by this lookup.
            let known: Option<(i64,)> = sqlx::query_as("SELECT id FROM parameter_sets WHERE id = $1")
                .bind(results.parameter_set_id)
                .fetch_optional(&mut *conn)
                .await?;
            if known.is_none() {
                return Err(StoreError::InvalidRow {
                    video_id: lease.video_id.clone(),
                    row: "results".into(),
                    problem: format!("parameter set {} does not exist", results.parameter_set_id),
                });
            }
            // Children first (pairs and frame pairs reference frames).
            for delete in [
                "DELETE FROM pairs WHERE video_id = $1",
                "DELETE FROM frame_pairs WHERE video_id = $1",
                "DELETE FROM frames WHERE video_id = $1",
            ] {
                sqlx::query(delete).bind(&lease.video_id).execute(&mut *conn).await?;
            }
            Ok(previous)
        }

        pub(crate) async fn create_job(pool: &$pool, job: &NewJob) -> Result<i64, StoreError> {
            let inserted: Option<(i64,)> = sqlx::query_as(
                "INSERT INTO jobs (idempotency_key, parameter_set_id, priority) VALUES ($1, $2, $3)
                 ON CONFLICT (idempotency_key) DO NOTHING RETURNING id",
            )
            .bind(&job.idempotency_key)
            .bind(job.parameter_set_id)
            .bind(job.priority)
            .fetch_optional(pool)
            .await?;
            if let Some((id,)) = inserted {
                return Ok(id);
            }
            let (id,): (i64,) = sqlx::query_as("SELECT id FROM jobs WHERE idempotency_key = $1")
                .bind(&job.idempotency_key)
                .fetch_one(pool)
                .await?;
            Ok(id)
        }

        pub(crate) async fn lease(pool: &$pool, video_id: &str, worker: &str) -> Result<Lease, StoreError> {
            let mut tx = pool.begin().await?;
            let row: Option<(i64,)> = sqlx::query_as(
                "UPDATE videos SET current_epoch = current_epoch + 1, attempts = attempts + 1, state = 'leased', updated_at = CURRENT_TIMESTAMP
                 WHERE id = $1 RETURNING current_epoch",
            )
            .bind(video_id)
            .fetch_optional(&mut *tx)
            .await?;
            let (epoch,) = row.ok_or_else(|| StoreError::UnknownVideo(video_id.to_owned()))?;
            // Whoever held the video before has lost it.
            sqlx::query("UPDATE attempts SET outcome = 'lost', ended_at = CURRENT_TIMESTAMP WHERE video_id = $1 AND outcome = 'running'")
                .bind(video_id)
                .execute(&mut *tx)
                .await?;
            sqlx::query("INSERT INTO attempts (video_id, epoch, worker) VALUES ($1, $2, $3)")
                .bind(video_id)
                .bind(epoch)
                .bind(worker)
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
            Ok(Lease {
                video_id: video_id.to_owned(),
                epoch,
            })
        }

        pub(crate) async fn finish_attempt(
            pool: &$pool,
            lease: &Lease,
            outcome: &str,
            error: Option<&str>,
        ) -> Result<(), StoreError> {
            let mut tx = pool.begin().await?;
            sqlx::query(
                "UPDATE attempts SET outcome = $3, error = $4, ended_at = CURRENT_TIMESTAMP WHERE video_id = $1 AND epoch = $2 AND outcome = 'running'",
            )
            .bind(&lease.video_id)
            .bind(lease.epoch)
            .bind(outcome)
            .bind(error)
            .execute(&mut *tx)
            .await?;
            sqlx::query(
                "UPDATE videos SET last_error = coalesce($3, last_error), updated_at = CURRENT_TIMESTAMP,
                        state = CASE $4 WHEN 'failed' THEN 'failed' WHEN 'completed' THEN state ELSE 'queued' END
                 WHERE id = $1 AND current_epoch = $2",
            )
            .bind(&lease.video_id)
            .bind(lease.epoch)
            .bind(error)
            .bind(outcome)
            .execute(&mut *tx)
            .await?;
            tx.commit().await?;
            Ok(())
        }

        pub(crate) async fn count_stale(pool: &$pool, video_id: &str) -> Result<(), StoreError> {
            sqlx::query("UPDATE videos SET stale_commits = stale_commits + 1 WHERE id = $1")
                .bind(video_id)
                .execute(pool)
                .await?;
            Ok(())
        }

        pub(crate) async fn video(pool: &$pool, video_id: &str) -> Result<VideoRecord, StoreError> {
            let sql = format!("SELECT {} FROM videos WHERE id = $1", crate::VIDEO_COLUMNS);
            let row: Option<crate::VideoRow> = sqlx::query_as(sqlx::AssertSqlSafe(sql))
                .bind(video_id)
                .fetch_optional(pool)
                .await?;
            row.map(VideoRecord::from)
                .ok_or_else(|| StoreError::UnknownVideo(video_id.to_owned()))
        }

        pub(crate) async fn result_counts(pool: &$pool, video_id: &str) -> Result<ResultCounts, StoreError> {
            let (frames, pairs, frame_pairs): (i64, i64, i64) = sqlx::query_as(
                "SELECT (SELECT count(*) FROM frames WHERE video_id = $1),
                        (SELECT count(*) FROM pairs WHERE video_id = $1),
                        (SELECT count(*) FROM frame_pairs WHERE video_id = $1)",
            )
            .bind(video_id)
            .fetch_one(pool)
            .await?;
            Ok(ResultCounts {
                frames,
                pairs,
                frame_pairs,
            })
        }
    };
}

pub(crate) use dialect_neutral_queries;
