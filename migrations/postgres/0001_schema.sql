-- Huginn's system of record. What lives here survives the loss of everything else: Redis
-- queues and leases are rebuilt from `videos` (state, current_epoch).

-- A finite double: Postgres orders NaN above +Infinity, so one range check excludes all three.
CREATE DOMAIN finite_f64 AS DOUBLE PRECISION
    CHECK (VALUE > '-Infinity'::float8 AND VALUE < 'Infinity'::float8);

-- Every mining parameter set is stored once; every pair points at the one that made it.
CREATE TABLE parameter_sets (
    id          BIGSERIAL PRIMARY KEY,
    digest      TEXT NOT NULL UNIQUE,          -- sha-256 of the canonical JSON
    parameters  JSONB NOT NULL,
    created_at  TIMESTAMPTZ NOT NULL DEFAULT now()
);

CREATE TABLE jobs (
    id               BIGSERIAL PRIMARY KEY,
    idempotency_key  TEXT UNIQUE,
    parameter_set_id BIGINT NOT NULL REFERENCES parameter_sets (id),
    priority         INTEGER NOT NULL DEFAULT 0,
    state            TEXT NOT NULL DEFAULT 'active' CHECK (state IN ('active', 'cancelled', 'done')),
    video_count      INTEGER NOT NULL DEFAULT 0 CHECK (video_count >= 0),
    created_at       TIMESTAMPTZ NOT NULL DEFAULT now(),
    updated_at       TIMESTAMPTZ NOT NULL DEFAULT now()
);

CREATE TABLE videos (
    -- Byte-wise collation: ids are identifiers, and memcmp keeps the bulk path's key checks cheap.
    id               TEXT COLLATE "C" PRIMARY KEY CHECK (length(id) BETWEEN 1 AND 512),
    job_id           BIGINT NOT NULL REFERENCES jobs (id),
    source_uri       TEXT NOT NULL CHECK (length(source_uri) > 0),
    -- What a manifest says (the 360-1M metadata columns); the rest of its row is in metadata.
    title            TEXT,
    duration_s       finite_f64 CHECK (duration_s >= 0),
    category         TEXT,
    width            INTEGER CHECK (width > 0),
    height           INTEGER CHECK (height > 0),
    fps              finite_f64 CHECK (fps > 0),
    metadata         JSONB NOT NULL DEFAULT '{}',
    projection       TEXT,
    state            TEXT NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'leased', 'done', 'failed', 'dead', 'cancelled')),
    attempts         INTEGER NOT NULL DEFAULT 0 CHECK (attempts >= 0),
    last_error       TEXT,
    -- The fencing token: raised by every lease; a commit must carry the current one.
    current_epoch    BIGINT NOT NULL DEFAULT 0 CHECK (current_epoch >= 0),
    committed_epoch  BIGINT CHECK (committed_epoch <= current_epoch),
    stale_commits    INTEGER NOT NULL DEFAULT 0,
    frame_count      INTEGER,
    pair_count       INTEGER,
    summary          JSONB,
    created_at       TIMESTAMPTZ NOT NULL DEFAULT now(),
    updated_at       TIMESTAMPTZ NOT NULL DEFAULT now()
);
CREATE INDEX videos_by_state ON videos (state);
CREATE INDEX videos_by_job ON videos (job_id);

-- One row per lease: who held it, how it ended.
CREATE TABLE attempts (
    video_id    TEXT COLLATE "C" NOT NULL REFERENCES videos (id) ON DELETE CASCADE,
    epoch       BIGINT NOT NULL CHECK (epoch > 0),
    worker      TEXT NOT NULL,
    started_at  TIMESTAMPTZ NOT NULL DEFAULT now(),
    ended_at    TIMESTAMPTZ,
    outcome     TEXT NOT NULL DEFAULT 'running'
                CHECK (outcome IN ('running', 'completed', 'failed', 'lost', 'released')),
    error       TEXT,
    PRIMARY KEY (video_id, epoch)
);

