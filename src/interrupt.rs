//! Stopping a long run cleanly on SIGINT (Ctrl-C) or SIGTERM. The command line installs the
//! handler ([`install_handler`]); long loops in the library (`synth`'s sequences, a batch of
//! generation requests) call [`check`] between units of work, and the caller's error path removes
//! what was half-written. A second signal ends the process at once (exit 130); what it leaves
//! behind is a hidden `.NAME.partial-PID` output that the next run in the same folder removes
//! ([`crate::files::remove_stale_partials`]). A library host that installs no handler keeps its
//! own signal handling, and [`check`] never fails there.

use std::sync::atomic::{AtomicBool, Ordering};

use crate::error::{Error, Result};

/// Set by the first SIGINT or SIGTERM once [`install_handler`] ran.
static REQUESTED: AtomicBool = AtomicBool::new(false);

/// The exit status of a process stopped by a signal (128 + SIGINT), as shells report it.
pub const EXIT_INTERRUPTED: u8 = 130;

/// Installs the SIGINT/SIGTERM handler for this process (once; later calls do nothing). The first
/// signal makes [`check`] fail; the second exits with [`EXIT_INTERRUPTED`] at once. In the
/// browser (wasm32) a page has no signals: nothing is installed and [`check`] never fails.
#[cfg(not(target_arch = "wasm32"))]
pub fn install_handler() -> Result<()> {
    static INSTALL: std::sync::Once = std::sync::Once::new();
    let mut result = Ok(());
    INSTALL.call_once(|| {
        result = ctrlc::set_handler(|| {
            if REQUESTED.swap(true, Ordering::SeqCst) {
                eprintln!("\nduethoi: second interrupt, stopping now");
                std::process::exit(i32::from(EXIT_INTERRUPTED));
            }
            eprintln!("\nduethoi: interrupted; finishing the current step and removing partial output");
        })
        .map_err(|e| Error::invalid("signal handler", e.to_string()));
    });
    result
}

/// See the other [`install_handler`]: a page has no signals to handle.
#[cfg(target_arch = "wasm32")]
pub fn install_handler() -> Result<()> {
    Ok(())
}

/// Whether a SIGINT or SIGTERM has arrived since the handler was installed.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

/// [`Error::Interrupted`] naming `what` was stopped, once a signal has arrived; `Ok` otherwise.
pub fn check(what: &str) -> Result<()> {
    if requested() {
        return Err(Error::Interrupted(format!("{what} stopped by a signal before it finished")));
    }
    Ok(())
}
