-- ARGV[3]: lease ms for the next videos; ARGV[4..]: one (id, epoch, worker, next) quadruple
-- per completion, `next` the worker id that wants its next video leased, or ''. Only the
-- holder of a live lease completes. Returns, per quadruple in order, 'ok' | 'cancelled' |
-- 'lost', then id, epoch, attempts for each next video claimed, in the order of the
-- completions that held and asked for one. One script for a batch of completions and their
-- next leases: under load one round trip serves every Complete waiting.
local now = now_ms()
local out = {}
local next_workers = {}
for i = 4, #ARGV - 3, 4 do
  local id = ARGV[i]
  local h = vkey(id)
  local live, s = holds(h, ARGV[i + 1], ARGV[i + 2], now)
  if not live then
    table.insert(out, 'lost')
  else
    drop_leased(id, h, s)
    if s[5] == '1' then
      table.insert(out, 'cancelled')
    else
      table.insert(out, 'ok')
      if ARGV[i + 3] ~= '' then table.insert(next_workers, ARGV[i + 3]) end
    end
  end
end
for _, v in ipairs(claim_for(next_workers, tonumber(ARGV[3]), now)) do table.insert(out, v) end
return out
