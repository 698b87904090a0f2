//! Resuming: what an earlier run left in the output (read only), and the [`Plan`] of which clips
//! still need scoring and how the output has to be repaired first.

use std::collections::{HashMap, HashSet};
use std::fs::{self, File};
use std::io::{self, BufRead, Read};
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use serde::{Deserialize, Serialize};

use crate::commands::batch::error::{io_reason, BatchError};
use crate::commands::batch::inputs::{has_extension, Clip, IMAGE_EXTENSIONS};
use crate::report::json::Report;

/// The state of a clip's file when it was read: how a re-run knows the record is current.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Source {
    /// Bytes of the file; for a frame directory, the sum over its images.
    pub size: u64,
    /// Modification time, ns since the Unix epoch; for a frame directory, the newest of the
    /// directory and its images.
    pub mtime_ns: i64,
}

/// The current [`Source`] of a clip; `None` when it cannot be read (then it is not resumable).
pub fn fingerprint(path: &Path) -> Option<Source> {
    let meta = fs::metadata(path).ok()?;
    let mut source = Source {
        size: meta.len(),
        mtime_ns: mtime_ns(&meta)?,
    };
    if meta.is_dir() {
        source.size = 0;
        for entry in fs::read_dir(path).ok()? {
            let path = entry.ok()?.path();
            if has_extension(&path, &IMAGE_EXTENSIONS) {
                let meta = fs::metadata(&path).ok()?;
                source.size += meta.len();
                source.mtime_ns = source.mtime_ns.max(mtime_ns(&meta)?);
            }
        }
    }
    Some(source)
}

pub(super) fn mtime_ns(meta: &fs::Metadata) -> Option<i64> {
    let t = meta.modified().ok()?;
    match t.duration_since(UNIX_EPOCH) {
        Ok(d) => i64::try_from(d.as_nanos()).ok(),
        Err(before) => i64::try_from(before.duration().as_nanos()).ok().map(|n| -n),
    }
}

/// A scored clip as batch writes it: `score`'s object plus `source` (public for the Python
/// bindings, whose Ray runner writes the same lines).
#[derive(Serialize)]
pub struct ScoredRecord<'a> {
    #[serde(flatten)]
    pub report: &'a Report,
    pub source: Option<Source>,
}

/// What a batch record says, as far as resuming cares.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordInfo {
    pub clip: String,
    pub ok: bool,
    pub source: Option<Source>,
    /// What made a successful record (error records have none).
    pub made_with: Option<MadeWith>,
}

/// What a record's scores depend on besides the clip: the models (by content, not by path:
/// sha256, backend, precision; or the `--proposals` file) and the importance threshold. A resume
/// with other ones is refused, so that one output never mixes two models' results.
#[derive(Debug, Clone, PartialEq)]
pub struct MadeWith {
    /// The record's `models` object without the models' `path`s.
    pub models: serde_json::Value,
    pub threshold: f64,
}

impl MadeWith {
    /// From a record's `models` and `threshold` (as `score` writes them).
    pub fn new(mut models: serde_json::Value, threshold: f64) -> MadeWith {
        if let Some(models) = models.as_object_mut() {
            for model in models.values_mut() {
                if let Some(model) = model.as_object_mut() {
                    if model.contains_key("sha256") {
                        model.remove("path");
                    }
                }
            }
        }
        MadeWith { models, threshold }
    }

    /// How `self` (an earlier record's) differs from `now`, for the refusal.
    fn difference(&self, now: &MadeWith) -> String {
        let field = |m: &serde_json::Value, model: &str, key: &str| {
            m.get(model)
                .and_then(|v| v.get(key))
                .map_or("none".to_string(), |v| {
                    let text = v.as_str().map_or_else(|| v.to_string(), str::to_string);
                    text.chars().take(12).collect()
                })
        };
        for model in ["importance", "detector"] {
            for key in ["sha256", "proposals", "backend", "precision"] {
                let (was, is) = (
                    field(&self.models, model, key),
                    field(&now.models, model, key),
                );
                if was != is {
                    return format!("{model} {key} {was} (this run: {is})");
                }
            }
        }
        if self.threshold != now.threshold {
            return format!("threshold {} (this run: {})", self.threshold, now.threshold);
        }
        "other models".into()
    }
}

