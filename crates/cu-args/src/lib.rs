//! The flags of the `cu` command line, as clap parses them: declarations and their `--help`
//! text, no behaviour (the low-level form; each command of cu-cli hands them to a library's
//! validating constructor). Apart from the binary, so that the binary is the dispatch and the
//! printing alone, and so that anything that needs the command line's shape (a test, a man
//! page or shell completions, `clap::CommandFactory`) has it without the binary.
//!
//! ```
//! use clap::Parser;
//! use cu_args::{Cli, Command};
//!
//! let cli = Cli::try_parse_from(["cu", "eval", "--data", "kitti", "--bootstrap", "1000", "-q"])?;
//! let Command::Eval(a) = cli.command else { unreachable!() };
//! assert_eq!((a.split.as_str(), a.boot.bootstrap, cli.quiet), ("val", Some(1000), true));
//! # Ok::<(), clap::Error>(())
//! ```
//!
//! The doc comments here are also the `--help` text, which names placeholders the way
//! command-line help does (`<SPLIT>`, `<id>.txt`); rustdoc would read those as HTML tags.
#![allow(rustdoc::invalid_html_tags)]

use clap::{Args, Parser, Subcommand, ValueEnum};
use cu_core::uncertainty_maps::{CalibrationMethod, Quantity};
use std::path::PathBuf;

/// cu: LiDAR 3D object detection with per-corner uncertainty, and an exact, fast KITTI
/// evaluator.
#[derive(Debug, Parser)]
#[command(name = "cu", version, about, propagate_version = true)]
pub struct Cli {
    /// Print no progress bar.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// KITTI AP (2D bbox, BEV, 3D, AOS; R11 and R40) of result files over a dataset split,
    /// exactly as the official devkit computes it.
    Eval(EvalArgs),
    /// Checks that every file of a split (labels, calibrations, velodyne scans) parses, and
    /// prints what the split holds.
    Check(CheckArgs),
    /// Generates a synthetic KITTI-layout dataset: HDL-64E-like full scans of procedural
    /// streets, exact labels (deterministic for given arguments on any machine).
    Synth(SynthArgs),
    /// Detects cars in velodyne scans with a model bundle (ONNX Runtime): per scan a KITTI
    /// result file and a JSON sidecar with corners, Laplace scales and recovered covariances.
    Detect(DetectArgs),
    /// The paper's uncertainty analysis over a split: figures (variance vs distance and IoU,
    /// KLD-UD, KLD-R, sample views), calibration, summary.json and summary.md.
    Explain(ExplainArgs),
    /// Fits a bundle's post-hoc calibration (the correlation-aware recovery's shares and the
    /// per-parameter and per-corner-axis maps) on a split that is not val, and writes a copy
    /// of the bundle whose model.json carries it; `cu detect` with that bundle then writes
    /// calibrated values beside the raw ones.
    Calibrate(CalibrateArgs),
}

/// Flags of `cu calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// KITTI object root (with training/{label_2,calib,velodyne} and ImageSets/).
    #[arg(long, value_name = "ROOT")]
    pub data: PathBuf,
    /// The calibration split: a name (ROOT/ImageSets/<SPLIT>.txt) or a path to an id list.
    /// Never val: a split named val, or sharing a frame with ROOT/ImageSets/val.txt, is
    /// refused.
    #[arg(long)]
    pub split: String,
    /// The model bundle to calibrate (a directory with model.json, rpn.onnx, rcnn.onnx).
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// Where to write the calibrated bundle (created; may be --model itself, then only its
    /// model.json is rewritten).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Sidecars of the split detected with --model (default: detect the split now, into
    /// --det-cache).
    #[arg(long, value_name = "DIR")]
    pub det: Option<PathBuf>,
    /// Without --det: where detection writes (default: cu-cache/<split>-<model hash>).
    #[arg(long, value_name = "DIR", conflicts_with = "det")]
    pub det_cache: Option<PathBuf>,
    /// Cross-fitting: --det's sidecars may also come from these bundles (comma-separated),
    /// e.g. the fold bundles of a cross-validation whose out-of-fold detections fit the maps
    /// of --model, retrained on every frame. Each must have --model's config and classes.
    #[arg(long, value_name = "DIR,...", value_delimiter = ',', requires = "det")]
    pub det_bundles: Vec<PathBuf>,
    /// The map `cu detect` applies: `isotonic` (the isotonic CDF map, Kuleshov et al. 2018;
    /// the sidecar carries its second moment as the calibrated variance, `cu explain --model`
    /// scores the map itself) or `scaling` (variance times k: the calibrated distribution
    /// stays Gaussian / Laplace).
    #[arg(long, value_enum, default_value = "isotonic")]
    pub method: Method,
    /// A detection counts when it is matched to a GT box at this 3D IoU.
    #[arg(long, default_value_t = 0.5, value_name = "IOU")]
    pub min_iou: f64,
    /// Leave these quantities unmapped (comma-separated: x y z h w l ry corner-x corner-y
    /// corner-z): their calibrated values are the raw ones. For the quantities whose maps,
    /// fitted on other drives, score worse than no map on held-out ones.
    #[arg(long, value_name = "Q,...", value_delimiter = ',', value_parser = Quantity::parse)]
    pub unmapped: Vec<Quantity>,
    /// How to name the dataset in model.json (default: --data as given).
    #[arg(long, value_name = "TEXT")]
    pub dataset: Option<String>,
}

