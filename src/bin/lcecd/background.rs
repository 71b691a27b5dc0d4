//! The pool calibrations run on: one thread a core, each a few steps nicer
//! (lower in the scheduler's priority) than the rest of the daemon.
//!
//! The core thread must take every pair the sensors deliver: the odometry
//! follows the rig pair by pair, and a pair it misses is a gap the next
//! registration has to bridge by prediction. A calibration, on the other hand,
//! has seconds. On a two-core computer a calibration at the same priority took
//! both cores, and the core thread, sharing them, fell behind the 10 Hz pairs
//! and dropped some — which the follower bridges by prediction (sweeping the
//! turn, `lcec::follow`), but a gap is a guess where a pair is a measurement.
//! Nicer, the calibration has what the core thread leaves, which is most of
//! the CPU, unless other processes keep the cores busy too
//! (`recalibration.nicer_by`).

use std::io;

use tracing::warn;

/// The nicest a thread can be (Linux, POSIX).
const NICEST: i32 = 19;

/// A pool for calibrations, its threads `nicer_by` steps nicer than the
/// thread that builds it (`recalibration.nicer_by`; at the default 10 the
/// scheduler weighs the core thread about nine times as heavily as one
/// calibration thread when both want a core). A thread that cannot be made
/// nicer (an OS that refuses) still runs, with a warning.
pub fn calibration_pool(nicer_by: i32) -> io::Result<rayon::ThreadPool> {
    let niceness = rustix::process::getpriority_process(None)?;
    rayon::ThreadPoolBuilder::new()
        .thread_name(|k| format!("lcecd calibration {k}"))
        .start_handler(move |_| {
            if let Err(err) = set_thread_niceness((niceness + nicer_by).min(NICEST)) {
                warn!("a calibration thread runs at the daemon's priority: {err}");
            }
        })
        .build()
        .map_err(io::Error::other)
}

/// Sets the calling thread's niceness. On Linux `setpriority(PRIO_PROCESS, tid)`
/// sets one thread's, each thread being a task of its own.
fn set_thread_niceness(niceness: i32) -> io::Result<()> {
    rustix::process::setpriority_process(Some(rustix::thread::gettid()), niceness)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's niceness as the kernel reports it
    /// (`/proc/thread-self/stat`, field 19), not as the code set it.
    fn thread_niceness() -> i32 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
        // The command name (field 2) is in parentheses and may hold spaces.
        let after_name = &stat[stat.rfind(')').unwrap() + 2..];
        after_name.split(' ').nth(16).unwrap().parse().unwrap()
    }

    #[test]
    fn a_calibration_runs_nicer_than_the_thread_that_built_its_pool() {
        let builder = thread_niceness();
        let pool = calibration_pool(10).unwrap();
        let expected = (builder + 10).min(NICEST);
        assert_eq!(pool.install(thread_niceness), expected);
        // Every thread of the pool, not only the first.
        let all: Vec<i32> = pool.broadcast(|_| thread_niceness());
        assert_eq!(all, vec![expected; pool.current_num_threads()]);
        // The builder itself is left as it was; a pool 0 steps nicer runs at its priority.
        assert_eq!(thread_niceness(), builder);
        assert_eq!(calibration_pool(0).unwrap().install(thread_niceness), builder);
    }
}
