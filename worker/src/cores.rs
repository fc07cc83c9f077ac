//! The idle cores of a machine, lent between the running jobs of the workers on it, so that a
//! sweep's last jobs do not each run on one core while the cores of idle slots wait.
//!
//! A worker lends the threads of its idle slots (`idle slots x threads per job`) as *loan
//! files* in a directory that every worker of the machine (and user) shares: `lend-<id>-<k>`,
//! one per thread, where `<id>` names the lending worker's process. A running job borrows a
//! thread by taking an exclusive lock on a loan file (`flock`: the kernel releases it when the
//! borrower dies), and gives it back when the lender *recalls* it by removing the file: the
//! borrower sees its locked file unlinked (no links left) at its next check and lets go. A
//! job's extra threads ([`dha_koopman::par::ExtraThreads`]) change only at batch boundaries and
//! never change a number.
//!
//! A lender holds `alive-<id>` locked while it runs; a loan file whose lender's `alive` file is
//! unlocked or gone is stale (the lender was killed) and is removed by the next borrower that
//! finds it. A slot that gets a job recalls its loans at once, so a borrowed core is shared for
//! at most one check interval and one batch of the borrower.
//!
//! Only what the workers were configured to use is lent (their slots times threads per job), so
//! lending never runs more threads at once than the workers' own configuration would.

use std::collections::HashSet;
use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// A worker's view of its machine's loan directory.
#[derive(Debug)]
pub struct Cores {
    dir: PathBuf,
    id: String,
    /// `alive-<id>`, locked for the worker's life.
    _alive: File,
    /// Loan files of this worker that exist now: `lend-<id>-<k>` for `k < lent`.
    lent: usize,
}

/// One thread borrowed: a loan file locked by the borrower.
#[derive(Debug)]
pub struct Loan {
    path: PathBuf,
    file: File,
}

impl Loan {
    /// Whether the lender took it back (removed the file) or the file cannot be read.
    fn recalled(&self) -> bool {
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            self.file.metadata().map_or(true, |m| m.nlink() == 0)
        }
        #[cfg(not(unix))]
        {
            !self.path.exists()
        }
    }
}

impl Cores {
    /// Joins the loan directory `dir` (created if missing) as the worker `worker_id`.
    pub fn open(dir: &Path, worker_id: &str) -> io::Result<Cores> {
        fs::create_dir_all(dir)?;
        // Unique among the processes of the machine, live or dead: the process and the time.
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        let id = format!("{:x}{:x}", std::process::id(), nanos);
        // Locked under a name no other worker reads, then renamed into place: an `alive` file
        // is never seen unlocked while its worker lives (the lock stays with the open file).
        let hidden = dir.join(format!(".alive-{id}"));
        let mut alive = File::options().create_new(true).write(true).open(&hidden)?;
        alive.try_lock().map_err(io::Error::other)?;
        writeln!(alive, "{worker_id}")?;
        fs::rename(&hidden, dir.join(format!("alive-{id}")))?;
        let cores = Cores { dir: dir.to_owned(), id, _alive: alive, lent: 0 };
        cores.clear_the_dead()?;
        Ok(cores)
    }

    /// Removes the files of workers killed without cleaning up (their `alive` lock is free):
    /// their loans and their `alive` file, so that the directory does not grow with each one.
    fn clear_the_dead(&self) -> io::Result<()> {
        let mut dead = Vec::new();
        for entry in fs::read_dir(&self.dir)? {
            let name = entry?.file_name();
            let Some(id) = name.to_str().and_then(|n| n.strip_prefix("alive-")) else { continue };
            if id != self.id && !self.lender_alive(id) {
                dead.push(id.to_owned());
            }
        }
        if dead.is_empty() {
            return Ok(());
        }
        for entry in fs::read_dir(&self.dir)? {
            let path = entry?.path();
            let Some(name) = path.file_name().and_then(|n| n.to_str()) else { continue };
            if loan_owner(name).is_some_and(|id| dead.iter().any(|d| d == id)) {
                let _ = fs::remove_file(&path);
            }
        }
        for id in dead {
            let _ = fs::remove_file(self.dir.join(format!("alive-{id}")));
        }
        Ok(())
    }

