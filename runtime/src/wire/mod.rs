//! The wire: what the processes of a run say to each other, in one place. The
//! payloads ([`payload`]) are `#[repr(C)]` structs with fixed iceoryx2 type names;
//! [`codec`] builds and reads them, so that what `slave`, `cut`, `members` or
//! `flags` mean (1-based on the wire, 0 for none, a 64-bit mask) is written once,
//! encoding beside decoding.
//!
//! | service | publishers → subscribers | payload |
//! |---|---|---|
//! | `teleop/<prefix>/samples` | master, slaves → scheduler | [`SampleMsg`] |
//! | `teleop/<prefix>/deliver-master` | scheduler → master | [`DeliveryMsg`] (the granted slave's q_si(s_k)) |
//! | `teleop/<prefix>/deliver-slaves` | scheduler → slaves | [`DeliveryMsg`] (q_m(s_k)) |
//! | `teleop/<prefix>/control` | scheduler → robots | [`ControlMsg`] |
//! | `teleop/<prefix>/status` | robots → scheduler | [`StatusMsg`] |
//! | `teleop/<prefix>/reports` | robots → scheduler, once a second (real time) | [`ReportMsg`] |
//! | `teleop/<prefix>/telemetry` | scheduler → `teleop top`, the launcher, scripts (real time) | [`TelemetryMsg`] |

pub mod codec;
pub mod payload;

pub use codec::{Receivers, Session, WireError};
pub use payload::{
    ControlMsg, DeliveryMsg, Header, ReportMsg, SampleMsg, StatusMsg, TelemetryMsg, TelemetryRow,
};

/// Joints a payload can carry.
pub const MAX_DOF: usize = 8;

/// Slaves the process testbed can run: [`DeliveryMsg::members`] is a 64-bit mask.
pub const MAX_SLAVES: usize = 64;

/// [`DeliveryMsg::flags`]: q_m(s_k) reached the network (the slaves' message carries
/// a sample to apply).
pub const MASTER_FRESH: u32 = 1;

/// [`ReportMsg::flags`]: the robot holds safely (its link is lost).
pub const REPORT_HOLDING: u32 = 1;

/// [`TelemetryRow::state`]: the network counts the robot lost.
pub const ROW_LOST: u32 = 1;
/// [`TelemetryRow::state`]: the robot said it holds safely.
pub const ROW_HELD: u32 = 2;
/// [`TelemetryRow::state`]: the robot has reported (its wake-up figures are its own).
pub const ROW_REPORTED: u32 = 4;

/// [`ControlMsg::target`] of a message for every robot.
pub const TARGET_ALL: u32 = u32::MAX;

/// `sender` of the scheduler.
pub const SENDER_SCHEDULER: u32 = u32::MAX;

/// Commands of [`ControlMsg`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Command {
    /// The session starts (real time: at `epoch_ns`).
    Start = 1,
    /// Lockstep: advance to `to_step`.
    Advance = 2,
    /// Stop now, flush, exit.
    Stop = 3,
    /// The answer to a robot's [`Status::Clock`]: the request's send time t₁ echoed,
    /// the scheduler's receive time t₂ and send time t₃, on its clock.
    Clock = 4,
}

/// Kinds of [`StatusMsg`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Status {
    /// Joined, waiting for Start.
    Hello = 1,
    /// Lockstep: reached `step`.
    Ack = 2,
    /// Finished the run.
    Done = 3,
    /// A clock-offset request: `send_ns` is t₁ on the robot's clock (real time, before
    /// the robot's first hello).
    Clock = 4,
}

/// How simulated time advances (`--clock`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
#[repr(u32)]
pub enum ClockMode {
    /// Fixed-rate loops on CLOCK_MONOTONIC deadlines.
    Realtime = 0,
    /// Event to event, driven by the scheduler, as fast as the machine goes.
    Lockstep = 1,
}

impl ClockMode {
    /// `realtime` or `lockstep`, as the stats files name it.
    pub fn name(self) -> &'static str {
        match self {
            ClockMode::Realtime => "realtime",
            ClockMode::Lockstep => "lockstep",
        }
    }
}

/// The clock every time of a session is read on (`--time-base`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
#[repr(u32)]
pub enum TimeBase {
    /// CLOCK_MONOTONIC: each host has its own, and every real-time robot estimates
    /// its offset to the scheduler's (`clock::offset`).
    #[default]
    Monotonic = 0,
    /// CLOCK_REALTIME, for hosts synchronised by PTP or chrony: no offset is
    /// estimated (it would only add the estimate's noise to the synchronisation's).
    Realtime = 1,
    /// CLOCK_TAI, as `realtime` without leap seconds.
    Tai = 2,
}

