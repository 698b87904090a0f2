//! `importance_cli._native`: the Python bindings of the importance_cli library (PyO3), wrapped by
//! the Python package in `python/importance_cli` (docs/python.md).
//!
//! The bindings call the library and nothing calls them. Every record is rendered by the
//! library's own JSON (`report::json`, and batch's `ScoredRecord` / `ErrorRecord`), so a record
//! is byte for byte what the CLI writes; the Python side only parses it. The GIL is released
//! whenever a clip is decoded or scored, so Python threads (each with its own `Scorer`, or
//! sharing one, one call at a time) overlap.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;

use numpy::{PyReadonlyArray4, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;

use importance_cli::commands::batch::run::sort_lines;
use importance_cli::commands::batch::sink::Sink;
use importance_cli::commands::batch::{
    self, check_lines_target, plan::ScoredRecord, BatchError, Clip, MadeWith, OutputLock,
};
use importance_cli::error::{Error, ExitCode, VideoError};
use importance_cli::locate::{self, ModelSet};
use importance_cli::pipeline::labels::Labels;
use importance_cli::pipeline::proposals;
use importance_cli::pipeline::sliding::{StreamOptions, StreamScorer};
use importance_cli::pipeline::{BoxSource, Scorer as LibScorer, Settings};
use importance_cli::report::json::{self, ErrorRecord};
use importance_cli::runtime::{self, CacheSetting};
use importance_cli::video::{Frame, Target, Window, FRAME_DIR_FPS};
use importance_cli::{BackendKind, Precision};

create_exception!(
    importance_cli,
    ImportanceError,
    PyException,
    "Any error of importance_cli; `stage` and `exit_code` say what failed, as the CLI would."
);
create_exception!(
    importance_cli,
    UsageError,
    ImportanceError,
    "A bad argument or setting (the CLI's exit code 2)."
);
create_exception!(
    importance_cli,
    ClipError,
    ImportanceError,
    "The clip (or the frames): missing, unreadable, not a video, corrupt, too short (exit code 3)."
);
create_exception!(
    importance_cli,
    ProposalsError,
    ImportanceError,
    "The proposals (a `proposals` file or `boxes`): unreadable or not the proposals format (exit code 3)."
);
create_exception!(
    importance_cli,
    ModelError,
    ImportanceError,
    "A model or the runtime: missing, not a model of its kind, off the contract, inference failed (exit code 4)."
);

// Where a usage error points, as the CLI's do: the help of the command whose flags and arguments
// the call takes, or, for what only the bindings have, the Python help.
const SCORE_HELP: &str = "importance-cli score --help";
const STREAM_HELP: &str = "importance-cli stream --help";
const BATCH_HELP: &str = "importance-cli batch --help";
const SCORER_HELP: &str = "help(importance_cli.Scorer)";
const FRAMES_HELP: &str = "help(importance_cli.Scorer.score_frames)";

/// A usage error's message as `importance-cli` prints it after `importance-cli: ` (main.rs's
/// `one_prefix`): `usage: …` ending with where to look.
fn usage_line(message: &str, help: &str) -> String {
    let rest = message.strip_prefix("usage: ").unwrap_or(message);
    format!("usage: {rest} (see {help})")
}

/// The exception of a library error: its class by the error's kind, its text the CLI's message
/// (after `importance-cli: `; a usage error's ending pointing to `help`), `stage` and
/// `exit_code` as attributes.
fn raise(err: &Error, help: &str) -> PyErr {
    let message = err.to_string();
    let code = err.exit_code();
    let exception = match (err, code) {
        (Error::Video(_), _) => ClipError::new_err(message),
        (Error::Proposals { .. }, _) => ProposalsError::new_err(message),
        (_, ExitCode::Model) => ModelError::new_err(message),
        (_, ExitCode::Usage) => UsageError::new_err(usage_line(&message, help)),
        (_, ExitCode::BadInput) => ClipError::new_err(message),
        _ => ImportanceError::new_err(message),
    };
    annotate(exception, err.stage(), code.code())
}

fn annotate(exception: PyErr, stage: &str, code: i32) -> PyErr {
    Python::attach(|py| {
        let value = exception.value(py);
        // Setting an attribute on a fresh exception instance cannot fail short of memory.
        let _ = value.setattr("stage", stage);
        let _ = value.setattr("exit_code", code);
    });
    exception
}

/// A usage error found by the bindings themselves (stage `settings`, exit code 2), ending as the
/// CLI's do.
fn usage(message: impl Into<String>, help: &str) -> PyErr {
    annotate(
        UsageError::new_err(usage_line(&format!("settings: {}", message.into()), help)),
        "settings",
        ExitCode::Usage.code(),
    )
}

/// A JSON rendering failure (a bug rather than bad input).
fn internal(what: &str, e: impl std::fmt::Display) -> PyErr {
    annotate(
        ImportanceError::new_err(format!("internal: {what}: {e}")),
        "internal",
        ExitCode::Failure.code(),
    )
}

fn one_of<T: Copy>(what: &str, value: &str, choices: &[(&str, T)]) -> PyResult<T> {
    choices
        .iter()
        .find(|(name, _)| *name == value)
        .map(|(_, v)| *v)
        .ok_or_else(|| {
            let names: Vec<&str> = choices.iter().map(|(n, _)| *n).collect();
            usage(
                format!("{what} must be one of {}, got {value:?}", names.join(", ")),
                SCORE_HELP,
            )
        })
}

fn probability(what: &str, p: Option<f64>) -> PyResult<()> {
    match p {
        Some(p) if !(0.0..=1.0).contains(&p) => Err(usage(
            format!("{what} must be in [0,1], got {p}"),
            SCORE_HELP,
        )),
        _ => Ok(()),
    }
}

/// What the constructor was given, as the CLI's flags.
struct Options {
    importance_model: Option<PathBuf>,
    detector_model: Option<PathBuf>,
    proposals: Option<PathBuf>,
    models: String,
    backend: String,
    precision: String,
    threads: Option<usize>,
    threshold: Option<f64>,
    detector_threshold: Option<f64>,
    pad_short: bool,
    ort_lib: Option<PathBuf>,
    openvino_lib: Option<PathBuf>,
    cache_dir: Option<PathBuf>,
    no_cache: bool,
    timings: bool,
}

/// The library's `Settings` as `importance-cli`'s `ModelArgs::settings` builds them from the
/// same flags: the default models of the chosen set from the default models folder
/// (`locate::default_models`), threads capped to the CPUs.
fn settings(o: Options) -> PyResult<Settings> {
    let sets: Vec<(&str, ModelSet)> = ModelSet::ALL.iter().map(|s| (s.name(), *s)).collect();
    let set = one_of("models", &o.models, &sets)?;
    let backend = one_of(
        "backend",
        &o.backend,
        &[
            ("ort", BackendKind::Ort),
            ("openvino", BackendKind::OpenVino),
        ],
    )?;
    let precision = one_of(
        "precision",
        &o.precision,
        &[
            ("fp32", Precision::Fp32),
            ("bf16", Precision::Bf16),
            ("int8", Precision::Int8),
        ],
    )?;
    if o.threads == Some(0) {
        return Err(usage("threads must be at least 1", SCORE_HELP));
    }
    probability("threshold", o.threshold)?;
    probability("detector_threshold", o.detector_threshold)?;
    if o.proposals.is_some() && o.detector_model.is_some() {
        return Err(usage(
            "give detector_model or proposals, not both",
            SCORE_HELP,
        ));
    }
    let defaults = locate::default_models();
    Ok(Settings {
        importance_model: o
            .importance_model
            .unwrap_or_else(|| defaults.importance(set)),
        boxes: match o.proposals {
            Some(path) => BoxSource::Proposals(path),
            None => BoxSource::Detector(o.detector_model.unwrap_or_else(|| defaults.detector(set))),
        },
        threshold: o.threshold,
        detector_threshold: o.detector_threshold.map(|p| p as f32),
        fps: None,
        pad_short: o.pad_short,
        threads: o.threads.map(runtime::capped_threads),
        backend,
        precision,
        ort_lib: o.ort_lib,
        openvino_lib: o.openvino_lib,
        cache: match (o.cache_dir, o.no_cache) {
            (_, true) => CacheSetting::Off,
            (Some(dir), false) => CacheSetting::Dir(dir),
            (None, false) => CacheSetting::Default,
        },
        timings: o.timings,
    })
}

/// Models loaded once (the runtime, both sessions, the contract checks), then clips scored.
/// Records are JSON text; the Python wrapper parses them.
#[pyclass(module = "importance_cli._native", name = "Scorer")]
struct PyScorer {
    // Shared with a running `stream` (which holds the lock until it ends); one call at a time.
    inner: Arc<Mutex<LibScorer>>,
    // Set while a stream holds `inner`: other calls are refused rather than left waiting (a
    // call from inside the loop over the stream would wait for ever).
    streaming: Arc<AtomicBool>,
    notes: Vec<String>,
    warnings: Vec<String>,
    reads_clip: bool,
    frames: usize,
    threshold: f64,
    pad_short: bool,
    models_json: String,
}

// The closures that run without the GIL return library errors; they become exceptions once the
// GIL is held again.
impl PyScorer {
    fn not_streaming(&self) -> PyResult<()> {
        if self.streaming.load(Ordering::SeqCst) {
            return Err(usage(
                "this Scorer is streaming a video: exhaust or close() that stream first, or use \
                 another Scorer",
                SCORER_HELP,
            ));
        }
        Ok(())
    }
}

fn lock(scorer: &Mutex<LibScorer>) -> Result<MutexGuard<'_, LibScorer>, Error> {
    scorer
        .lock()
        .map_err(|_| Error::Internal("an earlier call panicked while scoring".into()))
}

