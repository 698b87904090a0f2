//! `importance-cli score` as a user meets it: exit codes, one-line errors, clean stdout,
//! `--pad-short`, `--proposals`. Runs the real binary with the tiny fixture models.

mod util;

use std::io::Read;
use std::path::Path;
use std::process::Stdio;

use util::{fixture, mkfifo, score, temp_dir, write, Cli, DETECTOR_TINY, IMPORTANCE_TINY};

const TEXTURED: &str = "fixtures/clips/textured.mp4";

// --- bad input: exit 3 ------------------------------------------------------------------------

#[test]
fn broken_clips_exit_3_naming_the_file() {
    for (clip, cause) in [
        ("fixtures/clips/empty.mp4", "not a video"),
        ("fixtures/clips/text.mp4", "not a video"),
        ("fixtures/clips/truncated.mp4", "truncated"),
    ] {
        score(fixture(clip))
            .run()
            .failure(3, &["decode: ", clip, cause]);
    }
}

#[test]
fn a_truncated_mkv_exits_3_like_a_truncated_mp4() {
    // Cut at 90%: 26 of 30 frames decode, enough for the window, and FFmpeg only logs "File
    // ended prematurely"; it used to be scored as if whole.
    let dir = temp_dir();
    let whole = std::fs::read(fixture("fixtures/clips/textured.mkv")).unwrap();
    let cut = dir.path().join("cut.mkv");
    std::fs::write(&cut, &whole[..whole.len() * 9 / 10]).unwrap();
    score(cut.to_str().unwrap()).run().failure(
        3,
        &[
            "decode: ",
            "cut.mkv",
            "truncated",
            "Matroska segment ends at byte",
        ],
    );
}

#[test]
fn missing_clip_exits_3() {
    let clip = "fixtures/clips/no-such-clip.mp4";
    score(clip)
        .run()
        .failure(3, &["decode: ", clip, "no such file"]);
}

#[test]
fn short_clip_needs_pad_short() {
    let clip = fixture("fixtures/clips/short10.mp4");
    score(clip)
        .run()
        .failure(3, &[clip, "only 10 frames, need 16", "--pad-short"]);

    let out = score(clip).arg("--pad-short").run().success();
    assert_eq!(out["window"]["padded"], true);
    assert_eq!(out["window"]["frames"], 16);
    assert_eq!(out["window"]["first_index"], 0);
    assert_eq!(out["frame"]["index"], 9);
}

#[test]
fn frame_past_the_end_exits_3() {
    score(fixture(TEXTURED))
        .args(["--frame", "1000"])
        .run()
        .failure(3, &[TEXTURED, "--frame 1000"]);
}

#[test]
fn bad_proposals_files_exit_3() {
    let dir = temp_dir();
    let cases = [
        ("not-json.json", "{ nope", "not JSON"),
        ("object.json", "{\"box\": [0, 0, 1, 1]}", "not an array"),
        (
            "label.json",
            r#"[{"box": [0,0,9,9], "label": "spaceship", "score": 0.9}]"#,
            "unknown label",
        ),
        (
            "box.json",
            r#"[{"box": [0,0,9], "label": "car", "score": 0.9}]"#,
            "entry 0",
        ),
    ];
    for (name, text, cause) in cases {
        let path = write(dir.path(), name, text);
        let shown = path.to_string_lossy().into_owned();
        score(fixture(TEXTURED))
            .arg("--proposals")
            .arg(&path)
            .run()
            .failure(3, &["proposals: ", &shown, cause]);
    }
    let missing = dir.path().join("missing.json");
    score(fixture(TEXTURED))
        .arg("--proposals")
        .arg(&missing)
        .run()
        .failure(
            3,
            &["proposals: ", &missing.to_string_lossy(), "no such file"],
        );
}

