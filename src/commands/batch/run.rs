//! A batch's run: decode workers prepare clips ahead of the single inference thread through a
//! bounded channel, and a record is written for each clip, in input order.

use std::collections::BTreeMap;
use std::fs::File;
use std::io;
use std::panic::{self, AssertUnwindSafe};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering as AtomicOrdering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Condvar, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use crate::commands::batch::error::{io_reason, BatchError};
use crate::commands::batch::inputs::{natural_path_cmp, Clip};
use crate::commands::batch::plan::{
    fingerprint, parse_existing, ExistingLine, Output, Plan, Repair, ScoredRecord, Source,
};
use crate::commands::batch::sink::{rewrite_lines, Sink};
use crate::error::{Error, ExitCode};
use crate::pipeline::{Prepared, Scorer};
use crate::report::json::ErrorRecord;
use crate::video::Target;

/// How to run a batch.
#[derive(Debug, Clone)]
pub struct Options {
    /// Decode workers (at least 1).
    pub jobs: usize,
    /// The window of each clip.
    pub target: Target,
    /// Stop after the first failed clip.
    pub fail_fast: bool,
    /// Set (by the handler of [`crate::commands::signals`]) to stop after the clip being scored.
    pub cancel: Arc<AtomicBool>,
}

/// What a batch did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Summary {
    pub scored: usize,
    pub failed: usize,
    pub skipped: usize,
    /// Clips not reached (Ctrl-C or `--fail-fast`).
    pub left: usize,
    pub interrupted: bool,
    pub elapsed: Duration,
}

impl Summary {
    /// 130 after Ctrl-C (143 after SIGTERM), 1 if any clip failed, else 0 (see [`merge`]).
    pub fn exit_code(&self) -> ExitCode {
        let run = if self.interrupted {
            crate::commands::signals::stop_exit_code()
        } else {
            ExitCode::Success
        };
        let clips = if self.failed > 0 {
            ExitCode::Failure
        } else {
            ExitCode::Success
        };
        merge(run, clips)
    }

    /// `12 scored, 1 failed, 3 skipped in 4.2 s`, plus what was not reached.
    pub fn line(&self) -> String {
        let mut s = format!(
            "{} scored, {} failed, {} skipped in {:.1} s",
            self.scored,
            self.failed,
            self.skipped,
            self.elapsed.as_secs_f64()
        );
        if self.left > 0 {
            s.push_str(&format!(", {} not reached", self.left));
        }
        if self.interrupted {
            s.push_str(" (interrupted)");
        }
        s
    }
}

/// Merge two outcomes into the batch's exit code: an interruption wins (130 or 143), then any
/// failure (1: a clip's own code, e.g. 3 for bad input, is reported in its record, not here),
/// else 0.
pub fn merge(a: ExitCode, b: ExitCode) -> ExitCode {
    match (a, b) {
        (stop @ (ExitCode::Interrupted | ExitCode::Terminated), _)
        | (_, stop @ (ExitCode::Interrupted | ExitCode::Terminated)) => stop,
        (ExitCode::Success, ExitCode::Success) => ExitCode::Success,
        _ => ExitCode::Failure,
    }
}

/// Told about progress (the binary draws a bar with it).
pub trait Observer {
    /// Once, before the first clip.
    fn start(&mut self, _to_score: usize, _skipped: usize) {}
    /// After each clip's record is written; `error` is `None` when it was scored.
    fn done(&mut self, _clip: &Clip, _error: Option<&Error>) {}
    /// Once, at the end.
    fn finish(&mut self, _summary: &Summary) {}
}

/// An observer that sees nothing.
pub struct Silent;
impl Observer for Silent {}

/// Worker-side bookkeeping: the next clip to decode and how far inference has got, so that
/// decoding stays at most `ahead` clips in front (memory does not grow with the clip count).
pub(super) struct Gate {
    next: usize,
    consumed: usize,
    stop: bool,
}

pub(super) type Item = (usize, Option<Source>, Result<Prepared, Error>);

