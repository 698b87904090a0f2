//! The OpenVINO backend (cargo feature `openvino`; `cargo test --release --features openvino`):
//! fp32 parity with ONNX Runtime on whole `score` outputs, bf16 runs, and its exit-4 errors.
//! Needs the libraries of scripts/fetch_openvino.sh in `.openvino/lib` (a missing one fails).
//!
//! Without the feature this file compiles to nothing; tests/cli.rs checks that such a build
//! refuses `--backend openvino`.

#![cfg(feature = "openvino")]

mod util;

use serde_json::Value;
use util::{
    fixture, root, score, temp_dir, test_cache_home, write, Cli, DETECTOR_TINY, IMPORTANCE_TINY,
};

/// Parity tolerances (issue 9): importance within 1e-4, boxes within 0.5 px.
const SCORE_TOL: f64 = 1e-4;
const BOX_TOL_PX: f64 = 0.5;

/// The fixture clips of the golden tests, with their extra arguments, and whether the tiny
/// detector's detection set on the clip's target frame is stable under rounding noise.
/// `frames` (its frame_20.png) is not: its untrained detector has near-tied candidates there, and
/// ONNX Runtime itself finds 69, 70 or 71 detections when ±1e-7 of noise is added to the input
/// image (checked with onnxruntime in Python), so two fp32 runtimes cannot be held to the same set.
/// Its importance model is compared on shared boxes instead.
const CLIPS: [(&str, &[&str], bool); 6] = [
    ("fixtures/clips/textured.mp4", &[], true),
    ("fixtures/clips/textured.mkv", &[], true),
    ("fixtures/clips/index.mp4", &[], true),
    ("fixtures/clips/index.mkv", &[], true),
    ("fixtures/clips/frames", &[], false),
    ("fixtures/clips/short10.mp4", &["--pad-short"], true),
];

const TEXTURED: &str = "fixtures/clips/textured.mp4";

fn openvino_libs() -> &'static str {
    fixture(".openvino/lib")
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn boxes_apart(a: &Value, b: &Value) -> f64 {
    (0..4)
        .map(|i| (num(&a["box"][i]) - num(&b["box"][i])).abs())
        .fold(0.0, f64::max)
}

/// How two `score` outputs of the same clip differ: the objects of `a` matched one-to-one to the
/// nearest unmatched box of `b` (near-equal importances may swap places in the sorted list).
#[derive(Debug, Default)]
struct Agreement {
    /// Objects in `a`, in `b`.
    counts: (usize, usize),
    /// Pairs within `box_tol` px and of the same label.
    matched: usize,
    max_box_px: f64,
    max_importance: f64,
    max_detector_score: f64,
}

fn agreement(a: &Value, b: &Value, box_tol: f64) -> Agreement {
    let (oa, ob) = (
        a["objects"].as_array().expect("objects"),
        b["objects"].as_array().expect("objects"),
    );
    let mut out = Agreement {
        counts: (oa.len(), ob.len()),
        ..Agreement::default()
    };
    let mut taken = vec![false; ob.len()];
    for x in oa {
        let best = ob
            .iter()
            .enumerate()
            .filter(|(j, y)| !taken[*j] && y["label_id"] == x["label_id"])
            .map(|(j, y)| (j, boxes_apart(x, y)))
            .min_by(|p, q| p.1.total_cmp(&q.1));
        let Some((j, apart)) = best.filter(|(_, d)| *d <= box_tol) else {
            continue;
        };
        taken[j] = true;
        let y = &ob[j];
        out.matched += 1;
        out.max_box_px = out.max_box_px.max(apart);
        out.max_importance = out
            .max_importance
            .max((num(&x["importance"]) - num(&y["importance"])).abs());
        out.max_detector_score = out
            .max_detector_score
            .max((num(&x["detector_score"]) - num(&y["detector_score"])).abs());
    }
    out
}

