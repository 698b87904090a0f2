//! The contract's motion input `tracks` (docs/architecture.md, "The model contract"), on the
//! fixture model of scripts/tracks_fixture.py, whose score per slot is
//! sigmoid(A · Σ_h valid_h · (cx − cx_h) + B · Σ_h valid_h + C · x1 + D): the history changes the
//! score, an invalid row counts for nothing, and the same motion seen at 10, 25 and 30 fps gives
//! the same score. Scores are compared within [`TOL`] (the model runs in float32).

mod util;

use importance_cli::model::TracksMeta;
use importance_cli::pipeline::history::{self, Observation};
use importance_cli::pipeline::proposals;
use importance_cli::pipeline::{BoxSource, Histories, Scorer};
use importance_cli::report::json::Report;
use importance_cli::runtime::session::BackendKind;
use importance_cli::video::Target;
use serde_json::Value;
use util::tracks_tiny::{sigmoid, A, B, C, D, MODEL as TRACKS_TINY, TOL};
use util::{fixture, root, temp_dir, write, Cli};

const TRACKS_STEPS: &str = "fixtures/models/broken/importance-tracks-steps.onnx";
const TEXTURED: &str = "fixtures/clips/textured.mp4";
const SHORT10: &str = "fixtures/clips/short10.mp4";
/// scripts/tracks_fixture.py's H and step.
const META: TracksMeta = TracksMeta {
    steps: 4,
    step_s: 0.1,
};

/// Three boxes in pixels of the fixture clips, best detector score first.
const PROPOSALS: &str = r#"[{"box":[10,20,200,180],"label":"car","score":0.9},
    {"box":[300,150,420,340],"label":"person","score":0.8},
    {"box":[500,100,630,300],"label":"truck","score":0.7}]"#;

/// The fixture's score of a box with these history rows.
fn expected(box_norm: [f32; 4], rows: &[[f32; 5]]) -> f64 {
    let cx = |b: &[f32]| (f64::from(b[0]) + f64::from(b[2])) / 2.0;
    let valid: f64 = rows.iter().map(|r| f64::from(r[4])).sum();
    let moved: f64 = rows
        .iter()
        .map(|r| f64::from(r[4]) * (cx(&box_norm) - cx(r)))
        .sum();
    sigmoid(A * moved + B * valid + C * f64::from(box_norm[0]) + D)
}

/// The score with no history at all.
fn masked(box_norm: [f32; 4]) -> f64 {
    expected(box_norm, &[])
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn box_norm(object: &Value) -> [f32; 4] {
    std::array::from_fn(|k| num(&object["box_norm"][k]) as f32)
}

fn assert_masked(record: &Value) {
    let objects = record["objects"].as_array().expect("objects");
    assert_eq!(objects.len(), 3, "{record}");
    for o in objects {
        let (got, want) = (num(&o["importance"]), masked(box_norm(o)));
        assert!((got - want).abs() <= TOL, "{got} vs masked {want}: {o}");
    }
}

/// A stream's history, filled as its tracks grow: static boxes (the proposals file's, every
/// frame) have rows as far back as they have been seen, at 30 fps one row per 3 frames.
fn assert_history_grows(record: &Value) {
    let k = record["frame"]["index"].as_u64().expect("frame.index");
    let valid = (k / 3).min(META.steps as u64) as usize;
    let objects = record["objects"].as_array().expect("objects");
    assert_eq!(objects.len(), 3, "{record}");
    for o in objects {
        let b = box_norm(o);
        let rows = vec![[b[0], b[1], b[2], b[3], 1.0]; valid];
        let (got, want) = (num(&o["importance"]), expected(b, &rows));
        assert!((got - want).abs() <= TOL, "frame {k}: {got} vs {want}: {o}");
    }
}

#[test]
fn the_history_is_masked_from_the_first_frame_on_and_filled_by_the_tracks() {
    let dir = temp_dir();
    let proposals = write(dir.path(), "p.json", PROPOSALS);
    let cli = |cmd: &str, clip: &str| {
        Cli::new()
            .args([
                cmd,
                fixture(clip),
                "--importance-model",
                fixture(TRACKS_TINY),
            ])
            .arg("--proposals")
            .arg(&proposals)
    };
    let report = cli("score", TEXTURED).run().success();
    assert_eq!(report["window"]["frames"], 1, "{report}");
    assert_masked(&report);
    // `stream` scores every frame from the first on, the short history masked, then each
    // object's track (#34 item 1) fills it.
    let out = cli("stream", SHORT10).args(["--stride", "1"]).run();
    assert_eq!(out.code, Some(0), "{out:?}");
    let records: Vec<Value> = out
        .stdout
        .lines()
        .map(|line| serde_json::from_str(line).expect("a JSON line"))
        .collect();
    assert_eq!(records.len(), 10, "{}", out.stdout);
    assert_eq!(records[0]["frame"]["index"], 0);
    assert_masked(&records[0]);
    records.iter().for_each(assert_history_grows);
}

#[test]
fn a_model_whose_history_steps_contradict_its_graph_exits_4() {
    Cli::new()
        .args(["score", fixture(TEXTURED)])
        .args(["--importance-model", fixture(TRACKS_STEPS)])
        .args(["--detector-model", fixture(util::DETECTOR_TINY)])
        .run()
        .failure(
            4,
            &[
                "importance-tracks-steps.onnx",
                "`tracks` dimension 2 (H) is 4 but the metadata says history_steps = 6",
                "expected an importance model (contract v1",
            ],
        );
}

fn scorer(backend: BackendKind) -> (Scorer, tempfile::TempDir) {
    let dir = temp_dir();
    let proposals = write(dir.path(), "p.json", PROPOSALS);
    let settings = util::settings(
        &root().join(fixture(TRACKS_TINY)),
        BoxSource::Proposals(proposals),
        backend,
    );
    (Scorer::new(&settings).expect("the scorer"), dir)
}

/// A box that moves right and grows with a slow wobble (normalised coordinates, `t` seconds).
fn moving(t: f64) -> [f32; 4] {
    let x = 0.3 + 0.12 * t + 0.01 * (2.0 * t).sin();
    [x, 0.4, x + 0.1 + 0.01 * t, 0.6].map(|v| v as f32)
}

/// A candidate's history rows as sampled, and its box now.
type Sampled = (Vec<[f32; 5]>, [f32; 4]);

/// The three candidates scored at frame 9 of the textured clip (t_target = its timestamp), the
/// first seen moving at `fps` for 0.6 s before, the second standing still for as long, the
/// third seen only now. Returns the report and each candidate's rows and box.
fn scored(scorer: &mut Scorer, fps: f64) -> (Report, Vec<Sampled>) {
    let mut prepared = scorer
        .preparer()
        .prepare(&root().join(TEXTURED), Target::Frame(9))
        .expect("prepared");
    let t = prepared.target.timestamp_s;
    let candidates = scorer.candidates(&mut prepared, None).expect("candidates");
    let (width, height) = (prepared.target.width, prepared.target.height);
    let now: Vec<[f32; 4]> = candidates
        .proposals
        .iter()
        .map(|p| proposals::normalise(p.box_px, width, height).1)
        .collect();
    let past = |f: &dyn Fn(f64) -> [f32; 4]| -> Vec<Observation> {
        let frames = (0.6 * fps).round() as i32;
        (0..=frames)
            .rev()
            .map(|k| {
                let dt = f64::from(k) / fps;
                Observation {
                    timestamp_s: t - dt,
                    box_norm: f(-dt),
                }
            })
            .collect()
    };
    // The first candidate's box now is its own; its past is `moving` shifted to end there.
    let first = now[0];
    let shift = |b: [f32; 4]| -> [f32; 4] {
        let m0 = moving(0.0);
        std::array::from_fn(|k| first[k] + (b[k] - m0[k]))
    };
    let tracks = [
        past(&|dt| shift(moving(dt))),
        past(&|_| now[1]),
        vec![Observation {
            timestamp_s: t,
            box_norm: now[2],
        }],
    ];
    let observations: Vec<&[Observation]> = tracks.iter().map(Vec::as_slice).collect();
    let rows = tracks
        .iter()
        .zip(&now)
        .map(|(track, b)| (history::sample(track, t, &META, 1.0 / fps), *b))
        .collect();
    let histories = Histories {
        frame_interval_s: 1.0 / fps,
        observations: &observations,
    };
    let report = scorer
        .score_candidates(prepared, candidates, Some(histories))
        .expect("scored");
    (report, rows)
}

/// The object of `report` whose box is `b`.
fn importance_of(report: &Report, b: [f32; 4]) -> f64 {
    let found = report
        .objects
        .iter()
        .find(|o| o.box_norm.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-6))
        .unwrap_or_else(|| panic!("no object at {b:?} in {:?}", report.objects));
    f64::from(found.importance)
}

