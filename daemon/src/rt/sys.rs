//! The few system calls of the real-time loop that `std` does not offer: the monotonic clock with
//! absolute sleeps, SCHED_FIFO, CPU affinity and mlockall.
//!
//! The workspace denies `unsafe_code`; this module (and only this one) allows it, because these
//! calls exist only in `libc`. Each unsafe block is one FFI call on plain values or on a local
//! struct, with its SAFETY note.
#![allow(unsafe_code)]

use std::io;

const NS_PER_S: u64 = 1_000_000_000;

/// CLOCK_MONOTONIC now, in ns (the clock `Instant` uses on Linux).
pub(crate) fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec on our stack; CLOCK_MONOTONIC always exists on
    // Linux, so the call cannot fail (and on failure `ts` stays zero, which is harmless).
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    // tv_sec and tv_nsec are non-negative for CLOCK_MONOTONIC.
    (ts.tv_sec as u64) * NS_PER_S + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `t_ns` (absolute), resuming after signals.
pub(crate) fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / NS_PER_S) as libc::time_t,
        tv_nsec: (t_ns % NS_PER_S) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; with TIMER_ABSTIME the remainder pointer is unused and
        // may be null.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number directly; EINTR means a signal interrupted the
        // sleep: sleep again towards the same absolute time.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Sets the calling thread to SCHED_FIFO with `priority`.
pub(crate) fn set_fifo(priority: i32) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self() is always a valid handle for the calling thread; `param` is a valid
    // sched_param on our stack, only read by the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::from_raw_os_error(rc))
    }
}

/// Sets the calling thread to SCHED_OTHER (nice 0 static priority), e.g. when systemd started the
/// process under SCHED_FIFO: threads created afterwards inherit it.
pub(crate) fn set_normal() -> io::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: as in `set_fifo`; SCHED_OTHER requires priority 0.
    let rc =
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::from_raw_os_error(rc))
    }
}

/// Pins the calling thread to one CPU.
pub(crate) fn pin_to_cpu(cpu: usize) -> io::Result<()> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(io::Error::from_raw_os_error(libc::EINVAL));
    }
    // SAFETY: cpu_set_t is a plain bit array for which all-zero is the valid empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `cpu` < CPU_SETSIZE (checked above), so CPU_SET writes inside `set`.
    unsafe { libc::CPU_SET(cpu, &mut set) };
    // SAFETY: pid 0 is the calling thread; `set` is a valid cpu_set_t of the size passed.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Locks all current and future memory of the process (no page faults in the loop).
pub(crate) fn lock_memory() -> io::Result<()> {
    // SAFETY: mlockall takes only flags; it has no memory-safety preconditions.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Touches `bytes` of stack so the pages exist before the loop starts (with mlockall they stay).
pub(crate) fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    fn touch(remaining: usize) {
        let mut buf = [0u8; CHUNK];
        // black_box keeps the writes and the recursion from being optimised away.
        std::hint::black_box(&mut buf);
        if remaining > CHUNK {
            touch(remaining - CHUNK);
        }
        std::hint::black_box(&buf);
    }
    touch(bytes);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_advances_and_absolute_sleep_waits_until_the_target() {
        let a = monotonic_ns();
        let target = a + 2_000_000;
        sleep_until_ns(target);
        let b = monotonic_ns();
        assert!(b >= target, "woke {} ns before the target", target - b);
    }

    #[test]
    fn a_thread_can_always_return_to_normal_scheduling() {
        std::thread::spawn(|| set_normal().expect("SCHED_OTHER needs no privilege"))
            .join()
            .expect("thread");
    }

    #[test]
    fn pinning_to_an_impossible_cpu_is_an_error() {
        assert!(pin_to_cpu(libc::CPU_SETSIZE as usize).is_err());
    }
}