fn to_json(report: &importance_cli::report::json::Report) -> Result<String, Error> {
    json::to_json(report, false).map_err(|e| Error::Internal(format!("json: {e}")))
}

/// The frames of a T×H×W×3 uint8 array, numbered from `first_index` at `fps`.
fn frames_from_array(
    array: &PyReadonlyArray4<'_, u8>,
    first_index: u64,
    fps: f64,
) -> PyResult<Vec<Frame>> {
    let shape = array.shape();
    let (t, h, w, c) = (shape[0], shape[1], shape[2], shape[3]);
    if c != 3 {
        return Err(usage(
            format!("frames must be T×H×W×3 RGB, got a last axis of {c}"),
            FRAMES_HELP,
        ));
    }
    if t == 0 || h == 0 || w == 0 {
        return Err(usage(
            format!("frames are empty (shape {t}×{h}×{w}×3)"),
            FRAMES_HELP,
        ));
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(usage(
            format!("fps must be a positive number, got {fps}"),
            FRAMES_HELP,
        ));
    }
    let (width, height) = match (u32::try_from(w), u32::try_from(h)) {
        (Ok(w), Ok(h)) => (w, h),
        _ => return Err(usage("frames are too large", FRAMES_HELP)),
    };
    // A C-contiguous array is copied frame by frame; any other layout goes through ndarray.
    let view = array.as_array();
    let plane = h * w * 3;
    let contiguous = array.as_slice().ok();
    Ok((0..t)
        .map(|i| {
            let rgb = match contiguous {
                Some(all) => all[i * plane..(i + 1) * plane].to_vec(),
                None => view
                    .index_axis(numpy::ndarray::Axis(0), i)
                    .iter()
                    .copied()
                    .collect(),
            };
            let index = first_index + i as u64;
            Frame {
                index,
                timestamp_s: index as f64 / fps,
                width,
                height,
                rgb,
            }
        })
        .collect())
}

