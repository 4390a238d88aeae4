//! The labelled objects of a scene: cars, vans, pedestrians and cyclists as triangle meshes,
//! and their sizes.
//!
//! Meshes are built in the object's own frame: x forward (the heading), y left, z up, origin
//! at the centre of the footprint on the ground. Every vertex lies in
//! `[-l/2, l/2] x [-w/2, w/2] x [0, h]` for the sampled dimensions; the label is the
//! tight box of the vertices (see [`crate::scene::Actor`]).
//!
//! # Sizes
//!
//! Means are the KITTI training-set class means (h, w, l in metres) used by Frustum
//! PointNets (`g_type_mean_size` in charlesq34/frustum-pointnets `models/model_util.py`)
//! and PointRCNN (`CLS_MEAN_SIZE`): Car 1.526 / 1.629 / 3.883, Van 2.205 / 1.901 / 5.068,
//! Pedestrian 1.763 / 0.661 / 0.844, Cyclist 1.737 / 0.597 / 1.763. The Car standard
//! deviations (0.14 / 0.10 / 0.43) are those of the KITTI labels quoted in the cu-sim
//! issue; those of the other classes are estimates of this crate (not looked up).

use crate::math as m;
use crate::mesh::{MatId, MeshBuilder};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Local material: body paint (mapped to a per-object colour).
pub const LM_PAINT: MatId = 0;
/// Local material: window glass.
pub const LM_GLASS: MatId = 1;
/// Local material: tyre rubber.
pub const LM_RUBBER: MatId = 2;
/// Local material: clothing.
pub const LM_CLOTH: MatId = 3;
/// Local material: skin and hair.
pub const LM_SKIN: MatId = 4;
/// Local material: bicycle metal.
pub const LM_METAL: MatId = 5;

/// The class of a simulated object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ActorKind {
    /// A passenger car (KITTI `Car`).
    Car,
    /// A van (KITTI `Van`).
    Van,
    /// A walking or standing person (KITTI `Pedestrian`).
    Pedestrian,
    /// A person riding a bicycle (KITTI `Cyclist`).
    Cyclist,
}

impl ActorKind {
    /// The KITTI label type of this class.
    pub fn object_type(self) -> cu_core::kitti::ObjectType {
        use cu_core::kitti::ObjectType;
        match self {
            Self::Car => ObjectType::Car,
            Self::Van => ObjectType::Van,
            Self::Pedestrian => ObjectType::Pedestrian,
            Self::Cyclist => ObjectType::Cyclist,
        }
    }

    /// Mean and standard deviation of (h, w, l), metres (see the module docs for sources).
    pub fn size_stats(self) -> ([f64; 3], [f64; 3]) {
        match self {
            Self::Car => ([1.526, 1.629, 3.883], [0.14, 0.10, 0.43]),
            Self::Van => ([2.205, 1.901, 5.068], [0.25, 0.12, 0.45]),
            Self::Pedestrian => ([1.763, 0.661, 0.844], [0.11, 0.12, 0.20]),
            Self::Cyclist => ([1.737, 0.597, 1.763], [0.09, 0.12, 0.17]),
        }
    }
}

/// A standard normal deviate (Box-Muller), from `rng`.
pub fn gauss<R: Rng>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * m::ln(u1)).sqrt() * m::cos(std::f64::consts::TAU * u2)
}

/// Samples (h, w, l) from the class statistics, truncated at 2.5 standard deviations.
pub fn sample_dims<R: Rng>(kind: ActorKind, rng: &mut R) -> [f64; 3] {
    let (mean, sd) = kind.size_stats();
    let mut out = [0.0; 3];
    for k in 0..3 {
        out[k] = mean[k] + sd[k] * gauss(rng).clamp(-2.5, 2.5);
    }
    out
}

/// Builds the mesh of an object of class `kind` with dimensions `[h, w, l]`.
pub fn build_mesh<R: Rng>(kind: ActorKind, dims: [f64; 3], rng: &mut R) -> MeshBuilder {
    match kind {
        ActorKind::Car => car(dims, rng.random_range(0..3u8), rng),
        ActorKind::Van => van(dims, rng),
        ActorKind::Pedestrian => pedestrian(dims, rng),
        ActorKind::Cyclist => cyclist(dims, rng),
    }
}

fn wheels(m: &mut MeshBuilder, l: f64, w: f64, r: f64, front: f64, rear: f64) {
    let tw = 0.2_f64.min(w * 0.15);
    for x in [front, rear] {
        for side in [-1.0, 1.0] {
            let y_out = side * w / 2.0;
            let y_in = side * (w / 2.0 - tw);
            m.add_tube([x, y_in, r], [x, y_out, r], r, 10, LM_RUBBER);
        }
    }
    let _ = l;
}

