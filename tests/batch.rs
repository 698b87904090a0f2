//! `importance-cli batch` as a user meets it: one record per clip, error records, exit codes,
//! shards, resuming after a real SIGKILL or Ctrl-C, and records equal to `score`'s.
//! Runs the real binary with the tiny fixture models on copies of the fixture clips.

mod util;

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use util::{fixture, mkfifo, root, score, temp_dir, Cli, Outcome, DETECTOR_TINY, IMPORTANCE_TINY};

/// Scores and timestamps of `batch` and `score` agree to this.
const TOLERANCE: f64 = 1e-6;

/// `batch ARGS` with the tiny fixture models.
fn batch() -> Cli {
    Cli::new()
        .arg("batch")
        .args(["--importance-model", fixture(IMPORTANCE_TINY)])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
}

/// Copy fixture clips (files or frame directories) into `dir` under new names.
fn copy_clips(dir: &Path, clips: &[(&str, &str)]) {
    for (from, to) in clips {
        let from = root().join(fixture(from));
        let to = dir.join(to);
        fs::create_dir_all(to.parent().unwrap()).unwrap();
        if from.is_dir() {
            fs::create_dir_all(&to).unwrap();
            for entry in fs::read_dir(&from).unwrap() {
                let entry = entry.unwrap();
                fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
            }
        } else {
            fs::copy(&from, &to).unwrap();
        }
    }
}

/// `n` copies of the textured clip, `c1.mp4` … `cN.mp4`.
fn copies(dir: &Path, n: usize) {
    let names: Vec<String> = (1..=n).map(|i| format!("c{i}.mp4")).collect();
    let pairs: Vec<(&str, &str)> = names
        .iter()
        .map(|n| ("fixtures/clips/textured.mp4", n.as_str()))
        .collect();
    copy_clips(dir, &pairs);
}

/// Every line of a JSON Lines output, each parsed; fails on a malformed or unterminated line.
fn records(path: &Path) -> Vec<Value> {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        text.is_empty() || text.ends_with('\n'),
        "{}: last line not terminated",
        path.display()
    );
    text.lines()
        .enumerate()
        .map(|(n, line)| {
            serde_json::from_str(line)
                .unwrap_or_else(|e| panic!("{} line {}: {e}: {line}", path.display(), n + 1))
        })
        .collect()
}

/// Records by clip; fails if a clip has more than one.
fn by_clip(records: &[Value]) -> BTreeMap<String, Value> {
    let mut map = BTreeMap::new();
    for r in records {
        let clip = r["clip"]
            .as_str()
            .expect("a record without clip")
            .to_string();
        assert!(
            map.insert(clip.clone(), r.clone()).is_none(),
            "{clip} recorded twice"
        );
    }
    map
}

fn clip(dir: &Path, name: &str) -> String {
    dir.join(name).to_string_lossy().into_owned()
}

impl Outcome {
    fn exit(&self, code: i32) -> &Outcome {
        assert!(
            !self.stderr.contains("panicked"),
            "a panic:\n{}",
            self.stderr
        );
        assert_eq!(
            self.code,
            Some(code),
            "{}\nstdout: {}\nstderr: {}",
            self.line,
            self.stdout,
            self.stderr
        );
        assert!(self.stdout.is_empty(), "batch wrote to stdout");
        self
    }
}

/// Start a batch in the background, stdout and stderr discarded.
fn spawn(cli: &Cli) -> Child {
    cli.command()
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("cannot start importance-cli")
}

/// Wait until `path` holds at least `n` whole lines; false if the child ended first.
fn wait_for_lines(child: &mut Child, path: &Path, n: usize) -> bool {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(300) {
        if fs::read(path).is_ok_and(|b| b.iter().filter(|&&c| c == b'\n').count() >= n) {
            return true;
        }
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    panic!("fewer than {n} lines after 300 s");
}

/// A small pseudo-random number below `bound` (at least 1), printed so that a failure can be
/// rerun with `IMPORTANCE_TEST_SEED`: tests that interrupt a batch at a random record.
fn random_below(bound: usize) -> usize {
    let seed: u64 = std::env::var("IMPORTANCE_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(7, |d| d.as_nanos() as u64)
        });
    let mixed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407)
        >> 33;
    eprintln!("IMPORTANCE_TEST_SEED={seed}");
    (mixed as usize % bound.max(1)).max(1)
}

