//! Bad input, table-driven: every invalid scenario or flag a user can give is refused
//! with a message that names the field or flag, the value and what is allowed, with
//! exit code 2, and nothing is written to the run directory (nor anywhere else in the
//! working directory).
//!
//! Invalid scenario files are the built-in `free-motion` (as `teleop scenarios show`
//! prints it) with one textual edit each, written next to the run so that messages
//! name them by a short relative path.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use teleop_tests::{TempDir, run_in};

/// Turns the `free-motion` TOML into an invalid scenario.
type Edit = fn(&str) -> String;

/// One invalid input.
struct Case {
    /// Names the case, its scenario file `<name>.toml`, its run directory
    /// `out-<name>` and, for the process binaries, its `--prefix bad-input-<name>`.
    name: &'static str,
    /// The binary a user would run.
    bin: &'static str,
    /// Arguments before the ones the harness adds (`--out`, and `--prefix` and
    /// `--join-timeout` for the process binaries). `{file}` is the case's scenario file.
    args: &'static [&'static str],
    /// The scenario file to write, if the case has one.
    edit: Option<Edit>,
    /// Create the run directory first: it must then stay empty.
    precreate: bool,
    /// The exact first line of stderr.
    expect: &'static str,
}

/// `text` with the first `from` replaced by `to`; panics if `from` is not there, so
/// that a change of the built-in's TOML shows up here rather than as a valid file.
fn sub(text: &str, from: &str, to: &str) -> String {
    assert!(
        text.contains(from),
        "`{from}` not in the free-motion TOML:\n{text}"
    );
    text.replacen(from, to, 1)
}

/// `text` with the `[delay]` table replaced by `table`.
fn delay(text: &str, table: &str) -> String {
    sub(
        text,
        "[delay]\nmodel = \"paper\"\noffset = 0.04\namplitude = 0.06\n",
        table,
    )
}

/// `text` with `delivery = "exact"` (a field `teleop sim` alone runs).
fn exact_delivery(text: &str) -> String {
    sub(text, "mad = 0.1\n", "mad = 0.1\ndelivery = \"exact\"\n")
}

const fn sim(
    name: &'static str,
    args: &'static [&'static str],
    edit: Option<Edit>,
    expect: &'static str,
) -> Case {
    Case {
        name,
        bin: "teleop",
        args,
        edit,
        precreate: false,
        expect,
    }
}

const FILE: &[&str] = &["sim", "--scenario", "{file}", "--quiet"];

/// A case of a process binary without a scenario file.
const fn process(
    name: &'static str,
    bin: &'static str,
    args: &'static [&'static str],
    expect: &'static str,
) -> Case {
    Case {
        name,
        bin,
        args,
        edit: None,
        precreate: false,
        expect,
    }
}