CREATE TABLE frames (
    video_id     TEXT COLLATE "C" NOT NULL REFERENCES videos (id) ON DELETE CASCADE,
    frame_index  INTEGER NOT NULL CHECK (frame_index >= 0),
    time_s       finite_f64 NOT NULL CHECK (time_s >= 0),
    width        INTEGER NOT NULL CHECK (width > 0),
    height       INTEGER NOT NULL CHECK (height > 0),
    PRIMARY KEY (video_id, frame_index)
);

-- Panorama-to-panorama poses: rotation and metric translation of frame b in frame a.
CREATE TABLE frame_pairs (
    video_id      TEXT COLLATE "C" NOT NULL,
    frame_a       INTEGER NOT NULL,
    frame_b       INTEGER NOT NULL,
    qw            finite_f64 NOT NULL,
    qx            finite_f64 NOT NULL,
    qy            finite_f64 NOT NULL,
    qz            finite_f64 NOT NULL,
    tx_m          finite_f64,
    ty_m          finite_f64,
    tz_m          finite_f64,
    sigma         finite_f64 CHECK (sigma > 0),
    scale_source  TEXT NOT NULL CHECK (scale_source IN ('depth_model', 'camera_height', 'truth', 'none')),
    view_pairs    INTEGER NOT NULL CHECK (view_pairs > 0),
    lease_epoch   BIGINT NOT NULL,
    PRIMARY KEY (video_id, frame_a, frame_b),
    FOREIGN KEY (video_id, frame_a) REFERENCES frames (video_id, frame_index) ON DELETE CASCADE,
    FOREIGN KEY (video_id, frame_b) REFERENCES frames (video_id, frame_index) ON DELETE CASCADE,
    CHECK (frame_a < frame_b),
    CHECK (abs(qw * qw + qx * qx + qy * qy + qz * qz - 1) < 1e-6),
    CHECK ((tx_m IS NULL) = (ty_m IS NULL) AND (ty_m IS NULL) = (tz_m IS NULL)),
    CHECK ((scale_source = 'none') = (tx_m IS NULL))
);

