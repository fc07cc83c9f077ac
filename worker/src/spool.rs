//! The local spool: every outcome is written here before it is delivered and removed once the
//! coordinator has acknowledged it, so a worker restarted after a coordinator outage still
//! delivers what it finished.
//!
//! Layout: `<root>/<worker_id>/job-<job>-a<attempt>.json`, the outcome, and beside a done one
//! `job-<job>-a<attempt>.model`, its model file (written first, so an outcome is never there
//! without its model); plus a `.lock` file that the running worker holds locked and an `.owner`
//! file naming it (host, process id, process start time). The default root is in the user's own state directory
//! (`$XDG_STATE_HOME/dha/spool/<namespace>/<host>`), never shared with other users.
//!
//! A worker starting up adopts the entries of a sibling directory and delivers them under their
//! original worker id only when that directory's owner is provably gone: its lock is free *and*
//! its `.owner` names a process of this host that no longer runs (no such process, or one that
//! started at another time). A lock that looks free is not proof on its own: file locks do not
//! reach across hosts on every network file system. Entries are written to a temporary name
//! and renamed, so a reader never sees half a file; they are not fsynced (a process crash loses
//! nothing, a power cut may).

use std::fs::{self, File};
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use dha_proto::{Delivery, MetricPoint};
use serde::{Deserialize, Serialize};
use tracing::{info, warn};

/// One outcome waiting for its acknowledgement, with every metric point of the attempt (sent
/// only when the coordinator asks for them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpoolEntry {
    pub delivery: Delivery,
    pub metrics: Vec<MetricPoint>,
}

/// A worker's spool directory, locked while the worker lives.
#[derive(Debug)]
pub struct Spool {
    root: PathBuf,
    dir: PathBuf,
    _lock: File,
}

fn entry_name(job_id: i64, attempt: u32) -> String {
    format!("job-{job_id}-a{attempt}.json")
}

fn model_name(job_id: i64, attempt: u32) -> String {
    format!("job-{job_id}-a{attempt}.model")
}

/// Writes `bytes` to `path` through a temporary name, so a reader never sees half a file.
fn write_whole(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    fs::write(&tmp, bytes)?;
    fs::rename(&tmp, path)
}