#[test]
fn devices_fifos_and_huge_files_are_refused_by_what_they_are() {
    let dir = temp_dir();
    let fifo = dir.path().join("f.mp4");
    mkfifo(&fifo);
    let fifo = fifo.to_str().unwrap();
    for clip in ["/dev/zero", fifo] {
        score(clip)
            .timeout(std::time::Duration::from_secs(60))
            .run()
            .failure(3, &[clip, "a device, FIFO or socket"]);
    }
    for model in ["/dev/zero", fifo] {
        Cli::new()
            .args(["score", fixture(TEXTURED), "--importance-model", model])
            .args(["--detector-model", fixture(DETECTOR_TINY)])
            .timeout(std::time::Duration::from_secs(60))
            .run()
            .failure(4, &[model, "not a regular file"]);
    }
    // A proposals file above 16 MiB (sparse: no disk used) is refused unread.
    let huge = dir.path().join("huge.json");
    std::fs::File::create(&huge)
        .unwrap()
        .set_len(17 << 20)
        .unwrap();
    for proposals in [Path::new("/dev/zero"), huge.as_path()] {
        score(fixture(TEXTURED))
            .arg("--proposals")
            .arg(proposals)
            .timeout(std::time::Duration::from_secs(60))
            .run()
            .failure(3, &["proposals: "]);
    }
}

// --- model problems: exit 4 -------------------------------------------------------------------

#[test]
fn missing_model_files_exit_4() {
    let out = Cli::new()
        .args(["score", fixture(TEXTURED)])
        .args(["--importance-model", "fixtures/models/none.onnx"])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
        .run();
    out.failure(
        4,
        &[
            "model: fixtures/models/none.onnx",
            "no such file",
            "--importance-model",
        ],
    );

    let out = Cli::new()
        .args(["score", fixture(TEXTURED)])
        .args(["--importance-model", fixture(IMPORTANCE_TINY)])
        .args(["--detector-model", "fixtures/models/none.onnx"])
        .run();
    out.failure(
        4,
        &[
            "model: fixtures/models/none.onnx",
            "no such file",
            "--detector-model",
        ],
    );
}

#[test]
fn outputs_that_are_not_probabilities_exit_4() {
    // A NaN score used to print as `"importance": null` with exit 0.
    let dir = temp_dir();
    let boxes = write(
        dir.path(),
        "p.json",
        r#"[{"box": [10, 10, 50, 50], "label": "car", "score": 0.9}]"#,
    );
    for (model, shown) in [
        ("importance-nan", "NaN at slot 0"),
        ("importance-above", "1.5 at slot 0"),
    ] {
        let model = format!("fixtures/models/broken/{model}.onnx");
        Cli::new()
            .args(["score", fixture(TEXTURED), "--importance-model", &model])
            .arg("--proposals")
            .arg(&boxes)
            .run()
            .failure(4, &["importance: ", &model, shown, "[0, 1]"]);
    }
    Cli::new()
        .args(["score", fixture(TEXTURED)])
        .args(["--importance-model", fixture(IMPORTANCE_TINY)])
        .args([
            "--detector-model",
            "fixtures/models/broken/detector-nan.onnx",
        ])
        .run()
        .failure(4, &["detect: ", "detector-nan.onnx", "`boxes` has NaN"]);
}

#[test]
fn detector_passed_as_importance_model_exits_4() {
    Cli::new()
        .args(["score", fixture(TEXTURED)])
        .args(["--importance-model", fixture(DETECTOR_TINY)])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
        .run()
        .failure(
            4,
            &[
                DETECTOR_TINY,
                "detector",
                "expected an importance model (contract v1",
            ],
        );
}

#[test]
fn importance_model_passed_as_detector_exits_4() {
    Cli::new()
        .args(["score", fixture(TEXTURED)])
        .args(["--importance-model", fixture(IMPORTANCE_TINY)])
        .args(["--detector-model", fixture(IMPORTANCE_TINY)])
        .run()
        .failure(
            4,
            &[IMPORTANCE_TINY, "expected a detector model (contract v1"],
        );
}