/// The window of `frames` a model with windows of `t` frames sees: the last `t`, or all of them
/// after the first one repeated in front when there are fewer and `pad_short` (as the decoder
/// does).
fn window_of(mut frames: Vec<Frame>, t: usize, pad_short: bool) -> Result<Window, Error> {
    let n = frames.len();
    if n >= t {
        let frames = frames.split_off(n - t);
        let first_index = frames.first().map_or(0, |f| f.index);
        return Ok(Window {
            frames,
            first_index,
            padded: false,
        });
    }
    if !pad_short {
        return Err(VideoError::TooShort {
            path: PathBuf::from("frames"),
            found: n as u64,
            needed: t,
        }
        .into());
    }
    let first = frames[0].clone();
    let first_index = first.index;
    frames.splice(0..0, std::iter::repeat_n(first, t - n));
    Ok(Window {
        frames,
        first_index,
        padded: true,
    })
}

#[pymethods]
impl PyScorer {
    #[new]
    #[pyo3(signature = (
        importance_model=None, detector_model=None, *, proposals=None, models="road", backend="ort",
        precision="fp32", threads=None, threshold=None, detector_threshold=None, pad_short=false,
        ort_lib=None, openvino_lib=None, cache_dir=None, no_cache=false, timings=false
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        importance_model: Option<PathBuf>,
        detector_model: Option<PathBuf>,
        proposals: Option<PathBuf>,
        models: &str,
        backend: &str,
        precision: &str,
        threads: Option<usize>,
        threshold: Option<f64>,
        detector_threshold: Option<f64>,
        pad_short: bool,
        ort_lib: Option<PathBuf>,
        openvino_lib: Option<PathBuf>,
        cache_dir: Option<PathBuf>,
        no_cache: bool,
        timings: bool,
    ) -> PyResult<PyScorer> {
        let settings = settings(Options {
            importance_model,
            detector_model,
            proposals,
            models: models.to_string(),
            backend: backend.to_string(),
            precision: precision.to_string(),
            threads,
            threshold,
            detector_threshold,
            pad_short,
            ort_lib,
            openvino_lib,
            cache_dir,
            no_cache,
            timings,
        })?;
        let scorer = py
            .detach(|| LibScorer::new(&settings))
            .map_err(|e| raise(&e, SCORE_HELP))?;
        let preparer = scorer.preparer();
        let models_json =
            serde_json::to_string(&scorer.models_info()).map_err(|e| internal("json", e))?;
        Ok(PyScorer {
            notes: scorer.notes().to_vec(),
            warnings: scorer.warnings().to_vec(),
            reads_clip: preparer.reads_clip(),
            frames: preparer.frames(),
            threshold: scorer.threshold(),
            pad_short: settings.pad_short,
            models_json,
            inner: Arc::new(Mutex::new(scorer)),
            streaming: Arc::new(AtomicBool::new(false)),
        })
    }

    /// Notes the CLI prints on stderr as `note: ...` (defaults used, options without effect).
    #[getter]
    fn notes(&self) -> Vec<String> {
        self.notes.clone()
    }

    /// Warnings the CLI prints as `warning: ...`.
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    /// Whether the importance model reads the window's frames (false: a clip-free model, which
    /// reads only the boxes of the target frame).
    #[getter]
    fn reads_clip(&self) -> bool {
        self.reads_clip
    }

    /// Frames in a window (T; 1 for a clip-free model).
    #[getter]
    fn frames(&self) -> usize {
        self.frames
    }

    /// The importance threshold of `important`.
    #[getter]
    fn threshold(&self) -> f64 {
        self.threshold
    }

    /// The `models` object of every record, as JSON.
    #[getter]
    fn models_json(&self) -> String {
        self.models_json.clone()
    }

    /// `importance-cli score CLIP [--frame K]`'s JSON document (one line, with its newline).
    #[pyo3(signature = (path, frame=None))]
    fn score_json(&self, py: Python<'_>, path: PathBuf, frame: Option<u64>) -> PyResult<String> {
        self.not_streaming()?;
        let target = frame.map_or(Target::Last, Target::Frame);
        let inner = Arc::clone(&self.inner);
        py.detach(move || {
            let mut scorer = lock(&inner)?;
            to_json(&scorer.score(&path, target)?)
        })
        .map_err(|e| raise(&e, SCORE_HELP))
    }

    /// The line `importance-cli batch` writes for the clip `path` (its record plus `source`, or
    /// its error record), without the newline; `name` is the record's `clip` (the path as the
    /// batch's INPUTs gave it).
    #[pyo3(signature = (path, name=None, frame=None))]
    fn batch_line(
        &self,
        py: Python<'_>,
        path: PathBuf,
        name: Option<String>,
        frame: Option<u64>,
    ) -> PyResult<String> {
        self.not_streaming()?;
        let target = frame.map_or(Target::Last, Target::Frame);
        let inner = Arc::clone(&self.inner);
        py.detach(move || {
            let name = name.unwrap_or_else(|| path.to_string_lossy().into_owned());
            let source = batch::fingerprint(&path);
            let mut scorer = lock(&inner)?;
            let line = match scorer.score(&path, target) {
                Ok(mut report) => {
                    report.clip = name;
                    serde_json::to_string(&ScoredRecord {
                        report: &report,
                        source,
                    })
                }
                Err(e) => serde_json::to_string(&ErrorRecord::new(name, &e)),
            };
            line.map_err(|e| Error::Internal(format!("json: {e}")))
        })
        .map_err(|e| raise(&e, BATCH_HELP))
    }

    /// Score a window given as a T×H×W×3 uint8 RGB array (no file): `boxes` (the proposals
    /// format, as JSON text) replaces the detector when given.
    #[pyo3(signature = (frames, boxes_json=None, clip="<frames>", first_index=0, fps=FRAME_DIR_FPS))]
    fn score_frames_json(
        &self,
        py: Python<'_>,
        frames: PyReadonlyArray4<'_, u8>,
        boxes_json: Option<String>,
        clip: &str,
        first_index: u64,
        fps: f64,
    ) -> PyResult<String> {
        self.not_streaming()?;
        let frames = frames_from_array(&frames, first_index, fps)?;
        let inner = Arc::clone(&self.inner);
        let pad_short = self.pad_short;
        let clip = PathBuf::from(clip);
        py.detach(move || {
            let given = match boxes_json {
                Some(text) => {
                    let parsed =
                        proposals::parse_proposals(&text, &Labels::coco()).map_err(|reason| {
                            Error::Proposals {
                                path: PathBuf::from("boxes"),
                                reason,
                            }
                        })?;
                    Some(("boxes".to_string(), parsed))
                }
                None => None,
            };
            let mut scorer = lock(&inner)?;
            let preparer = scorer.preparer();
            let window = window_of(frames, preparer.frames(), pad_short)?;
            let prepared = preparer.prepare_window(&clip, window)?;
            to_json(&scorer.score_prepared_with(prepared, given)?)
        })
        .map_err(|e| raise(&e, FRAMES_HELP))
    }

    /// `importance-cli stream CLIP [--stride S] [--start A] [--end B]`: an iterator of JSON lines.
    #[pyo3(signature = (path, stride=None, start=None, end=None))]
    fn stream_json(
        &self,
        path: PathBuf,
        stride: Option<u64>,
        start: Option<f64>,
        end: Option<f64>,
    ) -> PyResult<PyStream> {
        let options = StreamOptions {
            stride,
            start_s: start,
            end_s: end,
        };
        if self.streaming.swap(true, Ordering::SeqCst) {
            return Err(usage(
                "this Scorer is streaming a video already: exhaust or close() that stream first, \
                 or use another Scorer",
                SCORER_HELP,
            ));
        }
        let inner = Arc::clone(&self.inner);
        let streaming = Arc::clone(&self.streaming);
        // A rendezvous channel: the stream thread scores the next window only once the one
        // before was taken, so an abandoned iterator costs at most one window.
        let (tx, rx) = mpsc::sync_channel::<Result<String, Error>>(0);
        let handle = std::thread::spawn(move || {
            stream_windows(&inner, &path, &options, &tx);
            // After the scorer's lock is released (inside), so a call that sees false gets it.
            streaming.store(false, Ordering::SeqCst);
        });
        Ok(PyStream {
            rx: Mutex::new(Some(rx)),
            handle: Mutex::new(Some(handle)),
        })
    }
}

