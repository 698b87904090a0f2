//! One module per subcommand. Each has an `execute` that the binary calls with the options it
//! built from the command line; it runs the pipeline, writes the data to stdout (or the files
//! asked for) and the messages to stderr ([`console`]), and returns the exit code, or an error
//! that knows its own ([`crate::error::Failure`]).

pub mod batch;
pub mod bench;
pub mod console;
pub mod eval;
pub mod paths;
pub mod score;
pub mod signals;
pub mod stream;
pub mod synth_drive;
pub mod track;
pub mod tracks_out;
pub mod version;
