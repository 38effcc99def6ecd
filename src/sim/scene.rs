//! The simulated world: textured planar rectangles (walls, floor, boxes, corrugated facets),
//! camera poses, and analytic ground truth (distances, τ, FOE, exact flow).
//!
//! # Frames
//! World frame REP-103: x forward (toward the docking wall), y left, z up, metres. The robot's
//! camera body frame has the same axes once rotated by the pose; the camera *optical* frame is
//! x right, y down, z forward: `x_opt = −y_body`, `y_opt = −z_body`, `z_opt = x_body`.
//!
//! # Pose
//! [`CameraPose`] holds the optical centre in world coordinates and Z-Y-X intrinsic Euler
//! angles: `R_world_body = Rz(yaw) · Ry(pitch) · Rx(roll)`. Positive yaw turns the camera to
//! the left, positive pitch tilts it *down* (right-handed about +y), positive roll turns it
//! clockwise as seen from behind (right-handed about +x).
//!
//! # Geometry
//! A [`Surface`] is a plane through `origin` spanned by unit axes `s_axis`, `t_axis`
//! (orthogonal), limited to `s ∈ [s_min, s_max]`, `t ∈ [t_min, t_max]` (infinite bounds allowed);
//! texture coordinates are `(s + tex_offset[0], t + tex_offset[1])` metres. Surfaces are
//! two-sided; a ray takes the nearest hit (smallest positive depth). Anything not hit shows
//! the background.

use std::sync::Arc;

use nalgebra::{Matrix3, Rotation3, Vector3};

use super::texture::Texture;
use crate::camera::Intrinsics;

/// A camera pose in the world (see the module docs for the angle convention).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraPose {
    /// Optical centre in world coordinates (m).
    pub position: Vector3<f64>,
    pub yaw: f64,
    pub pitch: f64,
    pub roll: f64,
}

impl CameraPose {
    pub fn new(x: f64, y: f64, z: f64, yaw: f64, pitch: f64, roll: f64) -> Self {
        Self {
            position: Vector3::new(x, y, z),
            yaw,
            pitch,
            roll,
        }
    }

    /// `R_world_body = Rz(yaw) Ry(pitch) Rx(roll)`.
    pub fn rotation_body(&self) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vector3::z_axis(), self.yaw)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), self.pitch)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), self.roll)
    }

    /// `R_world_optical`: columns are the optical x (right), y (down), z (forward) axes in world
    /// coordinates.
    pub fn rotation_optical(&self) -> Matrix3<f64> {
        self.rotation_body().into_inner() * body_from_optical()
    }

    /// Unit optical axis (viewing direction) in world coordinates.
    pub fn optical_axis(&self) -> Vector3<f64> {
        self.rotation_optical().column(2).into_owned()
    }

    /// A world point in the optical frame.
    pub fn world_to_optical(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation_optical().transpose() * (p - self.position)
    }

    /// Projects a world point to pixels; `None` behind the camera (depth ≤ 1 mm).
    pub fn project(&self, k: &Intrinsics, p: &Vector3<f64>) -> Option<(f64, f64)> {
        let q = self.world_to_optical(p);
        (q.z > 1e-3).then(|| (k.cx + k.fx * q.x / q.z, k.cy + k.fy * q.y / q.z))
    }

    /// World direction (not normalised, optical z component 1) of the ray through pixel (x, y).
    pub fn pixel_ray(&self, k: &Intrinsics, x: f64, y: f64) -> Vector3<f64> {
        self.rotation_optical() * Vector3::new((x - k.cx) / k.fx, (y - k.cy) / k.fy, 1.0)
    }

    /// This pose moved by a (world) offset and extra angles (used for jitter).
    pub fn perturbed(&self, dp: Vector3<f64>, dyaw: f64, dpitch: f64, droll: f64) -> Self {
        Self {
            position: self.position + dp,
            yaw: self.yaw + dyaw,
            pitch: self.pitch + dpitch,
            roll: self.roll + droll,
        }
    }
}

