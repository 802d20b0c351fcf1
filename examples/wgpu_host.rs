//! A host application that embeds duethoi on its own wgpu device, as a game engine would.
//!
//! The host creates the instance, adapter, device and queue itself (asking for at least what
//! the engine needs), hands clones of the device and queue to `GpuBackend::from_wgpu`, loads
//! the shipped model and generates one motion. Then it skins the motion's hands on the GPU
//! (`Model::skinned_hands`) and draws one frame with a render pipeline of its own whose vertex
//! shader reads the engine's vertex tensor (`tensors.vertices_m.buffer()`) as a storage buffer:
//! the skinned vertices never come back to the CPU. The object, posed for that frame from the
//! motion's object track, is uploaded from the CPU and drawn in the same pass. The picture is
//! rendered offscreen, copied to a buffer, read back and written as a PNG.
//!
//! ```text
//! cargo run --release --example wgpu_host -- -o host.png
//! cargo run --release --example wgpu_host -- --steps 50 --frame 40 --size 1280x960 -o host.png
//! ```

use std::error::Error;
use std::path::PathBuf;
use std::time::Instant;

use clap::Parser;
use duethoi::diffusion::Sampler;
use duethoi::hand::Side;
use duethoi::object::{library, PartId};
use duethoi::pipeline::{Model, ModelFiles, Request};
use duethoi::GpuBackend;
use glam::{Mat4, Vec3};
use wgpu::util::DeviceExt;

type AnyResult<T> = Result<T, Box<dyn Error>>;

/// Generates a motion on a host-made wgpu device and renders one frame of it with the host's
/// own pipeline, straight from the engine's skinned-vertex buffer.
#[derive(Parser)]
struct Args {
    /// A built-in object (`duethoi objects` lists them).
    #[arg(long, default_value = "laptop")]
    object: String,
    /// The instruction.
    #[arg(long, default_value = "open the laptop with both hands")]
    text: String,
    /// The request's seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// DDIM steps (few are enough to see the pipeline work; 50 is the engine's default).
    #[arg(long, default_value_t = 10)]
    steps: usize,
    /// The frame to draw (default: the middle one).
    #[arg(long)]
    frame: Option<usize>,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "640x480", value_parser = parse_size)]
    size: (u32, u32),
    /// The weights folder (default: `$DUETHOI_WEIGHTS` or the checkout's `weights/`).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// The PNG to write.
    #[arg(short, long, default_value = "wgpu_host.png")]
    out: PathBuf,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT"))?;
    let parse = |v: &str| v.trim().parse::<u32>().map_err(|e| format!("{v:?} in {s:?}: {e}"));
    let (w, h) = (parse(w)?, parse(h)?);
    if !(1..=8192).contains(&w) || !(1..=8192).contains(&h) {
        return Err(format!("{s:?}: each side must lie in 1..=8192"));
    }
    Ok((w, h))
}

const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
const SAMPLES: u32 = 4;

/// Linear RGB of the drawn things.
const RIGHT_HAND: [f32; 3] = [0.90, 0.55, 0.40];
const LEFT_HAND: [f32; 3] = [0.80, 0.45, 0.32];
const OBJECT_BASE: [f32; 3] = [0.15, 0.32, 0.80];
const OBJECT_MOVING: [f32; 3] = [0.25, 0.50, 0.95];
const TABLE: [f32; 3] = [0.55, 0.55, 0.55];
const BACKGROUND: wgpu::Color = wgpu::Color { r: 0.95, g: 0.95, b: 0.95, a: 1.0 };

/// The host's shader: `vs_hand` pulls skinned vertices out of the engine's tensor, `vs_mesh`
/// takes ordinary vertex buffers (object and table), and one fragment shader lights both with
/// normals from screen-space derivatives.
const SHADER: &str = r#"
struct Scene {
    clip_from_world: mat4x4<f32>,
    eye: vec4<f32>,
    // x: float offset of the drawn frame in the vertex tensor, y: vertices per hand.
    hand: vec4<u32>,
    hand_colors: array<vec4<f32>, 2>,
};

