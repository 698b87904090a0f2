//! Checks of the files a command is asked to write, made before any work: an output may not be
//! one of the inputs (writing it would truncate the clip being read), and a picture's name
//! says its format.

use std::path::Path;

use crate::error::Error;
use crate::pipeline::{BoxSource, Settings};
use crate::report::draw::{self, WriteError};

/// What a command reads: the clip, the models, the proposals file.
pub fn inputs<'a>(settings: &'a Settings, clip: &'a Path) -> Vec<&'a Path> {
    let boxes = match &settings.boxes {
        BoxSource::Detector(path) | BoxSource::Proposals(path) | BoxSource::Detections(path) => {
            path.as_path()
        }
    };
    vec![clip, settings.importance_model.as_path(), boxes]
}

/// Check that `dir` can take new files, by creating and removing one, so that a bad
/// destination fails before any record is written rather than after the first.
pub fn check_writable_dir(dir: &Path) -> std::io::Result<()> {
    let probe = dir.join(format!(".importance-cli-probe-{}", std::process::id()));
    std::fs::File::create(&probe)?;
    std::fs::remove_file(&probe)
}

/// Check that the folder of `output` (the current one for a bare name) can take files, so that a
/// missing or read-only folder fails before any work; the error names the folder.
pub fn check_output_folder(output: &Path, stage: &'static str) -> Result<(), WriteError> {
    let folder = match output.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    check_writable_dir(folder).map_err(|e| {
        let folder = folder.display();
        let cause = match e.kind() {
            std::io::ErrorKind::NotFound => format!("no such folder {folder}"),
            std::io::ErrorKind::PermissionDenied => {
                format!("the folder {folder} cannot take files (permission denied)")
            }
            _ => format!("the folder {folder} cannot take files ({e})"),
        };
        WriteError::new(stage, output, cause)
    })
}

/// Refuse `output` (given with `flag`) when it names one of `inputs`: the same path, or the
/// same file through another name (device and inode).
pub fn check_not_an_input(output: &Path, inputs: &[&Path], flag: &str) -> Result<(), Error> {
    for input in inputs {
        if output == *input || same_file(output, input) {
            return Err(Error::Settings(format!(
                "{flag} {}: that is the input {}; writing it would destroy what is being read",
                output.display(),
                input.display()
            )));
        }
    }
    Ok(())
}

/// Refuse a picture name whose extension is not `.png`, `.jpg` or `.jpeg`.
pub fn check_picture_name(path: &Path, flag: &str) -> Result<(), Error> {
    match draw::picture_format(path) {
        Some(_) => Ok(()),
        None => Err(Error::Settings(format!(
            "{flag} {}: name the picture .png, .jpg or .jpeg (its format follows the name)",
            path.display()
        ))),
    }
}

/// Both exist and are one file.
fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(a), Ok(b)) => crate::files::same_inode(&a, &b).unwrap_or(false),
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_input_is_not_an_output_by_any_name() {
        let dir = tempfile::tempdir().unwrap();
        let clip = dir.path().join("c.mp4");
        std::fs::write(&clip, b"x").unwrap();
        let other_name = dir.path().join(".").join("c.mp4");
        let err = check_not_an_input(&other_name, &[&clip], "--out").unwrap_err();
        assert_eq!(err.exit_code().code(), 2);
        assert!(err.to_string().contains("--out"), "{err}");
        std::os::unix::fs::symlink(&clip, dir.path().join("link.mp4")).unwrap();
        assert!(check_not_an_input(&dir.path().join("link.mp4"), &[&clip], "--render").is_err());
        assert!(check_not_an_input(&dir.path().join("new.mp4"), &[&clip], "--render").is_ok());
    }

    #[test]
    fn picture_names_say_their_format() {
        for ok in ["a.png", "a.PNG", "b.jpg", "c.jpeg"] {
            assert!(check_picture_name(Path::new(ok), "--draw").is_ok(), "{ok}");
        }
        for bad in ["a.gif", "a", "clip.mp4"] {
            let err = check_picture_name(Path::new(bad), "--draw").unwrap_err();
            assert!(err.to_string().contains(".png, .jpg or .jpeg"), "{err}");
        }
    }
}
