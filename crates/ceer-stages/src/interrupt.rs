//! Graceful interrupts for long runs: Ctrl-C (SIGINT) or SIGTERM sets a flag that the training
//! loops check after each iteration; the loop then writes its checkpoint and metrics (atomically,
//! as at every save interval) and stops, so nothing trained is lost and `--resume` continues
//! from the iteration reached. A second signal while the first is being handled exits at once.
//! SIGUSR1 requests the same stop (once; it never exits at once): Open MPI's `mpirun` forwards
//! SIGUSR1 to every rank of a data-parallel run, whereas on SIGTERM it kills the ranks one second
//! later (`odls_base_sigkill_timeout`), often before an iteration ends.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

static REQUESTED: AtomicBool = AtomicBool::new(false);
static USR1: OnceLock<Arc<AtomicBool>> = OnceLock::new();

/// Installs the handler (once per process; later calls are no-ops).
pub fn install() {
    // An error means a handler is already installed (tests call `run` more than once).
    let _ = ctrlc::set_handler(|| {
        if REQUESTED.swap(true, Ordering::SeqCst) {
            eprintln!("second interrupt: exiting without a checkpoint");
            std::process::exit(130);
        }
        eprintln!("interrupt: finishing this iteration, then writing the checkpoint");
    });
    USR1.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        // Without the handler SIGUSR1 would end the process at once; a failure leaves that.
        let _ = signal_hook::flag::register(signal_hook::consts::SIGUSR1, flag.clone());
        flag
    });
}

/// Whether an interrupt has been requested.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst) || USR1.get().is_some_and(|f| f.load(Ordering::SeqCst))
}

/// The error a loop returns after checkpointing on an interrupt.
pub fn stopped(what: &str, iteration: usize, checkpoint: &std::path::Path) -> anyhow::Error {
    anyhow::anyhow!(
        "interrupted: {what} stopped at iteration {iteration}; checkpoint {} written, continue with --resume",
        checkpoint.display()
    )
}
