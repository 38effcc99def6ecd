//! The simulated robot: a velocity-controlled ground base in front of an upright wall.
//!
//! World frame (REP-103): x forward toward the wall, y left, z up; the wall is the vertical
//! plane `x = wall_x` (facing −x). The base's reference point (`base_link`) is the centre of
//! the wheel axle on the floor; the camera sits `camera_forward` ahead of it at
//! `camera_height`, looking along the robot's heading; the robot's front (bumper) is
//! `front_offset` ahead of the camera and `width` wide.
//!
//! # Dynamics (integrated at `substeps` per control interval)
//! - Speed: first-order lag toward the command, `v̇ = (v_cmd − v)/lag`, with |v̇| ≤ `max_accel`
//!   (the base's own motor controller), so a zero command stops the base within about
//!   `lag` + `v/max_accel`.
//! - Heading: `ψ(t) = ψ₀ + A·sin(2π f t + φ) + w(t)`, a yaw oscillation (steering/motor
//!   imbalance) plus a random walk `w` with per-step noise `yaw_noise·√h` (rad); the rotation
//!   between frames moves the FOE, which is what the FOE estimator must cope with.
//! - Pitch/roll bumps: at rate `bump_rate` (per metre driven) a half-sine bump of amplitude up to
//!   `bump_pitch`/`bump_roll` (rad) and duration `bump_duration` (s).
//! - Lateral drift: a sideways speed `drift·v` (wheel slip, a constant per trial).
//! - Odometry (optional): measured speed `v·(1 + ε_rel) + ε_abs`, Gaussian.
//!
//! Collision: any bumper corner reaches the wall plane.

use rand::{Rng, SeedableRng};

pub use super::scene::CameraPose;
use rand_chacha::ChaCha8Rng;

/// Geometry and disturbance model of the simulated robot.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct VehicleConfig {
    /// Speed lag time constant (s).
    pub lag: f64,
    /// Base acceleration limit (m/s²).
    pub max_accel: f64,
    pub camera_forward: f64,
    pub camera_height: f64,
    /// Bumper ahead of the camera's optical centre (m).
    pub front_offset: f64,
    /// Bumper width (m).
    pub width: f64,
    /// Yaw oscillation amplitude (rad) and frequency (Hz).
    pub yaw_amplitude: f64,
    pub yaw_frequency: f64,
    /// Yaw random walk intensity (rad/√s).
    pub yaw_noise: f64,
    /// Bumps per metre travelled; amplitudes (rad) and duration (s).
    pub bump_rate: f64,
    pub bump_pitch: f64,
    pub bump_roll: f64,
    pub bump_duration: f64,
    /// Lateral drift as a fraction of forward speed.
    pub drift: f64,
    /// Odometry: relative and absolute speed noise (1σ); `None`: no odometry.
    pub odometry: Option<(f64, f64)>,
    /// Yaw of the wall's normal (rad): 0 is fronto-parallel to a robot heading +x; the wall is
    /// the vertical plane through (`wall_x`, 0) with normal (cos, sin, 0).
    pub wall_slant: f64,
    pub substeps: usize,
    /// Motor deadband (m/s): a command of smaller magnitude drives the wheels with no effort
    /// at all (PWM firmware), so the base coasts down to rest under it. 0: none.
    pub deadband: f64,
    /// Static friction as the breakaway command (m/s): a base at rest starts only under a
    /// command at least this large (≥ `deadband` in effect). 0: none.
    pub static_friction: f64,
}

impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            lag: 0.08,
            max_accel: 1.5,
            camera_forward: 0.15,
            camera_height: 0.25,
            front_offset: 0.0,
            width: 0.3,
            yaw_amplitude: 0.5f64.to_radians(),
            yaw_frequency: 0.7,
            yaw_noise: 0.3f64.to_radians(),
            bump_rate: 0.5,
            bump_pitch: 0.4f64.to_radians(),
            bump_roll: 0.4f64.to_radians(),
            bump_duration: 0.15,
            drift: 0.0,
            odometry: None,
            wall_slant: 0.0,
            substeps: 8,
            deadband: 0.0,
            static_friction: 0.0,
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Bump {
    start: f64,
    pitch: f64,
    roll: f64,
}