    /// The default loan directory: the user's runtime directory (else the temporary one),
    /// `dha/cores`. Not per namespace: cores are the machine's.
    pub fn default_dir() -> PathBuf {
        dirs::runtime_dir()
            .unwrap_or_else(|| std::env::temp_dir().join(format!("dha-{}", crate::spool::whoami_fallback())))
            .join("dha")
            .join("cores")
    }

    /// Lends exactly `n` threads from now on: creates the loan files that are missing and
    /// recalls (removes) those beyond `n`.
    pub fn lend(&mut self, n: usize) -> io::Result<()> {
        while self.lent < n {
            File::options().create(true).truncate(false).write(true).open(self.loan_path(self.lent))?;
            self.lent += 1;
        }
        while self.lent > n {
            match fs::remove_file(self.loan_path(self.lent - 1)) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::NotFound => {}
                Err(e) => return Err(e),
            }
            self.lent -= 1;
        }
        Ok(())
    }

    /// Threads this worker lends now.
    pub fn lent(&self) -> usize {
        self.lent
    }

    fn loan_path(&self, k: usize) -> PathBuf {
        self.dir.join(format!("lend-{}-{k}", self.id))
    }

    /// Gives back the recalled loans of `held` and borrows free ones until it holds `want`
    /// (fewer when fewer are free). `taken` are the loan paths every job of this worker holds,
    /// kept up to date (a worker's own jobs never try each other's locks).
    pub fn borrow(&self, held: &mut Vec<Loan>, want: usize, taken: &mut HashSet<PathBuf>) -> io::Result<()> {
        held.retain(|loan| {
            let keep = !loan.recalled();
            if !keep {
                taken.remove(&loan.path);
            }
            keep
        });
        while held.len() > want {
            if let Some(loan) = held.pop() {
                taken.remove(&loan.path);
            }
        }
        if held.len() == want {
            return Ok(());
        }
        let mut lenders: Vec<(String, bool)> = Vec::new();
        for entry in fs::read_dir(&self.dir)? {
            let path = entry?.path();
            let Some(name) = path.file_name().and_then(|n| n.to_str()) else { continue };
            let Some(lender) = loan_owner(name) else { continue };
            if taken.contains(&path) {
                continue;
            }
            let alive = match lenders.iter().find(|(id, _)| id == lender) {
                Some(&(_, alive)) => alive,
                None => {
                    let alive = lender == self.id || self.lender_alive(lender);
                    lenders.push((lender.to_owned(), alive));
                    alive
                }
            };
            if !alive {
                // Stale: its lender was killed. Whoever sees it first removes it.
                let _ = fs::remove_file(&path);
                continue;
            }
            let Ok(file) = File::options().write(true).open(&path) else { continue };
            if file.try_lock().is_err() {
                continue;
            }
            let loan = Loan { path, file };
            if loan.recalled() {
                continue;
            }
            taken.insert(loan.path.clone());
            held.push(loan);
            if held.len() == want {
                break;
            }
        }
        for (lender, alive) in lenders {
            if !alive {
                let _ = fs::remove_file(self.dir.join(format!("alive-{lender}")));
            }
        }
        Ok(())
    }

    /// Whether the worker `id` still holds its `alive` file locked.
    fn lender_alive(&self, id: &str) -> bool {
        match File::options().write(true).open(self.dir.join(format!("alive-{id}"))) {
            // Locked by its live lender: our lock fails. (Ours would succeed: the lender is dead.)
            Ok(file) => file.try_lock().is_err(),
            Err(_) => false,
        }
    }
}

/// The lender of the loan file `name` (`lend-<id>-<k>`), or `None` for any other file.
fn loan_owner(name: &str) -> Option<&str> {
    name.strip_prefix("lend-").and_then(|rest| rest.rsplit_once('-')).map(|(id, _)| id)
}

