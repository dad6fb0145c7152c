-- As postgres/0007_totals_of_stored_results.sql: dataset_totals counts every video whose
-- results are stored (committed_epoch is set), not only those in state 'done', so a video
-- being mined again, or whose re-mining failed or was stopped, stays in the totals with the
-- results that still stand.
DROP VIEW dataset_totals;
CREATE VIEW dataset_totals AS
SELECT v.category, 0 AS is_total, count(*) AS videos, coalesce(sum(v.duration_s), 0) / 3600.0 AS hours,
       coalesce(sum(v.frame_count), 0) AS frames, coalesce(sum(v.pair_count), 0) AS pairs
FROM videos v WHERE v.committed_epoch IS NOT NULL GROUP BY v.category
UNION ALL
SELECT NULL, 1, count(*), coalesce(sum(v.duration_s), 0) / 3600.0,
       coalesce(sum(v.frame_count), 0), coalesce(sum(v.pair_count), 0)
FROM videos v WHERE v.committed_epoch IS NOT NULL;
