//! `importance-cli eval`: the paper's metric (experiment.tex, "Metrics") on the JSON lines of
//! `score`/`batch` against a ground-truth file, with AP per split and a precision-recall plot.
//!
//! The metric, exactly:
//! - Every object of every prediction record is a prediction, its `importance` the confidence.
//!   A record with an `"error"` key (a clip that failed in `batch`) is a clip with no predictions.
//! - All predictions of all clips are ranked by importance, highest first; the sort is stable, so
//!   ties keep file order.
//! - Walking down the ranking, a prediction is a true positive when, among the ground-truth boxes
//!   of its own clip that are still unmatched, the one with the highest IoU (the first such box
//!   on a tie) has IoU strictly greater than the threshold (0.5); that box is then matched.
//!   Otherwise it is a false positive. No box is matched twice.
//! - Recall = TP / all ground-truth boxes (a clip without a prediction record misses all of its
//!   boxes); precision = TP / (TP + FP).
//! - 11-point AP (PASCAL VOC 2007): the mean over t ∈ {0, 0.1, …, 1} of the highest precision at
//!   any recall ≥ t (0 where there is none). All-point AP (VOC 2010 and later): the area under
//!   the precision envelope (precision made non-increasing in recall).
//! - Precision, recall and F1 of the predictions with importance ≥ the threshold (0.5).
//! - A split (a file listing clips, one per line) is evaluated on its own clips only; `mean_ap11`
//!   is the mean of the splits' 11-point AP, or the overall one without splits.
//!
//! With no ground-truth box at all, recall and both APs are reported as 0.
//!
//! Ground truth: JSON lines `{"clip": "...", "important": [[x1, y1, x2, y2], ...]}`, boxes in
//! pixels of the target frame. Clips are matched by path ([`ClipKey::Path`]: as written, except
//! that `./` components and trailing or repeated separators are ignored) or by file stem
//! ([`ClipKey::Stem`]).
//!
//! [`evaluate`] reads the files and needs no command-line parsing; [`match_predictions`],
//! [`ap11`] and [`ap_all`] are the in-memory core.

use std::cmp::Ordering;
use std::collections::HashMap;
use std::fmt::{self, Write as _};
use std::fs;
use std::io;
use std::path::{Component, Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::ExitCode;

/// Version of the JSON written by [`EvalReport::to_json`], and of the prediction records read.
pub const SCHEMA_VERSION: u32 = 1;
/// Default IoU a true positive must exceed.
pub const DEFAULT_IOU: f64 = 0.5;
/// Default importance at or above which a prediction counts for precision, recall and F1.
pub const DEFAULT_THRESHOLD: f64 = 0.5;

/// A box (x1, y1, x2, y2) in pixels of the target frame.
pub type BoxPx = [f64; 4];

/// How clips of the predictions, the ground truth and the split files are matched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ClipKey {
    /// The path as written (`./a/b/` and `a/b` are the same clip).
    #[default]
    Path,
    /// The file stem: the last path component without its extension.
    Stem,
}

impl ClipKey {
    /// The key of a clip name under this rule.
    pub fn key(self, clip: &str) -> String {
        let path = Path::new(clip);
        match self {
            ClipKey::Path => {
                let normal: PathBuf = path
                    .components()
                    .filter(|c| !matches!(c, Component::CurDir))
                    .collect();
                if normal.as_os_str().is_empty() {
                    clip.to_owned()
                } else {
                    normal.to_string_lossy().into_owned()
                }
            }
            ClipKey::Stem => path
                .file_stem()
                .map_or_else(|| clip.to_owned(), |s| s.to_string_lossy().into_owned()),
        }
    }
}

impl FromStr for ClipKey {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "path" => Ok(ClipKey::Path),
            "stem" => Ok(ClipKey::Stem),
            _ => Err(format!("`{s}` is not a clip key (use path or stem)")),
        }
    }
}

impl fmt::Display for ClipKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ClipKey::Path => "path",
            ClipKey::Stem => "stem",
        })
    }
}

/// Bad input or a failed output; each message is one line naming the file and, where there is
/// one, the line number (`eval: gt.jsonl:3: ...`).
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    // Not a `source`: the message already says it, and anyhow would print it twice.
    #[error("eval: {}: cannot read: {error}", path.display())]
    Read { path: PathBuf, error: io::Error },
    #[error("eval: {}: empty file (no {what})", path.display())]
    Empty { path: PathBuf, what: &'static str },
    #[error("eval: {}:{line}: malformed line: {reason}", path.display())]
    Malformed {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("eval: {}:{line}: {what}: not a finite number", path.display())]
    NonFinite {
        path: PathBuf,
        line: usize,
        what: String,
    },
    #[error("eval: {}:{line}: {what}: {bbox:?} has x2 < x1 or y2 < y1 (boxes are [x1, y1, x2, y2])",
        path.display())]
    BadBox {
        path: PathBuf,
        line: usize,
        what: String,
        bbox: BoxPx,
    },
    #[error("eval: {}:{line}: clip {clip:?} is not in the ground truth {} (clips are matched by \
             {key}; try --key {})", path.display(), gt.display(), other_key(*key))]
    UnknownClip {
        path: PathBuf,
        line: usize,
        clip: String,
        gt: PathBuf,
        key: ClipKey,
    },
    #[error("eval: {}:{line}: duplicate clip {clip:?} (first on line {first}; clips are matched \
             by {key})", path.display())]
    DuplicateClip {
        path: PathBuf,
        line: usize,
        clip: String,
        first: usize,
        key: ClipKey,
    },
    #[error("eval: {option} must be {expected}, got {value}")]
    BadOption {
        option: &'static str,
        expected: &'static str,
        value: f64,
    },
    #[error("eval: {}: cannot write the plot: {reason}", path.display())]
    Plot { path: PathBuf, reason: String },
}

fn other_key(key: ClipKey) -> ClipKey {
    match key {
        ClipKey::Path => ClipKey::Stem,
        ClipKey::Stem => ClipKey::Path,
    }
}

impl EvalError {
    /// Bad input exits 3, a bad option 2, a plot that cannot be written 1.
    pub fn exit_code(&self) -> ExitCode {
        match self {
            EvalError::BadOption { .. } => ExitCode::Usage,
            EvalError::Plot { .. } => ExitCode::Failure,
            _ => ExitCode::BadInput,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The in-memory core.

/// One predicted box of one clip (`clip` indexes the ground truth given to
/// [`match_predictions`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    pub clip: usize,
    pub bbox: BoxPx,
    pub score: f64,
}

/// One prediction at its place in the ranking.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ranked {
    /// Index of the prediction in the slice given to [`match_predictions`].
    pub index: usize,
    pub score: f64,
    /// The ground-truth box it matched (index within its clip), if a true positive.
    pub matched: Option<usize>,
}

impl Ranked {
    pub fn is_tp(&self) -> bool {
        self.matched.is_some()
    }
}

/// The ranking with each prediction marked true or false positive.
#[derive(Debug, Clone, PartialEq)]
pub struct Matching {
    /// Highest importance first; ties in input order.
    pub ranked: Vec<Ranked>,
    /// Ground-truth boxes, detected or not.
    pub num_gt: usize,
}

/// A point of the precision-recall curve: after the predictions down to `score`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PrPoint {
    pub recall: f64,
    pub precision: f64,
    pub score: f64,
}

