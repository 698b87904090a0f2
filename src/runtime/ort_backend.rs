//! ONNX Runtime as a [`Backend`]: finding and loading the shared library, one environment per
//! process, and sessions with the options the benchmark showed paying (docs/performance.md).

use std::borrow::Cow;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use ndarray::ArrayViewD;
use ort::environment::Environment;
use ort::session::builder::{GraphOptimizationLevel, SessionBuilder};
use ort::session::{Session as OrtSession, SessionInputValue};
use ort::value::{TensorElementType, TensorRef, ValueType};

use crate::error::{Error, ModelError, Result};
use crate::locate::{self, Source};
use crate::runtime::cache;
use crate::runtime::search::LibrarySearch;
use crate::runtime::session::{
    one_line, Backend, BackendKind, Elem, LoadWarnings, Precision, Session, Signature, Tensor,
    TensorData, TensorSpec,
};

/// Where `scripts/fetch_ort.sh` puts the library in the checkout, fixed at compile time so that
/// a binary built in a checkout finds that checkout's library wherever it is run from.
pub const CHECKOUT_ORT_LIB: &str = ".ort/lib/libonnxruntime.so";
const ORT_LIB_NAME: &str = "libonnxruntime.so";
const HOW_TO_GET_ORT: &str = "get it with scripts/fetch_ort.sh (or scripts/setup.sh; \
    scripts/install.sh puts it in PREFIX/lib), or point --ort-lib or ORT_DYLIB_PATH at \
    libonnxruntime.so";

// ---------------------------------------------------------------------------------------------
// Finding and loading ONNX Runtime

/// Find the ONNX Runtime library, in the order of [`crate::locate`]: `--ort-lib`, then
/// `ORT_DYLIB_PATH`, then `PREFIX/lib/libonnxruntime.so` of an installed binary,
/// `libonnxruntime.so` beside the executable, then the checkout's `.ort/lib`.
pub fn find_runtime(flag: Option<&Path>) -> Result<(PathBuf, Source)> {
    let exe_dir = locate::exe_dir();
    find_runtime_in(
        flag,
        std::env::var_os("ORT_DYLIB_PATH"),
        &locate::checkout(CHECKOUT_ORT_LIB),
        exe_dir.as_deref(),
    )
}

fn find_runtime_in(
    flag: Option<&Path>,
    env: Option<OsString>,
    checkout: &Path,
    exe_dir: Option<&Path>,
) -> Result<(PathBuf, Source)> {
    let installed = format!("{}/{ORT_LIB_NAME}", locate::LIB_DIR);
    let search = LibrarySearch {
        flag: ("--ort-lib", flag),
        env: ("ORT_DYLIB_PATH", env),
        fallbacks: locate::library_candidates(
            exe_dir,
            &installed,
            ORT_LIB_NAME,
            checkout.to_path_buf(),
        ),
        file_name: ORT_LIB_NAME,
        how_to_get: HOW_TO_GET_ORT,
    };
    search.find(
        |path| path.is_file().then(|| path.to_path_buf()),
        |path, reason| Error::Runtime { path, reason },
    )
}

/// The version of the ONNX Runtime library at `lib` (`1.32.0`), asked of the library itself
/// (`OrtGetApiBase()->GetVersionString()`) without creating an environment, for `--version`.
pub fn library_version(lib: &Path) -> std::result::Result<String, String> {
    use std::ffi::{CStr, CString};
    use std::os::unix::ffi::OsStrExt;

    let path = CString::new(lib.as_os_str().as_bytes()).map_err(|_| "a NUL in the path")?;
    // SAFETY: dlopen gets a NUL-terminated path; the handle is checked before use and never
    // closed, so the function pointers taken from it stay valid for the life of the process.
    // `OrtGetApiBase` is ONNX Runtime's C entry point, declared with the signature ort-sys gives
    // it; it returns a pointer to a static struct (checked for null) whose `GetVersionString`
    // returns a static NUL-terminated string.
    unsafe {
        let handle = libc::dlopen(path.as_ptr(), libc::RTLD_NOW | libc::RTLD_LOCAL);
        if handle.is_null() {
            let reason = libc::dlerror();
            return Err(if reason.is_null() {
                "cannot load it".into()
            } else {
                CStr::from_ptr(reason).to_string_lossy().into_owned()
            });
        }
        let symbol = libc::dlsym(handle, c"OrtGetApiBase".as_ptr());
        if symbol.is_null() {
            return Err("not an ONNX Runtime library (no OrtGetApiBase)".into());
        }
        let get_base: unsafe extern "C" fn() -> *const ort::sys::OrtApiBase =
            std::mem::transmute(symbol);
        let base = get_base();
        if base.is_null() {
            return Err("OrtGetApiBase returned nothing".into());
        }
        let version = ((*base).GetVersionString)();
        if version.is_null() {
            return Err("no version string".into());
        }
        Ok(CStr::from_ptr(version).to_string_lossy().into_owned())
    }
}

