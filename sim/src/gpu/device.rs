//! Headless device creation: any adapter wgpu can find (a real GPU or Mesa lavapipe), no surface.

use super::GpuError;

/// An open wgpu device and its queue, created without a window.
///
/// One context can serve many renderers; each [`super::GpuRenderer`] borrows it for uploads and
/// submissions. Cloning is cheap (the handles are shared).
#[derive(Clone)]
pub struct GpuContext {
    /// The logical device.
    pub device: wgpu::Device,
    /// Its command queue.
    pub queue: wgpu::Queue,
    /// What the adapter says about itself (name, backend, driver).
    pub info: wgpu::AdapterInfo,
    /// The limits the device was opened with (the adapter's own, so large meshes fit).
    pub limits: wgpu::Limits,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.describe())
            .finish_non_exhaustive()
    }
}

impl GpuContext {
    /// Opens the best adapter available: high-performance first, and a fallback (software)
    /// adapter such as lavapipe when nothing else exists. Backends follow `WGPU_BACKEND` when it
    /// is set (wgpu's own convention), otherwise every backend this build supports.
    ///
    /// Returns [`GpuError::NoAdapter`] when no adapter exists, so callers can fall back to the CPU
    /// renderer; the adapter's name and backend are logged at `info` level.
    pub fn new() -> Result<GpuContext, GpuError> {
        pollster::block_on(Self::new_async())
    }

    async fn new_async() -> Result<GpuContext, GpuError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let mut last_error = None;
        let mut adapter = None;
        // A real GPU first; then allow a fallback adapter explicitly, since some platforms only
        // hand out software adapters when asked for them.
        for force_fallback_adapter in [false, true] {
            let options = wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter,
                compatible_surface: None,
                apply_limit_buckets: false,
            };
            match instance.request_adapter(&options).await {
                Ok(found) => {
                    adapter = Some(found);
                    break;
                }
                Err(error) => last_error = Some(error.to_string()),
            }
        }
        let adapter = adapter.ok_or_else(|| GpuError::NoAdapter {
            reason: last_error.unwrap_or_else(|| "wgpu returned no adapter".to_owned()),
        })?;
        let info = adapter.get_info();
        if !adapter
            .get_downlevel_capabilities()
            .flags
            .contains(wgpu::DownlevelFlags::COMPUTE_SHADERS)
        {
            return Err(GpuError::NoAdapter {
                reason: format!(
                    "adapter {:?} ({:?}) has no compute shaders, which the renderer needs",
                    info.name, info.backend
                ),
            });
        }
        let limits = adapter.limits();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("bronchosim"),
                required_features: wgpu::Features::empty(),
                required_limits: limits.clone(),
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|source| GpuError::RequestDevice {
                adapter: info.name.clone(),
                source,
            })?;
        let context = GpuContext {
            device,
            queue,
            info,
            limits,
        };
        log::info!("bronchosim gpu: using {}", context.describe());
        Ok(context)
    }

    /// A one-line description of the adapter: name, backend, device type and driver.
    pub fn describe(&self) -> String {
        let info = &self.info;
        let driver = if info.driver.is_empty() {
            String::new()
        } else {
            format!(", driver {} {}", info.driver, info.driver_info)
        };
        format!(
            "{} ({:?}, {:?}{})",
            info.name, info.backend, info.device_type, driver
        )
    }

    /// True when the adapter is a CPU implementation (lavapipe, SwiftShader, WARP).
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }
}
