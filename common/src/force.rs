//! External forces f_m and f_si of `eq:master`/`eq:slave` (Section IV's scenarios).
//!
//! The operator pushes the master's end-effector along +y,
//! f_m = J_mᵀ [0, 1]ᵀ F(t); a stiff wall at y = y_w pushes a slave back,
//! f_si = −J_siᵀ [0, 1]ᵀ k_w (y − y_w) while y > y_w.

use crate::model::{Environment, Manipulator, PlanarArm, PlanarPose, TaskScratch};
use nalgebra::DVector;
use serde::{Deserialize, Serialize};

/// The operator's force F(t) (N) along the end-effector's +y axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ForceProfile {
    /// F ≡ 0 (Scenario 1, free motion).
    #[default]
    None,
    /// F(t) = offset + amplitude · sin(omega · t) (Scenario 2: 25 + 10 sin t).
    Sinusoid {
        /// Constant part (N).
        offset: f64,
        /// Amplitude of the sinusoid (N).
        amplitude: f64,
        /// Angular frequency (rad/s).
        omega: f64,
    },
    /// F(t) = amplitude for start ≤ t < end, else 0.
    ///
    /// Scenario 3's F₂(t) was lost from the paper (its figure is empty). Its text says
    /// the human force disappears at t = 8 s and that the arms are still between 4.5 s
    /// and 9 s; we take a 25 N pulse on [0, 8) s, the mean of Scenario 2's force.
    Pulse {
        /// Height of the pulse (N).
        amplitude: f64,
        /// Start of the pulse (s).
        start: f64,
        /// End of the pulse (s), exclusive.
        end: f64,
    },
}

impl ForceProfile {
    /// F(t) in newtons.
    pub fn at(&self, t: f64) -> f64 {
        match *self {
            ForceProfile::None => 0.0,
            ForceProfile::Sinusoid {
                offset,
                amplitude,
                omega,
            } => offset + amplitude * (omega * t).sin(),
            ForceProfile::Pulse {
                amplitude,
                start,
                end,
            } => {
                if t >= start && t < end {
                    amplitude
                } else {
                    0.0
                }
            }
        }
    }
}

/// A horizontal stiff wall y = `y` (m) of stiffness k_w = `stiffness` (N/m), met from
/// below: it acts only while the end-effector is above it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wall {
    /// Height of the wall y_w (m); the paper's 0.3 m.
    pub y: f64,
    /// Stiffness k_w (N/m); the paper's 10000.
    pub stiffness: f64,
}

impl Wall {
    /// The wall's force along y (N) at end-effector height `y_ee`: −k_w (y − y_w)⁺.
    pub fn force(&self, y_ee: f64) -> f64 {
        if y_ee > self.y {
            -self.stiffness * (y_ee - self.y)
        } else {
            0.0
        }
    }
}

/// Everything outside one robot: an operator pushing it and, optionally, a wall.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RobotEnvironment {
    /// The pushing force F(t) along +y.
    pub push: ForceProfile,
    /// A wall the end-effector may hit.
    pub wall: Option<Wall>,
}

impl RobotEnvironment {
    /// Task-space force along y (N) at time t and end-effector height `y_ee`.
    pub fn force_y(&self, t: f64, y_ee: f64) -> f64 {
        self.push.at(t) + self.wall.map_or(0.0, |w| w.force(y_ee))
    }
}

impl Environment for RobotEnvironment {
    fn torque(
        &self,
        arm: &dyn Manipulator,
        t: f64,
        q: &DVector<f64>,
        s: &mut TaskScratch,
        out: &mut DVector<f64>,
    ) {
        if self.is_free() {
            out.fill(0.0);
            return;
        }
        arm.end_effector(q, &mut s.ee);
        let fy = self.force_y(t, s.ee[1]);
        arm.jacobian(q, &mut s.jac);
        // Jᵀ [0, fy]ᵀ is fy times J's second row.
        for j in 0..out.len() {
            out[j] = s.jac[(1, j)] * fy;
        }
    }

    fn is_free(&self) -> bool {
        self.push == ForceProfile::None && self.wall.is_none()
    }

    /// The same f as [`RobotEnvironment::torque`], from the pose the integrator has
    /// already computed rather than from fresh kinematics.
    fn planar_torque(&self, arm: &PlanarArm, t: f64, p: &PlanarPose) -> Option<[f64; 2]> {
        if self.is_free() {
            return Some([0.0; 2]);
        }
        let fy = self.force_y(t, arm.end_effector_at(p)[1]);
        let jac = arm.jacobian_at(p);
        Some([jac[1][0] * fy, jac[1][1] * fy])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles() {
        let s = ForceProfile::Sinusoid {
            offset: 25.0,
            amplitude: 10.0,
            omega: 1.0,
        };
        assert_eq!(s.at(0.0), 25.0);
        assert!((s.at(std::f64::consts::FRAC_PI_2) - 35.0).abs() < 1e-12);
        let p = ForceProfile::Pulse {
            amplitude: 25.0,
            start: 0.0,
            end: 8.0,
        };
        assert_eq!(p.at(7.999), 25.0);
        assert_eq!(p.at(8.0), 0.0);
        assert_eq!(ForceProfile::None.at(3.0), 0.0);
    }

    #[test]
    fn wall_pushes_only_when_penetrated() {
        let w = Wall {
            y: 0.3,
            stiffness: 10_000.0,
        };
        assert_eq!(w.force(0.29), 0.0);
        assert!((w.force(0.301) + 10.0).abs() < 1e-9);
    }
}
