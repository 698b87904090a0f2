//! Fuzzing of the hand-written parsers: the ONNX protobuf reader for `metadata_props`
//! ([`onnx_metadata`]), the `--proposals` file ([`parse_proposals`]) and batch records
//! ([`parse_record`], [`parse_existing`]).
//!
//! Each parser gets inputs made by mutating real ones (bit flips, byte changes, cuts, splices,
//! repeated and inserted runs, interesting numbers): it must return, never panic, and what it
//! accepts must make sense (a record parsed from a line names a clip; whole lines lie inside
//! the input). Every input that ever failed is kept in `fixtures/fuzz/<parser>/` and replayed by
//! `regressions_never_panic` in the normal test run.
//!
//! In the normal run each parser gets `FUZZ_CASES` inputs (default 2,000, so the harness itself
//! is tested); `scripts/fuzz.sh` runs 100,000 or more per parser and writes any failing input to
//! `fixtures/fuzz/<parser>/` (docs/cli.md, "Limits of the parsers").

use std::fs;
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use importance_cli::commands::batch::{parse_existing, parse_record};
use importance_cli::model::onnx_meta::onnx_metadata;
use importance_cli::pipeline::labels::Labels;
use importance_cli::pipeline::proposals::parse_proposals;

/// splitmix64: small, seedable, good enough to drive mutations.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const INTERESTING: [&[u8]; 12] = [
    b"\xff\xff\xff\xff\xff\xff\xff\xff\xff\x01",
    b"\x80",
    b"\x00",
    b"-1",
    b"1e309",
    b"NaN",
    b"null",
    b"\"",
    b"[",
    b"{",
    b"\n",
    b"\xef\xbf\xbd",
];

/// One mutation of `seed`, with a few steps applied; `other` is spliced from.
fn mutate(rng: &mut Rng, seed: &[u8], other: &[u8]) -> Vec<u8> {
    let mut data = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = data.len();
        match rng.below(8) {
            0 if len > 0 => {
                let i = rng.below(len);
                data[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                data[i] = rng.next() as u8;
            }
            2 => data.truncate(rng.below(len + 1)),
            3 if len > 0 => {
                let (a, b) = (rng.below(len), rng.below(len));
                let (a, b) = (a.min(b), a.max(b));
                data.drain(a..b);
            }
            4 if !other.is_empty() => {
                let at = rng.below(len + 1);
                let from = rng.below(other.len());
                let to = (from + 1 + rng.below(64)).min(other.len());
                data.splice(at..at, other[from..to].iter().copied());
            }
            5 if len > 0 => {
                // Repeat a run: deep nesting, long lines.
                let a = rng.below(len);
                let b = (a + 1 + rng.below(16)).min(len);
                let run = data[a..b].to_vec();
                for _ in 0..1 + rng.below(64) {
                    data.splice(a..a, run.iter().copied());
                }
            }
            6 => {
                let at = rng.below(len + 1);
                let bytes = INTERESTING[rng.below(INTERESTING.len())];
                data.splice(at..at, bytes.iter().copied());
            }
            _ => {
                let at = rng.below(len + 1);
                let n = rng.below(8);
                data.splice(at..at, (0..n).map(|_| rng.next() as u8));
            }
        }
    }
    data
}

/// What one parser does with one input; an `Err` is a broken invariant (a panic is caught).
type Check = fn(&[u8]) -> Result<(), String>;

fn check_onnx(bytes: &[u8]) -> Result<(), String> {
    if let Ok(Some(value)) = onnx_metadata(bytes, "importance-cli") {
        if value.len() > bytes.len() {
            return Err(format!(
                "a value of {} bytes from {}",
                value.len(),
                bytes.len()
            ));
        }
    }
    Ok(())
}

fn check_proposals(bytes: &[u8]) -> Result<(), String> {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return Ok(());
    };
    if let Ok(proposals) = parse_proposals(text, &Labels::coco()) {
        for p in proposals {
            let [x1, y1, x2, y2] = p.box_px;
            if x1 > x2 || y1 > y2 || !p.score.is_finite() {
                return Err(format!("accepted {:?} score {}", p.box_px, p.score));
            }
        }
    }
    Ok(())
}

fn check_records(bytes: &[u8]) -> Result<(), String> {
    if let Ok(text) = std::str::from_utf8(bytes) {
        for line in text.lines() {
            if let Some(info) = parse_record(line) {
                if info.made_with.is_some() && !info.ok {
                    return Err("an error record with models".into());
                }
            }
        }
    }
    if let Ok(existing) = parse_existing(bytes) {
        let total = bytes.len() as u64;
        if existing.complete_len + existing.partial_len != total {
            return Err(format!(
                "{} + {} != {total} bytes",
                existing.complete_len, existing.partial_len
            ));
        }
        for line in &existing.lines {
            if line.start + line.len >= total {
                return Err(format!(
                    "line at {} (+{}) past the end",
                    line.start, line.len
                ));
            }
        }
    }
    Ok(())
}

