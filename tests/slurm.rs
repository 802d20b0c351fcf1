//! `duethoi batch` on a real Slurm: a single-node cluster on localhost (Debian's slurmctld,
//! slurmd and munge, started in a temporary folder with their own ports and munge socket) runs a
//! 4-task array over one jobs file; one task's process is killed with SIGKILL mid-way and the task
//! submitted again on its own, and the merged folder must be complete and byte-identical to one single-process run.
//! `.ci/run` installs Slurm; without it (or without root, which slurmd needs) the test skips with a
//! loud message, except under CI, where it fails.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::TempDir;

const SHARDS: usize = 4;
const JOBS: usize = 8;

/// Fails under CI, else prints why the test is skipped; `false` either way it returns.
fn missing(why: &str) -> bool {
    if std::env::var_os("CI").is_some() {
        panic!("CI must run the Slurm test, but {why}");
    }
    eprintln!("\n*** SKIPPING SLURM TEST: {why} ***\n");
    false
}

fn on_path(name: &str) -> bool {
    std::env::var_os("PATH")
        .map(|p| {
            std::env::split_paths(&p).chain([PathBuf::from("/usr/sbin")]).any(|d| d.join(name).is_file())
        })
        .unwrap_or(false)
}

fn output(c: &mut Command) -> String {
    let o = c.output().unwrap_or_else(|e| panic!("{c:?}: {e}"));
    assert!(
        o.status.success(),
        "{c:?}: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).trim().to_owned()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The daemons of a one-node cluster, stopped when dropped.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
}

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        for d in ["state", "spool", "logs"] {
            std::fs::create_dir_all(dir.join(d)).unwrap();
        }
        let key = dir.join("munge.key");
        let bytes: Vec<u8> = (0..1024u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
        std::fs::write(&key, bytes).unwrap();
        output(Command::new("chmod").args(["600", key.to_str().unwrap()]));
        let p = |name: &str| dir.join(name).to_str().unwrap().to_owned();
        output(Command::new("munged").args([
            &format!("--socket={}", p("munge.sock")),
            &format!("--key-file={}", p("munge.key")),
            &format!("--pid-file={}", p("munged.pid")),
            &format!("--seed-file={}", p("munge.seed")),
            &format!("--log-file={}", p("munged.log")),
            "--force",
        ]));
        let host = output(Command::new("hostname").arg("-s"));
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let conf = dir.join("slurm.conf");
        std::fs::write(
            &conf,
            format!(
                "ClusterName=duethoi-test\nSlurmctldHost={host}(127.0.0.1)\nSlurmUser=root\nSlurmdUser=root\n\
                 SlurmctldPort={}\nSlurmdPort={}\nAuthType=auth/munge\nCredType=cred/munge\n\
                 AuthInfo=socket={}\nStateSaveLocation={}\nSlurmdSpoolDir={}\nSlurmctldPidFile={}\n\
                 SlurmdPidFile={}\nSlurmctldLogFile={}\nSlurmdLogFile={}\nProctrackType=proctrack/linuxproc\n\
                 TaskPlugin=task/none\nJobAcctGatherType=jobacct_gather/none\n\
                 AccountingStorageType=accounting_storage/none\nJobCompType=jobcomp/none\n\
                 SchedulerType=sched/builtin\nSelectType=select/cons_tres\nSelectTypeParameters=CR_CPU\n\
                 ReturnToService=2\nMpiDefault=none\nSwitchType=switch/none\n\
                 NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN\n\
                 PartitionName=main Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
                free_port(),
                free_port(),
                p("munge.sock"),
                p("state"),
                p("spool"),
                p("slurmctld.pid"),
                p("slurmd.pid"),
                p("slurmctld.log"),
                p("slurmd.log"),
            ),
        )
        .unwrap();
        let cluster = Cluster { dir: dir.to_path_buf(), conf };
        output(cluster.command("slurmctld").arg("-f").arg(&cluster.conf));
        output(cluster.command("slurmd").arg("-f").arg(&cluster.conf));
        // The node reports in within a few seconds.
        let start = Instant::now();
        loop {
            let state = output(cluster.command("sinfo").args(["-h", "-o", "%t"]));
            if state.starts_with("idle") {
                break;
            }
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "the node did not come up: {state}\n{}",
                cluster.logs()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        cluster
    }

    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        for v in
            ["SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_MAX", "SLURM_ARRAY_TASK_COUNT"]
        {
            c.env_remove(v);
        }
        c
    }

    fn logs(&self) -> String {
        ["slurmctld.log", "slurmd.log"]
            .iter()
            .map(|f| format!("--- {f}\n{}", std::fs::read_to_string(self.dir.join(f)).unwrap_or_default()))
            .collect()
    }

    /// Waits until no task of `job` is pending or running.
    fn wait(&self, job: &str) {
        let start = Instant::now();
        loop {
            let queued = output(self.command("squeue").args(["-h", "-j", job, "-o", "%i %T"]));
            if queued.is_empty() {
                return;
            }
            assert!(
                start.elapsed() < Duration::from_secs(600),
                "job {job} still queued: {queued}\n{}",
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for pid in ["slurmd.pid", "slurmctld.pid", "munged.pid"] {
            if let Ok(pid) = std::fs::read_to_string(self.dir.join(pid)) {
                let _ = Command::new("kill").arg(pid.trim()).status();
            }
        }
    }
}

fn manifest_lines(out: &Path, shard: usize) -> usize {
    std::fs::read_to_string(out.join(format!("manifest-{shard}-of-{SHARDS}.jsonl")))
        .map_or(0, |t| t.matches('\n').count())
}

#[test]
fn a_slurm_array_killed_and_resubmitted_merges_into_the_single_run() {
    let tools = ["slurmctld", "slurmd", "sbatch", "squeue", "scancel", "sinfo", "munged"];
    if let Some(tool) = tools.iter().find(|t| !on_path(t)) {
        missing(&format!("{tool} is not installed (apt-get install slurmctld slurmd slurm-client munge)"));
        return;
    }
    if output(&mut Command::new("id").arg("-u")) != "0" {
        missing("slurmd must run as root here");
        return;
    }
    let dir = TempDir::new("slurm", "array");
    let objects = ["laptop", "mug", "box", "bowl", "drawer", "microwave", "cube", "bottle"];
    let lines: Vec<String> = (0..JOBS)
        .map(|k| {
            format!(
                r#"{{"id":"job-{k}","object":"{}","text":"pick up the {} with both hands","seed":{k},"steps":20}}"#,
                objects[k],
                objects[k]
            )
        })
        .collect();
    let jobs = dir.file("jobs.jsonl");
    std::fs::write(&jobs, lines.join("\n") + "\n").unwrap();
    let bin = env!("CARGO_BIN_EXE_duethoi");

    // The reference: one process, all jobs.
    let single = dir.file("single");
    let o = Command::new(bin)
        .args(["batch", jobs.to_str().unwrap(), "--out", single.to_str().unwrap(), "--backend", "cpu"])
        .env_remove("SLURM_ARRAY_TASK_ID")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let cluster = Cluster::start(&dir.file("cluster"));
    let merged = dir.file("merged");
    let script = dir.file("batch.sbatch");
    let logs = dir.file("cluster/logs").display().to_string();
    std::fs::write(
        &script,
        format!(
            "#!/bin/bash\n#SBATCH --cpus-per-task=1\n#SBATCH --output={logs}/task-%a.log\nset -euo pipefail\n\
             echo $$ > {logs}/task-$SLURM_ARRAY_TASK_ID.pid\n\
             exec {bin} batch {} --out {} --shards {SHARDS} --backend cpu\n",
            jobs.display(),
            merged.display()
        ),
    )
    .unwrap();
    let array = output(
        cluster.command("sbatch").args(["--parsable", &format!("--array=0-{}", SHARDS - 1)]).arg(&script),
    );

    // Task 2 is killed outright once the first of its two jobs is recorded.
    let start = Instant::now();
    while manifest_lines(&merged, 2) < 1 {
        assert!(start.elapsed() < Duration::from_secs(600), "task 2 recorded nothing\n{}", cluster.logs());
        std::thread::sleep(Duration::from_millis(10));
    }
    // SIGKILL straight to the process, as the kernel's OOM killer or a lost node would stop it
    // (scancel sends SIGTERM first, which the engine answers by finishing the job in hand).
    let pid = std::fs::read_to_string(dir.file("cluster/logs/task-2.pid")).unwrap();
    output(Command::new("kill").args(["-KILL", pid.trim()]));
    cluster.wait(&array);
    assert_eq!(manifest_lines(&merged, 2), 1, "task 2 was not stopped mid-way");
    let incomplete = std::fs::read_dir(&merged)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with(".glb"));
    assert_eq!(incomplete.count(), JOBS - 1);

    // Submitted again on its own: it finishes its part only.
    let again = output(cluster.command("sbatch").args(["--parsable", "--array=2"]).arg(&script));
    cluster.wait(&again);
    let log = std::fs::read_to_string(dir.file("cluster/logs/task-2.log")).unwrap();
    assert!(log.contains("batch shard 2/4: 2 of the file's 8 jobs; 1 already done, 1 generated"), "{log}");

    for k in 0..JOBS {
        let name = format!("job-{k}.glb");
        let (a, b) = (std::fs::read(single.join(&name)).unwrap(), std::fs::read(merged.join(&name)));
        assert!(b.is_ok_and(|b| a == b), "{name} differs from the single run");
    }
    for e in std::fs::read_dir(&merged).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.starts_with('.'), "{name} left behind");
    }
    assert_eq!((0..SHARDS).map(|i| manifest_lines(&merged, i)).sum::<usize>(), JOBS);
    drop(cluster);
}
