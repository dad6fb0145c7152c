//! How the process's allocator treats the memory mining frees.

/// Has glibc's allocator keep up to 128 MiB of freed memory for reuse rather than hand it back
/// to the kernel, and serve blocks up to 32 MiB from its heaps rather than from fresh mappings.
/// Call it once, early in a binary that mines and after its logging is set up: where the
/// allocator does not take the settings it says so at debug level, and mining still works,
/// its pyramids' pages going back to the kernel and faulting in again. Why: every view SIFT describes builds and
/// frees an image pyramid of tens of MiB (in OpenCV, outside Rust's allocator), and glibc's
/// defaults trim the top of a heap once 2× its adaptive mapping threshold lies free there, so
/// each pyramid's pages were returned and faulted back in zeroed for the next view. On a 7-s
/// street (`huginn mine`, the defaults, 2 cores; the same pairs) minor page faults fell from
/// 1.8–2.3 million to 0.22 million and system time from 6.3–8.3 s to 1.9–2.2 s, about 4% of
/// the CPU time; wall times (62–77 s before, 63–71 s after) were within the noise of a shared
/// machine. Peak RSS rose 2%; what a heap keeps free is capped, so it should not grow with
/// the video. Returns whether the allocator took both settings; elsewhere than glibc it does
/// nothing and returns false.
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const MAPPED_FROM_MIB: libc::c_int = 32; // glibc's largest on 64-bit
        const TRIMMED_FROM_MIB: libc::c_int = 128;
        // SAFETY: mallopt only sets the allocator's parameters; glibc takes its own lock.
        let mapped = unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, MAPPED_FROM_MIB << 20) };
        // SAFETY: as above.
        let trimmed = unsafe { libc::mallopt(libc::M_TRIM_THRESHOLD, TRIMMED_FROM_MIB << 20) };
        let taken = mapped == 1 && trimmed == 1;
        if !taken {
            tracing::debug!(mapped, trimmed, "glibc did not take keep_freed_memory's settings");
        }
        taken
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        tracing::debug!("keep_freed_memory: not glibc, the allocator's settings are left as they are");
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_both_settings() {
        assert!(super::keep_freed_memory());
    }
}