/// `R_body_optical`: optical x = −y_body, optical y = −z_body, optical z = x_body.
pub fn body_from_optical() -> Matrix3<f64> {
    Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
}

/// Camera motion between two poses expressed as constant velocities over `dt`, in the optical
/// frame of the first pose: translational velocity `t` (m/s) and angular velocity `omega`
/// (rad/s, axis-angle of `R0ᵀ R1` divided by dt).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraMotion {
    pub t: Vector3<f64>,
    pub omega: Vector3<f64>,
}

impl CameraMotion {
    pub fn between(p0: &CameraPose, p1: &CameraPose, dt: f64) -> Self {
        let r0 = p0.rotation_optical();
        let r1 = p1.rotation_optical();
        let t = r0.transpose() * (p1.position - p0.position) / dt;
        let rel = Rotation3::from_matrix_unchecked(r0.transpose() * r1);
        let omega = rel.scaled_axis() / dt;
        Self { t, omega }
    }
}

/// A textured planar rectangle (see the module docs).
#[derive(Clone, Debug)]
pub struct Surface {
    pub origin: Vector3<f64>,
    pub s_axis: Vector3<f64>,
    pub t_axis: Vector3<f64>,
    pub s_range: [f64; 2],
    pub t_range: [f64; 2],
    pub texture: Arc<Texture>,
    pub tex_offset: [f64; 2],
    /// Brightness multiplier (cheap lighting: faces of a box differ).
    pub shade: f32,
    /// A label for ground truth and debugging ("wall", "floor", "pallet_front", …).
    pub label: String,
    /// Whether this surface is something to dock against (walls, boxes: true; the floor:
    /// false). Distance and τ ground truth only consider docking targets; rendering, depth and
    /// flow consider every surface.
    pub docking_target: bool,
}

impl Surface {
    /// Unit normal `s × t`.
    pub fn normal(&self) -> Vector3<f64> {
        self.s_axis.cross(&self.t_axis).normalize()
    }

    /// Ray parameter λ of the hit of `o + λ d` (λ > 1e-6), with (s, t); `None` on a miss.
    pub fn intersect(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<(f64, f64, f64)> {
        let n = self.normal();
        let nd = n.dot(d);
        if nd.abs() < 1e-15 {
            return None;
        }
        let lambda = n.dot(&(self.origin - o)) / nd;
        if !(lambda > 1e-6) {
            return None;
        }
        let p = o + d * lambda - self.origin;
        let s = p.dot(&self.s_axis);
        let t = p.dot(&self.t_axis);
        (s >= self.s_range[0]
            && s <= self.s_range[1]
            && t >= self.t_range[0]
            && t <= self.t_range[1])
            .then_some((lambda, s, t))
    }

    /// The four corners (world) when the rectangle is finite.
    pub fn corners(&self) -> Option<[Vector3<f64>; 4]> {
        if !(self
            .s_range
            .iter()
            .chain(&self.t_range)
            .all(|v| v.is_finite()))
        {
            return None;
        }
        let c = |s: f64, t: f64| self.origin + self.s_axis * s + self.t_axis * t;
        Some([
            c(self.s_range[0], self.t_range[0]),
            c(self.s_range[1], self.t_range[0]),
            c(self.s_range[1], self.t_range[1]),
            c(self.s_range[0], self.t_range[1]),
        ])
    }
}

/// A ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter (distance if the direction is a unit vector).
    pub lambda: f64,
    pub surface: usize,
    pub s: f64,
    pub t: f64,
}

/// The world: surfaces plus a background grey (and colour, for RGB output).
#[derive(Clone, Debug)]
pub struct Scene {
    pub surfaces: Vec<Surface>,
    /// Grey of rays that hit nothing (sky), 0..255.
    pub background: f32,
    pub background_rgb: [f32; 3],
}