/// `cu calibrate --method`. (Its values have no doc comments: clap would print them as a
/// list of their own in `--help`, where `--method`'s text describes them.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Method {
    // The isotonic CDF map.
    #[allow(missing_docs)]
    Isotonic,
    // Variance scaling.
    #[allow(missing_docs)]
    Scaling,
}

impl From<Method> for CalibrationMethod {
    fn from(m: Method) -> Self {
        match m {
            Method::Isotonic => Self::Isotonic,
            Method::Scaling => Self::Scaling,
        }
    }
}

/// Flags of `cu synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Dataset root to write (ROOT/training/{velodyne,label_2,calib}, ROOT/ImageSets).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 100)]
    pub frames: usize,
    /// Master seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Annotator-like noise on the train split's labels (val labels stay exact): `none`,
    /// `kitti` (centre errors along / across the line of sight growing with range, size and
    /// yaw errors, 2 % gross errors; crates/cu-sim/README.md gives the model and its sources)
    /// or `kitti:K` (its magnitudes times K).
    #[arg(long, default_value = "none", value_name = "MODEL", value_parser = cu_sim::LabelNoise::parse)]
    pub label_noise: cu_sim::LabelNoise,
    /// How far a Car's label box reaches above its roof, metres, in [0, 0.3]: each car's mesh
    /// is built this much lower than its label, as KITTI's boxes reach above a real car's
    /// highest return (crates/cu-sim/README.md). At 0 the roof is the label's top.
    #[arg(long, default_value_t = 0.0, value_name = "M")]
    pub car_roof_gap: f64,
    /// Share of frames listed in ImageSets/val.txt (the rest in train.txt).
    #[arg(long, default_value_t = 0.5, value_name = "F")]
    pub val_fraction: f64,
    /// Real layouts: frame i takes the objects (class, size, position, yaw) of the i-th label
    /// file of the KITTI root DIR (DIR/training/label_2, in the order of
    /// DIR/ImageSets/train.txt when present; cycled), and the street is built around them.
    #[arg(long, value_name = "DIR")]
    pub layouts: Option<PathBuf>,
    /// Write into a non-empty directory (files of the same names are replaced).
    #[arg(long)]
    pub overwrite: bool,
    /// Write only these frames of the --frames dataset, byte-identical to the full run's:
    /// `val:N` (the first N frames of the val split), `train:N`, `train:N,val:M`, or the
    /// path of an id list file (one 6-digit id a line). ImageSets/{train,val,trainval}.txt
    /// list only the frames written; `val:N` also writes ImageSets/val<N>.txt, `train:N`
    /// train<N>.txt.
    #[arg(long, value_name = "SPEC")]
    pub only: Option<String>,
}

/// Flags of `cu check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// KITTI object root (with training/{label_2,calib,velodyne} and ImageSets/).
    #[arg(long, value_name = "ROOT")]
    pub data: PathBuf,
    /// Split name (ROOT/ImageSets/<SPLIT>.txt) or a path to an id list.
    #[arg(long, default_value = "val")]
    pub split: String,
}