/// The robot's state and its disturbance generator.
#[derive(Clone, Debug)]
pub struct Vehicle {
    pub cfg: VehicleConfig,
    pub wall_x: f64,
    /// base_link position and heading.
    pub x: f64,
    pub y: f64,
    pub yaw0: f64,
    /// Actual forward speed (m/s).
    pub speed: f64,
    pub t: f64,
    pub distance: f64,
    yaw_walk: f64,
    yaw_phase: f64,
    bump: Option<Bump>,
    next_bump_at: f64,
    pub collided: bool,
    rng: ChaCha8Rng,
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    // Box–Muller.
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl Vehicle {
    /// A robot whose camera is `distance` from the wall, heading `yaw0`, moving at `speed`.
    pub fn new(
        cfg: VehicleConfig,
        distance: f64,
        y: f64,
        yaw0: f64,
        speed: f64,
        seed: u64,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let yaw_phase = rng.random::<f64>() * std::f64::consts::TAU;
        let first_bump = if cfg.bump_rate > 0.0 {
            -rng.random::<f64>().max(1e-12).ln() / cfg.bump_rate
        } else {
            f64::INFINITY
        };
        let wall_x = 0.0;
        // Camera `distance` from the wall (perpendicular) at lateral position y.
        let (c, s) = (cfg.wall_slant.cos(), cfg.wall_slant.sin());
        let x_cam = wall_x - (distance + y * s) / c;
        let x = x_cam - cfg.camera_forward * yaw0.cos();
        Self {
            cfg,
            wall_x,
            x,
            y,
            yaw0,
            speed,
            t: 0.0,
            distance: 0.0,
            yaw_walk: 0.0,
            yaw_phase,
            bump: None,
            next_bump_at: first_bump,
            collided: false,
            rng,
        }
    }

    /// Heading now (rad).
    pub fn yaw(&self) -> f64 {
        self.yaw0
            + self.cfg.yaw_amplitude
                * (std::f64::consts::TAU * self.cfg.yaw_frequency * self.t + self.yaw_phase).sin()
            + self.yaw_walk
    }

    fn attitude(&self) -> (f64, f64) {
        match self.bump {
            Some(b) if self.t - b.start < self.cfg.bump_duration => {
                let s = (std::f64::consts::PI * (self.t - b.start) / self.cfg.bump_duration).sin();
                (b.pitch * s, b.roll * s)
            }
            _ => (0.0, 0.0),
        }
    }

    pub fn camera_pose(&self) -> CameraPose {
        let yaw = self.yaw();
        let (pitch, roll) = self.attitude();
        // The renderer's convention (sim::scene): yaw left-positive about z, pitch nose-down
        // positive about y, roll about the viewing axis.
        CameraPose::new(
            self.x + self.cfg.camera_forward * yaw.cos(),
            self.y + self.cfg.camera_forward * yaw.sin(),
            self.cfg.camera_height,
            yaw,
            pitch,
            roll,
        )
    }

    /// Perpendicular distance of the point (x, y) to the wall plane (m, > 0 in front of it).
    fn wall_distance(&self, x: f64, y: f64) -> f64 {
        let (c, s) = (self.cfg.wall_slant.cos(), self.cfg.wall_slant.sin());
        (self.wall_x - x) * c - y * s
    }

    /// Distance of the camera's optical centre to the wall along the heading (m): the range
    /// whose ratio to the speed is the true time to contact (= the perpendicular distance for
    /// a fronto-parallel wall).
    pub fn camera_distance(&self) -> f64 {
        let p = self.camera_pose().position;
        let cos = (self.yaw() - self.cfg.wall_slant).cos().max(0.05);
        self.wall_distance(p.x, p.y) / cos
    }

    /// Smallest perpendicular distance of the bumper (both corners) to the wall (m); ≤ 0 is a
    /// collision.
    pub fn front_distance(&self) -> f64 {
        let yaw = self.yaw();
        let f = self.cfg.camera_forward + self.cfg.front_offset;
        let (c, s) = (yaw.cos(), yaw.sin());
        let hw = 0.5 * self.cfg.width;
        let (xf, yf) = (self.x + f * c, self.y + f * s);
        let d1 = self.wall_distance(xf - hw * s, yf + hw * c);
        let d2 = self.wall_distance(xf + hw * s, yf - hw * c);
        d1.min(d2)
    }

    /// Distance of the bumper's centre to the wall along the heading (m): what the stand-off
    /// Z = τ·v − camera_front_offset measures.
    pub fn front_range(&self) -> f64 {
        self.camera_distance() - self.cfg.front_offset
    }

    /// Measured forward speed (odometry), if the robot has it.
    pub fn odometry(&mut self) -> Option<f64> {
        let (rel, abs) = self.cfg.odometry?;
        let e1 = gauss(&mut self.rng);
        let e2 = gauss(&mut self.rng);
        Some(self.speed * (1.0 + rel * e1) + abs * e2)
    }

    /// The speed the drive tracks under command `v_cmd`: 0 inside the deadband, and from
    /// rest 0 below the breakaway command.
    fn driven(&self, v_cmd: f64) -> f64 {
        let at_rest = self.speed.abs() < 1e-6;
        let breakaway = self.cfg.static_friction.max(self.cfg.deadband);
        if v_cmd.abs() < self.cfg.deadband || (at_rest && v_cmd.abs() < breakaway) {
            0.0
        } else {
            v_cmd
        }
    }

    /// Advances `dt` seconds under the speed command `v_cmd`.
    pub fn step(&mut self, v_cmd: f64, dt: f64) {
        let n = self.cfg.substeps.max(1);
        let h = dt / n as f64;
        for _ in 0..n {
            let v_cmd = self.driven(v_cmd);
            let want = if self.cfg.lag > 0.0 {
                (v_cmd - self.speed) / self.cfg.lag
            } else {
                (v_cmd - self.speed) / h
            };
            let acc = want.clamp(-self.cfg.max_accel, self.cfg.max_accel);
            let v_new = self.speed + acc * h;
            // No overshoot of the command in one substep.
            let v_new = if (v_new - v_cmd) * (self.speed - v_cmd) < 0.0 {
                v_cmd
            } else {
                v_new
            };
            let v_mean = 0.5 * (self.speed + v_new);
            self.speed = v_new;
            let yaw = self.yaw();
            self.x += v_mean * yaw.cos() * h - self.cfg.drift * v_mean * yaw.sin() * h;
            self.y += v_mean * yaw.sin() * h + self.cfg.drift * v_mean * yaw.cos() * h;
            self.distance += v_mean.abs() * h;
            self.t += h;
            self.yaw_walk += self.cfg.yaw_noise * h.sqrt() * gauss(&mut self.rng);
            while self.distance >= self.next_bump_at {
                let sp = self.rng.random_range(-1.0..=1.0);
                let sr = self.rng.random_range(-1.0..=1.0);
                self.bump = Some(Bump {
                    start: self.t,
                    pitch: self.cfg.bump_pitch * sp,
                    roll: self.cfg.bump_roll * sr,
                });
                self.next_bump_at +=
                    -self.rng.random::<f64>().max(1e-12).ln() / self.cfg.bump_rate.max(1e-12);
            }
            if self.front_distance() <= 0.0 {
                self.collided = true;
                // The bumper is at the wall: the base stops there.
                self.speed = 0.0;
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn calm() -> VehicleConfig {
        VehicleConfig {
            yaw_amplitude: 0.0,
            yaw_noise: 0.0,
            bump_rate: 0.0,
            ..VehicleConfig::default()
        }
    }

    #[test]
    fn deadband_and_static_friction() {
        let cfg = VehicleConfig {
            deadband: 0.08,
            static_friction: 0.1,
            ..calm()
        };
        // From rest: below the breakaway command nothing moves, not even at 0.09 m/s.
        let mut v = Vehicle::new(cfg.clone(), 2.0, 0.0, 0.0, 0.0, 1);
        for _ in 0..30 {
            v.step(0.09, 1.0 / 30.0);
        }
        assert_eq!(v.speed, 0.0);
        // At the breakaway command it starts, and once moving 0.09 m/s is followed.
        for _ in 0..30 {
            v.step(0.1, 1.0 / 30.0);
        }
        assert!((v.speed - 0.1).abs() < 1e-3, "{}", v.speed);
        for _ in 0..30 {
            v.step(0.09, 1.0 / 30.0);
        }
        assert!((v.speed - 0.09).abs() < 1e-3, "{}", v.speed);
        // Inside the deadband the base stops, and stays stopped.
        for _ in 0..60 {
            v.step(0.05, 1.0 / 30.0);
        }
        assert!(v.speed.abs() < 1e-6, "{}", v.speed);
        let x = v.x;
        v.step(0.05, 1.0);
        assert!((v.x - x).abs() < 1e-9, "moved {}", v.x - x);
        // Without a deadband 0.05 m/s moves.
        let mut free = Vehicle::new(calm(), 2.0, 0.0, 0.0, 0.0, 1);
        for _ in 0..30 {
            free.step(0.05, 1.0 / 30.0);
        }
        assert!((free.speed - 0.05).abs() < 1e-3);
    }

    #[test]
    fn lag_and_accel_limit() {
        let mut v = Vehicle::new(calm(), 2.0, 0.0, 0.0, 0.0, 1);
        v.step(0.3, 0.1);
        // Accel-limited at first: at most 1.5 m/s² · 0.1 s.
        assert!(v.speed <= 0.15 + 1e-9 && v.speed > 0.0);
        for _ in 0..50 {
            v.step(0.3, 0.1);
        }
        assert!((v.speed - 0.3).abs() < 1e-3);
        let d0 = v.camera_distance();
        v.step(0.3, 1.0);
        assert!(
            (d0 - v.camera_distance() - 0.3).abs() < 1e-3,
            "straight drive covers v·t"
        );
    }

    #[test]
    fn collision_is_detected_at_the_bumper() {
        let cfg = VehicleConfig {
            front_offset: 0.02,
            ..calm()
        };
        let mut v = Vehicle::new(cfg, 0.1, 0.0, 0.0, 0.2, 2);
        assert!((v.front_distance() - 0.08).abs() < 1e-9);
        for _ in 0..20 {
            v.step(0.2, 0.05);
        }
        assert!(v.collided);
        assert!(v.front_distance().abs() < 0.01);
    }

    #[test]
    fn slanted_wall_ranges_and_corner_clearance() {
        // Wall normal yawed 10°, robot heading +x: the range along the heading is the
        // perpendicular distance / cos 10°, and the nearer bumper corner is closer than the
        // centre by half the width × tan 10°·cos 10° (perpendicular).
        let slant = 10f64.to_radians();
        let cfg = VehicleConfig {
            wall_slant: slant,
            front_offset: 0.0,
            ..calm()
        };
        let v = Vehicle::new(cfg.clone(), 0.5, 0.1, 0.0, 0.0, 4);
        let p = v.camera_pose().position;
        let perp = (v.wall_x - p.x) * slant.cos() - p.y * slant.sin();
        assert!(
            (perp - 0.5).abs() < 1e-9,
            "start distance is perpendicular: {perp}"
        );
        assert!((v.camera_distance() - 0.5 / slant.cos()).abs() < 1e-9);
        assert!((v.front_range() - v.camera_distance()).abs() < 1e-12);
        let hw = 0.5 * cfg.width;
        assert!(
            (v.front_distance() - (0.5 - hw * slant.sin())).abs() < 1e-9,
            "{}",
            v.front_distance()
        );
    }

    #[test]
    fn jitter_changes_heading_and_drift_moves_sideways() {
        let cfg = VehicleConfig {
            drift: 0.05,
            ..VehicleConfig::default()
        };
        let mut v = Vehicle::new(cfg, 3.0, 0.0, 0.0, 0.3, 3);
        let mut yaws = Vec::new();
        for _ in 0..60 {
            v.step(0.3, 1.0 / 30.0);
            yaws.push(v.yaw());
        }
        let spread = yaws.iter().cloned().fold(f64::MIN, f64::max)
            - yaws.iter().cloned().fold(f64::MAX, f64::min);
        assert!(spread > 1e-3, "heading jitter present");
        assert!(v.y > 0.01, "drifted left: {}", v.y);
    }
}
