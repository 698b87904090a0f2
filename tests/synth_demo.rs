//! The bundled demo models (models/synth/, `--models synth`, trained on synth.py
//! clips) on the three bundled synthetic clips: a pedestrian crossing with no lead car, a lead car
//! in front of crossing pedestrians, and only parked cars. The objects that synth.py's rules call
//! important must be found, marked `important`, and get the highest importance of all objects of
//! the three clips (as in the 11-point AP, ranking is across clips); no other object is marked.

mod util;

use serde_json::Value;
use util::{fixture, iou, root, Cli};

const CLIPS: [&str; 3] = [
    "fixtures/synth/crossing",
    "fixtures/synth/lead_and_crossing",
    "fixtures/synth/parked",
];

/// The first (only) line of a clip's labels.jsonl, as synth.py wrote it.
fn labels(dir: &str) -> Value {
    let path = root().join(fixture(&format!("{dir}/labels.jsonl")));
    let text = std::fs::read_to_string(&path).expect("labels.jsonl is readable");
    let line = text.lines().next().expect("labels.jsonl has a line");
    serde_json::from_str(line).expect("labels.jsonl holds JSON")
}

fn corners(v: &Value) -> [f64; 4] {
    let get = |i: usize| v[i].as_f64().expect("a box holds four numbers");
    [get(0), get(1), get(2), get(3)]
}

/// One scored object: its clip, what the rules say of it (the kind of the important object it
/// matches, if any), its importance and whether the CLI marked it important.
struct Scored {
    clip: String,
    important_kind: Option<String>,
    importance: f64,
    marked: bool,
}

fn score_all() -> (Vec<Scored>, usize) {
    let mut scored = Vec::new();
    let mut important_total = 0;
    for dir in CLIPS {
        let truth = labels(dir);
        let clip = format!(
            "{dir}/{}",
            truth["clip"].as_str().expect("labels name the clip")
        );
        let report = Cli::new()
            .args(["score", fixture(&clip), "--models", "synth"])
            .run()
            .success();
        assert_eq!(
            report["models"]["importance"]["trained"], true,
            "demo model trained"
        );
        let important: Vec<(String, [f64; 4])> = truth["objects"]
            .as_array()
            .expect("labels list objects")
            .iter()
            .filter(|o| o["important"] == true)
            .map(|o| {
                (
                    o["kind"].as_str().unwrap_or("?").to_owned(),
                    corners(&o["box"]),
                )
            })
            .collect();
        important_total += important.len();
        let objects = report["objects"]
            .as_array()
            .expect("the report lists objects");
        for (kind, gt) in &important {
            assert!(
                objects.iter().any(|o| iou(corners(&o["box"]), *gt) > 0.5),
                "{clip}: the detector missed the important {kind} at {gt:?}: {objects:#?}"
            );
        }
        for o in objects {
            let kind = important
                .iter()
                .find(|(_, gt)| iou(corners(&o["box"]), *gt) > 0.5)
                .map(|(kind, _)| kind.clone());
            scored.push(Scored {
                clip: clip.clone(),
                important_kind: kind,
                importance: o["importance"].as_f64().expect("importance is a number"),
                marked: o["important"].as_bool().expect("important is a bool"),
            });
        }
    }
    (scored, important_total)
}

#[test]
fn the_objects_the_rules_call_important_rank_highest_and_are_marked() {
    let (scored, important_total) = score_all();
    // The crossing pedestrian (no lead car) and the lead car in front of crossing pedestrians;
    // nothing in the parked-cars clip.
    assert_eq!(important_total, 2, "the fixture labels changed");
    let (important, others): (Vec<&Scored>, Vec<&Scored>) =
        scored.iter().partition(|s| s.important_kind.is_some());
    let describe = |s: &Scored| {
        format!(
            "{} {:?} importance {:.3} marked {}",
            s.clip, s.important_kind, s.importance, s.marked
        )
    };
    let lowest = important
        .iter()
        .min_by(|a, b| a.importance.total_cmp(&b.importance))
        .expect("important objects were found");
    let highest_other = others
        .iter()
        .max_by(|a, b| a.importance.total_cmp(&b.importance))
        .expect("the clips have unimportant objects");
    assert!(
        lowest.importance > highest_other.importance,
        "an object the rules call unimportant ({}) outranks an important one ({})",
        describe(highest_other),
        describe(lowest)
    );
    for s in &important {
        assert!(s.marked, "not marked important: {}", describe(s));
    }
    for s in &others {
        assert!(
            !s.marked,
            "marked important against the rules: {}",
            describe(s)
        );
    }
}
