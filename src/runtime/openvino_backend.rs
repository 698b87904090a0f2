//! OpenVINO on the CPU as a [`Backend`] (cargo feature `openvino`): finding and loading its
//! shared libraries, and one compiled model with one infer request per session.
//!
//! The same ONNX files as ONNX Runtime, read by OpenVINO's ONNX frontend; metadata and contract
//! checks are [`crate::model`]'s, as for every backend.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use ndarray::ArrayViewD;
use openvino::{
    CompiledModel, Core, DeviceType, ElementType, InferRequest, InferenceError, Model,
    PartialShape, PropertyKey, RwPropertyKey, Shape,
};

use crate::error::{Error, ModelError, Result};
use crate::locate::{self, Source};
use crate::runtime::cache;
use crate::runtime::search::LibrarySearch;
use crate::runtime::session::{
    one_line, Backend, BackendKind, Elem, LoadWarnings, Precision, Session, Signature, Tensor,
    TensorData, TensorSpec,
};

/// Where `scripts/fetch_openvino.sh` puts the libraries in the checkout, fixed at compile time
/// so that a binary built in a checkout finds that checkout's libraries wherever it is run from.
pub const CHECKOUT_OPENVINO_LIB: &str = ".openvino/lib";
const C_LIB_NAME: &str = "libopenvino_c.so";
const HOW_TO_GET: &str = "get them with scripts/fetch_openvino.sh (or scripts/setup.sh; \
    scripts/install.sh puts them in PREFIX/lib), or point --openvino-lib or OPENVINO_LIB_DIR at \
    the folder of libopenvino_c.so; or use --backend ort";
const TITLE: &str = "OpenVINO";
/// The compiled model's property that says whether it was imported from the cache.
const LOADED_FROM_CACHE: &str = "LOADED_FROM_CACHE";

// ---------------------------------------------------------------------------------------------
// Finding and loading OpenVINO

/// Find OpenVINO's C library, in the order of [`crate::locate`]: `--openvino-lib`, then
/// `OPENVINO_LIB_DIR`, then `PREFIX/lib` of an installed binary, `libopenvino_c.so` beside the
/// executable, then the checkout's `.openvino/lib`.
pub fn find_library(flag: Option<&Path>) -> Result<(PathBuf, Source)> {
    let exe_dir = locate::exe_dir();
    find_library_in(
        flag,
        std::env::var_os("OPENVINO_LIB_DIR"),
        &locate::checkout(CHECKOUT_OPENVINO_LIB),
        exe_dir.as_deref(),
    )
}

fn find_library_in(
    flag: Option<&Path>,
    env: Option<OsString>,
    checkout: &Path,
    exe_dir: Option<&Path>,
) -> Result<(PathBuf, Source)> {
    let search = LibrarySearch {
        flag: ("--openvino-lib", flag),
        env: ("OPENVINO_LIB_DIR", env),
        fallbacks: locate::library_candidates(
            exe_dir,
            locate::LIB_DIR,
            C_LIB_NAME,
            checkout.to_path_buf(),
        ),
        file_name: C_LIB_NAME,
        how_to_get: HOW_TO_GET,
    };
    search.find(c_library_in, |path, reason| Error::OpenVino {
        path,
        reason,
    })
}

/// The C library that `path` names: the file itself, or in a folder `libopenvino_c.so`, else
/// the versioned `libopenvino_c.so.NNNN` that is all the PyPI wheel ships (its
/// `openvino/libs/` can then be used as it is).
fn c_library_in(path: &Path) -> Option<PathBuf> {
    if path.is_file() {
        return Some(path.to_path_buf());
    }
    if !path.is_dir() {
        return None;
    }
    let plain = path.join(C_LIB_NAME);
    if plain.is_file() {
        return Some(plain);
    }
    let versioned = format!("{C_LIB_NAME}.");
    std::fs::read_dir(path)
        .ok()?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with(&versioned))
        })
        .max()
}

