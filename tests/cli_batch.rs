//! `duethoi batch` end to end on the shipped weights: the same bytes as `duethoi generate`, a
//! rerun that skips what is done, a run killed mid-way and resumed, shards (given and from a
//! Slurm array's environment) that merge into the single run, and bad jobs files refused with
//! nothing written.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::TempDir;

fn duethoi() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_duethoi"));
    // The scheduler's variables of an outer job must not pick the shard.
    for v in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_MIN",
        "SLURM_ARRAY_TASK_MAX",
        "SLURM_ARRAY_TASK_COUNT",
        "JOB_COMPLETION_INDEX",
    ] {
        c.env_remove(v);
    }
    c
}

fn run(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = duethoi();
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Eight jobs over built-in objects and a user object (relative to the jobs file), both formats.
fn write_jobs(dir: &TempDir) -> PathBuf {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/objects/plain_lid_jar");
    let objects = dir.file("objects");
    std::fs::create_dir_all(&objects).unwrap();
    for f in ["plain_lid_jar.json", "jar.base.obj", "jar.lid.obj"] {
        std::fs::copy(fixture.join(f), objects.join(f)).unwrap();
    }
    let lines = [
        r#"{"id":"laptop","object":"laptop","text":"open the laptop with both hands","seed":3,"steps":6}"#,
        r#"{"object":"mug","text":"lift the mug","steps":6,"format":"json","hands":"right"}"#,
        r#"{"id":"jar","object_file":"objects/plain_lid_jar.json","text":"open the jar","steps":6,"seed":11}"#,
        r#"{"id":"box.push","object":"box","text":"push the box","steps":6,"guidance":1.5,"yaw":30}"#,
        r#"{"object":"bowl","text":"pass the bowl","steps":6,"seed":5,"place":[0.1,0.7,0.0]}"#,
        r#"{"id":"drawer","object":"drawer","text":"pull the drawer open","steps":6,"no_contact_fit":true}"#,
        r#"{"object":"laptop","text":"close the laptop","steps":6,"articulation":1.2,"format":"json"}"#,
        r#"{"id":"last","object":"mug","text":"drink from the mug with the left hand","steps":6,"seed":9}"#,
    ];
    let jobs = dir.file("jobs.jsonl");
    std::fs::write(&jobs, lines.join("\n") + "\n").unwrap();
    jobs
}

const OUTPUTS: [&str; 8] =
    ["laptop.glb", "2.json", "jar.glb", "box.push.glb", "5.glb", "drawer.glb", "7.json", "last.glb"];

fn manifest_lines(out: &Path) -> usize {
    std::fs::read_dir(out)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter(|e| e.file_name().to_string_lossy().starts_with("manifest-"))
                .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default().matches('\n').count())
                .sum()
        })
        .unwrap_or(0)
}

fn same_outputs(a: &Path, b: &Path) {
    for name in OUTPUTS {
        let (x, y) = (std::fs::read(a.join(name)).unwrap(), std::fs::read(b.join(name)).unwrap());
        assert!(x == y, "{name} differs between {} and {}", a.display(), b.display());
    }
    // Nothing hidden (a partial output) is left behind.
    for e in std::fs::read_dir(b).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.starts_with('.'), "{name} left in {}", b.display());
    }
}