/// Process-wide: ONNX Runtime allows one environment per process, and the library is loaded once.
static ENVIRONMENT: Mutex<Option<Environment>> = Mutex::new(None);

/// The loaded ONNX Runtime: one environment, shared by every session of the process.
pub struct OrtRuntime {
    env: Environment,
    lib: PathBuf,
    threads: Option<usize>,
    /// The root of the model cache (optimized graphs); `None`: off.
    cache_root: Option<PathBuf>,
    /// The library's version, part of every cache key.
    version: String,
    /// Warnings of model loads (a cache entry that cannot be used), which run side by side.
    load_warnings: LoadWarnings,
}

/// The file of a cache entry: the graph as ONNX Runtime optimized it for this CPU.
const OPTIMIZED_MODEL: &str = "optimized.onnx";

/// The CPU for cache keys: its model name and instruction-set flags, which decide the layouts
/// ONNX Runtime's optimizer picks (the saved graph is only valid on such a CPU).
fn cpu_identity() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|line| line.starts_with(name))
            .and_then(|line| line.split_once(':'))
            .map_or("", |(_, value)| value.trim())
            .to_string()
    };
    format!("{} [{}]", field("model name"), field("flags"))
}

impl OrtRuntime {
    /// Load the library at `lib` (once per process; later calls reuse the first library) and
    /// create the environment. `threads` limits each session's intra-op thread pool.
    pub fn load(
        lib: &Path,
        threads: Option<usize>,
        cache_root: Option<PathBuf>,
    ) -> Result<OrtRuntime> {
        let runtime_err = |reason: String| Error::Runtime {
            path: lib.to_path_buf(),
            reason,
        };
        let mut slot = ENVIRONMENT
            .lock()
            .map_err(|_| runtime_err("environment lock poisoned".into()))?;
        let env = match slot.as_ref() {
            Some(env) => env.clone(),
            None => {
                // Absolute, so that a relative path means relative to the working directory
                // (ort would otherwise try the executable's directory first).
                let lib = std::path::absolute(lib).unwrap_or_else(|_| lib.to_path_buf());
                let builder = ort::init_from(&lib).map_err(|e| {
                    runtime_err(format!("cannot load the library: {e}; {HOW_TO_GET_ORT}"))
                })?;
                let env = builder
                    .with_name("importance-cli")
                    .with_telemetry(false)
                    .build()
                    .map_err(|e| runtime_err(format!("cannot create the environment: {e}")))?;
                *slot = Some(env.clone());
                env
            }
        };
        // Without a version there is no safe key: then no cache.
        let version = library_version(lib).ok();
        Ok(OrtRuntime {
            env,
            lib: lib.to_path_buf(),
            threads,
            cache_root: cache_root.filter(|_| version.is_some()),
            version: version.unwrap_or_default(),
            load_warnings: LoadWarnings::default(),
        })
    }

    /// The cache entry's folder for the model with this hash, made if need be.
    fn cache_folder(&self, sha256: Option<&str>) -> Option<PathBuf> {
        let (root, sha256) = (self.cache_root.as_ref()?, sha256?);
        cache::EntryKey {
            backend: BackendKind::Ort.name(),
            runtime_version: &self.version,
            model_sha256: sha256,
            precision: Precision::Fp32.name(),
            // The optimized graph does not depend on the thread count: one entry for all.
            threads: None,
            cpu: &cpu_identity(),
        }
        .prepare(root)
        .map_err(|reason| {
            self.load_warnings
                .push(format!("{reason}; optimizing the model without the cache"))
        })
        .ok()
    }

    /// A session builder with this runtime's options at optimization `level`.
    fn builder(
        &self,
        fixed_shapes: bool,
        level: GraphOptimizationLevel,
    ) -> Result<SessionBuilder, ModelError> {
        // ort's builder errors carry the builder and are not Send/Sync: turn them into text here.
        let mut builder = OrtSession::builder(&self.env)
            .map_err(|e| ModelError::Inference(one_line(&e.to_string())))?;
        let builder_err = |e: ort::Error<_>| ModelError::Inference(one_line(&e.to_string()));
        if let Some(n) = self.threads {
            builder = builder.with_intra_threads(n).map_err(builder_err)?;
            builder = builder.with_inter_threads(1).map_err(builder_err)?;
        }
        builder = builder
            .with_optimization_level(level)
            .map_err(builder_err)?;
        // Idle pool threads sleep instead of spinning: the two sessions' pools (and batch's
        // decode workers, and anything else on the machine) then stop taking cores from the one
        // that is running. Measured here: importance 5% and detector 2% faster alone, 10% and
        // 6% faster beside a busy process (docs/benchmarks.md).
        builder = builder.with_intra_op_spinning(false).map_err(builder_err)?;
        // The detector's tensors change shape with every image and every set of detections, so
        // ONNX Runtime's memory pattern (planned per shape) only piles up plans: off, about 300 MB
        // less peak RSS in `batch` at the same speed.
        if !fixed_shapes {
            builder = builder.with_memory_pattern(false).map_err(builder_err)?;
        }
        Ok(builder)
    }

