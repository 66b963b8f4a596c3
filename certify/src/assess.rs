//! Whether a scenario as configured is certified, in process: the theorem of its
//! protocol at its (h, MAD) (TOD with the scenario's own weights), every robot's
//! sampled inner loop at its dt ([`crate::sampled`]) and the master's law
//! ([`crate::LawCheck`]) — what `certify check` decides, with the solver's default
//! knobs.

use nalgebra::DMatrix;
use teleop_common::config::{ProtocolKind, Scenario};

use crate::gains::Gains;
use crate::law::LawCheck;
use crate::problem::Problem;
use crate::sampled::{InnerLoop, scenario_loops};
use crate::verdict::Verdict;

/// The three parts of a scenario's certification.
#[derive(Debug, Clone)]
pub struct Assessment {
    /// The theorem's verdict at (h, MAD).
    pub verdict: Verdict,
    /// Every robot's sampled inner loop, the master first.
    pub inner_loops: Vec<InnerLoop>,
    /// The master's law.
    pub master_law: LawCheck,
}

impl Assessment {
    /// The scenario's certification, or why it cannot be computed.
    pub fn of(s: &Scenario) -> Result<Self, String> {
        let n = s.n_slaves();
        let gains = Gains::new(
            (0..n).map(|i| s.kp(i)).collect(),
            (0..n).map(|i| s.kd(i)).collect(),
        )
        .map_err(|e| e.to_string())?;
        let mut builder = Problem::builder(s.protocol, gains);
        if s.protocol == ProtocolKind::Tod {
            let weights: Vec<DMatrix<f64>> = (0..n).map(|i| s.tod_weight(i)).collect();
            builder = builder.tod_weights(weights);
        }
        let problem = builder.build().map_err(|e| e.to_string())?;
        let verdict = problem
            .certify(s.sampling, s.mad)
            .map_err(|e| e.to_string())?;
        Ok(Assessment {
            verdict,
            inner_loops: scenario_loops(s),
            master_law: LawCheck::of(s),
        })
    }

    /// Certified: the theorem holds, every inner loop is stable and the master's law
    /// is the proof's ([`all_hold`]).
    pub fn certified(&self) -> bool {
        all_hold(
            &self.verdict,
            self.inner_loops.iter().all(|l| l.stable),
            &self.master_law,
        )
    }
}

/// The one rule "certified" means, for `certify check` and [`Assessment`] alike:
/// the theorem's verdict is feasible, every sampled inner loop is stable, and the
/// master's law is the one the theorems analyse.
pub fn all_hold(verdict: &Verdict, inner_loops_stable: bool, master_law: &LawCheck) -> bool {
    verdict.is_feasible() && inner_loops_stable && master_law.covered
}
