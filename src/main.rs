//! `duethoi`: the command line of the engine. Each subcommand is a variant of [`Command`]; the
//! work itself lives in the library so that it can be tested there.

use std::io::{self, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use duethoi::text::{MiniLm, TextEncoder};
use duethoi::{Backend, CpuBackend, Error, GpuBackend, Result, WeightFile};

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
    /// Print the token ids and the text embedding of TEXT as JSON: `{"ids": [...], "embedding": [...]}`.
    Embed {
        /// The instruction to encode.
        text: String,
        /// Where to run the encoder.
        #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
        backend: BackendChoice,
        /// The weights folder (default: $DUETHOI_WEIGHTS or the checkout's weights/).
        #[arg(long)]
        weights: Option<PathBuf>,
    },
}

/// Which backend runs the models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum BackendChoice {
    /// The GPU if an adapter is found, otherwise the CPU.
    Auto,
    Gpu,
    Cpu,
}

/// Runs `$body` with `$b` bound to the chosen backend (the models are generic over it).
macro_rules! with_backend {
    ($choice:expr, |$b:ident| $body:expr) => {
        match $choice {
            BackendChoice::Cpu => {
                let $b = &CpuBackend::new();
                $body
            }
            BackendChoice::Gpu => {
                let $b = &GpuBackend::headless()?;
                $body
            }
            BackendChoice::Auto => match GpuBackend::headless() {
                Ok(gpu) => {
                    let $b = &gpu;
                    $body
                }
                Err(_) => {
                    let $b = &CpuBackend::new();
                    $body
                }
            },
        }
    };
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
        Command::Embed { text, backend, weights } => {
            let dir = weights.unwrap_or_else(duethoi::weights::default_dir).join("text");
            with_backend!(backend, |b| embed(b, &dir, &text))
        }
    }
}

fn embed<B: Backend>(b: &B, dir: &std::path::Path, text: &str) -> Result<()> {
    let encoder = MiniLm::load_dir(b, dir)?;
    let ids = encoder.token_ids(text)?;
    let embedding = encoder.embed(b, &[text])?;
    let json = serde_json::json!({"ids": ids, "embedding": embedding.data()});
    print_stdout(&format!("{json}\n"))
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
