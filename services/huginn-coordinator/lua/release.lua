-- Hands a lease back unfinished (a draining worker): ready again at its old place, and the
-- attempt is not counted. ARGV[3] id, [4] epoch, [5] worker. Returns 1 if released.
local now = now_ms()
local id = ARGV[3]
local h = vkey(id)
local live, s = holds(h, ARGV[4], ARGV[5], now)
if not live then return 0 end
if s[5] == '1' then
  drop(id, h)
  return 1
end
redis.call('HINCRBY', h, 'attempts', -1)
redis.call('HSET', h, 'state', 'ready', 'worker', '', 'deadline', '0')
redis.call('ZREM', LEASED, id)
redis.call('SREM', jkey(redis.call('HGET', h, 'job')), id)
redis.call('ZADD', READY, redis.call('HGET', h, 'score'), id)
return 1
