-- ARGV[3] id, [4] epoch, [5] worker, [6] retryable (1/0), [7] max attempts, [8] backoff
-- base ms, [9] cap ms, [10] jitter draw in [0, 1).
-- Returns {outcome, delay ms, attempts}: retry | dead | failed | cancelled | lost.
local now = now_ms()
local id = ARGV[3]
local h = vkey(id)
local live, s = holds(h, ARGV[4], ARGV[5], now)
if not live then return {'lost', '0', '0'} end
if s[5] == '1' then
  drop(id, h)
  return {'cancelled', '0', '0'}
end
local outcome, delay, attempts = after_failure(id, h, ARGV[6] == '1', tonumber(ARGV[7]),
  tonumber(ARGV[8]), tonumber(ARGV[9]), tonumber(ARGV[10]), now)
return {outcome, tostring(delay), tostring(attempts)}
