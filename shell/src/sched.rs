//! A short scheduler slice for a process whose work is many short, deadline-bound wake-ups.
//!
//! A module's 60 Hz servo tick takes some 30 us of CPU and must run within one servo period
//! of its deadline (333 us of wall time at `--speed 50`). Linux's EEVDF scheduler (6.6 and
//! later) orders runnable tasks by a virtual deadline of `slice` past their eligibility, and
//! a task woken with a shorter slice than the running one may preempt it (6.12 and later):
//! with the default ~3 ms slice a woken module can wait behind a busy neighbour for longer
//! than a tick period. `sched_setattr` with `SCHED_OTHER` and `sched_runtime` asks for a
//! shorter slice (the kernel clamps it to 0.1-100 ms); it needs no privilege, changes no
//! priority or share of the CPU, and older kernels ignore the field.

/// The slice asked for: the kernel's smallest.
pub const SHORT_SLICE_NS: u64 = 100_000;

/// `struct sched_attr` of `sched_setattr(2)` (the version-1 layout, 56 bytes).
#[repr(C)]
#[derive(Default)]
struct SchedAttr {
    size: u32,
    sched_policy: u32,
    sched_flags: u64,
    sched_nice: i32,
    sched_priority: u32,
    sched_runtime: u64,
    sched_deadline: u64,
    sched_period: u64,
    sched_util_min: u32,
    sched_util_max: u32,
}

/// Asks for a [`SHORT_SLICE_NS`] slice for the calling thread, keeping its policy
/// (`SCHED_OTHER`) and nice value.
pub fn request_short_slice() -> std::io::Result<()> {
    let attr = SchedAttr {
        size: std::mem::size_of::<SchedAttr>() as u32,
        sched_policy: libc::SCHED_OTHER as u32,
        sched_nice: current_nice(),
        sched_runtime: SHORT_SLICE_NS,
        ..Default::default()
    };
    // SAFETY: `attr` is a valid, fully initialised sched_attr whose `size` says its layout;
    // pid 0 is the calling thread; the kernel only reads it.
    let r = unsafe { libc::syscall(libc::SYS_sched_setattr, 0, &attr as *const SchedAttr, 0) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The calling thread's nice value (so asking for a slice does not reset it).
fn current_nice() -> i32 {
    // SAFETY: getpriority has no memory arguments; -1 is a valid nice value, so errno tells.
    unsafe {
        *libc::__errno_location() = 0;
        libc::getpriority(libc::PRIO_PROCESS, 0)
    }
}

/// The calling thread's slice as the kernel keeps it (`sched_getattr`), for the test.
pub fn current_slice_ns() -> std::io::Result<u64> {
    let mut attr = SchedAttr::default();
    // SAFETY: the kernel writes at most `size` bytes into `attr`, which is that large.
    let r = unsafe {
        libc::syscall(
            libc::SYS_sched_getattr,
            0,
            &mut attr as *mut SchedAttr,
            std::mem::size_of::<SchedAttr>() as u32,
            0,
        )
    };
    if r == 0 {
        Ok(attr.sched_runtime)
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_that_asks_for_a_short_slice_gets_it_and_keeps_its_nice_value() {
        // In a thread of its own, so the test harness's threads keep theirs.
        std::thread::spawn(|| {
            let nice = current_nice();
            request_short_slice().expect("sched_setattr");
            let slice = current_slice_ns().expect("sched_getattr");
            // Kernels before EEVDF's custom slices (6.12) keep no slice: they report 0.
            assert!(
                slice == SHORT_SLICE_NS || slice == 0,
                "the kernel keeps a slice of {slice} ns"
            );
            assert_eq!(current_nice(), nice);
        })
        .join()
        .unwrap();
    }
}