/// Whether this CPU computes bf16 natively; without it a runtime may fall back to fp32 or
/// emulate bf16 slowly. Every CPU with AMX also has AVX512-BF16, which is the one to ask for
/// (detecting AMX is not yet stable in Rust).
pub fn cpu_has_native_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// OpenVINO with the CPU plugin, for one precision and thread count.
pub struct OpenVinoRuntime {
    lib: PathBuf,
    precision: Precision,
    threads: Option<usize>,
    /// The CPU as OpenVINO names it.
    cpu: String,
    /// OpenVINO's build number, part of every cache key.
    version: String,
    /// The root of the compiled-model cache; `None`: off.
    cache_root: Option<PathBuf>,
    warnings: Vec<String>,
    /// Warnings of model loads (a cache folder that cannot be made), which run side by side.
    load_warnings: LoadWarnings,
}

impl OpenVinoRuntime {
    /// Load the C library at `lib` (once per process; later calls reuse the first library) and
    /// check that the CPU plugin beside it loads, so that a broken installation is reported
    /// here and not as a problem of the first model.
    pub fn load(
        lib: &Path,
        precision: Precision,
        threads: Option<usize>,
        cache_root: Option<PathBuf>,
    ) -> Result<OpenVinoRuntime> {
        let lib_err = |reason: String| Error::OpenVino {
            path: lib.to_path_buf(),
            reason,
        };
        // Absolute, so that the library's own $ORIGIN look-ups (libopenvino.so, the plugins)
        // do not depend on the loader's search path.
        let absolute = std::path::absolute(lib).unwrap_or_else(|_| lib.to_path_buf());
        openvino_sys::library::load_from(absolute).map_err(|e| {
            lib_err(format!(
                "cannot load the library: {}; {HOW_TO_GET}",
                one_line(&e)
            ))
        })?;
        let core = Core::new().map_err(|e| {
            lib_err(format!(
                "cannot start OpenVINO: {}; {HOW_TO_GET}",
                one_line(&e.to_string())
            ))
        })?;
        let cpu = core
            .get_property(&DeviceType::CPU, &PropertyKey::DeviceFullName)
            .map_err(|e| {
                lib_err(format!(
                    "no usable CPU plugin beside it: {}; {HOW_TO_GET}",
                    one_line(&e.to_string())
                ))
            })?;
        let mut warnings = Vec::new();
        if precision == Precision::Bf16 && !cpu_has_native_bf16() {
            warnings.push(format!(
                "--precision bf16 on a CPU without native bf16 (AVX512-BF16/AMX): {cpu}; \
                 OpenVINO may run fp32 instead or emulate bf16 slowly"
            ));
        }
        Ok(OpenVinoRuntime {
            lib: lib.to_path_buf(),
            precision,
            threads,
            cpu,
            version: openvino::version().build_number,
            cache_root,
            warnings,
            load_warnings: LoadWarnings::default(),
        })
    }

    pub fn library(&self) -> &Path {
        &self.lib
    }

    pub fn cpu(&self) -> &str {
        &self.cpu
    }

    /// The precision's name as OpenVINO's inference-precision hint spells it.
    fn precision_hint(&self) -> &'static str {
        match self.precision {
            // An int8 model's quantized operations run in int8 whatever the hint; the hint is
            // for the rest of it (and for the detector).
            Precision::Fp32 | Precision::Int8 => "f32",
            Precision::Bf16 => "bf16",
        }
    }

    /// The cache folder for the model with this hash, made if need be; `None` without a cache
    /// or when the folder cannot be made (then with a warning: the model still loads).
    fn cache_folder(&self, sha256: Option<&str>) -> Option<PathBuf> {
        let (root, sha256) = (self.cache_root.as_ref()?, sha256?);
        cache::EntryKey {
            backend: BackendKind::OpenVino.name(),
            runtime_version: &self.version,
            model_sha256: sha256,
            precision: self.precision.name(),
            threads: self.threads,
            cpu: &self.cpu,
        }
        .prepare(root)
        .map_err(|reason| {
            self.load_warnings
                .push(format!("{reason}; compiling without the cache"))
        })
        .ok()
    }

    /// A Core for one model. In the 0.11 bindings properties are set on the Core and hold for
    /// every model it compiles later; a Core per model also lets the two models compile side by
    /// side (the bindings need `&mut Core` to compile).
    fn core(&self, cache_folder: Option<&Path>) -> Result<Core, String> {
        let mut core = Core::new().map_err(|e| e.to_string())?;
        let mut set = |key: RwPropertyKey, value: &str| {
            core.set_property(&DeviceType::CPU, &key, value)
                .map_err(|e| e.to_string())
        };
        // Explicit both ways: on a CPU with AMX, OpenVINO's default is bf16, not fp32.
        set(RwPropertyKey::HintInferencePrecision, self.precision_hint())?;
        // One clip at a time: one stream, all its threads on that request.
        set(RwPropertyKey::HintPerformanceMode, "LATENCY")?;
        set(RwPropertyKey::NumStreams, "1")?;
        if let Some(n) = self.threads {
            set(RwPropertyKey::InferenceNumThreads, &n.to_string())?;
        }
        if let Some(folder) = cache_folder {
            // OpenVINO writes the compiled blob there, and reads it back in the next process
            // (after checking its own hash of the model and properties too).
            set(RwPropertyKey::CacheDir, &folder.to_string_lossy())?;
        }
        Ok(core)
    }
}