/// A one-worker batch over copies of a clip, stopped by `stop` once `n` records are written.
/// If the batch finishes before the stop lands (a loaded machine), it is retried with twice the
/// clips, so that the test never depends on how fast the machine is. Returns the input
/// directory, the output, the command, the clip count and the exit status.
fn stopped_mid_way(
    dir: &Path,
    n: usize,
    stop: impl Fn(&mut Child),
) -> (PathBuf, PathBuf, Cli, usize, std::process::ExitStatus) {
    let mut total = 30.max(2 * n);
    for attempt in 0..5 {
        let run_dir = dir.join(format!("attempt{attempt}"));
        let (inp, out, cli) = interruptible_batch(&run_dir, total);
        let mut child = spawn(&cli);
        if wait_for_lines(&mut child, &out, n) {
            stop(&mut child);
            let status = child.wait().unwrap();
            if records_in(&out) < total {
                return (inp, out, cli, total, status);
            }
        } else {
            child.wait().unwrap();
        }
        total *= 2;
    }
    panic!("the batch always finished before it could be stopped");
}

/// Whole lines in `path`.
fn records_in(path: &Path) -> usize {
    fs::read(path).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count())
}

// --- one record per clip, fault isolation --------------------------------------------------------

#[test]
fn broken_clips_become_error_records_and_exit_1() {
    let dir = temp_dir();
    let inp = dir.path().join("in");
    copy_clips(
        &inp,
        &[
            ("fixtures/clips/textured.mp4", "a/textured.mp4"),
            ("fixtures/clips/textured.mkv", "a/textured.mkv"),
            ("fixtures/clips/index.mp4", "index.mp4"),
            ("fixtures/clips/frames", "b/frames"),
            ("fixtures/clips/empty.mp4", "b/empty.mp4"),
            ("fixtures/clips/truncated.mp4", "truncated.mp4"),
        ],
    );
    let out = dir.path().join("r.jsonl");
    let run = batch().arg(&inp).arg("--out").arg(&out).run();
    run.exit(1);
    assert!(
        run.stderr.contains("4 scored, 2 failed, 0 skipped"),
        "{}",
        run.stderr
    );
    let recs = records(&out);
    // Natural order of the paths, component by component.
    let order: Vec<&str> = recs.iter().map(|r| r["clip"].as_str().unwrap()).collect();
    let names = [
        "a/textured.mkv",
        "a/textured.mp4",
        "b/empty.mp4",
        "b/frames",
        "index.mp4",
        "truncated.mp4",
    ];
    let expected: Vec<String> = names.iter().map(|n| clip(&inp, n)).collect();
    assert_eq!(order, expected);
    let recs = by_clip(&recs);
    for broken in ["b/empty.mp4", "truncated.mp4"] {
        let r = &recs[&clip(&inp, broken)];
        assert_eq!(r["schema_version"], 2);
        assert_eq!(r["error"]["stage"], "decode", "{r}");
        let message = r["error"]["message"].as_str().unwrap();
        assert!(message.starts_with(&clip(&inp, broken)), "{message}");
        assert!(r.get("objects").is_none());
    }
    for good in ["a/textured.mp4", "a/textured.mkv", "index.mp4", "b/frames"] {
        let r = &recs[&clip(&inp, good)];
        assert!(r.get("error").is_none(), "{r}");
        assert!(
            r["objects"].as_array().is_some_and(|o| !o.is_empty()),
            "{r}"
        );
        assert!(r["source"]["size"].as_u64().is_some_and(|n| n > 0), "{r}");
        assert!(r["source"]["mtime_ns"].is_i64(), "{r}");
    }
}

