//! Reading the files a user names (models, proposals, clip lists, eval's files) with bounds: a
//! regular file only (a FIFO or `/dev/zero` would be read forever, or block), and at most a
//! stated size, so that a wrong path fails with a clear message instead of filling memory.

use std::fs;
use std::io::{self, Read};
use std::path::Path;

/// Bounds of [`read_bounded`], by what a file is.
pub const MODEL_LIMIT: u64 = 4 << 30;
/// `--proposals`, batch list files.
pub const SMALL_FILE_LIMIT: u64 = 16 << 20;
/// eval's ground-truth, prediction and split files.
pub const EVAL_LIMIT: u64 = 4 << 30;
/// Largest `--detections` (MOTChallenge) file read.
pub const DETECTIONS_LIMIT: u64 = 1 << 30;

/// "16 MiB", "4 GiB".
pub fn size_text(bytes: u64) -> String {
    if bytes >= 1 << 30 && bytes.is_multiple_of(1 << 30) {
        format!("{} GiB", bytes >> 30)
    } else {
        format!("{} MiB", bytes >> 20)
    }
}

/// Refuse anything but a regular file (directories included), with an `InvalidInput` error
/// that says so.
pub fn check_regular(path: &Path) -> io::Result<fs::Metadata> {
    let meta = fs::metadata(path)?;
    if meta.is_file() {
        Ok(meta)
    } else {
        let kind = if meta.is_dir() {
            "a directory"
        } else {
            "not a regular file (a device, FIFO or socket)"
        };
        Err(io::Error::new(io::ErrorKind::InvalidInput, kind))
    }
}

/// The bytes of the regular file `path`, refused (`InvalidData`) above `limit` bytes; the
/// limit also holds for a file that grows while it is read.
pub fn read_bounded(path: &Path, limit: u64) -> io::Result<Vec<u8>> {
    let meta = check_regular(path)?;
    let too_large = || {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("larger than {}", size_text(limit)),
        )
    };
    if meta.len() > limit {
        return Err(too_large());
    }
    let mut bytes = Vec::with_capacity(usize::try_from(meta.len()).unwrap_or(0));
    fs::File::open(path)?
        .take(limit + 1)
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(too_large());
    }
    Ok(bytes)
}

/// Whether two files' metadata are of one file (same device and inode); `None` where the
/// platform cannot tell.
pub fn same_inode(a: &fs::Metadata, b: &fs::Metadata) -> Option<bool> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        Some(a.dev() == b.dev() && a.ino() == b.ino())
    }
    #[cfg(not(unix))]
    {
        let _ = (a, b);
        None
    }
}

/// [`read_bounded`] as UTF-8 text.
pub fn read_text_bounded(path: &Path, limit: u64) -> io::Result<String> {
    String::from_utf8(read_bounded(path, limit)?)
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidData, "not UTF-8 text"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_regular_files_within_the_limit_are_read() {
        let dir = tempfile::tempdir().unwrap();
        let small = dir.path().join("s.json");
        fs::write(&small, b"[1, 2]").unwrap();
        assert_eq!(read_bounded(&small, 6).unwrap(), b"[1, 2]");
        let err = read_bounded(&small, 5).unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::InvalidData);
        for special in [Path::new("/dev/zero"), dir.path()] {
            let err = read_bounded(special, 1 << 20).unwrap_err();
            assert_eq!(err.kind(), io::ErrorKind::InvalidInput, "{special:?}");
        }
        assert!(read_bounded(&dir.path().join("none"), 1).is_err());
        fs::write(&small, [0xff, 0xfe]).unwrap();
        assert!(read_text_bounded(&small, 10).is_err());
        assert_eq!(size_text(SMALL_FILE_LIMIT), "16 MiB");
        assert_eq!(size_text(MODEL_LIMIT), "4 GiB");
    }
}
