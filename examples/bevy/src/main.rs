//! duethoi embedded in a Bevy app.
//!
//! The engine borrows Bevy's own render device and queue (`RenderDevice::wgpu_device` and
//! `RenderQueue`, handed to `GpuBackend::from_wgpu`), so generation and the MANO skinning run
//! on the GPU Bevy renders with. A worker thread owns the engine: it loads the shipped model,
//! generates a motion for each prompt, skins the hands on the device (`Model::skinned_hands`)
//! and copies the skinned frames once into the hand meshes' vertex data; the app plays the
//! motion on those skinned hand meshes and the object's parts (posed per frame by their
//! transforms) in a lit scene with an orbit camera.
//!
//! Windowed (the default): type an instruction and press Enter to generate; ←/→ choose the
//! object, ↑/↓ the seed (the arrow keys); drag with the left mouse button to orbit, scroll to zoom; Escape quits.
//!
//! ```text
//! cd examples/bevy && cargo run --release
//! cd examples/bevy && cargo run --release -- --object scissors --text "cut with the scissors"
//! ```
//!
//! Headless (`--screenshot PATH`): no window; the camera renders into an image, and once the
//! motion has played to `--frame` the app writes that picture and exits. The smoke test
//! `tests/bevy.rs` of the core crate runs it so on lavapipe.

use std::path::PathBuf;
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use bevy::app::ScheduleRunnerPlugin;
use bevy::asset::RenderAssetUsages;
use bevy::camera::RenderTarget;
use bevy::input::keyboard::{Key, KeyboardInput};
use bevy::input::mouse::{AccumulatedMouseMotion, AccumulatedMouseScroll};
use bevy::input::ButtonState;
use bevy::mesh::{Indices, PrimitiveTopology};
use bevy::prelude::*;
use bevy::render::render_resource::TextureFormat;
use bevy::render::renderer::{RenderAdapterInfo, RenderDevice, RenderQueue};
use bevy::render::view::screenshot::{save_to_disk, Screenshot, ScreenshotCaptured};
use bevy::render::RenderPlugin;
use bevy::window::ExitCondition;
use bevy::winit::WinitPlugin;
use clap::Parser;
use duethoi::diffusion::Sampler;
use duethoi::hand::Side;
use duethoi::object::{library, ObjectState, PartId};
use duethoi::pipeline::{Model, ModelFiles, Request};
use duethoi::{Backend, GpuBackend};

/// Generates bimanual hand–object motion on Bevy's render device and plays it.
#[derive(Parser, Resource, Clone, Debug)]
struct Args {
    /// The built-in object to start with (`duethoi objects` lists them).
    #[arg(long, default_value = "laptop")]
    object: String,
    /// The first instruction (default: one made for the object).
    #[arg(long)]
    text: Option<String>,
    /// The first request's seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// DDIM steps per request (50 is the engine's default).
    #[arg(long, default_value_t = 50)]
    steps: usize,
    /// The weights folder (default: `$DUETHOI_WEIGHTS` or the checkout's `weights/`).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Headless: render into an image, write it here once the motion is at `--frame`, exit.
    #[arg(long)]
    screenshot: Option<PathBuf>,
    /// The motion frame the headless screenshot shows (default: the middle one).
    #[arg(long)]
    frame: Option<usize>,
    /// The headless image's size, WIDTHxHEIGHT.
    #[arg(long, default_value = "800x600", value_parser = parse_size)]
    size: (u32, u32),
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT"))?;
    let parse = |v: &str| v.trim().parse::<u32>().map_err(|e| format!("{v:?} in {s:?}: {e}"));
    let (w, h) = (parse(w)?, parse(h)?);
    if !(16..=8192).contains(&w) || !(16..=8192).contains(&h) {
        return Err(format!("{s:?}: each side must lie in 16..=8192"));
    }
    Ok((w, h))
}

