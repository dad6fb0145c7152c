-- ARGV[3] id, [4] epoch, [5] worker, [6] lease ms, [7] frames, [8] pairs evaluated,
-- [9] pairs kept. Returns {'ok', deadline} | {'lost'} | {'cancelled'}.
local now = now_ms()
local id = ARGV[3]
local h = vkey(id)
local live, s = holds(h, ARGV[4], ARGV[5], now)
if not live then return {'lost'} end
if s[5] == '1' then return {'cancelled'} end
local deadline = now + tonumber(ARGV[6])
redis.call('HSET', h, 'deadline', deadline, 'frames', ARGV[7], 'evaluated', ARGV[8], 'kept', ARGV[9])
redis.call('ZADD', LEASED, 'XX', deadline, id)
return {'ok', tostring(deadline)}
