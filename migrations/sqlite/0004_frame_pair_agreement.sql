-- As postgres/0006_frame_pair_agreement.sql: a view pair whose rotation between the panoramas
-- disagrees with its frame pair's largest agreeing group is marked 0 (1 where it agrees; NULL
-- for rows stored before the check existed).
ALTER TABLE pairs ADD COLUMN agrees_with_frame_pair INTEGER CHECK (agrees_with_frame_pair IN (0, 1));