/// Linear RGB of the scene's things.
const RIGHT_HAND: [f32; 3] = [0.80, 0.42, 0.28];
const LEFT_HAND: [f32; 3] = [0.72, 0.36, 0.24];
const OBJECT_BASE: [f32; 3] = [0.06, 0.16, 0.65];
const OBJECT_MOVING: [f32; 3] = [0.12, 0.32, 0.85];
const TABLE: [f32; 3] = [0.35, 0.35, 0.35];
const BACKGROUND: [f32; 3] = [0.80, 0.80, 0.80];

fn main() -> AppExit {
    let args = Args::parse();
    let mut app = App::new();
    let headless = args.screenshot.is_some();
    let plugins = DefaultPlugins.set(RenderPlugin {
        // Every pipeline is ready for the first frame that needs it, so the headless
        // screenshot never shows a scene whose materials are still compiling.
        synchronous_pipeline_compilation: headless,
        ..default()
    });
    if headless {
        app.add_plugins(
            plugins
                .set(WindowPlugin {
                    primary_window: None,
                    exit_condition: ExitCondition::DontExit,
                    ..default()
                })
                .disable::<WinitPlugin>()
                .add(ScheduleRunnerPlugin::run_loop(Duration::from_secs_f64(1.0 / 30.0))),
        );
    } else {
        app.add_plugins(plugins.set(WindowPlugin {
            primary_window: Some(Window { title: "duethoi in Bevy".into(), ..default() }),
            ..default()
        }));
    }
    let prompt = Prompt::new(&args);
    app.insert_resource(ClearColor(Color::linear_rgb(BACKGROUND[0], BACKGROUND[1], BACKGROUND[2])))
        .insert_resource(prompt)
        .insert_resource(args)
        .init_resource::<Player>()
        .add_systems(Startup, setup_scene)
        .add_systems(
            Update,
            (
                start_engine,
                type_prompt,
                receive_motion,
                play_motion,
                orbit_camera,
                show_status,
                capture_headless,
            )
                .chain(),
        );
    app.run()
}

// ---------------------------------------------------------------------------------------------
// The engine on its worker thread.

/// One request to the worker.
#[derive(Clone, Debug)]
struct Job {
    object: String,
    text: String,
    seed: u64,
    steps: usize,
}

/// One object part: its mesh in the part's rest placement and its transform per frame.
struct PartTrack {
    moving: bool,
    positions: Vec<[f32; 3]>,
    faces: Vec<u32>,
    /// Per frame, column-major 4×4: rest placement → the frame's placement.
    transforms: Vec<[f32; 16]>,
}

/// One hand's skinned frames.
struct HandTrack {
    side: Side,
    faces: Vec<u32>,
    /// Per frame, the skinned vertices (metres, world frame).
    frames: Vec<Vec<[f32; 3]>>,
    /// Per frame, the vertices' unit normals.
    normals: Vec<Vec<[f32; 3]>>,
}

/// What the worker sends back for a job.
struct Generated {
    job: Job,
    fps: f32,
    frames: usize,
    hands: Vec<HandTrack>,
    parts: Vec<PartTrack>,
    seconds: f64,
}

enum Report {
    Loaded { seconds: f64, model: String },
    Done(Box<Generated>),
    Failed(String),
}

/// The app's end of the worker's channels.
#[derive(Resource)]
struct Engine {
    jobs: Sender<Job>,
    reports: Mutex<Receiver<Report>>,
}

/// Makes the engine on Bevy's device once the renderer has one (the first update).
fn start_engine(
    mut commands: Commands,
    engine: Option<Res<Engine>>,
    device: Option<Res<RenderDevice>>,
    queue: Option<Res<RenderQueue>>,
    adapter: Option<Res<RenderAdapterInfo>>,
    args: Res<Args>,
    mut prompt: ResMut<Prompt>,
) {
    let (None, Some(device), Some(queue)) = (engine, device, queue) else {
        return;
    };
    if let Some(adapter) = adapter {
        println!(
            "adapter: {} ({:?}, {:?}), Bevy's render device",
            adapter.name, adapter.backend, adapter.device_type
        );
    }
    let device: wgpu::Device = device.wgpu_device().clone();
    let queue: wgpu::Queue = (**queue).clone();
    let (job_tx, job_rx) = channel::<Job>();
    let (report_tx, report_rx) = channel::<Report>();
    let weights = args.weights.clone();
    std::thread::Builder::new()
        .name("duethoi".into())
        .spawn(move || worker(device, queue, weights, job_rx, report_tx))
        .expect("the engine's thread starts");
    // The first request goes in at once; the worker takes it after loading.
    job_tx.send(prompt.job()).ok();
    prompt.status = Status::Loading;
    commands.insert_resource(Engine { jobs: job_tx, reports: Mutex::new(report_rx) });
}

