//! The renderer: one compute pipeline per camera, fixed buffers reused across frames, a batch of
//! poses per submit, read back into the CPU renderer's [`Frame`].

use std::sync::mpsc;

use glam::Mat3;

use super::scene::{GpuScene, storage_limit};
use super::{GpuContext, GpuError};
use crate::camera::{Camera, RayTable};
use crate::pose::Pose;
use crate::render::{Appearance, Channels, Frame};

/// The compute shader (validated by naga in `sim/tests/shaders.rs`).
pub(super) const RENDER_WGSL: &str = include_str!("shaders/render.wgsl");

/// Workgroup size of the shader's entry point, pixels along u and v.
const WORKGROUP: u32 = 8;
/// Words per pixel in the output: depth, branch id, packed sRGB, three normal components.
const PIXEL_WORDS: u64 = 6;
/// Words per pose in the pose buffer: three matrix columns and the origin, each a `vec4`.
const POSE_WORDS: usize = 16;
/// Words of the `Params` uniform (20 scalars, then four `vec4` colours).
const PARAMS_WORDS: usize = 36;
/// Poses per submit unless asked otherwise. On a real GPU one 256×256 frame is too small to fill
/// the device and every submit plus read-back has a fixed cost, so batches should pay; on
/// lavapipe they do not (see `docs/benchmarks.md`), and `with_batch(.., 1)` is as fast.
pub const DEFAULT_BATCH: u32 = 8;

const CHANNEL_RGB: u32 = 1;
const CHANNEL_NORMALS: u32 = 2;
const CHANNEL_IDS: u32 = 4;

/// The wgpu renderer for one camera and one uploaded scene.
///
/// Renders the same channels as [`crate::render::CpuRenderer`] with the same conventions
/// (depth = camera z in mm, 0 for no hit; lumen-facing camera-frame normals; branch of the
/// largest-weight corner, [`Frame::NO_BRANCH`] for no hit; 8-bit sRGB). Buffers are allocated
/// once; each submit uploads only the poses and a small uniform.
#[derive(Debug)]
pub struct GpuRenderer {
    context: GpuContext,
    camera: Camera,
    rays: RayTable,
    appearance: Appearance,
    texture: [u32; 2],
    along_period_mm: f32,
    max_batch: u32,
    pipeline: wgpu::ComputePipeline,
    bind_group: wgpu::BindGroup,
    params: wgpu::Buffer,
    poses: wgpu::Buffer,
    frames: wgpu::Buffer,
    readback: wgpu::Buffer,
}

impl GpuRenderer {
    /// A renderer for `camera` over `scene`, batching up to [`DEFAULT_BATCH`] poses per submit.
    pub fn new(
        context: &GpuContext,
        scene: &GpuScene,
        camera: &Camera,
    ) -> Result<GpuRenderer, GpuError> {
        Self::with_batch(context, scene, camera, DEFAULT_BATCH)
    }

