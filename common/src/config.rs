//! Scenarios: everything a run needs, as TOML, with the paper's three Section IV
//! set-ups built in.
//!
//! Every field is checked by [`Scenario::validate`]; an error names the field, the
//! value and what is allowed.

use crate::control::{ControlUpdate, MasterLaw};
use crate::delay::DelayModel;
use crate::fault::{Faults, InvalidFaults, Outage};
use crate::force::{ForceProfile, Wall};
use crate::link::LinkConfig;
use crate::model::PlanarArm;
use crate::sim::DeliveryTiming;
use crate::time::secs_to_ns;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// The scheduling protocol of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProtocolKind {
    /// Round-Robin, `eq:ikstar_RR`–`eq:ik_RR`.
    Rr,
    /// Try-Once-Discard, `eq:Def_TOD`.
    Tod,
}

impl ProtocolKind {
    /// The name used in flags and files.
    pub fn as_str(self) -> &'static str {
        match self {
            ProtocolKind::Rr => "rr",
            ProtocolKind::Tod => "tod",
        }
    }
}

impl fmt::Display for ProtocolKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ProtocolKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "rr" => Ok(ProtocolKind::Rr),
            "tod" => Ok(ProtocolKind::Tod),
            other => Err(format!("unknown protocol `{other}` (allowed: rr, tod)")),
        }
    }
}

/// A gain or weighting matrix: a scalar k meaning k·I, or a full n×n matrix.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Gain {
    /// k·I.
    Scalar(f64),
    /// Row-major n×n matrix.
    Matrix(Vec<Vec<f64>>),
}

/// [`Gain`] as read, so that a value of neither form gets a message saying what is
/// allowed rather than serde's "did not match any variant of untagged enum".
#[derive(Deserialize)]
#[serde(untagged)]
enum GainRepr {
    Scalar(f64),
    Matrix(Vec<Vec<f64>>),
}

impl<'de> Deserialize<'de> for Gain {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match GainRepr::deserialize(d) {
            Ok(GainRepr::Scalar(k)) => Ok(Gain::Scalar(k)),
            Ok(GainRepr::Matrix(m)) => Ok(Gain::Matrix(m)),
            Err(_) => Err(serde::de::Error::custom(
                "a gain must be a number k (meaning k·I) or an n×n matrix written as a list of n rows of n numbers",
            )),
        }
    }
}

impl Gain {
    /// The n×n matrix, or why it is not one.
    pub fn matrix(&self, n: usize) -> Result<DMatrix<f64>, String> {
        match self {
            Gain::Scalar(k) => Ok(DMatrix::identity(n, n) * *k),
            Gain::Matrix(rows) => {
                if rows.len() != n || rows.iter().any(|r| r.len() != n) {
                    return Err(format!(
                        "must be a {n}×{n} matrix (a list of {n} rows of {n})"
                    ));
                }
                Ok(DMatrix::from_fn(n, n, |i, j| rows[i][j]))
            }
        }
    }
}

/// The robot model of one manipulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "kebab-case")]
pub enum ArmModel {
    /// The paper's 2-link planar arm.
    #[serde(rename = "planar-2link")]
    Planar2Link(PlanarArm),
}

impl ArmModel {
    /// Joints of the model.
    pub fn dof(&self) -> usize {
        match self {
            ArmModel::Planar2Link(_) => 2,
        }
    }

    /// The model as a [`crate::model::Manipulator`].
    pub fn build(&self) -> Box<dyn crate::model::Manipulator> {
        match self {
            ArmModel::Planar2Link(a) => Box::new(*a),
        }
    }
}

impl Default for ArmModel {
    fn default() -> Self {
        ArmModel::Planar2Link(PlanarArm::default())
    }
}

/// The master manipulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MasterConfig {
    /// Robot model.
    #[serde(default)]
    pub arm: ArmModel,
    /// Initial joint positions q_m(0) (rad).
    pub q0: Vec<f64>,
    /// Initial joint velocities q̇_m(0) (rad/s).
    pub dq0: Vec<f64>,
    /// The operator's force F(t) on the end-effector, f_m = J_mᵀ [0, 1]ᵀ F(t).
    #[serde(default)]
    pub force: ForceProfile,
}

/// Slave i and its pair's control parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlaveConfig {
    /// Robot model.
    #[serde(default)]
    pub arm: ArmModel,
    /// Proportional gain K_i^p, used by both `eq:taum` and `eq:taus`.
    pub kp: Gain,
    /// Damping gain K_i^d.
    pub kd: Gain,
    /// Formation offset γ_i (rad).
    pub gamma: Vec<f64>,
    /// Initial joint positions q_si(0) (rad).
    pub q0: Vec<f64>,
    /// Initial joint velocities q̇_si(0) (rad/s).
    pub dq0: Vec<f64>,
    /// TOD weight Q_i of `eq:Def_TOD` (identity when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tod_weight: Option<Gain>,
}

