//! Model files: reading one, loading it through a [`Backend`] into a [`Session`], reading its
//! metadata from the file itself ([`onnx_meta`]) and checking both against the contract
//! ([`contract`]), the same way for every backend. The rest of the crate knows models only
//! through the types here.

pub mod contract;
pub mod onnx_meta;

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

pub use crate::model::contract::{
    check_detector, check_importance, parse_metadata, DetectorMeta, ImportanceMeta, Metadata,
    TracksMeta, WorkingSize, CONTRACT_VERSION, DEFAULT_DETECTOR_THRESHOLD,
    DEFAULT_IMPORTANCE_THRESHOLD, DETECTOR_CONTRACT, IMPORTANCE_CONTRACT, MAX_DIM, METADATA_KEY,
    PAPER_HOOD_BOX, PAPER_ROAD_CLASSES,
};
pub use crate::model::onnx_meta::onnx_metadata;

use crate::error::{Error, ModelError, Result};
use crate::runtime::session::{Backend, BackendKind, Precision, Session};

// ---------------------------------------------------------------------------------------------
// Loading

/// Read, hash and load the model at `path` into `backend`, and read its metadata; `flag` names
/// the option that chooses it, for the "not found" message; `fixed_shapes` as in
/// [`Backend::load`].
fn load(
    backend: &dyn Backend,
    path: &Path,
    flag: &'static str,
    contract: &'static str,
    fixed_shapes: bool,
) -> Result<(Box<dyn Session>, ModelFile, Option<String>)> {
    let err = |source| Error::model("model", path, source);
    let bytes = match crate::files::read_bounded(path, crate::files::MODEL_LIMIT) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(err(ModelError::NotFound { flag }))
        }
        Err(e) => return Err(err(ModelError::Unreadable(e.to_string()))),
    };
    let (session, sha256) = if backend.caches() {
        // The hash is the cache entry's key: first.
        let sha256 = format!("{:x}", Sha256::digest(&bytes));
        let session = backend.load(&bytes, Some(&sha256), fixed_shapes, contract);
        (session, sha256)
    } else {
        // Hashing a paper-size model takes about as long as a fifth of building its session,
        // which runs mostly on one core: do it on the other.
        let (session, sha256) = std::thread::scope(|scope| {
            let hash = scope.spawn(|| format!("{:x}", Sha256::digest(&bytes)));
            let session = backend.load(&bytes, None, fixed_shapes, contract);
            (session, hash.join())
        });
        let sha256 =
            sha256.map_err(|_| Error::Internal(format!("{}: hashing failed", path.display())))?;
        (session, sha256)
    };
    let session = session.map_err(err)?;
    // Read from the file itself rather than from the runtime, so that every backend sees the
    // same metadata; the runtime has already accepted the file, so this rarely fails.
    let metadata = onnx_metadata(&bytes, METADATA_KEY).map_err(|reason| {
        err(ModelError::NotOnnx {
            reason: format!("cannot read its metadata_props: {reason}"),
            contract,
        })
    })?;
    let file = ModelFile {
        path: path.to_path_buf(),
        sha256,
        backend: backend.kind(),
        precision: session.precision(),
        from_cache: session.loaded_from_cache(),
    };
    Ok((session, file, metadata))
}

/// The window length T that the importance model at `path` declares in its metadata, read
/// without loading it (so that a clip can be decoded while the model loads); `None` when the
/// file or its metadata cannot say (loading it then reports why, or finds T from its shapes).
pub fn peek_window_frames(path: &Path) -> Option<usize> {
    peek_importance(path).map(|meta| meta.frames)
}

/// The metadata of the importance model at `path`, read without loading it (as
/// [`peek_window_frames`]); `None` when the file or its metadata cannot say.
pub fn peek_importance(path: &Path) -> Option<ImportanceMeta> {
    let bytes = crate::files::read_bounded(path, crate::files::MODEL_LIMIT).ok()?;
    match parse_metadata(&onnx_metadata(&bytes, METADATA_KEY).ok()??).ok()? {
        Metadata::Importance(meta) => Some(meta),
        Metadata::Detector(_) => None,
    }
}

