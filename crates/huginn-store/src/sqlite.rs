//! The SQLite backend, for `huginn mine` on one machine. Same schema and semantics as
//! Postgres; SQLite has one writer at a time, so a commit takes the write lock first.

use crate::model::*;
use crate::postgres::metadata_text;
use crate::{CommitReceipt, Fault, Lease, ResultCounts, StoreError, StoredFramePair, StoredPair, VideoRecord};
use sqlx::SqlitePool;

crate::common::dialect_neutral_queries!(SqlitePool, sqlx::SqliteConnection);

pub(crate) async fn parameter_set(pool: &SqlitePool, digest: &str, canonical: &str) -> Result<i64, StoreError> {
    sqlx::query("INSERT INTO parameter_sets (digest, parameters) VALUES (?, ?) ON CONFLICT (digest) DO NOTHING")
        .bind(digest)
        .bind(canonical)
        .execute(pool)
        .await?;
    let (id,): (i64,) = sqlx::query_as("SELECT id FROM parameter_sets WHERE digest = ?")
        .bind(digest)
        .fetch_one(pool)
        .await?;
    Ok(id)
}

pub(crate) async fn add_videos(pool: &SqlitePool, job_id: i64, videos: &[NewVideo]) -> Result<u64, StoreError> {
    let mut tx = pool.begin().await?;
    let mut added = 0;
    let mut known = Vec::new();
    for v in videos {
        let inserted = sqlx::query(
            "INSERT INTO videos (id, job_id, source_uri, title, duration_s, category, width, height, fps, metadata, projection)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT (id) DO NOTHING",
        )
        .bind(&v.id)
        .bind(job_id)
        .bind(&v.source_uri)
        .bind(&v.title)
        .bind(v.duration_s)
        .bind(&v.category)
        .bind(v.width)
        .bind(v.height)
        .bind(v.fps)
        .bind(metadata_text(&v.metadata))
        .bind(&v.projection)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if inserted == 0 {
            let (stored,): (String,) = sqlx::query_as("SELECT source_uri FROM videos WHERE id = ?")
                .bind(&v.id)
                .fetch_one(&mut *tx)
                .await?;
            known.push((v.id.clone(), stored));
        }
        added += inserted;
    }
    // Returning early drops the transaction, which rolls back the videos inserted above.
    crate::refuse_other_sources(videos, known)?;
    sqlx::query(
        "UPDATE jobs SET video_count = (SELECT count(*) FROM videos WHERE job_id = ?1), updated_at = CURRENT_TIMESTAMP
         WHERE id = ?1",
    )
    .bind(job_id)
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(added)
}

/// `INSERT INTO table (columns) VALUES (?, …)`, one placeholder a column: the column lists
/// are Postgres's COPY lists, so both backends write the same columns in the same order.
fn insert_statement(table: &str, columns: &str) -> String {
    let placeholders = vec!["?"; columns.split(',').count()].join(", ");
    format!("INSERT INTO {table} ({columns}) VALUES ({placeholders})")
}