/// A complete run description.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name shown in outputs.
    pub name: String,
    /// One line on what the scenario is.
    #[serde(default)]
    pub description: String,
    /// Joints per robot, n.
    pub dof: usize,
    /// Integration step and robot loop period dt (s); 1 ms is a 1 kHz loop.
    pub dt: f64,
    /// Sampling interval h = s_{k+1} − s_k (s), at most MATI.
    pub sampling: f64,
    /// Maximum allowable delay MAD (s).
    pub mad: f64,
    /// Simulated time (s).
    pub duration: f64,
    /// Scheduling protocol.
    pub protocol: ProtocolKind,
    /// Round-Robin's cyclic order of slaves (1-based), 1, 2, …, N when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rr_order: Option<Vec<usize>>,
    /// Form of the master's law `eq:taum` (see [`MasterLaw`]).
    #[serde(default)]
    pub master_law: MasterLaw,
    /// When the robots' torque is evaluated within an integration step (see
    /// [`ControlUpdate`]): "step" (held, the default) or "stage" (the paper's
    /// continuous controller). Left out when "step".
    #[serde(default, skip_serializing_if = "ControlUpdate::is_step")]
    pub control_update: ControlUpdate,
    /// When a delivery takes effect (see [`DeliveryTiming`]): "step" (at the first
    /// integration step at or after t_k, the default, as the process testbed does) or
    /// "exact" (at t_k, the step split there: `teleop sim` only). Left out when
    /// "step".
    #[serde(default, skip_serializing_if = "DeliveryTiming::is_step")]
    pub delivery: DeliveryTiming,
    /// Delay model of T_k.
    pub delay: DelayModel,
    /// A wall every slave may hit (Scenario 3), none when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall: Option<Wall>,
    /// Link supervision: when a robot counts as lost, how long a robot holds safely.
    #[serde(default)]
    pub link: LinkConfig,
    /// Faults the network injects; none when absent.
    #[serde(default, skip_serializing_if = "Faults::is_none")]
    pub faults: Faults,
    /// The master.
    pub master: MasterConfig,
    /// The slaves, N ≥ 2 of them.
    pub slaves: Vec<SlaveConfig>,
    /// Folder relative paths in the scenario are resolved against (the TOML file's).
    #[serde(skip)]
    pub base_dir: PathBuf,
}

/// Why a scenario cannot be used. Each variant's message names the field or source,
/// the value and what is allowed.
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigError {
    /// A field has a value outside what is allowed.
    Invalid {
        /// Dotted path of the field, e.g. `slaves[2].kp`.
        field: String,
        /// The offending value as written.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// `--scenario` named neither a built-in scenario nor a readable file.
    Unknown {
        /// What was given.
        given: String,
        /// Why the file could not be read, if it looked like a path.
        reason: String,
    },
    /// The TOML text does not parse into a scenario (syntax, types, unknown fields).
    Parse {
        /// Source file or `<built-in>`.
        source: String,
        /// The TOML library's message, with the line and column.
        message: String,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Invalid {
                field,
                value,
                allowed,
            } => write!(f, "invalid scenario: `{field}` = {value}: {allowed}"),
            ConfigError::Unknown { given, reason } => write!(
                f,
                "--scenario `{given}` is neither a built-in scenario ({}) nor a readable file: {reason}",
                BUILTIN_NAMES.join(", ")
            ),
            ConfigError::Parse { source, message } => {
                write!(f, "cannot read scenario {source}: {}", message.trim_end())
            }
        }
    }
}

impl std::error::Error for ConfigError {}

impl From<InvalidFaults> for ConfigError {
    /// The same field, value and allowed text, so the message is the one every other
    /// invalid field gives.
    fn from(e: InvalidFaults) -> Self {
        ConfigError::Invalid {
            field: e.field,
            value: e.value,
            allowed: e.allowed,
        }
    }
}

fn invalid(
    field: impl Into<String>,
    value: impl fmt::Debug,
    allowed: impl Into<String>,
) -> ConfigError {
    ConfigError::Invalid {
        field: field.into(),
        value: format!("{value:?}"),
        allowed: allowed.into(),
    }
}

/// Names of the built-in scenarios.
pub const BUILTIN_NAMES: [&str; 3] = ["free-motion", "bounded-force", "wall-contact"];