/// A case of `scripts/run.sh` (the launcher it execs).
const fn launcher(name: &'static str, args: &'static [&'static str], expect: &'static str) -> Case {
    process(name, "teleop-launch", args, expect)
}

/// 65 characters, one more than a prefix may have.
const PREFIX_65: &str = "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa";

fn cases() -> Vec<Case> {
    vec![
        // --- TOML that does not parse into a scenario ---
        sim(
            "wrong-type",
            FILE,
            Some(|t| sub(t, "dof = 2\n", "dof = \"two\"\n")),
            "teleop: cannot read scenario wrong-type.toml: line 3, column 7: invalid type: string \"two\", expected usize",
        ),
        sim(
            "wrong-type-gain",
            FILE,
            Some(|t| sub(t, "kd = 20.0", "kd = \"stiff\"")),
            "teleop: cannot read scenario wrong-type-gain.toml: line 37, column 6: a gain must be a number k (meaning k·I) or an n×n matrix written as a list of n rows of n numbers",
        ),
        sim(
            "syntax-error",
            FILE,
            Some(|t| sub(t, "dt = 0.001", "dt = = 0.001")),
            "teleop: cannot read scenario syntax-error.toml: line 4, column 6: extra `=`, expected nothing",
        ),
        sim(
            "unknown-field",
            FILE,
            Some(|t| sub(t, "mad = 0.1\n", "mad = 0.1\nmda = 0.2\n")),
            "teleop: cannot read scenario unknown-field.toml: line 7, column 1: unknown field `mda`, expected one of `name`, `description`, `dof`, `dt`, `sampling`, `mad`, `duration`, `protocol`, `rr_order`, `master_law`, `control_update`, `delivery`, `delay`, `wall`, `link`, `faults`, `master`, `slaves`",
        ),
        sim(
            "delivery-unknown",
            FILE,
            Some(|t| sub(t, "mad = 0.1\n", "mad = 0.1\ndelivery = \"exakt\"\n")),
            "teleop: cannot read scenario delivery-unknown.toml: line 7, column 12: unknown variant `exakt`, expected `step` or `exact`",
        ),
        sim(
            "missing-field",
            FILE,
            Some(|t| sub(t, "dof = 2\n", "")),
            "teleop: cannot read scenario missing-field.toml: line 1, column 1: missing field `dof`",
        ),
        sim(
            "unknown-protocol-in-file",
            FILE,
            Some(|t| sub(t, "protocol = \"rr\"", "protocol = \"fifo\"")),
            "teleop: cannot read scenario unknown-protocol-in-file.toml: line 8, column 12: unknown variant `fifo`, expected `rr` or `tod`",
        ),
        // --- gains ---
        sim(
            "gain-not-positive-definite",
            FILE,
            Some(|t| sub(t, "kp = 20.0", "kp = [[20.0, 0.0], [0.0, -1.0]]")),
            "teleop: invalid scenario: `slaves[1].kp` = Matrix([[20.0, 0.0], [0.0, -1.0]]): a positive definite matrix (its smallest eigenvalue is -1)",
        ),
        sim(
            "gain-negative-scalar",
            FILE,
            Some(|t| sub(t, "kd = 20.0", "kd = -20.0")),
            "teleop: invalid scenario: `slaves[1].kd` = Scalar(-20.0): a positive definite matrix (its smallest eigenvalue is -20)",
        ),
        sim(
            "gain-not-symmetric",
            FILE,
            Some(|t| sub(t, "kd = 20.0", "kd = [[1.0, 2.0], [0.0, 1.0]]")),
            "teleop: invalid scenario: `slaves[1].kd` = Matrix([[1.0, 2.0], [0.0, 1.0]]): a symmetric 2×2 matrix",
        ),
        sim(
            "gain-wrong-size",
            FILE,
            Some(|t| {
                sub(
                    t,
                    "kp = 20.0",
                    "kp = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
                )
            }),
            "teleop: invalid scenario: `slaves[1].kp` = Matrix([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]): must be a 2×2 matrix (a list of 2 rows of 2)",
        ),
        // --- formation offsets γ ---
        sim(
            "gamma-sum-not-zero",
            FILE,
            Some(|t| sub(t, "gamma = [0.2, 0.15]", "gamma = [0.3, 0.3]")),
            "teleop: invalid scenario: `slaves[*].gamma` = [0.1, 0.15] (the sum Σ_i γ_i): offsets summing to zero (Σ_i γ_i = 0, so the formation centre tracks q_m)",
        ),
        sim(
            "gamma-equal",
            FILE,
            Some(|t| sub(t, "gamma = [0.2, 0.15]", "gamma = [-0.3, 0.15]")),
            "teleop: invalid scenario: `slaves[3].gamma` = [-0.3, 0.15]: distinct from slaves[2].gamma (γ_i ≠ γ_j)",
        ),
        sim(
            "gamma-wrong-length",
            FILE,
            Some(|t| sub(t, "gamma = [0.2, 0.15]", "gamma = [0.2]")),
            "teleop: invalid scenario: `slaves[3].gamma` = [0.2]: a list of 2 numbers (one per joint)",
        ),
        // --- timing ---
        sim(
            "sampling-zero",
            FILE,
            Some(|t| sub(t, "sampling = 0.1\n", "sampling = 0.0\n")),
            "teleop: invalid scenario: `sampling` = 0.0: a finite number of seconds > 0",
        ),
        sim(
            "sampling-negative-flag",
            &["sim", "--sampling", "-0.1", "--quiet"],
            None,
            "teleop: invalid scenario: `sampling` = -0.1: a finite number of seconds > 0",
        ),
        sim(
            "dt-not-dividing-h",
            FILE,
            Some(|t| sub(t, "sampling = 0.1\n", "sampling = 0.1005\n")),
            "teleop: invalid scenario: `sampling` = 0.1005: a whole multiple of dt = 0.001 s",
        ),
        sim(
            "dt-not-dividing-h-flag",
            &["sim", "--sampling", "0.0025", "--quiet"],
            None,
            "teleop: invalid scenario: `sampling` = 0.0025: a whole multiple of dt = 0.001 s",
        ),
        sim(
            "dt-zero",
            FILE,
            Some(|t| sub(t, "dt = 0.001", "dt = 0.0")),
            "teleop: invalid scenario: `dt` = 0.0: a finite number of seconds > 0",
        ),
        sim(
            "duration-negative",
            &["sim", "--duration", "-1", "--quiet"],
            None,
            "teleop: invalid scenario: `duration` = -1.0: a finite number of seconds > 0",
        ),
        // --- delays ---
        sim(
            "mad-negative",
            FILE,
            Some(|t| sub(t, "mad = 0.1\n", "mad = -0.1\n")),
            "teleop: invalid scenario: `mad` = -0.1: a finite delay bound in [0, 1e6] s",
        ),
        sim(
            "mad-overflowing-ns",
            FILE,
            Some(|t| sub(t, "mad = 0.1\n", "mad = 10000000000.0\n")),
            "teleop: invalid scenario: `mad` = 10000000000.0: a finite delay bound in [0, 1e6] s",
        ),
        sim(
            "mad-off-dt-grid",
            FILE,
            Some(|t| sub(t, "mad = 0.1\n", "mad = 0.1005\n")),
            "teleop: invalid scenario: `mad` = 0.1005: a whole multiple of dt = 0.001 s (e.g. 0.1 s or 0.101 s)",
        ),
        sim(
            "delay-exceeds-mad",
            FILE,
            Some(|t| sub(t, "mad = 0.1\n", "mad = 0.05\n")),
            "teleop: invalid scenario: `delay` = Paper { offset: 0.04, amplitude: 0.06 }: the delay model produces delays in [0.04, 0.1] s, outside [0, MAD = 0.05] s",
        ),
        sim(
            "delay-constant-negative",
            FILE,
            Some(|t| delay(t, "[delay]\nmodel = \"constant\"\nvalue = -0.01\n")),
            "teleop: invalid scenario: `delay` = Constant { value: -0.01 }: the delay model produces delays in [-0.01, -0.01] s, outside [0, MAD = 0.1] s",
        ),
        sim(
            "uniform-lo-above-hi",
            FILE,
            Some(|t| {
                delay(
                    t,
                    "[delay]\nmodel = \"uniform\"\nlo = 0.05\nhi = 0.01\nseed = 7\n",
                )
            }),
            "teleop: invalid scenario: `delay` = Uniform { lo: 0.05, hi: 0.01, seed: 7 }: delay.lo = 0.05 is greater than delay.hi = 0.01 (allowed: lo ≤ hi)",
        ),
        sim(
            "csv-missing",
            FILE,
            Some(|t| {
                delay(
                    t,
                    "[delay]\nmodel = \"csv\"\npath = \"no-such-delays.csv\"\n",
                )
            }),
            "teleop: invalid scenario: `delay` = Csv { path: \"no-such-delays.csv\" }: delay list no-such-delays.csv: No such file or directory (os error 2)",
        ),
        sim(
            "csv-bad-line",
            FILE,
            Some(|t| delay(t, "[delay]\nmodel = \"csv\"\npath = \"bad-delays.csv\"\n")),
            "teleop: invalid scenario: `delay` = Csv { path: \"bad-delays.csv\" }: delay list bad-delays.csv: line 3: `0.0x5` is not a delay in seconds",
        ),
        // --- the number of slaves ---
        sim(
            "slaves-flag-one",
            &["sim", "--slaves", "1", "--quiet"],
            None,
            "teleop: invalid scenario: `--slaves` = 1: at least 2 slaves (the paper's N ≥ 2)",
        ),
        sim(
            "slaves-flag-negative",
            &["sim", "--slaves", "-3", "--quiet"],
            None,
            "error: invalid value '-3' for '--slaves <N>': invalid digit found in string",
        ),
        sim(
            "one-slave-file",
            FILE,
            Some(|t| {
                // Keep the first slave only, its γ zeroed (a one-slave formation).
                let second = t.match_indices("[[slaves]]").nth(1).expect("3 slaves").0;
                sub(&t[..second], "gamma = [0.1, -0.3]", "gamma = [0.0, 0.0]")
            }),
            "teleop: invalid scenario: `slaves` = 1: at least 2 slaves (the paper's N ≥ 2)",
        ),
        // --- other fields ---
        sim(
            "q0-wrong-length",
            FILE,
            Some(|t| {
                sub(
                    t,
                    "q0 = [0.7853981633974483, 0.5235987755982988]",
                    "q0 = [0.1, 0.2, 0.3]",
                )
            }),
            "teleop: invalid scenario: `master.q0` = [0.1, 0.2, 0.3]: a list of 2 numbers (one per joint)",
        ),
        sim(
            "rr-order-not-permutation",
            FILE,
            Some(|t| {
                sub(
                    t,
                    "protocol = \"rr\"\n",
                    "protocol = \"rr\"\nrr_order = [1, 1, 2]\n",
                )
            }),
            "teleop: invalid scenario: `rr_order` = [1, 1, 2]: a permutation of the slaves 1..=3",
        ),
        sim(
            "rr-order-out-of-range",
            FILE,
            Some(|t| {
                sub(
                    t,
                    "protocol = \"rr\"\n",
                    "protocol = \"rr\"\nrr_order = [1, 2, 4]\n",
                )
            }),
            "teleop: invalid scenario: `rr_order` = [1, 2, 4]: a permutation of the slaves 1..=3",
        ),
        sim(
            "arm-mass-zero",
            FILE,
            Some(|t| sub(t, "m1 = 1.0", "m1 = 0.0")),
            "teleop: invalid scenario: `master.arm.m1` = 0.0: a finite value > 0",
        ),
        // --- link supervision and fault injection ---
        sim(
            "link-timeout-zero",
            FILE,
            Some(|t| sub(t, "timeout = 3\n", "timeout = 0\n")),
            "teleop: invalid scenario: `link.timeout` = 0: at least 1 sampling interval",
        ),
        sim(
            "link-grace-negative",
            FILE,
            Some(|t| sub(t, "grace = 5.0\n", "grace = -1.0\n")),
            "teleop: invalid scenario: `link.grace` = -1.0: a finite time ≥ 0 s",
        ),
        sim(
            "fault-loss-above-one",
            FILE,
            Some(|t| sub(t, "[master]\n", "[faults]\nloss = 1.5\n\n[master]\n")),
            "teleop: invalid scenario: `faults.loss` = 1.5: a probability in [0, 1)",
        ),
        sim(
            "fault-unknown-field",
            FILE,
            Some(|t| sub(t, "[master]\n", "[faults]\nlos = 0.1\n\n[master]\n")),
            "teleop: cannot read scenario fault-unknown-field.toml: line 21, column 1: unknown field `los`, expected one of `loss`, `spike_probability`, `spike_delay`, `seed`, `outage`",
        ),
        sim(
            "fault-spike-without-delay",
            &["sim", "--spike", "0.1:0", "--quiet"],
            None,
            "teleop: invalid scenario: `faults.spike_delay` = 0.0: a finite delay > 0 s (it may exceed MAD)",
        ),
        sim(
            "fault-spike-malformed",
            &["sim", "--spike", "0.1", "--quiet"],
            None,
            "error: invalid value '0.1' for '--spike <P:DELAY>': `0.1` is not PROBABILITY:DELAY (e.g. 0.05:0.5)",
        ),
        sim(
            "fault-outage-slave-out-of-range",
            &["sim", "--outage", "4:1:2", "--quiet"],
            None,
            "teleop: invalid scenario: `faults.outage.slave` = 4: a slave of 1..=3",
        ),
        sim(
            "fault-outage-backwards",
            &["sim", "--outage", "2:5:3", "--quiet"],
            None,
            "teleop: invalid scenario: `faults.outage` = from = 5.0, to = 3.0: a window 0 ≤ from < to (s)",
        ),
        sim(
            "fault-outage-fractional-slave",
            &["sim", "--outage", "1.5:1:2", "--quiet"],
            None,
            "error: invalid value '1.5:1:2' for '--outage <I:FROM:TO>': `1.5:1:2`: the slave must be a whole number ≥ 1",
        ),
        // --- flags and files ---
        sim(
            "unknown-protocol-flag",
            &["sim", "--protocol", "fifo", "--quiet"],
            None,
            "error: invalid value 'fifo' for '--protocol <rr|tod>': unknown protocol `fifo` (allowed: rr, tod)",
        ),
        sim(
            "unknown-flag",
            &["sim", "--slave", "3", "--quiet"],
            None,
            "error: unexpected argument '--slave' found",
        ),
        sim(
            "sampling-not-a-number",
            &["sim", "--sampling", "fast", "--quiet"],
            None,
            "error: invalid value 'fast' for '--sampling <S>': invalid float literal",
        ),
        sim(
            "missing-scenario-file",
            &["sim", "--scenario", "no-such-scenario.toml", "--quiet"],
            None,
            "teleop: --scenario `no-such-scenario.toml` is neither a built-in scenario (free-motion, bounded-force, wall-contact) nor a readable file: No such file or directory (os error 2)",
        ),
        Case {
            precreate: true,
            ..sim(
                "scenario-is-a-directory",
                &["sim", "--scenario", "a-directory", "--quiet"],
                None,
                "teleop: --scenario `a-directory` is neither a built-in scenario (free-motion, bounded-force, wall-contact) nor a readable file: Is a directory (os error 21)",
            )
        },
        Case {
            precreate: true,
            ..sim(
                "precreated-out-stays-empty",
                FILE,
                Some(|t| sub(t, "kp = 20.0", "kp = 0.0")),
                "teleop: invalid scenario: `slaves[1].kp` = Scalar(0.0): a positive definite matrix (its smallest eigenvalue is 0)",
            )
        },
        // --- the size of a run (issue #15) ---
        sim(
            "duration-too-long-to-allocate",
            &["sim", "--duration", "1e9", "--quiet"],
            None,
            "teleop: invalid scenario: `duration` = 1000000000.0: at most 250000 s with N = 3 slaves at dt = 0.001 s (times stay exact in integer ns up to 1e6 s; a run is at most 1e9 robot-steps, (N + 1) · duration / dt)",
        ),
        sim(
            "duration-unbounded-in-file",
            FILE,
            Some(|t| sub(t, "duration = 20.0\n", "duration = 1e300\n")),
            "teleop: invalid scenario: `duration` = 1e300: at most 250000 s with N = 3 slaves at dt = 0.001 s (times stay exact in integer ns up to 1e6 s; a run is at most 1e9 robot-steps, (N + 1) · duration / dt)",
        ),
        sim(
            "duration-too-long-for-n",
            &["sim", "--slaves", "64", "--duration", "20000", "--quiet"],
            None,
            "teleop: invalid scenario: `duration` = 20000.0: at most 15384.615384615385 s with N = 64 slaves at dt = 0.001 s (times stay exact in integer ns up to 1e6 s; a run is at most 1e9 robot-steps, (N + 1) · duration / dt)",
        ),
        sim(
            "sampling-below-dt",
            &["sim", "--sampling", "1e-12", "--quiet"],
            None,
            "teleop: invalid scenario: `sampling` = 1e-12: at least dt = 0.001 s (a whole multiple of it)",
        ),
        sim(
            "slaves-flag-usize-max",
            &["sim", "--slaves", "18446744073709551615", "--quiet"],
            None,
            "teleop: invalid scenario: `--slaves` = 18446744073709551615: at most 1024 slaves (a run's cost grows with N; the process testbed runs at most 64)",
        ),
        sim(
            "slaves-flag-1025",
            &["sim", "--slaves", "1025", "--quiet"],
            None,
            "teleop: invalid scenario: `--slaves` = 1025: at most 1024 slaves (a run's cost grows with N; the process testbed runs at most 64)",
        ),
        // --- delay lists that are not small regular files of one number a line ---
        sim(
            "csv-dev-zero",
            FILE,
            Some(|t| delay(t, "[delay]\nmodel = \"csv\"\npath = \"/dev/zero\"\n")),
            "teleop: invalid scenario: `delay` = Csv { path: \"/dev/zero\" }: delay list /dev/zero: not a regular file (allowed: a CSV file with one delay in seconds per line)",
        ),
        sim(
            "csv-named-pipe",
            FILE,
            Some(|t| delay(t, "[delay]\nmodel = \"csv\"\npath = \"fifo-delays.csv\"\n")),
            "teleop: invalid scenario: `delay` = Csv { path: \"fifo-delays.csv\" }: delay list fifo-delays.csv: not a regular file (allowed: a CSV file with one delay in seconds per line)",
        ),
        sim(
            "csv-huge",
            FILE,
            Some(|t| delay(t, "[delay]\nmodel = \"csv\"\npath = \"huge-delays.csv\"\n")),
            "teleop: invalid scenario: `delay` = Csv { path: \"huge-delays.csv\" }: delay list huge-delays.csv: 16777217 bytes (allowed: at most 16777216 bytes)",
        ),
        sim(
            "csv-two-numbers",
            FILE,
            Some(|t| delay(t, "[delay]\nmodel = \"csv\"\npath = \"two-delays.csv\"\n")),
            "teleop: invalid scenario: `delay` = Csv { path: \"two-delays.csv\" }: delay list two-delays.csv: line 3: 2 fields where the header (line 1) has 1 (allowed: as many fields as the header)",
        ),
        sim(
            "csv-two-numbers-no-header",
            FILE,
            Some(|t| {
                delay(
                    t,
                    "[delay]\nmodel = \"csv\"\npath = \"two-delays-bare.csv\"\n",
                )
            }),
            "teleop: invalid scenario: `delay` = Csv { path: \"two-delays-bare.csv\" }: delay list two-delays-bare.csv: line 2: `0.05,0.06` holds 2 fields (allowed: one delay in seconds per line, or a header naming a `T_k` column)",
        ),
        // A `T_k` header picks its column: a row with more fields than the header was
        // read by it, the rest dropped.
        sim(
            "csv-tk-row-wider-than-header",
            FILE,
            Some(|t| {
                delay(
                    t,
                    "[delay]\nmodel = \"csv\"\npath = \"tk-two-fields.csv\"\n",
                )
            }),
            "teleop: invalid scenario: `delay` = Csv { path: \"tk-two-fields.csv\" }: delay list tk-two-fields.csv: line 3: 2 fields where the header (line 1) has 1 (allowed: as many fields as the header)",
        ),
        // --- --join-timeout: a finite wait ---
        process(
            "join-timeout-nan",
            "scheduler",
            &["--join-timeout", "NaN"],
            "error: invalid value 'NaN' for '--join-timeout <S>': allowed: a finite number of seconds in (0, 3600]",
        ),
        process(
            "join-timeout-negative",
            "master",
            &["--join-timeout", "-1"],
            "error: invalid value '-1' for '--join-timeout <S>': allowed: a finite number of seconds in (0, 3600]",
        ),
        process(
            "join-timeout-zero",
            "slave",
            &["--id", "1", "--join-timeout", "0"],
            "error: invalid value '0' for '--join-timeout <S>': allowed: a finite number of seconds in (0, 3600]",
        ),
        process(
            "join-timeout-infinite",
            "scheduler",
            &["--join-timeout", "inf"],
            "error: invalid value 'inf' for '--join-timeout <S>': allowed: a finite number of seconds in (0, 3600]",
        ),
        // --- scripts/run.sh: checked before any process starts ---
        launcher(
            "run-prefix-slash",
            &["run", "--prefix", "a/b"],
            "run.sh: --prefix 'a/b': allowed are 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.', not starting with '-' or '.'",
        ),
        launcher(
            "run-prefix-space",
            &["run", "--prefix", "a b"],
            "run.sh: --prefix 'a b': allowed are 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.', not starting with '-' or '.'",
        ),
        launcher(
            "run-prefix-non-ascii",
            &["run", "--prefix", "läuft"],
            "run.sh: --prefix 'läuft': allowed are 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.', not starting with '-' or '.'",
        ),
        launcher(
            "run-prefix-flag",
            &["run", "--prefix", "-x"],
            "run.sh: --prefix '-x': allowed are 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.', not starting with '-' or '.'",
        ),
        launcher(
            "run-prefix-dotdot",
            &["run", "--prefix", ".."],
            "run.sh: --prefix '..': allowed are 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.', not starting with '-' or '.'",
        ),
        launcher(
            "run-prefix-65",
            &["run", "--prefix", PREFIX_65],
            "run.sh: --prefix 'aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa': allowed are 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.', not starting with '-' or '.'",
        ),
        // `--netns` with `--transport udp`: the hosts reach each other only through
        // the tunnel, which carries iceoryx2 (refused before root is even asked for).
        launcher(
            "run-netns-udp",
            &["run", "--netns", "--transport", "udp"],
            "run.sh: --transport udp with --netns: the hosts reach each other through the Zenoh tunnel, which carries iceoryx2 (allowed: --transport iceoryx2)",
        ),
        // The process flags are parsed by the processes' own parser before any starts.
        launcher(
            "run-rt-profile",
            &["run", "--rt-profile", "hard"],
            "run.sh: invalid value 'hard' for '--rt-profile <PROFILE>' [possible values: none, soft, strict]",
        ),
        launcher(
            "run-fifo-0",
            &["run", "--fifo", "0"],
            "run.sh: invalid value '0' for '--fifo <PRIO>': 0 is not in 1..=99",
        ),
        launcher(
            "run-transport-tcp",
            &["run", "--transport", "tcp"],
            "run.sh: invalid value 'tcp' for '--transport <TRANSPORT>' [possible values: iceoryx2, udp, iceoryx2+zenoh]",
        ),
        process(
            "process-rt-profile",
            "master",
            &["--rt-profile", "hard"],
            "error: invalid value 'hard' for '--rt-profile <PROFILE>'",
        ),
        launcher(
            "run-slaves-65",
            &["run", "--slaves", "65"],
            "run.sh: 65 slaves: the process testbed runs at most 64 (teleop sim runs any N)",
        ),
        launcher(
            "run-join-timeout-infinite",
            &["run", "--join-timeout", "inf"],
            "run.sh: --join-timeout 'inf': allowed: a finite number of seconds in (0, 3600]",
        ),
        // --- the process binaries ---
        Case {
            name: "slave-id-9",
            bin: "slave",
            args: &["--id", "9"],
            edit: None,
            precreate: false,
            expect: "slave: --id 9 is out of range: the scenario has 3 slaves (allowed: 1..=3)",
        },
        Case {
            name: "slave-id-0",
            bin: "slave",
            args: &["--id", "0"],
            edit: None,
            precreate: false,
            expect: "error: invalid value '0' for '--id <I>': 0 is not in 1..=4294967295",
        },
        Case {
            name: "slave-id-vs-slaves-flag",
            bin: "slave",
            args: &["--id", "3", "--slaves", "2"],
            edit: None,
            precreate: true,
            expect: "slave: --id 3 is out of range: the scenario has 2 slaves (allowed: 1..=2)",
        },
        Case {
            name: "slave-bad-scenario",
            bin: "slave",
            args: &["--id", "1", "--scenario", "{file}"],
            edit: Some(|t| sub(t, "gamma = [0.2, 0.15]", "gamma = [-0.3, 0.15]")),
            precreate: false,
            expect: "slave: invalid scenario: `slaves[3].gamma` = [-0.3, 0.15]: distinct from slaves[2].gamma (γ_i ≠ γ_j)",
        },
        Case {
            name: "master-unknown-protocol",
            bin: "master",
            args: &["--protocol", "fifo"],
            edit: None,
            precreate: false,
            expect: "error: invalid value 'fifo' for '--protocol <rr|tod>': unknown protocol `fifo` (allowed: rr, tod)",
        },
        Case {
            name: "scheduler-slaves-one",
            bin: "scheduler",
            args: &["--slaves", "1"],
            edit: None,
            precreate: false,
            expect: "scheduler: invalid scenario: `--slaves` = 1: at least 2 slaves (the paper's N ≥ 2)",
        },
        Case {
            name: "scheduler-delay-exceeds-mad",
            bin: "scheduler",
            args: &["--scenario", "{file}"],
            edit: Some(|t| sub(t, "mad = 0.1\n", "mad = 0.05\n")),
            precreate: true,
            expect: "scheduler: invalid scenario: `delay` = Paper { offset: 0.04, amplitude: 0.06 }: the delay model produces delays in [0.04, 0.1] s, outside [0, MAD = 0.05] s",
        },
        Case {
            name: "scheduler-tk-row-wider-than-header",
            bin: "scheduler",
            args: &["--scenario", "{file}"],
            edit: Some(|t| {
                delay(
                    t,
                    "[delay]\nmodel = \"csv\"\npath = \"tk-two-fields.csv\"\n",
                )
            }),
            precreate: false,
            expect: "scheduler: invalid scenario: `delay` = Csv { path: \"tk-two-fields.csv\" }: delay list tk-two-fields.csv: line 3: 2 fields where the header (line 1) has 1 (allowed: as many fields as the header)",
        },
        // Exact delivery timing splits the simulator's step at t_k; the processes
        // step at a fixed rate: refused before anything starts.
        Case {
            name: "run-delivery-exact",
            bin: "teleop-launch",
            args: &["run", "--scenario", "{file}"],
            edit: Some(exact_delivery),
            precreate: false,
            expect: "run.sh: --scenario 'run-delivery-exact.toml': invalid scenario: `delivery` = \"exact\": \"step\" in the process testbed, whose loops step at a fixed rate and apply a delivery at the first step at or after t_k (\"exact\" splits the integration step at t_k: `teleop sim` only)",
        },
        Case {
            name: "scheduler-delivery-exact",
            bin: "scheduler",
            args: &["--scenario", "{file}"],
            edit: Some(exact_delivery),
            precreate: true,
            expect: "scheduler: invalid scenario: `delivery` = \"exact\": \"step\" in the process testbed, whose loops step at a fixed rate and apply a delivery at the first step at or after t_k (\"exact\" splits the integration step at t_k: `teleop sim` only)",
        },
        Case {
            name: "slave-delivery-exact",
            bin: "slave",
            args: &["--id", "2", "--scenario", "{file}"],
            edit: Some(exact_delivery),
            precreate: false,
            expect: "slave: invalid scenario: `delivery` = \"exact\": \"step\" in the process testbed, whose loops step at a fixed rate and apply a delivery at the first step at or after t_k (\"exact\" splits the integration step at t_k: `teleop sim` only)",
        },
        Case {
            name: "scheduler-too-many-slaves",
            bin: "scheduler",
            args: &["--slaves", "65"],
            edit: None,
            precreate: false,
            expect: "scheduler: 65 slaves: the process testbed runs at most 64 (teleop sim runs any N)",
        },
        Case {
            name: "scheduler-bad-clock",
            bin: "scheduler",
            args: &["--clock", "wallclock"],
            edit: None,
            precreate: false,
            expect: "error: invalid value 'wallclock' for '--clock <CLOCK>'",
        },
    ]
}

/// Cases whose message and silence are right but whose exit code is 1, not 2: an
/// unusable `--prefix` is an [`teleop_runtime::transport::TransportError::BadPrefix`], which
/// `ProcessError::exit_code` maps to 1 like any iceoryx2 failure.
fn bad_prefix_cases() -> Vec<Case> {
    ["scheduler", "master", "slave"]
        .into_iter()
        .map(|bin| Case {
            name: match bin {
                "scheduler" => "prefix-scheduler",
                "master" => "prefix-master",
                _ => "prefix-slave",
            },
            bin,
            args: if bin == "slave" {
                &["--id", "1", "--prefix", "a/b"]
            } else {
                &["--prefix", "a/b"]
            },
            edit: None,
            precreate: false,
            expect: match bin {
                "scheduler" => {
                    "scheduler: --prefix `a/b` is not usable (allowed: 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.')"
                }
                "master" => {
                    "master: --prefix `a/b` is not usable (allowed: 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.')"
                }
                _ => {
                    "slave: --prefix `a/b` is not usable (allowed: 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.')"
                }
            },
        })
        .collect()
}

/// Every path under `dir`, relative to it.
fn tree(dir: &Path) -> BTreeSet<PathBuf> {
    let mut out = BTreeSet::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for entry in std::fs::read_dir(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display())) {
            let path = entry.expect("directory entry").path();
            if path.is_dir() {
                todo.push(path.clone());
            }
            out.insert(path.strip_prefix(dir).expect("under dir").to_path_buf());
        }
    }
    out
}