#[test]
fn records_equal_score_within_tolerance() {
    let dir = temp_dir();
    copy_clips(
        dir.path(),
        &[
            ("fixtures/clips/textured.mp4", "textured.mp4"),
            ("fixtures/clips/index.mkv", "index.mkv"),
            ("fixtures/clips/short10.mp4", "short10.mp4"),
            ("fixtures/clips/frames", "frames"),
        ],
    );
    let out = dir.path().join("r.jsonl");
    batch()
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .arg("--pad-short")
        .args(["--jobs", "3"])
        .run()
        .exit(0);
    let recs = records(&out);
    assert_eq!(recs.len(), 4);
    for mut rec in recs {
        let path = rec["clip"].as_str().unwrap().to_string();
        let single = score(&path).arg("--pad-short").run().success();
        assert!(rec.as_object_mut().unwrap().remove("source").is_some());
        assert_close(&rec, &single, &path);
    }
}

/// Equal JSON, numbers within [`TOLERANCE`].
fn assert_close(a: &Value, b: &Value, at: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= TOLERANCE, "{at}: batch {x} vs score {y}");
        }
        (Value::Object(x), Value::Object(y)) => {
            let keys = |m: &serde_json::Map<String, Value>| m.keys().cloned().collect::<Vec<_>>();
            assert_eq!(keys(x), keys(y), "{at}: keys differ");
            for (k, v) in x {
                assert_close(v, &y[k], &format!("{at}.{k}"));
            }
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}: lengths differ");
            for (i, (v, w)) in x.iter().zip(y).enumerate() {
                assert_close(v, w, &format!("{at}[{i}]"));
            }
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

#[test]
fn fail_fast_stops_at_the_first_failure() {
    let dir = temp_dir();
    copy_clips(
        dir.path(),
        &[
            ("fixtures/clips/textured.mp4", "c1.mp4"),
            ("fixtures/clips/text.mp4", "c2.mp4"),
            ("fixtures/clips/textured.mp4", "c3.mp4"),
            ("fixtures/clips/empty.mp4", "c4.mp4"),
            ("fixtures/clips/textured.mp4", "c5.mp4"),
        ],
    );
    let out = dir.path().join("r.jsonl");
    let run = batch()
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .arg("--fail-fast")
        .run();
    run.exit(1);
    assert!(run.stderr.contains("3 not reached"), "{}", run.stderr);
    let recs = records(&out);
    assert_eq!(recs.len(), 2, "{recs:?}");
    assert_eq!(recs[0]["clip"], clip(dir.path(), "c1.mp4"));
    assert!(recs[0].get("error").is_none());
    assert_eq!(recs[1]["clip"], clip(dir.path(), "c2.mp4"));
    assert_eq!(recs[1]["error"]["stage"], "decode");
}

#[test]
fn a_model_returning_nan_gives_error_records_not_results() {
    let dir = temp_dir();
    copies(dir.path(), 2);
    let out = dir.path().join("r.jsonl");
    let run = Cli::new()
        .args(["batch", "--quiet"])
        .args([
            "--importance-model",
            "fixtures/models/broken/importance-nan.onnx",
        ])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .run();
    run.exit(1);
    let recs = records(&out);
    assert_eq!(recs.len(), 2, "{recs:?}");
    for r in &recs {
        assert_eq!(r["error"]["stage"], "importance", "{r}");
        assert!(r["error"]["message"]
            .as_str()
            .is_some_and(|m| m.contains("has NaN at slot 0")));
        assert!(r.get("objects").is_none(), "{r}");
    }
}

// --- one writer per output -------------------------------------------------------------------

#[test]
fn a_second_writer_of_one_out_is_refused_with_the_file_untouched() {
    use std::os::fd::AsRawFd;
    let dir = temp_dir();
    copies(dir.path(), 2);
    let out = dir.path().join("r.jsonl");
    fs::write(&out, "").unwrap();
    // Another batch holds the lock (here the test, so that it is held for sure).
    let lock = fs::File::create(dir.path().join(".r.jsonl.lock")).unwrap();
    // SAFETY: flock on a descriptor this test owns.
    assert_eq!(
        unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) },
        0
    );
    let run = batch().arg(dir.path()).arg("--out").arg(&out).run();
    run.exit(2);
    assert!(
        run.stderr.contains("r.jsonl: another batch is writing it"),
        "{}",
        run.stderr
    );
    assert_eq!(fs::read(&out).unwrap(), b"");
    drop(lock);
    batch().arg(dir.path()).arg("--out").arg(&out).run().exit(0);
    assert_eq!(records(&out).len(), 2);
}

