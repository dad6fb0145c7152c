-- Puts back videos Redis lost (reconcile, retry). ARGV[3..] in groups of five: id, job,
-- score, attempts, epoch. A video Redis still has is left alone. Returns how many were put back.
local n = 0
for i = 3, #ARGV, 5 do
  local id = ARGV[i]
  local h = vkey(id)
  if redis.call('EXISTS', h) == 0 then
    redis.call('HSET', h, 'state', 'ready', 'job', ARGV[i + 1], 'score', ARGV[i + 2],
      'attempts', ARGV[i + 3], 'epoch', ARGV[i + 4], 'worker', '', 'deadline', '0', 'cancel', '0')
    redis.call('ZADD', READY, ARGV[i + 2], id)
    n = n + 1
  end
end
return n
