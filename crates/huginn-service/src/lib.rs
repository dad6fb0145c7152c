//! Plumbing shared by the binaries (the coordinator, the worker and `huginn`), so that they start,
//! stop and report a failure the same way.

/// An error and its causes on one line, as the binaries print them: each cause after a colon, but
/// not one whose words the line already ends with. Why: some libraries' errors repeat their
/// source in their own message, or wrap an error of the same message (tonic's connect error
/// read "tcp connect error: tcp connect error: Connection refused"), and a cause said twice
/// reads as two failures. An `anyhow::Error` is passed as `&*error`.
pub fn error_line(error: &(dyn std::error::Error + 'static)) -> String {
    let mut line = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        let said = cause.to_string();
        if !ends_with_words(&line, &said) {
            line = format!("{line}: {said}");
        }
        source = cause.source();
    }
    line
}

/// Whether `line` ends with `words` as whole words: "host unreachable" does not end with the
/// words "reachable", and a cause saying only that would be lost.
fn ends_with_words(line: &str, words: &str) -> bool {
    line.strip_suffix(words)
        .is_some_and(|before| !before.ends_with(|c: char| c.is_alphanumeric()))
}

/// A gRPC status as a person reads it: what failed underneath, where the channel failed (the
/// status has a source), else the coordinator's message and code. Why: a status's own Display
/// is close to its Debug form (`code: '…', message: "…", source: tonic::transport::Error(…)`),
/// and a transport failure's message alone ("transport error") does not say what failed.
pub fn status_line(status: &tonic::Status) -> String {
    match std::error::Error::source(status) {
        Some(cause) => error_line(cause),
        None => format!("{} ({:?})", status.message(), status.code()),
    }
}

/// A count flag's value, which must be 1 or more (`value_parser = huginn_service::at_least_one::<u64>`):
/// a zero there would make the binary do nothing (no slots, no jobs shown) or refuse every
/// video (no bytes to download, no time to fetch), so clap refuses it by the flag.
pub fn at_least_one<T>(text: &str) -> Result<T, String>
where
    T: std::str::FromStr + PartialOrd + From<u8>,
    T::Err: std::fmt::Display,
{
    match text.parse::<T>() {
        Ok(n) if n >= T::from(1) => Ok(n),
        Ok(_) => Err("must be at least 1".to_owned()),
        Err(e) => Err(e.to_string()),
    }
}

/// The longest time a flag may give, in seconds (about 31 years): long enough for any setting,
/// short enough that a deadline of now plus it cannot overflow a clock.
pub const MAX_FLAG_SECONDS: f64 = 1e9;

/// A flag's number of seconds as a `Duration`, or `None` where it is negative, not a number,
/// or above [`MAX_FLAG_SECONDS`]. Why: `Duration::from_secs_f64` panics on the first two, and
/// `Instant::now() + d` on a long enough `d`, so a typo in a flag would panic wherever the
/// time is first used (for a worker's drain time, at SIGTERM).
pub fn flag_seconds(seconds: f64) -> Option<std::time::Duration> {
    if (0.0..=MAX_FLAG_SECONDS).contains(&seconds) {
        std::time::Duration::try_from_secs_f64(seconds).ok()
    } else {
        None
    }
}

/// Logs to stderr, filtered by `HUGINN_LOG` (tracing's filter syntax), else `default`.
pub fn init_tracing(default: &str) {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("HUGINN_LOG").unwrap_or_else(|_| default.into()))
        .with_writer(std::io::stderr)
        .init();
}

