//! Reading and validating a model bundle (`model.json`, `rpn.onnx`, `rcnn.onnx`): format
//! version, the sha256 of each graph, and the tensor lists against the bundle's own
//! configuration ([`crate::contract`]).

use crate::contract::{self, BinLayout, ModelJson};
use crate::error::{InferError, Result};
use cu_core::sidecar::BundleDigest;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// A validated model bundle, graphs held in memory.
#[derive(Debug, Clone)]
pub struct Bundle {
    /// The parsed `model.json`.
    pub model: ModelJson,
    /// Point feature channels `C` (from the RPN's `point_features [N, C]`).
    pub c_feat: usize,
    /// The RPN bin layout (model.json's `rpn.bins.layout`, checked).
    pub bins: BinLayout,
    /// Bytes of `rpn.onnx`.
    pub rpn_onnx: Vec<u8>,
    /// Bytes of `rcnn.onnx`.
    pub rcnn_onnx: Vec<u8>,
    /// sha256 (lower-case hex) of the `model.json` bytes.
    pub json_sha256: String,
    /// The bundle's identity ([`bundle_digest`]): carried in every sidecar, keys detection
    /// caches, and checked wherever calibration maps are applied.
    pub digest: BundleDigest,
    /// Where it came from (a directory, or a description of an embedded bundle).
    pub source: PathBuf,
}

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| InferError::Io {
        op: "read",
        path: path.into(),
        source: e,
    })
}

/// Hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let d = Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// The identity of a bundle given as its three files' bytes: [`BundleDigest::bundle`] over
/// the sha256 of `model.json` and of both graphs, [`BundleDigest::raw`] over the graphs and
/// `model.json` with its `calibration` key removed (re-serialised; `None` when `model_json`
/// is not a JSON object, and then it equals the bundle digest's inputs).
pub fn bundle_digest(model_json: &[u8], rpn: &[u8], rcnn: &[u8]) -> BundleDigest {
    let (g_rpn, g_rcnn) = (sha256_hex(rpn), sha256_hex(rcnn));
    let uncalibrated = match serde_json::from_slice::<serde_json::Value>(model_json) {
        Ok(serde_json::Value::Object(mut m)) => {
            m.remove("calibration");
            sha256_hex(serde_json::Value::Object(m).to_string().as_bytes())
        }
        _ => sha256_hex(model_json),
    };
    let of = |kind: &str, json: &str| {
        sha256_hex(
            format!(
                "cu {kind} digest 1\nmodel.json {json}\nrpn.onnx {g_rpn}\nrcnn.onnx {g_rcnn}\n"
            )
            .as_bytes(),
        )
    };
    BundleDigest {
        bundle: of("bundle", &sha256_hex(model_json)),
        raw: of("raw", &uncalibrated),
    }
}

impl Bundle {
    /// Reads and validates the bundle in `dir`.
    ///
    /// # Errors
    /// [`InferError::Io`] for a missing file, [`InferError::Bundle`] for a malformed
    /// `model.json` (a missing or unknown key), another format version, a graph whose sha256
    /// differs from the one recorded, semantics that disagree with the config or with cu-core
    /// (corner order, bins, NMS limits: [`contract::check_semantics`]), or tensor lists that
    /// do not follow from the configuration.
    pub fn load(dir: &Path) -> Result<Self> {
        if !dir.join("model.json").is_file() {
            return Err(InferError::bundle(
                "no model.json (a bundle is a directory with model.json, rpn.onnx, rcnn.onnx)",
                dir,
            ));
        }
        let json = read(&dir.join("model.json"))?;
        let rpn = read(&dir.join("rpn.onnx"))?;
        let rcnn = read(&dir.join("rcnn.onnx"))?;
        Self::from_parts(dir.to_path_buf(), &json, rpn, rcnn)
    }