/// Precision, recall and F1 of the predictions with importance ≥ a threshold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AtThreshold {
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    /// Predictions at or above the threshold.
    pub count: usize,
}

/// Intersection over union of two boxes (continuous coordinates: [0,0,2,1] and [0,0,1,1] have
/// IoU 0.5); 0 when the union is empty.
pub fn iou(a: &BoxPx, b: &BoxPx) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: &BoxPx| (r[2] - r[0]) * (r[3] - r[1]);
    let union = area(a) + area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Rank the predictions and match them greedily to the ground truth (`gt[clip]` are the
/// important boxes of clip `clip`), as the module documentation says. A prediction whose clip
/// is out of range of `gt` has nothing to match and is a false positive.
pub fn match_predictions(preds: &[Prediction], gt: &[Vec<BoxPx>], iou_threshold: f64) -> Matching {
    let mut order: Vec<usize> = (0..preds.len()).collect();
    // Stable: ties keep input order. Scores are finite; an incomparable pair counts as a tie.
    order.sort_by(|&a, &b| {
        preds[b]
            .score
            .partial_cmp(&preds[a].score)
            .unwrap_or(Ordering::Equal)
    });
    let mut taken: Vec<Vec<bool>> = gt.iter().map(|boxes| vec![false; boxes.len()]).collect();
    let ranked = order
        .into_iter()
        .map(|index| {
            let pred = &preds[index];
            let mut matched = None;
            if let (Some(boxes), Some(taken)) = (gt.get(pred.clip), taken.get_mut(pred.clip)) {
                let mut best: Option<(usize, f64)> = None;
                for (j, (gt_box, &is_taken)) in boxes.iter().zip(taken.iter()).enumerate() {
                    if is_taken {
                        continue;
                    }
                    let overlap = iou(&pred.bbox, gt_box);
                    if best.is_none_or(|(_, b)| overlap > b) {
                        best = Some((j, overlap));
                    }
                }
                if let Some((j, overlap)) = best {
                    if overlap > iou_threshold {
                        taken[j] = true;
                        matched = Some(j);
                    }
                }
            }
            Ranked {
                index,
                score: pred.score,
                matched,
            }
        })
        .collect();
    Matching {
        ranked,
        num_gt: gt.iter().map(Vec::len).sum(),
    }
}

impl Matching {
    /// True positives in the ranking.
    pub fn num_tp(&self) -> usize {
        self.ranked.iter().filter(|r| r.is_tp()).count()
    }

    /// Precision and recall after each prediction of the ranking (recall is non-decreasing).
    pub fn curve(&self) -> Vec<PrPoint> {
        let mut tp = 0usize;
        self.ranked
            .iter()
            .enumerate()
            .map(|(k, r)| {
                tp += usize::from(r.is_tp());
                PrPoint {
                    recall: ratio(tp, self.num_gt),
                    precision: ratio(tp, k + 1),
                    score: r.score,
                }
            })
            .collect()
    }

    /// Precision, recall and F1 of the predictions with importance ≥ `threshold` (a prefix of
    /// the ranking); 0 where undefined.
    pub fn at_threshold(&self, threshold: f64) -> AtThreshold {
        let count = self
            .ranked
            .iter()
            .take_while(|r| r.score >= threshold)
            .count();
        let tp = self.ranked[..count].iter().filter(|r| r.is_tp()).count();
        let precision = ratio(tp, count);
        let recall = ratio(tp, self.num_gt);
        let f1 = if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        };
        AtThreshold {
            precision,
            recall,
            f1,
            count,
        }
    }
}

/// `a / b`, 0 when `b` is 0.
fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

/// 11-point AP (PASCAL VOC 2007): the mean over t ∈ {0, 0.1, …, 1} of the highest precision at
/// recall ≥ t, 0 where no point reaches t.
pub fn ap11(curve: &[PrPoint]) -> f64 {
    let sum: f64 = (0..=10)
        .map(|i| {
            // i / 10 by division, so that t is the same double as a recall of equal value.
            let t = f64::from(i) / 10.0;
            curve
                .iter()
                .filter(|p| p.recall >= t)
                .map(|p| p.precision)
                .fold(0.0, f64::max)
        })
        .sum();
    sum / 11.0
}

/// All-point AP (PASCAL VOC 2010 and later): the area under the precision envelope, where the
/// envelope at recall r is the highest precision at any recall ≥ r. `curve` must be in ranking
/// order (recall non-decreasing), as [`Matching::curve`] gives it.
pub fn ap_all(curve: &[PrPoint]) -> f64 {
    let mut envelope: Vec<f64> = curve.iter().map(|p| p.precision).collect();
    for i in (0..envelope.len().saturating_sub(1)).rev() {
        envelope[i] = envelope[i].max(envelope[i + 1]);
    }
    let mut area = 0.0;
    let mut last_recall = 0.0;
    for (point, precision) in curve.iter().zip(envelope) {
        area += (point.recall - last_recall) * precision;
        last_recall = point.recall;
    }
    area
}

// ---------------------------------------------------------------------------------------------
// The report.

/// The figures of one set of clips (all of them, or a split).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Figures {
    pub ap11: f64,
    pub ap_all: f64,
    /// Of the predictions with importance ≥ the threshold.
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    /// Ground-truth boxes.
    pub num_gt: usize,
    /// Predictions (all of them, whatever their importance).
    pub num_pred: usize,
}

/// The figures of one split.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SplitReport {
    /// The split file's stem.
    pub name: String,
    #[serde(flatten)]
    pub figures: Figures,
    /// Clips listed in the split file.
    #[serde(skip)]
    pub num_clips: usize,
}

/// A named precision-recall curve, for the plot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PrCurve {
    pub name: String,
    pub points: Vec<PrPoint>,
}

/// What was evaluated, for the table (not part of the JSON).
#[derive(Debug, Clone, PartialEq)]
pub struct EvalInfo {
    /// Clips in the ground truth.
    pub num_clips: usize,
    /// Ground-truth clips without a prediction record (their boxes are missed).
    pub num_missing: usize,
    /// Prediction records with an `"error"` (counted as clips with no predictions).
    pub num_failed: usize,
    pub iou: f64,
    pub threshold: f64,
    pub key: ClipKey,
}

