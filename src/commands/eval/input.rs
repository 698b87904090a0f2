//! Reading `eval`'s files: ground truth, prediction records and split lists, every line checked
//! and every error naming its file and line.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::commands::eval::error::EvalError;
use crate::commands::eval::metric::{BoxPx, Prediction};
use crate::commands::eval::options::{ClipKey, EvalOptions};
use crate::commands::eval::report::SCHEMA_VERSION;

pub(super) struct GtClip {
    /// The important boxes (`important`), zero-area ones left out.
    pub(super) boxes: Vec<BoxPx>,
    /// The unimportant boxes (`unimportant`, none without the key), zero-area ones left out.
    pub(super) unimportant: Vec<BoxPx>,
}

pub(super) struct GroundTruth {
    pub(super) path: PathBuf,
    pub(super) clips: Vec<GtClip>,
    /// Boxes of zero width or height, important and unimportant, left out: no prediction can
    /// overlap one, so each would only ever count as a miss (TOI has hundreds, objects cut at
    /// the image edge).
    pub(super) zero_area: usize,
    /// Of `zero_area`, the important ones.
    pub(super) zero_area_important: usize,
    /// Whether any line has an `unimportant` key (accuracy is defined only then).
    pub(super) has_unimportant: bool,
    /// Key → (index in `clips`, line).
    pub(super) index: HashMap<String, (usize, usize)>,
    /// Whether every clip has its own file stem (so that `--key stem` can match them).
    pub(super) stems_unique: bool,
}

#[derive(Deserialize)]
pub(super) struct GtLine {
    clip: String,
    important: Vec<[f64; 4]>,
    /// Absent: none listed; `null` or anything but a list of boxes is malformed.
    #[serde(default, deserialize_with = "present")]
    unimportant: Option<Vec<[f64; 4]>>,
}

/// A field that, when present, must hold a value (not `null`).
fn present<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    T::deserialize(deserializer).map(Some)
}

#[derive(Deserialize)]
pub(super) struct PredLine {
    #[serde(default)]
    schema_version: Option<serde_json::Value>,
    clip: String,
    #[serde(default)]
    objects: Option<Vec<PredObject>>,
    #[serde(default)]
    error: Option<serde_json::Value>,
    /// The threshold the record's `important` flags were set with.
    #[serde(default)]
    threshold: Option<f64>,
}

#[derive(Deserialize)]
pub(super) struct PredObject {
    #[serde(rename = "box")]
    bbox: [f64; 4],
    importance: f64,
}

pub(super) struct Predictions {
    /// Per prediction: the `threshold` its record carries (`None`: the record has none).
    pub(super) thresholds: Vec<Option<f64>>,
    /// Per successful record: its `threshold`.
    pub(super) record_thresholds: Vec<Option<f64>>,
    pub(super) predictions: Vec<Prediction>,
    /// Per ground-truth clip: the line of its prediction record.
    pub(super) seen: Vec<Option<usize>>,
    pub(super) num_failed: usize,
}

/// The non-blank lines of a file, trimmed, with their 1-based numbers; an error if there are
/// none.
pub(super) fn read_lines(
    path: &Path,
    what: &'static str,
) -> Result<Vec<(usize, String)>, EvalError> {
    let bytes = crate::files::read_bounded(path, crate::files::EVAL_LIMIT).map_err(|error| {
        EvalError::Read {
            path: path.to_owned(),
            error,
        }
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

/// What a line of JSON looks like: a `score`/`batch` record or a ground-truth line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RecordKind {
    Prediction,
    GroundTruth,
}

fn record_kind(text: &str) -> Option<RecordKind> {
    let value: serde_json::Value = serde_json::from_str(text).ok()?;
    let has = |key: &str| value.get(key).is_some();
    if has("objects") || (has("error") && has("schema_version")) {
        Some(RecordKind::Prediction)
    } else if has("important") {
        Some(RecordKind::GroundTruth)
    } else {
        None
    }
}

/// A line of the other file's kind: say which file was read as what.
fn swapped(path: &Path, line: usize, kind: RecordKind) -> EvalError {
    let reason = match kind {
        RecordKind::Prediction => {
            "a prediction record (it has `objects`), read as the ground \
                                   truth (--gt): are --pred and --gt swapped?"
        }
        RecordKind::GroundTruth => {
            "a ground-truth line (it has `important`), read as the \
                                    predictions (--pred): are --pred and --gt swapped?"
        }
    };
    EvalError::Malformed {
        path: path.to_owned(),
        line,
        reason: reason.to_owned(),
    }
}

pub(super) fn parse_line<T: serde::de::DeserializeOwned>(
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
        // serde_json counts lines within the one line we gave it; keep only the column. (Every
        // error of from_str has a position, so its message always ends " at line L column C".)
        let message = e.to_string();
        let mut reason = match message.rsplit_once(" at line ") {
            Some((head, _)) => format!("{head} (column {})", e.column()),
            None => message,
        };
        if e.is_eof() {
            // An indented document (`score --pretty`) spans lines; eval reads one per line.
            reason.push_str(
                "; eval reads one JSON record per line (`score` without --pretty, or `batch`)",
            );
        }
        EvalError::Malformed {
            path: path.to_owned(),
            line,
            reason,
        }
    })
}

