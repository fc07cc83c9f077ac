//! Slurm, for real: a one-node cluster configured in a temporary directory (its own munge key
//! and munged, slurmctld and slurmd as root, proctrack/linuxproc and task/none: no cgroups),
//! the shipped `experiments/cluster/worker.slurm` submitted unchanged with `sbatch` as a job
//! array against a running coordinator (on loopback, with credentials), one array task
//! preempted mid-job as a preemptible partition does it (`scancel --signal=TERM`, then
//! `scontrol requeue`): its job resumes from the checkpoint the worker saved on SIGTERM. Prints
//! `sacct` and `dha status` at the end.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use dha_db::{AttemptOutcome, AttemptRow};
use dha_test_support::{free_port, results};

use crate::harness::{DHA, Expected, JobKey, Proc, loopback_reference, tiny_sweep_epochs, wait_for};

fn require(program: &str) {
    let found =
        Command::new("sh").args(["-c", &format!("command -v {program}")]).output().is_ok_and(|o| o.status.success());
    assert!(found, "{program} is missing: `apt-get install -y slurm-wlm munge` (.ci/run does it)");
}

/// The Slurm daemons and the coordinator; on drop every array job is cancelled first, so no
/// job step outlives the test, then the daemons are stopped.
struct Cluster {
    dir: tempfile::TempDir,
    conf: PathBuf,
    daemons: Vec<Proc>,
    coordinator: Option<Proc>,
}

