//! The tracker on the real dashcam clips of fixtures/real/ with the default road models (issue
//! 34): each hand-labelled car of fixtures/real/labels/track_ids.json keeps one track id through
//! the clip while visible. `stream --stride 1` runs every frame; at each labelled frame the
//! record's object that overlaps the labelled box most (IoU ≥ 0.5) must be there and carry the
//! car's id. Ids are never reused, so one id at every labelled frame, the first and the last
//! included, is one id throughout; two cars never share one.

mod util;

use serde_json::Value;
use util::{iou, read_jsonl, root, temp_dir, Cli};

const IOU: f64 = 0.5;

fn boxed(v: &Value) -> [f64; 4] {
    let get = |i: usize| v[i].as_f64().unwrap_or_else(|| panic!("not a box: {v}"));
    [get(0), get(1), get(2), get(3)]
}

/// Per labelled frame of one car: the frame and the track id of the record's object on it.
fn ids_of(car: &Value, records: &[Value]) -> Vec<(u64, u64)> {
    let name = car["car"].as_str().expect("car");
    let boxes = car["boxes"].as_object().expect("boxes");
    assert!(boxes.len() >= 5, "{name}: at least 5 labelled frames");
    boxes
        .iter()
        .map(|(frame, b)| {
            let frame: u64 = frame.parse().expect("a frame number");
            let record = records
                .iter()
                .find(|r| r["frame"]["index"].as_u64() == Some(frame))
                .unwrap_or_else(|| panic!("{name}: no record of frame {frame}"));
            let label = boxed(b);
            let best = record["objects"]
                .as_array()
                .expect("objects")
                .iter()
                .map(|o| (iou(boxed(&o["box"]), label), o))
                .max_by(|a, b| a.0.total_cmp(&b.0));
            match best {
                Some((overlap, o)) if overlap >= IOU => {
                    (frame, o["track_id"].as_u64().expect("track_id"))
                }
                _ => panic!("{name}: frame {frame}: no object at IoU >= {IOU} with {label:?}"),
            }
        })
        .collect()
}

#[test]
fn each_labelled_car_keeps_one_id_while_visible() {
    let text = std::fs::read_to_string(root().join("fixtures/real/labels/track_ids.json"))
        .expect("the labels are readable");
    let labels: Value = serde_json::from_str(&text).expect("the labels are JSON");
    let clips = labels["clips"].as_object().expect("clips");
    assert_eq!(clips.len(), 2, "both real clips");
    let dir = temp_dir();
    for (clip, cars) in clips {
        let lines = dir.path().join("s.jsonl");
        let run = Cli::new()
            .args(["stream", &format!("fixtures/real/{clip}"), "--stride", "1"])
            .arg("--out")
            .arg(&lines)
            .run();
        assert_eq!(run.code, Some(0), "{clip}: {}", run.stderr);
        let records = read_jsonl(&lines);
        let mut seen: Vec<(u64, &str)> = Vec::new();
        for car in cars.as_array().expect("cars") {
            let name = car["car"].as_str().expect("car");
            let ids = ids_of(car, &records);
            let first = ids[0].1;
            assert!(
                ids.iter().all(|&(_, id)| id == first),
                "{clip}: {name}: ids (frame, id) {ids:?}"
            );
            if let Some((_, other)) = seen.iter().find(|(id, _)| *id == first) {
                panic!("{clip}: {name} and {other} share track {first}");
            }
            seen.push((first, name));
        }
    }
}
