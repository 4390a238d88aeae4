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
//!
//! The bundle's *semantics* are read from `model.json` too, never kept as copies of Python's
//! constants, and [`check_semantics`] checks that they agree with each other and with cu-core:
//! the corner order (`corner_order`, against [`cu_core::box3::CORNER_SIGNS`]), the meaning of
//! the log scales (`rcnn.log_scales`, [`LogScaleLayout`]), the final box count and NMS limits
//! (`config.rcnn.final_max_boxes`, `nms`), and the RPN bin layout (`rpn.bins.layout`).

use cu_core::sidecar::{GraphHashes, LogScaleLayout};
use serde::Deserialize;
use serde_json::Value;

/// The `format_version` of `model.json` this crate reads (`cumodels.export.FORMAT_VERSION`;
/// a pytest compares the two). Version 1 bundles lack the final box count and are refused
/// with the command that migrates them.
pub const FORMAT_VERSION: u32 = 2;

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

/// `model.json`: every top-level key of the format (an unknown key is an error: it is not the
/// format this crate reads). Keys that only document the bundle are kept as JSON.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelJson {
    /// Must equal [`FORMAT_VERSION`].
    pub format_version: u32,
    /// `lite` or `full`.
    pub config_name: String,
    /// The network configuration (models/configs/*.json).
    pub config: NetConfig,
    /// Class names (equal to `config.classes`).
    pub class_names: Vec<String>,
    /// Mean sizes (equal to `config.mean_size_hwl`).
    pub mean_size_hwl: Vec<[f64; 3]>,
    /// The coordinate frame, in words.
    pub frame: String,
    /// Point sampling and FOV crop, in words and numbers (documentation).
    pub points: Value,
    /// The index operations' parameters and rules (documentation).
    pub index_ops: Value,
    /// Stage-1 semantics: the bin layout and proposal NMS.
    pub rpn: RpnSemantics,
    /// Stage-2 semantics: thresholds and what the log scales are.
    pub rcnn: RcnnSemantics,
    /// Every NMS limit in one place.
    pub nms: NmsSemantics,
    /// The corner order the corner outputs use.
    pub corner_order: CornerOrder,
    /// Tensor names, element types and shapes of both graphs.
    pub tensors: Tensors,
    /// Opset, IR version, operators (documentation).
    pub onnx: Value,
    /// Stage-2 loss the model was trained with (`None` for an untrained bundle).
    pub loss: Option<String>,
    /// Provenance: data, seed, command (documentation; paths relative to the repository or
    /// `~`).
    pub training: Value,
    /// Validation metrics (documentation).
    pub metrics: Value,
    /// ORT vs PyTorch at export (documentation).
    pub parity_max_abs_diff: Value,
    /// sha256 (hex) of `rpn.onnx` and `rcnn.onnx`.
    pub sha256: GraphHashes,
    /// The post-hoc calibration `cu calibrate` fitted (absent: the bundle writes raw
    /// uncertainty only). Validated at load ([`crate::Bundle::load`]).
    #[serde(default)]
    pub calibration: Option<cu_core::uncertainty_maps::CalibrationSection>,
}

/// `model.json`'s `rpn`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RpnSemantics {
    /// The bin encoding of `rpn_reg`.
    pub bins: Bins,
    /// Proposal NMS (equal to `config.rpn.nms_test`).
    pub nms_test: NmsConfig,
    /// How the score is made, in words.
    pub score: String,
}

/// The RPN's bin encoding.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bins {
    /// Half-extent of the x/z bins (equal to `config.rpn.loc_scope`), metres.
    pub loc_scope: f64,
    /// Bin size (equal to `config.rpn.loc_bin_size`), metres.
    pub loc_bin_size: f64,
    /// Heading bins (equal to `config.rpn.num_head_bin`).
    pub num_head_bin: usize,
    /// Where each part of `rpn_reg` starts.
    pub layout: RawBinLayout,
    /// The decoding, in words.
    pub decode: String,
}

/// `rpn.bins.layout` as written (the channel count comes from the `rpn_reg` tensor).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawBinLayout {
    /// See [`BinLayout`].
    pub x_bin: usize,
    /// See [`BinLayout`].
    pub z_bin: usize,
    /// See [`BinLayout`].
    pub x_res: usize,
    /// See [`BinLayout`].
    pub z_res: usize,
    /// See [`BinLayout`].
    pub y_res: usize,
    /// See [`BinLayout`].
    pub ry_bin: usize,
    /// See [`BinLayout`].
    pub ry_res: usize,
    /// See [`BinLayout`].
    pub size_res: usize,
    /// See [`BinLayout`].
    pub nb: usize,
    /// See [`BinLayout`].
    pub nh: usize,
}

/// `model.json`'s `rcnn`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RcnnSemantics {
    /// How `boxes` is decoded, in words.
    pub decode: String,
    /// Equal to `config.rcnn.score_thresh`.
    pub score_thresh: f64,
    /// Equal to `config.rcnn.nms_thresh`.
    pub nms_thresh: f64,
    /// What the `log_scales` output means: corner scales, box-residual scales, or nothing.
    pub log_scales: LogScaleLayout,
    /// The layouts, in words.
    pub log_scales_layout: String,
}

