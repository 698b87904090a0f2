//! `importance-cli batch`: many clips, one set of sessions.
//!
//! The steps, each usable on its own:
//! 1. [`expand`] turns INPUTs (clips, directories, globs, list files) into [`Clip`]s, natural
//!    order, no duplicates; [`Shard::contains`] keeps a deterministic 1/N of them.
//! 2. [`plan`] reads what an earlier run left in the output (read only) and decides which clips
//!    still need scoring, and how the output has to be repaired first.
//! 3. [`run`] repairs the output, then `jobs` decode workers prepare clips ahead of the single
//!    inference thread (the caller's [`Scorer`]) through a bounded channel; a record is written
//!    for each clip, in input order, each line with one `write_all` so that a crash leaves only
//!    whole lines (and at most one partial last line, which the next [`plan`] drops).
//!
//! Resume key: a successful record carries `"source": {"size", "mtime_ns"}` of the clip
//! (README "Batch scoring"); a clip is skipped when a successful record with the same `clip`
//! path, size and mtime exists. Error records are always retried.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::panic::{self, AssertUnwindSafe};
use std::path::{Component, Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering as AtomicOrdering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Condvar, Mutex};
use std::thread;
use std::time::{Duration, Instant, UNIX_EPOCH};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::error::{Error, ExitCode};
use crate::output::{ErrorRecord, Report};
use crate::pipeline::{Prepared, Scorer};
use crate::video::{natural_cmp, Target};

/// Extensions (lower case) of the video files a directory walk picks up.
pub const VIDEO_EXTENSIONS: [&str; 5] = ["mp4", "mkv", "mov", "avi", "webm"];
/// Extensions of frame images; a directory with some and no videos is one clip.
const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];
/// Extensions of text files that list clips, one per line.
pub const LIST_EXTENSIONS: [&str; 3] = ["txt", "lst", "list"];

/// Errors of a batch as a whole (a clip's own failure is a record, not one of these).
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    /// An INPUT that cannot be used (missing, unreadable, a glob matching nothing).
    #[error("input: {}: {reason}", path.display())]
    Input { path: PathBuf, reason: String },
    /// The inputs hold no clip at all.
    #[error(
        "input: no clips found in {0} (looked for .mp4 .mkv .mov .avi .webm files and \
         directories of .png/.jpg frames)"
    )]
    NoClips(String),
    /// The existing output cannot be resumed; nothing was changed.
    #[error("output: {}: {reason}", path.display())]
    Refused { path: PathBuf, reason: String },
    /// Writing the output failed.
    #[error("output: {}: {reason}", path.display())]
    Output { path: PathBuf, reason: String },
    /// Loading the models (before any clip).
    #[error(transparent)]
    Scorer(#[from] Error),
}

impl BatchError {
    pub fn exit_code(&self) -> ExitCode {
        match self {
            BatchError::Input { .. } | BatchError::NoClips(_) | BatchError::Refused { .. } => {
                ExitCode::Usage
            }
            BatchError::Output { .. } => ExitCode::Failure,
            BatchError::Scorer(e) => e.exit_code(),
        }
    }

    fn input(path: &Path, reason: impl fmt::Display) -> Self {
        BatchError::Input {
            path: path.to_path_buf(),
            reason: reason.to_string(),
        }
    }

    fn refused(path: &Path, reason: impl fmt::Display) -> Self {
        BatchError::Refused {
            path: path.to_path_buf(),
            reason: reason.to_string(),
        }
    }

    fn output(path: &Path, reason: impl fmt::Display) -> Self {
        BatchError::Output {
            path: path.to_path_buf(),
            reason: reason.to_string(),
        }
    }
}

// --- inputs -----------------------------------------------------------------------------------

/// One clip of a batch.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Clip {
    /// The path as given, lexically normalised (no `.` components, no trailing `/`); records
    /// name the clip by it, sharding hashes it.
    pub path: PathBuf,
    /// Where `--out-dir` puts its record (plus `.json`): the path below the INPUT directory the
    /// clip was found in; for a clip named directly, in a list or by a glob, its path without
    /// a root or `..`.
    pub rel: PathBuf,
}

impl Clip {
    fn named(path: &Path) -> Clip {
        let path = normalise(path);
        let rel = path
            .components()
            .filter(|c| matches!(c, Component::Normal(_)))
            .collect();
        Clip { path, rel }
    }

    /// The `clip` field of its records.
    pub fn name(&self) -> String {
        self.path.to_string_lossy().into_owned()
    }
}