@group(0) @binding(0) var<uniform> scene: Scene;
// The engine's `vertices_m` tensor: [frames, hands, V, 3] row-major f32.
@group(0) @binding(1) var<storage, read> hand_vertices: array<f32>;

struct Varyings {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) color: vec3<f32>,
};

@vertex
fn vs_hand(@builtin(vertex_index) vertex: u32, @builtin(instance_index) hand: u32) -> Varyings {
    // One instance per hand; the index buffer holds vertex numbers within one hand.
    let i = scene.hand.x + 3u * (hand * scene.hand.y + vertex);
    let p = vec3<f32>(hand_vertices[i], hand_vertices[i + 1u], hand_vertices[i + 2u]);
    var out: Varyings;
    out.clip = scene.clip_from_world * vec4<f32>(p, 1.0);
    out.world = p;
    out.color = scene.hand_colors[hand].rgb;
    return out;
}

@vertex
fn vs_mesh(@location(0) p: vec3<f32>, @location(1) color: vec3<f32>) -> Varyings {
    var out: Varyings;
    out.clip = scene.clip_from_world * vec4<f32>(p, 1.0);
    out.world = p;
    out.color = color;
    return out;
}

@fragment
fn fs_main(in: Varyings) -> @location(0) vec4<f32> {
    var n = normalize(cross(dpdx(in.world), dpdy(in.world)));
    let to_eye = normalize(scene.eye.xyz - in.world);
    if dot(n, to_eye) < 0.0 {
        n = -n;
    }
    let top = normalize(vec3<f32>(0.3, 1.0, 0.2));
    let shade = 0.25 + 0.55 * max(dot(n, to_eye), 0.0) + 0.3 * max(dot(n, top), 0.0);
    return vec4<f32>(min(in.color * shade, vec3<f32>(1.0)), 1.0);
}
"#;

/// The uniform block of [`SHADER`].
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct SceneUniform {
    clip_from_world: [[f32; 4]; 4],
    eye: [f32; 4],
    hand: [u32; 4],
    hand_colors: [[f32; 4]; 2],
}

/// One vertex of the object and table meshes.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct MeshVertex {
    position: [f32; 3],
    color: [f32; 3],
}

