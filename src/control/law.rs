//! The discrete virtual-dynamics control law (paper eq. 30/31) and the ideal closed-loop model
//! it comes from (eq. 24–27, Theorem 3.1).
//!
//! # Derivation (our sign convention)
//! The paper models the robot as a point mass approaching the wall (eq. 24):
//! `Ż = T_r`, `m·Ṫ_r = F`, with `T_r < 0` on approach, and feeds back the divergence
//! `F = K·(D_ref − D)` (eq. 26), `D = 2·T_r/Z` (eq. 2, paper sign: D < 0 expanding), which gives
//! the closed loop (eq. 27) `Ṫ_r = (K/m)·(D_ref − 2·T_r/Z)`, with `D_ref < 0` (Theorem 3.1).
//!
//! This crate writes `v = −T_r > 0` for the forward speed toward the wall and `D = 2v/Z > 0` for
//! an expanding image (see the crate docs). Substituting `T_r = −v`, `D_paper = −D` and
//! `D_ref,paper = −D_ref` into eq. 27 gives the same law with the same gain sign:
//!
//! ```text
//!   Ż = −v,      v̇ = k·(D_ref − D),   D = 2v/Z,   k = K/m  [m/s],   D_ref > 0  [1/s]      (27')
//! ```
//!
//! A velocity-controlled base cannot take a force, so (Section IV-C) the force drives a
//! *virtual* velocity state that is sent as the speed command. Its Euler discretisation is our
//! reading of eq. 30 (the OCR lost the `+` between `v_{t-1}` and `Δ`, printing
//! "v_t = Δ v_{t-1} + ΔK_p/m (D_ref − D_t)"), together with the kinematics of eq. 31
//! (printed "z_t = Δ v_{t-1}", read `z_t = z_{t-1} − Δ·v_{t-1}`):
//!
//! ```text
//!   v_t = v_{t-1} + Δt·k·(D_ref − D_t)                                                      (30)
//!   Z_t = Z_{t-1} − Δt·v_{t-1}                                                              (31)
//! ```
//!
//! where `Δt` is the interval between the stamps of the two frames that produced `D_t` (never
//! an assumed frame rate) and `D_t` is the latest measured divergence in 1/s.
//!
//! # The paper's numbers in SI
//! The paper gives `Δ·K_p/m = 0.0325` and `D_ref = 0.022`, both "per frame" (divergence of
//! the frame-to-frame displacement field). At the 30 frames/s assumed throughout this crate,
//! `D_ref = 0.022 · 30 = 0.66 1/s`, i.e. a constant time-to-contact `2/D_ref ≈ 3.0 s`.
//! With `D` per frame, `D_frame = Δt·D`, the increment `0.0325·(D_ref − D)_frame` equals
//! `Δt · 0.0325 · (D_ref − D)` in SI, so `k = 0.0325 m/s` if the paper's velocity unit is
//! m/s (or `k = 0.975 m/s` if it is m/frame). Neither the velocity unit nor the frame rate is
//! printed, so the defaults are chosen in the simulator instead (see `Params::gain`).
//!
//! # Limits (beyond the paper)
//! [`Law::step`] applies, in this order: the acceleration/deceleration limits on the change of
//! the state, then the speed limits `[0, max_speed]` (`[−max_speed, max_speed]` when
//! `allow_reverse`). The limited value is the new virtual state (anti-windup: the state never
//! leaves the range the base can follow).

/// Speed and rate limits of the commanded velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// m/s, ≥ 0.
    pub max_speed: f64,
    /// m/s², > 0: largest increase of the speed per second.
    pub max_accel: f64,
    /// m/s², > 0: largest decrease of the speed per second.
    pub max_decel: f64,
    /// Allow negative (reversing) speeds.
    pub allow_reverse: bool,
    /// Least non-zero forward speed of [`Law::step`] (m/s, 0 = off): a positive value below
    /// it is raised to it, and braking below it ([`Law::brake`]) goes to zero (a base with a
    /// motor deadband does not move below it).
    pub min_drive: f64,
}

impl Limits {
    /// No limits at all (the ideal model of Theorem 3.1).
    pub const NONE: Limits = Limits {
        max_speed: f64::INFINITY,
        max_accel: f64::INFINITY,
        max_decel: f64::INFINITY,
        allow_reverse: true,
        min_drive: 0.0,
    };

    /// Limits a step from `v_prev` toward `v_want` over `dt` seconds.
    ///
    /// "Acceleration" means growing |v| in the direction of travel; a change toward (or through)
    /// zero is braking and is limited by `max_decel`.
    pub fn apply(&self, v_prev: f64, v_want: f64, dt: f64) -> f64 {
        let dt = dt.max(0.0);
        let speeding_up = (v_want.abs() > v_prev.abs()) && (v_want * v_prev >= 0.0);
        let rate = if speeding_up {
            self.max_accel
        } else {
            self.max_decel
        };
        let dv_max = rate * dt;
        let mut v = if dv_max.is_finite() {
            v_prev + (v_want - v_prev).clamp(-dv_max, dv_max)
        } else {
            v_want
        };
        let lo = if self.allow_reverse {
            -self.max_speed
        } else {
            0.0
        };
        v = v.clamp(lo, self.max_speed);
        v
    }
}

