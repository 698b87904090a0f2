//! `stream`'s decode thread ([`FrameStream::ahead`]): the frames it hands out are those of the
//! one-by-one [`FrameStream`], in the same order and bit for bit, the ones not asked for are
//! stepped over, a corrupt clip gives the same frames and then the same error, and `stream` on
//! such a clip writes its records up to the damage and then fails as before.

mod util;

use std::path::{Path, PathBuf};

use importance_cli::video::{self, decode_index_pattern, Decoded, FramesAhead, Position};
use util::{fixture, read_jsonl, root, temp_dir, Cli, DETECTOR_TINY, IMPORTANCE_TINY};

fn clip(name: &str) -> PathBuf {
    root().join(fixture(&format!("fixtures/clips/{name}")))
}

/// Every frame of `path` one by one on this thread: RGB where `convert(index)`, else stepped
/// over; then the error that ended it, if any.
fn one_by_one(path: &Path, convert: fn(u64) -> bool) -> (Vec<Decoded>, Option<String>) {
    let mut stream = video::open_stream(path).expect("opens");
    let mut out = Vec::new();
    loop {
        let index = stream.position();
        let next = if convert(index) {
            stream.next_frame().map(|f| {
                f.map(|f| Decoded {
                    position: Position {
                        index: f.index,
                        timestamp_s: f.timestamp_s,
                    },
                    frame: Some(f),
                    work_ms: 0.0,
                })
            })
        } else {
            stream.skip_frame().map(|p| {
                p.map(|position| Decoded {
                    position,
                    frame: None,
                    work_ms: 0.0,
                })
            })
        };
        match next {
            Ok(Some(d)) => out.push(d),
            Ok(None) => return (out, None),
            Err(e) => return (out, Some(e.to_string())),
        }
    }
}

fn ahead(path: &Path, depth: usize, convert: fn(u64) -> bool) -> FramesAhead {
    video::open_stream(path)
        .expect("opens")
        .ahead(depth, convert)
}

/// Everything `ahead` hands out until the end or an error, and that error.
fn drain(mut frames: FramesAhead) -> (Vec<Decoded>, Option<String>) {
    let mut out = Vec::new();
    loop {
        match frames.next_decoded() {
            Ok(Some(d)) => out.push(d),
            Ok(None) => return (out, None),
            Err(e) => {
                // Nothing follows an error.
                assert!(matches!(frames.next_decoded(), Ok(None)));
                return (out, Some(e.to_string()));
            }
        }
    }
}

fn assert_same(what: &str, a: &[Decoded], b: &[Decoded]) {
    assert_eq!(a.len(), b.len(), "{what}: frames");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(x.position, y.position, "{what}: frame {i}");
        assert_eq!(x.position.index, i as u64, "{what}: out of order");
        match (&x.frame, &y.frame) {
            (None, None) => {}
            (Some(p), Some(q)) => {
                assert_eq!(
                    (p.width, p.height),
                    (q.width, q.height),
                    "{what}: frame {i}"
                );
                assert!(p.rgb == q.rgb, "{what}: frame {i}'s pixels differ");
            }
            _ => panic!("{what}: frame {i} converted in one and not in the other"),
        }
    }
}

fn every_third_skipped(index: u64) -> bool {
    index % 3 != 1
}

#[test]
fn the_queue_hands_out_the_same_frames_in_order() {
    for (name, convert) in [
        ("index.mp4", every_third_skipped as fn(u64) -> bool),
        ("index.mkv", every_third_skipped),
        ("frames", every_third_skipped),
        ("textured.mp4", |_| true),
    ] {
        let path = clip(name);
        let (want, err) = one_by_one(&path, convert);
        assert!(err.is_none(), "{name}: {err:?}");
        assert!(want.len() >= 20, "{name}: {} frames", want.len());
        for depth in [1, 2, 5] {
            let (got, err) = drain(ahead(&path, depth, convert));
            assert!(err.is_none(), "{name}: {err:?}");
            assert_same(&format!("{name}, depth {depth}"), &want, &got);
            for d in &got {
                assert_eq!(d.frame.is_some(), convert(d.position.index), "{name}");
            }
        }
        if name.starts_with("index.") {
            // The pixels themselves say which frame they are.
            let (got, _) = drain(ahead(&path, 2, convert));
            for d in got.iter().filter_map(|d| d.frame.as_ref()) {
                assert_eq!(decode_index_pattern(d), Some(d.index), "{name}");
            }
        }
    }
}

#[test]
fn a_corrupt_clip_gives_the_same_frames_then_the_same_error() {
    let path = clip("truncated.mp4");
    let (want, want_err) = one_by_one(&path, |_| true);
    let want_err = want_err.expect("truncated.mp4 fails to decode");
    assert!(want_err.contains("truncated"), "{want_err}");
    for depth in [1, 3] {
        let (got, err) = drain(ahead(&path, depth, |_| true));
        assert_same(&format!("truncated.mp4, depth {depth}"), &want, &got);
        assert_eq!(err.as_deref(), Some(want_err.as_str()), "depth {depth}");
    }
}

#[test]
fn a_queue_dropped_part_way_stops_its_thread() {
    // A queue that is not read to the end: the thread is told by the closed channel and joined
    // when it is dropped (a hang here would be a thread still blocked on its full queue).
    let mut frames = ahead(&clip("textured.mp4"), 1, |_| true);
    assert!(frames.next_decoded().expect("a frame").is_some());
    assert_eq!(frames.position(), 1);
    drop(frames);
    let mut stopped = ahead(&clip("textured.mp4"), 1, |_| true);
    stopped.stop();
    assert!(matches!(stopped.next_decoded(), Ok(None)));
}

/// A 4-second 320×180 clip cut off at 60% of its bytes (its index in front, so the frames
/// before the cut decode and the first packet past it is incomplete), in `dir`.
fn cut_clip(dir: &Path) -> PathBuf {
    let whole = dir.join("whole.mp4");
    util::testsrc_clip(
        &whole,
        "320x180",
        120,
        &["-g", "30", "-movflags", "+faststart"],
    );
    let bytes = std::fs::read(&whole).expect("the clip");
    let cut = dir.join("cut.mp4");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).expect("writable");
    cut
}

#[test]
fn stream_writes_the_records_before_the_damage_then_fails_as_before() {
    let dir = temp_dir();
    let path = cut_clip(dir.path());
    let (decoded, err) = one_by_one(&path, |_| true);
    let err = err.expect("the cut clip fails to decode");
    // The same frames and error from the queue.
    let (got, queued_err) = drain(ahead(&path, 2, |_| true));
    assert_same("cut.mp4", &decoded, &got);
    assert_eq!(queued_err.as_ref(), Some(&err));
    let out = dir.path().join("records.jsonl");
    let run = Cli::new()
        .arg("stream")
        .arg(&path)
        .args(["--importance-model", fixture(IMPORTANCE_TINY)])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
        .args(["--stride", "1", "--out"])
        .arg(&out)
        .run();
    // Exit 3 with the decoder's own message.
    run.failure(3, &["decode: ", &err]);
    // A record for every target frame decoded before the damage (T = 16: frames 15, 16, …).
    let records = read_jsonl(&out);
    let indices: Vec<u64> = records
        .iter()
        .map(|r| r["frame"]["index"].as_u64().expect("an index"))
        .collect();
    assert!(
        decoded.len() > 20,
        "{} frames before the damage",
        decoded.len()
    );
    let expected: Vec<u64> = (15..decoded.len() as u64).collect();
    assert_eq!(indices, expected);
}
