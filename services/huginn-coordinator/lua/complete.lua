-- ARGV[3..]: one (id, epoch, worker) triple per completion. Only the holder of a live lease
-- completes. Returns, per triple in order, 'ok' | 'cancelled' | 'lost'. One script for a
-- batch of completions: under load one round trip serves every Complete waiting.
local now = now_ms()
local out = {}
for i = 3, #ARGV - 2, 3 do
  local id = ARGV[i]
  local h = vkey(id)
  local live, s = holds(h, ARGV[i + 1], ARGV[i + 2], now)
  if not live then
    table.insert(out, 'lost')
  else
    drop(id, h)
    if s[5] == '1' then table.insert(out, 'cancelled') else table.insert(out, 'ok') end
  end
end
return out