#[test]
fn two_concurrent_batches_on_one_out_neither_lose_nor_double_records() {
    // Two real processes at once: one may finish before the other starts (then the second
    // skips every clip), or the second is refused while the first runs. Either way the file
    // ends with exactly one record per clip.
    let dir = temp_dir();
    let inp = dir.path().join("in");
    copies(&inp, 24);
    let out = dir.path().join("r.jsonl");
    let cli = batch().arg("--quiet").arg(&inp).arg("--out").arg(&out);
    let children: Vec<Child> = (0..2)
        .map(|_| {
            cli.command()
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .expect("cannot start importance-cli")
        })
        .collect();
    let mut codes = Vec::new();
    for child in children {
        let output = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        match output.status.code() {
            Some(0) => {}
            Some(2) => assert!(stderr.contains("another batch is writing it"), "{stderr}"),
            other => panic!("exit {other:?}: {stderr}"),
        }
        codes.push(output.status.code());
    }
    assert!(codes.contains(&Some(0)), "{codes:?}");
    let recs = records(&out);
    assert_eq!(recs.len(), 24, "{recs:?}");
    assert_eq!(by_clip(&recs).len(), 24);
    assert!(recs.iter().all(|r| r.get("error").is_none()));
    assert!(!dir.path().join(".r.jsonl.lock").exists());
}

#[test]
fn resuming_with_other_models_is_refused_with_the_output_untouched() {
    let dir = temp_dir();
    let inp = dir.path().join("in");
    copies(&inp, 2);
    let out = dir.path().join("r.jsonl");
    batch().arg(&inp).arg("--out").arg(&out).run().exit(0);
    let before = fs::read(&out).unwrap();
    let run = Cli::new()
        .arg("batch")
        .args([
            "--importance-model",
            "fixtures/models/synth/importance.onnx",
        ])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
        .arg(&inp)
        .arg("--out")
        .arg(&out)
        .run();
    run.exit(2);
    assert!(
        run.stderr.contains("was scored with importance sha256"),
        "{}",
        run.stderr
    );
    let run = batch()
        .arg(&inp)
        .arg("--out")
        .arg(&out)
        .args(["--threshold", "0.9"])
        .run();
    run.exit(2);
    assert!(run.stderr.contains("threshold"), "{}", run.stderr);
    assert_eq!(fs::read(&out).unwrap(), before);
    // The same models and threshold resume (nothing left to do).
    let run = batch().arg(&inp).arg("--out").arg(&out).run();
    run.exit(0);
    assert!(run.stderr.contains("2 skipped"), "{}", run.stderr);
}

#[test]
fn out_dash_is_stdout_and_creates_no_file() {
    let dir = temp_dir();
    copies(dir.path(), 2);
    let run = Cli::new()
        .arg("batch")
        .arg("--importance-model")
        .arg(root().join(fixture(IMPORTANCE_TINY)))
        .arg("--detector-model")
        .arg(root().join(fixture(DETECTOR_TINY)))
        .current_dir(dir.path())
        .args(["--quiet", ".", "--out", "-"])
        .run();
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let lines: Vec<Value> = run
        .stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let clips: Vec<&str> = lines.iter().map(|r| r["clip"].as_str().unwrap()).collect();
    assert_eq!(clips, ["c1.mp4", "c2.mp4"]);
    assert!(!dir.path().join("-").exists());
}

#[test]
fn out_dash_into_a_closed_pipe_ends_quietly() {
    // `batch --out - | head -c 10`: the reader goes away after the first line.
    use std::io::Read;
    let dir = temp_dir();
    copies(dir.path(), 6);
    let mut child = batch()
        .args(["--quiet", "--out", "-"])
        .arg(dir.path())
        .command()
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cannot start importance-cli");
    let mut head = [0u8; 10];
    child.stdout.take().unwrap().read_exact(&mut head).unwrap();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(!stderr.contains("output"), "{stderr}");
    assert_eq!(&head, b"{\"schema_v");
}

