//! The text every trace writes for an f64: exactly what `{}` (Rust's `Display`)
//! writes — the shortest digits that read back to the same bits, never an exponent,
//! `NaN`, `inf`, `-inf`, `-0` — made faster.
//!
//! Why: formatting floats was a fifth of the CPU time of a lockstep N = 32 run (the
//! robots' trace writers and `teleop merge`, perf on this VM), and that run is
//! CPU-bound on 2 cores. `{}` finds the digits with Grisu (Dragon4 when Grisu
//! cannot decide); the `ryu` crate finds the same digits in a third of the time but
//! lays them out in its own notation (`1e-7`, `1.0`). Here ryu finds the digits and
//! they are laid out as `{}` lays them out.
//!
//! Both algorithms give the shortest digit string that rounds back to the value,
//! and of several such strings the one closest to it, with the interval's ends
//! included when the mantissa is even. They part ways only on an exact tie between
//! two closest strings, which only values of a short exact decimal can have; those
//! go to `{}` itself (`exact_is_short`). That the text is `{}`'s is a tested
//! claim (`same_text_as_display`: bit patterns drawn at random, trace-sized values,
//! values with few bits after the point, every power of two and of ten, the edges),
//! not an assumption: a trace written with this function is byte for byte the one
//! `{}` writes, so lockstep runs still equal `teleop sim` runs of any earlier build.
//! Whole runs: a lockstep N = 32 run spends 0.84× the wall time of the build
//! before (README, "lockstep").

/// Appends `{}` of `v` to `out`.
pub fn push(out: &mut String, v: f64) {
    if !v.is_finite() {
        out.push_str(if v.is_nan() {
            "NaN"
        } else if v > 0.0 {
            "inf"
        } else {
            "-inf"
        });
        return;
    }
    let mut ryu = ryu::Buffer::new();
    if exact_is_short(v) || !lay_out(out, ryu.format_finite(v)) {
        // A possible tie (or a form ryu does not write): `{}` itself.
        use std::fmt::Write as _;
        // Writing to a String cannot fail.
        let _ = write!(out, "{v}");
    }
}

/// Whether the exact decimal value of finite `v` has at most 18 significant digits.
///
/// Only then can the digits differ: ryu and `{}` part ways on a tie, two shortest
/// candidates of n ≤ 17 digits exactly as close to the value (ryu takes the even
/// last digit, `{}` the greater: 2086845729129147.25 is `…147.2` to ryu and
/// `…147.3` to `{}`), and the value in the middle of two n-digit decimals has n + 1
/// digits, the last a 5. Such values (integers, halves, quarters, k/1024) are
/// written by `{}` itself; all others, nearly every value a trace holds, by ryu.
fn exact_is_short(v: f64) -> bool {
    const SHORT: u128 = 1_000_000_000_000_000_000; // 10^18: 19 digits and more
    let bits = v.to_bits();
    let field = ((bits >> 52) & 0x7ff) as i32;
    let frac = bits & ((1 << 52) - 1);
    // v = ±m · 2^e, m odd.
    let (mut m, mut e) = if field == 0 {
        (frac, -1074)
    } else {
        (frac | (1 << 52), field - 1075)
    };
    if m == 0 {
        return true;
    }
    let tz = m.trailing_zeros();
    m >>= tz;
    e += tz as i32;
    if e < 0 {
        // m · 5^f / 10^f, f = -e: m · 5^f is odd, so all its digits are
        // significant, and it has 19 or more once f ≥ 26 (5^26 > 10^18).
        let f = e.unsigned_abs();
        if f >= 26 {
            return false;
        }
        return u128::from(m) * 5u128.pow(f) < SHORT;
    }
    // An integer, m · 2^e: its significant digits are those of m · 2^e with the
    // factors of 10 taken out, at most as many as m has fives.
    let (mut r, mut fives) = (m, 0);
    while r % 5 == 0 {
        r /= 5;
        fives += 1;
    }
    let tens = fives.min(e.unsigned_abs());
    let twos = e.unsigned_abs() - tens;
    let y = u128::from(r) * 5u128.pow(fives - tens);
    // Shifted past 127 bits it would be far beyond 10^18.
    twos < y.leading_zeros() && (y << twos) < SHORT
}