fn main() -> AnyResult<()> {
    let args = Args::parse();
    let (width, height) = args.size;
    let total = Instant::now();

    // 1. The host's own device, meeting the engine's requirements.
    let (device, queue, adapter_info) = pollster::block_on(host_device())?;
    println!(
        "adapter: {} ({:?}, {:?}, driver {})",
        adapter_info.name, adapter_info.backend, adapter_info.device_type, adapter_info.driver
    );
    let backend = GpuBackend::from_wgpu(device.clone(), queue.clone())?;

    // 2. The engine on that device: the shipped model, one request.
    let started = Instant::now();
    let files = args.weights.as_deref().map(ModelFiles::in_dir).unwrap_or_default();
    let model = Model::load(&backend, &files)?;
    let object = library::builtin(&args.object)?;
    println!(
        "model '{}' loaded from {} in {:.2} s",
        model.config().name,
        files.model.display(),
        secs(started)
    );
    let frames = model.config().frames;
    let frame = args.frame.unwrap_or(frames / 2);
    if frame >= frames {
        return Err(format!("--frame {frame}: the model generates frames 0..{frames}").into());
    }
    let mut request = Request::builtin(&args.object, args.text.as_str());
    request.seed = args.seed;
    request.sampler = Sampler::Ddim { steps: args.steps };
    let started = Instant::now();
    let motion = model.generate(&backend, &[request])?.remove(0);
    println!(
        "generated {} frames at {} fps of '{}' on '{}' (seed {}, {} DDIM steps) in {:.2} s",
        motion.frames(),
        motion.fps,
        motion.text,
        object.name(),
        motion.seed,
        args.steps,
        secs(started)
    );

    // 3. The hands skinned on the GPU. `skinned_hands` submits its dispatches to the shared
    // queue without waiting, so our pass, submitted after, reads the finished vertices.
    let started = Instant::now();
    let skinned = model.skinned_hands(&backend, &motion)?;
    let vertices = &skinned.tensors.vertices_m;
    let &[frames, hands, per_hand, 3] = vertices.shape() else {
        return Err(format!("unexpected vertex tensor shape {:?}", vertices.shape()).into());
    };
    println!(
        "skinned {hands} hand(s) × {frames} frames × {per_hand} vertices on the GPU in {:.2} s \
         (a {} byte storage buffer, not read back)",
        secs(started),
        vertices.buffer().size()
    );

    // 4. The host's frame: camera, meshes, pipelines, one pass, read-back.
    let started = Instant::now();
    let camera = Camera::framing(&motion, &object, frame, width as f32 / height as f32);
    let clip_from_world = camera.clip_from_world();
    let mut colors = [[0.0; 4]; 2];
    for (slot, side) in skinned.sides.iter().enumerate() {
        let rgb = if *side == Side::Left { LEFT_HAND } else { RIGHT_HAND };
        colors[slot] = [rgb[0], rgb[1], rgb[2], 1.0];
    }
    let uniform = SceneUniform {
        clip_from_world: clip_from_world.to_cols_array_2d(),
        eye: camera.eye.extend(1.0).to_array(),
        hand: [(frame * hands * per_hand * 3) as u32, per_hand as u32, 0, 0],
        hand_colors: colors,
    };
    // Faces per hand from the rig of its side (the left rig's winding is mirrored), one after
    // the other; each hand is drawn as its own instance over its range.
    let mut indices: Vec<u32> = Vec::new();
    let mut ranges = Vec::new();
    for side in &skinned.sides {
        let start = indices.len() as u32;
        indices.extend(model.hand_model().rig(*side).faces().iter().flatten());
        ranges.push(start..indices.len() as u32);
    }
    let mut mesh: Vec<MeshVertex> = table_vertices(&camera);
    for (id, part) in object.posed_meshes(&motion.object_states[frame]) {
        let color = if id == PartId::Moving { OBJECT_MOVING } else { OBJECT_BASE };
        mesh.extend(
            part.faces
                .iter()
                .flatten()
                .map(|&v| MeshVertex { position: part.positions[v as usize].to_array(), color }),
        );
    }
    // `skinned` stays alive until the pass has run: a dropped tensor's buffer goes back to the
    // engine's pool, and the engine's next op may write it.
    let renderer = Renderer::new(&device, vertices.buffer(), &uniform, &indices, &mesh);
    let rgba = renderer.render(&device, &queue, width, height, &ranges, mesh.len() as u32)?;
    write_png(&args.out, width, height, &rgba)?;
    println!(
        "rendered frame {frame} ({}×{}, {} hand triangles, {} object triangles) and read it back in {:.2} s",
        width,
        height,
        indices.len() / 3,
        (mesh.len() - 6) / 3,
        secs(started)
    );
    println!("wrote {} ({:.2} s in all)", args.out.display(), secs(total));
    Ok(())
}

fn secs(t: Instant) -> f64 {
    t.elapsed().as_secs_f64()
}

/// The device a host would make: any adapter, with the engine's features and the limits it
/// asks of that adapter (`GpuBackend::limits_for`: storage sizes raised to the adapter's).
async fn host_device() -> AnyResult<(wgpu::Device, wgpu::Queue, wgpu::AdapterInfo)> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = instance
        .request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        })
        .await
        .map_err(|e| format!("no wgpu adapter: {e}"))?;
    let limits = GpuBackend::limits_for(&adapter)?;
    let (device, queue) = adapter
        .request_device(&wgpu::DeviceDescriptor {
            label: Some("wgpu_host"),
            required_features: GpuBackend::required_features(),
            required_limits: limits,
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        })
        .await?;
    Ok((device, queue, adapter.get_info()))
}

/// A perspective camera that looks at the object (over its whole track, with room around it
/// for the hands that hold it) and at the drawn frame's hands, from the front right and above.
struct Camera {
    eye: Vec3,
    target: Vec3,
    fov_y: f32,
    aspect: f32,
    /// The box looked at, for the table.
    lo: Vec3,
    hi: Vec3,
}

