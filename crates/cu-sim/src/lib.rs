//! `cu-sim`: a synthetic LiDAR dataset in KITTI layout.
//!
//! Procedural street scenes ([`scene`]) of triangle meshes (buildings, poles, trees, a
//! ground with curbs, slope and bumps; cars and vans with bodies, cabins and wheels;
//! pedestrians and cyclists with limbs, [`actors`]) are scanned by a simulated Velodyne
//! HDL-64E ([`sensor`]: parry3d BVH ray casting, beams in parallel with rayon, range noise,
//! dropout, reflectance from incidence angle and material). Labels ([`label`]) are the
//! exact tight boxes in the camera rect frame of a real KITTI calibration, with 2D boxes,
//! truncation, ray-traced occlusion levels and DontCare regions.
//!
//! Entry points: [`generate_frame`] builds one frame in memory, [`synthesize`] writes a
//! dataset:
//!
//! ```text
//! ROOT/training/velodyne/NNNNNN.bin   float32 x y z r, LiDAR frame, full 360 degrees
//! ROOT/training/label_2/NNNNNN.txt    KITTI labels (camera rect frame)
//! ROOT/training/calib/NNNNNN.txt      the calibration used
//! ROOT/ImageSets/{train,val,trainval}.txt
//! ```
//!
//! [`SynthConfig::only`] ([`FrameSelection`], `cu synth --only`) writes a subset of the
//! frames, byte-identical to the same frames of the full run.
//!
//! Every random number derives from `(seed, frame index)` (ChaCha8 for the scene, a
//! counter-based generator per ray for the sensor), and trigonometry goes through the
//! pure-Rust `libm` ([`math`]), so the files are byte-identical for any thread count.

#![cfg_attr(test, allow(clippy::float_cmp))]

pub mod actors;
pub mod error;
pub mod label;
pub mod layout;
pub mod math;
pub mod mesh;
pub mod realism;
pub mod scene;
pub mod select;
pub mod sensor;
pub mod summary;

pub use actors::ActorKind;
pub use error::SimError;
pub use label::{ActorTruth, LabelConfig, LabelNoise, LabelStatus};
pub use scene::{Actor, Scene};
pub use select::FrameSelection;
pub use sensor::{Scan, SensorConfig};
pub use summary::Summary;

use cu_core::KittiRoot;
use cu_core::calib::Calib;
use cu_core::kitti::{self, Object, ObjectType};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// The default calibration: KITTI object training frame 000001's calib file, verbatim.
pub const KITTI_CALIB: &str = include_str!("../data/kitti_calib_000001.txt");

/// The default calibration, parsed ([`KITTI_CALIB`]).
pub fn default_calib() -> Result<Calib, SimError> {
    Ok(Calib::parse(
        KITTI_CALIB,
        Path::new("cu-sim/data/kitti_calib_000001.txt"),
    )?)
}

/// The largest [`label::LabelConfig::car_roof_gap`], metres: the roof stays above the belt
/// line (at most 0.59 h) for every car height the sampling allows (at least 1.526 - 2.5 x
/// 0.14 = 1.18 m).
pub const MAX_CAR_ROOF_GAP: f64 = 0.3;

/// Everything that determines a synthetic dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    /// Dataset root to write (`ROOT` in the crate docs).
    pub out: PathBuf,
    /// Number of frames of the dataset, >= 1 (with [`SynthConfig::only`], of the full run
    /// the subset is taken from).
    pub frames: usize,
    /// Master seed.
    pub seed: u64,
    /// Share of frames in `val.txt`, in [0, 1]; the others are in `train.txt`.
    pub val_fraction: f64,
    /// Write into a non-empty `out` (files of the same names are replaced atomically).
    pub overwrite: bool,
    /// Write only these frames of the dataset (`None`: all `frames`). Each is
    /// byte-identical to the same frame of the full run; the split lists list only the
    /// frames written ([`synthesize_until`]).
    pub only: Option<FrameSelection>,
    /// The LiDAR.
    pub sensor: SensorConfig,
    /// Labelling rules and annotation noise.
    pub labels: LabelConfig,
    /// Calibration; `None` for [`KITTI_CALIB`] (written verbatim).
    pub calib: Option<Calib>,
    /// Half size of the static scene around the sensor, metres.
    pub scene_extent: f64,
    /// Real layouts ([`layout`]): frame `i` takes the objects of layout `i mod n` and the
    /// street is built around them; empty for procedural scenes.
    pub layouts: Vec<layout::Layout>,
}

