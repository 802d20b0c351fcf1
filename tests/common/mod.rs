//! Shared test setup: the GPU backend (or a loud skip outside CI), seeded random tensors, and the
//! closeness check every parity test uses.
#![allow(dead_code)]

pub mod synthetic_hand;
pub mod tiny_model;

use std::sync::OnceLock;

use duethoi::{Backend, CpuBackend, GpuBackend, HostTensor};

/// The GPU backend for tests, with its weights in f32 (`GpuBackend::without_f16`), so that it
/// agrees with the CPU reference and PyTorch to f32 rounding; [`gpu_f16`] is the backend as
/// `headless` makes it. In CI (`CI` set) a missing adapter fails the test; elsewhere the
/// test is skipped with a message on stderr.
/// In the re-runs of [`rerun_on_narrower_simd_levels`] it is `None`: those runs repeat the CPU
/// paths, and the GPU tests have run once already in the run that started them.
pub fn gpu() -> Option<&'static GpuBackend> {
    static GPU: OnceLock<Option<GpuBackend>> = OnceLock::new();
    GPU.get_or_init(|| gpu_default().map(|g| g.without_f16())).as_ref()
}

/// The GPU backend as `GpuBackend::headless` makes it, where it stores linear weights in f16
/// (the device has `shader-f16`); `None` where it does not. CI's lavapipe has the feature, so
/// there this fails rather than skip (unless `DUETHOI_GPU_F16=0` turned it off).
pub fn gpu_f16() -> Option<&'static GpuBackend> {
    let g = gpu_default()?;
    if g.uses_f16() {
        return Some(g);
    }
    let lavapipe = g.name().contains("llvmpipe");
    if std::env::var_os("CI").is_some() && lavapipe && std::env::var_os("DUETHOI_GPU_F16").is_none() {
        panic!("CI's lavapipe has shader-f16, but the backend does not use f16 weights");
    }
    eprintln!("*** {} has no shader-f16: the f16 weight tests skip ***", g.name());
    None
}

fn gpu_default() -> Option<&'static GpuBackend> {
    static GPU: OnceLock<Option<GpuBackend>> = OnceLock::new();
    if std::env::var_os(SIMD_RERUN).is_some() {
        return None;
    }
    GPU.get_or_init(|| match GpuBackend::headless() {
        Ok(g) => {
            eprintln!("GPU tests run on {g:?} (f16 weights: {})", g.uses_f16());
            Some(g)
        }
        Err(e) if std::env::var_os("CI").is_some() => {
            panic!("CI must run the GPU tests, but no GPU backend could be created: {e}")
        }
        Err(e) => {
            eprintln!("\n*** SKIPPING GPU TESTS: {e} ***\n*** (install mesa-vulkan-drivers; in CI this fails) ***\n");
            None
        }
    })
    .as_ref()
}

/// Uniform values in `[-scale, scale)` from the engine's counter-based RNG.
pub fn rand_tensor(shape: &[usize], seed: u64, scale: f32) -> HostTensor {
    let n: usize = shape.iter().product();
    let data = (0..n as u64).map(|i| (duethoi::rng::uniform(seed, 0, i) * 2.0 - 1.0) * scale).collect();
    HostTensor::new(shape, data).unwrap()
}

/// A 0/1 mask of `shape` where each element is 0 with probability `p_masked`.
pub fn rand_mask(shape: &[usize], seed: u64, p_masked: f32) -> HostTensor {
    let n: usize = shape.iter().product();
    let data =
        (0..n as u64).map(|i| if duethoi::rng::uniform(seed, 1, i) < p_masked { 0.0 } else { 1.0 }).collect();
    HostTensor::new(shape, data).unwrap()
}

/// A size in `[lo, hi]` drawn from `seed`.
pub fn rand_size(seed: u64, lo: usize, hi: usize) -> usize {
    lo + (duethoi::rng::uniform(seed, 2, 0) * (hi - lo + 1) as f32) as usize
}