impl Backend for OpenVinoRuntime {
    fn kind(&self) -> BackendKind {
        BackendKind::OpenVino
    }

    fn precision(&self) -> Precision {
        self.precision
    }

    fn load(
        &self,
        onnx: &[u8],
        sha256: Option<&str>,
        fixed_shapes: bool,
        contract: &'static str,
    ) -> Result<Box<dyn Session>, ModelError> {
        let unreadable = |e: InferenceError| ModelError::Backend {
            backend: TITLE,
            reason: one_line(&e.to_string()),
            contract,
        };
        let core_for = |folder: Option<&Path>| {
            self.core(folder)
                .map_err(|e| ModelError::Inference(format!("{TITLE}: {}", one_line(&e))))
        };
        let mut cache_folder = self.cache_folder(sha256);
        let mut core = core_for(cache_folder.as_deref())?;
        let mut model = core
            .read_model_from_buffer(onnx, None)
            .map_err(unreadable)?;
        let signature = signature_of(&model).map_err(unreadable)?;
        if fixed_shapes {
            pin_batch_to_one(&mut model, &signature);
        }
        let mut compiled = match (core.compile_model(&model, DeviceType::CPU), &cache_folder) {
            (Ok(compiled), _) => compiled,
            // OpenVINO recompiles a damaged blob by itself; anything else the cache folder
            // causes (a disk that is full, a folder it may not write) must not stop the run.
            (Err(e), Some(folder)) => {
                self.load_warnings.push(format!(
                    "{TITLE} failed with the cache folder {}: {}; compiling without the cache",
                    folder.display(),
                    one_line(&e.to_string())
                ));
                cache_folder = None;
                core = core_for(None)?;
                core.compile_model(&model, DeviceType::CPU)
                    .map_err(unreadable)?
            }
            (Err(e), None) => return Err(unreadable(e)),
        };
        drop(model);
        // What the plugin settled on, which the output reports.
        let precision = match compiled
            .get_property(&PropertyKey::Rw(RwPropertyKey::HintInferencePrecision))
            .as_deref()
        {
            Ok("bf16") => Precision::Bf16,
            Ok("f32") => Precision::Fp32,
            _ => self.precision,
        };
        let from_cache = cache_folder.map(|_| {
            compiled
                .get_property(&PropertyKey::Other(LOADED_FROM_CACHE.into()))
                .is_ok_and(|value| value.eq_ignore_ascii_case("yes") || value == "true")
        });
        let request = compiled.create_infer_request().map_err(unreadable)?;
        Ok(Box::new(OvSession {
            request,
            _compiled: compiled,
            _core: core,
            signature,
            precision,
            from_cache,
        }))
    }

    fn caches(&self) -> bool {
        self.cache_root.is_some()
    }

    fn warnings(&self) -> Vec<String> {
        [self.warnings.clone(), self.load_warnings.all()].concat()
    }
}

fn elem(ty: ElementType) -> Elem {
    match ty {
        ElementType::F32 => Elem::F32,
        ElementType::I64 => Elem::I64,
        other => Elem::Other(other.to_string()),
    }
}

