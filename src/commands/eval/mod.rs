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
//! - Precision, recall and F1 of the predictions with importance ≥ the threshold: `--threshold`,
//!   else each record's own `threshold` (the one its `important` flags were set with), so that
//!   the figures describe those flags; 0.5 for a record without one.
//! - A split (a file listing clips, one per line) is evaluated on its own clips only; `mean_ap11`
//!   is the mean of the splits' 11-point AP, or the overall one without splits. A split without a
//!   ground-truth box (no important object) has no AP: it is reported with AP 0 and `num_gt` 0,
//!   left out of `mean_ap11` and named in a warning on stderr (`mean_ap11` is 0 when no split
//!   has a box).
//!
//! With no ground-truth box at all, recall and both APs are reported as 0.
//!
//! Accuracy (TOI's), over the ground-truth objects: the important and the unimportant boxes,
//! those of zero width or height left out. AP, precision, recall and F1 use the important boxes
//! only and do not change.
//! - A prediction is marked important when its importance is ≥ its threshold (the one of
//!   precision, recall and F1: `--threshold`, else its record's `threshold`, else 0.5).
//! - Within each clip, its objects (the important ones in file order, then the unimportant ones)
//!   are matched one to one to its predictions (in file order): all (object, prediction) pairs
//!   with IoU strictly above the IoU threshold, taken greedily in descending IoU (ties: lower
//!   object index first, then lower prediction index), each object and each prediction used at
//!   most once. Scores play no part: the matching does not depend on the ranking.
//! - An object matched to a marked prediction is predicted important; one matched to an
//!   unmarked prediction, or unmatched (missed by the detector, or its clip has no record or a
//!   failed one), is predicted unimportant.
//! - Accuracy = objects whose predicted label equals their ground-truth label / objects, a
//!   fraction in [0, 1], overall and per split (its own clips). It is `null` when no
//!   ground-truth line has an `unimportant` key (over important objects alone it would be a
//!   recall), and when there are no objects. `num_objects` counts the objects.
//!
//! Ground truth: JSON lines `{"clip": "...", "important": [[x1, y1, x2, y2], ...]}`, boxes in
//! pixels of the target frame, optionally with `"unimportant": [[x1, y1, x2, y2], ...]` (checked
//! like the important ones; a line without the key lists none). Clips are matched by path
//! ([`ClipKey::Path`]: as written, except that `./` components and trailing or repeated
//! separators are ignored) or by file stem ([`ClipKey::Stem`]).
//!
//! [`evaluate`] reads the files and needs no command-line parsing; [`match_predictions`],
//! [`ap11`], [`ap_all`] and [`accuracy`] are the in-memory core.

pub mod accuracy;
pub mod error;
pub mod input;
pub mod metric;
pub mod options;
pub mod report;

use std::io::{self, Write};
use std::path::Path;

pub use crate::commands::eval::accuracy::{accuracy, match_objects, Accuracy, GtObject};
pub use crate::commands::eval::error::EvalError;
pub use crate::commands::eval::metric::{
    ap11, ap_all, iou, match_predictions, AtThreshold, BoxPx, Matching, PrPoint, Prediction, Ranked,
};
pub use crate::commands::eval::options::{ClipKey, EvalOptions, DEFAULT_IOU, DEFAULT_THRESHOLD};
pub use crate::commands::eval::report::{
    EvalInfo, EvalReport, Figures, PrCurve, PublishedRow, SplitReport, ThresholdUsed,
    SCHEMA_VERSION, TOI_PUBLISHED,
};

use crate::commands::console::{print_stdout, OutputError};
use crate::commands::eval::input::{read_gt, read_predictions, read_split};
use crate::error::ExitCode;

