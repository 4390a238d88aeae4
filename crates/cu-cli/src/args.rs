//! Command-line flags, as parsed by clap (the low-level form; each command validates them).

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

/// cu: LiDAR 3D object detection with per-corner uncertainty, and an exact, fast KITTI
/// evaluator.
#[derive(Debug, Parser)]
#[command(name = "cu", version, about, propagate_version = true)]
pub struct Cli {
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
    /// Print no progress bar.
    #[arg(long, short)]
    pub quiet: bool,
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
    /// file means no detections.
    #[arg(long, value_name = "DIR")]
    pub pred: PathBuf,
    /// Also write the report as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Comma-separated classes to evaluate.
    #[arg(long, default_value = "Car,Pedestrian,Cyclist", value_delimiter = ',')]
    pub classes: Vec<String>,
    /// Print no progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}
