-- A frame pair whose own views give no scale (too far apart for the camera-height prior to
-- see one floor from both places) can borrow one: the metric poses of two frame pairs through
-- a frame they share compose to its pose, and where the composition agrees with its own
-- rotation and translation direction, the composed baseline's length is its scale
-- (huginn_core::scale::chained_scales). scale_source then names where the borrowed poses'
-- scale came from, and scale_borrowed says it was borrowed, so an analyst can keep only the
-- scales fitted to a pair's own views.
ALTER TABLE pairs ADD COLUMN scale_borrowed BOOLEAN NOT NULL DEFAULT false,
    ADD CONSTRAINT pairs_borrowed_scale_is_metric CHECK (NOT scale_borrowed OR tx_m IS NOT NULL);
ALTER TABLE frame_pairs ADD COLUMN scale_borrowed BOOLEAN NOT NULL DEFAULT false,
    ADD CONSTRAINT frame_pairs_borrowed_scale_is_metric CHECK (NOT scale_borrowed OR tx_m IS NOT NULL);

-- The same view, with the new column at the end (CREATE OR REPLACE may only append).
CREATE OR REPLACE VIEW kept_pairs AS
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
