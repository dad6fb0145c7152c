-- ARGV[3] id, [4] epoch, [5] worker. Only the holder of a live lease completes.
-- Returns 'ok' | 'cancelled' | 'lost'.
local now = now_ms()
local id = ARGV[3]
local h = vkey(id)
local live, s = holds(h, ARGV[4], ARGV[5], now)
if not live then return 'lost' end
drop(id, h)
if s[5] == '1' then return 'cancelled' end
return 'ok'
