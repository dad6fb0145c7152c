-- Sets the epoch Postgres assigned to a fresh lease. ARGV[3] id, [4] provisional epoch,
-- [5] Postgres's epoch, [6] worker. Returns 1 if the lease was still there.
local h = vkey(ARGV[3])
local s = redis.call('HMGET', h, 'state', 'epoch', 'worker')
if s[1] ~= 'leased' or s[2] ~= ARGV[4] or s[3] ~= ARGV[6] then return 0 end
redis.call('HSET', h, 'epoch', ARGV[5])
return 1
