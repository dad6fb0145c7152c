-- As postgres/0004_borrowed_scale.sql: a scale borrowed from two frame pairs through a frame
-- they share is marked, so an analyst can keep only the scales fitted to a pair's own views.
ALTER TABLE pairs ADD COLUMN scale_borrowed INTEGER NOT NULL DEFAULT 0
    CHECK (scale_borrowed IN (0, 1) AND (scale_borrowed = 0 OR tx_m IS NOT NULL));
ALTER TABLE frame_pairs ADD COLUMN scale_borrowed INTEGER NOT NULL DEFAULT 0
    CHECK (scale_borrowed IN (0, 1) AND (scale_borrowed = 0 OR tx_m IS NOT NULL));

DROP VIEW kept_pairs;
CREATE VIEW kept_pairs AS
SELECT p.video_id, v.category, p.frame_a, p.frame_b, p.view_a, p.view_b, p.time_a_s, p.time_b_s,
       p.time_b_s - p.time_a_s AS gap_s,
       p.yaw_a_deg, p.pitch_a_deg, p.yaw_b_deg, p.pitch_b_deg, p.fov_deg, p.size_px,
       p.mu,
       p.rotation_deg,
       p.tx_m, p.ty_m, p.tz_m,
       p.translation_norm_m AS translation_m,
       p.sigma, p.scale_source, p.found_by, p.refined, p.model_name, p.model_version,
       p.scale_borrowed
FROM pairs p JOIN videos v ON v.id = p.video_id
WHERE p.tx_m IS NOT NULL;