/// Expand INPUTs into clips, in natural order of their paths, each once.
///
/// An INPUT (and each path a glob matches) is a directory (walked recursively: video files by
/// extension, and directories of frame images without videos, dot-files skipped), a list
/// (`.txt`/`.lst`/`.list`, or `-` for stdin: one path per line, relative to the current
/// directory; blank lines and `#` comments skipped; entries are clips or directories), or else a
/// clip. An INPUT that does not exist and holds `*`, `?` or `[` is a glob.
pub fn expand(inputs: &[PathBuf]) -> Result<Vec<Clip>, BatchError> {
    let mut clips = Vec::new();
    let mut walked = HashSet::new();
    for input in inputs {
        let text = input.to_string_lossy();
        if text == "-" {
            let mut list = String::new();
            io::stdin()
                .read_to_string(&mut list)
                .map_err(|e| BatchError::input(input, format!("cannot read stdin: {e}")))?;
            add_list(&list, &mut clips, &mut walked)?;
        } else if !input.exists() && text.contains(['*', '?', '[']) {
            // As a shell expands it: `*` does not match a leading dot.
            let shell_like = glob::MatchOptions {
                require_literal_leading_dot: true,
                ..glob::MatchOptions::new()
            };
            let matches =
                glob::glob_with(&text, shell_like).map_err(|e| BatchError::input(input, e))?;
            let mut any = false;
            for m in matches {
                let path = m.map_err(|e| BatchError::input(input, e))?;
                add_input(&path, &mut clips, &mut walked)?;
                any = true;
            }
            if !any {
                return Err(BatchError::input(input, "no file matches this pattern"));
            }
        } else {
            add_input(input, &mut clips, &mut walked)?;
        }
    }
    if clips.is_empty() {
        let names: Vec<_> = inputs.iter().map(|p| p.to_string_lossy()).collect();
        return Err(BatchError::NoClips(names.join(" ")));
    }
    // Stable: of two spellings of one clip, the first given keeps its `rel`.
    clips.sort_by(|a, b| natural_path_cmp(&a.path, &b.path));
    clips.dedup_by(|later, first| later.path == first.path);
    Ok(clips)
}

fn add_input(
    path: &Path,
    clips: &mut Vec<Clip>,
    walked: &mut HashSet<PathBuf>,
) -> Result<(), BatchError> {
    let meta = fs::metadata(path).map_err(|e| BatchError::input(path, io_reason(&e)))?;
    if meta.is_dir() {
        walk(path, path, clips, walked)
    } else if has_extension(path, &LIST_EXTENSIONS) {
        let list = fs::read_to_string(path).map_err(|e| BatchError::input(path, io_reason(&e)))?;
        add_list(&list, clips, walked)
    } else {
        clips.push(Clip::named(path));
        Ok(())
    }
}

/// Entries of a list: directories are walked; anything else is a clip, even a missing one
/// (it becomes an error record, like any clip that cannot be read).
fn add_list(
    list: &str,
    clips: &mut Vec<Clip>,
    walked: &mut HashSet<PathBuf>,
) -> Result<(), BatchError> {
    for line in list.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let path = Path::new(line);
        if path.is_dir() {
            walk(path, path, clips, walked)?;
        } else {
            clips.push(Clip::named(path));
        }
    }
    Ok(())
}

/// Walk `dir` (below INPUT directory `root`): a frame directory is one clip, otherwise its
/// videos are clips and its subdirectories are walked.
fn walk(
    root: &Path,
    dir: &Path,
    clips: &mut Vec<Clip>,
    walked: &mut HashSet<PathBuf>,
) -> Result<(), BatchError> {
    // Symbolic links are followed; the canonical path keeps a link loop from walking forever.
    let canonical = fs::canonicalize(dir).map_err(|e| BatchError::input(dir, io_reason(&e)))?;
    if !walked.insert(canonical) {
        return Ok(());
    }
    let entries = fs::read_dir(dir).map_err(|e| BatchError::input(dir, io_reason(&e)))?;
    let (mut videos, mut subdirs, mut images) = (Vec::new(), Vec::new(), 0usize);
    for entry in entries {
        let entry = entry.map_err(|e| BatchError::input(dir, io_reason(&e)))?;
        if entry.file_name().to_string_lossy().starts_with('.') {
            continue;
        }
        let path = entry.path();
        // A dangling link or a file gone since the listing is simply not a clip.
        let Ok(meta) = fs::metadata(&path) else {
            continue;
        };
        if meta.is_dir() {
            subdirs.push(path);
        } else if has_extension(&path, &VIDEO_EXTENSIONS) {
            videos.push(path);
        } else if has_extension(&path, &IMAGE_EXTENSIONS) {
            images += 1;
        }
    }
    let below_root = |p: &Path| -> PathBuf {
        let normal = normalise(p);
        match normal.strip_prefix(normalise(root)) {
            Ok(rel) if !rel.as_os_str().is_empty() => rel.to_path_buf(),
            // The INPUT itself is the clip: name its file by the directory's own name.
            _ => Clip::named(p)
                .rel
                .file_name()
                .map_or_else(|| PathBuf::from("clip"), PathBuf::from),
        }
    };
    if videos.is_empty() && images > 0 {
        clips.push(Clip {
            rel: below_root(dir),
            path: normalise(dir),
        });
        return Ok(());
    }
    for video in videos {
        clips.push(Clip {
            rel: below_root(&video),
            path: normalise(&video),
        });
    }
    for sub in subdirs {
        walk(root, &sub, clips, walked)?;
    }
    Ok(())
}

