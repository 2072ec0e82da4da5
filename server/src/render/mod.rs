//! Headless snapshots of the robot with wgpu: the dashboard's 2D view drawn offscreen, 4× MSAA,
//! read back and encoded as PNG.
//!
//! The device is created once ([`Renderer::new`]) and reused; each render makes its own
//! targets, so renders may run concurrently (the API limits how many). Without a GPU the
//! software Vulkan driver (lavapipe, Debian's mesa-vulkan-drivers) serves; with no adapter at all
//! [`Renderer::new`] says so and the API answers 503.
//!
//! - [`scene`]: what is drawn, and its tessellation into triangles (pure).
//! - `scene.wgsl`: the shaders.

pub mod scene;
pub mod text;

use std::sync::mpsc;

use wgpu::util::DeviceExt;

pub use scene::{Scene, TrailPoint};

/// The largest image side [px].
pub const MAX_SIDE_PX: u32 = 4096;
/// Samples per pixel.
const MSAA: u32 = 4;
const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;

/// Why a snapshot could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// No graphics adapter (no GPU and no software driver).
    #[error(
        "snapshots unavailable: no graphics adapter ({0}); install a GPU driver or mesa-vulkan-drivers (lavapipe)"
    )]
    NoAdapter(String),
    /// The adapter would not give a device.
    #[error("snapshots unavailable: no graphics device ({0})")]
    NoDevice(String),
    /// A size out of range.
    #[error("image size {width}×{height} is out of range: each side 1–{MAX_SIDE_PX} px")]
    Size {
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
    },
    /// Rendering or read-back failed.
    #[error("rendering failed: {0}")]
    Failed(String),
}

/// Check a requested size.
pub fn check_size(width: u32, height: u32) -> Result<(), RenderError> {
    if (1..=MAX_SIDE_PX).contains(&width) && (1..=MAX_SIDE_PX).contains(&height) {
        Ok(())
    } else {
        Err(RenderError::Size { width, height })
    }
}

/// A wgpu device and the snapshot pipeline, made once.
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::RenderPipeline,
    /// Textured quads over the scene: the labels, from the glyph atlas.
    text_pipeline: wgpu::RenderPipeline,
    text_bind_group: wgpu::BindGroup,
    atlas: text::GlyphAtlas,
    adapter: String,
    /// Set by wgpu when the device is lost: every later render fails, and the owner rebuilds.
    lost: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("adapter", &self.adapter)
            .finish()
    }
}

