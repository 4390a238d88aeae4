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
//! deviations (0.14 / 0.10 / 0.43) are those of the KITTI labels (the 14357 Cars of the
//! 3712 train label files: 0.138 / 0.106 / 0.440); those of the other classes are estimates
//! of this crate (not looked up).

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
    /// A truck or bus: a cab and a tall box body on three axles (KITTI `Truck`).
    Truck,
    /// A tram: a long, tall body with a band of windows on bogies (KITTI `Tram`).
    Tram,
    /// Anything else KITTI labels `Misc` (trailers, carts, boxes): a box on two wheels.
    Misc,
    /// A seated person: torso, thighs forward, lower legs down, head (KITTI
    /// `Person_sitting`).
    PersonSitting,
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
            Self::Truck => ObjectType::Truck,
            Self::Tram => ObjectType::Tram,
            Self::Misc => ObjectType::Misc,
            Self::PersonSitting => ObjectType::PersonSitting,
        }
    }

    /// The class of a KITTI label type; `None` for DontCare and unknown names.
    pub fn from_object_type(t: &cu_core::kitti::ObjectType) -> Option<Self> {
        use cu_core::kitti::ObjectType;
        Some(match t {
            ObjectType::Car => Self::Car,
            ObjectType::Van => Self::Van,
            ObjectType::Truck => Self::Truck,
            ObjectType::Pedestrian => Self::Pedestrian,
            ObjectType::PersonSitting => Self::PersonSitting,
            ObjectType::Cyclist => Self::Cyclist,
            ObjectType::Tram => Self::Tram,
            ObjectType::Misc => Self::Misc,
            ObjectType::DontCare | ObjectType::Other(_) => return None,
        })
    }

    /// True for the classes with a car-like painted body (paint colour from dark to white).
    pub fn is_vehicle(self) -> bool {
        matches!(
            self,
            Self::Car | Self::Van | Self::Truck | Self::Tram | Self::Misc
        )
    }

    /// Mean and standard deviation of (h, w, l), metres (see the module docs for sources).
    pub fn size_stats(self) -> ([f64; 3], [f64; 3]) {
        match self {
            Self::Car => ([1.526, 1.629, 3.883], [0.14, 0.10, 0.43]),
            Self::Van => ([2.205, 1.901, 5.068], [0.25, 0.12, 0.45]),
            Self::Pedestrian => ([1.763, 0.661, 0.844], [0.11, 0.12, 0.20]),
            Self::Cyclist => ([1.737, 0.597, 1.763], [0.09, 0.12, 0.17]),
            Self::Truck => ([3.362, 2.609, 9.205], [0.358, 0.232, 2.227]),
            Self::Tram => ([3.529, 2.360, 15.558], [0.129, 0.123, 4.506]),
            Self::Misc => ([1.617, 1.242, 2.501], [0.487, 0.563, 1.285]),
            Self::PersonSitting => ([1.279, 0.544, 1.064], [0.080, 0.071, 0.273]),
        }
    }
}

/// A standard normal deviate (Box-Muller), from `rng`.
pub fn gauss<R: Rng>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * m::ln(u1)).sqrt() * m::cos(std::f64::consts::TAU * u2)
}

/// Samples (h, w, l) from the class statistics, truncated at 2.5 standard deviations (and
/// at a tenth of the mean, for the classes whose spread is wide).
pub fn sample_dims<R: Rng>(kind: ActorKind, rng: &mut R) -> [f64; 3] {
    let (mean, sd) = kind.size_stats();
    let mut out = [0.0; 3];
    for k in 0..3 {
        out[k] = (mean[k] + sd[k] * gauss(rng).clamp(-2.5, 2.5)).max(0.1 * mean[k]);
    }
    out
}

