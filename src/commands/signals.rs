//! Stop requests from outside: SIGINT (Ctrl-C) and SIGTERM.
//!
//! The first one sets a flag that `batch` and `stream` check between records: they finish the
//! record in hand, remove their temporaries and exit 130 (SIGINT) or 143 (SIGTERM). A second one
//! ends the process at once with `_exit` (signal-hook's conditional shutdown): `exit` would run
//! the atexit handlers, which tear ONNX Runtime down under the inference still running, and the
//! clip in hand would then get a false error record (seen as "GetElementType is not
//! implemented").

use std::io;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

use crate::error::ExitCode;

/// The flag of [`install`], registered once per process.
static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
/// The first signal received, 0 before.
static RECEIVED: AtomicUsize = AtomicUsize::new(0);

/// Handle SIGINT and SIGTERM from now on; the returned flag is set by the first of them.
///
/// signal-hook's actions run in the order they were registered, so for each signal: a second
/// signal (the flag already set) ends the process with `_exit` and that signal's code
/// (`register_conditional_shutdown`); otherwise the signal is recorded, then the flag set.
pub fn install() -> io::Result<Arc<AtomicBool>> {
    let mut result = Ok(());
    let flag = FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        result = register(&flag);
        flag
    });
    result.map(|()| Arc::clone(flag))
}

#[cfg(unix)]
fn register(flag: &Arc<AtomicBool>) -> io::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    use signal_hook::flag;
    for signal in [SIGINT, SIGTERM] {
        flag::register_conditional_shutdown(signal, exit_code_of(signal).code(), Arc::clone(flag))?;
        flag::register_usize(signal, &RECEIVED, signal as usize)?;
        flag::register(signal, Arc::clone(flag))?;
    }
    Ok(())
}

#[cfg(not(unix))]
fn register(_flag: &Arc<AtomicBool>) -> io::Result<()> {
    Ok(())
}

/// The exit code after a stop request: 130 for SIGINT, 143 for SIGTERM (128 + the signal).
pub fn exit_code_of(signal: i32) -> ExitCode {
    #[cfg(unix)]
    if signal == libc::SIGTERM {
        return ExitCode::Terminated;
    }
    let _ = signal;
    ExitCode::Interrupted
}

/// The exit code for the stop request received, [`ExitCode::Interrupted`] if none was.
pub fn stop_exit_code() -> ExitCode {
    exit_code_of(i32::try_from(RECEIVED.load(Ordering::SeqCst)).unwrap_or(0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_codes_are_128_plus_the_signal() {
        assert_eq!(exit_code_of(libc::SIGINT).code(), 130);
        assert_eq!(exit_code_of(libc::SIGTERM).code(), 143);
    }
}
