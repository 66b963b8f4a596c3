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

/// Time (s) of integration step `step`.
pub fn step_time(step: i64, dt_ns: Nanos) -> f64 {
    (step * dt_ns) as f64 * 1e-9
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
}