/// Everything but the objects and the model block's backend and precision must be equal.
fn same_frame_and_models(ort: &Value, ov: &Value) {
    for key in ["schema_version", "clip", "frame", "window", "threshold"] {
        assert_eq!(ort[key], ov[key], "{key}");
    }
    for model in ["importance", "detector"] {
        for key in ["path", "sha256"] {
            assert_eq!(ort["models"][model][key], ov["models"][model][key]);
        }
        assert_eq!(ort["models"][model]["backend"], "ort");
        assert_eq!(ov["models"][model]["backend"], "openvino");
    }
}

fn with_openvino(cli: Cli, precision: &str) -> Cli {
    cli.args(["--backend", "openvino", "--precision", precision])
        .args(["--openvino-lib", openvino_libs()])
}

#[test]
fn fp32_equals_onnx_runtime_on_every_fixture_clip() {
    for (clip, extra, stable) in CLIPS {
        if !stable {
            continue;
        }
        let ort = score(fixture(clip)).args(extra).run().success();
        let ov = with_openvino(score(clip).args(extra), "fp32")
            .run()
            .success();
        same_frame_and_models(&ort, &ov);
        assert_eq!(ov["models"]["importance"]["precision"], "fp32");
        assert_eq!(ov["models"]["detector"]["precision"], "fp32");
        let a = agreement(&ort, &ov, BOX_TOL_PX);
        assert!(a.counts.0 > 0, "{clip}: no objects to compare");
        assert_eq!(a.counts.0, a.counts.1, "{clip}: object counts {a:?}");
        assert_eq!(a.matched, a.counts.0, "{clip}: unmatched boxes {a:?}");
        assert!(a.max_importance <= SCORE_TOL, "{clip}: importance {a:?}");
        assert!(
            a.max_detector_score <= SCORE_TOL,
            "{clip}: detector score {a:?}"
        );
        eprintln!("{clip}: fp32 OpenVINO vs ONNX Runtime {a:?}");
    }
}

/// `score --proposals` with ONNX Runtime's own objects of the clip: the importance model alone,
/// on exactly the same boxes, in both runtimes (or `precision` against ONNX Runtime's fp32).
fn on_shared_boxes(clip: &str, extra: &[&str], precision: &str) -> Agreement {
    let dir = temp_dir();
    let ort = score(fixture(clip)).args(extra).run().success();
    let proposals = write(dir.path(), "p.json", &ort["objects"].to_string());
    let run = |cli: Cli| {
        cli.args(extra)
            .arg("--proposals")
            .arg(&proposals)
            .run()
            .success()
    };
    let base = run(score(clip));
    let ov = run(with_openvino(score(clip), precision));
    assert_eq!(
        ov["models"]["detector"]["proposals"],
        base["models"]["detector"]["proposals"]
    );
    agreement(&base, &ov, 1e-3)
}

#[test]
fn fp32_equals_onnx_runtime_on_shared_boxes() {
    for (clip, extra, _) in CLIPS {
        let a = on_shared_boxes(clip, extra, "fp32");
        assert!(a.counts.0 > 0, "{clip}: no objects to compare");
        assert_eq!(
            (a.matched, a.counts.1),
            (a.counts.0, a.counts.0),
            "{clip}: {a:?}"
        );
        assert!(a.max_importance <= SCORE_TOL, "{clip}: {a:?}");
        eprintln!("{clip}: fp32 OpenVINO vs ONNX Runtime on shared boxes {a:?}");
    }
}

/// Whether this CPU computes bf16 natively (AVX512-BF16 or AMX), as the CLI checks before it
/// warns.
fn native_bf16() -> bool {
    std::fs::read_to_string("/proc/cpuinfo").is_ok_and(|info| {
        info.split_whitespace()
            .any(|flag| flag == "avx512_bf16" || flag == "amx_bf16")
    })
}