/// Runs every case; returns one line per failure (all cases run, so that one
/// failure does not hide the others).
fn run_cases(tag: &str, cases: &[Case], check_code: bool) -> Vec<String> {
    let dir = TempDir::new(tag);
    let template = run_in(dir.path(), "teleop", &["scenarios", "show", "free-motion"])
        .expect_code(0)
        .stdout();
    std::fs::write(
        dir.path().join("bad-delays.csv"),
        "delay_s\n0.05\n0.0x5\n0.02\n",
    )
    .expect("write csv");
    std::fs::create_dir(dir.path().join("a-directory")).expect("create a-directory");
    std::fs::write(
        dir.path().join("two-delays.csv"),
        "delay_s\n0.05\n0.05,0.06\n",
    )
    .expect("write csv");
    std::fs::write(dir.path().join("two-delays-bare.csv"), "0.05\n0.05,0.06\n").expect("write csv");
    // The file: a `T_k` header, a row of two.
    std::fs::write(
        dir.path().join("tk-two-fields.csv"),
        "T_k\n0.05\n0.05,0.06\n",
    )
    .expect("write csv");
    // One byte over the bound, sparse: nothing of it is read.
    std::fs::File::create(dir.path().join("huge-delays.csv"))
        .and_then(|f| f.set_len(teleop_common::delay::MAX_DELAY_LIST_BYTES + 1))
        .expect("write huge csv");
    // A named pipe no one writes to: opening it to read would block.
    let fifo = std::process::Command::new("mkfifo")
        .arg(dir.path().join("fifo-delays.csv"))
        .status()
        .expect("run mkfifo");
    assert!(fifo.success(), "mkfifo failed");

    let mut names = BTreeSet::new();
    let mut failures = Vec::new();
    for case in cases {
        assert!(names.insert(case.name), "two cases named {}", case.name);
        let file = format!("{}.toml", case.name);
        if let Some(edit) = case.edit {
            let text = edit(&template);
            assert_ne!(text, template, "{}: the edit changed nothing", case.name);
            std::fs::write(dir.path().join(&file), text).expect("write scenario");
        }
        let out = format!("out-{}", case.name);
        let out_path = dir.path().join(&out);
        if case.precreate {
            std::fs::create_dir(&out_path).expect("create out dir");
        }
        let prefix = format!("{tag}-{}-{}", case.name, std::process::id());
        let mut args: Vec<&str> = case
            .args
            .iter()
            .map(|a| if *a == "{file}" { file.as_str() } else { a })
            .collect();
        if case.bin != "teleop" {
            if !args.contains(&"--prefix") {
                args.extend(["--prefix", &prefix]);
            }
            if !args.contains(&"--join-timeout") {
                args.extend(["--join-timeout", "2"]);
            }
        }
        args.extend(["--out", &out]);

        let before = tree(dir.path());
        let run = run_in(dir.path(), case.bin, &args);
        let after = tree(dir.path());

        let mut wrong = Vec::new();
        let stderr = run.stderr();
        let first = stderr.lines().next().unwrap_or("");
        if first != case.expect {
            wrong.push(format!(
                "first line of stderr\n    got:      {first}\n    expected: {}",
                case.expect
            ));
        }
        if check_code && run.code() != 2 {
            wrong.push(format!("exit code {} instead of 2", run.code()));
        }
        if !run.stdout().is_empty() {
            wrong.push("printed to stdout".into());
        }
        if case.precreate {
            match std::fs::read_dir(&out_path) {
                Ok(entries) => {
                    let left: Vec<_> = entries.filter_map(Result::ok).map(|e| e.path()).collect();
                    if !left.is_empty() {
                        wrong.push(format!("wrote into the run directory: {left:?}"));
                    }
                }
                Err(e) => wrong.push(format!("the pre-created run directory is gone: {e}")),
            }
        } else if out_path.exists() {
            wrong.push(format!("created the run directory {out}"));
        }
        let new: Vec<_> = after.difference(&before).collect();
        let gone: Vec<_> = before.difference(&after).collect();
        if !new.is_empty() || !gone.is_empty() {
            wrong.push(format!(
                "changed the working directory: new {new:?}, removed {gone:?}"
            ));
        }
        if !wrong.is_empty() {
            failures.push(format!(
                "case {}: {}\n{}",
                case.name,
                wrong.join("; "),
                run.describe()
            ));
        }
    }
    failures
}