#[test]
fn non_onnx_file_as_model_exits_4() {
    let dir = temp_dir();
    let fake = write(dir.path(), "fake.onnx", "this is not a protobuf\n");
    let shown = fake.to_string_lossy().into_owned();
    Cli::new()
        .args(["score", fixture(TEXTURED)])
        .arg("--importance-model")
        .arg(&fake)
        .args(["--detector-model", fixture(DETECTOR_TINY)])
        .run()
        .failure(
            4,
            &[&shown, "not an ONNX model", "expected an importance model"],
        );
    // A directory is not a model either.
    Cli::new()
        .args(["score", fixture(TEXTURED)])
        .args(["--importance-model", "fixtures"])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
        .run()
        .failure(4, &["model: fixtures: "]);
}

#[test]
fn missing_onnx_runtime_exits_4_saying_how_to_get_it() {
    score(fixture(TEXTURED))
        .args(["--ort-lib", "/nonexistent/libonnxruntime.so"])
        .run()
        .failure(
            4,
            &[
                "/nonexistent/libonnxruntime.so",
                "--ort-lib",
                "scripts/fetch_ort.sh",
            ],
        );
    score(fixture(TEXTURED))
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .run()
        .failure(
            4,
            &[
                "/nonexistent/libonnxruntime.so",
                "ORT_DYLIB_PATH",
                "scripts/fetch_ort.sh",
            ],
        );
    // A file that is not a shared library.
    score(fixture(TEXTURED))
        .args(["--ort-lib", "Cargo.toml"])
        .run()
        .failure(4, &["onnxruntime: Cargo.toml", "cannot load"]);
}

// --- usage: exit 2 ----------------------------------------------------------------------------

#[test]
fn bad_arguments_exit_2() {
    // No subcommand at all: the help, on stderr, and exit 2.
    let bare = Cli::new().run();
    assert_eq!(bare.code, Some(2));
    assert!(bare.stdout.is_empty() && bare.stderr.contains("Commands:"));
    // Every usage error: one line.
    for args in [
        &["score"][..],
        &["frobnicate"],
        &["score", TEXTURED, "--no-such-flag"],
        &["score", TEXTURED, "--threshold", "1.5"],
        &["score", TEXTURED, "--threshold", "-0.1"],
        &["score", TEXTURED, "--threshold", "high"],
        &["score", TEXTURED, "--detector-threshold", "2"],
        &["score", TEXTURED, "--threads", "0"],
        &["score", TEXTURED, "--frame", "-3"],
        &["score", TEXTURED, "--backend", "tensorrt"],
        &["score", TEXTURED, "--precision", "fp16"],
    ] {
        Cli::new().args(args).run().usage_error();
    }
}

/// `score` decodes the clip while the models load; what it reports stays as without the overlap.
#[test]
fn a_model_problem_is_reported_before_a_clip_problem_and_a_clip_problem_alone_exits_3() {
    let dir = temp_dir();
    let not_a_clip = write(dir.path(), "clip.mp4", "not a video");
    let not_a_model = write(dir.path(), "model.onnx", "not a model");
    Cli::new()
        .arg("score")
        .arg(&not_a_clip)
        .arg("--importance-model")
        .arg(&not_a_model)
        .args(["--detector-model", DETECTOR_TINY])
        .run()
        .failure(4, &["model.onnx", "not an ONNX model"]);
    score(not_a_clip.to_str().expect("utf-8"))
        .run()
        .failure(3, &["clip.mp4"]);
}

#[test]
fn int8_with_onnx_runtime_is_a_usage_error() {
    Cli::new()
        .args(["score", fixture(TEXTURED), "--precision", "int8"])
        .args([
            "--importance-model",
            "fixtures/models/synth/importance-int8.onnx",
        ])
        .run()
        .failure(2, &["--precision int8 needs --backend openvino"]);
}

#[test]
fn an_int8_model_needs_precision_int8() {
    Cli::new()
        .args(["score", fixture(TEXTURED)])
        .args([
            "--importance-model",
            fixture("fixtures/models/synth/importance-int8.onnx"),
        ])
        .run()
        .failure(
            4,
            &[
                "importance-int8.onnx",
                "is an int8 model",
                "--precision int8",
            ],
        );
}