/// A record line of an earlier run, parsed for resuming; `None` if it is not one.
pub fn parse_record(line: &str) -> Option<RecordInfo> {
    #[derive(Deserialize)]
    struct Line {
        schema_version: u32,
        clip: String,
        error: Option<serde_json::Value>,
        source: Option<Source>,
        models: Option<serde_json::Value>,
        threshold: Option<f64>,
    }
    let line: Line = serde_json::from_str(line).ok()?;
    let made_with = match (line.models, line.threshold) {
        (Some(models), Some(threshold)) if line.error.is_none() => {
            Some(MadeWith::new(models, threshold))
        }
        _ => None,
    };
    (line.schema_version == crate::report::json::SCHEMA_VERSION).then_some(RecordInfo {
        clip: line.clip,
        ok: line.error.is_none(),
        source: line.source,
        made_with,
    })
}

/// One whole line of an existing output: where it is and what it says.
#[derive(Debug, Clone, PartialEq)]
pub struct ExistingLine {
    /// Byte offset of the line in the file.
    pub start: u64,
    /// Its length without the `\n`.
    pub len: u64,
    pub info: RecordInfo,
}

/// An existing JSON Lines output, split into whole lines (their text stays in the file, so
/// resuming needs memory per record, not per byte).
#[derive(Debug, Default, PartialEq)]
pub struct ExistingLines {
    pub lines: Vec<ExistingLine>,
    /// Length up to and including the last `\n`; what follows it was cut off mid-write.
    pub complete_len: u64,
    /// Bytes after the last `\n`.
    pub partial_len: u64,
}

/// Every record begins so; a cut-off last line is recognised by it.
pub(super) const RECORD_START: &str = "{\"schema_version\":";

/// The longest line (and `--out-dir` file) read as a possible record. A record with 40 objects
/// and timings is about 12 KB; the bound keeps a wrong `--out` (a huge file without newlines)
/// from being read into memory whole.
pub const MAX_RECORD_BYTES: u64 = 16 << 20;

fn not_a_record(n: usize, what: &str) -> String {
    format!("line {n} is not a batch record{what} (move the file away or choose another --out)")
}

/// Read an output left by an earlier run, line by line; refuses anything that is not a batch
/// output, so that a wrong `--out` never truncates somebody's file.
pub fn parse_existing(mut reader: impl io::BufRead) -> Result<ExistingLines, String> {
    let mut existing = ExistingLines::default();
    let mut buf = Vec::new();
    let mut offset = 0u64;
    for n in 1.. {
        buf.clear();
        let read = (&mut reader)
            .take(MAX_RECORD_BYTES + 1)
            .read_until(b'\n', &mut buf)
            .map_err(|e| io_reason(&e))?;
        if read == 0 {
            break;
        }
        if buf.last() != Some(&b'\n') {
            if read as u64 > MAX_RECORD_BYTES {
                return Err(not_a_record(n, " (longer than 16 MiB)"));
            }
            // Cut off mid-write: dropped, but only if it is the start of one of our records.
            let k = buf.len().min(RECORD_START.len());
            if buf[..k] != RECORD_START.as_bytes()[..k] {
                return Err(not_a_record(n, ""));
            }
            existing.partial_len = read as u64;
            break;
        }
        let line = &buf[..buf.len() - 1];
        // Blank lines carry nothing (and are not kept when the file is rewritten).
        if !line.is_empty() {
            let info = std::str::from_utf8(line)
                .ok()
                .and_then(parse_record)
                .ok_or_else(|| not_a_record(n, ""))?;
            existing.lines.push(ExistingLine {
                start: offset,
                len: line.len() as u64,
                info,
            });
        }
        offset += read as u64;
        existing.complete_len = offset;
    }
    Ok(existing)
}

/// Where records go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Output {
    /// `--out FILE`: one JSON line per clip.
    Lines(PathBuf),
    /// `--out-dir DIR`: `DIR/<rel>.json` per clip.
    Dir(PathBuf),
    /// `--out -`: JSON lines on stdout, in input order; nothing to resume.
    Stdout,
}

impl Output {
    /// `--out PATH`: `-` is stdout.
    pub fn lines(path: PathBuf) -> Output {
        if path.as_os_str() == "-" {
            Output::Stdout
        } else {
            Output::Lines(path)
        }
    }
}