-- View pairs: two perspective views of two frames, their relative pose (view b in view a's
-- camera frame, OpenCV convention x_b = R·x_a + t), confidence and how they were found.
CREATE TABLE pairs (
    video_id          TEXT COLLATE "C" NOT NULL,
    frame_a           INTEGER NOT NULL,
    frame_b           INTEGER NOT NULL,
    -- Which of the parameter set's initial views each side started from (natural key).
    view_a            SMALLINT NOT NULL CHECK (view_a >= 0),
    view_b            SMALLINT NOT NULL CHECK (view_b >= 0),
    time_a_s          DOUBLE PRECISION NOT NULL,
    time_b_s          DOUBLE PRECISION NOT NULL,
    -- The views as stored (refined if refined), and where refinement started.
    yaw_a_deg         DOUBLE PRECISION NOT NULL,
    pitch_a_deg       DOUBLE PRECISION NOT NULL,
    yaw_b_deg         DOUBLE PRECISION NOT NULL,
    pitch_b_deg       DOUBLE PRECISION NOT NULL,
    initial_yaw_a_deg   DOUBLE PRECISION NOT NULL,
    initial_pitch_a_deg DOUBLE PRECISION NOT NULL,
    initial_yaw_b_deg   DOUBLE PRECISION NOT NULL,
    initial_pitch_b_deg DOUBLE PRECISION NOT NULL,
    fov_deg           DOUBLE PRECISION NOT NULL CHECK (fov_deg > 0 AND fov_deg < 180),
    size_px           INTEGER NOT NULL CHECK (size_px > 1),
    mu                DOUBLE PRECISION NOT NULL,
    qw                DOUBLE PRECISION NOT NULL,
    qx                DOUBLE PRECISION NOT NULL,
    qy                DOUBLE PRECISION NOT NULL,
    qz                DOUBLE PRECISION NOT NULL,
    -- Derived on write, so analysts (and SQLite, which lacks trigonometry) need no maths.
    rotation_deg      DOUBLE PRECISION NOT NULL CHECK (rotation_deg >= 0 AND rotation_deg <= 180),
    tx_m              DOUBLE PRECISION,
    ty_m              DOUBLE PRECISION,
    tz_m              DOUBLE PRECISION,
    translation_norm_m DOUBLE PRECISION CHECK (translation_norm_m >= 0),
    sigma             DOUBLE PRECISION CHECK (sigma > 0),
    scale_source      TEXT NOT NULL CHECK (scale_source IN ('depth_model', 'camera_height', 'truth', 'none')),
    found_by          TEXT NOT NULL CHECK (found_by IN ('window', 'propagation')),
    refined           BOOLEAN NOT NULL,
    model_name        TEXT NOT NULL,
    model_version     TEXT NOT NULL,
    -- Checked once per commit rather than by a per-row foreign key: a commit writes
    -- tens of thousands of pairs and a row trigger each would dominate its cost.
    parameter_set_id  BIGINT NOT NULL,
    lease_epoch       BIGINT NOT NULL,
    PRIMARY KEY (video_id, frame_a, frame_b, view_a, view_b),
    -- No foreign keys to frames or videos: only the fenced commit writes pairs, always with
    -- their video's frames in the same transaction, after checking every reference.
    -- Every number finite, in one expression (cheaper than a domain check per column on
    -- the bulk path): x·0 is 0 for finite x and NaN for NaN or ±Infinity, and NaN = 0 is
    -- false. (A sum beyond 1e308 would be refused too; no pose comes near.)
    CHECK ((time_a_s + time_b_s + yaw_a_deg + pitch_a_deg + yaw_b_deg + pitch_b_deg + initial_yaw_a_deg + initial_pitch_a_deg + initial_yaw_b_deg + initial_pitch_b_deg + fov_deg + mu + qw + qx + qy + qz + rotation_deg + coalesce(tx_m, 0) + coalesce(ty_m, 0) + coalesce(tz_m, 0) + coalesce(translation_norm_m, 0) + coalesce(sigma, 0)) * 0 = 0),
    CHECK (frame_a < frame_b),
    CHECK (time_a_s < time_b_s),
    CHECK (abs(qw * qw + qx * qx + qy * qy + qz * qz - 1) < 1e-6),
    CHECK ((tx_m IS NULL) = (ty_m IS NULL) AND (ty_m IS NULL) = (tz_m IS NULL)),
    CHECK ((scale_source = 'none') = (tx_m IS NULL)),
    CHECK ((translation_norm_m IS NULL) = (tx_m IS NULL)),
    CHECK (abs(rotation_deg - degrees(2 * acos(least(1.0, abs(qw))))) < 1e-6)
);

-- For analysts -------------------------------------------------------------------------------

-- Pairs with a metric translation, angles in degrees, and the video's category.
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

-- One row per mined video. The median is the lower middle value, as in the SQLite schema.
CREATE VIEW video_summary AS
SELECT v.id AS video_id, v.category, v.duration_s, v.state, v.frame_count,
       count(p.video_id) AS pairs,
       count(p.tx_m) AS metric_pairs,
       coalesce(avg(CASE WHEN p.found_by = 'propagation' THEN 1.0 ELSE 0.0 END), 0)::float8 AS long_range_share,
       percentile_disc(0.5) WITHIN GROUP (
           ORDER BY p.translation_norm_m) AS median_translation_m
FROM videos v LEFT JOIN pairs p ON p.video_id = v.id
GROUP BY v.id, v.category, v.duration_s, v.state, v.frame_count;

-- Dataset totals in the paper's terms, per category and overall (is_total).
CREATE VIEW dataset_totals AS
SELECT v.category, grouping(v.category) = 1 AS is_total,
       count(*) AS videos,
       (coalesce(sum(v.duration_s), 0) / 3600.0)::float8 AS hours,
       coalesce(sum(v.frame_count), 0) AS frames,
       coalesce(sum(v.pair_count), 0) AS pairs
FROM videos v WHERE v.state = 'done'
GROUP BY ROLLUP (v.category);