/// `eval` from end to end: the table on stderr, the plot where asked for, the JSON on stdout.
pub fn execute(opts: &EvalOptions, plot: Option<&Path>) -> Result<ExitCode, EvalError> {
    let report = evaluate(opts)?;
    let _ = io::stderr().write_all(report.table().as_bytes());
    if opts.toi_table {
        let _ = io::stderr().write_all(report.toi_table().as_bytes());
    }
    if let Some(plot) = plot {
        report.write_plot(plot)?;
    }
    let json = report.to_json().map_err(OutputError::Json)?;
    print_stdout(&json)?;
    Ok(ExitCode::Success)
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
    if let Some(t) = opts.threshold.filter(|t| !t.is_finite()) {
        return Err(EvalError::BadOption {
            option: "--threshold",
            expected: "a finite number",
            value: t,
        });
    }
    let gt = read_gt(&opts.gt, opts.key)?;
    let preds = read_predictions(&opts.pred, &gt, opts)?;
    let boxes: Vec<Vec<BoxPx>> = gt.clips.iter().map(|c| c.boxes.clone()).collect();
    // Per clip, the objects of the accuracy: the important ones, then the unimportant ones.
    let objects: Vec<Vec<GtObject>> = gt
        .clips
        .iter()
        .map(|c| {
            let object = |important| move |&bbox| GtObject { bbox, important };
            c.boxes
                .iter()
                .map(object(true))
                .chain(c.unimportant.iter().map(object(false)))
                .collect()
        })
        .collect();
    // Per prediction, the threshold of its precision, recall, F1 and accuracy.
    let thresholds: Vec<f64> = preds
        .thresholds
        .iter()
        .map(|own| opts.threshold.or(*own).unwrap_or(DEFAULT_THRESHOLD))
        .collect();
    let truth = Truth {
        boxes: &boxes,
        objects: &objects,
        has_unimportant: gt.has_unimportant,
    };

    let (all, all_curve) = figures(&preds.predictions, &thresholds, &truth, opts.iou);
    let mut curves = vec![PrCurve {
        name: "all".to_owned(),
        points: all_curve,
    }];
    let mut splits = Vec::with_capacity(opts.splits.len());
    for split_path in &opts.splits {
        let members = read_split(split_path, &gt, opts)?;
        let split_boxes = only_members(&boxes, &members);
        let split_objects = only_members(&objects, &members);
        let (split_preds, split_thresholds): (Vec<Prediction>, Vec<f64>) = preds
            .predictions
            .iter()
            .zip(&thresholds)
            .filter(|(p, _)| members[p.clip])
            .map(|(p, t)| (*p, *t))
            .unzip();
        let split_truth = Truth {
            boxes: &split_boxes,
            objects: &split_objects,
            has_unimportant: gt.has_unimportant,
        };
        let (figures, curve) = figures(&split_preds, &split_thresholds, &split_truth, opts.iou);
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
    // A split without a ground-truth box has no AP to speak of: it stays in the report (AP 0,
    // num_gt 0) but not in the mean, with a warning in the table.
    let left_out: Vec<String> = splits
        .iter()
        .filter(|s| s.figures.num_gt == 0)
        .map(|s| s.name.clone())
        .collect();
    let counted: Vec<f64> = splits
        .iter()
        .filter(|s| s.figures.num_gt > 0)
        .map(|s| s.figures.ap11)
        .collect();
    let mean_ap11 = if splits.is_empty() {
        all.ap11
    } else if counted.is_empty() {
        0.0
    } else {
        counted.iter().sum::<f64>() / counted.len() as f64
    };
    let own: Vec<f64> = preds.record_thresholds.iter().flatten().copied().collect();
    let threshold = match opts.threshold {
        Some(t) => ThresholdUsed::Given(t),
        None => ThresholdUsed::Records {
            range: own
                .iter()
                .copied()
                .reduce(f64::min)
                .zip(own.iter().copied().reduce(f64::max)),
            without: preds.record_thresholds.len() - own.len(),
        },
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
            threshold,
            key: opts.key,
            left_out,
            gt_zero_area: gt.zero_area,
            gt_zero_area_important: gt.zero_area_important,
            has_unimportant: gt.has_unimportant,
        },
        curves,
    })
}