/// Command-line overrides shared by `teleop sim` and the process binaries.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// `--protocol`.
    pub protocol: Option<ProtocolKind>,
    /// `--sampling` h (s).
    pub sampling: Option<f64>,
    /// `--duration` (s).
    pub duration: Option<f64>,
    /// `--slaves N`: N slaves with γ spread on a circle.
    pub slaves: Option<usize>,
    /// `--loss P`: `faults.loss`.
    pub loss: Option<f64>,
    /// `--spike P:DELAY`: `faults.spike_probability` and `faults.spike_delay`.
    pub spike: Option<(f64, f64)>,
    /// `--outage I:FROM:TO`: `faults.outage`.
    pub outage: Option<Outage>,
    /// `--fault-seed S`: `faults.seed`.
    pub fault_seed: Option<u64>,
    /// `--link-timeout N`: `link.timeout`.
    pub link_timeout: Option<u32>,
}

/// The scenario every command runs when `--scenario` is not given.
pub const DEFAULT_SCENARIO: &str = "free-motion";

/// Radius (rad) of the circle `--slaves N` spreads formation offsets on: the size of
/// the paper's own γ_i.
pub const FORMATION_RADIUS: f64 = 0.3;

impl Scenario {
    /// A built-in scenario by name.
    pub fn builtin(name: &str) -> Option<Scenario> {
        use std::f64::consts::PI;
        let paper_gammas = [[0.1, -0.3], [-0.3, 0.15], [0.2, 0.15]];
        let slave = |gamma: [f64; 2], q0: [f64; 2]| SlaveConfig {
            arm: ArmModel::default(),
            kp: Gain::Scalar(20.0),
            kd: Gain::Scalar(20.0),
            gamma: gamma.to_vec(),
            q0: q0.to_vec(),
            dq0: vec![0.0, 0.0],
            tod_weight: None,
        };
        let base = |name: &str, description: &str, qm0: [f64; 2], qs0: [[f64; 2]; 3]| Scenario {
            name: name.into(),
            description: description.into(),
            dof: 2,
            dt: 0.001,
            // The paper's printed 1.14 s exceeds its own Table I bound (0.5 s for RR,
            // 0.24 s for TOD at N = 3); 0.1 s is certified for both with MAD = 0.1 s.
            sampling: 0.1,
            mad: 0.1,
            duration: 20.0,
            protocol: ProtocolKind::Rr,
            rr_order: None,
            master_law: MasterLaw::default(),
            control_update: ControlUpdate::default(),
            delivery: DeliveryTiming::default(),
            delay: DelayModel::Paper {
                offset: 0.04,
                amplitude: 0.06,
            },
            wall: None,
            link: LinkConfig::default(),
            faults: Faults::default(),
            master: MasterConfig {
                arm: ArmModel::default(),
                q0: qm0.to_vec(),
                dq0: vec![0.0, 0.0],
                force: ForceProfile::None,
            },
            slaves: (0..3).map(|i| slave(paper_gammas[i], qs0[i])).collect(),
            base_dir: PathBuf::new(),
        };
        let zero = [[0.0, 0.0]; 3];
        match name {
            "free-motion" => Some(base(
                "free-motion",
                "Scenario 1: no external forces, the paper's initial positions",
                [PI / 4.0, PI / 6.0],
                [
                    [PI / 8.0, -PI / 4.0],
                    [-PI / 4.0, PI / 8.0],
                    [PI / 8.0, PI / 8.0],
                ],
            )),
            "bounded-force" => {
                let mut s = base(
                    "bounded-force",
                    "Scenario 2: F(t) = 25 + 10 sin t on the master's end-effector, slaves free",
                    [0.0, 0.0],
                    zero,
                );
                s.master.force = ForceProfile::Sinusoid {
                    offset: 25.0,
                    amplitude: 10.0,
                    omega: 1.0,
                };
                Some(s)
            }
            "wall-contact" => {
                let mut s = base(
                    "wall-contact",
                    "Scenario 3: a 25 N pulse on [0, 8) s on the master, a stiff wall at y = 0.3 m on the slaves",
                    [0.0, 0.0],
                    zero,
                );
                s.master.force = ForceProfile::Pulse {
                    amplitude: 25.0,
                    start: 0.0,
                    end: 8.0,
                };
                s.wall = Some(Wall {
                    y: 0.3,
                    stiffness: 10_000.0,
                });
                Some(s)
            }
            _ => None,
        }
    }