/// Score every clip of `plan` with `scorer`, writing a record for each; see the module docs.
pub fn run(
    scorer: &mut Scorer,
    mut plan: Plan,
    options: &Options,
    observer: &mut dyn Observer,
) -> Result<Summary, BatchError> {
    let started = Instant::now();
    let mut sink = Sink::open(&plan.output, &plan.repair)?;
    let total = plan.clips.len();
    let clips = Arc::new(std::mem::take(&mut plan.clips));
    let mut summary = Summary {
        skipped: plan.skipped,
        ..Summary::default()
    };
    observer.start(total, plan.skipped);

    let jobs = options.jobs.max(1);
    let ahead = 2 * jobs;
    let gate = Arc::new((
        Mutex::new(Gate {
            next: 0,
            consumed: 0,
            stop: false,
        }),
        Condvar::new(),
    ));
    let (tx, rx) = mpsc::sync_channel::<Item>(ahead);
    for _ in 0..jobs.min(total) {
        let (clips, gate, tx) = (Arc::clone(&clips), Arc::clone(&gate), tx.clone());
        let preparer = scorer.preparer();
        let target = options.target;
        // Detached: after Ctrl-C the run returns without waiting for a long decode to end.
        thread::spawn(move || loop {
            let Some(i) = take(&gate, total, ahead) else {
                return;
            };
            let clip = &clips[i];
            let source = fingerprint(&clip.path);
            let prepared =
                panic::catch_unwind(AssertUnwindSafe(|| preparer.prepare(&clip.path, target)))
                    .unwrap_or_else(|p| {
                        Err(Error::Internal(format!(
                            "decode panicked: {}",
                            panic_text(&p)
                        )))
                    });
            if tx.send((i, source, prepared)).is_err() {
                return;
            }
        });
    }
    drop(tx);

    let stop_workers = || {
        let (lock, cv) = &*gate;
        if let Ok(mut g) = lock.lock() {
            g.stop = true;
        }
        cv.notify_all();
    };
    let mut pending: BTreeMap<usize, (Option<Source>, Result<Prepared, Error>)> = BTreeMap::new();
    let mut result = Ok(());
    let mut i = 0;
    'clips: while i < total {
        if options.cancel.load(AtomicOrdering::SeqCst) {
            summary.interrupted = true;
            break;
        }
        // Wait for clip i; later ones that arrive first wait in `pending` (at most `ahead`).
        let (source, prepared) = loop {
            if let Some(item) = pending.remove(&i) {
                break item;
            }
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok((j, source, prepared)) => {
                    pending.insert(j, (source, prepared));
                }
                Err(RecvTimeoutError::Timeout) => {
                    if options.cancel.load(AtomicOrdering::SeqCst) {
                        summary.interrupted = true;
                        break 'clips;
                    }
                }
                // Every worker gone without sending clip i: only a bug gets here.
                Err(RecvTimeoutError::Disconnected) => {
                    break (
                        None,
                        Err(Error::Internal("the decode workers stopped".into())),
                    )
                }
            }
        };
        {
            let (lock, cv) = &*gate;
            if let Ok(mut g) = lock.lock() {
                g.consumed = i + 1;
            }
            cv.notify_all();
        }
        let clip = &clips[i];
        let report = prepared.and_then(|p| {
            panic::catch_unwind(AssertUnwindSafe(|| scorer.score_prepared(p))).unwrap_or_else(|p| {
                Err(Error::Internal(format!(
                    "inference panicked: {}",
                    panic_text(&p)
                )))
            })
        });
        let line = match &report {
            Ok(report) => serde_json::to_string(&ScoredRecord { report, source }),
            Err(e) => serde_json::to_string(&ErrorRecord::new(clip.name(), e)),
        };
        let written = line
            .map_err(|e| BatchError::output(Path::new("<json>"), e))
            .and_then(|line| sink.write(clip, line));
        if let Err(e) = written {
            result = Err(e);
            break;
        }
        i += 1;
        let error = report.as_ref().err();
        if error.is_some() {
            summary.failed += 1;
        } else {
            summary.scored += 1;
        }
        observer.done(clip, error);
        if error.is_some() && options.fail_fast {
            break;
        }
    }
    stop_workers();
    drop(sink);
    summary.left = total - summary.scored - summary.failed;
    // A resumed file holds the old records first and the new ones after them: once every
    // clip has its record, put the file back in natural order of the clips.
    if result.is_ok() && summary.left == 0 && !matches!(plan.repair, Repair::Create) {
        if let Output::Lines(path) = &plan.output {
            result = sort_lines(path);
        }
    }
    summary.elapsed = started.elapsed();
    observer.finish(&summary);
    result.map(|()| summary)
}

/// Rewrite `path` (temporary file, then rename) with its records in natural order of their
/// clips, if they are not already.
pub fn sort_lines(path: &Path) -> Result<(), BatchError> {
    let fail = |e: io::Error| BatchError::output(path, io_reason(&e));
    let file = File::open(path).map_err(fail)?;
    let existing = parse_existing(io::BufReader::new(file))
        .map_err(|reason| BatchError::output(path, reason))?;
    let mut lines = existing.lines;
    let order = |a: &ExistingLine, b: &ExistingLine| {
        natural_path_cmp(Path::new(&a.info.clip), Path::new(&b.info.clip))
    };
    if lines.windows(2).all(|w| order(&w[0], &w[1]).is_le()) {
        return Ok(());
    }
    lines.sort_by(order);
    let ranges: Vec<(u64, u64)> = lines.iter().map(|l| (l.start, l.len)).collect();
    rewrite_lines(path, &ranges).map_err(fail)
}

/// The next clip index for a worker, once it is at most `ahead` in front of inference; `None`
/// when there is nothing left or the run stopped.
pub(super) fn take(gate: &(Mutex<Gate>, Condvar), total: usize, ahead: usize) -> Option<usize> {
    let (lock, cv) = gate;
    let mut g = lock.lock().ok()?;
    loop {
        if g.stop || g.next >= total {
            return None;
        }
        if g.next < g.consumed + ahead {
            g.next += 1;
            return Some(g.next - 1);
        }
        g = cv.wait(g).ok()?;
    }
}

pub(super) fn panic_text(payload: &Box<dyn std::any::Any + Send>) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown cause".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_codes_merge() {
        use ExitCode::*;
        assert_eq!(merge(Success, Success), Success);
        assert_eq!(merge(Success, Failure), Failure);
        assert_eq!(merge(BadInput, Success), Failure);
        assert_eq!(merge(Failure, Interrupted), Interrupted);
        assert_eq!(merge(Interrupted, Success), Interrupted);
        let s = |failed, interrupted| Summary {
            failed,
            interrupted,
            ..Summary::default()
        };
        assert_eq!(s(0, false).exit_code().code(), 0);
        assert_eq!(s(2, false).exit_code().code(), 1);
        assert_eq!(s(2, true).exit_code().code(), 130);
        assert_eq!(s(0, true).exit_code().code(), 130);
    }
}