#[test]
fn bf16_runs_and_reports_how_far_it_is_from_fp32() {
    let (mut worst, mut worst_shared) = (0.0f64, 0.0f64);
    let (mut matched, mut total) = (0, 0);
    for (clip, extra, _) in CLIPS {
        let fp32 = with_openvino(score(fixture(clip)).args(extra), "fp32")
            .run()
            .success();
        let bf16 = with_openvino(score(clip).args(extra), "bf16")
            .run()
            .success();
        assert_eq!(bf16["models"]["importance"]["backend"], "openvino");
        for model in ["importance", "detector"] {
            let p = &bf16["models"][model]["precision"];
            // With native bf16 the plugin must run bf16; without, it may settle on f32 (after
            // the CLI's warning), and the output must say which.
            if native_bf16() {
                assert_eq!(p, "bf16", "{clip}: {model} asked bf16 on a bf16 CPU");
            } else {
                assert!(p == "bf16" || p == "fp32", "{clip}: {model} precision {p}");
            }
        }
        for o in bf16["objects"].as_array().expect("objects") {
            let i = num(&o["importance"]);
            assert!((0.0..=1.0).contains(&i), "{clip}: importance {i}");
        }
        // Reported, not asserted: bf16 may reorder near-tied detections, and one box more or
        // less changes every importance (the graph couples the boxes).
        let a = agreement(&fp32, &bf16, 2.0);
        worst = worst.max(a.max_importance);
        matched += a.matched;
        total += a.counts.0.max(a.counts.1);
        let shared = on_shared_boxes(clip, extra, "bf16");
        worst_shared = worst_shared.max(shared.max_importance);
        eprintln!("{clip}: bf16 vs fp32: whole output (boxes within 2 px) {a:?}; importance model on shared boxes {shared:?}");
    }
    eprintln!(
        "bf16 vs fp32 on the fixture clips: {matched} of {total} boxes matched within 2 px; largest \
         importance difference {worst:.2e} over matched boxes, {worst_shared:.2e} on shared boxes"
    );
}

#[test]
fn batch_and_stream_take_the_backend() {
    let dir = temp_dir();
    let out = dir.path().join("out.jsonl");
    let code = with_openvino(
        Cli::new()
            .args([
                "batch",
                fixture(TEXTURED),
                fixture("fixtures/clips/index.mp4"),
            ])
            .args(["--importance-model", fixture(IMPORTANCE_TINY)])
            .args(["--detector-model", fixture(DETECTOR_TINY)])
            .arg("--out")
            .arg(&out)
            .arg("--quiet"),
        "fp32",
    )
    .run()
    .code;
    assert_eq!(code, Some(0));
    let text = std::fs::read_to_string(&out).expect("batch output");
    let records: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert_eq!(records.len(), 2);
    for r in &records {
        assert_eq!(r["models"]["importance"]["backend"], "openvino", "{r}");
        assert!(!r["objects"].as_array().expect("objects").is_empty());
    }
    // The batch record of a clip is what score gives, up to the trailing `source`.
    let single = with_openvino(score(TEXTURED), "fp32").run().success();
    let record = records
        .iter()
        .find(|r| r["clip"] == TEXTURED)
        .expect("a record of textured.mp4");
    let a = agreement(&single, record, 1e-3);
    assert_eq!((a.matched, a.counts.1), (a.counts.0, a.counts.0), "{a:?}");

    let out = with_openvino(
        Cli::new()
            .args(["stream", fixture(TEXTURED), "--stride", "10"])
            .args(["--importance-model", IMPORTANCE_TINY])
            .args(["--detector-model", DETECTOR_TINY]),
        "fp32",
    )
    .run();
    assert_eq!(out.code, Some(0), "{}", out.stderr);
    let lines: Vec<Value> = out
        .stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert!(lines.len() >= 2, "{}", out.stdout);
    assert!(lines
        .iter()
        .all(|r| r["models"]["detector"]["backend"] == "openvino"));
}

