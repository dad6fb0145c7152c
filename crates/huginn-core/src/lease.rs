//! The lease policy, with no I/O: how videos are ordered in the ready queue, how long a
//! failed video waits before its next attempt, and when it is dead-lettered instead.
//!
//! The coordinator's Redis scripts apply the same rules inside Redis (they must, to be
//! atomic); the coordinator's tests check the scripts against these functions.

use std::time::Duration;

/// Priorities run from `MIN_PRIORITY` (last) to `MAX_PRIORITY` (first).
pub const MIN_PRIORITY: i32 = -100;
pub const MAX_PRIORITY: i32 = 100;

/// Milliseconds of Unix time at 2020-01-01T00:00:00Z: enqueue times are counted from here so
/// that priority and age fit one exactly representable double.
pub const QUEUE_EPOCH_UNIX_MS: i64 = 1_577_836_800_000;

/// Room for enqueue times in a score: 10¹³ ms is about 317 years after the queue epoch.
const AGE_SPAN_MS: i64 = 10_000_000_000_000;

/// The ready queue's sort key (lower is leased first): by priority, highest first, then by
/// enqueue time, oldest first. At most 2·10¹⁵, below 2⁵³, so a Redis score holds it exactly.
pub fn ready_score(priority: i32, enqueued_unix_ms: i64) -> i64 {
    let priority = priority.clamp(MIN_PRIORITY, MAX_PRIORITY);
    let age = (enqueued_unix_ms - QUEUE_EPOCH_UNIX_MS).clamp(0, AGE_SPAN_MS - 1);
    i64::from(MAX_PRIORITY - priority) * AGE_SPAN_MS + age
}

/// The priority and enqueue time a [`ready_score`] was made from.
pub fn ready_score_parts(score: i64) -> (i32, i64) {
    let priority = MAX_PRIORITY - (score / AGE_SPAN_MS) as i32;
    (priority, score % AGE_SPAN_MS + QUEUE_EPOCH_UNIX_MS)
}

/// How retries are spaced and when they stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetryPolicy {
    /// Attempts a video gets in all, crash reclaims included; then it is dead-lettered.
    pub max_attempts: u32,
    /// The ceiling of the first retry's delay; it doubles with every attempt...
    pub backoff_base: Duration,
    /// ...up to this.
    pub backoff_cap: Duration,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self {
            max_attempts: 5,
            backoff_base: Duration::from_secs(10),
            backoff_cap: Duration::from_secs(600),
        }
    }
}

/// What happens to a video whose attempt failed or whose lease expired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AfterFailure {
    /// Ready again after this delay.
    Retry { delay_ms: i64 },
    /// Attempts used up: to the dead letters with its last error.
    DeadLetter,
    /// A failure that retrying cannot fix (an unsupported projection, say).
    Failed,
}

impl RetryPolicy {
    /// The ceiling of the delay after attempt number `attempts` (1 for the first):
    /// min(cap, base · 2^(attempts − 1)).
    pub fn backoff_ceiling_ms(&self, attempts: u32) -> i64 {
        let base = self.backoff_base.as_millis() as i64;
        let cap = self.backoff_cap.as_millis() as i64;
        let doublings = attempts.saturating_sub(1).min(62);
        base.checked_mul(1_i64 << doublings).unwrap_or(i64::MAX).min(cap)
    }

    /// "Full jitter" backoff (a uniform draw below the ceiling): retries of videos that failed
    /// together spread out instead of arriving together again. `unit` is the draw, in [0, 1).
    pub fn backoff_ms(&self, attempts: u32, unit: f64) -> i64 {
        (unit.clamp(0.0, 1.0) * self.backoff_ceiling_ms(attempts) as f64).floor() as i64
    }

    /// The decision after attempt number `attempts` failed.
    pub fn after_failure(&self, attempts: u32, retryable: bool, unit: f64) -> AfterFailure {
        if !retryable {
            AfterFailure::Failed
        } else if attempts >= self.max_attempts {
            AfterFailure::DeadLetter
        } else {
            AfterFailure::Retry {
                delay_ms: self.backoff_ms(attempts, unit),
            }
        }
    }

