//! Where a runtime's shared library is looked for; shared by the runtimes.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Where a runtime's shared library is looked for, in this order: the command-line flag, the
/// environment variable, the project-local folder of the checkout the binary was built in, then
/// beside the executable. A path the user named (flag or variable) that holds no library is an
/// error rather than a reason to look further, so that a typo is never silently bypassed.
pub(crate) struct LibrarySearch<'a> {
    /// The flag's name and value (`--ort-lib`).
    pub flag: (&'static str, Option<&'a Path>),
    /// The variable's name and value (`ORT_DYLIB_PATH`).
    pub env: (&'static str, Option<OsString>),
    pub project: &'a Path,
    pub exe_dir: Option<&'a Path>,
    /// The library's file name, looked for beside the executable.
    pub file_name: &'static str,
    /// How to get the library, appended to every message.
    pub how_to_get: &'static str,
}

impl LibrarySearch<'_> {
    /// The first library found; `resolve` turns a candidate path into the library it names (or
    /// None), `fail` makes the backend's error from a path and a reason.
    pub(crate) fn find(
        self,
        resolve: impl Fn(&Path) -> Option<PathBuf>,
        fail: impl Fn(PathBuf, String) -> Error,
    ) -> Result<PathBuf> {
        let named = |path: &Path, source: &str| {
            resolve(path).ok_or_else(|| {
                fail(
                    path.to_path_buf(),
                    format!(
                        "no {} there (from {source}); {}",
                        self.file_name, self.how_to_get
                    ),
                )
            })
        };
        if let (name, Some(path)) = self.flag {
            return named(path, name);
        }
        if let (name, Some(env)) = (self.env.0, self.env.1.filter(|v| !v.is_empty())) {
            return named(Path::new(&env), name);
        }
        let beside = self.exe_dir.map(|dir| dir.join(self.file_name));
        if let Some(found) = resolve(self.project).or_else(|| beside.as_deref().and_then(&resolve))
        {
            return Ok(found);
        }
        Err(fail(
            PathBuf::from(self.file_name),
            format!(
                "not found (looked at {}, {}, {}, and beside the executable); {}",
                self.flag.0,
                self.env.0,
                self.project.display(),
                self.how_to_get
            ),
        ))
    }
}
