//! Newcomer traps (issue 30, items 8 and 15–25): what a new user runs into, and that each now
//! behaves as they would expect or says what to do. Runs the real binary with the tiny models.

mod util;

use std::fs;
use std::path::Path;

use util::{fixture, root, score, temp_dir, write, Cli, DETECTOR_TINY, IMPORTANCE_TINY};

const TEXTURED: &str = "fixtures/clips/textured.mp4";
const FRAMES: &str = "fixtures/clips/frames";

fn tiny(cli: Cli) -> Cli {
    cli.args(["--importance-model", fixture(IMPORTANCE_TINY)])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
}

fn batch() -> Cli {
    tiny(Cli::new().arg("batch"))
}

fn stream(clip: &str) -> Cli {
    tiny(Cli::new().args(["stream", clip]))
}

fn copy_dir(from: &str, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for entry in fs::read_dir(root().join(fixture(from))).unwrap() {
        let entry = entry.unwrap();
        fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
}

/// A usage error (exit 2) of the program, not clap: one line, `usage:` first, where to look last.
fn usage_line(out: &util::Outcome, needle: &str) {
    out.failure(2, &[needle]);
    assert!(
        out.stderr.starts_with("importance-cli: usage: ")
            && out.stderr.trim_end().ends_with("--help)"),
        "not one usage prefix and tail: {}",
        out.stderr
    );
}

// --- 8: one prefix for one exit code ----------------------------------------------------------

#[test]
fn every_usage_error_reads_usage_and_ends_with_where_to_look() {
    let dir = temp_dir();
    let clip = fixture(TEXTURED);
    usage_line(&stream(clip).arg("--pad-short").run(), "--pad-short");
    usage_line(
        &score(clip).args(["--precision", "bf16"]).run(),
        "--precision bf16",
    );
    usage_line(
        &score(clip).args(["--draw", "x.gif"]).run(),
        ".png, .jpg or .jpeg",
    );
    usage_line(
        &stream(clip).args(["--out", clip]).run(),
        "that is the input",
    );
    let out = dir.path().join("out.jsonl");
    batch().arg(clip).arg("--out").arg(&out).run();
    let refused = batch()
        .arg(clip)
        .arg("--out")
        .arg(&out)
        .args(["--threshold", "0.9"])
        .run();
    usage_line(&refused, "threshold");
    // clap's own, for a value it rejects without printing the usage.
    let shell = Cli::new().args(["completions", "nushell"]).run();
    shell.usage_error();
    assert!(
        shell
            .stderr
            .contains("(importance-cli completions <SHELL>; see --help)"),
        "{}",
        shell.stderr
    );
}

// --- 15: a folder of videos given to score ----------------------------------------------------

#[test]
fn score_on_a_folder_of_videos_says_that_batch_scores_them() {
    let dir = temp_dir();
    fs::copy(root().join(fixture(TEXTURED)), dir.path().join("a.mp4")).unwrap();
    let folder = dir.path().to_str().unwrap();
    score(folder).run().failure(
        3,
        &[
            "no png/jpg images",
            "1 video file",
            "importance-cli batch DIR",
        ],
    );
    // Images and a video: the images are the clip, and the note says so.
    let both = dir.path().join("both");
    copy_dir(FRAMES, &both);
    fs::copy(root().join(fixture(TEXTURED)), both.join("a.mp4")).unwrap();
    let out = score(both.to_str().unwrap()).run();
    out.success();
    assert!(
        out.stderr.contains("scored its png/jpg images") && out.stderr.contains("1 video file"),
        "{}",
        out.stderr
    );
}

// --- 16: batch's directory walk ---------------------------------------------------------------

#[test]
fn batch_takes_more_containers_and_counts_what_it_skips() {
    let dir = temp_dir();
    let clips = dir.path().join("clips");
    fs::create_dir_all(&clips).unwrap();
    fs::copy(root().join(fixture(TEXTURED)), clips.join("a.mp4")).unwrap();
    fs::copy(root().join(fixture(TEXTURED)), clips.join("b.ts")).unwrap();
    write(&clips, "c.gif", "GIF89a");
    write(&clips, "notes.md", "labels are not clips");
    let out = batch().arg(&clips).args(["--out", "-"]).run();
    assert_eq!(out.code, Some(0), "{}", out.stderr);
    assert_eq!(out.stdout.lines().count(), 2, "{}", out.stdout);
    assert!(out.stdout.contains("b.ts"), "{}", out.stdout);
    assert!(
        out.stderr.contains("note: skipped 1 file (.gif 1)") && !out.stderr.contains(".md"),
        "{}",
        out.stderr
    );
}

// --- 17: --frame too early --------------------------------------------------------------------

#[test]
fn a_frame_too_early_for_the_window_names_frame() {
    score(fixture(TEXTURED))
        .args(["--frame", "10"])
        .run()
        .failure(
            3,
            &[
                "--frame 10",
                "only 11 frames",
                "need 16",
                "--frame 15 or later",
                "--pad-short",
            ],
        );
    score(fixture(FRAMES))
        .args(["--frame", "3"])
        .run()
        .failure(3, &["--frame 3", "--frame 15 or later"]);
}

// --- 18, 19: stream ---------------------------------------------------------------------------

#[test]
fn stream_does_not_offer_pad_short() {
    let help = Cli::new().args(["stream", "--help"]).run();
    assert_eq!(help.code, Some(0));
    assert!(!help.stdout.contains("--pad-short"), "{}", help.stdout);
    let score_help = Cli::new().args(["score", "--help"]).run();
    assert!(score_help.stdout.contains("--pad-short"));
}

#[test]
fn stream_on_a_clip_shorter_than_one_stride_says_what_it_scored() {
    // 30 frames at 30 fps, stride 30: only frame 15 is a target.
    let out = stream(fixture(TEXTURED)).run();
    assert_eq!(out.code, Some(0), "{}", out.stderr);
    assert_eq!(out.stdout.lines().count(), 1);
    assert!(
        out.stderr.contains("1 target frame (15) in 30 frames")
            && out.stderr.contains("--stride 30"),
        "{}",
        out.stderr
    );
    // With targets to spare, no note.
    let out = stream(fixture(TEXTURED)).args(["--stride", "5"]).run();
    assert_eq!(out.stdout.lines().count(), 3);
    assert!(!out.stderr.contains("target frame"), "{}", out.stderr);
}

// --- 20: --jobs -------------------------------------------------------------------------------

#[test]
fn a_capped_jobs_count_is_noted_like_threads() {
    let out = batch()
        .arg(fixture(TEXTURED))
        .args(["--out", "-", "--jobs", "1000"])
        .run();
    assert_eq!(out.code, Some(0), "{}", out.stderr);
    assert!(
        out.stderr.contains("note: --jobs 1000 capped to"),
        "{}",
        out.stderr
    );
}

// --- 21: --draw into a missing folder ---------------------------------------------------------

#[test]
fn draw_into_a_missing_folder_fails_before_any_work() {
    // Before the models load: a missing model would otherwise be the error.
    Cli::new()
        .args([
            "score",
            fixture(TEXTURED),
            "--draw",
            "/missing-folder/x.png",
        ])
        .args(["--importance-model", "/missing-model.onnx"])
        .run()
        .failure(
            1,
            &["draw: /missing-folder/x.png: no such folder /missing-folder"],
        );
}

// --- 22, 23: eval -----------------------------------------------------------------------------

fn synth_predictions(dir: &Path) -> String {
    let pred = dir.join("pred.jsonl");
    let out = batch()
        .arg(fixture("fixtures/synth"))
        .arg("--out")
        .arg(&pred)
        .arg("-q")
        .run();
    assert_eq!(out.code, Some(0), "{}", out.stderr);
    pred.to_str().unwrap().to_string()
}

#[test]
fn eval_says_it_reads_one_record_per_line_and_which_file_was_which() {
    let dir = temp_dir();
    let pretty = score(fixture("fixtures/synth/crossing/clip_00001.mp4"))
        .arg("--pretty")
        .run();
    let pretty_file = write(dir.path(), "pretty.json", &pretty.stdout);
    let gt = fixture("fixtures/synth/gt.jsonl");
    Cli::new()
        .args(["eval", "--gt", gt, "--pred"])
        .arg(&pretty_file)
        .run()
        .failure(
            3,
            &[
                "pretty.json:1: malformed line",
                "one JSON record per line",
                "without --pretty",
            ],
        );

    let pred = synth_predictions(dir.path());
    Cli::new()
        .args(["eval", "--pred", gt, "--gt", &pred])
        .run()
        .failure(
            3,
            &[
                "pred.jsonl:1",
                "a prediction record",
                "read as the ground truth (--gt)",
                "swapped",
            ],
        );
}

#[test]
fn eval_key_stem_on_clips_that_share_a_stem_says_to_match_by_path() {
    let dir = temp_dir();
    let pred = synth_predictions(dir.path());
    let gt = fixture("fixtures/synth/gt.jsonl");
    Cli::new()
        .args(["eval", "--pred", &pred, "--gt", gt, "--key", "stem"])
        .run()
        .failure(
            3,
            &[
                "duplicate clip",
                "two clips have this file stem",
                "use --key path",
            ],
        );
    // A clip under another folder: no hint to a --key stem that cannot match these clips.
    let moved = fs::read_to_string(&pred)
        .unwrap()
        .replace("fixtures/synth/", "elsewhere/synth/");
    let moved = write(dir.path(), "moved.jsonl", &moved);
    let out = Cli::new()
        .args(["eval", "--gt", gt, "--pred"])
        .arg(&moved)
        .run();
    out.failure(3, &["is not in the ground truth", "--key stem cannot help"]);
    assert!(!out.stderr.contains("try --key stem"), "{}", out.stderr);
}

// --- 24, 25: batch's resume and shards --------------------------------------------------------

#[test]
fn a_resume_refused_for_another_threshold_says_it_is_the_threshold() {
    let dir = temp_dir();
    let out = dir.path().join("r.jsonl");
    let first = batch().arg(fixture(TEXTURED)).arg("--out").arg(&out).run();
    assert_eq!(first.code, Some(0), "{}", first.stderr);
    let refused = batch()
        .arg(fixture(TEXTURED))
        .arg("--out")
        .arg(&out)
        .args(["--threshold", "0.9"])
        .run();
    refused.failure(
        2,
        &[
            "threshold",
            "(this run: 0.9)",
            "two thresholds' `important` flags",
        ],
    );
    assert!(!refused.stderr.contains("two models"), "{}", refused.stderr);
}

#[test]
fn an_empty_shard_says_so() {
    let mut empty = 0;
    for k in 0..3 {
        let shard = format!("{k}/3");
        let out = batch()
            .arg(fixture(TEXTURED))
            .args(["--out", "-", "--shard", &shard])
            .run();
        assert_eq!(out.code, Some(0), "{}", out.stderr);
        let note = format!("note: shard {shard} holds none of the 1 clip found");
        assert_eq!(
            out.stdout.is_empty(),
            out.stderr.contains(&note),
            "{shard}: {}",
            out.stderr
        );
        empty += usize::from(out.stdout.is_empty());
    }
    assert_eq!(empty, 2);
}
