//! The binary's [`Observer`] of a batch: a progress bar and a line per failed clip on stderr.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::commands::batch::inputs::Clip;
use crate::commands::batch::run::{Observer, Summary};
use crate::error::Error;

/// The binary's observer: an indicatif bar on stderr (only when it is a terminal) and a line
/// per failed clip, both silenced by `quiet`.
pub struct Progress {
    bar: Option<ProgressBar>,
    quiet: bool,
    failed: usize,
}

impl Progress {
    pub fn new(terminal: bool, quiet: bool) -> Progress {
        Progress {
            bar: (terminal && !quiet).then(ProgressBar::hidden),
            quiet,
            failed: 0,
        }
    }

    fn say(&self, line: &str) {
        if self.quiet {
            return;
        }
        match &self.bar {
            Some(bar) => bar.println(line),
            None => eprintln!("{line}"),
        }
    }
}

impl Observer for Progress {
    fn start(&mut self, to_score: usize, _skipped: usize) {
        if let Some(bar) = &self.bar {
            bar.set_length(to_score as u64);
            let style = ProgressStyle::with_template(
                "{elapsed:>4} [{bar:30}] {pos}/{len} clips, {per_sec}, ETA {eta}{msg}",
            )
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| ProgressStyle::default_bar());
            bar.set_style(style);
            bar.set_draw_target(ProgressDrawTarget::stderr());
        }
    }

    fn done(&mut self, _clip: &Clip, error: Option<&Error>) {
        if let Some(e) = error {
            self.failed += 1;
            self.say(&format!(
                "importance-cli: {}",
                e.to_string().replace('\n', " ")
            ));
        }
        if let Some(bar) = &self.bar {
            if self.failed > 0 {
                bar.set_message(format!(", {} failed", self.failed));
            }
            bar.inc(1);
        }
    }

    fn finish(&mut self, summary: &Summary) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
        self.say(&format!("importance-cli: batch: {}", summary.line()));
    }
}
