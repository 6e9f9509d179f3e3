//! `cfgslam keygen`: a robot's ed25519 key for sealing its maps.

use super::CliError;
use cfgslam_cli::process::{new_secret_key, write_secret_key};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `cfgslam keygen`.
#[derive(Args)]
pub struct KeygenArgs {
    /// Where to write the secret key (refused if it exists).
    #[arg(long)]
    out: PathBuf,
}

/// Writes a new secret key and prints its public half (for the team file).
pub fn exec(args: KeygenArgs) -> Result<(), CliError> {
    if args.out.exists() {
        return Err(CliError::Input(format!("{}: exists; a key is never overwritten", args.out.display())));
    }
    let key = new_secret_key().map_err(CliError::Input)?;
    write_secret_key(&args.out, &key).map_err(CliError::Input)?;
    say!("{}", key.public().to_hex());
    Ok(())
}
