//! Pair rows per second through the fenced commit, against a raw COPY of the same rows into
//! an equivalent bare table (same columns, plain types, no constraints, keys or indexes), in
//! the same run on the same Postgres.
//!
//! `cargo bench -p huginn-store --bench commit` (Postgres at 127.0.0.1; `HUGINN_TEST_POSTGRES`
//! overrides the server URL).

use huginn_store::bench_support::{PAIR_COLUMNS, pair_row};
use huginn_store::*;
use std::time::Instant;

const FRAMES: u32 = 2_000;
const VIEW_PAIRS_PER_FRAME_PAIR: u16 = 16;

fn results(parameter_set_id: i64) -> VideoResults {
    let frames = (0..FRAMES)
        .map(|i| FrameRow {
            index: i,
            time_s: i as f64,
            width: 3840,
            height: 1920,
        })
        .collect();
    let mut pairs = Vec::new();
    for a in 0..FRAMES - 1 {
        for k in 0..VIEW_PAIRS_PER_FRAME_PAIR {
            let (va, vb) = (k / 4, k % 4);
            let angle = 0.01 * (a % 100) as f64 + 0.001 * k as f64;
            pairs.push(PairRow {
                frame_a: a,
                frame_b: a + 1 + (k as u32 % 3),
                view_a: va,
                view_b: vb,
                time_a_s: a as f64,
                time_b_s: (a + 1 + (k as u32 % 3)) as f64,
                a: Angles {
                    yaw_deg: 90.0 * va as f64 + 0.37,
                    pitch_deg: -1.25,
                },
                b: Angles {
                    yaw_deg: 90.0 * vb as f64 - 0.73,
                    pitch_deg: 2.5,
                },
                initial_a: Angles {
                    yaw_deg: 90.0 * va as f64,
                    pitch_deg: 0.0,
                },
                initial_b: Angles {
                    yaw_deg: 90.0 * vb as f64,
                    pitch_deg: 0.0,
                },
                fov_deg: 90.0,
                size_px: 512,
                mu: 4.0 + angle,
                rotation: Quaternion {
                    w: angle.cos(),
                    x: 0.0,
                    y: angle.sin(),
                    z: 0.0,
                },
                translation_m: Some([0.1 * angle, -0.02, 1.0 + angle]),
                translation_direction: unit_direction([0.1 * angle, -0.02, 1.0 + angle]),
                sigma: Some(1.3),
                scale_source: ScaleSource::CameraHeight,
                scale_borrowed: k % 5 == 0,
                found_by: FoundBy::Window,
                refined: k % 2 == 0,
                agrees_with_frame_pair: k % 7 != 0,
                model_name: "huginn-sift".into(),
                model_version: "0.1.0".into(),
            });
        }
    }
    // frame_b = a + 1 + k % 3 can run past the last frame: keep pairs inside the video.
    pairs.retain(|p| p.frame_b < FRAMES);
    VideoResults {
        parameter_set_id,
        frames,
        pairs,
        frame_pairs: vec![],
        summary: serde_json::json!({"bench": true}),
    }
}

const BARE_TABLE: &str = "CREATE TABLE bare_pairs (
    video_id text, frame_a int, frame_b int, view_a smallint, view_b smallint, time_a_s float8, time_b_s float8,
    yaw_a_deg float8, pitch_a_deg float8, yaw_b_deg float8, pitch_b_deg float8, initial_yaw_a_deg float8,
    initial_pitch_a_deg float8, initial_yaw_b_deg float8, initial_pitch_b_deg float8, fov_deg float8, size_px int,
    mu float8, qw float8, qx float8, qy float8, qz float8, rotation_deg float8, tx_m float8, ty_m float8, tz_m float8,
    translation_norm_m float8, dir_x float8, dir_y float8, dir_z float8, sigma float8, scale_source text, scale_borrowed boolean, found_by text, refined boolean, agrees_with_frame_pair boolean, model_name text,
    model_version text, parameter_set_id bigint, lease_epoch bigint)";

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

#[tokio::main]
async fn main() {
    let server = std::env::var("HUGINN_TEST_POSTGRES").unwrap_or_else(|_| "postgres://postgres@127.0.0.1:5432".into());
    let name = format!("huginn_bench_{}", std::process::id());
    let admin = sqlx::PgPool::connect(&format!("{server}/postgres"))
        .await
        .expect("Postgres at 127.0.0.1");
    sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
        .execute(&admin)
        .await
        .unwrap();
    let url = format!("{server}/{name}");
    let store = Store::connect(&url).await.unwrap();
    store.migrate().await.unwrap();
    let raw = sqlx::PgPool::connect(&url).await.unwrap();
    sqlx::query(BARE_TABLE).execute(&raw).await.unwrap();

    let params = store.parameter_set(&serde_json::json!({"bench": 1})).await.unwrap();
    let job = store
        .create_job(&NewJob {
            idempotency_key: None,
            parameter_set_id: params,
            priority: 0,
        })
        .await
        .unwrap();
    let videos: Vec<NewVideo> = (0..3)
        .map(|i| NewVideo {
            id: format!("bench{i}"),
            source_uri: format!("file:///bench{i}.mp4"),
            ..Default::default()
        })
        .collect();
    store.add_videos(job, &videos).await.unwrap();
    let data = results(params);
    let rows = data.pairs.len();

    let (mut ours, mut theirs) = (Vec::new(), Vec::new());
    for i in 0..3 {
        // Huginn: validation, the fenced transaction, COPY into the constrained, keyed table.
        let lease = store.lease(&format!("bench{i}"), "bench").await.unwrap();
        let start = Instant::now();
        store.commit(&lease, &data).await.unwrap();
        ours.push(rows as f64 / start.elapsed().as_secs_f64());

        // Raw COPY of the same rows' text into the bare table, emptied first like a re-run.
        sqlx::query("TRUNCATE bare_pairs").execute(&raw).await.unwrap();
        let start = Instant::now();
        let mut text = String::new();
        for p in &data.pairs {
            pair_row(&mut text, &lease.video_id, p, params, lease.epoch);
        }
        let mut conn = raw.acquire().await.unwrap();
        let mut copy = conn
            .copy_in_raw(&format!("COPY bare_pairs ({PAIR_COLUMNS}) FROM STDIN"))
            .await
            .unwrap();
        copy.send(text.as_bytes()).await.unwrap();
        copy.finish().await.unwrap();
        theirs.push(rows as f64 / start.elapsed().as_secs_f64());
    }
    let (ours, theirs) = (median(ours), median(theirs));
    // A re-run of a video also deletes its previous rows in the same transaction.
    let lease = store.lease("bench0", "bench").await.unwrap();
    let start = Instant::now();
    store.commit(&lease, &data).await.unwrap();
    let rerun = rows as f64 / start.elapsed().as_secs_f64();
    println!("pair rows per second, {rows} rows in one video (median of 3):");
    println!("  huginn fenced commit   {ours:>10.0} rows/s (validation, row lock, COPY with constraints and the key)");
    println!("  huginn re-run commit   {rerun:>10.0} rows/s (the same, replacing the previous run's rows)");
    println!("  raw COPY, bare table   {theirs:>10.0} rows/s");
    println!(
        "  ratio huginn/COPY: {:.2} (goal >= 0.5); re-run {:.2}",
        ours / theirs,
        rerun / theirs
    );

    drop(store);
    raw.close().await;
    let _ = sqlx::query(sqlx::AssertSqlSafe(format!("DROP DATABASE {name} WITH (FORCE)")))
        .execute(&admin)
        .await;
}
