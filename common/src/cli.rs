//! The scenario flags shared by `teleop sim` and the process binaries, so that every
//! program reads a scenario the same way.

use crate::config::{ConfigError, Overrides, ProtocolKind, Scenario};

/// `--scenario NAME|FILE` and its overrides.
#[derive(Debug, Clone, clap::Args)]
pub struct ScenarioArgs {
    /// Built-in scenario (free-motion, bounded-force, wall-contact) or a TOML file.
    #[arg(long, default_value = "free-motion", value_name = "NAME|FILE")]
    pub scenario: String,
    /// Scheduling protocol: rr (Round-Robin) or tod (Try-Once-Discard).
    #[arg(long, value_name = "rr|tod")]
    pub protocol: Option<ProtocolKind>,
    /// Sampling interval h in seconds (a whole multiple of dt).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub sampling: Option<f64>,
    /// Simulated duration in seconds.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Number of slaves N (≥ 2); formation offsets are spread on a circle.
    #[arg(long, value_name = "N", allow_negative_numbers = true)]
    pub slaves: Option<usize>,
}

impl ScenarioArgs {
    /// The overrides these flags ask for.
    pub fn overrides(&self) -> Overrides {
        Overrides {
            protocol: self.protocol,
            sampling: self.sampling,
            duration: self.duration,
            slaves: self.slaves,
        }
    }

    /// Loads the scenario and applies the overrides; validated.
    pub fn load(&self) -> Result<Scenario, ConfigError> {
        let mut s = Scenario::load(&self.scenario)?;
        s.apply(&self.overrides())?;
        Ok(s)
    }
}
