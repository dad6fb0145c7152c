-- Takes back leases past their deadline. ARGV[3] max attempts, [4] backoff base ms,
-- [5] cap ms, [6..] one jitter draw per lease to reap (so at most #ARGV - 5 are reaped).
-- An expired lease counts as a failed attempt: a video that keeps killing its workers runs
-- out of attempts like any other. Returns id, epoch, outcome, delay ms for each.
local now = now_ms()
local limit = #ARGV - 5
local out = {}
if limit < 1 then return out end
local expired = redis.call('ZRANGEBYSCORE', LEASED, '-inf', '(' .. now, 'LIMIT', 0, limit)
for i, id in ipairs(expired) do
  local h = vkey(id)
  local s = redis.call('HMGET', h, 'epoch', 'cancel')
  local outcome, delay = 'cancelled', 0
  if s[1] == false then
    redis.call('ZREM', LEASED, id)
    outcome = 'gone'
  elseif s[2] == '1' then
    drop(id, h)
  else
    outcome, delay = after_failure(id, h, true, tonumber(ARGV[3]), tonumber(ARGV[4]),
      tonumber(ARGV[5]), tonumber(ARGV[5 + i]), now)
  end
  table.insert(out, id)
  table.insert(out, s[1] or '0')
  table.insert(out, outcome)
  table.insert(out, tostring(delay))
end
return out
