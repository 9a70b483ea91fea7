//! The process's allocator settings: freed memory is kept for the next image, not handed back.
//!
//! Every image a stage reads is a few large buffers (the decoded grey levels, 1.8 MB for a
//! 768 × 576 session; a detector's float copy and integral image, 3.5 MB each), allocated and
//! freed once per image. glibc's malloc serves blocks above its mmap threshold (128 KiB, rising
//! to the largest block freed so far) by `mmap` and returns them with `munmap`, and gives the
//! heap's free top back to the kernel above its trim threshold. Either way the next image's
//! buffers come back as fresh pages: a page fault and a zeroed 4 KiB page each, about 0.1 s of
//! kernel time per `paper` session on one core and more with two workers, whose faults contend
//! for the process's memory map (docs/performance.md, "The allocator").
//!
//! [`keep_freed_memory`] fixes both thresholds above anything a session allocates, so freed
//! buffers stay in malloc's free lists and are reused. The cost is that the process keeps its
//! largest working set until it exits (about 7 MB more per worker); nothing accumulates per
//! session. On other C libraries it does nothing.

/// Blocks up to this size come from malloc's heap, not from `mmap` (glibc's ceiling for the
/// setting on 64-bit targets: 32 MiB).
pub const MMAP_THRESHOLD_BYTES: i32 = 32 << 20;

/// The heap's free top is handed back to the kernel only above this.
pub const TRIM_THRESHOLD_BYTES: i32 = 256 << 20;

/// Applies the settings above; returns whether the C library took them. Call it once, first
/// thing in `main` (and in benchmarks that should measure what the binary does).
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes two of malloc's tunables, under malloc's own lock; it
        // reads and writes no memory of ours. Values out of range are refused (returns 0).
        let mmap = unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) };
        // SAFETY: as above.
        let trim = unsafe { libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) };
        mmap == 1 && trim == 1
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_both_settings() {
        // mallopt refuses values out of its range (an mmap threshold above 32 MiB, say): the
        // settings must stay within what glibc accepts, or the binary silently runs without.
        assert!(super::keep_freed_memory());
    }
}
