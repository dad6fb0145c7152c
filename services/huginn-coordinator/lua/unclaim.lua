-- Undoes a claim Postgres did not record. ARGV[3] id, [4] epoch, [5] worker, [6] 'requeue'
-- (Postgres was unreachable: ready again, uncounted) or 'drop' (Postgres says the video is
-- finished or cancelled: forget it).
local id = ARGV[3]
local h = vkey(id)
local s = redis.call('HMGET', h, 'state', 'epoch', 'worker', 'score', 'job')
if s[1] ~= 'leased' or s[2] ~= ARGV[4] or s[3] ~= ARGV[5] then return 0 end
if ARGV[6] == 'drop' then
  drop(id, h)
  return 1
end
redis.call('HINCRBY', h, 'attempts', -1)
redis.call('HINCRBY', h, 'epoch', -1)
redis.call('HSET', h, 'state', 'ready', 'worker', '', 'deadline', '0')
redis.call('ZREM', LEASED, id)
redis.call('SREM', jkey(s[5]), id)
redis.call('ZADD', READY, s[4], id)
return 1