/// The law of eq. 30 with gain `k` [m/s] and reference divergence `D_ref` [1/s].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Law {
    pub gain: f64,
    pub divergence_ref: f64,
    pub limits: Limits,
}

impl Law {
    /// Eq. 30 without limits: `v_{t-1} + Δt·k·(D_ref − D_t)`.
    pub fn raw_step(&self, v_prev: f64, dt: f64, divergence: f64) -> f64 {
        v_prev + dt * self.gain * (self.divergence_ref - divergence)
    }

    /// Eq. 30 with the rate and speed limits: the next virtual state (= speed command).
    pub fn step(&self, v_prev: f64, dt: f64, divergence: f64) -> f64 {
        self.step_limited(v_prev, dt, divergence).0
    }

    /// [`Law::step`], and whether the limits (or the `min_drive` floor) changed eq. 30's value.
    pub fn step_limited(&self, v_prev: f64, dt: f64, divergence: f64) -> (f64, bool) {
        let raw = self.raw_step(v_prev, dt, divergence);
        let mut v = self.limits.apply(v_prev, raw, dt);
        if v > 0.0 && v < self.limits.min_drive {
            v = self.limits.min_drive;
        }
        (v, (v - raw).abs() > 1e-12 * raw.abs().max(1.0))
    }

    /// Braking without a measurement: toward zero at `max_decel` (straight to zero below
    /// `min_drive`).
    pub fn brake(&self, v_prev: f64, dt: f64) -> f64 {
        let v = self.limits.apply(v_prev, 0.0, dt);
        if v.abs() < self.limits.min_drive {
            0.0
        } else {
            v
        }
    }
}

/// Right-hand side of the ideal closed loop (27') in our convention: `(Ż, v̇)`.
pub fn ideal_rhs(z: f64, v: f64, k: f64, d_ref: f64) -> (f64, f64) {
    (-v, k * (d_ref - 2.0 * v / z))
}

/// One sample of a closed-loop trajectory.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ProfilePoint {
    pub t: f64,
    pub z: f64,
    pub v: f64,
}

/// Integrates the continuous ideal closed loop (27') with classical RK4 at step `h` until
/// `z ≤ z_end`, `t ≥ t_end`, or the state leaves `Z > 0`. Returns samples at least every `h`
/// seconds and every 1 % of Z (first = initial, last = final).
///
/// The step is shortened near the wall (`h ≤ 0.01·Z/|v|` and `h ≤ 0.5·Z/k`, the velocity time
/// constant `Z/2k` of (27') being stiff as Z → 0) so that the 1/Z singularity is resolved; it
/// is only ever an integrator, not a model of the sampled controller.
pub fn integrate_ideal(
    z0: f64,
    v0: f64,
    k: f64,
    d_ref: f64,
    h: f64,
    z_end: f64,
    t_end: f64,
) -> Vec<ProfilePoint> {
    let mut out = vec![ProfilePoint {
        t: 0.0,
        z: z0,
        v: v0,
    }];
    let (mut t, mut z, mut v) = (0.0, z0, v0);
    while t < t_end && z > z_end && z > 0.0 {
        let mut hs = h;
        if v.abs() > 0.0 {
            hs = hs.min(0.01 * z / v.abs());
        }
        if k > 0.0 {
            hs = hs.min(0.5 * z / k);
        }
        hs = hs.max(1e-12);
        let f = |z: f64, v: f64| ideal_rhs(z, v, k, d_ref);
        let (a1, b1) = f(z, v);
        let (a2, b2) = f(z + 0.5 * hs * a1, v + 0.5 * hs * b1);
        let (a3, b3) = f(z + 0.5 * hs * a2, v + 0.5 * hs * b2);
        let (a4, b4) = f(z + hs * a3, v + hs * b3);
        z += hs / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
        v += hs / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
        t += hs;
        let last = out[out.len() - 1];
        if t - last.t >= h || z < 0.99 * last.z || !(z > z_end) {
            out.push(ProfilePoint { t, z, v });
        }
        if !(z.is_finite() && v.is_finite()) {
            break;
        }
    }
    out
}