fn worker(
    device: wgpu::Device,
    queue: wgpu::Queue,
    weights: Option<PathBuf>,
    jobs: Receiver<Job>,
    reports: Sender<Report>,
) {
    let started = Instant::now();
    let loaded = GpuBackend::from_wgpu(device, queue).and_then(|backend| {
        let files = weights.as_deref().map(ModelFiles::in_dir).unwrap_or_default();
        Model::load(&backend, &files).map(|model| (backend, model))
    });
    let (backend, model) = match loaded {
        Ok(loaded) => loaded,
        Err(e) => {
            reports.send(Report::Failed(format!("loading the model: {e}"))).ok();
            return;
        }
    };
    let seconds = started.elapsed().as_secs_f64();
    reports.send(Report::Loaded { seconds, model: model.config().name.clone() }).ok();
    for job in jobs {
        let report = match generate(&backend, &model, &job) {
            Ok(generated) => Report::Done(Box::new(generated)),
            Err(e) => Report::Failed(format!("{:?} on {}: {e}", job.text, job.object)),
        };
        if reports.send(report).is_err() {
            return;
        }
    }
}

/// Generates `job` on Bevy's device and skins its hands there; the skinned frames come back in
/// one read-back per motion (nothing is read inside the sampling loop or between stages).
fn generate(
    backend: &GpuBackend,
    model: &Model<GpuBackend>,
    job: &Job,
) -> Result<Generated, Box<dyn std::error::Error>> {
    let started = Instant::now();
    let object = library::builtin(&job.object)?;
    let mut request = Request::builtin(&job.object, job.text.as_str());
    request.seed = job.seed;
    request.sampler = Sampler::Ddim { steps: job.steps };
    let motion = model.generate(backend, &[request])?.remove(0);
    let skinned = model.skinned_hands(backend, &motion)?;
    let vertices = backend.to_host(&skinned.tensors.vertices_m)?;
    let &[frames, hand_count, per_hand, 3] = vertices.shape() else {
        return Err(format!("unexpected skinned vertex shape {:?}", vertices.shape()).into());
    };
    let data = vertices.data();
    let hands: Vec<HandTrack> = skinned
        .sides
        .iter()
        .enumerate()
        .map(|(h, &side)| {
            let faces: Vec<u32> = model.hand_model().rig(side).faces().iter().flatten().copied().collect();
            let frames: Vec<Vec<[f32; 3]>> = (0..frames)
                .map(|f| {
                    let start = (f * hand_count + h) * per_hand * 3;
                    data[start..start + per_hand * 3].chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
                })
                .collect();
            let normals = frames.iter().map(|p| vertex_normals(p, &faces)).collect();
            HandTrack { side, faces, frames, normals }
        })
        .collect();
    let rest = ObjectState::at_rest(object.joint_range().min);
    let mut parts = Vec::new();
    for (id, _) in object.parts() {
        let Some(mesh) = object.posed_mesh(id, &rest) else { continue };
        let from_rest = object.part_transform(id, &rest).inverse();
        parts.push(PartTrack {
            moving: id == PartId::Moving,
            positions: mesh.positions.iter().map(|p| p.to_array()).collect(),
            faces: mesh.faces.iter().flatten().copied().collect(),
            transforms: motion
                .object_states
                .iter()
                .map(|state| glam::Mat4::from(object.part_transform(id, state) * from_rest).to_cols_array())
                .collect(),
        });
    }
    Ok(Generated {
        job: job.clone(),
        fps: motion.fps,
        frames,
        hands,
        parts,
        seconds: started.elapsed().as_secs_f64(),
    })
}

