//! The tensor contract between `models/` (`cumodels.export`) and cu-infer, in one place:
//! the typed part of `model.json` that inference reads, and the names, element types and
//! shapes of every graph input and output, derived from the bundle's own configuration
//! (never hard-coded sizes) exactly as `cumodels.export.rpn_io` / `rcnn_io` derive them.
//!
//! RPN (one frame, no batch axis): `points [N, 3]` (camera rect, f32), optional
//! `intensity [N, 1]`, per SA level `l`: `sa{l}_centers [M_l]` and `sa{l}_group{s} [M_l, K_ls]`
//! (i64, indices into level `l - 1`), per FP step `k`: `fp{k}_idx [N_k, 3]` (i64) and
//! `fp{k}_weight [N_k, 3]` (f32). Outputs `point_features [N, C]`, `rpn_cls [N]` (logit),
//! `rpn_reg [N, 76]` (bins, see [`BinLayout`]).
//!
//! RCNN (dynamic ROI axis `R`): `points [N, 3]`, `point_features [N, C]`, `point_scores [N]`
//! (sigmoid of `rpn_cls`), `rois [R, 7]`, `pooled_idx [R, P]`, per non-global SA layer
//! `rsa{l}_centers [R, M_l]` and `rsa{l}_group [R, M_l, K_l]` (indices local to the ROI).
//! Outputs `rcnn_cls [R]` (logit), `box_residual [R, 7]`, `log_scales [R, 24]`,
//! `boxes [R, 7]` (decoded, KITTI convention).

use serde::Deserialize;

/// The `format_version` of `model.json` this crate reads.
pub const FORMAT_VERSION: u32 = 1;

/// Most boxes kept per frame by the final NMS (`cumodels.train.detect` keeps 100; the bundle
/// does not carry it).
pub const FINAL_MAX_BOXES: usize = 100;

/// RPN input: the sampled points.
pub const POINTS: &str = "points";
/// RPN input: the sampled points' intensity (only with `points.use_intensity`).
pub const INTENSITY: &str = "intensity";
/// RPN output / RCNN input: per-point features.
pub const POINT_FEATURES: &str = "point_features";
/// RPN output: foreground logit per point.
pub const RPN_CLS: &str = "rpn_cls";
/// RPN output: bin-based box per point.
pub const RPN_REG: &str = "rpn_reg";
/// RCNN input: sigmoid of `rpn_cls`.
pub const POINT_SCORES: &str = "point_scores";
/// RCNN input: proposals `[R, 7]`.
pub const ROIS: &str = "rois";
/// RCNN input: pooled point indices `[R, P]`.
pub const POOLED_IDX: &str = "pooled_idx";
/// RCNN output: confidence logit.
pub const RCNN_CLS: &str = "rcnn_cls";
/// RCNN output: residuals (not used by inference; `boxes` is already decoded).
pub const BOX_RESIDUAL: &str = "box_residual";
/// RCNN output: the 24 log Laplace scales `s = ln b`, index `3 k + j` (corner k, axis j).
pub const LOG_SCALES: &str = "log_scales";
/// RCNN output: decoded boxes `(x, y, z, h, w, l, ry)`.
pub const BOXES: &str = "boxes";

/// Name of SA level `l`'s centre indices.
pub fn sa_centers(l: usize) -> String {
    format!("sa{l}_centers")
}
/// Name of SA level `l`'s group indices of scale `s`.
pub fn sa_group(l: usize, s: usize) -> String {
    format!("sa{l}_group{s}")
}
/// Name of FP step `k`'s three-NN indices.
pub fn fp_idx(k: usize) -> String {
    format!("fp{k}_idx")
}
/// Name of FP step `k`'s three-NN weights.
pub fn fp_weight(k: usize) -> String {
    format!("fp{k}_weight")
}
/// Name of RCNN SA layer `l`'s centre indices.
pub fn rsa_centers(l: usize) -> String {
    format!("rsa{l}_centers")
}
/// Name of RCNN SA layer `l`'s group indices.
pub fn rsa_group(l: usize) -> String {
    format!("rsa{l}_group")
}