#[test]
fn devices_and_fifos_as_out_are_refused_before_any_read() {
    let dir = temp_dir();
    copies(dir.path(), 1);
    let fifo = dir.path().join("f.jsonl");
    mkfifo(&fifo);
    for out in [
        Path::new("/dev/zero"),
        Path::new("/dev/full"),
        fifo.as_path(),
    ] {
        let run = batch()
            .arg(dir.path().join("c1.mp4"))
            .arg("--out")
            .arg(out)
            .timeout(Duration::from_secs(120))
            .run();
        run.exit(2);
        assert!(run.stderr.contains("not a regular file"), "{}", run.stderr);
    }
}

#[test]
fn out_dir_never_overwrites_what_is_not_a_record() {
    let dir = temp_dir();
    let inp = dir.path().join("in");
    copies(&inp, 2);
    let out = dir.path().join("out");
    fs::create_dir_all(&out).unwrap();
    fs::write(out.join("c2.mp4.json"), "my notes\n").unwrap();
    let run = batch().arg(&inp).arg("--out-dir").arg(&out).run();
    run.exit(2);
    assert!(run.stderr.contains("c2.mp4.json"), "{}", run.stderr);
    assert_eq!(
        fs::read_to_string(out.join("c2.mp4.json")).unwrap(),
        "my notes\n"
    );
    assert!(
        !out.join("c1.mp4.json").exists(),
        "work began before the refusal"
    );
}

// --- shards ------------------------------------------------------------------------------------

#[test]
fn shards_are_disjoint_and_cover_every_clip() {
    let dir = temp_dir();
    let inp = dir.path().join("in");
    // Broken clips decode (and fail) at once; a record is a record.
    let names: Vec<String> = (0..12).map(|i| format!("clip{i}.mp4")).collect();
    let pairs: Vec<(&str, &str)> = names
        .iter()
        .map(|n| ("fixtures/clips/text.mp4", n.as_str()))
        .collect();
    copy_clips(&inp, &pairs);
    let all: Vec<String> = names.iter().map(|n| clip(&inp, n)).collect();

    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for k in 0..3 {
        let out = dir.path().join(format!("shard-{k}.jsonl"));
        let outcome = batch()
            .arg(&inp)
            .arg("--out")
            .arg(&out)
            .args(["--shard", &format!("{k}/3"), "--quiet"])
            .run();
        // The hash is of the paths, which hold the random temporary directory, so now and then a
        // shard gets none of the 12 clips (p ≈ 2%): it then succeeds with nothing to do.
        let shard = records(&out);
        outcome.exit(if shard.is_empty() { 0 } else { 1 });
        for r in shard {
            let c = r["clip"].as_str().unwrap().to_string();
            assert!(seen.insert(c.clone(), k).is_none(), "{c} in two shards");
        }
    }
    let mut covered: Vec<String> = seen.keys().cloned().collect();
    let mut expected = all.clone();
    covered.sort();
    expected.sort();
    assert_eq!(covered, expected);
    // The same split on a second run (a stable hash, not a random one).
    let out = dir.path().join("again.jsonl");
    let outcome = batch()
        .arg(&inp)
        .arg("--out")
        .arg(&out)
        .args(["--shard", "1/3", "-q"])
        .run();
    let shard = records(&out);
    outcome.exit(if shard.is_empty() { 0 } else { 1 });
    let again: Vec<String> = shard
        .iter()
        .map(|r| r["clip"].as_str().unwrap().to_string())
        .collect();
    let shard1: Vec<String> = seen
        .iter()
        .filter(|(_, &k)| k == 1)
        .map(|(c, _)| c.clone())
        .collect();
    let mut again_sorted = again.clone();
    again_sorted.sort();
    assert_eq!(again_sorted, shard1);
}

// --- nothing lost, nothing doubled -------------------------------------------------------------

/// `total` copies of a clip and a one-worker, one-thread batch over them: slow enough to be
/// interrupted mid-way. Returns the input directory, the output file and the command.
fn interruptible_batch(dir: &Path, total: usize) -> (PathBuf, PathBuf, Cli) {
    let inp = dir.join("in");
    copies(&inp, total);
    let out = dir.join("r.jsonl");
    let cli = batch()
        .arg(&inp)
        .arg("--out")
        .arg(&out)
        .args(["--jobs", "1", "--threads", "1"]);
    (inp, out, cli)
}

