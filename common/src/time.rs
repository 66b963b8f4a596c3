//! Time as the testbed counts it: integer nanoseconds from the session start, and
//! integration steps of dt. Every decision (a sampling instant, an arrival, a link
//! timeout) is taken on these integers, so that the simulator and the process
//! testbed, on any machine, take it at the same step.

/// Nanoseconds from the session start (or, on a clock, from its origin).
pub type Nanos = i64;

/// Seconds → integer nanoseconds, rounded to nearest.
pub fn secs_to_ns(s: f64) -> Nanos {
    (s * 1e9).round() as Nanos
}

/// Integer nanoseconds → seconds: the double nearest to the exact decimal (a
/// division, unlike `* 1e-9`, rounds once), so that `{}` prints 0.3, not
/// 0.30000000000000004: every time a file or a figure shows is one a reader would
/// write.
pub fn ns_to_secs(ns: Nanos) -> f64 {
    ns as f64 / 1e9
}

/// Time (s) of integration step `step` ([`ns_to_secs`] of its instant).
pub fn step_time(step: i64, dt_ns: Nanos) -> f64 {
    ns_to_secs(step * dt_ns)
}

/// First step at or after `t_ns`: where a sample arriving at t_ns takes effect.
pub fn step_at_or_after(t_ns: Nanos, dt_ns: Nanos) -> i64 {
    t_ns.div_euclid(dt_ns) + i64::from(t_ns.rem_euclid(dt_ns) != 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_rounding() {
        assert_eq!(step_at_or_after(0, 1_000_000), 0);
        assert_eq!(step_at_or_after(1, 1_000_000), 1);
        assert_eq!(step_at_or_after(1_000_000, 1_000_000), 1);
        assert_eq!(step_at_or_after(1_000_001, 1_000_000), 2);
        assert_eq!(secs_to_ns(0.1), 100_000_000);
        assert_eq!(step_time(1500, 1_000_000), 1.5);
    }

    /// Times print as the decimals they are: every step of a 1 ms run up to 200 s
    /// and every sampling instant of h = 0.1 s, where `* 1e-9` printed
    /// 0.30000000000000004 and 0.009000000000000001.
    #[test]
    fn times_print_without_float_noise() {
        for step in 0..200_000i64 {
            let t = step_time(step, 1_000_000);
            let want = format!("{}.{:03}", step / 1000, step % 1000);
            let want = want.trim_end_matches('0').trim_end_matches('.');
            let want = if want.is_empty() { "0" } else { want };
            assert_eq!(format!("{t}"), want, "step {step}");
        }
        assert_eq!(format!("{}", ns_to_secs(300_000_000)), "0.3");
        assert_eq!(format!("{}", ns_to_secs(57_731_212)), "0.057731212");
    }
}
