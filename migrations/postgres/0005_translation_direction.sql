-- The unit direction of a pose's translation, in the frame of tx_m (dir = t/|t|). A pair that
-- no scale reaches has a direction but no length; before this column its direction was lost
-- with its length, though the model had estimated it. Pairs with a metric translation get
-- its direction beside it (backfilled here for rows stored before), so one set of columns
-- serves every pair: `WHERE dir_x IS NOT NULL` selects pairs with a direction, `tx_m IS NOT
-- NULL` those with metres. NULL only where the model gave no direction at all.
ALTER TABLE pairs ADD COLUMN dir_x DOUBLE PRECISION,
    ADD COLUMN dir_y DOUBLE PRECISION,
    ADD COLUMN dir_z DOUBLE PRECISION;
UPDATE pairs SET dir_x = tx_m / translation_norm_m, dir_y = ty_m / translation_norm_m,
                 dir_z = tz_m / translation_norm_m
WHERE translation_norm_m > 0;
-- All three or none, of unit length (which also refuses NaN and ±Infinity), and present
-- wherever a metric translation is (the store also checks that the two agree).
ALTER TABLE pairs ADD CONSTRAINT pairs_direction_is_unit CHECK (
        (dir_x IS NULL) = (dir_y IS NULL) AND (dir_y IS NULL) = (dir_z IS NULL)
        AND (dir_x IS NULL OR abs(dir_x * dir_x + dir_y * dir_y + dir_z * dir_z - 1) < 1e-6)),
    ADD CONSTRAINT pairs_metric_translation_has_direction CHECK (
        translation_norm_m IS NULL OR translation_norm_m = 0 OR dir_x IS NOT NULL);

ALTER TABLE frame_pairs ADD COLUMN dir_x DOUBLE PRECISION,
    ADD COLUMN dir_y DOUBLE PRECISION,
    ADD COLUMN dir_z DOUBLE PRECISION;
UPDATE frame_pairs SET dir_x = tx_m / n, dir_y = ty_m / n, dir_z = tz_m / n
FROM (SELECT video_id AS id, frame_a AS a, frame_b AS b, sqrt(tx_m * tx_m + ty_m * ty_m + tz_m * tz_m) AS n
      FROM frame_pairs WHERE tx_m IS NOT NULL) norms
WHERE video_id = norms.id AND frame_a = norms.a AND frame_b = norms.b AND norms.n > 0;
ALTER TABLE frame_pairs ADD CONSTRAINT frame_pairs_direction_is_unit CHECK (
        (dir_x IS NULL) = (dir_y IS NULL) AND (dir_y IS NULL) = (dir_z IS NULL)
        AND (dir_x IS NULL OR abs(dir_x * dir_x + dir_y * dir_y + dir_z * dir_z - 1) < 1e-6)),
    ADD CONSTRAINT frame_pairs_metric_translation_has_direction CHECK (
        tx_m IS NULL OR (tx_m = 0 AND ty_m = 0 AND tz_m = 0) OR dir_x IS NOT NULL);
