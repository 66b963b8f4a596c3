//! The scenario flags shared by `teleop sim` and the process binaries, so that every
//! program reads a scenario the same way.

use teleop_common::config::{ConfigError, Overrides, ProtocolKind, Scenario};
use teleop_common::fault::Outage;

fn numbers(s: &str, what: &str, n: usize) -> Result<Vec<f64>, String> {
    let parts: Vec<&str> = s.split(':').collect();
    let parsed: Option<Vec<f64>> = parts.iter().map(|p| p.trim().parse().ok()).collect();
    match parsed {
        Some(v) if v.len() == n => Ok(v),
        _ => Err(format!("`{s}` is not {what}")),
    }
}

fn parse_spike(s: &str) -> Result<(f64, f64), String> {
    let v = numbers(s, "PROBABILITY:DELAY (e.g. 0.05:0.5)", 2)?;
    Ok((v[0], v[1]))
}

fn parse_outage(s: &str) -> Result<Outage, String> {
    let v = numbers(s, "SLAVE:FROM:TO (e.g. 2:5:8, seconds)", 3)?;
    if v[0].fract() != 0.0 || v[0] < 1.0 {
        return Err(format!("`{s}`: the slave must be a whole number ≥ 1"));
    }
    Ok(Outage {
        slave: v[0] as usize,
        from: v[1],
        to: v[2],
    })
}

/// `--scenario NAME|FILE` and its overrides.
#[derive(Debug, Clone, clap::Args)]
pub struct ScenarioArgs {
    /// Built-in scenario (free-motion, bounded-force, wall-contact) or a TOML file.
    #[arg(long, default_value = teleop_common::config::DEFAULT_SCENARIO, value_name = "NAME|FILE")]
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
    /// Fault: each instant's transmission is lost with probability P.
    #[arg(long, value_name = "P", allow_negative_numbers = true)]
    pub loss: Option<f64>,
    /// Fault: with probability P, T_k is DELAY seconds instead (may exceed MAD).
    #[arg(long, value_name = "P:DELAY", value_parser = parse_spike)]
    pub spike: Option<(f64, f64)>,
    /// Fault: slave I's link is down for s_k in [FROM, TO) seconds.
    #[arg(long, value_name = "I:FROM:TO", value_parser = parse_outage)]
    pub outage: Option<Outage>,
    /// Seed of the loss and spike draws.
    #[arg(long, value_name = "SEED")]
    pub fault_seed: Option<u64>,
    /// Sampling intervals of silence after which a link counts as lost.
    #[arg(long, value_name = "N")]
    pub link_timeout: Option<u32>,
}

impl ScenarioArgs {
    /// The overrides these flags ask for.
    pub fn overrides(&self) -> Overrides {
        Overrides {
            protocol: self.protocol,
            sampling: self.sampling,
            duration: self.duration,
            slaves: self.slaves,
            loss: self.loss,
            spike: self.spike,
            outage: self.outage,
            fault_seed: self.fault_seed,
            link_timeout: self.link_timeout,
        }
    }

    /// Loads the scenario and applies the overrides; validated.
    pub fn load(&self) -> Result<Scenario, ConfigError> {
        let mut s = Scenario::load(&self.scenario)?;
        s.apply(&self.overrides())?;
        Ok(s)
    }
}
