//! The rerun recording of `cu explain` (`--rrd FILE`): one step of the sequence timeline
//! `frame` per frame of the split, openable with `rerun FILE`. It carries its own blueprint
//! ([`blueprint`]), so the viewer opens on the 3D scene rather than on one tile per entity.
//!
//! Everything 3D is logged under `camera_rect/`, which carries `ViewCoordinates::RDF` (the
//! KITTI camera rect frame of the whole workspace: x right, y down, z forward), so the viewer
//! shows the scene upright:
//!
//! - `camera_rect/points`: the scan's points in front of the camera ([`in_view`]), coloured by
//!   height (`-y`, viridis from 0.25 m below the ground to about 2.9 m above it);
//! - `camera_rect/gt`: the ground-truth boxes (DontCare left out), light grey for the
//!   analysed classes and dark grey for the others (grey on the viewer's dark background,
//!   where the figures' black would not show); class and difficulty in each box's label
//!   (hidden) and in the `class` / `difficulty` components;
//! - `camera_rect/pred/boxes`: the analysed detections, green when matched to a GT box and
//!   orange when not, labelled on the box with `#index score` only; the full numbers (score,
//!   IoU, KLD-UD, KLD-R, distance, total variance, points in the box, matched GT, difficulty)
//!   are per-box components ([`box_details`]) that the selection panel shows for the selected
//!   box;
//! - `camera_rect/pred/corners`: their 8 corners, with radius growing with the corner's
//!   standard deviation `sqrt(sum_j 2 b_kj^2)` (half of it, clamped to [0.04, 0.6] m) and
//!   coloured from blue (the box's least uncertain corner) to red (its most uncertain), as in
//!   the sample views;
//! - `camera_rect/cam2` (when the frame has `training/image_2/<id>.png`): camera 2, placed by
//!   the frame's P2 (`P2 = K [I | t]`: a translation of `-t` from the rect frame) with a
//!   `Pinhole` of `K` and the image's size; `camera_rect/cam2/image` holds the PNG and the GT
//!   and predicted boxes' edges projected through P2 (cu-core's [`Calib::visible_edges`],
//!   cut at the near plane) and clipped to the image, as 2D lines;
//! - `stats/*`: per-frame scalars (detections, matched, points, mean total variance, mean
//!   IoU, mean KLD-UD, mean KLD-R).
//!
//! This is the only module that uses the rerun SDK (behind the `rerun` feature of
//! cu-explain): it takes cu's types ([`FrameInput`], [`DetectionRecord`]) and converts at the
//! boundary.

use crate::colour::{BLUE_RED, VIRIDIS};
use crate::error::{RenderError, Result};
use cu_core::calib::NEAR_DEPTH;
use cu_core::kitti::ObjectType;
use cu_core::layout::KittiRoot;
use cu_core::{Box3, Calib, Vec3};
use cu_eval::uncertainty::ExplainError;
use cu_eval::uncertainty::input::FrameInput;
use cu_eval::uncertainty::stats::{self, DetectionRecord};
use rerun::blueprint::components::PanelState;
use rerun::blueprint::{
    Blueprint, BlueprintActivation, BlueprintPanel, Horizontal, SelectionPanel, Spatial2DView,
    Spatial3DView, Tabs, TextDocumentView, TimePanel, TimeSeriesView, Vertical,
};
use rerun::external::arrow::array::{ArrayRef, Float64Array, StringArray, UInt64Array};
use rerun::{
    Angle, AnyValues, Boxes3D, Clear, Color, EncodedImage, LineStrips2D, Pinhole, Points3D, Radius,
    RecordingStream, RecordingStreamBuilder, RotationAxisAngle, Scalars, TextDocument, Transform3D,
    ViewCoordinates,
};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The sequence timeline: the frame's position in the split (0-based).
pub const TIMELINE: &str = "frame";

/// The application id of the recording.
pub const APP_ID: &str = "cu explain";

const LEGEND: &str = "# cu explain\n\n\
Timeline `frame`: the position of the frame in the split (its id is in `stats/frame_id`).\n\n\
Everything 3D is in the KITTI **camera rect** frame (`camera_rect`, RDF: x right, y down, \
z forward), metres.\n\n\
- `points`: the scan in front of the camera (within 45 degrees of its axis), coloured by height (viridis, low to high).\n\
- `gt`: ground-truth boxes, light grey (analysed classes) or dark grey (others).\n\
- `pred/boxes`: detections, green when matched to a GT box, orange when not, labelled \
`#index score`. **Select a box** (click it) to see its numbers in the selection panel: score, \
3D IoU with the best GT box, KLD-UD and KLD-R (nats), distance, total variance (m^2), points \
in the box, the matched GT box and its difficulty.\n\
- `pred/corners`: the 8 corners of each detection; radius grows with the corner's standard \
deviation sqrt(sum of its x, y, z Laplace variances), colour from blue (the box's least \
uncertain corner) to red (its most uncertain).\n\
- `cam2/image`: the camera image (when the dataset has `image_2`) with the GT (grey) and \
predicted (green / orange) boxes projected through the frame's P2.\n\
- `stats/*`: per-frame numbers (detections, matched, points, mean total variance in m^2, \
mean IoU, mean KLD-UD and KLD-R).\n";