/// Everything `eval` reports. Serialises (see [`EvalReport::to_json`]) to
/// `{"schema_version":1,"ap11":…,"ap_all":…,"precision":…,"recall":…,"f1":…,"num_gt":…,
/// "num_pred":…,"splits":[{"name":…,"ap11":…,…}],"mean_ap11":…}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    pub schema_version: u32,
    /// Over all ground-truth clips.
    #[serde(flatten)]
    pub all: Figures,
    /// In the order of the split files given.
    pub splits: Vec<SplitReport>,
    /// Mean of the splits' `ap11`; `ap11` without splits.
    pub mean_ap11: f64,
    #[serde(skip)]
    pub info: EvalInfo,
    /// "all" first, then one per split.
    #[serde(skip)]
    pub curves: Vec<PrCurve>,
}

impl EvalReport {
    /// The figures as one compact JSON document with a trailing newline.
    pub fn to_json(&self) -> serde_json::Result<String> {
        let mut text = serde_json::to_string(self)?;
        text.push('\n');
        Ok(text)
    }

    /// A table for people (stderr), ending with a newline.
    pub fn table(&self) -> String {
        let info = &self.info;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "eval: {} clips, {} ground-truth boxes, {} predictions; true positive: IoU > {}; \
             precision/recall/F1 at importance >= {}; clips matched by {}",
            info.num_clips, self.all.num_gt, self.all.num_pred, info.iou, info.threshold, info.key
        );
        if info.num_missing > 0 {
            let _ = writeln!(
                out,
                "eval: {} ground-truth clips have no prediction record; their boxes count as missed",
                info.num_missing
            );
        }
        if info.num_failed > 0 {
            let _ = writeln!(
                out,
                "eval: {} prediction records are errors; counted as clips with no predictions",
                info.num_failed
            );
        }
        if self.all.num_gt == 0 {
            let _ = writeln!(
                out,
                "eval: no ground-truth box at all; recall and AP are reported as 0"
            );
        }
        let width = self
            .splits
            .iter()
            .map(|s| s.name.chars().count())
            .chain([5])
            .max()
            .unwrap_or(5);
        let _ = writeln!(
            out,
            "{:<width$}  {:>6}  {:>6}  {:>6}  {:>9}  {:>6}  {:>6}  {:>6}  {:>8}",
            "split", "clips", "AP11", "AP_all", "precision", "recall", "F1", "num_gt", "num_pred"
        );
        let mut row = |name: &str, clips: usize, f: &Figures| {
            let _ = writeln!(
                out,
                "{name:<width$}  {clips:>6}  {:>6.4}  {:>6.4}  {:>9.4}  {:>6.4}  {:>6.4}  {:>6}  {:>8}",
                f.ap11, f.ap_all, f.precision, f.recall, f.f1, f.num_gt, f.num_pred
            );
        };
        row("all", info.num_clips, &self.all);
        for split in &self.splits {
            row(&split.name, split.num_clips, &split.figures);
        }
        if !self.splits.is_empty() {
            let _ = writeln!(
                out,
                "mean AP11 over {} splits: {:.4}",
                self.splits.len(),
                self.mean_ap11
            );
        }
        out
    }

    /// Draw the precision-recall curves ("all", then one line per split) as an SVG file.
    pub fn write_plot(&self, path: &Path) -> Result<(), EvalError> {
        draw_plot(self, path).map_err(|reason| EvalError::Plot {
            path: path.to_owned(),
            reason,
        })
    }
}

