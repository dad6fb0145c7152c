//! One test suite, run against both backends: Postgres at 127.0.0.1 (a fresh database per
//! test; `HUGINN_TEST_POSTGRES` overrides the server URL) and SQLite (a fresh file per test).

use huginn_store::*;
use serde_json::json;
use std::sync::atomic::{AtomicU32, Ordering};

/// A fresh, migrated store that cleans up after itself.
struct TestStore {
    store: Store,
    url: String,
    cleanup: Option<(String, String)>,
    _dir: Option<tempfile::TempDir>,
}

fn postgres_server() -> String {
    std::env::var("HUGINN_TEST_POSTGRES").unwrap_or_else(|_| "postgres://postgres@127.0.0.1:5432".into())
}

impl TestStore {
    async fn postgres() -> Self {
        let t = Self::postgres_unmigrated().await;
        t.store.migrate().await.unwrap();
        t
    }

    /// A fresh Postgres database with no schema yet.
    async fn postgres_unmigrated() -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let name = format!(
            "huginn_test_{}_{}",
            std::process::id(),
            N.fetch_add(1, Ordering::SeqCst)
        );
        let admin = format!("{}/postgres", postgres_server());
        let admin_store = Store::connect(&admin)
            .await
            .expect("Postgres at 127.0.0.1:5432 (scripts/services.sh)");
        drop(admin_store);
        let pool = sqlx::PgPool::connect(&admin).await.unwrap();
        sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
            .execute(&pool)
            .await
            .unwrap();
        pool.close().await;
        let url = format!("{}/{name}", postgres_server());
        Self {
            store: Store::connect(&url).await.unwrap(),
            url,
            cleanup: Some((admin, name)),
            _dir: None,
        }
    }

    async fn sqlite() -> Self {
        let t = Self::sqlite_unmigrated().await;
        t.store.migrate().await.unwrap();
        t
    }

    /// A fresh SQLite file with no schema yet.
    async fn sqlite_unmigrated() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite:{}", dir.path().join("huginn.db").display());
        Self {
            store: Store::connect(&url).await.unwrap(),
            url,
            cleanup: None,
            _dir: Some(dir),
        }
    }

    async fn finish(self) {
        let TestStore { store, cleanup, .. } = self;
        drop(store);
        if let Some((admin, name)) = cleanup {
            let pool = sqlx::PgPool::connect(&admin).await.unwrap();
            let _ = sqlx::query(sqlx::AssertSqlSafe(format!(
                "DROP DATABASE IF EXISTS {name} WITH (FORCE)"
            )))
            .execute(&pool)
            .await;
        }
    }
}

/// A job with `n` videos named v0, v1, ….
async fn job_with_videos(store: &Store, n: usize) -> i64 {
    let params = store
        .parameter_set(&json!({"rate": 1.0, "window": 20, "tau": 4.0}))
        .await
        .unwrap();
    let job = store
        .create_job(&NewJob {
            idempotency_key: Some("job-1".into()),
            parameter_set_id: params,
            priority: 0,
        })
        .await
        .unwrap();
    let videos: Vec<NewVideo> = (0..n)
        .map(|i| NewVideo {
            id: format!("v{i}"),
            source_uri: format!("file:///videos/v{i}.mp4"),
            title: Some(format!("walk {i}")),
            duration_s: Some(60.0),
            category: Some(if i % 2 == 0 { "Travel & Events" } else { "Sports" }.into()),
            width: Some(3840),
            height: Some(1920),
            fps: Some(30.0),
            metadata: json!({"view_count": 1000 + i}),
            projection: Some("equirectangular".into()),
        })
        .collect();
    store.add_videos(job, &videos).await.unwrap();
    job
}

/// Results with `frames` frames, a pair for each consecutive frame pair and view offset, and
/// one frame pair per consecutive frame pair. `tag` makes the rows of two runs tell apart.
fn results(store_params: i64, frames: u32, tag: &str) -> VideoResults {
    let frame_rows: Vec<FrameRow> = (0..frames)
        .map(|i| FrameRow {
            index: i,
            time_s: i as f64,
            width: 3840,
            height: 1920,
        })
        .collect();
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let rotation = Quaternion {
        w: s,
        x: 0.0,
        y: s,
        z: 0.0,
    }; // 90° about y
    let mut pairs = Vec::new();
    let mut frame_pairs = Vec::new();
    for a in 0..frames.saturating_sub(1) {
        for view in 0..2u16 {
            let yaw = 90.0 * view as f64;
            pairs.push(PairRow {
                frame_a: a,
                frame_b: a + 1,
                view_a: view,
                view_b: view,
                time_a_s: a as f64,
                time_b_s: a as f64 + 1.0,
                a: Angles {
                    yaw_deg: yaw + 1.5,
                    pitch_deg: -2.0,
                },
                b: Angles {
                    yaw_deg: yaw - 1.5,
                    pitch_deg: 1.0,
                },
                initial_a: Angles {
                    yaw_deg: yaw,
                    pitch_deg: 0.0,
                },
                initial_b: Angles {
                    yaw_deg: yaw,
                    pitch_deg: 0.0,
                },
                fov_deg: 90.0,
                size_px: 512,
                mu: 5.5,
                rotation,
                translation_m: Some([0.0, 0.0, 0.5 + a as f64 * 0.1]),
                translation_direction: Some([0.0, 0.0, 1.0]),
                sigma: Some(1.7),
                scale_source: ScaleSource::CameraHeight,
                scale_borrowed: a % 4 == 1,
                found_by: if a % 3 == 0 {
                    FoundBy::Propagation
                } else {
                    FoundBy::Window
                },
                refined: true,
                agrees_with_frame_pair: a % 3 != 2 || view == 0,
                model_name: "huginn-sift".into(),
                model_version: tag.into(),
            });
        }
        frame_pairs.push(FramePairRow {
            frame_a: a,
            frame_b: a + 1,
            rotation: Quaternion::IDENTITY,
            translation_m: None,
            // No scale, but a direction: the baseline's length is what is unknown.
            translation_direction: Some([0.6, 0.0, 0.8]),
            sigma: None,
            scale_source: ScaleSource::None,
            scale_borrowed: false,
            view_pairs: 2,
        });
    }
    VideoResults {
        parameter_set_id: store_params,
        frames: frame_rows,
        pairs,
        frame_pairs,
        summary: json!({"tag": tag}),
    }
}

