//! ONNX Runtime as a [`Backend`]: finding and loading the shared library, one environment per
//! process, and sessions with the options the benchmark showed paying (docs/performance.md).

use std::borrow::Cow;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use ndarray::ArrayViewD;
use ort::environment::Environment;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{Session as OrtSession, SessionInputValue};
use ort::value::{TensorElementType, TensorRef, ValueType};

use crate::error::{Error, ModelError, Result};
use crate::runtime::search::LibrarySearch;
use crate::runtime::session::{
    one_line, Backend, BackendKind, Elem, Precision, Session, Signature, Tensor, TensorData,
    TensorSpec,
};

/// Where `scripts/fetch_ort.sh` puts the library, fixed at compile time so that a binary built in
/// a checkout finds that checkout's library wherever it is run from.
pub const PROJECT_ORT_LIB: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/.ort/lib/libonnxruntime.so");
const ORT_LIB_NAME: &str = "libonnxruntime.so";
const HOW_TO_GET_ORT: &str = "get it with scripts/fetch_ort.sh (or scripts/setup.sh), \
    or point --ort-lib or ORT_DYLIB_PATH at libonnxruntime.so";

// ---------------------------------------------------------------------------------------------
// Finding and loading ONNX Runtime

/// Find the ONNX Runtime library: `--ort-lib`, then `ORT_DYLIB_PATH`, then the project-local
/// `.ort/lib`, then beside the executable. A path the user named that does not exist is an
/// error rather than a reason to look further, so that a typo is never silently bypassed.
pub fn find_runtime(flag: Option<&Path>) -> Result<PathBuf> {
    let exe_dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf));
    find_runtime_in(
        flag,
        std::env::var_os("ORT_DYLIB_PATH"),
        Path::new(PROJECT_ORT_LIB),
        exe_dir.as_deref(),
    )
}

fn find_runtime_in(
    flag: Option<&Path>,
    env: Option<OsString>,
    project: &Path,
    exe_dir: Option<&Path>,
) -> Result<PathBuf> {
    let search = LibrarySearch {
        flag: ("--ort-lib", flag),
        env: ("ORT_DYLIB_PATH", env),
        project,
        exe_dir,
        file_name: ORT_LIB_NAME,
        how_to_get: HOW_TO_GET_ORT,
    };
    search.find(
        |path| path.is_file().then(|| path.to_path_buf()),
        |path, reason| Error::Runtime { path, reason },
    )
}

/// Process-wide: ONNX Runtime allows one environment per process, and the library is loaded once.
static ENVIRONMENT: Mutex<Option<Environment>> = Mutex::new(None);

/// The loaded ONNX Runtime: one environment, shared by every session of the process.
pub struct OrtRuntime {
    env: Environment,
    lib: PathBuf,
    threads: Option<usize>,
}

impl OrtRuntime {
    /// Load the library at `lib` (once per process; later calls reuse the first library) and
    /// create the environment. `threads` limits each session's intra-op thread pool.
    pub fn load(lib: &Path, threads: Option<usize>) -> Result<OrtRuntime> {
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
        Ok(OrtRuntime {
            env,
            lib: lib.to_path_buf(),
            threads,
        })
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
        fixed_shapes: bool,
        contract: &'static str,
    ) -> Result<Box<dyn Session>, ModelError> {
        // ort's builder errors carry the builder and are not Send/Sync: turn them into text here.
        let mut builder = OrtSession::builder(&self.env)
            .map_err(|e| ModelError::Inference(one_line(&e.to_string())))?;
        let builder_err = |e: ort::Error<_>| ModelError::Inference(one_line(&e.to_string()));
        if let Some(n) = self.threads {
            builder = builder.with_intra_threads(n).map_err(builder_err)?;
            builder = builder.with_inter_threads(1).map_err(builder_err)?;
        }
        // Every graph optimisation (ONNX Runtime's default too; said here so that it stays).
        builder = builder
            .with_optimization_level(GraphOptimizationLevel::All)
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
        let session = builder
            .commit_from_memory(onnx)
            .map_err(|e| ModelError::NotOnnx {
                reason: one_line(&e.to_string()),
                contract,
            })?;
        Ok(Box::new(Ort { session }))
    }
}

/// One ONNX Runtime session.
struct Ort {
    session: OrtSession,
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
        let lib = |name: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, b"").unwrap();
            p
        };
        let (flag, env, project) = (lib("flag.so"), lib("env.so"), lib("project.so"));
        let exe_dir = dir.path().join("bin");
        std::fs::create_dir(&exe_dir).unwrap();
        std::fs::write(exe_dir.join(ORT_LIB_NAME), b"").unwrap();
        let missing = dir.path().join("missing.so");
        let env_os = || Some(env.clone().into_os_string());

        let found = |f: Option<&Path>, e: Option<OsString>, p: &Path| {
            find_runtime_in(f, e, p, Some(&exe_dir))
        };
        assert_eq!(found(Some(&flag), env_os(), &project).unwrap(), flag);
        assert_eq!(found(None, env_os(), &project).unwrap(), env);
        assert_eq!(found(None, None, &project).unwrap(), project);
        assert_eq!(found(None, Some("".into()), &project).unwrap(), project);
        assert_eq!(
            found(None, None, &missing).unwrap(),
            exe_dir.join(ORT_LIB_NAME)
        );
        // A named path that does not exist is an error, not a reason to look further.
        for err in [
            found(Some(&missing), env_os(), &project).unwrap_err(),
            found(None, Some(missing.clone().into_os_string()), &project).unwrap_err(),
        ] {
            assert_eq!(err.exit_code().code(), 4);
            assert!(err.to_string().contains("scripts/fetch_ort.sh"), "{err}");
        }
        let err = find_runtime_in(None, None, &missing, None).unwrap_err();
        assert!(err.to_string().contains("scripts/fetch_ort.sh"), "{err}");
    }
}
