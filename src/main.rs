//! `importance-cli`: parse the command line, run the command, report its error as one line.

mod cli;

use std::io;
use std::process::ExitCode;

use importance_cli::commands::{batch, bench, console, eval, score, stream, synth_drive, track};
use importance_cli::error::Failure;

use crate::cli::Command;

fn main() -> ExitCode {
    limit_malloc_arenas();
    // Usage errors: clap prints them and exits 2 (0 for --help and --version).
    let cli = cli::parse();
    let code = match cli.command {
        Command::Score(args) => finish(score::execute(&args.options())),
        Command::Eval(args) => finish(eval::execute(&args.options(), args.plot.as_deref())),
        Command::Batch(args) => finish(batch::execute(&args.command())),
        Command::Stream(args) => finish(stream::execute(&args.command())),
        Command::Track(args) => finish(track::execute(&args.options())),
        Command::BenchSessions(args) => finish(bench::execute(&args.options())),
        Command::SynthDrive(args) => finish(synth_drive::execute(&args.options())),
        Command::Completions(args) => finish(
            console::print_stdout(&String::from_utf8_lossy(&cli::completions(args.shell)))
                .map(|()| importance_cli::ExitCode::Success),
        ),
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

/// The exit code; an error is printed as one line with its causes (`stage: file: cause`),
/// except that a closed stdout (`| head`) is not an error worth a message.
fn finish<E: Failure>(result: Result<importance_cli::ExitCode, E>) -> u8 {
    let err = match result {
        Ok(code) => return code.code() as u8,
        Err(err) => err,
    };
    let code = err.exit_code();
    let err = anyhow::Error::new(err);
    let broken_pipe = err.chain().any(|e| {
        e.downcast_ref::<io::Error>()
            .is_some_and(|e| e.kind() == io::ErrorKind::BrokenPipe)
    });
    if broken_pipe {
        return 0;
    }
    console::message(&one_prefix(code, format!("{err:#}")));
    code.code() as u8
}

/// Every usage error (exit 2) reads `usage: …` and ends with where to look, as clap's do; the
/// command's own stage (`output: FILE: …`) follows the prefix.
fn one_prefix(code: importance_cli::ExitCode, message: String) -> String {
    if code != importance_cli::ExitCode::Usage {
        return message;
    }
    let rest = message.strip_prefix("usage: ").unwrap_or(&message);
    let help = match std::env::args().nth(1) {
        Some(sub) if !sub.starts_with('-') => format!("importance-cli {sub} --help"),
        _ => "importance-cli --help".to_string(),
    };
    format!("usage: {rest} (see {help})")
}