async fn params(store: &Store) -> i64 {
    store
        .parameter_set(&json!({"rate": 1.0, "window": 20, "tau": 4.0}))
        .await
        .unwrap()
}

// ------------------------------------------------------------------------------------------

async fn a_commit_stores_everything_and_marks_the_video_done(t: &TestStore) {
    let s = &t.store;
    job_with_videos(s, 2).await;
    let lease = s.lease("v0", "worker-a").await.unwrap();
    assert_eq!(lease.epoch, 1);
    let receipt = s.commit(&lease, &results(params(s).await, 5, "run-1")).await.unwrap();
    assert_eq!(
        (
            receipt.frames,
            receipt.pairs,
            receipt.frame_pairs,
            receipt.replaced_epoch
        ),
        (5, 8, 4, None)
    );
    let counts = s.result_counts("v0").await.unwrap();
    assert_eq!((counts.frames, counts.pairs, counts.frame_pairs), (5, 8, 4));
    let v = s.video("v0").await.unwrap();
    assert_eq!(
        (v.state.as_str(), v.committed_epoch, v.pair_count, v.attempts),
        ("done", Some(1), Some(8), 1)
    );
    assert_eq!(v.source_uri, "file:///videos/v0.mp4");
    assert_eq!(s.video("v1").await.unwrap().state, "queued");
    // Only a mined video is offered to a reader that named an unknown one, up to the limit.
    assert_eq!(s.mined_video_ids(10).await.unwrap(), ["v0"]);
    assert!(s.mined_video_ids(0).await.unwrap().is_empty());
    // The pairs' parameter set is what the video was mined with; one without pairs yet has
    // its job's.
    let other = s.parameter_set(&json!({"window": 5})).await.unwrap();
    let lease = s.lease("v1", "worker-a").await.unwrap();
    assert_eq!(
        s.mined_parameters("v1").await.unwrap(),
        json!({"rate": 1.0, "window": 20, "tau": 4.0})
    );
    s.commit(&lease, &results(other, 3, "run-1")).await.unwrap();
    assert_eq!(s.mined_parameters("v1").await.unwrap(), json!({"window": 5}));
    assert!(matches!(
        s.mined_parameters("nope").await,
        Err(StoreError::UnknownVideo(_))
    ));
}

async fn stored_pairs_read_back_as_written(t: &TestStore) {
    let s = &t.store;
    job_with_videos(s, 1).await;
    let lease = s.lease("v0", "worker-a").await.unwrap();
    let mut written = results(params(s).await, 5, "run-1");
    // A pair no scale reached keeps the direction of its baseline.
    let unscaled = &mut written.pairs[2];
    (unscaled.translation_m, unscaled.sigma) = (None, None);
    (unscaled.scale_source, unscaled.scale_borrowed) = (ScaleSource::None, false);
    unscaled.translation_direction = Some([0.0, -0.6, 0.8]);
    // A frame pair with metres, borrowed, beside the unscaled ones.
    let metric = &mut written.frame_pairs[1];
    (metric.translation_m, metric.translation_direction) = (Some([0.0, 0.3, 0.4]), Some([0.0, 0.6, 0.8]));
    (metric.sigma, metric.scale_source, metric.scale_borrowed) = (Some(2.0), ScaleSource::CameraHeight, true);
    s.commit(&lease, &written).await.unwrap();
    let frame_pairs = s.stored_frame_pairs("v0").await.unwrap();
    let expected: Vec<StoredFramePair> = written
        .frame_pairs
        .iter()
        .map(|row| StoredFramePair::from_row(row, &written.frames).unwrap())
        .collect();
    assert_eq!(frame_pairs, expected);
    assert_eq!((frame_pairs[1].time_a_s, frame_pairs[1].time_b_s), (1.0, 2.0));
    assert!(s.stored_frame_pairs("nope").await.unwrap().is_empty());
    let mut expected: Vec<StoredPair> = written.pairs.iter().map(StoredPair::from).collect();
    expected.sort_by_key(|p| (p.frame_a, p.frame_b, p.view_a, p.view_b));
    let read = s.stored_pairs("v0").await.unwrap();
    assert_eq!(read.len(), expected.len());
    for (r, e) in read.iter().zip(&expected) {
        assert_eq!(
            (r.frame_a, r.frame_b, r.view_a, r.view_b, &r.scale_source, &r.found_by),
            (e.frame_a, e.frame_b, e.view_a, e.view_b, &e.scale_source, &e.found_by)
        );
        assert!((r.rotation.w - e.rotation.w).abs() < 1e-12 && (r.mu - e.mu).abs() < 1e-12);
        assert_eq!(r.translation_m, e.translation_m);
        assert_eq!(r.translation_direction, e.translation_direction);
        assert_eq!((r.refined, r.scale_borrowed), (e.refined, e.scale_borrowed));
        assert_eq!(r.agrees_with_frame_pair, e.agrees_with_frame_pair);
    }
    // Both marks come back: a view pair its frame pair's pose bears out, and one it does not.
    assert!(read.iter().any(|p| p.agrees_with_frame_pair == Some(false)));
    assert!(read.iter().any(|p| p.agrees_with_frame_pair == Some(true)));
    assert!(
        read.iter()
            .any(|p| p.translation_m.is_none() && p.translation_direction.is_some())
    );
    assert!(read.iter().any(|p| p.scale_borrowed) && read.iter().any(|p| !p.scale_borrowed));
    assert_eq!(s.summary("v0").await.unwrap(), Some(written.summary.clone()));
    assert_eq!(s.frame_times("v0").await.unwrap().len(), 5);
    assert!(s.stored_pairs("nope").await.unwrap().is_empty());
    assert!(matches!(s.summary("nope").await, Err(StoreError::UnknownVideo(_))));
}

