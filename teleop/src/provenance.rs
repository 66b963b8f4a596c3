//! Gathering a run's [`Provenance`]: the certification verdict (`teleop-certify
//! check` on the run's effective scenario, [`crate::certificate`]), the build's
//! commit, and for a testbed run what its
//! processes recorded of their transport, clock and real-time set-up.

use teleop_common::config::Scenario;
use teleop_files::provenance::{Certification, Provenance, SIMULATOR};
use teleop_files::stats::RtReport;

/// Where a configuration was run, which decides what "not certified" means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RanOn {
    /// `teleop sim`: simulated anyway, with a warning.
    Simulator,
    /// The testbed: the launcher refuses an uncertified configuration unless
    /// `--uncertified`, so one that ran was forced.
    Testbed,
}

/// The verdict of `teleop-certify check` on `scenario` ([`crate::certificate`]).
/// What cannot be checked is `Unknown`, and why is printed on stderr under `who`'s
/// name.
pub fn certification(who: &str, scenario: &Scenario, ran_on: RanOn) -> Certification {
    match crate::certificate::check(scenario) {
        Ok(c) if c.certified => Certification::Certified,
        Ok(_) => match ran_on {
            RanOn::Simulator => Certification::NotCertified,
            RanOn::Testbed => Certification::Forced,
        },
        Err(e) => {
            teleop_cli::say!("{who}: {e}");
            Certification::Unknown
        }
    }
}

/// Prints the warning `scripts/run.sh --uncertified` prints, under `who`'s name,
/// for any verdict but `certified`.
pub fn warn_if_uncertified(who: &str, c: Certification) {
    match c {
        Certification::Certified => {}
        Certification::Unknown => teleop_cli::say!(
            "{who}: WARNING: the configuration's certification is unknown (see above)"
        ),
        Certification::NotCertified => teleop_cli::say!(
            "{who}: WARNING: running an uncertified configuration (`teleop certify check` says why)"
        ),
        Certification::Forced => teleop_cli::say!(
            "{who}: WARNING: an uncertified configuration, run anyway (--uncertified)"
        ),
    }
}

/// `git describe --always --dirty --abbrev=12` of the tree this binary was built
/// from, baked in when it was compiled (`teleop_build_info`), or `unknown` when it
/// was built without git or outside a git tree: never read from a tree at run time.
pub fn commit() -> String {
    teleop_build_info::COMMIT.to_string()
}

/// The provenance of a `teleop sim` run.
pub fn of_sim(certification: Certification) -> Provenance {
    Provenance {
        transport: SIMULATOR.into(),
        clock: SIMULATOR.into(),
        rt: Default::default(),
        certification,
        commit: commit(),
    }
}

/// The provenance of a testbed run from what its processes recorded: each
/// process's `<stem>.stats.json` under its stem, read as JSON so that the stats of
/// an older build (no `transport`) still give the rest.
pub fn of_testbed<'a>(
    stats: impl IntoIterator<Item = (String, &'a serde_json::Value)>,
    certification: Certification,
) -> Provenance {
    let stats: Vec<(String, &serde_json::Value)> = stats.into_iter().collect();
    let field = |name: &'static str| {
        Provenance::agreed(stats.iter().map(|(_, v)| {
            v.get(name)
                .and_then(serde_json::Value::as_str)
                .unwrap_or("")
        }))
    };
    Provenance {
        transport: field("transport"),
        clock: field("clock"),
        rt: stats
            .iter()
            .filter_map(|(stem, v)| {
                let rt = serde_json::from_value::<RtReport>(v.get("rt")?.clone()).ok()?;
                Some((stem.clone(), rt))
            })
            .collect(),
        certification,
        commit: commit(),
    }
}
