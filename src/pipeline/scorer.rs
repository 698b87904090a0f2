//! Score one clip end to end (docs/architecture.md, "The pipeline"), without any knowledge of
//! the command line.
//!
//! [`Scorer::new`] does everything that does not depend on the clip once — finds and loads the
//! runtime (ONNX Runtime or OpenVINO, see [`crate::runtime`]), loads and checks the models, reads
//! a proposals file — so a caller that scores many clips reuses the sessions.

use std::path::{Path, PathBuf};
use std::time::Instant;

use ndarray::Array5;

use crate::error::{Error, Result};
use crate::model::{
    self, DetectorModel, ImportanceModel, DEFAULT_DETECTOR_THRESHOLD, DEFAULT_IMPORTANCE_THRESHOLD,
};
use crate::model::{ImportanceMeta, TracksMeta, WorkingSize};
use crate::pipeline::detect::{self, DetectorInput};
use crate::pipeline::detections::FrameDetections;
use crate::pipeline::history::{self, Observation};
use crate::pipeline::importance;
use crate::pipeline::labels::Labels;
use crate::pipeline::preprocess;
use crate::pipeline::proposals::{self, Proposal};
use crate::pipeline::track::{Detection, Tracker, TrackerParams};
use crate::report::json::{
    elapsed_ms, sort_objects, DetectorInfo, FrameInfo, ImportanceInfo, ModelsInfo, Object, Report,
    Timings, WindowInfo, SCHEMA_VERSION,
};
use crate::runtime::session::{Backend, BackendKind, Precision};
use crate::runtime::{self, BackendOptions, CacheSetting};
use crate::video::{self, Frame, Target, Window};

/// Where the boxes come from.
#[derive(Debug, Clone, PartialEq)]
pub enum BoxSource {
    /// Run this detector model on the target frame.
    Detector(PathBuf),
    /// Take the boxes from this JSON file (see [`proposals::parse_proposals`]).
    Proposals(PathBuf),
    /// Take each frame's boxes from this MOTChallenge `det.txt` (see
    /// [`crate::pipeline::detections`]), or, for a folder, from its `<clip stem>.txt`.
    Detections(PathBuf),
}

/// Validated settings (ranges already checked by whoever built them, but checked again in
/// [`Scorer::new`] for library callers).
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pub importance_model: PathBuf,
    pub boxes: BoxSource,
    /// Importance threshold for `important`, in \[0,1\]; `None`: the importance model's metadata
    /// `importance_threshold`, else [`DEFAULT_IMPORTANCE_THRESHOLD`].
    pub threshold: Option<f64>,
    /// Overrides the detector's metadata `score_threshold`, in \[0,1\].
    pub detector_threshold: Option<f32>,
    /// Repeat the first frame of a clip shorter than T instead of refusing it.
    pub pad_short: bool,
    /// Intra-op threads per session; `None` lets the runtime choose.
    pub threads: Option<usize>,
    /// Which runtime runs both models.
    pub backend: BackendKind,
    /// bf16 only with OpenVINO.
    pub precision: Precision,
    /// `--ort-lib`; `None` searches the usual places (see
    /// [`crate::runtime::ort_backend::find_runtime`]).
    pub ort_lib: Option<PathBuf>,
    /// `--openvino-lib`; `None` searches the usual places (see
    /// [`crate::runtime::BackendOptions::openvino_lib`]).
    pub openvino_lib: Option<PathBuf>,
    /// Where a backend keeps what it builds between processes (OpenVINO's compiled models).
    pub cache: CacheSetting,
    /// Put each clip's [`Timings`] into its report.
    pub timings: bool,
    /// `--fps`: the frame rate of a frame directory (frame k at k / fps seconds); `None`:
    /// [`video::FRAME_DIR_FPS`]. A video file's own rate is always used.
    pub fps: Option<f64>,
}

enum Boxes {
    Detector {
        model: Box<DetectorModel>,
        labels: Labels,
        threshold: f32,
    },
    Proposals {
        path: PathBuf,
        proposals: Vec<Proposal>,
    },
    /// A detections file read once, or a folder of them read clip by clip.
    Detections {
        path: PathBuf,
        file: Option<FrameDetections>,
    },
}

/// A prepared clip's candidates ([`Scorer::candidates`]), ranked best first, at most N: they
/// fill the slots 0.. in this order.
#[derive(Debug, Clone)]
pub struct Candidates {
    pub proposals: Vec<Proposal>,
    /// The record's `models.detector` when the boxes were a caller's own; `None`: the scorer's.
    detector: Option<DetectorInfo>,
    /// Each candidate's track id ([`Scorer::score_tracked`]); `None`: 1, 2, … in slot order.
    track_ids: Option<Vec<u64>>,
}

/// The past of each candidate, for a model that reads `tracks` ([`Scorer::score_candidates`]).
#[derive(Debug, Clone, Copy)]
pub struct Histories<'a> {
    /// The video's frame interval in seconds (1 / fps): the sampling rule's half-frame
    /// tolerance ([`crate::pipeline::history`]).
    pub frame_interval_s: f64,
    /// One entry per candidate, in the candidates' order: its track's detector-matched boxes,
    /// oldest first (the target frame's own may be among them; later ones are not used).
    pub observations: &'a [&'a [Observation]],
}