#[test]
fn bad_input_is_refused_with_exit_2_and_writes_nothing() {
    let cases = cases();
    assert!(cases.len() >= 20, "{} cases", cases.len());
    let failures = run_cases("bad-input", &cases, true);
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n\n")
    );
}

/// The message is right and nothing is written, but the exit code is 1.
#[test]
fn bad_prefix_is_refused_and_writes_nothing() {
    let failures = run_cases("bad-prefix", &bad_prefix_cases(), false);
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// An unusable --prefix is bad input: every process exits with the documented 2
/// (`ExitStatus for ProcessError` in runtime/src/error.rs maps
/// `TransportError::BadPrefix` there), not 1.
#[test]
fn bad_prefix_exits_2() {
    let failures = run_cases("bad-prefix-exit", &bad_prefix_cases(), true);
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// The 16-hex-digit fingerprints in `text`, in order.
fn fingerprints(text: &str) -> Vec<String> {
    text.split(|c: char| !c.is_ascii_hexdigit())
        .filter(|w| w.len() == 16)
        .map(str::to_string)
        .collect()
}

/// A slave started for another scenario (a forgotten `--duration`) is refused by the
/// scheduler while the session forms: the scheduler exits 2 naming both fingerprints,
/// and so does the slave (it learns the scheduler's from the scheduler's Stop),
/// at once rather than after its join timeout; nothing is left in shared memory.
#[test]
fn a_robot_refused_during_join_exits_2_naming_both_fingerprints() {
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};
    let tmp = TempDir::new("bad-input-refused-robot");
    let dir = tmp.path();
    let prefix = format!("bad-input-refused-{}", std::process::id());
    let spawn = |bin: &str, extra: &[&str]| {
        Command::new(teleop_tests::bin(bin))
            .args(["--prefix", &prefix, "--out", "run", "--join-timeout", "20"])
            .args(["--quiet"])
            .args(extra)
            .current_dir(dir)
            .env("IOX2_LOG_LEVEL", "Warn")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("start {bin}: {e}"))
    };
    let started = Instant::now();
    let slave = spawn("slave", &["--id", "2", "--duration", "5"]);
    std::thread::sleep(Duration::from_millis(300));
    let scheduler = spawn("scheduler", &[]);
    let scheduler = scheduler.wait_with_output().expect("scheduler");
    let slave = slave.wait_with_output().expect("slave");
    let took = started.elapsed();
    let sched_err = String::from_utf8_lossy(&scheduler.stderr);
    let slave_err = String::from_utf8_lossy(&slave.stderr);
    assert_eq!(scheduler.status.code(), Some(2), "scheduler:\n{sched_err}");
    assert_eq!(slave.status.code(), Some(2), "slave:\n{slave_err}");
    let named = fingerprints(&sched_err);
    assert_eq!(named.len(), 2, "scheduler:\n{sched_err}");
    assert_ne!(named[0], named[1]);
    // iceoryx2's own warnings may come first.
    let line = slave_err
        .lines()
        .find(|l| l.starts_with("slave: "))
        .unwrap_or("");
    assert_eq!(
        line,
        format!(
            "slave: refusing to join: the scheduler runs scenario fingerprint {}, we were started with {} (different scenario file or overrides)",
            named[1], named[0]
        ),
        "slave:\n{slave_err}"
    );
    assert!(
        took < Duration::from_secs(10),
        "took {took:?}: the slave waited out its join timeout"
    );
    teleop_tests::assert_no_leftovers(&prefix);
}

