//! Where importance-cli finds what it was not given on the command line: the runtime libraries
//! and the default models. Every look-up tries, in this order:
//!
//! 1. the command-line flag (`--ort-lib`, `--openvino-lib`, `--importance-model`,
//!    `--detector-model`);
//! 2. an environment variable (`ORT_DYLIB_PATH`, `OPENVINO_LIB_DIR`, `IMPORTANCE_CLI_MODELS`);
//! 3. the install prefix of the running executable, as `scripts/install.sh` lays it out:
//!    `PREFIX/bin/importance-cli`, `PREFIX/lib/`, `PREFIX/share/importance-cli/models/` (a library
//!    is also looked for beside the executable itself);
//! 4. the checkout the binary was built in (`.ort/lib/`, `.openvino/lib/`, `models/`), a path
//!    compiled into the binary.
//!
//! A path the user named (flag or variable) that holds nothing is an error, never a reason to
//! look further, so that a typo is not silently bypassed.

use std::ffi::OsString;
use std::fmt;
use std::path::{Path, PathBuf};

/// Below the install prefix: the shared libraries.
pub const LIB_DIR: &str = "lib";
/// Below the install prefix: the default models.
pub const MODELS_DIR: &str = "share/importance-cli/models";
/// In the checkout: the default models (links to the bundled demo models).
pub const CHECKOUT_MODELS: &str = "models";
/// A folder holding the default models, in place of the installed or checkout ones.
pub const MODELS_ENV: &str = "IMPORTANCE_CLI_MODELS";
/// The default models' file names in their set's folder.
pub const IMPORTANCE_FILE: &str = "importance.onnx";
pub const DETECTOR_FILE: &str = "detector.onnx";

/// A set of default models: a folder below the models folder holding `importance.onnx` and
/// `detector.onnx` (`--models`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ModelSet {
    /// For real dashcam video: YOLOX-Nano (a real COCO detector) and an importance model trained
    /// on real labels. The default, since the tool is for real roads.
    #[default]
    Road,
    /// The demo models trained on `scripts/synth.py`'s synthetic clips, for those clips.
    Synth,
}

impl ModelSet {
    pub const ALL: [ModelSet; 2] = [ModelSet::Road, ModelSet::Synth];

    /// The set's folder name below the models folder, and its `--models` value.
    pub fn name(self) -> &'static str {
        match self {
            ModelSet::Road => "road",
            ModelSet::Synth => "synth",
        }
    }

    /// What the set is, for `--version`.
    pub fn description(self) -> &'static str {
        match self {
            ModelSet::Road => {
                "YOLOX-Nano (COCO) detector and a boxes-only importance model that reads each \
                 box's track, trained on TOI's real KITTI labels, for real dashcam video"
            }
            ModelSet::Synth => "the demo models trained on synthetic clips (scripts/synth.py)",
        }
    }
}

/// Where a look-up found its answer (or would have).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// A command-line flag, by name (`--ort-lib`).
    Flag(&'static str),
    /// An environment variable, by name (`ORT_DYLIB_PATH`).
    Env(&'static str),
    /// Below the install prefix of the running executable (`PREFIX/lib`, ...).
    Installed,
    /// The executable's own folder.
    BesideExe,
    /// The checkout the binary was built in.
    Checkout,
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Source::Flag(name) => write!(f, "from {name}"),
            Source::Env(name) => write!(f, "from ${name}"),
            Source::Installed => f.write_str("in the executable's install prefix"),
            Source::BesideExe => f.write_str("beside the executable"),
            Source::Checkout => f.write_str("in the checkout it was built in"),
        }
    }
}

/// One place to look.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Candidate {
    pub path: PathBuf,
    pub source: Source,
}

/// The folder of the running executable, symlinks resolved (a link to an installed binary, say
/// in `~/bin`, still finds the binary's own prefix).
pub fn exe_dir() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let exe = exe.canonicalize().unwrap_or(exe);
    exe.parent().map(Path::to_path_buf)
}

/// `rel` below the install prefix of an executable in `exe_dir`: `<exe_dir>/../<rel>`.
pub fn installed(exe_dir: &Path, rel: &str) -> PathBuf {
    exe_dir.parent().unwrap_or(exe_dir).join(rel)
}

/// `rel` in the checkout this binary was built in.
pub fn checkout(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// The places after the flag and the variable where a runtime library is looked for: its file
/// (or folder, `installed_rel`) below the install prefix, `file_name` beside the executable, then
/// `checkout_rel` in the checkout.
pub fn library_candidates(
    exe_dir: Option<&Path>,
    installed_rel: &str,
    file_name: &str,
    checkout: PathBuf,
) -> Vec<Candidate> {
    let mut candidates = Vec::new();
    if let Some(dir) = exe_dir {
        candidates.push(Candidate {
            path: installed(dir, installed_rel),
            source: Source::Installed,
        });
        candidates.push(Candidate {
            path: dir.join(file_name),
            source: Source::BesideExe,
        });
    }
    candidates.push(Candidate {
        path: checkout,
        source: Source::Checkout,
    });
    candidates
}

/// The folder of the default models.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelsDir {
    pub dir: PathBuf,
    pub source: Source,
    /// False when no folder was found; `dir` is then where an installed binary expects them.
    pub exists: bool,
}

impl ModelsDir {
    /// The folder of one set: `<dir>/<set>/`; a models folder without set folders that holds
    /// the two files itself (the layout before model sets) is used as it is for every set.
    pub fn set_dir(&self, set: ModelSet) -> PathBuf {
        let sub = self.dir.join(set.name());
        if !sub.is_dir() && self.dir.join(IMPORTANCE_FILE).is_file() {
            return self.dir.clone();
        }
        sub
    }

