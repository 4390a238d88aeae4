//! SIGINT and SIGTERM. For the commands with long loops (`cu detect`, `cu synth`, and the
//! detection that `cu eval`, `cu explain` and `cu calibrate` run first; `main` decides which
//! install the handlers), the first signal only sets a stop flag:
//! the loops start no new frame, the frames under way are written whole (every file is
//! written atomically), no temporary file is left, and `cu` exits with [`EXIT`]. A second
//! signal exits at once, with the same code.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, LazyLock};

/// Exit code of an interrupted run: 128 + SIGINT, as shells report it.
pub const EXIT: u8 = 130;

static STOP: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));

/// Installs the handlers of SIGINT and SIGTERM (see the module doc).
///
/// # Errors
/// If the operating system refuses a handler.
pub fn install() -> std::io::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    for sig in [SIGINT, SIGTERM] {
        // Registered first, so that it sees the flag before this signal sets it: it ends the
        // process only on a second signal.
        signal_hook::flag::register_conditional_shutdown(sig, i32::from(EXIT), Arc::clone(&STOP))?;
        signal_hook::flag::register(sig, Arc::clone(&STOP))?;
    }
    Ok(())
}

/// The stop flag the long loops check.
pub fn flag() -> &'static AtomicBool {
    &STOP
}

/// Whether a signal asked to stop.
pub fn requested() -> bool {
    STOP.load(Ordering::SeqCst)
}