impl Default for Scene {
    fn default() -> Self {
        Self::new(200.0)
    }
}

impl Scene {
    pub fn new(background: f32) -> Self {
        Self {
            surfaces: Vec::new(),
            background,
            background_rgb: [
                background * 0.85,
                background * 0.95,
                (background * 1.2).min(255.0),
            ],
        }
    }

    pub fn add(&mut self, s: Surface) -> usize {
        self.surfaces.push(s);
        self.surfaces.len() - 1
    }

    /// The upright docking wall: the vertical plane through `(x_wall, 0)` whose normal is
    /// `(cos slant, sin slant, 0)` (slant = yaw of the wall; 0 → fronto-parallel to a robot
    /// heading +x), `width` metres wide centred on y = 0, spanning heights `z_range`.
    /// Texture s runs to the robot's right (−y), t downward (image rows upright).
    pub fn add_wall(
        &mut self,
        x_wall: f64,
        slant: f64,
        width: f64,
        z_range: [f64; 2],
        texture: Arc<Texture>,
    ) -> usize {
        let s_axis = Vector3::new(slant.sin(), -slant.cos(), 0.0);
        self.add(Surface {
            origin: Vector3::new(x_wall, 0.0, z_range[1]),
            s_axis,
            t_axis: Vector3::new(0.0, 0.0, -1.0),
            s_range: [-0.5 * width, 0.5 * width],
            t_range: [0.0, z_range[1] - z_range[0]],
            texture,
            tex_offset: [0.5 * width, 0.0],
            shade: 1.0,
            label: "wall".into(),
            docking_target: true,
        })
    }

    /// The floor: the plane z = 0 (infinite). Texture s along +x, t along +y.
    pub fn add_floor(&mut self, texture: Arc<Texture>, shade: f32) -> usize {
        self.add(Surface {
            origin: Vector3::zeros(),
            s_axis: Vector3::x(),
            t_axis: Vector3::y(),
            s_range: [f64::NEG_INFINITY, f64::INFINITY],
            t_range: [f64::NEG_INFINITY, f64::INFINITY],
            texture,
            tex_offset: [0.0, 0.0],
            shade,
            label: "floor".into(),
            docking_target: false,
        })
    }

    /// An axis-aligned (up to `yaw` about z) box standing on the floor: `centre` = centre of
    /// its footprint (z = bottom), `size` = (depth along x, width along y, height). Adds the
    /// front (−x), back, two sides and the top, each with its own shade (lit from above-front).
    pub fn add_box(
        &mut self,
        centre: Vector3<f64>,
        size: [f64; 3],
        yaw: f64,
        texture: Arc<Texture>,
        label: &str,
    ) {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
        let ex = r * Vector3::x();
        let ey = r * Vector3::y();
        let ez = Vector3::z();
        let [dx, dy, dz] = size;
        let base = centre;
        let face = |o: Vector3<f64>,
                    s: Vector3<f64>,
                    t: Vector3<f64>,
                    ls: f64,
                    lt: f64,
                    shade: f32,
                    name: &str| Surface {
            origin: o,
            s_axis: s,
            t_axis: t,
            s_range: [0.0, ls],
            t_range: [0.0, lt],
            texture: texture.clone(),
            tex_offset: [0.0, 0.0],
            shade,
            label: format!("{label}_{name}"),
            docking_target: true,
        };
        let top = base + ez * dz;
        // Front face (facing −x): s to the right (−y), t down.
        self.add(face(
            top - ex * (dx / 2.0) + ey * (dy / 2.0),
            -ey,
            -ez,
            dy,
            dz,
            1.0,
            "front",
        ));
        self.add(face(
            top + ex * (dx / 2.0) - ey * (dy / 2.0),
            ey,
            -ez,
            dy,
            dz,
            0.6,
            "back",
        ));
        self.add(face(
            top - ex * (dx / 2.0) + ey * (dy / 2.0),
            ex,
            -ez,
            dx,
            dz,
            0.8,
            "left",
        ));
        self.add(face(
            top - ex * (dx / 2.0) - ey * (dy / 2.0),
            ex,
            -ez,
            dx,
            dz,
            0.8,
            "right",
        ));
        self.add(face(
            top - ex * (dx / 2.0) + ey * (dy / 2.0),
            ex,
            -ey,
            dx,
            dy,
            1.15,
            "top",
        ));
    }