fn has_extension(path: &Path, extensions: &[&str]) -> bool {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .is_some_and(|e| extensions.contains(&e.as_str()))
}

/// Drop `.` components and trailing separators: `./a//b/` is `a/b`.
pub fn normalise(path: &Path) -> PathBuf {
    let p: PathBuf = path
        .components()
        .filter(|c| !matches!(c, Component::CurDir))
        .collect();
    if p.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        p
    }
}

fn io_reason(e: &io::Error) -> String {
    match e.kind() {
        io::ErrorKind::NotFound => "no such file or directory".into(),
        io::ErrorKind::PermissionDenied => "permission denied".into(),
        _ => e.to_string(),
    }
}

/// Natural order of paths, component by component (`a/x` before `a-b/x`, `c2` before `c10`).
pub fn natural_path_cmp(a: &Path, b: &Path) -> std::cmp::Ordering {
    let mut x = a.components();
    let mut y = b.components();
    loop {
        match (x.next(), y.next()) {
            (None, None) => return a.cmp(b),
            (None, Some(_)) => return std::cmp::Ordering::Less,
            (Some(_), None) => return std::cmp::Ordering::Greater,
            (Some(cx), Some(cy)) => {
                let ord = natural_cmp(
                    &cx.as_os_str().to_string_lossy(),
                    &cy.as_os_str().to_string_lossy(),
                );
                if ord != std::cmp::Ordering::Equal {
                    return ord;
                }
            }
        }
    }
}

// --- sharding ---------------------------------------------------------------------------------

/// `--shard K/N`: the clips whose path hashes to K modulo N.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Shard, String> {
        let usage = || format!("`{s}` is not K/N with 0 <= K < N (e.g. 0/4)");
        let (k, n) = s.split_once('/').ok_or_else(usage)?;
        let index: u64 = k.trim().parse().map_err(|_| usage())?;
        let count: u64 = n.trim().parse().map_err(|_| usage())?;
        if count == 0 || index >= count {
            return Err(usage());
        }
        Ok(Shard { index, count })
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl Shard {
    /// Whether the clip at (normalised) `path` belongs to this shard. The hash is FNV-1a of the
    /// path's bytes: fixed by its definition, so every machine and release agrees on it (std's
    /// `DefaultHasher` may change between Rust releases).
    pub fn contains(&self, path: &Path) -> bool {
        fnv1a64(path.as_os_str().as_encoded_bytes()) % self.count == self.index
    }
}

/// 64-bit FNV-1a.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

// --- records and resume -----------------------------------------------------------------------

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

fn mtime_ns(meta: &fs::Metadata) -> Option<i64> {
    let t = meta.modified().ok()?;
    match t.duration_since(UNIX_EPOCH) {
        Ok(d) => i64::try_from(d.as_nanos()).ok(),
        Err(before) => i64::try_from(before.duration().as_nanos()).ok().map(|n| -n),
    }
}

/// A scored clip as batch writes it: `score`'s object plus `source`.
#[derive(Serialize)]
struct ScoredRecord<'a> {
    #[serde(flatten)]
    report: &'a Report,
    source: Option<Source>,
}

/// What a batch record says, as far as resuming cares.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordInfo {
    pub clip: String,
    pub ok: bool,
    pub source: Option<Source>,
}