/// Flags of `cu eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// KITTI object root (with training/label_2 and ImageSets/).
    #[arg(long, value_name = "ROOT")]
    pub data: PathBuf,
    /// Split name (ROOT/ImageSets/<SPLIT>.txt) or a path to an id list.
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Directory of result files, one <id>.txt per frame (16 fields with score); a missing
    /// file means no detections. Without it, `cu eval` first runs `cu detect` on the split's
    /// scans (ROOT/training/velodyne) into the --det-cache directory.
    #[arg(long, value_name = "DIR")]
    pub pred: Option<PathBuf>,
    /// Without --pred: the model bundle to detect with (default: the embedded bundle, see
    /// `cu detect --help`).
    #[arg(long, value_name = "DIR", conflicts_with = "pred")]
    pub model: Option<PathBuf>,
    /// Without --pred: the detection cache, where detection writes its results and keeps
    /// them: a frame is detected again only when the model (its three files, calibration
    /// included), the score threshold, cu, or the frame's scan, calib or image changed
    /// (manifest DIR/cu-cache.json). Default: $XDG_CACHE_HOME/cu/detections/<split>-<hash>
    /// (or ~/.cache/...), the hash covering the data root's path and the model.
    #[arg(long, value_name = "DIR", conflicts_with = "pred")]
    pub det_cache: Option<PathBuf>,
    /// Also write the report as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Also diagnose the detections: per-GT recall by distance and difficulty (best BEV and
    /// 3D IoU, matched or not), false positives per frame by score and their causes, size,
    /// height, yaw and centre errors of the matched boxes, predicted vs GT size spread.
    /// Prints a short table per class and writes the full report (a JSON array, one entry
    /// per class) to FILE.
    #[arg(long, value_name = "FILE")]
    pub diagnose: Option<PathBuf>,
    /// Comma-separated classes to evaluate.
    #[arg(long, default_value = "Car,Pedestrian,Cyclist", value_delimiter = ',')]
    pub classes: Vec<String>,
    /// Also evaluate at OpenPCDet's looser overlaps (bbox / bev / 3d: Car 0.7 / 0.5 / 0.5,
    /// Pedestrian and Cyclist 0.5 / 0.25 / 0.25): a third block per class, "loose" in the JSON.
    #[arg(long, conflicts_with_all = ["bootstrap", "compare", "compare_model"])]
    pub loose: bool,
    /// Bootstrap resampling (--bootstrap, --groups, --seed).
    #[command(flatten)]
    pub boot: BootstrapArgs,
    /// Compare the result files of DIR (B) with --pred (A) on the same split: per class,
    /// metric and difficulty the AP difference B - A, with --bootstrap its paired interval
    /// (the same resamples for both) and the share of resamples where B is better, and the GT
    /// boxes found by one and not the other. A valid GT box of the difficulty is "found"
    /// when the devkit's first, threshold-free matching pass pairs it with a valid detection
    /// of the class (overlap above 0.7 for Car, 0.5 otherwise, in that metric), whatever its
    /// score. Prints the moderate R40 lines; --json gets everything, with the boxes' lists.
    #[arg(long, value_name = "DIR")]
    pub compare: Option<PathBuf>,
    /// As --compare, with B detected now by the bundle DIR (into its default detection
    /// cache, as --model without --det-cache).
    #[arg(long, value_name = "DIR", conflicts_with = "compare")]
    pub compare_model: Option<PathBuf>,
}

/// Flags of `cu detect`.
#[derive(Debug, Args)]
pub struct DetectArgs {
    /// Velodyne scans (.bin, float32 x y z reflectance).
    #[arg(required = true, value_name = "SCAN")]
    pub scans: Vec<PathBuf>,
    /// Model bundle directory (model.json, rpn.onnx, rcnn.onnx). Default: the bundle embedded
    /// in this binary, models/lite8k-roof5: the `lite` network trained with the
    /// corner-Laplace loss on synthetic KITTI-layout scans and fine-tuned with 100 real KITTI
    /// train scans, sampling 8192 points of the camera's view, its uncertainty calibrated on
    /// real frames
    /// (models/README.md has its AP and how it was trained).
    #[arg(long, value_name = "DIR")]
    pub model: Option<PathBuf>,
    /// Calibration: one file for every scan, or a directory of <id>.txt. Default: the calib
    /// beside each scan (.../velodyne/<id>.bin -> .../calib/<id>.txt).
    #[arg(long, value_name = "FILE|DIR")]
    pub calib: Option<PathBuf>,
    /// Output directory (created): <id>.txt (KITTI result, 16 fields) and <id>.json.
    #[arg(long, value_name = "DIR", default_value = "detections")]
    pub out: PathBuf,
    /// Keep detections with score >= T (default: the bundle's rcnn.score_thresh).
    #[arg(long, value_name = "T")]
    pub score_threshold: Option<f64>,
    /// Frames processed in parallel (default: the number of cores; one ONNX Runtime thread
    /// each).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Print the time of each stage per frame.
    #[arg(long)]
    pub timing: bool,
}