#[test]
fn batch_resumes_after_a_kill_and_its_shards_merge_into_the_single_run() {
    let dir = TempDir::new("cli_batch", "resume");
    let jobs = write_jobs(&dir);
    let jobs = jobs.to_str().unwrap();
    let single = dir.file("single");
    let o = run(&["batch", jobs, "--out", single.to_str().unwrap(), "--backend", "cpu"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("8 of the file's 8 jobs; 0 already done, 8 generated"), "{}", stderr(&o));
    assert_eq!(manifest_lines(&single), 8);

    // The same bytes as `generate` with the same options.
    let g = dir.file("g.glb");
    let o = run(
        &[
            "generate",
            "--object",
            "laptop",
            "--text",
            "open the laptop with both hands",
            "--seed",
            "3",
            "--steps",
            "6",
            "--backend",
            "cpu",
            "--out",
            g.to_str().unwrap(),
        ],
        &[],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::read(&g).unwrap() == std::fs::read(single.join("laptop.glb")).unwrap());

    // A rerun does nothing.
    let o = run(&["batch", jobs, "--out", single.to_str().unwrap(), "--backend", "cpu"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("8 already done, 0 generated"), "{}", stderr(&o));
    assert_eq!(manifest_lines(&single), 8);

    // Killed once two jobs are recorded, then run again: it finishes the rest only.
    let killed = dir.file("killed");
    let mut child = duethoi()
        .args(["batch", jobs, "--out", killed.to_str().unwrap(), "--backend", "cpu"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while manifest_lines(&killed) < 2 && start.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let recorded = manifest_lines(&killed);
    assert!((2..8).contains(&recorded), "killed after {recorded} jobs");
    let o = run(&["batch", jobs, "--out", killed.to_str().unwrap(), "--backend", "cpu"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let done = stderr(&o);
    let skipped = (2..8).find(|n| done.contains(&format!("{n} already done, {} generated", 8 - n)));
    assert!(skipped.is_some_and(|n| n >= recorded), "{done}");
    same_outputs(&single, &killed);

    // Three shards: one given, one from a Slurm array's variables (`--array=0-2`), one from a
    // Kubernetes Indexed Job's index with the count given.
    let sharded = dir.file("sharded");
    let out = sharded.to_str().unwrap();
    let o = run(&["batch", jobs, "--out", out, "--backend", "cpu", "--shard", "0/3"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("batch shard 0/3: 3 of the file's 8 jobs"), "{}", stderr(&o));
    let slurm = [
        ("SLURM_ARRAY_TASK_ID", "1"),
        ("SLURM_ARRAY_TASK_MIN", "0"),
        ("SLURM_ARRAY_TASK_MAX", "2"),
        ("SLURM_ARRAY_TASK_COUNT", "3"),
    ];
    let o = run(&["batch", jobs, "--out", out, "--backend", "cpu"], &slurm);
    assert!(o.status.success() && stderr(&o).contains("batch shard 1/3"), "{}", stderr(&o));
    let o = run(
        &["batch", jobs, "--out", out, "--backend", "cpu", "--shards", "3"],
        &[("JOB_COMPLETION_INDEX", "2")],
    );
    assert!(o.status.success() && stderr(&o).contains("batch shard 2/3"), "{}", stderr(&o));
    same_outputs(&single, &sharded);
    assert_eq!(manifest_lines(&sharded), 8);
}

/// The manifest lines of every shard in `out`, each file's in order.
fn manifest_text(out: &Path) -> Vec<(PathBuf, String)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(out)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("manifest-"))
        .collect();
    files.sort();
    files.into_iter().map(|p| (p.clone(), std::fs::read_to_string(&p).unwrap())).collect()
}

#[test]
fn batched_jobs_shard_and_resume_to_the_same_bytes() {
    let dir = TempDir::new("cli_batch", "batched");
    let jobs = write_jobs(&dir);
    let jobs = jobs.to_str().unwrap();
    let cpu = ["--backend", "cpu", "--batch-size", "4"];
    let single = dir.file("single");
    let mut args = vec!["batch", jobs, "--out", single.to_str().unwrap()];
    args.extend(cpu);
    let o = run(&args, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Groups of four: laptop and jar sample together, the right-handed mug and the box at
    // guidance 1.5 alone; then bowl, drawer and the closing laptop together, the left-handed mug
    // alone.
    assert!(
        stderr(&o).contains("0 already done, 8 generated")
            && stderr(&o).contains("5 sampling batches of up to 4"),
        "{}",
        stderr(&o)
    );
    assert!(manifest_text(&single).iter().all(|(_, t)| t.lines().all(|l| l.contains(r#""batch":4"#))));

    // Two shards of whole groups merge into the single run, byte for byte.
    let sharded = dir.file("sharded");
    for shard in ["0/2", "1/2"] {
        let mut args = vec!["batch", jobs, "--out", sharded.to_str().unwrap(), "--shard", shard];
        args.extend(cpu);
        let o = run(&args, &[]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("batch shard {shard}: 4 of the file's 8 jobs")),
            "{}",
            stderr(&o)
        );
    }
    same_outputs(&single, &sharded);

    // A group cut by a kill (its last output and entry missing): the rerun samples the group
    // again and writes only the missing output, the same bytes.
    let (manifest, text) = manifest_text(&sharded).remove(1);
    let mut lines: Vec<&str> = text.lines().collect();
    let cut = lines.pop().unwrap();
    let output: String = cut.split(r#""output":""#).nth(1).unwrap().split('"').next().unwrap().to_string();
    std::fs::write(&manifest, lines.join("\n") + "\n").unwrap();
    std::fs::remove_file(sharded.join(&output)).unwrap();
    let mut args = vec!["batch", jobs, "--out", sharded.to_str().unwrap(), "--shard", "1/2"];
    args.extend(cpu);
    let o = run(&args, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("3 already done, 1 generated"), "{}", stderr(&o));
    same_outputs(&single, &sharded);

    // Another batch size in a folder made with 4 is refused, naming both.
    let o = run(
        &["batch", jobs, "--out", single.to_str().unwrap(), "--backend", "cpu", "--batch-size", "2"],
        &[],
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--batch-size 4") && stderr(&o).contains("new --out folder"),
        "{}",
        stderr(&o)
    );
    let o = run(&["batch", jobs, "--out", single.to_str().unwrap(), "--backend", "cpu"], &[]);
    assert!(!o.status.success() && stderr(&o).contains("--batch-size 4"), "{}", stderr(&o));
    for bad in ["0", "257"] {
        let out = dir.file(&format!("bad-{bad}"));
        let o = run(
            &["batch", jobs, "--out", out.to_str().unwrap(), "--backend", "cpu", "--batch-size", bad],
            &[],
        );
        assert!(!o.status.success() && stderr(&o).contains("--batch-size"), "{bad}: {}", stderr(&o));
        assert!(!out.exists(), "--batch-size {bad} wrote {}", out.display());
    }
}

#[test]
fn bad_jobs_files_fail_clearly_and_write_nothing() {
    let dir = TempDir::new("cli_batch", "errors");
    let cases: Vec<(&str, &str)> = vec![
        (r#"{"object":"mug","text":"lift","sed":3}"#, "line 1: unknown field `sed`"),
        (
            "{\"object\":\"mug\",\"text\":\"a\"}\n{\"id\":\"1\",\"object\":\"mug\",\"text\":\"b\"}",
            "line 2: id \"1\" is also",
        ),
        (r#"{"object":"teapot2","text":"lift"}"#, "teapot2"),
        (r#"{"object":"mug","object_file":"x.json","text":"lift"}"#, "exactly one of object and object_file"),
        (r#"{"object_file":"missing.json","text":"lift"}"#, "missing.json"),
        (r#"{"object":"mug","text":"lift","sampler":"ddpm","steps":10}"#, "DDPM runs all 1000 steps"),
        (r#"{"object":"mug","text":"lift","guidance":-2}"#, "guidance"),
        (r#"{"object":"mug","text":"lift","frames":10}"#, "frames"),
        (r#"{"id":"a/b","object":"mug","text":"lift"}"#, "not allowed in an id"),
        ("", "holds no job"),
    ];
    for (k, (text, expected)) in cases.iter().enumerate() {
        let jobs = dir.file(&format!("jobs{k}.jsonl"));
        std::fs::write(&jobs, text).unwrap();
        let out = dir.file(&format!("out{k}"));
        let o =
            run(&["batch", jobs.to_str().unwrap(), "--out", out.to_str().unwrap(), "--backend", "cpu"], &[]);
        assert!(!o.status.success(), "case {k} passed");
        assert!(stderr(&o).contains(expected), "case {k}: {}", stderr(&o));
        assert!(
            !out.exists() || std::fs::read_dir(&out).unwrap().next().is_none(),
            "case {k} wrote into {}",
            out.display()
        );
    }
    // A shard count with no index, and a different job under an id already done.
    let jobs = dir.file("one.jsonl");
    std::fs::write(&jobs, r#"{"id":"m","object":"mug","text":"lift the mug","steps":2}"#).unwrap();
    let out = dir.file("one");
    let (jobs, out) = (jobs.to_str().unwrap(), out.to_str().unwrap());
    let o = run(&["batch", jobs, "--out", out, "--backend", "cpu", "--shards", "2"], &[]);
    assert!(!o.status.success() && stderr(&o).contains("--shard I/2"), "{}", stderr(&o));
    assert!(run(&["batch", jobs, "--out", out, "--backend", "cpu"], &[]).status.success());
    std::fs::write(dir.file("one.jsonl"), r#"{"id":"m","object":"mug","text":"lift the mug","steps":3}"#)
        .unwrap();
    let o = run(&["batch", jobs, "--out", out, "--backend", "cpu"], &[]);
    assert!(!o.status.success() && stderr(&o).contains("already holds a different job"), "{}", stderr(&o));
}
