//! Interrupted runs leave the finished output or nothing: `synth` and `generate --samples` are
//! stopped mid-way by SIGINT or SIGTERM (cleaned up at once, exit 130) or SIGKILL (the next
//! run in the same place removes what was left).

mod common;

use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::tiny_model::rig;
use common::TempDir;

/// Starts `duethoi args` and returns it with a channel of its stderr, split at `\n` and `\r`
/// (a progress bar's lines end in `\r`; without a terminal, as here, progress is plain lines).
fn start(args: &[&str]) -> (Child, mpsc::Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_duethoi"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary runs");
    let mut stderr = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let (mut chunk, mut line) = ([0u8; 4096], Vec::new());
        while let Ok(n @ 1..) = stderr.read(&mut chunk) {
            for &byte in &chunk[..n] {
                if byte == b'\n' || byte == b'\r' {
                    if tx.send(String::from_utf8_lossy(&line).into_owned()).is_err() {
                        return;
                    }
                    line.clear();
                } else {
                    line.push(byte);
                }
            }
        }
    });
    (child, rx)
}

/// Waits (at most two minutes) for a stderr line that contains `needle`; the lines seen so far.
fn wait_for(rx: &mpsc::Receiver<String>, needle: &str) -> String {
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut seen = String::new();
    while Instant::now() < deadline {
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(line) => {
                seen.push_str(&line);
                seen.push('\n');
                if line.contains(needle) {
                    return seen;
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    panic!("no {needle:?} on stderr; saw:\n{seen}")
}

fn signal(child: &Child, name: &str) {
    let ok = Command::new("kill").args([&format!("-{name}"), &child.id().to_string()]).status().unwrap();
    assert!(ok.success(), "kill -{name}");
}

fn entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn synth_args(out: &str) -> Vec<&str> {
    vec![
        "synth",
        "--out",
        out,
        "--sequences",
        "400",
        "--objects",
        "mug",
        "--points",
        "128",
        "--shard-size",
        "4",
    ]
}

#[test]
fn an_interrupted_synth_leaves_nothing() {
    for sig in ["INT", "TERM"] {
        let dir = TempDir::new("interrupt", &format!("synth_{sig}"));
        let out = dir.file("data");
        let (mut child, rx) = start(&synth_args(out.to_str().unwrap()));
        wait_for(&rx, "/400 (5 %)");
        signal(&child, sig);
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(130), "SIG{sig}: {status:?}");
        assert!(entries(dir.path()).is_empty(), "SIG{sig} left {:?}", entries(dir.path()));
    }
}

#[test]
fn a_killed_synth_leaves_a_partial_folder_that_the_next_run_removes() {
    let dir = TempDir::new("interrupt", "synth_kill");
    let out = dir.file("data");
    let out_s = out.to_str().unwrap();
    let (mut child, rx) = start(&synth_args(out_s));
    wait_for(&rx, "/400 (5 %)");
    signal(&child, "KILL");
    child.wait().unwrap();
    let left = entries(dir.path());
    assert!(left.len() == 1 && left[0].starts_with(".data.partial-"), "{left:?}");
    let again = Command::new(env!("CARGO_BIN_EXE_duethoi"))
        .args(["synth", "--out", out_s, "--sequences", "2", "--objects", "mug", "--points", "128"])
        .output()
        .unwrap();
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    assert_eq!(entries(dir.path()), ["data"], "the killed run's partial folder is gone");
}

#[test]
fn an_interrupted_generate_writes_no_sample() {
    let rig = rig();
    for sig in ["INT", "TERM"] {
        let dir = TempDir::new("interrupt", &format!("generate_{sig}"));
        let out = dir.file("m.json");
        let (mut child, rx) = start(&[
            "generate",
            "--object",
            "laptop",
            "--text",
            "open the laptop",
            "--backend",
            "cpu",
            "--steps",
            "2",
            "--samples",
            "200",
            "--hand-rig",
            rig.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ]);
        wait_for(&rx, "sample 3/200: done");
        signal(&child, sig);
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(130), "SIG{sig}: {status:?}");
        assert!(entries(dir.path()).is_empty(), "SIG{sig} left {:?}", entries(dir.path()));
    }
}

#[test]
fn an_interrupt_during_the_grasp_search_stops_within_seconds() {
    // The whole library's grasp banks take tens of seconds on two cores; a signal must not wait
    // for all of them (only for the banks being searched when it came).
    let dir = TempDir::new("interrupt", "synth_grasps");
    let out = dir.file("data");
    let (mut child, rx) = start(&["synth", "--out", out.to_str().unwrap(), "--sequences", "50"]);
    wait_for(&rx, "grasps");
    std::thread::sleep(Duration::from_millis(500));
    let signalled = Instant::now();
    signal(&child, "INT");
    let status = child.wait().unwrap();
    let took = signalled.elapsed();
    assert_eq!(status.code(), Some(130), "{status:?}");
    assert!(took < Duration::from_secs(10), "stopped {took:?} after the signal");
    assert!(entries(dir.path()).is_empty(), "left {:?}", entries(dir.path()));
}
