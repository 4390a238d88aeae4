//! The typed summary of `cu explain` (written as `summary.json`). Its Markdown rendering
//! (`summary.md`) and the figures it names are drawn by the `cu-explain` crate.

use super::calibration::CalibrationReport;
use super::matching::MatchConfig;
use super::stats::{Claims, CornerLoss, DifficultyLevel, DistanceBin, PointBin};
use serde::{Deserialize, Serialize};

/// Format version of `summary.json`.
pub const SUMMARY_VERSION: u32 = 2;

/// The paper's reported average corner loss per component (Section IV-B-1), x y z, nats.
pub const PAPER_CORNER_LOSS: [f64; 3] = [0.187, 0.056, 0.304];

/// Why a sample view was drawn, and its numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleInfo {
    /// Frame id.
    pub frame: String,
    /// Detection index in the sidecar.
    pub index: usize,
    /// Why it was chosen (`lowest KLD-UD, easy`, `requested frame`, ...).
    pub reason: String,
    /// KLD-UD, if defined.
    pub kld_ud: Option<f64>,
    /// KLD-R, if defined.
    pub kld_r: Option<f64>,
    /// Difficulty of the matched GT box.
    pub difficulty: Option<DifficultyLevel>,
    /// Best IoU.
    pub iou: f64,
    /// The PNG, relative to the output directory.
    pub file: String,
}

/// The figure files, relative to the output directory, under the names that `cu-explain`
/// draws them ([`Figures::default`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figures {
    /// Fig. 2a.
    pub variance_vs_distance: String,
    /// Fig. 2b.
    pub variance_vs_iou: String,
    /// Fig. KLDUDvsD.
    pub kld_ud_vs_distance: String,
    /// Fig. KLD-UD-R.
    pub kld_r_vs_kld_ud: String,
    /// The reliability diagram.
    pub reliability: String,
}

/// Everything `cu explain` computed over a split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExplainSummary {
    /// [`SUMMARY_VERSION`].
    pub version: u32,
    /// The split list read.
    pub split: String,
    /// The detection directory read.
    pub detections_dir: String,
    /// Frames in the split.
    pub frames: usize,
    /// Frames with a sidecar.
    pub frames_with_sidecar: usize,
    /// Classes analysed.
    pub classes: Vec<String>,
    /// How detections were matched.
    pub matching: MatchConfig,
    /// Distance bin width, metres.
    pub bin_width: f64,
    /// Detections analysed (of the classes).
    pub detections: usize,
    /// Of those, matched to a GT box.
    pub matched: usize,
    /// Of those, with at least one point inside the predicted box.
    pub with_points: usize,
    /// The KLD-UD threshold of the "high" share, nats.
    pub kld_ud_high_threshold: f64,
    /// Per distance bin: variances, KLD-UD shares.
    pub distance_bins: Vec<DistanceBin>,
    /// Total variance by the points inside the predicted box (point density).
    pub point_bins: Vec<PointBin>,
    /// Average corner loss per component over the matched detections.
    pub corner_loss: Option<CornerLoss>,
    /// The paper's values of the same, x y z.
    pub paper_corner_loss: [f64; 3],
    /// The paper's three claims in numbers.
    pub claims: Claims,
    /// The same with bootstrap intervals and a verdict (`cu explain --bootstrap N`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub claims_interval: Option<super::claims_ci::ClaimsWithIntervals>,
    /// Calibration of corners and recovered parameters.
    pub calibration: CalibrationReport,
    /// Raw against calibrated as the sidecars have them, at 3D IoU >= 0.5 and >= 0.3 and
    /// per distance bin (absent in summaries written before it: empty).
    #[serde(default)]
    pub recalibrated: super::recalibrated::RecalibratedReport,
    /// Its scores at the run's matching threshold with bootstrap intervals (`cu explain
    /// --bootstrap N`, the same resamples as the claims').
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recalibrated_interval: Option<super::recalibrated::CalibrationIntervals>,
    /// The figures.
    pub figures: Figures,
    /// The sample views.
    pub samples: Vec<SampleInfo>,
}

impl Default for Figures {
    /// The names `cu explain` writes.
    fn default() -> Self {
        Self {
            variance_vs_distance: "variance_vs_distance.png".into(),
            variance_vs_iou: "variance_vs_iou.png".into(),
            kld_ud_vs_distance: "kld_ud_vs_distance.png".into(),
            kld_r_vs_kld_ud: "kld_r_vs_kld_ud.png".into(),
            reliability: "reliability.png".into(),
        }
    }
}
