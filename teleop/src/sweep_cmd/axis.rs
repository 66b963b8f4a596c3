//! One varied parameter of a sweep: `--vary PARAM=FROM:TO:COUNT`, its grid values and
//! how a value is set on a scenario.

use teleop_cli::CliError;
use teleop_common::config::{Gain, Scenario};
use teleop_common::delay::DelayModel;

/// Most values on one axis: a 100 × 100 grid under two protocols is 20 000 runs.
pub const MAX_COUNT: usize = 100;

/// What a sweep can vary.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Param {
    /// h (s), `sampling`.
    Sampling,
    /// MAD (s).
    Mad,
    /// N, formation offsets spread on a circle as `--slaves` does.
    Slaves,
    /// Every slave's K^p = k·I.
    Kp,
    /// Every slave's K^d = k·I.
    Kd,
    /// `faults.loss`: each instant's transmission lost with this probability.
    Loss,
    /// `[delay] model = "constant"`'s `value` (s).
    DelayValue,
    /// `[delay] model = "paper"`'s `offset` (s).
    DelayOffset,
    /// `[delay] model = "paper"`'s `amplitude` (s).
    DelayAmplitude,
    /// `[delay] model = "uniform"`'s `lo` (s).
    DelayLo,
    /// `[delay] model = "uniform"`'s `hi` (s).
    DelayHi,
}

const NAMES: [(&str, Param); 11] = [
    ("sampling", Param::Sampling),
    ("mad", Param::Mad),
    ("slaves", Param::Slaves),
    ("kp", Param::Kp),
    ("kd", Param::Kd),
    ("loss", Param::Loss),
    ("delay.value", Param::DelayValue),
    ("delay.offset", Param::DelayOffset),
    ("delay.amplitude", Param::DelayAmplitude),
    ("delay.lo", Param::DelayLo),
    ("delay.hi", Param::DelayHi),
];

/// The name of a scenario's delay model and the sweep parameters it has.
fn delay_params(d: &DelayModel) -> (&'static str, &'static [&'static str]) {
    match d {
        DelayModel::Constant { .. } => ("constant", &["delay.value"]),
        DelayModel::Paper { .. } => ("paper", &["delay.offset", "delay.amplitude"]),
        DelayModel::Uniform { .. } => ("uniform", &["delay.lo", "delay.hi"]),
        DelayModel::Csv { .. } => ("csv", &[]),
        DelayModel::Network => ("network", &[]),
    }
}

impl Param {
    /// The name in `--vary` and in sweep.csv's header.
    pub fn name(self) -> &'static str {
        NAMES
            .iter()
            .find(|(_, p)| *p == self)
            .map_or("?", |(n, _)| n)
    }

    /// What the figures call it, with its unit.
    pub fn label(self) -> &'static str {
        match self {
            Param::Sampling => "sampling interval h (s)",
            Param::Mad => "MAD (s)",
            Param::Slaves => "slaves N",
            Param::Kp => "K^p (every slave, ·I)",
            Param::Kd => "K^d (every slave, ·I)",
            Param::Loss => "loss probability",
            Param::DelayValue => "constant delay T_k (s)",
            Param::DelayOffset => "delay offset (s)",
            Param::DelayAmplitude => "delay amplitude (s)",
            Param::DelayLo => "delay lower bound (s)",
            Param::DelayHi => "delay upper bound (s)",
        }
    }

    /// Sets `v` on `s` (not validated: the caller validates the whole point).
    pub fn set(self, s: &mut Scenario, v: f64) -> Result<(), CliError> {
        match self {
            Param::Sampling => s.sampling = v,
            Param::Mad => s.mad = v,
            // Whole by construction (see `Axis::parse`).
            Param::Slaves => s
                .set_slave_count(v as usize)
                .map_err(|e| CliError::BadInput(format!("--vary slaves: {e}")))?,
            Param::Kp => s.slaves.iter_mut().for_each(|c| c.kp = Gain::Scalar(v)),
            Param::Kd => s.slaves.iter_mut().for_each(|c| c.kd = Gain::Scalar(v)),
            Param::Loss => s.faults.loss = v,
            Param::DelayValue => match &mut s.delay {
                DelayModel::Constant { value } => *value = v,
                _ => return Err(self.wrong_model(&s.delay)),
            },
            Param::DelayOffset | Param::DelayAmplitude => match &mut s.delay {
                DelayModel::Paper { offset, amplitude } => {
                    *if self == Param::DelayOffset {
                        offset
                    } else {
                        amplitude
                    } = v
                }
                _ => return Err(self.wrong_model(&s.delay)),
            },
            Param::DelayLo | Param::DelayHi => match &mut s.delay {
                DelayModel::Uniform { lo, hi, .. } => {
                    *if self == Param::DelayLo { lo } else { hi } = v
                }
                _ => return Err(self.wrong_model(&s.delay)),
            },
        }
        Ok(())
    }

    fn wrong_model(self, d: &DelayModel) -> CliError {
        let (model, params) = delay_params(d);
        let has = match params {
            [] => "no parameter to vary".to_string(),
            p => format!("parameters {}", p.join(", ")),
        };
        CliError::BadInput(format!(
            "--vary {}: the scenario's delay model is `{model}`, which has {has}",
            self.name()
        ))
    }
}

