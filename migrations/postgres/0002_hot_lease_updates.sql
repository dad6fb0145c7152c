-- Every attempt changes a video's row twice (queued -> leased with a new epoch, then leased ->
-- done or back to queued) and its attempt row once. Postgres can make such an update "HOT"
-- (heap-only: the new row version goes on the same page and no index is touched) only when no
-- indexed column changes value, predicate columns of partial indexes included, and the page
-- has room. `videos_by_state` indexed the very column every lease changes, so each update
-- wrote a new entry into all three of the table's indexes.

-- What reconcile pages through: a video is unfinished while queued or leased. The column stays
-- true across a lease (queued -> leased) and a requeue, so those updates can be HOT; only the
-- step into a final state changes it.
ALTER TABLE videos
    ADD COLUMN unfinished BOOLEAN GENERATED ALWAYS AS (state IN ('queued', 'leased')) STORED;
CREATE INDEX videos_unfinished ON videos (id) WHERE unfinished;
DROP INDEX videos_by_state;

-- Room on each page for the updated versions (HOT needs it; page pruning reclaims the old ones).
ALTER TABLE videos SET (fillfactor = 70);
ALTER TABLE attempts SET (fillfactor = 70);

-- Attempt rows are written only by the lease statements, for a video the same statement has
-- just updated, and videos are never deleted: the reference holds by construction, as for
-- pairs and frame pairs. The per-row check it replaces (a trigger locking the video row for
-- each attempt opened) was about a quarter of a batched lease's time in Postgres.
ALTER TABLE attempts DROP CONSTRAINT attempts_video_id_fkey;
