//! `ckbot recognize`: match a `.ckbot` file against the configuration library.
//! (Filled in by the recognition work; the subcommand is wired in `main.rs`.)

/// Arguments of `ckbot recognize`.
#[derive(Debug, clap::Args)]
pub struct RecognizeArgs {
    /// The `.ckbot` file to recognise.
    pub file: std::path::PathBuf,
}

/// Runs the command; returns the process exit code (0 ok, 2 bad input).
pub fn run(_args: &RecognizeArgs) -> anyhow::Result<i32> {
    anyhow::bail!("ckbot recognize is not built yet")
}