struct Parser {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    check: Check,
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn parsers() -> Vec<Parser> {
    let read = |rel: &str| fs::read(root().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"));
    // The ONNX seeds: the small broken-model fixtures (whole), and the head and tail of a real
    // model (its metadata is at the end), so that mutations are cheap.
    let model = read("fixtures/models/detector-tiny.onnx");
    let tail = model[model.len().saturating_sub(4096)..].to_vec();
    let record = r#"{"schema_version":1,"clip":"a/b.mp4","frame":{"index":29,"timestamp_s":0.96,"width":640,"height":360},"window":{"first_index":14,"frames":16,"padded":false},"models":{"importance":{"path":"i.onnx","sha256":"ab","trained":true,"backend":"ort","precision":"fp32"},"detector":{"proposals":"p.json"}},"threshold":0.5,"objects":[{"box":[1.0,2.0,3.0,4.0],"box_norm":[0.1,0.1,0.2,0.2],"label":"car","label_id":3,"detector_score":0.9,"importance":0.7,"important":true}],"source":{"size":10,"mtime_ns":5}}"#;
    let error = r#"{"schema_version":1,"clip":"c.mp4","error":{"stage":"decode","message":"m"}}"#;
    vec![
        Parser {
            name: "onnx_metadata",
            seeds: vec![
                read("fixtures/models/broken/importance-nan.onnx"),
                read("fixtures/models/broken/detector-nan.onnx"),
                model[..4096.min(model.len())].to_vec(),
                tail,
            ],
            check: check_onnx,
        },
        Parser {
            name: "proposals",
            seeds: vec![
                br#"[{"box": [1, 2, 30, 40], "label": "car", "score": 0.9},
                     {"box": [0.5, 0, 10, 10.5], "label": 1, "detector_score": 1}]"#
                    .to_vec(),
                br#"[{"box":[0,0,1,1],"label":"traffic light","score":0.5,"importance":0.2}]"#
                    .to_vec(),
                b"[]".to_vec(),
            ],
            check: check_proposals,
        },
        Parser {
            name: "batch_records",
            seeds: vec![
                format!("{record}\n{error}\n{record}").into_bytes(),
                format!("{error}\n").into_bytes(),
                record.as_bytes().to_vec(),
            ],
            check: check_records,
        },
    ]
}

/// Run `check` on `input`; `Err` with the reason on a panic or a broken invariant.
fn run_one(check: Check, input: &[u8]) -> Result<(), String> {
    match panic::catch_unwind(AssertUnwindSafe(|| check(input))) {
        Ok(result) => result,
        Err(payload) => Err(payload
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "panic".into())),
    }
}

fn corpus_dir(name: &str) -> PathBuf {
    root().join("fixtures/fuzz").join(name)
}

#[test]
fn fuzz_every_parser() {
    let cases: usize = std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2_000);
    let seed: u64 = std::env::var("FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let quiet_panics = panic::take_hook();
    panic::set_hook(Box::new(|_| {}));
    let mut failures = Vec::new();
    for parser in parsers() {
        let mut rng = Rng(seed ^ fnv(parser.name));
        let mut failed = 0;
        for _ in 0..cases {
            let base = &parser.seeds[rng.below(parser.seeds.len())];
            let other = &parser.seeds[rng.below(parser.seeds.len())];
            let input = mutate(&mut rng, base, other);
            if let Err(reason) = run_one(parser.check, &input) {
                failed += 1;
                let dir = corpus_dir(parser.name);
                let _ = fs::create_dir_all(&dir);
                let path = dir.join(format!("{:016x}.bin", fnv_bytes(&input)));
                let _ = fs::write(&path, &input);
                failures.push(format!(
                    "{}: {reason} (kept as {})",
                    parser.name,
                    path.display()
                ));
            }
        }
        eprintln!("fuzz: {}: {cases} inputs, {failed} failed", parser.name);
    }
    panic::set_hook(quiet_panics);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn regressions_never_panic() {
    for parser in parsers() {
        let Ok(entries) = fs::read_dir(corpus_dir(parser.name)) else {
            continue;
        };
        for entry in entries {
            let path = entry.unwrap().path();
            let input = fs::read(&path).unwrap();
            if let Err(reason) = run_one(parser.check, &input) {
                panic!("{}: {reason}", path.display());
            }
        }
    }
}

fn fnv(text: &str) -> u64 {
    fnv_bytes(text.as_bytes())
}

fn fnv_bytes(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}
