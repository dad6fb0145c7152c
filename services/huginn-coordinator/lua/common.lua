-- Shared by every script (prepended at build time). KEYS: ready, delayed, leased sorted
-- sets. ARGV[1]: a clock offset in ms (0 except in tests), ARGV[2]: the key prefix.
-- Every deadline comes from Redis TIME, so coordinators on machines with skewed clocks
-- still agree on when a lease expires.
local READY, DELAYED, LEASED = KEYS[1], KEYS[2], KEYS[3]
local PREFIX = ARGV[2]

local function now_ms()
  local t = redis.call('TIME')
  return tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000) + tonumber(ARGV[1])
end

-- One hash per video: state (ready | delayed | leased), job, score, attempts, epoch,
-- worker, deadline, cancel, and the holder's last progress (frames, evaluated, kept).
local function vkey(id) return PREFIX .. ':v:' .. id end
-- The videos of a job that are leased now (for its in-flight progress).
local function jkey(job) return PREFIX .. ':job:' .. job .. ':leased' end

-- Whether (epoch, worker) holds a live lease on the video; also what it read: state, epoch,
-- worker, deadline, cancel, job.
local function holds(h, epoch, worker, now)
  local s = redis.call('HMGET', h, 'state', 'epoch', 'worker', 'deadline', 'cancel', 'job')
  if s[1] ~= 'leased' or s[2] ~= epoch or s[3] ~= worker then return false, s end
  return tonumber(s[4]) >= now, s
end

-- Forgets a video that `holds` found leased (`s` is what it read): a leased video is only in
-- the leased set, so this takes three calls where `drop` takes six. Completions run it once
-- per video, in the one script a batch of them makes.
local function drop_leased(id, h, s)
  redis.call('SREM', jkey(s[6]), id)
  redis.call('ZREM', LEASED, id)
  redis.call('DEL', h)
end

-- Forgets a video entirely.
local function drop(id, h)
  local job = redis.call('HGET', h, 'job')
  if job then redis.call('SREM', jkey(job), id) end
  redis.call('ZREM', READY, id)
  redis.call('ZREM', DELAYED, id)
  redis.call('ZREM', LEASED, id)
  redis.call('DEL', h)
end

-- Full-jitter backoff, as huginn_core::lease::RetryPolicy::backoff_ms computes it.
local function backoff(attempts, base, cap, unit)
  local ceiling = base * math.pow(2, math.min(attempts - 1, 62))
  if ceiling > cap then ceiling = cap end
  return math.floor(unit * ceiling)
end

-- After a failed attempt or an expired lease: a retry after backoff while attempts remain,
-- else the video leaves Redis (the coordinator records it as dead or failed in Postgres).
local function after_failure(id, h, retryable, max, base, cap, unit, now)
  local attempts = tonumber(redis.call('HGET', h, 'attempts') or '0')
  local job = redis.call('HGET', h, 'job')
  if job then redis.call('SREM', jkey(job), id) end
  redis.call('ZREM', LEASED, id)
  if retryable and attempts < max then
    local delay = backoff(attempts, base, cap, unit)
    redis.call('HSET', h, 'state', 'delayed', 'worker', '', 'deadline', '0')
    redis.call('ZADD', DELAYED, now + delay, id)
    return 'retry', delay, attempts
  end
  redis.call('DEL', h)
  if retryable then return 'dead', 0, attempts end
  return 'failed', 0, attempts
end

-- Leases up to #workers videos, one for each worker id in `workers` in order, with deadlines
-- from `now`; due retries are promoted first. Returns id, epoch, attempts for each lease
-- granted (fewer than asked when fewer are ready).
local function claim_for(workers, lease_ms, now)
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
  local out = {}
  if #workers < 1 then return out end
  local popped = redis.call('ZPOPMIN', READY, #workers)
  -- Numbers are turned into strings once each: a Lua number handed to redis.call is
  -- formatted with printf's %.17g, which was a tenth of Redis's CPU in the lease bench.
  local deadline = tostring(now + lease_ms)
  local n = 0
  for i = 1, #popped, 2 do
    local id = popped[i]
    local h = vkey(id)
    -- One read and one write of the hash per lease (four calls in all, not seven): every
    -- video's hash has its job, so none means the hash is gone.
    local v = redis.call('HMGET', h, 'job', 'attempts', 'epoch')
    if v[1] then
      n = n + 1
      local worker = workers[n]
      local attempts = tostring(tonumber(v[2] or '0') + 1)
      -- Provisional: Postgres assigns the epoch; the coordinator binds it if they differ.
      local epoch = tostring(tonumber(v[3] or '0') + 1)
      redis.call('HSET', h, 'state', 'leased', 'attempts', attempts, 'epoch', epoch, 'worker', worker,
        'deadline', deadline, 'cancel', '0', 'frames', '0', 'evaluated', '0', 'kept', '0')
      redis.call('ZADD', LEASED, deadline, id)
      redis.call('SADD', jkey(v[1]), id)
      table.insert(out, id)
      table.insert(out, epoch)
      table.insert(out, attempts)
    end
  end
  return out
end
