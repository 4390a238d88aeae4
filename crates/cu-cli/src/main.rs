//! The `cu` command: flags are parsed into [`args::Cli`], validated into a per-command
//! config, handed to one library call, and the result rendered. Every error is printed once,
//! here, and mapped to an exit code: 0 success, 2 bad input or failure.

mod args;
mod check;
mod detect;
mod eval;
mod explain;
mod progress;
mod render;
mod split;
mod synth;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = args::Cli::parse();
    let result = match cli.command {
        args::Command::Eval(a) => eval::run(a),
        args::Command::Check(a) => check::run(a),
        args::Command::Synth(a) => synth::run(a),
        args::Command::Detect(a) => detect::run(a),
        args::Command::Explain(a) => explain::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("cu: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
