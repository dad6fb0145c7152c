-- 0002 left 30% of each page free for HOT updates, but a batch leases (or closes the attempts
-- of) videos that sit side by side: they were submitted together, and leases go by priority
-- and age. One statement then writes a new version of every row on a page, and none of the old
-- versions can be pruned before it commits. At fillfactor 70 a page holds about twice as many
-- rows as its free space has room for, so about half of those updates could not stay on their
-- page and wrote new entries into every index (benches/lease.rs, 256 workers: 15,200 of
-- 30,000 leases and 18,100 of 30,000 attempt closes were HOT). With more than half of each
-- page free, every row of a page has room for its next version: all 30,000 of each were HOT,
-- Postgres's CPU per cycle fell from 85-91 to 70-71 µs, and cycles/s rose 12%. The cost is
-- about twice the pages for these two tables, which hold a row per video and per attempt
-- (the pairs, frames and frame pairs are untouched). A completion's update stays non-HOT:
-- it changes `unfinished`, which the reconcile index is built on.
-- Existing pages keep their old packing until rewritten (VACUUM FULL or CLUSTER).
ALTER TABLE videos SET (fillfactor = 45);
ALTER TABLE attempts SET (fillfactor = 45);
