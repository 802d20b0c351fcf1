//! The browser viewer: `duethoi view` serves the page, three.js and one motion on 127.0.0.1 and
//! nothing else, and the page plays a generated and a synthetic motion in headless Chromium
//! (software WebGL) with hands and object on screen and no console errors. `.ci/run` installs
//! Chromium and the viewer's npm packages; without them these tests skip with a loud message,
//! except under CI, where they fail.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};

use common::TempDir;

const VIEWER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/viewer");
const SYNTH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/synth");
/// A two-handed sequence of the fixture dataset: the mug passed from the right hand to the left.
const HANDOVER: &str = "4";

fn duethoi(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_duethoi")).args(args).output().expect("the duethoi binary runs")
}

fn run_ok(args: &[&str]) {
    let out = duethoi(args);
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Fails under CI, else prints why the test is skipped; `false` either way it returns.
fn missing(why: &str) -> bool {
    common::skip_unless_ci("viewer", why)
}

/// Whether the viewer's npm packages are installed (`npm ci --prefix viewer`).
fn viewer_packages() -> bool {
    let have = |p: &str| Path::new(VIEWER).join("node_modules").join(p).join("package.json").is_file();
    (have("three") && have("puppeteer-core"))
        || missing("viewer/node_modules is incomplete (npm ci --prefix viewer)")
}

/// A running `duethoi view`, stopped when dropped.
struct Server {
    child: Child,
    url: String,
}

impl Server {
    fn start(args: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_duethoi"))
            .arg("view")
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("duethoi view starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        if line.is_empty() {
            let mut err = String::new();
            child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
            panic!("duethoi view {args:?} printed no URL: {err}");
        }
        Self { child, url: line.trim().to_string() }
    }

    /// `http://127.0.0.1:PORT`.
    fn origin(&self) -> &str {
        let rest = self.url.strip_prefix("http://").expect("an http URL");
        &self.url[..7 + rest.find('/').unwrap()]
    }

    /// The status code and body of `METHOD path`.
    fn request(&self, method: &str, path: &str) -> (u16, Vec<u8>) {
        let mut stream = TcpStream::connect(self.origin().strip_prefix("http://").unwrap()).unwrap();
        write!(stream, "{method} {path} HTTP/1.1\r\nHost: localhost\r\n\r\n").unwrap();
        let mut response = Vec::new();
        stream.read_to_end(&mut response).unwrap();
        let split = response.windows(4).position(|w| w == b"\r\n\r\n").expect("a header");
        let head = String::from_utf8_lossy(&response[..split]).into_owned();
        let status = head.split_whitespace().nth(1).unwrap().parse().unwrap();
        (status, response[split + 4..].to_vec())
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn the_server_gives_the_page_three_js_and_the_motion_and_nothing_else() {
    if !viewer_packages() {
        return;
    }
    let dir = TempDir::new("viewer", "server");
    let glb = dir.file("handover.glb");
    run_ok(&["export-sequence", SYNTH, HANDOVER, "-o", glb.to_str().unwrap()]);
    let server = Server::start(&[glb.to_str().unwrap()]);
    assert!(
        server.url.starts_with("http://127.0.0.1:") && server.url.ends_with("/?glb=motion.glb"),
        "{}",
        server.url
    );
    let (status, page) = server.request("GET", "/?glb=motion.glb");
    assert_eq!(status, 200);
    assert_eq!(page, std::fs::read(Path::new(VIEWER).join("index.html")).unwrap());
    assert_eq!(server.request("GET", "/motion.glb"), (200, std::fs::read(&glb).unwrap()));
    let (status, module) = server.request("GET", "/node_modules/three/build/three.module.js");
    assert_eq!(status, 200);
    assert!(String::from_utf8_lossy(&module).contains("WebGLRenderer"));
    assert_eq!(server.request("GET", "/node_modules/three/examples/jsm/loaders/GLTFLoader.js").0, 200);
    // No motion JSON for a .glb; nothing outside the page and three.js's modules.
    for path in [
        "/motion.json",
        "/node_modules/three/package.json",
        "/../Cargo.toml",
        "/node_modules/three/build/../../../../src/lib.rs",
        "/node_modules/puppeteer-core/lib/esm/puppeteer/puppeteer-core.js",
        "/test/check.mjs",
    ] {
        assert_eq!(server.request("GET", path).0, 404, "{path}");
    }
    assert_eq!(server.request("POST", "/motion.glb").0, 405);
}

#[test]
fn view_refuses_a_viewer_folder_without_three_js_and_a_file_of_another_kind() {
    let dir = TempDir::new("viewer", "refused");
    std::fs::write(dir.file("index.html"), "<!doctype html>").unwrap();
    let glb = dir.file("handover.glb");
    run_ok(&["export-sequence", SYNTH, HANDOVER, "-o", glb.to_str().unwrap()]);
    let out = duethoi(&["view", glb.to_str().unwrap(), "--viewer", dir.path().to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("three.module.js is missing") && stderr.contains("npm ci --prefix"), "{stderr}");
    let out = duethoi(&["view", dir.file("index.html").to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("must end in .glb or .json"));
}

/// What `viewer/test/check.mjs` reports for the page at `url`.
fn check_in_chromium(chromium: &Path, url: &str) -> serde_json::Value {
    let out = Command::new("node")
        .arg(Path::new(VIEWER).join("test/check.mjs"))
        .arg(chromium)
        .arg(url)
        .output()
        .expect("node runs");
    assert!(
        out.status.success(),
        "the browser check of {url} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the check prints JSON")
}

#[test]
fn generated_and_synthetic_motions_play_in_headless_chromium() {
    if !viewer_packages() {
        return;
    }
    let Some(chromium) = common::chromium("viewer") else { return };
    let dir = TempDir::new("viewer", "chromium");
    let generated = dir.file("generated.json");
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/hand/duethoi_right.safetensors");
    run_ok(&[
        "generate",
        "--object",
        "laptop",
        "--text",
        "open the laptop with both hands",
        "--backend",
        "cpu",
        "--steps",
        "2",
        "--hand-rig",
        rig,
        "-o",
        generated.to_str().unwrap(),
    ]);
    let (synthetic_json, synthetic_glb) = (dir.file("handover.json"), dir.file("handover.glb"));
    for out in [&synthetic_json, &synthetic_glb] {
        run_ok(&["export-sequence", SYNTH, HANDOVER, "-o", out.to_str().unwrap()]);
    }
    let text_of = |path: &Path| duethoi::pipeline::Motion::read_json(path).unwrap().text;
    // The shipped weights are untrained (weights/README.md): the motion they generate keeps both
    // wrists at the object's origin, inside the laptop, and nothing moves. So only the synthetic
    // sequences, which do move, are asked to show their hands and to change from frame to frame.
    for (file, text, moves) in [
        (&generated, text_of(&generated), false),
        (&synthetic_json, text_of(&synthetic_json), true),
        (&synthetic_glb, text_of(&synthetic_json), true),
    ] {
        let server = Server::start(&[file.to_str().unwrap()]);
        let report = check_in_chromium(&chromium, &server.url);
        let what = file.file_name().unwrap().to_string_lossy();
        assert_eq!(report["problems"], serde_json::json!([]), "{what}: {report}");
        assert_eq!(report["errors"], serde_json::json!([]), "{what}: {report}");
        assert_eq!(report["frames"], 64, "{what}: {report}");
        assert_eq!(report["fps"], 20.0, "{what}: {report}");
        assert_eq!(report["text"], text.as_str(), "{what}: {report}");
        // At 640×480, each of these is thousands of pixels when it works and 0 when it does
        // not: a frame that does not move, a hand or object that is not drawn.
        let pixels = report["pixels"].as_f64().unwrap();
        assert_eq!(pixels, 640.0 * 480.0, "{what}: {report}");
        assert_eq!(report["hand_meshes"], 2, "{what}: {report}");
        let keys: &[&str] =
            if moves { &["first_vs_last", "hand_pixels", "object_pixels"] } else { &["object_pixels"] };
        for key in keys {
            let share = report[key].as_f64().unwrap() / pixels;
            assert!(share > 0.002, "{what}: {key} is {:.4}% of the picture: {report}", 100.0 * share);
        }
        // A motion JSON gets its joints marked, red where they touch the object: the synthetic
        // hands hold the mug, so some joints lie within 1 cm of its surface. A .glb carries no
        // joint positions, so there the page marks none.
        match file.extension().unwrap().to_str().unwrap() {
            "glb" => assert_eq!(report["contacts"], serde_json::Value::Null, "{what}: {report}"),
            _ if moves => assert!(report["contacts"].as_u64().unwrap() > 0, "{what}: {report}"),
            _ => assert!(report["contacts"].is_u64(), "{what}: {report}"),
        }
    }
}
