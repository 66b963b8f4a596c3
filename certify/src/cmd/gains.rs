//! `--slaves`, `--kp`, `--kd`, `--dof` and `--gains FILE.toml`.
//!
//! A gains file lists one `[[slave]]` table per slave; each gain is a number k (k·I)
//! or a full n×n matrix as a list of rows:
//!
//! ```toml
//! [[slave]]
//! kp = 20
//! kd = [[20.0, 1.0], [1.0, 22.0]]
//!
//! [[slave]]
//! kp = [[10.0, 0.0], [0.0, 12.0]]
//! kd = 20
//! ```

use std::path::{Path, PathBuf};

use nalgebra::DMatrix;
use serde::Deserialize;
use teleop_cli::CliError;
use teleop_common::config::Gain;

use crate::gains::Gains;

/// The gain flags shared by `mati` and `mad`.
#[derive(Debug, Clone, clap::Args)]
pub(super) struct GainArgs {
    /// Number of slaves N (TOD needs N ≥ 2). Optional with --gains.
    #[arg(long, value_name = "N")]
    slaves: Option<usize>,
    /// Position gains K_i^p: one value K (K·I for every slave) or K1,K2,… (one per slave).
    #[arg(long, value_name = "K[,K…]")]
    kp: Option<String>,
    /// Damping gains K_i^d: one value K (K·I for every slave) or K1,K2,… (one per slave).
    #[arg(long, value_name = "K[,K…]")]
    kd: Option<String>,
    /// Joints per robot n; scalar gains mean K·I_n [default: 2, or the size of the
    /// matrices in --gains].
    #[arg(long, value_name = "n")]
    dof: Option<usize>,
    /// Full gain matrices per slave from a TOML file (instead of --kp/--kd).
    #[arg(long, value_name = "FILE.toml")]
    gains: Option<PathBuf>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GainsFile {
    slave: Vec<SlaveGains>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SlaveGains {
    kp: Gain,
    kd: Gain,
}

fn bad(message: String) -> CliError {
    CliError::BadInput(message)
}

/// One gain list: "K" or "K1,K2,…", each a finite number > 0.
fn parse_list(flag: &str, text: &str, slaves: usize) -> Result<Vec<f64>, CliError> {
    let values = text
        .split(',')
        .map(|item| {
            let item = item.trim();
            match item.parse::<f64>() {
                Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
                Ok(_) => Err(bad(format!(
                    "{flag} value `{item}` is not allowed: gains must be finite numbers > 0"
                ))),
                Err(_) => Err(bad(format!(
                    "{flag} value `{item}` is not a number: give K or K1,K2,… (one per slave)"
                ))),
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    if values.len() != 1 && values.len() != slaves {
        return Err(bad(format!(
            "{flag} has {} values ({text}) but --slaves is {slaves}: give 1 value (used for every slave) or exactly {slaves}",
            values.len()
        )));
    }
    Ok(values)
}

impl GainArgs {
    /// The gains these flags describe.
    pub(super) fn resolve(&self) -> Result<Gains, CliError> {
        if self.slaves == Some(0) {
            return Err(bad(
                "--slaves 0 is not allowed: at least 1 slave (2 for TOD)".into(),
            ));
        }
        if self.dof == Some(0) {
            return Err(bad("--dof 0 is not allowed: at least 1 joint".into()));
        }
        match &self.gains {
            Some(path) => self.read_file(path),
            None => {
                let kp = self
                    .kp
                    .as_deref()
                    .ok_or_else(|| bad("--kp K[,K…] is required (or --gains FILE.toml)".into()))?;
                let kd = self
                    .kd
                    .as_deref()
                    .ok_or_else(|| bad("--kd K[,K…] is required (or --gains FILE.toml)".into()))?;
                // A list of gains says how many slaves there are; a single value does
                // not.
                let listed = kp.split(',').count().max(kd.split(',').count());
                let slaves = match self.slaves {
                    Some(n) => n,
                    None if listed > 1 => listed,
                    None => {
                        return Err(bad(
                            "--slaves N is required with single gains (or give a list, --kp 10,20,30, or full matrices with --gains FILE.toml)"
                                .into(),
                        ));
                    }
                };
                let kp = parse_list("--kp", kp, slaves)?;
                let kd = parse_list("--kd", kd, slaves)?;
                Gains::scalar(slaves, self.dof.unwrap_or(2), &kp, &kd)
                    .map_err(|e| bad(format!("--kp/--kd: {e}")))
            }
        }
    }

    fn read_file(&self, path: &Path) -> Result<Gains, CliError> {
        let shown = path.display();
        if self.kp.is_some() || self.kd.is_some() {
            return Err(bad(format!(
                "--gains {shown} cannot be combined with --kp/--kd: give the gains one way"
            )));
        }
        let text = std::fs::read_to_string(path)
            .map_err(|e| bad(format!("--gains {shown}: cannot read the file: {e}")))?;
        let file: GainsFile = toml::from_str(&text).map_err(|e| {
            bad(format!(
                "--gains {shown}: not a gains file ([[slave]] tables with kp and kd): {}",
                e.to_string().trim_end()
            ))
        })?;
        if let Some(n) = self.slaves
            && n != file.slave.len()
        {
            return Err(bad(format!(
                "--slaves {n} but --gains {shown} has {} [[slave]] tables: they must match",
                file.slave.len()
            )));
        }
        let dof = self.dof.unwrap_or_else(|| {
            file.slave
                .iter()
                .flat_map(|s| [&s.kp, &s.kd])
                .find_map(|g| match g {
                    Gain::Matrix(rows) => Some(rows.len()),
                    Gain::Scalar(_) => None,
                })
                .unwrap_or(2)
        });
        let matrix = |i: usize, name: &str, g: &Gain| -> Result<DMatrix<f64>, CliError> {
            g.matrix(dof)
                .map_err(|e| bad(format!("--gains {shown}: slave[{}].{name} {e}", i + 1)))
        };
        let mut kp = Vec::new();
        let mut kd = Vec::new();
        for (i, s) in file.slave.iter().enumerate() {
            kp.push(matrix(i, "kp", &s.kp)?);
            kd.push(matrix(i, "kd", &s.kd)?);
        }
        Gains::new(kp, kd).map_err(|e| bad(format!("--gains {shown}: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(slaves: Option<usize>, kp: &str, kd: &str) -> GainArgs {
        GainArgs {
            slaves,
            kp: Some(kp.into()),
            kd: Some(kd.into()),
            dof: None,
            gains: None,
        }
    }

    fn message(r: Result<Gains, CliError>) -> String {
        match r {
            Err(CliError::BadInput(m)) => m,
            other => panic!("expected bad input, got {other:?}"),
        }
    }

    #[test]
    fn one_value_or_one_per_slave() {
        let g = args(Some(3), "10,20,30", "20").resolve().expect("gains");
        assert_eq!(g.slaves(), 3);
        assert_eq!(g.dof(), 2);
        assert_eq!(g.proportional(2)[(1, 1)], 30.0);
        assert_eq!(g.damping(1)[(0, 0)], 20.0);
    }

    #[test]
    fn errors_name_the_flag_the_value_and_what_is_allowed() {
        let m = message(args(Some(3), "10,20", "20").resolve());
        assert!(
            m.contains("--kp has 2 values (10,20)") && m.contains("exactly 3"),
            "{m}"
        );
        let m = message(args(Some(2), "20", "-1").resolve());
        assert!(m.contains("--kd value `-1`") && m.contains("> 0"), "{m}");
        let m = message(args(Some(2), "abc", "20").resolve());
        assert!(m.contains("--kp value `abc` is not a number"), "{m}");
        let m = message(args(None, "20", "20").resolve());
        assert!(m.contains("--slaves N is required"), "{m}");
        // A list says N.
        assert_eq!(
            args(None, "10,20,30", "20")
                .resolve()
                .expect("inferred")
                .slaves(),
            3
        );
        let m = message(args(Some(0), "20", "20").resolve());
        assert!(m.contains("--slaves 0"), "{m}");
    }
}