/// Models loaded and checked, ready to score clips.
pub struct Scorer {
    importance: ImportanceModel,
    boxes: Boxes,
    threshold: f64,
    pad_short: bool,
    timings: bool,
    fps: Option<f64>,
    notes: Vec<String>,
    warnings: Vec<String>,
    /// How the detector was loaded, for [`Scorer::second_detector`]; `None` without one.
    detector_source: Option<(PathBuf, BackendOptions)>,
    /// The runtime of the detector's session once [`Scorer::second_detector`] has rebuilt it
    /// with its share of the CPUs (after `boxes`, so that it is dropped after the session).
    detector_backend: Option<Box<dyn Backend>>,
    // Last, so that it is dropped after the sessions it made (fields drop in order).
    _backend: Box<dyn Backend>,
}

fn probability(name: &str, p: f64) -> Result<()> {
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(Error::Settings(format!("{name} must be in [0,1], got {p}")))
    }
}

/// What [`SecondDetectorPlan::load`] needs: `Send`, so that the copy loads on the thread that
/// runs it.
#[derive(Debug, Clone)]
pub struct SecondDetectorPlan {
    path: PathBuf,
    options: BackendOptions,
    labels: Labels,
    threshold: f32,
    proposals: usize,
}

impl SecondDetectorPlan {
    /// The copy: the same file in a runtime of its own, with the plan's thread count.
    pub fn load(self) -> Result<SecondDetector> {
        let backend = runtime::open(&self.options)?;
        let model = model::load_detector(backend.as_ref(), &self.path)?;
        Ok(SecondDetector {
            model,
            labels: self.labels,
            threshold: self.threshold,
            proposals: self.proposals,
            _backend: backend,
        })
    }
}

/// A second session of a [`Scorer`]'s detector ([`Scorer::second_detector`]), to run on another
/// thread; what it keeps of a frame is what the scorer's own session would keep.
pub struct SecondDetector {
    model: DetectorModel,
    labels: Labels,
    threshold: f32,
    proposals: usize,
    // Last, so that it is dropped after the session it made.
    _backend: Box<dyn Backend>,
}

/// What a [`SecondDetector`] found on one frame, for the scorer to use instead of running its
/// own detector there.
#[derive(Debug, Clone)]
pub struct Detected {
    /// The frame's kept proposals, in its pixels, best first.
    pub proposals: Vec<Proposal>,
    /// The detector's milliseconds (its `timings_ms.detect`).
    pub detect_ms: f64,
}

impl SecondDetector {
    /// The detector on one frame's input, as [`Scorer`] runs its own.
    pub fn detect(&mut self, input: &DetectorInput) -> Result<Detected> {
        let mut timings = Timings::default();
        let proposals = detect_and_select(
            &mut self.model,
            &self.labels,
            self.threshold,
            self.proposals,
            input,
            &mut timings,
        )?;
        Ok(Detected {
            proposals,
            detect_ms: timings.detect,
        })
    }
}

/// The detector on one frame's input, its boxes in the frame's pixels and the `n` kept of them
/// (its time added to `timings.detect`): for the target frame and for the history's frames alike.
fn detect_and_select(
    model: &mut DetectorModel,
    labels: &Labels,
    threshold: f32,
    n: usize,
    input: &DetectorInput,
    timings: &mut Timings,
) -> Result<Vec<Proposal>> {
    let t = Instant::now();
    let all = detect::detect(model, &input.image, labels)?;
    let all = detect::to_frame_pixels(all, input.scale);
    timings.detect += elapsed_ms(t);
    Ok(proposals::select(all, &model.meta.keep, threshold, n))
}

