//! The documentation as tests. Every ```console block of README.md and docs/*.md is run by
//! trycmd from the repository root, with the binary cargo built as `importance-cli`, and its
//! output (stdout and stderr together) must match what the page shows: `$ ` starts a command, the
//! lines after it are its output, `? CODE` is its exit status (else 0), `[..]` in a line matches
//! anything (paths, hashes, figures of the machine) and `...` alone on a line matches any lines.
//! A block that only shows commands, or output this machine cannot reproduce, is ```sh or
//! ```text, and is not run.
//!
//! Figures that the prose quotes from a run (the README's synthetic example, the three bundled
//! clips of docs/training.md) are checked below against the same run.

mod util;

use serde_json::Value;
use util::{root, test_cache_home, Cli};

#[test]
fn console_examples_run_and_print_what_the_pages_show() {
    let cases = trycmd::TestCases::new();
    cases
        .register_bin(
            "importance-cli",
            trycmd::cargo::cargo_bin!("importance-cli"),
        )
        .env("XDG_CACHE_HOME", test_cache_home().display().to_string())
        .case("README.md")
        .case("docs/*.md");
    cases.run();
}

const SYNTH_IMPORTANCE: &str = "fixtures/models/synth/importance.onnx";
const SYNTH_DETECTOR: &str = "fixtures/models/synth/detector.onnx";
const SYNTH_CLIPS: [&str; 3] = [
    "fixtures/synth/crossing/clip_00001.mp4",
    "fixtures/synth/lead_and_crossing/clip_00000.mp4",
    "fixtures/synth/parked/clip_00000.mp4",
];

/// `score CLIP` with the synthetic demo models, named by path so that the figures stay those of
/// the demo models whatever the default models are.
fn score_synth(clip: &str) -> Value {
    Cli::new()
        .args(["score", clip])
        .args(["--importance-model", SYNTH_IMPORTANCE])
        .args(["--detector-model", SYNTH_DETECTOR])
        .run()
        .success()
}

fn page(rel: &str) -> String {
    std::fs::read_to_string(root().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// The text of `page` from the line that starts with `start` up to the next blank line.
fn paragraph(page: &str, start: &str) -> String {
    let from = page
        .find(start)
        .unwrap_or_else(|| panic!("no paragraph starting {start:?}"));
    let rest = &page[from..];
    rest[..rest.find("\n\n").unwrap_or(rest.len())].to_string()
}

/// The numbers written in `text` (decimals, with an optional exponent), as written.
fn numbers(text: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut chars = text.char_indices().peekable();
    while let Some((i, c)) = chars.next() {
        let after_word = i > 0 && text[..i].ends_with(|p: char| p.is_alphanumeric() || p == '_');
        if !c.is_ascii_digit() || after_word {
            continue;
        }
        let mut end = i + 1;
        while let Some(&(j, d)) = chars.peek() {
            let exponent = (d == 'e' || d == '-') && text[i..j].contains('.');
            if d.is_ascii_digit() || d == '.' || exponent {
                end = j + d.len_utf8();
                chars.next();
            } else {
                break;
            }
        }
        let literal = text[i..end].trim_end_matches(['.', 'e', '-']);
        if literal.contains('.') {
            found.push(literal.to_string());
        }
    }
    found
}

/// Whether `written` is `value` rounded to the digits written (0.0046 for 0.0046497, 1.2e-7 for
/// 1.19e-7).
fn rounds_to(written: &str, value: f64) -> bool {
    let (mantissa, exponent) = match written.split_once('e') {
        Some((m, e)) => (m, e.parse::<i32>().unwrap_or(0)),
        None => (written, 0),
    };
    let decimals = mantissa.split_once('.').map_or(0, |(_, d)| d.len()) as i32;
    let Ok(number) = written.parse::<f64>() else {
        return false;
    };
    let half_unit = 0.5 * 10f64.powi(exponent - decimals);
    (number - value).abs() <= half_unit * (1.0 + 1e-9)
}

/// Every figure written in `text` is one of `values` at the precision written, and every value
/// of `required` is written.
fn figures_hold(what: &str, text: &str, values: &[f64], required: &[f64]) {
    let written = numbers(text);
    assert!(!written.is_empty(), "{what}: no figures in {text:?}");
    for w in &written {
        assert!(
            values.iter().any(|&v| rounds_to(w, v)),
            "{what}: {w} is none of the figures the run gives, {values:?}\n{text}"
        );
    }
    for &v in required {
        assert!(
            written.iter().any(|w| rounds_to(w, v)),
            "{what}: {v} (from the run) is not written\n{text}"
        );
    }
}

fn importances(report: &Value) -> Vec<f64> {
    report["objects"]
        .as_array()
        .expect("objects")
        .iter()
        .map(|o| o["importance"].as_f64().expect("importance"))
        .collect()
}

#[test]
fn the_figure_checks_notice_a_stale_figure() {
    assert_eq!(
        numbers("car 0.99999, 1.2e-7 and 16 frames (0.0046)."),
        ["0.99999", "1.2e-7", "0.0046"]
    );
    assert!(rounds_to("0.0046", 0.0046497) && rounds_to("1.2e-7", 1.1920929e-7));
    assert!(rounds_to("0.99999", 0.99999464) && rounds_to("0.65", 0.65));
    assert!(!rounds_to("0.0002", 0.00039) && !rounds_to("0.5", 0.65));
}

#[test]
fn the_readme_synthetic_example_quotes_its_run() {
    let report = score_synth(SYNTH_CLIPS[1]);
    let threshold = report["threshold"].as_f64().expect("threshold");
    let scores = importances(&report);
    let text = paragraph(&page("README.md"), "It prints the clip's JSON");
    let mut values = scores.clone();
    values.push(threshold);
    figures_hold("README.md's synthetic example", &text, &values, &values);
}

#[test]
fn the_training_page_quotes_the_three_bundled_clips() {
    let mut values = Vec::new();
    for clip in SYNTH_CLIPS {
        let report = score_synth(clip);
        values.extend(importances(&report));
        values.push(report["threshold"].as_f64().expect("threshold"));
    }
    let text = paragraph(&page("docs/training.md"), "- the lone crossing pedestrian");
    figures_hold(
        "docs/training.md's three bundled clips",
        &text,
        &values,
        &[],
    );
}