#[test]
fn bf16_with_onnx_runtime_is_a_usage_error() {
    let needles = ["--precision bf16 needs --backend openvino"];
    score(fixture(TEXTURED))
        .args(["--precision", "bf16"])
        .run()
        .failure(2, &needles);
    score(fixture(TEXTURED))
        .args(["--backend", "ort", "--precision", "bf16"])
        .run()
        .failure(2, &needles);
    Cli::new()
        .args(["stream", fixture(TEXTURED), "--precision", "bf16"])
        .args(["--importance-model", IMPORTANCE_TINY])
        .args(["--detector-model", DETECTOR_TINY])
        .run()
        .failure(2, &needles);
    let dir = temp_dir();
    let out = dir.path().join("out.jsonl");
    Cli::new()
        .args(["batch", fixture(TEXTURED), "--precision", "bf16"])
        .args(["--importance-model", IMPORTANCE_TINY])
        .args(["--detector-model", DETECTOR_TINY])
        .arg("--out")
        .arg(&out)
        .run()
        .failure(2, &needles);
    assert!(!out.exists(), "no output on a usage error");
}

/// A build without the cargo feature `openvino` (tests/openvino.rs covers the other).
#[cfg(not(feature = "openvino"))]
#[test]
fn openvino_in_a_build_without_it_exits_4() {
    score(fixture(TEXTURED))
        .args(["--backend", "openvino"])
        .run()
        .failure(
            4,
            &[
                "openvino: ",
                "built without OpenVINO",
                "--features openvino",
                "--backend ort",
            ],
        );
}

// --- success ----------------------------------------------------------------------------------

#[test]
fn stdout_is_one_compact_json_document() {
    let out = score(fixture(TEXTURED)).run();
    let v = out.success();
    assert_eq!(out.stdout.lines().count(), 1, "compact by default");
    assert_eq!(v["schema_version"], 2);
    assert_eq!(v["clip"], TEXTURED);
    assert_eq!(v["threshold"], 0.5);
    let keys: Vec<_> = v.as_object().unwrap().keys().cloned().collect();
    // serde_json's map is sorted here, so check order on the raw text instead.
    let order = [
        "\"schema_version\"",
        "\"clip\"",
        "\"frame\"",
        "\"window\"",
        "\"models\"",
        "\"threshold\"",
        "\"objects\"",
    ];
    let at: Vec<_> = order.iter().map(|k| out.stdout.find(k).unwrap()).collect();
    assert!(
        at.windows(2).all(|w| w[0] < w[1]),
        "top-level key order {keys:?}"
    );

    let pretty = score(fixture(TEXTURED)).arg("--pretty").run();
    assert_eq!(pretty.success(), v, "--pretty changes only the layout");
    assert!(pretty.stdout.lines().count() > 10);
}

#[test]
fn objects_follow_the_schema() {
    let v = score(fixture(TEXTURED))
        .args(["--threshold", "0.85"])
        .run()
        .success();
    let (w, h) = (
        v["frame"]["width"].as_f64().unwrap(),
        v["frame"]["height"].as_f64().unwrap(),
    );
    let objects = v["objects"].as_array().unwrap();
    assert!(
        !objects.is_empty(),
        "the tiny detector finds objects in textured.mp4"
    );
    assert!(objects.len() <= 40);
    let mut last = f64::INFINITY;
    for o in objects {
        let keys: Vec<_> = o.as_object().unwrap().keys().map(String::as_str).collect();
        for k in [
            "box",
            "box_norm",
            "label",
            "label_id",
            "detector_score",
            "importance",
            "important",
        ] {
            assert!(keys.contains(&k), "object lacks {k}: {o}");
        }
        let imp = o["importance"].as_f64().unwrap();
        assert!(imp <= last, "objects sorted by importance, highest first");
        last = imp;
        assert_eq!(o["important"], imp >= 0.85);
        let b = o["box"].as_array().unwrap();
        let n = o["box_norm"].as_array().unwrap();
        for (i, size) in [w, h, w, h].into_iter().enumerate() {
            let (px, norm) = (b[i].as_f64().unwrap(), n[i].as_f64().unwrap());
            assert!((0.0..=1.0).contains(&norm));
            assert!(
                (px / size - norm).abs() < 1e-5,
                "box_norm = box / frame size"
            );
        }
    }
    assert_eq!(v["models"]["importance"]["trained"], false);
    assert_eq!(v["models"]["detector"]["path"], DETECTOR_TINY);
    for model in ["importance", "detector"] {
        assert_eq!(v["models"][model]["backend"], "ort");
        assert_eq!(v["models"][model]["precision"], "fp32");
    }
    assert_eq!(
        v["models"]["importance"]["sha256"].as_str().unwrap().len(),
        64
    );
}