// --- exit 4 ---------------------------------------------------------------------------------

#[test]
fn missing_openvino_libraries_exit_4_suggesting_ort() {
    score(fixture(TEXTURED))
        .args([
            "--backend",
            "openvino",
            "--openvino-lib",
            "/nonexistent/openvino",
        ])
        .run()
        .failure(
            4,
            &[
                "openvino: /nonexistent/openvino",
                "--openvino-lib",
                "scripts/fetch_openvino.sh",
                "--backend ort",
            ],
        );
    score(fixture(TEXTURED))
        .args(["--backend", "openvino"])
        .env("OPENVINO_LIB_DIR", "/nonexistent/openvino")
        .run()
        .failure(4, &["OPENVINO_LIB_DIR", "--backend ort"]);
    // A folder without the library, and a file that is not one.
    let dir = temp_dir();
    score(fixture(TEXTURED))
        .args(["--backend", "openvino", "--openvino-lib"])
        .arg(dir.path())
        .run()
        .failure(4, &["no libopenvino_c.so there", "--backend ort"]);
    score(fixture(TEXTURED))
        .args(["--backend", "openvino", "--openvino-lib", "Cargo.toml"])
        .run()
        .failure(4, &["openvino: Cargo.toml", "cannot load", "--backend ort"]);
}

#[test]
fn a_file_openvino_cannot_read_exits_4_suggesting_ort() {
    let dir = temp_dir();
    let fake = write(dir.path(), "fake.onnx", "this is not a protobuf\n");
    let shown = fake.to_string_lossy().into_owned();
    with_openvino(
        Cli::new()
            .args(["score", fixture(TEXTURED)])
            .arg("--importance-model")
            .arg(&fake)
            .args(["--detector-model", fixture(DETECTOR_TINY)]),
        "fp32",
    )
    .run()
    .failure(
        4,
        &[
            "model: ",
            &shown,
            "OpenVINO cannot read it",
            "expected an importance model",
            "--backend ort",
        ],
    );
}

#[test]
fn the_contract_is_checked_as_with_onnx_runtime() {
    // Same messages as tests/cli.rs gets from ONNX Runtime: the checks are shared.
    with_openvino(
        Cli::new()
            .args(["score", fixture(TEXTURED)])
            .args(["--importance-model", fixture(DETECTOR_TINY)])
            .args(["--detector-model", fixture(DETECTOR_TINY)]),
        "fp32",
    )
    .run()
    .failure(
        4,
        &[
            DETECTOR_TINY,
            "detector",
            "expected an importance model (contract v1",
        ],
    );
    with_openvino(
        Cli::new()
            .args(["score", fixture(TEXTURED)])
            .args(["--importance-model", fixture(IMPORTANCE_TINY)])
            .args(["--detector-model", fixture(IMPORTANCE_TINY)]),
        "fp32",
    )
    .run()
    .failure(
        4,
        &[IMPORTANCE_TINY, "expected a detector model (contract v1"],
    );
}

// --- paper-size models (not in CI: see README "OpenVINO backend") ----------------------------

