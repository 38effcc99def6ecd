//! The per-frame output of the estimator.

use serde::{Deserialize, Serialize};
use smallvec::SmallVec;

/// Most patches a layout can have (the upper bound of `patch.count`): an estimate's patches are
/// stored inline, so that a frame allocates nothing.
pub const MAX_PATCHES: usize = 16;

/// The patches of one estimator, inline up to [`MAX_PATCHES`].
pub type Patches = SmallVec<[PatchEstimate; MAX_PATCHES]>;

pub use super::field::FieldEstimate;

/// Which τ/divergence the controller acts on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorKind {
    /// The rigid motion of a plane fitted to the whole grid flow (`super::field`).
    Field,
    /// Divergence in patches about the FOE, τ from eq. 20/21 (the paper's method).
    Foe,
    /// Divergence in the same patches about the image centre, τ = 2/D (eq. 2).
    Centre,
}

impl EstimatorKind {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "field" => Some(Self::Field),
            "foe" => Some(Self::Foe),
            "centre" | "center" => Some(Self::Centre),
            _ => None,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Field => "field",
            Self::Foe => "foe",
            Self::Centre => "centre",
        }
    }
}

pub use crate::vision::foe::FoeStatus;

/// Focus of expansion in pixels of the image (x right, y down, origin at the top-left pixel).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Foe {
    pub x: f64,
    pub y: f64,
    pub valid: bool,
    pub status: FoeStatus,
}

impl Default for Foe {
    fn default() -> Self {
        Self {
            x: f64::NAN,
            y: f64::NAN,
            valid: false,
            status: FoeStatus::NotComputed,
        }
    }
}

/// One divergence patch's measurement.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PatchEstimate {
    /// Patch centre (px) and half side (px).
    pub x: f64,
    pub y: f64,
    pub half_size: f64,
    /// Measured divergence ∂u/∂x + ∂v/∂y at the patch centre (1/s, > 0 expanding).
    pub divergence: f64,
    /// Geometric gain G with D = G·(t_z / Z_foe) at this position (2 at the FOE of a
    /// fronto-parallel, rotation-free approach); τ_i = G / D.
    pub gain: f64,
    /// Flow vectors used in the fit.
    pub vectors: usize,
    /// RMS residual of the affine fit (px per frame).
    pub residual: f64,
    /// Standard error of `divergence` (1/s): the fit's least-squares standard error, scaled for
    /// the correlation of dense LK vectors within one tracking window (see
    /// `vision::divergence::LocalFit::divergence_se`).
    #[serde(default = "nan")]
    pub divergence_se: f64,
    pub valid: bool,
}

fn nan() -> f64 {
    f64::NAN
}

/// Overall verdict on a frame's estimate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Validity {
    Valid,
    /// First frame, or the first after a reset: nothing to compare with.
    NoPreviousFrame,
    /// Stamps not increasing, or the gap too large.
    BadInterval,
    /// Not enough valid flow vectors.
    TooFewVectors,
    /// No usable FOE (FOE estimator only).
    FoeInvalid,
    /// No patch gave a usable divergence.
    NoDivergence,
    /// A non-finite number appeared.
    NonFinite,
}

/// Everything the estimator knows about one frame pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// Stamp of the current frame and interval to the previous one (s).
    pub stamp: f64,
    pub dt: f64,
    pub foe: Foe,
    pub patches_foe: Patches,
    pub patches_centre: Patches,
    /// Equivalent fronto-parallel divergence 2/τ_foe (1/s): what the controller compares with
    /// D_ref when the FOE estimator is selected.
    pub divergence_foe: f64,
    /// Mean measured divergence in the centre patches (1/s).
    pub divergence_centre: f64,
    pub tau_foe: f64,
    pub tau_centre: f64,
    /// Standard errors of `divergence_foe` / `divergence_centre` (1/s): the larger of the
    /// patches' propagated fit errors and the scatter between patches (see
    /// `Core::combine`); `se / D` is the relative standard error of τ. NaN when invalid.
    #[serde(default = "nan")]
    pub divergence_se_foe: f64,
    #[serde(default = "nan")]
    pub divergence_se_centre: f64,
    /// The whole-field estimate (`super::field`).
    #[serde(default)]
    pub field: FieldEstimate,
    pub selected: EstimatorKind,
    pub validity_foe: Validity,
    pub validity_centre: Validity,
    pub valid_vectors: usize,
    pub total_vectors: usize,
    /// Grey-level standard deviation of the current image (0..255 scale, subsampled; see
    /// `estimator::image_contrast`); NaN when not computed.
    #[serde(default = "nan")]
    pub contrast: f64,
    pub flow_ms: f64,
    pub process_ms: f64,
}

impl Estimate {
    /// An estimate that carries no measurement (first frame, bad interval...).
    pub fn invalid(stamp: f64, dt: f64, selected: EstimatorKind, why: Validity) -> Self {
        Self {
            stamp,
            dt,
            foe: Foe::default(),
            patches_foe: Patches::new(),
            patches_centre: Patches::new(),
            divergence_foe: f64::NAN,
            divergence_centre: f64::NAN,
            tau_foe: f64::NAN,
            tau_centre: f64::NAN,
            divergence_se_foe: f64::NAN,
            divergence_se_centre: f64::NAN,
            field: FieldEstimate::invalid(why),
            selected,
            validity_foe: why,
            validity_centre: why,
            valid_vectors: 0,
            total_vectors: 0,
            contrast: f64::NAN,
            flow_ms: 0.0,
            process_ms: 0.0,
        }
    }

    /// (divergence, its standard error, τ, verdict) of estimator `kind` (1/s, 1/s, s).
    pub fn of(&self, kind: EstimatorKind) -> (f64, f64, f64, Validity) {
        match kind {
            EstimatorKind::Field => (
                self.field.divergence,
                self.field.divergence_se,
                self.field.tau,
                self.field.validity,
            ),
            EstimatorKind::Foe => (
                self.divergence_foe,
                self.divergence_se_foe,
                self.tau_foe,
                self.validity_foe,
            ),
            EstimatorKind::Centre => (
                self.divergence_centre,
                self.divergence_se_centre,
                self.tau_centre,
                self.validity_centre,
            ),
        }
    }

    /// Divergence the controller acts on (1/s).
    pub fn divergence(&self) -> f64 {
        self.of(self.selected).0
    }

    /// Standard error of [`Estimate::divergence`] (1/s).
    pub fn divergence_se(&self) -> f64 {
        self.of(self.selected).1
    }

    /// τ of the selected estimator (s).
    pub fn tau(&self) -> f64 {
        self.of(self.selected).2
    }

    /// Verdict of the selected estimator.
    pub fn validity(&self) -> Validity {
        self.of(self.selected).3
    }

    pub fn is_valid(&self) -> bool {
        self.validity() == Validity::Valid && self.divergence().is_finite()
    }
}
