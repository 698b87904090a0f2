//! One writer per `--out` file: an advisory lock held for the whole run, so that two concurrent
//! `batch` runs on one output cannot double or lose records (the second is refused).
//!
//! The lock is taken on a sibling file, `.<name>.lock`, not on the output itself: the output is
//! replaced by renames (repair, natural-order rewrite), and a lock on a replaced inode would let
//! a second writer in.

use std::fs::{self, File, OpenOptions};
use std::io;
use std::path::{Path, PathBuf};

use crate::commands::batch::error::{io_reason, BatchError};
use crate::commands::batch::sink::create_parent;

/// Held while it lives; dropping it removes the lock file and releases the lock.
#[derive(Debug)]
pub struct OutputLock {
    path: PathBuf,
    _file: File,
}

/// `.<name>.lock` beside `output`.
pub fn lock_path(output: &Path) -> PathBuf {
    let mut name = std::ffi::OsString::from(".");
    name.push(output.file_name().unwrap_or_default());
    name.push(".lock");
    output.with_file_name(name)
}

impl OutputLock {
    /// Take the lock of `output`, or refuse (exit 2) when another process holds it.
    pub fn acquire(output: &Path) -> Result<OutputLock, BatchError> {
        let path = lock_path(output);
        let fail = |e: io::Error| BatchError::output(&path, io_reason(&e));
        create_parent(&path).map_err(fail)?;
        loop {
            let file = OpenOptions::new()
                .create(true)
                .truncate(false)
                .write(true)
                .open(&path)
                .map_err(fail)?;
            if !try_lock(&file).map_err(fail)? {
                return Err(BatchError::refused(
                    output,
                    format!(
                        "another batch is writing it (it holds {}); wait for it, or choose \
                         another --out",
                        path.display()
                    ),
                ));
            }
            // The holder before us may have removed the file between our open and our lock:
            // then we hold a lock nobody else sees, and must take the new file's.
            if same_file(&file, &path) {
                return Ok(OutputLock { path, _file: file });
            }
        }
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // Removed while still locked, so that a waiting opener finds the inode changed.
        let _ = fs::remove_file(&self.path);
    }
}

#[cfg(unix)]
fn try_lock(file: &File) -> io::Result<bool> {
    use std::os::fd::AsRawFd;
    // SAFETY: flock on a file descriptor we own; it does not touch memory.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc == 0 {
        return Ok(true);
    }
    let err = io::Error::last_os_error();
    if err.kind() == io::ErrorKind::WouldBlock {
        Ok(false)
    } else {
        Err(err)
    }
}

#[cfg(not(unix))]
fn try_lock(_file: &File) -> io::Result<bool> {
    Ok(true)
}

/// `file` is still the file at `path` (where the platform cannot tell: assumed).
fn same_file(file: &File, path: &Path) -> bool {
    match (file.metadata(), fs::metadata(path)) {
        (Ok(a), Ok(b)) => crate::files::same_inode(&a, &b).unwrap_or(true),
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_until_the_first_is_done() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("sub/r.jsonl");
        let first = OutputLock::acquire(&out).unwrap();
        assert!(dir.path().join("sub/.r.jsonl.lock").exists());
        let err = OutputLock::acquire(&out).unwrap_err();
        assert_eq!(err.exit_code().code(), 2);
        assert!(
            err.to_string().contains("another batch is writing it"),
            "{err}"
        );
        assert!(err.to_string().contains("r.jsonl"), "{err}");
        drop(first);
        assert!(!dir.path().join("sub/.r.jsonl.lock").exists());
        let _again = OutputLock::acquire(&out).unwrap();
    }

    #[test]
    fn lock_file_name() {
        assert_eq!(
            lock_path(Path::new("a/b.jsonl")),
            PathBuf::from("a/.b.jsonl.lock")
        );
    }
}
