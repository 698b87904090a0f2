//! `importance-cli`: parse the command line, run the library, print JSON or a one-line error.

mod cli;

use std::io::{self, Write};
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use importance_cli::output;
use importance_cli::Scorer;

use crate::cli::{Cli, Command, EvalArgs, ScoreArgs};

fn main() -> ExitCode {
    // Usage errors: clap prints them and exits 2 (0 for --help and --version).
    let cli = Cli::parse();
    let code = match run(cli) {
        Ok(()) => 0,
        Err(err) => report(&err),
    };
    ExitCode::from(code)
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Score(args) => score(&args),
        Command::Eval(args) => eval(&args),
    }
}

fn score(args: &ScoreArgs) -> anyhow::Result<()> {
    let mut scorer = Scorer::new(&args.settings())?;
    for note in scorer.notes() {
        message(&format!("note: {note}"));
    }
    let report = scorer.score(&args.clip, args.target())?;
    // Rendered in full before the first byte is written: no partial JSON on any failure.
    let json = output::to_json(&report, args.pretty).context("output: json")?;
    print_stdout(&json)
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

/// Print the error as one line and choose the exit code; a closed stdout (`| head`) is not an
/// error worth a message.
fn report(err: &anyhow::Error) -> u8 {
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

/// One line on stderr; if stderr itself is gone there is nobody left to tell.
fn message(text: &str) {
    let line = text.replace(['\n', '\r'], " ");
    let _ = writeln!(io::stderr(), "importance-cli: {line}");
}