    /// A non-flat wall: a vertical sinusoidal corrugation `x(y) = x_wall + amplitude·sin(2π y /
    /// period)` approximated by `facets_per_period` flat vertical strips per period over
    /// `width` metres (centred on y = 0), heights `z_range`. Texture s is the arc length along
    /// the relief (continuous across facets).
    #[allow(clippy::too_many_arguments)]
    pub fn add_corrugated_wall(
        &mut self,
        x_wall: f64,
        amplitude: f64,
        period: f64,
        facets_per_period: usize,
        width: f64,
        z_range: [f64; 2],
        texture: Arc<Texture>,
    ) {
        let n = ((width / period) * facets_per_period.max(2) as f64)
            .ceil()
            .max(1.0) as usize;
        let relief = |y: f64| x_wall + amplitude * (2.0 * std::f64::consts::PI * y / period).sin();
        let mut arc = 0.0;
        for k in 0..n {
            // Strips run from left (+y) to right (−y) like the wall's s axis.
            let y0 = 0.5 * width - width * k as f64 / n as f64;
            let y1 = 0.5 * width - width * (k + 1) as f64 / n as f64;
            let p0 = Vector3::new(relief(y0), y0, z_range[1]);
            let p1 = Vector3::new(relief(y1), y1, z_range[1]);
            let along = p1 - p0;
            let len = along.norm();
            // Shade by facet orientation (light from the camera side, slightly left).
            let s_axis = along / len;
            let normal = s_axis.cross(&Vector3::new(0.0, 0.0, -1.0));
            let light = Vector3::new(-0.8, 0.3, 0.5).normalize();
            let shade = (0.55 + 0.45 * normal.dot(&light).abs()) as f32;
            self.add(Surface {
                origin: p0,
                s_axis,
                t_axis: Vector3::new(0.0, 0.0, -1.0),
                s_range: [0.0, len],
                t_range: [0.0, z_range[1] - z_range[0]],
                texture: texture.clone(),
                tex_offset: [arc, 0.0],
                shade,
                label: "wall".into(),
                docking_target: true,
            });
            arc += len;
        }
    }

