//! Pyramidal iterative Lucas–Kanade optical flow on a regular grid and in dense patches.
//!
//! # The maths
//! For a point `p` of the previous frame `I` and a window `W` of `n×n` pixels (`n` odd), LK
//! seeks the displacement `d` that minimises `ε(d) = Σ_{w∈W} (J(p+w+d) − I(p+w))²`, `J` the
//! current frame. Linearising about the current estimate `d_k` with the gradient of the
//! *previous* frame `g = ∇I(p+w)` (the inverse-compositional / Bouguet form, so `g` and the
//! tensor below are fixed during the iterations) gives the normal equations
//!
//! ```text
//!   G · Δ = −b,   G = Σ_w [gx²  gx·gy; gx·gy  gy²],   b = Σ_w e(w)·[gx; gy],
//!   e(w) = J(p + w + d_k) − I(p + w),                d_{k+1} = d_k + Δ,
//! ```
//!
//! iterated until `|Δ| < lk.epsilon` (or an oscillation `|Δ_k + Δ_{k−1}| < ε` is detected, when
//! the midpoint is taken) for at most `lk.max_iterations` steps. `J` is read by bilinear
//! interpolation. Over a Gaussian pyramid of `L` levels (see [`super::pyramid`]), the search
//! starts at the coarsest level with `d = 0` (or a guess scaled by `2^{−(L−1)}`), and each level's
//! result initialises the next finer one: `d_{L−1} = 2·d_L`, so displacements of up to
//! ≈ `r·2^{L−1}` px (r = window half-width) are recovered.
//!
//! **Eigenvalue test.** A window is trackable when the smaller eigenvalue of `G` divided by the
//! window area, `λ_min(G)/n² = (G11 + G22 − √((G11 − G22)² + 4·G12²)) / (2n²)`, is at least
//! `lk.min_eigenvalue`. Gradients are in grey levels/px on the 0..255 scale, so this is
//! OpenCV's `minEigThreshold` normalisation (OpenCV's default is 1e-4; it is a mean squared
//! gradient in (grey level/px)², independent of the window size). The test is applied at every
//! level; failing at a coarse level only skips that level (`d` is propagated), failing at full
//! resolution invalidates the vector.
//!
//! # Validity ([`FlowStatus`])
//! A vector is valid only when: its full-resolution window passes the eigenvalue test
//! (`LowEigenvalue`), it never left the padded image and ends inside the image (`OutOfImage`),
//! the iteration converged or its last step is below `10·ε` (`NotConverged`), everything is
//! finite (`NonFinite`), and the mean absolute residual `Σ|e|` after the last iteration,
//! over the window's central block `|x − x_k|, |y − y_k| ≤ ⌊r/2⌋` (7 × 7 pixels of the
//! default window; see [`grid::residual_span`]), is at most `lk.max_residual` grey
//! levels (`LargeResidual`). Invalid vectors carry `valid =
//! false` in the [`FlowField`] (their u, v are not to be used).
//!
//! # Two solvers, same equations
//! [`LucasKanade::grid_flow`] uses the grid solver of [`grid`]. The windows of a grid
//! with step 5 and window 15 overlap 9×, so it forms `G` (and the template term `Σ g·I`, since
//! `b = Σ g·J(p+w+d) − Σ g·I(p+w)`) for all grid points at once from column sums of
//! `gx², gx·gy, gy², gx·I, gy·I` with prefix sums along x (or, when the window is a whole
//! number of grid steps, as sums of row and column blocks one step wide, each formed once); each
//! Gauss–Newton step then reads only the current frame's window (one bilinear weight set per
//! window) and the template gradients, vectorised (AVX-512 or AVX2, chosen at run time). Grid
//! points sit on whole pixels at every level (coarse levels use a grid spaced at the window
//! half-width, in that level's pixels), and each finer level starts from the bilinear
//! interpolation of `2·d` of the coarser grid. [`LucasKanade::reference_grid_flow`] is the plain per-point tracker
//! ([`reference::track_point`], as OpenCV's `calcOpticalFlowPyrLK`: template interpolated
//! at `p/2^L`, each point's own coarse-to-fine chain), kept as the reference the fast solver is
//! tested against (median difference ~0.005 px on a looming wall).
//!
//! (A first version warped the current frame once per iteration by the displacement field
//! interpolated between grid estimates and box-summed `e·g`; it was abandoned: each point then
//! sees its own error only through the bilinear hat of the interpolation, ~1/9 of its window,
//! so grid-scale errors decay by only ~8/9 per iteration.)
//!
//! # Buffers
//! [`LucasKanade::push`] builds the new frame's pyramid and gradients into the buffers of the
//! frame before last (a swap), so in steady state (same image size and parameters) no call
//! allocates.