/// The viewer layout sent with the recording: the 3D scene over most of the window (the
/// camera image in a short row under it), the per-frame time series stacked in one narrow
/// column, tabbed with the legend; the side panels collapsed.
pub fn blueprint() -> Blueprint {
    let scene = Spatial3DView::new("3D scene (camera rect)")
        .with_origin("/camera_rect")
        .with_contents(["+ /camera_rect/**", "- /camera_rect/cam2/image/**"]);
    let camera = Spatial2DView::new("camera image_2").with_origin("/camera_rect/cam2/image");
    let series = |name: &str, paths: &[&str]| {
        TimeSeriesView::new(name).with_contents(paths.iter().map(|p| p.to_string()))
    };
    let stats = Vertical::new([
        series(
            "detections, matched",
            &["/stats/detections", "/stats/matched"],
        )
        .into(),
        series("mean IoU", &["/stats/mean_iou"]).into(),
        series(
            "mean KLD-UD, KLD-R (nats)",
            &["/stats/mean_kld_ud", "/stats/mean_kld_r"],
        )
        .into(),
        series(
            "mean total variance (m²)",
            &["/stats/mean_total_variance_m2"],
        )
        .into(),
        series("points in view", &["/stats/points"]).into(),
    ])
    .with_name("per frame");
    let side = Tabs::new([
        stats.into(),
        TextDocumentView::new("legend")
            .with_origin("/legend")
            .into(),
    ]);
    let main = Vertical::new([scene.into(), camera.into()]).with_row_shares([3.0, 1.0]);
    Blueprint::new(Horizontal::new([main.into(), side.into()]).with_column_shares([4.0, 1.0]))
        .with_auto_views(false)
        .with_auto_layout(false)
        .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
        .with_time_panel(TimePanel::new().with_state(PanelState::Collapsed))
}

fn rerun_error(path: &Path, op: &'static str, e: impl std::fmt::Display) -> RenderError {
    RenderError::Rerun {
        op,
        path: path.to_path_buf(),
        msg: e.to_string(),
    }
}

/// A recording being written: frames may be added from several threads (each call logs at
/// its own step), then [`Recording::finish`] flushes it and moves it into place.
pub struct Recording {
    /// `None` once finished.
    rec: Option<RecordingStream>,
    /// Where the stream is written until it is complete.
    part: PathBuf,
    path: PathBuf,
    classes: Vec<ObjectType>,
    /// The KITTI object root (for `image_2` and the calibration).
    root: KittiRoot,
    /// Whether the root has `training/image_2` (then a frame without its image clears the
    /// camera, so that the previous frame's image does not stay on screen).
    has_images: bool,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

/// The pose of a box as rerun's `Boxes3D` takes it: geometric centre, half sizes along the
/// box's local axes (x along the length, y the height, z the width, as
/// [`Box3::corners`]) and the rotation about the camera y axis (`ry`, right-handed, which is
/// [`cu_core::box3::rot_y`]).
pub fn box_pose(b: &Box3) -> ([f32; 3], [f32; 3], f32) {
    let c = b.center();
    (
        to_f32(&c),
        [(b.l / 2.0) as f32, (b.h / 2.0) as f32, (b.w / 2.0) as f32],
        b.ry as f32,
    )
}

/// Boxes as rerun `Boxes3D`: centres, half sizes and the rotation about camera y.
fn posed_boxes<'a>(boxes: impl Iterator<Item = &'a Box3>) -> Boxes3D {
    let poses: Vec<_> = boxes.map(box_pose).collect();
    Boxes3D::from_centers_and_half_sizes(poses.iter().map(|p| p.0), poses.iter().map(|p| p.1))
        .with_rotation_axis_angles(
            poses
                .iter()
                .map(|p| RotationAxisAngle::new([0.0, 1.0, 0.0], Angle::from_radians(p.2))),
        )
}

fn to_f32(p: &Vec3) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

/// The colour at `t` of the scale through `stops` ([`crate::colour::ramp`]).
fn ramp(stops: &[[u8; 3]], t: f64) -> Color {
    let [r, g, b] = crate::colour::ramp(stops, t);
    Color::from_rgb(r, g, b)
}

/// The height colour of a camera-rect point: `-y` from -1.9 m (0.25 m below KITTI's ground,
/// the camera being 1.65 m above it) to 1.25 m.
pub fn height_colour(p: &Vec3) -> Color {
    ramp(&VIRIDIS, (-p.y + 1.9) / 3.15)
}

/// Whether a camera-rect point is logged: in front of the camera and within 45 degrees of
/// its axis horizontally (a little wider than KITTI's camera, whose labels are all in view),
/// which keeps about a quarter of a full scan and the file to a few hundred kB per frame.
pub fn in_view(p: &Vec3) -> bool {
    p.z > 0.0 && p.x.abs() <= p.z
}

