//! Flow fields: the output of Lucas–Kanade and the input of FOE and divergence estimation.
//!
//! A flow vector is the *displacement in pixels* of a point of the previous frame into the
//! current frame (u to the right, v down). Dividing by the frame interval Δt (from the frames'
//! stamps) gives image velocity in px/s; divergence of the displacement field divided by Δt
//! gives D in 1/s.

/// Flow sampled on a regular grid `x = x0 + i·step`, `y = y0 + j·step` (positions in the
/// previous frame), row-major (`index = j·cols + i`). Buffers are reused frame to frame.
#[derive(Clone, Debug, Default)]
pub struct FlowField {
    pub cols: usize,
    pub rows: usize,
    pub x0: f32,
    pub y0: f32,
    pub step: f32,
    pub u: Vec<f32>,
    pub v: Vec<f32>,
    pub valid: Vec<bool>,
}

impl FlowField {
    /// Sets the grid geometry, reusing allocations; all vectors are reset to invalid zero.
    pub fn reset(&mut self, cols: usize, rows: usize, x0: f32, y0: f32, step: f32) {
        self.cols = cols;
        self.rows = rows;
        self.x0 = x0;
        self.y0 = y0;
        self.step = step;
        let n = cols * rows;
        self.u.clear();
        self.u.resize(n, 0.0);
        self.v.clear();
        self.v.resize(n, 0.0);
        self.valid.clear();
        self.valid.resize(n, false);
    }

    pub fn len(&self) -> usize {
        self.cols * self.rows
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Position (x, y) in the previous frame of grid point (i, j).
    #[inline]
    pub fn position(&self, i: usize, j: usize) -> (f32, f32) {
        (
            self.x0 + i as f32 * self.step,
            self.y0 + j as f32 * self.step,
        )
    }

    #[inline]
    pub fn index(&self, i: usize, j: usize) -> usize {
        j * self.cols + i
    }

    /// Number of valid vectors.
    pub fn valid_count(&self) -> usize {
        self.valid.iter().filter(|&&v| v).count()
    }

    /// Fills the field from an analytic displacement function `f(x, y) -> (u, v)` (for tests,
    /// the simulator's exact flow and benchmarks' ground truth).
    pub fn fill_with(&mut self, mut f: impl FnMut(f32, f32) -> (f32, f32)) {
        for j in 0..self.rows {
            for i in 0..self.cols {
                let (x, y) = self.position(i, j);
                let (u, v) = f(x, y);
                let k = self.index(i, j);
                self.u[k] = u;
                self.v[k] = v;
                self.valid[k] = u.is_finite() && v.is_finite();
            }
        }
    }
}