/// The stream thread: score the windows of `path` and send each record, until the end, an
/// error, or the receiver is gone.
fn stream_windows(
    inner: &Mutex<LibScorer>,
    path: &std::path::Path,
    options: &StreamOptions,
    tx: &mpsc::SyncSender<Result<String, Error>>,
) {
    let mut scorer = match lock(inner) {
        Ok(s) => s,
        Err(e) => {
            let _ = tx.send(Err(e));
            return;
        }
    };
    let mut stream = match StreamScorer::new(&mut scorer, path, options) {
        Ok(s) => s,
        Err(e) => {
            let _ = tx.send(Err(e));
            return;
        }
    };
    loop {
        let item = match stream.next_scored() {
            Ok(Some(scored)) => to_json(&scored.report),
            Ok(None) => return,
            Err(e) => Err(e),
        };
        let stop = item.is_err();
        // The receiver gone (the iterator dropped): stop decoding.
        if tx.send(item).is_err() || stop {
            return;
        }
    }
}

/// The records of one `stream`, scored on a thread of their own one window ahead.
#[pyclass(module = "importance_cli._native", name = "Stream")]
struct PyStream {
    rx: Mutex<Option<mpsc::Receiver<Result<String, Error>>>>,
    handle: Mutex<Option<JoinHandle<()>>>,
}

