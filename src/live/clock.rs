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

    /// The start instant, once released.
    pub async fn started(&self) -> Instant {
        let mut rx = self.start.clone();
        loop {
            if let Some(start) = *rx.borrow_and_update() {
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
        let now = Instant::now();
        let _ = self.start.send(Some(now));
        now
    }
}
