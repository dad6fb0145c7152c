-- The same schema as migrations/postgres/0001_schema.sql, in SQLite's dialect, for
-- `huginn mine` on one machine. Keep the two in step: one test suite runs against both.
-- Finite numbers: 9e999 is SQLite's infinity; NaN cannot be stored (it becomes NULL).

CREATE TABLE parameter_sets (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    digest      TEXT NOT NULL UNIQUE,
    parameters  TEXT NOT NULL CHECK (json_valid(parameters)),
    created_at  TEXT NOT NULL DEFAULT CURRENT_TIMESTAMP
);

CREATE TABLE jobs (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    idempotency_key  TEXT UNIQUE,
    parameter_set_id INTEGER NOT NULL REFERENCES parameter_sets (id),
    priority         INTEGER NOT NULL DEFAULT 0,
    state            TEXT NOT NULL DEFAULT 'active' CHECK (state IN ('active', 'cancelled', 'done')),
    video_count      INTEGER NOT NULL DEFAULT 0 CHECK (video_count >= 0),
    created_at       TEXT NOT NULL DEFAULT CURRENT_TIMESTAMP,
    updated_at       TEXT NOT NULL DEFAULT CURRENT_TIMESTAMP
);

CREATE TABLE videos (
    id               TEXT PRIMARY KEY CHECK (length(id) BETWEEN 1 AND 512),
    job_id           INTEGER NOT NULL REFERENCES jobs (id),
    source_uri       TEXT NOT NULL CHECK (length(source_uri) > 0),
    title            TEXT,
    duration_s       REAL CHECK (duration_s >= 0 AND duration_s < 9e999),
    category         TEXT,
    width            INTEGER CHECK (width > 0),
    height           INTEGER CHECK (height > 0),
    fps              REAL CHECK (fps > 0 AND fps < 9e999),
    metadata         TEXT NOT NULL DEFAULT '{}' CHECK (json_valid(metadata)),
    projection       TEXT,
    state            TEXT NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'leased', 'done', 'failed', 'dead', 'cancelled')),
    attempts         INTEGER NOT NULL DEFAULT 0 CHECK (attempts >= 0),
    last_error       TEXT,
    current_epoch    INTEGER NOT NULL DEFAULT 0 CHECK (current_epoch >= 0),
    committed_epoch  INTEGER CHECK (committed_epoch <= current_epoch),
    stale_commits    INTEGER NOT NULL DEFAULT 0,
    frame_count      INTEGER,
    pair_count       INTEGER,
    summary          TEXT CHECK (summary IS NULL OR json_valid(summary)),
    created_at       TEXT NOT NULL DEFAULT CURRENT_TIMESTAMP,
    updated_at       TEXT NOT NULL DEFAULT CURRENT_TIMESTAMP
);
CREATE INDEX videos_by_state ON videos (state);
CREATE INDEX videos_by_job ON videos (job_id);

CREATE TABLE attempts (
    video_id    TEXT NOT NULL REFERENCES videos (id) ON DELETE CASCADE,
    epoch       INTEGER NOT NULL CHECK (epoch > 0),
    worker      TEXT NOT NULL,
    started_at  TEXT NOT NULL DEFAULT CURRENT_TIMESTAMP,
    ended_at    TEXT,
    outcome     TEXT NOT NULL DEFAULT 'running'
                CHECK (outcome IN ('running', 'completed', 'failed', 'lost', 'released')),
    error       TEXT,
    PRIMARY KEY (video_id, epoch)
);

CREATE TABLE frames (
    video_id     TEXT NOT NULL REFERENCES videos (id) ON DELETE CASCADE,
    frame_index  INTEGER NOT NULL CHECK (frame_index >= 0),
    time_s       REAL NOT NULL CHECK (time_s >= 0 AND time_s < 9e999),
    width        INTEGER NOT NULL CHECK (width > 0),
    height       INTEGER NOT NULL CHECK (height > 0),
    PRIMARY KEY (video_id, frame_index)
);