/// `cargo test --release --features openvino -- --ignored paper_size`: the paper-size models
/// that scripts/bench.py caches in `.cache/bench/`, on one of its 720p clips. Their random-weight
/// detector finds no road object there, so the importance model is also compared on a fixed set
/// of twelve boxes.
#[test]
#[ignore = "needs the paper-size models of scripts/bench.py in .cache/bench/ (minutes to export)"]
fn paper_size_models_fp32_equal_onnx_runtime() {
    let bench = root().join(".cache/bench");
    let (importance, detector, clip) = (
        bench.join("importance-paper.onnx"),
        bench.join("detector-r50.onnx"),
        bench.join("gradients-720p.mp4"),
    );
    for p in [&importance, &detector, &clip] {
        assert!(
            p.exists(),
            "{} is missing: run `.venv/bin/python scripts/bench.py --quick` once",
            p.display()
        );
    }
    let dir = temp_dir();
    let boxes: Vec<Value> = (0..12)
        .map(|i| {
            let (x, y) = (
                f64::from(i % 4) * 300.0 + 20.0,
                f64::from(i / 4) * 200.0 + 100.0,
            );
            serde_json::json!({"box": [x, y, x + 60.0 + 15.0 * f64::from(i), y + 90.0],
                               "label": "car", "score": 0.9 - 0.01 * f64::from(i)})
        })
        .collect();
    let proposals = write(dir.path(), "p.json", &Value::from(boxes).to_string());
    let run = |backend: &str, extra: &[&std::ffi::OsStr]| {
        Cli::new()
            .arg("score")
            .arg(&clip)
            .arg("--importance-model")
            .arg(&importance)
            .arg("--detector-model")
            .arg(&detector)
            .args(["--backend", backend, "--openvino-lib", openvino_libs()])
            .args(extra)
            .run()
            .success()
    };
    let (ort, ov) = (run("ort", &[]), run("openvino", &[]));
    same_frame_and_models(&ort, &ov);
    let a = agreement(&ort, &ov, BOX_TOL_PX);
    eprintln!("paper-size, fp32 OpenVINO vs ONNX Runtime: {a:?}");
    assert_eq!((a.counts.1, a.matched), (a.counts.0, a.counts.0), "{a:?}");
    assert!(a.max_importance <= SCORE_TOL, "{a:?}");

    let shared = ["--proposals".as_ref(), proposals.as_os_str()];
    let (ort, ov) = (run("ort", &shared), run("openvino", &shared));
    let a = agreement(&ort, &ov, 1e-3);
    eprintln!("paper-size importance model on 12 shared boxes: {a:?}");
    assert_eq!((a.counts.1, a.matched), (12, 12), "{a:?}");
    assert!(a.max_importance <= SCORE_TOL, "{a:?}");
}

/// `bench-sessions` of the textured clip with `importance` and the tiny detector: whether each
/// compiled model came from the cache (`importance`, `detector`).
fn cached(importance: &std::path::Path, extra: &[&str]) -> (Value, Value) {
    let times = with_openvino(
        Cli::new().args(["bench-sessions", fixture(TEXTURED), "--repeat", "1"]),
        "fp32",
    )
    .arg("--importance-model")
    .arg(importance)
    .args(["--detector-model", fixture(DETECTOR_TINY)])
    .args(extra)
    .run()
    .success();
    (
        times["importance_from_cache"].clone(),
        times["detector_from_cache"].clone(),
    )
}

fn entries(cache: &std::path::Path) -> Vec<std::path::PathBuf> {
    util::cache_entries(cache, "openvino")
}

#[test]
fn the_compiled_model_cache_is_reused_and_a_changed_model_is_compiled_again() {
    let dir = temp_dir();
    let cache = dir.path().join("cache");
    let cache_arg = ["--cache-dir", cache.to_str().expect("utf-8")];
    let model = dir.path().join("importance.onnx");
    std::fs::copy(root().join(IMPORTANCE_TINY), &model).unwrap();

    assert_eq!(cached(&model, &cache_arg), (false.into(), false.into()));
    let first = entries(&cache);
    assert_eq!(first.len(), 2, "an entry per model: {first:?}");
    assert_eq!(cached(&model, &cache_arg), (true.into(), true.into()));
    assert_eq!(entries(&cache), first, "no new entry for the same models");

    // The same path, other contents: compiled again, into an entry of its own.
    let other = fixture("fixtures/models/synth/importance.onnx");
    std::fs::copy(root().join(other), &model).unwrap();
    assert_eq!(cached(&model, &cache_arg), (false.into(), true.into()));
    assert_eq!(entries(&cache).len(), 3);
    assert_eq!(cached(&model, &cache_arg), (true.into(), true.into()));
    // And it scores as the new model does without any cache, not as the old one.
    let scored = |extra: &[&str]| {
        with_openvino(
            Cli::new().args(["score", TEXTURED, "--detector-model", DETECTOR_TINY]),
            "fp32",
        )
        .arg("--importance-model")
        .arg(&model)
        .args(extra)
        .run()
        .success()
    };
    let uncached = scored(&["--no-cache"]);
    assert_eq!(scored(&cache_arg)["objects"], uncached["objects"]);
    let old = with_openvino(score(TEXTURED), "fp32")
        .arg("--no-cache")
        .run()
        .success();
    assert_ne!(
        old["objects"], uncached["objects"],
        "the two models must differ"
    );

    // Another precision is another entry.
    let bf16 = with_openvino(
        Cli::new().args(["bench-sessions", TEXTURED, "--repeat", "1"]),
        "bf16",
    )
    .args(["--detector-model", DETECTOR_TINY])
    .arg("--importance-model")
    .arg(&model)
    .args(cache_arg)
    .run()
    .success();
    assert_eq!(bf16["importance_from_cache"], false);
    assert_eq!(entries(&cache).len(), 5);
}