/// A stderr that cannot be written (`2>/dev/full`, a full disk under the log) does
/// not turn the documented exit code into a panic's 101: bad input still exits 2;
/// and a stdout that cannot be written fails the command with exit 1 instead of
/// panicking.
#[test]
fn an_unwritable_stderr_or_stdout_keeps_the_exit_code() {
    use std::process::{Command, Stdio};
    let full = || {
        std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .expect("/dev/full")
    };
    for (name, args) in [
        ("master", &["--duration", "-1"][..]),
        ("slave", &["--id", "1", "--join-timeout", "nan"][..]),
        ("scheduler", &["--slaves", "1025"][..]),
        ("teleop", &["sim", "--sampling", "1e-12"][..]),
        ("teleop-certify", &["check", "--scenario", "nope"][..]),
        ("teleop-launch", &["run", "--prefix", "a/b"][..]),
        ("teleop-launch", &["soak", "--duration", "1"][..]),
    ] {
        let st = Command::new(teleop_tests::bin(name))
            .args(args)
            .stdout(Stdio::null())
            .stderr(full())
            .status()
            .expect("run");
        assert_eq!(st.code(), Some(2), "{name} {args:?} with 2>/dev/full: {st}");
    }
    let tmp = teleop_tests::TempDir::new("stdout-full");
    let out = tmp.path().join("sim");
    let r = Command::new(teleop_tests::bin("teleop"))
        .args(["sim", "--duration", "1", "--out"])
        .arg(&out)
        .stdout(full())
        .output()
        .expect("run");
    assert_eq!(r.status.code(), Some(1), "{r:?}");
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("teleop: cannot write standard output: No space left on device"),
        "{err}"
    );
}
