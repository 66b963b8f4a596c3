//! `teleop certify …` (placeholder until the certification work lands).
use crate::error::CliError;

/// Arguments of `teleop certify`.
#[derive(Debug, clap::Args)]
pub struct CertifyArgs {}

/// Runs `teleop certify`.
pub fn run(_args: CertifyArgs) -> Result<(), CliError> {
    Err(CliError::Failed("certify is not built yet".into()))
}