async fn a_stale_epoch_is_rejected_writes_nothing_and_is_counted(t: &TestStore) {
    let s = &t.store;
    job_with_videos(s, 1).await;
    let old = s.lease("v0", "worker-a").await.unwrap();
    let new = s.lease("v0", "worker-b").await.unwrap(); // the lease was taken over
    assert_eq!(new.epoch, old.epoch + 1);
    let err = s.commit(&old, &results(params(s).await, 4, "old")).await.unwrap_err();
    assert!(
        matches!(
            err,
            StoreError::StaleEpoch {
                epoch: 1,
                current: 2,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("stale"), "{err}");
    let counts = s.result_counts("v0").await.unwrap();
    assert_eq!((counts.frames, counts.pairs, counts.frame_pairs), (0, 0, 0));
    let v = s.video("v0").await.unwrap();
    assert_eq!(
        (v.stale_commits, v.committed_epoch, v.state.as_str()),
        (1, None, "leased")
    );
    s.commit(&new, &results(params(s).await, 4, "new")).await.unwrap();
    assert_eq!(s.video("v0").await.unwrap().committed_epoch, Some(2));
}

async fn two_racing_commits_with_different_epochs_exactly_one_wins(t: &TestStore) {
    let s = &t.store;
    job_with_videos(s, 1).await;
    let p = params(s).await;
    for round in 0..5 {
        let older = s.lease("v0", "worker-a").await.unwrap();
        let newer = s.lease("v0", "worker-b").await.unwrap();
        let (ra, rb) = (results(p, 6, &format!("a{round}")), results(p, 3, &format!("b{round}")));
        let (sa, sb) = (s.clone(), s.clone());
        let a = tokio::spawn(async move { sa.commit(&older, &ra).await });
        let b = tokio::spawn(async move { sb.commit(&newer, &rb).await });
        let (a, b) = (a.await.unwrap(), b.await.unwrap());
        assert!(matches!(a, Err(StoreError::StaleEpoch { .. })), "{a:?}");
        assert!(b.is_ok(), "{b:?}");
        let counts = s.result_counts("v0").await.unwrap();
        assert_eq!(
            (counts.frames, counts.pairs),
            (3, 4),
            "only the newer lease's rows, once"
        );
    }
    assert_eq!(s.video("v0").await.unwrap().stale_commits, 5);
}

async fn a_rerun_replaces_the_previous_results_without_duplicates(t: &TestStore) {
    let s = &t.store;
    job_with_videos(s, 1).await;
    let p = params(s).await;
    let first = s.lease("v0", "w").await.unwrap();
    s.commit(&first, &results(p, 10, "first")).await.unwrap();
    // The same lease committing twice (an at-least-once retry) is idempotent.
    s.commit(&first, &results(p, 10, "first")).await.unwrap();
    assert_eq!(s.result_counts("v0").await.unwrap().pairs, 18);
    let second = s.lease("v0", "w").await.unwrap();
    let receipt = s.commit(&second, &results(p, 4, "second")).await.unwrap();
    assert_eq!(receipt.replaced_epoch, Some(1));
    let counts = s.result_counts("v0").await.unwrap();
    assert_eq!((counts.frames, counts.pairs, counts.frame_pairs), (4, 6, 3));
}

async fn a_commit_that_dies_half_way_leaves_the_previous_results(t: &TestStore) {
    let s = &t.store;
    job_with_videos(s, 1).await;
    let p = params(s).await;
    let first = s.lease("v0", "w").await.unwrap();
    s.commit(&first, &results(p, 7, "kept")).await.unwrap();
    let second = s.lease("v0", "w").await.unwrap();
    let err = s
        .commit_with_fault(&second, &results(p, 3, "lost"), Some(Fault::AfterPairs))
        .await
        .unwrap_err();
    assert!(matches!(err, StoreError::Interrupted(_)), "{err}");
    let counts = s.result_counts("v0").await.unwrap();
    assert_eq!(
        (counts.frames, counts.pairs, counts.frame_pairs),
        (7, 12, 6),
        "the first run's rows, intact"
    );
    assert_eq!(s.video("v0").await.unwrap().committed_epoch, Some(1));
}

async fn bad_rows_are_refused_with_clear_errors(t: &TestStore) {
    let s = &t.store;
    job_with_videos(s, 1).await;
    let p = params(s).await;
    let lease = s.lease("v0", "w").await.unwrap();
    let good = results(p, 3, "x");

    let mut nan = good.clone();
    nan.pairs[1].translation_m = Some([0.0, f64::NAN, 1.0]);
    let e = s.commit(&lease, &nan).await.unwrap_err().to_string();
    assert!(
        e.contains("ty_m is NaN") && e.contains("v0") && e.contains("frames (0, 1) views (1, 1)"),
        "{e}"
    );

    let mut skew = good.clone();
    skew.frame_pairs[0].rotation = Quaternion {
        w: 1.0,
        x: 0.2,
        y: 0.0,
        z: 0.0,
    };
    let e = s.commit(&lease, &skew).await.unwrap_err().to_string();
    assert!(e.contains("norm") && e.contains("frame pair (0, 1)"), "{e}");

    let mut backwards = good.clone();
    backwards.pairs[0].frame_a = 2;
    let e = s.commit(&lease, &backwards).await.unwrap_err().to_string();
    assert!(e.contains("must come before"), "{e}");

    let mut dangling = good.clone();
    dangling.frames.pop();
    let e = s.commit(&lease, &dangling).await.unwrap_err().to_string();
    assert!(e.contains("not among the video's frames"), "{e}");

    let mut unscaled = good.clone();
    unscaled.pairs[0].scale_source = ScaleSource::None;
    let e = s.commit(&lease, &unscaled).await.unwrap_err().to_string();
    assert!(e.contains("translation present but scale source none"), "{e}");

    // A borrowed scale is a scale: a frame pair without a translation cannot have borrowed one.
    let mut borrowed = good.clone();
    borrowed.frame_pairs[0].scale_borrowed = true;
    let e = s.commit(&lease, &borrowed).await.unwrap_err().to_string();
    assert!(
        e.contains("frame pair (0, 1)") && e.contains("scale borrowed but no translation"),
        "{e}"
    );

    // A direction is a unit vector, and beside metres it is theirs.
    let mut long = good.clone();
    long.frame_pairs[1].translation_direction = Some([0.0, 0.0, 1.5]);
    let e = s.commit(&lease, &long).await.unwrap_err().to_string();
    assert!(
        e.contains("frame pair (1, 2)") && e.contains("translation direction has norm 1.5"),
        "{e}"
    );
    let mut astray = good.clone();
    astray.pairs[0].translation_direction = Some([1.0, 0.0, 0.0]);
    let e = s.commit(&lease, &astray).await.unwrap_err().to_string();
    assert!(
        e.contains("frames (0, 1) views (0, 0)") && e.contains("is not the direction [0.0, 0.0, 1.0]"),
        "{e}"
    );
    let mut lost = good.clone();
    lost.pairs[3].translation_direction = None;
    let e = s.commit(&lease, &lost).await.unwrap_err().to_string();
    assert!(e.contains("metric translation but no translation direction"), "{e}");
    let mut nan_direction = good.clone();
    nan_direction.pairs[0].translation_direction = Some([f64::NAN, 0.0, 1.0]);
    let e = s.commit(&lease, &nan_direction).await.unwrap_err().to_string();
    assert!(e.contains("dir_x is NaN"), "{e}");

    let mut orphan = good.clone();
    orphan.parameter_set_id = 9_999;
    let e = s.commit(&lease, &orphan).await.unwrap_err().to_string();
    assert!(e.contains("parameter set 9999 does not exist"), "{e}");

    let unknown = Lease {
        video_id: "no-such-video".into(),
        epoch: 1,
    };
    let e = s.commit(&unknown, &good).await.unwrap_err();
    assert!(
        matches!(e, StoreError::UnknownVideo(ref v) if v == "no-such-video"),
        "{e}"
    );
    assert!(matches!(
        s.lease("no-such-video", "w").await,
        Err(StoreError::UnknownVideo(_))
    ));

    // Nothing of the refused commits was written.
    assert_eq!(s.result_counts("v0").await.unwrap().pairs, 0);
    s.commit(&lease, &good).await.unwrap();
}

async fn the_schema_refuses_what_validation_would_not_see(t: &TestStore) {
    // The CHECK constraints are the backstop for writes that bypass Huginn's validation.
    let s = &t.store;
    job_with_videos(s, 1).await;
    let url_kind = s.backend_name();
    let bad_frame = match url_kind {
        "postgres" => {
            "INSERT INTO frames (video_id, frame_index, time_s, width, height) VALUES ('v0', 0, 'NaN', 10, 10)"
        }
        _ => "INSERT INTO frames (video_id, frame_index, time_s, width, height) VALUES ('v0', 0, 9e999, 10, 10)",
    };
    let e = raw_execute(s, bad_frame).await;
    assert!(e.is_err(), "a non-finite time must be refused by the schema");
    let e = raw_execute(
        s,
        "INSERT INTO frames (video_id, frame_index, time_s, width, height) VALUES ('nope', 0, 1, 10, 10)",
    )
    .await;
    assert!(e.is_err(), "a frame of an unknown video must be refused by the schema");
    // A translation direction is a unit vector, and a metric translation keeps one.
    let lease = s.lease("v0", "w").await.unwrap();
    s.commit(&lease, &results(params(s).await, 3, "x")).await.unwrap();
    for bad in [
        "UPDATE pairs SET dir_x = 2 WHERE frame_a = 0",
        "UPDATE pairs SET dir_x = NULL WHERE frame_a = 0",
        "UPDATE pairs SET dir_x = NULL, dir_y = NULL, dir_z = NULL WHERE frame_a = 0",
        "UPDATE frame_pairs SET dir_z = 0.9 WHERE frame_a = 0",
        "UPDATE frame_pairs SET tx_m = 0, ty_m = 0, tz_m = 3, sigma = 1, scale_source = 'truth', dir_x = NULL, \
         dir_y = NULL, dir_z = NULL WHERE frame_a = 0",
        // Agreement with the frame pair is a yes or a no (or unknown, for old rows).
        "UPDATE pairs SET agrees_with_frame_pair = 2 WHERE frame_a = 0",
    ] {
        assert!(raw_execute(s, bad).await.is_err(), "the schema must refuse {bad}");
    }
    // An unscaled row may have a direction and no metres.
    let fine = "UPDATE pairs SET tx_m = NULL, ty_m = NULL, tz_m = NULL, translation_norm_m = NULL, sigma = NULL, \
                scale_source = 'none', scale_borrowed = false WHERE frame_a = 0";
    raw_execute(s, fine).await.unwrap();
}

/// Rows stored before the translation-direction columns existed get their direction from
/// their metric translation when the schema moves on (Postgres's 0005, SQLite's 0003), and
/// what had none stays without.
async fn rows_stored_before_the_direction_columns_get_theirs(t: &TestStore) {
    let s = &t.store;
    let (folder, before) = match s.backend_name() {
        "postgres" => ("postgres", 5),
        _ => ("sqlite", 3),
    };
    // The migrations up to the one before, applied from copies of the same files (so their
    // checksums are those `Store::migrate` knows).
    let earlier = tempfile::tempdir().unwrap();
    let source = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../migrations")
        .join(folder);
    for entry in std::fs::read_dir(&source).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_str().unwrap().to_owned();
        let version: i64 = name.split('_').next().unwrap().parse().unwrap();
        if version < before {
            std::fs::copy(&path, earlier.path().join(&name)).unwrap();
        }
    }
    let migrator = sqlx::migrate::Migrator::new(earlier.path()).await.unwrap();
    let truth = if folder == "postgres" { "true" } else { "1" };
    let old_rows = [
        "INSERT INTO frames (video_id, frame_index, time_s, width, height) VALUES ('v0', 0, 0, 64, 32), ('v0', 1, 1, 64, 32)".to_owned(),
        format!(
            "INSERT INTO pairs (video_id, frame_a, frame_b, view_a, view_b, time_a_s, time_b_s, yaw_a_deg, pitch_a_deg,
                 yaw_b_deg, pitch_b_deg, initial_yaw_a_deg, initial_pitch_a_deg, initial_yaw_b_deg, initial_pitch_b_deg,
                 fov_deg, size_px, mu, qw, qx, qy, qz, rotation_deg, tx_m, ty_m, tz_m, translation_norm_m, sigma,
                 scale_source, found_by, refined, model_name, model_version, parameter_set_id, lease_epoch)
             VALUES ('v0', 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 90, 512, 30, 1, 0, 0, 0, 0,
                     0.3, 0, 0.4, 0.5, 1.2, 'camera_height', 'window', {truth}, 'huginn-sift', 'old', 1, 1),
                    ('v0', 0, 1, 1, 1, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 90, 512, 30, 1, 0, 0, 0, 0,
                     NULL, NULL, NULL, NULL, NULL, 'none', 'window', {truth}, 'huginn-sift', 'old', 1, 1)"
        ),
        "INSERT INTO frame_pairs (video_id, frame_a, frame_b, qw, qx, qy, qz, tx_m, ty_m, tz_m, sigma, scale_source,
             view_pairs, lease_epoch) VALUES ('v0', 0, 1, 1, 0, 0, 0, 0, 3, 4, 1.2, 'camera_height', 2, 1)".to_owned(),
    ];
    macro_rules! up_to_before {
        ($pool:ty) => {{
            let pool = <$pool>::connect(&t.url).await.unwrap();
            migrator.run(&pool).await.unwrap();
            job_with_videos(s, 1).await;
            for sql in &old_rows {
                sqlx::query(sqlx::AssertSqlSafe(sql.as_str()))
                    .execute(&pool)
                    .await
                    .unwrap();
            }
            s.migrate().await.unwrap();
            let row: (Option<f64>, Option<f64>, Option<f64>) =
                sqlx::query_as("SELECT dir_x, dir_y, dir_z FROM frame_pairs")
                    .fetch_one(&pool)
                    .await
                    .unwrap();
            pool.close().await;
            row
        }};
    }
    let frame_pair = match folder {
        "postgres" => up_to_before!(sqlx::PgPool),
        _ => up_to_before!(sqlx::SqlitePool),
    };
    let pairs = s.stored_pairs("v0").await.unwrap();
    assert_eq!(pairs.len(), 2);
    let d = pairs[0].translation_direction.expect("a metric pair's direction");
    assert!(
        (d[0] - 0.6).abs() < 1e-12 && d[1] == 0.0 && (d[2] - 0.8).abs() < 1e-12,
        "{d:?}"
    );
    assert_eq!((pairs[1].translation_m, pairs[1].translation_direction), (None, None));
    // Nobody compared these pairs with their frame pair's pose (a later migration's column).
    assert!(pairs.iter().all(|p| p.agrees_with_frame_pair.is_none()));
    // SQLite has no sqrt to take a frame pair's norm with: its old frame pairs keep none.
    let expected = match folder {
        "postgres" => (Some(0.0), Some(0.6), Some(0.8)),
        _ => (None, None, None),
    };
    assert_eq!(frame_pair, expected);
}