impl Scorer {
    pub fn new(settings: &Settings) -> Result<Scorer> {
        if let Some(p) = settings.threshold {
            probability("threshold", p)?;
        }
        if let Some(p) = settings.detector_threshold {
            probability("detector threshold", f64::from(p))?;
        }
        if let Some(f) = settings.fps {
            if !(f.is_finite() && f > 0.0) {
                return Err(Error::Settings(format!("fps must be above 0, got {f}")));
            }
        }
        let backend_options = BackendOptions {
            kind: settings.backend,
            precision: settings.precision,
            threads: settings.threads,
            ort_lib: settings.ort_lib.clone(),
            openvino_lib: settings.openvino_lib.clone(),
            cache: settings.cache.clone(),
        };
        let opened = runtime::open(&backend_options)?;
        let runtime = opened.as_ref();
        // Building a session is mostly single-threaded: the two models load side by side. The
        // importance model's problems are still reported first.
        let (importance, detector) = std::thread::scope(|scope| {
            let detector = match &settings.boxes {
                BoxSource::Detector(path) => {
                    Some(scope.spawn(|| model::load_detector(runtime, path)))
                }
                BoxSource::Proposals(_) | BoxSource::Detections(_) => None,
            };
            let importance = model::load_importance(runtime, &settings.importance_model);
            let detector = detector.map(|handle| {
                handle.join().unwrap_or_else(|_| {
                    Err(Error::Internal("loading the detector panicked".into()))
                })
            });
            (importance, detector)
        });
        let importance = importance?;
        let mut notes = Vec::new();
        let mut warnings = runtime.warnings();
        if importance.file.precision != settings.precision {
            warnings.push(format!(
                "{} compiled {} for {} instead of the requested {}",
                settings.backend.title(),
                settings.importance_model.display(),
                importance.file.precision.name(),
                settings.precision.name()
            ));
        }
        if !importance.meta.from_metadata && !importance.meta.reads_clip {
            notes.push(format!(
                "{}: no `importance-cli` metadata; its one input is `boxes`, so it reads no clip \
                 ({} boxes, the paper's hood box {:?})",
                settings.importance_model.display(),
                importance.meta.proposals,
                importance.meta.hood_box
            ));
        } else if !importance.meta.from_metadata {
            notes.push(format!(
                "{}: no `importance-cli` metadata; using its input shapes ({} frames, {}×{}, {} boxes) \
                 and the paper's hood box {:?}",
                settings.importance_model.display(),
                importance.meta.frames,
                importance.meta.height,
                importance.meta.width,
                importance.meta.proposals,
                importance.meta.hood_box
            ));
        }
        let boxes = match (&settings.boxes, detector) {
            (BoxSource::Detector(path), Some(model)) => {
                let model = model?;
                // int8 is for the importance model only; the detector runs in fp32 then.
                let expected = match settings.precision {
                    Precision::Int8 => Precision::Fp32,
                    other => other,
                };
                if model.file.precision != expected {
                    warnings.push(format!(
                        "{} compiled {} for {} instead of the requested {}",
                        settings.backend.title(),
                        path.display(),
                        model.file.precision.name(),
                        settings.precision.name()
                    ));
                }
                if !model.meta.from_metadata {
                    notes.push(format!(
                        "{}: no `importance-cli` metadata; keeping the paper's road classes with \
                         COCO names, score threshold {DEFAULT_DETECTOR_THRESHOLD}",
                        path.display()
                    ));
                }
                let threshold = settings
                    .detector_threshold
                    .or(model.meta.score_threshold)
                    .unwrap_or(DEFAULT_DETECTOR_THRESHOLD);
                Boxes::Detector {
                    labels: Labels::for_detector(&model.meta),
                    model: Box::new(model),
                    threshold,
                }
            }
            (BoxSource::Detector(_), None) => {
                return Err(Error::Internal("the detector was not loaded".into()))
            }
            (BoxSource::Detections(path), _) => {
                if settings.detector_threshold.is_some() {
                    notes.push("--detector-threshold has no effect with --detections".into());
                }
                let file = if path.is_dir() {
                    None
                } else {
                    Some(FrameDetections::read(path)?)
                };
                Boxes::Detections {
                    path: path.clone(),
                    file,
                }
            }
            (BoxSource::Proposals(path), _) => {
                if settings.detector_threshold.is_some() {
                    notes.push("--detector-threshold has no effect with --proposals".into());
                }
                let proposals = proposals::read_proposals(path, &Labels::coco())?;
                let n = importance.meta.proposals;
                if proposals.len() > n {
                    notes.push(format!(
                        "{}: {} proposals, the model takes {n}: keeping the {n} best",
                        path.display(),
                        proposals.len()
                    ));
                }
                Boxes::Proposals {
                    path: path.clone(),
                    proposals,
                }
            }
        };
        let threshold = settings
            .threshold
            .or(importance.meta.importance_threshold)
            .unwrap_or(DEFAULT_IMPORTANCE_THRESHOLD);
        Ok(Scorer {
            importance,
            boxes,
            threshold,
            pad_short: settings.pad_short,
            timings: settings.timings,
            fps: settings.fps,
            notes,
            warnings,
            detector_source: match &settings.boxes {
                BoxSource::Detector(path) => Some((path.clone(), backend_options)),
                BoxSource::Proposals(_) | BoxSource::Detections(_) => None,
            },
            detector_backend: None,
            _backend: opened,
        })
    }

    /// How to load a second copy of this scorer's detector, with its labels and threshold, on
    /// another thread: `stream` runs one on the decode thread for every other scored frame,
    /// beside the models on the frame before ([`crate::pipeline::sliding`]). Only when the
    /// thread count is the runtime's choice (an explicit `--threads` is the user's budget) and
    /// this process may use at least two CPUs: the copy then gets half of them, and this
    /// scorer's own detector is rebuilt with the other half (two sessions of every CPU each
    /// take turns on the cores: measured on 2 CPUs, a two-thread and a one-thread session side
    /// by side detected 1.06× as fast as the two-thread one alone, two one-thread sessions
    /// 1.30×). `None` otherwise, without a detector, or when the rebuild fails (the scorer's
    /// detector is then as it was).
    pub fn second_detector(&mut self) -> Option<SecondDetectorPlan> {
        let (
            Some((path, options)),
            Boxes::Detector {
                model,
                labels,
                threshold,
            },
        ) = (&self.detector_source, &mut self.boxes)
        else {
            return None;
        };
        let cpus = runtime::max_threads();
        if options.threads.is_some() || cpus < 2 {
            return None;
        }
        if self.detector_backend.is_none() {
            let own = BackendOptions {
                threads: Some(cpus - cpus / 2),
                ..options.clone()
            };
            let backend = runtime::open(&own).ok()?;
            let rebuilt = model::load_detector(backend.as_ref(), path).ok()?;
            model.session = rebuilt.session;
            self.detector_backend = Some(backend);
        }
        Some(SecondDetectorPlan {
            path: path.clone(),
            options: BackendOptions {
                threads: Some(cpus / 2),
                ..options.clone()
            },
            labels: labels.clone(),
            threshold: *threshold,
            proposals: self.importance.meta.proposals,
        })
    }