/// The part of `model.json` that inference reads (other keys are ignored).
#[derive(Debug, Clone, Deserialize)]
pub struct ModelJson {
    /// Must equal [`FORMAT_VERSION`].
    pub format_version: u32,
    /// `lite` or `full`.
    pub config_name: String,
    /// The network configuration (models/configs/*.json).
    pub config: NetConfig,
    /// Tensor names, element types and shapes of both graphs.
    pub tensors: Tensors,
    /// Stage-2 loss the model was trained with (`None` for an untrained bundle).
    #[serde(default)]
    pub loss: Option<String>,
    /// sha256 (hex) of `rpn.onnx` and `rcnn.onnx`.
    pub sha256: Sha256s,
}

/// The sha256 digests of the two graphs.
#[derive(Debug, Clone, Deserialize)]
pub struct Sha256s {
    /// Of `rpn.onnx`.
    #[serde(rename = "rpn.onnx")]
    pub rpn: String,
    /// Of `rcnn.onnx`.
    #[serde(rename = "rcnn.onnx")]
    pub rcnn: String,
}

/// The network configuration (the keys inference needs).
#[derive(Debug, Clone, Deserialize)]
pub struct NetConfig {
    /// Class names; detections are of the first.
    pub classes: Vec<String>,
    /// Mean `(h, w, l)` per class, metres.
    pub mean_size_hwl: Vec<[f64; 3]>,
    /// Point budget and FOV crop.
    pub points: PointsConfig,
    /// Stage 1.
    pub rpn: RpnConfig,
    /// Stage 2.
    pub rcnn: RcnnConfig,
}

/// Point budget and field-of-view crop.
#[derive(Debug, Clone, Deserialize)]
pub struct PointsConfig {
    /// Points fed to the RPN (`N`).
    pub num_points: usize,
    /// Whether the RPN takes the intensity as an input.
    pub use_intensity: bool,
    /// Kept rect x range (inclusive), metres.
    pub area_x: [f64; 2],
    /// Kept rect y range (inclusive), metres.
    pub area_y: [f64; 2],
    /// Kept rect z range (inclusive), metres.
    pub area_z: [f64; 2],
    /// Image (width, height) px when the frame has no image_2 file.
    pub image_size: [f64; 2],
}

/// One RPN set-abstraction level.
#[derive(Debug, Clone, Deserialize)]
pub struct RpnSa {
    /// Centres sampled by FPS.
    pub npoint: usize,
    /// Ball radius per scale, metres.
    pub radius: Vec<f64>,
    /// Group size per scale.
    pub nsample: Vec<usize>,
}

/// Proposal NMS settings.
#[derive(Debug, Clone, Copy, Deserialize)]
pub struct NmsConfig {
    /// Top-scoring points decoded before NMS.
    pub pre: usize,
    /// Proposals kept after NMS.
    pub post: usize,
    /// BEV IoU above which a proposal is suppressed.
    pub thresh: f64,
}

/// Stage-1 settings.
#[derive(Debug, Clone, Deserialize)]
pub struct RpnConfig {
    /// SA levels.
    pub sa: Vec<RpnSa>,
    /// FP MLP widths (one entry per SA level).
    pub fp: Vec<Vec<usize>>,
    /// Half-extent of the x/z bins around a point, metres.
    pub loc_scope: f64,
    /// Bin size, metres.
    pub loc_bin_size: f64,
    /// Heading bins.
    pub num_head_bin: usize,
    /// Inference NMS.
    pub nms_test: NmsConfig,
}

/// One RCNN set-abstraction layer (`npoint == -1`: the global one).
#[derive(Debug, Clone, Deserialize)]
pub struct RcnnSa {
    /// Centres sampled by FPS, or -1 for the global layer.
    pub npoint: i64,
    /// Ball radius, metres (`None` for the global layer).
    pub radius: Option<f64>,
    /// Group size (`None` for the global layer).
    pub nsample: Option<usize>,
}

/// Stage-2 settings.
#[derive(Debug, Clone, Deserialize)]
pub struct RcnnConfig {
    /// Extra width of ROI pooling, metres.
    pub pool_extra_width: f64,
    /// Pooled points per ROI (`P`).
    pub num_points: usize,
    /// SA layers.
    pub sa: Vec<RcnnSa>,
    /// Detections below this score are dropped.
    pub score_thresh: f64,
    /// Final BEV NMS threshold.
    pub nms_thresh: f64,
    /// Log scales are clamped to `[-c, c]` before `b = exp(s)`.
    #[serde(default = "default_clamp")]
    pub log_scale_clamp: f64,
}