impl Drop for Cores {
    fn drop(&mut self) {
        let _ = self.lend(0);
        let _ = fs::remove_file(self.dir.join(format!("alive-{}", self.id)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn idle_threads_are_borrowed_recalled_and_never_lent_twice() {
        let dir = tempfile::tempdir().unwrap();
        let mut idle = Cores::open(dir.path(), "idle").unwrap();
        let busy = Cores::open(dir.path(), "busy").unwrap();
        let other = Cores::open(dir.path(), "other").unwrap();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let (mut taken_a, mut taken_b) = (HashSet::new(), HashSet::new());

        busy.borrow(&mut a, 3, &mut taken_a).unwrap();
        assert!(a.is_empty(), "nothing is lent yet");
        idle.lend(2).unwrap();
        busy.borrow(&mut a, 3, &mut taken_a).unwrap();
        assert_eq!(a.len(), 2, "both idle threads are borrowed");
        // Another worker's job finds them locked: a thread is never lent to two jobs.
        other.borrow(&mut b, 3, &mut taken_b).unwrap();
        assert!(b.is_empty());

        // The idle worker gets a job: one thread recalled, the borrower lets go of it.
        idle.lend(1).unwrap();
        busy.borrow(&mut a, 3, &mut taken_a).unwrap();
        assert_eq!(a.len(), 1);
        // Lent again: the freed thread goes to whoever asks first.
        idle.lend(2).unwrap();
        other.borrow(&mut b, 3, &mut taken_b).unwrap();
        assert_eq!(b.len(), 1);
        busy.borrow(&mut a, 3, &mut taken_a).unwrap();
        assert_eq!(a.len(), 1, "the other job holds the second");

        // A job that wants fewer gives back; a job that ends (drops its loans) frees them.
        busy.borrow(&mut a, 0, &mut taken_a).unwrap();
        assert!(a.is_empty() && taken_a.is_empty());
        drop(b);
        busy.borrow(&mut a, 3, &mut taken_a).unwrap();
        assert_eq!(a.len(), 2);
    }

    #[test]
    fn the_loans_of_a_dead_lender_are_removed_not_borrowed() {
        let dir = tempfile::tempdir().unwrap();
        let mut dead = Cores::open(dir.path(), "dead").unwrap();
        dead.lend(2).unwrap();
        // Killed: its lock is gone, its files stay (forget skips Drop, as kill -9 does).
        let id = dead.id.clone();
        drop(std::mem::replace(&mut dead._alive, File::open(dir.path()).unwrap()));
        std::mem::forget(dead);
        let busy = Cores::open(dir.path(), "busy").unwrap();
        let (mut held, mut taken) = (Vec::new(), HashSet::new());
        busy.borrow(&mut held, 2, &mut taken).unwrap();
        assert!(held.is_empty(), "a dead worker's loans are not cores anyone has");
        let left: Vec<String> =
            fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        assert!(left.iter().all(|n| !n.contains(&id)), "its files are removed: {left:?}");

        // One killed without loans leaves only its `alive` file: the next worker to start
        // removes it, and leaves the live ones alone.
        let mut quiet = Cores::open(dir.path(), "quiet").unwrap();
        let id = quiet.id.clone();
        drop(std::mem::replace(&mut quiet._alive, File::open(dir.path()).unwrap()));
        std::mem::forget(quiet);
        assert!(dir.path().join(format!("alive-{id}")).exists());
        let _next = Cores::open(dir.path(), "next").unwrap();
        assert!(!dir.path().join(format!("alive-{id}")).exists(), "a dead worker's alive file stays");
        assert!(dir.path().join(format!("alive-{}", busy.id)).exists(), "a live worker's alive file is removed");
    }

    #[test]
    fn a_worker_that_stops_takes_its_loans_back() {
        let dir = tempfile::tempdir().unwrap();
        let mut idle = Cores::open(dir.path(), "idle").unwrap();
        idle.lend(2).unwrap();
        let busy = Cores::open(dir.path(), "busy").unwrap();
        let (mut held, mut taken) = (Vec::new(), HashSet::new());
        busy.borrow(&mut held, 2, &mut taken).unwrap();
        assert_eq!(held.len(), 2);
        drop(idle);
        busy.borrow(&mut held, 2, &mut taken).unwrap();
        assert!(held.is_empty(), "recalled by the stopping worker");
    }
}
