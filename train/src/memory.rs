//! Keeping freed memory in the process for the next step's buffers.
//!
//! Why: glibc serves every block above its mmap threshold (at most 32 MiB) with a fresh `mmap`
//! and returns it on free, so each training step faults its large activations and gradients in
//! again, and the kernel zeroes every page (`post_alloc_hook` was 15 % of a 640 px epoch's
//! samples, 1.7-2.0 million page faults over 20 batches). With `mmap` off for the heap and the
//! trim threshold raised, a freed block is reused by the next one of its size: 0.37-0.48× the
//! page faults, for more peak memory (both in docs/training.md). A block above 64 MiB asked for
//! on a worker thread is still mapped: glibc's thread arenas grow in heaps of that size.

use std::sync::Once;

/// Tells glibc's allocator to serve large blocks from its heaps and to keep freed memory
/// (`M_MMAP_MAX = 0`, `M_TRIM_THRESHOLD` = 2 GiB), once per process. A no-op on other C
/// libraries, and when `GLIBC_TUNABLES` already sets either (the user's choice stands).
pub fn retain_freed_memory() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let tuned = std::env::var("GLIBC_TUNABLES")
            .is_ok_and(|t| t.contains("mmap_max") || t.contains("trim_threshold"));
        if !tuned {
            set_glibc_options();
        }
    });
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn set_glibc_options() {
    // SAFETY: `mallopt` only changes allocator parameters; it is thread-safe in glibc.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn set_glibc_options() {}

#[cfg(all(test, target_os = "linux", target_env = "gnu"))]
mod tests {
    use super::*;

    #[test]
    fn large_blocks_come_from_the_heap_after_the_call() {
        retain_freed_memory();
        if std::env::var("GLIBC_TUNABLES").is_ok() {
            return; // the user's tunables stand, and may differ
        }
        // SAFETY: `mallinfo2` only reads the allocator's counters.
        let mapped = || unsafe { libc::mallinfo2() }.hblks;
        let before = mapped();
        // Above glibc's default threshold (128 KiB, raised at most to 32 MiB), below the 64 MiB
        // of a thread arena's heap, beyond which glibc maps a block whatever the options say.
        let block = vec![1u8; 40 << 20];
        assert_eq!(mapped(), before, "a 40 MiB block was mmapped");
        assert_eq!(block[block.len() - 1], 1);
    }
}