/// What has to happen to an existing `--out` file before new records are appended.
#[derive(Debug, Clone, PartialEq)]
pub enum Repair {
    /// Nothing there yet: create it.
    Create,
    /// Whole lines only, all kept: append.
    Append,
    /// A cut-off last line: truncate to this length, then append.
    Truncate(u64),
    /// Records to drop (failed or stale ones that are retried now, duplicates): copy the lines
    /// at these (start, length) to a temporary file and rename it over the output, then append.
    Rewrite(Vec<(u64, u64)>),
}

/// The work left after resuming.
#[derive(Debug)]
pub struct Plan {
    /// Clips to score, in order.
    pub clips: Vec<Clip>,
    /// Clips already recorded successfully and unchanged.
    pub skipped: usize,
    pub output: Output,
    pub repair: Repair,
}

/// Compare `clips` with what `output` already holds. Reads only: nothing is changed until
/// [`run`](crate::commands::batch::run::run). With `made_with` (this run's models and threshold),
/// an output holding records made otherwise is refused.
pub fn plan(
    clips: Vec<Clip>,
    output: &Output,
    made_with: Option<&MadeWith>,
) -> Result<Plan, BatchError> {
    match output {
        Output::Lines(path) => plan_lines(clips, path, made_with),
        Output::Dir(dir) => plan_dir(clips, dir, made_with),
        Output::Stdout => Ok(Plan {
            clips,
            skipped: 0,
            output: Output::Stdout,
            repair: Repair::Create,
        }),
    }
}

/// `--out` must be a regular file (or absent): a device or FIFO cannot be resumed, and reading
/// one (`/dev/zero`) never ends.
pub fn check_lines_target(path: &Path) -> Result<(), BatchError> {
    match fs::metadata(path) {
        Ok(meta) if !meta.is_file() => Err(BatchError::refused(
            path,
            "not a regular file (a directory, device or FIFO); --out needs a file it can \
             resume, or - for stdout",
        )),
        _ => Ok(()),
    }
}

/// Refuse a record made with other models or threshold than `now`.
fn check_made_with(
    info: &RecordInfo,
    now: Option<&MadeWith>,
    path: &Path,
    line: Option<usize>,
) -> Result<(), BatchError> {
    let (Some(was), Some(now)) = (&info.made_with, now) else {
        return Ok(());
    };
    if was == now {
        return Ok(());
    }
    let place = line.map_or(String::new(), |n| format!("line {n} "));
    // Only the threshold differs: the same models, but its `important` flags were set otherwise.
    let mixed = if was.models == now.models {
        "resuming would mix two thresholds' `important` flags"
    } else {
        "resuming would mix two models' results"
    };
    Err(BatchError::refused(
        path,
        format!(
            "{place}({}) was scored with {}; {mixed}: choose another output, or move this one \
             away to rescore",
            info.clip,
            was.difference(now)
        ),
    ))
}

pub(super) fn plan_lines(
    clips: Vec<Clip>,
    path: &Path,
    made_with: Option<&MadeWith>,
) -> Result<Plan, BatchError> {
    check_lines_target(path)?;
    let output = Output::Lines(path.to_path_buf());
    let file = match File::open(path) {
        Ok(file) => file,
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            return Ok(Plan {
                clips,
                skipped: 0,
                output,
                repair: Repair::Create,
            })
        }
        Err(e) => return Err(BatchError::refused(path, io_reason(&e))),
    };
    let existing = parse_existing(io::BufReader::new(file))
        .map_err(|reason| BatchError::refused(path, reason))?;
    let wanted: HashMap<String, &Clip> = clips.iter().map(|c| (c.name(), c)).collect();
    let mut current: HashMap<&Path, Option<Source>> = HashMap::new();
    let mut done: HashSet<String> = HashSet::new();
    let mut keep = Vec::with_capacity(existing.lines.len());
    let mut dropped = false;
    for (n, line) in existing.lines.iter().enumerate() {
        let info = &line.info;
        check_made_with(info, made_with, path, Some(n + 1))?;
        let Some(clip) = wanted.get(&info.clip) else {
            // Another run's clip: not ours to judge, kept as it is.
            keep.push((line.start, line.len));
            continue;
        };
        let now = *current
            .entry(clip.path.as_path())
            .or_insert_with(|| fingerprint(&clip.path));
        let fresh = info.ok && info.source.is_some() && info.source == now;
        if fresh && done.insert(info.clip.clone()) {
            keep.push((line.start, line.len));
        } else {
            dropped = true;
        }
    }
    let skipped = done.len();
    let clips: Vec<Clip> = clips
        .into_iter()
        .filter(|c| !done.contains(&c.name()))
        .collect();
    let repair = if dropped {
        Repair::Rewrite(keep)
    } else if existing.partial_len > 0 {
        Repair::Truncate(existing.complete_len)
    } else {
        Repair::Append
    };
    Ok(Plan {
        clips,
        skipped,
        output,
        repair,
    })
}

