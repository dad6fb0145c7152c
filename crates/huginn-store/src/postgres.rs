//! The Postgres backend. Results go in with COPY (text format) inside the commit's
//! transaction: the fastest bulk path Postgres has, and still all-or-nothing.

use crate::model::*;
use crate::{CommitReceipt, Fault, Lease, ResultCounts, StoreError, StoredFramePair, StoredPair, VideoRecord};
use sqlx::PgPool;
use std::fmt::Write;

crate::common::dialect_neutral_queries!(PgPool, sqlx::PgConnection);

pub(crate) async fn parameter_set(pool: &PgPool, digest: &str, canonical: &str) -> Result<i64, StoreError> {
    sqlx::query(
        "INSERT INTO parameter_sets (digest, parameters) VALUES ($1, $2::jsonb) ON CONFLICT (digest) DO NOTHING",
    )
    .bind(digest)
    .bind(canonical)
    .execute(pool)
    .await?;
    let (id,): (i64,) = sqlx::query_as("SELECT id FROM parameter_sets WHERE digest = $1")
        .bind(digest)
        .fetch_one(pool)
        .await?;
    Ok(id)
}

pub(crate) async fn add_videos(pool: &PgPool, job_id: i64, videos: &[NewVideo]) -> Result<u64, StoreError> {
    let mut tx = pool.begin().await?;
    let added = insert_videos(&mut tx, job_id, videos).await?;
    tx.commit().await?;
    Ok(added)
}

/// Inserts the videos the store does not know yet, inside the caller's transaction, and
/// updates the job's count. Returns how many were new. A known id from another source is
/// [`StoreError::SourceConflict`], and the caller's transaction must then roll back.
pub(crate) async fn insert_videos(
    tx: &mut sqlx::Transaction<'_, sqlx::Postgres>,
    job_id: i64,
    videos: &[NewVideo],
) -> Result<u64, StoreError> {
    let col = |f: fn(&NewVideo) -> Option<String>| videos.iter().map(f).collect::<Vec<_>>();
    let added = sqlx::query(
        "INSERT INTO videos (id, job_id, source_uri, title, duration_s, category, width, height, fps, metadata, projection)
         SELECT u.id, $1, u.source_uri, u.title, u.duration_s, u.category, u.width, u.height, u.fps, u.metadata::jsonb, u.projection
         FROM UNNEST($2::text[], $3::text[], $4::text[], $5::float8[], $6::text[], $7::int[], $8::int[], $9::float8[], $10::text[], $11::text[])
              AS u(id, source_uri, title, duration_s, category, width, height, fps, metadata, projection)
         ON CONFLICT (id) DO NOTHING",
    )
    .bind(job_id)
    .bind(videos.iter().map(|v| v.id.clone()).collect::<Vec<_>>())
    .bind(videos.iter().map(|v| v.source_uri.clone()).collect::<Vec<_>>())
    .bind(col(|v| v.title.clone()))
    .bind(videos.iter().map(|v| v.duration_s).collect::<Vec<_>>())
    .bind(col(|v| v.category.clone()))
    .bind(videos.iter().map(|v| v.width).collect::<Vec<_>>())
    .bind(videos.iter().map(|v| v.height).collect::<Vec<_>>())
    .bind(videos.iter().map(|v| v.fps).collect::<Vec<_>>())
    .bind(videos.iter().map(|v| metadata_text(&v.metadata)).collect::<Vec<_>>())
    .bind(col(|v| v.projection.clone()))
    .execute(&mut **tx)
    .await?
    .rows_affected();
    if added < videos.len() as u64 {
        // Read after the insert, so that a concurrent call's video of the same id, which the
        // insert waited for, is seen here too.
        let stored: Vec<(String, String)> = sqlx::query_as("SELECT id, source_uri FROM videos WHERE id = ANY($1)")
            .bind(videos.iter().map(|v| v.id.as_str()).collect::<Vec<_>>())
            .fetch_all(&mut **tx)
            .await?;
        crate::refuse_other_sources(videos, stored)?;
    }
    sqlx::query("UPDATE jobs SET video_count = (SELECT count(*) FROM videos WHERE job_id = $1), updated_at = now() WHERE id = $1")
        .bind(job_id)
        .execute(&mut **tx)
        .await?;
    Ok(added)
}