pub mod calibrate;
pub mod grid;
mod lanes;
pub mod reference;
mod tensors;

use crate::vision::flow::FlowField;
use crate::vision::image::GreyImage;
use crate::vision::pyramid::Pyramid;
pub use grid::Kernel;
use grid::{Grid, GridSolver, MAX_LANES};
use reference::RefScratch;

/// The block of a window of radius `r` over which the residual is taken: its central
/// `rn = 2⌊r/2⌋ + 1` columns and rows (offsets `|x − x_k|, |y − y_k| ≤ ⌊r/2⌋`; 7 × 7 of the
/// default 15 × 15), from window column and row `rx = r − ⌊r/2⌋`. As a test for gross
/// mismatch (the only use of `lk.max_residual`) the mean over the central block does what the
/// mean over the whole window does, in under a quarter of the pass (measured: the same flow
/// error and τ errors, see the README).
pub fn residual_span(r: usize) -> (usize, usize) {
    let h = r / 2;
    (r - h, 2 * h + 1)
}

/// Parameters of the Lucas–Kanade tracker (ROS group `lk.*`).
#[derive(Clone, Debug, PartialEq)]
pub struct LkParams {
    /// Grid spacing of [`LucasKanade::grid_flow`], px (≥ 1).
    pub grid_step: usize,
    /// Most points of that grid (0: no bound): a larger image gets a coarser step
    /// ([`LkParams::grid_step_for`]).
    pub max_grid_points: usize,
    /// Window side n (odd; an even value is treated as n+1), px.
    pub window: usize,
    /// Pyramid levels including full resolution (≥ 1).
    pub levels: usize,
    /// Iteration limit per level.
    pub max_iterations: usize,
    /// Stop when the update is shorter than this, px.
    pub epsilon: f32,
    /// Minimum of λ_min(G)/n², (grey level/px)² (see the module doc).
    pub min_eigenvalue: f32,
    /// Spacing of dense patch flow at `patch.reference_width` (see
    /// `PatchConfig::sample_step`), px.
    pub patch_step: usize,
    /// Largest mean absolute residual of a valid vector over the window's central block
    /// ([`grid::residual_span`]), grey levels.
    pub max_residual: f32,
    /// Instruction-set tier of the grid solver and of this tracker's pyramids (`lk.kernel`;
    /// `Auto`: the process-wide choice, see [`super::simd`]).
    pub kernel: Kernel,
    /// Threads of the grid solver (`lk.threads`, ≥ 1): each level's grid rows in that many
    /// bands, for latency on multi-core computers; the flow is the same to the bit.
    pub threads: usize,
}

impl Default for LkParams {
    fn default() -> Self {
        Self {
            grid_step: 5,
            max_grid_points: 12_800,
            window: 15,
            levels: 3,
            max_iterations: 10,
            epsilon: 0.01,
            min_eigenvalue: 1e-3,
            patch_step: 2,
            max_residual: 20.0,
            kernel: Kernel::Auto,
            threads: 1,
        }
    }
}

impl LkParams {
    /// Clamps every field into a workable range (odd window ≥ 3, at least one level/iteration,
    /// positive finite thresholds).
    pub fn sanitised(mut self) -> Self {
        self.grid_step = self.grid_step.max(1);
        self.window = (self.window.max(3)) | 1;
        self.levels = self.levels.clamp(1, 10);
        self.max_iterations = self.max_iterations.clamp(1, 1000);
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            self.epsilon = 0.01;
        }
        if !(self.min_eigenvalue.is_finite() && self.min_eigenvalue >= 0.0) {
            self.min_eigenvalue = 1e-3;
        }
        self.patch_step = self.patch_step.max(1);
        self.threads = self.threads.clamp(1, 64);
        if !(self.max_residual.is_finite() && self.max_residual > 0.0) {
            self.max_residual = 255.0;
        }
        self
    }

    /// The grid step on a `w×h` image: the smallest step ≥ `grid_step` whose grid
    /// ([`Grid::covering`]) has at most `max_grid_points` points (`grid_step` when the bound is
    /// 0 or already met).
    pub fn grid_step_for(&self, w: usize, h: usize) -> usize {
        let mut step = self.grid_step.max(1);
        if self.max_grid_points == 0 {
            return step;
        }
        while Grid::covering(w, h, step).len() > self.max_grid_points && step < w.max(h) {
            step += 1;
        }
        step
    }

    /// These parameters with the grid step of a `w×h` image ([`LkParams::grid_step_for`]).
    pub fn for_image(&self, w: usize, h: usize) -> Self {
        Self {
            grid_step: self.grid_step_for(w, h),
            ..self.clone()
        }
    }

    /// Window half-width r (n = 2r + 1).
    pub fn radius(&self) -> usize {
        self.window / 2
    }

    /// Border of the padded pyramid levels.
    pub(crate) fn border(&self) -> usize {
        self.radius() + MAX_LANES + 2
    }

    /// A vector whose last update is at least this long after `max_iterations` is `NotConverged`.
    pub fn non_convergence_step(&self) -> f32 {
        10.0 * self.epsilon
    }
}