impl Renderer {
    /// Find an adapter (a GPU, else a software driver) and build the pipeline.
    pub fn new() -> Result<Self, RenderError> {
        // Vulkan first (a GPU, or the software driver); GL (through EGL, which probes for a
        // display) only where Vulkan has no adapter.
        let request = |backends: wgpu::Backends| {
            let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
            desc.backends = backends;
            let instance = wgpu::Instance::new(desc);
            pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                ..Default::default()
            }))
        };
        let adapter = request(wgpu::Backends::VULKAN)
            .or_else(|_| request(wgpu::Backends::GL))
            .map_err(|e| RenderError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        if limits.max_texture_dimension_2d < MAX_SIDE_PX {
            return Err(RenderError::NoDevice(format!(
                "{} supports textures up to {} px",
                info.name, limits.max_texture_dimension_2d
            )));
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("trident snapshots"),
            required_limits: wgpu::Limits {
                max_texture_dimension_2d: MAX_SIDE_PX,
                ..wgpu::Limits::downlevel_defaults()
            },
            ..Default::default()
        }))
        .map_err(|e| RenderError::NoDevice(e.to_string()))?;
        let attributes = wgpu::vertex_attr_array![0 => Float32x2, 1 => Float32x4];
        let pipeline = blended_pipeline(
            &device,
            "scene",
            include_str!("scene.wgsl"),
            scene::VERTEX_BYTES,
            &attributes,
        );
        let atlas = text::GlyphAtlas::build();
        let (text_pipeline, text_bind_group) = text_pipeline(&device, &queue, &atlas);
        let lost = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = lost.clone();
        device.set_device_lost_callback(move |_, _| {
            flag.store(true, std::sync::atomic::Ordering::Relaxed);
        });
        Ok(Self {
            device,
            queue,
            pipeline,
            text_pipeline,
            text_bind_group,
            atlas,
            adapter: format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type),
            lost,
        })
    }

    /// Whether wgpu reported the device lost (the renderer must be rebuilt).
    pub fn is_lost(&self) -> bool {
        self.lost.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The adapter in use, for logs.
    pub fn adapter(&self) -> &str {
        &self.adapter
    }

    /// Render `scene` and return its RGBA8 pixels, row by row.
    pub fn render_rgba(
        &self,
        scene: &Scene,
        width: u32,
        height: u32,
    ) -> Result<Vec<u8>, RenderError> {
        check_size(width, height)?;
        if self.is_lost() {
            return Err(RenderError::Failed("the graphics device was lost".into()));
        }
        let vertices = scene::tessellate(scene, width, height);
        let mut bytes = Vec::with_capacity(vertices.len() * scene::VERTEX_BYTES);
        for v in &vertices {
            v.write(&mut bytes);
        }
        // The tessellation is bounded (see scene::MAX_DRAWN_POINTS); this is the last guard
        // before wgpu, which would panic.
        let max = self.device.limits().max_buffer_size;
        if bytes.len() as u64 > max {
            return Err(RenderError::Failed(format!(
                "the scene needs {} bytes of vertices, over the device's {max}",
                bytes.len()
            )));
        }
        let vertex_buffer = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("vertices"),
                contents: &bytes,
                usage: wgpu::BufferUsages::VERTEX,
            });
        let text_vertices = text::layout(
            &self.atlas,
            &scene::labels(scene, width, height),
            width,
            height,
        );
        let mut text_bytes = Vec::with_capacity(text_vertices.len() * text::TEXT_VERTEX_BYTES);
        for v in &text_vertices {
            v.write(&mut text_bytes);
        }
        let text_buffer = (!text_vertices.is_empty()).then(|| {
            self.device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("text vertices"),
                    contents: &text_bytes,
                    usage: wgpu::BufferUsages::VERTEX,
                })
        });
        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let target = |label, samples, usage| {
            self.device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: samples,
                dimension: wgpu::TextureDimension::D2,
                format: FORMAT,
                usage,
                view_formats: &[],
            })
        };
        let msaa = target("msaa", MSAA, wgpu::TextureUsages::RENDER_ATTACHMENT);
        let resolved = target(
            "resolved",
            1,
            wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        );
        let msaa_view = msaa.create_view(&Default::default());
        let resolved_view = resolved.create_view(&Default::default());
        // Read-back rows are padded to 256 bytes.
        let row = 4 * width;
        let padded_row =
            row.div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let readback = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: padded_row as u64 * height as u64,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        let mut encoder = self.device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("scene"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &msaa_view,
                    depth_slice: None,
                    resolve_target: Some(&resolved_view),
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::WHITE),
                        store: wgpu::StoreOp::Discard,
                    },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_vertex_buffer(0, vertex_buffer.slice(..));
            pass.draw(0..vertices.len() as u32, 0..1);
            if let Some(buffer) = &text_buffer {
                pass.set_pipeline(&self.text_pipeline);
                pass.set_bind_group(0, &self.text_bind_group, &[]);
                pass.set_vertex_buffer(0, buffer.slice(..));
                pass.draw(0..text_vertices.len() as u32, 0..1);
            }
        }
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &resolved,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(padded_row),
                    rows_per_image: Some(height),
                },
            },
            size,
        );
        self.queue.submit([encoder.finish()]);
        let (tx, rx) = mpsc::channel();
        readback.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| RenderError::Failed(e.to_string()))?;
        rx.recv()
            .map_err(|e| RenderError::Failed(e.to_string()))?
            .map_err(|e| RenderError::Failed(e.to_string()))?;
        let mapped = readback
            .get_mapped_range(..)
            .map_err(|e| RenderError::Failed(e.to_string()))?;
        let mut pixels = Vec::with_capacity((row * height) as usize);
        for r in 0..height as usize {
            let start = r * padded_row as usize;
            pixels.extend_from_slice(&mapped[start..start + row as usize]);
        }
        drop(mapped);
        readback.unmap();
        Ok(pixels)
    }

    /// Render `scene` as a PNG.
    pub fn render_png(
        &self,
        scene: &Scene,
        width: u32,
        height: u32,
    ) -> Result<Vec<u8>, RenderError> {
        let pixels = self.render_rgba(scene, width, height)?;
        encode_png(&pixels, width, height)
    }
}

