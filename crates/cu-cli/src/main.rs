//! The `cu` command: flags are parsed into [`cu_args::Cli`], validated into a per-command
//! config, handed to one library call, and the result rendered. Every error is printed once,
//! here, and mapped to an exit code: 0 success, 2 bad input or failure, 130 interrupted
//! (SIGINT / SIGTERM, [`interrupt`]), 141 stdout closed by its reader ([`output`]).

mod calibrate;
mod check;
mod detect;
mod eval;
mod explain;
mod interrupt;
mod output;
mod progress;
mod synth;

use clap::Parser;
use cu_args::{Cli, Command};
use output::errln;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = Cli::parse();
    // The commands whose long loops stop cleanly on a signal (the others keep the default:
    // they write their few files at the end, atomically).
    let graceful = match &cli.command {
        Command::Detect(_) | Command::Synth(_) => true,
        Command::Eval(a) => a.pred.is_none(),
        Command::Explain(a) => a.det.is_none(),
        Command::Calibrate(a) => a.det.is_none(),
        Command::Check(_) => false,
    };
    if graceful && let Err(e) = interrupt::install() {
        errln!("cu: error: cannot install the SIGINT / SIGTERM handlers: {e}");
        return ExitCode::from(2);
    }
    let result = match cli.command {
        Command::Eval(a) => eval::run(a, cli.quiet),
        Command::Check(a) => check::run(a, cli.quiet),
        Command::Synth(a) => synth::run(a, cli.quiet),
        Command::Detect(a) => detect::run(a, cli.quiet),
        Command::Explain(a) => explain::run(a, cli.quiet),
        Command::Calibrate(a) => calibrate::run(a, cli.quiet),
    };
    let code = match result {
        Ok(code) => code,
        Err(e) => {
            errln!("cu: error: {e:#}");
            ExitCode::from(2)
        }
    };
    if interrupt::requested() {
        errln!("cu: interrupted: every file written is complete; the rest was not started");
        return ExitCode::from(interrupt::EXIT);
    }
    code
}
