//! Shared by the integration tests: run the real binary from the repository root and check what
//! comes out. On failure, messages show the command line, the exit code, stdout and stderr.
//!
//! Fixture files are required: a missing clip or model makes the test fail, never skip.

#![allow(dead_code)] // each test binary uses a different part

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use serde_json::Value;

pub const IMPORTANCE_TINY: &str = "fixtures/models/importance-tiny.onnx";
pub const DETECTOR_TINY: &str = "fixtures/models/detector-tiny.onnx";
/// A clip-free importance model (metadata `"inputs":["boxes"]`, the one input `boxes`).
pub const BOXES_TINY: &str = "fixtures/models/importance-boxes-tiny.onnx";

/// A library [`Settings`] for one thread of `backend`, the repository's runtimes, no cache.
pub fn settings(
    importance: &Path,
    boxes: importance_cli::pipeline::BoxSource,
    backend: importance_cli::runtime::session::BackendKind,
) -> importance_cli::pipeline::Settings {
    importance_cli::pipeline::Settings {
        importance_model: importance.to_path_buf(),
        boxes,
        threshold: None,
        detector_threshold: None,
        pad_short: false,
        threads: Some(1),
        backend,
        precision: importance_cli::runtime::session::Precision::Fp32,
        ort_lib: Some(root().join(".ort/lib/libonnxruntime.so")),
        openvino_lib: Some(root().join(".openvino/lib")),
        cache: importance_cli::runtime::CacheSetting::Off,
        timings: false,
        fps: None,
    }
}

/// scripts/tracks_fixture.py's model of the `tracks` input: per slot
/// sigmoid(A · Σ_h valid_h · (cx − cx_h) + B · Σ_h valid_h + C · x1 + D), H = 4 rows 0.1 s apart.
pub mod tracks_tiny {
    pub const MODEL: &str = "fixtures/models/importance-tracks-tiny.onnx";
    pub const A: f64 = 5.0;
    pub const B: f64 = 0.25;
    pub const C: f64 = 1.0;
    pub const D: f64 = -1.0;
    /// float32 inference against the formula in float64.
    pub const TOL: f64 = 1e-5;

    pub fn sigmoid(z: f64) -> f64 {
        1.0 / (1.0 + (-z).exp())
    }
}

pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A repository-relative fixture path, checked to exist so that a missing fixture fails loudly.
pub fn fixture(rel: &str) -> &str {
    assert!(
        root().join(rel).exists(),
        "fixture {rel} is missing (clips: scripts/make_clips.sh; models: scripts/export.py; \
         ONNX Runtime: scripts/fetch_ort.sh)"
    );
    rel
}

/// `score CLIP` with the tiny fixture models.
pub fn score(clip: &str) -> Cli {
    Cli::new()
        .args(["score", clip])
        .args(["--importance-model", fixture(IMPORTANCE_TINY)])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
}

/// The entries' folders of one backend in a model cache (`CACHE/BACKEND/KEY`), sorted.
pub fn cache_entries(cache: &Path, backend: &str) -> Vec<PathBuf> {
    let mut found: Vec<_> = std::fs::read_dir(cache.join(backend))
        .map(|dir| dir.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    found.sort();
    found
}

/// `XDG_CACHE_HOME` of every command the tests run.
pub fn test_cache_home() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join("xdg-cache")
}

/// A command line to run; built up, then [`Cli::run`].
#[derive(Debug, Clone, Default)]
pub struct Cli {
    args: Vec<OsString>,
    env: Vec<(OsString, Option<OsString>)>,
    /// Another importance-cli than the one cargo built (an installed one).
    program: Option<PathBuf>,
    /// Where it runs; the repository root unless set.
    cwd: Option<PathBuf>,
    /// A guard against hangs (not a speed test): the run is killed and the test fails after it.
    timeout: Option<std::time::Duration>,
}

impl Cli {
    pub fn new() -> Cli {
        Cli::default()
    }

    pub fn arg(mut self, a: impl Into<OsString>) -> Cli {
        self.args.push(a.into());
        self
    }

    pub fn args<I, S>(mut self, args: I) -> Cli
    where
        I: IntoIterator<Item = S>,
        S: Into<OsString>,
    {
        self.args.extend(args.into_iter().map(Into::into));
        self
    }

    pub fn env(mut self, k: &str, v: impl Into<OsString>) -> Cli {
        self.env.push((k.into(), Some(v.into())));
        self
    }

    pub fn env_remove(mut self, k: &str) -> Cli {
        self.env.push((k.into(), None));
        self
    }

    /// Run `program` instead of the binary cargo built.
    pub fn program(mut self, program: impl Into<PathBuf>) -> Cli {
        self.program = Some(program.into());
        self
    }

    /// Run in `dir` instead of the repository root.
    pub fn current_dir(mut self, dir: impl Into<PathBuf>) -> Cli {
        self.cwd = Some(dir.into());
        self
    }

    pub fn timeout(mut self, limit: std::time::Duration) -> Cli {
        self.timeout = Some(limit);
        self
    }

    pub fn command(&self) -> std::process::Command {
        let program = self
            .program
            .clone()
            .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_importance-cli")));
        let mut cmd = std::process::Command::new(program);
        cmd.current_dir(self.cwd.as_deref().unwrap_or(root()))
            .args(&self.args)
            // The default cache folder of the OpenVINO backend: in the build tree, never the
            // home folder of whoever runs the tests (a test may still set its own).
            .env("XDG_CACHE_HOME", test_cache_home());
        for (k, v) in &self.env {
            match v {
                Some(v) => cmd.env(k, v),
                None => cmd.env_remove(k),
            };
        }
        cmd
    }