/// Flags of `cu explain`.
#[derive(Debug, Args)]
pub struct ExplainArgs {
    /// KITTI object root (with training/{label_2,calib,velodyne} and ImageSets/).
    #[arg(long, value_name = "ROOT")]
    pub data: PathBuf,
    /// Split name (ROOT/ImageSets/<SPLIT>.txt) or a path to an id list.
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Directory of `cu detect` outputs (<id>.json sidecars). Without it, `cu explain` first
    /// runs `cu detect` on the split's scans into the --det-cache directory.
    #[arg(long, value_name = "DIR")]
    pub det: Option<PathBuf>,
    /// Without --det: the model bundle to detect with (default: the embedded bundle). With
    /// --det: the bundle that wrote those sidecars, whose isotonic calibration maps (if any)
    /// then score the calibrated values (default: the embedded bundle's, if it wrote them).
    #[arg(long, value_name = "DIR")]
    pub model: Option<PathBuf>,
    /// Without --det: the detection cache (as `cu eval --det-cache`: only frames whose model
    /// or inputs changed are detected again; default $XDG_CACHE_HOME/cu/detections/...).
    #[arg(long, value_name = "DIR", conflicts_with = "det")]
    pub det_cache: Option<PathBuf>,
    /// Output directory (created).
    #[arg(long, value_name = "DIR", default_value = "explain")]
    pub out: PathBuf,
    /// Comma-separated frame ids whose detections get sample views (default: chosen
    /// automatically by KLD and difficulty).
    #[arg(long, value_name = "ID,...", value_delimiter = ',')]
    pub frames: Option<Vec<String>>,
    /// Comma-separated classes to analyse.
    #[arg(long, default_value = "Car", value_delimiter = ',')]
    pub classes: Vec<String>,
    /// 3D IoU at which a detection counts as matched to a ground-truth box.
    #[arg(long, default_value_t = 0.5, value_name = "IOU")]
    pub min_iou: f64,
    /// Width of the distance bins of the per-distance statistics and of Fig. 2a, metres.
    #[arg(
        long,
        default_value_t = 5.0,
        value_name = "M",
        allow_negative_numbers = true
    )]
    pub bin_width: f64,
    /// Also write a rerun recording (.rrd, open it with `rerun FILE`): one step of the
    /// `frame` timeline per frame with the points, ground-truth and predicted boxes, corner
    /// uncertainties, per-box labels and per-frame scalars, in the camera rect frame. Needs a
    /// cu built with the `rerun` feature (the default).
    #[arg(long, value_name = "FILE")]
    pub rrd: Option<PathBuf>,
    /// Bootstrap resampling (--bootstrap, --groups, --seed).
    #[command(flatten)]
    pub boot: BootstrapArgs,
}

