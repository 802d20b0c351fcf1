//! `duethoi`: the command line of the engine (`src/cli/`); the work itself lives in the library so
//! that it can be tested there.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