    /// A built-in name or a TOML file, validated.
    pub fn load(spec: &str) -> Result<Scenario, ConfigError> {
        let scenario = match Scenario::builtin(spec) {
            Some(s) => s,
            None => {
                let path = Path::new(spec);
                let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Unknown {
                    given: spec.into(),
                    reason: e.to_string(),
                })?;
                let mut s = Scenario::from_toml(&text, &path.display().to_string())?;
                s.base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
                s
            }
        };
        scenario.validate()?;
        Ok(scenario)
    }

    /// Parses TOML (not yet validated). `source` names it in errors.
    pub fn from_toml(text: &str, source: &str) -> Result<Scenario, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            source: source.into(),
            message: parse_message(text, &e),
        })
    }

    /// The scenario as a run directory's `scenario.toml`: [`Scenario::to_toml`] with a
    /// relative CSV delay list made absolute.
    pub fn standalone_toml(&self) -> String {
        // A run directory's copy must stand on its own: a relative CSV delay list is
        // made absolute (the processes' own copies, and so the fingerprint, keep it
        // as given).
        let mut standalone = self.clone();
        if let crate::delay::DelayModel::Csv { path } = &mut standalone.delay
            && path.is_relative()
        {
            let joined = self.base_dir.join(&*path);
            *path = std::fs::canonicalize(&joined).unwrap_or(joined);
        }
        standalone.to_toml()
    }

    /// The scenario as TOML that [`Scenario::from_toml`] reads back unchanged.
    pub fn to_toml(&self) -> String {
        // Serialising plain data to TOML cannot fail: no maps with non-string keys.
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot serialise: {e}\n"))
    }

    /// Applies command-line overrides, then validates.
    pub fn apply(&mut self, o: &Overrides) -> Result<(), ConfigError> {
        if let Some(p) = o.protocol {
            self.protocol = p;
        }
        if let Some(h) = o.sampling {
            self.sampling = h;
        }
        if let Some(d) = o.duration {
            self.duration = d;
        }
        if let Some(n) = o.slaves {
            self.set_slave_count(n)?;
        }
        if let Some(p) = o.loss {
            self.faults.loss = p;
        }
        if let Some((p, d)) = o.spike {
            self.faults.spike_probability = p;
            self.faults.spike_delay = d;
        }
        if let Some(w) = o.outage {
            self.faults.outage = Some(w);
        }
        if let Some(seed) = o.fault_seed {
            self.faults.seed = seed;
        }
        if let Some(t) = o.link_timeout {
            self.link.timeout = t;
        }
        self.validate()
    }

    /// N slaves, formation offsets γ_i spread evenly on a circle of radius
    /// [`FORMATION_RADIUS`] in the first two joints (evenly on a segment for n = 1),
    /// so that they are distinct and sum to zero. Slave i inherits arm, gains and
    /// initial state from the scenario's slave ((i − 1) mod N₀) + 1.
    pub fn set_slave_count(&mut self, n: usize) -> Result<(), ConfigError> {
        if n < 2 {
            return Err(invalid(
                "--slaves",
                n,
                "at least 2 slaves (the paper's N ≥ 2)",
            ));
        }
        if n > MAX_SLAVES {
            return Err(invalid("--slaves", n, too_many_slaves()));
        }
        if self.slaves.is_empty() {
            return Err(invalid(
                "slaves",
                "[]",
                "at least 2 slaves (the paper's N ≥ 2)",
            ));
        }
        let template = self.slaves.clone();
        self.slaves = (0..n)
            .map(|i| {
                let mut s = template[i % template.len()].clone();
                s.gamma = formation_offset(i, n, self.dof);
                s
            })
            .collect();
        self.rr_order = None;
        Ok(())
    }

    /// Number of slaves N.
    pub fn n_slaves(&self) -> usize {
        self.slaves.len()
    }

    /// h in integer nanoseconds.
    pub fn sampling_ns(&self) -> i64 {
        secs_to_ns(self.sampling)
    }

    /// dt in integer nanoseconds.
    pub fn dt_ns(&self) -> i64 {
        secs_to_ns(self.dt)
    }

    /// Integration steps per sampling interval, h / dt.
    pub fn steps_per_sample(&self) -> i64 {
        self.sampling_ns() / self.dt_ns().max(1)
    }

    /// Integration steps in the run, duration / dt rounded to nearest.
    pub fn total_steps(&self) -> i64 {
        (self.duration / self.dt).round() as i64
    }

    /// Round-Robin order, 0-based.
    pub fn rr_order0(&self) -> Vec<usize> {
        match &self.rr_order {
            Some(o) => o.iter().map(|i| i - 1).collect(),
            None => (0..self.n_slaves()).collect(),
        }
    }

    /// K_i^p of slave i (0-based). Call after [`Scenario::validate`].
    pub fn kp(&self, i: usize) -> DMatrix<f64> {
        self.slaves[i]
            .kp
            .matrix(self.dof)
            .unwrap_or_else(|_| DMatrix::zeros(self.dof, self.dof))
    }

    /// K_i^d of slave i (0-based). Call after [`Scenario::validate`].
    pub fn kd(&self, i: usize) -> DMatrix<f64> {
        self.slaves[i]
            .kd
            .matrix(self.dof)
            .unwrap_or_else(|_| DMatrix::zeros(self.dof, self.dof))
    }

    /// TOD weight Q_i of slave i (0-based), identity when absent.
    pub fn tod_weight(&self, i: usize) -> DMatrix<f64> {
        self.slaves[i]
            .tod_weight
            .as_ref()
            .and_then(|g| g.matrix(self.dof).ok())
            .unwrap_or_else(|| DMatrix::identity(self.dof, self.dof))
    }

    /// A stable 64-bit fingerprint of everything that shapes a run (FNV-1a of the
    /// canonical TOML), for processes to check they were started alike.
    pub fn fingerprint(&self) -> u64 {
        crate::hash::fnv1a(self.to_toml().as_bytes())
    }

    /// Checks every field; the first problem found is returned.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let n = self.dof;
        if n == 0 {
            return Err(invalid("dof", n, "at least 1 joint"));
        }
        positive("dt", self.dt)?;
        positive("sampling", self.sampling)?;
        positive("duration", self.duration)?;
        if !mad_in_range(self.mad) {
            return Err(invalid("mad", self.mad, MAD_RANGE));
        }
        let dt_ns = self.dt_ns();
        if dt_ns < 1_000 {
            return Err(invalid("dt", self.dt, "at least 1 µs (1e-6 s)"));
        }
        if self.sampling_ns() < dt_ns {
            return Err(invalid(
                "sampling",
                self.sampling,
                format!("at least dt = {} s (a whole multiple of it)", self.dt),
            ));
        }
        if (self.sampling * 1e9 - self.sampling_ns() as f64).abs() > 0.5
            || self.sampling_ns() % dt_ns != 0
        {
            return Err(invalid(
                "sampling",
                self.sampling,
                format!("a whole multiple of dt = {} s", self.dt),
            ));
        }
        // MAD on the dt grid: a delivery takes effect at the first step at or after
        // t_k ≤ s_k + MAD, so with s_k and MAD both whole steps the effective delay the
        // loop sees stays ≤ MAD; a MAD between steps (0.1005 s at dt = 1 ms) would let
        // a delay the certificate admits take effect at 0.101 s, past its own bound.
        if let Some(allowed) = off_dt_grid(self.mad, self.dt) {
            return Err(invalid("mad", self.mad, allowed));
        }
        let ns = self.n_slaves();
        if ns < 2 {
            return Err(invalid(
                "slaves",
                ns,
                "at least 2 slaves (the paper's N ≥ 2)",
            ));
        }
        if ns > MAX_SLAVES {
            return Err(invalid("slaves", ns, too_many_slaves()));
        }
        self.validate_size()?;
        self.validate_robot(
            "master",
            &self.master.arm,
            &self.master.q0,
            &self.master.dq0,
        )?;
        validate_force("master.force", &self.master.force)?;
        for (i, s) in self.slaves.iter().enumerate() {
            let f = format!("slaves[{}]", i + 1);
            self.validate_robot(&f, &s.arm, &s.q0, &s.dq0)?;
            spd(&format!("{f}.kp"), &s.kp, n)?;
            spd(&format!("{f}.kd"), &s.kd, n)?;
            if let Some(q) = &s.tod_weight {
                spd(&format!("{f}.tod_weight"), q, n)?;
            }
            vector(&format!("{f}.gamma"), &s.gamma, n)?;
        }
        for i in 0..ns {
            for j in 0..i {
                let same = self.slaves[i]
                    .gamma
                    .iter()
                    .zip(&self.slaves[j].gamma)
                    .all(|(a, b)| (a - b).abs() <= 1e-12);
                if same {
                    return Err(invalid(
                        format!("slaves[{}].gamma", i + 1),
                        &self.slaves[i].gamma,
                        format!("distinct from slaves[{}].gamma (γ_i ≠ γ_j)", j + 1),
                    ));
                }
            }
        }
        let sum: Vec<f64> = (0..n)
            .map(|j| self.slaves.iter().map(|s| s.gamma[j]).sum())
            .collect();
        if sum.iter().any(|x| x.abs() > 1e-9) {
            return Err(ConfigError::Invalid {
                field: "slaves[*].gamma".into(),
                value: format!("{sum:?} (the sum Σ_i γ_i)"),
                allowed:
                    "offsets summing to zero (Σ_i γ_i = 0, so the formation centre tracks q_m)"
                        .into(),
            });
        }
        if let Some(order) = &self.rr_order {
            let mut sorted = order.clone();
            sorted.sort_unstable();
            if sorted != (1..=ns).collect::<Vec<_>>() {
                return Err(invalid(
                    "rr_order",
                    order,
                    format!("a permutation of the slaves 1..={ns}"),
                ));
            }
        }
        if let Some(w) = &self.wall
            && !(w.y.is_finite() && w.stiffness.is_finite() && w.stiffness >= 0.0)
        {
            return Err(invalid("wall", w, "a finite height and a stiffness ≥ 0"));
        }
        self.delay
            .build(self.mad, &self.base_dir)
            .map_err(|e| invalid("delay", &self.delay, e.to_string()))?;
        if self.link.timeout == 0 {
            return Err(invalid(
                "link.timeout",
                self.link.timeout,
                "at least 1 sampling interval",
            ));
        }
        if !(self.link.grace.is_finite() && self.link.grace >= 0.0) {
            return Err(invalid(
                "link.grace",
                self.link.grace,
                "a finite time ≥ 0 s",
            ));
        }
        self.faults.check(ns)?;
        Ok(())
    }

    /// Refuses what only `teleop sim` can run, for the process testbed (the launcher
    /// and every process ask before anything starts): `delivery = "exact"`, since a
    /// process's loop steps at a fixed rate and applies a delivery at a step.
    pub fn check_testbed(&self) -> Result<(), ConfigError> {
        match self.delivery {
            DeliveryTiming::Step => Ok(()),
            DeliveryTiming::Exact => Err(ConfigError::Invalid {
                field: "delivery".into(),
                value: "\"exact\"".into(),
                allowed: "\"step\" in the process testbed, whose loops step at a fixed rate and apply a delivery at the first step at or after t_k (\"exact\" splits the integration step at t_k: `teleop sim` only)".into(),
            }),
        }
    }

    /// The run's size: at most [`MAX_DURATION_S`], and (N + 1) · duration / dt
    /// robot-steps at most [`MAX_ROBOT_STEPS`].
    fn validate_size(&self) -> Result<(), ConfigError> {
        let robots = self.n_slaves() as f64 + 1.0;
        let longest = (MAX_ROBOT_STEPS / robots * self.dt).min(MAX_DURATION_S);
        if self.duration > longest {
            return Err(invalid(
                "duration",
                self.duration,
                format!(
                    "at most {longest} s with N = {} slaves at dt = {} s (times stay exact in integer ns up to {MAX_DURATION_S:e} s; a run is at most {MAX_ROBOT_STEPS:e} robot-steps, (N + 1) · duration / dt)",
                    self.n_slaves(),
                    self.dt
                ),
            ));
        }
        Ok(())
    }

    fn validate_robot(
        &self,
        field: &str,
        arm: &ArmModel,
        q0: &[f64],
        dq0: &[f64],
    ) -> Result<(), ConfigError> {
        if arm.dof() != self.dof {
            return Err(invalid(
                format!("{field}.arm"),
                arm,
                format!("a model with dof = {} joints", self.dof),
            ));
        }
        let ArmModel::Planar2Link(a) = arm;
        for (name, v) in [("m1", a.m1), ("m2", a.m2), ("l1", a.l1), ("l2", a.l2)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    format!("{field}.arm.{name}"),
                    v,
                    "a finite value > 0",
                ));
            }
        }
        if !a.g.is_finite() {
            return Err(invalid(format!("{field}.arm.g"), a.g, "a finite number"));
        }
        vector(&format!("{field}.q0"), q0, self.dof)?;
        vector(&format!("{field}.dq0"), dq0, self.dof)
    }
}

