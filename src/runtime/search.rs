//! Where a runtime's shared library is looked for (the order of [`crate::locate`]); shared by
//! the runtimes.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::locate::{Candidate, Source};

/// One library's look-up: the command-line flag, the environment variable, then `fallbacks`
/// (the install prefix, beside the executable, the checkout). A path the user named (flag or
/// variable) that holds no library is an error rather than a reason to look further, so that a
/// typo is never silently bypassed.
pub(crate) struct LibrarySearch<'a> {
    /// The flag's name and value (`--ort-lib`).
    pub flag: (&'static str, Option<&'a Path>),
    /// The variable's name and value (`ORT_DYLIB_PATH`).
    pub env: (&'static str, Option<OsString>),
    pub fallbacks: Vec<Candidate>,
    /// The library's file name, for messages.
    pub file_name: &'static str,
    /// How to get the library, appended to every message.
    pub how_to_get: &'static str,
}

impl LibrarySearch<'_> {
    /// The first library found and where it was found; `resolve` turns a candidate path into
    /// the library it names (or None), `fail` makes the backend's error from a path and a reason.
    pub(crate) fn find(
        self,
        resolve: impl Fn(&Path) -> Option<PathBuf>,
        fail: impl Fn(PathBuf, String) -> Error,
    ) -> Result<(PathBuf, Source)> {
        let named = |path: &Path, source: Source| {
            resolve(path).map(|lib| (lib, source)).ok_or_else(|| {
                fail(
                    path.to_path_buf(),
                    format!(
                        "no {} there ({source}); {}",
                        self.file_name, self.how_to_get
                    ),
                )
            })
        };
        if let (name, Some(path)) = self.flag {
            return named(path, Source::Flag(name));
        }
        if let (name, Some(env)) = (self.env.0, self.env.1.filter(|v| !v.is_empty())) {
            return named(Path::new(&env), Source::Env(name));
        }
        if let Some(found) = self
            .fallbacks
            .iter()
            .find_map(|c| resolve(&c.path).map(|lib| (lib, c.source)))
        {
            return Ok(found);
        }
        let looked: Vec<String> = self
            .fallbacks
            .iter()
            .map(|c| c.path.display().to_string())
            .collect();
        Err(fail(
            PathBuf::from(self.file_name),
            format!(
                "not found (looked at {}, {}, {}); {}",
                self.flag.0,
                self.env.0,
                looked.join(", "),
                self.how_to_get
            ),
        ))
    }
}