pub(crate) fn metadata_text(v: &serde_json::Value) -> String {
    if v.is_null() { "{}".into() } else { v.to_string() }
}

pub(crate) async fn commit(
    pool: &PgPool,
    lease: &Lease,
    results: &VideoResults,
    fault: Option<Fault>,
) -> Result<CommitReceipt, StoreError> {
    let mut tx = pool.begin().await?;
    // The row lock orders concurrent commits of one video; the epoch check is the fence.
    let previous = fence_and_clear(
        &mut tx,
        lease,
        results,
        "SELECT id FROM videos WHERE id = $1 FOR UPDATE",
    )
    .await?;
    let v = &lease.video_id;
    let frames = copy(
        &mut tx,
        "COPY frames (video_id, frame_index, time_s, width, height) FROM STDIN",
        |buf| {
            for f in &results.frames {
                row(buf, &[&text(v), &f.index, &f.time_s, &f.width, &f.height]);
            }
        },
    )
    .await?;
    let pairs = copy(&mut tx, &format!("COPY pairs ({PAIR_COLUMNS}) FROM STDIN"), |buf| {
        for p in &results.pairs {
            pair_row(buf, v, p, results.parameter_set_id, lease.epoch);
        }
    })
    .await?;
    if fault == Some(Fault::AfterPairs) {
        return Err(StoreError::Interrupted("pairs"));
    }
    let frame_pairs = copy(
        &mut tx,
        &format!("COPY frame_pairs ({FRAME_PAIR_COLUMNS}) FROM STDIN"),
        |buf| {
            for fp in &results.frame_pairs {
                let (t, d) = (fp.translation_m, fp.translation_direction);
                row(
                    buf,
                    &[
                        &text(v),
                        &fp.frame_a,
                        &fp.frame_b,
                        &fp.rotation.w,
                        &fp.rotation.x,
                        &fp.rotation.y,
                        &fp.rotation.z,
                        &t.map(|t| t[0]),
                        &t.map(|t| t[1]),
                        &t.map(|t| t[2]),
                        &d.map(|d| d[0]),
                        &d.map(|d| d[1]),
                        &d.map(|d| d[2]),
                        &fp.sigma,
                        &text(fp.scale_source.as_str()),
                        &fp.scale_borrowed,
                        &fp.view_pairs,
                        &lease.epoch,
                    ],
                );
            }
        },
    )
    .await?;
    sqlx::query(
        "UPDATE videos SET committed_epoch = $2, state = 'done', frame_count = $3, pair_count = $4,
                summary = $5::jsonb, last_error = NULL, updated_at = now() WHERE id = $1",
    )
    .bind(v)
    .bind(lease.epoch)
    .bind(frames as i32)
    .bind(pairs as i32)
    .bind(metadata_text(&results.summary))
    .execute(&mut *tx)
    .await?;
    sqlx::query("UPDATE attempts SET outcome = 'completed', ended_at = now() WHERE video_id = $1 AND epoch = $2")
        .bind(v)
        .bind(lease.epoch)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(CommitReceipt {
        frames,
        pairs,
        frame_pairs,
        replaced_epoch: previous,
    })
}

pub const PAIR_COLUMNS: &str = "video_id, frame_a, frame_b, view_a, view_b, time_a_s, time_b_s, \
    yaw_a_deg, pitch_a_deg, yaw_b_deg, pitch_b_deg, initial_yaw_a_deg, initial_pitch_a_deg, initial_yaw_b_deg, \
    initial_pitch_b_deg, fov_deg, size_px, mu, qw, qx, qy, qz, rotation_deg, tx_m, ty_m, tz_m, translation_norm_m, \
    dir_x, dir_y, dir_z, sigma, scale_source, scale_borrowed, found_by, \
    refined, agrees_with_frame_pair, model_name, model_version, parameter_set_id, lease_epoch";