#[test]
fn frame_option_moves_the_window() {
    let v = score(fixture("fixtures/clips/index.mp4"))
        .args(["--frame", "20"])
        .run()
        .success();
    assert_eq!(v["frame"]["index"], 20);
    assert_eq!(v["window"]["first_index"], 5);
    assert_eq!(v["window"]["padded"], false);
}

#[test]
fn proposals_round_trip_gives_the_same_importances() {
    let first = score(fixture(TEXTURED)).run().success();
    let objects = first["objects"].as_array().unwrap();
    assert!(!objects.is_empty());
    let dir = temp_dir();
    let path = write(dir.path(), "objects.json", &first["objects"].to_string());

    // The detector is not needed (nor loaded) with --proposals.
    let second = Cli::new()
        .args(["score", TEXTURED, "--importance-model", IMPORTANCE_TINY])
        .args([
            "--detector-model",
            "fixtures/models/none.onnx",
            "--proposals",
        ])
        .arg(&path)
        .run()
        .success();
    assert_eq!(
        second["models"]["detector"],
        serde_json::json!({"proposals": path.to_string_lossy()})
    );
    let again = second["objects"].as_array().unwrap();
    assert_eq!(again.len(), objects.len());
    // The model is permutation-equivariant, so only summation order can differ.
    for (a, b) in objects.iter().zip(again) {
        let close =
            |k: &str, tol: f64| (a[k].as_f64().unwrap() - b[k].as_f64().unwrap()).abs() <= tol;
        assert!(close("importance", 1e-5), "{a}\n{b}");
        assert!(close("detector_score", 0.0), "{a}\n{b}");
        assert_eq!(a["box"], b["box"]);
        assert_eq!(a["box_norm"], b["box_norm"]);
        assert_eq!((&a["label"], &a["label_id"]), (&b["label"], &b["label_id"]));
    }
}

#[test]
fn closed_stdout_exits_quietly() {
    let mut child = score(fixture(TEXTURED))
        .command()
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cannot run importance-cli");
    // Close our end before the JSON is written (scoring takes far longer than this).
    drop(child.stdout.take());
    let mut stderr = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(0), "stderr: {stderr}");
    assert!(stderr.is_empty(), "stderr: {stderr}");
}

#[test]
fn a_huge_thread_count_is_capped_not_hung() {
    // --threads 5000 used to print its JSON, then never exit; 65535 printed nothing in 120 s.
    for n in ["5000", "65535"] {
        let out = score(fixture(TEXTURED))
            .args(["--threads", n])
            .timeout(std::time::Duration::from_secs(300))
            .run();
        out.success();
        assert!(
            out.stderr.contains(&format!("--threads {n} capped to")),
            "{}",
            out.stderr
        );
    }
}

#[test]
fn help_lists_the_exit_codes() {
    let out = Cli::new().args(["score", "--help"]).run();
    assert_eq!(out.code, Some(0));
    for flag in [
        "--importance-model",
        "--detector-model",
        "--proposals",
        "--threshold",
        "--detector-threshold",
        "--frame",
        "--pad-short",
        "--threads",
        "--pretty",
        "--ort-lib",
        "--backend",
        "--precision",
        "--openvino-lib",
    ] {
        assert!(out.stdout.contains(flag), "help lacks {flag}");
    }
    let out = Cli::new().arg("--help").run();
    // Every code of the README's table, with its meaning.
    let text = out.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    for code in [
        "Exit codes: 0 success",
        "1 other failure",
        "2 usage",
        "3 bad input",
        "4 model problem",
        "130 stopped by Ctrl-C",
        "143 stopped by SIGTERM",
    ] {
        assert!(text.contains(code), "help lacks {code:?}: {text}");
    }
}