    /// The session from the cache entry in `folder`; else built from `onnx` with its optimized
    /// graph saved there for the next process. `None` when neither works (the caller then
    /// builds without the cache, and reports the model's own problem if it has one).
    fn load_cached(
        &self,
        onnx: &[u8],
        folder: &Path,
        fixed_shapes: bool,
    ) -> Option<(OrtSession, bool)> {
        let saved = folder.join(OPTIMIZED_MODEL);
        if saved.is_file() {
            // Optimized already (every optimisation, for this CPU): optimizing it again would
            // only cost time, and gives the same scores (checked in tests/cache.rs).
            let session = self
                .builder(fixed_shapes, GraphOptimizationLevel::Disable)
                .ok()?
                .commit_from_file(&saved);
            match session {
                Ok(session) => return Some((session, true)),
                Err(e) => self.load_warnings.push(format!(
                    "the cached model {} is unusable ({}); optimizing the model again",
                    saved.display(),
                    one_line(&e.to_string())
                )),
            }
        }
        // Written under a name of its own, then renamed: a process reading the entry meanwhile,
        // or a kill, never finds half a file.
        let partial = folder.join(format!("{OPTIMIZED_MODEL}.{}.partial", std::process::id()));
        // Every graph optimisation (ONNX Runtime's default too; said here so that it stays).
        let session = self
            .builder(fixed_shapes, GraphOptimizationLevel::All)
            .ok()?
            .with_optimized_model_path(&partial)
            .ok()?
            .commit_from_memory(onnx);
        let saved_it = session.is_ok() && std::fs::rename(&partial, &saved).is_ok();
        if !saved_it {
            let _ = std::fs::remove_file(&partial);
        }
        session.ok().map(|session| (session, false))
    }

    pub fn library(&self) -> &Path {
        &self.lib
    }
}

impl Backend for OrtRuntime {
    fn kind(&self) -> BackendKind {
        BackendKind::Ort
    }

    fn load(
        &self,
        onnx: &[u8],
        sha256: Option<&str>,
        fixed_shapes: bool,
        contract: &'static str,
    ) -> Result<Box<dyn Session>, ModelError> {
        if let Some(folder) = self.cache_folder(sha256) {
            if let Some((session, from_cache)) = self.load_cached(onnx, &folder, fixed_shapes) {
                return Ok(Box::new(Ort {
                    session,
                    from_cache: Some(from_cache),
                }));
            }
        }
        // Every graph optimisation (ONNX Runtime's default too; said here so that it stays).
        let session = self
            .builder(fixed_shapes, GraphOptimizationLevel::All)?
            .commit_from_memory(onnx)
            .map_err(|e| ModelError::NotOnnx {
                reason: one_line(&e.to_string()),
                contract,
            })?;
        Ok(Box::new(Ort {
            session,
            from_cache: None,
        }))
    }

    fn caches(&self) -> bool {
        self.cache_root.is_some()
    }

    fn warnings(&self) -> Vec<String> {
        self.load_warnings.all()
    }
}

/// One ONNX Runtime session.
struct Ort {
    session: OrtSession,
    /// `Some` when built through the cache (`true`: from a saved entry).
    from_cache: Option<bool>,
}

fn elem(ty: &TensorElementType) -> Elem {
    match ty {
        TensorElementType::Float32 => Elem::F32,
        TensorElementType::Int64 => Elem::I64,
        other => Elem::Other(format!("{other:?}")),
    }
}

impl Session for Ort {
    fn signature(&self) -> Signature {
        let spec = |o: &ort::value::Outlet| {
            let (elem, dims) = match o.dtype() {
                ValueType::Tensor { ty, shape, .. } => (elem(ty), shape.to_vec()),
                other => (Elem::Other(format!("{other:?}")), vec![]),
            };
            TensorSpec {
                name: o.name().to_string(),
                elem,
                dims,
            }
        };
        Signature {
            inputs: self.session.inputs().iter().map(spec).collect(),
            outputs: self.session.outputs().iter().map(spec).collect(),
        }
    }