/// A pipeline of triangle lists from `wgsl` (entry points `vs_main`, `fs_main`), its vertices
/// `stride` bytes with `attributes`, alpha-blended into the 4× MSAA target.
fn blended_pipeline(
    device: &wgpu::Device,
    label: &str,
    wgsl: &str,
    stride: usize,
    attributes: &[wgpu::VertexAttribute],
) -> wgpu::RenderPipeline {
    let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(wgsl.into()),
    });
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some(label),
        layout: None,
        vertex: wgpu::VertexState {
            module: &shader,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: stride as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes,
            })],
        },
        primitive: wgpu::PrimitiveState::default(),
        depth_stencil: None,
        multisample: wgpu::MultisampleState {
            count: MSAA,
            ..Default::default()
        },
        fragment: Some(wgpu::FragmentState {
            module: &shader,
            entry_point: Some("fs_main"),
            compilation_options: Default::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format: FORMAT,
                blend: Some(wgpu::BlendState::ALPHA_BLENDING),
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask: None,
        cache: None,
    })
}

/// The glyph atlas as a mipmapped R8 texture (levels halved on the CPU, so small text samples a
/// level near its size instead of skipping texels), its sampler, and the pipeline that draws
/// label quads with it.
fn text_pipeline(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    atlas: &text::GlyphAtlas,
) -> (wgpu::RenderPipeline, wgpu::BindGroup) {
    let mut levels = vec![(atlas.width, atlas.height, atlas.pixels.clone())];
    while let Some((w, h, px)) = levels.last().filter(|(w, h, _)| *w > 1 && *h > 1) {
        let (nw, nh) = (w / 2, h / 2);
        let mut next = vec![0u8; (nw * nh) as usize];
        for y in 0..nh {
            for x in 0..nw {
                let at = |dx: u32, dy: u32| px[((2 * y + dy) * w + 2 * x + dx) as usize] as u32;
                next[(y * nw + x) as usize] =
                    ((at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1)) / 4) as u8;
            }
        }
        levels.push((nw, nh, next));
    }
    let texture = device.create_texture(&wgpu::TextureDescriptor {
        label: Some("glyph atlas"),
        size: wgpu::Extent3d {
            width: atlas.width,
            height: atlas.height,
            depth_or_array_layers: 1,
        },
        mip_level_count: levels.len() as u32,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::R8Unorm,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    for (level, (w, h, px)) in levels.iter().enumerate() {
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &texture,
                mip_level: level as u32,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            px,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(*w),
                rows_per_image: Some(*h),
            },
            wgpu::Extent3d {
                width: *w,
                height: *h,
                depth_or_array_layers: 1,
            },
        );
    }
    let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
        label: Some("glyph atlas"),
        mag_filter: wgpu::FilterMode::Linear,
        min_filter: wgpu::FilterMode::Linear,
        mipmap_filter: wgpu::MipmapFilterMode::Linear,
        ..Default::default()
    });
    let attributes = wgpu::vertex_attr_array![0 => Float32x2, 1 => Float32x2, 2 => Float32x4];
    let pipeline = blended_pipeline(
        device,
        "text",
        include_str!("text.wgsl"),
        text::TEXT_VERTEX_BYTES,
        &attributes,
    );
    let view = texture.create_view(&Default::default());
    let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("glyph atlas"),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::TextureView(&view),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: wgpu::BindingResource::Sampler(&sampler),
            },
        ],
    });
    (pipeline, bind_group)
}

/// RGBA8 pixels → PNG bytes.
pub fn encode_png(pixels: &[u8], width: u32, height: u32) -> Result<Vec<u8>, RenderError> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(png::ColorType::Rgba);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_compression(png::Compression::Fast);
        let mut writer = encoder
            .write_header()
            .map_err(|e| RenderError::Failed(e.to_string()))?;
        writer
            .write_image_data(pixels)
            .map_err(|e| RenderError::Failed(e.to_string()))?;
    }
    Ok(out)
}

/// PNG bytes → (width, height, RGBA8 pixels), for tests and golden comparisons.
pub fn decode_png(bytes: &[u8]) -> Result<(u32, u32, Vec<u8>), String> {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().map_err(|e| e.to_string())?;
    let mut buf = vec![0; reader.output_buffer_size().ok_or("image too large")?];
    let info = reader.next_frame(&mut buf).map_err(|e| e.to_string())?;
    if info.color_type != png::ColorType::Rgba || info.bit_depth != png::BitDepth::Eight {
        return Err(format!(
            "expected RGBA8, got {:?} {:?}",
            info.color_type, info.bit_depth
        ));
    }
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, buf))
}