/// The inputs and outputs of the model as read from the file (before compilation, so with the
/// element types and shapes of the ONNX graph); `-1` for a dynamic dimension.
fn signature_of(model: &Model) -> Result<Signature, InferenceError> {
    let spec = |node: openvino::Node| -> Result<TensorSpec, InferenceError> {
        let shape = node.get_partial_shape()?;
        let dims = if shape.get_rank().is_dynamic() {
            Vec::new()
        } else {
            shape
                .get_dimensions()
                .iter()
                .map(|d| if d.is_dynamic() { -1 } else { d.get_min() })
                .collect()
        };
        Ok(TensorSpec {
            name: node.get_name()?,
            elem: elem(node.get_element_type()?),
            dims,
        })
    };
    let inputs = (0..model.get_inputs_len()?)
        .map(|i| model.get_input_by_index(i).and_then(spec))
        .collect::<Result<_, _>>()?;
    let outputs = (0..model.get_outputs_len()?)
        .map(|i| model.get_output_by_index(i).and_then(spec))
        .collect::<Result<_, _>>()?;
    Ok(Signature { inputs, outputs })
}

/// Fix a dynamic batch dimension (the first, when it is the only dynamic one) of every input
/// at 1, the batch every run of a fixed-shape model has: OpenVINO then compiles its kernels for
/// the final shapes once, rather than again at the first inference of every process (measured:
/// the paper-size importance model's first run took 2.4× a later one with the batch dynamic).
/// A model it does not fit, or that OpenVINO cannot reshape, stays as it is.
fn pin_batch_to_one(model: &mut Model, signature: &Signature) {
    let pinned: Option<Vec<(String, PartialShape)>> = signature
        .inputs
        .iter()
        .map(|input| {
            let dims = &input.dims;
            let only_batch_dynamic =
                dims.first() == Some(&-1) && dims.iter().skip(1).all(|&d| d > 0);
            if !only_batch_dynamic {
                return None;
            }
            let fixed: Vec<i64> = std::iter::once(1)
                .chain(dims[1..].iter().copied())
                .collect();
            let rank = i64::try_from(fixed.len()).ok()?;
            PartialShape::new_static(rank, &fixed)
                .ok()
                .map(|shape| (input.name.clone(), shape))
        })
        .collect();
    if let Some(pinned) = pinned {
        let shapes: Vec<(&str, &PartialShape)> =
            pinned.iter().map(|(n, s)| (n.as_str(), s)).collect();
        // A failure leaves the model dynamic, which runs as before.
        let _ = model.reshape(&shapes);
    }
}

/// One compiled model and its infer request.
struct OvSession {
    // Fields drop in order: the request before the model it was made from, the Core last.
    request: InferRequest,
    _compiled: CompiledModel,
    _core: Core,
    signature: Signature,
    precision: Precision,
    from_cache: Option<bool>,
}

impl Session for OvSession {
    fn signature(&self) -> Signature {
        self.signature.clone()
    }

    fn precision(&self) -> Precision {
        self.precision
    }

    fn loaded_from_cache(&self) -> Option<bool> {
        self.from_cache
    }

