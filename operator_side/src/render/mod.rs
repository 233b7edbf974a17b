//! The HMD renderer (wgpu): draws each eye's latest camera image on its virtual plane
//! ([`crate::projection`]) from the operator's current head pose.
//!
//! Targets:
//! - [`HeadlessHmd`]: offscreen textures, optionally read back to RGBA (PNG files, tests); runs
//!   on any wgpu adapter, on these CPU-only machines Mesa's lavapipe (Vulkan).
//! - a desktop window (feature `window`, [`crate::window`]) that shows both eyes side by side.
//! - OpenXR (feature `openxr`, [`crate::xr`]): the runtime's swapchain images.
//!
//! Must not: own a clock or a network connection, or choose what to show: the caller hands it
//! the images and the poses.

use std::sync::Arc;

use kubi_protocol::messages::HeadPose;
use nalgebra::Isometry3;

use crate::projection::{EyeDisplay, EyeRig, Side, VirtualPlane, clip_from_texture, eye_pose};

/// Near and far clip distances (metres) of the HMD eyes. The plane sits at 1 m.
pub const NEAR_M: f64 = 0.05;
pub const FAR_M: f64 = 100.0;

/// The colour where no image is: dark grey, so a missing frame is visible but not glaring.
pub const BACKGROUND: [f64; 3] = [0.05, 0.05, 0.05];

/// Errors of the renderer.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("no GPU adapter (is Mesa's lavapipe installed? `cargo xtask setup` installs it): {0}")]
    NoAdapter(#[source] wgpu::RequestAdapterError),
    #[error("could not open the GPU device: {0}")]
    Device(#[source] wgpu::RequestDeviceError),
    #[error("image is {got} bytes, expected {expected} for {width}×{height} RGBA")]
    ImageSize {
        got: usize,
        expected: usize,
        width: u32,
        height: u32,
    },
    #[error("reading the rendered image back failed: {0}")]
    Readback(#[source] wgpu::BufferAsyncError),
    #[error("reading the rendered image back failed: {0}")]
    ReadbackView(#[source] wgpu::MapRangeError),
    #[error("reading the rendered image back failed: the map callback never ran")]
    ReadbackLost,
    #[error("waiting for the GPU failed: {0}")]
    Poll(#[source] wgpu::PollError),
    /// A display target other than the renderer's own failed (the OpenXR session): its error,
    /// named by the target.
    #[error("{target}: {source}")]
    Target {
        target: &'static str,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// wgpu's instance flags without the Vulkan validation layers that debug builds turn on by
/// default (they slow lavapipe down several-fold and the Debian layer misreads WGSL-made SPIR-V);
/// `WGPU_VALIDATION=1` / `WGPU_DEBUG=1` turn them back on.
pub fn instance_flags() -> wgpu::InstanceFlags {
    wgpu::InstanceFlags::VALIDATION_INDIRECT_CALL.with_env()
}

/// An adapter, device and queue.
#[derive(Debug, Clone)]
pub struct Gpu {
    pub instance: wgpu::Instance,
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
}

impl Gpu {
    /// Any adapter without a surface (for headless rendering), honouring `WGPU_BACKEND` and
    /// `WGPU_ADAPTER_NAME` from the environment.
    ///
    /// Without `WGPU_BACKEND`, the primary backends (Vulkan, Metal, DX12) are tried first and GL
    /// only if none has an adapter: probing EGL on a machine without a GL driver only logs noise.
    pub fn headless() -> Result<Gpu, RenderError> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        desc.flags = instance_flags();
        if wgpu::Backends::from_env().is_some() {
            return Self::with_instance(wgpu::Instance::new(desc), None);
        }
        let mut primary = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        primary.backends = wgpu::Backends::PRIMARY;
        primary.flags = instance_flags();
        match Self::with_instance(wgpu::Instance::new(primary), None) {
            Err(RenderError::NoAdapter(_)) => Self::with_instance(wgpu::Instance::new(desc), None),
            other => other,
        }
    }

    /// An adapter that can present to `surface` (for the window), created from `instance`.
    pub fn with_instance(
        instance: wgpu::Instance,
        surface: Option<&wgpu::Surface<'_>>,
    ) -> Result<Gpu, RenderError> {
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: surface,
            apply_limit_buckets: false,
        }))
        .map_err(RenderError::NoAdapter)?;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("kubi-hmd"),
            required_features: wgpu::Features::empty(),
            required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
            ..Default::default()
        }))
        .map_err(RenderError::Device)?;
        Ok(Gpu {
            instance,
            adapter,
            device,
            queue,
        })
    }

    /// "name (backend, type)", for logs and reports.
    pub fn describe(&self) -> String {
        let i = self.adapter.get_info();
        format!("{} ({:?}, {:?})", i.name, i.backend, i.device_type)
    }

    /// Block until all submitted work is done.
    pub fn wait(&self) -> Result<(), RenderError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(RenderError::Poll)
    }
}

