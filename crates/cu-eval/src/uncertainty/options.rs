//! The analysis' options, validated once: [`ExplainOptions::new`] checks the values a user
//! gives (classes, matching threshold, bin width, sample frames) before any detection runs;
//! [`ExplainConfig::with_options`] adds the paths, once the detections exist.

use super::error::{ExplainError, Result};
use super::matching::MatchConfig;
use super::run::ExplainConfig;
use cu_core::kitti::ObjectType;
use std::path::PathBuf;

/// Sample views when the user names the frames (instead of the automatic 8).
pub const MAX_NAMED_SAMPLES: usize = 24;

/// The validated options of an analysis.
#[derive(Debug, Clone, PartialEq)]
pub struct ExplainOptions {
    /// Classes analysed (not empty).
    pub classes: Vec<ObjectType>,
    /// The 3D IoU to match at, in (0, 1].
    pub min_iou: f64,
    /// Distance bin width, metres (finite, > 0).
    pub bin_width: f64,
    /// Frames whose detections get sample views (not empty when given).
    pub frames: Option<Vec<String>>,
}

fn invalid(option: &'static str, msg: String) -> ExplainError {
    ExplainError::InvalidOption { option, msg }
}

/// The non-empty trimmed names of a comma-separated flag's values.
fn names(values: &[String]) -> Vec<String> {
    values
        .iter()
        .map(|v| v.trim().to_string())
        .filter(|v| !v.is_empty())
        .collect()
}

impl ExplainOptions {
    /// Validates the options as a user gives them (class names as typed).
    ///
    /// # Errors
    /// [`ExplainError::InvalidOption`] naming the option: no class, an IoU outside (0, 1], a
    /// bin width that is not a positive number, an empty frame list.
    pub fn new(
        classes: &[String],
        min_iou: f64,
        bin_width: f64,
        frames: Option<&[String]>,
    ) -> Result<Self> {
        let classes: Vec<ObjectType> = names(classes)
            .iter()
            .map(|c| ObjectType::parse(c))
            .collect();
        if classes.is_empty() {
            return Err(invalid("--classes", "names no class".into()));
        }
        if !(min_iou > 0.0 && min_iou <= 1.0) {
            return Err(invalid("--min-iou", format!("{min_iou} is not in (0, 1]")));
        }
        if !(bin_width > 0.0 && bin_width.is_finite()) {
            return Err(invalid(
                "--bin-width",
                format!("{bin_width} is not a positive number of metres"),
            ));
        }
        let frames = match frames {
            None => None,
            Some(f) => {
                let f = names(f);
                if f.is_empty() {
                    return Err(invalid("--frames", "names no frame".into()));
                }
                Some(f)
            }
        };
        Ok(Self {
            classes,
            min_iou,
            bin_width,
            frames,
        })
    }
}

impl ExplainConfig {
    /// The configuration of an analysis of `det_dir`'s sidecars with validated options.
    ///
    /// # Errors
    /// [`ExplainError::NotADirectory`] if `det_dir` is not a directory.
    pub fn with_options(
        root: PathBuf,
        split_file: PathBuf,
        det_dir: PathBuf,
        out_dir: PathBuf,
        opts: &ExplainOptions,
    ) -> Result<Self> {
        if !det_dir.is_dir() {
            return Err(ExplainError::NotADirectory {
                what: "detection directory",
                path: det_dir,
            });
        }
        let mut cfg = Self::new(root, split_file, det_dir, out_dir);
        cfg.classes.clone_from(&opts.classes);
        cfg.matching = MatchConfig {
            min_iou: opts.min_iou,
        };
        cfg.bin_width = opts.bin_width;
        if let Some(f) = &opts.frames {
            cfg.max_samples = MAX_NAMED_SAMPLES;
            cfg.frames = Some(f.clone());
        }
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| (*x).to_string()).collect()
    }

    #[test]
    fn each_bad_value_names_its_option() {
        let ok = ExplainOptions::new(&s(&["Car", " "]), 0.5, 5.0, None).unwrap();
        assert_eq!(ok.classes, vec![ObjectType::Car]);
        let cases: [(Result<ExplainOptions>, &str); 6] = [
            (ExplainOptions::new(&s(&[" "]), 0.5, 5.0, None), "--classes"),
            (
                ExplainOptions::new(&s(&["Car"]), 0.0, 5.0, None),
                "--min-iou",
            ),
            (
                ExplainOptions::new(&s(&["Car"]), f64::NAN, 5.0, None),
                "--min-iou",
            ),
            (
                ExplainOptions::new(&s(&["Car"]), 0.5, -1.0, None),
                "--bin-width",
            ),
            (
                ExplainOptions::new(&s(&["Car"]), 0.5, f64::INFINITY, None),
                "--bin-width",
            ),
            (
                ExplainOptions::new(&s(&["Car"]), 0.5, 5.0, Some(&s(&[""]))),
                "--frames",
            ),
        ];
        for (r, flag) in cases {
            let e = r.unwrap_err().to_string();
            assert!(e.starts_with(flag), "{e}");
        }
    }

    #[test]
    fn the_config_takes_the_options_and_checks_the_directory() {
        let opts = ExplainOptions::new(&s(&["Car"]), 0.3, 2.5, Some(&s(&["000001"]))).unwrap();
        let here = std::env::temp_dir();
        let cfg = ExplainConfig::with_options(
            here.clone(),
            here.join("val.txt"),
            here.clone(),
            here.join("out"),
            &opts,
        )
        .unwrap();
        assert_eq!(cfg.matching.min_iou, 0.3);
        assert_eq!(cfg.bin_width, 2.5);
        assert_eq!(cfg.max_samples, MAX_NAMED_SAMPLES);
        let missing = here.join("cu-no-such-detection-dir");
        let e = ExplainConfig::with_options(here.clone(), here.clone(), missing, here, &opts)
            .unwrap_err()
            .to_string();
        assert!(e.contains("cu-no-such-detection-dir"), "{e}");
    }
}
