-- ARGV[3] job id. Returns {leased videos, frames, pairs evaluated, pairs kept}, summed over
-- the job's leased videos as their holders last reported.
local members = redis.call('SMEMBERS', jkey(ARGV[3]))
local frames, evaluated, kept = 0, 0, 0
for _, id in ipairs(members) do
  local p = redis.call('HMGET', vkey(id), 'frames', 'evaluated', 'kept')
  frames = frames + (tonumber(p[1]) or 0)
  evaluated = evaluated + (tonumber(p[2]) or 0)
  kept = kept + (tonumber(p[3]) or 0)
end
return {#members, frames, evaluated, kept}
