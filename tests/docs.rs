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
fn the_readme_real_road_picture_quotes_its_run() {
    // The caption of the picture at the top: the default (road) models on the real clip.
    let report = Cli::new()
        .args([
            "score",
            "fixtures/real/udacity-vehicle-detection/test_video.mp4",
        ])
        .run()
        .success();
    let threshold = report["threshold"].as_f64().expect("threshold");
    let mut values = importances(&report);
    values.push(threshold);
    let text = paragraph(&page("README.md"), "*The last frame of `fixtures/real/");
    figures_hold("README.md's real-road picture", &text, &values, &values);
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

/// `importance-cli ARGS` from the repository root: its stdout.
fn stdout_of(args: &[&str]) -> String {
    let out = Cli::new().args(args).run();
    assert_eq!(out.code, Some(0), "{args:?}: {}", out.stderr);
    out.stdout
}

/// What the JSON sample of a page shows is what the run gives: every field it shows, with the
/// same value (numbers to 1e-6 relative; a hash cut short with "…" is a prefix; a model's path by
/// its file name, since the folder is the machine's), and each object it shows is one of the run's.
fn sample_matches(at: &str, shown: &Value, run: &Value) {
    match (shown, run) {
        (Value::Object(shown), Value::Object(run)) => {
            for (key, value) in shown {
                let Some(got) = run.get(key) else {
                    panic!("{at}.{key}: not in the output");
                };
                if key == "path" {
                    let name = |v: &Value| {
                        let path = v.as_str().unwrap_or_default().to_string();
                        path.rsplit('/').next().unwrap_or_default().to_string()
                    };
                    assert_eq!(name(value), name(got), "{at}.path");
                } else if key == "objects" {
                    let objects = got.as_array().expect("objects");
                    for (i, object) in value.as_array().expect("objects").iter().enumerate() {
                        let found = objects.iter().any(|o| {
                            std::panic::catch_unwind(|| sample_matches("", object, o)).is_ok()
                        });
                        assert!(
                            found,
                            "{at}.objects[{i}] is none of the run's: {object}\nrun: {got}"
                        );
                    }
                } else {
                    sample_matches(&format!("{at}.{key}"), value, got);
                }
            }
        }
        (Value::Array(shown), Value::Array(run)) => {
            assert_eq!(shown.len(), run.len(), "{at}: length");
            for (i, (a, b)) in shown.iter().zip(run).enumerate() {
                sample_matches(&format!("{at}[{i}]"), a, b);
            }
        }
        (Value::Number(a), Value::Number(b)) => {
            let (a, b) = (
                a.as_f64().unwrap_or(f64::NAN),
                b.as_f64().unwrap_or(f64::NAN),
            );
            assert!(
                (a - b).abs() <= 1e-6 * b.abs().max(1e-6),
                "{at}: shown {a}, the run gives {b}"
            );
        }
        (Value::String(a), Value::String(b)) if a.ends_with('…') => {
            assert!(
                b.starts_with(a.trim_end_matches('…')),
                "{at}: shown {a}, the run gives {b}"
            );
        }
        (a, b) => assert_eq!(a, b, "{at}"),
    }
}

/// The ```json block of `page` after the text `after`, parsed.
fn json_sample(page: &str, after: &str) -> Value {
    let from = page.find(after).unwrap_or_else(|| panic!("no {after:?}"));
    let block = &page[from..];
    let start = block.find("```json\n").expect("a ```json block") + "```json\n".len();
    let end = start + block[start..].find("```").expect("the block's end");
    serde_json::from_str(&block[start..end]).expect("the sample is JSON")
}

#[test]
fn the_json_samples_are_what_the_synthetic_example_prints() {
    let run = score_synth(SYNTH_CLIPS[1]);
    for (rel, after) in [
        (
            "docs/cli.md",
            "The output of the\n[README's synthetic example]",
        ),
        ("README.md", "### The JSON output and `schema_version`"),
    ] {
        let shown = json_sample(&page(rel), after);
        sample_matches(rel, &shown, &run);
    }
}

#[test]
fn the_pages_list_every_subcommand_and_precision() {
    let help = stdout_of(&["--help"]);
    let commands: Vec<&str> = help
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .collect();
    let listed: Vec<String> = commands.iter().map(|c| format!("`{c}`")).collect();
    let words = ["", "One", "Two", "Three", "Four", "Five", "Six", "Seven"];
    let readme = page("README.md");
    let usage = paragraph(&readme, &format!("{} subcommands (", words[commands.len()]));
    for command in &listed {
        assert!(usage.contains(command), "README lacks {command}: {usage}");
    }

    let score_help = stdout_of(&["score", "--help"]);
    let precision = score_help
        .split("--precision <P>")
        .nth(1)
        .and_then(|rest| rest.split("Possible values:").nth(1))
        .expect("--precision's possible values");
    let values: Vec<&str> = precision
        .lines()
        .map(str::trim)
        .take_while(|l| l.is_empty() || l.starts_with("- "))
        .filter_map(|l| l.strip_prefix("- "))
        .map(|l| l.split(':').next().unwrap_or(l).trim())
        .collect();
    let option = format!("--precision {}", values.join("|"));
    assert!(values.len() >= 3, "{values:?}");
    assert!(readme.contains(&option), "README lacks {option}");
    let cli = page("docs/cli.md");
    assert!(
        cli.contains(&format!("`{}`", option.replace('|', "\\|"))),
        "docs/cli.md lacks {option}"
    );
    let field = values.iter().map(|v| format!("`{v}`")).collect::<Vec<_>>();
    let field = format!("{}, {} or {}", field[0], field[1], field[2]);
    assert!(
        cli.contains(&field),
        "docs/cli.md's output fields lack {field}"
    );
}

/// Every page's Markdown files, README first.
fn pages() -> Vec<String> {
    let mut found: Vec<String> = std::fs::read_dir(root().join("docs"))
        .expect("docs/")
        .filter_map(|e| e.ok())
        .map(|e| format!("docs/{}", e.file_name().to_string_lossy()))
        .filter(|p| p.ends_with(".md"))
        .collect();
    found.sort();
    found.insert(0, "README.md".to_string());
    found
}

#[test]
fn every_table_starts_with_its_header_and_is_not_cut() {
    // A paragraph between two rows ends the table: the rows after it show as text.
    for rel in pages() {
        let text = page(&rel);
        let lines: Vec<&str> = text.lines().collect();
        let mut fenced = false;
        for (i, line) in lines.iter().enumerate() {
            if line.trim_start().starts_with("```") {
                fenced = !fenced;
            }
            let row = line.starts_with('|');
            let after_row = i > 0 && lines[i - 1].starts_with('|');
            if fenced || !row || after_row {
                continue;
            }
            let separator = lines.get(i + 1).is_some_and(|l| {
                l.starts_with("|--") || l.starts_with("| --") || l.starts_with("|:-")
            });
            assert!(
                separator,
                "{rel}:{}: a table row without a header above it: {line}",
                i + 1
            );
        }
    }
}

#[test]
fn commands_shown_run_as_written() {
    // `scripts/x.py` runs only if it is executable; the pages run the Python programs through
    // .venv/bin/python, as the README's Development table does.
    for rel in pages() {
        let text = page(&rel);
        let mut fenced = false;
        for (i, line) in text.lines().enumerate() {
            if line.starts_with("```") {
                fenced = line.starts_with("```sh") || line.starts_with("```console");
                fenced &= line.len() > 3;
                continue;
            }
            let command = line.trim_start().trim_start_matches("$ ");
            if !fenced || !command.starts_with("scripts/") {
                continue;
            }
            let program = command.split_whitespace().next().unwrap_or_default();
            let mode = std::fs::metadata(root().join(program)).map(|m| {
                use std::os::unix::fs::PermissionsExt;
                m.permissions().mode()
            });
            assert!(
                mode.is_ok_and(|m| m & 0o111 != 0),
                "{rel}:{}: {program} is not an executable file ({line})",
                i + 1
            );
        }
    }
}

#[test]
fn the_eval_page_shows_what_eval_prints_on_the_fixture_run() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let pred = dir.path().join("pred.jsonl");
    let pred = pred.to_str().expect("a UTF-8 path");
    let batch = Cli::new()
        .args(["batch", "-q", "--out", pred])
        .args(SYNTH_CLIPS.map(|c| c.rsplit_once('/').map_or(c, |(d, _)| d)))
        .args(["--importance-model", SYNTH_IMPORTANCE])
        .args(["--detector-model", SYNTH_DETECTOR])
        .run();
    assert_eq!(batch.code, Some(0), "{}", batch.stderr);
    let splits = ["crossing", "lead_and_crossing", "parked"]
        .map(|s| format!("fixtures/synth/splits/{s}.txt"));
    let mut eval = Cli::new().args(["eval", "--pred", pred, "--gt", "fixtures/synth/gt.jsonl"]);
    for split in &splits {
        eval = eval.args(["--split", split]);
    }
    let out = eval.run();
    assert_eq!(out.code, Some(0), "{}", out.stderr);
    let text = page("docs/eval.md");
    let shown = text
        .split("On stderr:\n\n```text\n")
        .nth(1)
        .and_then(|rest| rest.split("```").next())
        .expect("the fixture run's stderr block");
    assert_eq!(shown, out.stderr, "docs/eval.md's fixture run");
    let report: Value = serde_json::from_str(&out.stdout).expect("eval's JSON");
    assert!(report["ap11"].as_f64().is_some());
    // The threshold the page names is the demo model's.
    let threshold = score_synth(SYNTH_CLIPS[0])["threshold"]
        .as_f64()
        .expect("threshold");
    let named = paragraph(&text, "All predictions (every object");
    let sentence = named
        .split("`importance_threshold`, ")
        .nth(1)
        .expect("the demo model's threshold");
    let written = numbers(sentence).into_iter().next().expect("a figure");
    assert!(
        rounds_to(&written, threshold),
        "docs/eval.md: {written}, the demo model's is {threshold}"
    );
}