impl Camera {
    fn framing(
        motion: &duethoi::pipeline::Motion,
        object: &duethoi::object::ArticulatedObject,
        frame: usize,
        aspect: f32,
    ) -> Self {
        let range = object.joint_range();
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for state in &motion.object_states {
            for gamma in [range.min, range.max] {
                let state = duethoi::object::ObjectState { articulation: gamma, ..*state };
                for (_, m) in object.posed_meshes(&state) {
                    let (a, b) = m.bounds();
                    (lo, hi) = (lo.min(a), hi.max(b));
                }
            }
        }
        (lo, hi) = (lo - Vec3::new(0.05, 0.0, 0.05), hi + Vec3::new(0.05, 0.05, 0.05));
        for hand in [&motion.left, &motion.right].into_iter().flatten() {
            // The joints lie inside the skin: a margin for the fingers and the palm.
            let joints = hand.joints_m.as_ref().map_or(&[][..], |j| &j[frame][..]);
            for p in joints.iter().chain([&hand.wrist_m[frame]]) {
                (lo, hi) = (lo.min(*p - 0.03), hi.max(*p + 0.03));
            }
        }
        lo.y = lo.y.max(0.0);
        let fov_y = 30f32.to_radians();
        let (azimuth, elevation) = (25f32.to_radians(), 30f32.to_radians());
        let target = (lo + hi) * 0.5;
        let back =
            Vec3::new(elevation.cos() * azimuth.sin(), elevation.sin(), elevation.cos() * azimuth.cos());
        let right = Vec3::Y.cross(back).normalize();
        let up = back.cross(right);
        // The nearest distance along `back` at which every corner of the box is in view.
        let (tan_y, tan_x) = ((fov_y * 0.5).tan(), (fov_y * 0.5).tan() * aspect);
        let distance = (0..8)
            .map(|i| {
                let corner = Vec3::select(glam::BVec3::new(i & 1 != 0, i & 2 != 0, i & 4 != 0), hi, lo);
                let q = corner - target;
                q.dot(back) + (q.dot(right).abs() / tan_x).max(q.dot(up).abs() / tan_y)
            })
            .fold(0.1, f32::max);
        Self { eye: target + back * distance, target, fov_y, aspect, lo, hi }
    }

    fn clip_from_world(&self) -> Mat4 {
        let view = glam::camera::rh::view::look_at_mat4(self.eye, self.target, Vec3::Y);
        // Depth 0..1, as wgpu wants.
        let proj = glam::camera::rh::proj::directx::perspective(self.fov_y, self.aspect, 0.01, 20.0);
        proj * view
    }
}

/// A table top at `y = 0`, under the camera's box, two triangles facing up.
fn table_vertices(camera: &Camera) -> Vec<MeshVertex> {
    let centre = (camera.lo + camera.hi) * 0.5;
    let half = (camera.hi - camera.lo).max_element().max(0.3) * 1.5;
    let (x0, x1, z0, z1) = (centre.x - half, centre.x + half, centre.z - half, centre.z + half);
    let y = -0.001;
    let corner = |x: f32, z: f32| MeshVertex { position: [x, y, z], color: TABLE };
    vec![corner(x0, z0), corner(x0, z1), corner(x1, z1), corner(x0, z0), corner(x1, z1), corner(x1, z0)]
}

/// The host's GPU objects for one picture.
struct Renderer {
    bind_group: wgpu::BindGroup,
    hand_pipeline: wgpu::RenderPipeline,
    mesh_pipeline: wgpu::RenderPipeline,
    indices: wgpu::Buffer,
    mesh: wgpu::Buffer,
}

