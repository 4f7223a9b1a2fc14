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

/// Sets the number of CPU threads used by rayon and by ndarray's matrix multiply.
///
/// Call once at program start, before any tensor work; later calls are ignored by rayon.
pub fn init_threads(threads: usize) {
    let threads = threads.max(1);
    // SAFETY: called at start-up from the main thread before other threads read the environment.
    unsafe { std::env::set_var("MATMUL_NUM_THREADS", threads.to_string()) };
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global();
}