    /// Things the user should know (defaults used, options without effect), one line each.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// Things that may make the results differ from what the user expects (bf16 without native
    /// support, a precision the runtime did not honour), one line each.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// What decoding and preprocessing need, detached from the sessions so that other threads
    /// can prepare clips while this scorer runs the models.
    pub fn preparer(&self) -> Preparer {
        let source = match self.boxes {
            Boxes::Detector { .. } => Source::Detector,
            Boxes::Detections { .. } => Source::Detections,
            Boxes::Proposals { .. } => Source::Proposals,
        };
        Preparer::of(&self.importance.meta, source, self.pad_short, self.fps)
    }

    /// Score the window of `clip` ending at `target`.
    pub fn score(&mut self, clip: &Path, target: Target) -> Result<Report> {
        let prepared = self.preparer().prepare(clip, target)?;
        self.score_prepared(prepared)
    }

    /// The models as every record names them.
    pub fn models_info(&self) -> ModelsInfo {
        let file = &self.importance.file;
        ModelsInfo {
            importance: ImportanceInfo {
                path: path_string(&file.path),
                sha256: file.sha256.clone(),
                trained: self.importance.meta.trained,
                backend: file.backend,
                precision: file.precision,
            },
            detector: match &self.boxes {
                Boxes::Detector { model, .. } => DetectorInfo::Model {
                    path: path_string(&model.file.path),
                    sha256: model.file.sha256.clone(),
                    backend: model.file.backend,
                    precision: model.file.precision,
                },
                Boxes::Proposals { path, .. } => DetectorInfo::Proposals {
                    proposals: path_string(path),
                },
                Boxes::Detections { path, .. } => DetectorInfo::Detections {
                    detections: path_string(path),
                },
            },
        }
    }

    /// The importance threshold of `important`.
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// Run the models on a prepared clip, its objects tracked over the window's frames: with a
    /// detections file, its boxes of every earlier frame [`Prepared::earlier`] lists (the
    /// window's, and a model that reads `tracks` its history's reach); with the detector, the
    /// [`Prepared::history`] frames (a model that reads `tracks`: the frames nearest its rows)
    /// and the target frame; with a proposals file, the target frame's alone (ids 1, 2, … in
    /// slot order; see docs/architecture.md, "The tracker").
    pub fn score_prepared(&mut self, mut prepared: Prepared) -> Result<Report> {
        let mut tracker = self.tracker();
        self.track_history(&mut prepared, &mut tracker)?;
        // The window's own frame interval where it has two frames, else 30 fps's.
        let interval = match prepared.earlier.as_slice() {
            [.., (_, t)] if prepared.target.timestamp_s > *t => prepared.target.timestamp_s - t,
            _ => 1.0 / video::FRAME_DIR_FPS,
        };
        if let Boxes::Detections { .. } = self.boxes {
            let clip = PathBuf::from(&prepared.clip);
            let file = self.detections_for(&clip)?.into_owned();
            file.check_length(frame_count(&clip, &prepared)?, &clip)?;
            let n = self.importance.meta.proposals;
            let (width, height) = (prepared.target.width, prepared.target.height);
            tracker.set_frame(width, height);
            for &(index, timestamp_s) in &prepared.earlier {
                let seen = track_input(&proposals::rank(file.frame(index), n), width, height);
                tracker.update(timestamp_s, &seen);
            }
            return self.score_tracked(prepared, &mut tracker, Some(&file), interval);
        }
        self.score_tracked(prepared, &mut tracker, None, interval)
    }

    /// The working size at which this scorer's detector looks at a frame, when the boxes come
    /// from the detector and its metadata has one: the detector's input can then be made from
    /// the frame while decoding, and the frame's pixels dropped (`stream` without pictures).
    pub fn shrinks_for_detector(&self) -> Option<WorkingSize> {
        match &self.boxes {
            Boxes::Detector { model, .. } => model.meta.working_size,
            Boxes::Proposals { .. } | Boxes::Detections { .. } => None,
        }
    }

    /// The detector and `tracker` on `prepared`'s history frames, oldest first (their time added
    /// to its `detect` and `preprocess` timings), so that the target frame's tracks have a past.
    fn track_history(&mut self, prepared: &mut Prepared, tracker: &mut Tracker) -> Result<()> {
        let Boxes::Detector {
            model,
            labels,
            threshold,
        } = &mut self.boxes
        else {
            return Ok(());
        };
        let n = self.importance.meta.proposals;
        let started = Instant::now();
        let timings = &mut prepared.timings;
        for frame in std::mem::take(&mut prepared.history) {
            let t = Instant::now();
            let input = detect::input(&frame, model.meta.working_size)?;
            timings.preprocess += elapsed_ms(t);
            let kept = detect_and_select(model, labels, *threshold, n, &input, timings)?;
            let (width, height) = (frame.width, frame.height);
            tracker.set_frame(width, height);
            tracker.update(frame.timestamp_s, &track_input(&kept, width, height));
        }
        timings.total += elapsed_ms(started);
        Ok(())
    }

