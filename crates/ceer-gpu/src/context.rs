//! The wgpu instance, adapter, device and queue, and the crate's error type.

use std::time::Duration;

/// Errors of the GPU backend (no path of this crate panics on a missing or failing adapter).
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter was found on any of the backends tried.
    #[error("no GPU adapter found (tried backends: {tried}): {reason}")]
    NoAdapter {
        /// The backends the instance was allowed to probe (`WGPU_BACKEND` narrows them).
        tried: String,
        /// wgpu's reason.
        reason: String,
    },
    /// The adapter refused to create a device.
    #[error("adapter {adapter} could not create a device: {cause}")]
    Device {
        /// Adapter name.
        adapter: String,
        /// wgpu's error.
        cause: wgpu::RequestDeviceError,
    },
    /// A kernel failed to compile or a pipeline failed validation.
    #[error("shader/pipeline error in {stage}: {message}")]
    Shader {
        /// Which stage's kernel.
        stage: String,
        /// wgpu's message.
        message: String,
    },
    /// A buffer would exceed the device's limits.
    #[error("{what} needs {bytes} bytes, over the device limit of {limit} bytes")]
    TooLarge {
        /// Which buffer.
        what: String,
        /// Requested size.
        bytes: u64,
        /// The device's limit.
        limit: u64,
    },
    /// Host data does not match the buffers this simulator was built for.
    #[error("layout mismatch: {0}")]
    Layout(String),
    /// Waiting for the device or mapping a read-back buffer failed.
    #[error("device wait/readback failed: {0}")]
    Readback(String),
}

/// A wgpu device and queue on the best adapter available (cheap to clone: handles are shared).
#[derive(Clone, Debug)]
pub struct GpuContext {
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// What the adapter says about itself.
    pub info: wgpu::AdapterInfo,
    /// The adapter's limits, requested in full for the device.
    pub limits: wgpu::Limits,
}

impl GpuContext {
    /// Picks the high-performance adapter among the backends allowed by `WGPU_BACKEND` (all by
    /// default) and opens a device with the adapter's full limits. Returns
    /// [`GpuError::NoAdapter`] naming the backends tried when there is none.
    pub fn new() -> Result<GpuContext, GpuError> {
        let desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        let tried = format!("{:?}", desc.backends);
        let instance = wgpu::Instance::new(desc);
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            ..Default::default()
        }))
        .map_err(|e| GpuError::NoAdapter {
            tried: tried.clone(),
            reason: e.to_string(),
        })?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("ceer-gpu"),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|source| GpuError::Device {
            adapter: info.name.clone(),
            cause: source,
        })?;
        Ok(GpuContext {
            device,
            queue,
            info,
            limits,
        })
    }

    /// [`GpuContext::new`] for checks that are skipped without a GPU (the parity tests): `None`
    /// after printing `skipped: no GPU adapter …` when there is no adapter; other failures
    /// (an adapter that will not open a device) stay errors. With the environment variable
    /// [`REQUIRE_GPU_VAR`] set to `1` (CI, which installs lavapipe) a missing adapter is an error
    /// too, so that the checks can't pass without running.
    pub fn new_or_skip() -> Result<Option<GpuContext>, GpuError> {
        match GpuContext::new() {
            Ok(ctx) => Ok(Some(ctx)),
            Err(e @ GpuError::NoAdapter { .. }) if gpu_required() => Err(e),
            Err(GpuError::NoAdapter { tried, reason }) => {
                println!("skipped: no GPU adapter (tried: {tried}): {reason}");
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    /// Adapter name, e.g. `llvmpipe (LLVM 15.0.6, 256 bits)` or `NVIDIA H100 80GB HBM3`.
    pub fn adapter_name(&self) -> &str {
        &self.info.name
    }

    /// The backend in use (`Vulkan`, `Metal`, `Dx12`, `Gl`).
    pub fn backend(&self) -> String {
        format!("{:?}", self.info.backend)
    }

    /// One line: adapter, backend, device type and driver.
    pub fn describe(&self) -> String {
        format!(
            "{} ({}, {:?}, driver {} {})",
            self.info.name,
            self.backend(),
            self.info.device_type,
            self.info.driver,
            self.info.driver_info
        )
    }

    /// Blocks until all submitted work is done.
    pub fn wait(&self) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: Some(Duration::from_secs(600)),
            })
            .map(|_| ())
            .map_err(|e| GpuError::Readback(e.to_string()))
    }
}

/// Environment variable that makes [`GpuContext::new_or_skip`] fail instead of skipping when no
/// adapter is found (`CEER_REQUIRE_GPU=1`).
pub const REQUIRE_GPU_VAR: &str = "CEER_REQUIRE_GPU";

/// Whether [`REQUIRE_GPU_VAR`] is set to `1`.
pub fn gpu_required() -> bool {
    std::env::var(REQUIRE_GPU_VAR).is_ok_and(|v| v == "1")
}