/// Why a flow vector is (in)valid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
#[repr(u8)]
pub enum FlowStatus {
    Valid,
    /// λ_min(G)/n² below `lk.min_eigenvalue` (textureless or aperture problem), or not computed.
    #[default]
    LowEigenvalue,
    /// Left the padded image during the search, or ends outside the image.
    OutOfImage,
    /// No convergence within `lk.max_iterations`.
    NotConverged,
    /// NaN or infinity in the solution.
    NonFinite,
    /// Mean absolute residual above `lk.max_residual`.
    LargeResidual,
}

/// Pyramidal Lucas–Kanade between the last two pushed frames.
#[derive(Debug)]
pub struct LucasKanade {
    params: LkParams,
    prev: Pyramid,
    cur: Pyramid,
    /// Frames pushed since the last reset/size change (saturating at 2).
    frames: u8,
    /// The last grid flow of the current pair (initialises [`LucasKanade::region_flow`]).
    last_grid: FlowField,
    have_grid: bool,
    status: Vec<FlowStatus>,
    residual: Vec<f32>,
    region_status: Vec<FlowStatus>,
    region_residual: Vec<f32>,
    solver: GridSolver,
    scratch: RefScratch,
}

impl LucasKanade {
    pub fn new(p: LkParams) -> Self {
        let mut solver = GridSolver::with_kernel(p.kernel);
        solver.threads = p.threads.max(1);
        Self {
            solver,
            params: p.sanitised(),
            prev: Pyramid::new(),
            cur: Pyramid::new(),
            frames: 0,
            last_grid: FlowField::default(),
            have_grid: false,
            status: Vec::new(),
            residual: Vec::new(),
            region_status: Vec::new(),
            region_residual: Vec::new(),
            scratch: RefScratch::default(),
        }
    }

    /// Chooses the tier of the grid solver's point kernel and of the pyramids (default
    /// [`Kernel::Auto`]: the process-wide choice, measured fastest unless forced; see
    /// [`super::simd`]); for benchmarks and for testing every kernel on one machine.
    pub fn set_kernel(&mut self, k: Kernel) {
        self.params.kernel = k;
        self.solver.kernel = k;
    }

    /// The point kernel that runs on this CPU (the pyramids take the AVX2 path for `Avx2` and
    /// `Avx512`).
    pub fn kernel(&self) -> Kernel {
        self.solver.kernel.resolve()
    }

    pub fn params(&self) -> &LkParams {
        &self.params
    }

    /// New parameters; a change of pyramid depth or window restarts the frame pair.
    pub fn set_params(&mut self, p: LkParams) {
        let p = p.sanitised();
        if p.levels != self.params.levels || p.window != self.params.window {
            self.reset();
        }
        self.have_grid = false;
        self.solver.kernel = p.kernel;
        self.solver.threads = p.threads;
        self.params = p;
    }

    /// Adds a frame: builds its pyramid and gradients; the previous current frame becomes the
    /// previous frame (buffers swapped, not reallocated). An empty image or a change of size
    /// restarts the pair.
    pub fn push(&mut self, img: &GreyImage) {
        std::mem::swap(&mut self.prev, &mut self.cur);
        if img.width == 0 || img.height == 0 || img.data.len() != img.width * img.height {
            self.frames = 0;
            self.have_grid = false;
            return;
        }
        let same_size = self
            .prev
            .levels()
            .first()
            .is_some_and(|l| l.img.width == img.width && l.img.height == img.height);
        let p = &self.params;
        let k = self.solver.kernel;
        self.cur
            .build_for(k, img, p.levels, p.border(), p.window.max(8));
        self.frames = if same_size && self.frames >= 1 { 2 } else { 1 };
        self.have_grid = false;
    }

    /// True when two frames of the same size are available.
    pub fn has_pair(&self) -> bool {
        self.frames >= 2
    }

    /// Forgets the frames (the next push starts a new pair).
    pub fn reset(&mut self) {
        self.frames = 0;
        self.have_grid = false;
    }

    /// Size (width, height) of the current frame, if any.
    pub fn frame_size(&self) -> Option<(usize, usize)> {
        if self.frames == 0 {
            return None;
        }
        self.cur
            .levels()
            .first()
            .map(|l| (l.img.width, l.img.height))
    }