    /// A tracker for one clip or stream, keeping each track's boxes for as long as the model's
    /// history reaches back (at least [`TrackerParams::default`]'s).
    pub fn tracker(&self) -> Tracker {
        let mut params = TrackerParams::default();
        if let Some(spec) = self.importance.meta.tracks {
            let reach = spec.steps as f64 * spec.step_s + 1.0;
            params.keep_s = params.keep_s.max(reach);
        }
        Tracker::new(params)
    }

    /// Score `prepared` with its objects tracked by `tracker`, which has seen the earlier
    /// frames of the same clip or stream (`stream`'s tracks persist across targets): every
    /// candidate gets its track's id, and a model that reads `tracks` its track's past boxes
    /// (`frame_interval_s`: the video's, 1 / fps). With `--detections`, `file` is the clip's
    /// detections ([`Scorer::detections_for`], read once by the caller; read here when `None`).
    pub fn score_tracked(
        &mut self,
        mut prepared: Prepared,
        tracker: &mut Tracker,
        file: Option<&FrameDetections>,
        frame_interval_s: f64,
    ) -> Result<Report> {
        let n = self.importance.meta.proposals;
        let mut candidates = match (&self.boxes, file) {
            (Boxes::Detections { .. }, Some(file)) => Candidates {
                proposals: proposals::rank(file.frame(prepared.target.index), n),
                detector: None,
                track_ids: None,
            },
            _ => self.candidates(&mut prepared, None)?,
        };
        let (width, height) = (prepared.target.width, prepared.target.height);
        let seen = track_input(&candidates.proposals, width, height);
        tracker.set_frame(width, height);
        let ids = tracker.update(prepared.target.timestamp_s, &seen);
        // Each candidate's past as the history sampler takes it: detector-matched boxes,
        // normalised like `boxes`.
        let past: Vec<Vec<Observation>> = match self.importance.meta.tracks {
            Some(_) => ids
                .iter()
                .map(|&id| {
                    tracker
                        .observations(id)
                        .iter()
                        .map(|o| Observation {
                            timestamp_s: o.timestamp_s,
                            box_norm: proposals::normalise(o.box_px, width, height).1,
                        })
                        .collect()
                })
                .collect(),
            None => Vec::new(),
        };
        let observations: Vec<&[Observation]> = past.iter().map(Vec::as_slice).collect();
        let histories = self.importance.meta.tracks.map(|_| Histories {
            frame_interval_s,
            observations: &observations,
        });
        candidates.track_ids = Some(ids);
        self.score_candidates(prepared, candidates, histories)
    }

    /// Whether the boxes come from `--detections`.
    pub fn reads_detections(&self) -> bool {
        matches!(self.boxes, Boxes::Detections { .. })
    }