/// One eye's camera image on the GPU.
#[derive(Debug)]
struct EyeImage {
    texture: wgpu::Texture,
    bind_group: wgpu::BindGroup,
    width: u32,
    height: u32,
}

/// What one eye shows this frame: the plane, and the eye's pose now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeView {
    pub plane: Option<VirtualPlane>,
    pub eye: Isometry3<f64>,
}

/// Both eyes' views for a head pose.
pub fn eye_views(head: &HeadPose, rig: &EyeRig, planes: [Option<VirtualPlane>; 2]) -> [EyeView; 2] {
    Side::BOTH.map(|side| EyeView {
        plane: planes[side.index()],
        eye: eye_pose(head, rig, side),
    })
}

/// Draws both eyes; knows nothing about where the pixels go.
#[derive(Debug)]
pub struct HmdRenderer {
    gpu: Arc<Gpu>,
    displays: [EyeDisplay; 2],
    pipeline: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    uniforms: [wgpu::Buffer; 2],
    images: [Option<EyeImage>; 2],
}

const UNIFORM_BYTES: u64 = 64;

impl HmdRenderer {
    /// A renderer for two eye displays drawing into targets of `format`.
    pub fn new(gpu: Arc<Gpu>, displays: [EyeDisplay; 2], format: wgpu::TextureFormat) -> Self {
        let device = &gpu.device;
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("decoupled-projection"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shader.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("plane"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: wgpu::BufferSize::new(UNIFORM_BYTES),
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("plane"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("plane"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleStrip,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("image"),
            address_mode_u: wgpu::AddressMode::ClampToEdge,
            address_mode_v: wgpu::AddressMode::ClampToEdge,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        let uniforms = [0, 1].map(|i| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(if i == 0 { "plane-left" } else { "plane-right" }),
                size: UNIFORM_BYTES,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        });
        HmdRenderer {
            gpu,
            displays,
            pipeline,
            layout,
            sampler,
            uniforms,
            images: [None, None],
        }
    }

    pub fn displays(&self) -> &[EyeDisplay; 2] {
        &self.displays
    }

    pub fn gpu(&self) -> &Arc<Gpu> {
        &self.gpu
    }

    /// Replace one eye's image (row-major RGBA8, no padding).
    pub fn upload(
        &mut self,
        side: Side,
        rgba: &[u8],
        width: u32,
        height: u32,
    ) -> Result<(), RenderError> {
        let expected = width as usize * height as usize * 4;
        if rgba.len() != expected || width == 0 || height == 0 {
            return Err(RenderError::ImageSize {
                got: rgba.len(),
                expected,
                width,
                height,
            });
        }
        let i = side.index();
        let stale = self.images[i]
            .as_ref()
            .is_none_or(|img| img.width != width || img.height != height);
        if stale {
            self.images[i] = Some(self.create_image(i, width, height));
        }
        let Some(img) = &self.images[i] else {
            return Ok(());
        };
        self.gpu.queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &img.texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            rgba,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(width * 4),
                rows_per_image: Some(height),
            },
            wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
        );
        Ok(())
    }

    fn create_image(&self, i: usize, width: u32, height: u32) -> EyeImage {
        let device = &self.gpu.device;
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("camera-image"),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            // Unorm, not sRGB: the camera's JPEG bytes go to the display unchanged.
            format: wgpu::TextureFormat::Rgba8Unorm,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("plane"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: self.uniforms[i].as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&view),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::Sampler(&self.sampler),
                },
            ],
        });
        EyeImage {
            texture,
            bind_group,
            width,
            height,
        }
    }

    /// Write this frame's plane matrix for each eye; which eyes have something to draw.
    fn prepare(&self, views: &[EyeView; 2]) -> [bool; 2] {
        Side::BOTH.map(|side| {
            let i = side.index();
            match (&views[i].plane, &self.images[i]) {
                (Some(plane), Some(_)) => {
                    let m =
                        clip_from_texture(&self.displays[i], &views[i].eye, plane, NEAR_M, FAR_M);
                    let bytes: Vec<u8> = m.iter().flat_map(|&x| (x as f32).to_le_bytes()).collect();
                    self.gpu.queue.write_buffer(&self.uniforms[i], 0, &bytes);
                    true
                }
                _ => false,
            }
        })
    }

    fn clear_pass<'e>(
        encoder: &'e mut wgpu::CommandEncoder,
        target: &wgpu::TextureView,
    ) -> wgpu::RenderPass<'e> {
        encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("eye"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: target,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color {
                        r: BACKGROUND[0],
                        g: BACKGROUND[1],
                        b: BACKGROUND[2],
                        a: 1.0,
                    }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: None,
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        })
    }

    fn draw(&self, pass: &mut wgpu::RenderPass<'_>, i: usize) {
        if let Some(img) = &self.images[i] {
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &img.bind_group, &[]);
            pass.draw(0..4, 0..1);
        }
    }

    /// Record the draw of both eyes into `targets` (left, right) on `encoder`.
    pub fn encode(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        targets: [&wgpu::TextureView; 2],
        views: &[EyeView; 2],
    ) {
        let drawable = self.prepare(views);
        for i in 0..2 {
            let mut pass = Self::clear_pass(encoder, targets[i]);
            if drawable[i] {
                self.draw(&mut pass, i);
            }
        }
    }

    /// Record the draw of both eyes into one target, each eye into its viewport
    /// `[x, y, width, height]` in pixels (a desktop window shows them side by side).
    pub fn encode_viewports(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        target: &wgpu::TextureView,
        viewports: [[f32; 4]; 2],
        views: &[EyeView; 2],
    ) {
        let drawable = self.prepare(views);
        let mut pass = Self::clear_pass(encoder, target);
        for i in 0..2 {
            if drawable[i] {
                let [x, y, w, h] = viewports[i];
                pass.set_viewport(x, y, w, h, 0.0, 1.0);
                self.draw(&mut pass, i);
            }
        }
    }
}