/// A corner's standard deviation, metres: `sqrt` of its variance summed over x, y, z.
pub fn corner_std(r: &DetectionRecord, k: usize) -> f64 {
    r.corner_variances[k].max(0.0).sqrt()
}

/// The label drawn on a detection's box: its index in the sidecar and its score (the rest
/// is in [`box_details`]).
pub fn box_label(r: &DetectionRecord) -> String {
    format!("#{} {:.2}", r.index, r.score)
}

fn f64s(v: impl Iterator<Item = f64>) -> ArrayRef {
    Arc::new(Float64Array::from_iter(
        v.map(|x| x.is_finite().then_some(x)),
    ))
}

fn strings(v: impl Iterator<Item = String>) -> ArrayRef {
    Arc::new(StringArray::from_iter_values(v))
}

/// The per-box numbers of the detections, one value per box in each component (the
/// selection panel shows the selected box's): `index`, `class`, `score`, `iou`, `kld_ud`,
/// `kld_r` (nats, null when undefined), `distance_m`, `total_variance_m2`, `points_in_box`,
/// `matched_gt` (the GT box's line in the label file, 0-based, null when unmatched) and
/// `difficulty`.
pub fn box_details(records: &[DetectionRecord]) -> AnyValues {
    let opt = |v: Option<f64>| v.unwrap_or(f64::NAN);
    AnyValues::default()
        .with_component_from_data(
            "index",
            Arc::new(UInt64Array::from_iter_values(
                records.iter().map(|r| r.index as u64),
            )),
        )
        .with_component_from_data("class", strings(records.iter().map(|r| r.class.clone())))
        .with_component_from_data("score", f64s(records.iter().map(|r| r.score)))
        .with_component_from_data("iou", f64s(records.iter().map(|r| r.iou)))
        .with_component_from_data(
            "kld_ud",
            f64s(records.iter().map(|r| opt(r.kld_ud.value()))),
        )
        .with_component_from_data("kld_r", f64s(records.iter().map(|r| opt(r.kld_r.value()))))
        .with_component_from_data("distance_m", f64s(records.iter().map(|r| r.distance)))
        .with_component_from_data(
            "total_variance_m2",
            f64s(records.iter().map(|r| r.total_variance)),
        )
        .with_component_from_data(
            "points_in_box",
            Arc::new(UInt64Array::from_iter_values(
                records.iter().map(|r| r.n_points as u64),
            )),
        )
        .with_component_from_data(
            "matched_gt",
            Arc::new(UInt64Array::from_iter(
                records.iter().map(|r| r.matched_gt.map(|g| g as u64)),
            )),
        )
        .with_component_from_data(
            "difficulty",
            strings(
                records
                    .iter()
                    .map(|r| r.difficulty.map_or("unmatched", |d| d.name()).to_string()),
            ),
        )
}

/// The image of camera 2 of a frame, if the dataset has one: `ROOT/training/image_2/<id>.png`
/// and the frame's calibration.
fn camera_files(root: &KittiRoot, id: &str) -> Option<(PathBuf, PathBuf)> {
    let image = root.image(id);
    image.is_file().then(|| (image, root.calib(id)))
}

/// Width and height of a PNG, from its IHDR chunk; `None` if `bytes` is no PNG.
pub fn png_size(bytes: &[u8]) -> Option<(u32, u32)> {
    if bytes.len() < 24 || !bytes.starts_with(b"\x89PNG\r\n\x1a\n") || &bytes[12..16] != b"IHDR" {
        return None;
    }
    let be = |o: usize| u32::from_be_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    Some((be(16), be(20)))
}

/// Camera 2 as rerun takes it: `P2 = K [I | t]` gives the intrinsics `K` (column-major, as
/// `Pinhole::new`) and the translation of the camera's frame relative to the rect frame
/// (`-t`, since a rect point `p` is `p + t` in the camera's frame).
pub fn camera_from_p2(calib: &Calib) -> Option<([[f32; 3]; 3], [f32; 3])> {
    let k = calib.p2.fixed_view::<3, 3>(0, 0).into_owned();
    let t = k.try_inverse()? * calib.p2.column(3);
    let cm: [[f32; 3]; 3] = std::array::from_fn(|c| std::array::from_fn(|r| k[(r, c)] as f32));
    Some((cm, [-t.x as f32, -t.y as f32, -t.z as f32]))
}

/// The edges of a box as 2D line segments in image 2 of `size` (width, height) px: cu-core's
/// [`Calib::visible_edges`] (the 12 edges clipped at [`NEAR_DEPTH`] and projected through
/// P2), each clipped to the image ([`clip_segment`]); an edge outside the image is left out.
pub fn projected_edges(calib: &Calib, b: &Box3, size: (f64, f64)) -> Vec<[[f32; 2]; 2]> {
    calib
        .visible_edges(b, NEAR_DEPTH)
        .into_iter()
        .filter_map(|[p, q]| clip_segment(p, q, size))
        .map(|[p, q]| [[p.0 as f32, p.1 as f32], [q.0 as f32, q.1 as f32]])
        .collect()
}