pub(crate) const FRAME_PAIR_COLUMNS: &str = "video_id, frame_a, frame_b, qw, qx, qy, qz, tx_m, ty_m, tz_m, dir_x, dir_y, dir_z, \
    sigma, scale_source, scale_borrowed, view_pairs, lease_epoch";

/// One pair as a COPY text row (public for the benchmark, which copies the same bytes into
/// a bare table).
#[doc(hidden)]
pub fn pair_row(buf: &mut String, video_id: &str, p: &PairRow, parameter_set_id: i64, epoch: i64) {
    let (t, d) = (p.translation_m, p.translation_direction);
    row(
        buf,
        &[
            &text(video_id),
            &p.frame_a,
            &p.frame_b,
            &p.view_a,
            &p.view_b,
            &p.time_a_s,
            &p.time_b_s,
            &p.a.yaw_deg,
            &p.a.pitch_deg,
            &p.b.yaw_deg,
            &p.b.pitch_deg,
            &p.initial_a.yaw_deg,
            &p.initial_a.pitch_deg,
            &p.initial_b.yaw_deg,
            &p.initial_b.pitch_deg,
            &p.fov_deg,
            &p.size_px,
            &p.mu,
            &p.rotation.w,
            &p.rotation.x,
            &p.rotation.y,
            &p.rotation.z,
            &p.rotation.angle_deg(),
            &t.map(|t| t[0]),
            &t.map(|t| t[1]),
            &t.map(|t| t[2]),
            &p.translation_norm_m(),
            &d.map(|d| d[0]),
            &d.map(|d| d[1]),
            &d.map(|d| d[2]),
            &p.sigma,
            &text(p.scale_source.as_str()),
            &p.scale_borrowed,
            &text(p.found_by.as_str()),
            &p.refined,
            &p.agrees_with_frame_pair,
            &text(&p.model_name),
            &text(&p.model_version),
            &parameter_set_id,
            &epoch,
        ],
    );
}

/// A value in COPY's text format.
pub(crate) trait CopyField {
    fn write(&self, buf: &mut String);
}

/// Text, escaped for COPY (backslash, tab, newline, carriage return).
pub(crate) struct Text<'a>(&'a str);

pub(crate) fn text(s: &str) -> Text<'_> {
    Text(s)
}

impl CopyField for Text<'_> {
    fn write(&self, buf: &mut String) {
        for c in self.0.chars() {
            match c {
                '\\' => buf.push_str("\\\\"),
                '\t' => buf.push_str("\\t"),
                '\n' => buf.push_str("\\n"),
                '\r' => buf.push_str("\\r"),
                c => buf.push(c),
            }
        }
    }
}

macro_rules! display_field {
    ($($t:ty),*) => {$(
        impl CopyField for $t {
            fn write(&self, buf: &mut String) {
                // Display of floats is the shortest text that reads back to the same value.
                let _ = write!(buf, "{}", self);
            }
        }
    )*};
}
display_field!(f64, u32, u16, i64);

impl CopyField for bool {
    fn write(&self, buf: &mut String) {
        buf.push(if *self { 't' } else { 'f' });
    }
}

impl<T: CopyField> CopyField for Option<T> {
    fn write(&self, buf: &mut String) {
        match self {
            Some(v) => v.write(buf),
            None => buf.push_str("\\N"),
        }
    }
}

pub(crate) fn row(buf: &mut String, fields: &[&dyn CopyField]) {
    for (i, f) in fields.iter().enumerate() {
        if i > 0 {
            buf.push('\t');
        }
        f.write(buf);
    }
    buf.push('\n');
}

/// Runs one COPY with the rows `fill` writes, in chunks so memory stays bounded.
async fn copy(
    conn: &mut sqlx::PgConnection,
    statement: &str,
    fill: impl FnOnce(&mut String),
) -> Result<u64, StoreError> {
    let mut buf = String::new();
    fill(&mut buf);
    let mut copy = conn.copy_in_raw(statement).await?;
    for chunk in buf.as_bytes().chunks(1 << 20) {
        copy.send(chunk).await?;
    }
    Ok(copy.finish().await?)
}