/// Row-major RGB8 → RGBA8 (opaque).
pub fn rgba_from_rgb(rgb: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(rgb.len() / 3 * 4);
    for px in rgb.chunks_exact(3) {
        out.extend_from_slice(&[px[0], px[1], px[2], 255]);
    }
    out
}

/// One rendered HMD frame read back to the CPU.
#[derive(Clone, PartialEq, Eq)]
pub struct HmdFrame {
    pub width: u32,
    pub height: u32,
    /// Row-major RGBA8 per eye, left then right.
    pub eyes: [Vec<u8>; 2],
}

impl std::fmt::Debug for HmdFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HmdFrame")
            .field("width", &self.width)
            .field("height", &self.height)
            .finish_non_exhaustive()
    }
}

impl HmdFrame {
    /// Both eyes side by side as one RGBA image (`2·width × height`).
    pub fn side_by_side(&self) -> Vec<u8> {
        let row = self.width as usize * 4;
        let mut out = Vec::with_capacity(row * 2 * self.height as usize);
        for y in 0..self.height as usize {
            for eye in &self.eyes {
                out.extend_from_slice(&eye[y * row..(y + 1) * row]);
            }
        }
        out
    }

    /// Write both eyes side by side as a PNG.
    pub fn write_png(&self, path: &std::path::Path) -> std::io::Result<()> {
        let file = std::io::BufWriter::new(std::fs::File::create(path)?);
        let mut enc = png::Encoder::new(file, self.width * 2, self.height);
        enc.set_color(png::ColorType::Rgba);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(std::io::Error::other)?;
        w.write_image_data(&self.side_by_side())
            .map_err(std::io::Error::other)?;
        w.finish().map_err(std::io::Error::other)
    }
}