#[test]
fn detector_threshold_overrides_the_metadata() {
    let count = |v: &serde_json::Value| v["objects"].as_array().map_or(0, Vec::len);
    let default = score(fixture(TEXTURED)).run().success();
    let strict = score(fixture(TEXTURED))
        .args(["--detector-threshold", "0.999", "--threads", "1"])
        .run()
        .success();
    assert!(
        count(&strict) < count(&default),
        "a stricter threshold keeps fewer objects"
    );
    assert!(count(&strict) > 0, "nothing left to check");
    for o in strict["objects"].as_array().unwrap() {
        assert!(o["detector_score"].as_f64().unwrap() >= 0.999, "{o}");
    }
    // A threshold in the middle of the default run's scores keeps exactly those at or above it.
    let mut scores: Vec<f64> = default["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["detector_score"].as_f64().unwrap())
        .collect();
    scores.sort_by(|a, b| b.total_cmp(a));
    assert!(scores.len() >= 3, "too few detections to test: {scores:?}");
    let middle = scores[scores.len() / 2];
    let kept = score(fixture(TEXTURED))
        .args(["--detector-threshold", &middle.to_string()])
        .run()
        .success();
    let expected = scores
        .iter()
        .filter(|&&s| s as f32 >= middle as f32)
        .count();
    assert_eq!(count(&kept), expected, "threshold {middle}: {scores:?}");
    assert!(count(&kept) < scores.len());
}

#[test]
fn timings_are_milliseconds_per_stage_at_the_end() {
    let plain = score(fixture("fixtures/clips/textured.mp4")).run();
    assert!(!plain.stdout.contains("timings_ms"), "only with --timings");
    let started = std::time::Instant::now();
    let out = score(fixture("fixtures/clips/textured.mp4"))
        .arg("--timings")
        .run();
    let wall_ms = started.elapsed().as_secs_f64() * 1e3;
    let v = out.success();
    // The last field on the wire, its keys in this order.
    let at = out.stdout.find(r#","timings_ms":{"decode":"#);
    let tail = &out.stdout[at.unwrap_or(0)..];
    assert!(at.is_some() && !tail.contains("objects"), "{}", out.stdout);
    let order = ["decode", "detect", "preprocess", "importance", "total"]
        .map(|k| tail.find(&format!("\"{k}\":")));
    assert!(order.windows(2).all(|w| w[0] < w[1]), "{tail}");
    let t = v["timings_ms"].as_object().unwrap();
    let mut names: Vec<_> = t.keys().map(String::as_str).collect();
    names.sort_unstable();
    assert_eq!(
        names,
        ["decode", "detect", "importance", "preprocess", "total"]
    );
    let ms = |k: &str| t[k].as_f64().unwrap();
    for k in names {
        assert!(ms(k).is_finite() && ms(k) >= 0.0, "{k}: {}", t[k]);
    }
    // The total spans every stage (a statement about the bookkeeping, not about speed).
    let stages = ms("decode") + ms("detect") + ms("preprocess") + ms("importance");
    assert!(ms("total") >= stages, "{t:?}");
    // Milliseconds, not seconds or microseconds: within the process's own lifetime as this test
    // saw it, and more than a millisecond (decoding 30 frames and running two models take more).
    assert!(
        ms("total") <= wall_ms,
        "{t:?} against {wall_ms} ms of wall-clock time"
    );
    assert!(ms("total") >= 1.0 && ms("decode") > 0.0, "{t:?}");
    // Without a detector there is no detect stage.
    let dir = temp_dir();
    let proposals = write(
        dir.path(),
        "p.json",
        r#"[{"box": [10, 10, 100, 100], "label": "car", "score": 0.9}]"#,
    );
    let v = score(fixture("fixtures/clips/textured.mp4"))
        .arg("--timings")
        .arg("--proposals")
        .arg(&proposals)
        .run()
        .success();
    assert_eq!(v["timings_ms"]["detect"], 0.0);
}

// --- the padding, observed ----------------------------------------------------------------------

/// The paper's hood box (model.tex), written here independently of the crate's constant.
const PAPER_HOOD: [f64; 4] = [0.07, 0.91, 0.97, 1.0];
/// `fixtures/models/broken/importance-probe.onnx` (scripts/broken_models.py): slot i scores
/// `0.1 * sum(box_i) + 0.15 * sum over k of (mean over all 40 slots of box_j[k])`; its
/// metadata's `importance_threshold` is [`PROBE_THRESHOLD`].
const PROBE: &str = "fixtures/models/broken/importance-probe.onnx";
const PROBE_THRESHOLD: f64 = 0.55;

/// What the probe must return for each of `objects` when they fill the first slots and the
/// paper's hood box fills the other `40 - objects.len()`.
fn probe_expectation(objects: &[serde_json::Value]) -> Vec<f64> {
    let sum = |o: &serde_json::Value| -> f64 {
        o["box_norm"]
            .as_array()
            .expect("box_norm")
            .iter()
            .map(|v| v.as_f64().expect("a number"))
            .sum()
    };
    let real: f64 = objects.iter().map(sum).sum();
    let pads = 40 - objects.len();
    let shared = (real + pads as f64 * PAPER_HOOD.iter().sum::<f64>()) / 40.0;
    objects
        .iter()
        .map(|o| 0.1 * sum(o) + 0.15 * shared)
        .collect()
}

fn probe_score() -> Cli {
    Cli::new()
        .args(["score", TEXTURED, "--importance-model", fixture(PROBE)])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
}

#[test]
fn the_slots_are_the_boxes_then_the_paper_hood_box_up_to_40() {
    let dir = temp_dir();
    let mut marked = [0usize; 2]; // objects below and at or above the threshold
    for count in [1usize, 3, 39, 40, 45] {
        // Boxes of several sizes across the 320x180 frame; the last ones reach past its edge.
        let boxes: Vec<serde_json::Value> = (0..count)
            .map(|i| {
                let (x, y) = ((i % 9) as f64 * 37.0, (i / 9) as f64 * 31.0);
                serde_json::json!({"box": [x, y, x + 20.0 + i as f64, y + 50.0], "label": "car",
                                   "score": 1.0 - 0.01 * i as f64})
            })
            .collect();
        let path = write(
            dir.path(),
            &format!("p{count}.json"),
            &serde_json::Value::Array(boxes).to_string(),
        );
        let out = probe_score().arg("--proposals").arg(&path).run().success();
        let objects = out["objects"].as_array().expect("objects");
        assert_eq!(objects.len(), count.min(40), "{count} proposals");
        // The threshold is the model's metadata's, and it sets the flags.
        assert_eq!(out["threshold"], PROBE_THRESHOLD);
        for (o, want) in objects.iter().zip(probe_expectation(objects)) {
            let got = o["importance"].as_f64().expect("importance");
            assert!(
                (got - want).abs() < 1e-5,
                "{count} proposals: {} scored {got}, the paper's packing gives {want}",
                o["box"]
            );
            assert_eq!(o["important"], got >= PROBE_THRESHOLD, "{o}");
            marked[usize::from(got >= PROBE_THRESHOLD)] += 1;
        }
    }
    // And with the detector's boxes (13 of them, on both sides of the threshold).
    let out = probe_score().run().success();
    assert_eq!(out["threshold"], PROBE_THRESHOLD);
    let objects = out["objects"].as_array().expect("objects");
    assert!(!objects.is_empty() && objects.len() < 40);
    for (o, want) in objects.iter().zip(probe_expectation(objects)) {
        let got = o["importance"].as_f64().expect("importance");
        assert!((got - want).abs() < 1e-5, "{o}");
        assert_eq!(o["important"], got >= PROBE_THRESHOLD, "{o}");
        marked[usize::from(got >= PROBE_THRESHOLD)] += 1;
    }
    assert!(
        marked[0] > 0 && marked[1] > 0,
        "both sides of the threshold: {marked:?}"
    );
}
