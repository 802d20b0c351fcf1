//! `duethoi`: the command line of the engine (`src/cli/`); the work itself lives in the library so
//! that it can be tested there.

mod cli;

fn main() -> std::process::ExitCode {
    keep_freed_memory();
    cli::main()
}

/// glibc's malloc gives each block over its mmap threshold a fresh mapping and returns it to the
/// kernel on free, so op output tensors (a denoising step makes dozens, up to a few MB) start
/// with page faults and the kernel zeroing pages. Raising the mmap threshold to glibc's maximum
/// (32 MiB on 64-bit) and the trim threshold keeps freed blocks in the heap for the next op.
/// Measured with the README command: 0.516–0.534 s against 0.563–0.577 s, byte-identical
/// (docs/benchmarks.md). Hosts embedding the library choose their own allocator.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; it runs before any other thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}