pub(super) fn plan_dir(
    clips: Vec<Clip>,
    dir: &Path,
    made_with: Option<&MadeWith>,
) -> Result<Plan, BatchError> {
    let mut seen: HashMap<PathBuf, &Path> = HashMap::new();
    for clip in &clips {
        if let Some(other) = seen.insert(record_path(dir, clip), &clip.path) {
            return Err(BatchError::refused(
                &record_path(dir, clip),
                format!(
                    "both {} and {} would be written here; give their directories as separate \
                     runs with different --out-dir",
                    other.display(),
                    clip.path.display()
                ),
            ));
        }
    }
    check_dir_layout(dir, seen.keys())?;
    let mut skipped = 0;
    let mut todo = Vec::with_capacity(clips.len());
    for clip in clips {
        let path = record_path(dir, &clip);
        let fresh = match existing_record(&path)? {
            None => false,
            Some(r) => {
                check_made_with(&r, made_with, &path, None)?;
                r.ok && r.clip == clip.name() && r.source.is_some() && {
                    r.source == fingerprint(&clip.path)
                }
            }
        };
        if fresh {
            skipped += 1;
        } else {
            todo.push(clip);
        }
    }
    Ok(Plan {
        clips: todo,
        skipped,
        output: Output::Dir(dir.to_path_buf()),
        repair: Repair::Append,
    })
}

/// The record an earlier run left at `path`, `None` if there is none; anything else there (a
/// directory, a file that is not a record) is refused, so that nothing of the user's is
/// overwritten.
fn existing_record(path: &Path) -> Result<Option<RecordInfo>, BatchError> {
    let meta = match fs::symlink_metadata(path) {
        Ok(meta) => meta,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(BatchError::refused(path, io_reason(&e))),
    };
    let refuse = |what: &str| {
        BatchError::refused(
            path,
            format!("{what}, not a batch record (move it away or choose another --out-dir)"),
        )
    };
    if !meta.is_file() {
        return Err(refuse("is a directory or special file"));
    }
    if meta.len() > MAX_RECORD_BYTES {
        return Err(refuse("is longer than 16 MiB"));
    }
    let text = fs::read(path).map_err(|e| BatchError::refused(path, io_reason(&e)))?;
    std::str::from_utf8(&text)
        .ok()
        .and_then(|text| parse_record(text.trim_end()))
        .map(Some)
        .ok_or_else(|| refuse("holds something else"))
}

/// Before any work: `--out-dir` and the folders above it are not files, no record file may have
/// to be a directory too (`x.mp4.json` for clip `x.mp4` and `x.mp4.json/y.mp4.json` for a clip
/// below a folder `x.mp4.json`), and nothing between `--out-dir` and a record is a file already.
fn check_dir_layout<'a>(
    dir: &Path,
    records: impl Iterator<Item = &'a PathBuf>,
) -> Result<(), BatchError> {
    let is_file = |path: &Path| fs::metadata(path).is_ok_and(|m| !m.is_dir());
    if let Some(file) = dir.ancestors().find(|path| is_file(path)) {
        let reason = if file == dir {
            "is a file, not a folder for --out-dir".to_string()
        } else {
            format!(
                "is a file, but --out-dir {} must go below it",
                dir.display()
            )
        };
        return Err(BatchError::refused(file, reason));
    }
    let records: HashSet<&PathBuf> = records.collect();
    let mut checked: HashSet<PathBuf> = HashSet::new();
    for record in &records {
        // Every record is `dir` joined with the clip's relative path (record_path).
        let Ok(below) = record.strip_prefix(dir) else {
            continue;
        };
        // The folders from the record's own up to the one just below `dir`.
        for folder in below
            .ancestors()
            .skip(1)
            .filter(|f| !f.as_os_str().is_empty())
        {
            let parent = dir.join(folder);
            if !checked.insert(parent.clone()) {
                break;
            }
            if records.contains(&parent) {
                return Err(BatchError::refused(
                    &parent,
                    format!(
                        "would be both the record of a clip and the folder of {}; give them \
                         separate runs with different --out-dir",
                        record.display()
                    ),
                ));
            }
            if is_file(&parent) {
                return Err(BatchError::refused(
                    &parent,
                    format!("is a file, but {} must go below it", record.display()),
                ));
            }
        }
    }
    Ok(())
}

