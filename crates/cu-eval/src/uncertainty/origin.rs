//! Which bundle wrote a directory of sidecars, and whether a bundle's calibration maps may be
//! applied to them.
//!
//! A sidecar names its bundle by [`BundleDigest`]s (over both graphs and `model.json`, the
//! calibration maps included), not by a graph's hash: two bundles can share `rpn.onnx` (a
//! stage-2 retrain keeps stage 1), and their maps differ. [`ExplainConfig::use_bundle_maps`]
//! decides whether a bundle's maps apply to a directory; [`super::analyse`] then checks every
//! sidecar it reads against [`ExplainConfig::bundle`].

use super::error::{ExplainError, Result};
use super::input::read_sidecar;
use super::run::ExplainConfig;
use cu_core::sidecar::{BundleDigest, DigestLevel, SidecarModel};
use cu_core::uncertainty_maps::CalibrationSection;
use std::path::Path;

/// A bundle as the analysis knows it: its name, identity and calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct BundleRef {
    /// Where it came from (a directory, or `<embedded ...>`), for messages.
    pub source: String,
    /// Its identity.
    pub digest: BundleDigest,
    /// Its calibration maps (`None`: uncalibrated).
    pub calibration: Option<CalibrationSection>,
}

/// The bundle every sidecar of an analysis must come from ([`ExplainConfig::bundle`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RequiredBundle {
    /// Where it came from, for messages.
    pub source: String,
    /// Its identity.
    pub digest: BundleDigest,
    /// Which digest must agree: [`DigestLevel::Bundle`] to apply its maps,
    /// [`DigestLevel::Raw`] to fit new ones (`cu calibrate`).
    pub level: DigestLevel,
    /// Other bundles whose sidecars are accepted too, as `(source, digest)`: the fold
    /// bundles of a cross-validation, whose out-of-fold detections fit the maps of the
    /// bundle retrained on every frame (cross-fitting, `cu calibrate --det-bundles`).
    pub also: Vec<(String, BundleDigest)>,
}

fn short(d: &str) -> &str {
    d.get(..12).unwrap_or(d)
}

/// How a sidecar's writer reads in a message.
fn describe(m: &SidecarModel) -> String {
    match &m.digest {
        Some(d) => format!(
            "{} (bundle digest {})",
            m.source.display(),
            short(&d.bundle)
        ),
        None => format!(
            "{} (a sidecar written before bundle digests)",
            m.source.display()
        ),
    }
}

impl RequiredBundle {
    /// The requirement of `bundle` at `level`.
    pub fn of(bundle: &BundleRef, level: DigestLevel) -> Self {
        Self {
            source: bundle.source.clone(),
            digest: bundle.digest.clone(),
            level,
            also: Vec::new(),
        }
    }

    /// Also accepts the sidecars of `others` (see [`RequiredBundle::also`]).
    pub fn or_any_of(mut self, others: &[BundleRef]) -> Self {
        self.also = others
            .iter()
            .map(|b| (b.source.clone(), b.digest.clone()))
            .collect();
        self
    }