    /// The detections file of `clip`: the one file, or `<stem>.txt` of the folder.
    pub fn detections_for(&self, clip: &Path) -> Result<std::borrow::Cow<'_, FrameDetections>> {
        match &self.boxes {
            Boxes::Detections {
                file: Some(file), ..
            } => Ok(std::borrow::Cow::Borrowed(file)),
            Boxes::Detections { path, file: None } => {
                let stem = clip.file_stem().ok_or_else(|| {
                    Error::detections(path, None, format!("{}: no file stem", clip.display()))
                })?;
                let mut name = stem.to_os_string();
                name.push(".txt");
                Ok(std::borrow::Cow::Owned(FrameDetections::read(
                    &path.join(name),
                )?))
            }
            _ => Err(Error::Internal("no detections file".into())),
        }
    }

    /// [`Scorer::score_prepared`], with `boxes` (a name for the record's `models.detector`, and
    /// the proposals) in place of this scorer's detector or proposals file when given: a library
    /// caller's own boxes for one clip, as `--proposals` would give them. A model that reads
    /// `tracks` gets no history (all rows invalid); [`Scorer::candidates`] and
    /// [`Scorer::score_candidates`] are the two halves, with the histories between them.
    pub fn score_prepared_with(
        &mut self,
        mut prepared: Prepared,
        boxes: Option<(String, Vec<Proposal>)>,
    ) -> Result<Report> {
        let candidates = self.candidates(&mut prepared, boxes)?;
        self.score_candidates(prepared, candidates, None)
    }

    /// What a model that reads the `tracks` input asks for (its `history_steps` and
    /// `history_step_s`); `None` for a model that reads no history.
    pub fn tracks(&self) -> Option<TracksMeta> {
        self.importance.meta.tracks
    }

    /// The first half of [`Scorer::score_prepared_with`]: the prepared clip's candidates, from
    /// `boxes` when given, else from this scorer's detector on the target frame (its time added
    /// to `prepared`'s timings) or its proposals file; ranked best first, at most N. They fill
    /// the slots in this order.
    pub fn candidates(
        &mut self,
        prepared: &mut Prepared,
        boxes: Option<(String, Vec<Proposal>)>,
    ) -> Result<Candidates> {
        let started = Instant::now();
        let n = self.importance.meta.proposals;
        let timings = &mut prepared.timings;
        let (detector, proposals) = match (boxes, &mut self.boxes) {
            (Some((name, given)), _) => (
                Some(DetectorInfo::Proposals { proposals: name }),
                proposals::rank(given, n),
            ),
            (
                None,
                Boxes::Detector {
                    model,
                    labels,
                    threshold,
                },
            ) => {
                if let Some(detected) = prepared.detected.take() {
                    // Found beside the models by the second detector: its time is this frame's.
                    timings.detect += detected.detect_ms;
                    timings.total += detected.detect_ms;
                    (None, detected.proposals)
                } else {
                    let t = Instant::now();
                    let input = match prepared.detector_input.take() {
                        Some(input) => input,
                        None => detect::input(&prepared.target, model.meta.working_size)?,
                    };
                    timings.preprocess += elapsed_ms(t);
                    (
                        None,
                        detect_and_select(model, labels, *threshold, n, &input, timings)?,
                    )
                }
            }
            (None, Boxes::Proposals { proposals, .. }) => {
                (None, proposals::rank(proposals.clone(), n))
            }
            (None, Boxes::Detections { .. }) => {
                let clip = PathBuf::from(&prepared.clip);
                let frame = self.detections_for(&clip)?.frame(prepared.target.index);
                (None, proposals::rank(frame, n))
            }
        };
        timings.total += elapsed_ms(started);
        Ok(Candidates {
            proposals,
            detector,
            track_ids: None,
        })
    }

    /// The second half of [`Scorer::score_prepared_with`]: fill the slots with `candidates` (in
    /// their order) and score them. A model that reads `tracks` gets slot i's history sampled
    /// from `histories.observations[i]` (docs/architecture.md, "The model contract"); without
    /// `histories`, every row is invalid (the masked short history of a stream's first frame).
    pub fn score_candidates(
        &mut self,
        prepared: Prepared,
        candidates: Candidates,
        histories: Option<Histories<'_>>,
    ) -> Result<Report> {
        let started = Instant::now();
        let meta = self.importance.meta.clone();
        let Prepared {
            clip,
            target: last,
            window: window_info,
            tensor: clip_tensor,
            mut timings,
            earlier: _,
            detector_input: _,
            detected: _,
            history: _,
        } = prepared;
        let (width, height) = (last.width, last.height);
        let mut models = self.models_info();
        if let Some(detector) = candidates.detector {
            models.detector = detector;
        }
        let track_ids = candidates
            .track_ids
            .unwrap_or_else(|| (1..=candidates.proposals.len() as u64).collect());
        let candidates = candidates.proposals;
        if track_ids.len() != candidates.len() {
            return Err(Error::Internal(format!(
                "{} track ids for {} candidates",
                track_ids.len(),
                candidates.len()
            )));
        }
        if let Some(h) = &histories {
            if h.observations.len() != candidates.len() {
                return Err(Error::Internal(format!(
                    "{} histories for {} candidates",
                    h.observations.len(),
                    candidates.len()
                )));
            }
        }
        let tracks = meta.tracks.map(|spec| match &histories {
            Some(h) => history::pack(
                h.observations,
                meta.proposals,
                last.timestamp_s,
                &spec,
                h.frame_interval_s,
            ),
            None => history::masked(meta.proposals, &spec),
        });
        let slots = proposals::fill_slots(candidates, meta.proposals, meta.hood_box, width, height);
        let t = Instant::now();
        let scores = importance::score(
            &mut self.importance,
            clip_tensor.as_ref(),
            &slots.boxes,
            tracks.as_ref(),
        )?;
        timings.importance = elapsed_ms(t);
        drop(clip_tensor);

        let mut objects: Vec<Object> = slots
            .objects
            .into_iter()
            .zip(scores)
            .zip(track_ids)
            .map(|((placed, importance), track_id)| Object {
                box_px: placed.box_px,
                box_norm: placed.box_norm,
                label: placed.proposal.label,
                label_id: placed.proposal.label_id,
                detector_score: placed.proposal.score,
                importance,
                important: f64::from(importance) >= self.threshold,
                track_id,
            })
            .collect();
        sort_objects(&mut objects);
        timings.total += elapsed_ms(started);

        Ok(Report {
            schema_version: SCHEMA_VERSION,
            clip,
            frame: FrameInfo {
                index: last.index,
                timestamp_s: last.timestamp_s,
                width,
                height,
            },
            window: window_info,
            models,
            threshold: self.threshold,
            objects,
            timings_ms: self.timings.then_some(timings),
        })
    }
}

/// How long the bare ONNX Runtime sessions took on one prepared clip ([`Scorer::time_sessions`]).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct SessionTimes {
    /// Model loading (both sessions), when the caller measured it.
    pub load_ms: Option<f64>,
    /// The untimed-in-`detect_ms` first run of each session (arena growth, first-touch costs).
    pub first_detect_ms: Option<f64>,
    pub first_importance_ms: f64,
    /// One entry per repeat; empty with `--proposals` (no detector).
    pub detect_ms: Vec<f64>,
    pub importance_ms: Vec<f64>,
    /// Whether the backend took each compiled model from its cache (`null`: no cache).
    pub importance_from_cache: Option<bool>,
    pub detector_from_cache: Option<bool>,
}