CREATE TABLE frame_pairs (
    video_id      TEXT NOT NULL,
    frame_a       INTEGER NOT NULL,
    frame_b       INTEGER NOT NULL,
    qw            REAL NOT NULL CHECK (qw > -9e999 AND qw < 9e999),
    qx            REAL NOT NULL CHECK (qx > -9e999 AND qx < 9e999),
    qy            REAL NOT NULL CHECK (qy > -9e999 AND qy < 9e999),
    qz            REAL NOT NULL CHECK (qz > -9e999 AND qz < 9e999),
    tx_m          REAL CHECK (tx_m > -9e999 AND tx_m < 9e999),
    ty_m          REAL CHECK (ty_m > -9e999 AND ty_m < 9e999),
    tz_m          REAL CHECK (tz_m > -9e999 AND tz_m < 9e999),
    sigma         REAL CHECK (sigma > 0 AND sigma < 9e999),
    scale_source  TEXT NOT NULL CHECK (scale_source IN ('depth_model', 'camera_height', 'truth', 'none')),
    view_pairs    INTEGER NOT NULL CHECK (view_pairs > 0),
    lease_epoch   INTEGER NOT NULL,
    PRIMARY KEY (video_id, frame_a, frame_b),
    FOREIGN KEY (video_id, frame_a) REFERENCES frames (video_id, frame_index) ON DELETE CASCADE,
    FOREIGN KEY (video_id, frame_b) REFERENCES frames (video_id, frame_index) ON DELETE CASCADE,
    CHECK (frame_a < frame_b),
    CHECK (abs(qw * qw + qx * qx + qy * qy + qz * qz - 1) < 1e-6),
    CHECK ((tx_m IS NULL) = (ty_m IS NULL) AND (ty_m IS NULL) = (tz_m IS NULL)),
    CHECK ((scale_source = 'none') = (tx_m IS NULL))
);

CREATE TABLE pairs (
    video_id          TEXT NOT NULL,
    frame_a           INTEGER NOT NULL,
    frame_b           INTEGER NOT NULL,
    view_a            INTEGER NOT NULL CHECK (view_a >= 0),
    view_b            INTEGER NOT NULL CHECK (view_b >= 0),
    time_a_s          REAL NOT NULL CHECK (time_a_s >= 0 AND time_a_s < 9e999),
    time_b_s          REAL NOT NULL CHECK (time_b_s >= 0 AND time_b_s < 9e999),
    yaw_a_deg         REAL NOT NULL CHECK (yaw_a_deg > -9e999 AND yaw_a_deg < 9e999),
    pitch_a_deg       REAL NOT NULL CHECK (pitch_a_deg > -9e999 AND pitch_a_deg < 9e999),
    yaw_b_deg         REAL NOT NULL CHECK (yaw_b_deg > -9e999 AND yaw_b_deg < 9e999),
    pitch_b_deg       REAL NOT NULL CHECK (pitch_b_deg > -9e999 AND pitch_b_deg < 9e999),
    initial_yaw_a_deg   REAL NOT NULL CHECK (initial_yaw_a_deg > -9e999 AND initial_yaw_a_deg < 9e999),
    initial_pitch_a_deg REAL NOT NULL CHECK (initial_pitch_a_deg > -9e999 AND initial_pitch_a_deg < 9e999),
    initial_yaw_b_deg   REAL NOT NULL CHECK (initial_yaw_b_deg > -9e999 AND initial_yaw_b_deg < 9e999),
    initial_pitch_b_deg REAL NOT NULL CHECK (initial_pitch_b_deg > -9e999 AND initial_pitch_b_deg < 9e999),
    fov_deg           REAL NOT NULL CHECK (fov_deg > 0 AND fov_deg < 180),
    size_px           INTEGER NOT NULL CHECK (size_px > 1),
    mu                REAL NOT NULL CHECK (mu > -9e999 AND mu < 9e999),
    qw                REAL NOT NULL CHECK (qw > -9e999 AND qw < 9e999),
    qx                REAL NOT NULL CHECK (qx > -9e999 AND qx < 9e999),
    qy                REAL NOT NULL CHECK (qy > -9e999 AND qy < 9e999),
    qz                REAL NOT NULL CHECK (qz > -9e999 AND qz < 9e999),
    -- Derived on write: this SQLite has no trigonometry functions.
    rotation_deg      REAL NOT NULL CHECK (rotation_deg >= 0 AND rotation_deg <= 180),
    tx_m              REAL CHECK (tx_m > -9e999 AND tx_m < 9e999),
    ty_m              REAL CHECK (ty_m > -9e999 AND ty_m < 9e999),
    tz_m              REAL CHECK (tz_m > -9e999 AND tz_m < 9e999),
    translation_norm_m REAL CHECK (translation_norm_m >= 0 AND translation_norm_m < 9e999),
    sigma             REAL CHECK (sigma > 0 AND sigma < 9e999),
    scale_source      TEXT NOT NULL CHECK (scale_source IN ('depth_model', 'camera_height', 'truth', 'none')),
    found_by          TEXT NOT NULL CHECK (found_by IN ('window', 'propagation')),
    refined           INTEGER NOT NULL CHECK (refined IN (0, 1)),
    model_name        TEXT NOT NULL,
    model_version     TEXT NOT NULL,
    parameter_set_id  INTEGER NOT NULL,  -- checked once per commit (see the Postgres schema)
    lease_epoch       INTEGER NOT NULL,
    PRIMARY KEY (video_id, frame_a, frame_b, view_a, view_b),
    -- No foreign keys to frames or videos: only the fenced commit writes pairs, always with
    -- their video's frames in the same transaction, after checking every reference.
    CHECK (frame_a < frame_b),
    CHECK (time_a_s < time_b_s),
    CHECK (abs(qw * qw + qx * qx + qy * qy + qz * qz - 1) < 1e-6),
    CHECK ((tx_m IS NULL) = (ty_m IS NULL) AND (ty_m IS NULL) = (tz_m IS NULL)),
    CHECK ((scale_source = 'none') = (tx_m IS NULL)),
    CHECK ((translation_norm_m IS NULL) = (tx_m IS NULL))
) WITHOUT ROWID;