/// One `--vary`: a parameter and its values, FROM to TO in COUNT even steps.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// The parameter.
    pub param: Param,
    /// FROM, TO, COUNT as given.
    pub from: f64,
    /// TO.
    pub to: f64,
    /// The values, FROM first, TO last, each rounded to 12 significant digits so that
    /// 0.1 + 2·0.1 is written 0.3 and not 0.30000000000000004.
    pub values: Vec<f64>,
}

/// `v` to 12 significant digits: the grid's arithmetic leaves noise in the last bits
/// that would otherwise show in every file and label.
fn clean(v: f64) -> f64 {
    format!("{v:.11e}").parse().unwrap_or(v)
}

impl Axis {
    /// Parses `PARAM=FROM:TO:COUNT`; every error names the flag, the value and what is
    /// allowed.
    pub fn parse(spec: &str) -> Result<Axis, CliError> {
        let bad = |why: String| CliError::BadInput(format!("--vary `{spec}`: {why}"));
        let form = "not PARAM=FROM:TO:COUNT (e.g. --vary sampling=0.05:0.5:10)";
        let (name, range) = spec.split_once('=').ok_or_else(|| bad(form.into()))?;
        let allowed: Vec<&str> = NAMES.iter().map(|(n, _)| *n).collect();
        let param = NAMES
            .iter()
            .find(|(n, _)| *n == name.trim())
            .map(|(_, p)| *p)
            .ok_or_else(|| {
                bad(format!(
                    "unknown parameter `{}` (allowed: {})",
                    name.trim(),
                    allowed.join(", ")
                ))
            })?;
        let parts: Vec<&str> = range.split(':').map(str::trim).collect();
        let [from, to, count] = parts[..] else {
            return Err(bad(form.into()));
        };
        let number = |what: &str, t: &str| match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(bad(format!("{what} `{t}` is not a finite number"))),
        };
        let (from, to) = (number("FROM", from)?, number("TO", to)?);
        let count: usize = count.parse().map_err(|_| {
            bad(format!(
                "COUNT `{count}` is not allowed: a whole number from 1 to {MAX_COUNT}"
            ))
        })?;
        if count == 0 || count > MAX_COUNT {
            return Err(bad(format!(
                "COUNT {count} is not allowed: a whole number from 1 to {MAX_COUNT}"
            )));
        }
        if from > to {
            return Err(bad(format!(
                "FROM {from} > TO {to}: the range must run upwards"
            )));
        }
        if count == 1 && from != to {
            return Err(bad(format!(
                "COUNT 1 takes one value: FROM must equal TO (got {from} and {to})"
            )));
        }
        if count > 1 && from == to {
            return Err(bad(format!(
                "FROM = TO = {from} with COUNT {count} repeats one value: give COUNT 1 or a wider range"
            )));
        }
        let values: Vec<f64> = (0..count)
            .map(|k| match k {
                0 => from,
                k if k == count - 1 => to,
                k => clean(from + (to - from) * k as f64 / (count - 1) as f64),
            })
            .collect();
        if param == Param::Slaves {
            if let Some(v) = values.iter().find(|v| v.fract() != 0.0) {
                return Err(bad(format!(
                    "the value {v} is not a whole number of slaves (allowed: FROM, TO and the steps between them whole, N ≥ 2)"
                )));
            }
            if from < 2.0 {
                return Err(bad(format!(
                    "slaves from {from}: at least 2 slaves (the paper's N ≥ 2)"
                )));
            }
        }
        Ok(Axis {
            param,
            from,
            to,
            values,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_clean_and_end_on_to() {
        let a = Axis::parse("sampling=0.1:0.5:5").expect("valid");
        assert_eq!(a.values, vec![0.1, 0.2, 0.3, 0.4, 0.5]);
        assert_eq!(a.values[2].to_string(), "0.3");
    }

    #[test]
    fn malformed_specs_name_what_is_wrong() {
        for (spec, says) in [
            ("sampling", "not PARAM=FROM:TO:COUNT"),
            ("foo=1:2:3", "unknown parameter `foo`"),
            ("kd=5:1:3", "FROM 5 > TO 1"),
            ("kd=1:5:0", "COUNT 0"),
            ("kd=1:5:101", "COUNT 101"),
            ("kd=1:5", "not PARAM=FROM:TO:COUNT"),
            ("kd=a:5:2", "FROM `a`"),
            ("slaves=2:5:3", "not a whole number of slaves"),
            ("slaves=1:3:3", "at least 2 slaves"),
        ] {
            let e = Axis::parse(spec).expect_err(spec).to_string();
            assert!(e.contains(says), "{spec}: {e}");
        }
    }
}
