//! Fitting a street to the objects of a real layout: its heading from the vehicles, its
//! ground from their bottoms.

use crate::layout::LayoutObject;
use crate::math as m;

/// The street heading that a layout's vehicles suggest: the axial mean (angles mod pi) of
/// their headings, nearer vehicles weighing more; `None` without vehicles.
pub(super) fn layout_heading(objects: &[LayoutObject]) -> Option<f64> {
    let (mut s, mut c) = (0.0, 0.0);
    for o in objects.iter().filter(|o| o.kind.is_vehicle()) {
        let d = o.bottom_center[0].hypot(o.bottom_center[1]);
        let wgt = 1.0 / (1.0 + d / 20.0);
        let (s2, c2) = m::sin_cos(2.0 * o.yaw);
        s += wgt * s2;
        c += wgt * c2;
    }
    (s != 0.0 || c != 0.0).then(|| m::atan2(s, c) / 2.0)
}

/// Least-squares ground `z = -h + a x + b y + k x^2` through the bottoms of a layout's
/// objects (street frame), slightly regularised and clamped to plausible streets.
pub(super) fn layout_ground(objects: &[LayoutObject], sensor_height: f64) -> (f64, f64, f64) {
    // Normal equations of 3 unknowns with a ridge term.
    let mut a = [[0.0f64; 3]; 3];
    let mut r = [0.0f64; 3];
    let lambda = [400.0, 400.0, 4.0e6];
    for (i, l) in lambda.iter().enumerate() {
        a[i][i] += l;
    }
    for o in objects {
        let [x, y, z] = o.bottom_center;
        let f = [x, y, x * x];
        let t = z + sensor_height;
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += f[i] * f[j];
            }
            r[i] += f[i] * t;
        }
    }
    // Gaussian elimination (the matrix is symmetric positive definite).
    for i in 0..3 {
        for k in i + 1..3 {
            let q = a[k][i] / a[i][i];
            let row = a[i];
            for (akj, aij) in a[k].iter_mut().zip(row).skip(i) {
                *akj -= q * aij;
            }
            r[k] -= q * r[i];
        }
    }
    let mut x = [0.0f64; 3];
    for i in (0..3).rev() {
        let mut v = r[i];
        for j in i + 1..3 {
            v -= a[i][j] * x[j];
        }
        x[i] = v / a[i][i];
    }
    (
        x[0].clamp(-0.08, 0.08),
        x[1].clamp(-0.08, 0.08),
        x[2].clamp(-6e-4, 6e-4),
    )
}