CREATE VIEW kept_pairs AS
SELECT p.video_id, v.category, p.frame_a, p.frame_b, p.view_a, p.view_b, p.time_a_s, p.time_b_s,
       p.time_b_s - p.time_a_s AS gap_s,
       p.yaw_a_deg, p.pitch_a_deg, p.yaw_b_deg, p.pitch_b_deg, p.fov_deg, p.size_px,
       p.mu,
       p.rotation_deg,
       p.tx_m, p.ty_m, p.tz_m,
       p.translation_norm_m AS translation_m,
       p.sigma, p.scale_source, p.found_by, p.refined, p.model_name, p.model_version
FROM pairs p JOIN videos v ON v.id = p.video_id
WHERE p.tx_m IS NOT NULL;

-- SQLite has no percentile function: the median is the lower middle row, by rank.
CREATE VIEW video_summary AS
WITH ranked AS (
    SELECT video_id, translation_norm_m AS t,
           row_number() OVER (PARTITION BY video_id ORDER BY translation_norm_m) AS k,
           count(*) OVER (PARTITION BY video_id) AS n
    FROM pairs WHERE translation_norm_m IS NOT NULL
)
SELECT v.id AS video_id, v.category, v.duration_s, v.state, v.frame_count,
       (SELECT count(*) FROM pairs p WHERE p.video_id = v.id) AS pairs,
       (SELECT count(p.tx_m) FROM pairs p WHERE p.video_id = v.id) AS metric_pairs,
       coalesce((SELECT avg(CASE WHEN p.found_by = 'propagation' THEN 1.0 ELSE 0.0 END)
                 FROM pairs p WHERE p.video_id = v.id), 0.0) AS long_range_share,
       (SELECT r.t FROM ranked r WHERE r.video_id = v.id AND r.k = (r.n + 1) / 2) AS median_translation_m
FROM videos v;

CREATE VIEW dataset_totals AS
SELECT v.category, 0 AS is_total, count(*) AS videos, coalesce(sum(v.duration_s), 0) / 3600.0 AS hours,
       coalesce(sum(v.frame_count), 0) AS frames, coalesce(sum(v.pair_count), 0) AS pairs
FROM videos v WHERE v.state = 'done' GROUP BY v.category
UNION ALL
SELECT NULL, 1, count(*), coalesce(sum(v.duration_s), 0) / 3600.0,
       coalesce(sum(v.frame_count), 0), coalesce(sum(v.pair_count), 0)
FROM videos v WHERE v.state = 'done';
