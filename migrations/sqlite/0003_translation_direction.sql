-- As postgres/0005_translation_direction.sql: the unit direction of a pose's translation,
-- kept for pairs that no scale reaches, and beside the metric translation where there is one.
-- dir_z, added last, checks all three: all or none, of unit length (which refuses NaN and
-- ±Infinity too). ADD COLUMN tests its checks against the rows already there, before any
-- backfill, so the rule that a metric translation has a direction is kept by triggers.
ALTER TABLE pairs ADD COLUMN dir_x REAL;
ALTER TABLE pairs ADD COLUMN dir_y REAL;
ALTER TABLE pairs ADD COLUMN dir_z REAL CHECK (
    (dir_x IS NULL) = (dir_y IS NULL) AND (dir_y IS NULL) = (dir_z IS NULL)
    AND (dir_x IS NULL OR abs(dir_x * dir_x + dir_y * dir_y + dir_z * dir_z - 1) < 1e-6));
UPDATE pairs SET dir_x = tx_m / translation_norm_m, dir_y = ty_m / translation_norm_m,
                 dir_z = tz_m / translation_norm_m
WHERE translation_norm_m > 0;

ALTER TABLE frame_pairs ADD COLUMN dir_x REAL;
ALTER TABLE frame_pairs ADD COLUMN dir_y REAL;
ALTER TABLE frame_pairs ADD COLUMN dir_z REAL CHECK (
    (dir_x IS NULL) = (dir_y IS NULL) AND (dir_y IS NULL) = (dir_z IS NULL)
    AND (dir_x IS NULL OR abs(dir_x * dir_x + dir_y * dir_y + dir_z * dir_z - 1) < 1e-6));
-- Frame pairs stored before keep no direction: this SQLite has no sqrt to take the norm of
-- their translation with (their view pairs' directions are backfilled above).

-- On insert and on update, as a CHECK would be.
CREATE TRIGGER pairs_metric_translation_has_direction BEFORE INSERT ON pairs
WHEN NOT (NEW.translation_norm_m IS NULL OR NEW.translation_norm_m = 0 OR NEW.dir_x IS NOT NULL)
BEGIN
    SELECT RAISE(ABORT, 'pairs: a metric translation needs its direction (dir_x, dir_y, dir_z)');
END;
CREATE TRIGGER pairs_metric_translation_keeps_direction BEFORE UPDATE ON pairs
WHEN NOT (NEW.translation_norm_m IS NULL OR NEW.translation_norm_m = 0 OR NEW.dir_x IS NOT NULL)
BEGIN
    SELECT RAISE(ABORT, 'pairs: a metric translation needs its direction (dir_x, dir_y, dir_z)');
END;
CREATE TRIGGER frame_pairs_metric_translation_has_direction BEFORE INSERT ON frame_pairs
WHEN NOT (NEW.tx_m IS NULL OR (NEW.tx_m = 0 AND NEW.ty_m = 0 AND NEW.tz_m = 0) OR NEW.dir_x IS NOT NULL)
BEGIN
    SELECT RAISE(ABORT, 'frame_pairs: a metric translation needs its direction (dir_x, dir_y, dir_z)');
END;
CREATE TRIGGER frame_pairs_metric_translation_keeps_direction BEFORE UPDATE ON frame_pairs
WHEN NOT (NEW.tx_m IS NULL OR (NEW.tx_m = 0 AND NEW.ty_m = 0 AND NEW.tz_m = 0) OR NEW.dir_x IS NOT NULL)
BEGIN
    SELECT RAISE(ABORT, 'frame_pairs: a metric translation needs its direction (dir_x, dir_y, dir_z)');
END;