impl Scorer {
    /// The benchmark's floor: run the detector and the importance session `repeats` times each
    /// (alternating, as scoring does) on inputs prepared once, timing only the session runs.
    /// Decoding, resizing, the detector's input image and the boxes are made before the clock
    /// starts; a first run of each session is timed apart.
    #[doc(hidden)]
    pub fn time_sessions(&mut self, prepared: &Prepared, repeats: usize) -> Result<SessionTimes> {
        let meta = self.importance.meta.clone();
        let last = &prepared.target;
        let mut times = SessionTimes {
            importance_from_cache: self.importance.file.from_cache,
            ..SessionTimes::default()
        };
        let (image, candidates) = match &mut self.boxes {
            Boxes::Detector {
                model,
                labels,
                threshold,
            } => {
                times.detector_from_cache = model.file.from_cache;
                let input = detect::input(last, model.meta.working_size)?;
                let image = input.image;
                let t = Instant::now();
                let all = detect::detect(model, &image, labels)?;
                let all = detect::to_frame_pixels(all, input.scale);
                times.first_detect_ms = Some(elapsed_ms(t));
                let kept = proposals::select(all, &model.meta.keep, *threshold, meta.proposals);
                (Some(image), kept)
            }
            Boxes::Proposals { proposals, .. } => {
                (None, proposals::rank(proposals.clone(), meta.proposals))
            }
            Boxes::Detections { .. } => {
                let clip = PathBuf::from(&prepared.clip);
                let frame = self.detections_for(&clip)?.frame(last.index);
                (None, proposals::rank(frame, meta.proposals))
            }
        };
        let slots = proposals::fill_slots(
            candidates,
            meta.proposals,
            meta.hood_box,
            last.width,
            last.height,
        );
        // A model that reads `tracks` is timed on a masked history (the cost is the same).
        let tracks = meta
            .tracks
            .map(|spec| history::masked(meta.proposals, &spec));
        let model = &mut self.importance;
        let mut score = || {
            importance::score(
                model,
                prepared.tensor.as_ref(),
                &slots.boxes,
                tracks.as_ref(),
            )
        };
        let t = Instant::now();
        score()?;
        times.first_importance_ms = elapsed_ms(t);
        for _ in 0..repeats {
            if let (Some(image), Boxes::Detector { model, labels, .. }) = (&image, &mut self.boxes)
            {
                let t = Instant::now();
                detect::detect(model, image, labels)?;
                times.detect_ms.push(elapsed_ms(t));
            }
            let t = Instant::now();
            score()?;
            times.importance_ms.push(elapsed_ms(t));
        }
        Ok(times)
    }
}

/// Decodes and preprocesses clips for a [`Scorer`]; cheap to clone and `Send`, so decode workers
/// can each hold one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Preparer {
    /// False for a clip-free model: only the target frame is decoded, and nothing is packed.
    reads_clip: bool,
    frames: usize,
    height: usize,
    width: usize,
    pad_short: bool,
    /// A frame directory's rate (`--fps`).
    fps: Option<f64>,
    /// A model that reads `tracks`, with boxes that can be had for earlier frames (the detector
    /// or a detections file): the history to look back for, and whether the detector needs
    /// those frames' pixels ([`Prepared::history`]).
    lookback: Option<(TracksMeta, bool)>,
}

/// Where a [`Preparer`]'s boxes will come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Source {
    Detector,
    Detections,
    Proposals,
}

/// A clip decoded and packed for the importance model: everything that needs no session.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The clip's path as given.
    pub clip: String,
    /// The target frame (the window's last), full resolution, for the detector and for drawing.
    pub target: Frame,
    pub window: WindowInfo,
    /// `[1, 3, T, H, W]`, values in [-1, 1]; `None` for a model that reads no clip.
    pub tensor: Option<Array5<f32>>,
    /// Decoding and packing so far (`total`: their wall time); the scorer adds the rest.
    pub timings: Timings,
    /// The frames before the target that the tracker may see: (index, timestamp in seconds),
    /// oldest first: the window's, and for a model that reads `tracks` those of its history's
    /// reach (for tracking with a detections file, which has boxes for every one).
    pub earlier: Vec<(u64, f64)>,
    /// The detector's input, when it was made while decoding ([`Scorer::shrinks_for_detector`];
    /// `target` then has no pixels); `None`: made from `target` when the detector runs.
    pub detector_input: Option<DetectorInput>,
    /// The target frame's detections, when a [`SecondDetector`] found them while decoding;
    /// the scorer's detector then does not run on it.
    pub detected: Option<Detected>,
    /// For a model that reads `tracks` with the detector: the earlier frames nearest each of
    /// its history's rows ([`history::frames_for_rows`]), with their pixels, oldest first; the
    /// detector and the tracker run on them before the target frame. Empty otherwise.
    pub history: Vec<Frame>,
}

impl Preparer {
    fn of(meta: &ImportanceMeta, source: Source, pad_short: bool, fps: Option<f64>) -> Preparer {
        let lookback = match (meta.tracks, source) {
            (Some(tracks), Source::Detector) => Some((tracks, true)),
            (Some(tracks), Source::Detections) => Some((tracks, false)),
            (_, Source::Proposals) | (None, _) => None,
        };
        Preparer {
            reads_clip: meta.reads_clip,
            frames: meta.frames,
            height: meta.height,
            width: meta.width,
            pad_short,
            fps,
            lookback,
        }
    }

    /// The preparer that [`Scorer::new`] with `settings` would give, from the importance
    /// model's metadata alone (read without loading it), so that a clip can be decoded while
    /// the models load; `None` when the metadata cannot say.
    pub fn peek(settings: &Settings) -> Option<Preparer> {
        let meta = model::peek_importance(&settings.importance_model)?;
        let source = match settings.boxes {
            BoxSource::Detector(_) => Source::Detector,
            BoxSource::Detections(_) => Source::Detections,
            BoxSource::Proposals(_) => Source::Proposals,
        };
        Some(Preparer::of(
            &meta,
            source,
            settings.pad_short,
            settings.fps,
        ))
    }