/// `model.json`'s `nms`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NmsSemantics {
    /// Proposal NMS (equal to `config.rpn.nms_test`).
    pub rpn: NmsConfig,
    /// Final BEV IoU threshold (equal to `config.rcnn.nms_thresh`).
    pub final_bev_iou: f64,
    /// Most boxes per frame (equal to `config.rcnn.final_max_boxes`).
    pub final_max_boxes: usize,
}

/// `model.json`'s `corner_order`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CornerOrder {
    /// `(sx, top, sz)` of each corner, as [`cu_core::box3::CORNER_SIGNS`].
    pub signs_x_top_z: Vec<[f64; 3]>,
    /// Where it is drawn, in words.
    pub doc: String,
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
    /// Range-aware budget: every point at rect z >= this (metres) is kept and only the nearer
    /// ones are thinned ([`crate::index_ops::subsample_points_range`]); `None`: uniform
    /// ([`crate::index_ops::subsample_points`]).
    #[serde(default)]
    pub keep_beyond: Option<f64>,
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
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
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
    pub log_scale_clamp: f64,
    /// Most boxes kept per frame by the final NMS.
    pub final_max_boxes: usize,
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

/// A shape as model.json writes it: `[4096, 76]`, `[R, 24]`.
pub fn show_shape(shape: &[Dim]) -> String {
    let dims: Vec<String> = shape
        .iter()
        .map(|d| match d {
            Dim::Fixed(n) => n.to_string(),
            Dim::Named(s) => s.clone(),
        })
        .collect();
    format!("[{}]", dims.join(", "))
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

/// Channels of the RPN's bin output and where each part starts (`losses.bin_layout`, read
/// from `model.json`'s `rpn.bins.layout`).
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
    /// The layout `model.json` records, with `channels` channels (of the `rpn_reg` tensor).
    /// The parts must tile `0..channels` exactly: x bins, z bins, x residuals, z residuals
    /// (`nb` each), the y residual (1), heading bins and residuals (`nh` each) and the size
    /// residuals (3), in any order.
    ///
    /// # Errors
    /// A message saying which part overlaps, leaves a gap, or runs past `channels`.
    pub fn from_raw(r: &RawBinLayout, channels: usize) -> std::result::Result<Self, String> {
        let mut parts = [
            ("x_bin", r.x_bin, r.nb),
            ("z_bin", r.z_bin, r.nb),
            ("x_res", r.x_res, r.nb),
            ("z_res", r.z_res, r.nb),
            ("y_res", r.y_res, 1),
            ("ry_bin", r.ry_bin, r.nh),
            ("ry_res", r.ry_res, r.nh),
            ("size_res", r.size_res, 3),
        ];
        if r.nb == 0 || r.nh == 0 {
            return Err("rpn.bins.layout: nb and nh must be > 0".into());
        }
        parts.sort_by_key(|p| p.1);
        let mut next = 0;
        for (name, start, len) in parts {
            if start != next {
                return Err(format!(
                    "rpn.bins.layout: {name} starts at {start}, expected {next} (the parts must tile the rpn_reg channels)"
                ));
            }
            next = start + len;
        }
        if next != channels {
            return Err(format!(
                "rpn.bins.layout covers {next} channels, rpn_reg has {channels}"
            ));
        }
        Ok(Self {
            nb: r.nb,
            nh: r.nh,
            x_bin: r.x_bin,
            z_bin: r.z_bin,
            x_res: r.x_res,
            z_res: r.z_res,
            y_res: r.y_res,
            ry_bin: r.ry_bin,
            ry_res: r.ry_res,
            size_res: r.size_res,
            channels,
        })
    }
}

/// The RPN's inputs and outputs a configuration implies (`c_feat`: point feature channels,
/// `reg`: bin channels, both read from the bundle).
pub fn rpn_io(cfg: &NetConfig, c_feat: usize, reg: usize) -> GraphTensors {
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
        spec(RPN_REG, "float32", vec![F(n), F(reg)]),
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

/// What [`check`] derives from a valid `model.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Checked {
    /// Point feature channels `C` (of `point_features [N, C]`).
    pub c_feat: usize,
    /// The RPN bin layout (`rpn.bins.layout`, tiling the `rpn_reg` channels).
    pub bins: BinLayout,
}

fn fixed_dim(
    t: Option<&TensorSpec>,
    name: &str,
    axis: usize,
) -> std::result::Result<usize, String> {
    match t.map(|t| t.shape.get(axis)) {
        Some(Some(F(c))) => Ok(*c),
        _ => Err(format!(
            "model.json's rpn output {name} needs a fixed dimension {axis}"
        )),
    }
}