fn remove_if_there(path: &Path) -> io::Result<()> {
    match fs::remove_file(path) {
        Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

impl Spool {
    /// The default root: `<state dir>/dha/spool/<namespace>/<host>`, the state directory being
    /// the user's own (`$XDG_STATE_HOME`, else `~/.local/state`; the local data directory on
    /// systems without one), so no other user's worker sees it. Falls back to a per-user
    /// directory under the temporary directory when the user has no home.
    pub fn default_root(namespace: &str) -> PathBuf {
        let host = gethostname::gethostname().to_string_lossy().into_owned();
        let base = dirs::state_dir().or_else(dirs::data_local_dir).map_or_else(
            || std::env::temp_dir().join(format!("dha-{}", whoami_fallback())).join("spool"),
            |d| d.join("dha").join("spool"),
        );
        base.join(namespace).join(host)
    }

    /// Creates and locks `<root>/<worker_id>`, or takes over the directory of a dead worker of
    /// the same id (its entries stay). Fails if another live worker holds it.
    ///
    /// Race-free against workers starting at the same time and adopting orphans: a new
    /// directory is created under a hidden temporary name (which adopters skip), locked, and
    /// only then renamed into place; an existing one counts as ours only if, after locking, its
    /// `.lock` is still the file we locked (an adopter may have removed the directory
    /// meanwhile). An adopter holds a dead worker's lock for a moment, so a failed lock is
    /// retried for about two seconds before it is reported.
    pub fn open(root: &Path, worker_id: &str) -> io::Result<Spool> {
        create_private_dir_all(root)?;
        let dir = root.join(worker_id);
        let deadline = Instant::now() + Duration::from_secs(2);
        loop {
            match try_take(&dir)? {
                Take::Ours(lock) => {
                    Owner::current().write(&dir)?;
                    return Ok(Spool { root: root.to_owned(), dir, _lock: lock });
                }
                Take::Missing => {
                    let tmp = root.join(format!(".new-{worker_id}-{}-{}", std::process::id(), unique()));
                    fs::create_dir(&tmp)?;
                    let lock = lock_file(&tmp)?;
                    lock.try_lock().map_err(io::Error::other)?;
                    Owner::current().write(&tmp)?;
                    match fs::rename(&tmp, &dir) {
                        Ok(()) => return Ok(Spool { root: root.to_owned(), dir, _lock: lock }),
                        // Somebody created it first: look again.
                        Err(_) if dir.exists() => {
                            let _ = fs::remove_dir_all(&tmp);
                        }
                        Err(e) => {
                            let _ = fs::remove_dir_all(&tmp);
                            return Err(e);
                        }
                    }
                }
                Take::Busy if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
                Take::Busy => {
                    return Err(io::Error::new(
                        io::ErrorKind::WouldBlock,
                        format!("spool {} is in use by another worker with the same id", dir.display()),
                    ));
                }
            }
        }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes an entry (replacing one of the same attempt), its model file first.
    pub fn write(&self, entry: &SpoolEntry, model: Option<&[u8]>) -> io::Result<PathBuf> {
        let d = &entry.delivery;
        if let Some(bytes) = model {
            write_whole(&self.dir.join(model_name(d.job_id, d.attempt)), bytes)?;
        }
        let path = self.dir.join(entry_name(d.job_id, d.attempt));
        write_whole(&path, &serde_json::to_vec(entry).map_err(io::Error::other)?)?;
        Ok(path)
    }

    /// The model file spooled with an entry, if there is one.
    pub fn model(&self, job_id: i64, attempt: u32) -> io::Result<Option<Vec<u8>>> {
        match fs::read(self.dir.join(model_name(job_id, attempt))) {
            Ok(bytes) => Ok(Some(bytes)),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Forgets an acknowledged entry and its model (missing ones are fine).
    pub fn remove(&self, job_id: i64, attempt: u32) -> io::Result<()> {
        remove_if_there(&self.dir.join(entry_name(job_id, attempt)))?;
        remove_if_there(&self.dir.join(model_name(job_id, attempt)))
    }

    /// Keeps an entry the coordinator refused for good, renamed `.rejected` (its model
    /// `.model.rejected`), for a human.
    pub fn reject(&self, job_id: i64, attempt: u32) -> io::Result<()> {
        let model = self.dir.join(model_name(job_id, attempt));
        if model.exists() {
            fs::rename(&model, model.with_extension("model.rejected"))?;
        }
        let path = self.dir.join(entry_name(job_id, attempt));
        fs::rename(&path, path.with_extension("rejected"))
    }

    /// Entries waiting in this spool; unreadable files are renamed `.rejected` and skipped.
    pub fn pending(&self) -> io::Result<Vec<SpoolEntry>> {
        let mut out = Vec::new();
        for item in fs::read_dir(&self.dir)? {
            let path = item?.path();
            if path.extension().is_none_or(|e| e != "json") {
                continue;
            }
            match fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string()))
            {
                Ok(entry) => out.push(entry),
                Err(e) => {
                    warn!(path = %path.display(), error = %e, "unreadable spool entry set aside");
                    let _ = fs::rename(&path, path.with_extension("rejected"));
                }
            }
        }
        out.sort_by_key(|e: &SpoolEntry| (e.delivery.job_id, e.delivery.attempt));
        Ok(out)
    }

    /// Removes this worker's directory if nothing waits in it (a clean shutdown).
    pub fn close(self) -> io::Result<()> {
        let waiting = fs::read_dir(&self.dir)?.flatten().any(|f| !f.file_name().to_string_lossy().starts_with('.'));
        if !waiting {
            fs::remove_dir_all(&self.dir)?;
        }
        Ok(())
    }

    /// Moves the entries of dead workers' spools (siblings whose lock is free and whose owner
    /// is provably gone, see the module documentation) into this one and removes their
    /// directories. Returns how many entries were adopted.
    pub fn adopt_orphans(&self) -> io::Result<usize> {
        let mut adopted = 0;
        let Ok(siblings) = fs::read_dir(&self.root) else {
            return Ok(0);
        };
        for item in siblings {
            let item = item?;
            let dir = item.path();
            if dir == self.dir || !dir.is_dir() || item.file_name().to_string_lossy().starts_with('.') {
                continue; // ours, not a spool, or one being created
            }
            let Ok(Take::Ours(lock)) = try_take(&dir) else {
                continue; // its worker is alive (or it is gone already)
            };
            match Owner::read(&dir) {
                Some(owner) if owner.is_gone() => {}
                owner => {
                    info!(dir = %dir.display(), ?owner, "a spool whose owner cannot be shown to be gone is left alone");
                    continue;
                }
            }
            // Models first: an outcome is never without its model, here either.
            for ext in ["model", "json"] {
                for entry in fs::read_dir(&dir)? {
                    let path = entry?.path();
                    if path.extension().is_some_and(|e| e == ext)
                        && let Some(name) = path.file_name()
                    {
                        fs::rename(&path, self.dir.join(name))?;
                        adopted += usize::from(ext == "json");
                    }
                }
            }
            // Moved out of sight (adopters skip hidden names, and a worker of that id finds
            // nothing to wait for) while still locked, then removed.
            let gone = self.root.join(format!(".gone-{}-{}", std::process::id(), unique()));
            match fs::rename(&dir, &gone) {
                Ok(()) => {
                    if let Err(e) = fs::remove_dir_all(&gone) {
                        warn!(dir = %gone.display(), error = %e, "cannot remove an adopted spool");
                    }
                }
                Err(e) => warn!(dir = %dir.display(), error = %e, "cannot remove an adopted spool"),
            }
            drop(lock);
        }
        if adopted > 0 {
            info!(entries = adopted, "adopted undelivered outcomes of earlier workers");
        }
        Ok(adopted)
    }
}

/// Who created a spool directory.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct Owner {
    host: String,
    pid: u32,
    /// The process's start time (`/proc/<pid>/stat`, clock ticks since boot), where known.
    started: Option<u64>,
}

const OWNER: &str = ".owner";

impl Owner {
    fn current() -> Owner {
        let pid = std::process::id();
        Owner { host: gethostname::gethostname().to_string_lossy().into_owned(), pid, started: start_time(pid) }
    }

    fn write(&self, dir: &Path) -> io::Result<()> {
        let tmp = dir.join(".owner.tmp");
        fs::write(&tmp, serde_json::to_vec(self).map_err(io::Error::other)?)?;
        fs::rename(tmp, dir.join(OWNER))
    }

    fn read(dir: &Path) -> Option<Owner> {
        serde_json::from_slice(&fs::read(dir.join(OWNER)).ok()?).ok()
    }

    /// Provably gone: a process of this host that no longer runs, or whose process id now
    /// belongs to a process started at another time. Never true for another host's process,
    /// or where process start times cannot be read.
    fn is_gone(&self) -> bool {
        if self.host != gethostname::gethostname().to_string_lossy() {
            return false;
        }
        if !Path::new("/proc/self/stat").exists() {
            return false;
        }
        match (start_time(self.pid), self.started) {
            (None, _) => true,
            (Some(now), Some(then)) => now != then,
            (Some(_), None) => false,
        }
    }
}

/// Start time of process `pid` (field 22 of `/proc/<pid>/stat`), if it runs and the system
/// says.
fn start_time(pid: u32) -> Option<u64> {
    let stat = fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is parenthesised and may hold spaces: count after its end.
    let rest = &stat[stat.rfind(')')? + 2..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

/// A name for the user when there is no home directory to go by.
/// The user's name from the environment (`user` when it names none).
pub(crate) fn whoami_fallback() -> String {
    std::env::var("USER").or_else(|_| std::env::var("LOGNAME")).unwrap_or_else(|_| "user".to_owned())
}

/// `fs::create_dir_all`, the directories created readable by their owner only.
fn create_private_dir_all(dir: &Path) -> io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::DirBuilderExt;
        fs::DirBuilder::new().recursive(true).mode(0o700).create(dir)
    }
    #[cfg(not(unix))]
    {
        fs::create_dir_all(dir)
    }
}

/// What locking an existing spool directory found.
enum Take {
    /// Locked by us, and still the directory's lock file.
    Ours(File),
    /// Locked by a live worker (or an adopter, for a moment).
    Busy,
    /// No such directory (or it went away while we looked).
    Missing,
}

fn lock_file(dir: &Path) -> io::Result<File> {
    File::options().create(true).truncate(false).write(true).open(dir.join(".lock"))
}

/// Locks `dir/.lock` if the directory exists, without creating the directory.
fn try_take(dir: &Path) -> io::Result<Take> {
    let lock = match File::options().write(true).open(dir.join(".lock")) {
        Ok(f) => f,
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            if !dir.is_dir() {
                return Ok(Take::Missing);
            }
            // A directory without a lock file (created by hand, or its creator died at once).
            match lock_file(dir) {
                Ok(f) => f,
                Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Take::Missing),
                Err(e) => return Err(e),
            }
        }
        Err(e) => return Err(e),
    };
    match lock.try_lock() {
        Ok(()) => {}
        Err(fs::TryLockError::WouldBlock) => return Ok(Take::Busy),
        Err(fs::TryLockError::Error(e)) => return Err(e),
    }
    // The lock counts only if the path still names the file we locked.
    match fs::metadata(dir.join(".lock")) {
        Ok(m) if same_file(&m, &lock.metadata()?) => Ok(Take::Ours(lock)),
        Ok(_) => Ok(Take::Busy),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(Take::Missing),
        Err(e) => Err(e),
    }
}

