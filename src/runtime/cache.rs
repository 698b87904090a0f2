//! The model cache: what a runtime builds from a model file (ONNX Runtime's optimized graph,
//! OpenVINO's compiled blob), kept between processes so that building it is paid once.
//!
//! Each entry is a folder named by a SHA-256 over everything that shapes what is built: the
//! model file's bytes, the backend, its version, the precision, the thread count, the CPU and
//! this program's version. A changed model, precision or runtime therefore never finds an old
//! entry; it gets a new folder. The cache is an optimisation only: when its folder cannot be
//! made, the model is built as without it, with a warning.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

/// Where the cache lives, as the options chose.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum CacheSetting {
    /// [`default_root`]: the XDG cache folder.
    #[default]
    Default,
    /// `--no-cache`.
    Off,
    /// `--cache-dir DIR`.
    Dir(PathBuf),
}

impl CacheSetting {
    /// The cache's root folder, or `None` when there is none (off, or no home folder).
    pub fn root(&self) -> Option<PathBuf> {
        match self {
            CacheSetting::Default => default_root(),
            CacheSetting::Off => None,
            CacheSetting::Dir(dir) => Some(dir.clone()),
        }
    }
}

/// `$XDG_CACHE_HOME/importance-cli`, else `$HOME/.cache/importance-cli`.
pub fn default_root() -> Option<PathBuf> {
    default_root_from(std::env::var_os("XDG_CACHE_HOME"), std::env::var_os("HOME"))
}

fn default_root_from(xdg_cache_home: Option<OsString>, home: Option<OsString>) -> Option<PathBuf> {
    // The XDG spec: a relative XDG_CACHE_HOME is invalid and ignored.
    let absolute =
        |value: Option<OsString>| value.map(PathBuf::from).filter(|path| path.is_absolute());
    absolute(xdg_cache_home)
        .or_else(|| absolute(home).map(|home| home.join(".cache")))
        .map(|base| base.join(env!("CARGO_PKG_NAME")))
}

/// What makes one cache entry; every field is part of its key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EntryKey<'a> {
    /// The backend's short name (`openvino`), also the entry's parent folder.
    pub backend: &'a str,
    /// The runtime library's version.
    pub runtime_version: &'a str,
    /// Hex SHA-256 of the model file.
    pub model_sha256: &'a str,
    pub precision: &'a str,
    pub threads: Option<usize>,
    /// The CPU as the runtime names it: blobs are compiled for one instruction set.
    pub cpu: &'a str,
}

impl EntryKey<'_> {
    /// The entry's folder under `root`: `root/BACKEND/HEX`.
    pub fn folder(&self, root: &Path) -> PathBuf {
        let threads = self
            .threads
            .map_or("default".to_string(), |n| n.to_string());
        let mut hash = Sha256::new();
        for part in [
            env!("CARGO_PKG_VERSION"),
            self.backend,
            self.runtime_version,
            self.model_sha256,
            self.precision,
            &threads,
            self.cpu,
        ] {
            // Length-prefixed, so that no two different keys hash the same bytes.
            hash.update((part.len() as u64).to_le_bytes());
            hash.update(part.as_bytes());
        }
        let digest = format!("{:x}", hash.finalize());
        root.join(self.backend).join(&digest[..32])
    }

    /// The entry's folder under `root`, made (with the cache's root) if need be; or why not.
    pub fn prepare(&self, root: &Path) -> Result<PathBuf, String> {
        let folder = self.folder(root);
        make_folder(&folder)?;
        Ok(folder)
    }
}

fn make_folder(folder: &Path) -> Result<(), String> {
    std::fs::create_dir_all(folder).map_err(|e| {
        format!(
            "cannot create the cache folder {} ({e}; --no-cache turns the cache off)",
            folder.display()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key() -> EntryKey<'static> {
        EntryKey {
            backend: "openvino",
            runtime_version: "2026.4.1",
            model_sha256: "ab12",
            precision: "bf16",
            threads: Some(2),
            cpu: "Intel(R) Xeon(R)",
        }
    }

    #[test]
    fn the_default_root_follows_xdg_then_home() {
        let root = |xdg: Option<&str>, home: Option<&str>| {
            default_root_from(xdg.map(OsString::from), home.map(OsString::from))
        };
        assert_eq!(
            root(Some("/x/cache"), Some("/home/u")),
            Some(PathBuf::from("/x/cache/importance-cli"))
        );
        assert_eq!(
            root(None, Some("/home/u")),
            Some(PathBuf::from("/home/u/.cache/importance-cli"))
        );
        // A relative XDG_CACHE_HOME is ignored, as the spec says; so is a relative HOME.
        assert_eq!(
            root(Some("rel/cache"), Some("/home/u")),
            Some(PathBuf::from("/home/u/.cache/importance-cli"))
        );
        assert_eq!(root(Some(""), Some("rel")), None);
        assert_eq!(root(None, None), None);
    }

    #[test]
    fn settings_give_the_root() {
        assert_eq!(CacheSetting::Off.root(), None);
        assert_eq!(
            CacheSetting::Dir("/c".into()).root(),
            Some(PathBuf::from("/c"))
        );
    }

    #[test]
    fn every_part_of_the_key_changes_the_folder() {
        let root = Path::new("/c");
        let base = key().folder(root);
        assert!(base.starts_with("/c/openvino"), "{}", base.display());
        assert_eq!(base.file_name().map(|n| n.len()), Some(32));
        assert_eq!(key().folder(root), base, "the same key, the same folder");
        let changed = [
            EntryKey {
                runtime_version: "2026.4.2",
                ..key()
            },
            EntryKey {
                model_sha256: "ab13",
                ..key()
            },
            EntryKey {
                precision: "f32",
                ..key()
            },
            EntryKey {
                threads: None,
                ..key()
            },
            EntryKey {
                threads: Some(1),
                ..key()
            },
            EntryKey {
                cpu: "AMD EPYC",
                ..key()
            },
            // Parts that would run together without the length prefix.
            EntryKey {
                model_sha256: "ab12b",
                precision: "f16",
                ..key()
            },
        ];
        for other in &changed {
            assert_ne!(other.folder(root), base, "{other:?}");
        }
        let backend = EntryKey {
            backend: "ort",
            ..key()
        };
        assert!(backend.folder(root).starts_with("/c/ort"));
    }

    #[test]
    fn prepare_makes_the_folder_or_says_why_not() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("a/b");
        let folder = key().prepare(&root).unwrap();
        assert!(folder.is_dir());
        assert_eq!(folder, key().folder(&root));
        let file = dir.path().join("file");
        std::fs::write(&file, b"").unwrap();
        let err = key().prepare(&file).unwrap_err();
        assert!(err.contains("cannot create the cache folder"), "{err}");
        assert!(err.contains("file/openvino/"), "{err}");
        assert!(err.contains("--no-cache"), "{err}");
    }
}