/// The number of the row of a Markdown table whose first cell is `name`, in column `column`.
fn table_cell(text: &str, name: &str, column: usize) -> f64 {
    let row = text
        .lines()
        .find(|l| l.split('|').nth(1).is_some_and(|c| c.trim() == name))
        .unwrap_or_else(|| panic!("no row {name:?}"));
    let cell = row.split('|').nth(column + 1).expect("the column");
    let figure = cell
        .trim()
        .trim_matches('*')
        .split_whitespace()
        .next()
        .unwrap_or_default();
    figure
        .parse()
        .unwrap_or_else(|_| panic!("{name}: {cell:?} is not a number"))
}

#[test]
fn figures_quoted_from_other_pages_are_theirs() {
    // README's summary of the ablation: each figure before its phrase is the table's row.
    let readme = page("README.md");
    let summary = paragraph(&readme, "The CLI knows models only through");
    for (phrase, row) in [
        (" for the paper's graph", "paper graph (`--graph paper`)"),
        (" without a\ngraph (", "no graph"),
        (
            " without a graph but with both node cues",
            "no graph + box position + frame pixels",
        ),
        (
            " for the geometric graph with both node cues",
            "geometric graph + box position + frame pixels",
        ),
    ] {
        let before = summary.split(phrase).next().expect("the phrase");
        assert!(before.len() < summary.len(), "README lacks {phrase:?}");
        let written = numbers(before).pop().expect("a figure before the phrase");
        let value = table_cell(&readme, row, 1);
        assert!(
            rounds_to(&written, value),
            "README: {written}{phrase:?}, the table's {row:?} gives {value}"
        );
    }

    // The TOI page's detector time is the benchmark's (row (d), detect), at the size measured.
    let benchmarks = page("docs/benchmarks.md");
    let detect = table_cell(&benchmarks, "(d)", 4);
    assert!(benchmarks.contains("min size 512"));
    let toi = paragraph(&page("docs/toi.md"), "- **Detector**");
    let written = numbers(&toi).into_iter().next().expect("the detect time");
    assert!(
        rounds_to(&written, detect) && toi.contains("min size 512"),
        "docs/toi.md: {toi}"
    );

    // OpenVINO's agreement rows that cite the AMX benchmarks quote its figures.
    let amx = page("docs/benchmarks-amx.md");
    let openvino = page("docs/openvino.md");
    for row in openvino
        .lines()
        .filter(|l| l.ends_with("[benchmarks on AMX](benchmarks-amx.md) |"))
    {
        for figure in row
            .split(|c: char| c.is_whitespace() || c == ';' || c == ',')
            .filter(|w| w.contains("e-"))
        {
            assert!(
                amx.contains(figure),
                "docs/openvino.md quotes {figure}, not in benchmarks-amx.md: {row}"
            );
        }
    }

    // Memory: the pages that give the two savings give the same figures as the code's comments.
    for rel in ["docs/architecture.md", "docs/performance.md"] {
        let text = page(rel).split_whitespace().collect::<Vec<_>>().join(" ");
        for saving in ["about 300 MB less peak RSS", "about 170 MB less"] {
            assert!(text.contains(saving), "{rel} lacks {saving:?}");
        }
    }

    // OpenVINO's unpacked size, in MiB and MB, is the size of .openvino/lib.
    let bytes: u64 = std::fs::read_dir(root().join(".openvino/lib"))
        .expect(".openvino/lib (scripts/fetch_openvino.sh)")
        .filter_map(|e| e.ok()?.metadata().ok())
        .filter(|m| m.is_file())
        .map(|m| m.len())
        .sum();
    let size = format!(
        "{:.0} MiB ({:.0} MB) unpacked",
        bytes as f64 / (1u64 << 20) as f64,
        bytes as f64 / 1e6
    );
    for rel in ["README.md", "docs/openvino.md", "docs/architecture.md"] {
        assert!(page(rel).contains(&size), "{rel} does not say {size:?}");
    }
}

#[test]
fn design_facts_agree_with_the_pages_that_own_them() {
    // OpenVINO's compiled-model cache is used (docs/openvino.md, docs/cli.md, the backend).
    let architecture = page("docs/architecture.md");
    let architecture = architecture
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    assert!(
        !architecture.contains("is not used"),
        "docs/architecture.md says a cache is not used"
    );
    assert!(architecture.contains("compiled-model cache (`CACHE_DIR`) is used"));
    // The demo model is round two's variant, as its metadata says: graph.md names no other.
    let graph = page("docs/graph.md");
    for line in graph
        .lines()
        .filter(|l| l.starts_with('|') && l.contains("**the demo model**"))
    {
        assert!(
            line.contains("position") && line.contains("pixels"),
            "docs/graph.md: {line}"
        );
    }
}