    /// A renderer that submits up to `max_batch` poses at once (at least 1; fewer when the
    /// device's buffer limit allows fewer frames).
    ///
    /// Validates the camera and computes its [`RayTable`] on the CPU (the exact iterative
    /// unprojection), which is uploaded once.
    pub fn with_batch(
        context: &GpuContext,
        scene: &GpuScene,
        camera: &Camera,
        max_batch: u32,
    ) -> Result<GpuRenderer, GpuError> {
        camera.validate()?;
        let rays = RayTable::new(camera);
        let pixel_count = camera.pixel_count() as u64;
        let frame_bytes = pixel_count * PIXEL_WORDS * 4;
        let limit = storage_limit(&context.limits);
        if frame_bytes > limit {
            return Err(GpuError::TooLarge {
                what: "one frame's output",
                needed_bytes: frame_bytes,
                limit_bytes: limit,
            });
        }
        let max_batch = max_batch
            .max(1)
            .min(u32::try_from(limit / frame_bytes).unwrap_or(u32::MAX))
            .min(context.limits.max_compute_workgroups_per_dimension);
        let groups = camera
            .width
            .div_ceil(WORKGROUP)
            .max(camera.height.div_ceil(WORKGROUP));
        if groups > context.limits.max_compute_workgroups_per_dimension {
            return Err(GpuError::TooLarge {
                what: "the image (workgroups per dimension)",
                needed_bytes: u64::from(groups),
                limit_bytes: u64::from(context.limits.max_compute_workgroups_per_dimension),
            });
        }
        let ray_words: Vec<u32> = rays
            .dirs_camera
            .iter()
            .flat_map(|d| [d.x, d.y, d.z, 0.0].map(f32::to_bits))
            .collect();
        let ray_bytes = ray_words.len() as u64 * 4;
        if ray_bytes > limit {
            return Err(GpuError::TooLarge {
                what: "the ray table",
                needed_bytes: ray_bytes,
                limit_bytes: limit,
            });
        }

        let device = &context.device;
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let memory = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render.wgsl"),
            source: wgpu::ShaderSource::Wgsl(RENDER_WGSL.into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("bronchosim render"),
            layout: None,
            module: &module,
            entry_point: Some("render"),
            compilation_options: wgpu::PipelineCompilationOptions::default(),
            cache: None,
        });
        let buffer = |label: &str, size: u64, usage: wgpu::BufferUsages| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        let copy_dst = wgpu::BufferUsages::COPY_DST;
        let params = buffer(
            "params",
            (PARAMS_WORDS * 4) as u64,
            wgpu::BufferUsages::UNIFORM | copy_dst,
        );
        let poses = buffer(
            "poses",
            u64::from(max_batch) * (POSE_WORDS * 4) as u64,
            wgpu::BufferUsages::STORAGE | copy_dst,
        );
        let frame_total = u64::from(max_batch) * frame_bytes;
        let frames = buffer(
            "frames",
            frame_total,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        );
        let readback = buffer(
            "readback",
            frame_total,
            wgpu::BufferUsages::MAP_READ | copy_dst,
        );
        let ray_buffer = wgpu::util::DeviceExt::create_buffer_init(
            device,
            &wgpu::util::BufferInitDescriptor {
                label: Some("rays"),
                contents: bytemuck::cast_slice(&ray_words),
                usage: wgpu::BufferUsages::STORAGE,
            },
        );
        let entries = [
            params.as_entire_binding(),
            poses.as_entire_binding(),
            ray_buffer.as_entire_binding(),
            scene.nodes.as_entire_binding(),
            scene.triangles.as_entire_binding(),
            scene.indices.as_entire_binding(),
            scene.vertices.as_entire_binding(),
            scene.texels.as_entire_binding(),
            frames.as_entire_binding(),
        ];
        let entries: Vec<wgpu::BindGroupEntry<'_>> = entries
            .into_iter()
            .enumerate()
            .map(|(binding, resource)| wgpu::BindGroupEntry {
                binding: binding as u32,
                resource,
            })
            .collect();
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("bronchosim render"),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        let memory_error = pollster::block_on(memory.pop());
        let validation_error = pollster::block_on(validation.pop());
        if let Some(error) = memory_error.or(validation_error) {
            return Err(GpuError::Wgpu {
                during: "creating the render pipeline and buffers",
                message: error.to_string(),
            });
        }
        Ok(GpuRenderer {
            context: context.clone(),
            camera: camera.clone(),
            rays,
            appearance: scene.appearance.clone(),
            texture: [scene.texture_along, scene.texture_around],
            along_period_mm: scene.along_period_mm,
            max_batch,
            pipeline,
            bind_group,
            params,
            poses,
            frames,
            readback,
        })
    }

    /// The per-pixel rays it uploaded (what the CPU renderer of the same camera uses).
    pub fn rays(&self) -> &RayTable {
        &self.rays
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Poses per submit.
    pub fn max_batch(&self) -> u32 {
        self.max_batch
    }

    /// The appearance in use.
    pub fn appearance(&self) -> &Appearance {
        &self.appearance
    }

    /// Changes the shading parameters (validated) for the following frames; nothing is
    /// re-uploaded but the uniform.
    pub fn set_appearance(&mut self, appearance: &Appearance) -> Result<(), GpuError> {
        appearance
            .validate()
            .map_err(|e| GpuError::InvalidScene(e.to_string()))?;
        self.appearance = appearance.clone();
        Ok(())
    }

    /// Renders one pose (`world_from_camera`).
    pub fn render(&mut self, pose: &Pose, channels: Channels) -> Result<Frame, GpuError> {
        let mut frames = self.render_batch(std::slice::from_ref(pose), channels)?;
        frames
            .pop()
            .ok_or_else(|| GpuError::Readback("no frame came back".into()))
    }

    /// Renders every pose, [`Self::max_batch`] per submit, in order. Disabled channels are
    /// left empty in the frames, like the CPU renderer's.
    pub fn render_batch(
        &mut self,
        poses: &[Pose],
        channels: Channels,
    ) -> Result<Vec<Frame>, GpuError> {
        let mut out = Vec::with_capacity(poses.len());
        for chunk in poses.chunks(self.max_batch as usize) {
            self.render_chunk(chunk, channels, &mut out)?;
        }
        Ok(out)
    }

    fn params_words(&self, pose_count: u32, channels: Channels) -> [u32; PARAMS_WORDS] {
        let app = &self.appearance;
        let mut flags = 0;
        if channels.rgb {
            flags |= CHANNEL_RGB;
        }
        if channels.normals {
            flags |= CHANNEL_NORMALS;
        }
        if channels.branch_ids {
            flags |= CHANNEL_IDS;
        }
        let f = f32::to_bits;
        let rgb = |c: [f32; 3]| [f(c[0]), f(c[1]), f(c[2]), 0];
        let scalars = [
            self.camera.width,
            self.camera.height,
            self.camera.pixel_count() as u32,
            pose_count,
            f(self.camera.near_mm as f32),
            f(self.camera.far_mm as f32),
            flags,
            self.texture[0],
            self.texture[1],
            f(self.along_period_mm),
            f(app.light_power),
            f(app.specular_strength),
            f(app.specular_shininess),
            f(app.exposure),
            f(app.vignetting),
            f(app.mottle),
            f(app.vessel_strength),
            f(app.capillary_strength),
            f(app.ring_pitch_mm),
            f(app.ring_width),
        ];
        let mut words = [0u32; PARAMS_WORDS];
        words[..20].copy_from_slice(&scalars);
        words[20..24].copy_from_slice(&rgb(app.mucosa_rgb));
        words[24..28].copy_from_slice(&rgb(app.mucosa_dark_rgb));
        words[28..32].copy_from_slice(&rgb(app.cartilage_rgb));
        words[32..36].copy_from_slice(&rgb(app.vessel_rgb));
        words
    }

    fn render_chunk(
        &mut self,
        poses: &[Pose],
        channels: Channels,
        out: &mut Vec<Frame>,
    ) -> Result<(), GpuError> {
        let pose_count = poses.len() as u32;
        let n = self.camera.pixel_count() as u64;
        let plane_bytes = n * 4;
        let frame_bytes = n * PIXEL_WORDS * 4;
        let queue = &self.context.queue;
        let device = &self.context.device;

        let params = self.params_words(pose_count, channels);
        queue.write_buffer(&self.params, 0, bytemuck::cast_slice(&params));
        let pose_words: Vec<u32> = poses.iter().flat_map(pose_words).collect();
        queue.write_buffer(&self.poses, 0, bytemuck::cast_slice(&pose_words));

        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("bronchosim frames"),
        });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("ray cast and shade"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.dispatch_workgroups(
                self.camera.width.div_ceil(WORKGROUP),
                self.camera.height.div_ceil(WORKGROUP),
                pose_count,
            );
        }
        // Copy back only the planes asked for (depth always): planes are depth, ids, rgb,
        // normals (three words per pixel).
        let mut planes = vec![(0u64, plane_bytes)];
        if channels.branch_ids {
            planes.push((plane_bytes, plane_bytes));
        }
        if channels.rgb {
            planes.push((2 * plane_bytes, plane_bytes));
        }
        if channels.normals {
            planes.push((3 * plane_bytes, 3 * plane_bytes));
        }
        for k in 0..u64::from(pose_count) {
            for &(offset, size) in &planes {
                let at = k * frame_bytes + offset;
                encoder.copy_buffer_to_buffer(&self.frames, at, &self.readback, at, size);
            }
        }
        let submission = queue.submit([encoder.finish()]);
        if let Some(error) = pollster::block_on(validation.pop()) {
            return Err(GpuError::Wgpu {
                during: "recording the frame commands",
                message: error.to_string(),
            });
        }

        let used = u64::from(pose_count) * frame_bytes;
        let slice = self.readback.slice(..used);
        let (sender, receiver) = mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |result| {
            // The receiver waits below; if it is gone there is nobody to tell.
            let _ = sender.send(result);
        });
        device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(submission),
                timeout: None,
            })
            .map_err(|e| GpuError::Readback(e.to_string()))?;
        receiver
            .recv()
            .map_err(|e| GpuError::Readback(e.to_string()))?
            .map_err(|e| GpuError::Readback(e.to_string()))?;
        {
            let view = slice
                .get_mapped_range()
                .map_err(|e| GpuError::Readback(e.to_string()))?;
            for k in 0..pose_count as usize {
                let start = k * frame_bytes as usize;
                let bytes = &view[start..start + frame_bytes as usize];
                out.push(self.unpack(bytes, channels));
            }
        }
        self.readback.unmap();
        Ok(())
    }

    /// One pose's planes into a [`Frame`].
    fn unpack(&self, bytes: &[u8], channels: Channels) -> Frame {
        let n = self.camera.pixel_count();
        let words = |plane: usize, count: usize| {
            bytes[plane * n * 4..(plane * n + count) * 4]
                .chunks_exact(4)
                .map(|b| u32::from_ne_bytes([b[0], b[1], b[2], b[3]]))
        };
        let depth_mm = words(0, n).map(f32::from_bits).collect();
        let branch_ids = if channels.branch_ids {
            // The shader writes ids below 65535 (checked by Scene::new) or NO_BRANCH.
            words(1, n)
                .map(|id| u16::try_from(id).unwrap_or(Frame::NO_BRANCH))
                .collect()
        } else {
            Vec::new()
        };
        let rgb = if channels.rgb {
            words(2, n)
                .map(|c| [c as u8, (c >> 8) as u8, (c >> 16) as u8])
                .collect()
        } else {
            Vec::new()
        };
        let normals_camera = if channels.normals {
            let flat: Vec<f32> = words(3, 3 * n).map(f32::from_bits).collect();
            flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
        } else {
            Vec::new()
        };
        Frame {
            width: self.camera.width,
            height: self.camera.height,
            rgb,
            depth_mm,
            normals_camera,
            branch_ids,
        }
    }
}

/// A pose as the shader's `GpuPose`: the columns of `Mat3::from_quat` (the matrix the CPU
/// renderer multiplies by) and the camera centre.
fn pose_words(pose: &Pose) -> [u32; POSE_WORDS] {
    let m = Mat3::from_quat(pose.rotation);
    let t = pose.translation_mm;
    let f = f32::to_bits;
    [
        f(m.x_axis.x),
        f(m.x_axis.y),
        f(m.x_axis.z),
        0,
        f(m.y_axis.x),
        f(m.y_axis.y),
        f(m.y_axis.z),
        0,
        f(m.z_axis.x),
        f(m.z_axis.y),
        f(m.z_axis.z),
        0,
        f(t.x),
        f(t.y),
        f(t.z),
        f(1.0),
    ]
}
