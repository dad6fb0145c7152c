-- ARGV[3..]: videos of a cancelled job. Queued ones are forgotten; leased ones are marked,
-- so that their holder hears CANCELLED at its next renewal. Returns how many were found.
local n = 0
for i = 3, #ARGV do
  local id = ARGV[i]
  local h = vkey(id)
  local state = redis.call('HGET', h, 'state')
  if state == 'leased' then
    redis.call('HSET', h, 'cancel', '1')
    n = n + 1
  elseif state then
    drop(id, h)
    n = n + 1
  end
end
return n