    /// Validates a bundle given as bytes; `source` names it in errors (its `model.json`,
    /// `rpn.onnx` and `rcnn.onnx` are `source/<file>`).
    ///
    /// # Errors
    /// As [`Bundle::load`].
    pub fn from_parts(
        source: PathBuf,
        model_json: &[u8],
        rpn: Vec<u8>,
        rcnn: Vec<u8>,
    ) -> Result<Self> {
        let json_path = source.join("model.json");
        let value: serde_json::Value = serde_json::from_slice(model_json)
            .map_err(|e| InferError::bundle(format!("not JSON ({e})"), &json_path))?;
        let version = value.get("format_version").and_then(|v| v.as_u64());
        let want = u64::from(contract::FORMAT_VERSION);
        if version != Some(want) {
            let msg = match version {
                None => "no format_version (not a cumodels.export bundle)".to_string(),
                Some(v) if v > want => {
                    format!("format_version {v} is newer than this cu reads ({want}): update cu")
                }
                Some(v) => format!(
                    "format_version {v} is older than this cu reads ({want}): migrate it with \
                     `python -m cumodels.export --migrate --out {}`",
                    source.display()
                ),
            };
            return Err(InferError::bundle(msg, &json_path));
        }
        let model: ModelJson = serde_json::from_value(value)
            .map_err(|e| InferError::bundle(format!("unexpected content ({e})"), &json_path))?;
        for (name, bytes, want) in [
            ("rpn.onnx", &rpn, &model.sha256.rpn),
            ("rcnn.onnx", &rcnn, &model.sha256.rcnn),
        ] {
            let got = sha256_hex(bytes);
            if !got.eq_ignore_ascii_case(want) {
                return Err(InferError::bundle(
                    format!(
                        "sha256 {got} differs from model.json's {want} (corrupt or mismatched graph)"
                    ),
                    source.join(name),
                ));
            }
        }
        let checked = contract::check(&model).map_err(|m| InferError::bundle(m, &json_path))?;
        if let Some(c) = &model.calibration {
            c.validate()
                .map_err(|e| InferError::bundle(e.to_string(), &json_path))?;
            if model.rcnn.log_scales != cu_core::sidecar::LogScaleLayout::Corners24 {
                return Err(InferError::bundle(
                    format!(
                        "calibration: the bundle has a calibration section, but its log scales \
                         are {} (a calibration maps corner scales: corners24 only)",
                        model.rcnn.log_scales.name()
                    ),
                    &json_path,
                ));
            }
        }
        let digest = bundle_digest(model_json, &rpn, &rcnn);
        Ok(Self {
            model,
            c_feat: checked.c_feat,
            bins: checked.bins,
            rpn_onnx: rpn,
            rcnn_onnx: rcnn,
            json_sha256: sha256_hex(model_json),
            digest,
            source,
        })
    }

    /// What the RCNN's `log_scales` output means (`model.json` `rcnn.log_scales`).
    pub fn log_scales(&self) -> cu_core::sidecar::LogScaleLayout {
        self.model.rcnn.log_scales
    }

    /// What the sidecars of this bundle's uncertainty lack, if anything: no corner
    /// uncertainty (its log scales are not `corners24`), or no calibration (a `corners24`
    /// bundle without a `calibration` section writes raw values only); `None` for a
    /// calibrated corner-Laplace bundle.
    pub fn uncertainty_note(&self) -> Option<String> {
        let loss = self.model.loss.as_deref().unwrap_or("none (untrained)");
        match self.log_scales() {
            cu_core::sidecar::LogScaleLayout::Corners24 => match &self.model.calibration {
                Some(_) => None,
                None => Some(cu_core::sidecar::SidecarCalibration::none().note),
            },
            cu_core::sidecar::LogScaleLayout::Box7 => Some(format!(
                "the model was trained with loss {loss}: its log scales are of the 7 box residuals, not the corners; the sidecars carry those 7 raw log scales and no corner uncertainty"
            )),
            cu_core::sidecar::LogScaleLayout::Untrained => Some(format!(
                "the model's scale head was not trained (loss {loss}): the sidecars carry no uncertainty"
            )),
        }
    }

    /// The calibration a detector applies (model.json's `calibration`, validated).
    pub fn calibration(&self) -> Option<&cu_core::uncertainty_maps::CalibrationSection> {
        self.model.calibration.as_ref()
    }

    /// Short description: config name, training loss (or "untrained"), source, and the
    /// calibration when there is one.
    pub fn describe(&self) -> String {
        let cal = self
            .calibration()
            .map_or_else(String::new, |c| format!(", calibrated: {}", c.describe()));
        format!(
            "{} ({}) from {}{cal}",
            self.model.config_name,
            self.model.loss.as_deref().unwrap_or("untrained"),
            self.source.display()
        )
    }
}