#[test]
fn sigkill_at_a_random_record_and_mid_write_then_rerun_records_every_clip_once() {
    let dir = temp_dir();
    let n = random_below(20);
    let (inp, out, cli, total, status) = stopped_mid_way(dir.path(), n, |child| {
        child.kill().unwrap(); // SIGKILL on Unix: no handler runs
    });
    assert!(!status.success(), "the batch finished before it was killed");

    // Whatever is there: complete records, then at most a cut-off tail.
    let mut text = fs::read(&out).unwrap();
    let mut complete_len = text.iter().rposition(|&b| b == b'\n').unwrap() + 1;
    for line in text[..complete_len]
        .split(|&b| b == b'\n')
        .filter(|l| !l.is_empty())
    {
        serde_json::from_slice::<Value>(line).expect("a malformed line before the cut");
    }
    // A kill in the middle of a write: cut the last record at a random byte.
    let last_start = text[..complete_len - 1]
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |p| p + 1);
    let cut = last_start + random_below(complete_len - 1 - last_start);
    text.truncate(cut);
    fs::write(&out, &text).unwrap();
    complete_len = last_start;
    let before = text[..complete_len].iter().filter(|&&b| b == b'\n').count();
    assert!(
        before < total,
        "killed after {before} of {total} clips: not mid-way"
    );

    let run = cli.run();
    run.exit(0);
    let recs = by_clip(&records(&out));
    assert_eq!(recs.len(), total);
    for i in 1..=total {
        let r = &recs[&clip(&inp, &format!("c{i}.mp4"))];
        assert!(r.get("error").is_none(), "{r}");
    }
    assert!(
        run.stderr.contains(&format!("{before} skipped")),
        "expected the {before} finished clips to be skipped: {}",
        run.stderr
    );
    // In natural order again after the resume.
    let order: Vec<String> = records(&out)
        .iter()
        .map(|r| r["clip"].as_str().unwrap().to_string())
        .collect();
    let expected: Vec<String> = (1..=total)
        .map(|i| clip(&inp, &format!("c{i}.mp4")))
        .collect();
    assert_eq!(order, expected);
}

/// Send `signal` (`INT`, `TERM`) to `child`.
fn signal(child: &Child, signal: &str) {
    let kill = std::process::Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .expect("cannot run kill");
    assert!(kill.success());
}

#[test]
fn ctrl_c_exits_130_with_only_whole_lines() {
    stop_leaves_only_whole_lines(&["INT"], 130);
}

#[test]
fn sigterm_exits_143_with_only_whole_lines() {
    stop_leaves_only_whole_lines(&["TERM"], 143);
}

#[test]
fn a_quick_second_ctrl_c_stops_at_once_without_false_error_records() {
    // A second Ctrl-C used to run exit()'s handlers under a running inference, and the clip in
    // hand got an error record ("GetElementType is not implemented").
    stop_leaves_only_whole_lines(&["INT", "INT"], 130);
}

fn stop_leaves_only_whole_lines(signals: &[&str], code: i32) {
    let dir = temp_dir();
    let n = random_below(10);
    let (_, out, cli, total, status) = stopped_mid_way(dir.path(), n, |child| {
        for name in signals {
            signal(child, name);
        }
    });
    assert_eq!(status.code(), Some(code), "{status:?}");
    assert!(
        records(&out).iter().all(|r| r.get("error").is_none()),
        "a healthy clip got an error record"
    );
    let recs = records(&out); // every line whole, the last one terminated
    assert!(
        (n..total).contains(&recs.len()),
        "{} of {total} clips recorded, stopped after {n}: not mid-way",
        recs.len()
    );
    by_clip(&recs);

    cli.run().exit(0);
    assert_eq!(by_clip(&records(&out)).len(), total);
}

#[test]
fn a_cut_off_last_line_is_repaired() {
    let dir = temp_dir();
    copies(dir.path(), 3);
    let out = dir.path().join("r.jsonl");
    let cli = batch().arg(dir.path()).arg("--out").arg(&out);
    cli.run().exit(0);
    let whole = fs::read_to_string(&out).unwrap();
    let first = whole.lines().next().unwrap();
    fs::write(&out, format!("{whole}{}", &first[..first.len() / 2])).unwrap();

    let run = cli.run();
    run.exit(0);
    assert!(
        run.stderr.contains("0 scored, 0 failed, 3 skipped"),
        "{}",
        run.stderr
    );
    assert_eq!(fs::read_to_string(&out).unwrap(), whole);
}