/// Builds the mesh of an object of class `kind` with dimensions `[h, w, l]`; a Car's roof is
/// `car_roof_gap` metres below `h` (the rest of its body keeps the proportions of `h`).
pub fn build_mesh<R: Rng>(
    kind: ActorKind,
    dims: [f64; 3],
    car_roof_gap: f64,
    rng: &mut R,
) -> MeshBuilder {
    match kind {
        ActorKind::Car => car(dims, rng.random_range(0..3u8), car_roof_gap, rng),
        ActorKind::Van => van(dims, rng),
        ActorKind::Pedestrian => pedestrian(dims, rng),
        ActorKind::Cyclist => cyclist(dims, rng),
        ActorKind::Truck => truck(dims, rng),
        ActorKind::Tram => tram(dims),
        ActorKind::Misc => misc(dims, rng),
        ActorKind::PersonSitting => person_sitting(dims),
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

/// A car of body style 0 (sedan: long hood, trunk), 1 (hatchback) or 2 (wagon / SUV), its roof
/// `roof_gap` below `h`.
fn car<R: Rng>(dims: [f64; 3], style: u8, roof_gap: f64, rng: &mut R) -> MeshBuilder {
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
        [roof_front, h - roof_gap],
        [roof_rear, h - roof_gap],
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

/// A parked bicycle without a rider (unlabelled in KITTI): two wheels and a frame, about
/// 1.75 m long, 1.0 m high.
pub fn bicycle<R: Rng>(rng: &mut R) -> MeshBuilder {
    let mut m = MeshBuilder::new();
    let l = rng.random_range(1.6..1.85);
    let wr = 0.34;
    let (xf, xr) = (l / 2.0 - wr, -l / 2.0 + wr);
    for x in [xf, xr] {
        m.add_tube([x, -0.025, wr], [x, 0.025, wr], wr, 12, LM_RUBBER);
    }
    let crank = [0.0, 0.0, 0.3];
    let seat = [-0.2, 0.0, 0.9];
    let head = [0.38, 0.0, 0.95];
    for (a, b) in [
        ([xr, 0.0, wr], crank),
        ([xr, 0.0, wr], seat),
        (crank, seat),
        (crank, head),
        (seat, head),
        (head, [xf, 0.0, wr]),
    ] {
        m.add_tube(a, b, 0.025, 4, LM_METAL);
    }
    m.add_tube([0.38, -0.28, 1.0], [0.38, 0.28, 1.0], 0.02, 4, LM_METAL);
    m
}

/// A truck or bus: a cab at the front and a box body behind it (a bus when the body reaches
/// the front), on three axles.
fn truck<R: Rng>(dims: [f64; 3], rng: &mut R) -> MeshBuilder {
    let [h, w, l] = dims;
    let hl = l / 2.0;
    let mut m = MeshBuilder::new();
    let r = (0.45 + 0.06 * rng.random::<f64>()).min(h * 0.2);
    let tw = 0.3_f64.min(w * 0.15);
    for x in [hl - 0.14 * l, -hl + 0.22 * l, -hl + 0.22 * l + 2.6 * r] {
        for side in [-1.0, 1.0] {
            let (yo, yi) = (side * w / 2.0, side * (w / 2.0 - tw));
            m.add_tube([x, yi, r], [x, yo, r], r, 10, LM_RUBBER);
        }
    }
    let yb = w / 2.0 - 0.02;
    let zb = 0.8 * r;
    if rng.random::<f64>() < 0.3 {
        // A bus: one body with a band of windows.
        let wz = 0.55 * h;
        m.add_box([-hl, -yb, zb], [hl, yb, wz], LM_PAINT);
        m.add_box([-hl + 0.05, -yb, wz], [hl - 0.05, yb, 0.9 * h], LM_GLASS);
        m.add_box([-hl, -yb, 0.9 * h], [hl, yb, h], LM_PAINT);
    } else {
        let cab = (2.0_f64).min(0.3 * l);
        let gap = 0.3_f64.min(0.03 * l);
        let cab_h = (0.75 * h).max(h.min(2.6));
        // Cab: lower part paint, windscreen glass, roof.
        let front = [
            [hl - cab, zb],
            [hl, zb],
            [hl, 0.6 * cab_h],
            [hl - 0.3, cab_h],
            [hl - cab, cab_h],
        ];
        m.add_profile_y(
            &front,
            -yb,
            yb,
            &[LM_PAINT, LM_PAINT, LM_GLASS, LM_PAINT, LM_PAINT],
            LM_PAINT,
        );
        // Cargo box, on a chassis.
        m.add_box([-hl, -yb, zb], [hl - cab - gap, yb, h], LM_PAINT);
    }
    m
}

/// A tram: a long body with a band of windows, low skirts over the bogies.
fn tram(dims: [f64; 3]) -> MeshBuilder {
    let [h, w, l] = dims;
    let hl = l / 2.0;
    let yb = w / 2.0;
    let mut m = MeshBuilder::new();
    // Bogies under the skirt.
    let zs = 0.35;
    let n = ((l / 8.0).round() as usize).max(2);
    for k in 0..n {
        let x = -hl + 1.5 + (l - 3.0) * k as f64 / (n - 1) as f64;
        m.add_box(
            [x - 1.0, -0.8 * yb, 0.0],
            [x + 1.0, 0.8 * yb, zs],
            LM_RUBBER,
        );
    }
    m.add_box([-hl, -yb, zs], [hl, yb, 0.45 * h], LM_PAINT);
    m.add_box(
        [-hl + 0.05, -yb, 0.45 * h],
        [hl - 0.05, yb, 0.78 * h],
        LM_GLASS,
    );
    m.add_box([-hl, -yb, 0.78 * h], [hl, yb, h], LM_PAINT);
    m
}

/// KITTI's Misc (trailers, carts, boxes, a sign): a box body on two wheels.
fn misc<R: Rng>(dims: [f64; 3], rng: &mut R) -> MeshBuilder {
    let [h, w, l] = dims;
    let (hl, yb) = (l / 2.0, w / 2.0);
    let mut m = MeshBuilder::new();
    let r = (0.3_f64).min(0.3 * h);
    if rng.random::<f64>() < 0.5 && h > 0.8 {
        for side in [-1.0, 1.0] {
            m.add_tube(
                [0.0, side * (yb - 0.15), r],
                [0.0, side * yb, r],
                r,
                8,
                LM_RUBBER,
            );
        }
        m.add_box([-hl, -yb + 0.16, r * 0.8], [hl, yb - 0.16, h], LM_PAINT);
    } else {
        m.add_box([-hl, -yb, 0.0], [hl, yb, h], LM_PAINT);
    }
    m
}

/// A seated person (on a bench or a step): torso upright, thighs forward, lower legs down.
fn person_sitting(dims: [f64; 3]) -> MeshBuilder {
    let [h, w, l] = dims;
    let hl = l / 2.0;
    let mut m = MeshBuilder::new();
    let seat = 0.36 * h;
    let hip_x = -hl + 0.15;
    let knee_x = (hip_x + 0.45).min(hl - 0.08);
    for side in [-1.0, 1.0] {
        let y = side * 0.09;
        m.add_tube([hip_x, y, seat], [knee_x, y, seat], 0.07, 6, LM_CLOTH);
        m.add_tube([knee_x, y, seat], [knee_x, y, 0.06], 0.06, 6, LM_CLOTH);
    }
    let shoulder = (w / 2.0 - 0.08).clamp(0.12, 0.25);
    m.add_box(
        [hip_x - 0.11, -shoulder, seat - 0.05],
        [hip_x + 0.11, shoulder, 0.83 * h],
        LM_CLOTH,
    );
    let head_r = (0.09 * h / 1.3).min(0.12);
    m.add_ellipsoid(
        [hip_x, 0.0, h - 1.15 * head_r],
        [1.1 * head_r, 0.95 * head_r, 1.15 * head_r],
        8,
        5,
        LM_SKIN,
    );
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
            ActorKind::Truck,
            ActorKind::Tram,
            ActorKind::Misc,
            ActorKind::PersonSitting,
        ] {
            for _ in 0..20 {
                let d = sample_dims(kind, &mut rng);
                let m = build_mesh(kind, d, 0.0, &mut rng);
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
