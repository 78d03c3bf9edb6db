//! The wgpu renderer (feature `gpu`): the same frames as the CPU reference renderer, computed
//! headlessly on whatever adapter exists (a real GPU, or Mesa lavapipe on a CPU).
//!
//! Lens distortion is exact because nothing is rasterised: every pixel's camera ray comes from the
//! camera's [`RayTable`](crate::camera::RayTable) (the CPU's iterative unprojection), uploaded
//! once, and a compute shader traverses the uploaded BVH with the CPU's watertight ray/triangle
//! test and shades the hit with a WGSL port of the CPU shading functions.
//!
//! - [`GpuContext`] opens a device without a window, or says [`GpuError::NoAdapter`];
//! - [`GpuRenderer`] uploads a scene once and renders one pose or a batch of poses per submit
//!   into the CPU renderer's [`Frame`](crate::render::Frame).
//!
//! ```
//! use bronchosim::camera::Camera;
//! use bronchosim::gpu::{GpuContext, GpuError, GpuRenderer, GpuScene};
//! use bronchosim::pose::Pose;
//! use bronchosim::raycast::shapes::closed_cylinder;
//! use bronchosim::render::{Appearance, Channels, MucosaTexture, Scene};
//! use glam::Vec3;
//!
//! let context = match GpuContext::new() {
//!     Ok(context) => context,
//!     // No GPU and no lavapipe: a caller would fall back to the CPU renderer here.
//!     Err(GpuError::NoAdapter { reason }) => return Ok(eprintln!("no adapter: {reason}")),
//!     Err(other) => return Err(other.into()),
//! };
//! let scene = Scene::new(closed_cylinder(8.0, 80.0, 64, 40, 0), Appearance::default(), MucosaTexture::flat())?;
//! let gpu_scene = GpuScene::new(&context, &scene)?; // upload once
//! let camera = Camera::default_bronchoscope().scaled(64, 64)?;
//! let mut renderer = GpuRenderer::new(&context, &gpu_scene, &camera)?;
//! let pose = Pose::looking(Vec3::new(0.0, 0.0, 5.0), Vec3::Z, Vec3::Y).expect("valid");
//! let frame = renderer.render(&pose, Channels::ALL)?;
//! assert!(frame.depth_mm[32 * 64 + 32] > 70.0); // the far cap, straight ahead
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod device;
mod render;
mod scene;

pub use device::GpuContext;
pub use render::{DEFAULT_BATCH, GpuRenderer};
pub use scene::GpuScene;

/// Why the GPU renderer could not start or render.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter with compute shaders exists (no GPU and no software Vulkan such as Mesa
    /// lavapipe, Debian package `mesa-vulkan-drivers`). Callers fall back to the CPU renderer.
    #[error(
        "no GPU adapter found ({reason}); install a Vulkan driver (e.g. Mesa lavapipe, \
         `mesa-vulkan-drivers`) or use the CPU backend"
    )]
    NoAdapter {
        /// What wgpu said.
        reason: String,
    },
    /// The adapter refused to open a device.
    #[error("adapter {adapter:?} refused to open a device: {source}")]
    RequestDevice {
        /// The adapter's name.
        adapter: String,
        /// wgpu's error.
        source: wgpu::RequestDeviceError,
    },
    /// A buffer the scene needs is larger than the device allows.
    #[error(
        "{what} needs {needed_bytes} bytes but this device allows at most {limit_bytes} per buffer"
    )]
    TooLarge {
        /// Which buffer.
        what: &'static str,
        /// Its size.
        needed_bytes: u64,
        /// The device limit.
        limit_bytes: u64,
    },
    /// The scene cannot be rendered as given (e.g. an empty mesh, a mesh whose index arrays
    /// disagree, or a ray table whose size is not the camera's).
    #[error("invalid GPU scene: {0}")]
    InvalidScene(String),
    /// The camera is invalid.
    #[error(transparent)]
    Camera(#[from] crate::camera::CameraError),
    /// wgpu reported a validation or out-of-memory error (a bug here or an exhausted device).
    #[error("wgpu error while {during}: {message}")]
    Wgpu {
        /// What was being done.
        during: &'static str,
        /// wgpu's message.
        message: String,
    },
    /// Waiting for the device or mapping the read-back buffer failed (device lost, timeout).
    #[error("reading the frame back from the GPU failed: {0}")]
    Readback(String),
}

#[cfg(test)]
mod tests;