/// A TOML error as one line that says where and what ("line 3, column 7: invalid
/// type: …"), then the offending line with a caret under the spot.
fn parse_message(text: &str, e: &toml::de::Error) -> String {
    let what = e.message().trim_end().replace('\n', " ");
    let Some(span) = e.span() else {
        return what;
    };
    let start = span.start.min(text.len());
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    let line_no = text[..line_start].matches('\n').count() + 1;
    let column = text[line_start..start].chars().count() + 1;
    let line = text[line_start..].lines().next().unwrap_or("");
    let width = text[start..span.end.min(text.len()).max(start)]
        .lines()
        .next()
        .map_or(1, |s| s.chars().count().max(1));
    format!(
        "line {line_no}, column {column}: {what}\n  {line_no} | {line}\n  {} | {}{}",
        " ".repeat(line_no.to_string().len()),
        " ".repeat(column - 1),
        "^".repeat(width)
    )
}

/// γ_i for slave i of n on the formation circle (see [`Scenario::set_slave_count`]).
pub fn formation_offset(i: usize, n: usize, dof: usize) -> Vec<f64> {
    let mut g = vec![0.0; dof];
    if dof == 1 {
        g[0] = FORMATION_RADIUS * (2.0 * i as f64 - (n as f64 - 1.0)) / (n as f64 - 1.0).max(1.0);
    } else {
        let theta = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
        g[0] = FORMATION_RADIUS * theta.cos();
        g[1] = FORMATION_RADIUS * theta.sin();
    }
    g
}