impl SynthConfig {
    /// Defaults: 100 frames, seed 0, half of them in val, no overwrite, KITTI's sensor and
    /// calibration, exact labels.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        Self {
            out: out.into(),
            frames: 100,
            seed: 0,
            val_fraction: 0.5,
            overwrite: false,
            only: None,
            sensor: SensorConfig::hdl64(),
            labels: LabelConfig::default(),
            calib: None,
            scene_extent: 100.0,
            layouts: Vec::new(),
        }
    }

    /// Checks the documented ranges (and that [`SynthConfig::only`] fits the dataset).
    pub fn validate(&self) -> Result<(), SimError> {
        self.sensor.validate()?;
        let n = &self.labels.noise;
        if self.frames == 0 {
            return Err(SimError::Config("frames must be at least 1".into()));
        }
        if !(0.0..=1.0).contains(&self.val_fraction) {
            return Err(SimError::Config(format!(
                "val fraction must be in [0, 1], got {}",
                self.val_fraction
            )));
        }
        n.validate().map_err(SimError::Config)?;
        if !(0.0..=MAX_CAR_ROOF_GAP).contains(&self.labels.car_roof_gap) {
            return Err(SimError::Config(format!(
                "car roof gap must be in [0, {MAX_CAR_ROOF_GAP}] m, got {}",
                self.labels.car_roof_gap
            )));
        }
        if !(self.scene_extent.is_finite() && self.scene_extent >= 20.0) {
            return Err(SimError::Config(format!(
                "scene extent must be at least 20 m, got {}",
                self.scene_extent
            )));
        }
        if let Some(sel) = &self.only {
            sel.resolve(self.frames, |i| self.is_val(i))?;
        }
        Ok(())
    }

    /// The indices of the frames a run writes, ascending: `0..frames`, or those of
    /// [`SynthConfig::only`] ([`FrameSelection::resolve`]).
    pub fn selected_frames(&self) -> Result<Vec<usize>, SimError> {
        match &self.only {
            None => Ok((0..self.frames).collect()),
            Some(sel) => sel.resolve(self.frames, |i| self.is_val(i)),
        }
    }

    /// True if frame `index` belongs to the val split: `round(frames * val_fraction)`
    /// frames, spread evenly.
    ///
    /// ```
    /// use cu_sim::SynthConfig;
    ///
    /// let mut cfg = SynthConfig::new("out");
    /// cfg.frames = 10;
    /// cfg.val_fraction = 0.3;
    /// let val: Vec<usize> = (0..10).filter(|&i| cfg.is_val(i)).collect();
    /// assert_eq!(val, [3, 6, 9]);
    /// ```
    pub fn is_val(&self, index: usize) -> bool {
        let f = self.val_fraction;
        ((index + 1) as f64 * f).floor() > (index as f64 * f).floor()
    }
}

/// The seed of frame `index` of a dataset with master seed `seed`.
pub fn frame_seed(seed: u64, index: usize) -> u64 {
    sensor::splitmix(seed ^ sensor::splitmix(index as u64 ^ 0x00c0_ffee_0000_0000))
}

/// One simulated frame in memory.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Frame index.
    pub index: usize,
    /// The scene that was scanned.
    pub scene: Scene,
    /// The scan.
    pub scan: Scan,
    /// Ground truth per actor (same order as `scene.actors`).
    pub truth: Vec<ActorTruth>,
    /// The label file's lines, in order.
    pub objects: Vec<Object>,
}

/// Builds frame `index` of the dataset `cfg` (scene, scan, labels); writes nothing.
///
/// ```
/// use cu_core::kitti::ObjectType;
/// use cu_sim::{LabelStatus, SensorConfig, SynthConfig, generate_frame};
///
/// let mut cfg = SynthConfig::new("unused: nothing is written");
/// // A coarse sensor keeps the example fast: 16 beams, 1 firing per degree.
/// cfg.sensor = SensorConfig { beams: 16, columns: 360, ..SensorConfig::hdl64() };
/// let frame = generate_frame(&cfg, 7)?;
/// assert_eq!(frame.index, 7);
/// assert_eq!(frame.scan.points.len(), frame.scan.owners.len());
/// assert!(!frame.scan.points.is_empty());
/// // One truth per actor, pointing at its label line (a class or DontCare) when in view.
/// assert_eq!(frame.truth.len(), frame.scene.actors.len());
/// for t in &frame.truth {
///     match t.status {
///         LabelStatus::Labelled(line) => assert_ne!(frame.objects[line].kind, ObjectType::DontCare),
///         LabelStatus::DontCare(line) => assert_eq!(frame.objects[line].kind, ObjectType::DontCare),
///         LabelStatus::OutOfView => {}
///     }
/// }
/// // Frames derive from (seed, index) alone.
/// let again = generate_frame(&cfg, 7)?;
/// assert_eq!(again.scan.points, frame.scan.points);
/// # Ok::<(), cu_sim::SimError>(())
/// ```
pub fn generate_frame(cfg: &SynthConfig, index: usize) -> Result<Frame, SimError> {
    let calib = match &cfg.calib {
        Some(c) => c.clone(),
        None => default_calib()?,
    };
    generate_frame_with(cfg, &calib, index)
}

