//! Stop requests from outside: SIGINT (Ctrl-C) and SIGTERM.
//!
//! The first one sets a flag that `batch` and `stream` check between records: they finish the
//! record in hand, remove their temporaries and exit 130 (SIGINT) or 143 (SIGTERM). A second one
//! ends the process at once with `_exit`: `exit` would run the atexit handlers, which tear ONNX
//! Runtime down under the inference still running, and the clip in hand would then get a false
//! error record (seen as "GetElementType is not implemented").

use std::io;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Arc, OnceLock};

use crate::error::ExitCode;

/// The flag of [`install`], read by the handler (an atomic load once set: signal-safe).
static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
/// The first signal received, 0 before.
static RECEIVED: AtomicI32 = AtomicI32::new(0);

#[cfg(unix)]
extern "C" fn on_signal(signal: libc::c_int) {
    if RECEIVED
        .compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst)
        .is_err()
    {
        // SAFETY: _exit is async-signal-safe.
        unsafe { libc::_exit(exit_code_of(signal).code()) };
    }
    if let Some(flag) = FLAG.get() {
        flag.store(true, Ordering::SeqCst);
    }
}

/// Handle SIGINT and SIGTERM from now on; the returned flag is set by the first of them.
pub fn install() -> io::Result<Arc<AtomicBool>> {
    let flag = Arc::clone(FLAG.get_or_init(|| Arc::new(AtomicBool::new(false))));
    #[cfg(unix)]
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction with our handler is a valid argument; the handler only
        // touches atomics and calls _exit.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            if libc::sigaction(signal, &action, std::ptr::null_mut()) != 0 {
                return Err(io::Error::last_os_error());
            }
        }
    }
    Ok(flag)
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
    exit_code_of(RECEIVED.load(Ordering::SeqCst))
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
