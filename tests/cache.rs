//! The model cache with ONNX Runtime (docs/cli.md, "The model cache"): an entry is made once and
//! reused, gives the scores of a fresh build bit for bit, and a changed or damaged model never
//! reuses an old entry. The OpenVINO side is in tests/openvino.rs.

mod util;

use std::path::{Path, PathBuf};

use serde_json::Value;
use util::{cache_entries, fixture, root, temp_dir, Cli, DETECTOR_TINY, IMPORTANCE_TINY};

const TEXTURED: &str = "fixtures/clips/textured.mp4";

/// `bench-sessions` of the textured clip: whether each model came from the cache
/// (importance, detector).
fn from_cache(importance: &Path, cache: &[&str]) -> (Value, Value) {
    let times = Cli::new()
        .args(["bench-sessions", fixture(TEXTURED), "--repeat", "1"])
        .arg("--importance-model")
        .arg(importance)
        .args(["--detector-model", fixture(DETECTOR_TINY)])
        .args(cache)
        .run()
        .success();
    (
        times["importance_from_cache"].clone(),
        times["detector_from_cache"].clone(),
    )
}

/// `score` of the textured clip with `importance`, the tiny detector and the `cache` options.
fn score_with(importance: &Path, cache: &[&str]) -> Cli {
    Cli::new()
        .args(["score", TEXTURED, "--detector-model", DETECTOR_TINY])
        .arg("--importance-model")
        .arg(importance)
        .args(cache)
}

fn scored(importance: &Path, cache: &[&str]) -> Value {
    score_with(importance, cache).run().success()
}

fn entries(cache: &Path) -> Vec<PathBuf> {
    cache_entries(cache, "ort")
}

#[test]
fn an_entry_is_made_once_reused_and_scores_as_a_fresh_build() {
    let dir = temp_dir();
    let cache = dir.path().join("cache");
    let arg = ["--cache-dir", cache.to_str().expect("utf-8")];
    let model = root().join(fixture(IMPORTANCE_TINY));

    assert_eq!(from_cache(&model, &arg), (false.into(), false.into()));
    let made = entries(&cache);
    assert_eq!(made.len(), 2, "an entry per model: {made:?}");
    for entry in &made {
        let files: Vec<_> = std::fs::read_dir(entry)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(
            files,
            ["optimized.onnx"],
            "{}: no partial file left",
            entry.display()
        );
    }
    assert_eq!(from_cache(&model, &arg), (true.into(), true.into()));
    assert_eq!(entries(&cache), made, "no new entry for the same models");

    // The whole output (boxes, scores, models) is that of a process without the cache.
    let fresh = scored(&model, &["--no-cache"]);
    assert_eq!(scored(&model, &arg), fresh);
    assert!(!fresh["objects"].as_array().expect("objects").is_empty());
}

#[test]
fn a_changed_model_at_the_same_path_is_built_again() {
    let dir = temp_dir();
    let cache = dir.path().join("cache");
    let arg = ["--cache-dir", cache.to_str().expect("utf-8")];
    let model = dir.path().join("importance.onnx");
    std::fs::copy(root().join(fixture(IMPORTANCE_TINY)), &model).unwrap();
    let before = scored(&model, &arg);
    assert_eq!(from_cache(&model, &arg), (true.into(), true.into()));

    std::fs::copy(
        root().join(fixture("fixtures/models/synth/importance.onnx")),
        &model,
    )
    .unwrap();
    assert_eq!(from_cache(&model, &arg), (false.into(), true.into()));
    assert_eq!(entries(&cache).len(), 3);
    let after = scored(&model, &arg);
    assert_eq!(after, scored(&model, &["--no-cache"]));
    assert_ne!(after["objects"], before["objects"], "the two models differ");
}

#[test]
fn a_damaged_entry_is_rebuilt_with_a_warning() {
    let dir = temp_dir();
    let cache = dir.path().join("cache");
    let arg = ["--cache-dir", cache.to_str().expect("utf-8")];
    let model = root().join(fixture(IMPORTANCE_TINY));
    let fresh = scored(&model, &arg);
    for entry in entries(&cache) {
        std::fs::write(entry.join("optimized.onnx"), b"not a model").unwrap();
    }
    let out = score_with(&model, &arg).run();
    assert_eq!(out.success(), fresh);
    assert_eq!(
        out.stderr.matches("is unusable").count(),
        2,
        "one warning per model: {}",
        out.stderr
    );
    // Rebuilt: the next process loads the entry again, silently.
    assert_eq!(from_cache(&model, &arg), (true.into(), true.into()));
    let again = score_with(&model, &arg).run();
    assert_eq!(again.success(), fresh);
    assert!(again.stderr.is_empty(), "{}", again.stderr);
}

#[test]
fn no_cache_writes_nothing_and_a_bad_folder_is_a_warning() {
    let dir = temp_dir();
    let xdg = dir.path().join("xdg");
    let model = root().join(fixture(IMPORTANCE_TINY));
    let out = score_with(&model, &["--no-cache"])
        .env("XDG_CACHE_HOME", &xdg)
        .run();
    let fresh = out.success();
    // (ONNX Runtime itself writes a device id under XDG_CACHE_HOME/Microsoft, whatever we ask.)
    let ours = xdg.join("importance-cli");
    assert!(!ours.exists(), "--no-cache wrote {}", ours.display());

    // The default folder follows XDG_CACHE_HOME.
    let out_default = score_with(&model, &[]).env("XDG_CACHE_HOME", &xdg).run();
    assert_eq!(out_default.success(), fresh);
    assert_eq!(entries(&ours).len(), 2);

    let not_a_folder = util::write(dir.path(), "file", "");
    let not_a_folder = not_a_folder.to_str().expect("utf-8");
    let out = score_with(&model, &["--cache-dir", not_a_folder]).run();
    assert_eq!(out.success(), fresh);
    assert!(
        out.stderr.contains("cannot create the cache folder")
            && out.stderr.contains("--no-cache turns the cache off"),
        "{}",
        out.stderr
    );
    Cli::new()
        .args(["score", TEXTURED, "--cache-dir", "c", "--no-cache"])
        .run()
        .usage_error();
}