// ---------------------------------------------------------------------------------------------
// The prompt and the status line.

enum Status {
    Starting,
    Loading,
    Generating(Instant),
    Playing { seconds: f64 },
    Failed(String),
}

#[derive(Resource)]
struct Prompt {
    objects: Vec<&'static str>,
    object: usize,
    text: String,
    seed: u64,
    steps: usize,
    status: Status,
    model: String,
}

impl Prompt {
    fn new(args: &Args) -> Self {
        let objects = library::builtin_names();
        let object = objects.iter().position(|n| *n == args.object).unwrap_or_else(|| {
            eprintln!(
                "error: --object {:?} is not a built-in object; they are {}",
                args.object,
                objects.join(", ")
            );
            std::process::exit(2);
        });
        let text = args.text.clone().unwrap_or_else(|| default_text(objects[object]));
        Self {
            objects,
            object,
            text,
            seed: args.seed,
            steps: args.steps,
            status: Status::Starting,
            model: String::new(),
        }
    }

    fn job(&self) -> Job {
        Job {
            object: self.objects[self.object].to_string(),
            text: self.text.clone(),
            seed: self.seed,
            steps: self.steps,
        }
    }
}

/// An instruction for `object`: opening for an articulated one, lifting for a rigid one.
fn default_text(object: &str) -> String {
    let articulated =
        library::builtin(object).map(|o| o.joint_range().max > o.joint_range().min).unwrap_or(false);
    let verb = if articulated { "open" } else { "lift" };
    format!("{verb} the {} with both hands", object.replace('_', " "))
}

/// Typing edits the instruction, Enter generates, ←/→ change the object, ↑/↓ the seed.
fn type_prompt(
    mut keys: MessageReader<KeyboardInput>,
    mut prompt: ResMut<Prompt>,
    engine: Option<Res<Engine>>,
    mut exit: MessageWriter<AppExit>,
) {
    for key in keys.read() {
        if key.state != ButtonState::Pressed {
            continue;
        }
        match &key.logical_key {
            Key::Enter => {
                if let Some(engine) = &engine {
                    if !matches!(prompt.status, Status::Loading | Status::Generating(_)) {
                        engine.jobs.send(prompt.job()).ok();
                        prompt.status = Status::Generating(Instant::now());
                    }
                }
            }
            Key::Backspace => {
                prompt.text.pop();
            }
            Key::Space => prompt.text.push(' '),
            Key::ArrowLeft | Key::ArrowRight => {
                let n = prompt.objects.len();
                prompt.object = if key.logical_key == Key::ArrowLeft {
                    (prompt.object + n - 1) % n
                } else {
                    (prompt.object + 1) % n
                };
                prompt.text = default_text(prompt.objects[prompt.object]);
            }
            Key::ArrowUp => prompt.seed += 1,
            Key::ArrowDown => prompt.seed = prompt.seed.saturating_sub(1),
            Key::Escape => {
                exit.write(AppExit::Success);
            }
            Key::Character(s) if prompt.text.len() < 200 => prompt.text.push_str(s),
            _ => {}
        }
    }
}

#[derive(Component)]
struct StatusText;

fn show_status(prompt: Res<Prompt>, player: Res<Player>, mut text: Query<&mut Text, With<StatusText>>) {
    let Ok(mut text) = text.single_mut() else { return };
    let status = match &prompt.status {
        Status::Starting => "waiting for the render device…".to_string(),
        Status::Loading => "loading the model…".to_string(),
        Status::Generating(t) => format!("generating… {:.1} s", t.elapsed().as_secs_f64()),
        Status::Playing { seconds } => match &player.motion {
            Some(m) => format!(
                "frame {:>2} of {} of seed {}, generated by {} in {:.2} s",
                player.frame, m.frames, m.job.seed, prompt.model, seconds,
            ),
            None => String::new(),
        },
        Status::Failed(e) => format!("error: {e}"),
    };
    let line = format!(
        "Left/Right: object ({})   Up/Down: seed ({})   Enter: generate\n> {}_\n{}",
        prompt.objects[prompt.object], prompt.seed, prompt.text, status
    );
    if text.0 != line {
        text.0 = line;
    }
}