    fn precision(&self) -> Precision {
        Precision::Fp32
    }

    fn loaded_from_cache(&self) -> Option<bool> {
        self.from_cache
    }

    fn run(
        &mut self,
        inputs: &[(&str, ArrayViewD<'_, f32>)],
        outputs: &[&str],
    ) -> Result<Vec<Option<Tensor>>, ModelError> {
        let infer = |e: ort::Error| ModelError::Inference(one_line(&e.to_string()));
        let mut feed: Vec<(Cow<'_, str>, SessionInputValue<'_>)> = Vec::with_capacity(inputs.len());
        for (name, view) in inputs {
            let tensor = TensorRef::from_array_view(view.view()).map_err(infer)?;
            feed.push((Cow::Borrowed(*name), tensor.into()));
        }
        let results = self.session.run(feed).map_err(infer)?;
        outputs
            .iter()
            .map(|name| {
                let Some(value) = results.get(*name) else {
                    return Ok(None);
                };
                let data = match value.dtype() {
                    ValueType::Tensor {
                        ty: TensorElementType::Float32,
                        ..
                    } => TensorData::F32(
                        value.try_extract_tensor::<f32>().map_err(infer)?.1.to_vec(),
                    ),
                    ValueType::Tensor {
                        ty: TensorElementType::Int64,
                        ..
                    } => TensorData::I64(
                        value.try_extract_tensor::<i64>().map_err(infer)?.1.to_vec(),
                    ),
                    other => {
                        return Err(ModelError::Inference(format!(
                            "output `{name}` is {other:?}, not a float32 or int64 tensor"
                        )))
                    }
                };
                let shape = match value.dtype() {
                    ValueType::Tensor { shape, .. } => shape.to_vec(),
                    _ => Vec::new(),
                };
                Ok(Some(Tensor { shape, data }))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runtime_lookup_order() {
        let dir = tempfile::tempdir().unwrap();
        let lib = |rel: &str| {
            let p = dir.path().join(rel);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(&p, b"").unwrap();
            p
        };
        let (flag, env, checkout) = (lib("flag.so"), lib("env.so"), lib("checkout.so"));
        let installed = lib("prefix/lib/libonnxruntime.so");
        let beside = lib("prefix/bin/libonnxruntime.so");
        let exe_dir = dir.path().join("prefix/bin");
        let missing = dir.path().join("missing.so");
        let env_os = || Some(env.clone().into_os_string());

        let found = |f: Option<&Path>, e: Option<OsString>, c: &Path| {
            find_runtime_in(f, e, c, Some(&exe_dir))
        };
        let ok = |r: Result<(PathBuf, Source)>| r.unwrap();
        assert_eq!(
            ok(found(Some(&flag), env_os(), &checkout)),
            (flag.clone(), Source::Flag("--ort-lib"))
        );
        assert_eq!(
            ok(found(None, env_os(), &checkout)),
            (env.clone(), Source::Env("ORT_DYLIB_PATH"))
        );
        assert_eq!(
            ok(found(None, None, &checkout)),
            (installed.clone(), Source::Installed)
        );
        assert_eq!(ok(found(None, Some("".into()), &checkout)).0, installed);
        std::fs::remove_file(&installed).unwrap();
        assert_eq!(
            ok(found(None, None, &checkout)),
            (beside.clone(), Source::BesideExe)
        );
        std::fs::remove_file(&beside).unwrap();
        assert_eq!(
            ok(found(None, None, &checkout)),
            (checkout.clone(), Source::Checkout)
        );
        // A named path that does not exist is an error, not a reason to look further.
        for err in [
            found(Some(&missing), env_os(), &checkout).unwrap_err(),
            found(None, Some(missing.clone().into_os_string()), &checkout).unwrap_err(),
        ] {
            assert_eq!(err.exit_code().code(), 4);
            assert!(err.to_string().contains("scripts/fetch_ort.sh"), "{err}");
        }
        let err = find_runtime_in(None, None, &missing, None).unwrap_err();
        assert!(err.to_string().contains("scripts/fetch_ort.sh"), "{err}");
        assert!(err.to_string().contains("missing.so"), "{err}");
    }

    #[test]
    fn the_version_is_asked_of_the_library() {
        let checkout = locate::checkout(CHECKOUT_ORT_LIB);
        let version = library_version(&checkout).expect("the checkout's ONNX Runtime (setup.sh)");
        assert!(version.starts_with("1."), "{version}");
        let not_ort = tempfile::NamedTempFile::new().unwrap();
        assert!(library_version(not_ort.path()).is_err());
        assert!(library_version(Path::new("/nonexistent/libonnxruntime.so")).is_err());
    }
}
