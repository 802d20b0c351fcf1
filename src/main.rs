//! `duethoi`: the command line of the engine. Each subcommand is a variant of [`Command`]; the
//! work itself lives in the library so that it can be tested there.

use std::io::{self, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use duethoi::{hand, Error, Result, WeightFile};

/// Bimanual hand–object motion from language (DuetHOI).
#[derive(Parser)]
#[command(name = "duethoi", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect a weight file: its config (JSON) and its tensors' names, dtypes, shapes and
    /// parameter counts.
    Info {
        /// The safetensors weight file.
        file: PathBuf,
    },
    /// Build the project's procedural right-hand rig (the shipped
    /// `weights/hand/duethoi_right.safetensors`, byte for byte) and optionally a picture of it.
    HandRig {
        /// Where to write the rig (hand format `duethoi.hand/1`).
        #[arg(long)]
        out: PathBuf,
        /// Also write a PNG contact sheet of the rig (rest, fist, point, spread, left hand).
        #[arg(long)]
        picture: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("duethoi: {err}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info { file } => print_stdout(&WeightFile::open(&file)?.describe()),
        Command::HandRig { out, picture } => {
            let rig = hand::procedural::procedural_right_rig()?;
            rig.save(&out)?;
            if let Some(picture) = picture {
                hand::procedural::rig_contact_sheet(&hand::HandModel::new(rig))?.write_png(&picture)?;
            }
            Ok(())
        }
    }
}

/// Writes to stdout without `print!`'s panic when the reader has gone (`duethoi info f | head`).
fn print_stdout(text: &str) -> Result<()> {
    io::stdout()
        .lock()
        .write_all(text.as_bytes())
        .map_err(|source| Error::Io { path: PathBuf::from("<stdout>"), source })
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    #[test]
    fn cli_definition_is_consistent() {
        super::Cli::command().debug_assert();
    }
}