fn generate_frame_with(cfg: &SynthConfig, calib: &Calib, index: usize) -> Result<Frame, SimError> {
    let seed = frame_seed(cfg.seed, index);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let layout = match cfg.layouts.len() {
        0 => None,
        n => cfg.layouts.get(index % n).map(|l| l.objects.as_slice()),
    };
    let scene = scene::build_scene_with(
        &mut rng,
        cfg.sensor.height,
        cfg.scene_extent,
        layout,
        cfg.labels.car_roof_gap,
    );
    let caster = sensor::SceneCaster::new(&scene)?;
    let scan = sensor::scan(&cfg.sensor, &scene, &caster, seed);
    let mut returns = vec![0usize; scene.actors.len()];
    for &o in &scan.owners {
        if let Some(r) = returns.get_mut(o as usize) {
            *r += 1;
        }
    }
    let lc = &cfg.labels;
    // Which actors the camera sees (cheap), then ray-traced visibility for those only.
    let boxes: Vec<_> = scene
        .actors
        .iter()
        .map(|a| label::actor_box(a, calib))
        .collect();
    let in_view: Vec<Option<(cu_core::calib::Rect, f64)>> = boxes
        .iter()
        .map(|b| label::image_box(calib, b, lc.image_size))
        .collect();
    let vis: Vec<(usize, usize)> = (0..scene.actors.len())
        .into_par_iter()
        .map(|k| {
            if in_view[k].is_some() {
                label::visibility(&scene, &caster, k, lc.occlusion_grid, cfg.sensor.max_range)
            } else {
                Ok((0, 0))
            }
        })
        .collect::<Result<_, _>>()?;
    let mut noise_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6e6f_6973_6500_0000);
    let mut labelled = Vec::new();
    let mut dont_care = Vec::new();
    let mut truth = Vec::with_capacity(scene.actors.len());
    for (k, a) in scene.actors.iter().enumerate() {
        let (visible, total) = vis[k];
        let frac = if total > 0 {
            visible as f64 / total as f64
        } else {
            0.0
        };
        let mut trunc = 0.0;
        if let Some((rect, t)) = in_view[k] {
            trunc = t;
            // A real layout's objects were labelled by KITTI's annotators: only the scan
            // (returns and visibility) decides, not range, image height or truncation.
            let real = layout.is_some();
            let far = !real && boxes[k].ground_range() > lc.max_range;
            let small = !real && rect.height() < lc.min_height_px;
            let sparse = returns[k] < lc.min_points || visible == 0;
            let cut = !real && t > lc.max_truncation;
            let line = if far || small || sparse || cut {
                None
            } else {
                // Annotation noise on train labels only: val stays exact.
                let b = if lc.noise.is_zero() || cfg.is_val(index) {
                    boxes[k]
                } else {
                    label::jitter(&boxes[k], &lc.noise, &mut noise_rng)
                };
                label::object_line(
                    a.kind.object_type(),
                    &b,
                    lc.occlusion_level(frac),
                    calib,
                    lc.image_size,
                )
            };
            match line {
                Some(o) => labelled.push((k, o)),
                None => dont_care.push((k, label::dont_care(round_rect(&rect)))),
            }
        }
        truth.push(ActorTruth {
            box3: boxes[k],
            returns: returns[k],
            unoccluded_rays: total,
            visible_rays: visible,
            visible_fraction: frac,
            truncation: trunc,
            status: LabelStatus::OutOfView,
        });
    }
    let mut objects = Vec::with_capacity(labelled.len() + dont_care.len());
    for (k, o) in labelled {
        truth[k].status = LabelStatus::Labelled(objects.len());
        objects.push(o);
    }
    for (k, o) in dont_care {
        truth[k].status = LabelStatus::DontCare(objects.len());
        objects.push(o);
    }
    Ok(Frame {
        index,
        scene,
        scan,
        truth,
        objects,
    })
}

