//! A lock file for whatever one process writes at a time (a run directory, an output file, a
//! sweep's trial), so that a second writer fails with a clear error instead of interleaving.
//! The lock names its host and process; one left by a dead process of this host is taken over
//! (a `kill -9` must not block the rerun), one of another host is not (it cannot be checked).

use std::path::{Path, PathBuf};

use crate::Error;

/// Held while it lives; the lock file goes when it drops.
#[derive(Debug)]
pub struct WriteLock(PathBuf);

/// This machine's host name (what a lock and a sweep's `meta.json` record).
pub fn host() -> String {
    std::fs::read_to_string("/etc/hostname").map(|h| h.trim().to_string()).unwrap_or_default()
}

impl WriteLock {
    /// Takes `lock` (a file path) for writing `what`.
    pub fn take(lock: &Path, what: &Path) -> Result<Self, Error> {
        let me = format!("{} {}", host(), std::process::id());
        let busy = |holder: &str| Error::Busy {
            what: what.display().to_string(),
            holder: holder.to_string(),
            lock: lock.display().to_string(),
        };
        for _ in 0..2 {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(lock) {
                Ok(mut f) => {
                    use std::io::Write;
                    f.write_all(me.as_bytes()).map_err(|e| busy(&format!("(writing the lock failed: {e})")))?;
                    return Ok(WriteLock(lock.to_path_buf()));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = std::fs::read_to_string(lock).unwrap_or_default();
                    let (h, pid) = holder.split_once(' ').unwrap_or(("", ""));
                    let alive = !pid.trim().is_empty() && Path::new("/proc").join(pid.trim()).exists();
                    if h != host() || alive {
                        return Err(busy(&holder));
                    }
                    // A process of this host that died holding it.
                    let _ = std::fs::remove_file(lock);
                }
                Err(e) => {
                    return Err(Error::Invalid { field: lock.display().to_string(), reason: e.to_string() });
                }
            }
        }
        Err(busy("(a lock that keeps coming back)"))
    }

    /// Takes `<path>.lock`, beside the file or directory `path`.
    pub fn beside(path: &Path) -> Result<Self, Error> {
        WriteLock::take(&PathBuf::from(format!("{}.lock", path.display())), path)
    }
}

impl Drop for WriteLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::WriteLock;

    #[test]
    fn a_second_writer_is_refused_and_a_dead_ones_lock_taken_over() {
        let dir = std::env::temp_dir().join(format!("wgrl-lock-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("out.mcap");
        let first = WriteLock::beside(&out).unwrap();
        let e = WriteLock::beside(&out).unwrap_err().to_string();
        assert!(e.contains("out.mcap") && e.contains("out.mcap.lock") && e.contains("being written"), "{e}");
        drop(first);
        let again = WriteLock::beside(&out).unwrap();
        drop(again);
        // A pid beyond the kernel's pid_max is no running process.
        std::fs::write(dir.join("out.mcap.lock"), format!("{} 4194305", super::host())).unwrap();
        let taken = WriteLock::beside(&out).unwrap();
        drop(taken);
        assert!(!dir.join("out.mcap.lock").exists());
        // Another host's lock cannot be checked: refused.
        std::fs::write(dir.join("out.mcap.lock"), "elsewhere 1").unwrap();
        assert!(WriteLock::beside(&out).unwrap_err().to_string().contains("elsewhere 1"));
    }
}
