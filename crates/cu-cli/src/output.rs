//! Writing to stdout and stderr. Rust ignores SIGPIPE, so `println!` panics when the reader
//! has gone (`cu eval ... | head -1`); [`outln!`] and [`out!`] instead end the process
//! quietly with [`CLOSED_PIPE`], as a tool killed by SIGPIPE would. [`errln!`] ignores a
//! closed stderr (there is nowhere left to report to).

use std::io::Write;

/// Exit code on a closed stdout: 128 + SIGPIPE, what a shell shows for a tool that SIGPIPE
/// ended.
pub const CLOSED_PIPE: i32 = 141;

/// Writes formatted text to stdout and flushes it; a closed pipe ends the process quietly
/// ([`CLOSED_PIPE`]), any other write error with a message and exit code 2.
pub fn write_stdout(args: std::fmt::Arguments<'_>) {
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_fmt(args).and_then(|()| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(CLOSED_PIPE);
        }
        write_stderr(format_args!("cu: error: writing to stdout: {e}\n"));
        std::process::exit(2);
    }
}

/// Writes formatted text to stderr, ignoring errors.
pub fn write_stderr(args: std::fmt::Arguments<'_>) {
    let _ = std::io::stderr().lock().write_fmt(args);
}

/// `print!` through [`write_stdout`].
macro_rules! out {
    ($($t:tt)*) => { $crate::output::write_stdout(format_args!($($t)*)) };
}

/// `println!` through [`write_stdout`].
macro_rules! outln {
    ($($t:tt)*) => { $crate::output::write_stdout(format_args!("{}\n", format_args!($($t)*))) };
}

/// `eprintln!` through [`write_stderr`].
macro_rules! errln {
    ($($t:tt)*) => { $crate::output::write_stderr(format_args!("{}\n", format_args!($($t)*))) };
}

pub(crate) use {errln, out, outln};
