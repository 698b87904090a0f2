//! The stop flag of `batch` and `stream` (`commands::signals`, on signal-hook), in a forked child
//! so that its exit is observable: the first SIGINT or SIGTERM only sets the flag, a second one
//! ends the process at once with that signal's exit code. (tests/batch.rs and tests/stream.rs
//! check what the commands do with the flag.)

use std::sync::atomic::Ordering;

use importance_cli::commands::signals;

/// Fork; the child runs `child` and `_exit`s with what it returns (or the signal handler's
/// code); the parent returns the child's exit code.
fn in_child(child: fn() -> i32) -> i32 {
    // SAFETY: this test binary runs one test; the child calls only install (which registers
    // the handlers), raise and _exit before it ends.
    unsafe {
        let pid = libc::fork();
        assert!(pid >= 0, "fork failed");
        if pid == 0 {
            libc::_exit(child());
        }
        let mut status = 0;
        assert_eq!(libc::waitpid(pid, &mut status, 0), pid);
        assert!(libc::WIFEXITED(status), "the child did not exit: {status}");
        libc::WEXITSTATUS(status)
    }
}

#[test]
fn a_first_signal_sets_the_flag_and_a_second_exits_at_once() {
    fn one_signal() -> i32 {
        let Ok(flag) = signals::install() else {
            return 2;
        };
        // SAFETY: raise delivers the signal to this (single-threaded) child.
        unsafe { libc::raise(libc::SIGTERM) };
        if !flag.load(Ordering::SeqCst) {
            return 3;
        }
        // The flag is set and the process goes on; the code it would stop with is SIGTERM's.
        if signals::stop_exit_code().code() == 143 {
            77
        } else {
            4
        }
    }
    assert_eq!(in_child(one_signal), 77);

    fn two_signals() -> i32 {
        let Ok(_flag) = signals::install() else {
            return 2;
        };
        // SAFETY: as above.
        unsafe {
            libc::raise(libc::SIGINT);
            // The second signal must end the process here, with its own code (143).
            libc::raise(libc::SIGTERM);
        }
        0
    }
    assert_eq!(in_child(two_signals), 143);

    fn twice_ctrl_c() -> i32 {
        let Ok(_flag) = signals::install() else {
            return 2;
        };
        // SAFETY: as above.
        unsafe {
            libc::raise(libc::SIGINT);
            libc::raise(libc::SIGINT);
        }
        0
    }
    assert_eq!(in_child(twice_ctrl_c), 130);
}