/// The longest run (s): 10^6 s (11.6 days) is 10^15 ns, so every time in integer
/// nanoseconds is far inside i64 and exact as an f64 (below 2^53 ns ≈ 104 days).
pub const MAX_DURATION_S: f64 = 1e6;

/// What a delay bound MAD may be, in words: [0, [`MAX_DURATION_S`]] s, so that
/// s_k + MAD stays exact in integer ns (1e10 s would overflow i64 ns).
pub const MAD_RANGE: &str = "a finite delay bound in [0, 1e6] s";

/// Whether `mad` is within [`MAD_RANGE`].
pub fn mad_in_range(mad: f64) -> bool {
    mad.is_finite() && (0.0..=MAX_DURATION_S).contains(&mad)
}

/// The most slaves a scenario may have. `teleop sim` costs about 1.7 µs and writes
/// about 190 bytes of trace per slave and step, so N = 1024 over the default 20 s at
/// dt = 1 ms takes some 35 s and 4 GB; the process testbed runs at most 64.
pub const MAX_SLAVES: usize = 1024;

/// The most robot-steps, (N + 1) · duration / dt, in a run: about half an hour of
/// `teleop sim` and 190 GB of full trace. A day at 1 kHz with N = 3 is 3.5·10^8.
pub const MAX_ROBOT_STEPS: f64 = 1e9;