    /// The default `--importance-model` of a set.
    pub fn importance(&self, set: ModelSet) -> PathBuf {
        self.set_dir(set).join(IMPORTANCE_FILE)
    }

    /// The default `--detector-model` of a set.
    pub fn detector(&self, set: ModelSet) -> PathBuf {
        self.set_dir(set).join(DETECTOR_FILE)
    }
}

/// The default models' folder of this process: `$IMPORTANCE_CLI_MODELS`, else
/// `PREFIX/share/importance-cli/models`, else the checkout's `models/`.
pub fn default_models() -> ModelsDir {
    default_models_in(
        std::env::var_os(MODELS_ENV),
        exe_dir().as_deref(),
        &checkout(CHECKOUT_MODELS),
    )
}

/// [`default_models`] with its inputs given.
pub fn default_models_in(
    env: Option<OsString>,
    exe_dir: Option<&Path>,
    checkout: &Path,
) -> ModelsDir {
    if let Some(dir) = env.filter(|v| !v.is_empty()) {
        let dir = PathBuf::from(dir);
        return ModelsDir {
            exists: dir.is_dir(),
            dir,
            source: Source::Env(MODELS_ENV),
        };
    }
    let installed = exe_dir.map(|d| installed(d, MODELS_DIR));
    if let Some(dir) = installed.as_ref().filter(|d| d.is_dir()) {
        return ModelsDir {
            dir: dir.clone(),
            source: Source::Installed,
            exists: true,
        };
    }
    if checkout.is_dir() {
        return ModelsDir {
            dir: checkout.to_path_buf(),
            source: Source::Checkout,
            exists: true,
        };
    }
    match installed {
        Some(dir) => ModelsDir {
            dir,
            source: Source::Installed,
            exists: false,
        },
        None => ModelsDir {
            dir: checkout.to_path_buf(),
            source: Source::Checkout,
            exists: false,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn installed_paths_are_below_the_prefix() {
        assert_eq!(
            installed(Path::new("/opt/x/bin"), MODELS_DIR),
            Path::new("/opt/x/share/importance-cli/models")
        );
        assert_eq!(
            installed(Path::new("/opt/x/bin"), LIB_DIR),
            Path::new("/opt/x/lib")
        );
    }

    #[test]
    fn default_models_lookup_order() {
        let root = tempfile::tempdir().unwrap();
        let bin = root.path().join("prefix/bin");
        let share = root.path().join("prefix/share/importance-cli/models");
        let repo = root.path().join("repo/models");
        let env_dir = root.path().join("env");
        for dir in [&bin, &share, &repo, &env_dir] {
            std::fs::create_dir_all(dir).unwrap();
        }
        let env = || Some(env_dir.clone().into_os_string());
        let found = |e, x: Option<&Path>, c: &Path| {
            let m = default_models_in(e, x, c);
            (m.dir, m.source, m.exists)
        };
        assert_eq!(
            found(env(), Some(&bin), &repo),
            (env_dir.clone(), Source::Env(MODELS_ENV), true)
        );
        assert_eq!(
            found(Some("".into()), Some(&bin), &repo),
            (share.clone(), Source::Installed, true)
        );
        assert_eq!(
            found(None, Some(&bin), &repo),
            (share.clone(), Source::Installed, true)
        );
        std::fs::remove_dir(&share).unwrap();
        assert_eq!(
            found(None, Some(&bin), &repo),
            (repo.clone(), Source::Checkout, true)
        );
        // Nowhere: where an installed binary expects them, said to be missing.
        let gone = root.path().join("gone");
        assert_eq!(
            found(None, Some(&bin), &gone),
            (share.clone(), Source::Installed, false)
        );
        // A variable naming a missing folder is used as it is (its models are then not found).
        let typo = Some(root.path().join("typo").into_os_string());
        assert!(!default_models_in(typo, Some(&bin), &repo).exists);
        let m = default_models_in(None, None, &repo);
        assert_eq!(
            m.importance(ModelSet::Road),
            repo.join("road/importance.onnx")
        );
        assert_eq!(
            m.detector(ModelSet::Synth),
            repo.join("synth/detector.onnx")
        );
    }

    #[test]
    fn a_set_is_a_folder_below_the_models_folder_or_a_flat_folder_for_every_set() {
        let root = tempfile::tempdir().unwrap();
        let at = |dir: &Path| ModelsDir {
            dir: dir.to_path_buf(),
            source: Source::Checkout,
            exists: true,
        };
        let sets = root.path().join("sets");
        std::fs::create_dir_all(sets.join("road")).unwrap();
        std::fs::create_dir_all(sets.join("synth")).unwrap();
        for set in ModelSet::ALL {
            assert_eq!(at(&sets).set_dir(set), sets.join(set.name()));
        }
        // Before model sets, a models folder held the two files.
        let flat = root.path().join("flat");
        std::fs::create_dir_all(&flat).unwrap();
        std::fs::write(flat.join(IMPORTANCE_FILE), b"").unwrap();
        for set in ModelSet::ALL {
            assert_eq!(at(&flat).importance(set), flat.join(IMPORTANCE_FILE));
        }
        // An empty folder: the set's folder is where the models are expected.
        let empty = root.path().join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        assert_eq!(
            at(&empty).detector(ModelSet::Road),
            empty.join("road/detector.onnx")
        );
        assert_eq!(ModelSet::default(), ModelSet::Road);
    }
}