/// The ground truth of one set of clips (a clip outside it has no boxes and no objects).
struct Truth<'a> {
    /// Per clip, the important boxes (AP, precision, recall, F1).
    boxes: &'a [Vec<BoxPx>],
    /// Per clip, the important and unimportant objects (accuracy).
    objects: &'a [Vec<GtObject>],
    /// Whether the ground truth lists unimportant objects at all (else no accuracy).
    has_unimportant: bool,
}

/// Per clip, `per_clip`'s entry for the clips of the split, nothing for the others.
fn only_members<T: Clone>(per_clip: &[Vec<T>], members: &[bool]) -> Vec<Vec<T>> {
    per_clip
        .iter()
        .zip(members)
        .map(|(v, &member)| if member { v.clone() } else { Vec::new() })
        .collect()
}

/// The figures of `preds` against `gt`; `thresholds[i]` is prediction i's threshold for
/// precision, recall, F1 and accuracy.
fn figures(
    preds: &[Prediction],
    thresholds: &[f64],
    gt: &Truth<'_>,
    iou: f64,
) -> (Figures, Vec<PrPoint>) {
    let matching = match_predictions(preds, gt.boxes, iou);
    let curve = matching.curve();
    let at = matching.at_thresholds(|i| thresholds[i]);
    let acc = accuracy(gt.objects, preds, |i| preds[i].score >= thresholds[i], iou);
    let figures = Figures {
        ap11: ap11(&curve),
        ap_all: ap_all(&curve),
        precision: at.precision,
        recall: at.recall,
        f1: at.f1,
        num_gt: matching.num_gt,
        num_pred: preds.len(),
        accuracy: acc.value().filter(|_| gt.has_unimportant),
        num_objects: acc.objects,
    };
    (figures, curve)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::eval::metric::tests::close;
    use std::fs;
    use std::path::PathBuf;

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
            "accuracy",
            "num_objects",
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
        // No `unimportant` key: no accuracy, `-` in the table.
        assert_eq!(v["accuracy"], serde_json::Value::Null);
        assert_eq!(v["num_objects"], 4);
        let table = report.table();
        assert!(table.contains("all "), "{table}");
        let all_row = table.lines().find(|l| l.starts_with("all ")).unwrap();
        assert_eq!(all_row.split_whitespace().nth(7), Some("-"), "{table}");
        assert!(!table.contains("accuracy over"), "{table}");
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
    fn zero_area_ground_truth_boxes_are_left_out_and_reported() {
        let files = Files::new();
        // Two degenerate boxes beside c1's two: a zero-width one (an object cut at the image
        // edge, as in TOI) that a prediction sits on exactly, and a zero-height one.
        let gt = GT.replace("[50,50,60,60]]", "[50,50,60,60],[2,144,2,373],[5,5,9,5]]");
        let pred = PRED.replace(
            r#"{"box":[100,100,110,110],"importance":0.6}"#,
            r#"{"box":[100,100,110,110],"importance":0.6},{"box":[2,144,2,373],"importance":0.95}"#,
        );
        let opts = EvalOptions::new(files.write("p.jsonl", &pred), files.write("gt.jsonl", &gt));
        let report = evaluate(&opts).unwrap();
        let plain = evaluate(&EvalOptions::new(
            files.write("p0.jsonl", PRED),
            files.write("gt0.jsonl", GT),
        ))
        .unwrap();
        // The same boxes count as without them; the prediction on the degenerate box is a false
        // positive (it overlaps nothing), ranked first.
        assert_eq!(report.all.num_gt, plain.all.num_gt);
        assert_eq!(report.all.num_pred, plain.all.num_pred + 1);
        assert!(report.all.ap11 < plain.all.ap11);
        assert_eq!(report.info.gt_zero_area, 2);
        assert_eq!(report.info.gt_zero_area_important, 2);
        let table = report.table();
        assert!(
            table.contains(
                "2 ground-truth boxes have zero width or height, 2 of them important: left out"
            ),
            "{table}"
        );
        assert!(!plain.table().contains("zero width"));
    }

    /// GT plus unimportant objects. c0: u0 = [0,1,10,11] (IoU 90/110 with a1); c1: u1 on the
    /// prediction at 0.6, u2 far from everything, and a zero-height one (left out).
    fn gt_with_unimportant() -> String {
        GT.replace(
            "[20,0,30,10]]}",
            r#"[20,0,30,10]],"unimportant":[[0,1,10,11]]}"#,
        )
        .replace(
            "[50,50,60,60]]}",
            r#"[50,50,60,60]],"unimportant":[[100,100,110,110],[200,0,210,10],[5,5,9,5]]}"#,
        )
    }

    /// Worked by hand. Pairs above IoU 0.5, by IoU:
    ///   c0: a1–p(0.9) 1, a1–p(0.8) 1, a2–p(0.5) 90/110, u0–p(0.9) 90/110, u0–p(0.8) 90/110:
    ///       a1 ← 0.9, a2 ← 0.5, u0 ← 0.8 (0.9 is taken).
    ///   c1: b1–p(0.7) 90/110, u1–p(0.6) 1: b1 ← 0.7, u1 ← 0.6; b2 and u2 unmatched.
    /// At 0.5 all are marked: a1, a2, b1 right; u0, u1 wrong; b2 wrong; u2 right: 4/7.
    /// At 0.75 (0.9 and 0.8 marked): a1 right, a2 wrong, u0 wrong; b1, b2 wrong, u1, u2 right: 3/7.
    #[test]
    fn accuracy_counts_important_and_unimportant_objects() {
        let files = Files::new();
        let gt = gt_with_unimportant();
        let mut opts = EvalOptions::new(files.write("p.jsonl", PRED), files.write("gt.jsonl", &gt));
        let report = evaluate(&opts).unwrap();
        let plain = evaluate(&EvalOptions::new(
            files.write("p0.jsonl", PRED),
            files.write("gt0.jsonl", GT),
        ))
        .unwrap();
        // AP, precision, recall and F1 use the important boxes only.
        let ap_figures = |f: &Figures| (f.ap11, f.ap_all, f.precision, f.recall, f.f1, f.num_gt);
        assert_eq!(ap_figures(&report.all), ap_figures(&plain.all));
        assert_eq!(report.all.num_objects, 7);
        assert!(
            close(report.all.accuracy.unwrap(), 4.0 / 7.0),
            "{:?}",
            report.all
        );
        assert_eq!(
            (report.info.gt_zero_area, report.info.gt_zero_area_important),
            (1, 0)
        );
        let table = report.table();
        assert!(
            table.contains("1 ground-truth boxes have zero width or height, 0 of them important"),
            "{table}"
        );
        assert!(
            table.contains("accuracy over 7 ground-truth objects (4 important)"),
            "{table}"
        );
        let all_row = table.lines().find(|l| l.starts_with("all ")).unwrap();
        assert_eq!(all_row.split_whitespace().nth(7), Some("0.5714"), "{table}");
        let json: serde_json::Value = serde_json::from_str(&report.to_json().unwrap()).unwrap();
        assert!(
            close(json["accuracy"].as_f64().unwrap(), 4.0 / 7.0),
            "{json}"
        );
        assert_eq!(json["num_objects"], 7);

        // The threshold of precision and recall is the accuracy's too.
        opts.threshold = Some(0.75);
        let report = evaluate(&opts).unwrap();
        assert!(
            close(report.all.accuracy.unwrap(), 3.0 / 7.0),
            "{:?}",
            report.all
        );

        // Per split, its own clips: c0 2 of 3, c1 2 of 4.
        opts.threshold = None;
        opts.splits = vec![
            files.write("first.txt", "clips/c0.mp4\n"),
            files.write("second.txt", "clips/c1.mp4\n"),
        ];
        let report = evaluate(&opts).unwrap();
        let [first, second] = &report.splits[..] else {
            panic!("{:?}", report.splits)
        };
        assert!(close(first.figures.accuracy.unwrap(), 2.0 / 3.0));
        assert_eq!(first.figures.num_objects, 3);
        assert_eq!(second.figures.accuracy, Some(0.5));
        assert_eq!(second.figures.num_objects, 4);
    }

    #[test]
    fn on_equal_iou_the_important_object_comes_first() {
        let files = Files::new();
        // One marked prediction [0,0,10,10] between an unimportant object one pixel left and an
        // important one one pixel right (IoU 90/110 each). The important objects are numbered
        // first, so the important one takes it and both labels come out right.
        let gt = r#"{"clip":"c","important":[[1,0,11,10]],"unimportant":[[-1,0,9,10]]}"#;
        let pred = r#"{"clip":"c","objects":[{"box":[0,0,10,10],"importance":0.9}]}"#;
        let opts = EvalOptions::new(files.write("p.jsonl", pred), files.write("gt.jsonl", gt));
        let report = evaluate(&opts).unwrap();
        assert_eq!(report.all.accuracy, Some(1.0), "{:?}", report.all);
    }

    #[test]
    fn accuracy_needs_an_unimportant_key_somewhere() {
        let files = Files::new();
        // One line says `"unimportant": []`: accuracy is defined, over c0's a1, a2 (right) and
        // c1's b1 (right), b2 (missed): 3/4; a split of c1 alone: 1/2.
        let gt = GT.replacen("[20,0,30,10]]}", r#"[20,0,30,10]],"unimportant":[]}"#, 1);
        let mut opts = EvalOptions::new(files.write("p.jsonl", PRED), files.write("gt.jsonl", &gt));
        opts.splits = vec![files.write("second.txt", "clips/c1.mp4\n")];
        let report = evaluate(&opts).unwrap();
        assert_eq!(report.all.accuracy, Some(0.75));
        assert_eq!(report.splits[0].figures.accuracy, Some(0.5));
        // A split without objects has none.
        let gt = format!("{gt}{}\n", r#"{"clip":"clips/c2.mp4","important":[]}"#);
        opts.gt = files.write("gt.jsonl", &gt);
        opts.splits = vec![files.write("empty.txt", "clips/c2.mp4\n")];
        let report = evaluate(&opts).unwrap();
        assert_eq!(report.splits[0].figures.accuracy, None);
        assert_eq!(report.splits[0].figures.num_objects, 0);
        let json = report.to_json().unwrap();
        assert!(
            json.contains(r#""accuracy":null,"num_objects":0"#),
            "{json}"
        );
    }

    #[test]
    fn toi_table_shows_this_run_in_percent_beside_the_published_rows() {
        let files = Files::new();
        let gt = gt_with_unimportant();
        let opts = EvalOptions::new(files.write("p.jsonl", PRED), files.write("gt.jsonl", &gt));
        let report = evaluate(&opts).unwrap();
        let toi = report.toi_table();
        // All-point AP 17/30, F1 2/3, accuracy 4/7.
        let this_run = toi.lines().find(|l| l.starts_with("this run")).unwrap();
        assert_eq!(
            this_run.split_whitespace().collect::<Vec<_>>(),
            ["this", "run", "56.7", "66.7", "57.1"],
            "{toi}"
        );
        assert!(toi.contains("11-point AP, the paper's: 56.4"), "{toi}");
        let at = |needle: &str| {
            toi.find(needle)
                .unwrap_or_else(|| panic!("{needle}: {toi}"))
        };
        assert!(at("this run") < at("published in TOI (NeurIPS 2024)"));
        for (row, figures) in [
            (
                "TOI's re-implementation of this paper (Zhang et al. 2020)",
                ["16", "0", "91"],
            ),
            ("TOI's model (published)", ["60", "54", "92"]),
            ("Goal baseline (published)", ["50", "49", "90"]),
        ] {
            let line = toi.lines().find(|l| l.starts_with(row)).unwrap();
            let cells: Vec<&str> = line[row.len()..].split_whitespace().collect();
            assert_eq!(cells, figures, "{toi}");
            assert!(at("published in TOI") < at(row), "{toi}");
        }
        // Without unimportant objects, Acc is `-`.
        let plain = evaluate(&EvalOptions::new(
            files.write("p0.jsonl", PRED),
            files.write("gt0.jsonl", GT),
        ))
        .unwrap()
        .toi_table();
        let this_run = plain.lines().find(|l| l.starts_with("this run")).unwrap();
        assert!(this_run.ends_with(" -"), "{plain}");
        assert!(
            plain.contains("Acc -: the ground truth lists no unimportant"),
            "{plain}"
        );
    }

    #[test]
    fn a_split_without_ground_truth_boxes_is_left_out_of_the_mean() {
        let files = Files::new();
        // c2 has no important object; its prediction is a false positive of nothing.
        let gt = format!("{GT}{}\n", r#"{"clip":"clips/c2.mp4","important":[]}"#);
        let pred = format!(
            "{PRED}{}\n",
            r#"{"schema_version":1,"clip":"clips/c2.mp4","objects":[{"box":[0,0,5,5],"importance":0.9}]}"#
        );
        let mut opts =
            EvalOptions::new(files.write("p.jsonl", &pred), files.write("gt.jsonl", &gt));
        opts.splits = vec![
            files.write("second.txt", "clips/c1.mp4\n"),
            files.write("parked.txt", "clips/c2.mp4\n"),
        ];
        let report = evaluate(&opts).unwrap();
        let [second, parked] = &report.splits[..] else {
            panic!("{:?}", report.splits)
        };
        assert_eq!((parked.figures.num_gt, parked.figures.ap11), (0, 0.0));
        assert_eq!(report.mean_ap11, second.figures.ap11);
        assert_eq!(report.info.left_out, ["parked"]);
        let table = report.table();
        assert!(
            table.contains("warning: split parked has no ground-truth box"),
            "{table}"
        );
        assert!(
            table.contains("mean AP11 over 1 splits") && table.contains("(parked left out)"),
            "{table}"
        );
        // Only splits without boxes: the mean is 0, each one named.
        opts.splits.remove(0);
        let report = evaluate(&opts).unwrap();
        assert_eq!((report.mean_ap11, report.info.left_out.len()), (0.0, 1));
    }

    #[test]
    fn precision_and_recall_describe_the_records_important_flags() {
        let files = Files::new();
        // Threshold 0.75 in c0's record, 0.55 in c1's; c0's 0.5 and c1's 0.6 are below and
        // above theirs.
        let pred = PRED
            .replacen(
                r#""clip":"clips/c1.mp4","#,
                r#""clip":"clips/c1.mp4","threshold":0.55,"#,
                1,
            )
            .replacen(
                r#""clip":"./clips/c0.mp4","#,
                r#""clip":"./clips/c0.mp4","threshold":0.75,"#,
                1,
            );
        let opts = EvalOptions::new(files.write("p.jsonl", &pred), files.write("gt.jsonl", GT));
        let report = evaluate(&opts).unwrap();
        // Counted: c0's 0.9 (TP) and 0.8 (FP), c1's 0.7 (TP) and 0.6 (FP): 2 of 4, of 4 boxes.
        assert!(close(report.all.precision, 0.5), "{:?}", report.all);
        assert!(close(report.all.recall, 0.5), "{:?}", report.all);
        assert_eq!(
            report.info.threshold,
            ThresholdUsed::Records {
                range: Some((0.55, 0.75)),
                without: 0
            }
        );
        assert!(
            report
                .table()
                .contains("each record's own threshold (0.55 to 0.75)"),
            "{}",
            report.table()
        );
        // --threshold overrides them: at 0.5 all five count (3 TP).
        let mut given = opts.clone();
        given.threshold = Some(0.5);
        let report = evaluate(&given).unwrap();
        assert!(close(report.all.precision, 3.0 / 5.0), "{:?}", report.all);
        assert_eq!(report.info.threshold, ThresholdUsed::Given(0.5));
        // Records without a threshold: 0.5, as before.
        let opts = EvalOptions::new(files.write("p.jsonl", PRED), files.write("gt.jsonl", GT));
        let report = evaluate(&opts).unwrap();
        assert!(close(report.all.precision, 3.0 / 5.0), "{:?}", report.all);
        assert!(report
            .table()
            .contains("0.5 (no record carries a threshold)"));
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

        // `unimportant` boxes are checked like the important ones.
        let e = eval_err(
            &files,
            ok_pred,
            r#"{"clip":"c","important":[],"unimportant":[[0,0,1,1],[0,5,1,4]]}"#,
        );
        assert!(
            e.contains("gt.jsonl:1: unimportant[1]: [0.0, 5.0, 1.0, 4.0] has x2 < x1"),
            "{e}"
        );
        let e = eval_err(
            &files,
            ok_pred,
            r#"{"clip":"c","important":[],"unimportant":[[0,0,Infinity,1]]}"#,
        );
        assert!(e.contains("gt.jsonl:1: NaN or Infinity"), "{e}");
        for bad in [r#""x""#, "null", "[[0,0,1]]", r#"[["0",0,1,1]]"#] {
            let line = format!(r#"{{"clip":"c","important":[],"unimportant":{bad}}}"#);
            let e = eval_err(&files, ok_pred, &format!("{GT}{line}\n"));
            assert!(e.contains("gt.jsonl:3: malformed line"), "{bad}: {e}");
            assert!(!e.contains('\n'), "{e}");
        }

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

        let pred = r#"{"schema_version":3,"clip":"clips/c0.mp4","objects":[]}"#;
        let e = eval_err(&files, pred, GT);
        assert!(
            e.contains("p.jsonl:1: malformed line: schema_version 3"),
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
        opts.threshold = Some(f64::NAN);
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
    fn coinciding_curves_stay_visible() {
        // Each curve is narrower than the one drawn before it, so one on top of another leaves
        // the lower one's border showing; the narrowest is 2 px, the widest not much over 14.
        for n in 1..=12 {
            let widths: Vec<u32> = (0..n).map(|i| report::curve_width(i, n)).collect();
            assert!(widths.windows(2).all(|w| w[0] > w[1]), "{widths:?}");
            assert_eq!(widths.last(), Some(&2));
            assert!(widths[0] <= 14, "{widths:?}");
        }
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
        // The legend sits below the chart, where it covers no curve: every label's text is
        // lower than the chart's 480 px.
        for label in ["all (AP11", "first (AP11"] {
            let at = svg.find(label).unwrap();
            let tag = &svg[svg[..at].rfind("<text").unwrap()..at];
            let y: f64 = tag
                .split("y=\"")
                .nth(1)
                .and_then(|t| t.split('"').next())
                .and_then(|t| t.parse().ok())
                .unwrap_or_else(|| panic!("no y in {tag}"));
            assert!(y > 480.0, "{label} at y = {y}: {tag}");
        }
        let e = report
            .write_plot(&files.dir.path().join("no/such/dir/pr.svg"))
            .unwrap_err();
        assert_eq!(e.exit_code(), ExitCode::Failure);
        assert!(e.to_string().contains("cannot write the plot"), "{e}");
    }
}
