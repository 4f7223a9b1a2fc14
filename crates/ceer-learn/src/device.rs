//! Run-time choice of the burn backend from a string.

use burn::tensor::Device;

use crate::error::{LearnError, Result};

/// Names of the backends compiled into this build.
pub fn available_backends() -> Vec<&'static str> {
    let mut v = vec!["ndarray"];
    if cfg!(feature = "flex") {
        v.push("flex");
    }
    v
}

/// Builds the (non-autodiff) device named `name` (`ndarray`, `flex`).
pub fn device_from_name(name: &str) -> Result<Device> {
    match name {
        #[allow(deprecated)]
        "ndarray" => Ok(Device::ndarray()),
        #[cfg(feature = "flex")]
        "flex" => Ok(Device::flex()),
        "flex" => Err(LearnError::Device(
            name.into(),
            "not compiled in; rebuild with `--features ceer-learn/flex`".into(),
        )),
        _ => Err(LearnError::Device(
            name.into(),
            format!(
                "unknown backend; available: {}",
                available_backends().join(", ")
            ),
        )),
    }
}

/// Builds the autodiff (training) device named `name`.
pub fn train_device(name: &str) -> Result<Device> {
    Ok(device_from_name(name)?.autodiff())
}

/// `threads`, or every core the process may run on when it is 0.
pub fn resolve_threads(threads: usize) -> usize {
    if threads > 0 {
        return threads;
    }
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Sets the number of CPU threads used by rayon (the simulator, the environment layer and the
/// fused update's GEMMs) and by ndarray's matrix multiply; 0 means every core. Returns the
/// number set.
///
/// Call once at program start, before any tensor work; later calls are ignored by rayon.
pub fn init_threads(threads: usize) -> usize {
    let threads = resolve_threads(threads);
    // SAFETY: called at start-up from the main thread before other threads read the environment.
    unsafe { std::env::set_var("MATMUL_NUM_THREADS", threads.to_string()) };
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global();
    threads
}

/// Keeps large tensor buffers in the malloc heap instead of fresh `mmap`s (glibc only).
///
/// glibc serves blocks above its mmap threshold (at most 32 MiB by default) with `mmap`, and
/// returns them with `munmap`, so every big activation of a PPO update page-faults again: on the
/// [512, 256, 128] × 24 576 benchmark that is ~15 M page faults and ~17 s of system time per
/// 100 s. Raising the mmap and trim thresholds removes that. Returns whether glibc accepted it.
pub fn tune_allocator() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const M_TRIM_THRESHOLD: libc::c_int = -1;
        const M_TOP_PAD: libc::c_int = -2;
        const M_MMAP_THRESHOLD: libc::c_int = -3;
        // SAFETY: mallopt only changes allocator tunables; called before heavy allocation.
        unsafe {
            let a = libc::mallopt(M_MMAP_THRESHOLD, 1 << 30);
            let b = libc::mallopt(M_TRIM_THRESHOLD, i32::MAX);
            let c = libc::mallopt(M_TOP_PAD, 256 << 20);
            a == 1 && b == 1 && c == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
