//! The shutdown signal is armed when it is created, not when it is first awaited: a SIGTERM
//! that arrives while the service is still starting must start a drain, not kill the process.
//! (A test of its own binary, because it sends SIGTERM to the whole test process.)

#![cfg(unix)]

use std::time::Duration;

#[tokio::test]
async fn a_sigterm_before_the_first_poll_is_not_lost() {
    let stop = huginn_service::shutdown_signal();
    let sent = std::process::Command::new("kill")
        .args(["-TERM", &std::process::id().to_string()])
        .status()
        .expect("run kill");
    assert!(sent.success());
    // Had the handler been installed lazily, the default action would have ended the process
    // before this line; armed, the future resolves on the pending signal.
    tokio::time::timeout(Duration::from_secs(10), stop)
        .await
        .expect("the pending SIGTERM resolves the shutdown signal");
}