#[cfg(unix)]
fn same_file(a: &fs::Metadata, b: &fs::Metadata) -> bool {
    use std::os::unix::fs::MetadataExt;
    a.dev() == b.dev() && a.ino() == b.ino()
}

#[cfg(not(unix))]
fn same_file(_: &fs::Metadata, _: &fs::Metadata) -> bool {
    true
}

/// A number that differs between calls in this process.
fn unique() -> u64 {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    (NEXT.fetch_add(1, Ordering::Relaxed) << 32) | u64::from(nanos)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dha_proto::Outcome;

    fn entry(worker: &str, job_id: i64) -> SpoolEntry {
        SpoolEntry {
            delivery: Delivery {
                worker_id: worker.into(),
                job_id,
                attempt: 1,
                outcome: Outcome::Released,
                metric_count: 1,
                metrics: None,
                provenance: None,
            },
            metrics: vec![MetricPoint { step: 0, name: "x".into(), value: f64::NAN }],
        }
    }

    /// The process id of a process that has exited.
    fn dead_pid() -> u32 {
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        pid
    }

    /// Makes `dir` look like the spool of a worker process of this host that has died.
    fn orphan(dir: &Path) {
        Owner { host: gethostname::gethostname().to_string_lossy().into_owned(), pid: dead_pid(), started: Some(1) }
            .write(dir)
            .unwrap();
    }

    #[test]
    fn write_read_remove_and_adopt() {
        let root = tempfile::tempdir().unwrap();
        let a = Spool::open(root.path(), "a").unwrap();
        assert!(Spool::open(root.path(), "a").is_err(), "locked while alive");
        a.write(&entry("a", 1), Some(b"model one")).unwrap();
        a.write(&entry("a", 2), Some(b"model two")).unwrap();
        assert_eq!(a.model(2, 1).unwrap().as_deref(), Some(&b"model two"[..]));
        a.remove(1, 1).unwrap();
        a.remove(1, 1).unwrap();
        let pending = a.pending().unwrap();
        assert_eq!(pending.len(), 1);
        assert!(pending[0].metrics[0].value.is_nan());
        let b = Spool::open(root.path(), "b").unwrap();
        assert_eq!(b.adopt_orphans().unwrap(), 0, "a is alive");
        let a_dir = a.dir().to_owned();
        drop(a);
        // Its lock is free, but its owner (this process) still runs: not provably gone.
        assert_eq!(b.adopt_orphans().unwrap(), 0, "a's owner process still runs");
        orphan(&a_dir);
        assert_eq!(b.adopt_orphans().unwrap(), 1);
        let adopted = b.pending().unwrap();
        assert_eq!(adopted[0].delivery.worker_id, "a");
        assert_eq!(b.model(2, 1).unwrap().as_deref(), Some(&b"model two"[..]), "the model moves with its outcome");
        assert_eq!(b.model(1, 1).unwrap(), None, "a removed entry's model is gone too");
        assert!(!root.path().join("a").exists());
        fs::write(b.dir().join("job-9-a1.json"), b"{").unwrap();
        assert_eq!(b.pending().unwrap().len(), 1);
        assert!(b.dir().join("job-9-a1.rejected").exists());
        let dir = b.dir().to_owned();
        b.close().unwrap();
        assert!(dir.exists(), "entries wait in it");
        let c = Spool::open(root.path(), "c").unwrap();
        let dir = c.dir().to_owned();
        c.close().unwrap();
        assert!(!dir.exists());
    }

    #[test]
    fn only_provably_dead_owners_lose_their_spool() {
        let root = tempfile::tempdir().unwrap();
        let me = Spool::open(root.path(), "me").unwrap();
        let job = std::cell::Cell::new(10);
        let make = |name: &str, owner: Option<Owner>| {
            let dir = root.path().join(name);
            job.set(job.get() + 1);
            {
                let s = Spool::open(root.path(), name).unwrap();
                s.write(&entry(name, job.get()), None).unwrap();
            }
            match owner {
                Some(o) => o.write(&dir).unwrap(),
                None => fs::remove_file(dir.join(OWNER)).unwrap(),
            }
            dir
        };
        let host = gethostname::gethostname().to_string_lossy().into_owned();
        // Another host's worker (a shared home directory): its lock proves nothing here.
        let remote = make("remote", Some(Owner { host: "elsewhere".into(), pid: dead_pid(), started: Some(1) }));
        // No owner file (made by hand, or by an older release): not provable.
        let unknown = make("unknown", None);
        // A live process of this host (this one), lock free or not.
        let alive = make("alive", Some(Owner::current()));
        // A dead process of this host.
        let dead = make("dead", Some(Owner { host: host.clone(), pid: dead_pid(), started: Some(1) }));
        // A reused process id: the pid runs, but it is a process started at another time.
        let reused = make("reused", Some(Owner { host, pid: std::process::id(), started: Some(u64::MAX) }));
        assert_eq!(me.adopt_orphans().unwrap(), 2);
        for kept in [&remote, &unknown, &alive] {
            let entries = fs::read_dir(kept)
                .unwrap()
                .flatten()
                .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
                .count();
            assert_eq!(entries, 1, "{} was adopted", kept.display());
        }
        assert!(!dead.exists() && !reused.exists());
        let adopted: Vec<String> = me.pending().unwrap().into_iter().map(|e| e.delivery.worker_id).collect();
        assert_eq!(adopted, ["dead", "reused"]);
    }

    #[test]
    fn the_default_spool_is_the_users_own() {
        let root = Spool::default_root("ns");
        let tmp = std::env::temp_dir();
        assert!(!root.starts_with(tmp.join("dha-spool")), "{}", root.display());
        assert!(root.ends_with(Path::new("ns").join(gethostname::gethostname())), "{}", root.display());
        if let Some(state) = dirs::state_dir().or_else(dirs::data_local_dir) {
            assert!(root.starts_with(state), "{}", root.display());
        }
    }

    #[test]
    fn workers_starting_together_never_take_each_others_spool() {
        // Eight workers start at once in one namespace, each adopting orphans while the others
        // create their directories; a dead worker's entry must be adopted exactly once.
        for round in 0..20 {
            let root = tempfile::tempdir().unwrap();
            {
                let dead = Spool::open(root.path(), "dead").unwrap();
                dead.write(&entry("dead", 7), None).unwrap();
            }
            orphan(&root.path().join("dead"));
            let spools: Vec<Spool> = std::thread::scope(|s| {
                let handles: Vec<_> = (0..8)
                    .map(|i| {
                        let root = root.path();
                        s.spawn(move || {
                            let spool = Spool::open(root, &format!("w{i}")).unwrap();
                            spool.adopt_orphans().unwrap();
                            spool
                        })
                    })
                    .collect();
                handles.into_iter().map(|h| h.join().unwrap()).collect()
            });
            let mut adopted = 0;
            for (i, spool) in spools.iter().enumerate() {
                assert_eq!(spool.dir(), root.path().join(format!("w{i}")), "round {round}");
                assert!(spool.dir().join(".lock").exists(), "round {round}: w{i} lost its directory");
                spool.write(&entry(&format!("w{i}"), 1), None).unwrap();
                adopted += spool.pending().unwrap().iter().filter(|e| e.delivery.worker_id == "dead").count();
            }
            assert_eq!(adopted, 1, "round {round}");
            assert!(!root.path().join("dead").exists(), "round {round}");
        }
    }
}