    fn run(
        &mut self,
        inputs: &[(&str, ArrayViewD<'_, f32>)],
        outputs: &[&str],
    ) -> Result<Vec<Option<Tensor>>, ModelError> {
        let fail = |e: InferenceError| {
            ModelError::Inference(format!("{TITLE}: {}", one_line(&e.to_string())))
        };
        for (name, view) in inputs {
            let dims = view
                .shape()
                .iter()
                .map(|&d| i64::try_from(d))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|_| ModelError::Inference(format!("input `{name}` is too large")))?;
            // The bindings only offer tensors that own their memory: one copy in.
            let mut tensor =
                openvino::Tensor::new(ElementType::F32, &Shape::new(&dims).map_err(fail)?)
                    .map_err(fail)?;
            let dst = tensor.get_data_mut::<f32>().map_err(fail)?;
            if dst.len() != view.len() {
                return Err(ModelError::Inference(format!(
                    "input `{name}`: {} values for a tensor of {}",
                    view.len(),
                    dst.len()
                )));
            }
            match view.as_slice() {
                Some(src) => dst.copy_from_slice(src),
                None => dst.iter_mut().zip(view.iter()).for_each(|(d, s)| *d = *s),
            }
            self.request.set_tensor(name, &tensor).map_err(fail)?;
        }
        self.request.infer().map_err(fail)?;
        outputs
            .iter()
            .map(|name| {
                if !self.signature.outputs.iter().any(|o| o.name == *name) {
                    return Ok(None);
                }
                let tensor = self.request.get_tensor(name).map_err(fail)?;
                let shape = tensor.get_shape().map_err(fail)?.get_dimensions().to_vec();
                // An empty tensor (no detections) may have no data pointer at all: never ask.
                let empty = tensor.get_size().map_err(fail)? == 0;
                let data = match tensor.get_element_type().map_err(fail)? {
                    ElementType::F32 if empty => TensorData::F32(Vec::new()),
                    ElementType::F32 => {
                        TensorData::F32(tensor.get_data::<f32>().map_err(fail)?.to_vec())
                    }
                    ElementType::I64 if empty => TensorData::I64(Vec::new()),
                    ElementType::I64 => {
                        TensorData::I64(tensor.get_data::<i64>().map_err(fail)?.to_vec())
                    }
                    other => {
                        return Err(ModelError::Inference(format!(
                            "{TITLE}: output `{name}` is {other}, not a float32 or int64 tensor"
                        )))
                    }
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
    fn library_lookup_order() {
        let dir = tempfile::tempdir().unwrap();
        let folder = |name: &str, file: &str| {
            let p = dir.path().join(name);
            std::fs::create_dir_all(&p).unwrap();
            std::fs::write(p.join(file), b"").unwrap();
            p
        };
        let flag = folder("flag", C_LIB_NAME);
        let env = folder("env", C_LIB_NAME);
        // The wheel's folder: only the versioned name.
        let checkout = folder("checkout", "libopenvino_c.so.2641");
        let installed = folder("prefix/lib", "libopenvino_c.so.2641");
        let exe_dir = folder("prefix/bin", C_LIB_NAME);
        let missing = dir.path().join("missing");
        let env_os = || Some(env.clone().into_os_string());

        let found = |f: Option<&Path>, e: Option<OsString>, c: &Path| {
            find_library_in(f, e, c, Some(&exe_dir)).map(|(lib, _)| lib)
        };
        assert_eq!(
            found(Some(&flag), env_os(), &checkout).unwrap(),
            flag.join(C_LIB_NAME)
        );
        // A file named directly is taken as it is.
        let file = flag.join(C_LIB_NAME);
        assert_eq!(found(Some(&file), None, &checkout).unwrap(), file);
        assert_eq!(
            found(None, env_os(), &checkout).unwrap(),
            env.join(C_LIB_NAME)
        );
        assert_eq!(
            found(None, None, &checkout).unwrap(),
            installed.join("libopenvino_c.so.2641")
        );
        std::fs::remove_file(installed.join("libopenvino_c.so.2641")).unwrap();
        assert_eq!(
            found(None, Some("".into()), &checkout).unwrap(),
            exe_dir.join(C_LIB_NAME)
        );
        std::fs::remove_file(exe_dir.join(C_LIB_NAME)).unwrap();
        assert_eq!(
            find_library_in(None, None, &checkout, Some(&exe_dir)).unwrap(),
            (checkout.join("libopenvino_c.so.2641"), Source::Checkout)
        );
        // A named path without the library is an error, not a reason to look further.
        for err in [
            found(Some(&missing), env_os(), &checkout).unwrap_err(),
            found(None, Some(missing.clone().into_os_string()), &checkout).unwrap_err(),
            found(Some(dir.path()), None, &checkout).unwrap_err(),
        ] {
            assert_eq!(err.exit_code().code(), 4);
            let msg = err.to_string();
            assert!(msg.starts_with("openvino: "), "{msg}");
            assert!(msg.contains("scripts/fetch_openvino.sh"), "{msg}");
            assert!(msg.contains("--backend ort"), "{msg}");
        }
        let err = find_library_in(None, None, &missing, None).unwrap_err();
        assert!(err.to_string().contains("not found"), "{err}");
    }
}