fn round_rect(r: &cu_core::calib::Rect) -> cu_core::calib::Rect {
    let f = |v: f64| (v * 100.0).round() / 100.0;
    cu_core::calib::Rect {
        x1: f(r.x1),
        y1: f(r.y1),
        x2: f(r.x2),
        y2: f(r.y2),
    }
}

/// Files of one frame, ready to be written.
struct FrameFiles {
    id: String,
    velodyne: Vec<u8>,
    label: String,
    points: usize,
    kinds: Vec<ObjectType>,
}

/// Threads that write files: an atomic write waits for the disk (`fsync`), so writing on
/// threads of their own keeps the rayon workers casting rays.
const WRITERS: usize = 4;

/// Generates the frames `indices` on the rayon pool and writes them on [`WRITERS`] threads;
/// returns `(points, label types)` per frame written.
fn write_frames(
    cfg: &SynthConfig,
    indices: &[usize],
    calib: &Calib,
    calib_text: &str,
    root: &KittiRoot,
    stop: &AtomicBool,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<(usize, Vec<ObjectType>)>, SimError> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<FrameFiles>(2 * WRITERS);
    // Writers share the receiver; when the last one stops, it drops the receiver and the
    // producers' sends fail instead of blocking.
    let rx = std::sync::Arc::new(std::sync::Mutex::new(rx));
    let done = AtomicUsize::new(0);
    let total = indices.len();
    let written = std::sync::Mutex::new(Vec::with_capacity(total));
    let first_error = std::sync::Mutex::new(None::<SimError>);
    let record = |e: SimError| {
        if let Ok(mut slot) = first_error.lock() {
            slot.get_or_insert(e);
        }
    };
    std::thread::scope(|scope| {
        for _ in 0..WRITERS {
            let rx = std::sync::Arc::clone(&rx);
            let (written, done, first_error, record) = (&written, &done, &first_error, &record);
            scope.spawn(move || {
                loop {
                    // Keep draining after an error so that the producers never block.
                    let job = match rx.lock() {
                        Ok(r) => r.recv(),
                        Err(_) => return,
                    };
                    let Ok(job) = job else { return };
                    let failed = first_error.lock().map_or(true, |e| e.is_some());
                    if failed {
                        continue;
                    }
                    let id = &job.id;
                    let res = kitti::write_atomic(&root.velodyne(id), &job.velodyne)
                        .and_then(|_| kitti::write_atomic(&root.label(id), job.label.as_bytes()))
                        .and_then(|_| kitti::write_atomic(&root.calib(id), calib_text.as_bytes()));
                    match res {
                        Ok(()) => {
                            if let Ok(mut w) = written.lock() {
                                w.push((job.points, job.kinds));
                            }
                            let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                            progress(n, total);
                        }
                        Err(e) => record(e.into()),
                    }
                }
            });
        }
        drop(rx);
        let produced = indices
            .par_iter()
            .try_for_each_with(tx, |tx, &i| -> Result<(), SimError> {
                // Asked to stop: start no more frames (the queued ones are still written).
                if stop.load(Ordering::SeqCst) {
                    return Ok(());
                }
                let f = generate_frame_with(cfg, calib, i)?;
                let job = FrameFiles {
                    id: frame_id(i),
                    velodyne: kitti::encode_velodyne(&f.scan.points),
                    label: kitti::format_objects(&f.objects),
                    points: f.scan.points.len(),
                    kinds: f.objects.into_iter().map(|o| o.kind).collect(),
                };
                // A closed channel means every writer has gone: stop producing.
                tx.send(job)
                    .map_err(|_| SimError::Config("file writers stopped".into()))
            });
        if let Err(e) = produced {
            record(e);
        }
    });
    if let Some(e) = first_error.into_inner().ok().flatten() {
        return Err(e);
    }
    Ok(written.into_inner().unwrap_or_default())
}

/// What [`synthesize`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthReport {
    /// The dataset root.
    pub out: PathBuf,
    /// Frames written.
    pub frames: usize,
    /// Frames in `train.txt` (the train frames written).
    pub train: usize,
    /// Frames in `val.txt` (the val frames written).
    pub val: usize,
    /// The split lists written, by name (`train`, `val`, `trainval`, then any of
    /// [`FrameSelection::extra_lists`], e.g. `val500`).
    #[serde(default)]
    pub lists: Vec<String>,
    /// LiDAR points written in all.
    pub points: usize,
    /// Label lines per KITTI type (DontCare included), over all frames.
    pub objects: BTreeMap<String, usize>,
}

