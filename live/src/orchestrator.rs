//! How a child of `teleop run --spawn` hears from its orchestrator: over
//! its stdin, which stays open while the orchestrator lives. The kernel
//! closes it when the orchestrator dies, however it dies (even SIGKILL), so
//! no child outlives the run.

use tokio::sync::watch;

/// Watches stdin on a thread of its own: the first line goes to
/// `first_line` (which says whether it was acceptable), and the returned
/// receiver turns true once stdin closes (or that line was refused or
/// missing: the child cannot run without it).
pub fn watch_stdin(first_line: impl FnOnce(&str) -> bool + Send + 'static) -> watch::Receiver<bool> {
    let (gone_tx, gone) = watch::channel(false);
    std::thread::spawn(move || {
        use std::io::BufRead;
        let mut lines = std::io::stdin().lock().lines();
        match lines.next() {
            Some(Ok(line)) => {
                if first_line(&line) {
                    for _ in lines.by_ref() {}
                }
            }
            Some(Err(error)) => tracing::error!(%error, "reading stdin"),
            None => tracing::error!("stdin closed before its first line"),
        }
        let _ = gone_tx.send(true);
    });
    gone
}

/// Watches stdin only for its end (whatever is written is ignored).
pub fn watch_stdin_close() -> watch::Receiver<bool> {
    let (gone_tx, gone) = watch::channel(false);
    std::thread::spawn(move || {
        // read_to_end returns at EOF (or on a read error: treated the same).
        let mut sink = Vec::new();
        let _ = std::io::Read::read_to_end(&mut std::io::stdin().lock(), &mut sink);
        let _ = gone_tx.send(true);
    });
    gone
}

/// A receiver that never turns true (no orchestrator to watch).
pub fn never_gone() -> watch::Receiver<bool> {
    // With the sender dropped, the value stays false for good.
    watch::channel(false).1
}

/// Waits until `gone` turns true (forever if its sender is dropped first).
pub async fn orchestrator_gone(mut gone: watch::Receiver<bool>) {
    while !*gone.borrow_and_update() {
        if gone.changed().await.is_err() {
            std::future::pending::<()>().await;
        }
    }
}