    /// Nearest hit of the ray `o + λ d` (all surfaces).
    pub fn cast(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<Hit> {
        self.cast_filtered(o, d, |_| true)
    }

    /// Nearest hit of the ray `o + λ d` among docking targets (the floor ignored).
    pub fn cast_target(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<Hit> {
        self.cast_filtered(o, d, |s| s.docking_target)
    }

    /// Nearest hit among the surfaces accepted by `keep`.
    pub fn cast_filtered(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        keep: impl Fn(&Surface) -> bool,
    ) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        for (i, s) in self.surfaces.iter().enumerate() {
            if !keep(s) {
                continue;
            }
            if let Some((lambda, ss, tt)) = s.intersect(o, d)
                && best.is_none_or(|b| lambda < b.lambda)
            {
                best = Some(Hit {
                    lambda,
                    surface: i,
                    s: ss,
                    t: tt,
                });
            }
        }
        best
    }

    /// Distance (m) from the optical centre to the first docking target (wall, box; not the
    /// floor) along the optical axis.
    pub fn distance_along_optical_axis(&self, pose: &CameraPose) -> Option<f64> {
        self.cast_target(&pose.position, &pose.optical_axis())
            .map(|h| h.lambda)
    }

    /// Distance (m) from the optical centre to the first docking target along a world
    /// direction (e.g. the direction of travel); `None` for a zero direction or a miss.
    pub fn distance_along(&self, pose: &CameraPose, direction: &Vector3<f64>) -> Option<f64> {
        let n = direction.norm();
        if !(n > 1e-12) {
            return None;
        }
        self.cast_target(&pose.position, &(direction / n))
            .map(|h| h.lambda)
    }

    /// Depth (optical z, m) of the scene point seen at pixel (x, y).
    pub fn depth_at(&self, pose: &CameraPose, k: &Intrinsics, x: f64, y: f64) -> Option<f64> {
        self.cast(&pose.position, &pose.pixel_ray(k, x, y))
            .map(|h| h.lambda)
    }

    /// True τ along the optical axis: `τ = Z_axis / (v · ẑ_opt)` with `Z_axis` the distance to
    /// the surface along the optical axis and `v` the world velocity. This is the paper's
    /// eq. 2 quantity `τ = Z/T_r` (our sign: T_r > 0 toward the wall, τ > 0 on approach);
    /// `None` when the axis misses or the axial speed is ~0.
    pub fn tau_optical_axis(&self, pose: &CameraPose, velocity: &Vector3<f64>) -> Option<f64> {
        let z = self.distance_along_optical_axis(pose)?;
        let vz = velocity.dot(&pose.optical_axis());
        (vz.abs() > 1e-12).then(|| z / vz)
    }

    /// True time to contact along the direction of travel: distance along `v` / |v| (for a
    /// plane this equals `h / (n·v)`, h = perpendicular distance); `None` if nothing is hit.
    pub fn tau_travel(&self, pose: &CameraPose, velocity: &Vector3<f64>) -> Option<f64> {
        let speed = velocity.norm();
        self.distance_along(pose, velocity).map(|d| d / speed)
    }

    /// Instantaneous image velocity (px/s) at pixel (x, y) for camera motion `m` (optical frame,
    /// t forward positive): with normalised X = (x−cx)/fx, Y = (y−cy)/fy and depth Z,
    /// ```text
    /// u = fx [ (X t_z − t_x)/Z + ω_x X Y − ω_y (1 + X²) + ω_z Y ]          (eq. 7)
    /// v = fy [ (Y t_z − t_y)/Z + ω_x (1 + Y²) − ω_y X Y − ω_z X ]          (eq. 8)
    /// ```
    /// (the paper's eqs. 7–8 with T_c = (t_x, t_y, t_z), T_r read as forward speed; a static
    /// point moves as Ṗ = −t − ω × P in the camera frame). `None` where the ray misses.
    pub fn image_velocity(
        &self,
        pose: &CameraPose,
        k: &Intrinsics,
        m: &CameraMotion,
        x: f64,
        y: f64,
    ) -> Option<(f64, f64)> {
        let z = self.depth_at(pose, k, x, y)?;
        let (xn, yn) = k.normalise(x, y);
        let (t, w) = (m.t, m.omega);
        let u = k.fx * ((xn * t.z - t.x) / z + w.x * xn * yn - w.y * (1.0 + xn * xn) + w.z * yn);
        let v = k.fy * ((yn * t.z - t.y) / z + w.x * (1.0 + yn * yn) - w.y * xn * yn - w.z * xn);
        Some((u, v))
    }

    /// Exact frame-to-frame displacement (px) of the scene point seen at pixel (x, y) from pose
    /// `p0` to pose `p1` (ray cast at p0, reprojected at p1) — the flow Lucas–Kanade should
    /// measure. `None` on a miss or when the point leaves the front of the camera.
    pub fn displacement(
        &self,
        p0: &CameraPose,
        p1: &CameraPose,
        k: &Intrinsics,
        x: f64,
        y: f64,
    ) -> Option<(f64, f64)> {
        let d = p0.pixel_ray(k, x, y);
        let h = self.cast(&p0.position, &d)?;
        let pw = p0.position + d * h.lambda;
        let (x1, y1) = p1.project(k, &pw)?;
        Some((x1 - x, y1 - y))
    }

    /// True FOE (pixels) of the instantaneous motion `m`: the image point where the flow of
    /// eqs. 7–8 vanishes. Pure translation (ω = 0): the projection of the translation direction,
    /// `(cx + fx t_x/t_z, cy + fy t_y/t_z)`. With rotation the zero depends on depth; it is
    /// found by Newton iteration (finite-difference Jacobian, scene depth by ray casting)
    /// started at the translational FOE. `None` when t_z ≈ 0, the iteration does not converge
    /// to |flow| < 1e-6 px/s, or the zero lies outside a 3-image-wide margin.
    pub fn foe(&self, pose: &CameraPose, k: &Intrinsics, m: &CameraMotion) -> Option<(f64, f64)> {
        if m.t.z.abs() < 1e-12 {
            return None;
        }
        let x0 = (k.cx + k.fx * m.t.x / m.t.z, k.cy + k.fy * m.t.y / m.t.z);
        if m.omega.norm() < 1e-15 {
            return Some(x0);
        }
        newton_zero(x0, k, |x, y| self.image_velocity(pose, k, m, x, y))
    }

    /// True FOE of the discrete motion from `p0` to `p1`: the pixel of frame 0 whose exact
    /// displacement into frame 1 is zero (Newton on [`Scene::displacement`], started at the
    /// projection of the translation direction). This is what the estimator sees for the pair.
    pub fn foe_between(
        &self,
        p0: &CameraPose,
        p1: &CameraPose,
        k: &Intrinsics,
    ) -> Option<(f64, f64)> {
        let m = CameraMotion::between(p0, p1, 1.0);
        if m.t.z.abs() < 1e-12 {
            return None;
        }
        let x0 = (k.cx + k.fx * m.t.x / m.t.z, k.cy + k.fy * m.t.y / m.t.z);
        newton_zero(x0, k, |x, y| self.displacement(p0, p1, k, x, y))
    }
}

/// Newton iteration for f(x, y) = 0 with a central-difference Jacobian.
fn newton_zero(
    start: (f64, f64),
    k: &Intrinsics,
    f: impl Fn(f64, f64) -> Option<(f64, f64)>,
) -> Option<(f64, f64)> {
    let (mut x, mut y) = start;
    let lim_x = 3.0 * k.width as f64;
    let lim_y = 3.0 * k.height as f64;
    let h = 0.5;
    for _ in 0..50 {
        let (u, v) = f(x, y)?;
        if u.hypot(v) < 1e-6 {
            return Some((x, y));
        }
        let (ux1, vx1) = f(x + h, y)?;
        let (ux0, vx0) = f(x - h, y)?;
        let (uy1, vy1) = f(x, y + h)?;
        let (uy0, vy0) = f(x, y - h)?;
        let (a, b) = ((ux1 - ux0) / (2.0 * h), (uy1 - uy0) / (2.0 * h));
        let (c, d) = ((vx1 - vx0) / (2.0 * h), (vy1 - vy0) / (2.0 * h));
        let det = a * d - b * c;
        if det.abs() < 1e-300 || !det.is_finite() {
            return None;
        }
        let dx = (d * u - b * v) / det;
        let dy = (-c * u + a * v) / det;
        x -= dx;
        y -= dy;
        if !(x.is_finite() && y.is_finite()) || (x - k.cx).abs() > lim_x || (y - k.cy).abs() > lim_y
        {
            return None;
        }
        if dx.hypot(dy) < 1e-9 {
            let (u, v) = f(x, y)?;
            return (u.hypot(v) < 1e-3).then_some((x, y));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::texture::{ProceduralKind, ProceduralSpec};

    fn tex() -> Arc<Texture> {
        Arc::new(Texture::procedural(&ProceduralSpec::new(
            ProceduralKind::FineNoise,
            1.0,
            32,
            1,
        )))
    }

    fn k() -> Intrinsics {
        Intrinsics {
            width: 320,
            height: 240,
            fx: 300.0,
            fy: 300.0,
            cx: 159.5,
            cy: 119.5,
            distortion: crate::camera::Distortion::None,
        }
    }

    #[test]
    fn optical_frame_follows_rep103() {
        let p = CameraPose::new(0.0, 0.0, 1.0, 0.0, 0.0, 0.0);
        let r = p.rotation_optical();
        assert!((r.column(0) - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12); // x right = −y
        assert!((r.column(1) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12); // y down = −z
        assert!((r.column(2) - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12); // z forward = x
        // Pitch > 0 looks down, yaw > 0 looks left.
        assert!(
            CameraPose::new(0.0, 0.0, 1.0, 0.0, 0.2, 0.0)
                .optical_axis()
                .z
                < 0.0
        );
        assert!(
            CameraPose::new(0.0, 0.0, 1.0, 0.2, 0.0, 0.0)
                .optical_axis()
                .y
                > 0.0
        );
        // A point up-left of the axis projects up-left of the principal point.
        let (x, y) = p.project(&k(), &Vector3::new(2.0, 0.1, 1.1)).unwrap();
        assert!(x < 159.5 && y < 119.5);
    }

    #[test]
    fn distances_and_tau_of_a_slanted_wall() {
        let mut s = Scene::default();
        let slant = 0.3f64;
        s.add_wall(5.0, slant, 20.0, [-5.0, 5.0], tex());
        let p = CameraPose::new(1.0, 0.0, 1.0, 0.0, 0.0, 0.0);
        // Along +x the wall plane n·(P − (5,0,0)) = 0 with n = (cos, sin, 0): P = (5, 0, z).
        assert!((s.distance_along_optical_axis(&p).unwrap() - 4.0).abs() < 1e-9);
        let v = Vector3::new(0.5, 0.0, 0.0);
        assert!((s.tau_optical_axis(&p, &v).unwrap() - 8.0).abs() < 1e-9);
        // Perpendicular distance h = 4 cos(slant); τ_travel = h / (n·v).
        let tt = s.tau_travel(&p, &v).unwrap();
        assert!((tt - 4.0 * slant.cos() / (0.5 * slant.cos())).abs() < 1e-9);
        assert!(
            s.distance_along(&p, &Vector3::new(-1.0, 0.0, 0.0))
                .is_none()
        );
    }

    #[test]
    fn foe_pure_translation_and_rotation() {
        let mut s = Scene::default();
        s.add_wall(4.0, 0.0, 40.0, [-10.0, 10.0], tex());
        let p = CameraPose::new(0.0, 0.0, 1.0, 0.0, 0.0, 0.0);
        let kk = k();
        let m = CameraMotion {
            t: Vector3::new(0.1, -0.05, 1.0),
            omega: Vector3::zeros(),
        };
        let (fx, fy) = s.foe(&p, &kk, &m).unwrap();
        assert!((fx - (159.5 + 30.0)).abs() < 1e-9 && (fy - (119.5 - 15.0)).abs() < 1e-9);
        // Fronto-parallel wall, forward speed T, yaw rate ω_y: eq. 22 with k = x' px:
        // T x'/Z = ω_y (fx + x'²/fx) ⇒ solve for x' and compare.
        let w = 0.05;
        let m = CameraMotion {
            t: Vector3::new(0.0, 0.0, 1.0),
            omega: Vector3::new(0.0, w, 0.0),
        };
        let (fx_, fy_) = s.foe(&p, &kk, &m).unwrap();
        let xp = fx_ - kk.cx;
        let z = 4.0; // depth of a fronto-parallel wall is constant
        assert!(
            (1.0 * xp / z - w * (kk.fx + xp * xp / kk.fx)).abs() < 1e-6,
            "x' = {xp}"
        );
        assert!((fy_ - kk.cy).abs() < 1e-6);
        let (u, v) = s.image_velocity(&p, &kk, &m, fx_, fy_).unwrap();
        assert!(u.hypot(v) < 1e-5);
    }

    #[test]
    fn displacement_matches_velocity_for_small_steps_and_foe_between() {
        let mut s = Scene::default();
        s.add_wall(4.0, 0.2, 40.0, [-10.0, 10.0], tex());
        let kk = k();
        let p0 = CameraPose::new(0.0, 0.0, 1.0, 0.0, 0.0, 0.0);
        let dt = 1e-4;
        let p1 = CameraPose::new(1.0 * dt, 0.0, 1.0, 0.02 * dt, 0.01 * dt, 0.0);
        let m = CameraMotion::between(&p0, &p1, dt);
        for &(x, y) in &[(30.0, 40.0), (200.0, 100.0), (300.0, 220.0)] {
            let (du, dv) = s.displacement(&p0, &p1, &kk, x, y).unwrap();
            let (u, v) = s.image_velocity(&p0, &kk, &m, x, y).unwrap();
            assert!((du / dt - u).abs() < 1e-3 * (1.0 + u.abs()), "{du} {u}");
            assert!((dv / dt - v).abs() < 1e-3 * (1.0 + v.abs()), "{dv} {v}");
        }
        let (a, b) = s.foe_between(&p0, &p1, &kk).unwrap();
        let (c, d) = s.foe(&p0, &kk, &m).unwrap();
        assert!(
            (a - c).abs() < 0.05 && (b - d).abs() < 0.05,
            "{a},{b} vs {c},{d}"
        );
    }

    #[test]
    fn boxes_and_corrugation_occlude_by_nearest_hit() {
        let mut s = Scene::default();
        s.add_wall(5.0, 0.0, 20.0, [0.0, 3.0], tex());
        s.add_box(
            Vector3::new(4.0, 0.0, 0.0),
            [0.8, 1.2, 1.0],
            0.0,
            tex(),
            "pallet",
        );
        s.add_floor(tex(), 1.0);
        let p = CameraPose::new(0.0, 0.0, 0.5, 0.0, 0.0, 0.0);
        assert!((s.distance_along_optical_axis(&p).unwrap() - 3.6).abs() < 1e-9);
        let up = CameraPose::new(0.0, 0.0, 1.5, 0.0, 0.0, 0.0);
        assert!((s.distance_along_optical_axis(&up).unwrap() - 5.0).abs() < 1e-9);
        let down = CameraPose::new(0.0, 0.0, 1.5, 0.0, 0.5, 0.0);
        let h = s.cast(&down.position, &down.optical_axis()).unwrap();
        assert_eq!(s.surfaces[h.surface].label, "floor");
        // Ground truth distance ignores the floor: along the axis to the box's front plane?
        // The axis dips below the box bottom before x = 3.6, so the target is missed entirely.
        assert!(s.distance_along_optical_axis(&down).is_none());
        let slight = CameraPose::new(0.0, 0.0, 0.5, 0.0, 0.05, 0.0);
        let h = s.cast(&slight.position, &slight.optical_axis()).unwrap();
        assert_eq!(s.surfaces[h.surface].label, "pallet_front");

        let mut c = Scene::default();
        c.add_corrugated_wall(5.0, 0.1, 0.5, 8, 10.0, [0.0, 3.0], tex());
        let p = CameraPose::new(0.0, 0.0, 1.0, 0.0, 0.0, 0.0);
        let d = c.distance_along_optical_axis(&p).unwrap();
        assert!((d - 5.0).abs() < 1e-6, "sin(0) = 0 → x = 5: {d}");
        let side = CameraPose::new(0.0, -0.125, 1.0, 0.0, 0.0, 0.0); // trough: sin = −1
        let d = c.distance_along_optical_axis(&side).unwrap();
        assert!((d - 4.9).abs() < 0.01, "{d}");
    }
}
