//! The live runtime's clock: true time as nanoseconds since a start
//! `Instant`, read only at the runtime's edge (the cores get it as an
//! argument). In one process every node shares one start, released once
//! every node is connected, so a live run starts like a lockstep one.

use std::time::Instant;
use teleop_protocol::Time;
use tokio::sync::watch;

/// A start instant that may not be released yet.
#[derive(Debug, Clone)]
pub struct LiveClock {
    start: watch::Receiver<Option<Instant>>,
}

/// Releases a [`LiveClock`].
#[derive(Debug)]
pub struct ClockStarter {
    start: watch::Sender<Option<Instant>>,
}

impl LiveClock {
    /// A clock that started now (a node in its own process).
    pub fn starting_now() -> LiveClock {
        let (_tx, rx) = watch::channel(Some(Instant::now()));
        LiveClock { start: rx }
    }

    /// A clock held until [`ClockStarter::start`].
    pub fn pending() -> (ClockStarter, LiveClock) {
        let (tx, rx) = watch::channel(None);
        (ClockStarter { start: tx }, LiveClock { start: rx })
    }

    /// The start instant, once released and reached.
    pub async fn started(&self) -> Instant {
        let mut rx = self.start.clone();
        loop {
            let released = *rx.borrow_and_update();
            if let Some(start) = released {
                tokio::time::sleep_until(start.into()).await;
                return start;
            }
            if rx.changed().await.is_err() {
                // The starter is gone without starting: start now.
                return Instant::now();
            }
        }
    }

    /// True time since `start`.
    pub fn since(start: Instant) -> Time {
        Time::from_nanos(i64::try_from(start.elapsed().as_nanos()).unwrap_or(i64::MAX))
    }
}

impl ClockStarter {
    /// Releases the clock at this instant and returns it.
    pub fn start(self) -> Instant {
        self.start_at(Instant::now())
    }

    /// Releases the clock with start `at` (which may be in the future: the
    /// nodes then wait for it) and returns it.
    pub fn start_at(self, at: Instant) -> Instant {
        let _ = self.start.send(Some(at));
        at
    }
}

/// The monotonic instant at UNIX wall-clock time `at_unix` (ns since 1970),
/// so that processes given the same wall-clock time start together.
pub fn instant_at_unix(at_unix: Time) -> Instant {
    let now = Instant::now();
    let now_unix = crate::telemetry::unix_time_of(now);
    let ahead = at_unix.saturating_sub(now_unix).as_nanos();
    let offset = std::time::Duration::from_nanos(ahead.unsigned_abs());
    if ahead >= 0 {
        now + offset
    } else {
        now.checked_sub(offset).unwrap_or(now)
    }
}

/// A periodic tick for the live loops, timed by a thread of its own that
/// sleeps with the kernel's high-resolution timers. tokio's timer wheel has
/// millisecond granularity: a 1 ms `interval` fires every 1-2 ms, and on a
/// VM that is slow to wake from idle the control rate fell to about 550 Hz
/// (lockstep runs at 1 kHz). Missed ticks are skipped, not bunched: at most
/// one tick waits when the loop is busy.
#[derive(Debug)]
pub struct Ticker {
    notify: std::sync::Arc<tokio::sync::Notify>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Ticker {
    /// Ticks every `period` from one period after now.
    pub fn new(period: std::time::Duration) -> Ticker {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::Arc;
        let notify = Arc::new(tokio::sync::Notify::new());
        let stop = Arc::new(AtomicBool::new(false));
        let (thread_notify, thread_stop) = (notify.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut next = Instant::now() + period;
            while !thread_stop.load(Ordering::Relaxed) {
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
                thread_notify.notify_one();
                next += period;
                let now = Instant::now();
                if next <= now {
                    next = now + period;
                }
            }
        });
        Ticker { notify, stop }
    }

    /// Waits for the next tick (at once if one came while the loop worked).
    pub async fn tick(&self) {
        self.notify.notified().await;
    }

    /// Waits for the next tick, or for `cancel` to turn true (or its sender
    /// to go, which also ends the run); false once cancelled. Every node's
    /// loop is `while ticker.tick_unless_cancelled(&mut cancel).await { .. }`.
    pub async fn tick_unless_cancelled(&self, cancel: &mut tokio::sync::watch::Receiver<bool>) -> bool {
        tokio::select! {
            _ = self.tick() => {}
            changed = cancel.changed() => {
                if changed.is_err() {
                    return false;
                }
            }
        }
        !*cancel.borrow()
    }
}

impl Drop for Ticker {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}