/// A car of body style 0 (sedan: long hood, trunk), 1 (hatchback) or 2 (wagon / SUV).
fn car<R: Rng>(dims: [f64; 3], style: u8, rng: &mut R) -> MeshBuilder {
    let [h, w, l] = dims;
    let hl = l / 2.0;
    let mut m = MeshBuilder::new();
    let r = (0.30 + 0.04 * rng.random::<f64>()).min(h * 0.24);
    let front = hl - 0.21 * l;
    let rear = -hl + 0.2 * l;
    wheels(&mut m, l, w, r, front, rear);
    let zb = 0.6 * r;
    let belt = (0.55 + 0.04 * rng.random::<f64>()) * h;
    // Lower body: a convex profile with rounded bumpers and a hood that drops to the front.
    let body = [
        [-hl, zb + 0.15],
        [-hl + 0.12, zb],
        [hl - 0.15, zb],
        [hl, zb + 0.18],
        [hl - 0.03, belt - 0.12],
        [hl - 0.3, belt],
        [-hl + 0.1, belt],
        [-hl, belt - 0.08],
    ];
    let yb = w / 2.0 - 0.01;
    m.add_profile_y(&body, -yb, yb, &[LM_PAINT; 8], LM_PAINT);
    // Cabin, set back and narrower; windows are glass, the roof is paint.
    let (wind_base, roof_front, roof_rear, back_base) = match style {
        0 => (0.30 * l, 0.08 * l, -0.22 * l, -0.33 * l),
        1 => (0.26 * l, 0.06 * l, -0.34 * l, -0.46 * l),
        _ => (0.24 * l, 0.10 * l, -0.43 * l, -0.47 * l),
    };
    let cabin = [
        [back_base, belt],
        [wind_base, belt],
        [roof_front, h],
        [roof_rear, h],
    ];
    let yc = 0.42 * w;
    m.add_profile_y(
        &cabin,
        -yc,
        yc,
        &[LM_PAINT, LM_GLASS, LM_PAINT, LM_GLASS],
        LM_GLASS,
    );
    m
}

fn van<R: Rng>(dims: [f64; 3], rng: &mut R) -> MeshBuilder {
    let [h, w, l] = dims;
    let hl = l / 2.0;
    let mut m = MeshBuilder::new();
    let r = 0.34 + 0.04 * rng.random::<f64>();
    wheels(&mut m, l, w, r, hl - 0.17 * l, -hl + 0.2 * l);
    let zb = 0.6 * r;
    let belt = 0.45 * h;
    let body = [
        [-hl, zb + 0.1],
        [-hl + 0.08, zb],
        [hl - 0.12, zb],
        [hl, zb + 0.15],
        [hl, belt - 0.05],
        [hl - 0.1, belt],
        [-hl, belt],
    ];
    let yb = w / 2.0 - 0.01;
    m.add_profile_y(&body, -yb, yb, &[LM_PAINT; 7], LM_PAINT);
    let cabin = [
        [-hl, belt],
        [hl - 0.1, belt],
        [hl - 0.45, 0.8 * h],
        [hl - 0.75, h],
        [-hl, h],
    ];
    let yc = 0.47 * w;
    m.add_profile_y(
        &cabin,
        -yc,
        yc,
        &[LM_PAINT, LM_GLASS, LM_GLASS, LM_PAINT, LM_PAINT],
        LM_PAINT,
    );
    m
}

fn pedestrian<R: Rng>(dims: [f64; 3], rng: &mut R) -> MeshBuilder {
    let [h, w, l] = dims;
    let mut m = MeshBuilder::new();
    // Stride: a walking phase in [-1, 1] scales how far the feet are apart.
    let phase = rng.random_range(-1.0..1.0);
    let stride = ((l - 0.26).max(0.0) / 2.0) * phase;
    let leg_r = 0.07;
    let hip_z = 0.52 * h;
    let hip_y = 0.09;
    for side in [-1.0, 1.0] {
        let foot_x = side * stride;
        m.add_tube(
            [0.0, side * hip_y, hip_z],
            [foot_x, side * (hip_y + 0.02), 0.07],
            leg_r,
            6,
            LM_CLOTH,
        );
        m.add_box(
            [foot_x - 0.06, side * (hip_y + 0.02) - 0.05, 0.0],
            [foot_x + 0.13, side * (hip_y + 0.02) + 0.05, 0.08],
            LM_CLOTH,
        );
    }
    let shoulder = (w / 2.0 - 0.1).clamp(0.12, 0.3);
    m.add_box(
        [-0.11, -shoulder, hip_z - 0.04],
        [0.11, shoulder, 0.82 * h],
        LM_CLOTH,
    );
    let head_r = 0.09 * h / 1.76;
    m.add_ellipsoid(
        [0.0, 0.0, h - 1.15 * head_r],
        [1.1 * head_r, 0.95 * head_r, 1.15 * head_r],
        8,
        5,
        LM_SKIN,
    );
    let arm_y = shoulder + 0.045;
    for side in [-1.0, 1.0] {
        m.add_tube(
            [0.0, side * arm_y, 0.80 * h],
            [-side * stride * 0.6, side * (arm_y + 0.02), 0.47 * h],
            0.045,
            5,
            LM_CLOTH,
        );
    }
    m
}

