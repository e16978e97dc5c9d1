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

/// A periodic tick for the live loops, timed by a thread that sleeps with
/// the kernel's high-resolution timers. tokio's timer wheel has
/// millisecond granularity: a 1 ms `interval` fires every 1-2 ms, and on a
/// VM that is slow to wake from idle the control rate fell to about 550 Hz
/// (lockstep runs at 1 kHz). Missed ticks are skipped, not bunched: at most
/// one tick waits when the loop is busy.
///
/// [`Ticker::shared`] tickers of one period and one scheduling (the
/// creating thread's: the timing thread inherits it, so a real-time loop's
/// ticks are timed at its priority) share one timing thread: a fleet
/// simulator's 128 vehicle nodes with a thread each took 128,000 thread
/// wake-ups a second before any of them did work (issue 15). A
/// [`Ticker::new`] has a thread of its own, so its phase is its own: the
/// ground's loop woken on the same instant as every vehicle of an
/// in-process fleet lost ticks (444 Hz of 500 with 8 vehicles).
#[derive(Debug)]
pub struct Ticker {
    /// Held so the source lives while a ticker does.
    _source: std::sync::Arc<TickSource>,
    ticks: tokio::sync::watch::Receiver<u64>,
}

/// One period's timing thread and the tick count it publishes; the thread
/// ends once the last [`Ticker`] of its period is gone.
#[derive(Debug)]
struct TickSource {
    ticks: tokio::sync::watch::Sender<u64>,
}

/// The live tick sources, by period and scheduling level (0: normal).
static TICK_SOURCES: std::sync::Mutex<
    std::collections::BTreeMap<(std::time::Duration, u8), std::sync::Weak<TickSource>>,
> = std::sync::Mutex::new(std::collections::BTreeMap::new());

impl TickSource {
    /// The running shared source of `period` at the calling thread's
    /// scheduling, or a new one.
    fn shared(period: std::time::Duration) -> std::sync::Arc<TickSource> {
        let key = (period, crate::sched::this_threads_priority().level());
        let mut sources = TICK_SOURCES.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some(source) = sources.get(&key).and_then(std::sync::Weak::upgrade) {
            return source;
        }
        let source = TickSource::start(period);
        sources.insert(key, std::sync::Arc::downgrade(&source));
        source
    }

    /// A new source of `period` with its timing thread (which inherits the
    /// calling thread's scheduling).
    fn start(period: std::time::Duration) -> std::sync::Arc<TickSource> {
        let (ticks, _) = tokio::sync::watch::channel(0u64);
        let source = std::sync::Arc::new(TickSource { ticks });
        let weak = std::sync::Arc::downgrade(&source);
        std::thread::spawn(move || {
            let mut next = Instant::now() + period;
            loop {
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
                // Gone once every ticker of this period has dropped.
                let Some(source) = weak.upgrade() else { break };
                source.ticks.send_modify(|n| *n = n.wrapping_add(1));
                drop(source);
                next += period;
                let now = Instant::now();
                if next <= now {
                    next = now + period;
                }
            }
        });
        source
    }
}

impl Ticker {
    /// Ticks every `period` from one period after now, timed by a thread
    /// of its own.
    pub fn new(period: std::time::Duration) -> Ticker {
        Ticker::from_source(TickSource::start(period))
    }

    /// Ticks every `period`, the first within one period from now, timed
    /// by the thread every shared ticker of this period and scheduling in
    /// the process uses (the vehicle nodes': a fleet simulator runs
    /// hundreds).
    pub fn shared(period: std::time::Duration) -> Ticker {
        Ticker::from_source(TickSource::shared(period))
    }

    fn from_source(source: std::sync::Arc<TickSource>) -> Ticker {
        let mut ticks = source.ticks.subscribe();
        // Only ticks from now on count.
        ticks.mark_unchanged();
        Ticker { _source: source, ticks }
    }

    /// Waits for the next tick (at once if one came while the loop worked).
    pub async fn tick(&mut self) {
        // The sender lives as long as `_source`: an error cannot happen
        // while this ticker exists; if it did, waiting would never end.
        if self.ticks.changed().await.is_err() {
            std::future::pending::<()>().await;
        }
    }

    /// Waits for the next tick, or for `cancel` to turn true (or its sender
    /// to go, which also ends the run); false once cancelled. Every node's
    /// loop is `while ticker.tick_unless_cancelled(&mut cancel).await { .. }`.
    pub async fn tick_unless_cancelled(&mut self, cancel: &mut tokio::sync::watch::Receiver<bool>) -> bool {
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn shared_tickers_of_one_period_share_one_thread_each_see_every_tick_and_keep_at_most_one_waiting() {
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        runtime.block_on(async {
            // A period no other test uses, so the source is this test's.
            let period = Duration::from_micros(1_700);
            let (mut a, mut b) = (Ticker::shared(period), Ticker::shared(period));
            assert!(std::sync::Arc::ptr_eq(&a._source, &b._source), "one timing thread per period");
            let own = Ticker::new(period);
            assert!(
                !std::sync::Arc::ptr_eq(&a._source, &own._source),
                "a private ticker's thread is its own"
            );
            drop(own);
            // Both see the ticks (a notify that woke one waiter would hang
            // the other here).
            for _ in 0..5 {
                a.tick().await;
                b.tick().await;
            }
            // Busy for ten periods: one tick waits, not ten.
            std::thread::sleep(period * 10);
            let ready = |t: &mut Ticker| {
                use std::future::Future;
                let mut tick = Box::pin(t.tick());
                let waker = std::task::Waker::noop();
                tick.as_mut().poll(&mut std::task::Context::from_waker(waker)).is_ready()
            };
            assert!(ready(&mut a), "the tick that came while busy");
            assert!(!ready(&mut a), "only one tick waited");
            let source = std::sync::Arc::downgrade(&a._source);
            drop((a, b));
            assert!(source.upgrade().is_none(), "the source ends with its last ticker");
        });
    }
}