/// Checks a bundle's `model.json`: its semantics ([`check_semantics`]) and its tensor lists
/// against what its configuration implies; returns the first mismatch as text.
///
/// # Errors
/// The first inconsistency, naming the key or tensor.
pub fn check(m: &ModelJson) -> std::result::Result<Checked, String> {
    let outs = &m.tensors.rpn.outputs;
    if outs.first().is_none_or(|t| t.name != POINT_FEATURES) {
        return Err("the first rpn output must be point_features [N, C]".into());
    }
    let c_feat = fixed_dim(outs.first(), POINT_FEATURES, 1)?;
    let reg = fixed_dim(outs.iter().find(|t| t.name == RPN_REG), RPN_REG, 1)?;
    let bins = BinLayout::from_raw(&m.rpn.bins.layout, reg)?;
    check_semantics(m, &bins)?;
    check_tensors(m, c_feat, reg)?;
    Ok(Checked { c_feat, bins })
}

/// Checks that `model.json`'s semantic sections agree with its `config` and with cu-core:
/// the corner order equals [`cu_core::box3::CORNER_SIGNS`]; `class_names`, `mean_size_hwl`,
/// `rpn.bins`, `rpn.nms_test`, `rcnn` and `nms` repeat the config's values; the bins cover
/// `[-loc_scope, loc_scope]` (`nb * loc_bin_size = 2 * loc_scope`) with `num_head_bin`
/// heading bins; the final box count and the clamp are positive.
///
/// # Errors
/// The first disagreement, naming the key.
// The values are the same JSON numbers written twice by the exporter: equal bit for bit.
#[allow(clippy::float_cmp)]
pub fn check_semantics(m: &ModelJson, bins: &BinLayout) -> std::result::Result<(), String> {
    let cfg = &m.config;
    let signs = &m.corner_order.signs_x_top_z;
    let ours = cu_core::box3::CORNER_SIGNS;
    if signs.len() != ours.len() {
        return Err(format!(
            "corner_order has {} corners, cu-core's has 8",
            signs.len()
        ));
    }
    for (k, (a, &(sx, top, sz))) in signs.iter().zip(ours.iter()).enumerate() {
        if *a != [sx, top, sz] {
            return Err(format!(
                "corner_order: corner {k} is {a:?}, cu-core's (box3.rs) is {:?}: the bundle uses another corner order",
                [sx, top, sz]
            ));
        }
    }
    let same = |what: &str, ok: bool| {
        if ok {
            Ok(())
        } else {
            Err(format!("{what} differs from the config's"))
        }
    };
    same("class_names", m.class_names == cfg.classes)?;
    same("mean_size_hwl", m.mean_size_hwl == cfg.mean_size_hwl)?;
    let b = &m.rpn.bins;
    same(
        "rpn.bins",
        b.loc_scope == cfg.rpn.loc_scope
            && b.loc_bin_size == cfg.rpn.loc_bin_size
            && b.num_head_bin == cfg.rpn.num_head_bin,
    )?;
    same("rpn.nms_test", m.rpn.nms_test == cfg.rpn.nms_test)?;
    same("nms.rpn", m.nms.rpn == cfg.rpn.nms_test)?;
    same(
        "rcnn.score_thresh / rcnn.nms_thresh",
        m.rcnn.score_thresh == cfg.rcnn.score_thresh && m.rcnn.nms_thresh == cfg.rcnn.nms_thresh,
    )?;
    same(
        "nms.final_bev_iou",
        m.nms.final_bev_iou == cfg.rcnn.nms_thresh,
    )?;
    same(
        "nms.final_max_boxes",
        m.nms.final_max_boxes == cfg.rcnn.final_max_boxes,
    )?;
    if cfg.rcnn.final_max_boxes == 0 {
        return Err("config.rcnn.final_max_boxes must be > 0".into());
    }
    if !(cfg.rcnn.log_scale_clamp.is_finite() && cfg.rcnn.log_scale_clamp > 0.0) {
        return Err("config.rcnn.log_scale_clamp must be finite and > 0".into());
    }
    if bins.nh != cfg.rpn.num_head_bin {
        return Err(format!(
            "rpn.bins.layout has nh {} heading bins, config.rpn.num_head_bin is {}",
            bins.nh, cfg.rpn.num_head_bin
        ));
    }
    let span = bins.nb as f64 * cfg.rpn.loc_bin_size;
    if !cfg.rpn.loc_bin_size.is_finite()
        || cfg.rpn.loc_bin_size <= 0.0
        || (span - 2.0 * cfg.rpn.loc_scope).abs() > 1e-9 * span.max(1.0)
    {
        return Err(format!(
            "rpn.bins.layout: {} bins of {} m do not cover [-{s}, {s}] (loc_scope)",
            bins.nb,
            cfg.rpn.loc_bin_size,
            s = cfg.rpn.loc_scope
        ));
    }
    Ok(())
}

/// Checks a bundle's tensor lists against what its configuration implies.
///
/// # Errors
/// The first mismatch as text.
pub fn check_tensors(m: &ModelJson, c_feat: usize, reg: usize) -> std::result::Result<(), String> {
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
        ("rpn", &m.tensors.rpn, rpn_io(cfg, c_feat, reg)),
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
    Ok(())
}