/// The part of the segment `p q` inside the rectangle `[0, w] x [0, h]` (Liang-Barsky);
/// `None` when none of it is inside (or an end is not finite).
pub fn clip_segment(p: (f64, f64), q: (f64, f64), (w, h): (f64, f64)) -> Option<[(f64, f64); 2]> {
    if ![p.0, p.1, q.0, q.1].iter().all(|v| v.is_finite()) {
        return None;
    }
    let (dx, dy) = (q.0 - p.0, q.1 - p.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    // Each side as `t * a <= b` along the segment `p + t (q - p)`.
    for (a, b) in [(-dx, p.0), (dx, w - p.0), (-dy, p.1), (dy, h - p.1)] {
        if a == 0.0 {
            if b < 0.0 {
                return None;
            }
        } else {
            let t = b / a;
            if a < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then_some([
        (p.0 + t0 * dx, p.1 + t0 * dy),
        (p.0 + t1 * dx, p.1 + t1 * dy),
    ])
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (n, s) = v.fold((0usize, 0.0), |(n, s), x| (n + 1, s + x));
    (n > 0).then(|| s / n as f64)
}

impl Recording {
    /// Starts a recording to `path` (its directory is created; the file appears when
    /// [`Recording::finish`] succeeds), with the layout of [`blueprint`]. `classes` are the
    /// analysed classes (their GT boxes are drawn lighter); `root` is the KITTI object root,
    /// whose `training/image_2` (if any) gives the camera view.
    ///
    /// # Errors
    /// The directory or the file cannot be created.
    pub fn create(path: &Path, classes: &[ObjectType], root: &Path) -> Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| ExplainError::Io {
                op: "create directory",
                path: dir.to_path_buf(),
                source: e,
            })?;
        }
        let mut name = path.file_name().unwrap_or_default().to_os_string();
        name.push(".part");
        let part = path.with_file_name(name);
        let rec = RecordingStreamBuilder::new(APP_ID)
            .save(&part)
            .map_err(|e| rerun_error(&part, "create rerun recording", e))?;
        let log_err = |e| rerun_error(&part, "write rerun recording", e);
        blueprint()
            .send(&rec, BlueprintActivation::default())
            .map_err(log_err)?;
        rec.log_static("camera_rect", &ViewCoordinates::RDF())
            .map_err(log_err)?;
        rec.log_static(
            "legend",
            &TextDocument::new(LEGEND).with_media_type(rerun::MediaType::markdown()),
        )
        .map_err(log_err)?;
        Ok(Self {
            rec: Some(rec),
            part,
            path: path.to_path_buf(),
            classes: classes.to_vec(),
            has_images: KittiRoot::new(root).image_dir().is_dir(),
            root: KittiRoot::new(root),
        })
    }

    /// Logs frame `frame` at step `step` of the `frame` timeline: its points, GT boxes, the
    /// detections of `records` (those of this frame) with their corners, and the per-frame
    /// scalars. Every entity is logged at every step (empty when there is nothing), so a
    /// frame never shows the previous frame's boxes.
    ///
    /// # Errors
    /// The recording cannot be written.
    pub fn frame(
        &self,
        step: usize,
        frame: &FrameInput,
        records: &[DetectionRecord],
    ) -> Result<()> {
        let err = |e| rerun_error(&self.part, "write rerun recording", e);
        let Some(rec) = &self.rec else {
            return Err(rerun_error(
                &self.part,
                "write rerun recording",
                "already finished",
            ));
        };
        rec.set_time_sequence(TIMELINE, i64::try_from(step).unwrap_or(i64::MAX));

        let front: Vec<&Vec3> = frame.points.iter().filter(|p| in_view(p)).collect();
        rec.log(
            "camera_rect/points",
            &Points3D::new(front.iter().map(|p| to_f32(p)))
                .with_colors(front.iter().map(|p| height_colour(p)))
                .with_radii([Radius::new_ui_points(1.5)]),
        )
        .map_err(err)?;

        let gt: Vec<_> = frame
            .gt
            .iter()
            .filter(|g| g.kind != ObjectType::DontCare)
            .collect();
        rec.log(
            "camera_rect/gt",
            &posed_boxes(gt.iter().map(|g| &g.box3))
                .with_colors(gt.iter().map(|g| {
                    if self.classes.contains(&g.kind) {
                        Color::from_rgb(200, 200, 200)
                    } else {
                        Color::from_rgb(110, 110, 110)
                    }
                }))
                .with_labels(
                    gt.iter().map(|g| {
                        format!("GT {} ({})", g.kind.as_str(), stats::difficulty(g).name())
                    }),
                )
                .with_show_labels(false),
        )
        .map_err(err)?;
        rec.log(
            "camera_rect/gt",
            &AnyValues::default()
                .with_component_from_data(
                    "class",
                    strings(gt.iter().map(|g| g.kind.as_str().to_string())),
                )
                .with_component_from_data(
                    "difficulty",
                    strings(gt.iter().map(|g| stats::difficulty(g).name().to_string())),
                ),
        )
        .map_err(err)?;

        rec.log(
            "camera_rect/pred/boxes",
            &posed_boxes(records.iter().map(|r| &r.box3))
                .with_colors(records.iter().map(|r| {
                    if r.matched_gt.is_some() {
                        Color::from_rgb(60, 200, 90)
                    } else {
                        Color::from_rgb(255, 150, 30)
                    }
                }))
                .with_labels(records.iter().map(box_label))
                .with_show_labels(true),
        )
        .map_err(err)?;
        rec.log("camera_rect/pred/boxes", &box_details(records))
            .map_err(err)?;
        self.camera(rec, frame, records)?;

        let mut pos = Vec::with_capacity(8 * records.len());
        let mut colours = Vec::with_capacity(8 * records.len());
        let mut radii = Vec::with_capacity(8 * records.len());
        let mut labels = Vec::with_capacity(8 * records.len());
        for r in records {
            let sd: [f64; 8] = std::array::from_fn(|k| corner_std(r, k));
            let lo = sd.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = sd.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            for (k, c) in r.box3.corners().iter().enumerate() {
                pos.push(to_f32(c));
                colours.push(ramp(
                    &BLUE_RED,
                    if hi > lo {
                        (sd[k] - lo) / (hi - lo)
                    } else {
                        0.5
                    },
                ));
                radii.push(Radius::new_scene_units(
                    (0.5 * sd[k]).clamp(0.04, 0.6) as f32
                ));
                labels.push(format!("#{} corner {k}: sd {:.3} m", r.index, sd[k]));
            }
        }
        rec.log(
            "camera_rect/pred/corners",
            &Points3D::new(pos)
                .with_colors(colours)
                .with_radii(radii)
                .with_labels(labels)
                .with_show_labels(false),
        )
        .map_err(err)?;

        let matched = records.iter().filter(|r| r.matched_gt.is_some()).count();
        let scalars = [
            ("stats/detections", Some(records.len() as f64)),
            ("stats/matched", Some(matched as f64)),
            ("stats/points", Some(front.len() as f64)),
            (
                "stats/mean_total_variance_m2",
                mean(records.iter().map(|r| r.total_variance)),
            ),
            ("stats/mean_iou", mean(records.iter().map(|r| r.iou))),
            (
                "stats/mean_kld_ud",
                mean(records.iter().filter_map(|r| r.kld_ud.value())),
            ),
            (
                "stats/mean_kld_r",
                mean(records.iter().filter_map(|r| r.kld_r.value())),
            ),
        ];
        for (path, v) in scalars {
            if let Some(v) = v.filter(|v| v.is_finite()) {
                rec.log(path, &Scalars::single(v)).map_err(err)?;
            }
        }
        rec.log("stats/frame_id", &TextDocument::new(frame.id.clone()))
            .map_err(err)?;
        Ok(())
    }

    /// Logs camera 2 of `frame` when the dataset has its image: the pose and pinhole from P2,
    /// the PNG, and the GT and predicted boxes projected through P2. Without an image
    /// nothing is logged (the camera view stays empty), or, where other frames have one, the
    /// camera is cleared.
    ///
    /// # Errors
    /// The image or calib cannot be read, or the recording cannot be written.
    fn camera(
        &self,
        rec: &RecordingStream,
        frame: &FrameInput,
        records: &[DetectionRecord],
    ) -> Result<()> {
        let err = |e| rerun_error(&self.part, "write rerun recording", e);
        let Some((image, calib_file)) = camera_files(&self.root, &frame.id) else {
            if self.has_images {
                rec.log("camera_rect/cam2", &Clear::recursive())
                    .map_err(err)?;
            }
            return Ok(());
        };
        let bytes = std::fs::read(&image).map_err(|e| ExplainError::Io {
            op: "read",
            path: image.clone(),
            source: e,
        })?;
        let Some((w, h)) = png_size(&bytes) else {
            return Err(ExplainError::Io {
                op: "read image",
                path: image,
                source: std::io::Error::other("not a PNG"),
            }
            .into());
        };
        let size = (f64::from(w), f64::from(h));
        let calib = Calib::from_file(&calib_file)?;
        let Some((k, translation)) = camera_from_p2(&calib) else {
            return Err(ExplainError::Core(cu_core::CoreError::Format {
                path: calib_file,
                msg: "P2 has a singular left 3x3 block".into(),
            })
            .into());
        };
        rec.log(
            "camera_rect/cam2",
            &Transform3D::from_translation(translation),
        )
        .map_err(err)?;
        rec.log(
            "camera_rect/cam2/image",
            &Pinhole::new(k)
                .with_resolution([w as f32, h as f32])
                .with_image_plane_distance(2.0),
        )
        .map_err(err)?;
        rec.log(
            "camera_rect/cam2/image",
            &EncodedImage::from_file_contents(bytes),
        )
        .map_err(err)?;
        let gt: Vec<_> = frame
            .gt
            .iter()
            .filter(|g| g.kind != ObjectType::DontCare)
            .collect();
        let (mut strips, mut colours) = (Vec::new(), Vec::new());
        for g in &gt {
            for e in projected_edges(&calib, &g.box3, size) {
                strips.push(e);
                colours.push(Color::from_rgb(200, 200, 200));
            }
        }
        for r in records {
            let c = if r.matched_gt.is_some() {
                Color::from_rgb(60, 200, 90)
            } else {
                Color::from_rgb(255, 150, 30)
            };
            for e in projected_edges(&calib, &r.box3, size) {
                strips.push(e);
                colours.push(c);
            }
        }
        rec.log(
            "camera_rect/cam2/image/boxes",
            &LineStrips2D::new(strips)
                .with_colors(colours)
                .with_radii([Radius::new_ui_points(1.0)]),
        )
        .map_err(err)?;
        Ok(())
    }

    /// Flushes the recording and moves it to its path; returns the path.
    ///
    /// # Errors
    /// The recording cannot be flushed or moved.
    pub fn finish(mut self) -> Result<PathBuf> {
        if let Some(rec) = self.rec.take() {
            rec.flush_blocking()
                .map_err(|e| rerun_error(&self.part, "write rerun recording", e))?;
            // Dropping the last handle closes the file sink (joins its writer thread).
            drop(rec);
        }
        std::fs::rename(&self.part, &self.path).map_err(|e| ExplainError::Io {
            op: "rename",
            path: self.part.clone(),
            source: e,
        })?;
        Ok(self.path.clone())
    }
}

