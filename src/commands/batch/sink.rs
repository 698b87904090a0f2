//! Where a batch's records go: the repaired `--out` file, appended to one whole line at a time,
//! or one file per clip below `--out-dir`.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

use crate::commands::batch::error::{io_reason, BatchError};
use crate::commands::batch::inputs::Clip;
use crate::commands::batch::plan::{record_path, Output, Repair};

/// Write the lines of `path` at `ranges` (start, length), in that order, to a temporary file,
/// then rename it over `path`: readers see the old file or the new one, never a mix.
pub(super) fn rewrite_lines(path: &Path, ranges: &[(u64, u64)]) -> io::Result<()> {
    use std::io::{Seek, SeekFrom};
    let mut old = File::open(path)?;
    let temp = temp_path(path);
    let mut new = io::BufWriter::new(File::create(&temp)?);
    let mut buf = Vec::new();
    for &(start, len) in ranges {
        old.seek(SeekFrom::Start(start))?;
        buf.resize(usize::try_from(len).map_err(io::Error::other)?, 0);
        old.read_exact(&mut buf)?;
        new.write_all(&buf)?;
        new.write_all(b"\n")?;
    }
    let new = new.into_inner().map_err(|e| e.into_error())?;
    new.sync_all()?;
    drop(new);
    fs::rename(&temp, path)
}

/// A sibling of `path` to write before renaming over it: `.<name>.partial`.
pub(super) fn temp_path(path: &Path) -> PathBuf {
    let mut name = std::ffi::OsString::from(".");
    name.push(path.file_name().unwrap_or_default());
    name.push(".partial");
    path.with_file_name(name)
}

/// Write `text` to a temporary sibling of `path`, then rename it over `path`, so that the file
/// is whole or absent. (Not synced: this is about crashes of the process, not of the machine.)
pub(super) fn replace_file(path: &Path, text: &[u8]) -> io::Result<()> {
    let temp = temp_path(path);
    fs::write(&temp, text)?;
    fs::rename(&temp, path)
}

pub(super) fn create_parent(path: &Path) -> io::Result<()> {
    match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => fs::create_dir_all(parent),
        _ => Ok(()),
    }
}

pub enum Sink {
    Lines { path: PathBuf, file: File },
    Dir(PathBuf),
    Stdout,
}

impl Sink {
    /// Repair the output as planned and open it for appending.
    pub fn open(output: &Output, repair: &Repair) -> Result<Sink, BatchError> {
        match output {
            Output::Stdout => Ok(Sink::Stdout),
            Output::Dir(dir) => {
                fs::create_dir_all(dir).map_err(|e| BatchError::output(dir, io_reason(&e)))?;
                Ok(Sink::Dir(dir.clone()))
            }
            Output::Lines(path) => {
                let fail = |e: io::Error| BatchError::output(path, io_reason(&e));
                create_parent(path).map_err(fail)?;
                match repair {
                    Repair::Create | Repair::Append => {}
                    Repair::Truncate(len) => {
                        OpenOptions::new()
                            .write(true)
                            .open(path)
                            .and_then(|f| f.set_len(*len))
                            .map_err(fail)?;
                    }
                    Repair::Rewrite(ranges) => rewrite_lines(path, ranges).map_err(fail)?,
                }
                let file = OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(path)
                    .map_err(fail)?;
                Ok(Sink::Lines {
                    path: path.clone(),
                    file,
                })
            }
        }
    }

    /// One record, whole: a single `write_all` of the line and its `\n` on an unbuffered file
    /// (so it reaches the OS at once), or a whole file renamed into place.
    pub fn write(&mut self, clip: &Clip, mut line: String) -> Result<(), BatchError> {
        line.push('\n');
        match self {
            Sink::Lines { path, file } => file
                .write_all(line.as_bytes())
                .map_err(|e| BatchError::output(path, io_reason(&e))),
            Sink::Stdout => {
                let mut out = io::stdout().lock();
                out.write_all(line.as_bytes())
                    .and_then(|()| out.flush())
                    .map_err(|e| match e.kind() {
                        io::ErrorKind::BrokenPipe => BatchError::StdoutClosed(e),
                        _ => BatchError::output(Path::new("-"), io_reason(&e)),
                    })
            }
            Sink::Dir(dir) => {
                let path = record_path(dir, clip);
                create_parent(&path)
                    .and_then(|()| replace_file(&path, line.as_bytes()))
                    .map_err(|e| BatchError::output(&path, io_reason(&e)))
            }
        }
    }
}
