//! The rerun recording of `cu explain` (`--rrd FILE`): one step of the sequence timeline
//! `frame` per frame of the split, openable with `rerun FILE`.
//!
//! Everything 3D is logged under `camera_rect/`, which carries `ViewCoordinates::RDF` (the
//! KITTI camera rect frame of the whole workspace: x right, y down, z forward), so the viewer
//! shows the scene upright:
//!
//! - `camera_rect/points`: the scan's points in front of the camera ([`in_view`]), coloured by
//!   height (`-y`, viridis from 0.25 m below the ground to about 2.9 m above it);
//! - `camera_rect/gt`: the ground-truth boxes (DontCare left out), light grey for the
//!   analysed classes and dark grey for the others (grey on the viewer's dark background,
//!   where the figures' black would not show), labelled with class and difficulty;
//! - `camera_rect/pred/boxes`: the analysed detections, green when matched to a GT box and
//!   orange when not, labelled with score, IoU, KLD-UD and KLD-R;
//! - `camera_rect/pred/corners`: their 8 corners, with radius growing with the corner's
//!   standard deviation `sqrt(sum_j 2 b_kj^2)` (half of it, clamped to [0.04, 0.6] m) and
//!   coloured from blue (the box's least uncertain corner) to red (its most uncertain), as in
//!   the sample views;
//! - `stats/*`: per-frame scalars (detections, matched, points, mean total variance, mean
//!   IoU, mean KLD-UD, mean KLD-R).
//!
//! This is the only module that uses the rerun SDK (behind the `rerun` feature of cu-explain):
//! it takes cu's types ([`FrameInput`], [`DetectionRecord`]) and converts at the boundary.

use crate::error::{RenderError, Result};
use cu_core::kitti::ObjectType;
use cu_core::{Box3, Vec3};
use cu_eval::explain::ExplainError;
use cu_eval::explain::input::FrameInput;
use cu_eval::explain::stats::{self, DetectionRecord};
use rerun::{
    Angle, Boxes3D, Color, Points3D, Radius, RecordingStream, RecordingStreamBuilder,
    RotationAxisAngle, Scalars, TextDocument, ViewCoordinates,
};
use std::path::{Path, PathBuf};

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
- `pred/boxes`: detections, green when matched to a GT box, orange when not; labels: score, \
3D IoU with the best GT box, KLD-UD and KLD-R (nats).\n\
- `pred/corners`: the 8 corners of each detection; radius grows with the corner's standard \
deviation sqrt(sum of its x, y, z Laplace variances), colour from blue (the box's least \
uncertain corner) to red (its most uncertain).\n\
- `stats/*`: per-frame numbers (detections, matched, points, mean total variance in m^2, \
mean IoU, mean KLD-UD and KLD-R).\n";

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

/// Linear interpolation through equally spaced colour stops, `t` clamped to [0, 1].
fn ramp(stops: &[[u8; 3]], t: f64) -> Color {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let n = stops.len() - 1;
    let x = t * n as f64;
    let i = (x.floor() as usize).min(n.saturating_sub(1));
    let f = x - i as f64;
    let c: [u8; 3] = std::array::from_fn(|k| {
        let (a, b) = (f64::from(stops[i][k]), f64::from(stops[(i + 1).min(n)][k]));
        (a + (b - a) * f).round() as u8
    });
    Color::from_rgb(c[0], c[1], c[2])
}

/// Viridis, low to high.
const VIRIDIS: [[u8; 3]; 5] = [
    [68, 1, 84],
    [59, 82, 139],
    [33, 145, 140],
    [94, 201, 98],
    [253, 231, 37],
];

/// Blue (low) to red (high), through pale yellow.
const BLUE_RED: [[u8; 3]; 3] = [[49, 54, 149], [255, 255, 191], [215, 25, 28]];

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

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "n/a".to_string(), |x| format!("{x:.3}"))
}

/// The label of a detection's box.
pub fn box_label(r: &DetectionRecord) -> String {
    format!(
        "#{} {} score {:.2} IoU {:.2}\nKLD-UD {} KLD-R {}",
        r.index,
        r.class,
        r.score,
        r.iou,
        fmt_opt(r.kld_ud.value()),
        fmt_opt(r.kld_r.value())
    )
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (n, s) = v.fold((0usize, 0.0), |(n, s), x| (n + 1, s + x));
    (n > 0).then(|| s / n as f64)
}

impl Recording {
    /// Starts a recording to `path` (its directory is created; the file appears when
    /// [`Recording::finish`] succeeds). `classes` are the analysed classes (their GT boxes
    /// are drawn lighter).
    ///
    /// # Errors
    /// The directory or the file cannot be created.
    pub fn create(path: &Path, classes: &[ObjectType]) -> Result<Self> {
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
            "camera_rect/pred/boxes",
            &posed_boxes(records.iter().map(|r| &r.box3))
                .with_colors(records.iter().map(|r| {
                    if r.matched_gt.is_some() {
                        Color::from_rgb(60, 200, 90)
                    } else {
                        Color::from_rgb(255, 150, 30)
                    }
                }))
                .with_labels(records.iter().map(box_label)),
        )
        .map_err(err)?;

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

#[cfg(test)]
mod tests {
    use super::*;
    use cu_core::box3::rot_y;
    use cu_core::kitti::Object;
    use rerun::external::re_log_encoding::DecoderApp;
    use rerun::log::{Chunk, LogMsg};
    use std::collections::BTreeSet;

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

    #[test]
    fn a_recording_decodes_with_one_step_per_frame() {
        let dir = std::env::temp_dir().join(format!("cu-eval-rrd-{}", std::process::id()));
        let path = dir.join("sub").join("x.rrd");
        let gt = Object::parse_line(
            "Car 0.00 0 -1.58 587.0 173.0 614.0 200.0 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59",
            Path::new("t.txt"),
            1,
        )
        .unwrap();
        let rec = Recording::create(&path, &[ObjectType::Car]).unwrap();
        for step in 0..3 {
            let frame = FrameInput {
                id: format!("{step:06}"),
                gt: vec![gt.clone()],
                dets: Vec::new(),
                has_sidecar: true,
                points: vec![Vec3::new(0.0, 1.0, 10.0), Vec3::new(1.0, 0.0, -3.0)],
            };
            rec.frame(step, &frame, &[]).unwrap();
        }
        assert_eq!(rec.finish().unwrap(), path);
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.starts_with(b"RRF2"));
        let mut steps = BTreeSet::new();
        let mut entities = BTreeSet::new();
        for msg in DecoderApp::decode_eager(std::io::BufReader::new(bytes.as_slice())).unwrap() {
            if let LogMsg::ArrowMsg(_, m) = msg.unwrap() {
                let chunk = Chunk::from_arrow_msg(&m).unwrap();
                entities.insert(chunk.entity_path().to_string());
                if let Some(t) = chunk.timelines().get(&TIMELINE.into()) {
                    steps.extend(t.times_raw().iter().copied());
                }
            }
        }
        assert_eq!(steps, BTreeSet::from([0, 1, 2]));
        assert!(entities.contains("/camera_rect/gt"), "{entities:?}");
        assert!(entities.contains("/stats/detections"), "{entities:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