/// The sampled closed loop of eq. 30/31 as the real system runs it ("integration of (27) in
/// discrete time", the theoretical curve of the paper's Fig. 7).
///
/// At each step `i` (interval `dts(i)`): the robot moves `Z_i = Z_{i-1} − Δt_i·v_{i-1}` (31);
/// the divergence measured over that interval is the exact one of a fronto-parallel wall,
/// `D_i = 2·v_{i-1}/Z_i` (the displacement field between the frames, expressed per second,
/// refers to the distance at the *current* frame); the law updates `v_i` (30) with `limits`.
/// Stops when `Z ≤ z_end`, `Z ≤ 0` (collision), or after `n` steps.
pub fn discrete_profile(
    z0: f64,
    v0: f64,
    law: &Law,
    mut dts: impl FnMut(usize) -> f64,
    n: usize,
    z_end: f64,
) -> Vec<ProfilePoint> {
    let mut out = vec![ProfilePoint {
        t: 0.0,
        z: z0,
        v: v0,
    }];
    let (mut t, mut z, mut v) = (0.0, z0, v0);
    for i in 1..=n {
        let dt = dts(i);
        z -= dt * v;
        t += dt;
        if z <= 0.0 {
            out.push(ProfilePoint { t, z, v });
            break;
        }
        let d = 2.0 * v / z;
        v = law.step(v, dt, d);
        out.push(ProfilePoint { t, z, v });
        if z <= z_end {
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn law(k: f64, d_ref: f64) -> Law {
        Law {
            gain: k,
            divergence_ref: d_ref,
            limits: Limits::NONE,
        }
    }

    #[test]
    fn eq30_increment_sign_and_size() {
        let l = law(0.5, 0.66);
        // No expansion yet: accelerate toward the wall by Δt·k·D_ref.
        assert!((l.raw_step(0.0, 0.1, 0.0) - 0.1 * 0.5 * 0.66).abs() < 1e-12);
        // Expanding faster than the reference: slow down.
        assert!(l.raw_step(0.3, 0.1, 1.0) < 0.3);
        // On the reference: hold.
        assert_eq!(l.raw_step(0.3, 0.1, 0.66), 0.3);
    }

    /// Theorem 3.1 on the ideal model (27'): for several gains, references and initial speeds
    /// (including a receding start), Z stays positive, decreases strictly once the robot moves
    /// toward the wall, v stays bounded and v → 0 as Z → 0, with v/Z → D_ref/2 (eq. 25).
    #[test]
    fn theorem_3_1_ideal_model() {
        for &k in &[0.05, 0.3, 1.0, 5.0] {
            for &d_ref in &[0.2, 0.66, 2.0] {
                for &(z0, v0) in &[(2.0, 0.0), (2.0, 0.3), (0.5, 1.0), (5.0, -0.3), (1.0, -1.0)] {
                    // Integrate to Z = 1e-3·Z0, then on by decades while v is not yet small: with
                    // a weak gain and a fast start, v only falls ≈ 2k per e-fold of Z near the
                    // wall (dv/d(−ln Z) → −2k), so "v → 0" may need Z ≪ 1e-3·Z0.
                    let mut tr = integrate_ideal(z0, v0, k, d_ref, 0.01, 1e-3 * z0, 5000.0);
                    let vmax = tr.iter().map(|p| p.v.abs()).fold(0.0, f64::max);
                    let mut decade = 3;
                    while tr.last().unwrap().v > 1e-2 * vmax && decade < 12 {
                        decade += 1;
                        let p = *tr.last().unwrap();
                        let more = integrate_ideal(
                            p.z,
                            p.v,
                            k,
                            d_ref,
                            0.01,
                            z0 * 10f64.powi(-decade),
                            5000.0,
                        );
                        tr.extend(
                            more.into_iter()
                                .skip(1)
                                .map(|q| ProfilePoint { t: q.t + p.t, ..q }),
                        );
                    }
                    let last = *tr.last().unwrap();
                    let label = format!("k={k} D_ref={d_ref} Z0={z0} v0={v0}: end {last:?}");
                    assert!(last.z <= 1e-3 * z0 * 1.0001, "Z → 0 ({label})");
                    assert!(vmax.is_finite() && vmax < 1e3, "bounded ({label})");
                    let mut approaching = false;
                    for w in tr.windows(2) {
                        assert!(w[1].z > 0.0, "no collision ({label})");
                        if w[0].v > 0.0 {
                            approaching = true;
                        }
                        if approaching {
                            assert!(w[1].v > 0.0, "never turns back once approaching ({label})");
                            assert!(w[1].z < w[0].z, "Z strictly decreasing ({label})");
                        }
                    }
                    assert!(last.v <= 1e-2 * vmax, "v → 0 ({label})");
                    let ratio = last.v / last.z / (d_ref / 2.0);
                    assert!(
                        (ratio - 1.0).abs() < 0.05,
                        "v/Z → D_ref/2: ratio {ratio} ({label})"
                    );
                }
            }
        }
    }

    /// The sampled law (eq. 30/31) with jittered Δt follows the continuous solution and docks
    /// without collision while the discrete pole `1 − 2kΔt/Z` stays in (0, 1).
    #[test]
    fn discrete_law_with_dt_jitter() {
        use rand::{Rng, SeedableRng};
        for (seed, &(k, d_ref, z0, v0)) in [
            (0.3, 0.66, 2.0, 0.0),
            (0.5, 0.66, 3.0, 0.3),
            (1.0, 1.0, 1.5, 0.5),
            (0.1, 0.4, 2.5, 0.2),
        ]
        .iter()
        .enumerate()
        {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed as u64);
            let l = law(k, d_ref);
            // Stop where the pole would reach 0.5: Z = 4kΔt_max.
            let z_end = 4.0 * k * 0.04;
            let tr = discrete_profile(
                z0,
                v0,
                &l,
                |_| rng.random_range(0.025..0.04),
                200_000,
                z_end,
            );
            let last = *tr.last().unwrap();
            assert!(
                last.z > 0.0 && last.z <= z_end,
                "reaches {z_end} without collision: {last:?}"
            );
            for w in tr.windows(2) {
                assert!(w[1].z <= w[0].z + 1e-12);
                assert!(w[1].v >= 0.0);
            }
            // Compare v(Z) with the continuous solution at a few distances.
            let cont = integrate_ideal(z0, v0, k, d_ref, 0.001, z_end, 1e4);
            for frac in [0.5, 0.2] {
                let zq = z0 * frac;
                let vd = tr.iter().find(|p| p.z <= zq).unwrap().v;
                let vc = cont.iter().find(|p| p.z <= zq).unwrap().v;
                assert!(
                    (vd - vc).abs() < 0.1 * vc.max(0.01),
                    "v at Z={zq}: discrete {vd}, continuous {vc}"
                );
            }
        }
    }

    #[test]
    fn limits_rate_speed_and_reverse() {
        let lim = Limits {
            max_speed: 0.5,
            max_accel: 0.5,
            max_decel: 1.0,
            allow_reverse: false,
            min_drive: 0.0,
        };
        assert!(
            (lim.apply(0.0, 10.0, 0.1) - 0.05).abs() < 1e-12,
            "accel limit"
        );
        assert!(
            (lim.apply(0.3, 0.0, 0.1) - 0.2).abs() < 1e-12,
            "decel limit"
        );
        assert_eq!(lim.apply(0.49, 0.6, 1.0), 0.5, "speed limit");
        assert_eq!(lim.apply(0.05, -1.0, 1.0), 0.0, "never reverse");
        let rev = Limits {
            allow_reverse: true,
            ..lim
        };
        assert!(
            (rev.apply(0.05, -1.0, 0.1) - -0.05).abs() < 1e-12,
            "reverse allowed, braking rate"
        );
        assert!(
            (rev.apply(-0.1, -1.0, 0.1) - -0.15).abs() < 1e-12,
            "reverse speeding up uses max_accel"
        );
        assert_eq!(rev.apply(-0.45, -1.0, 1.0), -0.5);
    }

    #[test]
    fn min_drive_floors_the_forward_command_and_braking_goes_to_zero() {
        let law = Law {
            gain: 0.3,
            divergence_ref: 0.66,
            limits: Limits {
                max_speed: 0.5,
                max_accel: 0.5,
                max_decel: 1.0,
                allow_reverse: false,
                min_drive: 0.08,
            },
        };
        let dt = 1.0 / 30.0;
        // From rest the open-loop start jumps to the floor (a deadband base needs it).
        let (v, limited) = law.step_limited(0.0, dt, 0.0);
        assert_eq!(v, 0.08);
        assert!(limited);
        // Slowing near the wall: eq. 30 wants 0.03 m/s, the command stays at the floor.
        let (v, limited) = law.step_limited(0.0301, dt, 0.66 + 0.0001 / (dt * 0.3));
        assert_eq!(v, 0.08);
        assert!(limited);
        // Above the floor eq. 30 is untouched.
        let (v, limited) = law.step_limited(0.2, dt, 0.5);
        assert!((v - law.raw_step(0.2, dt, 0.5)).abs() < 1e-15 && !limited);
        // However hard the law brakes, the command stays at the floor: stopping is the
        // stand-off rule's (and the supervisor's) decision; braking below it commands zero.
        assert_eq!(law.step(0.08, dt, 100.0), 0.08);
        assert_eq!(law.brake(0.1, dt), 0.0);
        assert!((law.brake(0.3, dt) - (0.3 - dt)).abs() < 1e-12);
        // Off (0): the law's small speeds pass.
        let free = Law {
            limits: Limits {
                min_drive: 0.0,
                ..law.limits
            },
            ..law
        };
        assert!((free.step(0.0301, dt, 0.66 + 0.0001 / (dt * 0.3)) - 0.03).abs() < 1e-9);
    }
}