/// Resolves when the process is asked to stop: SIGTERM (what Kubernetes and Docker send) or
/// Ctrl-C. If a handler cannot be installed, the other still works.
///
/// The handlers are installed when this is called, not when the future is first polled: a
/// service polls it only once it is listening, and a SIGTERM that came in between (a supervisor
/// stopping a process it has just started) would otherwise kill the process with the default
/// action instead of draining it. Call it from inside the runtime.
pub fn shutdown_signal() -> impl std::future::Future<Output = ()> + Send + 'static {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let term = signal(SignalKind::terminate()).ok();
        let interrupt = signal(SignalKind::interrupt()).ok();
        async move {
            let wait = |s: Option<tokio::signal::unix::Signal>| async move {
                match s {
                    Some(mut s) => {
                        s.recv().await;
                    }
                    None => std::future::pending::<()>().await,
                }
            };
            tokio::select! {
                _ = wait(term) => {},
                _ = wait(interrupt) => {},
            }
        }
    }
    #[cfg(not(unix))]
    {
        async {
            if tokio::signal::ctrl_c().await.is_err() {
                std::future::pending::<()>().await
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{MAX_FLAG_SECONDS, at_least_one, error_line, flag_seconds, status_line};

    #[derive(Debug, thiserror::Error)]
    #[error("{message}")]
    struct Link {
        message: &'static str,
        #[source]
        source: Option<Box<Link>>,
    }

    fn chain(messages: &[&'static str]) -> Link {
        let link = messages
            .iter()
            .rev()
            .fold(None, |source, &message| Some(Box::new(Link { message, source })));
        *link.expect("one message at least")
    }

    #[test]
    fn each_cause_is_said_once() {
        let said = |messages: &[&'static str]| error_line(&chain(messages));
        assert_eq!(
            said(&[
                "cannot reach it",
                "transport error",
                "tcp connect error",
                "tcp connect error",
                "refused"
            ]),
            "cannot reach it: transport error: tcp connect error: refused"
        );
        // A message that already ends with its source's words does not say them again.
        assert_eq!(said(&["a.toml: No such file", "No such file"]), "a.toml: No such file");
        // Nor is a cause that merely holds the same words elsewhere dropped.
        assert_eq!(
            said(&["timed out reading", "timed out"]),
            "timed out reading: timed out"
        );
        assert_eq!(said(&["alone"]), "alone");
        // The words must end the line whole: a cause that ends a longer word is its own.
        assert_eq!(said(&["host unreachable", "reachable"]), "host unreachable: reachable");
        assert_eq!(said(&["refused", "refused"]), "refused");
        // Through anyhow, context and all.
        let wrapped = anyhow::Error::new(chain(&["inner", "inner"])).context("outer");
        assert_eq!(error_line(&*wrapped), "outer: inner");
    }

    #[test]
    fn a_status_says_its_cause_else_its_message_and_code() {
        let refused = tonic::Status::not_found("job 9 does not exist");
        assert_eq!(status_line(&refused), "job 9 does not exist (NotFound)");
        // What a channel that failed underneath gives: the cause, not "transport error".
        let failed = tonic::Status::from_error(Box::new(chain(&["transport error", "tcp connect error", "refused"])));
        assert_eq!(status_line(&failed), "transport error: tcp connect error: refused");
    }

    #[test]
    fn a_count_must_be_at_least_one() {
        assert_eq!(at_least_one::<u64>("3"), Ok(3));
        assert_eq!(at_least_one::<usize>("1"), Ok(1));
        assert_eq!(at_least_one::<u32>("0"), Err("must be at least 1".to_owned()));
        assert!(at_least_one::<u64>("-1").is_err() && at_least_one::<u64>("x").is_err());
    }

    #[test]
    fn flag_seconds_takes_what_a_clock_can_add() {
        assert_eq!(flag_seconds(0.0), Some(std::time::Duration::ZERO));
        assert_eq!(flag_seconds(1.5), Some(std::time::Duration::from_millis(1500)));
        assert!(flag_seconds(MAX_FLAG_SECONDS).is_some());
        for bad in [-1.0, -0.0001, f64::NAN, f64::INFINITY, 1e300, MAX_FLAG_SECONDS * 2.0] {
            assert_eq!(flag_seconds(bad), None, "{bad}");
        }
        // The longest is one a deadline can be made of.
        let _ = std::time::Instant::now() + flag_seconds(MAX_FLAG_SECONDS).unwrap();
    }
}