fn too_many_slaves() -> String {
    format!(
        "at most {MAX_SLAVES} slaves (a run's cost grows with N; the process testbed runs at most 64)"
    )
}

/// `None` when `secs` (finite, ≥ 0) is a whole number of steps of `dt` to the
/// nanosecond, as the loops count time; else what is allowed instead, with the two
/// nearest values on the grid. For a delay bound: a bound between steps is one the
/// loop cannot keep, since a delivery takes effect at a step.
pub fn off_dt_grid(secs: f64, dt: f64) -> Option<String> {
    let (ns, dt_ns) = (secs_to_ns(secs), secs_to_ns(dt).max(1));
    if (secs * 1e9 - ns as f64).abs() <= 0.5 && ns % dt_ns == 0 {
        return None;
    }
    let below = ns / dt_ns * dt_ns;
    Some(format!(
        "a whole multiple of dt = {dt} s (e.g. {} s or {} s)",
        crate::time::ns_to_secs(below),
        crate::time::ns_to_secs(below + dt_ns)
    ))
}

fn positive(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, v, "a finite number of seconds > 0"))
    }
}

fn vector(field: &str, v: &[f64], n: usize) -> Result<(), ConfigError> {
    if v.len() != n {
        return Err(invalid(
            field,
            v,
            format!("a list of {n} numbers (one per joint)"),
        ));
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(invalid(field, v, "finite numbers"));
    }
    Ok(())
}

fn validate_force(field: &str, f: &ForceProfile) -> Result<(), ConfigError> {
    let ok = match *f {
        ForceProfile::None => true,
        ForceProfile::Sinusoid {
            offset,
            amplitude,
            omega,
        } => [offset, amplitude, omega].iter().all(|x| x.is_finite()),
        ForceProfile::Pulse {
            amplitude,
            start,
            end,
        } => [amplitude, start, end].iter().all(|x| x.is_finite()) && start <= end,
    };
    if ok {
        Ok(())
    } else {
        Err(invalid(
            field,
            f,
            "finite parameters (and start ≤ end for a pulse)",
        ))
    }
}

/// Checks a gain is a symmetric positive definite n×n matrix.
fn spd(field: &str, g: &Gain, n: usize) -> Result<(), ConfigError> {
    let m = g.matrix(n).map_err(|e| invalid(field, g, e))?;
    if m.iter().any(|x| !x.is_finite()) {
        return Err(invalid(field, g, "finite entries"));
    }
    if (&m - m.transpose()).amax() > 1e-12 * m.amax().max(1.0) {
        return Err(invalid(field, g, format!("a symmetric {n}×{n} matrix")));
    }
    let min_eig = m.symmetric_eigen().eigenvalues.min();
    if min_eig <= 0.0 {
        return Err(invalid(
            field,
            g,
            format!("a positive definite matrix (its smallest eigenvalue is {min_eig})"),
        ));
    }
    Ok(())
}

