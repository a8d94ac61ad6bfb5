//! Real-time helpers of the control thread: the monotonic clock, absolute-deadline sleep
//! (`clock_nanosleep` with `TIMER_ABSTIME`), SCHED_FIFO and `mlockall`, each reporting
//! clearly when the system does not permit it.

pub use crate::error::RtError;

/// Nanoseconds of `CLOCK_MONOTONIC`.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, exclusively borrowed timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` (absolute, so lateness does not
/// accumulate); returns at once if it already passed.
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with
        // TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

/// Puts the calling thread under SCHED_FIFO at `priority`. The error says why not.
pub fn set_fifo(priority: i32) -> Result<(), RtError> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: plain syscall on the calling thread with a valid parameter struct.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        Ok(())
    } else {
        Err(RtError::Fifo {
            priority,
            cause: std::io::Error::last_os_error(),
        })
    }
}

/// Locks current and future memory (`mlockall`). The error says why not.
pub fn lock_memory() -> Result<(), RtError> {
    // SAFETY: plain syscall with valid flags.
    let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if r == 0 {
        Ok(())
    } else {
        Err(RtError::Mlock(std::io::Error::last_os_error()))
    }
}

/// Wall-clock nanoseconds since the Unix epoch.
pub fn realtime_ns() -> u64 {
    crate::bus::hub::now_ns()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absolute_sleep_reaches_the_deadline() {
        let start = monotonic_ns();
        let deadline = start + 3_000_000;
        sleep_until(deadline);
        assert!(monotonic_ns() >= deadline);
        // A past deadline returns at once.
        let t = monotonic_ns();
        sleep_until(t - 1_000_000);
        assert!(monotonic_ns() - t < 1_000_000_000);
    }
}
