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

        /// A vector stored as three nullable columns: all three, or none.
        fn all_three(v: [Option<f64>; 3]) -> Option<[f64; 3]> {
            match v {
                [Some(x), Some(y), Some(z)] => Some([x, y, z]),
                _ => None,
            }
        }

        pub(crate) async fn stored_pairs(pool: &$pool, video_id: &str) -> Result<Vec<StoredPair>, StoreError> {
            use sqlx::Row;
            // Casts make the column types the same on both backends.
            let rows = sqlx::query(
                "SELECT CAST(frame_a AS BIGINT), CAST(frame_b AS BIGINT), CAST(view_a AS BIGINT), CAST(view_b AS BIGINT),
                        time_a_s, time_b_s, yaw_a_deg, pitch_a_deg, yaw_b_deg, pitch_b_deg, fov_deg,
                        CAST(size_px AS BIGINT), mu, qw, qx, qy, qz, tx_m, ty_m, tz_m, scale_source, found_by,
                        CAST(CASE WHEN refined THEN 1 ELSE 0 END AS BIGINT),
                        CAST(CASE WHEN scale_borrowed THEN 1 ELSE 0 END AS BIGINT), dir_x, dir_y, dir_z,
                        CAST(CASE WHEN agrees_with_frame_pair THEN 1 WHEN NOT agrees_with_frame_pair THEN 0 END AS BIGINT)
                 FROM pairs WHERE video_id = $1 ORDER BY frame_a, frame_b, view_a, view_b",
            )
            .bind(video_id)
            .fetch_all(pool)
            .await?;
            rows.iter()
                .map(|r| {
                    let f = |i: usize| r.try_get::<f64, _>(i);
                    let t: [Option<f64>; 3] = [r.try_get(17)?, r.try_get(18)?, r.try_get(19)?];
                    let d: [Option<f64>; 3] = [r.try_get(24)?, r.try_get(25)?, r.try_get(26)?];
                    Ok(StoredPair {
                        frame_a: r.try_get::<i64, _>(0)? as u32,
                        frame_b: r.try_get::<i64, _>(1)? as u32,
                        view_a: r.try_get::<i64, _>(2)? as u16,
                        view_b: r.try_get::<i64, _>(3)? as u16,
                        time_a_s: f(4)?,
                        time_b_s: f(5)?,
                        a: Angles { yaw_deg: f(6)?, pitch_deg: f(7)? },
                        b: Angles { yaw_deg: f(8)?, pitch_deg: f(9)? },
                        fov_deg: f(10)?,
                        size_px: r.try_get::<i64, _>(11)? as u32,
                        mu: f(12)?,
                        rotation: Quaternion { w: f(13)?, x: f(14)?, y: f(15)?, z: f(16)? },
                        translation_m: all_three(t),
                        translation_direction: all_three(d),
                        scale_source: r.try_get(20)?,
                        found_by: r.try_get(21)?,
                        refined: r.try_get::<i64, _>(22)? != 0,
                        scale_borrowed: r.try_get::<i64, _>(23)? != 0,
                        agrees_with_frame_pair: r.try_get::<Option<i64>, _>(27)?.map(|a| a != 0),
                    })
                })
                .collect()
        }

        pub(crate) async fn stored_frame_pairs(pool: &$pool, video_id: &str) -> Result<Vec<StoredFramePair>, StoreError> {
            use sqlx::Row;
            let rows = sqlx::query(
                "SELECT CAST(p.frame_a AS BIGINT), CAST(p.frame_b AS BIGINT), a.time_s, b.time_s,
                        p.qw, p.qx, p.qy, p.qz, p.tx_m, p.ty_m, p.tz_m, p.dir_x, p.dir_y, p.dir_z,
                        p.scale_source, CAST(CASE WHEN p.scale_borrowed THEN 1 ELSE 0 END AS BIGINT),
                        CAST(p.view_pairs AS BIGINT)
                 FROM frame_pairs p
                 JOIN frames a ON a.video_id = p.video_id AND a.frame_index = p.frame_a
                 JOIN frames b ON b.video_id = p.video_id AND b.frame_index = p.frame_b
                 WHERE p.video_id = $1 ORDER BY p.frame_a, p.frame_b",
            )
            .bind(video_id)
            .fetch_all(pool)
            .await?;
            rows.iter()
                .map(|r| {
                    let f = |i: usize| r.try_get::<f64, _>(i);
                    Ok(StoredFramePair {
                        frame_a: r.try_get::<i64, _>(0)? as u32,
                        frame_b: r.try_get::<i64, _>(1)? as u32,
                        time_a_s: f(2)?,
                        time_b_s: f(3)?,
                        rotation: Quaternion { w: f(4)?, x: f(5)?, y: f(6)?, z: f(7)? },
                        translation_m: all_three([r.try_get(8)?, r.try_get(9)?, r.try_get(10)?]),
                        translation_direction: all_three([r.try_get(11)?, r.try_get(12)?, r.try_get(13)?]),
                        scale_source: r.try_get(14)?,
                        scale_borrowed: r.try_get::<i64, _>(15)? != 0,
                        view_pairs: r.try_get::<i64, _>(16)? as u32,
                    })
                })
                .collect()
        }

        pub(crate) async fn frame_times(pool: &$pool, video_id: &str) -> Result<Vec<f64>, StoreError> {
            let rows: Vec<(f64,)> = sqlx::query_as("SELECT time_s FROM frames WHERE video_id = $1 ORDER BY frame_index")
                .bind(video_id)
                .fetch_all(pool)
                .await?;
            Ok(rows.into_iter().map(|(t,)| t).collect())
        }

        pub(crate) async fn mined_video_ids(pool: &$pool, limit: i64) -> Result<Vec<String>, StoreError> {
            let rows: Vec<(String,)> = sqlx::query_as("SELECT id FROM videos WHERE committed_epoch IS NOT NULL ORDER BY id LIMIT $1")
                .bind(limit)
                .fetch_all(pool)
                .await?;
            Ok(rows.into_iter().map(|(id,)| id).collect())
        }

        pub(crate) async fn summary(pool: &$pool, video_id: &str) -> Result<Option<serde_json::Value>, StoreError> {
            let text: Option<(Option<String>,)> = sqlx::query_as("SELECT CAST(summary AS TEXT) FROM videos WHERE id = $1")
                .bind(video_id)
                .fetch_optional(pool)
                .await?;
            match text {
                None => Err(StoreError::UnknownVideo(video_id.to_owned())),
                Some((None,)) => Ok(None),
                Some((Some(t),)) => Ok(Some(serde_json::from_str(&t).map_err(|e| StoreError::InvalidRow {
                    video_id: video_id.to_owned(),
                    row: "its summary".into(),
                    problem: format!("not JSON: {e}"),
                })?)),
            }
        }

        pub(crate) async fn mined_parameters(pool: &$pool, video_id: &str) -> Result<serde_json::Value, StoreError> {
            // A commit writes one parameter set on all of a video's pairs; a video with none
            // (yet, or after a run that kept nothing) falls back to its job's.
            let text: Option<(Option<String>,)> = sqlx::query_as(
                "SELECT (SELECT CAST(parameters AS TEXT) FROM parameter_sets WHERE id = COALESCE(
                            (SELECT parameter_set_id FROM pairs WHERE video_id = $1 LIMIT 1),
                            j.parameter_set_id))
                 FROM videos v JOIN jobs j ON j.id = v.job_id WHERE v.id = $1",
            )
            .bind(video_id)
            .fetch_optional(pool)
            .await?;
            match text {
                None => Err(StoreError::UnknownVideo(video_id.to_owned())),
                Some((None,)) => Err(StoreError::InvalidRow {
                    video_id: video_id.to_owned(),
                    row: "its parameter set".into(),
                    problem: "is missing".into(),
                }),
                Some((Some(t),)) => serde_json::from_str(&t).map_err(|e| StoreError::InvalidRow {
                    video_id: video_id.to_owned(),
                    row: "its parameter set".into(),
                    problem: format!("not JSON: {e}"),
                }),
            }
        }
    };
}

pub(crate) use dialect_neutral_queries;
