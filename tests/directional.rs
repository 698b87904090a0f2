//! The directional test on paired scenes (fixtures/pairs/, synth.py seed 3000,
//! `lead_and_crossing`, and the same clips made with `--without-lead`): the two clips of a pair
//! differ only in whether a lead car stands between the ego vehicle and the crossing pedestrians.
//! With the labelled boxes as proposals (so that only the importance model is measured), the
//! bundled demo model must give the crossing pedestrians a lower importance when the car is
//! there, and rank the car above every one of them.

mod util;

use serde_json::{json, Value};
use util::{fixture, root, temp_dir, write, Cli};

const PAIRS: &str = "fixtures/pairs";

/// The label records of one half of the pairs, as synth.py wrote them.
fn labels(half: &str) -> Vec<Value> {
    let path = root().join(fixture(&format!("{PAIRS}/{half}/labels.jsonl")));
    let text = std::fs::read_to_string(&path).expect("labels.jsonl is readable");
    text.lines()
        .map(|line| serde_json::from_str(line).expect("labels.jsonl holds JSON"))
        .collect()
}

/// (kind, importance) of every labelled object of a clip, scored with its labelled boxes.
fn scored(half: &str, record: &Value) -> Vec<(String, f64)> {
    let objects = record["objects"].as_array().expect("labels list objects");
    let proposals: Vec<Value> = objects
        .iter()
        .map(|o| json!({"box": o["box"], "label": o["label"], "score": 1.0}))
        .collect();
    let dir = temp_dir();
    let file = write(
        dir.path(),
        "proposals.json",
        &Value::from(proposals).to_string(),
    );
    let clip = format!(
        "{PAIRS}/{half}/{}",
        record["clip"].as_str().expect("a clip name")
    );
    let report = Cli::new()
        .args(["score", fixture(&clip), "--models", "synth", "--proposals"])
        .arg(&file)
        .run()
        .success();
    let out = report["objects"]
        .as_array()
        .expect("the report lists objects");
    assert_eq!(out.len(), objects.len(), "{clip}: one output per proposal");
    objects
        .iter()
        .map(|o| {
            // The output keeps the proposals' boxes; find each labelled object's own record.
            let hit = out
                .iter()
                .find(|r| {
                    (0..4).all(|i| {
                        (r["box"][i].as_f64().unwrap_or(f64::NAN)
                            - o["box"][i].as_f64().unwrap_or(f64::NAN))
                        .abs()
                            < 0.01
                    })
                })
                .unwrap_or_else(|| panic!("{clip}: no output for the box {}", o["box"]));
            (
                o["kind"].as_str().unwrap_or("?").to_owned(),
                hit["importance"].as_f64().expect("importance is a number"),
            )
        })
        .collect()
}

fn of_kind(objects: &[(String, f64)], kind: &str) -> Vec<f64> {
    objects
        .iter()
        .filter(|(k, _)| k == kind)
        .map(|(_, s)| *s)
        .collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn a_lead_car_in_front_lowers_the_crossing_pedestrians_and_outranks_them() {
    let with_lead = labels("with_lead");
    let without_lead = labels("without_lead");
    assert_eq!(with_lead.len(), 4, "the fixture pairs changed");
    assert_eq!(with_lead.len(), without_lead.len());
    for (a, b) in with_lead.iter().zip(&without_lead) {
        assert_eq!(a["clip"], b["clip"], "pairs are matched by clip name");
        let with_car = scored("with_lead", a);
        let without_car = scored("without_lead", b);
        let pedestrians_with = of_kind(&with_car, "crossing_pedestrian");
        let pedestrians_without = of_kind(&without_car, "crossing_pedestrian");
        let car = of_kind(&with_car, "lead_car");
        assert!(
            !pedestrians_with.is_empty() && !pedestrians_without.is_empty() && car.len() == 1,
            "{}: each half has crossing pedestrians and the car half one lead car",
            a["clip"]
        );
        assert!(
            mean(&pedestrians_with) < mean(&pedestrians_without),
            "{}: pedestrians {pedestrians_with:?} with the car, {pedestrians_without:?} without",
            a["clip"]
        );
        let top_pedestrian = pedestrians_with.iter().copied().fold(f64::MIN, f64::max);
        assert!(
            car[0] > top_pedestrian,
            "{}: the lead car ({:.3}) must outrank the pedestrians behind it {pedestrians_with:?}",
            a["clip"],
            car[0]
        );
    }
}
