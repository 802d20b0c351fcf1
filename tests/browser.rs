//! The browser build (docs/browser.md): the library compiled for `wasm32-unknown-unknown` as a
//! cdylib and bound with wasm-bindgen loads the shipped model in headless Chromium in the viewer
//! page (`viewer/index.html?engine`, its weights fetched from `weights/` beside it), and
//! generates and plays, in the page, the motion that native generation on the CPU gives for the
//! same jobs-file line, once on the page's CPU path (plain `?engine` in a browser without a
//! GPU, which falls back to it) and once on WebGPU (`?engine=webgpu`, Chromium's WebGPU on
//! SwiftShader). On the CPU path the model's motion is
//! within 0.1 mm (the float rounding of another instruction set and of wasm's scalar matrix
//! products); on WebGPU within 1 mm (the WGSL kernels' rounding, which guided sampling carries
//! through the steps). After the contact fit both are within 1 cm (the fit's thresholds —
//! whether a frame touches, where a bisection stops — turn micrometres into millimetres). `.ci/run` installs the wasm32 target, wasm-bindgen-cli,
//! Chromium and the viewer's npm packages (puppeteer-core drives the browser); without them the
//! test skips with a loud message, except under CI, where it fails.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Component, Path, PathBuf};
use std::process::Command;

use duethoi::batch::{JobSpec, ObjectCache};
use duethoi::pipeline::{Model, ModelFiles, Motion};
use duethoi::CpuBackend;

const REPO: &str = env!("CARGO_MANIFEST_DIR");
const TESTS: &str = "browser";
/// The README's prompt at a few DDIM steps (the page's CPU path runs on one thread without SIMD,
/// and SwiftShader's WebGPU on the CPU too), without and with the contact fit.
const NO_FIT_4: &str = r#"{"object": "laptop", "text": "open the laptop with both hands", "steps": 4, "seed": 3, "no_contact_fit": true}"#;
const FIT_4: &str =
    r#"{"object": "laptop", "text": "open the laptop with both hands", "steps": 4, "seed": 3}"#;
const NO_FIT_2: &str = r#"{"object": "laptop", "text": "open the laptop with both hands", "steps": 2, "seed": 3, "no_contact_fit": true}"#;

/// The page's backends: the `?engine` query, the start of the name the page reports for it, and
/// the jobs it runs, each with the largest distance allowed between the page's hand joints and
/// the native ones. Plain `?engine` in a browser started without a GPU (`--disable-gpu`) takes
/// the fallback of a browser without WebGPU, the CPU path. SwiftShader takes about 8 s a guided step (its workgroup barriers are slow), so
/// WebGPU runs 2 steps without the contact fit only (the fit runs on the CPU either way).
const PAGES: [(&str, &str, &[(&str, f32)]); 2] =
    [("engine", "cpu", &[(NO_FIT_4, 1e-4), (FIT_4, 0.01)]), ("engine=webgpu", "gpu:", &[(NO_FIT_2, 1e-3)])];

/// `target/web`, beside the profile folder this test runs from.
fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    exe.ancestors().nth(3).expect("target/<profile>/deps/<test>").join("web")
}

fn on_path(tool: &str) -> bool {
    std::env::var_os("PATH").is_some_and(|p| std::env::split_paths(&p).any(|dir| dir.join(tool).is_file()))
}

/// Builds the page's package (`duethoi.js`, `duethoi_bg.wasm`) into `out`, as
/// viewer/build-engine.sh does.
fn build_package(out: &Path) -> bool {
    if !common::rust_target_installed("wasm32-unknown-unknown") {
        return common::skip_unless_ci(TESTS, "rustup target add wasm32-unknown-unknown");
    }
    if !on_path("wasm-bindgen") {
        return common::skip_unless_ci(
            TESTS,
            "no wasm-bindgen (cargo install wasm-bindgen-cli --version 0.2.130)",
        );
    }
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let built = Command::new(cargo)
        .current_dir(REPO)
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .args(["rustc", "--quiet", "--lib", "--crate-type", "cdylib", "--release"])
        .args(["--target", "wasm32-unknown-unknown", "--target-dir"])
        .arg(target_dir())
        .output()
        .expect("cargo runs");
    assert!(built.status.success(), "the wasm build failed:\n{}", String::from_utf8_lossy(&built.stderr));
    let wasm = target_dir().join("wasm32-unknown-unknown/release/duethoi.wasm");
    let bound = Command::new("wasm-bindgen")
        .args(["--target", "web", "--no-typescript", "--out-name", "duethoi", "--out-dir"])
        .arg(out)
        .arg(&wasm)
        .output()
        .expect("wasm-bindgen runs");
    assert!(bound.status.success(), "wasm-bindgen failed:\n{}", String::from_utf8_lossy(&bound.stderr));
    true
}