fn draw_plot(report: &EvalReport, path: &Path) -> Result<(), String> {
    use plotters::prelude::*;

    let err = |e: &dyn fmt::Display| e.to_string();
    let root = SVGBackend::new(path, (640, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Precision-recall", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..1f64, 0f64..1.02f64)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("recall")
        .y_desc("precision")
        .draw()
        .map_err(|e| err(&e))?;
    for (i, curve) in report.curves.iter().enumerate() {
        let color = if i == 0 {
            BLACK.to_rgba()
        } else {
            Palette99::pick(i - 1).to_rgba()
        };
        let figures = if i == 0 {
            Some(&report.all)
        } else {
            report.splits.get(i - 1).map(|s| &s.figures)
        };
        let label = match figures {
            Some(f) => format!(
                "{} (AP11 {:.3}, AP_all {:.3})",
                curve.name, f.ap11, f.ap_all
            ),
            None => curve.name.clone(),
        };
        let points = curve.points.iter().map(|p| (p.recall, p.precision));
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Reading the files.

/// What `eval` needs; the CLI fills it from its flags.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// `score`/`batch` JSON lines.
    pub pred: PathBuf,
    /// Ground-truth JSON lines.
    pub gt: PathBuf,
    /// Split files (clip paths, one per line); the split's name is the file stem.
    pub splits: Vec<PathBuf>,
    /// IoU a true positive must exceed, in [0, 1].
    pub iou: f64,
    pub key: ClipKey,
    /// Importance at or above which a prediction counts for precision, recall and F1.
    pub threshold: f64,
}

impl EvalOptions {
    /// The defaults (IoU 0.5, key path, threshold 0.5), no splits.
    pub fn new(pred: impl Into<PathBuf>, gt: impl Into<PathBuf>) -> Self {
        EvalOptions {
            pred: pred.into(),
            gt: gt.into(),
            splits: Vec::new(),
            iou: DEFAULT_IOU,
            key: ClipKey::Path,
            threshold: DEFAULT_THRESHOLD,
        }
    }
}

/// Read the files, match, and compute every figure.
pub fn evaluate(opts: &EvalOptions) -> Result<EvalReport, EvalError> {
    if !(0.0..=1.0).contains(&opts.iou) {
        return Err(EvalError::BadOption {
            option: "--iou",
            expected: "a number in [0, 1]",
            value: opts.iou,
        });
    }
    if !opts.threshold.is_finite() {
        return Err(EvalError::BadOption {
            option: "--threshold",
            expected: "a finite number",
            value: opts.threshold,
        });
    }
    let gt = read_gt(&opts.gt, opts.key)?;
    let preds = read_predictions(&opts.pred, &gt, opts)?;
    let boxes: Vec<Vec<BoxPx>> = gt.clips.iter().map(|c| c.boxes.clone()).collect();

    let (all, all_curve) = figures(&preds.predictions, &boxes, opts);
    let mut curves = vec![PrCurve {
        name: "all".to_owned(),
        points: all_curve,
    }];
    let mut splits = Vec::with_capacity(opts.splits.len());
    for split_path in &opts.splits {
        let members = read_split(split_path, &gt, opts)?;
        let split_boxes: Vec<Vec<BoxPx>> = boxes
            .iter()
            .zip(&members)
            .map(|(b, &member)| if member { b.clone() } else { Vec::new() })
            .collect();
        let split_preds: Vec<Prediction> = preds
            .predictions
            .iter()
            .filter(|p| members[p.clip])
            .copied()
            .collect();
        let (figures, curve) = figures(&split_preds, &split_boxes, opts);
        let name = split_path.file_stem().map_or_else(
            || split_path.to_string_lossy().into_owned(),
            |s| s.to_string_lossy().into_owned(),
        );
        curves.push(PrCurve {
            name: name.clone(),
            points: curve,
        });
        splits.push(SplitReport {
            name,
            figures,
            num_clips: members.iter().filter(|&&m| m).count(),
        });
    }
    let mean_ap11 = if splits.is_empty() {
        all.ap11
    } else {
        splits.iter().map(|s| s.figures.ap11).sum::<f64>() / splits.len() as f64
    };
    Ok(EvalReport {
        schema_version: SCHEMA_VERSION,
        all,
        splits,
        mean_ap11,
        info: EvalInfo {
            num_clips: gt.clips.len(),
            num_missing: preds.seen.iter().filter(|s| s.is_none()).count(),
            num_failed: preds.num_failed,
            iou: opts.iou,
            threshold: opts.threshold,
            key: opts.key,
        },
        curves,
    })
}

fn figures(preds: &[Prediction], gt: &[Vec<BoxPx>], opts: &EvalOptions) -> (Figures, Vec<PrPoint>) {
    let matching = match_predictions(preds, gt, opts.iou);
    let curve = matching.curve();
    let at = matching.at_threshold(opts.threshold);
    let figures = Figures {
        ap11: ap11(&curve),
        ap_all: ap_all(&curve),
        precision: at.precision,
        recall: at.recall,
        f1: at.f1,
        num_gt: matching.num_gt,
        num_pred: preds.len(),
    };
    (figures, curve)
}

struct GtClip {
    boxes: Vec<BoxPx>,
}

struct GroundTruth {
    path: PathBuf,
    clips: Vec<GtClip>,
    /// Key → (index in `clips`, line).
    index: HashMap<String, (usize, usize)>,
}

#[derive(Deserialize)]
struct GtLine {
    clip: String,
    important: Vec<[f64; 4]>,
}

#[derive(Deserialize)]
struct PredLine {
    #[serde(default)]
    schema_version: Option<serde_json::Value>,
    clip: String,
    #[serde(default)]
    objects: Option<Vec<PredObject>>,
    #[serde(default)]
    error: Option<serde_json::Value>,
}

#[derive(Deserialize)]
struct PredObject {
    #[serde(rename = "box")]
    bbox: [f64; 4],
    importance: f64,
}

struct Predictions {
    predictions: Vec<Prediction>,
    /// Per ground-truth clip: the line of its prediction record.
    seen: Vec<Option<usize>>,
    num_failed: usize,
}

/// The non-blank lines of a file, trimmed, with their 1-based numbers; an error if there are
/// none.
fn read_lines(path: &Path, what: &'static str) -> Result<Vec<(usize, String)>, EvalError> {
    let bytes = fs::read(path).map_err(|error| EvalError::Read {
        path: path.to_owned(),
        error,
    })?;
    let mut lines = Vec::new();
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let text = std::str::from_utf8(raw).map_err(|_| EvalError::Malformed {
            path: path.to_owned(),
            line: i + 1,
            reason: "not UTF-8".to_owned(),
        })?;
        let text = if i == 0 {
            text.trim_start_matches('\u{feff}')
        } else {
            text
        };
        let text = text.trim();
        if !text.is_empty() {
            lines.push((i + 1, text.to_owned()));
        }
    }
    if lines.is_empty() {
        return Err(EvalError::Empty {
            path: path.to_owned(),
            what,
        });
    }
    Ok(lines)
}

fn parse_line<T: serde::de::DeserializeOwned>(
    path: &Path,
    line: usize,
    text: &str,
) -> Result<T, EvalError> {
    serde_json::from_str(text).map_err(|e| {
        // JSON has no NaN or Infinity; Python's json module writes them anyway.
        let non_finite = ["NaN", "Infinity"].iter().any(|w| text.contains(w));
        if non_finite && e.is_syntax() {
            return EvalError::NonFinite {
                path: path.to_owned(),
                line,
                what: "NaN or Infinity (not valid JSON)".to_owned(),
            };
        }
        // serde_json counts lines within the one line we gave it; keep only the column.
        let message = e.to_string();
        let reason = match message.rsplit_once(" at line ") {
            Some((head, _)) if e.line() > 0 => format!("{head} (column {})", e.column()),
            _ => message,
        };
        EvalError::Malformed {
            path: path.to_owned(),
            line,
            reason,
        }
    })
}

fn check_box(path: &Path, line: usize, what: String, bbox: BoxPx) -> Result<BoxPx, EvalError> {
    if bbox.iter().any(|v| !v.is_finite()) {
        return Err(EvalError::NonFinite {
            path: path.to_owned(),
            line,
            what,
        });
    }
    if bbox[2] < bbox[0] || bbox[3] < bbox[1] {
        return Err(EvalError::BadBox {
            path: path.to_owned(),
            line,
            what,
            bbox,
        });
    }
    Ok(bbox)
}

fn read_gt(path: &Path, key: ClipKey) -> Result<GroundTruth, EvalError> {
    let mut gt = GroundTruth {
        path: path.to_owned(),
        clips: Vec::new(),
        index: HashMap::new(),
    };
    for (line, text) in read_lines(path, "ground-truth clips")? {
        let record: GtLine = parse_line(path, line, &text)?;
        let boxes = record
            .important
            .into_iter()
            .enumerate()
            .map(|(i, b)| check_box(path, line, format!("important[{i}]"), b))
            .collect::<Result<Vec<_>, _>>()?;
        let clip_key = key.key(&record.clip);
        if let Some(&(_, first)) = gt.index.get(&clip_key) {
            return Err(EvalError::DuplicateClip {
                path: path.to_owned(),
                line,
                clip: record.clip,
                first,
                key,
            });
        }
        gt.index.insert(clip_key, (gt.clips.len(), line));
        gt.clips.push(GtClip { boxes });
    }
    Ok(gt)
}

fn read_predictions(
    path: &Path,
    gt: &GroundTruth,
    opts: &EvalOptions,
) -> Result<Predictions, EvalError> {
    let mut out = Predictions {
        predictions: Vec::new(),
        seen: vec![None; gt.clips.len()],
        num_failed: 0,
    };
    for (line, text) in read_lines(path, "prediction records")? {
        let record: PredLine = parse_line(path, line, &text)?;
        let malformed = |reason: String| EvalError::Malformed {
            path: path.to_owned(),
            line,
            reason,
        };
        if let Some(version) = &record.schema_version {
            if version.as_u64() != Some(u64::from(SCHEMA_VERSION)) {
                return Err(malformed(format!(
                    "schema_version {version} is not supported (expected {SCHEMA_VERSION})"
                )));
            }
        }
        let Some(&(clip, _)) = gt.index.get(&opts.key.key(&record.clip)) else {
            return Err(EvalError::UnknownClip {
                path: path.to_owned(),
                line,
                clip: record.clip,
                gt: gt.path.clone(),
                key: opts.key,
            });
        };
        if let Some(first) = out.seen[clip] {
            return Err(EvalError::DuplicateClip {
                path: path.to_owned(),
                line,
                clip: record.clip,
                first,
                key: opts.key,
            });
        }
        out.seen[clip] = Some(line);
        if record.error.is_some() {
            out.num_failed += 1;
            continue;
        }
        let Some(objects) = record.objects else {
            return Err(malformed(
                "neither `objects` nor `error` (expected a `score`/`batch` record)".to_owned(),
            ));
        };
        for (i, object) in objects.into_iter().enumerate() {
            let bbox = check_box(path, line, format!("objects[{i}].box"), object.bbox)?;
            if !object.importance.is_finite() {
                return Err(EvalError::NonFinite {
                    path: path.to_owned(),
                    line,
                    what: format!("objects[{i}].importance"),
                });
            }
            out.predictions.push(Prediction {
                clip,
                bbox,
                score: object.importance,
            });
        }
    }
    Ok(out)
}

/// Which ground-truth clips a split file lists.
fn read_split(path: &Path, gt: &GroundTruth, opts: &EvalOptions) -> Result<Vec<bool>, EvalError> {
    let mut members = vec![false; gt.clips.len()];
    let mut first_line: HashMap<usize, usize> = HashMap::new();
    for (line, clip) in read_lines(path, "clips")? {
        let Some(&(index, _)) = gt.index.get(&opts.key.key(&clip)) else {
            return Err(EvalError::UnknownClip {
                path: path.to_owned(),
                line,
                clip,
                gt: gt.path.clone(),
                key: opts.key,
            });
        };
        if let Some(&first) = first_line.get(&index) {
            return Err(EvalError::DuplicateClip {
                path: path.to_owned(),
                line,
                clip,
                first,
                key: opts.key,
            });
        }
        first_line.insert(index, line);
        members[index] = true;
    }
    Ok(members)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pred(clip: usize, bbox: BoxPx, score: f64) -> Prediction {
        Prediction { clip, bbox, score }
    }

    fn tp_flags(m: &Matching) -> Vec<bool> {
        m.ranked.iter().map(Ranked::is_tp).collect()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    const A: BoxPx = [0.0, 0.0, 10.0, 10.0];

    #[test]
    fn iou_of_simple_boxes() {
        assert_eq!(iou(&A, &A), 1.0);
        assert_eq!(iou(&A, &[20.0, 0.0, 30.0, 10.0]), 0.0);
        assert_eq!(iou(&[0.0, 0.0, 2.0, 1.0], &[0.0, 0.0, 1.0, 1.0]), 0.5);
        // Degenerate boxes have no union.
        assert_eq!(iou(&[1.0, 1.0, 1.0, 1.0], &[1.0, 1.0, 1.0, 1.0]), 0.0);
    }

    #[test]
    fn perfect_ranking_gives_one() {
        let gt = vec![vec![A, [20.0, 0.0, 30.0, 10.0]], vec![A]];
        let preds = [
            pred(0, A, 0.9),
            pred(1, A, 0.8),
            pred(0, [20.0, 0.0, 30.0, 10.0], 0.7),
            pred(1, [50.0, 50.0, 60.0, 60.0], 0.1),
        ];
        let m = match_predictions(&preds, &gt, 0.5);
        assert_eq!(tp_flags(&m), [true, true, true, false]);
        let curve = m.curve();
        assert_eq!(ap11(&curve), 1.0);
        assert_eq!(ap_all(&curve), 1.0);
    }

    #[test]
    fn duplicate_prediction_is_a_false_positive() {
        let gt = vec![vec![A]];
        let preds = [pred(0, A, 0.9), pred(0, A, 0.8)];
        let m = match_predictions(&preds, &gt, 0.5);
        assert_eq!(tp_flags(&m), [true, false]);
        assert_eq!(m.ranked[0].matched, Some(0));
        let at = m.at_threshold(0.5);
        assert_eq!((at.precision, at.recall, at.count), (0.5, 1.0, 2));
        // Full recall is reached before the false positive.
        assert_eq!(ap11(&m.curve()), 1.0);
    }

    #[test]
    fn taken_best_box_falls_back_to_next_unmatched() {
        // g1 = A; g2 one pixel lower: IoU(A, g2) = 90/110 > 0.5.
        let g2 = [0.0, 1.0, 10.0, 11.0];
        let m = match_predictions(&[pred(0, A, 0.9), pred(0, A, 0.8)], &[vec![A, g2]], 0.5);
        assert_eq!(m.ranked[0].matched, Some(0));
        assert_eq!(m.ranked[1].matched, Some(1));
        assert_eq!(ap11(&m.curve()), 1.0);
        // ... but only if that next box overlaps enough: IoU(A, g3) = 20/180.
        let g3 = [0.0, 8.0, 10.0, 18.0];
        let m = match_predictions(&[pred(0, A, 0.9), pred(0, A, 0.8)], &[vec![A, g3]], 0.5);
        assert_eq!(tp_flags(&m), [true, false]);
    }

    #[test]
    fn best_iou_box_wins_among_unmatched() {
        // The prediction overlaps g1 by 90/110 and g2 by 1: it takes g2.
        let g1 = [0.0, 1.0, 10.0, 11.0];
        let m = match_predictions(&[pred(0, A, 0.9)], &[vec![g1, A]], 0.5);
        assert_eq!(m.ranked[0].matched, Some(1));
    }

    #[test]
    fn prediction_never_matches_another_clip() {
        let m = match_predictions(&[pred(1, A, 0.9), pred(7, A, 0.8)], &[vec![A], vec![]], 0.5);
        assert_eq!(tp_flags(&m), [false, false]);
        assert_eq!(m.num_gt, 1);
    }

    #[test]
    fn missed_box_caps_recall() {
        let gt = vec![vec![A], vec![[20.0, 0.0, 30.0, 10.0]]];
        let m = match_predictions(&[pred(0, A, 0.9)], &gt, 0.5);
        let curve = m.curve();
        assert_eq!(curve.last().map(|p| p.recall), Some(0.5));
        // Precision 1 up to recall 0.5 (t = 0, 0.1, …, 0.5), nothing above.
        assert!(close(ap11(&curve), 6.0 / 11.0));
        assert_eq!(ap_all(&curve), 0.5);
        let at = m.at_threshold(0.5);
        assert_eq!((at.precision, at.recall), (1.0, 0.5));
        assert!(close(at.f1, 2.0 / 3.0));
    }

    #[test]
    fn iou_exactly_half_is_not_a_match() {
        let gt = vec![vec![[0.0, 0.0, 1.0, 1.0]]];
        let preds = [pred(0, [0.0, 0.0, 2.0, 1.0], 0.9)];
        assert_eq!(iou(&preds[0].bbox, &gt[0][0]), 0.5);
        let m = match_predictions(&preds, &gt, 0.5);
        assert_eq!(tp_flags(&m), [false]);
        assert_eq!(ap11(&m.curve()), 0.0);
        let m = match_predictions(&preds, &gt, 0.499);
        assert_eq!(tp_flags(&m), [true]);
    }

    /// Worked by hand. Two clips, four ground-truth boxes:
    ///   clip 0: a1 = [0,0,10,10], a2 = [20,0,30,10];  clip 1: b1 = [0,0,10,10], b2 = [50,50,60,60].
    /// Five predictions, listed in this (file) order:
    ///   p3 clip 1 [1,0,11,10]      0.7   IoU with b1 = 90/110
    ///   p1 clip 0 [0,0,10,10]      0.9   = a1
    ///   p5 clip 0 [21,0,31,10]     0.5   IoU with a2 = 90/110
    ///   p2 clip 0 [0,0,10,10]      0.8   duplicate of a1
    ///   p4 clip 1 [100,100,110,110] 0.6  overlaps nothing
    /// Ranked: p1 0.9 TP(a1), p2 0.8 FP (a1 taken, a2 IoU 0), p3 0.7 TP(b1), p4 0.6 FP,
    /// p5 0.5 TP(a2); b2 is never found.
    ///   k  TP  precision  recall
    ///   1   1     1        1/4
    ///   2   1    1/2       1/4
    ///   3   2    2/3       2/4
    ///   4   2    2/4       2/4
    ///   5   3    3/5       3/4
    /// 11-point: t = 0, 0.1, 0.2 → 1; t = 0.3, 0.4, 0.5 → max(2/3, 1/2, 3/5) = 2/3;
    /// t = 0.6, 0.7 → 3/5; t = 0.8, 0.9, 1 → 0.
    ///   AP11 = (3·1 + 3·2/3 + 2·3/5) / 11 = (3 + 2 + 6/5) / 11 = 31/55 ≈ 0.563636.
    /// All-point: envelope 1 on (0, 1/4], 2/3 on (1/4, 1/2], 3/5 on (1/2, 3/4], 0 after.
    ///   AP = 1/4 · (1 + 2/3 + 3/5) = 1/4 · 34/15 = 17/30 ≈ 0.566667.
    /// At importance ≥ 0.5 (all five): P = 3/5, R = 3/4, F1 = 2·(9/20)/(27/20) = 2/3.
    /// At importance ≥ 0.55 (p1..p4): P = 1/2, R = 1/2, F1 = 1/2.
    #[test]
    fn hand_worked_example() {
        let gt = vec![
            vec![A, [20.0, 0.0, 30.0, 10.0]],
            vec![A, [50.0, 50.0, 60.0, 60.0]],
        ];
        let preds = [
            pred(1, [1.0, 0.0, 11.0, 10.0], 0.7),
            pred(0, A, 0.9),
            pred(0, [21.0, 0.0, 31.0, 10.0], 0.5),
            pred(0, A, 0.8),
            pred(1, [100.0, 100.0, 110.0, 110.0], 0.6),
        ];
        let m = match_predictions(&preds, &gt, 0.5);
        let order: Vec<usize> = m.ranked.iter().map(|r| r.index).collect();
        assert_eq!(order, [1, 3, 0, 4, 2]);
        assert_eq!(tp_flags(&m), [true, false, true, false, true]);
        let curve = m.curve();
        let table: Vec<(f64, f64)> = curve.iter().map(|p| (p.precision, p.recall)).collect();
        let expected = [
            (1.0, 0.25),
            (0.5, 0.25),
            (2.0 / 3.0, 0.5),
            (0.5, 0.5),
            (0.6, 0.75),
        ];
        assert_eq!(table, expected);
        assert!(close(ap11(&curve), 31.0 / 55.0), "{}", ap11(&curve));
        assert!(close(ap_all(&curve), 17.0 / 30.0), "{}", ap_all(&curve));
        let at = m.at_threshold(0.5);
        assert_eq!((at.precision, at.recall, at.count), (0.6, 0.75, 5));
        assert!(close(at.f1, 2.0 / 3.0));
        let at = m.at_threshold(0.55);
        assert_eq!(
            (at.precision, at.recall, at.f1, at.count),
            (0.5, 0.5, 0.5, 4)
        );
    }

    #[test]
    fn ties_keep_file_order() {
        // Same score: the off-target prediction comes first in the file, so it ranks first.
        let gt = vec![vec![A]];
        let off = [30.0, 30.0, 40.0, 40.0];
        let m = match_predictions(&[pred(0, off, 0.7), pred(0, A, 0.7)], &gt, 0.5);
        assert_eq!(m.ranked.iter().map(|r| r.index).collect::<Vec<_>>(), [0, 1]);
        assert_eq!(tp_flags(&m), [false, true]);
        assert_eq!(ap11(&m.curve()), 6.0 / 11.0 * 0.5 + 5.0 / 11.0 * 0.5);
        // Two predictions of the same box at the same score: the first in the file matches.
        let m = match_predictions(&[pred(0, A, 0.7), pred(0, A, 0.7)], &gt, 0.5);
        assert_eq!(m.ranked[0].index, 0);
        assert_eq!(tp_flags(&m), [true, false]);
    }

    #[test]
    fn nothing_to_find_or_nothing_predicted() {
        let m = match_predictions(&[pred(0, A, 0.9)], &[vec![]], 0.5);
        assert_eq!((ap11(&m.curve()), ap_all(&m.curve())), (0.0, 0.0));
        assert_eq!(m.at_threshold(0.5).f1, 0.0);
        let m = match_predictions(&[], &[vec![A]], 0.5);
        assert_eq!((ap11(&m.curve()), ap_all(&m.curve())), (0.0, 0.0));
        assert_eq!(m.at_threshold(0.5).precision, 0.0);
    }

    /// xorshift64*: a tiny deterministic generator for the property test.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }
        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
        fn bbox(&mut self) -> BoxPx {
            let x = self.unit() * 600.0;
            let y = self.unit() * 300.0;
            [
                x,
                y,
                x + 1.0 + self.unit() * 80.0,
                y + 1.0 + self.unit() * 60.0,
            ]
        }
    }

    #[test]
    fn property_every_box_predicted_once_on_top_gives_one() {
        for seed in 1..=200u64 {
            let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
            let clips = 1 + rng.below(12) as usize;
            let mut gt: Vec<Vec<BoxPx>> = (0..clips)
                .map(|_| (0..rng.below(6)).map(|_| rng.bbox()).collect())
                .collect();
            if gt.iter().all(Vec::is_empty) {
                gt[0].push(rng.bbox());
            }
            let mut preds = Vec::new();
            // Everything else first in the file, and possibly on top of a true box: scores < 0.5.
            for _ in 0..rng.below(30) {
                let clip = rng.below(clips as u64) as usize;
                let bbox = match gt[clip].first() {
                    Some(&b) if rng.below(2) == 0 => b,
                    _ => rng.bbox(),
                };
                preds.push(pred(clip, bbox, rng.unit() * 0.5));
            }
            for (clip, boxes) in gt.iter().enumerate() {
                for &b in boxes {
                    preds.push(pred(clip, b, 0.5 + 0.5 * rng.unit()));
                }
            }
            // Shuffle the file order.
            for i in (1..preds.len()).rev() {
                preds.swap(i, rng.below(i as u64 + 1) as usize);
            }
            let m = match_predictions(&preds, &gt, 0.5);
            let curve = m.curve();
            assert_eq!(ap11(&curve), 1.0, "seed {seed}");
            assert!(
                close(ap_all(&curve), 1.0),
                "seed {seed}: {}",
                ap_all(&curve)
            );
            assert_eq!(m.num_tp(), m.num_gt, "seed {seed}");
        }
    }

    // --- Files -----------------------------------------------------------------------------

    struct Files {
        dir: tempfile::TempDir,
    }

    impl Files {
        fn new() -> Self {
            Files {
                dir: tempfile::tempdir().unwrap(),
            }
        }
        fn write(&self, name: &str, text: &str) -> PathBuf {
            let path = self.dir.path().join(name);
            fs::write(&path, text).unwrap();
            path
        }
    }

    const GT: &str = concat!(
        r#"{"clip":"clips/c0.mp4","important":[[0,0,10,10],[20,0,30,10]]}"#,
        "\n",
        r#"{"clip":"clips/c1.mp4","important":[[0,0,10,10],[50,50,60,60]]}"#,
        "\n"
    );

    const PRED: &str = concat!(
        r#"{"schema_version":1,"clip":"clips/c1.mp4","objects":[{"box":[1,0,11,10],"importance":0.7,"label":"car"},"#,
        r#"{"box":[100,100,110,110],"importance":0.6}]}"#,
        "\n",
        r#"{"schema_version":1,"clip":"./clips/c0.mp4","objects":[{"box":[0,0,10,10],"importance":0.9},"#,
        r#"{"box":[21,0,31,10],"importance":0.5},{"box":[0,0,10,10],"importance":0.8}]}"#,
        "\n"
    );

    fn eval_err(files: &Files, pred: &str, gt: &str) -> String {
        let opts = EvalOptions::new(files.write("p.jsonl", pred), files.write("gt.jsonl", gt));
        match evaluate(&opts) {
            Ok(r) => panic!("expected an error, got {r:?}"),
            Err(e) => {
                assert_eq!(e.exit_code(), ExitCode::BadInput, "{e}");
                e.to_string()
            }
        }
    }

    #[test]
    fn files_give_the_hand_worked_figures() {
        let files = Files::new();
        let opts = EvalOptions::new(files.write("p.jsonl", PRED), files.write("gt.jsonl", GT));
        let report = evaluate(&opts).unwrap();
        assert!(close(report.all.ap11, 31.0 / 55.0));
        assert!(close(report.all.ap_all, 17.0 / 30.0));
        assert_eq!((report.all.num_gt, report.all.num_pred), (4, 5));
        assert_eq!(report.mean_ap11, report.all.ap11);
        let json = report.to_json().unwrap();
        assert!(json.ends_with("}\n"), "{json}");
        // Field order on the wire is the documented one.
        let keys = [
            "schema_version",
            "ap11",
            "ap_all",
            "precision",
            "recall",
            "f1",
            "num_gt",
            "num_pred",
            "splits",
            "mean_ap11",
        ];
        let at: Vec<usize> = keys
            .iter()
            .map(|k| json.find(&format!("\"{k}\":")).unwrap())
            .collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{json}");
        assert!(
            json.starts_with(r#"{"schema_version":1,"ap11":0.5636363636363"#),
            "{json}"
        );
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v.as_object().unwrap().len(), keys.len());
        assert_eq!(v["splits"], serde_json::json!([]));
        assert!(report.table().contains("all "), "{}", report.table());
    }

    #[test]
    fn splits_are_evaluated_on_their_own_clips() {
        let files = Files::new();
        let mut opts = EvalOptions::new(files.write("p.jsonl", PRED), files.write("gt.jsonl", GT));
        opts.splits = vec![
            files.write("first.txt", "clips/c0.mp4\n\n"),
            files.write("second.txt", "\nclips/c1.mp4\n"),
        ];
        let report = evaluate(&opts).unwrap();
        let [first, second] = &report.splits[..] else {
            panic!("{:?}", report.splits)
        };
        // c0: 0.9 TP, 0.8 FP, 0.5 TP of 2 boxes: P/R 1/.5, .5/.5, 2/3/1.
        assert_eq!(first.name, "first");
        assert!(close(first.figures.ap11, (6.0 + 5.0 * 2.0 / 3.0) / 11.0));
        assert!(close(first.figures.ap_all, 0.5 + 0.5 * 2.0 / 3.0));
        // c1: 0.7 TP, 0.6 FP of 2 boxes.
        assert_eq!(second.name, "second");
        assert!(close(second.figures.ap11, 6.0 / 11.0));
        assert_eq!((second.figures.num_gt, second.figures.num_pred), (2, 2));
        assert!(close(
            report.mean_ap11,
            (first.figures.ap11 + second.figures.ap11) / 2.0
        ));
        assert_eq!(report.curves.len(), 3);
        let table = report.table();
        assert!(table.contains("mean AP11 over 2 splits"), "{table}");
    }

    #[test]
    fn stem_key_and_missing_and_failed_clips() {
        let files = Files::new();
        let gt = concat!(
            r#"{"clip":"a/c0.mp4","important":[[0,0,10,10]]}"#,
            "\n",
            r#"{"clip":"a/c1.mp4","important":[[0,0,10,10]]}"#,
            "\n",
            r#"{"clip":"a/c2","important":[[0,0,10,10]]}"#,
            "\n"
        );
        let pred = concat!(
            r#"{"schema_version":1,"clip":"/data/c0.mkv","objects":[{"box":[0,0,10,10],"importance":0.9}]}"#,
            "\n",
            r#"{"schema_version":1,"clip":"c1.mp4","error":"decode: c1.mp4: only 9 frames, need 16"}"#,
            "\n"
        );
        let mut opts = EvalOptions::new(files.write("p.jsonl", pred), files.write("gt.jsonl", gt));
        opts.key = ClipKey::Stem;
        let report = evaluate(&opts).unwrap();
        assert_eq!((report.all.num_gt, report.all.num_pred), (3, 1));
        assert!(close(report.all.recall, 1.0 / 3.0));
        assert_eq!((report.info.num_missing, report.info.num_failed), (1, 1));
        // By path, the first record's clip is unknown.
        opts.key = ClipKey::Path;
        let e = evaluate(&opts).unwrap_err().to_string();
        assert!(
            e.contains("p.jsonl:1: clip \"/data/c0.mkv\" is not in the ground truth"),
            "{e}"
        );
        assert!(e.contains("try --key stem"), "{e}");
    }

    #[test]
    fn bad_input_names_file_and_line() {
        let files = Files::new();
        let ok_pred = r#"{"schema_version":1,"clip":"clips/c0.mp4","objects":[]}"#;

        let e = eval_err(
            &files,
            ok_pred,
            &format!("{GT}{{\"clip\":\"x\",\"important\":[[1,2,3]]}}\n"),
        );
        assert!(
            e.contains("gt.jsonl:3: malformed line: invalid length 3"),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");

        let e = eval_err(&files, ok_pred, "\n{not json\n");
        assert!(e.contains("gt.jsonl:2: malformed line"), "{e}");

        let e = eval_err(
            &files,
            ok_pred,
            r#"{"clip":"c","important":[[0,0,1,1],[5,0,4,1]]}"#,
        );
        assert!(
            e.contains("gt.jsonl:1: important[1]: [5.0, 0.0, 4.0, 1.0] has x2 < x1"),
            "{e}"
        );

        let e = eval_err(&files, ok_pred, r#"{"clip":"c","important":[[0,0,1,NaN]]}"#);
        assert!(e.contains("gt.jsonl:1: NaN or Infinity"), "{e}");

        let e = eval_err(&files, ok_pred, "\n  \n");
        assert!(e.contains("gt.jsonl: empty file"), "{e}");

        let e = eval_err(&files, "", GT);
        assert!(e.contains("p.jsonl: empty file"), "{e}");

        let dup = format!("{GT}{{\"clip\":\"./clips/c0.mp4\",\"important\":[]}}\n");
        let e = eval_err(&files, ok_pred, &dup);
        assert!(
            e.contains("gt.jsonl:3: duplicate clip \"./clips/c0.mp4\" (first on line 1"),
            "{e}"
        );

        let pred = format!("{ok_pred}\n{{\"clip\":\"clips/c9.mp4\",\"objects\":[]}}\n");
        let e = eval_err(&files, &pred, GT);
        assert!(
            e.contains("p.jsonl:2: clip \"clips/c9.mp4\" is not in the ground truth"),
            "{e}"
        );

        let pred = format!("{ok_pred}\n{ok_pred}\n");
        let e = eval_err(&files, &pred, GT);
        assert!(e.contains("p.jsonl:2: duplicate clip"), "{e}");

        let pred = r#"{"clip":"clips/c0.mp4","objects":[{"box":[0,9,1,1],"importance":0.5}]}"#;
        let e = eval_err(&files, pred, GT);
        assert!(e.contains("p.jsonl:1: objects[0].box"), "{e}");

        let pred = r#"{"clip":"clips/c0.mp4","objects":[{"box":[0,0,1,1],"importance":1e999}]}"#;
        let e = eval_err(&files, pred, GT);
        assert!(e.contains("p.jsonl:1: malformed line"), "{e}");

        let pred = r#"{"schema_version":2,"clip":"clips/c0.mp4","objects":[]}"#;
        let e = eval_err(&files, pred, GT);
        assert!(
            e.contains("p.jsonl:1: malformed line: schema_version 2"),
            "{e}"
        );

        let pred = r#"{"clip":"clips/c0.mp4"}"#;
        let e = eval_err(&files, pred, GT);
        assert!(
            e.contains("p.jsonl:1: malformed line: neither `objects` nor `error`"),
            "{e}"
        );

        let mut opts =
            EvalOptions::new(files.write("p.jsonl", ok_pred), files.write("gt.jsonl", GT));
        opts.splits = vec![files.write("s.txt", "clips/c0.mp4\n\nclips/zz.mp4\n")];
        let e = evaluate(&opts).unwrap_err();
        assert_eq!(e.exit_code(), ExitCode::BadInput);
        assert!(
            e.to_string().contains("s.txt:3: clip \"clips/zz.mp4\""),
            "{e}"
        );

        opts.splits.clear();
        opts.pred = files.dir.path().join("absent.jsonl");
        let e = evaluate(&opts).unwrap_err().to_string();
        assert!(e.contains("absent.jsonl: cannot read"), "{e}");
    }

    #[test]
    fn bad_options_are_usage_errors() {
        let mut opts = EvalOptions::new("p", "g");
        opts.iou = 1.5;
        assert_eq!(evaluate(&opts).unwrap_err().exit_code(), ExitCode::Usage);
        opts.iou = 0.5;
        opts.threshold = f64::NAN;
        assert_eq!(evaluate(&opts).unwrap_err().exit_code(), ExitCode::Usage);
    }

    #[test]
    fn clip_keys() {
        assert_eq!(ClipKey::Path.key("./a//b/"), "a/b");
        assert_eq!(ClipKey::Path.key("a/b.mp4"), "a/b.mp4");
        assert_eq!(ClipKey::Stem.key("x/y/clip.v2.mp4"), "clip.v2");
        assert_eq!(ClipKey::Stem.key("drive/000123/"), "000123");
        assert_eq!("stem".parse::<ClipKey>(), Ok(ClipKey::Stem));
        assert!("name".parse::<ClipKey>().is_err());
        assert_eq!(ClipKey::Path.to_string(), "path");
    }

    #[test]
    fn plot_is_an_svg_with_one_line_per_curve() {
        let files = Files::new();
        let mut opts = EvalOptions::new(files.write("p.jsonl", PRED), files.write("gt.jsonl", GT));
        opts.splits = vec![files.write("first.txt", "clips/c0.mp4\n")];
        let report = evaluate(&opts).unwrap();
        let svg_path = files.dir.path().join("pr.svg");
        report.write_plot(&svg_path).unwrap();
        let svg = fs::read_to_string(&svg_path).unwrap();
        assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(200)]);
        assert!(svg.contains("all (AP11 0.564"), "{svg}");
        assert!(svg.contains("first (AP11"), "{svg}");
        let e = report
            .write_plot(&files.dir.path().join("no/such/dir/pr.svg"))
            .unwrap_err();
        assert_eq!(e.exit_code(), ExitCode::Failure);
        assert!(e.to_string().contains("cannot write the plot"), "{e}");
    }
}
