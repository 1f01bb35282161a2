//! The stop signal the service's long-running tasks watch (the listeners, the session reaper,
//! the soak's attackers): a `watch` channel that turns true once.

use tokio::sync::watch;

/// Until `rx` turns true, or its sender is gone.
pub(crate) async fn stopped(mut rx: watch::Receiver<bool>) {
    let _ = rx.wait_for(|s| *s).await;
}
