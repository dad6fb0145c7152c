-- dataset_totals counts what the dataset holds: every video whose results are stored
-- (committed_epoch is set), whatever its state now. It counted state = 'done' only, so a
-- video being mined again (`huginn mine --replace`, a lease taken over) or one whose
-- re-mining failed, was stopped or went dead dropped out of the totals, though its earlier
-- results stand until a commit replaces them.
CREATE OR REPLACE VIEW dataset_totals AS
SELECT v.category, grouping(v.category) = 1 AS is_total,
       count(*) AS videos,
       (coalesce(sum(v.duration_s), 0) / 3600.0)::float8 AS hours,
       coalesce(sum(v.frame_count), 0) AS frames,
       coalesce(sum(v.pair_count), 0) AS pairs
FROM videos v WHERE v.committed_epoch IS NOT NULL
GROUP BY ROLLUP (v.category);
