//! `importance-cli eval` as a user meets it: predictions from `score`, ground truth in JSON
//! lines, the figures on stdout, one-line errors with file and line.

mod util;

use util::{fixture, score, temp_dir, write, Cli};

fn eval(pred: &std::path::Path, gt: &std::path::Path) -> Cli {
    Cli::new()
        .arg("eval")
        .arg("--pred")
        .arg(pred)
        .arg("--gt")
        .arg(gt)
}

#[test]
fn the_top_scored_object_as_ground_truth_gives_ap_one() {
    let dir = temp_dir();
    let clip = fixture("fixtures/clips/textured.mp4");
    let report = score(clip).run().success();
    let top = &report["objects"][0]["box"];
    let pred = write(dir.path(), "pred.jsonl", &report.to_string());
    let gt = write(
        dir.path(),
        "gt.jsonl",
        &format!("{{\"clip\": {}, \"important\": [{top}]}}\n", report["clip"]),
    );
    let plot = dir.path().join("pr.svg");
    let figures = eval(&pred, &gt).arg("--plot").arg(&plot).run().success();
    assert_eq!(figures["schema_version"], 1);
    assert_eq!(figures["ap11"], 1.0);
    assert_eq!(figures["mean_ap11"], 1.0);
    assert_eq!(figures["num_gt"], 1);
    assert_eq!(figures["splits"].as_array().map(Vec::len), Some(0));
    let svg = std::fs::read_to_string(&plot).expect("the plot was written");
    assert!(svg.contains("<svg"), "not an SVG: {svg:.200}");
}

#[test]
fn a_malformed_ground_truth_line_exits_3_naming_file_and_line() {
    let dir = temp_dir();
    let pred = write(
        dir.path(),
        "pred.jsonl",
        "{\"schema_version\":1,\"clip\":\"a.mp4\",\"objects\":[]}\n",
    );
    let gt = write(
        dir.path(),
        "gt.jsonl",
        "{\"clip\": \"a.mp4\", \"important\": []}\n{\"clip\": \"b.mp4\", \"important\": [[5, 0, 1, 1]]}\n",
    );
    eval(&pred, &gt).run().failure(3, &["gt.jsonl:2"]);
}

#[test]
fn a_prediction_for_an_unknown_clip_exits_3() {
    let dir = temp_dir();
    let pred = write(
        dir.path(),
        "pred.jsonl",
        "{\"schema_version\":1,\"clip\":\"elsewhere.mp4\",\"objects\":[]}\n",
    );
    let gt = write(
        dir.path(),
        "gt.jsonl",
        "{\"clip\": \"a.mp4\", \"important\": []}\n",
    );
    eval(&pred, &gt)
        .run()
        .failure(3, &["pred.jsonl:1", "elsewhere.mp4"]);
}

#[test]
fn an_iou_outside_zero_one_is_a_usage_error() {
    let dir = temp_dir();
    let pred = write(dir.path(), "pred.jsonl", "");
    let gt = write(dir.path(), "gt.jsonl", "");
    eval(&pred, &gt)
        .arg("--iou")
        .arg("2")
        .run()
        .failure(2, &["--iou"]);
}

#[test]
fn a_split_without_important_objects_is_warned_about_and_left_out_of_the_mean() {
    let dir = temp_dir();
    let clip = fixture("fixtures/clips/textured.mp4");
    let report = score(clip).run().success();
    let top = &report["objects"][0]["box"];
    // The same record under two names: one clip with its top object important, one with none.
    let mut other = report.clone();
    other["clip"] = "elsewhere.mp4".into();
    let pred = write(dir.path(), "pred.jsonl", &format!("{report}\n{other}\n"));
    let gt = write(
        dir.path(),
        "gt.jsonl",
        &format!(
            "{{\"clip\": {}, \"important\": [{top}]}}\n{{\"clip\": \"elsewhere.mp4\", \"important\": []}}\n",
            report["clip"]
        ),
    );
    let busy = write(dir.path(), "busy.txt", &format!("{}\n", clip));
    let empty = write(dir.path(), "empty.txt", "elsewhere.mp4\n");
    let out = eval(&pred, &gt)
        .arg("--split")
        .arg(&busy)
        .arg("--split")
        .arg(&empty)
        .run();
    let figures = out.success();
    assert_eq!(figures["splits"][0]["ap11"], 1.0);
    assert_eq!(figures["splits"][1]["num_gt"], 0);
    assert_eq!(figures["mean_ap11"], 1.0, "{figures}");
    assert!(
        out.stderr
            .contains("warning: split empty has no ground-truth box"),
        "{}",
        out.stderr
    );
    // Precision is taken at the records' own threshold, which the table names.
    assert!(
        out.stderr.contains(&format!(
            "at importance >= {}, the records' threshold",
            report["threshold"]
        )),
        "{}",
        out.stderr
    );
}