    /// Frames in a window (T; 1 for a model that reads no clip).
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Whether the model reads the window's frames (false: only the target frame is needed).
    pub fn reads_clip(&self) -> bool {
        self.reads_clip
    }

    /// `--fps`, a frame directory's rate, when given.
    pub fn frame_dir_fps(&self) -> Option<f64> {
        self.fps
    }

    /// Decode the window of `clip` ending at `target` and pack it.
    /// For a model that reads `tracks`, also the frames before the target that its history
    /// reaches ([`Prepared::earlier`], [`Prepared::history`]); a clip that starts within that
    /// reach gives fewer, and the rows before its start stay masked.
    pub fn prepare(&self, clip: &Path, target: Target) -> Result<Prepared> {
        let started = Instant::now();
        let Some((tracks, pixels)) = self.lookback else {
            let window = video::read_window(clip, self.frames, target, self.pad_short)?;
            return self.prepare_decoded(clip, window, elapsed_ms(started));
        };
        let dir_fps = self.fps.filter(|_| clip.is_dir());
        // Where a frame's time is its index over a frame directory's rate, the pick sees that.
        let pick = |times: &[(u64, f64)], target: (u64, f64)| -> Vec<bool> {
            if !pixels {
                return vec![false; times.len()];
            }
            let interval = match times.last() {
                Some(&(_, t)) if target.1 > t => target.1 - t,
                _ => 1.0 / dir_fps.unwrap_or(video::FRAME_DIR_FPS),
            };
            let stamps: Vec<f64> = times.iter().map(|&(_, t)| t).collect();
            history::frames_for_rows(&stamps, target.1, &tracks, interval)
        };
        let lookback = video::Lookback {
            seconds: tracks.reach_s(),
            frame_dir_fps: dir_fps,
            pick: &pick,
        };
        let (window, back) =
            video::read_window_looking_back(clip, self.frames, target, self.pad_short, &lookback)?;
        let mut prepared = self.prepare_decoded(clip, window, elapsed_ms(started))?;
        let mut earlier: Vec<(u64, f64)> = back.iter().map(|f| (f.index, f.timestamp_s)).collect();
        earlier.extend(prepared.earlier.iter().copied());
        earlier.sort_by_key(|f| f.0);
        earlier.dedup_by_key(|f| f.0);
        prepared.earlier = earlier;
        prepared.history = back.into_iter().filter(|f| !f.rgb.is_empty()).collect();
        Ok(prepared)
    }

    /// Pack a window that took `decode_ms` to decode elsewhere (another thread, a stream).
    pub fn prepare_decoded(&self, clip: &Path, window: Window, decode_ms: f64) -> Result<Prepared> {
        let mut prepared = self.prepare_window(clip, window)?;
        prepared.timings.decode = decode_ms;
        prepared.timings.total += decode_ms;
        Ok(prepared)
    }

    /// Pack an already decoded window (e.g. from a streaming decoder) of `clip`.
    pub fn prepare_window(&self, clip: &Path, mut window: Window) -> Result<Prepared> {
        let started = Instant::now();
        if let Some(fps) = self.fps.filter(|_| clip.is_dir()) {
            for frame in &mut window.frames {
                frame.timestamp_s = frame.index as f64 / fps;
            }
        }
        if window.frames.len() != self.frames {
            return Err(Error::Internal(format!(
                "the decoder returned {} frames, expected {}",
                window.frames.len(),
                self.frames
            )));
        }
        let tensor = if self.reads_clip {
            Some(preprocess::pack_clip(&window, self.height, self.width)?)
        } else {
            None
        };
        let info = WindowInfo {
            first_index: window.first_index,
            frames: window.frames.len(),
            padded: window.padded,
        };
        let target = window
            .frames
            .pop()
            .ok_or_else(|| Error::Internal("the decoder returned an empty window".into()))?;
        // A padded window repeats its first frame: those copies are not frames of their own.
        let mut earlier: Vec<(u64, f64)> = window
            .frames
            .iter()
            .map(|f| (f.index, f.timestamp_s))
            .collect();
        earlier.dedup_by_key(|f| f.0);
        let preprocess = elapsed_ms(started);
        Ok(Prepared {
            clip: path_string(clip),
            target,
            window: info,
            tensor,
            timings: Timings {
                preprocess,
                total: preprocess,
                ..Timings::default()
            },
            earlier,
            detector_input: None,
            detected: None,
            history: Vec::new(),
        })
    }
}

/// The tracker's view of ranked candidates: their boxes clamped to the frame, as reported.
fn track_input(candidates: &[Proposal], width: u32, height: u32) -> Vec<Detection> {
    candidates
        .iter()
        .map(|p| Detection {
            box_px: proposals::normalise(p.box_px, width, height).0,
            score: p.score,
        })
        .collect()
}

/// How many frames `clip` has, for checking a detections file against it: the container's
/// count (exact for a frame folder), and at least the target's index + 1.
fn frame_count(clip: &Path, prepared: &Prepared) -> Result<u64> {
    let seen = prepared.target.index + 1;
    let hint = video::open_stream(clip)?.frames_hint();
    Ok(hint.map_or(seen, |h| h.max(seen)))
}

fn path_string(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}