    /// Refuses settings that would make leases loop or never retry. Typed, so that a caller
    /// can name the setting in its own terms (the coordinator names its flags).
    pub fn validate(&self) -> Result<(), PolicyError> {
        if self.max_attempts == 0 {
            return Err(PolicyError::NoAttempts);
        }
        if self.backoff_base > self.backoff_cap {
            return Err(PolicyError::BaseOverCap {
                base: self.backoff_base,
                cap: self.backoff_cap,
            });
        }
        Ok(())
    }
}

/// What [`RetryPolicy::validate`] refuses.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PolicyError {
    #[error("max attempts must be at least 1")]
    NoAttempts,
    #[error("the backoff base ({base:?}) is longer than its cap ({cap:?})")]
    BaseOverCap { base: Duration, cap: Duration },
}

/// The states of a video, as the store records them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VideoState {
    Queued,
    Leased,
    Done,
    Failed,
    Dead,
    Cancelled,
}

impl VideoState {
    pub const ALL: [VideoState; 6] = [
        VideoState::Queued,
        VideoState::Leased,
        VideoState::Done,
        VideoState::Failed,
        VideoState::Dead,
        VideoState::Cancelled,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            VideoState::Queued => "queued",
            VideoState::Leased => "leased",
            VideoState::Done => "done",
            VideoState::Failed => "failed",
            VideoState::Dead => "dead",
            VideoState::Cancelled => "cancelled",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.as_str() == s)
    }

    /// Still to be worked on: Redis must hold it (reconcile restores it when Redis lost it).
    pub fn is_unfinished(self) -> bool {
        matches!(self, VideoState::Queued | VideoState::Leased)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn higher_priority_first_then_oldest_first() {
        let t = QUEUE_EPOCH_UNIX_MS + 1_000_000;
        assert!(ready_score(5, t + 10_000) < ready_score(4, t));
        assert!(ready_score(0, t) < ready_score(0, t + 1));
        assert!(ready_score(MAX_PRIORITY, t) < ready_score(MIN_PRIORITY, t));
        assert!((ready_score(MIN_PRIORITY, i64::MAX) as f64) < 2f64.powi(53));
    }

    proptest! {
        #[test]
        fn scores_decode_to_their_parts(p in MIN_PRIORITY..=MAX_PRIORITY, age in 0i64..AGE_SPAN_MS) {
            let t = QUEUE_EPOCH_UNIX_MS + age;
            prop_assert_eq!(ready_score_parts(ready_score(p, t)), (p, t));
        }

        #[test]
        fn backoff_stays_below_its_doubling_ceiling(attempts in 1u32..80, unit in 0.0f64..1.0) {
            let policy = RetryPolicy::default();
            let delay = policy.backoff_ms(attempts, unit);
            let ceiling = policy.backoff_ceiling_ms(attempts);
            prop_assert!(delay >= 0 && delay <= ceiling);
            prop_assert!(ceiling <= policy.backoff_cap.as_millis() as i64);
            prop_assert!(ceiling >= policy.backoff_ceiling_ms(attempts.saturating_sub(1).max(1)));
        }
    }

    #[test]
    fn the_schedule_doubles_to_its_cap() {
        let policy = RetryPolicy {
            max_attempts: 10,
            backoff_base: Duration::from_secs(1),
            backoff_cap: Duration::from_secs(5),
        };
        let ceilings: Vec<i64> = (1..=5).map(|a| policy.backoff_ceiling_ms(a)).collect();
        assert_eq!(ceilings, [1000, 2000, 4000, 5000, 5000]);
        assert_eq!(policy.backoff_ms(2, 0.5), 1000);
    }

    #[test]
    fn attempts_run_out_into_the_dead_letters() {
        let policy = RetryPolicy {
            max_attempts: 3,
            ..RetryPolicy::default()
        };
        assert!(matches!(policy.after_failure(2, true, 0.3), AfterFailure::Retry { .. }));
        assert_eq!(policy.after_failure(3, true, 0.3), AfterFailure::DeadLetter);
        assert_eq!(policy.after_failure(1, false, 0.3), AfterFailure::Failed);
        assert_eq!(
            RetryPolicy {
                max_attempts: 0,
                ..policy
            }
            .validate(),
            Err(PolicyError::NoAttempts)
        );
    }

    #[test]
    fn states_round_trip_through_their_names() {
        for s in VideoState::ALL {
            assert_eq!(VideoState::parse(s.as_str()), Some(s));
        }
        assert!(VideoState::Leased.is_unfinished() && !VideoState::Dead.is_unfinished());
    }
}