async fn raw_execute(s: &Store, sql: &'static str) -> Result<(), String> {
    s.execute_raw_for_tests(sql).await.map_err(|e| e.to_string())
}

async fn submitting_twice_with_one_key_is_one_job_and_videos_keep_their_state(t: &TestStore) {
    let s = &t.store;
    let job = job_with_videos(s, 3).await;
    let lease = s.lease("v1", "w").await.unwrap();
    s.commit(&lease, &results(params(s).await, 2, "done")).await.unwrap();
    let again = job_with_videos(s, 3).await;
    assert_eq!(job, again);
    assert_eq!(s.video("v1").await.unwrap().state, "done");
    assert_eq!(
        s.parameter_set(&json!({"tau": 4.0, "window": 20, "rate": 1.0}))
            .await
            .unwrap(),
        params(s).await
    );
}

async fn an_id_stored_from_another_source_is_refused_and_nothing_added(t: &TestStore) {
    let s = &t.store;
    let job = job_with_videos(s, 2).await;
    let video = |id: &str, source: &str| NewVideo {
        id: id.into(),
        source_uri: source.into(),
        ..Default::default()
    };
    let e = s
        .add_videos(
            job,
            &[
                video("new", "file:///videos/new.mp4"),
                video("v1", "file:///elsewhere/v1.mp4"),
            ],
        )
        .await
        .unwrap_err();
    assert!(matches!(e, StoreError::SourceConflict { others: 0, .. }), "{e:?}");
    let message = e.to_string();
    assert!(
        message.contains("\"v1\"")
            && message.contains("file:///videos/v1.mp4")
            && message.contains("file:///elsewhere/v1.mp4")
            && message.contains("nothing was added"),
        "{message}"
    );
    // The call added nothing, not even its new video, and the stored one is as it was.
    assert!(matches!(s.video("new").await, Err(StoreError::UnknownVideo(_))));
    assert_eq!(s.video("v1").await.unwrap().source_uri, "file:///videos/v1.mp4");
    // The same source again is a known video, skipped; a signed URL signed again is too.
    assert_eq!(
        s.add_videos(job, &[video("v1", "file:///videos/v1.mp4")])
            .await
            .unwrap(),
        0
    );
    let signed = |sig: &str| video("s", &format!("https://b.example/s.mp4?sig={sig}"));
    assert_eq!(s.add_videos(job, &[signed("1")]).await.unwrap(), 1);
    assert_eq!(s.add_videos(job, &[signed("2")]).await.unwrap(), 0);
    // Another object under that id is refused without showing the stored URL's signature,
    // which may be another client's.
    let e = s
        .add_videos(job, &[video("s", "https://b.example/other.mp4?sig=mine")])
        .await
        .unwrap_err();
    let message = e.to_string();
    assert!(
        message.contains("https://b.example/s.mp4?…")
            && message.contains("https://b.example/other.mp4?…")
            && !message.contains("sig="),
        "{message}"
    );
}