// ---------------------------------------------------------------------------------------------
// The scene and the playback.

/// The playing motion and the scene entities that show it.
#[derive(Resource, Default)]
struct Player {
    motion: Option<Box<Generated>>,
    hands: Vec<(Entity, Handle<Mesh>)>,
    parts: Vec<Entity>,
    frame: usize,
    clock: f32,
    /// Updates since the motion arrived (the headless capture waits for the meshes' upload).
    updates: u32,
}

#[derive(Component)]
struct Orbit {
    target: Vec3,
    yaw: f32,
    pitch: f32,
    distance: f32,
}

impl Orbit {
    /// Looks at the middle of the object in `motion`'s first frame, from far enough to see it
    /// and the hands around it.
    fn frame(&mut self, motion: &Generated) {
        let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        for part in &motion.parts {
            let placed = Mat4::from_cols_array(&part.transforms[0]);
            for p in &part.positions {
                let q = placed.transform_point3(Vec3::from(*p));
                (lo, hi) = (lo.min(q), hi.max(q));
            }
        }
        if lo.is_finite() && hi.is_finite() {
            self.target = (lo + hi) / 2.0;
            self.distance = (2.0 * (hi - lo).length()).clamp(0.45, 3.0);
        }
    }

    fn transform(&self) -> Transform {
        let dir =
            Vec3::new(self.pitch.cos() * self.yaw.sin(), self.pitch.sin(), self.pitch.cos() * self.yaw.cos());
        Transform::from_translation(self.target + dir * self.distance).looking_at(self.target, Vec3::Y)
    }
}