fn cyclist<R: Rng>(dims: [f64; 3], rng: &mut R) -> MeshBuilder {
    let [h, w, l] = dims;
    let sx = l / 1.76;
    let sz = h / 1.74;
    let mut m = MeshBuilder::new();
    let wr = 0.33 * sz.min(sx);
    let (xf, xr) = (l / 2.0 - wr, -l / 2.0 + wr);
    for x in [xf, xr] {
        m.add_tube([x, -0.025, wr], [x, 0.025, wr], wr, 12, LM_RUBBER);
    }
    let p = |x: f64, y: f64, z: f64| [x * sx, y, z * sz];
    let crank = p(0.0, 0.0, 0.32);
    let seat = p(-0.22, 0.0, 0.92);
    let head_tube = p(0.42, 0.0, 0.95);
    let tube = 0.025;
    for (a, b) in [
        ([xr, 0.0, wr], crank),
        ([xr, 0.0, wr], seat),
        (crank, seat),
        (crank, head_tube),
        (seat, head_tube),
        (head_tube, [xf, 0.0, wr]),
    ] {
        m.add_tube(a, b, tube, 4, LM_METAL);
    }
    let bar = (w / 2.0 - 0.02).min(0.3);
    let bar_z = 1.02 * sz;
    m.add_tube(
        [0.42 * sx, -bar, bar_z],
        [0.42 * sx, bar, bar_z],
        0.02,
        4,
        LM_METAL,
    );
    // Rider.
    let lean = rng.random_range(-0.05..0.05);
    let hip = p(-0.2, 0.0, 0.98);
    let shoulder = p(0.12 + lean, 0.0, 1.45);
    let sh_w = (w / 2.0 - 0.08).clamp(0.1, 0.22);
    m.add_tube(hip, shoulder, 0.14, 6, LM_CLOTH);
    let head_r = 0.1 * sz;
    m.add_ellipsoid(
        [shoulder[0] + 0.08 * sx, 0.0, h - 1.1 * head_r],
        [1.1 * head_r, 0.95 * head_r, 1.1 * head_r],
        8,
        5,
        LM_SKIN,
    );
    let pedal_phase = rng.random_range(0.0..std::f64::consts::TAU);
    for side in [-1.0f64, 1.0] {
        let a = pedal_phase
            + if side > 0.0 {
                0.0
            } else {
                std::f64::consts::PI
            };
        let pedal = [
            crank[0] + 0.16 * m::cos(a) * sx,
            side * 0.12,
            (crank[2] + 0.16 * m::sin(a) * sz).max(0.05),
        ];
        let knee = [
            0.12 * sx,
            side * 0.13,
            (0.5 * (hip[2] + pedal[2]) + 0.2 * sz).min(h * 0.8),
        ];
        m.add_tube([hip[0], side * 0.1, hip[2]], knee, 0.065, 5, LM_CLOTH);
        m.add_tube(knee, pedal, 0.055, 5, LM_CLOTH);
        m.add_tube(
            [shoulder[0], side * sh_w, shoulder[2]],
            [0.42 * sx, side * bar * 0.9, bar_z],
            0.04,
            5,
            LM_CLOTH,
        );
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Every mesh fits the sampled box (up to the few centimetres a limb's radius adds) and
    /// fills most of it.
    #[test]
    fn meshes_fit_their_dimensions() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for kind in [
            ActorKind::Car,
            ActorKind::Van,
            ActorKind::Pedestrian,
            ActorKind::Cyclist,
        ] {
            for _ in 0..20 {
                let d = sample_dims(kind, &mut rng);
                let m = build_mesh(kind, d, &mut rng);
                let (lo, hi) = m.bounds().unwrap();
                let [h, w, l] = d;
                let tol = 0.12;
                assert!(
                    lo[2] >= -1e-9 && hi[2] <= h + 1e-9,
                    "{kind:?} z {lo:?} {hi:?} {d:?}"
                );
                assert!(hi[0] - lo[0] <= l + tol, "{kind:?} l {lo:?} {hi:?} {d:?}");
                assert!(hi[1] - lo[1] <= w + tol, "{kind:?} w {lo:?} {hi:?} {d:?}");
                assert!(hi[2] - lo[2] >= 0.9 * h, "{kind:?} h");
            }
        }
    }
}
