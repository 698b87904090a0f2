//! What `eval` reports: the figures of all clips and of each split, as JSON, as a table for
//! people, and as a precision-recall plot (SVG).

use std::fmt::{self, Write as _};
use std::path::Path;

use serde::Serialize;

use crate::commands::eval::error::EvalError;
use crate::commands::eval::metric::PrPoint;
use crate::commands::eval::options::ClipKey;

/// Version of the JSON written by [`EvalReport::to_json`], and of the prediction records read.
pub const SCHEMA_VERSION: u32 = 1;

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

pub(super) fn draw_plot(report: &EvalReport, path: &Path) -> Result<(), String> {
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