    /// Status of every vector of the last [`LucasKanade::grid_flow`] (same order as the field).
    pub fn grid_status(&self) -> &[FlowStatus] {
        &self.status
    }

    /// Status of every vector of the last [`LucasKanade::region_flow`].
    pub fn region_status(&self) -> &[FlowStatus] {
        &self.region_status
    }

    /// Flow on a grid over the whole image (positions in the previous frame, step
    /// [`LkParams::grid_step_for`] the image), displacement prev → cur, by the shared-window solver. Without a frame
    /// pair the field is empty.
    pub fn grid_flow(&mut self, out: &mut FlowField) {
        if self.compute_grid() {
            copy_field(out, &self.last_grid);
        } else {
            out.reset(0, 0, 0.0, 0.0, self.params.grid_step as f32);
        }
    }

    /// Computes the grid flow into `self.last_grid`; false without a frame pair.
    fn compute_grid(&mut self) -> bool {
        self.have_grid = false;
        if !self.has_pair() {
            self.status.clear();
            self.residual.clear();
            return false;
        }
        let (w, h) = self.frame_size().unwrap_or((0, 0));
        let p = self.params.for_image(w, h);
        self.solver.grid_flow(
            &self.prev,
            &self.cur,
            &p,
            &mut self.last_grid,
            &mut self.status,
            &mut self.residual,
        );
        self.have_grid = true;
        true
    }

    /// The same grid as [`LucasKanade::grid_flow`], tracked point by point by the reference
    /// tracker (slow; for tests and benchmarks).
    pub fn reference_grid_flow(&mut self, out: &mut FlowField) {
        self.status.clear();
        self.residual.clear();
        self.have_grid = false;
        let (w, h) = match self.frame_size() {
            Some(s) if self.has_pair() => s,
            _ => {
                out.reset(0, 0, 0.0, 0.0, self.params.grid_step as f32);
                return;
            }
        };
        let g = Grid::covering(w, h, self.params.grid_step_for(w, h));
        let f = &mut self.last_grid;
        f.reset(g.cols, g.rows, g.x0 as f32, g.y0 as f32, g.step as f32);
        for j in 0..g.rows {
            for i in 0..g.cols {
                let (x, y) = f.position(i, j);
                let t = reference::track_point(
                    &self.prev,
                    &self.cur,
                    x,
                    y,
                    (0.0, 0.0),
                    &self.params,
                    &mut self.scratch,
                );
                let k = f.index(i, j);
                f.u[k] = t.u;
                f.v[k] = t.v;
                f.valid[k] = t.status == FlowStatus::Valid;
                self.status.push(t.status);
                self.residual.push(t.residual);
            }
        }
        self.have_grid = true;
        copy_field(out, &self.last_grid);
    }

    /// Dense flow at full resolution in the rectangle `[x0, x1] × [y0, y1]` (previous-frame
    /// positions, clipped to the image) on a grid of spacing `step` (rounded to a whole pixel,
    /// ≥ 1) starting at `(⌈x0⌉, ⌈y0⌉)`. Each vector starts from the last grid flow interpolated
    /// at its position (computed first if this pair has none) and is refined at full resolution
    /// only. An empty or non-finite rectangle gives an empty field.
    pub fn region_flow(
        &mut self,
        x0: f32,
        y0: f32,
        x1: f32,
        y1: f32,
        step: f32,
        out: &mut FlowField,
    ) {
        self.region_status.clear();
        let step_px = if step.is_finite() {
            step.round().clamp(1.0, 1e6) as usize
        } else {
            1
        };
        let Some((w, h)) = self.frame_size().filter(|_| self.has_pair()) else {
            out.reset(0, 0, 0.0, 0.0, step_px as f32);
            return;
        };
        let Some(grid) = Grid::in_rect(w, h, x0, y0, x1, y1, step_px) else {
            out.reset(0, 0, 0.0, 0.0, step_px as f32);
            return;
        };
        if !self.have_grid && !self.compute_grid() {
            out.reset(0, 0, 0.0, 0.0, step_px as f32);
            return;
        }
        self.solver.region_flow(
            &self.prev,
            &self.cur,
            &self.params,
            &grid,
            &self.last_grid,
            out,
            &mut self.region_status,
            &mut self.region_residual,
        );
    }
}

/// `dst = src` reusing `dst`'s allocations.
fn copy_field(dst: &mut FlowField, src: &FlowField) {
    dst.cols = src.cols;
    dst.rows = src.rows;
    dst.x0 = src.x0;
    dst.y0 = src.y0;
    dst.step = src.step;
    dst.u.clone_from(&src.u);
    dst.v.clone_from(&src.v);
    dst.valid.clone_from(&src.valid);
}