impl TimeBase {
    /// `monotonic`, `realtime` or `tai`, as the flag and the stats name it.
    pub fn name(self) -> &'static str {
        match self {
            TimeBase::Monotonic => "monotonic",
            TimeBase::Realtime => "realtime",
            TimeBase::Tai => "tai",
        }
    }

    /// The clock's id for `clock_gettime` and `clock_nanosleep`.
    pub fn clock_id(self) -> libc::clockid_t {
        match self {
            TimeBase::Monotonic => libc::CLOCK_MONOTONIC,
            TimeBase::Realtime => libc::CLOCK_REALTIME,
            TimeBase::Tai => libc::CLOCK_TAI,
        }
    }

    /// Whether each host's clock is its own, so that a robot estimates its offset to
    /// the scheduler's.
    pub fn needs_offset(self) -> bool {
        self == TimeBase::Monotonic
    }
}

macro_rules! wire_enum {
    ($t:ident { $($v:ident),* }) => {
        impl TryFrom<u32> for $t {
            type Error = WireError;
            fn try_from(v: u32) -> Result<Self, WireError> {
                $(if v == $t::$v as u32 { return Ok($t::$v); })*
                Err(WireError::UnknownValue { field: stringify!($t), value: v })
            }
        }
    };
}
wire_enum!(Command {
    Start,
    Advance,
    Clock,
    Stop
});
wire_enum!(Status {
    Hello,
    Ack,
    Done,
    Clock
});
wire_enum!(ClockMode { Realtime, Lockstep });
wire_enum!(TimeBase {
    Monotonic,
    Realtime,
    Tai
});

/// A fingerprint of the payload layouts of this build: processes built with another
/// layout refuse to join.
pub const PAYLOAD_LAYOUT: u64 = {
    let words = [
        std::mem::size_of::<Header>() as u64,
        std::mem::size_of::<SampleMsg>() as u64,
        std::mem::size_of::<DeliveryMsg>() as u64,
        std::mem::size_of::<ControlMsg>() as u64,
        std::mem::size_of::<StatusMsg>() as u64,
        std::mem::size_of::<ReportMsg>() as u64,
        std::mem::size_of::<TelemetryMsg>() as u64,
        MAX_DOF as u64,
        4, // bump when a field changes meaning without changing a size
    ];
    let mut bytes = [0u8; 8 * 9];
    let mut i = 0;
    while i < words.len() {
        let b = words[i].to_le_bytes();
        let mut j = 0;
        while j < 8 {
            bytes[8 * i + j] = b[j];
            j += 1;
        }
        i += 1;
    }
    teleop_common::hash::fnv1a(&bytes)
};

#[cfg(test)]
mod tests {
    use super::*;

    /// The sizes the README's payload table gives, and no padding: the UDP transport
    /// sends a payload's bytes and relies on every byte being a field.
    #[test]
    fn payload_sizes_match_the_documented_layout() {
        use std::mem::size_of;
        assert_eq!(size_of::<Header>(), 32);
        assert_eq!(size_of::<SampleMsg>(), 32 + 8 + 8 + 8 * MAX_DOF);
        assert_eq!(size_of::<DeliveryMsg>(), 32 + 8 + 16 + 16 + 8 * MAX_DOF);
        assert_eq!(size_of::<DeliveryMsg>(), 136);
        assert_eq!(size_of::<ControlMsg>(), 96);
        assert_eq!(size_of::<StatusMsg>(), 48);
        assert_eq!(size_of::<ReportMsg>(), 64);
        assert_eq!(size_of::<TelemetryRow>(), 48);
        assert_eq!(size_of::<TelemetryMsg>(), 80 + 48 * (MAX_SLAVES + 1));
    }

    /// Every wire enum reads back its own values and refuses any other, naming it.
    #[test]
    fn wire_enums_round_trip_and_refuse_unknown_values() {
        for c in [
            Command::Start,
            Command::Advance,
            Command::Stop,
            Command::Clock,
        ] {
            assert_eq!(Command::try_from(c as u32), Ok(c));
        }
        for s in [Status::Hello, Status::Ack, Status::Done, Status::Clock] {
            assert_eq!(Status::try_from(s as u32), Ok(s));
        }
        for m in [ClockMode::Realtime, ClockMode::Lockstep] {
            assert_eq!(ClockMode::try_from(m as u32), Ok(m));
        }
        assert_eq!(
            Command::try_from(0),
            Err(WireError::UnknownValue {
                field: "Command",
                value: 0
            })
        );
        assert!(Status::try_from(5).is_err());
        assert!(Command::try_from(5).is_err());
        assert!(ClockMode::try_from(2).is_err());
    }
}