/// `DIR/<rel>.json`.
pub(super) fn record_path(dir: &Path, clip: &Clip) -> PathBuf {
    let mut name = clip.rel.as_os_str().to_os_string();
    name.push(".json");
    dir.join(name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::batch::inputs::expand;
    use crate::commands::batch::inputs::tests::{names, touch};
    use crate::error::ExitCode;

    fn record(clip: &str, ok: bool, source: Option<Source>) -> String {
        // Written out by hand: the keys in the order batch writes them.
        let clip = serde_json::to_string(clip).unwrap();
        let rest = if ok {
            let source = serde_json::to_string(&source).unwrap();
            format!(r#""objects":[],"source":{source}"#)
        } else {
            r#""error":{"stage":"decode","message":"m"}"#.to_string()
        };
        format!(r#"{{"schema_version":2,"clip":{clip},{rest}}}"#)
    }

    #[test]
    fn the_fingerprint_carries_the_modification_time_in_nanoseconds() {
        let tmp = tempfile::tempdir().unwrap();
        let clip = tmp.path().join("a.mp4");
        touch(&clip);
        let set = |offset: std::time::Duration, after: bool| {
            let time = if after {
                UNIX_EPOCH + offset
            } else {
                UNIX_EPOCH - offset
            };
            File::options()
                .write(true)
                .open(&clip)
                .unwrap()
                .set_modified(time)
                .unwrap();
            fingerprint(&clip).unwrap().mtime_ns
        };
        let later = std::time::Duration::from_nanos(1_700_000_000_123_456_789);
        assert_eq!(set(later, true), 1_700_000_000_123_456_789);
        // A file dated before 1970 counts back from the epoch.
        assert_eq!(
            set(std::time::Duration::from_secs(2), false),
            -2_000_000_000
        );
        // Same size, a newer time: the fingerprint differs, so a resume scores the clip again.
        let before = fingerprint(&clip).unwrap();
        let after = set(later + std::time::Duration::from_secs(1), true);
        assert_eq!(fingerprint(&clip).unwrap().size, before.size);
        assert_ne!(after, before.mtime_ns);
    }

    #[test]
    fn an_error_record_says_nothing_of_the_models_even_if_it_names_them() {
        let models = r#""models":{"importance":{"sha256":"ab"}},"threshold":0.5"#;
        let ok = format!(r#"{{"schema_version":2,"clip":"a.mp4","objects":[],{models}}}"#);
        let failed = format!(
            r#"{{"schema_version":2,"clip":"a.mp4","error":{{"stage":"decode","message":"m"}},{models}}}"#
        );
        assert!(parse_record(&ok).unwrap().made_with.is_some());
        let info = parse_record(&failed).unwrap();
        assert!(!info.ok);
        assert_eq!(info.made_with, None);
    }

    #[test]
    fn a_cut_off_last_line_may_be_as_long_as_the_longest_record() {
        let max = usize::try_from(MAX_RECORD_BYTES).unwrap();
        let mut text = RECORD_START.as_bytes().to_vec();
        text.resize(max, b'x');
        let e = parse_existing(&text[..]).unwrap();
        assert_eq!((e.partial_len, e.complete_len), (MAX_RECORD_BYTES, 0));
        text.push(b'x');
        let err = parse_existing(&text[..]).unwrap_err();
        assert!(err.contains("longer than 16 MiB"), "{err}");
    }

    #[test]
    fn an_output_that_cannot_be_opened_is_refused_not_created() {
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("notes.txt");
        fs::write(&file, "mine").unwrap();
        // Its parent is a file: not "no such file", so it must not be planned as a new output.
        let out = file.join("out.jsonl");
        let err = plan_lines(Vec::new(), &out, None).unwrap_err().to_string();
        assert!(err.to_lowercase().contains("not a directory"), "{err}");
        assert!(matches!(
            plan_lines(Vec::new(), &tmp.path().join("new.jsonl"), None)
                .unwrap()
                .repair,
            Repair::Create
        ));
        assert_eq!(fs::read_to_string(&file).unwrap(), "mine");
    }

    #[test]
    fn existing_output_drops_a_cut_off_last_line() {
        let src = Source {
            size: 3,
            mtime_ns: 7,
        };
        let a = record("a.mp4", true, Some(src));
        let b = record("b.mp4", false, None);
        let whole = format!("{a}\n{b}\n");
        for cut in [1, 10, a.len() - 1] {
            let text = format!("{whole}{}", &a[..cut]);
            let e = parse_existing(text.as_bytes()).unwrap();
            assert_eq!(e.lines.len(), 2);
            assert_eq!(e.complete_len, whole.len() as u64);
            assert_eq!(e.partial_len, cut as u64);
            assert_eq!(e.lines[0].info.source, Some(src));
            assert!(e.lines[0].info.ok && !e.lines[1].info.ok);
            let second = &e.lines[1];
            assert_eq!(
                (second.start, second.len),
                (a.len() as u64 + 1, b.len() as u64)
            );
        }
        let e = parse_existing(whole.as_bytes()).unwrap();
        assert_eq!((e.lines.len(), e.partial_len), (2, 0));
        assert_eq!(parse_existing(&b""[..]).unwrap(), ExistingLines::default());
    }

    #[test]
    fn foreign_files_are_refused() {
        assert!(parse_existing(&b"hello\n"[..]).is_err());
        assert!(parse_existing(&b"{\"a\":1}\n"[..]).is_err());
        // No newline at all, and not the start of a record: somebody's file, not a cut-off line.
        assert!(parse_existing(&b"\x7fELF\x02\x01"[..]).is_err());
        let ok = record("a.mp4", true, None);
        let err = parse_existing(format!("{ok}\nnot json\n{ok}\n").as_bytes()).unwrap_err();
        assert!(err.contains("line 2"), "{err}");
    }

    #[test]
    fn plan_keeps_fresh_records_and_retries_the_rest() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        for f in ["a.mp4", "b.mp4", "c.mp4", "d.mp4"] {
            touch(&root.join(f));
        }
        let clips = expand(&[root.to_path_buf()]).unwrap();
        let name = |f: &str| root.join(f).to_string_lossy().into_owned();
        let now = |f: &str| fingerprint(&root.join(f));
        let stale = Some(Source {
            size: 99,
            mtime_ns: 1,
        });
        let out = root.join("out.jsonl");
        let other = record("elsewhere.mp4", true, stale);
        let text = [
            record(&name("a.mp4"), true, now("a.mp4")), // fresh: skipped
            record(&name("b.mp4"), false, None),        // failed: retried
            record(&name("c.mp4"), true, stale),        // changed since: rescored
            other.clone(),                              // not part of this run: kept
            record(&name("a.mp4"), true, now("a.mp4")), // a duplicate: dropped
        ]
        .join("\n")
            + "\n";
        fs::write(&out, &text).unwrap();
        let p = plan(clips.clone(), &Output::Lines(out.clone()), None).unwrap();
        assert_eq!(p.skipped, 1);
        assert_eq!(names(&p.clips, root), ["b.mp4", "c.mp4", "d.mp4"]);
        let Repair::Rewrite(ranges) = &p.repair else {
            panic!("{:?}", p.repair)
        };
        let kept: Vec<&str> = ranges
            .iter()
            .map(|&(start, len)| &text[start as usize..(start + len) as usize])
            .collect();
        assert_eq!(
            kept,
            [record(&name("a.mp4"), true, now("a.mp4")).as_str(), &other]
        );
        // Planning reads only.
        assert_eq!(fs::read_to_string(&out).unwrap(), text);

        // Only a cut-off last line: truncated, nothing rewritten.
        let a = record(&name("a.mp4"), true, now("a.mp4"));
        fs::write(&out, format!("{a}\n{}", &a[..20])).unwrap();
        let p = plan(clips.clone(), &Output::Lines(out.clone()), None).unwrap();
        assert_eq!(p.repair, Repair::Truncate(a.len() as u64 + 1));
        assert_eq!(p.clips.len(), 3);

        // Nothing there yet.
        let p = plan(clips, &Output::Lines(root.join("new.jsonl")), None).unwrap();
        assert_eq!((p.repair, p.skipped, p.clips.len()), (Repair::Create, 0, 4));
    }

    #[test]
    fn out_dir_collisions_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        touch(&root.join("x/a.mp4"));
        touch(&root.join("y/a.mp4"));
        let clips = expand(&[root.join("x"), root.join("y")]).unwrap();
        let err = plan(clips, &Output::Dir(root.join("out")), None).unwrap_err();
        assert!(err.to_string().contains("both"), "{err}");
        assert_eq!(err.exit_code(), ExitCode::Usage);
    }

    #[test]
    fn out_dir_file_and_folder_clashes_are_refused_up_front() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        touch(&root.join("in/x.mp4"));
        touch(&root.join("in/x.mp4.json/y.mp4"));
        let clips = expand(&[root.join("in")]).unwrap();
        let out = root.join("out");
        let err = plan(clips, &Output::Dir(out.clone()), None).unwrap_err();
        assert!(
            err.to_string()
                .contains("out/x.mp4.json: would be both the record of a clip and the folder"),
            "{err}"
        );
        assert_eq!(err.exit_code(), ExitCode::Usage);
        // A file where a record's folder must go, and an --out-dir that is a file.
        touch(&root.join("in2/sub/a.mp4"));
        touch(&root.join("out2/sub"));
        let clips = expand(&[root.join("in2")]).unwrap();
        let err = plan(clips.clone(), &Output::Dir(root.join("out2")), None).unwrap_err();
        assert!(err.to_string().contains("out2/sub: is a file"), "{err}");
        let err = plan(clips.clone(), &Output::Dir(root.join("out2/sub")), None).unwrap_err();
        assert!(
            err.to_string()
                .contains("out2/sub: is a file, not a folder"),
            "{err}"
        );
        // An --out-dir below a file: refused before any work, naming the file.
        let err = plan(clips, &Output::Dir(root.join("out2/sub/deeper")), None).unwrap_err();
        assert!(
            err.to_string()
                .contains("out2/sub: is a file, but --out-dir"),
            "{err}"
        );
        assert_eq!(err.exit_code(), ExitCode::Usage);
    }

    /// `ROOT/in/a.mp4` and an empty `ROOT/out`.
    fn one_clip_and_an_out_dir(root: &Path) -> (Vec<Clip>, PathBuf) {
        touch(&root.join("in/a.mp4"));
        let out = root.join("out");
        fs::create_dir_all(&out).unwrap();
        (expand(&[root.join("in")]).unwrap(), out)
    }

    #[test]
    fn out_dir_files_that_are_not_records_are_refused_and_kept() {
        let tmp = tempfile::tempdir().unwrap();
        let (clips, out) = one_clip_and_an_out_dir(tmp.path());
        fs::write(out.join("a.mp4.json"), "my notes\n").unwrap();
        let err = plan(clips.clone(), &Output::Dir(out.clone()), None).unwrap_err();
        assert!(err.to_string().contains("not a batch record"), "{err}");
        assert_eq!(err.exit_code(), ExitCode::Usage);
        assert_eq!(
            fs::read_to_string(out.join("a.mp4.json")).unwrap(),
            "my notes\n"
        );
        // A record of the clip is resumed (rescored here: it has no source).
        fs::write(out.join("a.mp4.json"), record(&clips[0].name(), true, None)).unwrap();
        assert_eq!(plan(clips, &Output::Dir(out), None).unwrap().clips.len(), 1);
    }

    #[test]
    fn out_dir_records_are_resumed_only_while_their_clip_is_unchanged() {
        let tmp = tempfile::tempdir().unwrap();
        let (clips, out) = one_clip_and_an_out_dir(tmp.path());
        let now = fingerprint(&clips[0].path).unwrap();
        let stale = Source {
            size: now.size + 1,
            ..now
        };
        for (source, rescored) in [(now, 0), (stale, 1)] {
            let line = record(&clips[0].name(), true, Some(source));
            fs::write(out.join("a.mp4.json"), line).unwrap();
            let p = plan(clips.clone(), &Output::Dir(out.clone()), None).unwrap();
            assert_eq!((p.clips.len(), p.skipped), (rescored, 1 - rescored));
        }
    }

    #[test]
    fn out_dir_record_files_that_cannot_be_read_or_are_too_long_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("notes.txt");
        fs::write(&file, "mine").unwrap();
        let err = existing_record(&file.join("a.mp4.json")).unwrap_err();
        assert!(
            err.to_string().to_lowercase().contains("not a directory"),
            "{err}"
        );
        let long = tmp.path().join("long.json");
        let max = usize::try_from(MAX_RECORD_BYTES).unwrap();
        fs::write(&long, vec![b' '; max]).unwrap();
        let err = existing_record(&long).unwrap_err().to_string();
        assert!(err.contains("holds something else"), "{err}");
        fs::write(&long, vec![b' '; max + 1]).unwrap();
        let err = existing_record(&long).unwrap_err().to_string();
        assert!(err.contains("longer than 16 MiB"), "{err}");
    }

    #[test]
    fn records_of_other_models_or_thresholds_are_not_resumed() {
        let models = |sha: &str| {
            serde_json::json!({
                "importance": {"path": "a/i.onnx", "sha256": sha, "trained": true,
                               "backend": "ort", "precision": "fp32"},
                "detector": {"proposals": "p.json"}
            })
        };
        let line = |sha: &str, threshold: f64| {
            format!(
                r#"{{"schema_version":2,"clip":"c.mp4","models":{},"threshold":{threshold},"objects":[]}}"#,
                models(sha)
            )
        };
        let made = parse_record(&line("aaaa", 0.5)).unwrap().made_with.unwrap();
        // The models' paths do not matter, their content does.
        let mut moved = models("aaaa");
        moved["importance"]["path"] = "elsewhere/i.onnx".into();
        assert_eq!(MadeWith::new(moved, 0.5), made);
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        touch(&root.join("c.mp4"));
        let clips = expand(&[root.join("c.mp4")]).unwrap();
        let out = root.join("r.jsonl");
        let name = clips[0].name();
        let record = line("aaaa", 0.5).replace("c.mp4", &name);
        let error = format!(
            r#"{{"schema_version":2,"clip":"{name}","error":{{"stage":"decode","message":"m"}}}}"#
        );
        fs::write(&out, format!("{error}\n{record}\n")).unwrap();
        let output = Output::Lines(out.clone());
        assert!(plan(clips.clone(), &output, Some(&made)).is_ok());
        for (other, says) in [
            (
                MadeWith::new(models("bbbb"), 0.5),
                "importance sha256 aaaa (this run: bbbb)",
            ),
            (
                MadeWith::new(models("aaaa"), 0.7),
                "threshold 0.5 (this run: 0.7)",
            ),
        ] {
            let err = plan(clips.clone(), &output, Some(&other)).unwrap_err();
            assert_eq!(err.exit_code(), ExitCode::Usage);
            let text = err.to_string();
            assert!(text.contains("line 2 ("), "{text}");
            assert!(text.contains(says), "{text}");
        }
        // The same for --out-dir records.
        let dir = root.join("out");
        let at = record_path(&dir, &clips[0]);
        fs::create_dir_all(at.parent().unwrap()).unwrap();
        fs::write(at, &record).unwrap();
        let other = MadeWith::new(models("bbbb"), 0.5);
        assert!(plan(clips.clone(), &Output::Dir(dir.clone()), Some(&made)).is_ok());
        assert!(plan(clips, &Output::Dir(dir), Some(&other)).is_err());
    }

    #[test]
    fn over_long_lines_are_not_read_whole() {
        let long = vec![b'x'; usize::try_from(MAX_RECORD_BYTES).unwrap() + 10];
        let err = parse_existing(&long[..]).unwrap_err();
        assert!(err.contains("longer than 16 MiB"), "{err}");
    }

    #[test]
    fn devices_and_fifos_are_not_outputs_to_resume() {
        let err = check_lines_target(Path::new("/dev/null")).unwrap_err();
        assert!(err.to_string().contains("not a regular file"), "{err}");
        assert_eq!(err.exit_code(), ExitCode::Usage);
        let tmp = tempfile::tempdir().unwrap();
        assert!(check_lines_target(tmp.path()).is_err());
        assert!(check_lines_target(&tmp.path().join("new.jsonl")).is_ok());
        assert_eq!(Output::lines("-".into()), Output::Stdout);
        assert_eq!(Output::lines("a".into()), Output::Lines("a".into()));
    }
}