impl PyStream {
    /// Drop the receiver and wait for the thread (at most the window it is scoring), so that
    /// the scorer is free again once this returns.
    fn stop(&self) {
        if let Ok(mut rx) = self.rx.lock() {
            *rx = None;
        }
        let handle = self.handle.lock().ok().and_then(|mut h| h.take());
        if let Some(handle) = handle {
            // A panic in the stream thread was reported as the end of the stream already.
            let _ = handle.join();
        }
    }
}

impl Drop for PyStream {
    fn drop(&mut self) {
        self.stop();
    }
}

#[pymethods]
impl PyStream {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__(&self, py: Python<'_>) -> PyResult<Option<String>> {
        let mut guard = self.rx.lock().map_err(|_| internal("stream", "poisoned"))?;
        let Some(rx) = guard.take() else {
            return Ok(None);
        };
        // The receiver moves into the GIL-free closure and back (it is Send, not Sync).
        let (rx, item) = py.detach(move || {
            let item = rx.recv();
            (rx, item)
        });
        if let Ok(Ok(line)) = item {
            *guard = Some(rx);
            return Ok(Some(line));
        }
        drop(guard);
        // The thread has ended or is ending: wait for it, so the scorer is free on return.
        py.detach(|| self.stop());
        match item {
            Ok(Err(e)) => Err(raise(&e, STREAM_HELP)),
            _ => Ok(None),
        }
    }