impl Renderer {
    fn new(
        device: &wgpu::Device,
        hand_vertices: &wgpu::Buffer,
        uniform: &SceneUniform,
        indices: &[u32],
        mesh: &[MeshVertex],
    ) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("wgpu_host.shader"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("wgpu_host.scene"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::VERTEX,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: true },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
            ],
        });
        let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("wgpu_host.uniform"),
            contents: bytemuck::bytes_of(uniform),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("wgpu_host.scene"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: uniform.as_entire_binding() },
                // The engine's buffer, bound as it is.
                wgpu::BindGroupEntry { binding: 1, resource: hand_vertices.as_entire_binding() },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("wgpu_host"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let mesh_attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
        let mesh_buffers = [Some(wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<MeshVertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &mesh_attributes,
        })];
        let pipeline = |entry: &str, buffers: &[Option<wgpu::VertexBufferLayout>]| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    buffers,
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    front_face: wgpu::FrontFace::Ccw,
                    // Both the rig's faces and the object's shells point outward.
                    cull_mode: Some(wgpu::Face::Back),
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: wgpu::MultisampleState { count: SAMPLES, ..Default::default() },
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &[Some(COLOR_FORMAT.into())],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let hand_pipeline = pipeline("vs_hand", &[]);
        let mesh_pipeline = pipeline("vs_mesh", &mesh_buffers);
        let indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("wgpu_host.hand-faces"),
            contents: bytemuck::cast_slice(indices),
            usage: wgpu::BufferUsages::INDEX,
        });
        let mesh = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("wgpu_host.object"),
            contents: bytemuck::cast_slice(mesh),
            usage: wgpu::BufferUsages::VERTEX,
        });
        Self { bind_group, hand_pipeline, mesh_pipeline, indices, mesh }
    }

    /// Draws the table and object, then each hand (an instance over its face range), into a
    /// multisampled target resolved to `width × height` RGBA8 (sRGB), and reads it back.
    fn render(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        width: u32,
        height: u32,
        hand_ranges: &[std::ops::Range<u32>],
        mesh_vertices: u32,
    ) -> AnyResult<Vec<u8>> {
        let size = wgpu::Extent3d { width, height, depth_or_array_layers: 1 };
        let texture = |label, format, samples, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: samples,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let attachment = wgpu::TextureUsages::RENDER_ATTACHMENT;
        let msaa = texture("wgpu_host.msaa", COLOR_FORMAT, SAMPLES, attachment);
        let depth = texture("wgpu_host.depth", DEPTH_FORMAT, SAMPLES, attachment);
        let target = texture("wgpu_host.target", COLOR_FORMAT, 1, attachment | wgpu::TextureUsages::COPY_SRC);
        let (msaa_view, depth_view, target_view) = (
            msaa.create_view(&Default::default()),
            depth.create_view(&Default::default()),
            target.create_view(&Default::default()),
        );
        let mut encoder =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("wgpu_host") });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("wgpu_host.frame"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &msaa_view,
                    depth_slice: None,
                    resolve_target: Some(&target_view),
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(BACKGROUND),
                        store: wgpu::StoreOp::Discard,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.set_pipeline(&self.mesh_pipeline);
            pass.set_vertex_buffer(0, self.mesh.slice(..));
            pass.draw(0..mesh_vertices, 0..1);
            pass.set_pipeline(&self.hand_pipeline);
            pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
            for (hand, range) in hand_ranges.iter().enumerate() {
                let hand = hand as u32;
                pass.draw_indexed(range.clone(), 0, hand..hand + 1);
            }
        }
        // Rows of the copy are padded to wgpu's alignment.
        let row = width * 4;
        let padded = row.div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("wgpu_host.readback"),
            size: u64::from(padded) * u64::from(height),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &target,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(padded),
                    rows_per_image: Some(height),
                },
            },
            size,
        );
        queue.submit([encoder.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        readback.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        device.poll(wgpu::PollType::wait_indefinitely())?;
        rx.recv()??;
        let mut rgba = Vec::with_capacity((row * height) as usize);
        {
            let mapped = readback.slice(..).get_mapped_range()?;
            for y in 0..height as usize {
                let start = y * padded as usize;
                rgba.extend_from_slice(&mapped[start..start + row as usize]);
            }
        }
        readback.unmap();
        Ok(rgba)
    }
}

fn write_png(path: &std::path::Path, width: u32, height: u32, rgba: &[u8]) -> AnyResult<()> {
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut encoder = png::Encoder::new(file, width, height);
    encoder.set_color(png::ColorType::Rgba);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(rgba)?;
    writer.finish()?;
    Ok(())
}