pub(crate) async fn commit(
    pool: &SqlitePool,
    lease: &Lease,
    results: &VideoResults,
    fault: Option<Fault>,
) -> Result<CommitReceipt, StoreError> {
    let mut tx = pool.begin().await?;
    // A write first takes SQLite's write lock, so concurrent commits queue here (busy
    // timeout) instead of both reading the epoch and then deadlocking on the upgrade.
    let previous = fence_and_clear(
        &mut tx,
        lease,
        results,
        "UPDATE videos SET updated_at = updated_at WHERE id = $1",
    )
    .await?;
    let v = &lease.video_id;
    for f in &results.frames {
        sqlx::query("INSERT INTO frames (video_id, frame_index, time_s, width, height) VALUES (?, ?, ?, ?, ?)")
            .bind(v)
            .bind(f.index)
            .bind(f.time_s)
            .bind(f.width)
            .bind(f.height)
            .execute(&mut *tx)
            .await?;
    }
    let insert_pair = insert_statement("pairs", crate::postgres::PAIR_COLUMNS);
    for p in &results.pairs {
        let (t, d) = (p.translation_m, p.translation_direction);
        sqlx::query(sqlx::AssertSqlSafe(insert_pair.as_str()))
            .bind(v)
            .bind(p.frame_a)
            .bind(p.frame_b)
            .bind(p.view_a)
            .bind(p.view_b)
            .bind(p.time_a_s)
            .bind(p.time_b_s)
            .bind(p.a.yaw_deg)
            .bind(p.a.pitch_deg)
            .bind(p.b.yaw_deg)
            .bind(p.b.pitch_deg)
            .bind(p.initial_a.yaw_deg)
            .bind(p.initial_a.pitch_deg)
            .bind(p.initial_b.yaw_deg)
            .bind(p.initial_b.pitch_deg)
            .bind(p.fov_deg)
            .bind(p.size_px)
            .bind(p.mu)
            .bind(p.rotation.w)
            .bind(p.rotation.x)
            .bind(p.rotation.y)
            .bind(p.rotation.z)
            .bind(p.rotation.angle_deg())
            .bind(t.map(|t| t[0]))
            .bind(t.map(|t| t[1]))
            .bind(t.map(|t| t[2]))
            .bind(p.translation_norm_m())
            .bind(d.map(|d| d[0]))
            .bind(d.map(|d| d[1]))
            .bind(d.map(|d| d[2]))
            .bind(p.sigma)
            .bind(p.scale_source.as_str())
            .bind(p.scale_borrowed)
            .bind(p.found_by.as_str())
            .bind(p.refined)
            .bind(p.agrees_with_frame_pair)
            .bind(&p.model_name)
            .bind(&p.model_version)
            .bind(results.parameter_set_id)
            .bind(lease.epoch)
            .execute(&mut *tx)
            .await?;
    }
    if fault == Some(Fault::AfterPairs) {
        return Err(StoreError::Interrupted("pairs"));
    }
    let insert_frame_pair = insert_statement("frame_pairs", crate::postgres::FRAME_PAIR_COLUMNS);
    for fp in &results.frame_pairs {
        let (t, d) = (fp.translation_m, fp.translation_direction);
        sqlx::query(sqlx::AssertSqlSafe(insert_frame_pair.as_str()))
            .bind(v)
            .bind(fp.frame_a)
            .bind(fp.frame_b)
            .bind(fp.rotation.w)
            .bind(fp.rotation.x)
            .bind(fp.rotation.y)
            .bind(fp.rotation.z)
            .bind(t.map(|t| t[0]))
            .bind(t.map(|t| t[1]))
            .bind(t.map(|t| t[2]))
            .bind(d.map(|d| d[0]))
            .bind(d.map(|d| d[1]))
            .bind(d.map(|d| d[2]))
            .bind(fp.sigma)
            .bind(fp.scale_source.as_str())
            .bind(fp.scale_borrowed)
            .bind(fp.view_pairs)
            .bind(lease.epoch)
            .execute(&mut *tx)
            .await?;
    }
    sqlx::query(
        "UPDATE videos SET committed_epoch = ?2, state = 'done', frame_count = ?3, pair_count = ?4, summary = ?5,
                last_error = NULL, updated_at = CURRENT_TIMESTAMP WHERE id = ?1",
    )
    .bind(v)
    .bind(lease.epoch)
    .bind(results.frames.len() as i64)
    .bind(results.pairs.len() as i64)
    .bind(metadata_text(&results.summary))
    .execute(&mut *tx)
    .await?;
    sqlx::query(
        "UPDATE attempts SET outcome = 'completed', ended_at = CURRENT_TIMESTAMP WHERE video_id = ? AND epoch = ?",
    )
    .bind(v)
    .bind(lease.epoch)
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(CommitReceipt {
        frames: results.frames.len() as u64,
        pairs: results.pairs.len() as u64,
        frame_pairs: results.frame_pairs.len() as u64,
        replaced_epoch: previous,
    })
}