async fn attempts_record_how_each_lease_ended(t: &TestStore) {
    let s = &t.store;
    job_with_videos(s, 1).await;
    let first = s.lease("v0", "w1").await.unwrap();
    s.finish_attempt(&first, Outcome::Failed, Some("decoder crashed"))
        .await
        .unwrap();
    let v = s.video("v0").await.unwrap();
    assert_eq!(
        (v.state.as_str(), v.last_error.as_deref()),
        ("failed", Some("decoder crashed"))
    );
    let second = s.lease("v0", "w2").await.unwrap();
    // A late report from the first attempt changes nothing now.
    s.finish_attempt(&first, Outcome::Completed, None).await.unwrap();
    assert_eq!(s.video("v0").await.unwrap().state, "leased");
    s.commit(&second, &results(params(s).await, 2, "ok")).await.unwrap();
    let v = s.video("v0").await.unwrap();
    assert_eq!((v.state.as_str(), v.attempts, v.last_error), ("done", 2, None));
}

async fn the_analyst_views_answer_in_the_papers_terms(t: &TestStore) {
    let s = &t.store;
    job_with_videos(s, 3).await;
    let p = params(s).await;
    for (video, frames) in [("v0", 5), ("v1", 4)] {
        let lease = s.lease(video, "w").await.unwrap();
        s.commit(&lease, &results(p, frames, "views")).await.unwrap();
    }
    let n = |sql| async move { s.numbers_for_tests(sql).await.unwrap() };
    // kept_pairs: the 90° rotation about y, translations 0.5 + 0.1·frame_a metres.
    let rotations = n("SELECT rotation_deg FROM kept_pairs ORDER BY video_id, frame_a, view_a").await;
    assert_eq!(rotations.len(), 14);
    assert!(
        rotations.iter().all(|r| (r.unwrap() - 90.0).abs() < 1e-9),
        "{rotations:?}"
    );
    let t = n("SELECT translation_m FROM kept_pairs WHERE video_id = 'v0' ORDER BY frame_a, view_a").await;
    assert!((t[6].unwrap() - 0.8).abs() < 1e-12, "{t:?}");
    // video_summary: pairs, long-range share (frame_a % 3 == 0 are propagation) and median.
    let pairs = n("SELECT CAST(pairs AS DOUBLE PRECISION) FROM video_summary ORDER BY video_id").await;
    assert_eq!(pairs, vec![Some(8.0), Some(6.0), Some(0.0)]);
    let share = n("SELECT long_range_share FROM video_summary ORDER BY video_id").await;
    assert!(
        (share[0].unwrap() - 0.5).abs() < 1e-12 && (share[1].unwrap() - 1.0 / 3.0).abs() < 1e-12,
        "{share:?}"
    );
    let median = n("SELECT median_translation_m FROM video_summary ORDER BY video_id").await;
    // v0: 0.5, 0.5, 0.6, 0.6, 0.7, 0.7, 0.8, 0.8 → lower middle 0.6; v2 has no pairs.
    assert!(
        (median[0].unwrap() - 0.6).abs() < 1e-12 && median[2].is_none(),
        "{median:?}"
    );
    // dataset_totals: two done videos, one per category, and the total row.
    let videos = n("SELECT CAST(videos AS DOUBLE PRECISION) FROM dataset_totals ORDER BY is_total, category").await;
    assert_eq!(videos, vec![Some(1.0), Some(1.0), Some(2.0)]);
    let total_pairs = n("SELECT CAST(pairs AS DOUBLE PRECISION) FROM dataset_totals WHERE is_total").await;
    assert_eq!(total_pairs, vec![Some(14.0)]);
    // A video mined again keeps its stored results until a commit replaces them, so the totals
    // keep counting it while it is re-mined, after that run is stopped, and after it fails.
    let again = s.lease("v1", "w").await.unwrap();
    let totals = || async {
        let videos = n("SELECT CAST(videos AS DOUBLE PRECISION) FROM dataset_totals WHERE is_total").await;
        (
            videos,
            n("SELECT CAST(pairs AS DOUBLE PRECISION) FROM dataset_totals WHERE is_total").await,
        )
    };
    assert_eq!(totals().await, (vec![Some(2.0)], vec![Some(14.0)]), "while leased");
    s.finish_attempt(&again, Outcome::Released, None).await.unwrap();
    assert_eq!(s.video("v1").await.unwrap().state, "queued");
    assert_eq!(totals().await, (vec![Some(2.0)], vec![Some(14.0)]), "once released");
    let again = s.lease("v1", "w").await.unwrap();
    s.finish_attempt(&again, Outcome::Failed, Some("decoder crashed"))
        .await
        .unwrap();
    assert_eq!(totals().await, (vec![Some(2.0)], vec![Some(14.0)]), "once failed");
    // v2, never mined, is not counted, and the mined-video list names the two with results.
    assert_eq!(
        s.mined_video_ids(10).await.unwrap(),
        vec!["v0".to_string(), "v1".to_string()]
    );
}

