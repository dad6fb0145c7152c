//! Plumbing shared by the coordinator and the worker, so both start and stop the same way.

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
