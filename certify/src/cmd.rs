//! `teleop certify …`, the command line of the `teleop-certify` binary: Theorems 1 and 2
//! of the paper as LMIs (this crate).
//!
//! | subcommand | what it answers |
//! |------------|-----------------|
//! | `mati`     | the largest certified sampling bound MATI for given gains, N and MAD |
//! | `mad`      | the largest certified delay bound MAD for a given sampling interval |
//! | `tables`   | the paper's Tables I–IV recomputed, each cell beside the printed one |
//! | `check`    | whether a scenario's h and MAD are certified for its protocol |
//! | `map`      | certified vs simulated region over a grid of h × MAD |
//!
//! Exit codes: 0 answered (for `check`: certified); 1 `check` found the scenario not
//! certified, or something failed; 2 bad input.

mod bounds;
mod check;
mod flags;
mod gains;
mod map;
mod print;
mod tables;

use teleop_cli::CliError;

/// Arguments of `teleop certify`.
#[derive(Debug, clap::Args)]
pub struct CertifyArgs {
    #[command(subcommand)]
    command: CertifyCommand,
}

#[derive(Debug, clap::Subcommand)]
enum CertifyCommand {
    /// Largest certified MATI for a protocol, N, gains and MAD.
    Mati(bounds::MatiArgs),
    /// Largest certified MAD for a protocol, N, gains and sampling interval.
    Mad(bounds::MadArgs),
    /// Recompute the paper's Tables I–IV and mark every cell that differs.
    Tables(tables::TablesArgs),
    /// Is a scenario's sampling interval and MAD certified for its protocol?
    Check(check::CheckArgs),
    /// Sweep h × MAD: certified or not, and what the simulator does there.
    Map(map::MapArgs),
}

/// Runs `teleop certify`.
pub fn run(args: CertifyArgs) -> Result<(), CliError> {
    quiet_solver_panics();
    match args.command {
        CertifyCommand::Mati(a) => bounds::run_mati(a),
        CertifyCommand::Mad(a) => bounds::run_mad(a),
        CertifyCommand::Tables(a) => tables::run(a),
        CertifyCommand::Check(a) => check::run(a),
        CertifyCommand::Map(a) => map::run(a),
    }
}

/// clarabel panics on some badly conditioned iterates; `teleop_certify` catches that
/// and reports the point as inconclusive, so the default hook's message and backtrace
/// would only alarm. Panics from anywhere else are still printed as usual.
fn quiet_solver_panics() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let from_solver = info
            .location()
            .is_some_and(|l| l.file().contains("clarabel"));
        if !from_solver {
            previous(info);
        }
    }));
}