fn default_clamp() -> f64 {
    50.0
}

impl RcnnConfig {
    /// The non-global SA layers as `(npoint, radius, nsample)`.
    pub fn local_sa(&self) -> Vec<(usize, f64, usize)> {
        self.sa
            .iter()
            .take_while(|s| s.npoint != -1)
            .map(|s| {
                (
                    s.npoint.max(0) as usize,
                    s.radius.unwrap_or(0.0),
                    s.nsample.unwrap_or(0),
                )
            })
            .collect()
    }
}

/// Inputs and outputs of both graphs as model.json lists them.
#[derive(Debug, Clone, Deserialize)]
pub struct Tensors {
    /// Stage 1.
    pub rpn: GraphTensors,
    /// Stage 2.
    pub rcnn: GraphTensors,
}

/// Inputs and outputs of one graph, in order.
#[derive(Debug, Clone, Deserialize)]
pub struct GraphTensors {
    /// Inputs.
    pub inputs: Vec<TensorSpec>,
    /// Outputs.
    pub outputs: Vec<TensorSpec>,
}

/// A dimension: fixed, or symbolic (`"R"`).
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(untagged)]
pub enum Dim {
    /// A fixed size.
    Fixed(usize),
    /// A named dynamic axis.
    Named(String),
}

/// One tensor of the contract.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct TensorSpec {
    /// Graph input/output name.
    pub name: String,
    /// `float32` or `int64`.
    pub dtype: String,
    /// Shape.
    pub shape: Vec<Dim>,
}

fn spec(name: impl Into<String>, dtype: &str, shape: Vec<Dim>) -> TensorSpec {
    TensorSpec {
        name: name.into(),
        dtype: dtype.into(),
        shape,
    }
}

use Dim::Fixed as F;

fn r() -> Dim {
    Dim::Named("R".into())
}

/// Channels of the RPN's bin output and where each part starts (`losses.bin_layout`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BinLayout {
    /// Location bins per axis (`2 * round(scope / size)`).
    pub nb: usize,
    /// Heading bins.
    pub nh: usize,
    /// Offsets of x bins, z bins, x residuals, z residuals, y residual, heading bins,
    /// heading residuals, size residuals (3).
    pub x_bin: usize,
    /// See `x_bin`.
    pub z_bin: usize,
    /// See `x_bin`.
    pub x_res: usize,
    /// See `x_bin`.
    pub z_res: usize,
    /// See `x_bin`.
    pub y_res: usize,
    /// See `x_bin`.
    pub ry_bin: usize,
    /// See `x_bin`.
    pub ry_res: usize,
    /// See `x_bin`.
    pub size_res: usize,
    /// Total channels.
    pub channels: usize,
}

impl BinLayout {
    /// The layout of a configuration.
    pub fn of(rpn: &RpnConfig) -> Self {
        let nb = (rpn.loc_scope / rpn.loc_bin_size).round() as usize * 2;
        let nh = rpn.num_head_bin;
        let ry_bin = 4 * nb + 1;
        Self {
            nb,
            nh,
            x_bin: 0,
            z_bin: nb,
            x_res: 2 * nb,
            z_res: 3 * nb,
            y_res: 4 * nb,
            ry_bin,
            ry_res: ry_bin + nh,
            size_res: ry_bin + 2 * nh,
            channels: ry_bin + 2 * nh + 3,
        }
    }
}

/// The RPN's inputs and outputs a configuration implies (`c_feat`: point feature channels,
/// read from the bundle).
pub fn rpn_io(cfg: &NetConfig, c_feat: usize) -> GraphTensors {
    let n = cfg.points.num_points;
    let mut ins = vec![spec(POINTS, "float32", vec![F(n), F(3)])];
    if cfg.points.use_intensity {
        ins.push(spec(INTENSITY, "float32", vec![F(n), F(1)]));
    }
    let mut levels = vec![n];
    for (l, sa) in cfg.rpn.sa.iter().enumerate() {
        ins.push(spec(sa_centers(l), "int64", vec![F(sa.npoint)]));
        for (s, k) in sa.nsample.iter().enumerate() {
            ins.push(spec(sa_group(l, s), "int64", vec![F(sa.npoint), F(*k)]));
        }
        levels.push(sa.npoint);
    }
    for (k, nk) in levels.iter().take(cfg.rpn.fp.len()).enumerate() {
        ins.push(spec(fp_idx(k), "int64", vec![F(*nk), F(3)]));
        ins.push(spec(fp_weight(k), "float32", vec![F(*nk), F(3)]));
    }
    let outs = vec![
        spec(POINT_FEATURES, "float32", vec![F(n), F(c_feat)]),
        spec(RPN_CLS, "float32", vec![F(n)]),
        spec(
            RPN_REG,
            "float32",
            vec![F(n), F(BinLayout::of(&cfg.rpn).channels)],
        ),
    ];
    GraphTensors {
        inputs: ins,
        outputs: outs,
    }
}