    /// Checks that the sidecar at `path`, written by `model`, comes from this bundle.
    ///
    /// # Errors
    /// [`ExplainError::OtherBundle`] when its digest differs, or when it has none (written
    /// before digests: re-run `cu detect`).
    pub fn check(&self, model: &SidecarModel, path: &Path) -> Result<()> {
        let what = match self.level {
            DigestLevel::Bundle => "its calibration maps do not apply to them",
            DigestLevel::Raw => "maps fitted on them would not describe it",
        };
        let by_other = self
            .also
            .iter()
            .any(|(_, d)| model.written_by(d, self.level) == Some(true));
        let others = if self.also.is_empty() {
            String::new()
        } else {
            format!(
                " nor by any of {}",
                self.also
                    .iter()
                    .map(|(s, _)| s.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
        match model.written_by(&self.digest, self.level) {
            Some(true) => Ok(()),
            Some(false) if by_other => Ok(()),
            Some(false) => Err(ExplainError::OtherBundle {
                path: path.to_path_buf(),
                msg: format!(
                    "written by {}, not by {} (bundle digest {}){others}: {what}",
                    describe(model),
                    self.source,
                    short(&self.digest.bundle)
                ),
            }),
            None => Err(ExplainError::OtherBundle {
                path: path.to_path_buf(),
                msg: format!(
                    "written by {}, so it cannot be told whether {} wrote it ({what} unless it \
                     did); re-run `cu detect` with this cu",
                    describe(model),
                    self.source
                ),
            }),
        }
    }
}

impl ExplainConfig {
    /// Sets `bundle`'s calibration maps for the sidecars of [`ExplainConfig::det_dir`] (the
    /// split's frames `ids`), and requires every sidecar the analysis reads to be that
    /// bundle's ([`ExplainConfig::bundle`]).
    ///
    /// `named`: the user named the bundle (or it has just written the sidecars), so a
    /// sidecar of another bundle is an error. Otherwise (the embedded default with sidecars
    /// given alone) the maps are set only when the first sidecar of the split was written by
    /// `bundle`; if it was not, nothing is set and the returned note says so.
    ///
    /// # Errors
    /// With `named`, a first sidecar of another bundle or without a digest
    /// ([`RequiredBundle::check`]); an unreadable or malformed first sidecar.
    pub fn use_bundle_maps(
        &mut self,
        ids: &[String],
        bundle: BundleRef,
        named: bool,
    ) -> Result<Option<String>> {
        let required = RequiredBundle::of(&bundle, DigestLevel::Bundle);
        let mut first = None;
        for id in ids {
            let path = self.det_dir.join(format!("{id}.json"));
            if let Some(s) = read_sidecar(&path)? {
                first = Some((path, s.model));
                break;
            }
        }
        if let Some((path, model)) = &first
            && !named
            && model.written_by(&bundle.digest, DigestLevel::Bundle) != Some(true)
        {
            return Ok(Some(format!(
                "the sidecars in {} were written by {}, not by {}: its calibration maps are not \
                 applied, so calibrated values are not scored (name the bundle that wrote them \
                 with --model to score them): {}",
                self.det_dir.display(),
                describe(model),
                bundle.source,
                path.display()
            )));
        }
        if let Some((path, model)) = &first {
            required.check(model, path)?;
        }
        self.calibration = bundle.calibration;
        self.bundle = Some(required);
        Ok(None)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use cu_core::sidecar::GraphHashes;

    fn model(digest: Option<BundleDigest>) -> SidecarModel {
        SidecarModel {
            source: "models/a".into(),
            config: "lite8k".into(),
            loss: Some("corner-laplace".into()),
            // The same RPN for both bundles below, as a stage-2 retrain has.
            sha256: GraphHashes {
                rpn: "11".repeat(32),
                rcnn: "22".repeat(32),
            },
            digest,
            code: None,
        }
    }

    fn digest(b: &str, r: &str) -> BundleDigest {
        BundleDigest {
            bundle: b.repeat(64),
            raw: r.repeat(64),
        }
    }

    #[test]
    fn bundles_that_share_graph_hashes_are_told_apart_by_their_digest() {
        let a = digest("a", "r");
        let b = digest("b", "s");
        let side = model(Some(a.clone()));
        let req = |d: &BundleDigest, level| RequiredBundle {
            source: "models/b".into(),
            digest: d.clone(),
            level,
            also: Vec::new(),
        };
        let p = Path::new("det/000001.json");
        req(&a, DigestLevel::Bundle).check(&side, p).unwrap();
        let e = req(&b, DigestLevel::Bundle)
            .check(&side, p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("models/a") && e.contains("models/b") && e.ends_with("000001.json"),
            "{e}"
        );
        // A recalibrated copy of a (another bundle digest, the same raw one) may refit.
        let recal = digest("c", "r");
        req(&recal, DigestLevel::Raw).check(&side, p).unwrap();
        assert!(req(&recal, DigestLevel::Bundle).check(&side, p).is_err());
        // A sidecar without digests cannot be attributed.
        let old = model(None);
        let e = req(&a, DigestLevel::Bundle).check(&old, p).unwrap_err();
        assert!(matches!(e, ExplainError::OtherBundle { .. }));
        assert!(e.to_string().contains("re-run `cu detect`"), "{e}");
    }

    #[test]
    fn cross_fitting_accepts_the_named_fold_bundles_only() {
        let fold = |s: &str, d: &str| BundleRef {
            source: format!("fold{s}"),
            digest: digest(d, d),
            calibration: None,
        };
        let fin = fold("-all", "f");
        let req =
            RequiredBundle::of(&fin, DigestLevel::Raw).or_any_of(&[fold("0", "a"), fold("1", "b")]);
        let p = Path::new("oof/000002.json");
        req.check(&model(Some(digest("a", "a"))), p).unwrap();
        req.check(&model(Some(digest("b", "b"))), p).unwrap();
        req.check(&model(Some(digest("f", "f"))), p).unwrap();
        let e = req
            .check(&model(Some(digest("c", "c"))), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("nor by any of fold0, fold1"), "{e}");
        // Without a digest a sidecar is refused as before.
        assert!(req.check(&model(None), p).is_err());
    }
}