#[test]
fn the_cache_defaults_to_xdg_and_can_be_turned_off() {
    let dir = temp_dir();
    let xdg = dir.path().join("xdg");
    let run = |extra: &[&str]| {
        with_openvino(
            Cli::new().args(["bench-sessions", fixture(TEXTURED), "--repeat", "1"]),
            "fp32",
        )
        .args(["--importance-model", IMPORTANCE_TINY])
        .args(["--detector-model", DETECTOR_TINY])
        .args(extra)
        .env("XDG_CACHE_HOME", &xdg)
        .run()
        .success()
    };
    let off = run(&["--no-cache"]);
    assert_eq!(off["importance_from_cache"], Value::Null);
    let ours = xdg.join("importance-cli");
    assert!(!ours.exists(), "--no-cache wrote {}", ours.display());
    assert_eq!(run(&[])["importance_from_cache"], false);
    assert_eq!(entries(&xdg.join("importance-cli")).len(), 2);
    assert_eq!(run(&[])["detector_from_cache"], true);
    // The tests' own default is in the build tree.
    assert!(test_cache_home().starts_with(env!("CARGO_TARGET_TMPDIR")));
    Cli::new()
        .args(["score", TEXTURED, "--cache-dir", "c", "--no-cache"])
        .run()
        .usage_error();
}

#[test]
fn a_cache_folder_that_cannot_be_made_is_a_warning_not_a_failure() {
    let dir = temp_dir();
    let not_a_folder = write(dir.path(), "file", "");
    let out = with_openvino(score(fixture(TEXTURED)), "fp32")
        .arg("--cache-dir")
        .arg(&not_a_folder)
        .run();
    let scored = out.success();
    assert!(
        out.stderr.contains("cannot create the cache folder")
            && out.stderr.contains("without the cache"),
        "{}",
        out.stderr
    );
    let uncached = with_openvino(score(TEXTURED), "fp32")
        .arg("--no-cache")
        .run()
        .success();
    assert_eq!(scored["objects"], uncached["objects"]);
}

const DEMO: &str = "fixtures/models/synth/importance.onnx";
const DEMO_INT8: &str = "fixtures/models/synth/importance-int8.onnx";
const SYNTH_CLIPS: [&str; 3] = [
    "fixtures/synth/crossing/clip_00001.mp4",
    "fixtures/synth/lead_and_crossing/clip_00000.mp4",
    "fixtures/synth/parked/clip_00000.mp4",
];