#[test]
fn rerun_of_a_finished_batch_scores_nothing() {
    let dir = temp_dir();
    copies(dir.path(), 3);
    let out = dir.path().join("r.jsonl");
    let cli = batch().arg(dir.path()).arg("--out").arg(&out);
    cli.run().exit(0);
    let before = fs::read(&out).unwrap();
    let run = cli.run();
    run.exit(0);
    assert!(
        run.stderr.contains("0 scored, 0 failed, 3 skipped"),
        "{}",
        run.stderr
    );
    assert_eq!(fs::read(&out).unwrap(), before);
}

#[test]
fn failed_and_changed_clips_are_retried_once() {
    let dir = temp_dir();
    let inp = dir.path().join("in");
    copies(&inp, 2);
    copy_clips(&inp, &[("fixtures/clips/empty.mp4", "c3.mp4")]);
    let out = dir.path().join("r.jsonl");
    let cli = batch().arg(&inp).arg("--out").arg(&out);
    cli.run().exit(1);
    assert_eq!(records(&out)[2]["error"]["stage"], "decode");

    // Fix the broken clip, and replace c1 with another clip (new size and mtime).
    copy_clips(
        &inp,
        &[
            ("fixtures/clips/textured.mp4", "c3.mp4"),
            ("fixtures/clips/index.mp4", "c1.mp4"),
        ],
    );
    let run = cli.run();
    run.exit(0);
    assert!(
        run.stderr.contains("2 scored, 0 failed, 1 skipped"),
        "{}",
        run.stderr
    );
    let recs = records(&out);
    let map = by_clip(&recs);
    assert_eq!(map.len(), 3);
    assert!(map.values().all(|r| r.get("error").is_none()));
    let c1 = &map[&clip(&inp, "c1.mp4")];
    let size = fs::metadata(inp.join("c1.mp4")).unwrap().len();
    assert_eq!(c1["source"]["size"], size);
    // The retried c1 and c3 were appended after c2; the final rewrite restores natural order.
    let order: Vec<&str> = recs.iter().map(|r| r["clip"].as_str().unwrap()).collect();
    let expected: Vec<String> = ["c1.mp4", "c2.mp4", "c3.mp4"]
        .iter()
        .map(|name| clip(&inp, name))
        .collect();
    assert_eq!(order, expected);
}

#[test]
fn out_dir_mirrors_the_input_tree_and_resumes() {
    let dir = temp_dir();
    let inp = dir.path().join("in");
    copy_clips(
        &inp,
        &[
            ("fixtures/clips/textured.mp4", "cam1/a.mp4"),
            ("fixtures/clips/frames", "cam2/seq"),
            ("fixtures/clips/text.mp4", "b.mp4"),
        ],
    );
    let od = dir.path().join("out");
    let cli = batch().arg(&inp).arg("--out-dir").arg(&od);
    cli.run().exit(1);
    let file = |rel: &str| -> Value {
        let text = fs::read_to_string(od.join(rel)).unwrap();
        serde_json::from_str(&text).unwrap()
    };
    assert_eq!(file("cam1/a.mp4.json")["clip"], clip(&inp, "cam1/a.mp4"));
    assert!(file("cam2/seq.json")["objects"].is_array());
    assert_eq!(file("b.mp4.json")["error"]["stage"], "decode");
    let mut names: Vec<String> = Vec::new();
    for sub in ["", "cam1", "cam2"] {
        for e in fs::read_dir(od.join(sub)).unwrap() {
            names.push(e.unwrap().file_name().to_string_lossy().into_owned());
        }
    }
    assert!(
        names.iter().all(|n| !n.starts_with('.')),
        "temporary files left: {names:?}"
    );

    let run = cli.run();
    run.exit(1);
    assert!(
        run.stderr.contains("0 scored, 1 failed, 2 skipped"),
        "{}",
        run.stderr
    );
}

// --- inputs, usage and model problems -----------------------------------------------------------