impl Drop for Recording {
    /// A recording dropped unfinished (the run failed) leaves no partial file behind.
    fn drop(&mut self) {
        if let Some(rec) = self.rec.take() {
            drop(rec);
            let _ = std::fs::remove_file(&self.part);
        }
    }
}

/// What a recording file holds, for checks (the tests, `scripts/rerun_screenshot.sh`'s
/// users): the steps of the `frame` timeline, each entity of the recording with the
/// components logged to it, and whether a blueprint (the viewer layout) came with it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Contents {
    /// Steps of the [`TIMELINE`] timeline.
    pub steps: BTreeSet<i64>,
    /// Entity path (`/camera_rect/gt`, ...) -> component names (`Boxes3D:centers`, `score`).
    pub entities: BTreeMap<String, BTreeSet<String>>,
    /// Whether a blueprint store and its activation are in the file.
    pub blueprint: bool,
}

/// Reads a recording written by [`Recording`].
///
/// # Errors
/// The file cannot be read or decoded.
pub fn read_contents(path: &Path) -> Result<Contents> {
    use rerun::external::re_log_encoding::DecoderApp;
    use rerun::log::{Chunk, LogMsg};
    let err = |e: &dyn std::fmt::Display| rerun_error(path, "read rerun recording", e);
    let file = std::fs::File::open(path).map_err(|e| ExplainError::Io {
        op: "open",
        path: path.to_path_buf(),
        source: e,
    })?;
    let mut c = Contents::default();
    let mut blueprint_data = false;
    let mut activation = false;
    for msg in DecoderApp::decode_eager(std::io::BufReader::new(file)).map_err(|e| err(&e))? {
        match msg.map_err(|e| err(&e))? {
            LogMsg::ArrowMsg(store, m) if store.is_blueprint() => {
                blueprint_data |= !m.batch.columns().is_empty();
            }
            LogMsg::ArrowMsg(_, m) => {
                let chunk = Chunk::from_arrow_msg(&m).map_err(|e| err(&e))?;
                c.entities
                    .entry(chunk.entity_path().to_string())
                    .or_default()
                    .extend(
                        chunk
                            .component_descriptors()
                            .map(|d| d.display_name().to_string()),
                    );
                if let Some(t) = chunk.timelines().get(&TIMELINE.into()) {
                    c.steps.extend(t.times_raw().iter().copied());
                }
            }
            LogMsg::BlueprintActivationCommand(_) => activation = true,
            LogMsg::SetStoreInfo(_) => {}
        }
    }
    c.blueprint = blueprint_data && activation;
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cu_core::box3::rot_y;
    use cu_core::kitti::Object;

    #[test]
    fn box_pose_reproduces_the_corners() {
        let b = Box3::from_kitti(1.5, 1.6, 3.9, 2.0, 1.7, 15.0, 0.7);
        let (c, h, a) = box_pose(&b);
        let r = rot_y(f64::from(a));
        let want = b.corners();
        for s in [
            (1.0, 1.0, 1.0),
            (1.0, 1.0, -1.0),
            (1.0, -1.0, 1.0),
            (1.0, -1.0, -1.0),
            (-1.0, 1.0, 1.0),
            (-1.0, 1.0, -1.0),
            (-1.0, -1.0, 1.0),
            (-1.0, -1.0, -1.0),
        ] {
            let local = Vec3::new(
                s.0 * f64::from(h[0]),
                s.1 * f64::from(h[1]),
                s.2 * f64::from(h[2]),
            );
            let p = r * local + Vec3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
            assert!(
                want.iter().any(|q| (q - p).norm() < 1e-5),
                "{p:?} is no corner of {b:?}"
            );
        }
    }

    #[test]
    fn colour_ramps_hit_their_ends() {
        assert_eq!(ramp(&BLUE_RED, 0.0), Color::from_rgb(49, 54, 149));
        assert_eq!(ramp(&BLUE_RED, 1.0), Color::from_rgb(215, 25, 28));
        assert_eq!(ramp(&BLUE_RED, 7.0), Color::from_rgb(215, 25, 28));
        assert_eq!(ramp(&VIRIDIS, f64::NAN), Color::from_rgb(68, 1, 84));
    }

    /// A KITTI calibration whose P2 has a principal point and a baseline offset, as real ones.
    const CALIB: &str = "P0: 7.0e+02 0 6.0e+02 0 0 7.0e+02 1.8e+02 0 0 0 1 0
P1: 7.0e+02 0 6.0e+02 0 0 7.0e+02 1.8e+02 0 0 0 1 0
P2: 7.070493e+02 0.000000e+00 6.040814e+02 4.575831e+01 0.000000e+00 7.070493e+02 1.805066e+02 -3.454157e-01 0.000000e+00 0.000000e+00 1.000000e+00 4.981016e-03
P3: 7.0e+02 0 6.0e+02 0 0 7.0e+02 1.8e+02 0 0 0 1 0
R0_rect: 1 0 0 0 1 0 0 0 1
Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0
Tr_imu_to_velo: 1 0 0 0 0 1 0 0 0 0 1 0
";

    #[test]
    fn the_camera_from_p2_reproduces_the_projection() {
        let calib = Calib::parse(CALIB, Path::new("calib.txt")).unwrap();
        let (k, t) = camera_from_p2(&calib).unwrap();
        // K (column-major) applied to p - translation must equal P2 * [p; 1].
        for p in [Vec3::new(1.0, 1.5, 10.0), Vec3::new(-4.0, 0.2, 30.0)] {
            let q = [
                p.x - f64::from(t[0]),
                p.y - f64::from(t[1]),
                p.z - f64::from(t[2]),
            ];
            let img: [f64; 3] =
                std::array::from_fn(|r| (0..3).map(|c| f64::from(k[c][r]) * q[c]).sum::<f64>());
            let (u, v, d) = calib.project(&p);
            assert!((img[0] / img[2] - u).abs() < 1e-3, "{img:?} vs {u}");
            assert!((img[1] / img[2] - v).abs() < 1e-3, "{img:?} vs {v}");
            assert!((img[2] - d).abs() < 1e-5);
        }
        // A box in front of the camera has all 12 edges in the image; one behind it none.
        let front = Box3::from_kitti(1.5, 1.6, 3.9, 2.0, 1.7, 15.0, 0.7);
        let size = (1242.0, 375.0);
        assert_eq!(projected_edges(&calib, &front, size).len(), 12);
        let behind = Box3::from_kitti(1.5, 1.6, 3.9, 2.0, 1.7, -15.0, 0.7);
        assert!(projected_edges(&calib, &behind, size).is_empty());
        // Beside the camera, half behind it: the edges in front of the near plane, cut at
        // the image's border.
        let side = Box3::from_kitti(1.5, 1.6, 3.9, -3.0, 1.7, 0.8, 0.0);
        let e = projected_edges(&calib, &side, size);
        assert!(!e.is_empty());
        for p in e.iter().flatten() {
            assert!(
                (0.0..=1242.0).contains(&p[0]) && (0.0..=375.0).contains(&p[1]),
                "{p:?}"
            );
        }
    }

    #[test]
    fn segments_are_clipped_to_the_image() {
        let size = (100.0, 50.0);
        // Inside: unchanged.
        assert_eq!(
            clip_segment((10.0, 10.0), (20.0, 30.0), size),
            Some([(10.0, 10.0), (20.0, 30.0)])
        );
        // Across the left and right borders.
        assert_eq!(
            clip_segment((-50.0, 25.0), (150.0, 25.0), size),
            Some([(0.0, 25.0), (100.0, 25.0)])
        );
        // A diagonal leaving through the bottom: y = 50 at x = 50.
        let [a, b] = clip_segment((0.0, 0.0), (100.0, 100.0), size).unwrap();
        assert_eq!(a, (0.0, 0.0));
        assert!(
            (b.0 - 50.0).abs() < 1e-12 && (b.1 - 50.0).abs() < 1e-12,
            "{b:?}"
        );
        // Outside, parallel to a border, or passing by a corner: nothing.
        assert_eq!(clip_segment((-5.0, 10.0), (-1.0, 40.0), size), None);
        assert_eq!(clip_segment((10.0, 60.0), (90.0, 60.0), size), None);
        assert_eq!(clip_segment((90.0, -20.0), (130.0, 20.0), size), None);
        assert_eq!(clip_segment((f64::NAN, 0.0), (1.0, 1.0), size), None);
    }

    #[test]
    fn png_size_reads_the_header_and_refuses_other_files() {
        let dir = std::env::temp_dir().join(format!("cu-explain-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = dir.join("x.png");
        write_png(&png, 40, 12);
        assert_eq!(png_size(&std::fs::read(&png).unwrap()), Some((40, 12)));
        assert_eq!(png_size(b"GIF89a and more bytes than 24 ..."), None);
        assert_eq!(png_size(b""), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn write_png(path: &Path, w: u32, h: u32) {
        use plotters::prelude::*;
        let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
        root.fill(&WHITE).unwrap();
        root.present().unwrap();
    }

    fn record(index: usize, b: Box3, matched: bool) -> DetectionRecord {
        use cu_core::kld::KldValue;
        DetectionRecord {
            frame: "000000".into(),
            index,
            class: "Car".into(),
            score: 0.875,
            distance: b.center().norm(),
            box3: b,
            iou: if matched { 0.8 } else { 0.0 },
            matched_gt: matched.then_some(0),
            difficulty: None,
            scales: [[0.2; 3]; 8],
            corner_variances: std::array::from_fn(|k| 0.1 + 0.01 * k as f64),
            component_variance: [0.3, 0.1, 0.4],
            total_variance: 0.8,
            n_points: 42,
            kld_ud: KldValue::Value(0.12),
            kld_ud_uniform: KldValue::Value(0.2),
            kld_r: KldValue::Value(0.05),
            nearest_corner: Some(1),
            least_uncertain_corner: 1,
            gt: None,
            pairs_variances: None,
            wls_variances: None,
            calibrated: None,
        }
    }

    #[test]
    fn a_recording_holds_the_blueprint_the_details_and_the_camera() {
        let dir = std::env::temp_dir().join(format!("cu-explain-cam-{}", std::process::id()));
        let t = dir.join("root").join("training");
        std::fs::create_dir_all(t.join("image_2")).unwrap();
        std::fs::create_dir_all(t.join("calib")).unwrap();
        std::fs::write(t.join("calib").join("000000.txt"), CALIB).unwrap();
        write_png(&t.join("image_2").join("000000.png"), 124, 37);
        let path = dir.join("x.rrd");
        let rec = Recording::create(&path, &[ObjectType::Car], &dir.join("root")).unwrap();
        let b = Box3::from_kitti(1.5, 1.6, 3.9, 2.0, 1.7, 15.0, 0.7);
        let frame = |id: &str| FrameInput {
            id: id.into(),
            gt: Vec::new(),
            dets: Vec::new(),
            has_sidecar: true,
            model: None,
            points: vec![Vec3::new(0.0, 1.0, 10.0)],
        };
        let recs = [record(0, b, true), record(3, b, false)];
        rec.frame(0, &frame("000000"), &recs).unwrap();
        // A frame without image_2: no camera, no error.
        rec.frame(1, &frame("000001"), &recs[..1]).unwrap();
        rec.finish().unwrap();
        let c = read_contents(&path).unwrap();
        assert!(c.blueprint, "{c:?}");
        assert_eq!(c.steps, BTreeSet::from([0, 1]));
        let boxes = &c.entities["/camera_rect/pred/boxes"];
        for comp in [
            "score",
            "iou",
            "kld_ud",
            "kld_r",
            "distance_m",
            "points_in_box",
        ] {
            assert!(boxes.iter().any(|n| n == comp), "{comp} not in {boxes:?}");
        }
        assert!(boxes.iter().any(|n| n.contains("labels")), "{boxes:?}");
        let image = &c.entities["/camera_rect/cam2/image"];
        assert!(image.iter().any(|n| n.contains("Pinhole")), "{image:?}");
        assert!(
            image.iter().any(|n| n.contains("EncodedImage")),
            "{image:?}"
        );
        assert!(
            c.entities.contains_key("/camera_rect/cam2"),
            "{:?}",
            c.entities.keys()
        );
        assert!(c.entities.contains_key("/camera_rect/cam2/image/boxes"));
        assert_eq!(box_label(&recs[1]), "#3 0.88");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_recording_decodes_with_one_step_per_frame() {
        let dir = std::env::temp_dir().join(format!("cu-explain-rrd-{}", std::process::id()));
        let path = dir.join("sub").join("x.rrd");
        let gt = Object::parse_line(
            "Car 0.00 0 -1.58 587.0 173.0 614.0 200.0 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59",
            Path::new("t.txt"),
            1,
        )
        .unwrap();
        let rec = Recording::create(&path, &[ObjectType::Car], &dir).unwrap();
        for step in 0..3 {
            let frame = FrameInput {
                id: format!("{step:06}"),
                gt: vec![gt.clone()],
                dets: Vec::new(),
                has_sidecar: true,
                model: None,
                points: vec![Vec3::new(0.0, 1.0, 10.0), Vec3::new(1.0, 0.0, -3.0)],
            };
            rec.frame(step, &frame, &[]).unwrap();
        }
        assert_eq!(rec.finish().unwrap(), path);
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.starts_with(b"RRF2"));
        let c = read_contents(&path).unwrap();
        assert_eq!(c.steps, BTreeSet::from([0, 1, 2]));
        assert!(c.entities.contains_key("/camera_rect/gt"), "{c:?}");
        assert!(c.entities.contains_key("/stats/detections"), "{c:?}");
        // The dataset has no image_2: no camera entity.
        assert!(!c.entities.contains_key("/camera_rect/cam2/image"), "{c:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