/// The int8 demo model against the float one, both in OpenVINO, on the same boxes (the float
/// model's objects as proposals): the export's check (docs/openvino.md) allows 0.1.
#[test]
fn int8_runs_the_int8_demo_model_near_the_float_one() {
    let mut worst = 0.0f64;
    for clip in SYNTH_CLIPS {
        let float = with_openvino(Cli::new().args(["score", fixture(clip)]), "fp32")
            .args([
                "--importance-model",
                DEMO,
                "--detector-model",
                "models/synth/detector.onnx",
            ])
            .run()
            .success();
        let dir = temp_dir();
        let proposals = write(dir.path(), "p.json", &float["objects"].to_string());
        let on_boxes = |model: &str, precision: &str| {
            with_openvino(Cli::new().args(["score", clip]), precision)
                .args(["--importance-model", model])
                .arg("--proposals")
                .arg(&proposals)
                .run()
                .success()
        };
        let (f, q) = (on_boxes(DEMO, "fp32"), on_boxes(fixture(DEMO_INT8), "int8"));
        assert_eq!(q["models"]["importance"]["precision"], "int8");
        assert_eq!(f["models"]["importance"]["precision"], "fp32");
        let a = agreement(&f, &q, 1e-3);
        assert!(a.counts.0 > 0, "{clip}: no objects");
        assert_eq!(a.matched, a.counts.0, "{clip}: {a:?}");
        assert!(a.max_importance <= 0.1, "{clip}: {a:?}");
        worst = worst.max(a.max_importance);
    }
    eprintln!(
        "int8 against fp32 on the synth fixture clips: largest importance difference {worst:.2e}"
    );
    // With a detector the int8 importance model is the only int8 model: the detector runs fp32.
    let whole = with_openvino(Cli::new().args(["score", fixture(SYNTH_CLIPS[0])]), "int8")
        .args(["--importance-model", DEMO_INT8])
        .run();
    let report = whole.success();
    assert_eq!(report["models"]["detector"]["precision"], "fp32");
    assert!(
        whole.stderr.is_empty(),
        "no warning about the detector: {}",
        whole.stderr
    );
}

/// Every clip the project bundles, real dashcam clips included (issue 30, item 27).
const BUNDLED_CLIPS: [&str; 16] = [
    "fixtures/synth/crossing/clip_00001.mp4",
    "fixtures/synth/lead_and_crossing/clip_00000.mp4",
    "fixtures/synth/parked/clip_00000.mp4",
    "fixtures/clips/textured.mp4",
    "fixtures/clips/index.mp4",
    "fixtures/clips/frames",
    "fixtures/pairs/with_lead/clip_00000.mp4",
    "fixtures/pairs/with_lead/clip_00001.mp4",
    "fixtures/pairs/with_lead/clip_00002.mp4",
    "fixtures/pairs/with_lead/clip_00003.mp4",
    "fixtures/pairs/without_lead/clip_00000.mp4",
    "fixtures/pairs/without_lead/clip_00001.mp4",
    "fixtures/pairs/without_lead/clip_00002.mp4",
    "fixtures/pairs/without_lead/clip_00003.mp4",
    "fixtures/real/udacity-lanelines/solidWhiteRight.mp4",
    "fixtures/real/udacity-vehicle-detection/test_video.mp4",
];

/// The int8 demo model in OpenVINO against the float one in ONNX Runtime on every bundled clip,
/// on the same boxes: the demo detector's (fp32), and twelve fixed boxes across the frame (the
/// detector finds little on real roads); as this CPU runs it, and as an AVX2 CPU without VNNI or
/// AMX does (oneDNN's `ONEDNN_MAX_CPU_ISA=AVX2`, no model cache: the copy calibrated on synthetic
/// clips alone was 0.29 off there on index.mp4, 0.09 here). docs/openvino.md gives the figures.
#[test]
fn int8_demo_model_stays_near_the_float_one_on_every_bundled_clip() {
    int8_on_every_bundled_clip(None);
    int8_on_every_bundled_clip(Some("AVX2"));
}

