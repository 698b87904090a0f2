//! A batch's clips: INPUTs (clips, directories, globs, list files) expanded into [`Clip`]s in
//! natural order, each once, and a deterministic [`Shard`] of them.

use std::collections::HashSet;
use std::fmt;
use std::fs;
use std::io::{self, Read};
use std::path::{Component, Path, PathBuf};
use std::str::FromStr;

use crate::commands::batch::error::{io_reason, BatchError};
use crate::video::natural_cmp;

/// Extensions (lower case) of the video files a directory walk picks up.
pub use crate::video::VIDEO_EXTENSIONS;
/// Extensions of frame images; a directory with some and no videos is one clip.
pub(super) const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];
/// Extensions of text files that list clips, one per line.
pub const LIST_EXTENSIONS: [&str; 3] = ["txt", "lst", "list"];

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
    expand_noting_skipped(inputs).map(|(clips, _)| clips)
}

/// Files that a directory walk left out: not a video, an image or a list by their extension.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Skipped {
    /// Count per extension (lower case; `""` for none).
    pub by_extension: std::collections::BTreeMap<String, usize>,
}

impl Skipped {
    pub fn total(&self) -> usize {
        self.by_extension.values().sum()
    }

    /// `3 files (.ts 2, .gif 1)`.
    pub fn describe(&self) -> String {
        let total = self.total();
        let parts: Vec<String> = self
            .by_extension
            .iter()
            .map(|(ext, n)| match ext.as_str() {
                "" => format!("no extension {n}"),
                ext => format!(".{ext} {n}"),
            })
            .collect();
        format!(
            "{total} file{} ({})",
            if total == 1 { "" } else { "s" },
            parts.join(", ")
        )
    }
}

/// The directory walk's state: the folders walked (canonical), the files it left out.
#[derive(Default)]
pub(super) struct Walked {
    seen: HashSet<PathBuf>,
    skipped: Skipped,
}

/// [`expand`], and what the directory walks skipped.
pub fn expand_noting_skipped(inputs: &[PathBuf]) -> Result<(Vec<Clip>, Skipped), BatchError> {
    let mut clips = Vec::new();
    let mut walked = Walked::default();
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
    Ok((clips, walked.skipped))
}

pub(super) fn add_input(
    path: &Path,
    clips: &mut Vec<Clip>,
    walked: &mut Walked,
) -> Result<(), BatchError> {
    let meta = fs::metadata(path).map_err(|e| BatchError::input(path, io_reason(&e)))?;
    if meta.is_dir() {
        walk(path, path, clips, walked)
    } else if has_extension(path, &LIST_EXTENSIONS) {
        let list = crate::files::read_text_bounded(path, crate::files::SMALL_FILE_LIMIT)
            .map_err(|e| BatchError::input(path, io_reason(&e)))?;
        add_list(&list, clips, walked)
    } else {
        clips.push(Clip::named(path));
        Ok(())
    }
}

/// Entries of a list: directories are walked; anything else is a clip, even a missing one
/// (it becomes an error record, like any clip that cannot be read).
pub(super) fn add_list(
    list: &str,
    clips: &mut Vec<Clip>,
    walked: &mut Walked,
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
pub(super) fn walk(
    root: &Path,
    dir: &Path,
    clips: &mut Vec<Clip>,
    walked: &mut Walked,
) -> Result<(), BatchError> {
    // Symbolic links are followed; the canonical path keeps a link loop from walking forever.
    let canonical = fs::canonicalize(dir).map_err(|e| BatchError::input(dir, io_reason(&e)))?;
    if !walked.seen.insert(canonical) {
        return Ok(());
    }
    let entries = fs::read_dir(dir).map_err(|e| BatchError::input(dir, io_reason(&e)))?;
    let (mut videos, mut subdirs, mut images) = (Vec::new(), Vec::new(), 0usize);
    let mut image_extensions = Vec::new();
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
            image_extensions.push(extension_of(&path));
        } else if !has_extension(&path, &LIST_EXTENSIONS) && !has_extension(&path, &TEXT_EXTENSIONS)
        {
            *walked
                .skipped
                .by_extension
                .entry(extension_of(&path))
                .or_default() += 1;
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
    // Beside videos, images are not a clip: the videos are taken.
    for ext in image_extensions {
        *walked.skipped.by_extension.entry(ext).or_default() += 1;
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

/// Extensions of the data and text files that sit beside clips (labels, lists, notes): a walk
/// leaves them out without a word.
const TEXT_EXTENSIONS: [&str; 10] = [
    "json", "jsonl", "csv", "md", "yaml", "yml", "xml", "log", "svg", "sha256",
];

fn extension_of(path: &Path) -> String {
    path.extension()
        .map_or_else(String::new, |e| e.to_string_lossy().to_ascii_lowercase())
}

pub(super) fn has_extension(path: &Path, extensions: &[&str]) -> bool {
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

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::error::ExitCode;
    use std::cmp::Ordering;

    pub(in crate::commands::batch) fn touch(path: &Path) {
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        fs::write(path, b"x").unwrap();
    }

    pub(in crate::commands::batch) fn names(clips: &[Clip], root: &Path) -> Vec<String> {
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
}