/// The bootstrap flags of `cu eval` and `cu explain`.
#[derive(Debug, Clone, clap::Args)]
pub struct BootstrapArgs {
    /// Bootstrap intervals: resample the split's frames (with --groups, its groups) N times
    /// with replacement. `cu eval` prints every AP with its 95 % percentile interval
    /// (`43.13 [35.6, 49.9]`; --json gets "interval" and "bootstrap" beside the usual keys);
    /// `cu explain` says of each of the paper's claims "holds", "does not hold" or "undecided
    /// at this sample size" (summary.json gets "claims_interval") and gives the calibration
    /// scores of the matched boxes (ECE, mean z², 90 % coverage) with intervals
    /// ("recalibrated_interval"). Deterministic for a given --seed.
    #[arg(long, value_name = "N")]
    pub bootstrap: Option<usize>,
    /// With --bootstrap: resample whole groups of frames, such as drives. FILE has lines
    /// `<frame id> <group>` (blank and `#` lines skipped) and must list every frame of the
    /// split.
    #[arg(long, value_name = "FILE", requires = "bootstrap")]
    pub groups: Option<PathBuf>,
    /// Seed of the --bootstrap resamples.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;
    use clap::error::ErrorKind;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("cu").chain(args.iter().copied()))
    }

    #[test]
    fn the_command_line_is_consistent() {
        // clap's own checks: no two flags of one name or short, every `conflicts_with` and
        // `requires` names an existing flag, every default parses.
        Cli::command().debug_assert();
    }

    #[test]
    fn typed_values_are_parsed_and_bad_ones_refused() {
        let cli = parse(&[
            "calibrate",
            "--data",
            "d",
            "--split",
            "train",
            "--model",
            "m",
            "--out",
            "o",
            "--det",
            "s",
            "--method",
            "scaling",
            "--unmapped",
            "x,corner-y",
        ])
        .unwrap();
        let Command::Calibrate(a) = cli.command else {
            panic!("not calibrate")
        };
        assert_eq!(a.method, Method::Scaling);
        assert_eq!(
            CalibrationMethod::from(a.method),
            CalibrationMethod::Scaling
        );
        assert_eq!(
            a.unmapped,
            vec![
                Quantity::parse("x").unwrap(),
                Quantity::parse("corner-y").unwrap()
            ]
        );
        let base = [
            "calibrate",
            "--data",
            "d",
            "--split",
            "t",
            "--model",
            "m",
            "--out",
            "o",
        ];
        let bad = |extra: &[&str]| {
            let v: Vec<&str> = base.iter().chain(extra).copied().collect();
            parse(&v).unwrap_err().kind()
        };
        assert_eq!(bad(&["--unmapped", "yaw"]), ErrorKind::ValueValidation);
        assert_eq!(bad(&["--method", "platt"]), ErrorKind::InvalidValue);
        // --det-bundles needs --det; --det-cache conflicts with it.
        assert_eq!(
            bad(&["--det-bundles", "a,b"]),
            ErrorKind::MissingRequiredArgument
        );
        assert_eq!(
            bad(&["--det", "s", "--det-cache", "c"]),
            ErrorKind::ArgumentConflict
        );
    }

    #[test]
    fn flags_that_exclude_each_other_are_refused() {
        let kind = |args: &[&str]| parse(args).unwrap_err().kind();
        let eval = ["eval", "--data", "d"];
        let with = |extra: &[&'static str]| eval.iter().chain(extra).copied().collect::<Vec<_>>();
        assert_eq!(
            kind(&with(&["--loose", "--bootstrap", "10"])),
            ErrorKind::ArgumentConflict
        );
        assert_eq!(
            kind(&with(&["--pred", "p", "--model", "m"])),
            ErrorKind::ArgumentConflict
        );
        assert_eq!(
            kind(&with(&["--groups", "g"])),
            ErrorKind::MissingRequiredArgument
        );
        assert_eq!(
            kind(&with(&["--compare", "b", "--compare-model", "m"])),
            ErrorKind::ArgumentConflict
        );
        assert_eq!(kind(&["detect"]), ErrorKind::MissingRequiredArgument);
        assert_eq!(
            kind(&["synth", "--out", "o", "--label-noise", "loud"]),
            ErrorKind::ValueValidation
        );
    }

    #[test]
    #[allow(clippy::float_cmp)] // values parsed from text, compared exactly
    fn defaults_and_the_global_quiet_flag() {
        let cli = parse(&["explain", "--data", "d", "--bin-width", "-1", "--quiet"]).unwrap();
        assert!(cli.quiet);
        let Command::Explain(a) = cli.command else {
            panic!("not explain")
        };
        // A negative bin width reaches the library's validation (which names the flag)
        // instead of being read as a flag by clap.
        assert_eq!(a.bin_width, -1.0);
        assert_eq!(
            (a.split.as_str(), a.min_iou, a.classes.as_slice()),
            ("val", 0.5, &["Car".to_string()][..])
        );
        let Command::Detect(d) = parse(&["-q", "detect", "a.bin", "b.bin"]).unwrap().command else {
            panic!("not detect")
        };
        assert_eq!(d.scans.len(), 2);
        assert_eq!(d.out, PathBuf::from("detections"));
    }
}