    /// Stop the stream now: returns once its thread has finished the window it was scoring.
    fn close(&self, py: Python<'_>) {
        py.detach(|| self.stop());
    }
}

/// `batch`'s INPUTs (clips, directories, globs, lists) expanded into clip names, natural
/// order, each once, as `importance-cli batch` takes them.
#[pyfunction]
fn expand_inputs(py: Python<'_>, inputs: Vec<PathBuf>) -> PyResult<Vec<String>> {
    py.detach(|| batch::expand(&inputs))
        .map(|clips| clips.iter().map(batch::Clip::name).collect())
        .map_err(|e| batch_error(&e))
}

fn batch_error(e: &BatchError) -> PyErr {
    match e {
        BatchError::Scorer(e) => raise(e, BATCH_HELP),
        _ => {
            let code = e.exit_code().code();
            let message = e.to_string();
            let stage = message.split(':').next().unwrap_or("batch").to_string();
            let exception = if code == ExitCode::Usage.code() {
                UsageError::new_err(usage_line(&message, BATCH_HELP))
            } else {
                ImportanceError::new_err(message)
            };
            annotate(exception, &stage, code)
        }
    }
}

/// A JSON Lines output written as `importance-cli batch --out FILE` writes it, by the library's
/// own code: the INPUTs expanded (`batch::expand`), the file checked and locked (`OutputLock`,
/// so a batch and a Ray run never write one file at once), an earlier run's records planned
/// (`batch::plan`: skip, retry, refuse other models), the file repaired (`Sink::open`), each
/// record one write of a whole line (`Sink::write`), and the lines put in natural order at the
/// end (`sort_lines`).
#[pyclass(module = "importance_cli._native")]
struct BatchOutput {
    path: PathBuf,
    state: Mutex<OutputState>,
}

struct OutputState {
    clips: Vec<Clip>,
    /// After `plan`: the clips left, by their index in `clips`.
    todo: Vec<usize>,
    skipped: usize,
    sink: Option<Sink>,
    lock: Option<OutputLock>,
}

impl BatchOutput {
    fn state(&self) -> PyResult<MutexGuard<'_, OutputState>> {
        self.state
            .lock()
            .map_err(|_| internal("output", "an earlier call panicked"))
    }
}

#[pymethods]
impl BatchOutput {
    /// Expand `inputs`, check `out` and take its lock; nothing is written yet.
    #[new]
    fn new(py: Python<'_>, inputs: Vec<PathBuf>, out: PathBuf) -> PyResult<BatchOutput> {
        let (clips, lock) = py
            .detach(|| -> Result<_, BatchError> {
                let clips = batch::expand(&inputs)?;
                check_lines_target(&out)?;
                let lock = OutputLock::acquire(&out)?;
                Ok((clips, lock))
            })
            .map_err(|e| batch_error(&e))?;
        Ok(BatchOutput {
            path: out,
            state: Mutex::new(OutputState {
                clips,
                todo: Vec::new(),
                skipped: 0,
                sink: None,
                lock: Some(lock),
            }),
        })
    }

