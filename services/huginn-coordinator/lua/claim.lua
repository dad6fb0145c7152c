-- Leases up to #workers videos: ARGV[3] lease ms, ARGV[4..] one worker id per lease wanted.
-- Due retries are promoted first. Returns id, epoch, attempts for each lease granted.
local now = now_ms()
local due = redis.call('ZRANGEBYSCORE', DELAYED, '-inf', now, 'LIMIT', 0, 1000)
for _, id in ipairs(due) do
  redis.call('ZREM', DELAYED, id)
  local h = vkey(id)
  local score = redis.call('HGET', h, 'score')
  if score then
    redis.call('HSET', h, 'state', 'ready')
    redis.call('ZADD', READY, score, id)
  end
end
local lease_ms = tonumber(ARGV[3])
local wanted = #ARGV - 3
local out = {}
if wanted < 1 then return out end
local popped = redis.call('ZPOPMIN', READY, wanted)
local n = 0
for i = 1, #popped, 2 do
  local id = popped[i]
  local h = vkey(id)
  if redis.call('EXISTS', h) == 1 then
    n = n + 1
    local worker = ARGV[3 + n]
    local attempts = redis.call('HINCRBY', h, 'attempts', 1)
    -- Provisional: Postgres assigns the epoch; the coordinator binds it if they differ.
    local epoch = redis.call('HINCRBY', h, 'epoch', 1)
    local deadline = now + lease_ms
    redis.call('HSET', h, 'state', 'leased', 'worker', worker, 'deadline', deadline, 'cancel', '0',
      'frames', 0, 'evaluated', 0, 'kept', 0)
    redis.call('ZADD', LEASED, deadline, id)
    redis.call('SADD', jkey(redis.call('HGET', h, 'job')), id)
    table.insert(out, id)
    table.insert(out, tostring(epoch))
    table.insert(out, tostring(attempts))
  end
end
return out
