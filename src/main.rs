//! `duethoi`: the command line of the engine (`src/cli/`); the work itself lives in the library so
//! that it can be tested there.

mod cli;

fn main() -> std::process::ExitCode {
    keep_freed_memory();
    cli::main()
}

/// glibc's malloc gives each block over 128 KiB its own fresh mapping and returns it to the
/// kernel on free, so every op's output tensor (a denoising step makes dozens of them, up to a
/// few MB) starts with page faults and the kernel zeroing pages. Raising the mmap and trim
/// thresholds keeps freed blocks in the heap for the next op. Measured with the README command:
/// 0.56–0.57 s against 0.58–0.62 s (docs/benchmarks.md). Hosts embedding the library choose
/// their own allocator.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; it is called before any other thread
    // starts.
    unsafe {
        // Above the largest tensor the shipped models allocate (MiniLM's 47 MB word embeddings).
        if libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20) == 0 {
            // Older limits: at most 32 MiB on 64-bit.
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        }
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}
