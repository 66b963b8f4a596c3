//! `certify check` refuses a scenario whose sampled inner loop is unstable at its dt.

use std::process::Command;
use teleop_common::config::{Gain, Scenario};

/// K^d = 40 at dt = 1 ms on the paper's arm: Theorem 1 holds, but the held damping
/// torque is unstable (K^d·dt ≥ 2·λ_min(M) = 0.0377); check exits 1 naming the gain,
/// dt and the bound, and the default K^d = 20 still passes.
#[test]
fn kd_40_is_refused_naming_the_bound() {
    let dir = std::env::temp_dir().join(format!("certify-inner-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut s = Scenario::builtin("free-motion").expect("built-in");
    for c in &mut s.slaves {
        c.kd = Gain::Scalar(40.0);
    }
    let path = dir.join("kd40.toml");
    std::fs::write(&path, s.to_toml()).expect("write");
    let bin = env!("CARGO_BIN_EXE_teleop-certify");
    let out = Command::new(bin)
        .args(["check", "--scenario"])
        .arg(&path)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {err}");
    assert!(
        err.contains("K^d = 40 with dt = 0.001 s: the held damping torque is unstable for K^d·dt ≥ 2·λ_min(M) = 0.0377 (K^d < 37.7"),
        "{err}"
    );
    let ok = Command::new(bin)
        .args(["check", "--scenario", "free-motion"])
        .output()
        .expect("run");
    assert_eq!(ok.status.code(), Some(0));
    let _ = std::fs::remove_dir_all(&dir);
}