/// The coordinator's batched statements (Postgres only): one statement ends some attempts
/// and records new leases; an end with a stale epoch changes nothing, and a video the same
/// statement ends is never also leased by it.
async fn completing_and_leasing_in_one_statement(t: &TestStore) {
    use huginn_core::lease::VideoState;
    use huginn_store::cluster::AttemptEnd;
    let s = &t.store;
    job_with_videos(s, 3).await;
    let cluster = s.cluster().unwrap();
    let req = |v: &str, w: &str| (v.to_string(), w.to_string());
    let first = cluster.lease(&[req("v0", "w1"), req("v1", "w2")]).await.unwrap();
    assert_eq!(first.iter().map(|g| g.epoch).collect::<Vec<_>>(), vec![1, 1]);
    let end = |v: &str, epoch| AttemptEnd {
        video_id: v.into(),
        epoch,
        outcome: Outcome::Completed,
        error: None,
        next: VideoState::Done,
    };
    let (applied, granted) = cluster
        .end_attempts_and_lease(&[end("v0", 1), end("v1", 7)], &[req("v2", "w1"), req("v0", "w3")])
        .await
        .unwrap();
    assert_eq!(applied, 1, "v1's end has a stale epoch");
    let leased: Vec<(&str, i64)> = granted.iter().map(|g| (g.video.id.as_str(), g.epoch)).collect();
    assert_eq!(
        leased,
        vec![("v2", 1)],
        "v0 is ended by this statement, so not leased by it"
    );
    let states = |v: &'static str| async move {
        let row = s.video(v).await.unwrap();
        (row.state, row.attempts)
    };
    assert_eq!(states("v0").await, ("done".to_string(), 1));
    assert_eq!(states("v1").await, ("leased".to_string(), 1));
    assert_eq!(states("v2").await, ("leased".to_string(), 1));
    let (_, name) = t.cleanup.clone().unwrap();
    let pool = sqlx::PgPool::connect(&format!("{}/{name}", postgres_server()))
        .await
        .unwrap();
    let attempts: Vec<(String, i64, String, String)> =
        sqlx::query_as("SELECT video_id, epoch, worker, outcome FROM attempts ORDER BY video_id, epoch")
            .fetch_all(&pool)
            .await
            .unwrap();
    let expected = [
        ("v0", 1, "w1", "completed"),
        ("v1", 1, "w2", "running"),
        ("v2", 1, "w1", "running"),
    ];
    assert_eq!(
        attempts,
        expected.map(|(v, e, w, o)| (v.to_string(), e, w.to_string(), o.to_string()))
    );
    // Nothing to lease (v0 is done): the end still applies and the answer holds no lease.
    let (applied, granted) = cluster
        .end_attempts_and_lease(&[end("v2", 1)], &[req("v0", "w1")])
        .await
        .unwrap();
    assert_eq!((applied, granted.len()), (1, 0));
    assert_eq!(states("v2").await, ("done".to_string(), 1));
    pool.close().await;
}