impl Cluster {
    fn slurm(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf).current_dir(self.dir.path()).stdin(Stdio::null());
        c
    }

    fn run(&self, program: &str, args: &[&str]) -> Output {
        let out = self.slurm(program).args(args).output().unwrap();
        assert!(out.status.success(), "{program} {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
        out
    }

    fn spawn(&mut self, name: &str, program: &str, args: &[String]) -> Proc {
        let log = self.dir.path().join(format!("{name}.log"));
        let mut command = self.slurm(program);
        command.args(args).env("RUST_LOG", "info,zenoh=warn");
        let mut proc = Proc::spawn(name, command, &log);
        // The cluster prints every log itself when a test fails.
        proc.tail = 0;
        proc
    }

    fn squeue_empty(&self) -> bool {
        let out = self.slurm("squeue").args(["-h", "-o", "%i"]).output().unwrap();
        out.status.success() && String::from_utf8_lossy(&out.stdout).trim().is_empty()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = self.slurm("scancel").args(["--user", "root"]).output();
        for _ in 0..150 {
            if self.squeue_empty() {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        if std::thread::panicking() {
            for p in self.daemons.iter().chain(self.coordinator.iter()) {
                eprintln!("----- {} -----\n{}", p.name, p.log_text());
            }
            for e in fs::read_dir(self.dir.path()).into_iter().flatten().flatten() {
                if e.file_name().to_string_lossy().starts_with("slurm-") {
                    eprintln!(
                        "----- {} -----\n{}",
                        e.path().display(),
                        fs::read_to_string(e.path()).unwrap_or_default()
                    );
                }
            }
        }
        self.coordinator.take();
        // slurmd, then slurmctld, then munged.
        while let Some(p) = self.daemons.pop() {
            drop(p);
        }
    }
}

fn start_cluster() -> Cluster {
    crate::netns::require_root();
    for p in ["munged", "mungekey", "slurmctld", "slurmd", "sbatch", "scancel", "scontrol", "sacct", "squeue"] {
        require(p);
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_owned();
    let path = |n: &str| d.join(n).display().to_string();
    // munged wants the socket's directory reachable by everyone.
    Command::new("chmod").args(["755", d.to_str().unwrap()]).status().unwrap();
    let key = Command::new("mungekey").args(["--create", "--keyfile", &path("munge.key")]).output().unwrap();
    assert!(key.status.success(), "mungekey: {}", String::from_utf8_lossy(&key.stderr));
    let host =
        String::from_utf8(Command::new("hostname").arg("-s").output().unwrap().stdout).unwrap().trim().to_owned();
    for sub in ["state", "spool", "home/.dha", "tmp"] {
        fs::create_dir_all(d.join(sub)).unwrap();
    }
    let conf = d.join("slurm.conf");
    fs::write(
        &conf,
        format!(
            "ClusterName=dha\nSlurmctldHost={host}(127.0.0.1)\nSlurmUser=root\nSlurmdUser=root\n\
             SlurmctldPort={}\nSlurmdPort={}\nAuthType=auth/munge\nAuthInfo=socket={}\nCredType=cred/munge\n\
             StateSaveLocation={}\nSlurmdSpoolDir={}\nSlurmctldPidFile={}\nSlurmdPidFile={}\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nSelectType=select/cons_tres\n\
             SelectTypeParameters=CR_CPU\nJobCompType=jobcomp/filetxt\nJobCompLoc={}\n\
             AccountingStorageType=accounting_storage/none\nJobAcctGatherType=jobacct_gather/none\n\
             MpiDefault=none\nReturnToService=2\nSlurmdParameters=config_overrides\nKillWait=5\n\
             NodeName={host} NodeAddr=127.0.0.1 CPUs=2 State=UNKNOWN\n\
             PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
            free_port(),
            free_port(),
            path("munge.sock"),
            path("state"),
            path("spool"),
            path("slurmctld.pid"),
            path("slurmd.pid"),
            path("jobcomp.txt"),
        ),
    )
    .unwrap();
    let mut c = Cluster { dir, conf: conf.clone(), daemons: Vec::new(), coordinator: None };
    let munged = c.spawn(
        "munged",
        "munged",
        &[
            "-F".into(),
            "-f".into(),
            format!("--key-file={}", path("munge.key")),
            format!("--socket={}", path("munge.sock")),
            format!("--pid-file={}", path("munged.pid")),
            format!("--log-file={}", path("munged.log")),
            format!("--seed-file={}", path("munged.seed")),
        ],
    );
    c.daemons.push(munged);
    wait_for("munged's socket", Duration::from_secs(10), || d.join("munge.sock").exists());
    let conf_s = conf.display().to_string();
    let ctld = c.spawn("slurmctld", "slurmctld", &["-D".into(), "-f".into(), conf_s.clone()]);
    c.daemons.push(ctld);
    let slurmd = c.spawn("slurmd", "slurmd", &["-D".into(), "-f".into(), conf_s, "-N".into(), host]);
    c.daemons.push(slurmd);
    wait_for("the Slurm node to be idle", Duration::from_secs(30), || {
        let out = c.slurm("sinfo").args(["-h", "-o", "%t"]).output().unwrap();
        String::from_utf8_lossy(&out.stdout).trim() == "idle"
    });
    c
}

fn attempts(db: &Path) -> Vec<AttemptRow> {
    results::attempts(db)
}

#[test]
fn the_shipped_slurm_script_runs_a_worker_array_and_a_preempted_task_requeued_resumes_its_job() {
    let src = tiny_sweep_epochs("slurm", 2, 100);
    let reference: std::collections::BTreeMap<JobKey, Expected> = loopback_reference("slurm", &src);
    let mut c = start_cluster();
    let d = c.dir.path().to_owned();
    let db = d.join("results.db");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let namespace = format!("slurm-{}", std::process::id());
    fs::write(d.join("users.txt"), "worker:w-secret\nclient:c-secret\n").unwrap();
    // worker.slurm passes $HOME/.dha/worker.cred to the workers when it exists.
    fs::write(d.join("home/.dha/worker.cred"), "worker:w-secret\n").unwrap();
    fs::write(d.join("client.cred"), "client:c-secret\n").unwrap();
    let coordinator = c.spawn(
        "coordinator",
        DHA,
        &[
            "coordinator".into(),
            "--db".into(),
            db.display().to_string(),
            "--listen".into(),
            endpoint.clone(),
            "--namespace".into(),
            namespace.clone(),
            "--users".into(),
            d.join("users.txt").display().to_string(),
            "--lease-secs".into(),
            "10".into(),
            "--grace-secs".into(),
            "2".into(),
        ],
    );
    c.coordinator = Some(coordinator);
    wait_for("the coordinator's database", Duration::from_secs(30), || db.exists());
    // The README's command, with the array and CPUs sized for this one small node.
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/cluster/worker.slurm");
    let bin = Path::new(DHA).parent().unwrap().display().to_string();
    let out = c
        .slurm("sbatch")
        .args([&format!("--export=ALL,DHA_CONNECT={endpoint}"), "--array=0-1", "--cpus-per-task=1"])
        .arg(&script)
        .env("PATH", format!("{bin}:{}", std::env::var("PATH").unwrap_or_default()))
        .env("HOME", d.join("home"))
        .env("TMPDIR", d.join("tmp"))
        .env("DHA_NAMESPACE", &namespace)
        .output()
        .unwrap();
    assert!(out.status.success(), "sbatch: {}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let job: String = stdout.trim().rsplit(' ').next().unwrap().to_owned();
    assert!(job.parse::<u64>().is_ok(), "sbatch said: {stdout}");
    let sweep = d.join("slurm.toml");
    fs::write(&sweep, &src).unwrap();
    let cred = d.join("client.cred").display().to_string();
    let client = |cmd: &str, args: &[&str]| {
        Command::new(DHA)
            .arg(cmd)
            .args(args)
            .args(["--connect", &endpoint, "--namespace", &namespace, "--credentials", &cred, "--timeout", "30"])
            .env("RUST_LOG", "warn")
            .output()
            .unwrap()
    };
    let out = client("launch", &[sweep.to_str().unwrap()]);
    assert!(out.status.success(), "launch: {}", String::from_utf8_lossy(&out.stderr));
    // Task 0's worker holds a job and has trained some epochs of it: preempt that array task
    // as a preemptible partition does, SIGTERM first (the worker checkpoints its jobs and gives
    // them back), then requeue it.
    let task0 = format!("slurm-{job}-0");
    let mut held = None;
    wait_for("array task 0 to hold a job with epochs trained", Duration::from_secs(60), || {
        held = attempts(&db).into_iter().find(|a| a.worker_id == task0 && a.outcome.is_none());
        held.as_ref().is_some_and(|h| results::metric_counts(&db).get(&(h.job_id, h.attempt)).is_some_and(|&n| n >= 6))
    });
    let held = held.unwrap();
    c.run("scancel", &["--signal=TERM", &format!("{job}_0")]);
    wait_for("the preempted task's job to be given back", Duration::from_secs(30), || {
        attempts(&db).iter().any(|a| a.job_id == held.job_id && a.attempt == held.attempt && a.outcome.is_some())
    });
    let ended = attempts(&db).into_iter().find(|a| a.job_id == held.job_id && a.attempt == held.attempt).unwrap();
    assert_eq!(ended.outcome, Some(AttemptOutcome::Released), "{ended:?}");
    wait_for("task 0 to end after its worker gave its jobs back", Duration::from_secs(30), || {
        let out = c.slurm("squeue").args(["-h", "-o", "%i", "-j", &format!("{job}_0")]).output().unwrap();
        String::from_utf8_lossy(&out.stdout).trim().is_empty()
    });
    c.run("scontrol", &["requeue", &format!("{job}_0")]);
    let squeue = c.run("squeue", &[]);
    wait_for("the sweep to finish", Duration::from_secs(120), || {
        let out = client("status", &["--json", "--sweep", "slurm"]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
        v["sweeps"][0]["done"] == 4
    });
    let status = client("status", &[]);
    assert!(status.status.success());
    let redone = attempts(&db);
    let redo = redone.iter().find(|a| a.job_id == held.job_id && a.outcome == Some(AttemptOutcome::Done)).unwrap();
    let of_job = results::job_attempts(&db, held.job_id);
    eprintln!("----- attempts of job {} (held by task 0 at the preemption) -----\n{of_job:#?}", held.job_id);
    // It continued from the checkpoint the preempted worker saved, not from epoch 0.
    let resumed = of_job.iter().find(|a| a.attempt == redo.attempt).and_then(|a| a.resumed);
    let resumed = resumed.unwrap_or_else(|| panic!("the preempted job did not resume: {of_job:#?}"));
    assert_eq!(resumed.from_attempt, held.attempt, "{of_job:#?}");
    assert!(resumed.epoch >= 1, "{of_job:#?}");
    // The preempted task is back in the queue (Slurm holds a requeued job a while before it
    // may start again).
    let mut shown = String::new();
    wait_for("the preempted task to be requeued", Duration::from_secs(30), || {
        let out = c.slurm("scontrol").args(["show", "job", &format!("{job}_0")]).output().unwrap();
        shown = String::from_utf8_lossy(&out.stdout).into_owned();
        shown.contains("Restarts=1") && (shown.contains("JobState=PENDING") || shown.contains("JobState=RUNNING"))
    });
    eprintln!("----- scontrol show job {job}_0 after the requeue -----\n{shown}");
    let status = client("status", &[]);
    assert!(status.status.success());
    let shown = String::from_utf8_lossy(&status.stdout).into_owned();
    assert!(shown.contains(&format!("1 ({} epochs saved)", resumed.epoch)), "{shown}");
    // The exactly-once and bit-identity checks, on this database.
    crate::harness::assert_db(&db, "slurm", &reference);
    c.run("scancel", &[&job]);
    wait_for("the array to end", Duration::from_secs(30), || c.squeue_empty());
    let sacct = c.run("sacct", &["--completion"]);
    eprintln!(
        "----- squeue after scancel {job}_0 -----\n{}----- sacct --completion -----\n{}----- dha status -----\n{}",
        String::from_utf8_lossy(&squeue.stdout),
        String::from_utf8_lossy(&sacct.stdout),
        String::from_utf8_lossy(&status.stdout)
    );
    let sacct = String::from_utf8_lossy(&sacct.stdout);
    assert!(sacct.matches("CANCELLED").count() >= 2, "{sacct}");
    // sacct reads the job completion file without the array fields; the file has them.
    let records = fs::read_to_string(d.join("jobcomp.txt")).unwrap();
    let field =
        |r: &str, k: &str| r.split_whitespace().find_map(|w| w.strip_prefix(&format!("{k}="))).unwrap_or("").to_owned();
    let mut tasks: Vec<(String, String, String, String)> = records
        .lines()
        .filter(|r| field(r, "ArrayJobId") == job)
        .map(|r| (field(r, "ArrayTaskId"), field(r, "JobState"), field(r, "StartTime"), field(r, "EndTime")))
        .collect();
    tasks.sort();
    eprintln!("----- array {job} (job completion records) -----");
    for (task, state, start, end) in &tasks {
        eprintln!("{job}_{task} {state} {start} {end}");
    }
    let states: Vec<(&str, &str)> = tasks.iter().map(|t| (t.0.as_str(), t.1.as_str())).collect();
    // Task 0 ran to its worker's clean exit after the SIGTERM, was requeued, and was cancelled
    // while it waited to start again; task 1 ran until the end.
    for want in [("0", "COMPLETED"), ("0", "CANCELLED"), ("1", "CANCELLED")] {
        assert!(states.contains(&want), "{want:?} in {records}");
    }
}