fn setup_scene(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    mut images: ResMut<Assets<Image>>,
    args: Res<Args>,
) {
    let orbit = Orbit { target: Vec3::new(0.0, 0.12, 0.0), yaw: 0.6, pitch: 0.55, distance: 0.85 };
    let transform = orbit.transform();
    let mut camera = commands.spawn((Camera3d::default(), transform, orbit));
    if args.screenshot.is_some() {
        let (w, h) = args.size;
        let mut image = Image::new_target_texture(w, h, TextureFormat::Rgba8UnormSrgb, None);
        image.asset_usage = RenderAssetUsages::RENDER_WORLD;
        let target: RenderTarget = images.add(image).into();
        camera.insert(target);
    }
    let camera = camera.id();
    commands.spawn((
        Mesh3d(meshes.add(Plane3d::default().mesh().size(1.6, 1.6))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: Color::linear_rgb(TABLE[0], TABLE[1], TABLE[2]),
            perceptual_roughness: 0.9,
            ..default()
        })),
        Transform::from_xyz(0.0, -0.001, 0.0),
    ));
    commands.spawn((
        DirectionalLight { illuminance: 9_000.0, shadow_maps_enabled: true, ..default() },
        Transform::from_xyz(0.6, 1.5, 0.9).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.spawn((
        DirectionalLight { illuminance: 3_000.0, ..default() },
        Transform::from_xyz(-0.8, 0.6, -0.5).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.spawn((
        Text::new(""),
        TextFont { font_size: FontSize::Px(13.0), ..default() },
        TextColor(Color::srgb(0.08, 0.08, 0.08)),
        Node { position_type: PositionType::Absolute, top: px(8.0), left: px(10.0), ..default() },
        UiTargetCamera(camera),
        StatusText,
    ));
}

fn color([r, g, b]: [f32; 3]) -> Color {
    Color::linear_rgb(r, g, b)
}

/// Unit vertex normals of a closed outward mesh: the area-weighted sum of the faces' normals
/// around each vertex.
fn vertex_normals(positions: &[[f32; 3]], faces: &[u32]) -> Vec<[f32; 3]> {
    let mut sums = vec![Vec3::ZERO; positions.len()];
    for f in faces.chunks_exact(3) {
        let [a, b, c] = [f[0], f[1], f[2]].map(|i| Vec3::from(positions[i as usize]));
        let n = (b - a).cross(c - a);
        for &i in f {
            sums[i as usize] += n;
        }
    }
    sums.iter().map(|n| n.normalize_or(Vec3::Y).to_array()).collect()
}

fn triangle_mesh(positions: Vec<[f32; 3]>, faces: Vec<u32>) -> Mesh {
    let normals = vertex_normals(&positions, &faces);
    Mesh::new(PrimitiveTopology::TriangleList, RenderAssetUsages::default())
        .with_inserted_attribute(Mesh::ATTRIBUTE_POSITION, positions)
        .with_inserted_attribute(Mesh::ATTRIBUTE_NORMAL, normals)
        .with_inserted_indices(Indices::U32(faces))
}

/// Takes the worker's reports; a new motion replaces the scene's hands and object.
fn receive_motion(
    mut commands: Commands,
    engine: Option<Res<Engine>>,
    mut prompt: ResMut<Prompt>,
    mut player: ResMut<Player>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    mut camera: Query<(&mut Orbit, &mut Transform)>,
) {
    let Some(engine) = engine else { return };
    let reports: Vec<Report> = engine.reports.lock().expect("the report channel").try_iter().collect();
    for report in reports {
        match report {
            Report::Loaded { seconds, model } => {
                println!("model '{model}' loaded on Bevy's device in {seconds:.2} s");
                prompt.model = model;
                prompt.status = Status::Generating(Instant::now());
            }
            Report::Failed(e) => {
                eprintln!("error: {e}");
                prompt.status = Status::Failed(e);
            }
            Report::Done(motion) => {
                println!(
                    "generated {} frames at {} fps of '{}' on '{}' (seed {}, {} DDIM steps) and skinned {} hand(s) on Bevy's device in {:.2} s",
                    motion.frames,
                    motion.fps,
                    motion.job.text,
                    motion.job.object,
                    motion.job.seed,
                    motion.job.steps,
                    motion.hands.len(),
                    motion.seconds
                );
                for (entity, _) in player.hands.drain(..) {
                    commands.entity(entity).despawn();
                }
                for entity in player.parts.drain(..) {
                    commands.entity(entity).despawn();
                }
                for hand in &motion.hands {
                    let rgb = if hand.side == Side::Left { LEFT_HAND } else { RIGHT_HAND };
                    let mesh = meshes.add(triangle_mesh(hand.frames[0].clone(), hand.faces.clone()));
                    let material = materials.add(StandardMaterial {
                        base_color: color(rgb),
                        perceptual_roughness: 0.7,
                        ..default()
                    });
                    let entity = commands
                        .spawn((Mesh3d(mesh.clone()), MeshMaterial3d(material), Transform::IDENTITY))
                        .id();
                    player.hands.push((entity, mesh));
                }
                for part in &motion.parts {
                    let rgb = if part.moving { OBJECT_MOVING } else { OBJECT_BASE };
                    let mesh = meshes.add(triangle_mesh(part.positions.clone(), part.faces.clone()));
                    let material = materials.add(StandardMaterial {
                        base_color: color(rgb),
                        perceptual_roughness: 0.5,
                        ..default()
                    });
                    let transform = Transform::from_matrix(Mat4::from_cols_array(&part.transforms[0]));
                    player
                        .parts
                        .push(commands.spawn((Mesh3d(mesh), MeshMaterial3d(material), transform)).id());
                }
                if let Ok((mut orbit, mut transform)) = camera.single_mut() {
                    orbit.frame(&motion);
                    *transform = orbit.transform();
                }
                prompt.status = Status::Playing { seconds: motion.seconds };
                player.motion = Some(motion);
                player.frame = 0;
                player.clock = 0.0;
                player.updates = 0;
            }
        }
    }
}

/// Moves the hands' vertices and the parts' transforms to the playing frame: real time, looped,
/// in a window; the requested frame when headless.
fn play_motion(
    time: Res<Time>,
    args: Res<Args>,
    mut player: ResMut<Player>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut transforms: Query<&mut Transform, Without<Orbit>>,
) {
    let Some(motion) = player.motion.take() else { return };
    let frame = if args.screenshot.is_some() {
        args.frame.unwrap_or(motion.frames / 2).min(motion.frames - 1)
    } else {
        player.clock = (player.clock + time.delta_secs()) % (motion.frames as f32 / motion.fps);
        ((player.clock * motion.fps) as usize).min(motion.frames - 1)
    };
    player.updates += 1;
    if frame != player.frame || player.updates == 1 {
        for ((_, handle), hand) in player.hands.iter().zip(&motion.hands) {
            if let Some(mut mesh) = meshes.get_mut(handle) {
                mesh.insert_attribute(Mesh::ATTRIBUTE_POSITION, hand.frames[frame].clone());
                mesh.insert_attribute(Mesh::ATTRIBUTE_NORMAL, hand.normals[frame].clone());
            }
        }
        for (&entity, part) in player.parts.iter().zip(&motion.parts) {
            if let Ok(mut t) = transforms.get_mut(entity) {
                *t = Transform::from_matrix(Mat4::from_cols_array(&part.transforms[frame]));
            }
        }
        player.frame = frame;
    }
    player.motion = Some(motion);
}

/// Left-drag orbits, the wheel zooms.
fn orbit_camera(
    buttons: Res<ButtonInput<MouseButton>>,
    motion: Res<AccumulatedMouseMotion>,
    scroll: Res<AccumulatedMouseScroll>,
    mut camera: Query<(&mut Orbit, &mut Transform)>,
) {
    let Ok((mut orbit, mut transform)) = camera.single_mut() else { return };
    let mut moved = false;
    if buttons.pressed(MouseButton::Left) && motion.delta != Vec2::ZERO {
        orbit.yaw -= motion.delta.x * 0.008;
        orbit.pitch = (orbit.pitch + motion.delta.y * 0.008).clamp(-0.2, 1.45);
        moved = true;
    }
    if scroll.delta.y != 0.0 {
        orbit.distance = (orbit.distance * (1.0 - 0.1 * scroll.delta.y.signum())).clamp(0.2, 4.0);
        moved = true;
    }
    if moved {
        *transform = orbit.transform();
    }
}

/// Headless: once the motion has been on screen for a few updates, takes the screenshot; the
/// app exits when it is written.
#[allow(clippy::too_many_arguments)]
fn capture_headless(
    mut commands: Commands,
    args: Res<Args>,
    player: Res<Player>,
    prompt: Res<Prompt>,
    camera: Query<&RenderTarget, With<Camera3d>>,
    mut taken: Local<bool>,
    captured: Option<Res<Captured>>,
    mut exit: MessageWriter<AppExit>,
) {
    let Some(path) = &args.screenshot else { return };
    if let Status::Failed(_) = prompt.status {
        exit.write(AppExit::error());
        return;
    }
    if captured.is_some() {
        // `save_to_disk` wrote the file (or logged why not) when the capture arrived.
        if std::fs::metadata(path).map(|m| m.len() > 0).unwrap_or(false) {
            println!("wrote {} (motion frame {})", path.display(), player.frame);
            exit.write(AppExit::Success);
        } else {
            eprintln!("error: the screenshot was captured but {} was not written", path.display());
            exit.write(AppExit::error());
        }
        return;
    }
    // Meshes added or changed in one update reach the GPU in the next one's extraction.
    if *taken || player.motion.is_none() || player.updates < 4 {
        return;
    }
    let Ok(RenderTarget::Image(target)) = camera.single() else { return };
    *taken = true;
    // A file left by an earlier run must not pass for this one's.
    std::fs::remove_file(path).ok();
    commands
        .spawn(Screenshot::image(target.handle.clone()))
        .observe(save_to_disk(path.clone()))
        .observe(|_: On<ScreenshotCaptured>, mut commands: Commands| commands.insert_resource(Captured));
}

/// Set when the headless screenshot has come back from the GPU.
#[derive(Resource)]
struct Captured;