fn the_history_reaches_the_model(backend: BackendKind) {
    let (mut scorer, _dir) = scorer(backend);
    assert_eq!(scorer.tracks(), Some(META));
    let by_fps: Vec<Vec<f64>> = [10.0, 25.0, 30.0]
        .into_iter()
        .map(|fps| {
            let (report, rows) = scored(&mut scorer, fps);
            rows.iter()
                .map(|(rows, b)| {
                    let got = importance_of(&report, *b);
                    let want = expected(*b, rows);
                    assert!(
                        (got - want).abs() <= TOL,
                        "{fps} fps: {got} vs {want}, rows {rows:?}"
                    );
                    got
                })
                .collect()
        })
        .collect();
    let (_, rows) = scored(&mut scorer, 10.0);
    let boxes: Vec<[f32; 4]> = rows.iter().map(|(_, b)| *b).collect();
    // The moving box's history raises its score well above the masked one; the still box's
    // full history counts B · H; the box seen only now has all rows invalid: masked.
    let first = &by_fps[0];
    assert!(first[0] - masked(boxes[0]) > 0.1, "{first:?}");
    assert!((first[1] - masked(boxes[1])).abs() > 0.1, "{first:?}");
    assert!(
        (first[1] - sigmoid(B * 4.0 + C * f64::from(boxes[1][0]) + D)).abs() <= TOL,
        "{first:?}"
    );
    assert!((first[2] - masked(boxes[2])).abs() <= TOL, "{first:?}");
    assert!(rows[2].0.iter().all(|r| r == &[0.0; 5]), "{:?}", rows[2]);
    // The same motion at 10, 25 and 30 fps: the same scores. The rows differ by at most the
    // interpolation's error (dt² / 8 · |x''| < 1e-5 here); through A = 5 and four rows that
    // moves a score by less than 1e-4.
    for (fps, scores) in [(25, &by_fps[1]), (30, &by_fps[2])] {
        for (slot, (a, b)) in first.iter().zip(scores.iter()).enumerate() {
            assert!(
                (a - b).abs() <= 1e-4,
                "slot {slot}: 10 fps {a}, {fps} fps {b}"
            );
        }
    }
}

#[test]
fn the_history_reaches_the_model_through_onnx_runtime() {
    the_history_reaches_the_model(BackendKind::Ort);
}

#[cfg(feature = "openvino")]
#[test]
fn the_history_reaches_the_model_through_openvino() {
    the_history_reaches_the_model(BackendKind::OpenVino);
}