    /// Every clip's name (its records' `clip`), in natural order.
    fn clips(&self) -> PyResult<Vec<String>> {
        Ok(self.state()?.clips.iter().map(Clip::name).collect())
    }

    /// Read what an earlier run left (refusing records of other models or another threshold,
    /// as batch does), repair the file and open it; returns the indices (into `clips()`) of the
    /// clips left to score.
    fn plan(&self, py: Python<'_>, models_json: &str, threshold: f64) -> PyResult<Vec<usize>> {
        let models: serde_json::Value = serde_json::from_str(models_json)
            .map_err(|e| usage(format!("models_json: {e}"), BATCH_HELP))?;
        let made_with = MadeWith::new(models, threshold);
        let mut state = self.state()?;
        let clips = state.clips.clone();
        let path = self.path.clone();
        let (plan, sink) = py
            .detach(|| -> Result<_, BatchError> {
                let plan = batch::plan(clips, &batch::Output::Lines(path), Some(&made_with))?;
                let sink = Sink::open(&plan.output, &plan.repair)?;
                Ok((plan, sink))
            })
            .map_err(|e| batch_error(&e))?;
        let left: std::collections::HashSet<String> = plan.clips.iter().map(Clip::name).collect();
        state.todo = state
            .clips
            .iter()
            .enumerate()
            .filter(|(_, c)| left.contains(&c.name()))
            .map(|(i, _)| i)
            .collect();
        state.skipped = plan.skipped;
        state.sink = Some(sink);
        Ok(state.todo.clone())
    }

    /// Clips already recorded and unchanged (after `plan`).
    #[getter]
    fn skipped(&self) -> PyResult<usize> {
        Ok(self.state()?.skipped)
    }

    /// Write clip `index`'s record: one write of the whole line and its newline.
    fn write(&self, py: Python<'_>, index: usize, line: String) -> PyResult<()> {
        let mut state = self.state()?;
        let OutputState { clips, sink, .. } = &mut *state;
        let clip = clips
            .get(index)
            .ok_or_else(|| usage(format!("no clip {index}"), BATCH_HELP))?;
        let sink = sink
            .as_mut()
            .ok_or_else(|| usage("write before plan", BATCH_HELP))?;
        py.detach(|| sink.write(clip, line))
            .map_err(|e| batch_error(&e))
    }

    /// Put the lines in natural order of their clips (call once every clip has its record),
    /// then close the file and release the lock.
    fn finish(&self, py: Python<'_>) -> PyResult<()> {
        let mut state = self.state()?;
        state.sink = None;
        let path = self.path.clone();
        py.detach(|| sort_lines(&path))
            .map_err(|e| batch_error(&e))?;
        state.lock = None;
        Ok(())
    }

    /// Close the file and release the lock, leaving the lines as they are (an interrupted run).
    fn close(&self) -> PyResult<()> {
        let mut state = self.state()?;
        state.sink = None;
        state.lock = None;
        Ok(())
    }
}

/// Where the default models are looked for, as `importance-cli --version` reports it.
#[pyfunction]
fn default_models_dir() -> (String, String, bool) {
    let found = locate::default_models();
    (
        found.dir.to_string_lossy().into_owned(),
        found.source.to_string(),
        found.exists,
    )
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<PyScorer>()?;
    m.add_class::<PyStream>()?;
    m.add_function(wrap_pyfunction!(expand_inputs, m)?)?;
    m.add_class::<BatchOutput>()?;
    m.add_function(wrap_pyfunction!(default_models_dir, m)?)?;
    m.add("ImportanceError", py.get_type::<ImportanceError>())?;
    m.add("UsageError", py.get_type::<UsageError>())?;
    m.add("ClipError", py.get_type::<ClipError>())?;
    m.add("ProposalsError", py.get_type::<ProposalsError>())?;
    m.add("ModelError", py.get_type::<ModelError>())?;
    m.add("FRAME_DIR_FPS", FRAME_DIR_FPS)?;
    Ok(())
}