    pub fn run(&self) -> Outcome {
        let mut cmd = assert_cmd::Command::from_std(self.command());
        if let Some(limit) = self.timeout {
            cmd.timeout(limit);
        }
        let out = cmd.output().unwrap_or_else(|e| {
            panic!(
                "cannot run importance-cli {:?} (or it hung): {e}",
                self.args
            )
        });
        Outcome {
            line: format!(
                "importance-cli {}",
                self.args
                    .iter()
                    .map(|a| a.to_string_lossy())
                    .collect::<Vec<_>>()
                    .join(" ")
            ),
            code: out.status.code(),
            stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        }
    }
}

/// What a run produced.
#[derive(Debug)]
pub struct Outcome {
    pub line: String,
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
}

impl Outcome {
    fn context(&self) -> String {
        format!(
            "\n  command: {}\n  exit: {:?}\n  stdout: {}\n  stderr: {}",
            self.line,
            self.code,
            self.stdout.chars().take(2000).collect::<String>(),
            self.stderr
        )
    }

    fn no_panic(&self) {
        assert!(
            !self.stderr.contains("panicked") && !self.stdout.contains("panicked"),
            "a panic{}",
            self.context()
        );
    }

    /// Success: exit 0, stdout one JSON document (parsed and returned).
    pub fn success(&self) -> Value {
        self.no_panic();
        assert_eq!(self.code, Some(0), "expected success{}", self.context());
        assert!(
            self.stdout.ends_with('\n'),
            "no trailing newline{}",
            self.context()
        );
        match serde_json::from_str(&self.stdout) {
            Ok(v) => v,
            Err(e) => panic!("stdout is not one JSON document ({e}){}", self.context()),
        }
    }

    /// Failure with `code`: nothing on stdout, one line on stderr that contains each of `needles`.
    pub fn failure(&self, code: i32, needles: &[&str]) -> &Outcome {
        self.no_panic();
        assert_eq!(self.code, Some(code), "wrong exit code{}", self.context());
        assert!(self.stdout.is_empty(), "stdout not empty{}", self.context());
        assert_eq!(
            self.stderr.lines().count(),
            1,
            "stderr is not one line{}",
            self.context()
        );
        assert!(
            self.stderr.starts_with("importance-cli: "),
            "stderr not prefixed{}",
            self.context()
        );
        for n in needles {
            assert!(
                self.stderr.contains(n),
                "stderr lacks {n:?}{}",
                self.context()
            );
        }
        self
    }

    /// A clap usage error: exit 2, nothing on stdout, one line on stderr.
    pub fn usage_error(&self) {
        self.no_panic();
        assert_eq!(
            self.code,
            Some(2),
            "expected a usage error{}",
            self.context()
        );
        assert!(self.stdout.is_empty(), "stdout not empty{}", self.context());
        assert_eq!(
            self.stderr.lines().count(),
            1,
            "a usage error is one line{}",
            self.context()
        );
        assert!(
            self.stderr.starts_with("importance-cli: usage: "),
            "{}",
            self.context()
        );
    }
}

/// Make a FIFO at `path` (a file that blocks whoever reads it).
pub fn mkfifo(path: &Path) {
    let c = std::ffi::CString::new(path.to_str().expect("a UTF-8 path")).expect("no NUL");
    // SAFETY: mkfifo with a valid NUL-terminated path.
    assert_eq!(
        unsafe { libc::mkfifo(c.as_ptr(), 0o644) },
        0,
        "mkfifo {path:?}"
    );
}

pub fn temp_dir() -> tempfile::TempDir {
    tempfile::tempdir().expect("cannot create a temporary directory")
}

pub fn write(dir: &Path, name: &str, contents: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, contents).expect("cannot write a temporary file");
    path
}

/// Intersection over union of two (x1, y1, x2, y2) boxes.
pub fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let area = |r: [f64; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    inter / (area(a) + area(b) - inter)
}

/// The JSON records of a JSON Lines file, every line required to parse.
pub fn read_jsonl(path: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}")))
        .collect()
}

/// Make `path`: `frames` frames of FFmpeg's `testsrc2` at `size` (`WxH`), 30 fps, H.264
/// (ultrafast, yuv420p) with `extra` output options.
pub fn testsrc_clip(path: &Path, size: &str, frames: u32, extra: &[&str]) {
    let status = std::process::Command::new("ffmpeg")
        .args(["-nostdin", "-v", "error", "-y", "-f", "lavfi", "-i"])
        .arg(format!("testsrc2=s={size}:rate=30"))
        .args(["-frames:v", &frames.to_string()])
        .args([
            "-c:v",
            "libx264",
            "-preset",
            "ultrafast",
            "-pix_fmt",
            "yuv420p",
        ])
        .args(extra)
        .arg(path)
        .status()
        .expect("the ffmpeg CLI is needed to make the test clip (apt-get install ffmpeg)");
    assert!(status.success(), "ffmpeg failed to make {}", path.display());
}

/// [`testsrc_clip`] made once per build folder: `name` under `CARGO_TARGET_TMPDIR`, written
/// under a temporary name and moved in place, so that test binaries running at once never read
/// half a file.
pub fn cached_testsrc_clip(name: &str, size: &str, frames: u32, extra: &[&str]) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let path = dir.join(name);
    if !path.exists() {
        let partial = dir.join(format!("{name}.partial-{}.mp4", std::process::id()));
        testsrc_clip(&partial, size, frames, extra);
        std::fs::rename(&partial, &path).expect("cannot move the generated video in place");
    }
    path
}