fn int8_on_every_bundled_clip(isa: Option<&str>) {
    let mut worst = (0.0f64, "");
    for clip in BUNDLED_CLIPS {
        let detected = Cli::new()
            .args(["score", fixture(clip), "--importance-model", DEMO])
            .args(["--detector-model", "fixtures/models/synth/detector.onnx"])
            .run()
            .success();
        let (width, height) = (
            num(&detected["frame"]["width"]),
            num(&detected["frame"]["height"]),
        );
        let mut boxes: Vec<Value> = detected["objects"].as_array().cloned().unwrap_or_default();
        for i in 0..12 {
            let (x, y) = ((i % 4) as f64, (i / 4) as f64);
            let bbox = [
                width * (0.05 + 0.22 * x),
                height * (0.2 + 0.22 * y),
                width * (0.05 + 0.22 * x + 0.12 + 0.05 * y),
                height * (0.2 + 0.22 * y + 0.15 + 0.04 * x),
            ];
            boxes.push(serde_json::json!({"box": bbox, "label": "car", "score": 0.9}));
        }
        let dir = temp_dir();
        let proposals = write(dir.path(), "p.json", &Value::Array(boxes).to_string());
        let on_boxes = |cli: Cli, model: &str| {
            cli.args(["--importance-model", model])
                .arg("--proposals")
                .arg(&proposals)
                .run()
                .success()
        };
        let f = on_boxes(Cli::new().args(["score", clip]), DEMO);
        let mut int8 = with_openvino(Cli::new().args(["score", clip]), "int8");
        if let Some(isa) = isa {
            int8 = int8.env("ONEDNN_MAX_CPU_ISA", isa).arg("--no-cache");
        }
        let q = on_boxes(int8, fixture(DEMO_INT8));
        let a = agreement(&f, &q, 1e-3);
        assert_eq!(a.matched, a.counts.0, "{clip}: {a:?}");
        assert!(a.counts.0 >= 12, "{clip}: {a:?}");
        assert!(
            a.max_importance <= 0.1,
            "{clip} (ISA {isa:?}): int8 {:.3} from fp32 ({a:?})",
            a.max_importance
        );
        if a.max_importance > worst.0 {
            worst = (a.max_importance, clip);
        }
    }
    eprintln!(
        "int8 (OpenVINO, ISA {isa:?}) against fp32 (ONNX Runtime) on {} bundled clips: largest \
         importance difference {:.3} ({})",
        BUNDLED_CLIPS.len(),
        worst.0,
        worst.1
    );
}

#[test]
fn int8_of_a_float_model_exits_4() {
    with_openvino(score(fixture(TEXTURED)), "int8")
        .run()
        .failure(
            4,
            &[
                "importance-tiny.onnx",
                "is a float model",
                "export.py quantize",
            ],
        );
}

/// A clip-free model (the one input `boxes`) runs on OpenVINO as on ONNX Runtime.
#[test]
fn a_clip_free_model_runs_and_agrees_with_onnx_runtime() {
    let run = |cli: Cli| {
        cli.args(["--importance-model", fixture(util::BOXES_TINY)])
            .args(["--detector-model", fixture(DETECTOR_TINY)])
            .run()
            .success()
    };
    let ort = run(Cli::new().args(["score", TEXTURED]));
    let ov = run(with_openvino(Cli::new().args(["score", TEXTURED]), "fp32"));
    assert_eq!(ov["models"]["importance"]["backend"], "openvino");
    assert_eq!(ov["window"]["frames"], 1);
    let (a, b) = (
        ort["objects"].as_array().unwrap(),
        ov["objects"].as_array().unwrap(),
    );
    assert!(!a.is_empty() && a.len() == b.len(), "{ort}\n{ov}");
    for (x, y) in a.iter().zip(b) {
        assert!(boxes_apart(x, y) <= BOX_TOL_PX, "{x} {y}");
        let d = (num(&x["importance"]) - num(&y["importance"])).abs();
        assert!(d <= SCORE_TOL, "importance differs by {d}: {x} {y}");
    }
}