pub(super) fn check_box(
    path: &Path,
    line: usize,
    what: String,
    bbox: BoxPx,
) -> Result<BoxPx, EvalError> {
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

pub(super) fn read_gt(path: &Path, key: ClipKey) -> Result<GroundTruth, EvalError> {
    let mut gt = GroundTruth {
        path: path.to_owned(),
        clips: Vec::new(),
        zero_area: 0,
        zero_area_important: 0,
        has_unimportant: false,
        index: HashMap::new(),
        stems_unique: true,
    };
    let mut stems = std::collections::HashSet::new();
    for (line, text) in read_lines(path, "ground-truth clips")? {
        let record: GtLine =
            parse_line(path, line, &text).map_err(|e| match record_kind(&text) {
                Some(RecordKind::Prediction) => swapped(path, line, RecordKind::Prediction),
                _ => e,
            })?;
        gt.stems_unique &= stems.insert(ClipKey::Stem.key(&record.clip));
        let (boxes, zero_important) = gt_boxes(path, line, "important", record.important)?;
        gt.has_unimportant |= record.unimportant.is_some();
        let (unimportant, zero_unimportant) = gt_boxes(
            path,
            line,
            "unimportant",
            record.unimportant.unwrap_or_default(),
        )?;
        gt.zero_area += zero_important + zero_unimportant;
        gt.zero_area_important += zero_important;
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
        gt.clips.push(GtClip { boxes, unimportant });
    }
    Ok(gt)
}

/// The boxes of one ground-truth field (`field[i]` in messages), each checked, those of zero
/// width or height left out, and how many were.
fn gt_boxes(
    path: &Path,
    line: usize,
    field: &str,
    boxes: Vec<BoxPx>,
) -> Result<(Vec<BoxPx>, usize), EvalError> {
    let mut boxes = boxes
        .into_iter()
        .enumerate()
        .map(|(i, b)| check_box(path, line, format!("{field}[{i}]"), b))
        .collect::<Result<Vec<_>, _>>()?;
    let before = boxes.len();
    boxes.retain(|b| b[2] > b[0] && b[3] > b[1]);
    let zero_area = before - boxes.len();
    Ok((boxes, zero_area))
}

pub(super) fn read_predictions(
    path: &Path,
    gt: &GroundTruth,
    opts: &EvalOptions,
) -> Result<Predictions, EvalError> {
    let mut out = Predictions {
        thresholds: Vec::new(),
        record_thresholds: Vec::new(),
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
            // Records of schema 1 and 2 (2 added `track_id`, which eval does not read).
            let known = [SCHEMA_VERSION, crate::report::json::SCHEMA_VERSION];
            if !version
                .as_u64()
                .is_some_and(|v| known.iter().any(|&k| u64::from(k) == v))
            {
                return Err(malformed(format!(
                    "schema_version {version} is not supported (expected {SCHEMA_VERSION} or {})",
                    crate::report::json::SCHEMA_VERSION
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
                stems_unique: gt.stems_unique,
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
            if record_kind(&text) == Some(RecordKind::GroundTruth) {
                return Err(swapped(path, line, RecordKind::GroundTruth));
            }
            return Err(malformed(
                "neither `objects` nor `error` (expected a `score`/`batch` record)".to_owned(),
            ));
        };
        out.record_thresholds.push(record.threshold);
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
            out.thresholds.push(record.threshold);
        }
    }
    Ok(out)
}

/// Which ground-truth clips a split file lists.
pub(super) fn read_split(
    path: &Path,
    gt: &GroundTruth,
    opts: &EvalOptions,
) -> Result<Vec<bool>, EvalError> {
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
                stems_unique: gt.stems_unique,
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

    fn lines_of(bytes: &[u8]) -> Result<Vec<(usize, String)>, EvalError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gt.jsonl");
        std::fs::write(&path, bytes).unwrap();
        read_lines(&path, "clips")
    }

    #[test]
    fn lines_keep_their_one_based_numbers_past_blank_ones() {
        let lines = lines_of(b"\xef\xbb\xbf{\"a\": 1}\n\n  {\"b\": 2}  \r\n\n").unwrap();
        // The byte-order mark of the first line goes; blank lines are skipped, not renumbered.
        assert_eq!(
            lines,
            [(1, "{\"a\": 1}".to_owned()), (3, "{\"b\": 2}".to_owned())]
        );
    }

    #[test]
    fn a_byte_order_mark_is_dropped_only_at_the_start_of_the_file() {
        let lines = lines_of("{}\n\u{feff}{}\n".as_bytes()).unwrap();
        assert_eq!(lines, [(1, "{}".to_owned()), (2, "\u{feff}{}".to_owned())]);
    }

    #[test]
    fn a_line_that_is_not_utf8_is_named_by_its_number() {
        match lines_of(b"{}\n\n{\"a\": \"\xff\"}\n") {
            Err(EvalError::Malformed { line, reason, .. }) => {
                assert_eq!((line, reason.as_str()), (3, "not UTF-8"));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_json_error_gives_the_column_not_serde_jsons_line() {
        let err = parse_line::<serde_json::Value>(Path::new("gt.jsonl"), 7, "{\"a\": tru}");
        match err {
            Err(EvalError::Malformed { line, reason, .. }) => {
                assert_eq!(line, 7);
                assert_eq!(reason, "expected ident (column 10)");
                assert!(!reason.contains("at line"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
    }
}