/// A record line of an earlier run, parsed for resuming; `None` if it is not one.
pub fn parse_record(line: &str) -> Option<RecordInfo> {
    #[derive(Deserialize)]
    struct Line {
        schema_version: u32,
        clip: String,
        error: Option<serde_json::Value>,
        source: Option<Source>,
    }
    let line: Line = serde_json::from_str(line).ok()?;
    (line.schema_version == crate::output::SCHEMA_VERSION).then_some(RecordInfo {
        clip: line.clip,
        ok: line.error.is_none(),
        source: line.source,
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
const RECORD_START: &str = "{\"schema_version\":";

/// Read an output left by an earlier run, line by line; refuses anything that is not a batch
/// output, so that a wrong `--out` never truncates somebody's file.
pub fn parse_existing(mut reader: impl io::BufRead) -> Result<ExistingLines, String> {
    let mut existing = ExistingLines::default();
    let mut buf = Vec::new();
    let mut offset = 0u64;
    for n in 1.. {
        buf.clear();
        let read = reader
            .read_until(b'\n', &mut buf)
            .map_err(|e| io_reason(&e))?;
        if read == 0 {
            break;
        }
        if buf.last() != Some(&b'\n') {
            // Cut off mid-write: dropped, but only if it is the start of one of our records.
            let k = buf.len().min(RECORD_START.len());
            if buf[..k] != RECORD_START.as_bytes()[..k] {
                return Err(format!(
                    "line {n} is not a batch record (move the file away or choose another --out)"
                ));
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
                .ok_or_else(|| {
                    format!(
                        "line {n} is not a batch record (move the file away or choose another \
                         --out)"
                    )
                })?;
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

/// Write the lines of `path` at `ranges` (start, length), in that order, to a temporary file,
/// then rename it over `path`: readers see the old file or the new one, never a mix.
fn rewrite_lines(path: &Path, ranges: &[(u64, u64)]) -> io::Result<()> {
    use std::io::{Seek, SeekFrom};
    let mut old = File::open(path)?;
    let temp = temp_path(path);
    let mut new = io::BufWriter::new(File::create(&temp)?);
    let mut buf = Vec::new();
    for &(start, len) in ranges {
        old.seek(SeekFrom::Start(start))?;
        buf.resize(usize::try_from(len).map_err(io::Error::other)?, 0);
        old.read_exact(&mut buf)?;
        new.write_all(&buf)?;
        new.write_all(b"\n")?;
    }
    let new = new.into_inner().map_err(|e| e.into_error())?;
    new.sync_all()?;
    drop(new);
    fs::rename(&temp, path)
}

/// Where records go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Output {
    /// `--out FILE`: one JSON line per clip.
    Lines(PathBuf),
    /// `--out-dir DIR`: `DIR/<rel>.json` per clip.
    Dir(PathBuf),
}

/// What has to happen to an existing `--out` file before new records are appended.
#[derive(Debug, Clone, PartialEq)]
enum Repair {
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
    output: Output,
    repair: Repair,
}

/// Compare `clips` with what `output` already holds. Reads only: nothing is changed until
/// [`run`].
pub fn plan(clips: Vec<Clip>, output: &Output) -> Result<Plan, BatchError> {
    match output {
        Output::Lines(path) => plan_lines(clips, path),
        Output::Dir(dir) => plan_dir(clips, dir),
    }
}

fn plan_lines(clips: Vec<Clip>, path: &Path) -> Result<Plan, BatchError> {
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
    for line in &existing.lines {
        let info = &line.info;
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

fn plan_dir(clips: Vec<Clip>, dir: &Path) -> Result<Plan, BatchError> {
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
    let mut skipped = 0;
    let mut todo = Vec::with_capacity(clips.len());
    for clip in clips {
        let fresh = fs::read_to_string(record_path(dir, &clip))
            .ok()
            .and_then(|text| parse_record(text.trim_end()))
            .is_some_and(|r| {
                r.ok && r.clip == clip.name() && r.source.is_some() && {
                    r.source == fingerprint(&clip.path)
                }
            });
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

/// `DIR/<rel>.json`.
fn record_path(dir: &Path, clip: &Clip) -> PathBuf {
    let mut name = clip.rel.as_os_str().to_os_string();
    name.push(".json");
    dir.join(name)
}

/// A sibling of `path` to write before renaming over it: `.<name>.partial`.
fn temp_path(path: &Path) -> PathBuf {
    let mut name = std::ffi::OsString::from(".");
    name.push(path.file_name().unwrap_or_default());
    name.push(".partial");
    path.with_file_name(name)
}

/// Write `text` to a temporary sibling of `path`, then rename it over `path`, so that the file
/// is whole or absent. (Not synced: this is about crashes of the process, not of the machine.)
fn replace_file(path: &Path, text: &[u8]) -> io::Result<()> {
    let temp = temp_path(path);
    fs::write(&temp, text)?;
    fs::rename(&temp, path)
}

fn create_parent(path: &Path) -> io::Result<()> {
    match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => fs::create_dir_all(parent),
        _ => Ok(()),
    }
}

enum Sink {
    Lines { path: PathBuf, file: File },
    Dir(PathBuf),
}

impl Sink {
    /// Repair the output as planned and open it for appending.
    fn open(output: &Output, repair: &Repair) -> Result<Sink, BatchError> {
        match output {
            Output::Dir(dir) => {
                fs::create_dir_all(dir).map_err(|e| BatchError::output(dir, io_reason(&e)))?;
                Ok(Sink::Dir(dir.clone()))
            }
            Output::Lines(path) => {
                let fail = |e: io::Error| BatchError::output(path, io_reason(&e));
                create_parent(path).map_err(fail)?;
                match repair {
                    Repair::Create | Repair::Append => {}
                    Repair::Truncate(len) => {
                        OpenOptions::new()
                            .write(true)
                            .open(path)
                            .and_then(|f| f.set_len(*len))
                            .map_err(fail)?;
                    }
                    Repair::Rewrite(ranges) => rewrite_lines(path, ranges).map_err(fail)?,
                }
                let file = OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(path)
                    .map_err(fail)?;
                Ok(Sink::Lines {
                    path: path.clone(),
                    file,
                })
            }
        }
    }

    /// One record, whole: a single `write_all` of the line and its `\n` on an unbuffered file
    /// (so it reaches the OS at once), or a whole file renamed into place.
    fn write(&mut self, clip: &Clip, mut line: String) -> Result<(), BatchError> {
        line.push('\n');
        match self {
            Sink::Lines { path, file } => file
                .write_all(line.as_bytes())
                .map_err(|e| BatchError::output(path, io_reason(&e))),
            Sink::Dir(dir) => {
                let path = record_path(dir, clip);
                create_parent(&path)
                    .and_then(|()| replace_file(&path, line.as_bytes()))
                    .map_err(|e| BatchError::output(&path, io_reason(&e)))
            }
        }
    }
}

// --- the run ----------------------------------------------------------------------------------

/// How to run a batch.
#[derive(Debug, Clone)]
pub struct Options {
    /// Decode workers (at least 1).
    pub jobs: usize,
    /// The window of each clip.
    pub target: Target,
    /// Stop after the first failed clip.
    pub fail_fast: bool,
    /// Set (by a Ctrl-C handler) to stop after the clip being scored.
    pub cancel: Arc<AtomicBool>,
}

/// What a batch did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Summary {
    pub scored: usize,
    pub failed: usize,
    pub skipped: usize,
    /// Clips not reached (Ctrl-C or `--fail-fast`).
    pub left: usize,
    pub interrupted: bool,
    pub elapsed: Duration,
}

impl Summary {
    /// 130 after Ctrl-C, 1 if any clip failed, else 0 (see [`merge`]).
    pub fn exit_code(&self) -> ExitCode {
        let run = if self.interrupted {
            ExitCode::Interrupted
        } else {
            ExitCode::Success
        };
        let clips = if self.failed > 0 {
            ExitCode::Failure
        } else {
            ExitCode::Success
        };
        merge(run, clips)
    }

    /// `12 scored, 1 failed, 3 skipped in 4.2 s`, plus what was not reached.
    pub fn line(&self) -> String {
        let mut s = format!(
            "{} scored, {} failed, {} skipped in {:.1} s",
            self.scored,
            self.failed,
            self.skipped,
            self.elapsed.as_secs_f64()
        );
        if self.left > 0 {
            s.push_str(&format!(", {} not reached", self.left));
        }
        if self.interrupted {
            s.push_str(" (interrupted)");
        }
        s
    }
}

/// Merge two outcomes into the batch's exit code: an interruption wins (130), then any failure
/// (1: a clip's own code, e.g. 3 for bad input, is reported in its record, not here), else 0.
pub fn merge(a: ExitCode, b: ExitCode) -> ExitCode {
    match (a, b) {
        (ExitCode::Interrupted, _) | (_, ExitCode::Interrupted) => ExitCode::Interrupted,
        (ExitCode::Success, ExitCode::Success) => ExitCode::Success,
        _ => ExitCode::Failure,
    }
}

/// Told about progress (the binary draws a bar with it).
pub trait Observer {
    /// Once, before the first clip.
    fn start(&mut self, _to_score: usize, _skipped: usize) {}
    /// After each clip's record is written; `error` is `None` when it was scored.
    fn done(&mut self, _clip: &Clip, _error: Option<&Error>) {}
    /// Once, at the end.
    fn finish(&mut self, _summary: &Summary) {}
}

/// An observer that sees nothing.
pub struct Silent;
impl Observer for Silent {}

/// Worker-side bookkeeping: the next clip to decode and how far inference has got, so that
/// decoding stays at most `ahead` clips in front (memory does not grow with the clip count).
struct Gate {
    next: usize,
    consumed: usize,
    stop: bool,
}

type Item = (usize, Option<Source>, Result<Prepared, Error>);

/// Score every clip of `plan` with `scorer`, writing a record for each; see the module docs.
pub fn run(
    scorer: &mut Scorer,
    mut plan: Plan,
    options: &Options,
    observer: &mut dyn Observer,
) -> Result<Summary, BatchError> {
    let started = Instant::now();
    let mut sink = Sink::open(&plan.output, &plan.repair)?;
    let total = plan.clips.len();
    let clips = Arc::new(std::mem::take(&mut plan.clips));
    let mut summary = Summary {
        skipped: plan.skipped,
        ..Summary::default()
    };
    observer.start(total, plan.skipped);

    let jobs = options.jobs.max(1);
    let ahead = 2 * jobs;
    let gate = Arc::new((
        Mutex::new(Gate {
            next: 0,
            consumed: 0,
            stop: false,
        }),
        Condvar::new(),
    ));
    let (tx, rx) = mpsc::sync_channel::<Item>(ahead);
    for _ in 0..jobs.min(total) {
        let (clips, gate, tx) = (Arc::clone(&clips), Arc::clone(&gate), tx.clone());
        let preparer = scorer.preparer();
        let target = options.target;
        // Detached: after Ctrl-C the run returns without waiting for a long decode to end.
        thread::spawn(move || loop {
            let Some(i) = take(&gate, total, ahead) else {
                return;
            };
            let clip = &clips[i];
            let source = fingerprint(&clip.path);
            let prepared =
                panic::catch_unwind(AssertUnwindSafe(|| preparer.prepare(&clip.path, target)))
                    .unwrap_or_else(|p| {
                        Err(Error::Internal(format!(
                            "decode panicked: {}",
                            panic_text(&p)
                        )))
                    });
            if tx.send((i, source, prepared)).is_err() {
                return;
            }
        });
    }
    drop(tx);

    let stop_workers = || {
        let (lock, cv) = &*gate;
        if let Ok(mut g) = lock.lock() {
            g.stop = true;
        }
        cv.notify_all();
    };
    let mut pending: BTreeMap<usize, (Option<Source>, Result<Prepared, Error>)> = BTreeMap::new();
    let mut result = Ok(());
    let mut i = 0;
    'clips: while i < total {
        if options.cancel.load(AtomicOrdering::SeqCst) {
            summary.interrupted = true;
            break;
        }
        // Wait for clip i; later ones that arrive first wait in `pending` (at most `ahead`).
        let (source, prepared) = loop {
            if let Some(item) = pending.remove(&i) {
                break item;
            }
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok((j, source, prepared)) => {
                    pending.insert(j, (source, prepared));
                }
                Err(RecvTimeoutError::Timeout) => {
                    if options.cancel.load(AtomicOrdering::SeqCst) {
                        summary.interrupted = true;
                        break 'clips;
                    }
                }
                // Every worker gone without sending clip i: only a bug gets here.
                Err(RecvTimeoutError::Disconnected) => {
                    break (
                        None,
                        Err(Error::Internal("the decode workers stopped".into())),
                    )
                }
            }
        };
        {
            let (lock, cv) = &*gate;
            if let Ok(mut g) = lock.lock() {
                g.consumed = i + 1;
            }
            cv.notify_all();
        }
        let clip = &clips[i];
        let report = prepared.and_then(|p| {
            panic::catch_unwind(AssertUnwindSafe(|| scorer.score_prepared(p))).unwrap_or_else(|p| {
                Err(Error::Internal(format!(
                    "inference panicked: {}",
                    panic_text(&p)
                )))
            })
        });
        let line = match &report {
            Ok(report) => serde_json::to_string(&ScoredRecord { report, source }),
            Err(e) => serde_json::to_string(&ErrorRecord::new(clip.name(), e)),
        };
        let written = line
            .map_err(|e| BatchError::output(Path::new("<json>"), e))
            .and_then(|line| sink.write(clip, line));
        if let Err(e) = written {
            result = Err(e);
            break;
        }
        i += 1;
        let error = report.as_ref().err();
        if error.is_some() {
            summary.failed += 1;
        } else {
            summary.scored += 1;
        }
        observer.done(clip, error);
        if error.is_some() && options.fail_fast {
            break;
        }
    }
    stop_workers();
    drop(sink);
    summary.left = total - summary.scored - summary.failed;
    // A resumed file holds the old records first and the new ones after them: once every
    // clip has its record, put the file back in natural order of the clips.
    if result.is_ok() && summary.left == 0 && !matches!(plan.repair, Repair::Create) {
        if let Output::Lines(path) = &plan.output {
            result = sort_lines(path);
        }
    }
    summary.elapsed = started.elapsed();
    observer.finish(&summary);
    result.map(|()| summary)
}

/// Rewrite `path` (temporary file, then rename) with its records in natural order of their
/// clips, if they are not already.
fn sort_lines(path: &Path) -> Result<(), BatchError> {
    let fail = |e: io::Error| BatchError::output(path, io_reason(&e));
    let file = File::open(path).map_err(fail)?;
    let existing = parse_existing(io::BufReader::new(file))
        .map_err(|reason| BatchError::output(path, reason))?;
    let mut lines = existing.lines;
    let order = |a: &ExistingLine, b: &ExistingLine| {
        natural_path_cmp(Path::new(&a.info.clip), Path::new(&b.info.clip))
    };
    if lines.windows(2).all(|w| order(&w[0], &w[1]).is_le()) {
        return Ok(());
    }
    lines.sort_by(order);
    let ranges: Vec<(u64, u64)> = lines.iter().map(|l| (l.start, l.len)).collect();
    rewrite_lines(path, &ranges).map_err(fail)
}

/// The next clip index for a worker, once it is at most `ahead` in front of inference; `None`
/// when there is nothing left or the run stopped.
fn take(gate: &(Mutex<Gate>, Condvar), total: usize, ahead: usize) -> Option<usize> {
    let (lock, cv) = gate;
    let mut g = lock.lock().ok()?;
    loop {
        if g.stop || g.next >= total {
            return None;
        }
        if g.next < g.consumed + ahead {
            g.next += 1;
            return Some(g.next - 1);
        }
        g = cv.wait(g).ok()?;
    }
}

fn panic_text(payload: &Box<dyn std::any::Any + Send>) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown cause".into())
}

// --- progress ---------------------------------------------------------------------------------

/// The binary's observer: an indicatif bar on stderr (only when it is a terminal) and a line
/// per failed clip, both silenced by `quiet`.
pub struct Progress {
    bar: Option<ProgressBar>,
    quiet: bool,
    failed: usize,
}

impl Progress {
    pub fn new(terminal: bool, quiet: bool) -> Progress {
        Progress {
            bar: (terminal && !quiet).then(ProgressBar::hidden),
            quiet,
            failed: 0,
        }
    }

    fn say(&self, line: &str) {
        if self.quiet {
            return;
        }
        match &self.bar {
            Some(bar) => bar.println(line),
            None => eprintln!("{line}"),
        }
    }
}

impl Observer for Progress {
    fn start(&mut self, to_score: usize, _skipped: usize) {
        if let Some(bar) = &self.bar {
            bar.set_length(to_score as u64);
            let style = ProgressStyle::with_template(
                "{elapsed:>4} [{bar:30}] {pos}/{len} clips, {per_sec}, ETA {eta}{msg}",
            )
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| ProgressStyle::default_bar());
            bar.set_style(style);
            bar.set_draw_target(ProgressDrawTarget::stderr());
        }
    }

    fn done(&mut self, _clip: &Clip, error: Option<&Error>) {
        if let Some(e) = error {
            self.failed += 1;
            self.say(&format!(
                "importance-cli: {}",
                e.to_string().replace('\n', " ")
            ));
        }
        if let Some(bar) = &self.bar {
            if self.failed > 0 {
                bar.set_message(format!(", {} failed", self.failed));
            }
            bar.inc(1);
        }
    }

    fn finish(&mut self, summary: &Summary) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
        self.say(&format!("importance-cli: batch: {}", summary.line()));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cmp::Ordering;

    fn touch(path: &Path) {
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        fs::write(path, b"x").unwrap();
    }

    fn names(clips: &[Clip], root: &Path) -> Vec<String> {
        clips
            .iter()
            .map(|c| {
                let p = c.path.strip_prefix(root).unwrap_or(&c.path);
                p.to_string_lossy().into_owned()
            })
            .collect()
    }

    #[test]
    fn fnv1a64_matches_the_reference_vectors() {
        // From the FNV reference test suite (draft-eastlake-fnv).
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn shards_partition_the_clips() {
        let paths: Vec<PathBuf> = (0..300).map(|i| format!("d/clip{i}.mp4").into()).collect();
        let shards: Vec<Shard> = (0..3).map(|k| format!("{k}/3").parse().unwrap()).collect();
        let mut sizes = [0; 3];
        for p in &paths {
            let owners: Vec<usize> = (0..3).filter(|&k| shards[k].contains(p)).collect();
            assert_eq!(owners.len(), 1, "{p:?} is in shards {owners:?}");
            sizes[owners[0]] += 1;
        }
        // A hash, so not exactly even; but no shard is starved.
        assert!(sizes.iter().all(|&n| n > 60), "{sizes:?}");
        // Stable: fixed by FNV-1a of the bytes, not by this process or this Rust release.
        let owner = (0..3).find(|&k| shards[k].contains(&paths[0])).unwrap();
        assert_eq!(fnv1a64(b"d/clip0.mp4") % 3, owner as u64);
        let one: Shard = "0/1".parse().unwrap();
        assert!(one.contains(Path::new("anything")));
    }

    #[test]
    fn shard_syntax() {
        assert_eq!("2/5".parse::<Shard>(), Ok(Shard { index: 2, count: 5 }));
        assert_eq!("2/5".parse::<Shard>().unwrap().to_string(), "2/5");
        for bad in ["5/5", "1/0", "0", "a/3", "-1/3", "1/3/4", ""] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn natural_order() {
        let mut v = vec!["c10.mp4", "c2.mp4", "c1.mp4", "b.mp4", "c02.mp4", "C3.mp4"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            v,
            ["C3.mp4", "b.mp4", "c1.mp4", "c02.mp4", "c2.mp4", "c10.mp4"]
        );
        assert_eq!(
            natural_cmp("x99999999999999999999999", "x100000000000000000000000"),
            Ordering::Less
        );
        // Component by component: a directory's clips stay together.
        let mut p: Vec<PathBuf> = ["a-b/x.mp4", "a/y.mp4", "a10/z.mp4", "a2/z.mp4"]
            .iter()
            .map(PathBuf::from)
            .collect();
        p.sort_by(|a, b| natural_path_cmp(a, b));
        assert_eq!(
            p,
            ["a/y.mp4", "a-b/x.mp4", "a2/z.mp4", "a10/z.mp4"]
                .iter()
                .map(PathBuf::from)
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn normalise_drops_dots_and_trailing_slashes() {
        assert_eq!(
            normalise(Path::new("./a//b/./c.mp4")),
            Path::new("a/b/c.mp4")
        );
        assert_eq!(normalise(Path::new("dir/")), Path::new("dir"));
        assert_eq!(normalise(Path::new("./")), Path::new("."));
        assert_eq!(normalise(Path::new("../x.mp4")), Path::new("../x.mp4"));
    }

    #[test]
    fn expands_directories_lists_and_globs() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let d = root.join("data");
        for f in [
            "cam1/c10.mp4",
            "cam1/c2.MKV",
            "cam1/notes.txt",
            "cam1/.hidden.mp4",
            "cam1/thumb.png", // beside videos: not a frame directory
            "cam2/seq/f1.png",
            "cam2/seq/f2.jpg",
            "cam2/seq/deeper/x.mp4", // inside a frame directory: not walked
            "cam2/a.webm",
            ".cache/x.mp4",
            "empty/readme.md",
        ] {
            touch(&d.join(f));
        }
        let clips = expand(std::slice::from_ref(&d)).unwrap();
        assert_eq!(
            names(&clips, root),
            [
                "data/cam1/c2.MKV",
                "data/cam1/c10.mp4",
                "data/cam2/a.webm",
                "data/cam2/seq"
            ]
        );
        assert_eq!(clips[0].rel, Path::new("cam1/c2.MKV"));
        assert_eq!(clips[3].rel, Path::new("cam2/seq"));

        // A frame directory given itself is one clip, named after itself for --out-dir.
        let seq = expand(&[d.join("cam2/seq/")]).unwrap();
        assert_eq!(names(&seq, root), ["data/cam2/seq"]);
        assert_eq!(seq[0].rel, Path::new("seq"));

        // A list: paths as written (missing ones too: they become error records), comments
        // and blank lines skipped, directories walked; duplicates appear once.
        let list = root.join("clips.txt");
        let c10 = d.join("cam1/c10.mp4");
        fs::write(
            &list,
            format!(
                "# clips\n\n{}\n  {}  \n{}/missing.mp4\n{}\n",
                c10.display(),
                d.join("cam2").display(),
                root.display(),
                c10.display()
            ),
        )
        .unwrap();
        let listed = expand(&[list, c10.clone()]).unwrap();
        assert_eq!(
            names(&listed, root),
            [
                "data/cam1/c10.mp4",
                "data/cam2/a.webm",
                "data/cam2/seq",
                "missing.mp4"
            ]
        );

        // A glob (quoted, so the shell left it alone).
        let pattern = PathBuf::from(format!("{}/data/cam*/*.mp4", root.display()));
        assert_eq!(
            names(&expand(&[pattern]).unwrap(), root),
            ["data/cam1/c10.mp4"]
        );
    }

    #[test]
    fn expansion_errors_are_usage_errors() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let missing = expand(&[root.join("nope")]).unwrap_err();
        assert!(missing.to_string().contains("no such file"), "{missing}");
        assert_eq!(missing.exit_code(), ExitCode::Usage);
        let glob = expand(&[root.join("*.mp4")]).unwrap_err();
        assert!(glob.to_string().contains("no file matches"), "{glob}");
        touch(&root.join("e/readme.md"));
        let none = expand(&[root.join("e")]).unwrap_err();
        assert!(none.to_string().contains("no clips found"), "{none}");
        assert_eq!(none.exit_code(), ExitCode::Usage);
    }

    #[cfg(unix)]
    #[test]
    fn symlink_loops_are_walked_once() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path().join("d");
        touch(&d.join("sub/a.mp4"));
        std::os::unix::fs::symlink(&d, d.join("sub/loop")).unwrap();
        let clips = expand(&[d]).unwrap();
        assert_eq!(names(&clips, tmp.path()), ["d/sub/a.mp4"]);
    }

    fn record(clip: &str, ok: bool, source: Option<Source>) -> String {
        // Written out by hand: the keys in the order batch writes them.
        let clip = serde_json::to_string(clip).unwrap();
        let rest = if ok {
            let source = serde_json::to_string(&source).unwrap();
            format!(r#""objects":[],"source":{source}"#)
        } else {
            r#""error":{"stage":"decode","message":"m"}"#.to_string()
        };
        format!(r#"{{"schema_version":1,"clip":{clip},{rest}}}"#)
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
        let p = plan(clips.clone(), &Output::Lines(out.clone())).unwrap();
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
        let p = plan(clips.clone(), &Output::Lines(out.clone())).unwrap();
        assert_eq!(p.repair, Repair::Truncate(a.len() as u64 + 1));
        assert_eq!(p.clips.len(), 3);

        // Nothing there yet.
        let p = plan(clips, &Output::Lines(root.join("new.jsonl"))).unwrap();
        assert_eq!((p.repair, p.skipped, p.clips.len()), (Repair::Create, 0, 4));
    }

    #[test]
    fn out_dir_collisions_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        touch(&root.join("x/a.mp4"));
        touch(&root.join("y/a.mp4"));
        let clips = expand(&[root.join("x"), root.join("y")]).unwrap();
        let err = plan(clips, &Output::Dir(root.join("out"))).unwrap_err();
        assert!(err.to_string().contains("both"), "{err}");
        assert_eq!(err.exit_code(), ExitCode::Usage);
    }

    #[test]
    fn exit_codes_merge() {
        use ExitCode::*;
        assert_eq!(merge(Success, Success), Success);
        assert_eq!(merge(Success, Failure), Failure);
        assert_eq!(merge(BadInput, Success), Failure);
        assert_eq!(merge(Failure, Interrupted), Interrupted);
        assert_eq!(merge(Interrupted, Success), Interrupted);
        let s = |failed, interrupted| Summary {
            failed,
            interrupted,
            ..Summary::default()
        };
        assert_eq!(s(0, false).exit_code().code(), 0);
        assert_eq!(s(2, false).exit_code().code(), 1);
        assert_eq!(s(2, true).exit_code().code(), 130);
        assert_eq!(s(0, true).exit_code().code(), 130);
    }
}
