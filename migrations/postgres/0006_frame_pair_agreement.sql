-- A frame pair's panorama-to-panorama pose is taken over the largest group of its view pairs
-- that agree on the rotation between the two panoramas (huginn_core::consensus). A view pair
-- outside that group is kept with its own pose, which is then most likely wrong: a view pair
-- whose views share content but whose matches fooled the estimator. agrees_with_frame_pair
-- marks it, so an analyst can keep only the view pairs their frame pair's pose bears out
-- (WHERE agrees_with_frame_pair). NULL for rows stored before the check existed: nobody
-- compared them.
ALTER TABLE pairs ADD COLUMN agrees_with_frame_pair BOOLEAN;