/// Asserts `|got - want| <= atol + rtol·|want|` elementwise (NaN only where `want` has NaN).
pub fn assert_close(what: &str, got: &HostTensor, want: &HostTensor, atol: f32, rtol: f32) {
    assert_eq!(got.shape(), want.shape(), "{what}: shapes differ");
    let mut worst = (0.0f32, 0usize);
    for (i, (&g, &w)) in got.data().iter().zip(want.data()).enumerate() {
        if w.is_nan() || g.is_nan() {
            assert!(w.is_nan() && g.is_nan(), "{what}: element {i}: got {g}, want {w}");
            continue;
        }
        let excess = (g - w).abs() - (atol + rtol * w.abs());
        if excess > worst.0 {
            worst = (excess, i);
        }
    }
    let i = worst.1;
    assert!(
        worst.0 <= 0.0,
        "{what}: element {i} of {:?}: got {}, want {} (atol {atol}, rtol {rtol})",
        want.shape(),
        got.data()[i],
        want.data()[i]
    );
}

/// Runs the Khronos glTF validator (`tools/gltf-validator`, installed by `.ci/run` with npm) on
/// `path` and returns the messages of its errors and warnings. Outside CI, with no node or validator
/// installed, returns `None` after a loud message; in CI that fails the test.
pub fn gltf_validation_errors(path: &std::path::Path) -> Option<Vec<String>> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/gltf-validator");
    let ready = std::path::Path::new(dir).join("node_modules/gltf-validator").exists();
    let out = ready
        .then(|| std::process::Command::new("node").arg(format!("{dir}/validate.mjs")).arg(path).output());
    match out {
        Some(Ok(o)) if o.status.success() => {
            let issues: serde_json::Value = serde_json::from_slice(&o.stdout).expect("validator prints JSON");
            let errors = issues["messages"]
                .as_array()
                .into_iter()
                .flatten()
                // Severity 0 is an error, 1 a warning; 2 and 3 are infos and hints.
                .filter(|m| m["severity"].as_u64().is_some_and(|s| s <= 1))
                .map(|m| format!("{} at {}: {}", m["code"], m["pointer"], m["message"]))
                .collect();
            assert!(issues["numErrors"].is_number(), "unexpected validator output: {issues}");
            Some(errors)
        }
        other => {
            let why = match other {
                None => format!("{dir}/node_modules is missing (npm ci --prefix tools/gltf-validator)"),
                Some(Ok(o)) => String::from_utf8_lossy(&o.stderr).into_owned(),
                Some(Err(e)) => format!("node could not run: {e}"),
            };
            if std::env::var_os("CI").is_some() {
                panic!("CI must validate glTF output, but the validator is unavailable: {why}");
            }
            eprintln!("\n*** SKIPPING glTF VALIDATION: {why} ***\n");
            None
        }
    }
}

// ---- motions ----------------------------------------------------------------------------------

/// The laptop opening from shut to 1.5 rad over `frames` frames at 10 fps, with the hands
/// `hands` gives (left, right) hovering over its front corners.
pub fn laptop_motion(frames: usize, hands: (bool, bool)) -> duethoi::pipeline::Motion {
    use duethoi::hand::{HandPose, NUM_BETAS};
    use duethoi::object::ObjectState;
    use duethoi::pipeline::{HandMotion, Motion, MotionObject, ObjectOrigin, Placement};
    use glam::{Mat3, Vec3};
    let hand = |x: f32| HandMotion {
        betas: [0.0; NUM_BETAS],
        wrist_m: (0..frames).map(|i| Vec3::new(x, 0.08 + 0.002 * i as f32, 0.12)).collect(),
        poses: vec![HandPose::identity(); frames],
        joints_m: None,
    };
    Motion {
        fps: 10.0,
        text: "open the laptop with both hands".into(),
        model: "test".into(),
        seed: 1,
        object: MotionObject {
            name: "laptop".into(),
            origin: ObjectOrigin::Builtin,
            placement: Placement::on_table(Vec3::ZERO, 0.0),
        },
        object_states: (0..frames)
            .map(|i| ObjectState::new(Vec3::ZERO, Mat3::IDENTITY, 1.5 * i as f32 / (frames - 1) as f32))
            .collect(),
        left: hands.0.then(|| hand(-0.12)),
        right: hands.1.then(|| hand(0.12)),
    }
}