macro_rules! suite {
    ($backend:ident: $($case:ident),* $(,)?) => {
        mod $backend {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $case() {
                    let store = super::TestStore::$backend().await;
                    super::$case(&store).await;
                    store.finish().await;
                }
            )*
        }
    };
}

macro_rules! both_backends {
    ($($case:ident),* $(,)?) => {
        suite!(postgres: $($case),*);
        suite!(sqlite: $($case),*);
    };
}

both_backends!(
    a_commit_stores_everything_and_marks_the_video_done,
    stored_pairs_read_back_as_written,
    a_stale_epoch_is_rejected_writes_nothing_and_is_counted,
    two_racing_commits_with_different_epochs_exactly_one_wins,
    a_rerun_replaces_the_previous_results_without_duplicates,
    a_commit_that_dies_half_way_leaves_the_previous_results,
    bad_rows_are_refused_with_clear_errors,
    the_schema_refuses_what_validation_would_not_see,
    submitting_twice_with_one_key_is_one_job_and_videos_keep_their_state,
    an_id_stored_from_another_source_is_refused_and_nothing_added,
    attempts_record_how_each_lease_ended,
    the_analyst_views_answer_in_the_papers_terms,
);

/// Cases that start from an empty database and migrate it themselves.
mod unmigrated {
    macro_rules! from_scratch {
        ($($case:ident),* $(,)?) => {
            $(
                mod $case {
                    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                    async fn postgres() {
                        let store = super::super::TestStore::postgres_unmigrated().await;
                        super::super::$case(&store).await;
                        store.finish().await;
                    }

                    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                    async fn sqlite() {
                        let store = super::super::TestStore::sqlite_unmigrated().await;
                        super::super::$case(&store).await;
                        store.finish().await;
                    }
                }
            )*
        };
    }
    from_scratch!(
        rows_stored_before_the_direction_columns_get_theirs,
        a_reader_opens_only_a_database_that_holds_the_schema,
    );
}