/// The HMD rendered offscreen: two eye textures and their readback buffers.
#[derive(Debug)]
pub struct HeadlessHmd {
    pub renderer: HmdRenderer,
    targets: [wgpu::Texture; 2],
    views: [wgpu::TextureView; 2],
    readback: [wgpu::Buffer; 2],
    padded_row: u32,
}

impl HeadlessHmd {
    /// Both eyes must have the same display size (true of every HMD kubi knows).
    pub fn new(gpu: Arc<Gpu>, displays: [EyeDisplay; 2]) -> Self {
        let (w, h) = (displays[0].width, displays[0].height);
        let format = wgpu::TextureFormat::Rgba8Unorm;
        let targets = [0, 1].map(|_| {
            gpu.device.create_texture(&wgpu::TextureDescriptor {
                label: Some("hmd-eye"),
                size: wgpu::Extent3d {
                    width: w,
                    height: h,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
                view_formats: &[],
            })
        });
        let views = [0, 1].map(|i| targets[i].create_view(&wgpu::TextureViewDescriptor::default()));
        let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let padded_row = (w * 4).div_ceil(align) * align;
        let readback = [0, 1].map(|_| {
            gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("hmd-readback"),
                size: u64::from(padded_row) * u64::from(h),
                usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                mapped_at_creation: false,
            })
        });
        HeadlessHmd {
            renderer: HmdRenderer::new(gpu, displays, format),
            targets,
            views,
            readback,
            padded_row,
        }
    }

    /// Render one frame and wait until the GPU has finished it (the headless "photon": the
    /// image exists). With `read_back`, copy it to the CPU as well.
    pub fn render(
        &mut self,
        views: &[EyeView; 2],
        read_back: bool,
    ) -> Result<Option<HmdFrame>, RenderError> {
        let gpu = self.renderer.gpu().clone();
        let mut encoder = gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("hmd") });
        self.renderer
            .encode(&mut encoder, [&self.views[0], &self.views[1]], views);
        let (w, h) = (
            self.renderer.displays()[0].width,
            self.renderer.displays()[0].height,
        );
        if read_back {
            for i in 0..2 {
                encoder.copy_texture_to_buffer(
                    wgpu::TexelCopyTextureInfo {
                        texture: &self.targets[i],
                        mip_level: 0,
                        origin: wgpu::Origin3d::ZERO,
                        aspect: wgpu::TextureAspect::All,
                    },
                    wgpu::TexelCopyBufferInfo {
                        buffer: &self.readback[i],
                        layout: wgpu::TexelCopyBufferLayout {
                            offset: 0,
                            bytes_per_row: Some(self.padded_row),
                            rows_per_image: Some(h),
                        },
                    },
                    wgpu::Extent3d {
                        width: w,
                        height: h,
                        depth_or_array_layers: 1,
                    },
                );
            }
        }
        gpu.queue.submit(Some(encoder.finish()));
        if !read_back {
            gpu.wait()?;
            return Ok(None);
        }
        let (tx, rx) = std::sync::mpsc::channel();
        for (i, buf) in self.readback.iter().enumerate() {
            let tx = tx.clone();
            buf.slice(..).map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send((i, r));
            });
        }
        drop(tx);
        gpu.wait()?;
        for _ in 0..2 {
            match rx.recv() {
                Ok((_, Ok(()))) => {}
                Ok((_, Err(e))) => return Err(RenderError::Readback(e)),
                Err(_) => return Err(RenderError::ReadbackLost),
            }
        }
        let row = w as usize * 4;
        let mut eyes = [Vec::new(), Vec::new()];
        for (i, eye) in eyes.iter_mut().enumerate() {
            let data = self.readback[i]
                .slice(..)
                .get_mapped_range()
                .map_err(RenderError::ReadbackView)?;
            eye.reserve_exact(row * h as usize);
            for y in 0..h as usize {
                let start = y * self.padded_row as usize;
                eye.extend_from_slice(&data[start..start + row]);
            }
            drop(data);
            self.readback[i].unmap();
        }
        Ok(Some(HmdFrame {
            width: w,
            height: h,
            eyes,
        }))
    }
}
