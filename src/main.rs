//! `importance-cli`: parse the command line, run the library, print JSON or a one-line error.

mod cli;

use std::io::{self, IsTerminal, Write};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::Context;
use clap::Parser;
use importance_cli::Scorer;
use importance_cli::{batch, draw, output, stream};

use crate::cli::{BatchArgs, BenchSessionsArgs, Cli, Command, EvalArgs, ScoreArgs, StreamArgs};

fn main() -> ExitCode {
    limit_malloc_arenas();
    // Usage errors: clap prints them and exits 2 (0 for --help and --version).
    let cli = Cli::parse();
    let code = match run(cli) {
        Ok(()) => 0,
        Err(err) => report(&err),
    };
    ExitCode::from(code)
}

/// glibc gives each thread that allocates its own malloc arena and hands little of it back:
/// with `batch`'s decode workers beside ONNX Runtime's threads that was about 170 MB of peak RSS
/// on paper-size models. Two arenas showed no cost in speed.
fn limit_malloc_arenas() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets a tunable, here before any other thread exists. Its result
    // (0 if refused) changes nothing we rely on.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 2);
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Score(args) => score(&args),
        Command::Eval(args) => eval(&args),
        Command::Batch(args) => batch(&args),
        Command::Stream(args) => stream(&args),
        Command::BenchSessions(args) => bench_sessions(&args),
    }
}

/// `bench-sessions` (hidden): the benchmark's "sessions alone" baseline, as JSON.
fn bench_sessions(args: &BenchSessionsArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let mut scorer = Scorer::new(&args.model.settings())?;
    let load_ms = started.elapsed().as_secs_f64() * 1e3;
    let prepared = scorer
        .preparer()
        .prepare(&args.clip, args.window.target())?;
    let mut times = scorer.time_sessions(&prepared, args.repeat)?;
    times.load_ms = Some(load_ms);
    let mut json = serde_json::to_string(&times).context("output: json")?;
    json.push('\n');
    print_stdout(&json)
}

fn score(args: &ScoreArgs) -> anyhow::Result<()> {
    let mut scorer = Scorer::new(&args.settings())?;
    tell(&scorer);
    let prepared = scorer.preparer().prepare(&args.clip, args.target())?;
    let frame = args.draw.as_ref().map(|_| prepared.target.clone());
    let report = scorer.score_prepared(prepared)?;
    // Rendered in full before the first byte is written: no partial JSON on any failure.
    let json = output::to_json(&report, args.pretty).context("output: json")?;
    if let (Some(path), Some(frame)) = (&args.draw, frame) {
        draw::write_png(&draw::annotate(&frame, &report.objects), path)?;
    }
    print_stdout(&json)
}

/// `stream`: JSON lines as the windows are scored (plus pictures, video, progress bar).
fn stream(args: &StreamArgs) -> anyhow::Result<()> {
    let mut scorer = Scorer::new(&args.model.settings())?;
    tell(&scorer);
    if args.model.pad_short {
        message("note: --pad-short has no effect with stream");
    }
    let outputs = stream::Outputs {
        jsonl: args.out.clone(),
        draw_dir: args.draw_dir.clone(),
        render: args.render.clone(),
        progress: io::stderr().is_terminal(),
    };
    match stream::run(&mut scorer, &args.clip, &args.options(), &outputs) {
        Ok(_) => Ok(()),
        Err(stream::StreamError::Score(e)) => Err(e.into()),
        Err(stream::StreamError::Write(e)) => Err(e.into()),
        Err(stream::StreamError::Output { path, cause }) => {
            Err(anyhow::Error::new(cause).context(format!("output: {path}")))
        }
    }
}

fn eval(args: &EvalArgs) -> anyhow::Result<()> {
    let report = importance_cli::eval::evaluate(&args.options())?;
    let _ = io::stderr().write_all(report.table().as_bytes());
    if let Some(plot) = &args.plot {
        report.write_plot(plot)?;
    }
    let json = report.to_json().context("output: json")?;
    print_stdout(&json)
}

/// Data goes to stdout in one write, so a failure never leaves half a document.
fn print_stdout(text: &str) -> anyhow::Result<()> {
    let mut stdout = io::stdout().lock();
    stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
        .context("output: <stdout>")
}

/// `batch`: score many clips; it prints its own messages (failures, summary) and exit code.
fn batch(args: &BatchArgs) -> anyhow::Result<()> {
    let code = batch_run(args).unwrap_or_else(|err| {
        message(&err.to_string());
        err.exit_code()
    });
    match code {
        importance_cli::ExitCode::Success => Ok(()),
        code => Err(Exit(code.code() as u8).into()),
    }
}

fn batch_run(args: &BatchArgs) -> Result<importance_cli::ExitCode, batch::BatchError> {
    // Inputs, then models, then the existing output (read only): a usage or model problem
    // stops here with the output untouched.
    let mut clips = batch::expand(&args.inputs)?;
    if let Some(shard) = args.shard {
        clips.retain(|clip| shard.contains(&clip.path));
    }
    let mut scorer = Scorer::new(&args.model.settings())?;
    tell(&scorer);
    let plan = batch::plan(clips, &args.output())?;

    // First Ctrl-C: finish and write the clip being scored, then stop (exit 130); a second one
    // stops at once (whole lines only still: the next run drops a cut-off last line).
    let cancel = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&cancel);
    if let Err(e) = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    }) {
        message(&format!("note: Ctrl-C will not stop cleanly: {e}"));
    }
    let options = batch::Options {
        jobs: args.jobs(),
        target: args.window.target(),
        fail_fast: args.fail_fast,
        cancel,
    };
    let mut progress = batch::Progress::new(io::stderr().is_terminal(), args.quiet);
    let summary = batch::run(&mut scorer, plan, &options, &mut progress)?;
    Ok(summary.exit_code())
}

/// An exit code whose message has already been printed.
#[derive(Debug)]
struct Exit(u8);

impl std::fmt::Display for Exit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "exit {}", self.0)
    }
}

impl std::error::Error for Exit {}

/// Print the error as one line and choose the exit code; a closed stdout (`| head`) is not an
/// error worth a message.
fn report(err: &anyhow::Error) -> u8 {
    if let Some(Exit(code)) = err.downcast_ref::<Exit>() {
        return *code;
    }
    let broken_pipe = err.chain().any(|e| {
        e.downcast_ref::<io::Error>()
            .is_some_and(|e| e.kind() == io::ErrorKind::BrokenPipe)
    });
    if broken_pipe {
        return 0;
    }
    let code = err
        .chain()
        .find_map(|e| {
            e.downcast_ref::<importance_cli::Error>()
                .map(importance_cli::Error::exit_code)
                .or_else(|| {
                    e.downcast_ref::<importance_cli::eval::EvalError>()
                        .map(importance_cli::eval::EvalError::exit_code)
                })
        })
        .unwrap_or(importance_cli::ExitCode::Failure);
    message(&format!("{err:#}"));
    code.code() as u8
}

/// The scorer's warnings and notes, one line each on stderr.
fn tell(scorer: &Scorer) {
    for warning in scorer.warnings() {
        message(&format!("warning: {warning}"));
    }
    for note in scorer.notes() {
        message(&format!("note: {note}"));
    }
}

/// One line on stderr; if stderr itself is gone there is nobody left to tell.
fn message(text: &str) {
    let line = text.replace(['\n', '\r'], " ");
    let _ = writeln!(io::stderr(), "importance-cli: {line}");
}