/// Converts a validated scenario vector into a [`DVector`].
pub fn dvec(v: &[f64]) -> DVector<f64> {
    DVector::from_column_slice(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_are_valid_and_round_trip() {
        for name in BUILTIN_NAMES {
            let s = Scenario::builtin(name).expect("built-in");
            s.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
            let text = s.to_toml();
            let back = Scenario::from_toml(&text, name).unwrap_or_else(|e| panic!("{e}\n{text}"));
            assert_eq!(back, s, "{text}");
            assert_eq!(back.to_toml(), text);
        }
    }

    /// `delivery` is left out of a serialised scenario when it is the default (so no
    /// fingerprint changed), read back when "exact", and refused by the testbed.
    #[test]
    fn delivery_timing_round_trips_and_is_the_simulators_only() {
        let s = Scenario::builtin("free-motion").expect("built-in");
        assert!(!s.to_toml().contains("delivery"), "{}", s.to_toml());
        assert_eq!(s.check_testbed(), Ok(()));
        let mut exact = s.clone();
        exact.delivery = DeliveryTiming::Exact;
        let text = exact.to_toml();
        assert!(text.contains("delivery = \"exact\""), "{text}");
        let back = Scenario::from_toml(&text, "exact").expect("reads back");
        assert_eq!(back, exact);
        assert_ne!(exact.fingerprint(), s.fingerprint());
        exact.validate().expect("exact is a valid scenario");
        let msg = exact.check_testbed().expect_err("testbed").to_string();
        assert!(
            msg.starts_with(
                "invalid scenario: `delivery` = \"exact\": \"step\" in the process testbed"
            ),
            "{msg}"
        );
    }

    #[test]
    fn slave_override_spreads_gamma() {
        let mut s = Scenario::builtin("free-motion").expect("built-in");
        for n in [2, 5, 8, 32] {
            s.apply(&Overrides {
                slaves: Some(n),
                ..Overrides::default()
            })
            .unwrap_or_else(|e| panic!("N = {n}: {e}"));
            assert_eq!(s.n_slaves(), n);
            let r: f64 = s.slaves[1].gamma.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!((r - FORMATION_RADIUS).abs() < 1e-12);
        }
    }

    #[test]
    fn fingerprint_changes_with_content() {
        let a = Scenario::builtin("free-motion").expect("built-in");
        let mut b = a.clone();
        assert_eq!(a.fingerprint(), b.fingerprint());
        b.sampling = 0.2;
        assert_ne!(a.fingerprint(), b.fingerprint());
    }

    /// Each validation rule, with the exact field it names.
    #[test]
    fn validation_errors_name_the_field() {
        type Edit = fn(&mut Scenario);
        let cases: Vec<(Edit, &str)> = vec![
            (|s| s.slaves.truncate(1), "`slaves` = 1"),
            (|s| s.sampling = 0.0, "`sampling` = 0.0"),
            (|s| s.sampling = -0.1, "`sampling` = -0.1"),
            (
                |s| s.sampling = 0.1005,
                "`sampling` = 0.1005: a whole multiple of dt",
            ),
            (|s| s.dt = 0.0, "`dt` = 0.0"),
            (|s| s.duration = f64::NAN, "`duration` = NaN"),
            (|s| s.mad = -1.0, "`mad` = -1.0"),
            (
                |s| s.mad = 0.1005,
                "`mad` = 0.1005: a whole multiple of dt = 0.001 s (e.g. 0.1 s or 0.101 s)",
            ),
            (|s| s.mad = 0.05, "`delay` ="),
            (
                |s| s.slaves[1].kp = Gain::Scalar(-20.0),
                "`slaves[2].kp` = Scalar(-20.0): a positive definite",
            ),
            (
                |s| s.slaves[0].kd = Gain::Matrix(vec![vec![1.0, 2.0], vec![0.0, 1.0]]),
                "`slaves[1].kd`",
            ),
            (
                |s| s.slaves[0].kd = Gain::Matrix(vec![vec![1.0]]),
                "must be a 2×2 matrix",
            ),
            (
                |s| s.slaves[2].gamma = vec![0.2],
                "`slaves[3].gamma` = [0.2]",
            ),
            (
                |s| s.slaves[2].gamma = s.slaves[1].gamma.clone(),
                "`slaves[3].gamma`",
            ),
            (|s| s.slaves[2].gamma = vec![0.3, 0.3], "`slaves[*].gamma`"),
            (|s| s.master.q0 = vec![0.0; 3], "`master.q0`"),
            (
                |s| s.slaves[0].dq0 = vec![f64::INFINITY, 0.0],
                "`slaves[1].dq0`",
            ),
            (
                |s| s.rr_order = Some(vec![1, 1, 2]),
                "`rr_order` = [1, 1, 2]",
            ),
            (|s| s.dof = 3, "`master.arm`"),
            (
                |s| {
                    s.delay = DelayModel::Uniform {
                        lo: 0.05,
                        hi: 0.01,
                        seed: 1,
                    }
                },
                "lo ≤ hi",
            ),
        ];
        for (edit, expect) in cases {
            let mut s = Scenario::builtin("free-motion").expect("built-in");
            edit(&mut s);
            let msg = s.validate().expect_err(expect).to_string();
            assert!(msg.contains(expect), "expected `{expect}` in: {msg}");
        }
    }

    #[test]
    fn parse_errors_name_the_source() {
        let err = Scenario::from_toml("dof = \"two\"", "bad.toml").expect_err("bad type");
        assert!(err.to_string().contains("bad.toml"), "{err}");
        let err = Scenario::load("no-such-scenario").expect_err("unknown");
        assert!(
            err.to_string()
                .contains("free-motion, bounded-force, wall-contact"),
            "{err}"
        );
    }
}