/// What a static web server of the viewer folder gives for `path`: the page, three.js's modules,
/// the package from `pkg`, the shipped weights; `None` for anything else.
fn lookup(pkg: &Path, path: &str) -> Option<(Vec<u8>, &'static str)> {
    let repo = Path::new(REPO);
    let normal =
        Path::new(path.trim_start_matches('/')).components().all(|c| matches!(c, Component::Normal(_)));
    let three = path.starts_with("/node_modules/three/build/")
        || path.starts_with("/node_modules/three/examples/jsm/");
    let file = match path {
        "/" | "/index.html" => repo.join("viewer/index.html"),
        "/pkg/duethoi.js" | "/pkg/duethoi_bg.wasm" => pkg.join(&path[5..]),
        "/weights/duethoi-small.safetensors"
        | "/weights/text/minilm-l6-v2.safetensors"
        | "/weights/text/tokenizer.json"
        | "/weights/hand/duethoi_right.safetensors" => repo.join(&path[1..]),
        _ if normal && three => repo.join("viewer").join(&path[1..]),
        _ => return None,
    };
    let kind = match file.extension()?.to_str()? {
        "html" => "text/html; charset=utf-8",
        "js" => "text/javascript; charset=utf-8",
        "wasm" => "application/wasm",
        "json" => "application/json",
        _ => "application/octet-stream",
    };
    Some((std::fs::read(file).ok()?, kind))
}

fn answer(mut stream: TcpStream, pkg: &Path) {
    let mut request = String::new();
    let mut reader = BufReader::new(&stream);
    if reader.read_line(&mut request).is_err() {
        return;
    }
    let mut line = String::new();
    while reader.read_line(&mut line).is_ok_and(|n| n > 0) && line.trim_end() != "" {
        line.clear();
    }
    let path = request.split_whitespace().nth(1).unwrap_or("").split('?').next().unwrap_or("").to_owned();
    let (status, body, kind) = match lookup(pkg, &path) {
        Some((body, kind)) => ("200 OK", body, kind),
        None => ("404 Not Found", Vec::new(), "text/plain"),
    };
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    let _ = stream.write_all(head.as_bytes()).and_then(|_| stream.write_all(&body));
}

/// Serves the page on 127.0.0.1 from a thread; returns its URL.
fn serve(pkg: PathBuf) -> String {
    let listener = TcpListener::bind(("127.0.0.1", 0)).unwrap();
    let url = format!("http://{}/", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            let pkg = pkg.clone();
            std::thread::spawn(move || answer(stream, &pkg));
        }
    });
    url
}

/// The motion native generation gives for `job` on the CPU backend.
fn native(b: &CpuBackend, model: &Model<CpuBackend>, job: &str) -> Motion {
    let spec: JobSpec = serde_json::from_str(job).unwrap();
    let resolved = spec.resolve(Path::new(""), &mut ObjectCache::default(), "hands").unwrap();
    model.generate(b, &[resolved.request]).unwrap().remove(0)
}

/// The largest distance between the two motions' hand joints over every frame (metres).
fn joint_gap(a: &Motion, b: &Motion) -> f32 {
    let mut gap = 0.0f32;
    for (x, y) in [(&a.left, &b.left), (&a.right, &b.right)] {
        let (x, y) = (x.as_ref().expect("both hands"), y.as_ref().expect("both hands"));
        let (jx, jy) = (x.joints_m.as_ref().unwrap(), y.joints_m.as_ref().unwrap());
        assert_eq!(jx.len(), jy.len());
        for (fx, fy) in jx.iter().zip(jy) {
            for (p, q) in fx.iter().zip(fy) {
                gap = gap.max(p.distance(*q));
            }
        }
    }
    gap
}

#[test]
fn the_page_generates_in_headless_chromium_what_native_generation_does() {
    let have_puppeteer = Path::new(REPO).join("viewer/node_modules/puppeteer-core/package.json").is_file();
    if !have_puppeteer
        && !common::skip_unless_ci(TESTS, "viewer/node_modules lacks puppeteer-core (npm ci --prefix viewer)")
    {
        return;
    }
    let Some(chromium) = common::chromium(TESTS) else { return };
    let dir = common::TempDir::new("browser", "page");
    let pkg = dir.file("pkg");
    if !build_package(&pkg) {
        return;
    }
    let server = serve(pkg);
    let b = CpuBackend::new();
    let model = Model::load(&b, &ModelFiles::default()).unwrap();
    for (query, backend, jobs) in PAGES {
        let url = format!("{server}?{query}");
        let out = Command::new("node")
            .arg(Path::new(REPO).join("viewer/test/engine.mjs"))
            .arg(&chromium)
            .arg(&url)
            .args(jobs.iter().map(|(job, _)| job))
            .output()
            .expect("node runs");
        assert!(out.status.success(), "the page at {url} failed:\n{}", String::from_utf8_lossy(&out.stderr));
        let answers: Vec<serde_json::Value> =
            serde_json::from_slice(&out.stdout).expect("the page's answers are JSON");
        assert_eq!(answers.len(), jobs.len());
        for (&(job, tolerance), answer) in jobs.iter().zip(&answers) {
            let native = &native(&b, &model, job);
            let ran_on = answer["backend"].as_str().expect("the page's backend");
            assert!(ran_on.starts_with(backend), "?{query} ran on {ran_on}");
            let text = answer["json"].as_str().expect("the motion JSON");
            let web = Motion::from_json(text, Path::new("page")).expect("a duethoi.motion/1 JSON");
            assert_eq!((web.frames(), web.text.as_str()), (native.frames(), native.text.as_str()));
            assert_eq!(
                answer["frames"].as_u64(),
                Some(native.frames() as u64),
                "the viewer plays the motion"
            );
            let gap = joint_gap(&web, native);
            let seconds = answer["seconds"].as_f64().expect("the generation's time");
            eprintln!(
                "{job} on {ran_on}: generated in the page in {seconds:.1} s; hand joints at most {gap:e} m from native"
            );
            assert!(gap < tolerance, "{job} on {ran_on}: the page's motion is {gap} m from the native one");
        }
    }
}