/// Load an importance model and check it against the contract and its own metadata.
pub fn load_importance(backend: &dyn Backend, path: &Path) -> Result<ImportanceModel> {
    let (session, file, metadata) =
        load(backend, path, "importance-model", IMPORTANCE_CONTRACT, true)?;
    let err = |source| Error::model("model", path, source);
    let io = session.signature();
    let meta = match metadata {
        Some(json) => match parse_metadata(&json).map_err(err)? {
            Metadata::Importance(meta) => meta,
            Metadata::Detector(_) => {
                return Err(err(ModelError::WrongKind {
                    found: "is a detector model (metadata kind \"detector\")".into(),
                    contract: IMPORTANCE_CONTRACT,
                }))
            }
        },
        None => ImportanceMeta::from_shapes(&io).map_err(err)?,
    };
    check_importance(&meta, &io).map_err(err)?;
    let mut file = file;
    match (backend.precision() == Precision::Int8, meta.int8) {
        (true, true) => file.precision = Precision::Int8,
        (false, false) => {}
        (true, false) => {
            return Err(err(ModelError::Precision(
                "is a float model; --precision int8 needs an int8 model made by \
                 `scripts/export.py quantize`"
                    .into(),
            )))
        }
        (false, true) => {
            return Err(err(ModelError::Precision(
                "is an int8 model (scripts/export.py quantize): run it with --backend openvino \
                 --precision int8"
                    .into(),
            )))
        }
    }
    Ok(ImportanceModel {
        session,
        file,
        meta,
    })
}

/// Load a detector and check it against the contract.
pub fn load_detector(backend: &dyn Backend, path: &Path) -> Result<DetectorModel> {
    // Its tensors change shape with every image and every set of detections.
    let (session, file, metadata) =
        load(backend, path, "detector-model", DETECTOR_CONTRACT, false)?;
    let err = |source| Error::model("model", path, source);
    let io = session.signature();
    let meta = match metadata {
        Some(json) => match parse_metadata(&json).map_err(err)? {
            Metadata::Detector(meta) => meta,
            Metadata::Importance(_) => {
                return Err(err(ModelError::WrongKind {
                    found: "is an importance model (metadata kind \"importance\")".into(),
                    contract: DETECTOR_CONTRACT,
                }))
            }
        },
        None => DetectorMeta::defaults(),
    };
    check_detector(&io).map_err(err)?;
    Ok(DetectorModel {
        session,
        file,
        meta,
    })
}
// ---------------------------------------------------------------------------------------------
// Loaded models

/// A model file as the output reports it, and what runs it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelFile {
    pub path: PathBuf,
    /// Hex SHA-256 of the file's bytes.
    pub sha256: String,
    pub backend: BackendKind,
    /// What the backend compiled the model for (a runtime may not honour a request).
    pub precision: Precision,
    /// Whether the backend took the built model from its cache (`None`: it has none).
    pub from_cache: Option<bool>,
}

/// A checked importance model; scored by [`crate::pipeline::importance::score`].
pub struct ImportanceModel {
    pub(crate) session: Box<dyn Session>,
    pub file: ModelFile,
    pub meta: ImportanceMeta,
}

/// A checked detector; run by [`crate::pipeline::detect::detect`].
pub struct DetectorModel {
    pub(crate) session: Box<dyn Session>,
    pub file: ModelFile,
    pub meta: DetectorMeta,
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_length_is_peeked_from_an_importance_models_metadata_only() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let peek = |rel: &str| peek_window_frames(&root.join(rel));
        assert_eq!(peek("fixtures/models/importance-tiny.onnx"), Some(16));
        assert_eq!(peek("fixtures/models/detector-tiny.onnx"), None);
        assert_eq!(peek("fixtures/models/missing.onnx"), None);
        assert_eq!(peek("fixtures/clips/textured.mp4"), None);
    }

    #[test]
    fn fixture_models_carry_their_metadata() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        for (file, kind) in [
            ("fixtures/models/importance-tiny.onnx", "importance"),
            ("fixtures/models/detector-tiny.onnx", "detector"),
        ] {
            let bytes = std::fs::read(root.join(file)).unwrap();
            let json = onnx_metadata(&bytes, METADATA_KEY).unwrap().expect(file);
            let parsed = parse_metadata(&json).unwrap();
            match (kind, parsed) {
                ("importance", Metadata::Importance(m)) => assert_eq!(m.trained, Some(false)),
                ("detector", Metadata::Detector(m)) => assert!(m.from_metadata),
                (kind, other) => panic!("{file}: expected {kind}, got {other:?}"),
            }
        }
    }
}