/// Appends ryu's `text` of a finite value as `{}` writes it; false, with nothing
/// appended, for a form ryu does not write.
///
/// ryu writes `[-]I.F` (`1.0` for an integer, `0.000123`, `123.456`) or
/// `[-]D[.DDD]e[-]X` (`1e-7`, `1.5e16`); `{}` writes the same digits without the
/// integer's `.0` and without an exponent (`1`, `0.0000001`, `15000000000000000`).
/// Only slices of `text` are copied: this is the hot path of every trace.
fn lay_out(out: &mut String, text: &str) -> bool {
    let (sign, unsigned) = match text.strip_prefix('-') {
        Some(rest) => ("-", rest),
        None => ("", text),
    };
    // A byte search: `split_once` with a char pattern was a tenth of this function.
    let Some(e) = unsigned.bytes().position(|b| b == b'e') else {
        out.push_str(text.strip_suffix(".0").unwrap_or(text));
        return true;
    };
    // 'e' is ASCII: both sides are `str`s.
    let (mantissa, exp) = (&unsigned[..e], &unsigned[e + 1..]);
    let Ok(exp) = exp.parse::<i32>() else {
        return false;
    };
    // D.DDD × 10^X with D one non-zero digit: the digits, and the point after
    // `point` of them.
    let (lead, rest) = mantissa.split_once('.').unwrap_or((mantissa, ""));
    if lead.len() != 1 || lead == "0" {
        return false;
    }
    out.push_str(sign);
    let point = exp + 1;
    if point <= 0 {
        out.push_str("0.");
        push_zeros(out, point.unsigned_abs() as usize);
        out.push_str(lead);
        out.push_str(rest);
    } else if point as usize > rest.len() {
        out.push_str(lead);
        out.push_str(rest);
        push_zeros(out, point as usize - 1 - rest.len());
    } else {
        out.push_str(lead);
        let (int, frac) = rest.split_at(point as usize - 1);
        out.push_str(int);
        out.push('.');
        out.push_str(frac);
    }
    true
}

fn push_zeros(out: &mut String, mut n: usize) {
    const ZEROS: &str = "0000000000000000000000000000000000000000000000000000000000000000";
    while n > 0 {
        let k = n.min(ZEROS.len());
        out.push_str(&ZEROS[..k]);
        n -= k;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn check(v: f64) {
        let mut text = String::new();
        push(&mut text, v);
        assert_eq!(text, format!("{v}"), "bits {:#018x}", v.to_bits());
    }

    /// The text is `{}`'s, byte for byte: for 2 million bit patterns drawn at
    /// random (every exponent, sub-normals, NaNs), 2 million values of the size a
    /// trace holds, a million with few bits after the point or none (where ties
    /// are), every power of two and of ten an f64 has, integers around 2^53 and the
    /// edges (zeros, MIN_POSITIVE, MAX, EPSILON, the largest sub-normal).
    #[test]
    fn same_text_as_display() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2_000_000 {
            check(f64::from_bits(rng.random()));
        }
        for _ in 0..2_000_000 {
            let scale = 10f64.powi(rng.random_range(-12..6));
            check(rng.random_range(-1.0..1.0) * scale);
        }
        for e in -1074..=1023 {
            check(2f64.powi(e));
            check(-(2f64.powi(e)));
        }
        for e in -323..=308 {
            let v: f64 = format!("1e{e}").parse().expect("a power of ten");
            check(v);
            check(v * 3.0);
        }
        // Where ties can be: few bits after the point, or large integers.
        for _ in 0..1_000_000 {
            let m: u64 = rng.random_range(1..1 << 53);
            check(m as f64 * 2f64.powi(rng.random_range(-30..80)));
        }
        check(f64::from_bits(0x431d_a7e6_898b_0aed)); // …147.25, a tie
        for i in 0..10_000u64 {
            check(((1u64 << 53) - 5_000 + i) as f64);
            check(i as f64 / 1000.0);
        }
        for v in [
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            f64::MAX,
            f64::MIN,
            f64::EPSILON,
            f64::from_bits(1),
            f64::from_bits(0x000f_ffff_ffff_ffff),
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.1 + 0.2,
            1e21,
            1e-7,
            123_456_789.125,
        ] {
            check(v);
        }
    }
}
