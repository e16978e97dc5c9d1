//! Where a node's control loop runs: a thread of its own, scheduled ahead
//! of the process's network work when the system allows it.
//!
//! The loop is the one part of a node that must keep time; zenoh's threads
//! (decoding, routing, a peer's declarations) can wait a few milliseconds
//! without harm. On a loaded machine they did not: while a stranger
//! declared 20,000 liveliness tokens, the ground's and the relay's zenoh
//! each took about a third of a core, and at normal priority the ground's
//! loop woke more than a control period late over 200 times in 5 s (it
//! skipped 5 to 10 % of its 500 Hz ticks). Linux's real-time FIFO class
//! runs the loop as soon as its tick is due, whatever else is runnable.

use crate::{Context, Result};
use std::future::Future;

/// How a control loop's thread is scheduled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopPriority {
    /// The operating system's default (time-sharing) scheduling.
    Normal,
    /// Real-time first-in-first-out scheduling at this priority (1 to 99).
    /// Needs `CAP_SYS_NICE` (root has it) or an `rtprio` limit; refused,
    /// the loop runs at normal priority and says so once.
    RealTime(u8),
}

impl LoopPriority {
    /// The real-time priority a node's loop asks for by default: above
    /// every thread at normal priority, below the kernel's own (50) and
    /// any audio or device thread a system may run at higher priorities.
    pub const DEFAULT_LEVEL: u8 = 10;

    /// `0` is normal scheduling; `1` to `99` a real-time priority.
    pub fn from_level(level: u8) -> LoopPriority {
        match level {
            0 => LoopPriority::Normal,
            n => LoopPriority::RealTime(n.min(99)),
        }
    }

    /// The level [`LoopPriority::from_level`] reads: 0 for normal.
    pub fn level(self) -> u8 {
        match self {
            LoopPriority::Normal => 0,
            LoopPriority::RealTime(level) => level,
        }
    }
}

/// Runs `future` to completion on a thread of its own (with a tokio
/// runtime of its own, one worker, timers on) at `priority`, and hands back its result as
/// a task of the calling runtime would. Threads the loop starts (its
/// ticker's) inherit the priority; zenoh's threads, started with the
/// session before, keep theirs. Must be called inside a tokio runtime.
pub fn spawn_control_loop<F>(
    name: &'static str,
    priority: LoopPriority,
    future: F,
) -> Result<tokio::task::JoinHandle<F::Output>>
where
    F: Future + Send + 'static,
    F::Output: Send + 'static,
{
    // Multi-threaded with one worker: zenoh refuses the current-thread
    // scheduler. The loop itself runs on the thread that blocks on it.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name(format!("{name}-loop"))
        .on_thread_start(move || {
            let _ = set_this_threads_priority(priority);
        })
        .enable_all()
        .build()
        .with_context(|| format!("starting the {name} loop's runtime"))?;
    Ok(tokio::task::spawn_blocking(move || {
        match set_this_threads_priority(priority) {
            Ok(()) => tracing::info!(node = name, ?priority, "control loop scheduled"),
            Err(error) => tracing::warn!(
                node = name,
                ?priority,
                %error,
                "control loop left at normal priority (real-time scheduling needs CAP_SYS_NICE \
                 or an rtprio limit; --loop-priority 0 asks for none)"
            ),
        }
        let output = runtime.block_on(future);
        drop(runtime);
        // The blocking pool may reuse this thread for other work.
        let _ = set_this_threads_priority(LoopPriority::Normal);
        output
    }))
}

/// Sets the calling thread's scheduling class and priority.
#[cfg(unix)]
pub fn set_this_threads_priority(priority: LoopPriority) -> std::io::Result<()> {
    let (policy, level) = match priority {
        LoopPriority::Normal => (libc::SCHED_OTHER, 0),
        LoopPriority::RealTime(level) => (libc::SCHED_FIFO, i32::from(level.clamp(1, 99))),
    };
    let param = libc::sched_param { sched_priority: level };
    // SAFETY: `pthread_self` is always the calling thread's valid handle;
    // `pthread_setschedparam` only reads `param`, which outlives the call.
    let code = unsafe { libc::pthread_setschedparam(libc::pthread_self(), policy, &param) };
    match code {
        0 => Ok(()),
        errno => Err(std::io::Error::from_raw_os_error(errno)),
    }
}

/// Sets the calling thread's scheduling class and priority.
/// The calling thread's scheduling, as a [`LoopPriority`] (real-time
/// FIFO at its level, or normal).
#[cfg(unix)]
pub fn this_threads_priority() -> LoopPriority {
    let mut policy = 0;
    let mut param = libc::sched_param { sched_priority: 0 };
    let code = unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    match (code, policy) {
        (0, libc::SCHED_FIFO) => LoopPriority::from_level(param.sched_priority.clamp(1, 99) as u8),
        _ => LoopPriority::Normal,
    }
}

#[cfg(not(unix))]
pub fn this_threads_priority() -> LoopPriority {
    LoopPriority::Normal
}

#[cfg(not(unix))]
pub fn set_this_threads_priority(priority: LoopPriority) -> std::io::Result<()> {
    match priority {
        LoopPriority::Normal => Ok(()),
        LoopPriority::RealTime(_) => Err(std::io::Error::new(
            std::io::ErrorKind::Unsupported,
            "real-time scheduling is implemented for Unix only",
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_zero_is_normal_and_levels_above_99_are_capped() {
        assert_eq!(LoopPriority::from_level(0), LoopPriority::Normal);
        assert_eq!(LoopPriority::from_level(10), LoopPriority::RealTime(10));
        assert_eq!(LoopPriority::from_level(250), LoopPriority::RealTime(99));
        for level in [0, 1, 10, 99] {
            assert_eq!(LoopPriority::from_level(level).level(), level);
        }
    }

    #[test]
    fn the_loop_runs_on_its_own_thread_and_returns_its_output() {
        let runtime = crate::runtime().unwrap();
        let caller = std::thread::current().id();
        let loop_thread = runtime.block_on(async {
            let handle = spawn_control_loop("test", LoopPriority::Normal, async move {
                tokio::time::sleep(std::time::Duration::from_millis(5)).await;
                std::thread::current().id()
            })
            .unwrap();
            handle.await.unwrap()
        });
        assert_ne!(loop_thread, caller);
    }
}