#[test]
fn lists_and_globs_name_clips() {
    let dir = temp_dir();
    copies(dir.path(), 3);
    let list = dir.path().join("list.txt");
    let missing = clip(dir.path(), "missing.mp4");
    fs::write(
        &list,
        format!("# two clips\n{}\n\n{missing}\n", clip(dir.path(), "c2.mp4")),
    )
    .unwrap();
    let out = dir.path().join("r.jsonl");
    let pattern = format!("{}/c[13].mp4", dir.path().display());
    batch()
        .arg(&list)
        .arg(&pattern)
        .arg("--out")
        .arg(&out)
        .run()
        .exit(1);
    let recs = by_clip(&records(&out));
    let keys: Vec<&String> = recs.keys().collect();
    let expected: Vec<String> = ["c1.mp4", "c2.mp4", "c3.mp4", "missing.mp4"]
        .iter()
        .map(|n| clip(dir.path(), n))
        .collect();
    assert_eq!(keys, expected.iter().collect::<Vec<_>>());
    assert!(recs[&missing]["error"]["message"]
        .as_str()
        .unwrap()
        .contains("no such file"));
}

#[test]
fn usage_and_model_problems_leave_the_output_alone() {
    let dir = temp_dir();
    copies(dir.path(), 1);
    let out = dir.path().join("r.jsonl");
    let run = batch()
        .arg(dir.path().join("nope"))
        .arg("--out")
        .arg(&out)
        .run();
    run.exit(2);
    assert!(run.stderr.contains("no such file"), "{}", run.stderr);
    batch()
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .args(["--shard", "3/3"])
        .run()
        .exit(2);
    batch().arg(dir.path()).run().exit(2); // neither --out nor --out-dir
    let run = Cli::new()
        .arg("batch")
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .args(["--importance-model", fixture(DETECTOR_TINY)])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
        .run();
    run.exit(4);
    assert!(!out.exists(), "an output was created");

    // Somebody else's file is refused, not truncated.
    fs::write(&out, "name,score\nx,1\n").unwrap();
    let run = batch().arg(dir.path()).arg("--out").arg(&out).run();
    run.exit(2);
    assert!(run.stderr.contains("not a batch record"), "{}", run.stderr);
    assert_eq!(fs::read_to_string(&out).unwrap(), "name,score\nx,1\n");
}

#[test]
fn quiet_prints_nothing() {
    let dir = temp_dir();
    copies(dir.path(), 1);
    copy_clips(dir.path(), &[("fixtures/clips/empty.mp4", "c2.mp4")]);
    let out: PathBuf = dir.path().join("r.jsonl");
    let run = batch()
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .arg("--quiet")
        .run();
    run.exit(1);
    assert_eq!(run.stderr, "");
    assert_eq!(records(&out).len(), 2);
}

#[test]
fn timings_go_before_source_and_change_nothing_else() {
    let dir = temp_dir();
    copies(dir.path(), 2);
    let (plain, timed) = (dir.path().join("a.jsonl"), dir.path().join("b.jsonl"));
    batch()
        .arg(dir.path())
        .arg("--out")
        .arg(&plain)
        .run()
        .exit(0);
    batch()
        .arg(dir.path())
        .arg("--out")
        .arg(&timed)
        .arg("--timings")
        .run()
        .exit(0);
    // Field order on the wire: score's object (ending in timings_ms), then source.
    for line in fs::read_to_string(&timed).unwrap().lines() {
        let (t, s) = (line.find(r#","timings_ms":{"#), line.find(r#","source":{"#));
        assert!(t.is_some() && t < s && line.ends_with("}}"), "{line}");
    }
    for (mut a, mut b) in records(&plain).into_iter().zip(records(&timed)) {
        let t = b.as_object_mut().unwrap().remove("timings_ms").unwrap();
        for k in ["decode", "detect", "preprocess", "importance", "total"] {
            assert!(t[k].as_f64().is_some_and(|v| v >= 0.0), "{k}: {t}");
        }
        assert!(a.as_object_mut().unwrap().remove("source").is_some());
        assert!(b.as_object_mut().unwrap().remove("source").is_some());
        assert_close(&a, &b, "record");
    }
}
