-- Leases up to #workers videos: ARGV[3] lease ms, ARGV[4..] one worker id per lease wanted.
-- Due retries are promoted first. Returns id, epoch, attempts for each lease granted.
local workers = {}
for i = 4, #ARGV do workers[#workers + 1] = ARGV[i] end
return claim_for(workers, tonumber(ARGV[3]), now_ms())