/// Copies the directory `from` into `to` (created), with its subdirectories (a dataset's
/// `objects/`).
#[allow(dead_code)]
pub fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for f in std::fs::read_dir(from).unwrap() {
        let f = f.unwrap();
        if f.file_type().unwrap().is_dir() {
            copy_dir(&f.path(), &to.join(f.file_name()));
        } else {
            std::fs::copy(f.path(), to.join(f.file_name())).unwrap();
        }
    }
}

/// A fresh directory per test under the system temp dir, removed when the test ends.
pub struct TempDir(std::path::PathBuf);

impl TempDir {
    /// `duethoi-{suite}-{pid}-{test}` under the temp dir, emptied first.
    pub fn new(suite: &str, test: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("duethoi-{suite}-{}-{test}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    /// The directory.
    pub fn path(&self) -> &std::path::Path {
        &self.0
    }

    /// A path inside the directory.
    pub fn file(&self, name: &str) -> std::path::PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Closest point on triangle abc, in f64 (Ericson, Real-Time Collision Detection §5.1.5).
pub fn closest_on_triangle(p: glam::DVec3, a: glam::DVec3, b: glam::DVec3, c: glam::DVec3) -> glam::DVec3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let area2 = va + vb + vc;
    if area2 > 0.0 {
        return a + ab * (vb / area2) + ac * (vc / area2);
    }
    // No area: the nearest of the three edges.
    let seg = |a: glam::DVec3, b: glam::DVec3| {
        a + (b - a) * ((p - a).dot(b - a) / (b - a).length_squared()).clamp(0.0, 1.0)
    };
    [seg(a, b), seg(b, c), seg(a, c)]
        .into_iter()
        .min_by(|x, y| x.distance(p).total_cmp(&y.distance(p)))
        .unwrap()
}

// ---- browser tests ---------------------------------------------------------------------------

/// Fails under CI (which must run the `tests` named), else prints why they are skipped; `false`
/// either way it returns.
pub fn skip_unless_ci(tests: &str, why: &str) -> bool {
    if std::env::var_os("CI").is_some() {
        panic!("CI must run the {tests} tests, but {why}");
    }
    eprintln!("\n*** SKIPPING {tests} TEST: {why} ***\n");
    false
}

/// The Chromium to drive: `$CHROMIUM`, else `chromium` or `chromium-browser` on the PATH
/// (`None`, through [`skip_unless_ci`], when there is none).
pub fn chromium(tests: &str) -> Option<std::path::PathBuf> {
    if let Some(path) = std::env::var_os("CHROMIUM") {
        return Some(std::path::PathBuf::from(path));
    }
    let path = std::env::var_os("PATH")?;
    let found = std::env::split_paths(&path)
        .flat_map(|dir| ["chromium", "chromium-browser"].map(|name| dir.join(name)))
        .find(|p| p.is_file());
    if found.is_none() {
        skip_unless_ci(tests, "no chromium on the PATH (apt-get install chromium, or set CHROMIUM)");
    }
    found
}

// ---- every CPU SIMD path ---------------------------------------------------------------------

/// Whether rustup has installed the standard library of `target` (false without rustup).
pub fn rust_target_installed(target: &str) -> bool {
    std::process::Command::new("rustup")
        .args(["target", "list", "--installed"])
        .output()
        .is_ok_and(|o| o.status.success() && String::from_utf8_lossy(&o.stdout).lines().any(|l| l == target))
}

/// Set in the re-runs of [`rerun_on_narrower_simd_levels`].
pub const SIMD_RERUN: &str = "DUETHOI_TEST_SIMD_RERUN";

/// The CPU backend's SIMD levels (`DUETHOI_CPU_SIMD`), narrowest first.
const SIMD_LEVELS: [&str; 3] = ["baseline", "avx2", "avx512"];

/// Runs this test binary again, all but `this_test`, under `DUETHOI_CPU_SIMD=avx2` and
/// `=baseline`, and fails with the child's output if either fails. The CPU backend picks its
/// kernels once per process, so a machine with AVX-512 would otherwise never run the AVX2 or
/// plain copies that an AVX2-only EPYC or another CPU runs. Inside a re-run (or when the
/// variable is already set) there is nothing to repeat.
pub fn rerun_on_narrower_simd_levels(this_test: &str) {
    if std::env::var_os(SIMD_RERUN).is_some() || std::env::var_os("DUETHOI_CPU_SIMD").is_some() {
        return;
    }
    // Only x86-64 has narrower copies: on AArch64 the one copy is the baseline, which has NEON.
    if !cfg!(target_arch = "x86_64") {
        return;
    }
    let exe = std::env::current_exe().expect("the test binary's path");
    for level in ["avx2", "baseline"] {
        let out = std::process::Command::new(&exe)
            .args(["--skip", this_test])
            .env("DUETHOI_CPU_SIMD", level)
            .env(SIMD_RERUN, "1")
            .output()
            .expect("re-running the test binary");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "the suite fails with DUETHOI_CPU_SIMD={level}:\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let result = stdout.lines().find(|l| l.starts_with("test result")).unwrap_or("no result line");
        eprintln!("DUETHOI_CPU_SIMD={level}: {result}");
    }
}

/// Checks that the CPU backend runs the level `DUETHOI_CPU_SIMD` asks for: exactly that level
/// where the CPU has it, a narrower one where it does not.
pub fn check_cpu_simd_level() {
    let name = CpuBackend::new().name();
    let running = SIMD_LEVELS
        .iter()
        .position(|l| name.ends_with(&format!(", {l})")))
        .unwrap_or_else(|| panic!("the CPU backend's name {name:?} names no SIMD level"));
    let Ok(asked) = std::env::var("DUETHOI_CPU_SIMD") else { return };
    let asked = SIMD_LEVELS.iter().position(|l| *l == asked).expect("DUETHOI_CPU_SIMD is a level");
    assert!(running <= asked, "{name} runs wider than DUETHOI_CPU_SIMD={}", SIMD_LEVELS[asked]);
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        let avx2 = has!("avx2") && has!("fma") && has!("bmi1") && has!("bmi2") && has!("lzcnt");
        if asked == 0 || (asked == 1 && avx2) {
            assert_eq!(running, asked, "{name} under DUETHOI_CPU_SIMD={}", SIMD_LEVELS[asked]);
        }
    }
}

/// The two tests that make a suite cover every CPU SIMD path: [`rerun_on_narrower_simd_levels`]
/// and [`check_cpu_simd_level`]. Invoke once in each suite whose results go through the CPU
/// backend's vectorised kernels.
#[macro_export]
macro_rules! on_every_cpu_simd_level {
    () => {
        #[test]
        fn simd_rerun_under_avx2_and_baseline() {
            common::rerun_on_narrower_simd_levels("simd_rerun_under_avx2_and_baseline");
        }

        #[test]
        fn the_cpu_backend_runs_the_simd_level_asked_for() {
            common::check_cpu_simd_level();
        }
    };
}

// ---- pictures of the examples ----------------------------------------------------------------

/// An 8-bit PNG as (width, height, its colour type, RGBA pixels; an RGB file gets alpha 255).
pub fn read_png_rgba(path: &std::path::Path) -> (u32, u32, png::ColorType, Vec<u8>) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file)).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.bit_depth, png::BitDepth::Eight, "{}", path.display());
    let channels = match info.color_type {
        png::ColorType::Rgba => 4,
        png::ColorType::Rgb => 3,
        other => panic!("{}: unexpected PNG colour type {other:?}", path.display()),
    };
    let rgba =
        buf[..info.buffer_size()].chunks_exact(channels).flat_map(|px| [px[0], px[1], px[2], 255]).collect();
    (info.width, info.height, info.color_type, rgba)
}

/// Pixels of the examples' hand colours (skin: red over green over blue) and of their object
/// colours (blue well above red), after lighting; the table, background and text are grey.
pub fn hand_and_object_pixels(rgba: &[u8]) -> (usize, usize) {
    let (mut hand, mut object) = (0, 0);
    for px in rgba.chunks_exact(4) {
        let (r, g, b) = (i32::from(px[0]), i32::from(px[1]), i32::from(px[2]));
        if r >= g + 15 && g > b && r >= b + 30 {
            hand += 1;
        } else if b >= r + 40 && b >= g + 20 {
            object += 1;
        }
    }
    (hand, object)
}