/// Readers (`huginn eval`) open only what mining made: a database without the schema is
/// refused as such before any read, and once migrated it opens.
async fn a_reader_opens_only_a_database_that_holds_the_schema(t: &TestStore) {
    match Store::open_existing(&t.url).await {
        Err(e @ StoreError::NoSchema { .. }) => {
            assert!(e.to_string().contains("not a Huginn database"), "{e}")
        }
        other => panic!("{}: expected NoSchema, got {other:?}", t.url),
    }
    t.store.migrate().await.unwrap();
    Store::open_existing(&t.url).await.expect("a migrated database opens");
}

/// A reader given a SQLite file that does not exist says so and leaves no file behind (a
/// mistyped path must not become an empty database that later reads report as unmined).
#[tokio::test]
async fn a_reader_never_creates_a_sqlite_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("absent.db");
    let url = format!("sqlite:{}", path.display());
    assert!(
        matches!(Store::open_existing(&url).await, Err(StoreError::NoDatabase { url: ref u }) if *u == url),
        "{url}"
    );
    assert!(!path.exists(), "{} was created", path.display());
}

/// A writer creates a SQLite file but not its folder, and says which folder is missing
/// (SQLite's own error is "unable to open database file").
#[tokio::test]
async fn a_sqlite_file_in_a_missing_folder_names_the_folder() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("not-made");
    let url = format!("sqlite:{}", folder.join("huginn.db").display());
    match Store::connect(&url).await {
        Err(e @ StoreError::NoFolder { .. }) => {
            assert!(
                e.to_string().contains(&format!("{} does not exist", folder.display())),
                "{e}"
            )
        }
        Err(other) => panic!("{url}: expected NoFolder, got {other}"),
        Ok(_) => panic!("{url}: opened"),
    }
    assert!(!folder.exists());
}

/// A database error is told once: the store's message carries sqlx's, which already carries
/// its own cause, so none of them is also a source that a chain printer would repeat.
#[tokio::test]
async fn a_database_error_is_told_once() {
    let t = TestStore::sqlite_unmigrated().await;
    let err = t.store.stored_pairs("v0").await.expect_err("no schema, no pairs table");
    let chain = format!("{:#}", anyhow::Error::from(err));
    assert_eq!(chain.matches("no such table").count(), 1, "{chain}");
    t.finish().await;
}

/// The cases only Postgres runs (SQLite has no cluster).
mod postgres_only {
    use super::*;
    suite!(postgres: completing_and_leasing_in_one_statement);
}

/// Connecting where no Postgres listens fails at once and says why, rather than after the
/// pool's 30-s acquire timeout with only "pool timed out".
#[tokio::test]
async fn an_unreachable_postgres_is_named_at_once() {
    let closed = huginn_tests::ClosedPort::reserve();
    let url = format!("postgres://postgres@127.0.0.1:{}/postgres", closed.port);
    let started = std::time::Instant::now();
    let err = Store::connect(&url).await.expect_err("nothing listens there");
    let message = format!("{:#}", anyhow::Error::from(err)).to_lowercase();
    assert!(message.contains("refused"), "{message}");
    assert!(!message.contains("timed out"), "{message}");
    assert!(
        started.elapsed() < std::time::Duration::from_secs(5),
        "{:?}",
        started.elapsed()
    );
}

/// A service waits for a database that is not up yet, and ends with the last attempt's cause.
#[tokio::test]
async fn waiting_for_postgres_ends_with_the_cause() {
    let closed = huginn_tests::ClosedPort::reserve();
    let url = format!("postgres://postgres@127.0.0.1:{}/postgres", closed.port);
    let started = std::time::Instant::now();
    let err = Store::connect_waiting(&url, std::time::Duration::from_secs(1))
        .await
        .expect_err("nothing listens there");
    let waited = started.elapsed();
    let message = format!("{:#}", anyhow::Error::from(err)).to_lowercase();
    assert!(message.contains("refused"), "{message}");
    assert!(waited >= std::time::Duration::from_secs(1), "gave up after {waited:?}");
    assert!(waited < std::time::Duration::from_secs(5), "{waited:?}");
}

/// What no retry can mend, a database that does not exist, ends the wait at once.
#[tokio::test]
async fn waiting_does_not_retry_a_missing_database() {
    let url = format!("{}/huginn_no_such_database", postgres_server());
    let started = std::time::Instant::now();
    let err = Store::connect_waiting(&url, std::time::Duration::from_secs(30))
        .await
        .expect_err("no such database");
    let message = format!("{:#}", anyhow::Error::from(err));
    assert!(message.contains("does not exist"), "{message}");
    assert!(
        started.elapsed() < std::time::Duration::from_secs(5),
        "{:?}",
        started.elapsed()
    );
}

/// A service started while its Postgres is down connects once the server is back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_service_connects_once_postgres_comes_up() {
    let pg = std::sync::Arc::new(huginn_tests::PrivatePostgres::start());
    let url = pg.url();
    let restarting = {
        let pg = pg.clone();
        std::thread::spawn(move || pg.restart(std::time::Duration::from_secs(2)))
    };
    // Connect only once the server is down, so that the first attempts fail.
    let down = std::time::Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", pg.port)).is_ok() {
        assert!(
            down.elapsed() < std::time::Duration::from_secs(10),
            "the server never stopped"
        );
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    let store = Store::connect_waiting(&url, std::time::Duration::from_secs(30))
        .await
        .expect("connected once the server was back");
    store.migrate().await.expect("a working connection");
    restarting.join().unwrap();
}