/// The file name stem of frame `index` (`000042`).
pub use cu_core::layout::index_id as frame_id;

fn ensure_dir(p: &Path) -> Result<(), SimError> {
    std::fs::create_dir_all(p).map_err(|e| SimError::io("create directory", p, e))
}

/// Writes the dataset of `cfg` (frames in parallel on the current rayon pool) and calls
/// `progress(done, total)` after each frame (`total`: the frames to write). Refuses a
/// non-empty `cfg.out` unless `cfg.overwrite`; every file is written atomically.
///
/// With [`SynthConfig::only`] only the selected frames are written, and the split lists
/// list only them: `train.txt` / `val.txt` the written frames of each split, `trainval.txt`
/// both, plus `train<N>.txt` / `val<M>.txt` for a `train:N` / `val:M` selection. Lists
/// always describe this run's frames: a run into an existing root (`overwrite`) rewrites
/// `train.txt`, `val.txt` and `trainval.txt` to this run's frames (frame files of earlier
/// runs stay on disk, unlisted; other lists such as an earlier `val500.txt` are left as
/// they are). To list frames of several selections together, select them in one run.
pub fn synthesize(
    cfg: &SynthConfig,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SynthReport, SimError> {
    synthesize_until(cfg, &AtomicBool::new(false), progress)
}

/// [`synthesize`], stopping early once `stop` is set (by a signal handler, say): no frame is
/// started after that, the frames already generated are written whole (each of their three
/// files complete, no temporary file left), the split lists are not written, and the result
/// is [`SimError::Interrupted`].
pub fn synthesize_until(
    cfg: &SynthConfig,
    stop: &AtomicBool,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SynthReport, SimError> {
    cfg.validate()?;
    let calib = match &cfg.calib {
        Some(c) => c.clone(),
        None => default_calib()?,
    };
    let calib_text = match &cfg.calib {
        Some(c) => c.to_kitti_string(),
        None => KITTI_CALIB.to_string(),
    };
    if cfg.out.exists() && !cfg.overwrite {
        let mut entries =
            std::fs::read_dir(&cfg.out).map_err(|e| SimError::io("read directory", &cfg.out, e))?;
        if entries.next().is_some() {
            return Err(SimError::NotEmpty {
                path: cfg.out.clone(),
            });
        }
    }
    let root = KittiRoot::new(&cfg.out);
    for d in [
        root.velodyne_dir(),
        root.label_dir(),
        root.calib_dir(),
        root.splits_dir(),
    ] {
        ensure_dir(&d)?;
    }
    let indices = cfg.selected_frames()?;
    let per_frame = write_frames(cfg, &indices, &calib, &calib_text, &root, stop, progress)?;
    if stop.load(Ordering::SeqCst) {
        return Err(SimError::Interrupted {
            written: per_frame.len(),
            frames: indices.len(),
            path: cfg.out.clone(),
        });
    }
    let mut train = String::new();
    let mut val = String::new();
    let mut all = String::new();
    let (mut n_train, mut n_val) = (0, 0);
    for &i in &indices {
        let line = format!("{}\n", frame_id(i));
        if cfg.is_val(i) {
            val.push_str(&line);
            n_val += 1;
        } else {
            train.push_str(&line);
            n_train += 1;
        }
        all.push_str(&line);
    }
    let mut lists: Vec<(String, &String)> = vec![
        ("train".into(), &train),
        ("val".into(), &val),
        ("trainval".into(), &all),
    ];
    let extra = cfg
        .only
        .as_ref()
        .map(FrameSelection::extra_lists)
        .unwrap_or_default();
    for (name, is_val) in extra {
        // A `train:N` / `val:M` run writes exactly the first N / M frames of the split.
        lists.push((name, if is_val { &val } else { &train }));
    }
    for (name, text) in &lists {
        kitti::write_atomic(&root.split_list(name), text.as_bytes())?;
    }
    let written = per_frame.len();
    let mut objects = BTreeMap::new();
    let mut points = 0;
    for (n, kinds) in per_frame {
        points += n;
        for k in kinds {
            *objects.entry(k.as_str().to_string()).or_insert(0) += 1;
        }
    }
    Ok(SynthReport {
        out: cfg.out.clone(),
        frames: written,
        train: n_train,
        val: n_val,
        lists: lists.into_iter().map(|(name, _)| name).collect(),
        points,
        objects,
    })
}
