//! Which robot: the master or slave i. The one place that knows a robot's wire
//! value, index, name and trace tag, so that no other code builds `"slave3"` or
//! converts between 0- and 1-based numbers by hand.

use std::fmt;

/// The master, or slave i (i ≥ 1, the paper's numbering and `slave --id I`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RobotId {
    /// The master.
    Master,
    /// Slave i, 1-based.
    Slave(usize),
}

impl RobotId {
    /// Slave `index`, 0-based (the position in a vector of slaves).
    pub fn slave(index: usize) -> Self {
        RobotId::Slave(index + 1)
    }

    /// The robot with link index `r`: 0 the master, i slave i (the order of the
    /// network's robot vectors and of the wire's `sender`).
    pub fn from_index(r: usize) -> Self {
        match r {
            0 => RobotId::Master,
            i => RobotId::Slave(i),
        }
    }

    /// Link index: 0 the master, i slave i.
    pub fn index(self) -> usize {
        match self {
            RobotId::Master => 0,
            RobotId::Slave(i) => i,
        }
    }

    /// The 0-based slave index, `None` for the master.
    pub fn slave_index(self) -> Option<usize> {
        match self {
            RobotId::Master => None,
            RobotId::Slave(i) => Some(i - 1),
        }
    }

    /// The wire value of `sender` and `target`: 0 the master, i slave i.
    pub fn wire(self) -> u32 {
        self.index() as u32
    }

    /// From a wire value (`None` for a value no robot has, e.g. the scheduler's).
    pub fn from_wire(v: u32) -> Option<Self> {
        (v != u32::MAX).then(|| RobotId::from_index(v as usize))
    }

    /// The robot's name, its files' stem and its role: `master`, `slave<i>`.
    pub fn name(self) -> String {
        self.to_string()
    }

    /// The file stem of its n-th restart: `<name>`, then `<name>.r<n>`.
    pub fn stem(self, incarnation: u32) -> String {
        match incarnation {
            0 => self.name(),
            n => format!("{self}.r{n}"),
        }
    }

    /// The tag of its trace columns: `m` (`qm_1`), `s<i>` (`qs2_1`).
    pub fn tag(self) -> String {
        match self {
            RobotId::Master => "m".into(),
            RobotId::Slave(i) => format!("s{i}"),
        }
    }

    /// Parses a name back (`master`, `slave<i>` with i ≥ 1).
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "master" => Some(RobotId::Master),
            _ => name
                .strip_prefix("slave")
                .and_then(|i| i.parse().ok())
                .filter(|i| *i >= 1)
                .map(RobotId::Slave),
        }
    }

    /// The master and slaves 1..=n, in link-index order.
    pub fn all(slaves: usize) -> impl Iterator<Item = RobotId> {
        (0..=slaves).map(RobotId::from_index)
    }
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RobotId::Master => f.write_str("master"),
            RobotId::Slave(i) => write!(f, "slave{i}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every view of a robot's identity round-trips, and slaves are 1-based.
    #[test]
    fn names_indices_and_wire_values_agree() {
        for r in RobotId::all(3) {
            assert_eq!(RobotId::from_index(r.index()), r);
            assert_eq!(RobotId::from_wire(r.wire()), Some(r));
            assert_eq!(RobotId::parse(&r.name()), Some(r));
        }
        assert_eq!(RobotId::slave(0), RobotId::Slave(1));
        assert_eq!(RobotId::Slave(3).name(), "slave3");
        assert_eq!(RobotId::Slave(3).tag(), "s3");
        assert_eq!(RobotId::Master.tag(), "m");
        assert_eq!(RobotId::Slave(2).stem(1), "slave2.r1");
        assert_eq!(RobotId::Master.stem(0), "master");
        assert_eq!(RobotId::Slave(2).slave_index(), Some(1));
        assert_eq!(RobotId::from_wire(u32::MAX), None);
        assert_eq!(RobotId::parse("slave0"), None);
        assert_eq!(RobotId::parse("slavex"), None);
    }
}