/// The RCNN's inputs and outputs a configuration implies.
pub fn rcnn_io(cfg: &NetConfig, c_feat: usize) -> GraphTensors {
    let (n, p) = (cfg.points.num_points, cfg.rcnn.num_points);
    let mut ins = vec![
        spec(POINTS, "float32", vec![F(n), F(3)]),
        spec(POINT_FEATURES, "float32", vec![F(n), F(c_feat)]),
        spec(POINT_SCORES, "float32", vec![F(n)]),
        spec(ROIS, "float32", vec![r(), F(7)]),
        spec(POOLED_IDX, "int64", vec![r(), F(p)]),
    ];
    for (l, (m, _, k)) in cfg.rcnn.local_sa().into_iter().enumerate() {
        ins.push(spec(rsa_centers(l), "int64", vec![r(), F(m)]));
        ins.push(spec(rsa_group(l), "int64", vec![r(), F(m), F(k)]));
    }
    let outs = vec![
        spec(RCNN_CLS, "float32", vec![r()]),
        spec(BOX_RESIDUAL, "float32", vec![r(), F(7)]),
        spec(LOG_SCALES, "float32", vec![r(), F(24)]),
        spec(BOXES, "float32", vec![r(), F(7)]),
    ];
    GraphTensors {
        inputs: ins,
        outputs: outs,
    }
}

/// Checks a bundle's tensor lists against what its configuration implies; returns the
/// first mismatch as text.
pub fn check_tensors(m: &ModelJson) -> std::result::Result<usize, String> {
    let c_feat = match m.tensors.rpn.outputs.first() {
        Some(t) if t.name == POINT_FEATURES && t.shape.len() == 2 => match t.shape[1] {
            F(c) => c,
            _ => return Err("rpn output point_features has no fixed channel count".into()),
        },
        _ => return Err("the first rpn output must be point_features [N, C]".into()),
    };
    let cfg = &m.config;
    if cfg.classes.is_empty() || cfg.mean_size_hwl.is_empty() {
        return Err("config has no class or no mean size".into());
    }
    if cfg.rpn.fp.len() != cfg.rpn.sa.len() {
        return Err("rpn.fp needs one entry per SA level".into());
    }
    if cfg.rpn.sa.last().is_none_or(|s| s.npoint < 3) {
        return Err("the last rpn SA level needs >= 3 points (three-NN)".into());
    }
    if cfg.rcnn.sa.last().is_none_or(|s| s.npoint != -1) {
        return Err("the last rcnn SA layer must be global (npoint -1)".into());
    }
    for (graph, got, want) in [
        ("rpn", &m.tensors.rpn, rpn_io(cfg, c_feat)),
        ("rcnn", &m.tensors.rcnn, rcnn_io(cfg, c_feat)),
    ] {
        for (kind, g, w) in [
            ("input", &got.inputs, &want.inputs),
            ("output", &got.outputs, &want.outputs),
        ] {
            if g != w {
                let first = g
                    .iter()
                    .zip(w.iter())
                    .find(|(a, b)| a != b)
                    .map(|(a, b)| {
                        format!(
                            "{} {:?} {:?} vs expected {} {:?} {:?}",
                            a.name, a.dtype, a.shape, b.name, b.dtype, b.shape
                        )
                    })
                    .unwrap_or_else(|| format!("{} tensors listed, {} expected", g.len(), w.len()));
                return Err(format!("{graph} {kind}s do not match the config: {first}"));
            }
        }
    }
    Ok(c_feat)
}
